//! `bevtrack eval`: one-pass Success/Precision evaluation of the tracker on a KITTI-format data
//! set, written to an output folder (frames.jsonl, summary.json, summary.md, SVG curves).

use std::path::PathBuf;

use anyhow::Context;

use super::common::{DataArgs, LostArgs, ModelArgs, TrackerArgs, command_line, parse_class};
use crate::compose;
use crate::config::Config;
use crate::config::cli_name;
use crate::eval::{self, EvalConfig, RunInfo, RunOptions};
use crate::kitti::{ClassFilter, Dataset, Tracklet};
use crate::learned::ModelSets;
use crate::tracker::{LostPlan, ReacquireMode, TrackerOptions};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub input: DataArgs,
    #[command(flatten)]
    pub learned: ModelArgs,
    /// Car, Van, Pedestrian, Cyclist, or All (the four, each reported, plus their pool).
    #[arg(long, default_value = "Car", value_parser = parse_class)]
    pub class: ClassFilter,
    #[command(flatten)]
    pub tracker: TrackerArgs,
    #[command(flatten)]
    pub lost: LostArgs,
    /// Record each step's confidence features in frames.jsonl (`features`, in the order of
    /// docs/lost.md; local evaluation only).
    #[arg(long, conflicts_with = "no_lost")]
    pub features: bool,
    /// Output folder (created; existing files in it are replaced).
    #[arg(long, value_name = "OUTDIR")]
    pub out: PathBuf,
    /// Also record, per frame, the candidate closest to the ground truth and score it.
    #[arg(long)]
    pub best_proposal: bool,
    /// Centre the search on the current ground truth (SC3D's default, an idealised setting).
    #[arg(long)]
    pub oracle: bool,
    /// Base seed of candidate and point sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Evaluate only the first N tracklets (ordered by scene, track id).
    #[arg(long, value_name = "N")]
    pub max_tracklets: Option<usize>,
    /// Tracklets tracked in parallel (1 keeps latency numbers clean; results do not depend on it).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Track on `bevtrack serve` instances instead of in this process (fleet evaluation):
    /// gRPC URLs, comma-separated; sessions are spread over them by hashing "{scene}-{track_id}".
    /// Results equal the local evaluator's; latency_ms is then the round trip.
    #[arg(long, value_name = "URL[,URL...]", value_delimiter = ',')]
    pub server: Vec<String>,
    /// With --server: sessions streaming at once, over all servers.
    #[arg(long, default_value_t = 8)]
    pub concurrency: usize,
    /// With --server: one multi-target session per scene, streaming each frame once with
    /// every tracklet of the scene as a target, instead of a session per tracklet (the same
    /// records; --concurrency then counts scenes).
    #[arg(long, requires = "server")]
    pub group_by_scene: bool,
    /// With --server: the key and TLS trust to reach the servers.
    #[command(flatten)]
    pub access: super::common::AccessArgs,
    /// Moved to `bevtrack experiment`; accepted only to point there.
    #[arg(long, hide = true, value_name = "NAME")]
    pub experiment: Option<String>,
    /// Record each frame's K best candidates and their scores in frames.jsonl (for
    /// `bevtrack render`; local evaluation only).
    #[arg(long, value_name = "K", default_value_t = 0)]
    pub top_candidates: usize,
    /// Draw the N tracklets of lowest mean IoU into OUTDIR/renders (PNG frames, GIF, MCAP) and
    /// link them from summary.md; records the top candidates too (8 unless --top-candidates).
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub render_worst: usize,
    /// With --server: how long to wait for each server to connect and become ready (seconds).
    #[arg(long, default_value_t = 30.0)]
    pub connect_timeout: f64,
}

pub fn run(args: Args, config: &Config) -> anyhow::Result<()> {
    if let Some(name) = &args.experiment {
        anyhow::bail!(
            "`eval --experiment {name}` is now its own subcommand: `bevtrack experiment` with the \
             same --data/--split/--class/--threads/--out flags (see `bevtrack experiment --help`)"
        );
    }
    if args.threads == 0 {
        anyhow::bail!("--threads must be at least 1");
    }
    let (dataset, scenes) = args.input.open(config)?;
    let dataset = std::sync::Arc::new(dataset);
    let tracklets = select_tracklets(&args, &dataset, &scenes)?;
    let data_fingerprint = dataset.fingerprint(&scenes)?;

    let tracker_config = &config.tracker;
    let options = args.tracker.options();
    let dir = args.learned.dir();
    let intra = args.learned.intra_threads(args.threads);
    let models = compose::open_models(&options, &dir, config, intra)?;
    if models.is_some() {
        tracing::info!(models = %dir.display(), intra_threads = intra, "learned models verified");
    }
    // Building one tracker up front turns a bad setting into one clear error before any work.
    compose::build_tracker(
        tracker_config,
        &options,
        models.as_ref().map(|m| &**m.default_set()),
    )
    .context("invalid tracker settings")?;
    let frames: usize = tracklets.iter().map(|t| t.frames.len()).sum();
    tracing::info!(
        tracklets = tracklets.len(),
        frames,
        class = %args.class,
        split = %args.input.split,
        "evaluating"
    );
    let plan = lost_plan(&args, config, &options, models.as_ref())?;
    let run_options = RunOptions {
        seed: args.seed,
        oracle: args.oracle,
        best_proposal: args.best_proposal,
        threads: args.threads,
        progress: true,
        top_candidates: top_candidates(&args),
        lost: plan.clone().map(std::sync::Arc::new),
        features: args.features,
    };
    let run = |run_options: &RunOptions| {
        eval::run_tracklets(
            &*dataset,
            &tracklets,
            |class| compose::build_class_tracker(tracker_config, &options, models.as_ref(), class),
            run_options,
        )
    };
    let records = if args.server.is_empty() {
        run(&run_options)?
    } else {
        fleet_records(
            &args,
            dataset.clone(),
            &tracklets,
            run_options.clone(),
            options,
        )?
    };

    let info = run_info(&args, data_fingerprint, config, &records);
    let mut summary = eval::summarise(&records, &info);
    if plan.as_ref().is_some_and(reacquires) {
        // The paper's tracker on the same frames: no confidence, no frozen model, no widening.
        tracing::info!("the same tracker without re-acquisition, for comparison");
        let plain = run(&RunOptions {
            lost: None,
            top_candidates: 0,
            features: false,
            ..run_options
        })?;
        eval::summary::add_without_reacquisition(&mut summary, &plain, &info);
    }
    eval::report::write_all(&args.out, &records, &summary)
        .with_context(|| format!("cannot write the results to {}", args.out.display()))?;
    if args.render_worst > 0 {
        super::render::render_worst(&*dataset, &records, &args.out, args.render_worst)?;
    }

    print_scores(&summary);
    println!("results in {}", args.out.display());
    Ok(())
}

/// Candidates recorded per frame: `--top-candidates`, or enough to draw with `--render-worst`.
fn top_candidates(args: &Args) -> usize {
    if args.top_candidates == 0 && args.render_worst > 0 {
        super::render::DRAWN_CANDIDATES
    } else {
        args.top_candidates
    }
}

/// The tracklets of `--class` in the split, cut to `--max-tracklets`; none is an error.
fn select_tracklets(
    args: &Args,
    dataset: &Dataset,
    scenes: &[u32],
) -> anyhow::Result<Vec<Tracklet>> {
    let mut tracklets = dataset
        .tracklets(scenes, args.class)
        .with_context(|| format!("cannot read the tracklets of {}", args.input.data.display()))?;
    if let Some(n) = args.max_tracklets {
        tracklets.truncate(n);
    }
    if tracklets.is_empty() {
        anyhow::bail!(
            "no {} tracklets in scenes {:?} (split '{}') of {}",
            args.class,
            scenes,
            args.input.split,
            args.input.data.display()
        );
    }
    Ok(tracklets)
}

/// The lost plan of the run: the calibrations of the model directory that fit its classes and
/// settings; None with `--no-lost`, and for fleet runs (their servers judge the steps, by the
/// calibrations of their own model directories).
fn lost_plan(
    args: &Args,
    config: &Config,
    options: &TrackerOptions,
    models: Option<&ModelSets>,
) -> anyhow::Result<Option<LostPlan>> {
    if args.lost.no_lost || !args.server.is_empty() {
        return Ok(None);
    }
    let plan = compose::lost_plan(
        &args.learned.dir(),
        &args.class.classes(),
        options,
        models,
        &config.lost,
        args.lost.mode(config),
    )?;
    Ok(Some(plan))
}

/// Whether a plan changes the search of some class's lost tracks.
fn reacquires(plan: &LostPlan) -> bool {
    plan.mode != ReacquireMode::Off && !plan.calibrations.is_empty()
}

/// What `summary.json` says the numbers belong to.
fn run_info(
    args: &Args,
    data_fingerprint: String,
    config: &Config,
    records: &[eval::FrameRecord],
) -> RunInfo {
    let mut calibrated: Vec<String> = records
        .iter()
        .filter(|r| r.confidence.is_some())
        .map(|r| r.class.to_string())
        .collect();
    calibrated.dedup();
    RunInfo {
        class: args.class,
        command: command_line(),
        data_fingerprint,
        config: EvalConfig {
            split: args.input.split.clone(),
            class: args.class.to_string(),
            search: cli_name(&args.tracker.search),
            scorer: cli_name(&args.tracker.scorer),
            candidates: args.tracker.candidates,
            aggregation: cli_name(&args.tracker.aggregation),
            oracle: args.oracle,
            seed: args.seed,
            apply_rect: args.input.apply_rect,
            best_proposal: args.best_proposal,
            lost: (!args.lost.no_lost).then(|| eval::LostRunConfig {
                reacquire: cli_name(&args.lost.mode(config)),
                on_target_iou: config.lost.on_target_iou,
                calibrated,
                fingerprint: None,
            }),
        },
    }
}

/// One line per class: frames, tracklets, Success and Precision; then how it knew when its
/// target was lost, where it did.
fn print_scores(summary: &eval::Summary) {
    let fmt = |v: Option<f64>| v.map_or_else(|| "–".to_string(), |v| format!("{v:.2}"));
    for (name, s) in &summary.classes.0 {
        println!(
            "{name:<10} frames {:>6}  tracklets {:>4}  Success {:>6}  Precision {:>6}",
            s.frames,
            s.tracklets,
            fmt(s.success),
            fmt(s.precision)
        );
        if let Some(w) = &s.without_reacquisition {
            println!(
                "{:<10} without re-acquisition: Success {:>6}  Precision {:>6}",
                "",
                fmt(w.success),
                fmt(w.precision)
            );
        }
        if let Some(l) = &s.lost {
            let ms = |v: Option<f64>| v.map_or_else(|| "–".to_string(), |v| format!("{v:.2}"));
            println!(
                "{:<10} step latency p50: {} ms tracking, {} ms after a LOST frame",
                "",
                ms(l.latency_p50_tracking),
                ms(l.latency_p50_after_lost)
            );
        }
        if let (Some(d), Some(l)) = (&s.lost_detection, &s.lost) {
            println!(
                "{:<10} lost detection: AUROC {:>5}  ECE {:>5}  LOST {:>5.1} % of frames, {} \
                 episodes, {} reacquired (frames to reacquire p50 {})",
                "",
                d.auroc.map_or_else(|| "–".into(), |v| format!("{v:.3}")),
                d.ece.map_or_else(|| "–".into(), |v| format!("{v:.3}")),
                100.0 * l.lost_share,
                l.episodes,
                l.reacquired,
                l.frames_to_reacquire
                    .as_ref()
                    .map_or_else(|| "–".into(), |f| format!("{}", f.p50))
            );
        }
    }
}

/// The records of a fleet evaluation on `--server`.
fn fleet_records(
    args: &Args,
    dataset: std::sync::Arc<Dataset>,
    tracklets: &[Tracklet],
    run: RunOptions,
    tracker: TrackerOptions,
) -> anyhow::Result<Vec<eval::FrameRecord>> {
    if !(args.connect_timeout.is_finite() && args.connect_timeout > 0.0) {
        anyhow::bail!("--connect-timeout must be a positive number of seconds");
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    let options = crate::fleet::FleetOptions {
        run,
        tracker,
        concurrency: args.concurrency,
        reacquire: args.lost.reacquire,
        session_prefix: format!("eval-{:08x}-", rand::random::<u32>()),
    };
    runtime.block_on(async {
        let timeout = std::time::Duration::from_secs_f64(args.connect_timeout);
        let fleet = crate::fleet::Fleet::connect(&args.server, args.access.access(), timeout)
            .await
            .context("fleet evaluation: a --server is not usable")?;
        tracing::info!(
            servers = fleet.servers.len(),
            concurrency = args.concurrency,
            by_scene = args.group_by_scene,
            "fleet evaluation"
        );
        let started = std::time::Instant::now();
        let records = if args.group_by_scene {
            crate::fleet::evaluate_by_scene(&fleet, dataset, tracklets, &options).await
        } else {
            crate::fleet::evaluate(&fleet, dataset, tracklets, &options).await
        }
        .context("fleet evaluation failed")?;
        let scenes: std::collections::BTreeSet<u32> = tracklets.iter().map(|t| t.scene).collect();
        println!(
            "fleet evaluation: {} tracklets of {} scenes, {} frames, in {:.1} s ({})",
            tracklets.len(),
            scenes.len(),
            records.len(),
            started.elapsed().as_secs_f64(),
            if args.group_by_scene {
                "one session per scene"
            } else {
                "one session per tracklet"
            }
        );
        Ok(records)
    })
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use crate::cli::{Cli, Command};
    use crate::config::Config;

    #[test]
    fn the_old_experiment_flag_points_at_the_subcommand() {
        let cli = Cli::try_parse_from([
            "bevtrack",
            "eval",
            "--experiment",
            "paper",
            "--data",
            "data/bench",
            "--out",
            "out",
        ])
        .expect("parses");
        let Command::Eval(args) = cli.command else {
            panic!("not the eval subcommand");
        };
        let config = Config::load(None).expect("the embedded configuration");
        let err = super::run(args, &config).expect_err("refused");
        assert!(err.to_string().contains("`bevtrack experiment`"), "{err}");
    }
}
