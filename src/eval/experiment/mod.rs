//! `bevtrack experiment`: the seed paper's experiments (BMVC 2019, Tables 1–3 and Fig. 4) as
//! one resumable job that writes `REPORT.md` and SVG charts.
//!
//! Every table cell is one evaluation run ([`RunSpec`]) over the same tracklets. A run's result
//! is saved in `OUT/runs/<class>/<id>/result.json` as soon as it finishes and reused by a later
//! invocation with the same settings, so an interrupted job continues where it stopped and the
//! report can be re-rendered without tracking anything. "3D Siamese" is the tracker's own choice;
//! "best proposal" is, in the same run, the candidate closest to the ground truth on each frame
//! (what a perfect scorer would pick), which separates proposal quality from selection.
//!
//! - [`plan`](mod@plan): the runs of each table and the order they are computed in;
//! - [`store`]: saved results and timings, and the fingerprints that decide their reuse;
//! - [`run`]: the job's context and its execution;
//! - [`report`]: `REPORT.md` and the charts.

pub mod plan;
pub mod report;
pub mod run;
pub mod store;
#[cfg(test)]
mod testing;

pub use plan::{
    AGGREGATION_CANDIDATES, AGGREGATIONS, MAIN_CLASSES, ModelVariant, RunSpec, SWEEP_CANDIDATES,
    ablation_runs, aggregation_runs, chamfer_runs, main_table_runs, plan, subset, sweep_runs,
};
pub use report::write_report;
pub use run::{ClassSubset, ExperimentContext, Inputs, execute};
pub use store::{GraphShas, LatencyBreakdown, LatencyStats, RunResult, settings_fingerprint};
