//! `bevtrack calibrate`: fits the confidence of one class's tracker on a (validation) split and
//! writes the calibration the tracker reads, by default into the model directory
//! (`calibration/<Class>/<search>-<candidates>-<scorer>-<aggregation>.json`).

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;

use super::common::{DataArgs, ModelArgs, TrackerArgs, command_line, parse_class};
use crate::compose;
use crate::config::Config;
use crate::eval::calibrate::{calibrate, feature_names, samples};
use crate::eval::{self, RunOptions};
use crate::kitti::{ClassFilter, ObjectClass};
use crate::tracker::confidence::{CALIBRATION_FORMAT, FitInfo};
use crate::tracker::{Calibration, LostPlan, ReacquireMode};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The data and split to fit on (use the validation split: the test split is for the
    /// figures).
    #[command(flatten)]
    pub input: DataArgs,
    #[command(flatten)]
    pub learned: ModelArgs,
    /// Car, Van, Pedestrian or Cyclist, or All (one calibration per class).
    #[arg(long, value_parser = parse_class)]
    pub class: ClassFilter,
    #[command(flatten)]
    pub tracker: TrackerArgs,
    /// Write here instead of the model directory (one class only).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Base seed of candidate and point sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Tracklets tracked in parallel.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Fit on the first N tracklets only (ordered by scene, track id).
    #[arg(long, value_name = "N")]
    pub max_tracklets: Option<usize>,
}

pub fn run(args: Args, config: &Config) -> anyhow::Result<()> {
    if args.threads == 0 {
        anyhow::bail!("--threads must be at least 1");
    }
    let classes = args.class.classes();
    if args.out.is_some() && classes.len() != 1 {
        anyhow::bail!("--out takes one class's calibration; give --class Car (or another one)");
    }
    if args.input.split == "test" {
        tracing::warn!(
            "fitting on the test split: its lost-detection figures are then not held out"
        );
    }
    let (dataset, scenes) = args.input.open(config)?;
    let fingerprint = dataset.fingerprint(&scenes)?;
    let options = args.tracker.options();
    let dir = args.learned.dir();
    let intra = args.learned.intra_threads(args.threads);
    let models = compose::open_models(&options, &dir, config, intra)?;
    compose::build_tracker(
        &config.tracker,
        &options,
        models.as_ref().map(|m| &**m.default_set()),
    )
    .context("invalid tracker settings")?;
    for class in classes {
        // The class's steps run on its own model set; the calibration is of its graphs.
        let graphs = compose::graph_hashes(
            &options,
            models.as_ref().map(|m| &**m.for_class(Some(class))),
        );
        let mut tracklets = dataset
            .tracklets(&scenes, ClassFilter::Only(class))
            .with_context(|| {
                format!("cannot read the tracklets of {}", args.input.data.display())
            })?;
        if let Some(n) = args.max_tracklets {
            tracklets.truncate(n);
        }
        if tracklets.is_empty() {
            tracing::warn!(class = %class, "no tracklets in the split; no calibration");
            continue;
        }
        // The paper's tracker, judged but never lost: its features as a tracker sees them
        // before any calibration exists.
        let plan = LostPlan {
            config: config.lost.clone(),
            mode: ReacquireMode::Off,
            calibrations: Default::default(),
        };
        let run_options = RunOptions {
            seed: args.seed,
            threads: args.threads,
            progress: true,
            lost: Some(Arc::new(plan)),
            features: true,
            ..RunOptions::default()
        };
        let records = eval::run_tracklets(
            &dataset,
            &tracklets,
            |class| compose::build_class_tracker(&config.tracker, &options, models.as_ref(), class),
            &run_options,
        )?;
        let fitted = calibrate(&samples(&records, config.lost.on_target_iou))
            .with_context(|| format!("calibrating {class}"))?;
        let calibration = Calibration {
            format: CALIBRATION_FORMAT,
            class: class.to_string(),
            tracker: options,
            graphs,
            on_target_iou: config.lost.on_target_iou,
            features: feature_names(),
            mean: fitted.mean,
            scale: fitted.scale,
            weights: fitted.weights,
            bias: fitted.bias,
            map: fitted.map,
            fitted: FitInfo {
                command: command_line(),
                split: args.input.split.clone(),
                data_fingerprint: fingerprint.clone(),
                frames: fitted.frames,
                on_target_frames: fitted.on_target,
                auroc: fitted.auroc,
                ece: fitted.ece,
                l2: fitted.l2,
                cv_auroc: fitted.cv_auroc,
            },
        };
        let path = args
            .out
            .clone()
            .unwrap_or_else(|| compose::calibration_path(&dir, class, &options));
        calibration.write(&path)?;
        print_fit(class, &calibration, &path);
    }
    Ok(())
}

fn print_fit(class: ObjectClass, c: &Calibration, path: &std::path::Path) {
    let fmt = |v: Option<f64>| v.map_or_else(|| "–".to_string(), |v| format!("{v:.3}"));
    println!(
        "{class:<10} frames {:>6}  on target {:>5.1} %  AUROC {}  ECE {} (on the fitted \
         split; leave-one-scene-out AUROC {} at L2 {})  → {}",
        c.fitted.frames,
        100.0 * c.fitted.on_target_frames as f64 / c.fitted.frames.max(1) as f64,
        fmt(c.fitted.auroc),
        fmt(c.fitted.ece),
        fmt(c.fitted.cv_auroc),
        c.fitted.l2,
        path.display()
    );
}
