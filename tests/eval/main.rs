//! The evaluator: protocol metrics, the runner, summaries and files, and `bevtrack eval` (and
//! the simulate → eval main job) through the real binary.

mod cli_main_job;
mod end_to_end;
mod metrics;
mod real_labels;
mod render;
mod runner;
mod summary;
