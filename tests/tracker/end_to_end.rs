//! End-to-end tracking of a synthetic moving car by each search space, and failure recovery.

use bevtrack::config::Config;
use bevtrack::geometry::{PointCloud, iou3d};
use bevtrack::tracker::synthetic::{SceneSpec, moving_object_sequence};
use bevtrack::tracker::{
    Aggregation, CandidateScorer, ChamferScorer, ExhaustiveGrid, SearchKind, SingleObjectTracker,
    TrackerConfig, TrackerOptions,
};

fn config() -> TrackerConfig {
    Config::load(None).expect("embedded config").tracker
}

/// Mean 3D IoU over the 19 tracked frames (the first, ground-truth frame excluded).
fn mean_iou(
    spec: &SceneSpec,
    search: SearchKind,
    aggregation: Aggregation,
    oracle: bool,
    seed: u64,
) -> f64 {
    let cfg = config();
    let seq = moving_object_sequence(spec, seed);
    let options = TrackerOptions {
        search,
        candidates: cfg.grid_candidate_count(),
        aggregation,
        scorer: bevtrack::tracker::ScorerKind::Chamfer,
    };
    let mut tracker = SingleObjectTracker::new(&cfg, &options).unwrap();
    tracker.start(&seq.boxes[0], &seq.frames[0], seed);
    let mut total = 0.0;
    for (gt, frame) in seq.boxes.iter().zip(&seq.frames).skip(1) {
        let out = tracker.step(frame, oracle.then_some(gt)).unwrap();
        assert_eq!(out.candidates.len(), out.scores.len());
        total += iou3d(&out.pred, gt);
    }
    total / (seq.boxes.len() - 1) as f64
}

fn straight() -> SceneSpec {
    SceneSpec {
        yaw_rate_deg: 0.0,
        ..SceneSpec::default()
    }
}

// Thresholds. The car (4 × 1.7 × 1.5 m) moves 0.5 m/frame; a tracker that stopped following it
// would lose all overlap after 8 frames (mean IoU over the 19 frames < 0.25).
// - Exhaustive (realistic): offsets come in 1 m steps, so the best reachable box alternates
//   between exact and 0.5 m off along the heading (IoU 3.5 / 4.5 ≈ 0.78): a mean of ≈ 0.89 if the
//   scorer always picks the nearest grid box.
// - Kalman / particle: 147 Gaussian samples of std ≈ 1 m leave the nearest sample one or two
//   decimetres off (IoU ≈ 0.9), and a sampled set sometimes misses the best region.
// 0.7 for all three leaves room for an occasional wrong pick while staying far above a lost track.
const STRAIGHT_MIN_IOU: f64 = 0.7;
// Turning 1°/frame (19° over the sequence) the 10° yaw grid cannot follow the heading and the
// model smears as it accumulates slightly misaligned crops; the trackers must still stay on the
// car (0.5: at least half the overlap of a perfect track, twice what a lost track gets).
const TURNING_MIN_IOU: f64 = 0.5;

#[test]
fn every_search_space_follows_a_car_driving_straight() {
    for search in [
        SearchKind::Exhaustive,
        SearchKind::Kalman,
        SearchKind::Particle,
    ] {
        let iou = mean_iou(&straight(), search, Aggregation::All, false, 7);
        println!("straight {search:?}: mean IoU {iou:.3}");
        assert!(iou > STRAIGHT_MIN_IOU, "{search:?}: mean IoU {iou:.3}");
    }
}

#[test]
fn every_search_space_stays_on_a_turning_car() {
    for search in [
        SearchKind::Exhaustive,
        SearchKind::Kalman,
        SearchKind::Particle,
    ] {
        let iou = mean_iou(
            &SceneSpec::default(),
            search,
            Aggregation::FirstAndPrevious,
            false,
            8,
        );
        println!("turning {search:?}: mean IoU {iou:.3}");
        assert!(iou > TURNING_MIN_IOU, "{search:?}: mean IoU {iou:.3}");
    }
}

#[test]
fn a_tracker_that_never_moves_fails_the_threshold() {
    // The thresholds above must be able to fail: the first box held still scores far below.
    let seq = moving_object_sequence(&straight(), 7);
    let held: f64 = seq.boxes[1..]
        .iter()
        .map(|gt| iou3d(&seq.boxes[0], gt))
        .sum::<f64>()
        / (seq.boxes.len() - 1) as f64;
    assert!(held < 0.5 * STRAIGHT_MIN_IOU, "held box mean IoU {held:.3}");
}

#[test]
fn oracle_exhaustive_search_finds_the_ground_truth() {
    let iou = mean_iou(
        &SceneSpec::default(),
        SearchKind::Exhaustive,
        Aggregation::FirstAndPrevious,
        true,
        11,
    );
    assert!(iou > 0.9, "oracle mean IoU {iou:.3}");
}

#[test]
fn same_seed_gives_the_same_track() {
    let run = |seed| {
        let cfg = config();
        let seq = moving_object_sequence(&SceneSpec::default(), 3);
        let options = TrackerOptions {
            search: SearchKind::Kalman,
            candidates: 64,
            aggregation: Aggregation::All,
            scorer: bevtrack::tracker::ScorerKind::Chamfer,
        };
        let mut t = SingleObjectTracker::new(&cfg, &options).unwrap();
        t.start(&seq.boxes[0], &seq.frames[0], seed);
        seq.frames[1..6]
            .iter()
            .map(|f| t.step(f, None).unwrap().pred)
            .collect::<Vec<_>>()
    };
    assert_eq!(run(5), run(5));
    assert_ne!(run(5), run(6));
}

/// Chamfer scores, except NaN on the calls listed.
struct FlakyScorer {
    inner: ChamferScorer,
    call: usize,
    nan_on: Vec<usize>,
}

impl CandidateScorer for FlakyScorer {
    fn name(&self) -> &str {
        "flaky"
    }
    fn shape_points(&self) -> Option<usize> {
        self.inner.shape_points()
    }
    fn score(
        &mut self,
        model: &PointCloud,
        candidates: &[PointCloud],
    ) -> bevtrack::Result<Vec<f32>> {
        let mut s = self.inner.score(model, candidates)?;
        if self.nan_on.contains(&self.call) {
            s[candidates.len() / 2] = f32::NAN;
        }
        self.call += 1;
        Ok(s)
    }
}

#[test]
fn nan_score_fails_the_frame_and_the_next_continues_from_the_last_good_state() {
    let cfg = config();
    let seq = moving_object_sequence(&SceneSpec::default(), 21);
    let options = TrackerOptions {
        search: SearchKind::Exhaustive,
        candidates: cfg.grid_candidate_count(),
        aggregation: Aggregation::All,
        scorer: bevtrack::tracker::ScorerKind::Chamfer,
    };
    let make = |nan_on: Vec<usize>| {
        SingleObjectTracker::with_parts(
            &cfg,
            &options,
            Box::new(ExhaustiveGrid::new(&cfg)),
            Box::new(FlakyScorer {
                inner: ChamferScorer::new(&cfg),
                call: 0,
                nan_on,
            }),
        )
    };
    let mut flaky = make(vec![2]);
    let mut clean = make(vec![]);
    flaky.start(&seq.boxes[0], &seq.frames[0], 1);
    clean.start(&seq.boxes[0], &seq.frames[0], 1);
    for f in &seq.frames[1..3] {
        flaky.step(f, None).unwrap();
        clean.step(f, None).unwrap();
    }
    let (box_before, model_before) = (*flaky.last_box(), flaky.model().clone());
    let err = flaky.step(&seq.frames[3], None).unwrap_err();
    assert!(matches!(err, bevtrack::Error::Tracker(_)), "{err}");
    assert!(err.to_string().contains("non-finite"), "{err}");
    assert_eq!(*flaky.last_box(), box_before);
    assert_eq!(*flaky.model(), model_before);
    // The failed frame is skipped: both trackers now see frame 4 from the same state.
    let a = flaky.step(&seq.frames[4], None).unwrap();
    let b = clean.step(&seq.frames[4], None).unwrap();
    assert_eq!(a.pred, b.pred);
    assert!(a.score.is_finite());
}

#[test]
fn step_before_start_is_an_error() {
    let cfg = config();
    let options = TrackerOptions {
        search: SearchKind::Particle,
        candidates: 10,
        aggregation: Aggregation::First,
        scorer: bevtrack::tracker::ScorerKind::Chamfer,
    };
    let mut t = SingleObjectTracker::new(&cfg, &options).unwrap();
    assert!(t.step(&PointCloud::default(), None).is_err());
    let zero = TrackerOptions {
        candidates: 0,
        ..options
    };
    assert!(SingleObjectTracker::new(&cfg, &zero).is_err());
}

#[test]
fn trackers_can_move_between_threads() {
    fn assert_send<T: Send>() {}
    assert_send::<SingleObjectTracker>();
}

fn sorted_bits(c: &PointCloud) -> Vec<[u32; 4]> {
    let mut v: Vec<[u32; 4]> = c.points.iter().map(|p| p.map(f32::to_bits)).collect();
    v.sort_unstable();
    v
}

#[test]
fn the_tracker_feeds_its_model_by_the_aggregation_policy() {
    use bevtrack::tracker::crop_canonical;
    let cfg = config();
    let seq = moving_object_sequence(&straight(), 2);
    let run = |aggregation| {
        let options = TrackerOptions {
            search: SearchKind::Kalman,
            candidates: 40,
            aggregation,
            scorer: bevtrack::tracker::ScorerKind::Chamfer,
        };
        let mut t = SingleObjectTracker::new(&cfg, &options).unwrap();
        t.start(&seq.boxes[0], &seq.frames[0], 4);
        let preds: Vec<_> = seq.frames[1..4]
            .iter()
            .map(|f| t.step(f, None).unwrap().pred)
            .collect();
        (t.model().clone(), preds)
    };
    let first_crop = crop_canonical(&seq.frames[0], &seq.boxes[0], cfg.crop_scale);
    assert!(first_crop.len() > 100);
    let (model, _) = run(Aggregation::First);
    assert_eq!(model, first_crop);
    let (model, preds) = run(Aggregation::Previous);
    let last_crop = crop_canonical(&seq.frames[3], &preds[2], cfg.crop_scale);
    assert_eq!(sorted_bits(&model), sorted_bits(&last_crop));
    let (model, preds) = run(Aggregation::FirstAndPrevious);
    let last_crop = crop_canonical(&seq.frames[3], &preds[2], cfg.crop_scale);
    assert_eq!(model.len(), first_crop.len() + last_crop.len());
    let (model, preds) = run(Aggregation::All);
    let total: usize = first_crop.len()
        + (1..4)
            .map(|i| crop_canonical(&seq.frames[i], &preds[i - 1], cfg.crop_scale).len())
            .sum::<usize>();
    assert_eq!(model.len(), total.min(cfg.model_max_points));
}
