//! The execution of a job: its fixed context, which planned runs are already saved, the stage
//! timings, and each remaining run tracked, saved and reported as soon as it finishes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::plan::{ModelVariant, RunSpec, plan};
use super::report::write_report;
use super::store::{GraphShas, LatencyBreakdown, RunResult};
use crate::bench::latency::{load_work, measure};
use crate::compose;
use crate::config::Config;
use crate::error::{Error, Result};
use crate::eval::runner::{RunOptions, run_tracklets};
use crate::eval::summary::{EvalConfig, LostRunConfig};
use crate::kitti::{Dataset, ObjectClass, Tracklet};
use crate::learned::{ModelBundle, ModelSets, Stage};
use crate::tracker::SearchKind;

/// Steps timed per thread count for the report's latency breakdown.
pub const LATENCY_FRAMES: usize = 300;

/// What an experiment evaluates of one class: known before any run, so the report states it
/// while runs are still pending.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClassSubset {
    pub class: ObjectClass,
    pub frames: usize,
    pub frames_in_split: usize,
    pub tracklets: usize,
}

/// The job's fixed context: what every run shares.
pub struct ExperimentContext {
    pub out: PathBuf,
    /// The settings of the runs apart from search / candidates / aggregation / oracle.
    pub base: EvalConfig,
    pub data_fingerprint: String,
    /// sha256 of every setting the tracking step reads (`[tracker]`, `[bev]`, `[rpn]`,
    /// `[siamese3d]`): a run saved under other settings is recomputed.
    pub settings_sha256: String,
    /// The graphs of the default and of the ablation models.
    pub models: GraphShas,
    pub ablation: Option<GraphShas>,
    /// The command line of the job, for the report.
    pub command: String,
    /// Per class: what is evaluated of the split, for the report.
    pub subset: Vec<ClassSubset>,
    /// Tracklets tracked at once.
    pub threads: usize,
    /// The machine's cores: the report names them and the latency step times one tracker on
    /// all of them.
    pub cores: usize,
    pub max_frames: Option<usize>,
    /// The stage timings come from `runs/latency.json` (an earlier job, `--no-latency` now).
    pub latency_saved: bool,
    /// Per class of the lost-target table: how its runs are judged (the mode is each run's).
    pub lost: BTreeMap<ObjectClass, LostRunConfig>,
}

/// What the runs track, opened once by the caller and shared by every run.
pub struct Inputs<'a> {
    pub config: &'a Config,
    pub dataset: &'a Dataset,
    /// Per class, the tracklets every run of that class tracks.
    pub tracklets: &'a [(ObjectClass, Vec<Tracklet>)],
    /// The model sets; each class's runs use its own ([`ModelSets::for_class`]).
    pub models: &'a ModelSets,
    /// Where `models` came from: the latency step opens it again per intra-op thread count.
    pub models_dir: &'a Path,
    pub ablation: Option<&'a ModelBundle>,
    /// Car tracklets to time the stages on; None keeps the timings an earlier job saved.
    pub latency_tracklets: Option<&'a [Tracklet]>,
}

/// Runs every planned cell that is not saved yet, rewriting the report after each one so it is
/// always current and an interrupted job resumes.
pub fn execute(ctx: &ExperimentContext, inputs: &Inputs<'_>) -> Result<()> {
    std::fs::create_dir_all(&ctx.out).map_err(|e| Error::io(&ctx.out, e))?;
    let present: Vec<ObjectClass> = inputs.tracklets.iter().map(|(c, _)| *c).collect();
    let (mut results, todo) = pending(ctx, plan(&present, inputs.ablation.is_some()));
    tracing::info!(
        saved = results.len(),
        to_run = todo.len(),
        settings = %ctx.settings_sha256,
        "experiment plan"
    );
    let latency = match inputs.latency_tracklets {
        Some(car) => {
            let measured = latency_breakdown(inputs, car, ctx.cores)?;
            ctx.save_latency(&measured)?;
            measured
        }
        None => ctx.saved_latency().unwrap_or_default(),
    };
    write_report(ctx, &results, &latency)?;
    for (i, (class, spec)) in todo.iter().enumerate() {
        let r = run_one(ctx, inputs, *class, spec, (i + 1, todo.len()))?;
        results.push(r);
        write_report(ctx, &results, &latency)?;
    }
    Ok(())
}

/// The planned runs split into those saved under the current settings and those still to run.
pub fn pending(
    ctx: &ExperimentContext,
    planned: Vec<(ObjectClass, RunSpec)>,
) -> (Vec<RunResult>, Vec<(ObjectClass, RunSpec)>) {
    let mut results = Vec::new();
    let mut todo = Vec::new();
    for (class, spec) in planned {
        match ctx.saved(class, &spec) {
            Some(r) => results.push(r),
            None => todo.push((class, spec)),
        }
    }
    (results, todo)
}

/// Tracks one planned run, saves it and prints its scores; `(n, of)` numbers it in the job.
fn run_one(
    ctx: &ExperimentContext,
    inputs: &Inputs<'_>,
    class: ObjectClass,
    spec: &RunSpec,
    (n, of): (usize, usize),
) -> Result<RunResult> {
    let tracklets = inputs
        .tracklets
        .iter()
        .find(|(c, _)| *c == class)
        .map(|(_, t)| t)
        .ok_or_else(|| Error::InvalidArgument(format!("a planned {class} run has no tracklets")))?;
    let chosen = match spec.models {
        ModelVariant::Default => &**inputs.models.for_class(Some(class)),
        ModelVariant::NoCompletion => inputs.ablation.ok_or_else(|| {
            Error::InvalidArgument("the ablation run needs --ablation-models".into())
        })?,
    };
    let options = spec.tracker_options();
    let started = Instant::now();
    eprintln!(
        "[{n}/{of}] {class} {} [{}] ({} tracklets)",
        spec.label(),
        spec.id(),
        tracklets.len()
    );
    let run_options = RunOptions {
        seed: ctx.base.seed,
        oracle: spec.oracle,
        best_proposal: true,
        threads: ctx.threads,
        progress: true,
        top_candidates: 0,
        // The paper's tables are the paper's method: no lost detection, no re-acquisition;
        // the lost-target table's runs are judged by their class's calibration.
        lost: spec
            .reacquire
            .map(|mode| {
                compose::lost_plan(
                    inputs.models_dir,
                    &[class],
                    &options,
                    // Lost-target runs are of the class's own set (the default variant).
                    Some(inputs.models),
                    &inputs.config.lost,
                    mode,
                )
            })
            .transpose()?
            .map(std::sync::Arc::new),
        features: false,
    };
    let records = run_tracklets(
        inputs.dataset,
        tracklets,
        |_| compose::build_tracker(&inputs.config.tracker, &options, Some(chosen)),
        &run_options,
    )?;
    let r = ctx.save(class, spec, &records)?;
    let best = r.scores.best_proposal.as_ref();
    eprintln!(
        "    Success {:.1} Precision {:.1} (best proposal {:.1} / {:.1}) in {:.0} s",
        r.scores.success.unwrap_or(f64::NAN),
        r.scores.precision.unwrap_or(f64::NAN),
        best.and_then(|b| b.success).unwrap_or(f64::NAN),
        best.and_then(|b| b.precision).unwrap_or(f64::NAN),
        started.elapsed().as_secs_f64()
    );
    Ok(r)
}

/// The intra-op thread counts the stages are timed at: one thread, and the whole machine.
pub fn latency_threads(cores: usize) -> Vec<usize> {
    let mut threads = vec![1, cores.max(1)];
    threads.dedup();
    threads
}

/// RPN top-16 stage timings on the job's Car tracklets, one tracker alone per thread count.
fn latency_breakdown(
    inputs: &Inputs<'_>,
    car: &[Tracklet],
    cores: usize,
) -> Result<Vec<LatencyBreakdown>> {
    let work = load_work(inputs.dataset, car, LATENCY_FRAMES)?;
    let options = RunSpec::new(SearchKind::Rpn, 16).tracker_options();
    let mut out = Vec::new();
    for intra in latency_threads(cores) {
        let sets = ModelSets::open(inputs.models_dir, inputs.config, intra)?;
        let bundle = sets.for_class(Some(ObjectClass::Car));
        let run = measure(&inputs.config.tracker, &options, bundle, &work, None)?;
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

#[cfg(test)]
mod tests {
    use super::super::testing::context;
    use super::*;

    #[test]
    fn the_stages_are_timed_on_one_thread_and_on_every_core() {
        assert_eq!(latency_threads(2), vec![1, 2]);
        assert_eq!(latency_threads(16), vec![1, 16]);
        assert_eq!(latency_threads(1), vec![1]);
        assert_eq!(latency_threads(0), vec![1]);
    }

    #[test]
    fn saved_runs_are_not_planned_again() {
        let dir = tempfile::tempdir().expect("temp dir");
        let ctx = context(dir.path());
        let records: Vec<_> = (0..3)
            .map(|i| super::super::testing::record(usize::from(i > 0) * 147, 1.0))
            .collect();
        let kalman = RunSpec::new(SearchKind::Kalman, 147);
        ctx.save(ObjectClass::Car, &kalman, &records)
            .expect("saves");
        let planned = plan(&[ObjectClass::Car], false);
        let (saved, todo) = pending(&ctx, planned.clone());
        assert_eq!(saved.len(), 1);
        assert_eq!(saved[0].spec, kalman);
        assert_eq!(todo.len(), planned.len() - 1);
        assert!(!todo.contains(&(ObjectClass::Car, kalman)));
    }
}
