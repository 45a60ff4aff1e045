//! A non-learned scorer: symmetric Chamfer distance between candidate and model shapes.

use super::{CandidateScorer, TrackerConfig};
use crate::geometry::PointCloud;

/// Score = −(symmetric Chamfer distance in metres), higher is more similar.
///
/// Chamfer(A, B) = mean_{a∈A} min_{b∈B} ‖a − b‖ + mean_{b∈B} min_{a∈A} ‖a − b‖ on xyz (plain
/// Euclidean distances, not squared: a few clutter points then cost metres, not metres²).
/// Both shapes arrive resampled to `chamfer_points` (256) points, small enough that an exact
/// brute-force pass (one k × k distance sweep gives both directions) beats building a tree: 147
/// candidates ≈ 9.6 M squared distances per frame, a few ms on one core (see
/// `tests/tracker_speed.rs`).
///
/// An empty candidate or an empty model scores −`chamfer_empty_distance_m` (10 m), a finite value
/// below any real crop-to-crop distance, so empties rank last and never produce NaN.
pub struct ChamferScorer {
    points: usize,
    empty_distance: f64,
    // Model coordinates as separate arrays so the inner loop vectorises.
    mx: Vec<f32>,
    my: Vec<f32>,
    mz: Vec<f32>,
    col_min: Vec<f32>,
}

impl ChamferScorer {
    pub fn new(config: &TrackerConfig) -> Self {
        ChamferScorer {
            points: config.chamfer_points,
            empty_distance: config.chamfer_empty_distance_m,
            mx: Vec::new(),
            my: Vec::new(),
            mz: Vec::new(),
            col_min: Vec::new(),
        }
    }

    fn load_model(&mut self, model: &PointCloud) {
        self.mx = model.points.iter().map(|p| p[0]).collect();
        self.my = model.points.iter().map(|p| p[1]).collect();
        self.mz = model.points.iter().map(|p| p[2]).collect();
    }

    /// Symmetric Chamfer distance of `candidate` to the loaded model (both non-empty).
    fn chamfer_to_model(&mut self, candidate: &PointCloud) -> f64 {
        let m = self.mx.len();
        self.col_min.clear();
        self.col_min.resize(m, f32::INFINITY);
        let (mx, my, mz) = (&self.mx[..m], &self.my[..m], &self.mz[..m]);
        let col = &mut self.col_min[..m];
        let mut row_sum = 0.0f64;
        for p in &candidate.points {
            let mut best = f32::INFINITY;
            for j in 0..m {
                let (dx, dy, dz) = (p[0] - mx[j], p[1] - my[j], p[2] - mz[j]);
                let d = dx * dx + dy * dy + dz * dz;
                best = if d < best { d } else { best };
                col[j] = if d < col[j] { d } else { col[j] };
            }
            row_sum += (best as f64).sqrt();
        }
        let col_sum: f64 = col.iter().map(|&d| (d as f64).sqrt()).sum();
        row_sum / candidate.len() as f64 + col_sum / m as f64
    }
}

/// The Chamfer distance between two shapes, for tests and diagnostics.
pub fn chamfer_distance(a: &PointCloud, b: &PointCloud) -> Option<f64> {
    if a.is_empty() || b.is_empty() {
        return None;
    }
    let mut s = ChamferScorer {
        points: a.len(),
        empty_distance: 0.0,
        mx: Vec::new(),
        my: Vec::new(),
        mz: Vec::new(),
        col_min: Vec::new(),
    };
    s.load_model(b);
    Some(s.chamfer_to_model(a))
}

impl CandidateScorer for ChamferScorer {
    fn name(&self) -> &str {
        "chamfer"
    }

    fn shape_points(&self) -> Option<usize> {
        Some(self.points)
    }

    fn score(&mut self, model: &PointCloud, candidates: &[PointCloud]) -> crate::Result<Vec<f32>> {
        let low = -(self.empty_distance as f32);
        if model.is_empty() {
            return Ok(vec![low; candidates.len()]);
        }
        self.load_model(model);
        Ok(candidates
            .iter()
            .map(|c| {
                if c.is_empty() {
                    low
                } else {
                    -(self.chamfer_to_model(c) as f32)
                }
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chamfer_of_identical_sets_is_zero_and_shift_costs_twice_the_shift() {
        let a = PointCloud::new(vec![[0.0, 0.0, 0.0, 0.0]]);
        let b = PointCloud::new(vec![[0.3, 0.4, 0.0, 0.0]]);
        assert_eq!(chamfer_distance(&a, &a), Some(0.0));
        let d = chamfer_distance(&a, &b).unwrap();
        assert!((d - 1.0).abs() < 1e-6, "{d}");
        assert_eq!(chamfer_distance(&a, &PointCloud::default()), None);
    }
}
