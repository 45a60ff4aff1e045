//! The transport-independent core: what gRPC and HTTP handlers call. It owns the session
//! registry, the execution engine, readiness and drain state, and records frame metrics.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::{OwnedMutexGuard, OwnedSemaphorePermit, Semaphore, oneshot, watch};
use tonic_health::ServingStatus;
use tonic_health::server::HealthReporter;

use crate::geometry::{Box3, PointCloud};
use crate::kitti::ObjectClass;

use super::auth::{Auth, Tenant};
use super::backend::{ModelInfo, SessionResume, TrackerBackend};
use super::batcher::{Engine, EngineConfig};
use super::config::ServiceSettings;
use super::error::ServiceError;
use super::input::{InputLimits, validate_session_id};
use super::metrics::{Metrics, Outcome};
use super::quota::Quotas;
use super::session::{
    PendingFrame, Registry, ReplyBody, Session, SessionMeta, SessionSlot, TrackReply,
    capacity_error, not_found,
};
use super::snapshot::{self, MAX_SNAPSHOT_BYTES};
use super::store::{Claimed, Saved, StateStore};
use super::target::{FrameContext, Job, Pending, Target, TargetPool, TargetReply, gather};
use super::target_input::{
    TargetInput, TargetSettings, check_session_candidates, check_unique_targets, in_target,
};

mod targets;
use targets::{check_frame_changes, restore_leaving};

/// The gRPC service name, also reported through grpc.health.v1.
pub const TRACKER_SERVICE: &str = "bevtrack.v1.Tracker";

/// A validated start request.
#[derive(Debug, Clone)]
pub struct StartInput {
    pub session_id: Option<String>,
    pub points: PointCloud,
    /// A single-target start's settings, or a multi-target session's defaults for its targets
    /// (those it starts with and those added later).
    pub settings: TargetSettings,
    /// A single-target start's one target (empty id), or a multi-target start's targets.
    pub targets: Vec<TargetInput>,
    pub multi_target: bool,
}

/// A validated frame.
#[derive(Debug, Clone)]
pub struct FrameInput {
    pub seq: u64,
    pub timestamp_us: i64,
    pub points: PointCloud,
    /// Overrides every target's top_k for this frame.
    pub top_k: Option<u32>,
    /// Centre the search on this box (evaluation's oracle setting): a single-target session's.
    pub oracle: Option<Box3>,
    /// A multi-target session's changes, applied before its targets step: the targets that
    /// leave, the targets that join on this frame (answered with their box), and per-target
    /// oracle boxes.
    pub drop_targets: Vec<String>,
    pub add_targets: Vec<TargetInput>,
    pub target_oracles: Vec<(String, Box3)>,
    /// Targets not stepped on this frame (out of view): they keep their state.
    pub hold_targets: Vec<String>,
}

impl FrameInput {
    /// A frame with no changes to its session's targets.
    pub fn plain(seq: u64, timestamp_us: i64, points: PointCloud) -> FrameInput {
        FrameInput {
            seq,
            timestamp_us,
            points,
            top_k: None,
            oracle: None,
            drop_targets: Vec::new(),
            add_targets: Vec::new(),
            target_oracles: Vec::new(),
            hold_targets: Vec::new(),
        }
    }
}

/// Frames of one session admitted at once: the one being stepped and the next, so a client
/// may send frame n + 1 while n is in flight; more would only pile up decoded points.
pub const MAX_PENDING_FRAMES_PER_SESSION: usize = 2;

/// The right to read and decode one body or message (see `--max-concurrent-decodes`).
pub struct DecodePermit {
    _permit: OwnedSemaphorePermit,
}

/// An admitted frame: its place among the server's frames in flight and in its session's
/// line, held until the frame is answered. [`Service::track`] takes one, so no transport can
/// step a frame it did not admit.
pub struct FrameTicket {
    session: Arc<Session>,
    received: Instant,
    /// When its points were decoded; a pipelined stream decodes a frame while the one before
    /// it steps, so the wait that follows is not decode time.
    decoded: Option<Instant>,
    _in_flight: OwnedSemaphorePermit,
    _pending: PendingFrame,
}

impl FrameTicket {
    pub fn session(&self) -> &Arc<Session> {
        &self.session
    }

    pub fn mark_decoded(&mut self) {
        self.decoded = Some(Instant::now());
    }
}

pub struct Service {
    pub settings: ServiceSettings,
    pub model: ModelInfo,
    pub metrics: Arc<Metrics>,
    pub auth: Arc<Auth>,
    quotas: Quotas,
    backend: Arc<dyn TrackerBackend>,
    engine: Engine,
    registry: Registry,
    decodes: Arc<Semaphore>,
    frames_in_flight: Arc<Semaphore>,
    /// Places for a stream's frame read ahead of its frame in flight, server-wide (one per
    /// worker): read-ahead uses spare capacity only, so many streams cannot double what they
    /// hold of `frames_in_flight` (a bystander's frame still finds a place).
    read_ahead: Arc<Semaphore>,
    ready: AtomicBool,
    drain: watch::Sender<bool>,
    health: HealthReporter,
    /// Where sessions outlive this server (`--state-store`); None: memory only.
    store: Option<Arc<StateStore>>,
    /// Every target of every session holds a permit from here (`--max-targets`).
    targets: TargetPool,
    /// `TrackerBackend::fingerprint` per class, computed once.
    fingerprints: std::sync::Mutex<std::collections::HashMap<Option<ObjectClass>, Arc<str>>>,
}

/// A stable 64-bit FNV-1a hash: a session's default seed must not change between Rust
/// versions or processes (std's hasher makes no such promise).
fn fnv1a(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

fn new_session_id() -> String {
    format!("{:032x}", rand::random::<u128>())
}

impl Service {
    pub fn new(
        settings: ServiceSettings,
        backend: Arc<dyn TrackerBackend>,
        health: HealthReporter,
    ) -> Result<Service, ServiceError> {
        let auth = Arc::new(Auth::from_settings(&settings)?);
        let model = backend.model_info();
        let metrics = Arc::new(Metrics::new(&model.backend, &model.version));
        let quotas = Quotas::new(&settings, auth.clone(), metrics.clone());
        let engine = Engine::start(
            backend.as_ref(),
            EngineConfig {
                workers: settings.workers(),
                max_batch_size: settings.max_batch_size,
                max_queue_delay: Duration::from_micros(settings.max_queue_delay_us),
                max_queue_size: settings.max_queue_size,
            },
            metrics.clone(),
        )?;
        let (drain, _) = watch::channel(false);
        Ok(Service {
            registry: Registry::new(settings.max_sessions),
            targets: TargetPool::new(settings.max_targets),
            decodes: Arc::new(Semaphore::new(settings.max_concurrent_decodes)),
            frames_in_flight: Arc::new(Semaphore::new(settings.max_frames_in_flight())),
            read_ahead: Arc::new(Semaphore::new(settings.workers())),
            settings,
            model,
            metrics,
            auth,
            quotas,
            backend,
            engine,
            ready: AtomicBool::new(false),
            drain,
            health,
            store: None,
            fingerprints: Default::default(),
        })
    }

    /// Keeps every session's snapshot in `store` (None: memory only).
    pub fn with_store(mut self, store: Option<Arc<StateStore>>) -> Self {
        if store.is_some() {
            self.metrics.store.enabled.store(true, Ordering::Relaxed);
            self.metrics.store.up.set(1);
        }
        self.store = store;
        self
    }

    /// Whether the state store answered the last request; None without a store.
    pub fn store_up(&self) -> Option<bool> {
        self.store
            .as_ref()
            .map(|_| self.metrics.store.up.get() == 1)
    }

    /// What a session's steps depend on besides its state, for its snapshots.
    fn fingerprint(&self, class: Option<ObjectClass>) -> Arc<str> {
        let mut known = self
            .fingerprints
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        known
            .entry(class)
            .or_insert_with(|| self.backend.fingerprint(class).into())
            .clone()
    }

    pub fn limits(&self) -> InputLimits {
        InputLimits {
            max_points: self.settings.max_points_per_frame,
            max_box_size_m: self.settings.max_box_size_m,
            max_box_position_m: self.settings.max_box_position_m,
            max_targets: self.settings.max_targets_per_session,
        }
    }

    pub fn is_draining(&self) -> bool {
        *self.drain.borrow()
    }

    /// Warmed up and not draining.
    pub fn is_ready(&self) -> bool {
        self.ready.load(Ordering::Acquire) && !self.is_draining()
    }

    /// Becomes true when the drain starts.
    pub fn drain_signal(&self) -> watch::Receiver<bool> {
        self.drain.subscribe()
    }

    pub async fn set_health(&self, status: ServingStatus) {
        // tonic-health registers "" as SERVING on creation; it must follow readiness too.
        self.health.set_service_status("", status).await;
        self.health
            .set_service_status(TRACKER_SERVICE, status)
            .await;
    }

    /// Runs synthetic sessions' frames through the whole path (backend start, queue, batcher,
    /// workers) at once — a frame for each worker, or a whole batch where batching is on, up
    /// to four — then reports ready.
    pub async fn warm_up(&self) -> Result<(), ServiceError> {
        let started = Instant::now();
        let n = self
            .settings
            .workers()
            .max(self.settings.max_batch_size)
            .clamp(1, 4);
        let mut sessions = Vec::with_capacity(n);
        for i in 0..n {
            let init = Box3::new([8.0 + 3.0 * i as f64, -4.0, -0.9], [4.0, 1.7, 1.5], 0.0);
            let points = super::synthetic::object_frame(&init, 0.2, 12.0);
            let settings = TargetSettings {
                class: Some(ObjectClass::Car),
                seed: Some(i as u64),
                ..TargetSettings::default()
            };
            let input = StartInput {
                session_id: Some(format!("warm-up-{i}")),
                points,
                targets: vec![TargetInput {
                    id: String::new(),
                    init_box: init,
                    settings: settings.clone(),
                }],
                settings,
                multi_target: false,
            };
            // Never stored: every server warms up sessions of these ids.
            sessions.push(self.build_session(Tenant::internal(), input, false).await?);
        }
        let frames = sessions.iter().map(|s| {
            let moved = s.summary().last_box.offset(0.4, 0.0, 0.0, 0.0);
            let input = FrameInput::plain(1, 0, super::synthetic::object_frame(&moved, 0.2, 12.0));
            let now = Instant::now();
            self.step(s, input, now, self.frame_deadline(now, None))
        });
        // Queued together, so the warm-up frames form one batch.
        for result in futures_util::future::join_all(frames).await {
            result?;
        }
        self.ready.store(true, Ordering::Release);
        if !self.is_draining() {
            self.set_health(ServingStatus::Serving).await;
        }
        tracing::info!(
            sessions = n,
            ms = started.elapsed().as_millis() as u64,
            "warm-up done; ready"
        );
        Ok(())
    }

    /// Readiness off, no new sessions, open streams told to end.
    pub async fn begin_drain(&self) {
        self.drain.send_replace(true);
        self.set_health(ServingStatus::NotServing).await;
        tracing::info!(sessions = self.registry.len(), "draining");
    }

    /// Waits, until `deadline`, for every session's snapshot write in flight.
    pub async fn flush_snapshots(&self, deadline: Instant) {
        if self.store.is_none() {
            return;
        }
        let sessions = self.registry.list();
        let flushed = tokio::time::timeout_at(deadline.into(), async {
            for s in &sessions {
                drop(s.lock_write_lane().await);
            }
        })
        .await;
        if flushed.is_err() {
            tracing::warn!("shutdown grace period over before every session snapshot was written");
        }
    }

    /// After the listeners closed: drop the remaining sessions and stop the workers (queued
    /// frames still finish). Returns false if the workers did not stop within `timeout`.
    pub fn finish_drain(&self, timeout: Duration) -> bool {
        let dropped = self.registry.remove_all();
        self.metrics
            .sessions_evicted_drain
            .add(dropped.len() as u64);
        self.metrics.sessions_active.sub(dropped.len() as i64);
        self.engine.shutdown(timeout)
    }

    pub fn evict_idle(&self) {
        let failed = self.registry.remove_failed();
        self.retired_failed(failed.len());
        let evicted = self
            .registry
            .evict_idle(self.settings.session_idle_timeout(), Instant::now());
        if !evicted.is_empty() {
            self.metrics.sessions_evicted_idle.add(evicted.len() as u64);
            self.metrics.sessions_active.sub(evicted.len() as i64);
            tracing::info!(count = evicted.len(), "evicted idle sessions");
        }
    }

    fn retired_failed(&self, n: usize) {
        self.metrics.sessions_evicted_failed.add(n as u64);
        self.metrics.sessions_active.sub(n as i64);
    }

    /// Waits for a decode permit until `deadline`: concurrent large HTTP bodies wait here
    /// instead of each being read and parsed at once. (A gRPC message is in memory by the
    /// time the service sees it, bounded by the message limit and frame admission; making
    /// it wait would only queue small frames behind large bodies.)
    pub async fn admit_decode(&self, deadline: Instant) -> Result<DecodePermit, ServiceError> {
        let started = Instant::now();
        let permit = tokio::time::timeout_at(deadline.into(), self.decodes.clone().acquire_owned())
            .await
            .map_err(|_| {
                ServiceError::DeadlineExceeded(format!(
                    "waited {} ms for one of the server's {} decode slots (--max-concurrent-decodes)",
                    started.elapsed().as_millis(),
                    self.settings.max_concurrent_decodes
                ))
            })?
            .map_err(|_| ServiceError::Unavailable("the server is shutting down".to_string()))?;
        self.metrics
            .decode_wait_seconds
            .observe_duration(started.elapsed());
        Ok(DecodePermit { _permit: permit })
    }

    /// The deadline of a frame that arrived at `received`: the server's frame timeout, or the
    /// client's deadline when that is sooner.
    pub fn frame_deadline(&self, received: Instant, client: Option<Instant>) -> Instant {
        let own = received + self.settings.frame_timeout();
        client.map_or(own, |d| d.min(own))
    }

    /// Admits one frame of `session` before its points are decoded: refused at once when the
    /// server holds its maximum of frames in flight or the session already has
    /// [`MAX_PENDING_FRAMES_PER_SESSION`] (or its tenant is over its frame rate).
    pub fn admit_frame(
        &self,
        session: Arc<Session>,
        received: Instant,
    ) -> Result<FrameTicket, ServiceError> {
        self.quotas.admit_frame(&session.owner, Instant::now())?;
        let pending = session
            .reserve_frame(MAX_PENDING_FRAMES_PER_SESSION)
            .ok_or_else(|| {
                ServiceError::overloaded(format!(
                    "session {:?} already has {MAX_PENDING_FRAMES_PER_SESSION} frames in flight; send the next frame once one is answered",
                    session.id
                ))
            })?;
        let in_flight = self.frames_in_flight.clone().try_acquire_owned().map_err(|_| {
            ServiceError::overloaded(format!(
                "the server holds its maximum of {} frames in flight (--max-queue-size plus a batch per worker); retry later",
                self.settings.max_frames_in_flight()
            ))
        })?;
        Ok(FrameTicket {
            session,
            received,
            decoded: None,
            _in_flight: in_flight,
            _pending: pending,
        })
    }

    /// A place to read a stream's next frame before its last is answered, if one is free.
    pub fn try_read_ahead(&self) -> Option<OwnedSemaphorePermit> {
        self.read_ahead.clone().try_acquire_owned().ok()
    }

    fn admit_new_session(&self) -> Result<(), ServiceError> {
        if self.is_draining() {
            return Err(ServiceError::Unavailable(
                "the server is draining; create the session on another server".to_string(),
            ));
        }
        if !self.ready.load(Ordering::Acquire) {
            return Err(ServiceError::Unavailable(
                "the server is warming up; retry shortly".to_string(),
            ));
        }
        Ok(())
    }

    async fn build_session(
        &self,
        owner: Tenant,
        input: StartInput,
        stored: bool,
    ) -> Result<Arc<Session>, ServiceError> {
        let id: Arc<str> = input.session_id.unwrap_or_else(new_session_id).into();
        if input.multi_target {
            self.check_target_room(0, input.targets.len())?;
        }
        check_unique_targets(&input.targets)?;
        let points = Arc::new(input.points);
        let base_seed = input.settings.seed.unwrap_or_else(|| fnv1a(&id));
        let started = self
            .start_targets(
                base_seed,
                &input.settings,
                input.multi_target,
                input.targets,
                &points,
            )
            .await;
        let targets = started.into_iter().collect::<Result<Vec<_>, _>>()?;
        let body = if input.multi_target {
            ReplyBody::Multi(targets.iter().map(Target::joined_reply).collect())
        } else {
            let only = targets.first().ok_or_else(|| {
                ServiceError::Internal("a single-target start without its target".to_string())
            })?;
            ReplyBody::Single(only.last.clone())
        };
        let (class, seed) = match (input.multi_target, targets.first()) {
            (false, Some(t)) => (t.class, t.seed),
            _ => (input.settings.class, base_seed),
        };
        let meta = SessionMeta {
            id: id.clone(),
            owner,
            class,
            seed,
            top_k: input.settings.top_k.unwrap_or(0),
            reacquire: input.settings.reacquire,
            generation: u64::from(stored && self.store.is_some()),
            multi_target: input.multi_target,
            defaults: input.settings,
        };
        let reply = TrackReply::started(id, body);
        let session = Arc::new(Session::new(meta, targets, 0, reply));
        self.record_new(&session).await?;
        Ok(session)
    }

    /// Writes a new stored session's first snapshot; refused when the store holds a session
    /// of its id (another server's). A store that cannot be reached only delays the record
    /// to the first frame's write.
    async fn record_new(&self, session: &Arc<Session>) -> Result<(), ServiceError> {
        let Some(store) = self.store.as_ref().filter(|_| session.generation > 0) else {
            return Ok(());
        };
        let bytes = {
            let slot = session.lock_slot().await;
            snapshot::encode(session, &slot, |c| self.fingerprint(c))
        };
        match store
            .create(&session.id, session.owner.name(), &bytes)
            .await
        {
            Ok(true) => {
                self.metrics.store.answered();
                Ok(())
            }
            Ok(false) => {
                self.metrics.store.answered();
                Err(ServiceError::AlreadyExists(format!(
                    "session {:?} already exists on another server (it is in the state store); pick another id, or resume it with resume = true",
                    session.id
                )))
            }
            Err(e) => {
                self.metrics.store.failed(&e);
                Ok(())
            }
        }
    }

    /// After a frame was applied, before it is answered (its slot still held): waits for the
    /// session's previous snapshot write, refuses the frame when that write found the session
    /// taken over by another server (the frame is then never answered nor stored), encodes the
    /// snapshot, and writes it in the background. The slot is released before the write, so
    /// the next frame steps while it is in flight; the write lane keeps one session's writes in
    /// frame order and makes the next answer wait for this write.
    async fn persist(
        &self,
        session: &Arc<Session>,
        slot: OwnedMutexGuard<SessionSlot>,
    ) -> Result<(), ServiceError> {
        let Some(store) = self.store.clone().filter(|_| session.generation > 0) else {
            return Ok(());
        };
        let lane = session.lock_write_lane().await;
        if let Some(theirs) = session.moved_to() {
            return Err(self.moved(session, theirs));
        }
        let started = Instant::now();
        let bytes = snapshot::encode(session, &slot, |c| self.fingerprint(c));
        drop(slot);
        let (session, metrics) = (session.clone(), self.metrics.clone());
        tokio::spawn(async move {
            let m = &metrics.store;
            m.snapshot_bytes.observe(bytes.len() as f64);
            let saved = store
                .save(
                    &session.id,
                    session.generation,
                    session.owner.name(),
                    &bytes,
                )
                .await;
            m.write_seconds.observe_duration(started.elapsed());
            match saved {
                Ok(Saved::Written) => {
                    m.answered();
                    m.writes_ok.inc();
                }
                Ok(Saved::Moved(theirs)) => {
                    m.answered();
                    m.writes_moved.inc();
                    session.mark_moved(theirs);
                    tracing::info!(session = %session.id, ours = session.generation, theirs, "session moved to another server");
                }
                Err(e) => {
                    m.failed(&e);
                    m.writes_failed.inc();
                }
            }
            drop(lane);
        });
        Ok(())
    }

    /// Drops this server's stale copy of a session another server holds under `theirs`, and
    /// the error that says so.
    fn moved(&self, session: &Arc<Session>, theirs: u64) -> ServiceError {
        if self.registry.remove_exact(session).is_ok() {
            self.metrics.sessions_active.dec();
        }
        ServiceError::Moved(format!(
            "session {:?} moved to another server (the state store holds it under generation {theirs}, this server under {}); resume it there, or with resume = true",
            session.id, session.generation
        ))
    }

    /// The session `id` of `tenant` to resume: this server's own copy while the state store
    /// does not hold a newer one, else the store's, taken over (`take_over`).
    pub async fn resume_session(
        &self,
        tenant: &Tenant,
        id: &str,
    ) -> Result<Arc<Session>, ServiceError> {
        let local = self.session_for(tenant, id);
        let Some(store) = &self.store else {
            return local;
        };
        if let Ok(session) = &local {
            match store.generation(id).await {
                Ok(Some(g)) if g > session.generation => {
                    // Another server continued it since: this copy is stale.
                    if self.registry.remove_exact(session).is_ok() {
                        self.metrics.sessions_active.dec();
                    }
                }
                Ok(_) => {
                    self.metrics.store.answered();
                    return local;
                }
                Err(e) => {
                    self.metrics.store.failed(&e);
                    return local;
                }
            }
        }
        self.take_over(tenant, id).await
    }

    /// Session `id` of `tenant`: this server's, or, when it holds none, the state store's,
    /// taken over (a frame for a session that another server started).
    pub async fn session_or_take_over(
        &self,
        tenant: &Tenant,
        id: &str,
    ) -> Result<Arc<Session>, ServiceError> {
        match self.session_for(tenant, id) {
            Err(ServiceError::NotFound(_)) if self.store.is_some() => {
                self.take_over(tenant, id).await
            }
            other => other,
        }
    }

    /// Continues here session `id` that another server started, from its snapshot in the
    /// state store: the store's generation goes up by one, so the previous server's next
    /// write fails and it stops applying the session's frames.
    async fn take_over(&self, tenant: &Tenant, id: &str) -> Result<Arc<Session>, ServiceError> {
        validate_session_id(id)?;
        let Some(store) = &self.store else {
            return Err(not_found(id));
        };
        self.admit_new_session()?;
        let quota = self.quotas.session_limit(tenant);
        if self.registry.is_full() {
            self.metrics.sessions_rejected.inc();
            return Err(capacity_error(self.registry.max_sessions()));
        }
        if self.registry.count_owned(tenant) >= quota.0 {
            return Err(self.quotas.sessions_refused(tenant, quota));
        }
        let started = Instant::now();
        let claimed = store
            .claim(id, tenant.name(), MAX_SNAPSHOT_BYTES)
            .await
            .map_err(|e| {
                self.metrics.store.failed(&e);
                ServiceError::Unavailable(format!(
                    "session {id:?} is not on this server, and the state store cannot be reached to take it over ({e}); retry shortly"
                ))
            })?;
        self.metrics.store.answered();
        let (generation, bytes) = match claimed {
            Claimed::Taken {
                generation,
                snapshot,
            } => (generation, snapshot),
            Claimed::Absent => return Err(not_found(id)),
            Claimed::TooLarge(n) => {
                return Err(ServiceError::DataLoss(format!(
                    "the stored snapshot of session {id:?} has {n} bytes, more than the {MAX_SNAPSHOT_BYTES} a snapshot may have; start the session again"
                )));
            }
        };
        let snap = snapshot::decode(id, &bytes, self.backend.tracker_config(), self.limits())?;
        let mut targets = Vec::with_capacity(snap.targets.len());
        for t in snap.targets {
            let here = self.fingerprint(t.class);
            if *t.fingerprint != *here {
                return Err(in_target(
                    &t.id,
                    ServiceError::FailedPrecondition(format!(
                        "session {id:?} was started under other tracker settings or models (fingerprint {} there, {} here), so its boxes would differ here; resume it on a server of the same release, settings and models",
                        short(&t.fingerprint),
                        short(&here)
                    )),
                ));
            }
            check_session_candidates(&t.tracker.options).map_err(|e| in_target(&t.id, e))?;
            let state = self
                .backend
                .resume_session(SessionResume {
                    tracker: t.tracker,
                    class: t.class,
                    reacquire: t.reacquire,
                })
                .map_err(|e| in_target(&t.id, e))?;
            targets.push(Target {
                id: t.id.into(),
                class: t.class,
                seed: t.seed,
                top_k: t.top_k,
                reacquire: t.reacquire,
                state,
                last: t.last,
                permit: self.targets.reserve()?,
            });
        }
        let meta = SessionMeta {
            id: id.into(),
            owner: tenant.clone(),
            class: snap.class,
            seed: snap.seed,
            top_k: snap.top_k,
            reacquire: snap.reacquire,
            generation,
            multi_target: snap.multi_target,
            defaults: snap.defaults,
        };
        let session = Arc::new(Session::new(meta, targets, snap.last_seq, snap.last_reply));
        // A stale copy of the session here (it moved away and back) gives way.
        if let Ok(old) = self.registry.get(id)
            && self.registry.remove_exact(&old).is_ok()
        {
            self.metrics.sessions_active.dec();
        }
        self.registry.insert_within(session.clone(), quota.0, || {
            self.quotas.sessions_refused(tenant, quota)
        })?;
        self.metrics.sessions_active.inc();
        self.metrics.store.taken_over.inc();
        self.metrics
            .store
            .takeover_seconds
            .observe_duration(started.elapsed());
        tracing::info!(
            session = %id,
            generation,
            last_seq = snap.last_seq,
            ms = started.elapsed().as_secs_f64() * 1e3,
            "session taken over from the state store"
        );
        Ok(session)
    }

    pub async fn create_session(
        &self,
        tenant: &Tenant,
        input: StartInput,
    ) -> Result<Arc<Session>, ServiceError> {
        self.admit_new_session()?;
        if let Some(id) = &input.session_id
            && self.registry.contains(id)
        {
            return Err(ServiceError::AlreadyExists(format!(
                "session {id:?} already exists; pick another id or resume it"
            )));
        }
        if self.registry.is_full() {
            self.metrics.sessions_rejected.inc();
            return Err(capacity_error(self.registry.max_sessions()));
        }
        let quota = self.quotas.session_limit(tenant);
        if self.registry.count_owned(tenant) >= quota.0 {
            return Err(self.quotas.sessions_refused(tenant, quota));
        }
        let session = self.build_session(tenant.clone(), input, true).await?;
        let inserted = self.registry.insert_within(session.clone(), quota.0, || {
            self.quotas.sessions_refused(tenant, quota)
        });
        if let Err(e) = inserted {
            if matches!(e, ServiceError::Overloaded { .. }) {
                self.metrics.sessions_rejected.inc();
            }
            return Err(e);
        }
        self.metrics.sessions_started.inc();
        self.metrics.sessions_active.inc();
        tracing::debug!(session = %session.id, "session started");
        Ok(session)
    }

    /// Session `id` as `tenant` may see it: another tenant's session is as absent as a missing
    /// one (the same NOT_FOUND), so ids do not leak across tenants. Every lookup on a caller's
    /// behalf goes through here.
    pub fn session_for(&self, tenant: &Tenant, id: &str) -> Result<Arc<Session>, ServiceError> {
        validate_session_id(id)?;
        let session = self.registry.get(id)?;
        if session.owner != *tenant {
            return Err(not_found(id));
        }
        Ok(session)
    }

    /// Targets of every open session (a single-target session holds one).
    pub fn targets_active(&self) -> usize {
        self.targets.held()
    }

    /// The sessions of `tenant`, sorted by id.
    pub fn sessions_of(&self, tenant: &Tenant) -> Vec<Arc<Session>> {
        let mut sessions = self.registry.list();
        sessions.retain(|s| s.owner == *tenant);
        sessions
    }

    pub fn close_session(&self, tenant: &Tenant, id: &str) -> Result<Arc<Session>, ServiceError> {
        let session = self.session_for(tenant, id)?;
        self.registry.remove_exact(&session)?;
        self.forget_stored(&session);
        self.metrics.sessions_closed.inc();
        self.metrics.sessions_active.dec();
        tracing::debug!(session = %id, "session closed");
        Ok(session)
    }

    /// Removes a closed session's record from the state store, in the background (closing
    /// answers at once; a record left behind expires after the idle timeout).
    fn forget_stored(&self, session: &Arc<Session>) {
        let (Some(store), Ok(runtime)) = (&self.store, tokio::runtime::Handle::try_current())
        else {
            return;
        };
        if session.generation == 0 {
            return;
        }
        let (store, session) = (store.clone(), session.clone());
        runtime.spawn(async move {
            // After the last frame's write, which would otherwise write the record again.
            let _lane = session.lock_write_lane().await;
            if let Err(e) = store.remove(&session.id, session.generation).await {
                tracing::debug!(session = %session.id, error = %e, "closed session's record not removed");
            }
        });
    }

    /// One admitted, decoded and validated frame: records its outcome and latency whatever
    /// happens. Frames a transport rejects before this (unknown session, bad payload) are the
    /// transport's to count, through [`Metrics::frame_rejected`].
    pub async fn track(
        &self,
        ticket: FrameTicket,
        input: FrameInput,
        deadline: Instant,
    ) -> Result<TrackReply, ServiceError> {
        let received = ticket.received;
        let decoded = ticket.decoded.unwrap_or_else(Instant::now);
        self.metrics
            .decode_seconds
            .observe_duration(decoded.saturating_duration_since(received));
        let result = self.step(&ticket.session, input, received, deadline).await;
        match &result {
            Ok((reply, replayed)) => {
                let outcome = if *replayed {
                    Outcome::Replayed
                } else {
                    Outcome::Ok
                };
                self.metrics.frame(outcome).inc();
                if !replayed {
                    self.metrics
                        .frame_seconds
                        .observe(reply.timing.total.as_secs_f64());
                }
            }
            Err(e) => {
                // A failed session's id may already name a new session: remove only this one.
                if matches!(e, ServiceError::SessionFailed(_))
                    && self.registry.remove_exact(&ticket.session).is_ok()
                {
                    self.retired_failed(1);
                }
                self.metrics.frame_rejected(e);
            }
        }
        result.map(|(reply, _)| reply)
    }

    /// Applies one frame in order; `(reply, replayed)`.
    async fn step(
        &self,
        session: &Arc<Session>,
        input: FrameInput,
        received: Instant,
        deadline: Instant,
    ) -> Result<(TrackReply, bool), ServiceError> {
        if self.is_draining() {
            return Err(ServiceError::Unavailable(
                "the server is draining; resume the session on another server".to_string(),
            ));
        }
        let slot = tokio::time::timeout_at(deadline.into(), session.lock_slot())
            .await
            .map_err(|_| {
                ServiceError::DeadlineExceeded(format!(
                    "frame {} of session {:?} passed its deadline waiting for the previous frame",
                    input.seq, session.id
                ))
            })?;
        if session.has_failed() {
            return Err(super::backend::step_panicked(&session.id));
        }
        if session.is_closed() {
            return Err(not_found(&session.id));
        }
        if let Some(theirs) = session.moved_to() {
            // The last frame's write found the session taken over: this copy is stale.
            return Err(self.moved(session, theirs));
        }
        if input.seq == slot.last_seq {
            return Ok((slot.last_reply.clone(), true));
        }
        if input.seq != slot.last_seq + 1 {
            return Err(ServiceError::FailedPrecondition(format!(
                "frame seq {} is out of order: session {:?} has applied seq {} and expects {}",
                input.seq,
                session.id,
                slot.last_seq,
                slot.last_seq + 1
            )));
        }
        check_frame_changes(session, &input)?;
        session.touch();
        let FrameInput {
            seq,
            timestamp_us,
            points,
            top_k,
            oracle,
            drop_targets,
            add_targets,
            target_oracles,
            hold_targets,
        } = input;
        let frame = Arc::new(points);
        let mut slot = slot;
        let (joined, leaving, mut refused) = if session.multi_target {
            self.change_targets(session, &mut slot, &drop_targets, add_targets, &frame)
                .await
        } else {
            Default::default()
        };
        let named = hold_targets
            .iter()
            .map(|id| ("hold_targets", id))
            .chain(target_oracles.iter().map(|(id, _)| ("target_oracles", id)));
        for (field, id) in named {
            if !slot.targets.iter().any(|t| *t.id == **id) {
                refused.push(TargetReply {
                    id: id.as_str().into(),
                    joined: false,
                    result: Err(ServiceError::NotFound(format!(
                        "frame.{field}: session {:?} has no target {id:?} to step",
                        session.id
                    ))),
                });
            }
        }
        let oracle_of = |id: &str| {
            target_oracles
                .iter()
                .find(|(t, _)| t == id)
                .map(|(_, b)| *b)
                .or(oracle)
        };
        let enqueued = Instant::now();
        let mut pending = Vec::with_capacity(slot.targets.len() + joined.len());
        let mut jobs = Vec::with_capacity(slot.targets.len());
        for (index, target) in slot.targets.drain(..).enumerate() {
            if hold_targets.iter().any(|h| **h == *target.id) {
                pending.push(Pending::Held(Box::new(target)));
                continue;
            }
            let (reply, rx) = oneshot::channel();
            pending.push(Pending::Queued(target.id.clone(), rx));
            jobs.push(Job {
                session: session.clone(),
                index: index as u32,
                oracle: oracle_of(&target.id),
                target,
                frame: frame.clone(),
                enqueued,
                deadline,
                reply,
            });
        }
        if !jobs.is_empty()
            && let Err((e, jobs)) = self.engine.submit(jobs)
        {
            // The frame is refused whole: the session is as it was before it.
            let mut stepping = jobs.into_iter().map(|j| j.target);
            slot.targets = pending
                .into_iter()
                .filter_map(|p| match p {
                    Pending::Held(t) => Some(*t),
                    _ => stepping.next(),
                })
                .collect();
            restore_leaving(&mut slot.targets, leaving);
            return Err(e);
        }
        pending.extend(joined.into_iter().map(|t| Pending::Joined(Box::new(t))));
        let cx = FrameContext {
            session: session.clone(),
            seq,
            timestamp_us,
            top_k,
            received,
            frame,
            metrics: self.metrics.clone(),
            refused,
        };
        // Its own task: the targets return to the slot even if this request is dropped.
        let (slot, answer) = tokio::spawn(gather(cx, slot, pending))
            .await
            .map_err(|e| ServiceError::Internal(format!("the frame's gather failed: {e}")))?;
        let reply = answer?;
        self.persist(session, slot).await?;
        Ok((reply, false))
    }
}

/// The first 12 hex digits of a fingerprint, enough to tell two apart in a message.
fn short(fingerprint: &str) -> &str {
    fingerprint.get(..12).unwrap_or(fingerprint)
}
