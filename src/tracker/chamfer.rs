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
/// `tests/tracker/speed.rs`).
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
    model_len: usize,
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
            model_len: 0,
            col_min: Vec::new(),
        }
    }

    fn load_model(&mut self, model: &PointCloud) {
        // Padded to whole lanes with points far away (never anyone's nearest neighbour); the
        // padding's column minima are never read.
        let padded = model.len().div_ceil(LANES) * LANES;
        let pad = |c: usize| {
            let mut v: Vec<f32> = model.points.iter().map(|p| p[c]).collect();
            v.resize(padded, FAR);
            v
        };
        self.mx = pad(0);
        self.my = pad(1);
        self.mz = pad(2);
        self.model_len = model.len();
    }

    /// Symmetric Chamfer distance of `candidate` to the loaded model (both non-empty).
    fn chamfer_to_model(&mut self, candidate: &PointCloud) -> f64 {
        let padded = self.mx.len();
        self.col_min.clear();
        self.col_min.resize(padded, f32::INFINITY);
        let mut row_sum = 0.0f64;
        // Whole lanes by construction (load_model pads), so the remainders are empty.
        let (xs, _) = self.mx.as_chunks::<LANES>();
        let (ys, _) = self.my.as_chunks::<LANES>();
        let (zs, _) = self.mz.as_chunks::<LANES>();
        let (cols, _) = self.col_min.as_chunks_mut::<LANES>();
        for p in &candidate.points {
            // Coordinates in locals: the compiler cannot prove the column stores leave them alone.
            let (px, py, pz) = (p[0], p[1], p[2]);
            // Per-lane running minima: independent lanes let the compiler vectorise the sweep,
            // which a single scalar minimum (a sequential reduction) would prevent.
            let mut best = [f32::INFINITY; LANES];
            for (((x, y), z), col) in xs.iter().zip(ys).zip(zs).zip(cols.iter_mut()) {
                let d = lane_sq_distances(px, py, pz, x, y, z);
                for k in 0..LANES {
                    best[k] = if d[k] < best[k] { d[k] } else { best[k] };
                    col[k] = if d[k] < col[k] { d[k] } else { col[k] };
                }
            }
            let nearest = best.iter().fold(f32::INFINITY, |a, &b| a.min(b));
            row_sum += (nearest as f64).sqrt();
        }
        let col_sum: f64 = self.col_min[..self.model_len]
            .iter()
            .map(|&d| (d as f64).sqrt())
            .sum();
        row_sum / candidate.len() as f64 + col_sum / self.model_len as f64
    }
}

/// Squared distances from one point to a lane of model points, one coordinate at a time (each
/// line a single vector operation; written per coordinate because the compiler otherwise
/// vectorises across x, y, z instead of across lanes).
#[inline(always)]
fn lane_sq_distances(
    px: f32,
    py: f32,
    pz: f32,
    x: &[f32; LANES],
    y: &[f32; LANES],
    z: &[f32; LANES],
) -> [f32; LANES] {
    let dx: [f32; LANES] = std::array::from_fn(|k| px - x[k]);
    let dy: [f32; LANES] = std::array::from_fn(|k| py - y[k]);
    let dz: [f32; LANES] = std::array::from_fn(|k| pz - z[k]);
    std::array::from_fn(|k| dx[k] * dx[k] + dy[k] * dy[k] + dz[k] * dz[k])
}

/// Lanes of the brute-force sweep (two SSE or one AVX register of f32).
const LANES: usize = 8;
/// Padding coordinate: squared distances to it (~3e12) stay finite and lose every comparison.
const FAR: f32 = 1e6;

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
        model_len: 0,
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
