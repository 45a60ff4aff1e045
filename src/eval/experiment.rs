//! `bevtrack eval --experiment paper`: the seed paper's experiments (BMVC 2019, Tables 1–3 and
//! Fig. 4) as one resumable job that writes `REPORT.md` and SVG charts.
//!
//! Every table cell is one evaluation run ([`RunSpec`]) over the same tracklets. A run's result
//! is saved in `OUT/runs/<class>/<id>/result.json` as soon as it finishes and reused by a later
//! invocation with the same settings, so an interrupted job continues where it stopped and the
//! report can be re-rendered without tracking anything. "3D Siamese" is the tracker's own choice;
//! "best proposal" is, in the same run, the candidate closest to the ground truth on each frame
//! (what a perfect scorer would pick), which separates proposal quality from selection.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::plot::{self, Axes, Line, SeriesLabelPosition};
use super::record::FrameRecord;
use super::summary::{ClassSummary, EvalConfig, RunInfo, summarise};
use super::targets;
use crate::config::cli_name;
use crate::error::{Error, Result};
use crate::kitti::{ClassFilter, ObjectClass};
use crate::learned::manifest::sha256_hex;
use crate::learned::models::{GRAPH_NAMES, POINTNET, SEARCH, TEMPLATE};
use crate::learned::timings::quantile;
use crate::tracker::{Aggregation, ScorerKind, SearchKind};

/// Which trained models a run scores with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelVariant {
    /// The bundled models (trained with shape completion, λcomp as configured).
    Default,
    /// The completion ablation: trained with λcomp = 0.
    NoCompletion,
}

/// The sha256 of each graph of one model directory. A run is keyed by the graphs it reads only,
/// so retraining the RPN keeps the Kalman / particle runs, which never call it.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct GraphShas(pub BTreeMap<String, String>);

impl GraphShas {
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

/// One evaluation run of the experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunSpec {
    pub search: SearchKind,
    pub candidates: usize,
    pub aggregation: Aggregation,
    /// Search centred on the current ground truth (the exhaustive oracle row).
    pub oracle: bool,
    pub models: ModelVariant,
    /// How candidates are chosen; results saved before this field existed were all 3D Siamese.
    #[serde(default = "learned_scorer")]
    pub scorer: ScorerKind,
}

fn learned_scorer() -> ScorerKind {
    ScorerKind::Siamese
}

impl RunSpec {
    pub fn new(search: SearchKind, candidates: usize) -> Self {
        RunSpec {
            search,
            candidates,
            aggregation: Aggregation::All,
            oracle: false,
            models: ModelVariant::Default,
            scorer: ScorerKind::Siamese,
        }
    }

    /// The same run with the Chamfer scorer instead of the learned one.
    pub fn with_chamfer(self) -> Self {
        RunSpec {
            scorer: ScorerKind::Chamfer,
            ..self
        }
    }

    /// The trained graphs the run reads (none for Chamfer over a classical search).
    fn graphs(&self) -> Vec<&'static str> {
        let mut graphs = Vec::new();
        if self.search.is_learned() {
            graphs.extend([TEMPLATE, SEARCH]);
        }
        if self.scorer.is_learned() {
            graphs.push(POINTNET);
        }
        graphs
    }

    /// A file-name-safe id, e.g. `rpn-16-all`, `exhaustive-147-all-oracle`.
    pub fn id(&self) -> String {
        let mut id = format!(
            "{}-{}-{}",
            cli_name(&self.search),
            self.candidates,
            cli_name(&self.aggregation)
        );
        if self.oracle {
            id.push_str("-oracle");
        }
        if self.models == ModelVariant::NoCompletion {
            id.push_str("-no-completion");
        }
        if self.scorer == ScorerKind::Chamfer {
            id.push_str("-chamfer");
        }
        id
    }

    /// How the paper's tables name the row, e.g. "RPN top-16", "KF-147".
    pub fn label(&self) -> String {
        let c = self.candidates;
        let name = search_name(self.search);
        let base = match self.search {
            SearchKind::Rpn => format!("{name} top-{c}"),
            _ => format!("{name}-{c}"),
        };
        if self.oracle {
            format!("{base}, oracle (search on GT)")
        } else {
            base
        }
    }
}

/// The paper's short name of a search space.
fn search_name(search: SearchKind) -> &'static str {
    match search {
        SearchKind::Rpn => "RPN",
        SearchKind::Kalman => "KF",
        SearchKind::Particle => "PF",
        SearchKind::Exhaustive => "Exhaustive",
    }
}

/// The candidate counts of the sweep, to the end of the paper's Fig. 4 (1…160).
pub const SWEEP_CANDIDATES: [usize; 6] = [1, 4, 16, 64, 147, 160];
/// The counts of the aggregation table.
pub const AGGREGATION_CANDIDATES: [usize; 3] = [147, 16, 1];
pub const AGGREGATIONS: [Aggregation; 4] = [
    Aggregation::Previous,
    Aggregation::First,
    Aggregation::FirstAndPrevious,
    Aggregation::All,
];
/// The classes of the main table, in the order papers report them.
pub const MAIN_CLASSES: [ObjectClass; 4] = [
    ObjectClass::Car,
    ObjectClass::Pedestrian,
    ObjectClass::Van,
    ObjectClass::Cyclist,
];

/// The main table's rows: KF-147, PF-147, RPN top-1/16/147, the exhaustive oracle.
pub fn main_table_runs() -> Vec<RunSpec> {
    let mut oracle = RunSpec::new(SearchKind::Exhaustive, 147);
    oracle.oracle = true;
    vec![
        RunSpec::new(SearchKind::Kalman, 147),
        RunSpec::new(SearchKind::Particle, 147),
        RunSpec::new(SearchKind::Rpn, 1),
        RunSpec::new(SearchKind::Rpn, 16),
        RunSpec::new(SearchKind::Rpn, 147),
        oracle,
    ]
}

/// Score vs number of candidates for RPN, KF and PF.
pub fn sweep_runs() -> Vec<RunSpec> {
    [SearchKind::Rpn, SearchKind::Kalman, SearchKind::Particle]
        .into_iter()
        .flat_map(|s| SWEEP_CANDIDATES.map(|c| RunSpec::new(s, c)))
        .collect()
}

/// RPN at 147, 16 and 1 candidates under every aggregation policy.
pub fn aggregation_runs() -> Vec<RunSpec> {
    AGGREGATION_CANDIDATES
        .into_iter()
        .flat_map(|c| {
            AGGREGATIONS.map(|a| RunSpec {
                aggregation: a,
                ..RunSpec::new(SearchKind::Rpn, c)
            })
        })
        .collect()
}

/// Car runs scored by the Chamfer distance (SC3D's classical scorer) on the same frames as the
/// learned scorer's: KF-147 (SC3D's tracker), RPN top-16 and the exhaustive oracle.
pub fn chamfer_runs() -> Vec<RunSpec> {
    let mut oracle = RunSpec::new(SearchKind::Exhaustive, 147);
    oracle.oracle = true;
    [
        RunSpec::new(SearchKind::Kalman, 147),
        RunSpec::new(SearchKind::Rpn, 16),
        oracle,
    ]
    .map(RunSpec::with_chamfer)
    .to_vec()
}

/// RPN top-16 with and without the completion-trained models.
pub fn ablation_runs() -> Vec<RunSpec> {
    let default = RunSpec::new(SearchKind::Rpn, 16);
    vec![
        default,
        RunSpec {
            models: ModelVariant::NoCompletion,
            ..default
        },
    ]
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

/// What an experiment evaluates of one class: known before any run, so the report states it
/// while runs are still pending.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClassSubset {
    pub class: ObjectClass,
    pub frames: usize,
    pub frames_in_split: usize,
    pub tracklets: usize,
}

/// The job's fixed context: what every run shares.
pub struct ExperimentContext {
    pub out: PathBuf,
    /// The settings of the runs apart from search / candidates / aggregation / oracle.
    pub base: EvalConfig,
    pub data_fingerprint: String,
    /// sha256 of every setting the tracking step reads (`[tracker]`, `[bev]`, `[rpn]`,
    /// `[siamese3d]`): a run saved under other settings is recomputed.
    pub settings_sha256: String,
    /// The graphs of the default and of the ablation models.
    pub models: GraphShas,
    pub ablation: Option<GraphShas>,
    /// The command line of the job, for the report.
    pub command: String,
    /// Per class: what is evaluated of the split, for the report.
    pub subset: Vec<ClassSubset>,
    /// Tracklets tracked at once.
    pub threads: usize,
    pub max_frames: Option<usize>,
    /// The stage timings come from `runs/latency.json` (an earlier job, `--no-latency` now).
    pub latency_saved: bool,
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
            scorer: cli_name(&spec.scorer),
            ..self.base.clone()
        }
    }

    /// The fingerprint of the graphs `spec` reads, from the model directory it reads them from.
    fn sha_of(&self, spec: &RunSpec) -> String {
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

/// Every run of the experiment, each once, in the order they are computed: the Car headline
/// first (main table, the Chamfer comparison, the completion ablation), then the other classes'
/// main tables, then the Car sweep and aggregation tables.
pub fn plan(classes: &[ObjectClass], with_ablation: bool) -> Vec<(ObjectClass, RunSpec)> {
    let mut plan: Vec<(ObjectClass, RunSpec)> = Vec::new();
    let mut push = |class: ObjectClass, spec: RunSpec| {
        if !plan.contains(&(class, spec)) {
            plan.push((class, spec));
        }
    };
    let car = ObjectClass::Car;
    let has_car = classes.contains(&car);
    if has_car {
        for spec in main_table_runs().into_iter().chain(chamfer_runs()) {
            push(car, spec);
        }
        if with_ablation {
            for spec in ablation_runs() {
                push(car, spec);
            }
        }
    }
    for &class in classes {
        for spec in main_table_runs() {
            push(class, spec);
        }
    }
    if has_car {
        for spec in sweep_runs().into_iter().chain(aggregation_runs()) {
            push(car, spec);
        }
    }
    plan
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

fn fmt(v: Option<f64>) -> String {
    v.map_or_else(|| "–".to_string(), |v| format!("{v:.1}"))
}

/// "Success / Precision" of a run's own picks, "–" where the run is missing.
fn own_pair(r: Option<&RunResult>) -> String {
    r.map_or_else(
        || "–".to_string(),
        |r| format!("{} / {}", fmt(r.scores.success), fmt(r.scores.precision)),
    )
}

fn bp(s: &ClassSummary) -> (Option<f64>, Option<f64>) {
    s.best_proposal
        .as_ref()
        .map_or((None, None), |b| (b.success, b.precision))
}

fn find<'a>(results: &'a [RunResult], class: ObjectClass, spec: &RunSpec) -> Option<&'a RunResult> {
    results.iter().find(|r| r.class == class && r.spec == *spec)
}

/// Writes `REPORT.md` and the charts from whatever results exist (missing cells show "–").
pub fn write_report(
    ctx: &ExperimentContext,
    results: &[RunResult],
    latency: &[LatencyBreakdown],
) -> Result<()> {
    let mut md = String::new();
    // `write!` into a String cannot fail; its results are ignored for that reason.
    let _ = writeln!(
        md,
        "# bevtrack — the paper's experiments on the simulated bench test split\n"
    );
    let _ = writeln!(md, "Produced by `{}`.\n", ctx.command);
    let _ = writeln!(
        md,
        "Split `{}`, R_rect {}, seed {}; data fingerprint `{}`; tracking settings fingerprint `{}`; models fingerprint (sha256 over the graphs' sha256) `{}`{}.\n",
        ctx.base.split,
        if ctx.base.apply_rect {
            "applied"
        } else {
            "dropped"
        },
        ctx.base.seed,
        ctx.data_fingerprint,
        ctx.settings_sha256,
        ctx.models.whole(),
        ctx.ablation
            .as_ref()
            .map(|a| format!(", ablation models `{}`", a.whole()))
            .unwrap_or_default()
    );
    let _ = writeln!(md, "| Class | frames evaluated | of | tracklets |");
    let _ = writeln!(md, "|---|---:|---:|---:|");
    for c in &ctx.subset {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} |",
            c.class, c.frames, c.frames_in_split, c.tracklets
        );
    }
    let _ = writeln!(
        md,
        "\nSuccess / Precision are the OPE AUCs in percent (sot-protocol.md). \"3D Siamese\" is the \
         tracker's own pick (the learned PointNet score); \"best proposal\" is, in the same run, \
         the candidate closest to the ground truth on each frame.\n"
    );

    let car = ObjectClass::Car;
    if ctx.subset.iter().any(|c| c.class == car) {
        let summary = |spec: RunSpec| find(results, car, &spec).map(|r| &r.scores);
        let step_p50_ms = latency
            .iter()
            .find(|b| b.intra_threads == 2)
            .and_then(|b| b.stages.last())
            .map(|&(_, p50, _, _)| p50);
        let checks = targets::check(&targets::TargetInputs {
            rpn16: summary(RunSpec::new(SearchKind::Rpn, 16)),
            kf147: summary(RunSpec::new(SearchKind::Kalman, 147)),
            step_p50_ms,
        });
        let _ = writeln!(md, "## Targets (Car)\n\n{}", targets::markdown(&checks));
    }

    let _ = writeln!(md, "## Main table (paper Table 1)\n");
    for &class in &MAIN_CLASSES {
        if !ctx.subset.iter().any(|c| c.class == class) {
            continue;
        }
        let _ = writeln!(md, "### {class}\n");
        let _ = writeln!(
            md,
            "| Search | 3D Siamese Success | 3D Siamese Precision | Best proposal Success | Best proposal Precision | p50 ms | failed frames |"
        );
        let _ = writeln!(md, "|---|---:|---:|---:|---:|---:|---:|");
        for spec in main_table_runs() {
            let Some(r) = find(results, class, &spec) else {
                let _ = writeln!(md, "| {} | – | – | – | – | – | – |", spec.label());
                continue;
            };
            let (bs, bpr) = bp(&r.scores);
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} | {:.1} | {} |",
                spec.label(),
                fmt(r.scores.success),
                fmt(r.scores.precision),
                fmt(bs),
                fmt(bpr),
                r.latency_ms.p50,
                r.scores.failed_frames
            );
        }
        let _ = writeln!(md);
    }

    let _ = writeln!(
        md,
        "## Car: score vs number of candidates (paper Fig. 4)\n\n\
         ![Success](success_vs_candidates.svg) ![Precision](precision_vs_candidates.svg)\n"
    );
    let _ = writeln!(
        md,
        "| Search | C | 3D Siamese Success | 3D Siamese Precision | Best proposal Success | Best proposal Precision |"
    );
    let _ = writeln!(md, "|---|---:|---:|---:|---:|---:|");
    for spec in sweep_runs() {
        if let Some(r) = find(results, car, &spec) {
            let (bs, bpr) = bp(&r.scores);
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} | {} |",
                cli_name(&spec.search),
                spec.candidates,
                fmt(r.scores.success),
                fmt(r.scores.precision),
                fmt(bs),
                fmt(bpr)
            );
        }
    }
    write_sweep_charts(&ctx.out, results)?;

    let _ = writeln!(
        md,
        "\n## Car: model aggregation (paper Table 2), RPN, Success / Precision\n"
    );
    let _ = writeln!(md, "| Aggregation | top-147 | top-16 | top-1 |");
    let _ = writeln!(md, "|---|---:|---:|---:|");
    for a in AGGREGATIONS {
        let cells: Vec<String> = AGGREGATION_CANDIDATES
            .iter()
            .map(|&c| {
                let spec = RunSpec {
                    aggregation: a,
                    ..RunSpec::new(SearchKind::Rpn, c)
                };
                own_pair(find(results, car, &spec))
            })
            .collect();
        let _ = writeln!(md, "| {} | {} |", cli_name(&a), cells.join(" | "));
    }

    let _ = writeln!(
        md,
        "\n## Car: learned 3D Siamese vs Chamfer scorer, same frames\n\n\
         The Chamfer distance to the model shape is SC3D's scorer without a network. \
         Success / Precision:\n"
    );
    let _ = writeln!(
        md,
        "| Search | 3D Siamese | Chamfer | Best proposal (Chamfer run) |\n|---|---:|---:|---:|"
    );
    for chamfer in chamfer_runs() {
        let learned = RunSpec {
            scorer: ScorerKind::Siamese,
            ..chamfer
        };
        let c = find(results, car, &chamfer);
        let best = c.map_or_else(
            || "–".to_string(),
            |r| {
                let (s, p) = bp(&r.scores);
                format!("{} / {}", fmt(s), fmt(p))
            },
        );
        let _ = writeln!(
            md,
            "| {} | {} | {} | {best} |",
            chamfer.label(),
            own_pair(find(results, car, &learned)),
            own_pair(c)
        );
    }

    let _ = writeln!(
        md,
        "\n## Car: shape-completion ablation (paper Table 3), RPN top-16\n"
    );
    let _ = writeln!(
        md,
        "| Models | 3D Siamese Success | 3D Siamese Precision |\n|---|---:|---:|"
    );
    for spec in ablation_runs() {
        let name = match spec.models {
            ModelVariant::Default => "λcomp as configured (default)",
            ModelVariant::NoCompletion => "λcomp = 0",
        };
        match find(results, car, &spec) {
            Some(r) => {
                let _ = writeln!(
                    md,
                    "| {name} | {} | {} |",
                    fmt(r.scores.success),
                    fmt(r.scores.precision)
                );
            }
            None => {
                let _ = writeln!(md, "| {name} | not run | not run |");
            }
        }
    }

    let _ = writeln!(md, "\n## Per-frame latency at top-16 (Car)\n");
    if let Some(r) = find(results, car, &RunSpec::new(SearchKind::Rpn, 16)) {
        let l = r.latency_ms;
        let _ = writeln!(
            md,
            "Whole step during the experiment ({} tracklet(s) at a time on the 2 cores): \
             p50 {:.1} ms, p90 {:.1} ms, p99 {:.1} ms, mean {:.1} ms.\n",
            ctx.threads, l.p50, l.p90, l.p99, l.mean
        );
    }
    if latency.is_empty() {
        let _ = writeln!(md, "Stage breakdown not measured in this job.");
    } else if ctx.latency_saved {
        let _ = writeln!(
            md,
            "The stage timings were measured by an earlier job on the same models and kept in \
             `runs/latency.json` (this job ran with `--no-latency`).\n"
        );
    }
    for b in latency {
        let _ = writeln!(
            md,
            "Stages, RPN top-16 + 3D Siamese, one tracker alone in the process, {} intra-op \
             thread(s), {} frames of {} Car tracklets (`bench learned` measures the same):\n",
            b.intra_threads, b.frames, b.tracklets
        );
        let _ = writeln!(
            md,
            "| Stage | p50 ms | p99 ms | mean ms |\n|---|---:|---:|---:|"
        );
        for (name, p50, p99, mean) in &b.stages {
            let _ = writeln!(md, "| {name} | {p50:.2} | {p99:.2} | {mean:.2} |");
        }
        let _ = writeln!(md);
    }
    let path = ctx.out.join("REPORT.md");
    std::fs::write(&path, md).map_err(|e| Error::io(&path, e))
}

fn write_sweep_charts(out: &Path, results: &[RunResult]) -> Result<()> {
    let car = ObjectClass::Car;
    for (file, title, pick) in [
        (
            "success_vs_candidates.svg",
            "Car Success vs candidates",
            0usize,
        ),
        (
            "precision_vs_candidates.svg",
            "Car Precision vs candidates",
            1,
        ),
    ] {
        let mut lines = Vec::new();
        for (colour, search) in [SearchKind::Rpn, SearchKind::Kalman, SearchKind::Particle]
            .into_iter()
            .enumerate()
        {
            let mut chosen = Vec::new();
            let mut best = Vec::new();
            for c in SWEEP_CANDIDATES {
                let Some(r) = find(results, car, &RunSpec::new(search, c)) else {
                    continue;
                };
                let (bs, bpr) = bp(&r.scores);
                let (own, upper) = if pick == 0 {
                    (r.scores.success, bs)
                } else {
                    (r.scores.precision, bpr)
                };
                if let Some(v) = own {
                    chosen.push((c as f64, v));
                }
                if let Some(v) = upper {
                    best.push((c as f64, v));
                }
            }
            let name = search_name(search);
            lines.push(Line {
                name: format!("{name} + 3D Siamese"),
                points: chosen,
                dashed: false,
                colour,
            });
            lines.push(Line {
                name: format!("{name} best proposal"),
                points: best,
                dashed: true,
                colour,
            });
        }
        let axes = Axes {
            title,
            x_label: "candidates per frame",
            y_label: if pick == 0 {
                "Success (%)"
            } else {
                "Precision (%)"
            },
            x_range: (0.0, 150.0),
            y_range: (0.0, 100.0),
            legend: SeriesLabelPosition::UpperRight,
        };
        plot::write_lines(&out.join(file), &axes, &lines)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_holds_each_run_once_and_the_car_headline_first() {
        let classes = MAIN_CLASSES;
        let p = plan(&classes, true);
        for (i, a) in p.iter().enumerate() {
            assert!(!p[i + 1..].contains(a), "duplicate run {a:?}");
        }
        assert_eq!(
            p[0],
            (ObjectClass::Car, RunSpec::new(SearchKind::Kalman, 147))
        );
        // RPN top-16 / all is in the main table, the sweep, the aggregation table and the
        // ablation, but runs once.
        let rpn16 = RunSpec::new(SearchKind::Rpn, 16);
        assert_eq!(
            p.iter()
                .filter(|(c, s)| *c == ObjectClass::Car && *s == rpn16)
                .count(),
            1
        );
        let without = plan(&classes, false);
        assert_eq!(p.len(), without.len() + 1);
        assert!(plan(&[ObjectClass::Van], true).len() == main_table_runs().len());
    }

    #[test]
    fn results_saved_without_a_scorer_read_as_3d_siamese() {
        let spec = RunSpec::new(SearchKind::Kalman, 147);
        let mut json = serde_json::to_value(spec).expect("encodes");
        json.as_object_mut().expect("object").remove("scorer");
        let back: RunSpec = serde_json::from_value(json).expect("decodes");
        assert_eq!(back, spec);
        let chamfer = spec.with_chamfer();
        assert_ne!(chamfer.id(), spec.id());
        assert!(chamfer.graphs().is_empty() && !chamfer_runs()[1].graphs().is_empty());
    }

    fn context(out: &Path) -> ExperimentContext {
        ExperimentContext {
            out: out.to_path_buf(),
            base: EvalConfig {
                split: "test".into(),
                class: String::new(),
                search: String::new(),
                scorer: String::new(),
                candidates: 0,
                aggregation: String::new(),
                oracle: false,
                seed: 0,
                apply_rect: true,
                best_proposal: true,
            },
            data_fingerprint: "d".into(),
            settings_sha256: "s".into(),
            models: shas("a"),
            ablation: None,
            command: String::new(),
            subset: Vec::new(),
            threads: 1,
            max_frames: None,
            latency_saved: false,
        }
    }

    fn shas(tag: &str) -> GraphShas {
        GraphShas(
            GRAPH_NAMES
                .iter()
                .map(|g| (g.to_string(), format!("{tag}-{g}")))
                .collect(),
        )
    }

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
    fn ids_are_distinct_and_file_name_safe() {
        let mut ids: Vec<String> = plan(&MAIN_CLASSES, true)
            .iter()
            .filter(|(c, _)| *c == ObjectClass::Car)
            .map(|(_, s)| s.id())
            .collect();
        assert!(
            ids.iter()
                .all(|id| id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-'))
        );
        let n = ids.len();
        ids.sort();
        ids.dedup();
        assert_eq!(ids.len(), n);
    }

    fn record(candidates: usize, latency_ms: f64) -> FrameRecord {
        let b = crate::geometry::Box3::new([0.0; 3], [1.0; 3], 0.0);
        FrameRecord {
            scene: 0,
            track_id: 0,
            class: ObjectClass::Car,
            frame: 0,
            gt: b.to_array(),
            pred: b.to_array(),
            iou3d: 1.0,
            distance: 0.0,
            score: None,
            candidates,
            latency_ms,
            best_proposal: None,
            num_points: 0,
            occluded: 0,
            range: 0.0,
            error: None,
        }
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
    fn the_report_opens_with_the_car_targets() {
        let dir = tempfile::tempdir().expect("temp dir");
        let mut ctx = context(dir.path());
        ctx.subset = vec![ClassSubset {
            class: ObjectClass::Car,
            frames: 5,
            frames_in_split: 5,
            tracklets: 1,
        }];
        let records: Vec<FrameRecord> = (0..5)
            .map(|i| record(16 * usize::from(i > 0), 1.0))
            .collect();
        let run = |spec: RunSpec, success: f64, precision: f64, best: f64| {
            let mut r = ctx.save(ObjectClass::Car, &spec, &records).expect("saves");
            r.scores.success = Some(success);
            r.scores.precision = Some(precision);
            r.scores.best_proposal = Some(super::super::summary::Scores {
                success: Some(best),
                precision: Some(best),
            });
            r
        };
        let results = [
            run(RunSpec::new(SearchKind::Rpn, 16), 31.9, 41.3, 37.5),
            run(RunSpec::new(SearchKind::Kalman, 147), 20.1, 27.6, 30.0),
        ];
        let latency = [LatencyBreakdown {
            stages: vec![("whole step".into(), 31.0, 40.0, 32.0)],
            frames: 10,
            tracklets: 1,
            intra_threads: 2,
        }];
        write_report(&ctx, &results, &latency).expect("writes");
        let md = std::fs::read_to_string(dir.path().join("REPORT.md")).expect("report");
        let targets = &md[md.find("## Targets (Car)").expect("targets section")..];
        assert!(
            targets.contains("| 37.5 vs 30.0: 1.25× | yes |"),
            "{targets}"
        );
        assert!(targets.contains("| 31.0 ms | **no** |"), "{targets}");
        assert!(!md.contains("measured by an earlier job"), "{md}");
        ctx.latency_saved = true;
        write_report(&ctx, &results, &latency).expect("writes");
        let md = std::fs::read_to_string(dir.path().join("REPORT.md")).expect("report");
        assert!(
            md.contains("measured by an earlier job on the same models"),
            "{md}"
        );
        assert!(md.find("## Targets").expect("targets") < md.find("## Main table").expect("main"));
    }

    #[test]
    fn the_report_states_each_class_subset_before_its_runs_finish() {
        let dir = tempfile::tempdir().expect("temp dir");
        let mut ctx = context(dir.path());
        ctx.subset = vec![ClassSubset {
            class: ObjectClass::Pedestrian,
            frames: 300,
            frames_in_split: 4023,
            tracklets: 12,
        }];
        write_report(&ctx, &[], &[]).expect("writes");
        let md = std::fs::read_to_string(dir.path().join("REPORT.md")).expect("report");
        assert!(md.contains("| Pedestrian | 300 | 4023 | 12 |"), "{md}");
    }
}
