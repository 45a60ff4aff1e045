//! `bevtrack simulate`: write a simulated KITTI tracking data set, or print any data set's
//! sensor/label statistics beside KITTI's.

use std::path::PathBuf;

use anyhow::Context;

use crate::config::Config;
use crate::sim::{Preset, Randomisation, SimOptions, simulate};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output root (gets training/velodyne, training/label_02, training/calib).
    #[arg(long, required_unless_present = "stats")]
    pub out: Option<PathBuf>,
    /// Data-set size.
    #[arg(long, value_enum, default_value = "tiny")]
    pub preset: Preset,
    /// Seed (default: the preset's fixed seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Number of sequences (ids 0..N), overriding the preset's 21.
    #[arg(long)]
    pub sequences: Option<u32>,
    /// Frames per sequence, overriding the preset's lengths.
    #[arg(long)]
    pub frames: Option<usize>,
    /// Which sequences to write: train, val, test (from the config's splits) or all.
    #[arg(long, default_value = "all")]
    pub split: String,
    /// Turn the rolling shutter off (every firing sees the world at the frame start).
    #[arg(long)]
    pub no_rolling_shutter: bool,
    /// Write R_rect = I instead of KITTI's rectifying rotation.
    #[arg(long)]
    pub identity_rect: bool,
    /// With --preset kitti-layout: the KITTI tracking labels to replay (the KITTI root, its
    /// training/ folder or label_02/ itself; calib/ beside label_02 is used when present).
    #[arg(long, value_name = "DIR")]
    pub kitti_labels: Option<PathBuf>,
    /// Leave out a run of 1–4 velodyne files in about half the sequences, as real KITTI has them
    /// (labels stay).
    #[arg(long)]
    pub drop_frames: bool,
    /// Domain randomisation with the documented training ranges (beam dropout, per-laser
    /// intensity gain, range noise, sensor height and pitch, point density), drawn per sequence;
    /// the test split keeps the fixed sensor.
    #[arg(long)]
    pub randomise: bool,
    /// Print the "ten numbers" of the data set at this root instead of simulating.
    #[arg(long, conflicts_with = "out")]
    pub stats: Option<PathBuf>,
    /// Frames sampled for --stats.
    #[arg(long, default_value_t = 200)]
    pub stats_frames: usize,
}

pub fn run(args: Args, config: &Config) -> anyhow::Result<()> {
    if let Some(root) = &args.stats {
        let s = crate::stats::compute(root, args.stats_frames)
            .with_context(|| format!("statistics of {}", root.display()))?;
        println!("{}", crate::stats::render_table(&s));
        return Ok(());
    }
    let Some(out) = args.out.clone() else {
        anyhow::bail!("--out DIR is required to simulate");
    };
    let mut opts = SimOptions::new(args.preset);
    opts.seed = args.seed;
    opts.sequences = args.sequences;
    opts.frames = args.frames;
    opts.identity_rect = args.identity_rect;
    opts.drop_frames = args.drop_frames;
    opts.fixed_scenes = config.splits.test.clone();
    opts.sensor.rolling_shutter = !args.no_rolling_shutter;
    if args.randomise {
        opts.sensor.randomisation = Randomisation::training();
    }
    let progress = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let report = if args.preset == Preset::KittiLayout {
        let Some(labels) = &args.kitti_labels else {
            anyhow::bail!(
                "--preset kitti-layout needs --kitti-labels DIR (the KITTI tracking labels)"
            );
        };
        if !matches!(args.split.as_str(), "all" | "test") {
            anyhow::bail!(
                "--preset kitti-layout replays the test split only (scenes {:?})",
                config.splits.test
            );
        }
        crate::sim::replay::simulate_kitti_layout(&opts, labels, &out, progress)
            .with_context(|| format!("kitti-layout from {}", labels.display()))?
    } else {
        if args.kitti_labels.is_some() {
            anyhow::bail!("--kitti-labels only goes with --preset kitti-layout");
        }
        let all: Vec<u32> = opts.all_sequences().iter().map(|p| p.id).collect();
        opts.scenes = match args.split.as_str() {
            "all" => None,
            "train" | "val" | "valid" | "test" => Some(config.splits.scenes(&args.split, &all)),
            other => anyhow::bail!("unknown --split {other:?} (expected train, val, test or all)"),
        };
        simulate(&opts, &out, progress)?
    };
    println!(
        "wrote {} sequences, {} frames, {:.0} points/frame to {} in {:.1} s ({:.1} frames/s)",
        report.sequences,
        report.frames,
        report.points as f64 / report.frames.max(1) as f64,
        out.display(),
        report.wall_seconds,
        report.frames_per_second()
    );
    for (class, n) in &report.labelled_frames {
        println!("  {class:<10} {n:>7} labelled frames");
    }
    Ok(())
}
