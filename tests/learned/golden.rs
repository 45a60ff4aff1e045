//! The exported graphs from Rust on their golden inputs against PyTorch's outputs, and the
//! anchor ranking / decoding against the Python's proposal case (golden/proposals.json).
//! Skips cleanly without a model directory.

use bevtrack::kitti::ObjectClass;
use bevtrack::learned::anchors::ProposalRanker;
use bevtrack::learned::npy::read_npy;
use bevtrack::learned::{GRAPH_NAMES, LearnedConfig, Manifest};
use serde::Deserialize;

use crate::learned_support::{bundle, config, model_set_dirs, models_dir};

#[test]
fn every_graph_reproduces_its_golden_outputs() {
    let Some(_) = models_dir("every_graph_reproduces_its_golden_outputs") else {
        return;
    };
    for dir in model_set_dirs() {
        println!("{}", dir.display());
        replay_golden(&dir);
    }
}

fn replay_golden(dir: &std::path::Path) {
    let bundle = bundle(dir);
    let manifest = &bundle.manifest;
    for name in GRAPH_NAMES {
        let entry = manifest.graph(name).expect("graph listed");
        let inputs: Vec<_> = entry
            .golden_inputs
            .iter()
            .map(|f| read_npy(&dir.join(f)).expect("golden input"))
            .collect();
        let expected: Vec<_> = entry
            .golden_outputs
            .iter()
            .map(|f| read_npy(&dir.join(f)).expect("golden output"))
            .collect();
        let mut session = bundle.session(name).expect("session");
        let outputs = session.run(&inputs).expect("runs");
        assert_eq!(outputs.len(), expected.len(), "{name}");
        for ((got, want), spec) in outputs.iter().zip(&expected).zip(&entry.outputs) {
            assert_eq!(got.shape, want.shape, "{name}/{}", spec.name);
            let max_diff = got
                .data
                .iter()
                .zip(&want.data)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            println!("{name}/{}: max abs diff {max_diff:e}", spec.name);
            assert!(max_diff <= 1e-4, "{name}/{}: {max_diff}", spec.name);
            // A graph that outputs zeros everywhere would pass trivially against zeros.
            assert!(want.data.iter().any(|v| *v != 0.0), "{name}/{}", spec.name);
        }
    }
}

#[derive(Deserialize)]
struct ProposalCase {
    cls_prob: String,
    reg: String,
    batch_index: usize,
    length: f64,
    width: f64,
    window_influence: f64,
    /// Absent from cases exported before NMS (which had none).
    #[serde(default)]
    nms_radius_m: f64,
    top: usize,
    indices: Vec<usize>,
    proposals: Vec<[f64; 3]>,
}

#[test]
fn ranking_and_decoding_match_the_python_proposal_case() {
    replay_proposal_case("proposals.json", true);
}

/// The same search output thinned by NMS at the case's own radius (1 m at export), so the
/// suppression is checked even while the configuration keeps it off.
#[test]
fn nms_matches_the_python_proposal_case() {
    replay_proposal_case("proposals_nms.json", false);
}

/// Replays golden/`name` through our ranker; `configured`: the case must use our `[rpn]`
/// settings (else only its window influence must, and its own NMS radius is applied).
fn replay_proposal_case(name: &str, configured: bool) {
    let Some(_) = models_dir(name) else {
        return;
    };
    for dir in model_set_dirs() {
        replay_proposal_case_of(&dir, name, configured);
    }
}

/// [`replay_proposal_case`] for the model set `dir`, under the settings of its class.
fn replay_proposal_case_of(dir: &std::path::Path, name: &str, configured: bool) {
    let path = dir.join("golden").join(name);
    if !path.is_file() {
        println!(
            "note: {} has no golden/{name} (exported before that case); skipped",
            dir.display()
        );
        return;
    }
    let case: ProposalCase =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("read")).expect("parse");
    let manifest = Manifest::read(dir).expect("manifest");
    let class = manifest
        .trained_class()
        .expect("a tracked class")
        .unwrap_or(ObjectClass::Car);
    let ours = LearnedConfig::from_config(&config().for_class(class).expect("merges"))
        .expect("learned config");
    manifest
        .check_config(&ours)
        .expect("export agrees with its class's configuration");
    assert_eq!(case.window_influence, ours.rpn.window_influence);
    if configured {
        assert_eq!(case.nms_radius_m, ours.rpn.nms_radius_m);
    } else {
        assert!(case.nms_radius_m > 0.0, "{name}: no suppression to check");
    }
    let cls = read_npy(&dir.join(&case.cls_prob)).expect("cls_prob");
    let reg = read_npy(&dir.join(&case.reg)).expect("reg");
    let a = ours.rpn.anchors();
    let cls_item = &cls.data[case.batch_index * a..(case.batch_index + 1) * a];
    let reg_item = &reg.data[case.batch_index * 2 * a..(case.batch_index + 1) * 2 * a];
    let mut ranker = ProposalRanker::new(&ours.rpn, &ours.bev);
    ranker.nms_radius_m = case.nms_radius_m;
    let top = ranker.top(cls_item, reg_item, case.top, case.length, case.width);
    let indices: Vec<usize> = top.iter().map(|(i, _)| *i).collect();
    assert_eq!(indices, case.indices, "{name}");
    for ((_, got), want) in top.iter().zip(&case.proposals) {
        for k in 0..3 {
            assert!(
                (got[k] - want[k]).abs() <= 1e-5,
                "{name}: {got:?} vs {want:?} (Python)"
            );
        }
    }
}

/// The bundled model directory stays lean: every graph at most 25 MB, all files together at
/// most 100 MB.
#[test]
fn the_model_sets_stay_within_their_size_budget() {
    let Some(_) = models_dir("the_model_sets_stay_within_their_size_budget") else {
        return;
    };
    let mut total = 0u64;
    for dir in model_set_dirs() {
        for entry in walk(&dir) {
            let bytes = std::fs::metadata(&entry).expect("metadata").len();
            if entry.extension().is_some_and(|e| e == "onnx") {
                assert!(bytes <= 25_000_000, "{}: {bytes} B", entry.display());
            }
            total += bytes;
        }
    }
    println!("model sets: {total} B");
    assert!(total > 0 && total <= 100_000_000, "{total} B");
}

fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).expect("readable").flatten() {
        let path = entry.path();
        if path.is_dir() {
            out.extend(walk(&path));
        } else {
            out.push(path);
        }
    }
    out
}
