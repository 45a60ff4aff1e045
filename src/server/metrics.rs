//! The service's Prometheus metrics, rendered as text exposition format at `/metrics`.
//!
//! A small per-server registry instead of the `metrics` crate's process-global recorder: several
//! servers in one process (the integration tests) must not share counters. Names and types are
//! listed in docs/serving.md#metrics, all with the `bevtrack_` prefix; no label ever carries a session id.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::Mutex;
use std::sync::PoisonError;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::time::Duration;

use crate::tracker::TrackState;

#[derive(Debug, Default)]
pub struct Counter(AtomicU64);

impl Counter {
    pub fn inc(&self) {
        self.add(1);
    }
    pub fn add(&self, n: u64) {
        self.0.fetch_add(n, Ordering::Relaxed);
    }
    pub fn get(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

#[derive(Debug, Default)]
pub struct Gauge(AtomicI64);

impl Gauge {
    pub fn inc(&self) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }
    pub fn dec(&self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
    pub fn add(&self, n: i64) {
        self.0.fetch_add(n, Ordering::Relaxed);
    }
    pub fn sub(&self, n: i64) {
        self.0.fetch_sub(n, Ordering::Relaxed);
    }
    pub fn set(&self, v: i64) {
        self.0.store(v, Ordering::Relaxed);
    }
    pub fn get(&self) -> i64 {
        self.0.load(Ordering::Relaxed)
    }
}

/// A cumulative histogram with fixed upper bounds (plus +Inf).
#[derive(Debug)]
pub struct Histogram {
    bounds: Vec<f64>,
    /// Per-bucket (non-cumulative) counts; the last one is +Inf.
    counts: Vec<AtomicU64>,
    sum_bits: AtomicU64,
    count: AtomicU64,
}

impl Histogram {
    pub fn new(bounds: &[f64]) -> Histogram {
        Histogram {
            bounds: bounds.to_vec(),
            counts: (0..=bounds.len()).map(|_| AtomicU64::new(0)).collect(),
            sum_bits: AtomicU64::new(0f64.to_bits()),
            count: AtomicU64::new(0),
        }
    }

    pub fn observe(&self, v: f64) {
        let i = self
            .bounds
            .iter()
            .position(|b| v <= *b)
            .unwrap_or(self.bounds.len());
        self.counts[i].fetch_add(1, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
        // No atomic f64 add: retry a compare-exchange on the bit pattern.
        let mut old = self.sum_bits.load(Ordering::Relaxed);
        loop {
            let new = (f64::from_bits(old) + v).to_bits();
            match self.sum_bits.compare_exchange_weak(
                old,
                new,
                Ordering::Relaxed,
                Ordering::Relaxed,
            ) {
                Ok(_) => break,
                Err(current) => old = current,
            }
        }
    }

    pub fn observe_duration(&self, d: Duration) {
        self.observe(d.as_secs_f64());
    }

    pub fn count(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
    }

    fn render(&self, out: &mut String, name: &str, help: &str) {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} histogram");
        let mut cumulative = 0;
        for (bound, c) in self.bounds.iter().zip(&self.counts) {
            cumulative += c.load(Ordering::Relaxed);
            let _ = writeln!(out, "{name}_bucket{{le=\"{bound}\"}} {cumulative}");
        }
        cumulative += self.counts[self.bounds.len()].load(Ordering::Relaxed);
        let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {cumulative}");
        let sum = f64::from_bits(self.sum_bits.load(Ordering::Relaxed));
        let _ = writeln!(out, "{name}_sum {sum}\n{name}_count {cumulative}");
    }
}

/// Workers per tenant: how many step its frames now, and the most it was given while other
/// tenants were active (the share cap of `share.rs` holds when that is at most
/// `ceil(workers / active tenants)`). Tenants come from the keys file, so the labels are as
/// few as its lines.
#[derive(Debug, Default)]
pub struct TenantWorkers(Mutex<BTreeMap<String, (usize, usize)>>);

impl TenantWorkers {
    /// `tenant` holds `busy` workers now; `shared`: other tenants are active.
    pub fn record(&self, tenant: &str, busy: usize, shared: bool) {
        let mut map = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        let entry = map.entry(tenant.to_string()).or_default();
        entry.0 = busy;
        if shared {
            entry.1 = entry.1.max(busy);
        }
    }

    fn render(&self, out: &mut String) {
        let map = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        let _ = writeln!(
            out,
            "# HELP bevtrack_tenant_workers_busy Workers stepping frames of the tenant now.\n# TYPE bevtrack_tenant_workers_busy gauge"
        );
        for (tenant, (busy, _)) in map.iter() {
            let _ = writeln!(
                out,
                "bevtrack_tenant_workers_busy{{tenant=\"{}\"}} {busy}",
                escape_label(tenant)
            );
        }
        let _ = writeln!(
            out,
            "# HELP bevtrack_tenant_workers_shared_peak The most workers the tenant was given at once while other tenants were active.\n# TYPE bevtrack_tenant_workers_shared_peak gauge"
        );
        for (tenant, (_, peak)) in map.iter() {
            let _ = writeln!(
                out,
                "bevtrack_tenant_workers_shared_peak{{tenant=\"{}\"}} {peak}",
                escape_label(tenant)
            );
        }
    }
}

/// What happened to one frame request (the `outcome` label of `bevtrack_frames_total`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Ok,
    /// A duplicate seq answered from the last response.
    Replayed,
    Invalid,
    NotFound,
    OutOfOrder,
    Overloaded,
    Deadline,
    Unavailable,
    Error,
}

impl Outcome {
    pub const ALL: [Outcome; 9] = [
        Outcome::Ok,
        Outcome::Replayed,
        Outcome::Invalid,
        Outcome::NotFound,
        Outcome::OutOfOrder,
        Outcome::Overloaded,
        Outcome::Deadline,
        Outcome::Unavailable,
        Outcome::Error,
    ];

    pub fn label(self) -> &'static str {
        match self {
            Outcome::Ok => "ok",
            Outcome::Replayed => "replayed",
            Outcome::Invalid => "invalid",
            Outcome::NotFound => "not_found",
            Outcome::OutOfOrder => "out_of_order",
            Outcome::Overloaded => "overloaded",
            Outcome::Deadline => "deadline",
            Outcome::Unavailable => "unavailable",
            Outcome::Error => "error",
        }
    }

    pub fn of_error(e: &super::error::ServiceError) -> Outcome {
        use super::error::ServiceError as E;
        match e {
            E::InvalidArgument(_) | E::PayloadTooLarge(_) => Outcome::Invalid,
            E::NotFound(_) => Outcome::NotFound,
            E::FailedPrecondition(_) | E::AlreadyExists(_) | E::Moved(_) => Outcome::OutOfOrder,
            E::Overloaded { .. } => Outcome::Overloaded,
            E::DeadlineExceeded(_) => Outcome::Deadline,
            E::Unavailable(_) => Outcome::Unavailable,
            E::Unauthenticated(_)
            | E::Internal(_)
            | E::StepFailed(_)
            | E::TargetFailed(_)
            | E::SessionFailed(_)
            | E::DataLoss(_) => Outcome::Error,
        }
    }
}

/// Latency buckets (seconds): 0.5 ms to 10 s, roughly ×2–2.5 apart.
const LATENCY_BUCKETS: [f64; 14] = [
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
];
const BATCH_BUCKETS: [f64; 8] = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0];

/// Every metric of one server.
#[derive(Debug)]
pub struct Metrics {
    frames: [Counter; Outcome::ALL.len()],
    /// From a frame's arrival to its response.
    pub frame_seconds: Histogram,
    /// Decoding and validating a frame's points.
    pub decode_seconds: Histogram,
    /// Waiting in the queue and the batcher.
    pub queue_seconds: Histogram,
    /// One batch's tracker step.
    pub inference_seconds: Histogram,
    pub batch_size: Histogram,
    /// Frames stepped (Triton's inference count) and batches executed (execution count):
    /// their ratio is the mean batch size.
    pub inference_count: Counter,
    pub execution_count: Counter,
    pub queue_depth: Gauge,
    pub workers_busy: Gauge,
    pub sessions_active: Gauge,
    /// Targets of the open sessions (a single-target session counts one); set from the
    /// registry when the metrics are read.
    pub targets_active: Gauge,
    pub sessions_started: Counter,
    pub sessions_closed: Counter,
    pub sessions_evicted_idle: Counter,
    pub sessions_evicted_drain: Counter,
    /// New sessions refused because the server holds `max_sessions`.
    pub sessions_rejected: Counter,
    /// Sessions closed because their tracker step panicked.
    pub sessions_evicted_failed: Counter,
    /// Waiting for a decode permit before a body or message is decoded.
    pub decode_wait_seconds: Histogram,
    /// Refusals by a tenant's quota (docs/serving.md#quotas).
    pub quota_rejected_sessions: Counter,
    pub quota_rejected_frames: Counter,
    pub tenant_workers: TenantWorkers,
    /// Times the batcher kept an idle worker back because every waiting frame's tenant held
    /// its share of the workers.
    pub share_deferrals: Counter,
    /// Stream messages read (and frames decoded) while the stream's last frame was in flight.
    pub frames_read_ahead: Counter,
    /// Track state changes of sessions (TRACKING, LOST, REACQUIRED), by from and to.
    pub transitions: StateTransitions,
    /// The state store's figures (rendered once a store is configured).
    pub store: StoreMetrics,
    build_info: Vec<(&'static str, String)>,
}

/// Snapshot sizes (bytes): 1 KiB to 16 MiB, ×4 apart.
const SNAPSHOT_BYTES_BUCKETS: [f64; 8] = [
    1024.0, 4096.0, 16384.0, 65536.0, 262144.0, 1048576.0, 4194304.0, 16777216.0,
];

/// What the state store did (`serve --state-store`, docs/serving.md#sessions-that-survive-their-server).
#[derive(Debug)]
pub struct StoreMetrics {
    pub enabled: std::sync::atomic::AtomicBool,
    /// 1 while the last write or read reached the store.
    pub up: Gauge,
    pub writes_ok: Counter,
    /// Writes refused because another server had taken the session over.
    pub writes_moved: Counter,
    /// Writes that did not reach the store (the frame was answered all the same).
    pub writes_failed: Counter,
    pub write_seconds: Histogram,
    pub snapshot_bytes: Histogram,
    /// Sessions this server took over from the store, and how long each takeover took.
    pub taken_over: Counter,
    pub takeover_seconds: Histogram,
}

impl Default for StoreMetrics {
    fn default() -> Self {
        StoreMetrics {
            enabled: Default::default(),
            up: Gauge::default(),
            writes_ok: Counter::default(),
            writes_moved: Counter::default(),
            writes_failed: Counter::default(),
            write_seconds: Histogram::new(&LATENCY_BUCKETS),
            snapshot_bytes: Histogram::new(&SNAPSHOT_BYTES_BUCKETS),
            taken_over: Counter::default(),
            takeover_seconds: Histogram::new(&LATENCY_BUCKETS),
        }
    }
}

impl StoreMetrics {
    /// The store answered: up again, if it was down.
    pub fn answered(&self) {
        if self.up.get() != 1 {
            self.up.set(1);
            tracing::info!("state store reachable again; snapshots resume");
        }
    }

    /// The store did not answer: down, said once.
    pub fn failed(&self, e: &dyn std::fmt::Display) {
        if self.up.get() != 0 {
            self.up.set(0);
            tracing::warn!(error = %e, "state store unreachable; frames go on, but sessions are not saved until it is back");
        }
    }

    fn render(&self, out: &mut String) {
        if !self.enabled.load(Ordering::Relaxed) {
            return;
        }
        let _ = writeln!(
            out,
            "# HELP bevtrack_state_store_up Whether the state store answered the last request.\n# TYPE bevtrack_state_store_up gauge\nbevtrack_state_store_up {}",
            self.up.get()
        );
        let _ = writeln!(
            out,
            "# HELP bevtrack_snapshot_writes_total Session snapshots written after a frame, by result.\n# TYPE bevtrack_snapshot_writes_total counter\nbevtrack_snapshot_writes_total{{result=\"ok\"}} {}\nbevtrack_snapshot_writes_total{{result=\"moved\"}} {}\nbevtrack_snapshot_writes_total{{result=\"failed\"}} {}",
            self.writes_ok.get(),
            self.writes_moved.get(),
            self.writes_failed.get()
        );
        self.write_seconds.render(
            out,
            "bevtrack_snapshot_write_seconds",
            "Writing one session snapshot to the state store.",
        );
        self.snapshot_bytes.render(
            out,
            "bevtrack_snapshot_bytes",
            "Size of the session snapshots written.",
        );
        let _ = writeln!(
            out,
            "# HELP bevtrack_sessions_taken_over_total Sessions continued here from another server's snapshot.\n# TYPE bevtrack_sessions_taken_over_total counter\nbevtrack_sessions_taken_over_total {}",
            self.taken_over.get()
        );
        self.takeover_seconds.render(
            out,
            "bevtrack_takeover_seconds",
            "Taking one session over from the state store.",
        );
    }
}

/// A counter per (from, to) pair of different track states.
#[derive(Debug, Default)]
pub struct StateTransitions([[Counter; 3]; 3]);

const STATES: [TrackState; 3] = [
    TrackState::Tracking,
    TrackState::Lost,
    TrackState::Reacquired,
];

impl StateTransitions {
    fn index(s: TrackState) -> usize {
        STATES.iter().position(|t| *t == s).unwrap_or(0)
    }

    /// Counts a session's step from `from` to `to` (nothing when they are equal).
    pub fn record(&self, from: TrackState, to: TrackState) {
        if from != to {
            self.0[Self::index(from)][Self::index(to)].inc();
        }
    }

    pub fn get(&self, from: TrackState, to: TrackState) -> u64 {
        self.0[Self::index(from)][Self::index(to)].get()
    }

    fn render(&self, out: &mut String) {
        let name = "bevtrack_track_state_transitions_total";
        let _ = writeln!(
            out,
            "# HELP {name} Sessions whose track changed state (docs/lost.md).\n# TYPE {name} counter"
        );
        for from in STATES {
            for to in STATES.into_iter().filter(|t| *t != from) {
                let _ = writeln!(
                    out,
                    "{name}{{from=\"{from}\",to=\"{to}\"}} {}",
                    self.get(from, to)
                );
            }
        }
    }
}

impl Metrics {
    pub fn new(backend: &str, model_version: &str) -> Metrics {
        Metrics {
            frames: Default::default(),
            frame_seconds: Histogram::new(&LATENCY_BUCKETS),
            decode_seconds: Histogram::new(&LATENCY_BUCKETS),
            queue_seconds: Histogram::new(&LATENCY_BUCKETS),
            inference_seconds: Histogram::new(&LATENCY_BUCKETS),
            batch_size: Histogram::new(&BATCH_BUCKETS),
            inference_count: Counter::default(),
            execution_count: Counter::default(),
            queue_depth: Gauge::default(),
            workers_busy: Gauge::default(),
            sessions_active: Gauge::default(),
            targets_active: Gauge::default(),
            sessions_started: Counter::default(),
            sessions_closed: Counter::default(),
            sessions_evicted_idle: Counter::default(),
            sessions_evicted_drain: Counter::default(),
            sessions_rejected: Counter::default(),
            sessions_evicted_failed: Counter::default(),
            decode_wait_seconds: Histogram::new(&LATENCY_BUCKETS),
            quota_rejected_sessions: Counter::default(),
            quota_rejected_frames: Counter::default(),
            tenant_workers: TenantWorkers::default(),
            share_deferrals: Counter::default(),
            frames_read_ahead: Counter::default(),
            transitions: StateTransitions::default(),
            store: StoreMetrics::default(),
            build_info: vec![
                ("version", env!("CARGO_PKG_VERSION").to_string()),
                ("backend", backend.to_string()),
                ("model_version", model_version.to_string()),
            ],
        }
    }

    pub fn frame(&self, outcome: Outcome) -> &Counter {
        let i = Outcome::ALL
            .iter()
            .position(|o| *o == outcome)
            .unwrap_or(Outcome::ALL.len() - 1);
        &self.frames[i]
    }

    /// Counts a frame that failed, under the outcome its error maps to.
    pub fn frame_rejected(&self, e: &super::error::ServiceError) {
        self.frame(Outcome::of_error(e)).inc();
    }

    /// The Prometheus text exposition (format 0.0.4).
    pub fn render(&self) -> String {
        let mut out = String::with_capacity(8 * 1024);
        let counter = |out: &mut String, name: &str, help: &str, v: u64| {
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} counter\n{name} {v}"
            );
        };
        let gauge = |out: &mut String, name: &str, help: &str, v: i64| {
            let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} gauge\n{name} {v}");
        };

        let _ = writeln!(
            out,
            "# HELP bevtrack_frames_total Frame requests by outcome.\n# TYPE bevtrack_frames_total counter"
        );
        for (o, c) in Outcome::ALL.iter().zip(&self.frames) {
            let _ = writeln!(
                out,
                "bevtrack_frames_total{{outcome=\"{}\"}} {}",
                o.label(),
                c.get()
            );
        }
        self.frame_seconds.render(
            &mut out,
            "bevtrack_frame_duration_seconds",
            "From a frame's arrival to its response.",
        );
        self.decode_seconds.render(
            &mut out,
            "bevtrack_decode_duration_seconds",
            "Decoding and validating a frame's points.",
        );
        self.decode_wait_seconds.render(
            &mut out,
            "bevtrack_decode_wait_seconds",
            "Time a request waited for a decode permit before its points were read.",
        );
        self.queue_seconds.render(
            &mut out,
            "bevtrack_queue_duration_seconds",
            "Time a frame waited in the queue and the batcher.",
        );
        self.inference_seconds.render(
            &mut out,
            "bevtrack_inference_duration_seconds",
            "Time one batch spent in the tracker step.",
        );
        self.batch_size.render(
            &mut out,
            "bevtrack_batch_size",
            "Frames per executed batch.",
        );
        counter(
            &mut out,
            "bevtrack_inference_count_total",
            "Frames stepped by the tracker.",
            self.inference_count.get(),
        );
        counter(
            &mut out,
            "bevtrack_execution_count_total",
            "Batches executed (inference count / execution count = mean batch size).",
            self.execution_count.get(),
        );
        gauge(
            &mut out,
            "bevtrack_queue_depth",
            "Frames waiting for a worker.",
            self.queue_depth.get(),
        );
        gauge(
            &mut out,
            "bevtrack_workers_busy",
            "Workers stepping a batch now.",
            self.workers_busy.get(),
        );
        gauge(
            &mut out,
            "bevtrack_sessions_active",
            "Open tracking sessions.",
            self.sessions_active.get(),
        );
        gauge(
            &mut out,
            "bevtrack_targets_active",
            "Targets of the open sessions (a single-target session holds one).",
            self.targets_active.get(),
        );
        counter(
            &mut out,
            "bevtrack_sessions_started_total",
            "Sessions created.",
            self.sessions_started.get(),
        );
        counter(
            &mut out,
            "bevtrack_sessions_closed_total",
            "Sessions closed by their client.",
            self.sessions_closed.get(),
        );
        let _ = writeln!(
            out,
            "# HELP bevtrack_sessions_evicted_total Sessions removed by the server.\n# TYPE bevtrack_sessions_evicted_total counter\nbevtrack_sessions_evicted_total{{reason=\"idle\"}} {}\nbevtrack_sessions_evicted_total{{reason=\"drain\"}} {}\nbevtrack_sessions_evicted_total{{reason=\"failed\"}} {}",
            self.sessions_evicted_idle.get(),
            self.sessions_evicted_drain.get(),
            self.sessions_evicted_failed.get()
        );
        self.transitions.render(&mut out);
        counter(
            &mut out,
            "bevtrack_sessions_rejected_total",
            "New sessions refused at max_sessions.",
            self.sessions_rejected.get(),
        );
        let _ = writeln!(
            out,
            "# HELP bevtrack_quota_rejected_total Requests refused by their tenant's quota.\n# TYPE bevtrack_quota_rejected_total counter\nbevtrack_quota_rejected_total{{quota=\"sessions\"}} {}\nbevtrack_quota_rejected_total{{quota=\"frames_per_second\"}} {}",
            self.quota_rejected_sessions.get(),
            self.quota_rejected_frames.get()
        );
        self.tenant_workers.render(&mut out);
        self.store.render(&mut out);
        counter(
            &mut out,
            "bevtrack_share_deferrals_total",
            "Times the batcher kept an idle worker back because every waiting frame's tenant held its share of the workers.",
            self.share_deferrals.get(),
        );
        counter(
            &mut out,
            "bevtrack_frames_read_ahead_total",
            "Stream messages read (and frames decoded) while the stream's last frame was in flight.",
            self.frames_read_ahead.get(),
        );
        let labels = self
            .build_info
            .iter()
            .map(|(k, v)| format!("{k}=\"{}\"", escape_label(v)))
            .collect::<Vec<_>>()
            .join(",");
        let _ = writeln!(
            out,
            "# HELP bevtrack_build_info Build and model metadata.\n# TYPE bevtrack_build_info gauge\nbevtrack_build_info{{{labels}}} 1"
        );
        out
    }
}

fn escape_label(v: &str) -> String {
    v.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_buckets_are_cumulative() {
        let h = Histogram::new(&[1.0, 2.0]);
        for v in [0.5, 1.0, 1.5, 3.0] {
            h.observe(v);
        }
        let mut out = String::new();
        h.render(&mut out, "x", "help");
        assert!(out.contains("x_bucket{le=\"1\"} 2\n"), "{out}");
        assert!(out.contains("x_bucket{le=\"2\"} 3\n"), "{out}");
        assert!(out.contains("x_bucket{le=\"+Inf\"} 4\n"), "{out}");
        assert!(out.contains("x_sum 6\n"), "{out}");
        assert!(out.contains("x_count 4\n"), "{out}");
    }

    #[test]
    fn render_has_every_family_once() {
        let m = Metrics::new("baseline", "v\"1");
        m.frame(Outcome::Overloaded).inc();
        m.quota_rejected_frames.add(2);
        m.tenant_workers.record("alpha", 2, true);
        m.tenant_workers.record("alpha", 1, false);
        m.tenant_workers.record("alpha", 3, false);
        let text = m.render();
        assert!(text.contains("bevtrack_tenant_workers_busy{tenant=\"alpha\"} 3\n"));
        assert!(text.contains("bevtrack_tenant_workers_shared_peak{tenant=\"alpha\"} 2\n"));
        assert!(text.contains("bevtrack_quota_rejected_total{quota=\"frames_per_second\"} 2\n"));
        assert!(text.contains("bevtrack_quota_rejected_total{quota=\"sessions\"} 0\n"));
        assert!(text.contains("bevtrack_frames_total{outcome=\"overloaded\"} 1"));
        assert!(text.contains("model_version=\"v\\\"1\""));
        let types = text.lines().filter(|l| l.starts_with("# TYPE")).count();
        let helps = text.lines().filter(|l| l.starts_with("# HELP")).count();
        assert_eq!(types, helps);
        assert!(!text.contains("session_id"));
    }
}
