//! Pictures of tracks: the one bird's-eye-view drawing of a scan with its boxes, used by
//! `bevtrack render` (PNG frames, animated GIFs) and by the service's live page (thumbnails).
//!
//! The canvas holds palette indices, not RGB: every picture has the same few colours, so PNG
//! (indexed) and GIF frames are written straight from it without colour quantisation.

mod canvas;
mod encode;

pub use canvas::{Canvas, PALETTE};
pub use encode::{encode_gif, encode_png};

use crate::geometry::{Box3, PointCloud};

/// Palette entries (see [`PALETTE`]).
pub mod colour {
    pub const BACKGROUND: u8 = 0;
    pub const GRID: u8 = 1;
    /// Points, low to high: `POINTS .. POINTS + POINT_LEVELS`.
    pub const POINTS: u8 = 2;
    pub const POINT_LEVELS: u8 = 8;
    pub const GROUND_TRUTH: u8 = 10;
    pub const PREDICTION: u8 = 11;
    /// Candidates, worst to best score: `CANDIDATES .. CANDIDATES + CANDIDATE_LEVELS`.
    pub const CANDIDATES: u8 = 12;
    pub const CANDIDATE_LEVELS: u8 = 12;
}

/// Which part of the ground plane a picture shows: a square of `extent_m` metres centred on
/// `center` (x forward is up, y left is left, as seen from above), `size_px` pixels a side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BevView {
    pub center: [f64; 3],
    pub extent_m: f64,
    pub size_px: usize,
}

impl BevView {
    /// The view centred on `target`.
    pub fn around(target: &Box3, extent_m: f64, size_px: usize) -> BevView {
        BevView {
            center: target.center(),
            extent_m,
            size_px,
        }
    }

    fn metres_per_px(&self) -> f64 {
        self.extent_m / self.size_px as f64
    }

    /// Pixel (column, row) of a ground-plane point, possibly outside the canvas.
    pub fn pixel(&self, x: f64, y: f64) -> (f64, f64) {
        let half = 0.5 * self.size_px as f64;
        let res = self.metres_per_px();
        (
            half - (y - self.center[1]) / res,
            half - (x - self.center[0]) / res,
        )
    }
}

/// What one picture shows: the scan, the ground truth (when known), the prediction and the
/// scored candidates (drawn coloured by score, the best on top).
#[derive(Debug, Clone, Copy, Default)]
pub struct BevScene<'a> {
    pub points: Option<&'a PointCloud>,
    pub ground_truth: Option<&'a Box3>,
    /// The tracker's boxes: one, or one per target of a multi-target session.
    pub predictions: &'a [Box3],
    pub candidates: &'a [(Box3, f64)],
}

/// Vertical band of the point colours, metres around the view centre's height.
const HEIGHT_BAND_M: f64 = 2.5;
/// Grid line spacing, metres.
const GRID_M: f64 = 5.0;

/// Draws `scene` as seen from above through `view`.
pub fn draw_bev(view: &BevView, scene: &BevScene<'_>) -> Canvas {
    let mut canvas = Canvas::new(view.size_px, view.size_px, colour::BACKGROUND);
    draw_grid(&mut canvas, view);
    if let Some(points) = scene.points {
        draw_points(&mut canvas, view, points);
    }
    let (lo, hi) = score_range(scene.candidates);
    let mut ranked: Vec<&(Box3, f64)> = scene.candidates.iter().collect();
    ranked.sort_by(|a, b| a.1.total_cmp(&b.1));
    for (b, score) in ranked {
        let level = if hi > lo {
            (score - lo) / (hi - lo)
        } else {
            1.0
        };
        let step = (level * f64::from(colour::CANDIDATE_LEVELS - 1)).round() as u8;
        draw_box(&mut canvas, view, b, colour::CANDIDATES + step, 1);
    }
    let thick = if view.size_px >= 300 { 2 } else { 1 };
    if let Some(gt) = scene.ground_truth {
        draw_box(&mut canvas, view, gt, colour::GROUND_TRUTH, thick);
    }
    for pred in scene.predictions {
        draw_box(&mut canvas, view, pred, colour::PREDICTION, thick);
    }
    canvas
}

fn score_range(candidates: &[(Box3, f64)]) -> (f64, f64) {
    candidates
        .iter()
        .map(|c| c.1)
        .filter(|s| s.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), s| {
            (lo.min(s), hi.max(s))
        })
}

fn draw_grid(canvas: &mut Canvas, view: &BevView) {
    let half = 0.5 * view.extent_m;
    let first = |c: f64| ((c - half) / GRID_M).ceil() as i64;
    let last = |c: f64| ((c + half) / GRID_M).floor() as i64;
    for k in first(view.center[0])..=last(view.center[0]) {
        let (_, row) = view.pixel(k as f64 * GRID_M, view.center[1]);
        canvas.hline(row.floor() as i64, colour::GRID);
    }
    for k in first(view.center[1])..=last(view.center[1]) {
        let (col, _) = view.pixel(view.center[0], k as f64 * GRID_M);
        canvas.vline(col.floor() as i64, colour::GRID);
    }
}

fn draw_points(canvas: &mut Canvas, view: &BevView, points: &PointCloud) {
    let levels = f64::from(colour::POINT_LEVELS);
    for p in &points.points {
        let (col, row) = view.pixel(f64::from(p[0]), f64::from(p[1]));
        let dz = (f64::from(p[2]) - view.center[2] + HEIGHT_BAND_M) / (2.0 * HEIGHT_BAND_M);
        let level = (dz * levels).floor().clamp(0.0, levels - 1.0) as u8;
        canvas.set(
            col.floor() as i64,
            row.floor() as i64,
            colour::POINTS + level,
        );
    }
}

/// The box's footprint and a tick from its centre to its front edge (the heading).
fn draw_box(canvas: &mut Canvas, view: &BevView, b: &Box3, colour: u8, thickness: i64) {
    let corners = b.bev_corners().map(|[x, y]| view.pixel(x, y));
    for i in 0..4 {
        canvas.line(corners[i], corners[(i + 1) % 4], colour, thickness);
    }
    let front = b.to_world([0.5 * b.l, 0.0, 0.0]);
    canvas.line(
        view.pixel(b.x, b.y),
        view.pixel(front[0], front[1]),
        colour,
        thickness,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_land_where_the_view_puts_them_and_candidates_take_their_score_colour() {
        let target = Box3::new([10.0, 5.0, -1.0], [4.0, 2.0, 1.5], 0.0);
        let view = BevView::around(&target, 20.0, 200);
        // 0.1 m per pixel: the front edge (x = 12) is row 80, the left edge (y = 6) column 90.
        let behind = Box3::new([7.0, 5.0, -1.0], [1.0, 1.0, 1.0], 0.0);
        let candidates = [(behind, -3.0), (target.offset(0.0, -3.0, 0.0, 0.0), 5.0)];
        let points = PointCloud::new(vec![[11.0, 4.5, -1.0, 0.0]]);
        let scene = BevScene {
            points: Some(&points),
            ground_truth: Some(&target),
            predictions: &[],
            candidates: &candidates,
        };
        let c = draw_bev(&view, &scene);
        assert_eq!(c.get(100, 80), Some(colour::GROUND_TRUTH));
        assert_eq!(c.get(90, 100), Some(colour::GROUND_TRUTH));
        // The worst candidate (behind the target, front edge at x = 7.5 → row 125) takes the
        // first candidate colour, the best one (3 m to the right) the last.
        assert_eq!(c.get(100, 125), Some(colour::CANDIDATES));
        assert_eq!(
            c.get(130, 80),
            Some(colour::CANDIDATES + colour::CANDIDATE_LEVELS - 1)
        );
        assert_eq!(
            c.get(105, 90),
            Some(colour::POINTS + colour::POINT_LEVELS / 2)
        );
        assert_eq!(c.count(colour::PREDICTION..colour::PREDICTION + 1), 0);
    }
}
