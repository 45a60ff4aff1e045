//! SC3D's exhaustive search: a fixed grid of offsets around the reference box.

use super::sampling::{Offset, apply_offset};
use super::{ProposalContext, ProposalGenerator, Proposals, TrackerConfig};
use crate::geometry::Box3;

/// The 7 × 7 × 3 grid of SC3D (x, y ∈ [−3, 3] m in 1 m steps in the reference box's frame,
/// yaw ∈ {−10°, 0°, +10°}: 147 candidates).
///
/// For another candidate count C the grid keeps the same extent and the native proportions: with
/// s = (C / C₀)^(1/3) (C₀ = 147), n_yaw = max(1, round(3·s)) and n_xy = max(1, round(√(C / n_yaw))),
/// so it returns n_xy² · n_yaw ≈ C candidates (C = 16 → 4 × 4 × 1 = 16; C = 64 → 6 × 6 × 2 = 72),
/// evenly spaced from −extent to +extent (a single step sits at 0).
///
/// Candidates are ordered by distance from the reference (BEV distance, then |yaw|), so the
/// reference itself comes first whenever it is on the grid: a tie in scores (e.g. every candidate
/// empty) keeps the box where it was instead of jumping to a grid corner.
pub struct ExhaustiveGrid {
    xy_half_extent: f64,
    xy_steps: usize,
    yaw_half_extent_deg: f64,
    yaw_steps: usize,
}

impl ExhaustiveGrid {
    pub fn new(config: &TrackerConfig) -> Self {
        ExhaustiveGrid {
            xy_half_extent: config.grid_xy_half_extent_m,
            xy_steps: config.grid_xy_steps.max(1),
            yaw_half_extent_deg: config.grid_yaw_half_extent_deg,
            yaw_steps: config.grid_yaw_steps.max(1),
        }
    }

    /// (n_xy, n_yaw) of the grid used for `count` candidates.
    pub fn dimensions(&self, count: usize) -> (usize, usize) {
        let native = self.xy_steps * self.xy_steps * self.yaw_steps;
        if count == native {
            return (self.xy_steps, self.yaw_steps);
        }
        let s = (count.max(1) as f64 / native as f64).cbrt();
        let n_yaw = ((self.yaw_steps as f64 * s).round() as usize).max(1);
        let n_xy = ((count as f64 / n_yaw as f64).sqrt().round() as usize).max(1);
        (n_xy, n_yaw)
    }

    /// The grid's offsets for `count` candidates, nearest to the reference first.
    pub fn offsets(&self, count: usize) -> Vec<Offset> {
        let (n_xy, n_yaw) = self.dimensions(count);
        let xs = linspace(self.xy_half_extent, n_xy);
        let yaws = linspace(self.yaw_half_extent_deg, n_yaw);
        let mut out = Vec::with_capacity(n_xy * n_xy * n_yaw);
        for &dx in &xs {
            for &dy in &xs {
                for &dyaw in &yaws {
                    out.push([dx, dy, dyaw]);
                }
            }
        }
        // Stable sort: equal keys keep the x-major, y, yaw order.
        out.sort_by(|a, b| {
            let ka = (a[0] * a[0] + a[1] * a[1], a[2].abs());
            let kb = (b[0] * b[0] + b[1] * b[1], b[2].abs());
            ka.partial_cmp(&kb).unwrap_or(std::cmp::Ordering::Equal)
        });
        out
    }
}

/// `n` evenly spaced values over [−half, half]; one value is 0.
fn linspace(half: f64, n: usize) -> Vec<f64> {
    if n <= 1 {
        return vec![0.0];
    }
    (0..n)
        .map(|i| -half + 2.0 * half * i as f64 / (n - 1) as f64)
        .collect()
}

impl ProposalGenerator for ExhaustiveGrid {
    fn name(&self) -> &str {
        "exhaustive"
    }

    fn reset(&mut self, _first: &Box3) {}

    fn propose(&mut self, ctx: &ProposalContext<'_>) -> crate::Result<Proposals> {
        Ok(Proposals::unscored(
            self.offsets(ctx.count)
                .iter()
                .map(|o| apply_offset(ctx.reference, o))
                .collect(),
        ))
    }
}
