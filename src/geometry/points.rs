use super::Box3;

/// A LIDAR point cloud: `[x, y, z, reflectance]` rows in the velodyne frame, the `.bin` layout.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    pub points: Vec<[f32; 4]>,
}

impl PointCloud {
    pub fn new(points: Vec<[f32; 4]>) -> Self {
        PointCloud { points }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    pub fn xyz(p: &[f32; 4]) -> [f64; 3] {
        [p[0] as f64, p[1] as f64, p[2] as f64]
    }

    /// Points inside `bbox` enlarged by `scale`, kept in the velodyne frame.
    pub fn crop(&self, bbox: &Box3, scale: f64) -> PointCloud {
        // A cheap radius pre-test avoids the rotation for the ~99 % of a frame far from the box.
        let r = 0.5 * scale * (bbox.l * bbox.l + bbox.w * bbox.w + bbox.h * bbox.h).sqrt();
        let r2 = r * r;
        let points = self
            .points
            .iter()
            .filter(|p| {
                let (dx, dy, dz) = (
                    p[0] as f64 - bbox.x,
                    p[1] as f64 - bbox.y,
                    p[2] as f64 - bbox.z,
                );
                dx * dx + dy * dy + dz * dz <= r2 && bbox.contains(Self::xyz(p), scale)
            })
            .copied()
            .collect();
        PointCloud { points }
    }

    /// Number of points inside `bbox` (scale 1).
    pub fn count_in(&self, bbox: &Box3) -> usize {
        self.crop(bbox, 1.0).len()
    }

    /// Points expressed in `bbox`'s canonical frame (reflectance kept).
    pub fn to_local(&self, bbox: &Box3) -> PointCloud {
        let points = self
            .points
            .iter()
            .map(|p| {
                let q = bbox.to_local(Self::xyz(p));
                [q[0] as f32, q[1] as f32, q[2] as f32, p[3]]
            })
            .collect();
        PointCloud { points }
    }

    /// Canonical-frame points of `bbox` back into the velodyne frame.
    pub fn to_world(&self, bbox: &Box3) -> PointCloud {
        let points = self
            .points
            .iter()
            .map(|p| {
                let q = bbox.to_world(Self::xyz(p));
                [q[0] as f32, q[1] as f32, q[2] as f32, p[3]]
            })
            .collect();
        PointCloud { points }
    }
}
