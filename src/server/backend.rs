//! What the service runs frames through. The serving machinery (sessions, queue, batcher,
//! workers) only knows these traits, so the classical tracker and the ONNX Runtime pool
//! (`pool.rs`) plug in alike: each worker owns its own [`BackendWorker`] (an ORT session's `run`
//! takes `&mut self`), and a batch never holds two frames of one session.

use std::panic::AssertUnwindSafe;
use std::sync::Arc;

use crate::geometry::{Box3, PointCloud};

use super::error::ServiceError;
use crate::compose::SessionLost;
use crate::kitti::ObjectClass;
use crate::tracker::{
    CandidateScorer, ChamferScorer, LostSetup, ProposalGenerator, ReacquireMode, ScorerKind,
    SearchKind, StepOutput, TrackState, TrackerConfig, TrackerOptions, TrackerState,
    classical_generator, models_missing, validate_settings,
};

/// A session's track, owned by the session and lent to one worker at a time: data only. The
/// worker brings the parts that step it (its ONNX Runtime sessions, or classical parts built
/// for the step), so the same value continues on any worker, or on another server.
#[derive(Debug, Clone)]
pub struct SessionState {
    pub tracker: TrackerState,
    /// The session's model set, as the backend's `ModelSets::index_for` picked it by class
    /// (0 without models).
    pub set: usize,
    /// What judges the steps (the server's calibration for the session's class and settings);
    /// None: the paper's tracker. Rebuilt from the server's own files, never stored.
    pub lost: Option<LostSetup>,
}

/// A session's track from another server's snapshot, to be continued here.
#[derive(Debug, Clone)]
pub struct SessionResume {
    pub tracker: TrackerState,
    pub class: Option<ObjectClass>,
    pub reacquire: Option<ReacquireMode>,
}

/// The classical parts a worker keeps for whichever sessions it steps: built once per kind and
/// loaded with each session's own generator state at every step (the step saves it back), so a
/// frame allocates no generator or scorer and the Chamfer scorer keeps its scratch buffers.
pub struct ClassicalParts {
    config: TrackerConfig,
    generators: Vec<(SearchKind, Box<dyn ProposalGenerator>)>,
    scorer: Option<Box<dyn CandidateScorer>>,
}

impl ClassicalParts {
    pub fn new(config: TrackerConfig) -> ClassicalParts {
        ClassicalParts {
            config,
            generators: Vec::new(),
            scorer: None,
        }
    }

    /// Steps `state` with the learned parts the worker lends (None where it has none) and this
    /// worker's classical parts where the session's settings want those.
    pub fn step(
        &mut self,
        state: &mut SessionState,
        frame: &PointCloud,
        oracle: Option<&Box3>,
        rpn: Option<&mut dyn ProposalGenerator>,
        siamese: Option<&mut dyn CandidateScorer>,
    ) -> Result<StepResult, ServiceError> {
        let options = state.tracker.options;
        let config = &self.config;
        let proposals = match options.search {
            SearchKind::Rpn => rpn.ok_or_else(|| models_missing("search rpn"))?,
            kind => {
                let i = match self.generators.iter().position(|(k, _)| *k == kind) {
                    Some(i) => i,
                    None => {
                        let g = classical_generator(config, kind)
                            .ok_or_else(|| models_missing("search rpn"))?;
                        self.generators.push((kind, g));
                        self.generators.len() - 1
                    }
                };
                self.generators[i].1.as_mut()
            }
        };
        let scorer = match options.scorer {
            ScorerKind::Siamese => siamese.ok_or_else(|| models_missing("scorer siamese"))?,
            ScorerKind::Chamfer => self
                .scorer
                .get_or_insert_with(|| Box::new(ChamferScorer::new(config)))
                .as_mut(),
        };
        let out = state.tracker.step(
            config,
            state.lost.as_ref(),
            frame,
            oracle,
            proposals,
            scorer,
        )?;
        Ok(out.into())
    }
}

/// The first frame of a session.
#[derive(Debug, Clone)]
pub struct SessionStart {
    pub init_box: Box3,
    /// The frame it starts on, shared by the targets that join on it.
    pub points: Arc<PointCloud>,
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
    /// Continues a session another server started (its snapshot, already decoded): refused
    /// when this backend cannot step its settings.
    fn resume_session(&self, resume: SessionResume) -> Result<SessionState, ServiceError>;
    /// What a session's steps depend on besides its state (the tracker settings and the model
    /// set of `class`): a snapshot taken under another fingerprint is not continued here,
    /// since its boxes would differ from the uninterrupted run's.
    fn fingerprint(&self, class: Option<ObjectClass>) -> String;
    /// The tracker settings the sessions run under (a snapshot is checked against them).
    fn tracker_config(&self) -> &TrackerConfig;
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

/// The classical baseline (search space + Chamfer scorer): each session's track stepped frame
/// by frame with parts built for the step (on a CPU a batch costs the sum of its frames
/// anyway). The learned tracker is served by [`super::pool::PooledBackend`].
pub struct BaselineBackend {
    config: TrackerConfig,
    options: TrackerOptions,
    lost: Option<Arc<SessionLost>>,
}

impl BaselineBackend {
    pub fn new(config: TrackerConfig, options: TrackerOptions) -> Result<Self, ServiceError> {
        // Check the defaults now so a bad configuration fails at startup, not at the first
        // session.
        classical_options(&config, &options)?;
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

/// Refuses settings the classical parts cannot run (learned kinds, bad counts).
fn classical_options(config: &TrackerConfig, options: &TrackerOptions) -> Result<(), ServiceError> {
    validate_settings(config, options)?;
    if options.search.is_learned() {
        return Err(models_missing("search rpn").into());
    }
    if options.scorer.is_learned() {
        return Err(models_missing("scorer siamese").into());
    }
    Ok(())
}

/// The lost setup of a session of `class` under `options` (None: the paper's tracker).
pub fn session_lost(
    lost: Option<&SessionLost>,
    class: Option<ObjectClass>,
    options: &TrackerOptions,
    reacquire: Option<ReacquireMode>,
) -> Option<LostSetup> {
    lost.map(|l| l.setup(class, options, reacquire))
}

/// A session's track from another server's snapshot, judged by this server's calibration for
/// its class and settings, on model set `set`.
pub fn resumed_state(
    lost: Option<&SessionLost>,
    resume: SessionResume,
    set: usize,
) -> SessionState {
    SessionState {
        lost: session_lost(
            lost,
            resume.class,
            &resume.tracker.options,
            resume.reacquire,
        ),
        tracker: resume.tracker,
        set,
    }
}

/// A session's new track from its first frame, judged by `lost` when it is Some.
pub fn start_state(
    config: &TrackerConfig,
    options: &TrackerOptions,
    lost: Option<LostSetup>,
    set: usize,
    start: &SessionStart,
) -> SessionState {
    let tracker = TrackerState::start(
        config,
        options,
        lost.is_some(),
        &start.init_box,
        &start.points,
        start.seed,
    );
    SessionState { tracker, set, lost }
}

/// The fingerprint of a tracker configuration and the graphs of one model set ("baseline"
/// without one): a sha256 of the settings as JSON, so any changed value changes it.
pub fn fingerprint(config: &TrackerConfig, graphs: &str) -> String {
    use sha2::Digest;
    let settings = serde_json::to_string(config).unwrap_or_default();
    let digest = sha2::Sha256::digest(format!("{settings}\n{graphs}").as_bytes());
    digest.iter().map(|b| format!("{b:02x}")).collect()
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
        classical_options(&self.config, options)?;
        let lost = session_lost(self.lost.as_deref(), start.class, options, start.reacquire);
        Ok(start_state(&self.config, options, lost, 0, start))
    }

    fn resume_session(&self, resume: SessionResume) -> Result<SessionState, ServiceError> {
        classical_options(&self.config, &resume.tracker.options)?;
        Ok(resumed_state(self.lost.as_deref(), resume, 0))
    }

    fn fingerprint(&self, _class: Option<ObjectClass>) -> String {
        fingerprint(&self.config, "baseline")
    }

    fn tracker_config(&self) -> &TrackerConfig {
        &self.config
    }

    fn new_worker(&self, _index: usize) -> Result<Box<dyn BackendWorker>, ServiceError> {
        Ok(Box::new(BaselineWorker {
            parts: ClassicalParts::new(self.config.clone()),
        }))
    }
}

struct BaselineWorker {
    parts: ClassicalParts,
}

impl BackendWorker for BaselineWorker {
    fn step(&mut self, item: &mut BatchItem<'_>) -> Result<StepResult, ServiceError> {
        self.parts
            .step(item.state, item.frame, item.oracle, None, None)
    }
}

/// A session state for the unit tests of the serving machinery, which never step it.
#[cfg(test)]
pub(crate) fn test_state() -> SessionState {
    let config = crate::config::Config::load(None)
        .expect("embedded config")
        .tracker;
    let options = TrackerOptions {
        search: crate::tracker::SearchKind::Kalman,
        candidates: 8,
        aggregation: crate::tracker::Aggregation::All,
        scorer: crate::tracker::ScorerKind::Chamfer,
    };
    let b = Box3::new([0.0; 3], [1.0; 3], 0.0);
    let tracker = TrackerState::start(&config, &options, false, &b, &PointCloud::default(), 1);
    SessionState {
        tracker,
        set: 0,
        lost: None,
    }
}
