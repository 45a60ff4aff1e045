//! The single-object tracking step: "previous box + model point cloud + frame → candidates →
//! scores → new box + updated model", with pluggable proposal generators and candidate scorers.
//!
//! The interfaces here are what the evaluator (and later the service and the learned tracker)
//! program against; their implementations live in the submodules:
//!
//! - [`SingleObjectTracker`] (`single`): the step itself, generic over the two traits below.
//! - Proposal generators: [`ExhaustiveGrid`] (SC3D's 7 × 7 × 3 grid), [`KalmanSampler`] (SC3D's
//!   "Kalman" search space), [`ParticleFilter`].
//! - [`ChamferScorer`]: the non-learned candidate scorer.
//! - [`ModelAggregator`]: the model point cloud under an [`Aggregation`] policy.
//! - `shape`: crops in the canonical box frame and resampling ([`candidate_shape`]).
//! - [`confidence`], `lost`, `reacquire`, `watch`: the per-step confidence, the TRACKING /
//!   LOST / REACQUIRED state machine, the widened search of a lost track ([`LostWatch`]).
//! - [`TrackerState`] (`state`): a track as data, and [`snapshot`]: its encoding.
//! - [`synthetic`]: synthetic moving-object scenes for tests and speed measurements.

mod chamfer;
pub mod confidence;
mod config;
mod grid;
mod kalman;
mod lost;
mod model;
mod particle;
mod reacquire;
mod sampling;
mod shape;
mod single;
pub mod snapshot;
mod state;
pub mod synthetic;
mod watch;

pub use chamfer::{ChamferScorer, chamfer_distance};
pub use confidence::{Calibration, FEATURE_NAMES, Features};
pub use config::TrackerConfig;
pub use grid::ExhaustiveGrid;
pub use kalman::KalmanSampler;
pub use lost::{LostConfig, LostMonitor, TrackState};
pub use model::ModelAggregator;
pub use particle::{ParticleFilter, systematic_resample};
pub use reacquire::{ReacquireMode, tile_references, widened_choice};
pub use sampling::{Offset, apply_offset, offset_of, score_weights};
pub use shape::{
    SearchRegion, candidate_shape, candidate_shape_with, crop_canonical, prefilter, resample_points,
};
pub use single::{
    Parts, SingleObjectTracker, classical_generator, classical_scorer, models_missing,
    validate_settings,
};
pub use state::{GeneratorState, KalmanState, ParticleState, TrackerState};
pub use watch::{LostPlan, LostSetup, LostWatch, Verdict};

use serde::{Deserialize, Serialize};

use crate::geometry::{Box3, PointCloud};

/// A clap value's command-line spelling (`kalman`, `first-and-previous`, ...): how settings are
/// written in reports, summaries, snapshots and requests to a server.
pub fn cli_name<T: clap::ValueEnum>(v: &T) -> String {
    v.to_possible_value()
        .map(|p| p.get_name().to_string())
        .unwrap_or_default()
}

/// Which proposal generator a [`SingleObjectTracker`] searches with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SearchKind {
    /// SC3D's exhaustive 7 × 7 × 3 grid around the reference box.
    Exhaustive,
    /// SC3D's "Kalman" sampler (a Gaussian refitted on all scored offsets of the tracklet).
    Kalman,
    /// A particle filter over the frame-to-frame offset.
    Particle,
    /// The learned BEV Siamese RPN's top-C anchors (needs a model directory).
    Rpn,
}

/// Which candidate scorer a [`SingleObjectTracker`] scores with.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, clap::ValueEnum, Serialize, Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum ScorerKind {
    /// Chamfer distance between candidate and model shapes (no network).
    #[default]
    Chamfer,
    /// The learned 3D Siamese PointNet's cosine similarity (needs a model directory).
    Siamese,
}

/// How the model point cloud is accumulated over a tracklet (see [`ModelAggregator`]).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, clap::ValueEnum, Serialize, Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Aggregation {
    /// The latest result's points only.
    Previous,
    /// The first (ground-truth) frame's points only.
    First,
    /// First frame's and latest result's points (P2B/Open3DSOT).
    FirstAndPrevious,
    /// Every result's points, capped at `model_max_points` (SC3D's default).
    #[default]
    All,
}

/// The per-run choices of a tracker (the numbers live in [`TrackerConfig`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct TrackerOptions {
    pub search: SearchKind,
    /// Candidates per frame (C); the exhaustive grid returns about C (see [`ExhaustiveGrid`]).
    pub candidates: usize,
    pub aggregation: Aggregation,
    #[serde(default)]
    pub scorer: ScorerKind,
}

impl SearchKind {
    /// Whether this generator is a learned network (built by the composition layer).
    pub fn is_learned(self) -> bool {
        self == SearchKind::Rpn
    }
}

impl ScorerKind {
    /// Whether this scorer is a learned network (built by the composition layer).
    pub fn is_learned(self) -> bool {
        self == ScorerKind::Siamese
    }
}

impl TrackerOptions {
    /// Whether a tracker of these options needs the learned model set.
    pub fn needs_models(&self) -> bool {
        self.search.is_learned() || self.scorer.is_learned()
    }
}

/// What a proposal generator may look at when it proposes candidates for one frame.
pub struct ProposalContext<'a> {
    /// The box the search is centred on: the previous result, or the current ground truth in
    /// SC3D's oracle setting.
    pub reference: &'a Box3,
    /// The current frame, velodyne frame (BEV-based generators rasterise it).
    pub frame: &'a PointCloud,
    /// The accumulated model shape, in the canonical frame of the object (centre at the origin,
    /// +x along the heading).
    pub model: &'a PointCloud,
    /// How many candidates to return (C).
    pub count: usize,
}

/// The candidate boxes of one frame, with the generator's own score of each where it has one
/// (the RPN's anchor probabilities, for [`TrackerConfig::proposal_score_weight`]). Built from
/// boxes alone or from (box, score) pairs, so the scores always match the boxes one to one.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Proposals {
    boxes: Vec<Box3>,
    scores: Option<Vec<f32>>,
}

impl Proposals {
    /// Candidates the generator does not rank (samplers, grids).
    pub fn unscored(boxes: Vec<Box3>) -> Self {
        Self {
            boxes,
            scores: None,
        }
    }

    /// Candidates with the generator's score of each.
    pub fn scored(pairs: impl IntoIterator<Item = (Box3, f32)>) -> Self {
        let (boxes, scores) = pairs.into_iter().unzip();
        Self {
            boxes,
            scores: Some(scores),
        }
    }

    pub fn boxes(&self) -> &[Box3] {
        &self.boxes
    }

    /// The generator's score of each box, in the boxes' order; None for an unranked generator.
    pub fn scores(&self) -> Option<&[f32]> {
        self.scores.as_deref()
    }

    pub fn into_parts(self) -> (Vec<Box3>, Option<Vec<f32>>) {
        (self.boxes, self.scores)
    }
}

/// Produces the candidate boxes of one frame.
pub trait ProposalGenerator: Send {
    fn name(&self) -> &str;
    /// Seeds the generator's random draws for the next tracklet; called by
    /// [`SingleObjectTracker::start`] before `reset`. Deterministic generators ignore it.
    fn reseed(&mut self, _seed: u64) {}
    /// Starts a new tracklet whose first (ground-truth) box is `first`.
    fn reset(&mut self, first: &Box3);
    fn propose(&mut self, ctx: &ProposalContext<'_>) -> crate::Result<Proposals>;
    /// How far from its reference one `propose` looks (m), so a widened search can tile the
    /// ground without gaps; None when it has no fixed reach (samplers).
    fn reach_m(&self) -> Option<f64> {
        None
    }
    /// Feedback after scoring, for samplers that refit on scores (SC3D's Kalman sampler, the
    /// particle filter). `candidates[i]` was scored `scores[i]` (higher is better).
    fn observe(&mut self, _reference: &Box3, _candidates: &[Box3], _scores: &[f32]) {}
    /// What the generator keeps between frames, for the track's [`TrackerState`].
    fn save(&self) -> GeneratorState {
        GeneratorState::Stateless
    }
    /// Takes up a state [`ProposalGenerator::save`] gave; refuses another generator's.
    fn load(&mut self, state: &GeneratorState) -> crate::Result<()> {
        match state {
            GeneratorState::Stateless => Ok(()),
            other => Err(other.mismatch(self.name())),
        }
    }
}

/// Scores candidate shapes against the model shape; higher is more similar.
pub trait CandidateScorer: Send {
    fn name(&self) -> &str;
    /// Points per shape this scorer wants; `None` = `TrackerConfig::shape_points`.
    fn shape_points(&self) -> Option<usize> {
        None
    }
    /// `candidates[i]` holds the points cropped around candidate i, in that candidate's canonical
    /// frame and resampled to the point count ([`CandidateScorer::shape_points`]); `model` is in
    /// the object's canonical frame, resampled to the same count. A shape with no points at all
    /// (nothing inside the crop, or an empty model) arrives **empty**, never padded; the scorer
    /// must still give it a finite score. Must return one finite score per candidate: a
    /// non-finite one fails the frame.
    fn score(&mut self, model: &PointCloud, candidates: &[PointCloud]) -> crate::Result<Vec<f32>>;
}

/// The result of one tracking step.
#[derive(Debug, Clone)]
pub struct StepOutput {
    /// The chosen box (the reference box's size, moved to the best candidate).
    pub pred: Box3,
    /// The chosen candidate's score.
    pub score: f32,
    /// Every candidate of this frame and its score, in proposal order.
    pub candidates: Vec<Box3>,
    pub scores: Vec<f32>,
    /// The calibrated probability that `pred` is on the target; None without a calibration.
    pub confidence: Option<f64>,
    /// The track's state after this step (TRACKING without a calibration).
    pub state: TrackState,
    /// The confidence's features; None when the tracker has no lost setup.
    pub features: Option<Features>,
    /// Whether this step searched wider than usual (the track was LOST).
    pub widened: bool,
}
