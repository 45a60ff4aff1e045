//! The transport-independent core: what gRPC and HTTP handlers call. It owns the session
//! registry, the execution engine, readiness and drain state, and records frame metrics.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::{oneshot, watch};
use tonic_health::ServingStatus;
use tonic_health::server::HealthReporter;

use crate::geometry::{Box3, PointCloud};
use crate::kitti::ObjectClass;
use crate::tracker::{Aggregation, ScorerKind, SearchKind};

use super::auth::{Auth, Tenant};
use super::backend::{ModelInfo, SessionStart, TrackerBackend};
use super::batcher::{Engine, EngineConfig};
use super::config::ServiceSettings;
use super::error::ServiceError;
use super::input::InputLimits;
use super::metrics::{Metrics, Outcome};
use super::quota::Quotas;
use super::session::{Job, Registry, Session, Timing, TrackReply, capacity_error, not_found};

/// The gRPC service name, also reported through grpc.health.v1.
pub const TRACKER_SERVICE: &str = "bevtrack.v1.Tracker";

/// A validated start request.
#[derive(Debug, Clone)]
pub struct StartInput {
    pub session_id: Option<String>,
    pub class: Option<ObjectClass>,
    pub init_box: Box3,
    pub points: PointCloud,
    pub seed: Option<u64>,
    pub top_k: u32,
    /// Per-session overrides of the server's tracker settings.
    pub search: Option<SearchKind>,
    pub candidates: Option<usize>,
    pub aggregation: Option<Aggregation>,
    pub scorer: Option<ScorerKind>,
}

/// A validated frame.
#[derive(Debug, Clone)]
pub struct FrameInput {
    pub seq: u64,
    pub timestamp_us: i64,
    pub points: PointCloud,
    /// Overrides the session's top_k for this frame.
    pub top_k: Option<u32>,
    /// Centre the search on this box (evaluation's oracle setting).
    pub oracle: Option<Box3>,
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
    ready: AtomicBool,
    drain: watch::Sender<bool>,
    health: HealthReporter,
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
        })
    }

    pub fn limits(&self) -> InputLimits {
        InputLimits {
            max_points: self.settings.max_points_per_frame,
            max_box_size_m: self.settings.max_box_size_m,
            max_box_position_m: self.settings.max_box_position_m,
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

    /// Runs one batch of synthetic sessions through the whole path (backend start, queue,
    /// batcher, workers), then reports ready.
    pub async fn warm_up(&self) -> Result<(), ServiceError> {
        let started = Instant::now();
        let n = self.settings.max_batch_size.clamp(1, 4);
        let mut sessions = Vec::with_capacity(n);
        for i in 0..n {
            let init = Box3::new([8.0 + 3.0 * i as f64, -4.0, -0.9], [4.0, 1.7, 1.5], 0.0);
            let points = super::synthetic::object_frame(&init, 0.2, 12.0);
            let input = StartInput {
                session_id: Some(format!("warm-up-{i}")),
                class: Some(ObjectClass::Car),
                init_box: init,
                points,
                seed: Some(i as u64),
                top_k: 0,
                search: None,
                candidates: None,
                aggregation: None,
                scorer: None,
            };
            sessions.push(self.build_session(Tenant::internal(), input).await?);
        }
        let frames = sessions.iter().map(|s| {
            let moved = s.summary().last_box.offset(0.4, 0.0, 0.0, 0.0);
            let input = FrameInput {
                seq: 1,
                timestamp_us: 0,
                points: super::synthetic::object_frame(&moved, 0.2, 12.0),
                top_k: None,
                oracle: None,
            };
            self.step(s, input, Instant::now(), None)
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
        let evicted = self
            .registry
            .evict_idle(self.settings.session_idle_timeout(), Instant::now());
        if !evicted.is_empty() {
            self.metrics.sessions_evicted_idle.add(evicted.len() as u64);
            self.metrics.sessions_active.sub(evicted.len() as i64);
            tracing::info!(count = evicted.len(), "evicted idle sessions");
        }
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
    ) -> Result<Arc<Session>, ServiceError> {
        let id: Arc<str> = input.session_id.unwrap_or_else(new_session_id).into();
        let seed = input.seed.unwrap_or_else(|| fnv1a(&id));
        let overridden = input.search.is_some()
            || input.candidates.is_some()
            || input.aggregation.is_some()
            || input.scorer.is_some();
        let options = overridden.then(|| {
            let server = self.settings.tracker_options();
            crate::tracker::TrackerOptions {
                search: input.search.unwrap_or(server.search),
                candidates: input.candidates.unwrap_or(server.candidates),
                aggregation: input.aggregation.unwrap_or(server.aggregation),
                scorer: input.scorer.unwrap_or(server.scorer),
            }
        });
        let start = SessionStart {
            init_box: input.init_box,
            points: input.points,
            seed,
            options,
        };
        let backend = self.backend.clone();
        let state = tokio::task::spawn_blocking(move || backend.start_session(&start))
            .await
            .map_err(|e| ServiceError::Internal(format!("session start failed: {e}")))??;
        let start_reply = TrackReply {
            session_id: id.clone(),
            seq: 0,
            timestamp_us: 0,
            pred: input.init_box,
            score: 1.0,
            candidates: Vec::new(),
            num_candidates: 0,
            timing: Timing::default(),
            batch_size: 0,
        };
        Ok(Arc::new(Session::new(
            id,
            owner,
            input.class,
            seed,
            input.top_k,
            state,
            start_reply,
        )))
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
        let session = self.build_session(tenant.clone(), input).await?;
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
        let session = self.registry.get(id)?;
        if session.owner != *tenant {
            return Err(not_found(id));
        }
        Ok(session)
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
        self.metrics.sessions_closed.inc();
        self.metrics.sessions_active.dec();
        tracing::debug!(session = %id, "session closed");
        Ok(session)
    }

    /// One decoded, validated frame of `session`: records its outcome and latency whatever
    /// happens. Frames a transport rejects before this (unknown session, bad payload) are the
    /// transport's to count, through [`Metrics::frame_rejected`].
    pub async fn track(
        &self,
        session: &Arc<Session>,
        input: FrameInput,
        received: Instant,
        deadline: Option<Instant>,
    ) -> Result<TrackReply, ServiceError> {
        self.metrics
            .decode_seconds
            .observe_duration(received.elapsed());
        let result = self.step(session, input, received, deadline).await;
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
            Err(e) => self.metrics.frame_rejected(e),
        }
        result.map(|(reply, _)| reply)
    }

    /// Applies one frame in order; `(reply, replayed)`.
    async fn step(
        &self,
        session: &Arc<Session>,
        input: FrameInput,
        received: Instant,
        deadline: Option<Instant>,
    ) -> Result<(TrackReply, bool), ServiceError> {
        if self.is_draining() {
            return Err(ServiceError::Unavailable(
                "the server is draining; resume the session on another server".to_string(),
            ));
        }
        self.quotas.admit_frame(&session.owner, Instant::now())?;
        let own_deadline = received + self.settings.frame_timeout();
        let deadline = deadline.map_or(own_deadline, |d| d.min(own_deadline));
        let slot = tokio::time::timeout_at(deadline.into(), session.lock_slot())
            .await
            .map_err(|_| {
                ServiceError::DeadlineExceeded(format!(
                    "frame {} of session {:?} passed its deadline waiting for the previous frame",
                    input.seq, session.id
                ))
            })?;
        if session.is_closed() {
            return Err(not_found(&session.id));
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
        session.touch();
        let (reply_tx, reply_rx) = oneshot::channel();
        let job = Job {
            session: session.clone(),
            slot,
            frame: input.points,
            oracle: input.oracle,
            seq: input.seq,
            timestamp_us: input.timestamp_us,
            top_k: input.top_k.unwrap_or(session.top_k),
            received,
            enqueued: Instant::now(),
            deadline,
            reply: reply_tx,
        };
        self.engine.submit(job)?;
        let reply = reply_rx
            .await
            .map_err(|_| ServiceError::Internal("the worker dropped the frame".to_string()))??;
        Ok((reply, false))
    }
}
