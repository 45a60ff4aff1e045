//! The single-object tracking step: "previous box + model point cloud + frame → candidates →
//! scores → new box + updated model", with pluggable proposal generators and candidate scorers.
//!
//! The interfaces here are what the evaluator (and later the service and the learned tracker)
//! program against; their implementations live in the submodules.

use crate::geometry::{Box3, PointCloud};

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

/// Produces the candidate boxes of one frame.
pub trait ProposalGenerator: Send {
    fn name(&self) -> &str;
    /// Starts a new tracklet whose first (ground-truth) box is `first`.
    fn reset(&mut self, first: &Box3);
    fn propose(&mut self, ctx: &ProposalContext<'_>) -> crate::Result<Vec<Box3>>;
    /// Feedback after scoring, for samplers that refit on scores (SC3D's Kalman sampler, the
    /// particle filter). `candidates[i]` was scored `scores[i]` (higher is better).
    fn observe(&mut self, _reference: &Box3, _candidates: &[Box3], _scores: &[f32]) {}
}

/// Scores candidate shapes against the model shape; higher is more similar.
pub trait CandidateScorer: Send {
    fn name(&self) -> &str;
    /// `candidates[i]` holds the points cropped around candidate i, in that candidate's canonical
    /// frame and resampled to the configured point count; `model` is in the object's canonical
    /// frame.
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
}
