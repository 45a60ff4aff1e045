//! A track as data: everything one tracklet carries from frame to frame besides the networks
//! and the settings. The step ([`TrackerState::step`]) is a function of this state, a frame and
//! the parts a caller lends, so a serving session holds only a `TrackerState`, and a snapshot
//! of it (`snapshot`) lets another process continue the track exactly.

use rand_chacha::ChaCha8Rng;

use super::model::ModelAggregator;
use super::sampling::Offset;
use super::watch::LostWatch;
use super::{TrackState, TrackerOptions};
use crate::error::Error;
use crate::geometry::{Box3, PointCloud};

/// What a proposal generator keeps between the frames of a tracklet. The generator objects
/// are working memory: a step loads this into its generator first and saves it back after.
#[derive(Debug, Clone, Default, PartialEq)]
pub enum GeneratorState {
    /// Generators that keep nothing (the exhaustive grid, the learned RPN).
    #[default]
    Stateless,
    Kalman(KalmanState),
    Particle(ParticleState),
}

impl GeneratorState {
    /// Which generator keeps a state like this one.
    pub fn kind(&self) -> &'static str {
        match self {
            GeneratorState::Stateless => "a stateless generator",
            GeneratorState::Kalman(_) => "the kalman sampler",
            GeneratorState::Particle(_) => "the particle filter",
        }
    }

    /// The error of generator `name` handed this state.
    pub fn mismatch(&self, name: &str) -> Error {
        Error::Tracker(format!(
            "generator {name} was handed the state of {}; the track was started with another search",
            self.kind()
        ))
    }
}

/// SCD3's Kalman sampler: the weighted sums of every scored offset so far, and its RNG.
#[derive(Debug, Clone, PartialEq)]
pub struct KalmanState {
    pub sum_w: f64,
    pub sum_wx: [f64; 3],
    pub sum_wxx: [[f64; 3]; 3],
    pub samples: u64,
    pub rng: ChaCha8Rng,
}

impl Default for KalmanState {
    fn default() -> Self {
        KalmanState {
            sum_w: 0.0,
            sum_wx: [0.0; 3],
            sum_wxx: [[0.0; 3]; 3],
            samples: 0,
            rng: rand::SeedableRng::seed_from_u64(0),
        }
    }
}

/// The particle filter's last particles (offsets from the reference), their weights, its RNG.
#[derive(Debug, Clone, PartialEq)]
pub struct ParticleState {
    pub particles: Vec<Offset>,
    pub weights: Vec<f64>,
    pub rng: ChaCha8Rng,
}

impl Default for ParticleState {
    fn default() -> Self {
        ParticleState {
            particles: Vec::new(),
            weights: Vec::new(),
            rng: rand::SeedableRng::seed_from_u64(0),
        }
    }
}

/// One tracklet between two frames.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerState {
    /// The track's own settings: the generator, candidate count, aggregation and scorer.
    pub options: TrackerOptions,
    pub last_box: Box3,
    /// Draws the point resampling; the generator has its own ([`GeneratorState`]).
    pub rng: ChaCha8Rng,
    pub model: ModelAggregator,
    pub generator: GeneratorState,
    /// Confidence and state history; None when the track is not judged.
    pub watch: Option<LostWatch>,
}

impl TrackerState {
    /// The accumulated model point cloud, in the object's canonical frame.
    pub fn model(&self) -> &PointCloud {
        self.model.model()
    }

    /// The track's state after its last step (TRACKING when it is not judged).
    pub fn track_state(&self) -> TrackState {
        self.watch
            .as_ref()
            .map_or(TrackState::Tracking, LostWatch::state)
    }
}
