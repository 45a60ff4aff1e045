//! One-pass evaluation of a single-object tracker on a KITTI-format data set, reproducing the
//! published protocol (shared/docs/sot-protocol.md): every tracklet of a split tracked once from
//! its ground-truth first frame, per-frame 3D IoU and centre distance pooled over all frames of
//! all tracklets, Success/Precision AUCs.
//!
//! Three separate steps, so a remote client that computes the same records writes the same
//! files: [`runner`] (tracklets → [`FrameRecord`]s), [`summary`] (records → [`Summary`]),
//! [`report`] (records + summary → files).

pub mod metrics;
pub mod plot;
pub mod record;
pub mod report;
pub mod runner;
pub mod summary;

pub use record::{BestProposal, FrameRecord};
pub use runner::{PointSource, RunOptions, run_tracklets, tracklet_seed};
pub use summary::{EvalConfig, RunInfo, Summary, summarise};
