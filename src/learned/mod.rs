//! The learned tracker (paper §3, testing procedure) served through ONNX Runtime: the search
//! area around the previous box and the model point cloud become BEV rasters, the Siamese RPN
//! ranks its anchors (top C become the candidates), and the 3D Siamese PointNet scores each
//! candidate's shape against the model's by the cosine similarity of their embeddings.
//!
//! - [`manifest`]: the exported model directory (`manifest.json`), checked against our config.
//! - [`models`]: the three graphs, verified once ([`ModelBundle`]), sessions per tracker.
//! - [`sets`]: a models directory's sets, one per class ([`ModelSets`]).
//! - [`anchors`]: the mirror of `training/bevtrack_train/anchors.py` (layout, decoding, ranking).
//! - [`rpn`]: [`RpnProposals`], the BEV proposal generator.
//! - [`siamese`]: [`SiameseScorer`], the PointNet candidate scorer.
//! - [`timings`]: per-stage timings for benchmarks (measured by `crate::bench::latency`).
//! - [`npy`]: the little `.npy` reader of the golden vectors.

pub mod anchors;
pub mod config;
pub mod manifest;
pub mod models;
pub mod npy;
pub mod rpn;
pub mod sets;
pub mod siamese;
pub mod timings;

pub use config::{LearnedConfig, RpnConfig};
pub use manifest::{GraphEntry, Manifest};
pub use models::{
    CheckedManifest, GRAPH_NAMES, LearnedModels, ModelBundle, check_manifest, default_models_dir,
};
pub use rpn::RpnProposals;
pub use sets::ModelSets;
pub use siamese::SiameseScorer;
pub use timings::{SharedTimings, Stage, StageTimings};
