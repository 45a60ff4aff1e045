//! The tracking service: gRPC (tonic) and HTTP (axum) on two listeners in one tokio process,
//! serving the tracker to many concurrent sessions (docs/serving.md).
//!
//! - [`service`]: the transport-independent core ([`service::Service`]).
//! - [`grpc`], [`http`]: the two transports; [`proto`]: the generated gRPC code.
//! - [`session`]: sessions and their registry; [`batcher`]: queue, dynamic batcher, workers.
//! - [`backend`]: what frames are stepped with; [`pool`]: the learned backend, whose workers own
//!   the ONNX Runtime sessions.
//! - [`auth`]: who is calling (API keys → tenants); [`quota`]: how much a tenant may use;
//!   [`tls`]: TLS on both listeners.
//! - [`error`]: one error enum mapped to gRPC statuses and HTTP responses.
//! - [`metrics`]: Prometheus text metrics; [`input`]: decoding and validation of client input.
//!
//! [`run`] takes listeners that are already bound, so tests can bind port 0 and read the port
//! back (mini-redis's pattern).

pub mod admission;
pub mod auth;
pub mod backend;
pub mod batcher;
pub mod codec;
pub mod config;
pub mod error;
pub mod fair;
pub mod grpc;
pub mod http;
pub mod inbox;
pub mod input;
pub mod json_body;
pub mod metrics;
pub mod page;
pub mod pool;
pub mod proto;
pub mod quota;
pub mod service;
pub mod session;
pub mod share;
pub mod snapshot;
pub mod store;
pub mod synthetic;
pub mod target;
pub mod target_input;
pub mod thumbnail;
pub mod tls;

use std::future::Future;
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::net::TcpListener;
use tokio::sync::watch;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::server::TcpIncoming;
use tonic_health::ServingStatus;

pub use backend::{BaselineBackend, TrackerBackend};
pub use config::ServiceSettings;
pub use error::ServiceError;
pub use pool::PooledBackend;

/// Everything `run` needs: the service settings and the project configuration (the
/// `[tracker]` numbers of the tracker).
#[derive(Debug, Clone)]
pub struct ServerConfig {
    pub settings: ServiceSettings,
    pub app: crate::config::Config,
}

impl From<ServiceError> for crate::Error {
    fn from(e: ServiceError) -> crate::Error {
        crate::Error::Server(e.to_string())
    }
}

/// Serves the tracker the settings pick until `shutdown` resolves, then drains (see
/// [`run_with_backend`]).
pub async fn run(
    config: ServerConfig,
    grpc_listener: TcpListener,
    http_listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> crate::Result<()> {
    config.settings.validate()?;
    // run_with_backend reads these files again; reading them first fails a bad one before
    // the models load.
    tls::TlsConfig::from_settings(&config.settings)?;
    auth::Auth::from_settings(&config.settings)?;
    let options = config.settings.tracker_options();
    let tracker = config.app.tracker.clone();
    let dir = config.settings.models_dir();
    let intra = config.settings.intra_op_threads;
    let models = crate::compose::open_models(&options, &dir, &config.app, intra)?.map(Arc::new);
    let lost = (!config.settings.no_lost).then(|| {
        Arc::new(crate::compose::SessionLost::new(
            dir.clone(),
            models.clone(),
            config.app.lost.clone(),
            config
                .settings
                .reacquire
                .unwrap_or(config.app.lost.reacquire),
        ))
    });
    let backend: Arc<dyn TrackerBackend> = match models {
        Some(sets) => Arc::new(PooledBackend::new(tracker, options, sets)?.with_lost(lost)),
        None => Arc::new(BaselineBackend::new(tracker, options)?.with_lost(lost)),
    };
    run_with_backend(
        config.settings,
        backend,
        grpc_listener,
        http_listener,
        shutdown,
    )
    .await
}

/// The state store `--state-store` names, connected; None without one, or when it cannot be
/// reached and `--state-store-optional` says to serve memory-only.
async fn connect_store(
    settings: &ServiceSettings,
) -> crate::Result<Option<Arc<store::StateStore>>> {
    let Some(url) = &settings.state_store else {
        return Ok(None);
    };
    match store::StateStore::connect(url, settings.session_idle_timeout()).await {
        Ok(store) => Ok(Some(Arc::new(store))),
        Err(e) if settings.state_store_optional => {
            tracing::warn!(error = %e, "state store unreachable; serving memory-only (--state-store-optional): sessions do not survive this server");
            Ok(None)
        }
        Err(e) => Err(e),
    }
}

/// Resolves once the watch holds true (never if its sender is gone): the stop and drain
/// signals are both such flags.
pub(crate) async fn until_true(mut rx: watch::Receiver<bool>) {
    if rx.wait_for(|v| *v).await.is_err() {
        std::future::pending::<()>().await;
    }
}

async fn reap_idle_sessions(svc: Arc<service::Service>) {
    let every = (svc.settings.session_idle_timeout() / 4)
        .clamp(Duration::from_millis(10), Duration::from_secs(1));
    let mut tick = tokio::time::interval(every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut trimmed_at = None;
    loop {
        tick.tick().await;
        svc.evict_idle();
        // Once the work since the last trim is done, give what it freed back to the system.
        let work = (
            svc.metrics.inference_count.get(),
            svc.metrics.sessions_started.get(),
        );
        let idle = svc.metrics.queue_depth.get() == 0 && svc.metrics.workers_busy.get() == 0;
        if idle && trimmed_at != Some(work) {
            trimmed_at = Some(work);
            tokio::task::spawn_blocking(return_freed_memory);
        }
    }
}

/// glibc keeps the heap a spike freed (large bodies, frames, the PointNet's scratch) in its
/// arenas, so resident memory stays at the spike's level; trimming hands the free pages back
/// (a trim took 7–17 ms in `bench attack`, and runs only between frames).
fn return_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only releases free memory of the allocator's own arenas.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// Once at start: a listener others can reach, without a key, lets anyone use every session.
fn warn_if_unprotected(auth: &auth::Auth, addrs: [std::net::SocketAddr; 2]) {
    if !auth.ring().is_open() {
        return;
    }
    let exposed: Vec<String> = addrs
        .iter()
        .filter(|a| !a.ip().is_loopback())
        .map(|a| a.to_string())
        .collect();
    if !exposed.is_empty() {
        tracing::warn!(
            addresses = %exposed.join(", "),
            "serving a non-loopback address without an API key: anyone who reaches it can read, feed and close every session; set --api-key or --api-keys-file"
        );
    }
}

/// Serves `backend` on the two listeners until `shutdown` resolves, then drains: readiness
/// off (HTTP 503, grpc.health NOT_SERVING), no new sessions or frames, open streams end with
/// UNAVAILABLE once their in-flight frame is answered, listeners close after
/// `drain_delay_ms`, queued frames finish, workers stop — all within `shutdown_grace_ms` of
/// the signal, after which remaining connections are dropped.
pub async fn run_with_backend(
    settings: ServiceSettings,
    backend: Arc<dyn TrackerBackend>,
    grpc_listener: TcpListener,
    http_listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> crate::Result<()> {
    settings.validate()?;
    let tls = tls::TlsConfig::from_settings(&settings)?;
    let grpc_addr = grpc_listener
        .local_addr()
        .map_err(|e| crate::Error::Server(e.to_string()))?;
    let http_addr = http_listener
        .local_addr()
        .map_err(|e| crate::Error::Server(e.to_string()))?;
    let store = connect_store(&settings).await?;
    let (health_reporter, health_service) = tonic_health::server::health_reporter();
    let svc = Arc::new(
        service::Service::new(settings.clone(), backend, health_reporter)?.with_store(store),
    );
    svc.set_health(ServingStatus::NotServing).await;
    let tenants = svc.auth.ring().tenants();
    tracing::info!(%grpc_addr, %http_addr, tls = tls.is_some(), tenants, settings = ?settings, model = ?svc.model, "serving");
    warn_if_unprotected(&svc.auth, [grpc_addr, http_addr]);
    let key_reloads = auth::reload_on_sighup(svc.auth.clone())?;

    let warm_up = {
        let svc = svc.clone();
        tokio::spawn(async move {
            if let Err(e) = svc.warm_up().await {
                tracing::error!(error = %e, "warm-up failed; the server stays not ready");
            }
        })
    };
    let reaper = tokio::spawn(reap_idle_sessions(svc.clone()));

    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
        .build_v1()
        .map_err(|e| crate::Error::Server(format!("reflection: {e}")))?;
    // v1alpha too, for grpcurl and other clients that only speak the older protocol.
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
        .build_v1alpha()
        .map_err(|e| crate::Error::Server(format!("reflection: {e}")))?;
    let tracker = proto::tracker_server::TrackerServer::new(grpc::TrackerService::new(svc.clone()))
        .max_decoding_message_size(settings.grpc_message_limit())
        .max_encoding_message_size(settings.grpc_message_limit());
    let tracker = InterceptedService::new(tracker, grpc::Authenticate::new(svc.auth.clone()));
    // Twice the frames that may be in flight: frame admission refuses the excess at once
    // (RESOURCE_EXHAUSTED), and this only bounds how many messages wait to be refused.
    let tracker = admission::UnaryAdmission::new(tracker, 2 * settings.max_frames_in_flight());

    let (stop_tx, stop_rx) = watch::channel(false);
    let grpc_routes = tonic::transport::Server::builder()
        // A 116k-point frame is 1.9 MB: 16 KiB HTTP/2 frames (the default) cut it into ~115,
        // each parsed on its own. The flow-control windows, which bound what an unread stream
        // buffers, stay at their defaults.
        .max_frame_size(Some(1 << 20))
        .add_service(health_service)
        .add_service(reflection)
        .add_service(reflection_v1alpha)
        .add_service(tracker);
    let grpc_stop = until_true(stop_rx.clone());
    let mut grpc_task = match &tls {
        None => tokio::spawn(grpc_routes.serve_with_incoming_shutdown(
            TcpIncoming::from(grpc_listener).with_nodelay(Some(true)),
            grpc_stop,
        )),
        Some(tls) => tokio::spawn(grpc_routes.serve_with_incoming_shutdown(
            tls.grpc_listener(grpc_listener).into_incoming(),
            grpc_stop,
        )),
    };
    let app = http::router(svc.clone());
    let http_stop = until_true(stop_rx);
    let mut http_task = match &tls {
        None => {
            let server = axum::serve(http_listener, app).with_graceful_shutdown(http_stop);
            tokio::spawn(async move { server.await })
        }
        Some(tls) => {
            let server = axum::serve(tls.http_listener(http_listener), app)
                .with_graceful_shutdown(http_stop);
            tokio::spawn(async move { server.await })
        }
    };

    let failure = tokio::select! {
        _ = shutdown => None,
        r = &mut grpc_task => Some(format!("gRPC server stopped: {r:?}")),
        r = &mut http_task => Some(format!("HTTP server stopped: {r:?}")),
    };
    let grace_end = Instant::now() + Duration::from_millis(settings.shutdown_grace_ms);
    svc.begin_drain().await;
    if failure.is_none() {
        tokio::time::sleep(Duration::from_millis(settings.drain_delay_ms)).await;
    }
    let _ = stop_tx.send(true);
    let servers = async {
        let _ = (&mut grpc_task).await;
        let _ = (&mut http_task).await;
    };
    if tokio::time::timeout_at(grace_end.into(), servers)
        .await
        .is_err()
    {
        tracing::warn!("shutdown grace period over; dropping open connections");
        grpc_task.abort();
        http_task.abort();
    }
    reaper.abort();
    warm_up.abort();
    if let Some(task) = key_reloads {
        task.abort();
    }
    // The sessions' last snapshots land before the process goes, so another server resumes
    // them where this one stopped.
    svc.flush_snapshots(grace_end).await;
    let remaining = grace_end.saturating_duration_since(Instant::now());
    let stopped = {
        let svc = svc.clone();
        tokio::task::spawn_blocking(move || svc.finish_drain(remaining))
            .await
            .unwrap_or(false)
    };
    if !stopped {
        tracing::warn!("workers still busy at the end of the grace period");
    }
    tracing::info!("server stopped");
    match failure {
        Some(message) => Err(crate::Error::Server(message)),
        None => Ok(()),
    }
}
