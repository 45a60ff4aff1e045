//! SC3D's "Kalman" search space, which is not a Kalman filter.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::sampling::{
    Offset, apply_offset, cholesky3, diagonal, offset_of, sample_gaussian3, score_weights,
};
use super::state::{GeneratorState, KalmanState};
use super::{ProposalContext, ProposalGenerator, Proposals, TrackerConfig};
use crate::geometry::Box3;

/// SC3D's `KalmanFiltering` search space, modelled on its behaviour (docs/protocol.md#kalman-sampler):
///
/// - Before any observation the offsets (dx m, dy m, dyaw deg) are drawn from
///   N(0, diag(`kalman_initial_variance`)) = N(0, diag(1 m², 1 m², 10 deg²)).
/// - After each frame **every** sampled offset of the tracklet so far is kept with its weight, and
///   the mean and covariance are refitted as the weighted mean and the weighted (ddof = 0)
///   covariance of all of them; the initial diagonal is not a prior, it is only the first frame's
///   distribution. There is no prediction step and no measurement model.
/// - Offsets are relative to each frame's reference box (the previous result), so the fitted mean
///   acts as a slowly adapting average frame-to-frame motion.
/// - Weights: see [`score_weights`] (per-frame min-max, power `kalman_weight_power` = 1, floor
///   `score_weight_floor` = 1e-5 as SC3D's clip). Min-max rather than softmax because the
///   weights then do not depend on the scorer's scale.
///
/// Keeping every sample would grow without bound over a long tracklet, but the fit only needs the
/// weighted sums Σw, Σw·x and Σw·x·xᵀ, which give exactly the same mean and covariance.
pub struct KalmanSampler {
    initial_variance: [f64; 3],
    weight_power: f64,
    weight_floor: f64,
    state: KalmanState,
}

impl KalmanSampler {
    pub fn new(config: &TrackerConfig) -> Self {
        KalmanSampler {
            initial_variance: config.kalman_initial_variance,
            weight_power: config.kalman_weight_power,
            weight_floor: config.score_weight_floor,
            state: KalmanState::default(),
        }
    }

    /// Offsets observed so far in this tracklet.
    pub fn sample_count(&self) -> usize {
        self.state.samples as usize
    }

    /// The current sampling mean (dx m, dy m, dyaw deg).
    pub fn mean(&self) -> Offset {
        if self.state.samples == 0 || self.state.sum_w <= 0.0 {
            return [0.0; 3];
        }
        self.state.sum_wx.map(|v| v / self.state.sum_w)
    }

    /// The current sampling covariance (m², m², deg²).
    #[allow(clippy::needless_range_loop)] // matrix indices read clearer than iterator chains
    pub fn covariance(&self) -> [[f64; 3]; 3] {
        if self.state.samples == 0 || self.state.sum_w <= 0.0 {
            return diagonal(&self.initial_variance);
        }
        let m = self.mean();
        let mut c = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                c[i][j] = self.state.sum_wxx[i][j] / self.state.sum_w - m[i] * m[j];
            }
        }
        // Symmetrise away rounding so the Cholesky sees a symmetric matrix.
        for i in 0..3 {
            for j in 0..i {
                let v = 0.5 * (c[i][j] + c[j][i]);
                c[i][j] = v;
                c[j][i] = v;
            }
        }
        c
    }

    /// Adds weighted offsets to the accumulated fit (what `observe` does with scores).
    pub fn add_weighted(&mut self, offsets: &[Offset], weights: &[f64]) {
        for (x, &w) in offsets.iter().zip(weights) {
            self.state.sum_w += w;
            for i in 0..3 {
                self.state.sum_wx[i] += w * x[i];
                for j in 0..3 {
                    self.state.sum_wxx[i][j] += w * x[i] * x[j];
                }
            }
            self.state.samples += 1;
        }
    }
}

impl ProposalGenerator for KalmanSampler {
    fn name(&self) -> &str {
        "kalman"
    }

    fn reseed(&mut self, seed: u64) {
        self.state.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    fn reset(&mut self, _first: &Box3) {
        self.state = KalmanState {
            rng: self.state.rng.clone(),
            ..KalmanState::default()
        };
    }

    fn save(&self) -> GeneratorState {
        GeneratorState::Kalman(self.state.clone())
    }

    fn load(&mut self, state: &GeneratorState) -> crate::Result<()> {
        match state {
            GeneratorState::Kalman(k) => {
                self.state = k.clone();
                Ok(())
            }
            other => Err(other.mismatch(self.name())),
        }
    }

    fn propose(&mut self, ctx: &ProposalContext<'_>) -> crate::Result<Proposals> {
        let mean = self.mean();
        let chol = cholesky3(&self.covariance());
        Ok(Proposals::unscored(
            (0..ctx.count)
                .map(|_| {
                    apply_offset(
                        ctx.reference,
                        &sample_gaussian3(&mean, &chol, &mut self.state.rng),
                    )
                })
                .collect(),
        ))
    }

    fn observe(&mut self, reference: &Box3, candidates: &[Box3], scores: &[f32]) {
        let offsets: Vec<Offset> = candidates.iter().map(|c| offset_of(reference, c)).collect();
        let weights = score_weights(scores, self.weight_power, self.weight_floor);
        self.add_weighted(&offsets, &weights);
    }
}
