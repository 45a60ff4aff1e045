//! Where a tracker's calibrations live and which of them apply: one file per class under the
//! model directory, `calibration/<Class>/<search>-<candidates>-<scorer>-<aggregation>.json`,
//! used only while its tracker settings, its graphs and its meaning of "on target" are the
//! running tracker's.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use crate::config::cli_name;
use crate::error::Result;
use crate::kitti::ObjectClass;
use crate::learned::{ModelBundle, ModelSets, models};
use crate::tracker::{Calibration, LostConfig, LostPlan, LostSetup, ReacquireMode, TrackerOptions};

/// The calibration file of `class` under `options` in the model directory `dir`: where
/// `bevtrack calibrate` writes it and trackers look for it.
pub fn calibration_path(dir: &Path, class: ObjectClass, options: &TrackerOptions) -> PathBuf {
    dir.join("calibration")
        .join(class.as_str())
        .join(calibration_file_name(options))
}

fn calibration_file_name(options: &TrackerOptions) -> String {
    format!(
        "{}-{}-{}-{}.json",
        cli_name(&options.search),
        options.candidates,
        cli_name(&options.scorer),
        cli_name(&options.aggregation)
    )
}

/// The sha256 of each graph a tracker of `options` runs (none for a classical one).
pub fn graph_hashes(
    options: &TrackerOptions,
    models: Option<&ModelBundle>,
) -> BTreeMap<String, String> {
    let mut names = Vec::new();
    if options.search.is_learned() {
        names.extend([models::TEMPLATE, models::SEARCH]);
    }
    if options.scorer.is_learned() {
        names.push(models::POINTNET);
    }
    names
        .into_iter()
        .filter_map(|n| Some((n.to_string(), models?.sha256(n)?.to_string())))
        .collect()
}

/// Why `calibration` does not fit the running tracker, if it does not.
fn mismatch(
    calibration: &Calibration,
    class: ObjectClass,
    options: &TrackerOptions,
    graphs: &BTreeMap<String, String>,
    config: &LostConfig,
) -> Option<String> {
    if calibration.class != class.as_str() {
        return Some(format!("it was fitted on {}", calibration.class));
    }
    if calibration.tracker != *options {
        return Some(format!(
            "it was fitted for the tracker settings {:?}",
            calibration.tracker
        ));
    }
    if calibration.graphs != *graphs {
        return Some("it was fitted for other model graphs (their sha256 differ)".to_string());
    }
    if calibration.on_target_iou != config.on_target_iou {
        return Some(format!(
            "it predicts IoU >= {}, [lost] on_target_iou is {}",
            calibration.on_target_iou, config.on_target_iou
        ));
    }
    None
}

/// The command that re-makes a calibration.
pub fn calibrate_command(class: ObjectClass, options: &TrackerOptions) -> String {
    format!(
        "bevtrack calibrate --data DIR --split val --class {class} --search {} --candidates {} \
         --scorer {} --aggregation {}",
        cli_name(&options.search),
        options.candidates,
        cli_name(&options.scorer),
        cli_name(&options.aggregation)
    )
}

/// The lost plan of trackers of `options` for `classes`: the calibrations of the model
/// directory `dir` that fit them. A class without a file has none (its tracks stay TRACKING); a
/// file that no longer fits is left out with a warning naming the command that re-makes it; a
/// file that cannot be read is an error.
pub fn lost_plan(
    dir: &Path,
    classes: &[ObjectClass],
    options: &TrackerOptions,
    models: Option<&ModelSets>,
    config: &LostConfig,
    mode: ReacquireMode,
) -> Result<LostPlan> {
    let mut calibrations = BTreeMap::new();
    for &class in classes {
        // A class's steps run on its own model set: its calibration must be of those graphs.
        let graphs = graph_hashes(options, models.map(|m| &**m.for_class(Some(class))));
        let path = calibration_path(dir, class, options);
        if !path.is_file() {
            tracing::info!(
                class = %class,
                path = %path.display(),
                "no calibration: confidence unknown, tracks stay TRACKING"
            );
            continue;
        }
        let calibration = Calibration::read(&path)?;
        match mismatch(&calibration, class, options, &graphs, config) {
            Some(why) => tracing::warn!(
                path = %path.display(),
                "calibration not used: {why}; re-make it with `{}`",
                calibrate_command(class, options)
            ),
            None => {
                calibrations.insert(class, Arc::new(calibration));
            }
        }
    }
    Ok(LostPlan {
        config: config.clone(),
        mode,
        calibrations,
    })
}

/// Distinct tracker settings whose plans a server keeps; sessions of other settings still get
/// theirs, read again at each start (settings come from clients, so the cache is bounded).
pub const MAX_CACHED_PLANS: usize = 64;

/// The lost setups of a server's sessions: the plan of each set of tracker settings a session
/// asks for, read from the model directory on first use.
pub struct SessionLost {
    dir: PathBuf,
    models: Option<Arc<ModelSets>>,
    config: LostConfig,
    mode: ReacquireMode,
    plans: Mutex<HashMap<TrackerOptions, Arc<LostPlan>>>,
}

impl SessionLost {
    pub fn new(
        dir: PathBuf,
        models: Option<Arc<ModelSets>>,
        config: LostConfig,
        mode: ReacquireMode,
    ) -> Self {
        SessionLost {
            dir,
            models,
            config,
            mode,
            plans: Mutex::new(HashMap::new()),
        }
    }

    /// The server's re-acquisition mode.
    pub fn mode(&self) -> ReacquireMode {
        self.mode
    }

    /// The setup of a session of `class` under `options`, re-acquiring by `mode` (the
    /// server's when None). A calibration file that cannot be read is logged and left out: a
    /// session is not refused for it.
    pub fn setup(
        &self,
        class: Option<ObjectClass>,
        options: &TrackerOptions,
        mode: Option<ReacquireMode>,
    ) -> LostSetup {
        let plan = self.plan(options);
        LostSetup {
            mode: mode.unwrap_or(self.mode),
            ..plan.setup(class)
        }
    }

    fn plan(&self, options: &TrackerOptions) -> Arc<LostPlan> {
        let cached = |plans: &HashMap<TrackerOptions, Arc<LostPlan>>| plans.get(options).cloned();
        if let Some(plan) = self.plans.lock().ok().as_deref().and_then(cached) {
            return plan;
        }
        let plan = lost_plan(
            &self.dir,
            &ObjectClass::SOT,
            options,
            self.models.as_deref(),
            &self.config,
            self.mode,
        )
        .unwrap_or_else(|e| {
            tracing::warn!(error = %e, "calibrations not used");
            LostPlan {
                config: self.config.clone(),
                mode: self.mode,
                calibrations: BTreeMap::new(),
            }
        });
        let plan = Arc::new(plan);
        if let Ok(mut plans) = self.plans.lock()
            && plans.len() < MAX_CACHED_PLANS
        {
            plans.insert(*options, plan.clone());
        }
        plan
    }
}
