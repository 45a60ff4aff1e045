//! What the experiment runs: one [`RunSpec`] per table cell, the run lists of the paper's
//! tables, the order they are computed in, and which tracklets a class is evaluated on.

use serde::{Deserialize, Serialize};

use crate::config::cli_name;
use crate::eval::tracklet_seed;
use crate::kitti::{ObjectClass, Tracklet};
use crate::learned::models::{POINTNET, SEARCH, TEMPLATE};
use crate::tracker::{Aggregation, ReacquireMode, ScorerKind, SearchKind, TrackerOptions};

/// Which trained models a run scores with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelVariant {
    /// The bundled models (trained with shape completion, λcomp as configured).
    Default,
    /// The completion ablation: trained with λcomp = 0.
    NoCompletion,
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
    /// Judged by the class's calibration with this re-acquisition mode (the lost-target table,
    /// not in the paper); None: the paper's tracker.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reacquire: Option<ReacquireMode>,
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
            reacquire: None,
        }
    }

    /// The same run judged by its class's calibration, re-acquiring by `mode`.
    pub fn with_reacquire(self, mode: ReacquireMode) -> Self {
        RunSpec {
            reacquire: Some(mode),
            ..self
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
    pub(super) fn graphs(&self) -> Vec<&'static str> {
        let mut graphs = Vec::new();
        if self.search.is_learned() {
            graphs.extend([TEMPLATE, SEARCH]);
        }
        if self.scorer.is_learned() {
            graphs.push(POINTNET);
        }
        graphs
    }

    /// The tracker the run builds.
    pub fn tracker_options(&self) -> TrackerOptions {
        TrackerOptions {
            search: self.search,
            candidates: self.candidates,
            aggregation: self.aggregation,
            scorer: self.scorer,
        }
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
        if let Some(mode) = self.reacquire {
            id.push_str(&format!("-lost-{}", cli_name(&mode)));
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
pub(super) fn search_name(search: SearchKind) -> &'static str {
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

/// RPN at `candidates` under the aggregation policy `aggregation`.
pub fn aggregation_run(aggregation: Aggregation, candidates: usize) -> RunSpec {
    RunSpec {
        aggregation,
        ..RunSpec::new(SearchKind::Rpn, candidates)
    }
}

/// RPN at 147, 16 and 1 candidates under every aggregation policy.
pub fn aggregation_runs() -> Vec<RunSpec> {
    AGGREGATION_CANDIDATES
        .into_iter()
        .flat_map(|c| AGGREGATIONS.map(|a| aggregation_run(a, c)))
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

/// The classes of the lost-target table (the issue's targets).
pub const LOST_CLASSES: [ObjectClass; 2] = [ObjectClass::Car, ObjectClass::Pedestrian];

/// The lost-target table's runs: RPN top-16 judged by the class's calibration with
/// re-acquisition off, by tiles and by a coarse scan (the paper's RPN top-16 is its reference).
pub fn lost_runs() -> Vec<RunSpec> {
    [
        ReacquireMode::Off,
        ReacquireMode::Tiles,
        ReacquireMode::Scan,
    ]
    .map(|m| RunSpec::new(SearchKind::Rpn, 16).with_reacquire(m))
    .to_vec()
}

/// Every run of the experiment, each once, in the order they are computed: the Car headline
/// first (main table, the Chamfer comparison, the completion ablation), then the other classes'
/// main tables, then the Car sweep and aggregation tables, then the lost-target table.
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
    for class in LOST_CLASSES.into_iter().filter(|c| classes.contains(c)) {
        for spec in lost_runs() {
            push(class, spec);
        }
    }
    plan
}

/// At most `max_frames` frames of `tracklets`: whole tracklets in a seeded hash order (so the
/// subset spreads over scenes and lengths instead of taking the first scene), kept in
/// (scene, track id) order.
pub fn subset(tracklets: Vec<Tracklet>, max_frames: Option<usize>, seed: u64) -> Vec<Tracklet> {
    let Some(max) = max_frames else {
        return tracklets;
    };
    let mut order: Vec<Tracklet> = tracklets;
    order.sort_by_key(|t| tracklet_seed(seed ^ 0x5eed, t.scene, t.track_id));
    let mut kept = Vec::new();
    let mut frames = 0;
    for t in order {
        if frames >= max {
            break;
        }
        frames += t.frames.len();
        kept.push(t);
    }
    kept.sort_by_key(|t| (t.scene, t.track_id));
    kept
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

    #[test]
    fn the_lost_target_runs_come_after_the_papers_for_car_and_pedestrian() {
        let p = plan(&MAIN_CLASSES, true);
        let lost: Vec<usize> = (0..p.len())
            .filter(|&i| p[i].1.reacquire.is_some())
            .collect();
        assert_eq!(lost.len(), 2 * lost_runs().len());
        assert!(lost.iter().all(|&i| i >= p.len() - lost.len()), "last");
        assert!(
            lost.iter()
                .all(|&i| LOST_CLASSES.contains(&p[i].0) && p[i].1.search == SearchKind::Rpn)
        );
        let off = lost_runs()[0];
        assert_eq!(off.id(), "rpn-16-all-lost-off");
        assert_eq!(
            off.tracker_options(),
            RunSpec::new(SearchKind::Rpn, 16).tracker_options()
        );
    }

    #[test]
    fn the_serialized_spec_keeps_its_field_order() {
        // Saved results are matched field by field; this pins the encoding they were saved in.
        let json = serde_json::to_string(&RunSpec::new(SearchKind::Rpn, 16)).expect("encodes");
        assert_eq!(
            json,
            r#"{"search":"rpn","candidates":16,"aggregation":"all","oracle":false,"models":"default","scorer":"siamese"}"#
        );
    }
}
