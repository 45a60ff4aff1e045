//! The bird's-eye-view thumbnail of a session's last frame (the live page's pictures): what
//! a session keeps of each frame for it, and the PNG drawn from that with the same drawing as
//! `bevtrack render`.

use std::sync::Arc;

use crate::geometry::{Box3, PointCloud};
use crate::picture::{BevScene, BevView, draw_bev, encode_png};

/// Side of the square a thumbnail shows around the last box, metres.
pub const THUMBNAIL_EXTENT_M: f64 = 20.0;
/// Side of a thumbnail, pixels.
pub const THUMBNAIL_SIZE_PX: usize = 160;
/// Most points a session keeps for its thumbnail: a thumbnail's 160² pixels need no more, and
/// it bounds what each of many sessions holds between frames.
pub const THUMBNAIL_MAX_POINTS: usize = 4096;
/// Most candidates a thumbnail shows (the best of the frame's top-k).
pub const THUMBNAIL_CANDIDATES: usize = 16;

/// What the thumbnail of a frame shows: the points near the box (at most
/// [`THUMBNAIL_MAX_POINTS`], spread over the frame), the box and the best candidates.
#[derive(Debug, Clone, PartialEq)]
pub struct LastView {
    pub points: PointCloud,
    pub pred: Box3,
    pub candidates: Vec<(Box3, f64)>,
}

impl LastView {
    /// The view of a frame that moved the box to `pred`; `candidates` come best first.
    pub fn capture(frame: &PointCloud, pred: &Box3, candidates: &[(Box3, f32, u32)]) -> LastView {
        // The square's circumscribed circle: a cheap test that keeps every point the square shows.
        let r = THUMBNAIL_EXTENT_M * std::f64::consts::FRAC_1_SQRT_2;
        let near: Vec<[f32; 4]> = frame
            .points
            .iter()
            .filter(|p| {
                let (dx, dy) = (f64::from(p[0]) - pred.x, f64::from(p[1]) - pred.y);
                dx * dx + dy * dy <= r * r
            })
            .copied()
            .collect();
        let stride = near.len().div_ceil(THUMBNAIL_MAX_POINTS).max(1);
        LastView {
            points: PointCloud::new(near.into_iter().step_by(stride).collect()),
            pred: *pred,
            candidates: candidates
                .iter()
                .take(THUMBNAIL_CANDIDATES)
                .map(|(b, s, _)| (*b, f64::from(*s)))
                .collect(),
        }
    }

    /// A view with the box alone (a session before its first frame).
    pub fn boxed(pred: &Box3) -> LastView {
        LastView {
            points: PointCloud::default(),
            pred: *pred,
            candidates: Vec::new(),
        }
    }
}

/// The thumbnail PNG of `view`.
pub fn thumbnail_png(view: &Arc<LastView>) -> crate::Result<Vec<u8>> {
    let bev = BevView::around(&view.pred, THUMBNAIL_EXTENT_M, THUMBNAIL_SIZE_PX);
    let scene = BevScene {
        points: Some(&view.points),
        ground_truth: None,
        prediction: Some(&view.pred),
        candidates: &view.candidates,
    };
    encode_png(&draw_bev(&bev, &scene))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_captured_view_keeps_the_near_points_under_the_cap() {
        let pred = Box3::new([0.0, 0.0, 0.0], [4.0, 2.0, 1.5], 0.0);
        let mut points: Vec<[f32; 4]> = (0..20_000)
            .map(|i| [(i % 10) as f32, 0.0, 0.0, 0.0])
            .collect();
        points.push([100.0, 0.0, 0.0, 0.0]);
        let view = LastView::capture(&PointCloud::new(points), &pred, &[(pred, 0.5, 0)]);
        assert!(
            view.points.len() <= THUMBNAIL_MAX_POINTS
                && view.points.len() > THUMBNAIL_MAX_POINTS / 2
        );
        assert!(view.points.points.iter().all(|p| p[0] < 50.0));
        let png = thumbnail_png(&Arc::new(view)).expect("png");
        assert_eq!(&png[1..4], b"PNG");
    }
}
