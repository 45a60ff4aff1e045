//! Shared by the server tests of this binary: a real server on 127.0.0.1:0 (gRPC + HTTP),
//! clients, a synthetic moving car, and a slow fake backend for timing-dependent tests.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use bevtrack::config::Config;
use bevtrack::geometry::{Box3, PointCloud};
use bevtrack::server::backend::{
    BackendWorker, BatchItem, ModelInfo, SessionResume, SessionStart, SessionState, StepResult,
    TrackerBackend,
};
use bevtrack::server::input::encode_packed;
use bevtrack::server::proto::{self, track_request, tracker_client::TrackerClient};
use bevtrack::server::{ServerConfig, ServiceError, ServiceSettings};
use bevtrack::tracker::synthetic::{SceneSpec, Sequence, moving_object_sequence};
use tokio::net::TcpListener;
use tokio::sync::{RwLock, RwLockReadGuard, RwLockWriteGuard, oneshot};
use tokio::task::JoinHandle;
use tonic::transport::Channel;

pub const MAX_MESSAGE: usize = 64 * 1024 * 1024;

/// The lifecycle tests hold wall-clock bounds of a few hundred milliseconds (idle eviction,
/// deadlines, drain and grace periods). As a binary of their own they ran only beside each
/// other, on a fake backend that sleeps; in this one they could share the cores with real
/// trackers serving 32 streams or with a spawned evaluation. So each of them runs [`alone`],
/// and every other test here holds [`shared`] (or [`shared_blocking`]) for its whole run. The
/// lock is fair: a waiting timing test is not starved by a stream of shared holders.
static CORES: RwLock<()> = RwLock::const_new(());

pub async fn alone() -> RwLockWriteGuard<'static, ()> {
    CORES.write().await
}

pub async fn shared() -> RwLockReadGuard<'static, ()> {
    CORES.read().await
}

/// [`shared`] for the tests without an async runtime.
pub fn shared_blocking() -> RwLockReadGuard<'static, ()> {
    CORES.blocking_read()
}

/// Small, fast defaults: two workers, short grace.
pub fn test_settings() -> ServiceSettings {
    ServiceSettings {
        workers: Some(2),
        shutdown_grace_ms: 5_000,
        // The baseline: these tests must run without an exported model.
        search: bevtrack::tracker::SearchKind::Kalman,
        candidates: 147,
        scorer: bevtrack::tracker::ScorerKind::Chamfer,
        ..ServiceSettings::default()
    }
}

pub struct TestServer {
    pub grpc: SocketAddr,
    pub http: SocketAddr,
    stop: Option<oneshot::Sender<()>>,
    task: Option<JoinHandle<bevtrack::Result<()>>>,
}

async fn listeners() -> (TcpListener, TcpListener) {
    let grpc = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let http = TcpListener::bind("127.0.0.1:0").await.unwrap();
    (grpc, http)
}

impl TestServer {
    /// The real baseline tracker, configured like `bevtrack serve` with `settings`.
    pub async fn start(settings: ServiceSettings) -> TestServer {
        let (grpc, http) = listeners().await;
        let config = ServerConfig {
            settings,
            app: bevtrack::config::Config::load(None).unwrap(),
        };
        let (tx, rx) = oneshot::channel::<()>();
        let addrs = (grpc.local_addr().unwrap(), http.local_addr().unwrap());
        let task = tokio::spawn(bevtrack::server::run(config, grpc, http, async {
            let _ = rx.await;
        }));
        TestServer::new(addrs, tx, task)
    }

    pub async fn start_with(
        settings: ServiceSettings,
        backend: Arc<dyn TrackerBackend>,
    ) -> TestServer {
        let (grpc, http) = listeners().await;
        let (tx, rx) = oneshot::channel::<()>();
        let addrs = (grpc.local_addr().unwrap(), http.local_addr().unwrap());
        let task = tokio::spawn(bevtrack::server::run_with_backend(
            settings,
            backend,
            grpc,
            http,
            async {
                let _ = rx.await;
            },
        ));
        TestServer::new(addrs, tx, task)
    }

    fn new(
        (grpc, http): (SocketAddr, SocketAddr),
        stop: oneshot::Sender<()>,
        task: JoinHandle<bevtrack::Result<()>>,
    ) -> TestServer {
        TestServer {
            grpc,
            http,
            stop: Some(stop),
            task: Some(task),
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.http)
    }

    pub async fn channel(&self) -> Channel {
        Channel::from_shared(format!("http://{}", self.grpc))
            .unwrap()
            .connect()
            .await
            .unwrap()
    }

    pub async fn health_status(&self, service: &str) -> i32 {
        let mut health = tonic_health::pb::health_client::HealthClient::new(self.channel().await);
        health
            .check(tonic_health::pb::HealthCheckRequest {
                service: service.to_string(),
            })
            .await
            .unwrap()
            .into_inner()
            .status
    }

    pub async fn client(&self) -> TrackerClient<Channel> {
        TrackerClient::new(self.channel().await)
            .max_decoding_message_size(MAX_MESSAGE)
            .max_encoding_message_size(MAX_MESSAGE)
    }

    /// Polls /readyz until 200 (at most 20 s).
    /// The server's `/metrics` text.
    pub async fn metrics_text(&self) -> String {
        reqwest::get(self.url("/metrics"))
            .await
            .unwrap()
            .text()
            .await
            .unwrap()
    }

    pub async fn wait_ready(&self) {
        let http = reqwest::Client::new();
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Ok(r) = http.get(self.url("/readyz")).send().await
                && r.status() == 200
            {
                return;
            }
            assert!(Instant::now() < deadline, "server never became ready");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// Sends the shutdown signal (the SIGTERM equivalent).
    pub fn signal_shutdown(&mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
    }

    /// Waits for `run` to return.
    pub async fn join(&mut self) -> bevtrack::Result<()> {
        match self.task.take() {
            Some(t) => t.await.expect("server task panicked"),
            None => Ok(()),
        }
    }

    pub async fn shutdown(mut self) {
        self.signal_shutdown();
        self.join().await.expect("server run failed");
    }
}

/// A straight-driving car (the tracker tests' scene), lighter: 12 frames, less ground.
pub fn car_sequence(seed: u64) -> Sequence {
    let spec = SceneSpec {
        frames: 12,
        yaw_rate_deg: 0.0,
        ground_points: 1500,
        clutter_boxes: 6,
        ..SceneSpec::default()
    };
    moving_object_sequence(&spec, seed)
}

pub fn packed(cloud: &PointCloud, dim: u32) -> proto::PointCloud {
    proto::PointCloud {
        data: encode_packed(&cloud.points, dim as usize).into(),
        num_points: cloud.points.len() as u32,
        point_dim: dim,
    }
}

pub fn proto_box(b: &Box3) -> proto::Box3D {
    bevtrack::server::grpc::box_to_proto(b)
}

pub fn from_proto_box(b: &proto::Box3D) -> Box3 {
    Box3::new([b.x, b.y, b.z], [b.l, b.w, b.h], b.yaw)
}

pub fn start_message(id: &str, b: &Box3, cloud: &PointCloud, seed: u64) -> proto::Start {
    proto::Start {
        session_id: id.to_string(),
        object_class: "Car".to_string(),
        init_box: Some(proto_box(b)),
        init_points: Some(packed(cloud, 4)),
        seed: Some(seed),
        top_k: 0,
        resume: false,
        ..Default::default()
    }
}

pub fn start_request(start: proto::Start) -> proto::TrackRequest {
    proto::TrackRequest {
        kind: Some(track_request::Kind::Start(start)),
    }
}

pub fn frame_request(seq: u64, cloud: &PointCloud) -> proto::TrackRequest {
    proto::TrackRequest {
        kind: Some(track_request::Kind::Frame(proto::Frame {
            seq,
            timestamp_us: seq as i64 * 100_000,
            points: Some(packed(cloud, 4)),
            ..Default::default()
        })),
    }
}

pub fn frame_unary(id: &str, seq: u64, cloud: &PointCloud) -> proto::TrackFrameRequest {
    proto::TrackFrameRequest {
        session_id: id.to_string(),
        frame: Some(proto::Frame {
            seq,
            timestamp_us: seq as i64,
            points: Some(packed(cloud, 4)),
            ..Default::default()
        }),
        top_k: None,
    }
}

pub fn tiny_cloud() -> PointCloud {
    PointCloud {
        points: vec![[10.0, 0.0, -0.9, 0.5], [10.5, 0.3, -0.5, 0.5]],
    }
}

pub fn tiny_box() -> Box3 {
    Box3::new([10.0, 0.0, -0.9], [4.0, 1.7, 1.5], 0.0)
}

/// A scriptable stand-in backend: each step sleeps `step_delay` and moves the box +0.5 m along
/// x; while the gate is closed, steps block (so warm-up, and readiness, wait for the test).
/// It records any batch that holds two frames of one session.
pub struct SlowBackend {
    pub step_delay: Duration,
    gate: Arc<(Mutex<bool>, Condvar)>,
    pub max_batch_seen: Arc<AtomicUsize>,
    pub duplicate_batches: Arc<AtomicUsize>,
    /// The most batches (besides the warm-up's) that were being stepped at once.
    pub max_concurrent: Arc<AtomicUsize>,
    in_flight: Arc<AtomicUsize>,
    config: bevtrack::tracker::TrackerConfig,
}

impl SlowBackend {
    pub fn new(step_delay: Duration, open: bool) -> SlowBackend {
        SlowBackend {
            step_delay,
            gate: Arc::new((Mutex::new(open), Condvar::new())),
            max_batch_seen: Arc::new(AtomicUsize::new(0)),
            duplicate_batches: Arc::new(AtomicUsize::new(0)),
            max_concurrent: Arc::new(AtomicUsize::new(0)),
            in_flight: Arc::new(AtomicUsize::new(0)),
            config: Config::load(None).unwrap().tracker,
        }
    }

    pub fn gate(&self) -> Arc<(Mutex<bool>, Condvar)> {
        self.gate.clone()
    }
}

pub fn open_gate(gate: &(Mutex<bool>, Condvar)) {
    *gate.0.lock().unwrap() = true;
    gate.1.notify_all();
}

impl TrackerBackend for SlowBackend {
    fn model_info(&self) -> ModelInfo {
        ModelInfo {
            graphs: Vec::new(),
            name: "slow-fake".into(),
            version: "test".into(),
            backend: "fake".into(),
            sha256: String::new(),
        }
    }

    fn start_session(&self, start: &SessionStart) -> Result<SessionState, ServiceError> {
        let options = bevtrack::tracker::TrackerOptions {
            search: bevtrack::tracker::SearchKind::Kalman,
            candidates: 2,
            aggregation: bevtrack::tracker::Aggregation::Previous,
            scorer: bevtrack::tracker::ScorerKind::Chamfer,
        };
        Ok(bevtrack::server::backend::start_state(
            &self.config,
            &options,
            None,
            0,
            start,
        ))
    }

    fn resume_session(&self, resume: SessionResume) -> Result<SessionState, ServiceError> {
        Ok(SessionState {
            tracker: resume.tracker,
            set: 0,
            lost: None,
        })
    }

    fn fingerprint(&self, _class: Option<bevtrack::kitti::ObjectClass>) -> String {
        "slow-fake".to_string()
    }

    fn tracker_config(&self) -> &bevtrack::tracker::TrackerConfig {
        &self.config
    }

    fn new_worker(&self, _index: usize) -> Result<Box<dyn BackendWorker>, ServiceError> {
        Ok(Box::new(SlowWorker {
            delay: self.step_delay,
            gate: self.gate.clone(),
            max_batch_seen: self.max_batch_seen.clone(),
            duplicate_batches: self.duplicate_batches.clone(),
            max_concurrent: self.max_concurrent.clone(),
            in_flight: self.in_flight.clone(),
        }))
    }
}

struct SlowWorker {
    delay: Duration,
    gate: Arc<(Mutex<bool>, Condvar)>,
    max_batch_seen: Arc<AtomicUsize>,
    duplicate_batches: Arc<AtomicUsize>,
    max_concurrent: Arc<AtomicUsize>,
    in_flight: Arc<AtomicUsize>,
}

impl BackendWorker for SlowWorker {
    fn step_batch(&mut self, batch: &mut [BatchItem<'_>]) -> Vec<Result<StepResult, ServiceError>> {
        {
            let (open, cv) = &*self.gate;
            let mut guard = open.lock().unwrap();
            while !*guard {
                guard = cv.wait(guard).unwrap();
            }
        }
        self.max_batch_seen.fetch_max(batch.len(), Ordering::SeqCst);
        let mut ids: Vec<&str> = batch.iter().map(|i| i.session_id).collect();
        ids.sort_unstable();
        if ids.windows(2).any(|w| w[0] == w[1]) {
            self.duplicate_batches.fetch_add(1, Ordering::SeqCst);
        }
        // The server's own warm-up frames are not what the timing tests measure.
        if !batch.iter().all(|i| i.session_id.starts_with("warm-up-")) {
            let now = self.in_flight.fetch_add(1, Ordering::SeqCst) + 1;
            self.max_concurrent.fetch_max(now, Ordering::SeqCst);
            std::thread::sleep(self.delay);
            self.in_flight.fetch_sub(1, Ordering::SeqCst);
        }
        bevtrack::server::backend::step_each(self, batch)
    }

    fn step(&mut self, item: &mut BatchItem<'_>) -> Result<StepResult, ServiceError> {
        // A frame of this many points stands for a tracker bug: the step panics halfway,
        // after it has moved the session's box.
        let b = &mut item.state.tracker.last_box;
        *b = b.offset(0.5, 0.0, 0.0, 0.0);
        if item.frame.points.len() == PANICKING_FRAME_POINTS || b.z >= PANICKING_BOX_Z {
            panic!("a step that panics halfway");
        }
        Ok(StepResult {
            pred: *b,
            score: item.frame.points.len() as f32,
            candidates: vec![(*b, 1.0), (b.offset(1.0, 0.0, 0.0, 0.0), 0.5)],
            confidence: None,
            state: bevtrack::tracker::TrackState::Tracking,
        })
    }
}

/// The slow backend's step panics on a frame of exactly this many points.
pub const PANICKING_FRAME_POINTS: usize = 4242;

/// The slow backend's step also panics on a track whose box is this high (m): one target of
/// a multi-target session can fail while the others step the same frame.
pub const PANICKING_BOX_Z: f64 = 40.0;

/// A bidi `Track` stream: the request sender and the response stream.
pub struct TrackStream {
    pub tx: tokio::sync::mpsc::Sender<proto::TrackRequest>,
    pub rx: tonic::Streaming<proto::TrackResponse>,
}

impl TrackStream {
    pub async fn open(client: &mut TrackerClient<Channel>) -> TrackStream {
        let (tx, rx) = tokio::sync::mpsc::channel(16);
        let response = client
            .track(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await
            .expect("track call");
        TrackStream {
            tx,
            rx: response.into_inner(),
        }
    }

    /// Sends one message and waits for its response (or the stream's end status).
    pub async fn call(
        &mut self,
        request: proto::TrackRequest,
    ) -> Result<Option<proto::TrackResponse>, tonic::Status> {
        self.tx.send(request).await.expect("stream open");
        self.rx.message().await
    }

    pub async fn ok(&mut self, request: proto::TrackRequest) -> proto::TrackResponse {
        let r = self
            .call(request)
            .await
            .expect("status")
            .expect("a response");
        assert!(r.error.is_none(), "unexpected in-band error {:?}", r.error);
        r
    }
}

/// The value of one Prometheus sample `name{labels}` (labels as written, or "" for none).
pub fn metric(text: &str, name_and_labels: &str) -> f64 {
    text.lines()
        .find_map(|l| {
            let (k, v) = l.rsplit_once(' ')?;
            (k == name_and_labels).then(|| v.parse::<f64>().unwrap())
        })
        .unwrap_or_else(|| panic!("no sample {name_and_labels} in\n{text}"))
}
