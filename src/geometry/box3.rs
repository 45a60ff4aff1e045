use serde::{Deserialize, Serialize};

use super::{Affine3, wrap_angle};

/// An oriented 3D box in the velodyne frame: centre (x, y, z), length along the heading, width,
/// height, and yaw about +z (0 = heading along +x).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Box3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub l: f64,
    pub w: f64,
    pub h: f64,
    pub yaw: f64,
}

impl Box3 {
    pub fn new(center: [f64; 3], size_lwh: [f64; 3], yaw: f64) -> Self {
        Box3 {
            x: center[0],
            y: center[1],
            z: center[2],
            l: size_lwh[0],
            w: size_lwh[1],
            h: size_lwh[2],
            yaw,
        }
    }

    pub fn center(&self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }

    /// `[x, y, z, l, w, h, yaw]`, the layout of `frames.jsonl`.
    pub fn to_array(&self) -> [f64; 7] {
        [self.x, self.y, self.z, self.l, self.w, self.h, self.yaw]
    }

    pub fn from_array(a: [f64; 7]) -> Self {
        Box3::new([a[0], a[1], a[2]], [a[3], a[4], a[5]], a[6])
    }

    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }

    pub fn volume(&self) -> f64 {
        self.l * self.w * self.h
    }

    /// The map from the box's canonical frame (origin at the centre, +x along the heading, +z up)
    /// to the velodyne frame.
    pub fn local_to_world(&self) -> Affine3 {
        Affine3::from_yaw_translation(self.yaw, self.center())
    }

    /// Velodyne point → the box's canonical frame.
    pub fn to_local(&self, p: [f64; 3]) -> [f64; 3] {
        let (s, c) = self.yaw.sin_cos();
        let (dx, dy, dz) = (p[0] - self.x, p[1] - self.y, p[2] - self.z);
        [c * dx + s * dy, -s * dx + c * dy, dz]
    }

    /// Canonical-frame point → velodyne frame.
    pub fn to_world(&self, q: [f64; 3]) -> [f64; 3] {
        let (s, c) = self.yaw.sin_cos();
        [
            self.x + c * q[0] - s * q[1],
            self.y + s * q[0] + c * q[1],
            self.z + q[2],
        ]
    }

    /// Whether `p` lies inside the box enlarged by `scale` in every dimension (1.0 = the box).
    pub fn contains(&self, p: [f64; 3], scale: f64) -> bool {
        let q = self.to_local(p);
        q[0].abs() <= 0.5 * self.l * scale
            && q[1].abs() <= 0.5 * self.w * scale
            && q[2].abs() <= 0.5 * self.h * scale
    }

    /// The box moved by an offset expressed in its own canonical frame (SC3D/Open3DSOT's
    /// `getOffsetBB`): translation (dx, dy, dz) along its own axes, then a yaw change.
    pub fn offset(&self, dx: f64, dy: f64, dz: f64, dyaw: f64) -> Box3 {
        let c = self.to_world([dx, dy, dz]);
        Box3 {
            x: c[0],
            y: c[1],
            z: c[2],
            yaw: wrap_angle(self.yaw + dyaw),
            ..*self
        }
    }

    /// The offset (dx, dy, dz, dyaw) of `other` in this box's frame: the inverse of [`Box3::offset`].
    pub fn offset_to(&self, other: &Box3) -> [f64; 4] {
        let d = self.to_local(other.center());
        [d[0], d[1], d[2], wrap_angle(other.yaw - self.yaw)]
    }

    /// The same box under a rigid motion of the world given as yaw about +z then translation.
    pub fn transformed(&self, motion: &Affine3, motion_yaw: f64) -> Box3 {
        let c = motion.apply(self.center());
        Box3 {
            x: c[0],
            y: c[1],
            z: c[2],
            yaw: wrap_angle(self.yaw + motion_yaw),
            ..*self
        }
    }

    /// Footprint corners, counter-clockwise seen from above, starting front-left.
    pub fn bev_corners(&self) -> [[f64; 2]; 4] {
        let (hl, hw) = (0.5 * self.l, 0.5 * self.w);
        let local = [[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]];
        local.map(|[a, b]| {
            let p = self.to_world([a, b, 0.0]);
            [p[0], p[1]]
        })
    }

    /// Euclidean distance between centres (the protocol's `dim=3` distance).
    pub fn center_distance(&self, other: &Box3) -> f64 {
        let d = [self.x - other.x, self.y - other.y, self.z - other.z];
        (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn local_world_round_trip() {
        let b = Box3::new([3.0, -2.0, 0.5], [4.0, 1.6, 1.5], 0.7);
        let p = [5.5, 1.25, -0.3];
        let q = b.to_world(b.to_local(p));
        for k in 0..3 {
            assert!((p[k] - q[k]).abs() < 1e-12);
        }
    }

    #[test]
    fn offset_moves_along_heading() {
        let b = Box3::new(
            [0.0, 0.0, 0.0],
            [4.0, 2.0, 1.5],
            std::f64::consts::FRAC_PI_2,
        );
        let o = b.offset(1.0, 0.0, 0.0, 0.1);
        assert!(o.x.abs() < 1e-12 && (o.y - 1.0).abs() < 1e-12);
        let back = b.offset_to(&o);
        assert!(
            (back[0] - 1.0).abs() < 1e-12 && back[1].abs() < 1e-12 && (back[3] - 0.1).abs() < 1e-12
        );
    }

    #[test]
    fn contains_respects_orientation() {
        let b = Box3::new(
            [0.0, 0.0, 0.0],
            [4.0, 1.0, 1.0],
            std::f64::consts::FRAC_PI_2,
        );
        assert!(b.contains([0.0, 1.9, 0.0], 1.0));
        assert!(!b.contains([1.9, 0.0, 0.0], 1.0));
        assert!(b.contains([0.0, 2.2, 0.0], 1.25));
    }
}
