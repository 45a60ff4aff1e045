//! The learned tracker end to end (RPN proposals + 3D Siamese scores through ONNX Runtime) on a
//! synthetic tracklet, its recovery from a non-finite network output, and the start-up errors
//! of a damaged model directory. Skips cleanly without a model directory.

use std::path::Path;

use bevtrack::config::Config;
use bevtrack::geometry::PointCloud;
use bevtrack::learned::manifest::sha256_hex;
use bevtrack::learned::models::{POINTNET, SEARCH, TEMPLATE};
use bevtrack::learned::{ModelBundle, RpnProposals, SiameseScorer};
use bevtrack::tracker::synthetic::{SceneSpec, Sequence, moving_object_sequence};
use bevtrack::tracker::{
    Aggregation, CandidateScorer, ProposalContext, ProposalGenerator, ScorerKind, SearchKind,
    SingleObjectTracker, TrackerOptions,
};

use crate::learned_support::{bundle, config, models_dir};

fn options() -> TrackerOptions {
    TrackerOptions {
        search: SearchKind::Rpn,
        candidates: 16,
        aggregation: Aggregation::All,
        scorer: ScorerKind::Siamese,
    }
}

/// A synthetic car moving through `frames` frames.
fn sequence(frames: usize, seed: u64) -> Sequence {
    moving_object_sequence(
        &SceneSpec {
            frames,
            ..Default::default()
        },
        seed,
    )
}

/// The learned tracker of `bundle`, started on the sequence's first frame.
fn started_tracker(
    cfg: &Config,
    bundle: &ModelBundle,
    seq: &Sequence,
    seed: u64,
) -> SingleObjectTracker {
    let mut tracker =
        bevtrack::compose::build_tracker(&cfg.tracker, &options(), Some(bundle)).expect("tracker");
    tracker.start(&seq.boxes[0], &seq.frames[0], seed);
    tracker
}

#[test]
fn tracks_a_synthetic_car_with_rpn_and_siamese() {
    let Some(dir) = models_dir("tracks_a_synthetic_car_with_rpn_and_siamese") else {
        return;
    };
    let bundle = bundle(&dir);
    let seq = sequence(6, 3);
    let mut tracker = started_tracker(&config(), &bundle, &seq, 1);
    let mut previous = seq.boxes[0];
    for frame in &seq.frames[1..] {
        let out = tracker.step(frame, None).expect("step");
        assert_eq!(out.candidates.len(), 16);
        assert_eq!(out.scores.len(), 16);
        assert!(
            out.scores
                .iter()
                .all(|s| s.is_finite() && s.abs() <= 1.0 + 1e-5)
        );
        assert!(out.pred.is_finite() && out.candidates.iter().all(|c| c.is_finite()));
        // Candidates keep the reference's size and z and lie within the search raster.
        for c in &out.candidates {
            assert_eq!(
                (c.l, c.w, c.h, c.z),
                (previous.l, previous.w, previous.h, previous.z)
            );
            let [dx, dy, _, _] = previous.offset_to(c);
            assert!(dx.abs() < 8.0 && dy.abs() < 8.0, "{dx} {dy}");
        }
        let best = out.scores.iter().cloned().fold(f32::MIN, f32::max);
        assert_eq!(out.score, best);
        previous = out.pred;
    }
}

#[test]
fn new_without_models_names_what_is_missing() {
    let cfg = config();
    for (search, scorer, what) in [
        (SearchKind::Rpn, ScorerKind::Chamfer, "search rpn"),
        (SearchKind::Kalman, ScorerKind::Siamese, "scorer siamese"),
    ] {
        let o = TrackerOptions {
            search,
            scorer,
            ..options()
        };
        let e = SingleObjectTracker::new(&cfg.tracker, &o)
            .err()
            .expect("needs models")
            .to_string();
        assert!(e.contains(what) && e.contains("--models"), "{e}");
    }
}

/// The Siamese scorer, with the model shape replaced by NaN on the frames `poison` marks, so
/// the PointNet itself outputs non-finite embeddings.
struct Poisoned {
    inner: SiameseScorer,
    poison: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl CandidateScorer for Poisoned {
    fn name(&self) -> &str {
        "poisoned-siamese"
    }
    fn shape_points(&self) -> Option<usize> {
        self.inner.shape_points()
    }
    fn score(
        &mut self,
        model: &PointCloud,
        candidates: &[PointCloud],
    ) -> bevtrack::Result<Vec<f32>> {
        if self.poison.swap(false, std::sync::atomic::Ordering::SeqCst) {
            let nan = PointCloud::new(vec![[f32::NAN; 4]; model.len().max(1)]);
            let all: Vec<PointCloud> = candidates.iter().map(|_| nan.clone()).collect();
            return self.inner.score(&nan, &all);
        }
        self.inner.score(model, candidates)
    }
}

#[test]
fn a_non_finite_network_output_fails_the_frame_and_changes_nothing() {
    let Some(dir) = models_dir("a_non_finite_network_output_fails_the_frame_and_changes_nothing")
    else {
        return;
    };
    let bundle = bundle(&dir);
    let cfg = config();
    let seq = sequence(4, 5);
    let poison = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let proposals = RpnProposals::new(
        bundle.session(TEMPLATE).unwrap(),
        bundle.session(SEARCH).unwrap(),
        &bundle.config,
        None,
    );
    let scorer = Poisoned {
        inner: SiameseScorer::new(bundle.session(POINTNET).unwrap(), bundle.shape_points, None),
        poison: poison.clone(),
    };
    let mut tracker = SingleObjectTracker::with_parts(
        &cfg.tracker,
        &options(),
        Box::new(proposals),
        Box::new(scorer),
    );
    tracker.start(&seq.boxes[0], &seq.frames[0], 9);
    tracker.step(&seq.frames[1], None).expect("clean frame");
    let (last, model) = (*tracker.last_box(), tracker.model().clone());
    poison.store(true, std::sync::atomic::Ordering::SeqCst);
    let e = tracker
        .step(&seq.frames[2], None)
        .expect_err("NaN output")
        .to_string();
    assert!(
        e.contains("non-finite") && e.contains("pointnet.onnx"),
        "{e}"
    );
    assert_eq!(*tracker.last_box(), last);
    assert_eq!(tracker.model(), &model);
    let out = tracker.step(&seq.frames[2], None).expect("recovers");
    assert!(out.pred.is_finite() && out.candidates.len() == 16);
}

#[test]
fn a_dominant_proposal_score_weight_picks_the_most_probable_anchor() {
    let Some(dir) = models_dir("a_dominant_proposal_score_weight_picks_the_most_probable_anchor")
    else {
        return;
    };
    let bundle = bundle(&dir);
    let mut cfg = config();
    cfg.tracker.proposal_score_weight = 1e4;
    let seq = sequence(2, 7);
    let mut tracker = started_tracker(&cfg, &bundle, &seq, 3);
    let model = tracker.model().clone();
    // The same proposals from a generator of our own, for their probabilities.
    let mut rpn = RpnProposals::new(
        bundle.session(TEMPLATE).unwrap(),
        bundle.session(SEARCH).unwrap(),
        &bundle.config,
        None,
    );
    let (boxes, probs) = rpn
        .propose(&ProposalContext {
            reference: &seq.boxes[0],
            frame: &seq.frames[1],
            model: &model,
            count: 16,
        })
        .expect("proposals")
        .into_parts();
    let probs = probs.expect("the RPN scores its proposals");
    assert_eq!(probs.len(), boxes.len());
    assert!(probs.iter().all(|p| (0.0..=1.0).contains(p)));
    let most_probable = (0..probs.len())
        .reduce(|a, b| if probs[b] > probs[a] { b } else { a })
        .expect("16 proposals");
    let out = tracker.step(&seq.frames[1], None).expect("step");
    assert_eq!(out.candidates, boxes);
    assert_eq!(out.pred, boxes[most_probable]);
}

/// A copy of the model directory's manifest and graphs (no golden vectors) in a temp dir.
fn copy_models(dir: &Path) -> tempfile::TempDir {
    let tmp = tempfile::tempdir().unwrap();
    for f in [
        "manifest.json",
        "template.onnx",
        "search_rpn.onnx",
        "pointnet.onnx",
    ] {
        std::fs::copy(dir.join(f), tmp.path().join(f)).unwrap();
    }
    tmp
}

fn edit_manifest(dir: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join("manifest.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut m);
    std::fs::write(&path, serde_json::to_string(&m).unwrap()).unwrap();
}

fn open_err(dir: &Path) -> String {
    ModelBundle::open(dir, &config(), 1)
        .expect_err("damaged directory")
        .to_string()
}

#[test]
fn a_damaged_model_directory_fails_at_start_up_naming_the_file() {
    let Some(dir) = models_dir("a_damaged_model_directory_fails_at_start_up_naming_the_file")
    else {
        return;
    };
    let tmp = copy_models(&dir);
    let t = tmp.path();
    ModelBundle::open(t, &config(), 1).expect("the intact copy opens");

    // Garbled bytes, manifest untouched: the checksum names the file.
    let pointnet = t.join("pointnet.onnx");
    let mut bytes = std::fs::read(&pointnet).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x5a;
    std::fs::write(&pointnet, &bytes).unwrap();
    let e = open_err(t);
    assert!(e.contains("pointnet.onnx") && e.contains("sha256"), "{e}");
    std::fs::copy(dir.join("pointnet.onnx"), &pointnet).unwrap();

    // A truncated file whose checksum was "updated": ONNX Runtime refuses it, naming it.
    let template = t.join("template.onnx");
    let bytes = std::fs::read(&template).unwrap();
    std::fs::write(&template, &bytes[..bytes.len() / 3]).unwrap();
    let sha = sha256_hex(&bytes[..bytes.len() / 3]);
    edit_manifest(t, |m| m["graphs"]["template"]["sha256"] = sha.into());
    let e = open_err(t);
    assert!(
        e.contains("template.onnx") && e.contains("cannot load"),
        "{e}"
    );

    // An export for other rasters: the key and both values.
    let tmp = copy_models(&dir);
    let t = tmp.path();
    edit_manifest(t, |m| m["config"]["bev"]["search_size_px"] = 255.into());
    let e = open_err(t);
    assert!(
        e.contains("search_size_px") && e.contains("255") && e.contains("127"),
        "{e}"
    );

    // A missing graph file.
    let tmp = copy_models(&dir);
    std::fs::remove_file(tmp.path().join("search_rpn.onnx")).unwrap();
    let e = open_err(tmp.path());
    assert!(e.contains("search_rpn.onnx"), "{e}");
}
