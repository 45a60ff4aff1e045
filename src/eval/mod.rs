//! One-pass evaluation of a single-object tracker on a KITTI-format data set, reproducing the
//! published protocol (docs/protocol.md#one-pass-evaluation): every tracklet of a split tracked once from
//! its ground-truth first frame to its last annotated frame, per-frame 3D IoU (boxes spanning
//! `[c − h, c]`) and centre distance pooled over all frames of all tracklets (first frames
//! included), Success/Precision as numpy computes them.
//!
//! Three separate steps, so a remote client that computes the same records writes the same
//! files: [`runner`] (tracklets → [`FrameRecord`]s), [`summary`] (records → [`Summary`]),
//! [`report`] (records + summary → files).
//!
//! # Output folder
//! - `frames.jsonl`: one [`FrameRecord`] per line, sorted by (class, scene, track_id, frame):
//!   `scene`, `track_id`, `class`, `frame`, `gt` and `pred` as `[x, y, z, l, w, h, yaw]`
//!   (velodyne), `iou3d`, `distance`, `score` (null on first and failed frames), `candidates`,
//!   `latency_ms` (`start` on the first frame, `step` after), `best_proposal` {`box`, `iou3d`,
//!   `distance`} (only with `--best-proposal`), `num_points`, `occluded`, `range`, `error`
//!   (null unless the tracker failed on the frame; `pred` is then the last good box),
//!   `top_candidates` [{`box`, `score`}], best first (only with `--top-candidates` or
//!   `--render-worst`).
//! - `summary.json`: [`Summary`]: `classes` {name → `success`, `precision`, `frames`,
//!   `tracklets`, `failed_frames`, `fps`, `best_proposal` {`success`, `precision`} (when
//!   requested), `success_curve`, `precision_curve` (21 values), `by_distance`, `by_points`,
//!   `by_occlusion` (arrays of {`bucket`, `frames`, `success`, `precision`})}, `fps`, `command`,
//!   `data_fingerprint`, `config` {`split`, `class`, `search`, `candidates`, `aggregation`,
//!   `oracle`, `seed`, `apply_rect`, `best_proposal`}. Scores of empty sets are null.
//! - `summary.md`: the table of classes and the difficulty breakdowns.
//! - `success.svg`, `precision.svg`: the curves, one line per class, AUC in the legend.
//! - `renders/` (only with `--render-worst N`): [`render`]'s pictures of the N worst
//!   tracklets, linked from `summary.md`.

pub mod calibrate;
pub mod experiment;
pub mod lost;
pub mod markdown;
pub mod metrics;
pub mod plot;
pub mod record;
pub mod render;
pub mod report;
pub mod runner;
pub mod summary;
pub mod targets;

pub use record::{BestProposal, FrameRecord, ScoredBox};
pub use runner::{PointSource, RunOptions, run_tracklets, tracklet_seed};
pub use summary::{EvalConfig, LostRunConfig, RunInfo, Summary, summarise};
