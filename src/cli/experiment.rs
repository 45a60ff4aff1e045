//! `bevtrack eval --experiment paper`: runs every cell of the paper's tables that is not saved
//! yet (see [`crate::eval::experiment`]) and rewrites `REPORT.md` after each one, so the report
//! is always current and an interrupted job resumes.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;

use super::eval::Args;
use crate::bench::latency::{load_work, measure};
use crate::compose;
use crate::config::Config;
use crate::eval::experiment::{
    self, ClassSubset, ExperimentContext, GraphShas, LatencyBreakdown, MAIN_CLASSES, ModelVariant,
    RunSpec,
};
use crate::eval::{self, EvalConfig, RunOptions, tracklet_seed};
use crate::kitti::{ClassFilter, Dataset, ObjectClass, Tracklet};
use crate::learned::manifest::sha256_hex;
use crate::learned::{GRAPH_NAMES, ModelBundle, Stage, default_models_dir};
use crate::tracker::{SearchKind, TrackerOptions};

/// Steps timed per thread count for the report's latency breakdown.
const LATENCY_FRAMES: usize = 300;

/// The sha256 of every graph of a model directory.
fn graph_shas(bundle: &ModelBundle) -> GraphShas {
    GraphShas(
        GRAPH_NAMES
            .iter()
            .filter_map(|g| Some((g.to_string(), bundle.sha256(g)?.to_string())))
            .collect(),
    )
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

/// One hash over every setting the tracking step reads, so a saved run whose crop, rasters,
/// anchors or selection differ from the current configuration is recomputed.
fn settings_fingerprint(config: &Config) -> anyhow::Result<String> {
    let sections = (&config.tracker, &config.bev, &config.rpn, &config.siamese3d);
    let json = serde_json::to_string(&sections).context("cannot encode the tracking settings")?;
    Ok(sha256_hex(json.as_bytes()))
}

fn tracker_options(spec: &RunSpec) -> TrackerOptions {
    TrackerOptions {
        search: spec.search,
        candidates: spec.candidates,
        aggregation: spec.aggregation,
        scorer: spec.scorer,
    }
}

/// RPN top-16 stage timings on the job's Car tracklets, with 1 and 2 intra-op threads.
fn latency_breakdown(
    config: &Config,
    dataset: &Dataset,
    dir: &std::path::Path,
    car: &[Tracklet],
) -> anyhow::Result<Vec<LatencyBreakdown>> {
    let work = load_work(dataset, car, LATENCY_FRAMES)?;
    let options = tracker_options(&RunSpec::new(SearchKind::Rpn, 16));
    let mut out = Vec::new();
    for intra in [1usize, 2] {
        let bundle = ModelBundle::open(dir, config, intra)?;
        let run = measure(&config.tracker, &options, &bundle, &work)?;
        let t = &run.timings;
        let mut stages: Vec<(String, f64, f64, f64)> = Stage::ALL
            .iter()
            .map(|&s| {
                (
                    s.name().to_string(),
                    t.stage_ms(s, 0.5),
                    t.stage_ms(s, 0.99),
                    t.stage_mean_ms(s),
                )
            })
            .collect();
        let total_mean = Stage::ALL.iter().map(|&s| t.stage_mean_ms(s)).sum();
        stages.push((
            "whole step".to_string(),
            t.total_ms(0.5),
            t.total_ms(0.99),
            total_mean,
        ));
        out.push(LatencyBreakdown {
            stages,
            frames: t.frames(),
            tracklets: run.tracklets,
            intra_threads: intra,
        });
    }
    Ok(out)
}

/// The experiments `--experiment` knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Experiment {
    /// The seed paper's tables and figure: main table, candidates sweep, aggregation, ablation.
    Paper,
}

/// At most `max_frames` frames of `tracklets`: whole tracklets in a seeded hash order (so the
/// subset spreads over scenes and lengths instead of taking the first scene), kept in
/// (scene, track id) order.
pub fn subset(tracklets: Vec<Tracklet>, max_frames: Option<usize>, seed: u64) -> Vec<Tracklet> {
    let Some(max) = max_frames else {
        return tracklets;
    };
    let mut order: Vec<Tracklet> = tracklets;
    order.sort_by_key(|t| tracklet_seed(seed ^ 0x5eed, t.scene, t.track_id));
    let mut kept = Vec::new();
    let mut frames = 0;
    for t in order {
        if frames >= max {
            break;
        }
        frames += t.frames.len();
        kept.push(t);
    }
    kept.sort_by_key(|t| (t.scene, t.track_id));
    kept
}

pub fn run(args: &Args, config: &Config, command: String) -> anyhow::Result<()> {
    let dataset = Dataset::open(&args.data, args.apply_rect)
        .with_context(|| format!("cannot open --data {}", args.data.display()))?;
    let scenes = config.splits.scenes(&args.split, dataset.scenes());
    let classes: Vec<ObjectClass> = match args.class {
        ClassFilter::All => MAIN_CLASSES.to_vec(),
        ClassFilter::Only(c) => vec![c],
    };
    let mut per_class = Vec::new();
    let mut sizes = Vec::new();
    for &class in &classes {
        let all = dataset
            .tracklets(&scenes, ClassFilter::Only(class))
            .with_context(|| format!("cannot read the {class} tracklets"))?;
        let total: usize = all.iter().map(|t| t.frames.len()).sum();
        let kept = subset(all, args.max_frames, args.seed);
        let frames: usize = kept.iter().map(|t| t.frames.len()).sum();
        if kept.is_empty() {
            tracing::warn!(%class, "no tracklets; the class is left out");
            continue;
        }
        sizes.push(ClassSubset {
            class,
            frames,
            frames_in_split: total,
            tracklets: kept.len(),
        });
        per_class.push((class, kept));
    }
    if per_class.is_empty() {
        anyhow::bail!(
            "no tracklets of {} in split '{}' of {}",
            args.class,
            args.split,
            args.data.display()
        );
    }
    let dir = args.models.clone().unwrap_or_else(default_models_dir);
    let intra = args
        .intra_threads
        .unwrap_or_else(|| compose::intra_threads(args.threads));
    let models = ModelBundle::open(&dir, config, intra)
        .with_context(|| format!("--experiment needs the model directory {}", dir.display()))?;
    let ablation = ablation_dir(args.ablation_models.as_deref(), &dir)
        .map(|d| {
            tracing::info!(dir = %d.display(), "completion-ablation models");
            ModelBundle::open(&d, config, intra)
        })
        .transpose()
        .context("--ablation-models")?;
    // The Car tracklets to time the stages on; without them (or with --no-latency) the report
    // shows the timings saved by an earlier job.
    let latency_tracklets = per_class
        .iter()
        .find(|(c, _)| *c == ObjectClass::Car && !args.no_latency)
        .map(|(_, t)| t);
    let ctx = ExperimentContext {
        out: args.out.clone(),
        base: EvalConfig {
            split: args.split.clone(),
            class: String::new(),
            search: String::new(),
            scorer: "siamese".to_string(),
            candidates: 0,
            aggregation: String::new(),
            oracle: false,
            seed: args.seed,
            apply_rect: args.apply_rect,
            best_proposal: true,
        },
        data_fingerprint: dataset.fingerprint(&scenes)?,
        settings_sha256: settings_fingerprint(config)?,
        models: graph_shas(&models),
        ablation: ablation.as_ref().map(graph_shas),
        command,
        subset: sizes,
        threads: args.threads,
        max_frames: args.max_frames,
        latency_saved: latency_tracklets.is_none(),
    };
    std::fs::create_dir_all(&ctx.out)
        .with_context(|| format!("cannot create {}", ctx.out.display()))?;

    let present: Vec<ObjectClass> = per_class.iter().map(|(c, _)| *c).collect();
    let plan = experiment::plan(&present, ablation.is_some());
    let mut results = Vec::new();
    let mut todo = Vec::new();
    for (class, spec) in plan {
        match ctx.saved(class, &spec) {
            Some(r) => results.push(r),
            None => todo.push((class, spec)),
        }
    }
    tracing::info!(
        saved = results.len(),
        to_run = todo.len(),
        settings = %ctx.settings_sha256,
        "experiment plan"
    );
    let latency = match latency_tracklets {
        Some(car) => {
            let measured = latency_breakdown(config, &dataset, &dir, car)?;
            ctx.save_latency(&measured)?;
            measured
        }
        None => ctx.saved_latency().unwrap_or_default(),
    };
    experiment::write_report(&ctx, &results, &latency)?;
    for (i, (class, spec)) in todo.iter().enumerate() {
        let tracklets = &per_class
            .iter()
            .find(|(c, _)| c == class)
            .map(|(_, t)| t)
            .context("a planned class has no tracklets")?;
        let chosen = match spec.models {
            ModelVariant::Default => &models,
            ModelVariant::NoCompletion => ablation
                .as_ref()
                .context("the ablation run needs --ablation-models")?,
        };
        let options = tracker_options(spec);
        let started = Instant::now();
        eprintln!(
            "[{}/{}] {class} {} [{}] ({} tracklets)",
            i + 1,
            todo.len(),
            spec.label(),
            spec.id(),
            tracklets.len()
        );
        let run_options = RunOptions {
            seed: args.seed,
            oracle: spec.oracle,
            best_proposal: true,
            threads: args.threads,
            progress: true,
        };
        let records = eval::run_tracklets(
            &dataset,
            tracklets,
            || compose::build_tracker(&config.tracker, &options, Some(chosen)),
            &run_options,
        )?;
        let r = ctx.save(*class, spec, &records)?;
        eprintln!(
            "    Success {:.1} Precision {:.1} (best proposal {:.1} / {:.1}) in {:.0} s",
            r.scores.success.unwrap_or(f64::NAN),
            r.scores.precision.unwrap_or(f64::NAN),
            r.scores
                .best_proposal
                .as_ref()
                .and_then(|b| b.success)
                .unwrap_or(f64::NAN),
            r.scores
                .best_proposal
                .as_ref()
                .and_then(|b| b.precision)
                .unwrap_or(f64::NAN),
            started.elapsed().as_secs_f64()
        );
        results.push(r);
        experiment::write_report(&ctx, &results, &latency)?;
    }
    println!("report in {}", ctx.out.join("REPORT.md").display());
    Ok(())
}

#[cfg(test)]
mod tests {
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
}
