//! The bird's-eye-view thumbnail of a session's last frame (the live page's pictures): what
//! a session keeps of each frame for it, and the PNG drawn from that with the same drawing as
//! `bevtrack render`.

use std::sync::Arc;

use crate::geometry::{Box3, PointCloud};
use crate::picture::{BevScene, BevView, draw_bev, encode_png};

/// Side of the square a thumbnail shows around the last box, metres.
pub const THUMBNAIL_EXTENT_M: f64 = 20.0;
/// Widest square a multi-target thumbnail grows to so that every target shows, metres: past
/// that a 160-pixel picture shows no car, and the targets farthest out are left outside.
pub const THUMBNAIL_MAX_EXTENT_M: f64 = 80.0;
/// Side of a thumbnail, pixels.
pub const THUMBNAIL_SIZE_PX: usize = 160;
/// Most points a session keeps for its thumbnail: a thumbnail's 160² pixels need no more, and
/// it bounds what each of many sessions holds between frames.
pub const THUMBNAIL_MAX_POINTS: usize = 4096;
/// Most candidates a thumbnail shows (the best of the frame's top-k).
pub const THUMBNAIL_CANDIDATES: usize = 16;
/// Space left around the outermost targets' centres, metres.
const MARGIN_M: f64 = 5.0;

/// What the thumbnail of a frame shows: the points of the square (at most
/// [`THUMBNAIL_MAX_POINTS`], spread over the frame), every target's box and, for a session of
/// one target, its best candidates.
#[derive(Debug, Clone, PartialEq)]
pub struct LastView {
    pub points: PointCloud,
    pub preds: Vec<Box3>,
    pub candidates: Vec<(Box3, f64)>,
    pub view: BevView,
}

impl LastView {
    /// The view of a frame that moved the targets' boxes to `preds`; `candidates` (best first)
    /// are shown when there is one target.
    pub fn capture(
        frame: &PointCloud,
        preds: &[Box3],
        candidates: &[(Box3, f32, u32)],
    ) -> LastView {
        let view = square_around(preds);
        // The square's circumscribed circle: a cheap test that keeps every point the square shows.
        let r = view.extent_m * std::f64::consts::FRAC_1_SQRT_2;
        let [cx, cy, _] = view.center;
        let inside = |p: &&[f32; 4]| {
            let (dx, dy) = (f64::from(p[0]) - cx, f64::from(p[1]) - cy);
            dx * dx + dy * dy <= r * r
        };
        // Counted first, so only the kept points are copied: a wide square holds most of the
        // frame, and this runs on every frame.
        let near = frame.points.iter().filter(inside).count();
        let stride = near.div_ceil(THUMBNAIL_MAX_POINTS).max(1);
        let shown = if preds.len() == 1 { candidates } else { &[] };
        LastView {
            points: PointCloud::new(
                frame
                    .points
                    .iter()
                    .filter(inside)
                    .step_by(stride)
                    .copied()
                    .collect(),
            ),
            preds: preds.to_vec(),
            candidates: shown
                .iter()
                .take(THUMBNAIL_CANDIDATES)
                .map(|(b, s, _)| (*b, f64::from(*s)))
                .collect(),
            view,
        }
    }

    /// A view with the boxes alone (a session before its first frame).
    pub fn boxed(preds: &[Box3]) -> LastView {
        LastView {
            points: PointCloud::default(),
            preds: preds.to_vec(),
            candidates: Vec::new(),
            view: square_around(preds),
        }
    }
}

/// The square that shows every box of `preds` (up to [`THUMBNAIL_MAX_EXTENT_M`] wide, centred
/// on the middle of their centres), never smaller than one box's [`THUMBNAIL_EXTENT_M`].
fn square_around(preds: &[Box3]) -> BevView {
    let Some(first) = preds.first() else {
        return BevView {
            center: [0.0; 3],
            extent_m: THUMBNAIL_EXTENT_M,
            size_px: THUMBNAIL_SIZE_PX,
        };
    };
    let (mut lo, mut hi) = ([first.x, first.y], [first.x, first.y]);
    for b in preds {
        lo = [lo[0].min(b.x), lo[1].min(b.y)];
        hi = [hi[0].max(b.x), hi[1].max(b.y)];
    }
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]) + 2.0 * MARGIN_M;
    BevView {
        center: [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, first.z],
        extent_m: span.clamp(THUMBNAIL_EXTENT_M, THUMBNAIL_MAX_EXTENT_M),
        size_px: THUMBNAIL_SIZE_PX,
    }
}

/// The thumbnail PNG of `view`.
pub fn thumbnail_png(view: &Arc<LastView>) -> crate::Result<Vec<u8>> {
    let scene = BevScene {
        points: Some(&view.points),
        ground_truth: None,
        predictions: &view.preds,
        candidates: &view.candidates,
    };
    encode_png(&draw_bev(&view.view, &scene))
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
        let view = LastView::capture(&PointCloud::new(points), &[pred], &[(pred, 0.5, 0)]);
        assert!(
            view.points.len() <= THUMBNAIL_MAX_POINTS
                && view.points.len() > THUMBNAIL_MAX_POINTS / 2
        );
        assert!(view.points.points.iter().all(|p| p[0] < 50.0));
        assert_eq!(view.view.extent_m, THUMBNAIL_EXTENT_M);
        let png = thumbnail_png(&Arc::new(view)).expect("png");
        assert_eq!(&png[1..4], b"PNG");
    }

    #[test]
    fn a_multi_target_view_shows_every_target_and_no_candidates() {
        let car = |x: f64, y: f64| Box3::new([x, y, -0.8], [4.0, 1.7, 1.5], 0.0);
        let preds = [car(10.0, 0.0), car(30.0, -12.0), car(16.0, 8.0)];
        let points: Vec<[f32; 4]> = (0..=60)
            .flat_map(|x| (-30..=30).map(move |y| [x as f32, y as f32, -1.0, 0.0]))
            .collect();
        let view = LastView::capture(&PointCloud::new(points), &preds, &[(preds[0], 0.9, 0)]);
        assert!(
            view.candidates.is_empty(),
            "a candidate of one target among many"
        );
        assert_eq!(view.preds, preds);
        // 20 m by 20 m of centres plus the margins: every box inside the square.
        let half = view.view.extent_m / 2.0;
        for b in &preds {
            assert!(
                (b.x - view.view.center[0]).abs() + b.l / 2.0 <= half,
                "{b:?}"
            );
            assert!(
                (b.y - view.view.center[1]).abs() + b.l / 2.0 <= half,
                "{b:?}"
            );
        }
        assert!(view.view.extent_m > THUMBNAIL_EXTENT_M);
        // Targets 200 m apart: the square stops at its widest.
        let far = LastView::boxed(&[car(0.0, 0.0), car(200.0, 0.0)]);
        assert_eq!(far.view.extent_m, THUMBNAIL_MAX_EXTENT_M);
        let png = thumbnail_png(&Arc::new(view)).expect("png");
        assert_eq!(&png[1..4], b"PNG");
    }
}
