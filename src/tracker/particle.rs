//! A particle filter over the frame-to-frame offset, SC3D's `ParticleFiltering` search space with
//! systematic resampling.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::sampling::{
    Offset, apply_offset, cholesky3, diagonal, offset_of, sample_gaussian3, score_weights,
};
use super::state::{GeneratorState, ParticleState};
use super::{ProposalContext, ProposalGenerator, Proposals, TrackerConfig};
use crate::geometry::Box3;

/// Particles are offsets (dx m, dy m, dyaw deg) from the reference box, as in SC3D: each frame's
/// scored candidates become the particles, so the next frame samples around "the motion that
/// matched last frame" applied to the new reference (a constant-velocity prior, not a re-expression
/// of absolute poses).
///
/// - First frame of a tracklet: C draws from N(0, diag(`particle_initial_variance`)) (SC3D: 3 ×
///   (1 m², 1 m², 10 deg²)).
/// - Later frames: C indices by systematic resampling of the last frame's particles with weights
///   [`score_weights`] (min-max, power `particle_weight_power` = 4 to concentrate on the best,
///   floor `score_weight_floor`), each moved by motion noise N(0, diag(`particle_noise_variance`))
///   (SC3D's bnd: 1 m², 1 m², 10 deg²).
///
/// `propose` only draws; the particle set changes in `observe`, so a frame whose scoring failed
/// leaves the filter as it was.
pub struct ParticleFilter {
    initial_variance: [f64; 3],
    noise_variance: [f64; 3],
    weight_power: f64,
    weight_floor: f64,
    state: ParticleState,
}

impl ParticleFilter {
    pub fn new(config: &TrackerConfig) -> Self {
        ParticleFilter {
            initial_variance: config.particle_initial_variance,
            noise_variance: config.particle_noise_variance,
            weight_power: config.particle_weight_power,
            weight_floor: config.score_weight_floor,
            state: ParticleState::default(),
        }
    }

    /// The current particles and their (unnormalised) weights.
    pub fn particles(&self) -> (&[Offset], &[f64]) {
        (&self.state.particles, &self.state.weights)
    }
}

/// `count` indices drawn by systematic resampling: one uniform u ∈ [0, 1/count), then the points
/// u + k/count walked along the normalised cumulative weights. Index i appears ⌊count·wᵢ⌋ or
/// ⌈count·wᵢ⌉ times. Empty or all-zero weights give no indices.
pub fn systematic_resample(weights: &[f64], count: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
    let total: f64 = weights.iter().sum();
    if weights.is_empty() || count == 0 || total.is_nan() || total <= 0.0 {
        return Vec::new();
    }
    let step = total / count as f64;
    let mut u = rng.random::<f64>() * step;
    let mut out = Vec::with_capacity(count);
    let mut i = 0;
    let mut cumulative = weights[0];
    for _ in 0..count {
        while u >= cumulative && i + 1 < weights.len() {
            i += 1;
            cumulative += weights[i];
        }
        out.push(i);
        u += step;
    }
    out
}

impl ProposalGenerator for ParticleFilter {
    fn name(&self) -> &str {
        "particle"
    }

    fn reseed(&mut self, seed: u64) {
        self.state.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    fn reset(&mut self, _first: &Box3) {
        self.state.particles.clear();
        self.state.weights.clear();
    }

    fn save(&self) -> GeneratorState {
        GeneratorState::Particle(self.state.clone())
    }

    fn load(&mut self, state: &GeneratorState) -> crate::Result<()> {
        match state {
            GeneratorState::Particle(p) => {
                self.state = p.clone();
                Ok(())
            }
            other => Err(other.mismatch(self.name())),
        }
    }

    fn propose(&mut self, ctx: &ProposalContext<'_>) -> crate::Result<Proposals> {
        let indices = systematic_resample(&self.state.weights, ctx.count, &mut self.state.rng);
        let offsets: Vec<Offset> = if indices.is_empty() {
            let chol = cholesky3(&diagonal(&self.initial_variance));
            (0..ctx.count)
                .map(|_| sample_gaussian3(&[0.0; 3], &chol, &mut self.state.rng))
                .collect()
        } else {
            let chol = cholesky3(&diagonal(&self.noise_variance));
            indices
                .iter()
                .map(|&i| sample_gaussian3(&self.state.particles[i], &chol, &mut self.state.rng))
                .collect()
        };
        Ok(Proposals::unscored(
            offsets
                .iter()
                .map(|o| apply_offset(ctx.reference, o))
                .collect(),
        ))
    }

    fn observe(&mut self, reference: &Box3, candidates: &[Box3], scores: &[f32]) {
        self.state.particles = candidates.iter().map(|c| offset_of(reference, c)).collect();
        self.state.weights = score_weights(scores, self.weight_power, self.weight_floor);
    }
}
