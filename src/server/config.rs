//! The service's settings: every knob is a `bevtrack serve` flag with a `BEVTRACK_*` variable.

use std::path::PathBuf;
use std::time::Duration;

use crate::tracker::{Aggregation, ReacquireMode, ScorerKind, SearchKind, TrackerOptions};

/// The paper's RPN setting: the top 16 proposals go to the 3D Siamese scorer.
pub const DEFAULT_CANDIDATES: usize = 16;
/// One: the CPU backends step a batch frame by frame, so a batch only lets one worker hold
/// frames another could step, and makes every other session wait for a whole batch
/// (`bench attack`: a bystander's p99 went to 1.4 s behind batches of 8). GPU backends,
/// where a batch costs about one frame, want more.
pub const DEFAULT_MAX_BATCH_SIZE: usize = 1;
/// About a second of work for two workers; a frame queued further back would mostly miss its
/// deadline, and every queued frame holds its points (up to 3.2 MB).
pub const DEFAULT_MAX_QUEUE_SIZE: usize = 64;
pub const DEFAULT_FRAME_TIMEOUT_MS: u64 = 5_000;
pub const DEFAULT_MAX_SESSIONS: usize = 1024;
/// Room for every object in view: the busiest frame of KITTI's tracking labels holds 21
/// labelled objects (scene 16), and a scene's evaluation holds only the tracklets in view.
pub const DEFAULT_MAX_TARGETS_PER_SESSION: usize = 64;
pub const DEFAULT_SESSION_IDLE_TIMEOUT_MS: u64 = 30_000;
/// A full HDL-64E frame has about 120–130k points.
pub const DEFAULT_MAX_POINTS: usize = 200_000;
/// Room in a message or body for everything besides its points (box, settings, ids).
pub const MESSAGE_OVERHEAD_BYTES: usize = 64 * 1024;
/// The longest JSON point row a client plausibly sends: four numbers of up to 24 characters
/// (`-1.2345678901234567e-05`, Python's repr of a float32 cast to double) with brackets,
/// commas and a space.
pub const JSON_BYTES_PER_POINT: usize = 4 * 24 + 8;
/// HTTP bodies read and parsed at once; the others wait (TEI's permits). Two, one per core
/// of the machines this is built for: a parse is CPU work on a blocking thread, and more at
/// once only take the cores from the workers.
pub const DEFAULT_MAX_CONCURRENT_DECODES: usize = 2;
pub const DEFAULT_SHUTDOWN_GRACE_MS: u64 = 10_000;
/// The largest KITTI objects (trams, trucks) are under 20 m long.
pub const DEFAULT_MAX_BOX_SIZE_M: f64 = 30.0;
/// Boxes are in the sensor's frame and an HDL-64E sees to about 120 m: 500 m leaves room for
/// longer-range sensors.
pub const DEFAULT_MAX_BOX_POSITION_M: f64 = 500.0;

#[derive(Clone, clap::Args)]
pub struct ServiceSettings {
    /// Proposal generator: the learned BEV RPN, or a classical search space.
    #[arg(long, value_enum, default_value = "rpn", env = "BEVTRACK_SEARCH")]
    pub search: SearchKind,
    /// Candidates per frame.
    #[arg(long, default_value_t = DEFAULT_CANDIDATES, env = "BEVTRACK_CANDIDATES")]
    pub candidates: usize,
    /// Model point cloud aggregation.
    #[arg(long, value_enum, default_value = "all", env = "BEVTRACK_AGGREGATION")]
    pub aggregation: Aggregation,
    /// Candidate scorer: the learned 3D Siamese PointNet, or the Chamfer distance.
    #[arg(long, value_enum, default_value = "siamese", env = "BEVTRACK_SCORER")]
    pub scorer: ScorerKind,
    /// While a session's track is LOST: off, tiles or scan (docs/lost.md); default: `[lost]
    /// reacquire` of the configuration. A session may choose its own (`Start.reacquire`).
    #[arg(long, value_enum, value_name = "MODE", env = "BEVTRACK_REACQUIRE")]
    pub reacquire: Option<ReacquireMode>,
    /// Judge no step: no confidence, every track TRACKING (the paper's tracker).
    #[arg(long, env = "BEVTRACK_NO_LOST")]
    pub no_lost: bool,
    /// Model directory, needed by `--search rpn` and `--scorer siamese`: one set per class
    /// (`Car/`, `Van/`, `Pedestrian/`, `Cyclist/`, each a manifest.json + graphs; a session runs
    /// on its class's set, or Car's where its class has none), or one exported set for every
    /// class (default: `models/` of the source tree).
    #[arg(long, value_name = "DIR", env = "BEVTRACK_MODELS")]
    pub models: Option<PathBuf>,
    /// Worker threads stepping batches (default: one per CPU core).
    #[arg(long, env = "BEVTRACK_WORKERS")]
    pub workers: Option<usize>,
    /// ONNX Runtime intra-op threads of each worker's sessions; 0 (the default): every worker
    /// runs on the process's one pool of a thread per core, so a lone stream gets every core
    /// and many streams share them without oversubscription.
    #[arg(long, default_value_t = crate::infer::SHARED_POOL, env = "BEVTRACK_INTRA_OP_THREADS")]
    pub intra_op_threads: usize,
    /// Most frames (of distinct sessions) stepped together.
    #[arg(long, default_value_t = DEFAULT_MAX_BATCH_SIZE, env = "BEVTRACK_MAX_BATCH_SIZE")]
    pub max_batch_size: usize,
    /// How long the batcher waits for more frames once it has one (0: take what is queued).
    /// On a CPU a batch costs the sum of its frames, so waiting only adds latency.
    #[arg(long, default_value_t = 0, env = "BEVTRACK_MAX_QUEUE_DELAY_US")]
    pub max_queue_delay_us: u64,
    /// Frames waiting for a worker beyond which new frames are refused (RESOURCE_EXHAUSTED).
    #[arg(long, default_value_t = DEFAULT_MAX_QUEUE_SIZE, env = "BEVTRACK_MAX_QUEUE_SIZE")]
    pub max_queue_size: usize,
    /// A frame not stepped this long after it arrived is dropped (DEADLINE_EXCEEDED); a
    /// shorter gRPC deadline wins.
    #[arg(long, default_value_t = DEFAULT_FRAME_TIMEOUT_MS, env = "BEVTRACK_FRAME_TIMEOUT_MS")]
    pub frame_timeout_ms: u64,
    /// Sessions held at once; more are refused (RESOURCE_EXHAUSTED).
    #[arg(long, default_value_t = DEFAULT_MAX_SESSIONS, env = "BEVTRACK_MAX_SESSIONS")]
    pub max_sessions: usize,
    /// Targets one session may follow at once (a start's list and those added later); a
    /// target holds its model point cloud (at most 8,192 points) and its generator's state.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_MAX_TARGETS_PER_SESSION, env = "BEVTRACK_MAX_TARGETS_PER_SESSION")]
    pub max_targets_per_session: usize,
    /// Targets held over all sessions (a single-target session holds one): with the default,
    /// the sessions' memory stays what --max-sessions single-target sessions take.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_MAX_SESSIONS, env = "BEVTRACK_MAX_TARGETS")]
    pub max_targets: usize,
    /// A session without frames for this long is evicted.
    #[arg(long, default_value_t = DEFAULT_SESSION_IDLE_TIMEOUT_MS, env = "BEVTRACK_SESSION_IDLE_TIMEOUT_MS")]
    pub session_idle_timeout_ms: u64,
    /// Most points in one frame.
    #[arg(long, default_value_t = DEFAULT_MAX_POINTS, env = "BEVTRACK_MAX_POINTS_PER_FRAME")]
    pub max_points_per_frame: usize,
    /// Largest side (m) of a box a client sends; larger boxes are refused (INVALID_ARGUMENT).
    #[arg(long = "max-box-size", value_name = "M", default_value_t = DEFAULT_MAX_BOX_SIZE_M, env = "BEVTRACK_MAX_BOX_SIZE")]
    pub max_box_size_m: f64,
    /// Largest |x|, |y|, |z| (m) of a box centre a client sends.
    #[arg(long = "max-box-position", value_name = "M", default_value_t = DEFAULT_MAX_BOX_POSITION_M, env = "BEVTRACK_MAX_BOX_POSITION")]
    pub max_box_position_m: f64,
    /// Largest gRPC message and HTTP body accepted (default: what `--max-points-per-frame`
    /// points need, packed for gRPC — 16 bytes a point — and as JSON rows for HTTP —
    /// 104 bytes a point — plus 64 KiB).
    #[arg(long, env = "BEVTRACK_MAX_MESSAGE_BYTES")]
    pub max_message_bytes: Option<usize>,
    /// Request bodies and messages whose points are read and decoded at once; further ones
    /// wait (up to their deadline) rather than allocate.
    #[arg(long, default_value_t = DEFAULT_MAX_CONCURRENT_DECODES, env = "BEVTRACK_MAX_CONCURRENT_DECODES")]
    pub max_concurrent_decodes: usize,
    /// The key of tenant `default`: data-plane calls need `authorization: Bearer <key>` once a
    /// key is configured (health and metrics stay open).
    #[arg(long, env = "BEVTRACK_API_KEY", hide_env_values = true)]
    pub api_key: Option<String>,
    /// API keys of several tenants, one `TENANT KEY [sessions=N] [fps=N]` a line; reread on
    /// SIGHUP. A session belongs to the tenant whose key created it (docs/serving.md#security).
    #[arg(long, value_name = "FILE", env = "BEVTRACK_API_KEYS_FILE")]
    pub api_keys_file: Option<PathBuf>,
    /// Sessions one tenant may hold (default: a quarter of --max-sessions when several tenants
    /// are configured, else all of them).
    #[arg(long, value_name = "N", env = "BEVTRACK_MAX_SESSIONS_PER_TENANT")]
    pub max_sessions_per_tenant: Option<usize>,
    /// Frames per second one tenant may send over all its sessions (0: unlimited).
    #[arg(
        long,
        value_name = "N",
        default_value_t = 0,
        env = "BEVTRACK_MAX_FRAMES_PER_SECOND_PER_TENANT"
    )]
    pub max_frames_per_second_per_tenant: u32,
    /// PEM certificate chain: both listeners serve TLS (needs --tls-key).
    #[arg(long, value_name = "FILE", env = "BEVTRACK_TLS_CERT")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key (PKCS#8, PKCS#1 or SEC1) of --tls-cert.
    #[arg(long, value_name = "FILE", env = "BEVTRACK_TLS_KEY")]
    pub tls_key: Option<PathBuf>,
    /// On SIGTERM / Ctrl-C: time between readiness going off and the listeners closing, so load
    /// balancers stop routing here first.
    #[arg(long, default_value_t = 0, env = "BEVTRACK_DRAIN_DELAY_MS")]
    pub drain_delay_ms: u64,
    /// The most a shutdown may take, from the signal to exit.
    #[arg(long, default_value_t = DEFAULT_SHUTDOWN_GRACE_MS, env = "BEVTRACK_SHUTDOWN_GRACE_MS")]
    pub shutdown_grace_ms: u64,
    /// Keep each session's snapshot in this Redis or Valkey (`redis://HOST:PORT[/DB]`) after
    /// every frame, so that another server sharing it can take the session over when this one
    /// is gone (docs/serving.md#sessions-that-survive-their-server). Unset: memory only.
    #[arg(
        long,
        value_name = "URL",
        env = "BEVTRACK_STATE_STORE",
        hide_env_values = true
    )]
    pub state_store: Option<String>,
    /// Start memory-only when the state store cannot be reached at start (default: refuse to
    /// start).
    #[arg(long, env = "BEVTRACK_STATE_STORE_OPTIONAL")]
    pub state_store_optional: bool,
}

impl std::fmt::Debug for ServiceSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ServiceSettings")
            .field("search", &self.search)
            .field("candidates", &self.candidates)
            .field("aggregation", &self.aggregation)
            .field("scorer", &self.scorer)
            .field("reacquire", &self.reacquire)
            .field("no_lost", &self.no_lost)
            .field("models", &self.models)
            .field("workers", &self.workers)
            .field("intra_op_threads", &self.intra_op_threads)
            .field("max_batch_size", &self.max_batch_size)
            .field("max_queue_delay_us", &self.max_queue_delay_us)
            .field("max_queue_size", &self.max_queue_size)
            .field("frame_timeout_ms", &self.frame_timeout_ms)
            .field("max_sessions", &self.max_sessions)
            .field("max_targets_per_session", &self.max_targets_per_session)
            .field("max_targets", &self.max_targets)
            .field("session_idle_timeout_ms", &self.session_idle_timeout_ms)
            .field("max_points_per_frame", &self.max_points_per_frame)
            .field("max_box_size_m", &self.max_box_size_m)
            .field("max_box_position_m", &self.max_box_position_m)
            .field("max_message_bytes", &self.max_message_bytes)
            .field("max_concurrent_decodes", &self.max_concurrent_decodes)
            .field("api_key", &self.api_key.as_ref().map(|_| "<redacted>"))
            .field("api_keys_file", &self.api_keys_file)
            .field("max_sessions_per_tenant", &self.max_sessions_per_tenant)
            .field(
                "max_frames_per_second_per_tenant",
                &self.max_frames_per_second_per_tenant,
            )
            .field("tls_cert", &self.tls_cert)
            .field("tls_key", &self.tls_key)
            .field("drain_delay_ms", &self.drain_delay_ms)
            .field("shutdown_grace_ms", &self.shutdown_grace_ms)
            .field(
                "state_store",
                &self.state_store.as_ref().map(|_| "<redacted>"),
            )
            .field("state_store_optional", &self.state_store_optional)
            .finish()
    }
}

impl Default for ServiceSettings {
    fn default() -> Self {
        ServiceSettings {
            search: SearchKind::Rpn,
            candidates: DEFAULT_CANDIDATES,
            aggregation: Aggregation::All,
            scorer: ScorerKind::Siamese,
            reacquire: None,
            no_lost: false,
            models: None,
            workers: None,
            intra_op_threads: crate::infer::SHARED_POOL,
            max_batch_size: DEFAULT_MAX_BATCH_SIZE,
            max_queue_delay_us: 0,
            max_queue_size: DEFAULT_MAX_QUEUE_SIZE,
            frame_timeout_ms: DEFAULT_FRAME_TIMEOUT_MS,
            max_sessions: DEFAULT_MAX_SESSIONS,
            max_targets_per_session: DEFAULT_MAX_TARGETS_PER_SESSION,
            max_targets: DEFAULT_MAX_SESSIONS,
            session_idle_timeout_ms: DEFAULT_SESSION_IDLE_TIMEOUT_MS,
            max_points_per_frame: DEFAULT_MAX_POINTS,
            max_box_size_m: DEFAULT_MAX_BOX_SIZE_M,
            max_box_position_m: DEFAULT_MAX_BOX_POSITION_M,
            max_message_bytes: None,
            max_concurrent_decodes: DEFAULT_MAX_CONCURRENT_DECODES,
            api_key: None,
            api_keys_file: None,
            max_sessions_per_tenant: None,
            max_frames_per_second_per_tenant: 0,
            tls_cert: None,
            tls_key: None,
            drain_delay_ms: 0,
            shutdown_grace_ms: DEFAULT_SHUTDOWN_GRACE_MS,
            state_store: None,
            state_store_optional: false,
        }
    }
}

impl ServiceSettings {
    pub fn tracker_options(&self) -> TrackerOptions {
        TrackerOptions {
            search: self.search,
            candidates: self.candidates,
            aggregation: self.aggregation,
            scorer: self.scorer,
        }
    }

    /// The model directory: `--models`, else [`crate::learned::default_models_dir`].
    pub fn models_dir(&self) -> PathBuf {
        self.models
            .clone()
            .unwrap_or_else(crate::learned::default_models_dir)
    }

    pub fn workers(&self) -> usize {
        self.workers
            .unwrap_or_else(crate::compose::available_cores)
            .max(1)
    }

    /// The largest gRPC message: `--max-message-bytes`, else packed points plus overhead.
    pub fn grpc_message_limit(&self) -> usize {
        self.max_message_bytes.unwrap_or_else(|| {
            self.max_points_per_frame
                .saturating_mul(16)
                .saturating_add(MESSAGE_OVERHEAD_BYTES)
        })
    }

    /// The largest HTTP body: `--max-message-bytes`, else JSON point rows plus overhead.
    pub fn http_body_limit(&self) -> usize {
        self.max_message_bytes.unwrap_or_else(|| {
            self.max_points_per_frame
                .saturating_mul(JSON_BYTES_PER_POINT)
                .saturating_add(MESSAGE_OVERHEAD_BYTES)
        })
    }

    /// Frames admitted and not yet answered, server-wide: a full queue plus a batch per
    /// worker. Each holds its decoded points, so this bounds their memory.
    pub fn max_frames_in_flight(&self) -> usize {
        self.max_queue_size
            .saturating_add(self.workers().saturating_mul(self.max_batch_size))
    }

    pub fn frame_timeout(&self) -> Duration {
        Duration::from_millis(self.frame_timeout_ms)
    }

    pub fn session_idle_timeout(&self) -> Duration {
        Duration::from_millis(self.session_idle_timeout_ms)
    }

    /// Rejects settings the server cannot run with, naming the flag.
    pub fn validate(&self) -> crate::Result<()> {
        let positive = [
            ("--candidates", self.candidates),
            ("--max-batch-size", self.max_batch_size),
            ("--max-queue-size", self.max_queue_size),
            ("--max-sessions", self.max_sessions),
            ("--max-targets-per-session", self.max_targets_per_session),
            ("--max-targets", self.max_targets),
            ("--max-points-per-frame", self.max_points_per_frame),
            ("--max-message-bytes", self.max_message_bytes.unwrap_or(1)),
            ("--max-concurrent-decodes", self.max_concurrent_decodes),
        ];
        for (flag, v) in positive {
            if v == 0 {
                return Err(crate::Error::InvalidArgument(format!(
                    "{flag} must be positive"
                )));
            }
        }
        if self.workers == Some(0) {
            return Err(crate::Error::InvalidArgument(
                "--workers must be positive".into(),
            ));
        }
        for (flag, v) in [
            ("--max-box-size", self.max_box_size_m),
            ("--max-box-position", self.max_box_position_m),
        ] {
            if !(v.is_finite() && v >= super::input::MIN_BOX_SIZE_M) {
                return Err(crate::Error::InvalidArgument(format!(
                    "{flag} must be a finite length of at least {} m, got {v}",
                    super::input::MIN_BOX_SIZE_M
                )));
            }
        }
        if self.session_idle_timeout_ms == 0 || self.frame_timeout_ms == 0 {
            return Err(crate::Error::InvalidArgument(
                "--session-idle-timeout-ms and --frame-timeout-ms must be positive".into(),
            ));
        }
        if self.api_key.as_deref() == Some("") {
            return Err(crate::Error::InvalidArgument(
                "--api-key / BEVTRACK_API_KEY is set but empty".into(),
            ));
        }
        if self.max_sessions_per_tenant == Some(0) {
            return Err(crate::Error::InvalidArgument(
                "--max-sessions-per-tenant must be positive (leave it unset for the default)"
                    .into(),
            ));
        }
        match (&self.tls_cert, &self.tls_key) {
            (Some(_), None) => {
                return Err(crate::Error::InvalidArgument(
                    "--tls-cert is set but --tls-key is not: give both PEM files, or neither to serve plaintext".into(),
                ));
            }
            (None, Some(_)) => {
                return Err(crate::Error::InvalidArgument(
                    "--tls-key is set but --tls-cert is not: give both PEM files, or neither to serve plaintext".into(),
                ));
            }
            _ => {}
        }
        Ok(())
    }
}
