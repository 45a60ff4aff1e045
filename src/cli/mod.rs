//! The `bevtrack` command line: one module per subcommand, each a thin layer over the library.

pub mod bench;
mod bench_attack;
mod bench_failover;
pub mod calibrate;
pub mod common;
pub mod eval;
pub mod experiment;
pub mod render;
pub mod serve;
pub mod simulate;
pub mod track;

use std::path::PathBuf;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "bevtrack",
    version,
    about = "3D single-object tracking in LIDAR with Bird Eye View proposals"
)]
pub struct Cli {
    /// Configuration file (default: the embedded configs/bevtrack.toml).
    #[arg(long, global = true, env = "BEVTRACK_CONFIG")]
    pub config: Option<PathBuf>,
    /// Log format.
    #[arg(
        long,
        global = true,
        default_value = "text",
        env = "BEVTRACK_LOG_FORMAT"
    )]
    pub log_format: LogFormat,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum LogFormat {
    Text,
    Json,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Write a simulated KITTI tracking data set, or print a data set's sensor statistics.
    Simulate(simulate::Args),
    /// One-pass evaluation (Success/Precision) of a tracker on a KITTI-format data set.
    Eval(eval::Args),
    /// Fit the per-frame confidence of a class's tracker on a split (the validation split) and
    /// write the calibration its tracks are judged by (docs/lost.md).
    Calibrate(calibrate::Args),
    /// The seed paper's experiments (tables 1–3, Fig. 4) as one resumable job: REPORT.md and
    /// charts, every finished run kept for the next job.
    Experiment(experiment::Args),
    /// Throughput benchmarks that print figures.
    Bench(bench::Args),
    /// The tracking service: gRPC streaming sessions and HTTP (REST, health, metrics).
    Serve(serve::Args),
    /// Track one object through a folder of your own scans (.bin, .pcd, .ply) from its box on
    /// the first one.
    Track(track::Args),
    /// Pictures of an evaluation's tracklets: bird's-eye-view PNG frames, an animated GIF and
    /// a Foxglove MCAP recording per tracklet.
    Render(render::Args),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    let config = crate::config::Config::load(cli.config.as_deref())?;
    match cli.command {
        Command::Simulate(args) => simulate::run(args, &config),
        Command::Eval(args) => eval::run(args, &config),
        Command::Calibrate(args) => calibrate::run(args, &config),
        Command::Experiment(args) => experiment::run(args, &config),
        Command::Bench(args) => bench::run(args, &config),
        Command::Serve(args) => serve::run(args, &config),
        Command::Track(args) => track::run(args, &config),
        Command::Render(args) => render::run(args, &config),
    }
}
