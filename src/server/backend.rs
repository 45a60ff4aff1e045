//! What the service runs frames through. The serving machinery (sessions, queue, batcher,
//! workers) only knows these traits, so the classical tracker and the ONNX Runtime pool
//! (`pool.rs`) plug in alike: each worker owns its own [`BackendWorker`] (an ORT session's `run`
//! takes `&mut self`), and a batch never holds two frames of one session.

use std::any::Any;
use std::panic::AssertUnwindSafe;
use std::sync::Arc;

use crate::geometry::{Box3, PointCloud};

use super::error::ServiceError;
use crate::compose::SessionLost;
use crate::kitti::ObjectClass;
use crate::tracker::{
    ReacquireMode, SingleObjectTracker, StepOutput, TrackState, TrackerConfig, TrackerOptions,
};

/// A session's tracker state, owned by the session and lent to one worker at a time. Its
/// concrete type belongs to the backend that created it.
pub type SessionState = Box<dyn Any + Send>;

/// The first frame of a session.
#[derive(Debug, Clone)]
pub struct SessionStart {
    pub init_box: Box3,
    pub points: PointCloud,
    pub seed: u64,
    /// The session's own tracker settings; None takes the backend's.
    pub options: Option<TrackerOptions>,
    /// The session's class: which calibration judges its steps.
    pub class: Option<ObjectClass>,
    /// The session's own re-acquisition mode; None takes the server's.
    pub reacquire: Option<ReacquireMode>,
}

/// The result of stepping one frame.
#[derive(Debug, Clone)]
pub struct StepResult {
    pub pred: Box3,
    pub score: f32,
    /// Every candidate and its score, in proposal order.
    pub candidates: Vec<(Box3, f32)>,
    /// The calibrated confidence (None without a calibration) and the track's state.
    pub confidence: Option<f64>,
    pub state: TrackState,
}

impl From<StepOutput> for StepResult {
    fn from(out: StepOutput) -> StepResult {
        StepResult {
            pred: out.pred,
            score: out.score,
            confidence: out.confidence,
            state: out.state,
            candidates: out.candidates.into_iter().zip(out.scores).collect(),
        }
    }
}

/// One frame of a batch, with exclusive access to its session's state.
pub struct BatchItem<'a> {
    pub session_id: &'a str,
    pub state: &'a mut SessionState,
    pub frame: &'a PointCloud,
    /// Centre the search here instead of on the last result (evaluation's oracle setting).
    pub oracle: Option<&'a Box3>,
    /// No other frame is queued or being stepped: this one may use every core.
    pub alone: bool,
}

/// What `/v1/models` and `bevtrack_build_info` report.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ModelInfo {
    pub name: String,
    pub version: String,
    pub backend: String,
    /// The default model set's search graph sha256; "baseline" for backends without a model
    /// file.
    pub sha256: String,
    /// Every graph of every model set, as its manifest lists it (empty for the baseline).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub graphs: Vec<GraphInfo>,
}

/// One ONNX graph behind a model.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GraphInfo {
    /// The class whose model set holds the graph.
    pub class: String,
    pub name: String,
    pub file: String,
    pub sha256: String,
}

pub trait TrackerBackend: Send + Sync + 'static {
    fn model_info(&self) -> ModelInfo;
    /// Builds a session's state from its first frame. CPU work: called on a blocking thread.
    fn start_session(&self, start: &SessionStart) -> Result<SessionState, ServiceError>;
    /// A worker for pool slot `index`; called once per worker thread at startup.
    fn new_worker(&self, index: usize) -> Result<Box<dyn BackendWorker>, ServiceError>;
}

pub trait BackendWorker: Send {
    /// Steps one frame of its session. Runs on a dedicated worker thread, never on the async
    /// runtime.
    fn step(&mut self, item: &mut BatchItem<'_>) -> Result<StepResult, ServiceError>;

    /// Steps every frame of a batch and returns one result per item, in order. Items belong to
    /// distinct sessions. The default steps them one after the other (on a CPU a batch costs
    /// the sum of its frames), each under its own panic guard; a backend that runs a batch as
    /// one (a GPU) overrides it, and a panic there fails every session of the batch.
    fn step_batch(&mut self, batch: &mut [BatchItem<'_>]) -> Vec<Result<StepResult, ServiceError>> {
        step_each(self, batch)
    }
}

/// The answer for a session whose step panicked: its state may be half-updated, so the session
/// is closed rather than stepped again.
pub fn step_panicked(session_id: &str) -> ServiceError {
    ServiceError::SessionFailed(format!(
        "session {session_id:?} closed after an internal error (the tracker step panicked); start a new session"
    ))
}

/// Steps each item with [`BackendWorker::step`], catching a panic per item so that only the
/// session whose step panicked fails.
pub fn step_each<W: BackendWorker + ?Sized>(
    worker: &mut W,
    batch: &mut [BatchItem<'_>],
) -> Vec<Result<StepResult, ServiceError>> {
    batch
        .iter_mut()
        .map(|item| {
            // The item's state is what the panic may have left half-updated, and the session
            // holding it is closed; the worker itself keeps nothing from a step.
            std::panic::catch_unwind(AssertUnwindSafe(|| worker.step(item))).unwrap_or_else(|_| {
                tracing::error!(
                    session = item.session_id,
                    "tracker step panicked; closing the session"
                );
                Err(step_panicked(item.session_id))
            })
        })
        .collect()
}

/// The classical baseline (search space + Chamfer scorer): one [`SingleObjectTracker`] per
/// session, stepped frame by frame (on a CPU a batch costs the sum of its frames anyway). The
/// learned tracker is served by [`super::pool::PooledBackend`].
pub struct BaselineBackend {
    config: TrackerConfig,
    options: TrackerOptions,
    lost: Option<Arc<SessionLost>>,
}

impl BaselineBackend {
    pub fn new(config: TrackerConfig, options: TrackerOptions) -> Result<Self, ServiceError> {
        // Build one tracker now so a bad configuration fails at startup, not at the first session.
        SingleObjectTracker::new(&config, &options)?;
        Ok(BaselineBackend {
            config,
            options,
            lost: None,
        })
    }

    /// Judges the sessions' steps by the calibrations `lost` finds (None: the paper's tracker).
    pub fn with_lost(mut self, lost: Option<Arc<SessionLost>>) -> Self {
        self.lost = lost;
        self
    }
}

/// The lost setup of a session started with `start` under `options`.
pub fn session_lost(
    lost: Option<&SessionLost>,
    start: &SessionStart,
    options: &TrackerOptions,
) -> Option<crate::tracker::LostSetup> {
    lost.map(|l| l.setup(start.class, options, start.reacquire))
}

impl TrackerBackend for BaselineBackend {
    fn model_info(&self) -> ModelInfo {
        let o = &self.options;
        ModelInfo {
            name: "baseline".to_string(),
            version: format!("{:?}-{}-{:?}", o.search, o.candidates, o.aggregation).to_lowercase(),
            backend: "baseline".to_string(),
            sha256: "baseline".to_string(),
            graphs: Vec::new(),
        }
    }

    fn start_session(&self, start: &SessionStart) -> Result<SessionState, ServiceError> {
        let options = start.options.as_ref().unwrap_or(&self.options);
        let mut tracker = SingleObjectTracker::new(&self.config, options)?;
        tracker.set_lost_setup(session_lost(self.lost.as_deref(), start, options));
        tracker.start(&start.init_box, &start.points, start.seed);
        Ok(Box::new(tracker))
    }

    fn new_worker(&self, _index: usize) -> Result<Box<dyn BackendWorker>, ServiceError> {
        Ok(Box::new(BaselineWorker))
    }
}

struct BaselineWorker;

impl BackendWorker for BaselineWorker {
    fn step(&mut self, item: &mut BatchItem<'_>) -> Result<StepResult, ServiceError> {
        let tracker = item
            .state
            .downcast_mut::<SingleObjectTracker>()
            .ok_or_else(|| {
                ServiceError::Internal(format!(
                    "session {} holds state of another backend",
                    item.session_id
                ))
            })?;
        Ok(tracker.step(item.frame, item.oracle)?.into())
    }
}
