//! `bevtrack bench …`: throughput figures printed to stdout (never asserted by tests — speed
//! targets are read off these numbers).

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use std::path::PathBuf;

use anyhow::Context;

use crate::config::Config;
use crate::eval::{RunOptions, run_tracklets};
use crate::geometry::{Box3, iou3d};
use crate::kitti::{ClassFilter, Dataset};
use crate::tracker::{Aggregation, SearchKind, SingleObjectTracker, TrackerOptions};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub what: Bench,
}

#[derive(Debug, clap::Subcommand)]
pub enum Bench {
    /// 3D IoU evaluations per second on overlapping oriented box pairs.
    Iou {
        #[arg(long, default_value_t = 1_000_000)]
        pairs: usize,
    },
    /// Simulator frames per second (bench-preset scenes, written to a temporary folder).
    Sim {
        /// Frames of each sequence.
        #[arg(long, default_value_t = 100)]
        frames: usize,
        /// Sequences (ids 0..N of the bench preset).
        #[arg(long, default_value_t = 2)]
        sequences: u32,
    },
    /// Tracker frames per second of each search space on a KITTI-format data set (one thread).
    Eval {
        #[arg(long, value_name = "DIR")]
        data: PathBuf,
        #[arg(long, default_value = "test")]
        split: String,
        #[arg(long, default_value = "Car")]
        class: ClassFilter,
        #[arg(long, default_value_t = 147)]
        candidates: usize,
        /// Stop adding tracklets once this many frames are queued.
        #[arg(long, default_value_t = 1000)]
        frames: usize,
    },
}

pub fn run(args: Args, config: &Config) -> anyhow::Result<()> {
    match args.what {
        Bench::Iou { pairs } => bench_iou(pairs),
        Bench::Sim { frames, sequences } => bench_sim(frames, sequences),
        Bench::Eval {
            data,
            split,
            class,
            candidates,
            frames,
        } => bench_eval(config, &data, &split, class, candidates, frames),
    }
}

fn bench_iou(pairs: usize) -> anyhow::Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let boxes: Vec<(Box3, Box3)> = (0..pairs.clamp(1, 1 << 20))
        .map(|_| {
            let a = Box3::new(
                [
                    rng.random_range(-40.0..40.0),
                    rng.random_range(-40.0..40.0),
                    -1.0,
                ],
                [3.9, 1.6, 1.5],
                rng.random_range(-3.1..3.1),
            );
            let b = a.offset(
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
            );
            (a, b)
        })
        .collect();
    let start = Instant::now();
    let mut sum = 0.0;
    for i in 0..pairs {
        let (a, b) = &boxes[i % boxes.len()];
        sum += iou3d(a, b);
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "iou3d: {pairs} evaluations in {secs:.3} s = {:.2} M/s (mean IoU {:.3})",
        pairs as f64 / secs / 1e6,
        sum / pairs as f64
    );
    Ok(())
}

fn bench_eval(
    config: &Config,
    data: &std::path::Path,
    split: &str,
    class: ClassFilter,
    candidates: usize,
    max_frames: usize,
) -> anyhow::Result<()> {
    let dataset =
        Dataset::open(data, true).with_context(|| format!("cannot open {}", data.display()))?;
    let scenes = config.splits.scenes(split, dataset.scenes());
    let mut tracklets = Vec::new();
    let mut frames = 0;
    for t in dataset.tracklets(&scenes, class)? {
        if frames >= max_frames {
            break;
        }
        frames += t.frames.len();
        tracklets.push(t);
    }
    anyhow::ensure!(
        !tracklets.is_empty(),
        "no {class} tracklets in split {split} of {}",
        data.display()
    );
    println!(
        "tracker throughput, {class}, split {split}: {} tracklets, {frames} frames, C = {candidates}, 1 thread",
        tracklets.len()
    );
    for search in [
        SearchKind::Exhaustive,
        SearchKind::Kalman,
        SearchKind::Particle,
    ] {
        let options = TrackerOptions {
            search,
            candidates,
            aggregation: Aggregation::All,
        };
        let start = Instant::now();
        let records = run_tracklets(
            &dataset,
            &tracklets,
            || SingleObjectTracker::new(&config.tracker, &options),
            &RunOptions::default(),
        )?;
        let wall = start.elapsed().as_secs_f64();
        let mut latencies: Vec<f64> = records.iter().map(|r| r.latency_ms).collect();
        latencies.sort_by(f64::total_cmp);
        let p = |q: f64| latencies[((latencies.len() - 1) as f64 * q).round() as usize];
        println!(
            "{search:?}: {:.1} frames/s including loading ({wall:.1} s wall); step latency p50 {:.2} ms, p99 {:.2} ms",
            records.len() as f64 / wall,
            p(0.5),
            p(0.99)
        );
    }
    Ok(())
}

fn bench_sim(frames: usize, sequences: u32) -> anyhow::Result<()> {
    let mut options = crate::sim::SimOptions::new(crate::sim::Preset::Bench);
    options.frames = Some(frames);
    options.sequences = Some(sequences);
    let dir = std::env::temp_dir().join(format!("bevtrack-bench-sim-{}", std::process::id()));
    let report = crate::sim::simulate(&options, &dir, false);
    // The data is only a by-product of the measurement.
    let _ = std::fs::remove_dir_all(&dir);
    let report = report?;
    println!(
        "simulator: {} frames ({} sequences, {:.0} points/frame) in {:.1} s = {:.1} frames/s on {} threads, files written",
        report.frames,
        report.sequences,
        report.points as f64 / report.frames.max(1) as f64,
        report.wall_seconds,
        report.frames_per_second(),
        rayon::current_num_threads()
    );
    Ok(())
}
