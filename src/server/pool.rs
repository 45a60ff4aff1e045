//! The learned tracker behind a shared ONNX Runtime pool: every worker owns one set of
//! sessions (template, search + RPN, PointNet — `Session::run` takes `&mut self`) per model set
//! (one per class, opened when it first steps a session of that class) and lends them to
//! whichever tracking session it steps, so N workers serve any number of clients with N
//! sessions per model, as Triton's instance groups do. A session holds only its tracker state
//! (model point cloud, last box, RNG, and a classical sampler's own state when it uses one).

use std::sync::Arc;

use super::backend::{
    BackendWorker, BatchItem, GraphInfo, ModelInfo, SessionStart, SessionState, StepResult,
    TrackerBackend, session_lost,
};
use super::error::ServiceError;
use crate::compose::{self, SessionLost};
use crate::error::{Error, Result};
use crate::geometry::Box3;
use crate::kitti::ObjectClass;
use crate::learned::{ModelBundle, ModelSets, RpnProposals, SiameseScorer, models};
use crate::tracker::{
    CandidateScorer, Parts, ProposalContext, ProposalGenerator, Proposals, ScorerKind, SearchKind,
    SingleObjectTracker, TrackerConfig, TrackerOptions,
};

/// Stands in a session's tracker for a part its worker lends at every step; it never runs, and
/// says so if it ever does.
struct LentByWorker;

impl ProposalGenerator for LentByWorker {
    fn name(&self) -> &str {
        "lent-rpn"
    }
    fn reset(&mut self, _first: &Box3) {}
    fn propose(&mut self, _ctx: &ProposalContext<'_>) -> Result<Proposals> {
        Err(Error::Tracker(
            "the RPN of a pooled session runs only on a worker".to_string(),
        ))
    }
}

impl CandidateScorer for LentByWorker {
    fn name(&self) -> &str {
        "lent-siamese"
    }
    fn score(
        &mut self,
        _model: &crate::geometry::PointCloud,
        _candidates: &[crate::geometry::PointCloud],
    ) -> Result<Vec<f32>> {
        Err(Error::Tracker(
            "the PointNet of a pooled session runs only on a worker".to_string(),
        ))
    }
}

/// A session of the pool: its tracker, which parts the worker lends it, and from which model
/// set (the session's class's, [`ModelSets::index_for`]).
struct PooledSession {
    tracker: SingleObjectTracker,
    lend_rpn: bool,
    lend_scorer: bool,
    set: usize,
}

pub struct PooledBackend {
    config: TrackerConfig,
    options: TrackerOptions,
    models: Arc<ModelSets>,
    lost: Option<Arc<SessionLost>>,
}

impl PooledBackend {
    /// Fails at startup when the default options cannot run (e.g. a bad candidate count).
    pub fn new(
        config: TrackerConfig,
        options: TrackerOptions,
        models: Arc<ModelSets>,
    ) -> Result<Self> {
        for bundle in models.sets() {
            tracing::info!(
                class = %bundle.class,
                manifest = %bundle.manifest.path.display(),
                "model set"
            );
        }
        let backend = PooledBackend {
            config,
            options,
            models,
            lost: None,
        };
        backend.session_tracker(&options, None)?;
        Ok(backend)
    }

    /// Judges the sessions' steps by the calibrations `lost` finds (None: the paper's tracker).
    pub fn with_lost(mut self, lost: Option<Arc<SessionLost>>) -> Self {
        self.lost = lost;
        self
    }

    fn session_tracker(
        &self,
        options: &TrackerOptions,
        class: Option<ObjectClass>,
    ) -> Result<PooledSession> {
        let lend_rpn = options.search.is_learned();
        let lend_scorer = options.scorer.is_learned();
        // The classical parts are built as usual (they carry per-session state); the learned
        // ones are placeholders filled by the worker at each step.
        let classical = TrackerOptions {
            search: if lend_rpn {
                SearchKind::Kalman
            } else {
                options.search
            },
            scorer: ScorerKind::Chamfer,
            ..*options
        };
        let own = SingleObjectTracker::new(&self.config, &classical)?;
        let tracker = if lend_rpn || lend_scorer {
            let (proposals, scorer) = own.into_parts();
            let proposals: Box<dyn ProposalGenerator> = if lend_rpn {
                Box::new(LentByWorker)
            } else {
                proposals
            };
            let scorer: Box<dyn CandidateScorer> = if lend_scorer {
                Box::new(LentByWorker)
            } else {
                scorer
            };
            SingleObjectTracker::with_parts(&self.config, options, proposals, scorer)
        } else {
            own
        };
        Ok(PooledSession {
            tracker,
            lend_rpn,
            lend_scorer,
            set: self.models.index_for(class),
        })
    }
}

impl TrackerBackend for PooledBackend {
    fn model_info(&self) -> ModelInfo {
        let o = &self.options;
        ModelInfo {
            name: "bevtrack-learned".to_string(),
            version: format!(
                "{:?}-{}-{:?}-{:?}",
                o.search, o.candidates, o.aggregation, o.scorer
            )
            .to_lowercase(),
            backend: "onnxruntime".to_string(),
            sha256: self
                .models
                .default_set()
                .sha256(models::SEARCH)
                .unwrap_or("unknown")
                .to_string(),
            graphs: self
                .models
                .sets()
                .flat_map(|set| {
                    models::GRAPH_NAMES.iter().map(move |&name| GraphInfo {
                        class: set.class.to_string(),
                        name: name.to_string(),
                        file: set
                            .manifest
                            .graph(name)
                            .map(|g| g.file.clone())
                            .unwrap_or_default(),
                        sha256: set.sha256(name).unwrap_or("unknown").to_string(),
                    })
                })
                .collect(),
        }
    }

    fn start_session(
        &self,
        start: &SessionStart,
    ) -> std::result::Result<SessionState, ServiceError> {
        let options = start.options.as_ref().unwrap_or(&self.options);
        let mut session = self.session_tracker(options, start.class)?;
        session
            .tracker
            .set_lost_setup(session_lost(self.lost.as_deref(), start, options));
        session
            .tracker
            .start(&start.init_box, &start.points, start.seed);
        Ok(Box::new(session))
    }

    fn new_worker(
        &self,
        _index: usize,
    ) -> std::result::Result<Box<dyn BackendWorker>, ServiceError> {
        // Sessions of a model set are opened on a worker when it first steps a session of it:
        // a server whose clients track only cars never holds the other classes' sessions.
        Ok(Box::new(PoolWorker {
            models: self.models.clone(),
            sets: (0..self.models.sets().count()).map(|_| None).collect(),
        }))
    }
}

/// A worker's sessions of one model set. With the shared pool it keeps two: one thread of its
/// own for frames stepped beside others (the workers then fill the cores without
/// oversubscribing), and the pool of every core for a frame alone on the server.
struct SetNetworks {
    narrow: Networks,
    wide: Option<Networks>,
}

impl SetNetworks {
    fn open(m: &ModelBundle) -> Result<SetNetworks> {
        let networks = |threads| -> Result<Networks> {
            Ok(Networks {
                rpn: compose::rpn_proposals_with_threads(m, None, threads)?,
                scorer: compose::siamese_scorer_with_threads(m, None, threads)?,
            })
        };
        Ok(if m.intra_threads == crate::infer::SHARED_POOL {
            SetNetworks {
                narrow: networks(1)?,
                wide: Some(networks(crate::infer::SHARED_POOL)?),
            }
        } else {
            SetNetworks {
                narrow: networks(m.intra_threads)?,
                wide: None,
            }
        })
    }
}

/// One set of ONNX Runtime sessions.
struct Networks {
    rpn: RpnProposals,
    scorer: SiameseScorer,
}

/// One worker's ONNX Runtime sessions, per model set (None until it first needs them).
struct PoolWorker {
    models: Arc<ModelSets>,
    sets: Vec<Option<SetNetworks>>,
}

impl PoolWorker {
    fn networks(&mut self, set: usize) -> std::result::Result<&mut SetNetworks, ServiceError> {
        let bundle = self.models.sets().nth(set).ok_or_else(|| {
            ServiceError::Internal(format!("a session of model set {set}, which is not loaded"))
        })?;
        let slot = self
            .sets
            .get_mut(set)
            .ok_or_else(|| ServiceError::Internal(format!("no worker slot for model set {set}")))?;
        if slot.is_none() {
            *slot = Some(SetNetworks::open(bundle)?);
        }
        slot.as_mut()
            .ok_or_else(|| ServiceError::Internal("a model set's sessions vanished".into()))
    }
}

impl BackendWorker for PoolWorker {
    fn step(&mut self, item: &mut BatchItem<'_>) -> std::result::Result<StepResult, ServiceError> {
        let session = item.state.downcast_mut::<PooledSession>().ok_or_else(|| {
            ServiceError::Internal(format!(
                "session {} holds state of another backend",
                item.session_id
            ))
        })?;
        let set = self.networks(session.set)?;
        let networks = match &mut set.wide {
            Some(wide) if item.alone => wide,
            _ => &mut set.narrow,
        };
        let parts = Parts {
            proposals: session
                .lend_rpn
                .then_some(&mut networks.rpn as &mut dyn ProposalGenerator),
            scorer: session
                .lend_scorer
                .then_some(&mut networks.scorer as &mut dyn CandidateScorer),
        };
        Ok(session
            .tracker
            .step_with(item.frame, item.oracle, parts)?
            .into())
    }
}
