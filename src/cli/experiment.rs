//! `bevtrack experiment`: the seed paper's tables and figure on a KITTI-format data set (see
//! [`crate::eval::experiment`]). This layer opens the data and the models and states what each
//! class evaluates; the library runs whatever is not saved yet.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;

use super::common::{DataArgs, ModelArgs, command_line, parse_class};
use crate::compose;
use crate::config::Config;
use crate::eval::experiment::{
    self, ClassSubset, ExperimentContext, GraphShas, Inputs, MAIN_CLASSES,
};
use crate::eval::{EvalConfig, LostRunConfig};
use crate::kitti::{ClassFilter, Dataset, ObjectClass, Tracklet};
use crate::learned::{ModelBundle, ModelSets};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub input: DataArgs,
    #[command(flatten)]
    pub learned: ModelArgs,
    /// Car, Van, Pedestrian, Cyclist, or All (the main table of each of the four; the sweep,
    /// aggregation, scorer and ablation tables need Car).
    #[arg(long, default_value = "Car", value_parser = parse_class)]
    pub class: ClassFilter,
    /// Output folder: REPORT.md, the charts, and every finished run under OUTDIR/runs (a later
    /// job with the same settings reuses them).
    #[arg(long, value_name = "OUTDIR")]
    pub out: PathBuf,
    /// Models trained with λcomp = 0, for the completion ablation (default:
    /// MODELS/ablation/no-completion when it exists).
    #[arg(long, value_name = "DIR")]
    pub ablation_models: Option<PathBuf>,
    /// Tracklets tracked in parallel (results do not depend on it).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Base seed of candidate and point sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Evaluate at most this many frames per class (whole tracklets, a seeded spread over the
    /// split); the report states the subset.
    #[arg(long, value_name = "N")]
    pub max_frames: Option<usize>,
    /// Skip the per-stage latency measurement (the report keeps the last one saved for the same
    /// models).
    #[arg(long)]
    pub no_latency: bool,
}

/// Where the completion ablation's models (λcomp = 0) ship: beside the default models, sharing
/// their BEV RPN graphs (models/README.md).
pub const ABLATION_SUBDIR: &str = "ablation/no-completion";

/// The ablation models an experiment uses: `--ablation-models`, else the ones shipped under the
/// model directory; None (the ablation rows left out) when neither exists.
fn ablation_dir(explicit: Option<&Path>, models: &Path) -> Option<PathBuf> {
    explicit.map(Path::to_path_buf).or_else(|| {
        let shipped = models.join(ABLATION_SUBDIR);
        shipped.join("manifest.json").is_file().then_some(shipped)
    })
}

/// One class and the tracklets each of its runs tracks.
type ClassTracklets = (ObjectClass, Vec<Tracklet>);

/// Per class of `--class`, the tracklets its runs track and what that is of the split; a class
/// without tracklets is left out with a warning.
fn select_tracklets(
    args: &Args,
    dataset: &Dataset,
    scenes: &[u32],
) -> anyhow::Result<(Vec<ClassTracklets>, Vec<ClassSubset>)> {
    let classes: Vec<ObjectClass> = match args.class {
        ClassFilter::All => MAIN_CLASSES.to_vec(),
        ClassFilter::Only(c) => vec![c],
    };
    let mut per_class = Vec::new();
    let mut sizes = Vec::new();
    for class in classes {
        let all = dataset
            .tracklets(scenes, ClassFilter::Only(class))
            .with_context(|| format!("cannot read the {class} tracklets"))?;
        let total: usize = all.iter().map(|t| t.frames.len()).sum();
        let kept = experiment::subset(all, args.max_frames, args.seed);
        if kept.is_empty() {
            tracing::warn!(%class, "no tracklets; the class is left out");
            continue;
        }
        sizes.push(ClassSubset {
            class,
            frames: kept.iter().map(|t| t.frames.len()).sum(),
            frames_in_split: total,
            tracklets: kept.len(),
        });
        per_class.push((class, kept));
    }
    if per_class.is_empty() {
        anyhow::bail!(
            "no tracklets of {} in split '{}' of {}",
            args.class,
            args.input.split,
            args.input.data.display()
        );
    }
    Ok((per_class, sizes))
}

/// The settings every run shares apart from what its [`experiment::RunSpec`] sets.
fn base_config(args: &Args) -> EvalConfig {
    EvalConfig {
        split: args.input.split.clone(),
        class: String::new(),
        search: String::new(),
        scorer: "siamese".to_string(),
        candidates: 0,
        aggregation: String::new(),
        oracle: false,
        seed: args.seed,
        apply_rect: args.input.apply_rect,
        best_proposal: true,
        lost: None,
    }
}

pub fn run(args: Args, config: &Config) -> anyhow::Result<()> {
    if args.threads == 0 {
        anyhow::bail!("--threads must be at least 1");
    }
    let (dataset, scenes) = args.input.open(config)?;
    let (per_class, subset) = select_tracklets(&args, &dataset, &scenes)?;
    let dir = args.learned.dir();
    let intra = args.learned.intra_threads(args.threads);
    let models = ModelSets::open(&dir, config, intra)
        .with_context(|| format!("the experiment needs the model directory {}", dir.display()))?;
    let ablation = ablation_dir(args.ablation_models.as_deref(), &dir)
        .map(|d| {
            tracing::info!(dir = %d.display(), "completion-ablation models");
            ModelBundle::open(&d, config, intra)
        })
        .transpose()
        .context("--ablation-models")?;
    // Without Car tracklets (or with --no-latency) the report shows the timings saved by an
    // earlier job.
    let latency_tracklets = per_class
        .iter()
        .find(|(c, _)| *c == ObjectClass::Car && !args.no_latency)
        .map(|(_, t)| t.as_slice());
    let ctx = ExperimentContext {
        out: args.out.clone(),
        base: base_config(&args),
        data_fingerprint: dataset.fingerprint(&scenes)?,
        settings_sha256: experiment::settings_fingerprint(config)?,
        models: GraphShas::of_sets(&models),
        ablation: ablation.as_ref().map(GraphShas::of),
        command: command_line(),
        subset,
        threads: args.threads,
        cores: compose::available_cores(),
        max_frames: args.max_frames,
        latency_saved: latency_tracklets.is_none(),
        lost: lost_configs(config, &dir)?,
    };
    let inputs = Inputs {
        config,
        dataset: &dataset,
        tracklets: &per_class,
        models: &models,
        models_dir: &dir,
        ablation: ablation.as_ref(),
        latency_tracklets,
    };
    experiment::execute(&ctx, &inputs)?;
    println!("report in {}", ctx.out.join("REPORT.md").display());
    Ok(())
}

/// How the lost-target table's runs of each class are judged: `[lost]` and the class's
/// calibration file for RPN top-16 (its sha256 keys the saved runs; no file, no calibration).
fn lost_configs(
    config: &Config,
    models_dir: &std::path::Path,
) -> anyhow::Result<BTreeMap<ObjectClass, LostRunConfig>> {
    let mut out = BTreeMap::new();
    let lost_json = serde_json::to_string(&config.lost)?;
    for class in experiment::plan::LOST_CLASSES {
        let Some(spec) = experiment::plan::lost_runs().first().copied() else {
            continue;
        };
        let path = compose::calibration_path(models_dir, class, &spec.tracker_options());
        let file = match std::fs::read(&path) {
            Ok(bytes) => bytes,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => return Err(crate::Error::io(&path, e).into()),
        };
        let mut keyed = lost_json.clone().into_bytes();
        keyed.extend_from_slice(&file);
        out.insert(
            class,
            LostRunConfig {
                reacquire: String::new(),
                on_target_iou: config.lost.on_target_iou,
                calibrated: if file.is_empty() {
                    Vec::new()
                } else {
                    vec![class.to_string()]
                },
                fingerprint: Some(crate::learned::manifest::sha256_hex(&keyed)),
            },
        );
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[test]
    fn the_shipped_ablation_models_are_the_default_and_a_flag_overrides_them() {
        let root = tempfile::tempdir().expect("temp dir");
        let models = root.path();
        assert_eq!(ablation_dir(None, models), None);
        let shipped = models.join(ABLATION_SUBDIR);
        std::fs::create_dir_all(&shipped).expect("ablation dir");
        assert_eq!(
            ablation_dir(None, models),
            None,
            "a directory without a manifest"
        );
        std::fs::write(shipped.join("manifest.json"), "{}").expect("manifest");
        assert_eq!(ablation_dir(None, models), Some(shipped));
        let other = Path::new("/elsewhere");
        assert_eq!(ablation_dir(Some(other), models), Some(other.to_path_buf()));
    }

    #[test]
    fn the_documented_command_line_parses() {
        let cli = crate::cli::Cli::try_parse_from([
            "bevtrack",
            "experiment",
            "--data",
            "data/bench",
            "--split",
            "test",
            "--class",
            "All",
            "--threads",
            "2",
            "--no-latency",
            "--out",
            "docs/results",
        ])
        .expect("parses");
        let crate::cli::Command::Experiment(args) = cli.command else {
            panic!("not the experiment subcommand");
        };
        assert_eq!(args.class, ClassFilter::All);
        assert_eq!(args.threads, 2);
        assert!(args.no_latency && args.input.apply_rect);
        assert_eq!(base_config(&args).scorer, "siamese");
    }
}
