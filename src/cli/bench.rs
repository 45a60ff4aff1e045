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
use crate::kitti::{ClassFilter, Dataset, ObjectClass};
use crate::tracker::{Aggregation, ScorerKind, SearchKind, SingleObjectTracker, TrackerOptions};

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
    /// Per-frame latency of the learned tracker (RPN proposals + a scorer) on a KITTI-format
    /// data set, p50/p99 of the step and of each stage, with 1 and 2 ONNX Runtime intra-op
    /// threads (one tracker, one thread of its own).
    Learned(LearnedArgs),
    /// Load on the tracking service over gRPC: N sessions streaming frames for a fixed time;
    /// frames/s, round-trip p50/p99, mean batch size; batching on vs off (with --spawn); the
    /// 1-session gRPC latency against the in-process step.
    Load(LoadArgs),
    /// The adversarial suite against a `bevtrack serve` child process: every case's answers,
    /// the server's peak and settled resident memory, and a bystander session's latency idle
    /// and under attack.
    Attack(super::bench_attack::AttackArgs),
    /// Two `bevtrack serve` children sharing a state store, one SIGKILLed mid-run: frames lost,
    /// boxes changed against an uninterrupted run, resume round trips, snapshot sizes.
    Failover(super::bench_failover::FailoverArgs),
}

#[derive(Debug, clap::Args)]
pub struct LoadArgs {
    /// Servers to load (gRPC URLs, comma-separated); or use --spawn.
    #[arg(long, value_name = "URL[,URL...]", value_delimiter = ',')]
    pub server: Vec<String>,
    /// Start the servers in this process on loopback (one per batching mode).
    #[arg(long)]
    pub spawn: bool,
    /// Concurrent sessions; a comma-separated list runs each in turn.
    #[arg(long, value_delimiter = ',', default_value = "1,4,16")]
    pub sessions: Vec<usize>,
    /// Targets per session (a multi-target session follows them through one stream of frames);
    /// a comma-separated list runs each with every --sessions count.
    #[arg(long, value_delimiter = ',', default_value = "1")]
    pub targets: Vec<usize>,
    /// Frames each session sends before it waits for an answer: 1 sends the next frame once
    /// the last is answered, 2 keeps one more in flight (the server decodes it while the last
    /// steps). A comma-separated list runs each.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    pub pipeline: Vec<usize>,
    /// Seconds per measurement.
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// With --spawn: dynamic batching on (--max-batch-size), off (batches of 1), or both.
    #[arg(long, value_enum, default_value = "both")]
    pub batching: Batching,
    /// With --spawn: the servers' largest batch when batching is on.
    #[arg(long, default_value_t = 8)]
    pub max_batch_size: usize,
    /// With --spawn: worker threads of each server (default: one per core).
    #[arg(long)]
    pub workers: Option<usize>,
    /// With --spawn: intra-op threads of each worker's sessions (0: the shared pool, as `serve`).
    #[arg(long, default_value_t = crate::infer::SHARED_POOL)]
    pub intra_op_threads: usize,
    /// With --spawn: the servers' tracker (and the in-process comparison's).
    #[arg(long, value_enum, default_value = "rpn")]
    pub search: SearchKind,
    #[arg(long, default_value_t = crate::server::config::DEFAULT_CANDIDATES)]
    pub candidates: usize,
    /// With --spawn: the candidate scorer (the learned PointNet by default, as `serve`).
    #[arg(long, value_enum, default_value = "siamese")]
    pub scorer: crate::tracker::ScorerKind,
    /// With --spawn: the exported model directory (default: BEVTRACK_MODELS, else `models/`).
    #[arg(long, value_name = "DIR")]
    pub models: Option<PathBuf>,
    /// Stream the first tracklet of this KITTI-format data set instead of a synthetic car.
    #[arg(long, value_name = "DIR")]
    pub data: Option<PathBuf>,
    /// Frames per session before it restarts.
    #[arg(long, default_value_t = 30)]
    pub frames: usize,
    /// The key and TLS trust to reach the --server list.
    #[command(flatten)]
    pub access: super::common::AccessArgs,
    /// Frames stepped in this process for the in-process latency comparison.
    #[arg(long, default_value_t = 60)]
    pub in_process_frames: usize,
    /// With --spawn: after the runs, this many rounds of the in-process step on every core and
    /// then one stream at each --pipeline depth, back to back; each round's frame-rate ratios
    /// and their medians are printed, so that a host whose speed drifts compares like with
    /// like.
    #[arg(long, default_value_t = 0)]
    pub alternate: usize,
    /// With --spawn: the servers keep every session in this Redis (`serve --state-store`), to
    /// measure what the snapshots cost.
    #[arg(long, value_name = "URL")]
    pub state_store: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Batching {
    On,
    Off,
    Both,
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
        Bench::Learned(args) => bench_learned(config, &args),
        Bench::Load(args) => bench_load(&args, config),
        Bench::Attack(args) => super::bench_attack::run(&args),
        Bench::Failover(args) => super::bench_failover::run(&args),
    }
}

#[derive(Debug, clap::Args)]
pub struct LearnedArgs {
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    #[arg(long, default_value = "test")]
    pub split: String,
    #[arg(long, default_value = "Car")]
    pub class: ClassFilter,
    /// Tracked frames (steps) to time, over as many tracklets as it takes.
    #[arg(long, default_value_t = 200)]
    pub frames: usize,
    #[arg(long, default_value_t = 16)]
    pub candidates: usize,
    #[arg(long, value_enum, default_value = "siamese")]
    pub scorer: ScorerKind,
    /// Exported model directory (default: BEVTRACK_MODELS, else `models/`).
    #[arg(long, value_name = "DIR")]
    pub models: Option<PathBuf>,
    /// Another model directory timed in the same run on the same frames (e.g. an earlier
    /// release's models); prints the 2-thread p50 ratio.
    #[arg(long, value_name = "DIR")]
    pub baseline: Option<PathBuf>,
    /// The configuration file the --baseline models were exported with, where their rasters
    /// or anchors differ from this configuration's.
    #[arg(long, value_name = "FILE", requires = "baseline")]
    pub baseline_config: Option<PathBuf>,
    /// Also time the same pipeline in Python (NumPy rasters and crops, the training package's
    /// network in PyTorch eager mode, `python -m bevtrack_train.eager`) on the same frames and
    /// print the ratio; skipped with a message where Python or PyTorch is missing.
    #[arg(long)]
    pub compare_eager: bool,
    /// Python interpreter for --compare-eager (default: `.venv/bin/python` if present, else
    /// `python3`).
    #[arg(long, env = "BEVTRACK_PYTHON", value_name = "PATH")]
    pub python: Option<PathBuf>,
    /// The training package's directory for --compare-eager.
    #[arg(long, value_name = "DIR", default_value = "training")]
    pub training: PathBuf,
    /// Time the steps unjudged. By default a single class's steps are judged by its
    /// calibration in the model directory, where it has one (re-acquisition off: the TRACKING
    /// path), as a served session's are.
    #[arg(long)]
    pub no_lost: bool,
}

fn bench_learned(config: &Config, args: &LearnedArgs) -> anyhow::Result<()> {
    use crate::bench::latency::load_work;
    use crate::learned::default_models_dir;

    anyhow::ensure!(args.frames > 0, "--frames must be positive");
    let dataset = Dataset::open(&args.data, true)
        .with_context(|| format!("cannot open {}", args.data.display()))?;
    let scenes = config.splits.scenes(&args.split, dataset.scenes());
    let tracklets = dataset.tracklets(&scenes, args.class)?;
    let work = load_work(&dataset, &tracklets, args.frames)?;
    let steps: usize = work.iter().map(|(_, c)| c.len() - 1).sum();
    anyhow::ensure!(
        steps > 0,
        "no {} tracklets of two or more frames in split {} of {}",
        args.class,
        args.split,
        args.data.display()
    );
    let dir = args.models.clone().unwrap_or_else(default_models_dir);
    let options = TrackerOptions {
        search: SearchKind::Rpn,
        candidates: args.candidates,
        aggregation: Aggregation::All,
        scorer: args.scorer,
    };
    println!(
        "learned tracker latency, {}, split {}: {} tracklets, {steps} steps, search rpn, scorer {}, C = {}, models {}",
        args.class,
        args.split,
        work.len(),
        crate::config::cli_name(&args.scorer),
        args.candidates,
        dir.display()
    );
    let class = match args.class {
        ClassFilter::Only(c) => Some(c),
        ClassFilter::All => None,
    };
    // The model set timed: the class's own (with --class All, the default set); its steps are
    // judged by that class's calibration unless --no-lost.
    let judged = if args.no_lost { None } else { class };
    let p50 = time_models(config, &dir, class, judged, &options, &work)?;
    time_wire(&work)?;
    if let Some(base) = &args.baseline {
        let base_config = match &args.baseline_config {
            Some(path) => Config::load(Some(path))?,
            None => config.clone(),
        };
        println!("baseline models {}:", base.display());
        let base_p50 = time_models(&base_config, base, class, judged, &options, &work)?;
        println!(
            "2 threads: p50 {p50:.2} ms against the baseline's {base_p50:.2} ms = {:.2} of it ({:.1}× faster; {:.1} frames/s)",
            p50 / base_p50,
            base_p50 / p50,
            1e3 / p50
        );
    }
    if args.compare_eager {
        compare_eager(args, &dir, p50)?;
    }
    Ok(())
}

/// What the service does to a frame before the tracker sees it, timed on the same frames: a
/// `Track` frame message of each cloud (packed f32, as clients send) decoded by prost, and its
/// points checked and unpacked under the server's default limits (`frame_from_proto`). The
/// client's encoding is timed too. One thread; printed, never asserted.
fn time_wire(work: &crate::bench::latency::Work) -> anyhow::Result<()> {
    use crate::server::config::{
        DEFAULT_MAX_BOX_POSITION_M, DEFAULT_MAX_BOX_SIZE_M, DEFAULT_MAX_POINTS,
        DEFAULT_MAX_TARGETS_PER_SESSION,
    };
    use crate::server::input::{InputLimits, encode_packed};
    use crate::server::proto::{self, track_request};
    use prost::Message;

    let limits = InputLimits {
        max_points: DEFAULT_MAX_POINTS,
        max_box_size_m: DEFAULT_MAX_BOX_SIZE_M,
        max_box_position_m: DEFAULT_MAX_BOX_POSITION_M,
        max_targets: DEFAULT_MAX_TARGETS_PER_SESSION,
    };
    let (mut encode_ms, mut decode_ms, mut points) = (Vec::new(), Vec::new(), 0usize);
    for (_, clouds) in work {
        for (seq, cloud) in clouds.iter().enumerate().skip(1) {
            let started = std::time::Instant::now();
            let bytes = proto::TrackRequest {
                kind: Some(track_request::Kind::Frame(proto::Frame {
                    seq: seq as u64,
                    timestamp_us: 0,
                    points: Some(proto::PointCloud {
                        data: encode_packed(&cloud.points, 4).into(),
                        num_points: cloud.points.len() as u32,
                        point_dim: 4,
                    }),
                    ..Default::default()
                })),
            }
            .encode_to_vec();
            encode_ms.push(started.elapsed().as_secs_f64() * 1e3);
            let started = std::time::Instant::now();
            let request = proto::TrackRequest::decode(bytes.as_slice())?;
            let Some(track_request::Kind::Frame(frame)) = request.kind else {
                anyhow::bail!("a frame message decoded as something else");
            };
            let input = crate::server::grpc::frame_from_proto(frame, None, limits)
                .map_err(|e| anyhow::anyhow!("frame {seq}: {e}"))?;
            decode_ms.push(started.elapsed().as_secs_f64() * 1e3);
            points += input.points.len();
        }
    }
    for v in [&mut encode_ms, &mut decode_ms] {
        v.sort_by(f64::total_cmp);
    }
    use crate::fleet::load::quantile;
    println!(
        "wire, {} frames of {} points on average: server decode + checks p50 {:.2} ms, p99 {:.2} ms; client encode p50 {:.2} ms, p99 {:.2} ms",
        decode_ms.len(),
        points / decode_ms.len().max(1),
        quantile(&decode_ms, 0.5),
        quantile(&decode_ms, 0.99),
        quantile(&encode_ms, 0.5),
        quantile(&encode_ms, 0.99)
    );
    Ok(())
}

/// How `bench learned` judges its steps: by the calibration of `class` in `dir`, when it has one,
/// with re-acquisition off (a judged step searching as usual, the TRACKING path).
fn judged_by(
    config: &Config,
    dir: &std::path::Path,
    options: &TrackerOptions,
    sets: &crate::learned::ModelSets,
    class: Option<ObjectClass>,
) -> anyhow::Result<Option<crate::tracker::LostSetup>> {
    let Some(class) = class else {
        return Ok(None);
    };
    let plan = crate::compose::lost_plan(
        dir,
        &[class],
        options,
        Some(sets),
        &config.lost,
        crate::tracker::ReacquireMode::Off,
    )?;
    Ok(plan
        .calibrations
        .contains_key(&class)
        .then(|| plan.setup(Some(class))))
}

/// Times the learned tracker of `dir`'s model set for `class` at 1 and 2 intra-op threads on
/// `work`, printing a line each; returns the 2-thread step p50 (ms). With `judged`, the steps are
/// judged by that class's calibration in `dir` where there is one.
fn time_models(
    config: &Config,
    dir: &std::path::Path,
    class: Option<ObjectClass>,
    judged: Option<ObjectClass>,
    options: &TrackerOptions,
    work: &crate::bench::latency::Work,
) -> anyhow::Result<f64> {
    use crate::bench::latency::measure;
    use crate::learned::{ModelSets, Stage};

    let mut p50 = f64::NAN;
    for intra in [1usize, 2] {
        let sets = ModelSets::open(dir, config, intra)
            .with_context(|| format!("cannot use the model directory {}", dir.display()))?;
        let lost = judged_by(config, dir, options, &sets, judged)?;
        if intra == 1 {
            match (&lost, judged) {
                (Some(_), Some(c)) => println!(
                    "  steps judged by the {c} calibration of {} (re-acquisition off)",
                    dir.display()
                ),
                _ => println!("  steps not judged (no calibration, --no-lost or several classes)"),
            }
        }
        let run = measure(
            &config.tracker,
            options,
            sets.for_class(class),
            work,
            lost.as_ref(),
        )?;
        let t = &run.timings;
        let stages = Stage::ALL
            .iter()
            .map(|&s| {
                format!(
                    "{} {:.2}/{:.2}",
                    s.name(),
                    t.stage_ms(s, 0.5),
                    t.stage_ms(s, 0.99)
                )
            })
            .collect::<Vec<_>>()
            .join(", ");
        println!(
            "intra-op threads {intra}: step p50 {:.2} ms, p99 {:.2} ms over {} frames ({} failed); stages p50/p99 ms: {stages}; tracker start-up (ONNX sessions) {:.1} ms mean",
            t.total_ms(0.5),
            t.total_ms(0.99),
            t.frames(),
            run.failed_frames,
            run.startup_ms
        );
        p50 = t.total_ms(0.5);
    }
    Ok(p50)
}

/// What `python -m bevtrack_train.eager` prints.
#[derive(serde::Deserialize)]
struct EagerReport {
    frames: usize,
    p50_ms: f64,
    p99_ms: f64,
}

/// Runs the Python eager pipeline on the same frames and prints its p50 beside ours.
fn compare_eager(args: &LearnedArgs, models: &std::path::Path, p50: f64) -> anyhow::Result<()> {
    let python = args.python.clone().unwrap_or_else(|| {
        let venv = PathBuf::from(".venv/bin/python");
        if venv.is_file() {
            venv
        } else {
            PathBuf::from("python3")
        }
    });
    let absolute = |p: &std::path::Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    let output = std::process::Command::new(&python)
        .current_dir(&args.training)
        .args(["-m", "bevtrack_train.eager", "--threads", "2"])
        .arg("--models")
        .arg(absolute(models))
        .arg("--data")
        .arg(absolute(&args.data))
        .args(["--split", &args.split, "--class", &args.class.to_string()])
        .args(["--frames", &args.frames.to_string()])
        .args(["--candidates", &args.candidates.to_string()])
        .output();
    let output = match output {
        Ok(o) => o,
        Err(e) => {
            println!(
                "eager comparison skipped: cannot run {} ({e}); give --python",
                python.display()
            );
            return Ok(());
        }
    };
    if !output.status.success() {
        let err = String::from_utf8_lossy(&output.stderr);
        let last = err.lines().last().unwrap_or("no message");
        println!(
            "eager comparison skipped: {} -m bevtrack_train.eager in {} failed: {last}",
            python.display(),
            args.training.display()
        );
        return Ok(());
    }
    let stdout = String::from_utf8_lossy(&output.stdout);
    let report: EagerReport = stdout
        .lines()
        .last()
        .and_then(|l| serde_json::from_str(l).ok())
        .with_context(|| format!("bevtrack_train.eager printed no report: {stdout}"))?;
    println!(
        "PyTorch eager + NumPy, 2 threads: step p50 {:.2} ms, p99 {:.2} ms over {} frames; ÷ bevtrack's 2-thread p50 {p50:.2} ms = {:.1}×",
        report.p50_ms,
        report.p99_ms,
        report.frames,
        report.p50_ms / p50
    );
    Ok(())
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
            scorer: crate::tracker::ScorerKind::Chamfer,
        };
        let start = Instant::now();
        let records = run_tracklets(
            &dataset,
            &tracklets,
            |_| SingleObjectTracker::new(&config.tracker, &options),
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

/// The stream every load session sends: the first tracklet of `--data`, or a synthetic car.
fn load_sequence(args: &LoadArgs) -> anyhow::Result<crate::fleet::load::LoadSequence> {
    use crate::fleet::load::LoadSequence;
    anyhow::ensure!(args.frames >= 2, "--frames must be at least 2");
    if let Some(data) = &args.data {
        let dataset = Dataset::open(data, true)
            .with_context(|| format!("cannot open --data {}", data.display()))?;
        let tracklet = dataset
            .tracklets(dataset.scenes(), ClassFilter::All)?
            .into_iter()
            .find(|t| t.frames.len() >= 2)
            .with_context(|| format!("no tracklet of two or more frames in {}", data.display()))?;
        let frames = tracklet
            .frames
            .iter()
            .take(args.frames)
            .map(|f| dataset.load_points(tracklet.scene, f.frame))
            .collect::<crate::Result<Vec<_>>>()?;
        return Ok(LoadSequence {
            first_box: tracklet.frames[0].bbox,
            frames,
        });
    }
    let spec = crate::tracker::synthetic::SceneSpec {
        frames: args.frames,
        ..Default::default()
    };
    let seq = crate::tracker::synthetic::moving_object_sequence(&spec, 7);
    Ok(LoadSequence {
        first_box: seq.boxes[0],
        frames: seq.frames,
    })
}

/// An in-process server on loopback ports, stopped by `stop`.
struct SpawnedServer {
    grpc: std::net::SocketAddr,
    http: std::net::SocketAddr,
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<crate::Result<()>>,
}

async fn spawn_server(
    settings: crate::server::ServiceSettings,
    config: &Config,
) -> anyhow::Result<SpawnedServer> {
    let grpc = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let http = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let addr = grpc.local_addr()?;
    let http_addr = http.local_addr()?;
    let (stop, rx) = tokio::sync::oneshot::channel::<()>();
    let server_config = crate::server::ServerConfig {
        settings,
        app: config.clone(),
    };
    let task = tokio::spawn(crate::server::run(server_config, grpc, http, async {
        let _ = rx.await;
    }));
    Ok(SpawnedServer {
        grpc: addr,
        http: http_addr,
        stop,
        task,
    })
}

/// This process's resident set (VmRSS), MiB; None where /proc is not there.
fn resident_mib() -> Option<f64> {
    proc_status_mib("self", "VmRSS")
}

/// A memory figure of `/proc/<pid>/status` (VmRSS: resident now, VmHWM: the peak) in MiB.
pub(crate) fn proc_status_mib(pid: &str, field: &str) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status
        .lines()
        .find(|l| l.strip_prefix(field).is_some_and(|r| r.starts_with(':')))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// The server's own per-frame histograms (sum, count), read from its `/metrics`: where a
/// frame's round trip goes on the server's side.
struct ServerStages([(f64, f64); 4]);

impl ServerStages {
    const NAMES: [(&'static str, &'static str); 4] = [
        ("bevtrack_decode_duration_seconds", "decode"),
        ("bevtrack_queue_duration_seconds", "queue"),
        ("bevtrack_inference_duration_seconds", "step"),
        ("bevtrack_frame_duration_seconds", "arrival to answer"),
    ];

    async fn read(http: std::net::SocketAddr) -> anyhow::Result<ServerStages> {
        use super::bench_attack::{http_get, sample};
        let text = http_get(http, "/metrics").await?;
        let read = |name: &str| {
            let get = |what: &str| sample(&text, &format!("{name}_{what}")).unwrap_or(0.0);
            (get("sum"), get("count"))
        };
        Ok(ServerStages(Self::NAMES.map(|(name, _)| read(name))))
    }

    fn since(&self, before: &ServerStages) -> ServerStages {
        ServerStages(std::array::from_fn(|i| {
            (self.0[i].0 - before.0[i].0, self.0[i].1 - before.0[i].1)
        }))
    }

    /// The means in ms, and what the round trip (p50 `round_trip_ms`) spends outside the server.
    fn print(&self, round_trip_ms: f64) {
        let mean = |(sum, count): (f64, f64)| {
            if count > 0.0 {
                1e3 * sum / count
            } else {
                f64::NAN
            }
        };
        let parts: Vec<String> = Self::NAMES
            .iter()
            .zip(&self.0)
            .map(|((_, label), v)| format!("{label} {:.2}", mean(*v)))
            .collect();
        println!(
            "{:<28} server side, mean ms a frame: {}; outside the server (client, transport) ≈ {:.2} ms of the p50 round trip",
            "",
            parts.join(", "),
            round_trip_ms - mean(self.0[3])
        );
    }
}

fn print_report(label: &str, r: &crate::fleet::load::LoadReport, cpu_seconds: Option<f64>) {
    println!(
        "{label:<28} sessions {:>3}, pipeline {}: {:>7.1} frames/s, round trip p50 {:>7.2} ms, p99 {:>7.2} ms, mean batch {:.2}, {} frames in {:.1} s, {} in-band errors",
        r.sessions,
        r.pipeline,
        r.frames_per_second,
        r.p50_ms,
        r.p99_ms,
        r.mean_batch,
        r.frames,
        r.seconds,
        r.errors
    );
    if r.targets > 1 || cpu_seconds.is_some() {
        let per_step = |v: f64| v / r.target_steps.max(1) as f64;
        let cpu = cpu_seconds.map_or(String::new(), |c| {
            format!(
                "; CPU of this process (server and client) {:.2} ms a target step",
                1e3 * per_step(c)
            )
        });
        println!(
            "{:<28} targets per session {}: {:.1} target steps/s; {:.0} point bytes sent a target step{cpu}",
            "",
            r.targets,
            r.target_steps as f64 / r.seconds,
            per_step(r.bytes_sent as f64),
        );
    }
}

/// CPU time (user + system) this process has used, in seconds; None where /proc is not there.
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name, which is in parentheses and may hold spaces.
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf reads a constant of the running system.
    let per_second = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    (per_second > 0.0).then(|| ticks / per_second)
}

fn bench_load(args: &LoadArgs, config: &Config) -> anyhow::Result<()> {
    use crate::fleet::{Access, Fleet, load};
    anyhow::ensure!(
        args.spawn == args.server.is_empty(),
        "give either --server URL[,URL...] or --spawn"
    );
    anyhow::ensure!(
        args.duration.is_finite() && args.duration > 0.0,
        "--duration must be a positive number of seconds"
    );
    anyhow::ensure!(
        args.sessions
            .iter()
            .chain(&args.targets)
            .chain(&args.pipeline)
            .all(|&n| n > 0),
        "--sessions, --targets and --pipeline must be positive"
    );
    let shapes: Vec<load::Shape> = args
        .targets
        .iter()
        .flat_map(|&targets| {
            args.pipeline.iter().flat_map(move |&pipeline| {
                args.sessions.iter().map(move |&sessions| load::Shape {
                    sessions,
                    targets,
                    pipeline,
                })
            })
        })
        .collect();
    let sequence = load_sequence(args)?;
    let before = in_process_steps(args, config, &sequence, "before")?;
    let duration = std::time::Duration::from_secs_f64(args.duration);
    let points: usize = sequence.frames.iter().map(|f| f.points.len()).sum();
    println!(
        "load: {} frames of {} points on average per session cycle, {:.1} s per measurement",
        sequence.frames.len(),
        points / sequence.frames.len(),
        args.duration
    );
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    let run_id = format!("{:08x}", rand::random::<u32>());
    let connect_timeout = std::time::Duration::from_secs(60);
    // Every measurement, for the comparisons printed at the end.
    let mut reports: Vec<load::LoadReport> = Vec::new();
    runtime.block_on(async {
        if !args.spawn {
            let fleet = Fleet::connect(&args.server, args.access.access(), connect_timeout).await?;
            for &shape in &shapes {
                let r = load::run(&fleet, &sequence, shape, duration, &run_id).await?;
                print_report("server", &r, None);
                reports.push(r);
            }
            return anyhow::Ok(());
        }
        let modes: &[(bool, &str)] = match args.batching {
            Batching::On => &[(true, "batching on")],
            Batching::Off => &[(false, "batching off")],
            Batching::Both => &[(true, "batching on"), (false, "batching off")],
        };
        for &(on, name) in modes {
            let settings = crate::server::ServiceSettings {
                search: args.search,
                candidates: args.candidates,
                scorer: args.scorer,
                models: args.models.clone(),
                workers: args.workers,
                intra_op_threads: args.intra_op_threads,
                max_batch_size: if on { args.max_batch_size } else { 1 },
                max_sessions: 4096,
                state_store: args.state_store.clone(),
                ..Default::default()
            };
            let label = format!("{name} (max batch {})", settings.max_batch_size);
            let server = spawn_server(settings, config).await?;
            let url = format!("http://{}", server.grpc);
            let fleet = Fleet::connect(&[url], Access::default(), connect_timeout).await?;
            for &shape in &shapes {
                let before = resident_mib();
                // The spawned server lives in this process, so its memory is ours: sampled every
                // tenth of the measurement, a leak shows as a climb, a warm-up as a plateau.
                let every = (duration / 10).max(std::time::Duration::from_millis(100));
                let samples = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
                let sampled = samples.clone();
                let sampler = tokio::spawn(async move {
                    let mut tick = tokio::time::interval(every);
                    tick.tick().await;
                    loop {
                        tick.tick().await;
                        if let Some(m) = resident_mib() {
                            sampled.lock().unwrap_or_else(|e| e.into_inner()).push(m);
                        }
                    }
                });
                let stages_before = ServerStages::read(server.http).await?;
                let cpu_before = process_cpu_seconds();
                let id = format!("{run_id}-{on}-{}-{}", shape.targets, shape.pipeline);
                let r = load::run(&fleet, &sequence, shape, duration, &id).await?;
                let cpu = process_cpu_seconds().zip(cpu_before).map(|(a, b)| a - b);
                sampler.abort();
                print_report(&label, &r, cpu);
                ServerStages::read(server.http)
                    .await?
                    .since(&stages_before)
                    .print(r.p50_ms);
                let samples = samples.lock().unwrap_or_else(|e| e.into_inner()).clone();
                if let (Some(b), Some(a)) = (before, resident_mib()) {
                    let series: Vec<String> = samples.iter().map(|m| format!("{m:.0}")).collect();
                    println!(
                        "{:<28} resident memory {b:.1} MiB before, {a:.1} MiB after; every {:.0} s: [{}] MiB",
                        "",
                        every.as_secs_f64(),
                        series.join(", ")
                    );
                }
                reports.push(r);
            }
            if args.alternate > 0 && !on {
                alternate(args, config, &sequence, &fleet, &format!("{run_id}-alternate")).await?;
            }
            drop(fleet);
            let _ = server.stop.send(());
            server.task.await.context("the spawned server panicked")??;
        }
        anyhow::Ok(())
    })?;
    runtime.shutdown_timeout(std::time::Duration::from_millis(100));

    let after = in_process_steps(args, config, &sequence, "after")?;
    // The host's speed drifts over a minute's run: the reference is the mean of both sides.
    let in_process: Vec<(usize, f64)> = before
        .iter()
        .zip(&after)
        .map(|(&(intra, a), &(_, b))| (intra, (a + b) / 2.0))
        .collect();
    print_comparisons(&reports, &in_process);
    Ok(())
}

/// The servers' tracker for stepping in this process: its options and model sets, with
/// `intra` ONNX Runtime threads.
fn in_process_tracker(
    args: &LoadArgs,
    config: &Config,
    intra: usize,
) -> anyhow::Result<(TrackerOptions, Option<crate::learned::ModelSets>)> {
    let options = TrackerOptions {
        search: args.search,
        candidates: args.candidates,
        aggregation: Aggregation::All,
        scorer: args.scorer,
    };
    let dir = args
        .models
        .clone()
        .unwrap_or_else(crate::learned::default_models_dir);
    let sets = crate::compose::open_models(&options, &dir, config, intra)?;
    Ok((options, sets))
}

/// Rounds of the in-process step on every core, then one stream for the same number of frames'
/// time, back to back: each round's ratio of frame rates, and their median.
async fn alternate(
    args: &LoadArgs,
    config: &Config,
    sequence: &crate::fleet::load::LoadSequence,
    fleet: &crate::fleet::Fleet,
    run_id: &str,
) -> anyhow::Result<()> {
    use crate::fleet::load;
    let cores = crate::compose::available_cores();
    let (options, sets) = in_process_tracker(args, config, cores)?;
    let bundle = sets
        .as_ref()
        .map(|s| &**s.for_class(Some(ObjectClass::Car)));
    let duration = std::time::Duration::from_secs_f64(args.duration);
    // Per pipeline depth, each round's ratio of frame rates.
    let mut ratios = vec![Vec::with_capacity(args.alternate); args.pipeline.len()];
    for round in 0..args.alternate {
        let (p50, _, _) = tokio::task::block_in_place(|| {
            load::in_process_latency(
                &config.tracker,
                &options,
                bundle,
                sequence,
                args.in_process_frames,
            )
        })?;
        let mut line = format!(
            "alternating round {}: in-process ({cores} threads) {:.1} frames/s, then 1 stream",
            round + 1,
            1000.0 / p50
        );
        for (depth, &pipeline) in args.pipeline.iter().enumerate() {
            let shape = load::Shape {
                sessions: 1,
                targets: 1,
                pipeline,
            };
            let id = format!("{run_id}-{round}-{pipeline}");
            let r = load::run(fleet, sequence, shape, duration, &id).await?;
            let ratio = r.frames_per_second * p50 / 1000.0;
            line += &format!(
                ", pipeline {pipeline}: {:.1} frames/s = {:.0} %",
                r.frames_per_second,
                100.0 * ratio
            );
            ratios[depth].push(ratio);
        }
        println!("{line}");
    }
    for (ratios, pipeline) in ratios.iter_mut().zip(&args.pipeline) {
        ratios.sort_by(f64::total_cmp);
        println!(
            "alternating, {} rounds: 1 stream, pipeline {pipeline} = {:.0} % of the in-process frame rate (median; {:.0}–{:.0} %)",
            ratios.len(),
            100.0 * load::quantile(ratios, 0.5),
            100.0 * ratios[0],
            100.0 * ratios[ratios.len() - 1]
        );
    }
    Ok(())
}

/// The same tracker stepped in this process on 1 thread and on every core: `(threads, p50 ms)`,
/// each printed; `when` says whether the servers ran before or after.
fn in_process_steps(
    args: &LoadArgs,
    config: &Config,
    sequence: &crate::fleet::load::LoadSequence,
    when: &str,
) -> anyhow::Result<Vec<(usize, f64)>> {
    // One thread is what each worker had with its own pool; every core is what a lone stream
    // gets from the shared pool.
    let mut threads = vec![1, crate::compose::available_cores()];
    threads.dedup();
    let mut steps = Vec::new();
    for intra in threads {
        let (options, sets) = in_process_tracker(args, config, intra)?;
        // The load sessions are Car sessions.
        let bundle = sets
            .as_ref()
            .map(|s| &**s.for_class(Some(ObjectClass::Car)));
        let (p50, p99, n) = crate::fleet::load::in_process_latency(
            &config.tracker,
            &options,
            bundle,
            sequence,
            args.in_process_frames,
        )?;
        println!(
            "in-process step {when} the servers ({:?}, C = {}, scorer {:?}, {intra} intra-op threads): p50 {p50:.2} ms, p99 {p99:.2} ms, {:.1} frames/s over {n} frames",
            args.search,
            args.candidates,
            args.scorer,
            1000.0 / p50
        );
        steps.push((intra, p50));
    }
    Ok(steps)
}

/// The lone stream against the in-process step on every core, and the most concurrent
/// streams against the best throughput of the run and against one in-process step per core.
fn print_comparisons(reports: &[crate::fleet::load::LoadReport], in_process: &[(usize, f64)]) {
    let single: Vec<_> = reports.iter().filter(|r| r.targets == 1).collect();
    if let Some(&(intra, p50)) = in_process.last() {
        for r in single.iter().filter(|r| r.sessions == 1) {
            println!(
                "1-session serving overhead, pipeline {}: gRPC round trip p50 {:.2} ms vs in-process ({intra} threads, mean of before and after) {p50:.2} ms = {:+.1} %; {:.1} frames/s = {:.0} % of the in-process frame rate",
                r.pipeline,
                r.p50_ms,
                (r.p50_ms / p50 - 1.0) * 100.0,
                r.frames_per_second,
                r.frames_per_second * p50 / 10.0
            );
        }
    }
    let most = single.iter().map(|r| r.sessions).max().unwrap_or(0);
    let best = single
        .iter()
        .max_by(|a, b| a.frames_per_second.total_cmp(&b.frames_per_second));
    let (Some(best), true) = (best, most > 1) else {
        return;
    };
    // One thread per core, each stepping its own stream: what the workers could reach with
    // nothing else on the machine.
    let per_core = in_process
        .iter()
        .find(|(intra, _)| *intra == 1)
        .map(|&(_, p50)| crate::compose::available_cores() as f64 * 1000.0 / p50);
    for r in single.iter().filter(|r| r.sessions == most) {
        let against_cores = per_core.map_or(String::new(), |f| {
            format!(
                "; {:.0} % of one in-process 1-thread step per core ({f:.1} frames/s)",
                100.0 * r.frames_per_second / f
            )
        });
        println!(
            "{most} sessions, pipeline {}: {:.1} frames/s = {:.0} % of the best of this run ({:.1} frames/s, {} sessions, pipeline {}){against_cores}",
            r.pipeline,
            r.frames_per_second,
            100.0 * r.frames_per_second / best.frames_per_second,
            best.frames_per_second,
            best.sessions,
            best.pipeline,
        );
    }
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
