//! A box-shaped object over a ground plane: the warm-up frames, and a ready-made scene for
//! clients and tests. Deterministic (regular grids), so no RNG is involved.

use crate::geometry::{Box3, PointCloud};

/// Points on every face of `bbox` spaced about `spacing` m, plus a ground grid (1 m spacing)
/// at the box's bottom over a square of half side `ground_half_extent` around the origin.
pub fn object_frame(bbox: &Box3, spacing: f64, ground_half_extent: f64) -> PointCloud {
    let mut points = Vec::new();
    let half = [bbox.l / 2.0, bbox.w / 2.0, bbox.h / 2.0];
    let steps = |len: f64| ((len / spacing).ceil() as usize).max(1);
    // Each face: the fixed axis and its sign; the other two axes are swept.
    for axis in 0..3 {
        let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
        let (na, nb) = (steps(2.0 * half[a]), steps(2.0 * half[b]));
        for sign in [-1.0, 1.0] {
            for i in 0..=na {
                for j in 0..=nb {
                    let mut local = [0.0; 3];
                    local[axis] = sign * half[axis];
                    local[a] = -half[a] + 2.0 * half[a] * i as f64 / na as f64;
                    local[b] = -half[b] + 2.0 * half[b] * j as f64 / nb as f64;
                    let p = bbox.to_world(local);
                    points.push([p[0] as f32, p[1] as f32, p[2] as f32, 0.5]);
                }
            }
        }
    }
    let ground_z = (bbox.z - half[2] - 0.05) as f32;
    let n = (ground_half_extent.max(0.0)) as i64;
    for i in -n..=n {
        for j in -n..=n {
            points.push([i as f32, j as f32, ground_z, 0.1]);
        }
    }
    PointCloud { points }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn object_points_lie_on_the_box() {
        let b = Box3::new([10.0, 2.0, -0.9], [4.0, 1.7, 1.5], 0.3);
        let frame = object_frame(&b, 0.25, 5.0);
        let on_box = frame.count_in(&b);
        assert!(on_box > 200, "{on_box}");
        assert_eq!(frame.points.len() - frame.crop(&b, 1.01).points.len(), 121);
    }
}
