//! What a job keeps between invocations: each run's [`RunResult`] under `OUT/runs/<class>/<id>/`,
//! the stage timings in `OUT/runs/latency.json`, and the fingerprints that decide whether a saved
//! result still belongs to the current job.
//!
//! The serialized structs, their field order and the hashing inputs are the compatibility
//! contract with every result saved so far: changing any of them recomputes the whole report.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::plan::{ModelVariant, RunSpec};
use super::run::ExperimentContext;
use crate::config::{Config, cli_name};
use crate::error::{Error, Result};
use crate::eval::record::FrameRecord;
use crate::eval::summary::{ClassSummary, EvalConfig, LostRunConfig, RunInfo, summarise};
use crate::kitti::{ClassFilter, ObjectClass};
use crate::learned::manifest::sha256_hex;
use crate::learned::models::GRAPH_NAMES;
use crate::learned::timings::quantile;
use crate::learned::{ModelBundle, ModelSets};

/// The sha256 of each graph of one model directory. A run is keyed by the graphs it reads only,
/// so retraining the RPN keeps the Kalman / particle runs, which never call it.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct GraphShas(pub BTreeMap<String, String>);

impl GraphShas {
    /// Per graph, the sha256 of that graph of every set, with its class (`Car=…,Van=…`): a
    /// retrained class set recomputes the runs that read the retrained graphs.
    pub fn of_sets(sets: &ModelSets) -> Self {
        let mut out: BTreeMap<String, String> = BTreeMap::new();
        for bundle in sets.sets() {
            for (graph, sha) in GraphShas::of(bundle).0 {
                let joined = out.entry(graph).or_default();
                if !joined.is_empty() {
                    joined.push(',');
                }
                joined.push_str(&format!("{}={sha}", bundle.class));
            }
        }
        GraphShas(out)
    }

    /// The sha256 of every graph `bundle` holds.
    pub fn of(bundle: &ModelBundle) -> Self {
        GraphShas(
            GRAPH_NAMES
                .iter()
                .filter_map(|g| Some((g.to_string(), bundle.sha256(g)?.to_string())))
                .collect(),
        )
    }

    /// One sha256 over the listed graphs' sha256 (a graph the directory lacks counts as "").
    pub fn fingerprint(&self, graphs: &[&str]) -> String {
        let joined: Vec<&str> = graphs
            .iter()
            .map(|g| self.0.get(*g).map_or("", String::as_str))
            .collect();
        sha256_hex(joined.join(",").as_bytes())
    }

    /// The fingerprint of the whole directory, as the report prints it.
    pub fn whole(&self) -> String {
        self.fingerprint(&GRAPH_NAMES)
    }
}

/// One hash over every setting the tracking step reads, so a saved run whose crop, rasters,
/// anchors or selection differ from the current configuration is recomputed.
pub fn settings_fingerprint(config: &Config) -> Result<String> {
    let sections = (
        &config.tracker,
        &config.bev,
        &config.rpn,
        &config.siamese3d,
        &config.classes,
    );
    let json = serde_json::to_string(&sections).map_err(|e| Error::Config {
        origin: "tracking settings".into(),
        message: format!("cannot encode them for their fingerprint: {e}"),
    })?;
    Ok(sha256_hex(json.as_bytes()))
}

/// The saved outcome of one run (`result.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    pub class: ObjectClass,
    pub spec: RunSpec,
    /// The evaluation settings and data fingerprint the numbers belong to; a saved result whose
    /// settings differ from the current job's is recomputed.
    pub config: EvalConfig,
    pub data_fingerprint: String,
    /// `--max-frames` of the job (None: every frame); a different subset is recomputed.
    pub max_frames: Option<usize>,
    pub models_sha256: String,
    /// [`ExperimentContext::settings_sha256`] of the job that computed it ("" before it existed,
    /// which never matches).
    #[serde(default)]
    pub settings_sha256: String,
    pub scores: ClassSummary,
    pub latency_ms: LatencyStats,
}

/// Per-frame tracker latency over the tracked (non-first) frames of a run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct LatencyStats {
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub mean: f64,
}

impl LatencyStats {
    pub fn of(records: &[FrameRecord]) -> Self {
        let v: Vec<f64> = records
            .iter()
            .filter(|r| r.candidates > 0)
            .map(|r| r.latency_ms)
            .collect();
        if v.is_empty() {
            return LatencyStats::default();
        }
        LatencyStats {
            p50: quantile(v.clone(), 0.5),
            p90: quantile(v.clone(), 0.9),
            p99: quantile(v.clone(), 0.99),
            mean: v.iter().sum::<f64>() / v.len() as f64,
        }
    }
}

/// `runs/latency.json`: the stage timings with the models they were measured on.
#[derive(Debug, Serialize, Deserialize)]
struct SavedLatency {
    models_sha256: String,
    breakdown: Vec<LatencyBreakdown>,
}

/// Stage timings of the learned tracker at top-16, for the report's latency table.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct LatencyBreakdown {
    /// (stage, p50 ms, p99 ms, mean ms); the last row is the whole step.
    pub stages: Vec<(String, f64, f64, f64)>,
    pub frames: usize,
    pub tracklets: usize,
    /// ONNX Runtime intra-op threads of the one tracker.
    pub intra_threads: usize,
}

impl ExperimentContext {
    fn run_dir(&self, class: ObjectClass, spec: &RunSpec) -> PathBuf {
        self.out.join("runs").join(class.as_str()).join(spec.id())
    }

    fn config_of(&self, class: ObjectClass, spec: &RunSpec) -> EvalConfig {
        EvalConfig {
            class: class.as_str().to_string(),
            search: cli_name(&spec.search),
            candidates: spec.candidates,
            aggregation: cli_name(&spec.aggregation),
            oracle: spec.oracle,
            best_proposal: true,
            lost: spec.reacquire.and_then(|mode| {
                Some(LostRunConfig {
                    reacquire: cli_name(&mode),
                    ..self.lost.get(&class)?.clone()
                })
            }),
            scorer: cli_name(&spec.scorer),
            ..self.base.clone()
        }
    }

    /// The fingerprint of the graphs `spec` reads, from the model directory it reads them from.
    pub(super) fn sha_of(&self, spec: &RunSpec) -> String {
        let graphs = spec.graphs();
        if graphs.is_empty() {
            return String::new();
        }
        match spec.models {
            ModelVariant::Default => self.models.fingerprint(&graphs),
            ModelVariant::NoCompletion => self
                .ablation
                .as_ref()
                .map(|a| a.fingerprint(&graphs))
                .unwrap_or_default(),
        }
    }

    /// The saved result of `spec` on `class`, if it was computed with the current settings.
    pub fn saved(&self, class: ObjectClass, spec: &RunSpec) -> Option<RunResult> {
        let path = self.run_dir(class, spec).join("result.json");
        let text = std::fs::read_to_string(path).ok()?;
        let r: RunResult = serde_json::from_str(&text).ok()?;
        let current = r.config == self.config_of(class, spec)
            && r.data_fingerprint == self.data_fingerprint
            && r.max_frames == self.max_frames
            && r.models_sha256 == self.sha_of(spec)
            && r.settings_sha256 == self.settings_sha256;
        current.then_some(r)
    }

    fn latency_path(&self) -> PathBuf {
        self.out.join("runs").join("latency.json")
    }

    /// The stage timings last measured for the current default models, if any.
    pub fn saved_latency(&self) -> Option<Vec<LatencyBreakdown>> {
        let text = std::fs::read_to_string(self.latency_path()).ok()?;
        let saved: SavedLatency = serde_json::from_str(&text).ok()?;
        (saved.models_sha256 == self.models.whole()).then_some(saved.breakdown)
    }

    pub fn save_latency(&self, breakdown: &[LatencyBreakdown]) -> Result<()> {
        let path = self.latency_path();
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        }
        let saved = SavedLatency {
            models_sha256: self.models.whole(),
            breakdown: breakdown.to_vec(),
        };
        let text = serde_json::to_string_pretty(&saved)
            .map_err(|e| Error::invalid_file(&path, format!("cannot encode the timings: {e}")))?;
        std::fs::write(&path, text).map_err(|e| Error::io(&path, e))
    }

    /// Summarises the records of a finished run and saves them.
    pub fn save(
        &self,
        class: ObjectClass,
        spec: &RunSpec,
        records: &[FrameRecord],
    ) -> Result<RunResult> {
        let info = RunInfo {
            class: ClassFilter::Only(class),
            command: self.command.clone(),
            data_fingerprint: self.data_fingerprint.clone(),
            config: self.config_of(class, spec),
        };
        let summary = summarise(records, &info);
        let scores = summary
            .classes
            .get(class.as_str())
            .cloned()
            .ok_or_else(|| Error::Tracker(format!("run {} has no {class} frames", spec.id())))?;
        let result = RunResult {
            class,
            spec: *spec,
            config: info.config,
            data_fingerprint: self.data_fingerprint.clone(),
            max_frames: self.max_frames,
            models_sha256: self.sha_of(spec),
            settings_sha256: self.settings_sha256.clone(),
            scores,
            latency_ms: LatencyStats::of(records),
        };
        let dir = self.run_dir(class, spec);
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        let path = dir.join("result.json");
        let text = serde_json::to_string_pretty(&result)
            .map_err(|e| Error::invalid_file(&path, format!("cannot encode the result: {e}")))?;
        std::fs::write(&path, text).map_err(|e| Error::io(&path, e))?;
        Ok(result)
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::super::testing::{context, record, shas};
    use super::*;
    use crate::learned::models::{POINTNET, SEARCH, TEMPLATE};
    use crate::tracker::SearchKind;

    #[test]
    fn runs_are_keyed_by_the_graphs_they_read() {
        let mut ctx = context(Path::new("unused"));
        let kalman = RunSpec::new(SearchKind::Kalman, 147);
        let rpn = RunSpec::new(SearchKind::Rpn, 16);
        let rpn_chamfer = rpn.with_chamfer();
        let before: Vec<String> = [kalman, rpn, rpn_chamfer]
            .iter()
            .map(|s| ctx.sha_of(s))
            .collect();
        // A retrained RPN: new template and search graphs, the same PointNet.
        for g in [TEMPLATE, SEARCH] {
            ctx.models.0.insert(g.to_string(), format!("new-{g}"));
        }
        assert_eq!(ctx.sha_of(&kalman), before[0]);
        assert_ne!(ctx.sha_of(&rpn), before[1]);
        assert_ne!(ctx.sha_of(&rpn_chamfer), before[2]);
        assert_eq!(ctx.sha_of(&kalman.with_chamfer()), "");
        ctx.models
            .0
            .insert(POINTNET.to_string(), "new-pointnet".into());
        assert_ne!(ctx.sha_of(&kalman), before[0]);
        assert_eq!(ctx.models.whole(), ctx.models.fingerprint(&GRAPH_NAMES));
    }

    #[test]
    fn saved_latency_belongs_to_its_models() {
        let dir = tempfile::tempdir().expect("temp dir");
        let mut ctx = context(dir.path());
        assert!(ctx.saved_latency().is_none());
        let measured = vec![LatencyBreakdown {
            stages: vec![("whole step".into(), 20.0, 30.0, 21.0)],
            frames: 10,
            tracklets: 1,
            intra_threads: 2,
        }];
        ctx.save_latency(&measured).expect("saves");
        let back = ctx.saved_latency().expect("read back");
        assert_eq!(back[0].stages, measured[0].stages);
        ctx.models = shas("b");
        assert!(
            ctx.saved_latency().is_none(),
            "timings of other models are not reused"
        );
    }

    #[test]
    fn latency_quantiles_skip_first_frames() {
        let mut records = vec![record(0, 1000.0)];
        records.extend((1..=100).map(|i| record(16, i as f64)));
        let l = LatencyStats::of(&records);
        // Nearest rank over 100 values: index round(99 · 0.5) = 50 → 51 ms.
        assert_eq!(l.p50, 51.0);
        assert_eq!(l.p99, 99.0);
        assert!((l.mean - 50.5).abs() < 1e-9);
    }

    #[test]
    fn a_saved_run_is_reused_only_under_the_same_settings() {
        let dir = tempfile::tempdir().expect("temp dir");
        let mut ctx = context(dir.path());
        let spec = RunSpec::new(SearchKind::Kalman, 147);
        let records: Vec<FrameRecord> = (0..5)
            .map(|i| record(usize::from(i > 0) * 147, 1.0))
            .collect();
        let saved = ctx.save(ObjectClass::Car, &spec, &records).expect("saves");
        let back = ctx.saved(ObjectClass::Car, &spec).expect("reused");
        assert_eq!(back.scores.frames, saved.scores.frames);
        ctx.settings_sha256 = "other crop scale".into();
        assert!(ctx.saved(ObjectClass::Car, &spec).is_none());
        ctx.settings_sha256 = "s".into();
        ctx.max_frames = Some(1500);
        assert!(ctx.saved(ObjectClass::Car, &spec).is_none());
        ctx.max_frames = None;
        ctx.models
            .0
            .insert(POINTNET.to_string(), "retrained".into());
        assert!(ctx.saved(ObjectClass::Car, &spec).is_none());
    }

    #[test]
    fn graph_fingerprints_hash_the_joined_graph_shas() {
        // Saved results carry this hash; its input must stay "sha,sha,…" in the listed order.
        let ctx = context(Path::new("unused"));
        let expected = sha256_hex(format!("a-{TEMPLATE},a-{SEARCH}").as_bytes());
        assert_eq!(ctx.models.fingerprint(&[TEMPLATE, SEARCH]), expected);
        assert_eq!(
            GraphShas::default().fingerprint(&[POINTNET]),
            sha256_hex(b"")
        );
    }
}
