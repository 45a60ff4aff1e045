//! Geometry in the velodyne frame (x forward, y left, z up): oriented boxes, rigid transforms,
//! point clouds and the overlap measures the SOT protocol scores with.

mod affine;
mod box3;
mod iou;
mod points;

pub use affine::Affine3;
pub use box3::Box3;
pub use iou::{bev_iou, convex_polygon_intersection_area, iou3d, iou3d_exact, polygon_area};
pub use points::PointCloud;

/// Wraps an angle to (-π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut r = a % two_pi;
    if r > std::f64::consts::PI {
        r -= two_pi;
    } else if r <= -std::f64::consts::PI {
        r += two_pi;
    }
    r
}
