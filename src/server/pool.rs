//! The learned tracker behind a shared ONNX Runtime pool: every worker owns one set of
//! sessions (template, search + RPN, PointNet — `Session::run` takes `&mut self`) per model set
//! (one per class, opened when it first steps a session of that class) and lends them to
//! whichever tracking session it steps, so N workers serve any number of clients with N
//! sessions per model, as Triton's instance groups do. A session holds only its tracker state
//! (`TrackerState`: model point cloud, last box, RNG, a classical sampler's own state).

use std::sync::Arc;

use super::backend::{
    BackendWorker, BatchItem, ClassicalParts, GraphInfo, ModelInfo, SessionResume, SessionStart,
    SessionState, StepResult, TrackerBackend, fingerprint, resumed_state, session_lost,
    start_state,
};
use super::error::ServiceError;
use crate::compose::{self, SessionLost};
use crate::error::Result;
use crate::kitti::ObjectClass;
use crate::learned::{ModelBundle, ModelSets, RpnProposals, SiameseScorer, models};
use crate::tracker::{
    CandidateScorer, ProposalGenerator, TrackerConfig, TrackerOptions, validate_settings,
};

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
        validate_settings(&backend.config, &options)?;
        Ok(backend)
    }

    /// Judges the sessions' steps by the calibrations `lost` finds (None: the paper's tracker).
    pub fn with_lost(mut self, lost: Option<Arc<SessionLost>>) -> Self {
        self.lost = lost;
        self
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
        validate_settings(&self.config, options)?;
        let lost = session_lost(self.lost.as_deref(), start.class, options, start.reacquire);
        let set = self.models.index_for(start.class);
        Ok(start_state(&self.config, options, lost, set, start))
    }

    fn resume_session(
        &self,
        resume: SessionResume,
    ) -> std::result::Result<SessionState, ServiceError> {
        validate_settings(&self.config, &resume.tracker.options)?;
        let set = self.models.index_for(resume.class);
        Ok(resumed_state(self.lost.as_deref(), resume, set))
    }

    fn fingerprint(&self, class: Option<ObjectClass>) -> String {
        let set = self.models.for_class(class);
        let graphs: Vec<&str> = models::GRAPH_NAMES
            .iter()
            .map(|&name| set.sha256(name).unwrap_or("unknown"))
            .collect();
        fingerprint(&self.config, &graphs.join(","))
    }

    fn tracker_config(&self) -> &TrackerConfig {
        &self.config
    }

    fn new_worker(
        &self,
        _index: usize,
    ) -> std::result::Result<Box<dyn BackendWorker>, ServiceError> {
        // Sessions of a model set are opened on a worker when it first steps a session of it:
        // a server whose clients track only cars never holds the other classes' sessions.
        Ok(Box::new(PoolWorker {
            parts: ClassicalParts::new(self.config.clone()),
            networks: WorkerNetworks {
                models: self.models.clone(),
                sets: (0..self.models.sets().count()).map(|_| None).collect(),
            },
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

/// One worker: its classical parts and its ONNX Runtime sessions.
struct PoolWorker {
    parts: ClassicalParts,
    networks: WorkerNetworks,
}

/// One worker's ONNX Runtime sessions, per model set (None until it first needs them).
struct WorkerNetworks {
    models: Arc<ModelSets>,
    sets: Vec<Option<SetNetworks>>,
}

impl WorkerNetworks {
    fn get(&mut self, set: usize) -> std::result::Result<&mut SetNetworks, ServiceError> {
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
        let set = self.networks.get(item.state.set)?;
        let networks = match &mut set.wide {
            Some(wide) if item.alone => wide,
            _ => &mut set.narrow,
        };
        self.parts.step(
            item.state,
            item.frame,
            item.oracle,
            Some(&mut networks.rpn as &mut dyn ProposalGenerator),
            Some(&mut networks.scorer as &mut dyn CandidateScorer),
        )
    }
}
