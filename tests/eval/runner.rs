//! The runner on in-memory tracklets: first frames, tracker failures, oracle, seeds, threads.

use std::collections::HashMap;

use bevtrack::config::Config;
use bevtrack::eval::{FrameRecord, PointSource, RunOptions, run_tracklets, tracklet_seed};
use bevtrack::geometry::{Box3, PointCloud};
use bevtrack::kitti::{ObjectClass, Tracklet, TrackletFrame};
use bevtrack::tracker::synthetic::visible_surface_points;
use bevtrack::tracker::{
    Aggregation, CandidateScorer, ChamferScorer, ExhaustiveGrid, SearchKind, SingleObjectTracker,
    TrackerConfig, TrackerOptions,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

struct Frames(HashMap<(u32, u32), PointCloud>);

impl PointSource for Frames {
    fn load_points(&self, scene: u32, frame: u32) -> bevtrack::Result<PointCloud> {
        self.0
            .get(&(scene, frame))
            .cloned()
            .ok_or_else(|| bevtrack::Error::InvalidArgument(format!("no frame {scene}/{frame}")))
    }
}

/// `count` tracklets in scene 20, each a car moving 0.5 m/frame along its heading, with its
/// visible surface points (all objects share each frame's cloud).
fn scene(count: i64, frames: u32) -> (Frames, Vec<Tracklet>) {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let tracklets: Vec<Tracklet> = (0..count)
        .map(|id| Tracklet {
            scene: 20,
            track_id: 10 + id,
            class: ObjectClass::Car,
            frames: (0..frames)
                .map(|f| TrackletFrame {
                    frame: f,
                    bbox: Box3::new(
                        [8.0 + 0.5 * f as f64, -12.0 + 8.0 * id as f64, -0.9],
                        [4.0, 1.7, 1.5],
                        0.1 * id as f64,
                    ),
                    occluded: 0,
                    truncated: 0.0,
                })
                .collect(),
        })
        .collect();
    let mut clouds = HashMap::new();
    for f in 0..frames {
        let mut points = Vec::new();
        for t in &tracklets {
            points.extend(visible_surface_points(
                &t.frames[f as usize].bbox,
                [0.0; 3],
                300,
                0.01,
                &mut rng,
            ));
        }
        clouds.insert((20, f), PointCloud::new(points));
    }
    (Frames(clouds), tracklets)
}

fn tracker_config() -> TrackerConfig {
    Config::load(None).unwrap().tracker
}

fn options(search: SearchKind) -> TrackerOptions {
    options_with(search, 27)
}

fn options_with(search: SearchKind, candidates: usize) -> TrackerOptions {
    TrackerOptions {
        search,
        candidates,
        aggregation: Aggregation::FirstAndPrevious,
        scorer: bevtrack::tracker::ScorerKind::Chamfer,
    }
}

/// The Chamfer scorer, except that its `fail_on`-th call (1-based) returns NaN scores.
struct NanOnCall {
    inner: ChamferScorer,
    calls: usize,
    fail_on: usize,
}

impl CandidateScorer for NanOnCall {
    fn name(&self) -> &str {
        "nan-on-call"
    }
    fn score(
        &mut self,
        model: &PointCloud,
        candidates: &[PointCloud],
    ) -> bevtrack::Result<Vec<f32>> {
        self.calls += 1;
        if self.calls == self.fail_on {
            return Ok(vec![f32::NAN; candidates.len()]);
        }
        self.inner.score(model, candidates)
    }
}

fn without_latency(mut records: Vec<FrameRecord>) -> Vec<FrameRecord> {
    for r in &mut records {
        r.latency_ms = 0.0;
    }
    records
}

#[test]
fn first_frame_is_the_ground_truth_and_is_recorded() {
    let (frames, tracklets) = scene(1, 4);
    let config = tracker_config();
    let records = run_tracklets(
        &frames,
        &tracklets,
        |_| SingleObjectTracker::new(&config, &options(SearchKind::Kalman)),
        &RunOptions::default(),
    )
    .unwrap();
    assert_eq!(records.len(), 4);
    let first = &records[0];
    assert_eq!(first.frame, 0);
    assert_eq!(first.pred, first.gt);
    assert_eq!(first.distance, 0.0);
    assert!(first.iou3d > 1.0 - 1e-9);
    assert!(first.latency_ms >= 0.0);
    let expected_points = frames.0[&(20, 0)].count_in(&tracklets[0].frames[0].bbox);
    assert!(expected_points > 50);
    assert_eq!(first.num_points, expected_points);
    assert!(
        records[1..]
            .iter()
            .all(|r| r.candidates == 27 && r.score.is_some())
    );
}

#[test]
fn a_failed_frame_keeps_the_last_good_box_and_tracking_goes_on() {
    let (frames, tracklets) = scene(1, 5);
    let config = tracker_config();
    let opts = options(SearchKind::Exhaustive);
    let records = run_tracklets(
        &frames,
        &tracklets,
        |_| {
            Ok(SingleObjectTracker::with_parts(
                &config,
                &opts,
                Box::new(ExhaustiveGrid::new(&config)),
                Box::new(NanOnCall {
                    inner: ChamferScorer::new(&config),
                    calls: 0,
                    fail_on: 2,
                }),
            ))
        },
        &RunOptions {
            best_proposal: true,
            ..RunOptions::default()
        },
    )
    .unwrap();
    assert_eq!(
        records.len(),
        5,
        "every frame is recorded, the failed one too"
    );
    // Frame 1 is the first step (call 1), frame 2 the failed one (call 2).
    let failed = &records[2];
    let error = failed.error.as_deref().expect("frame 2 failed");
    assert!(error.to_lowercase().contains("finite"), "{error}");
    assert_eq!(failed.pred, records[1].pred, "the last good box is kept");
    assert_eq!(failed.score, None);
    assert_eq!(
        failed.best_proposal.as_ref().unwrap().bbox,
        failed.pred,
        "no candidates survive a failed frame"
    );
    assert!(
        records[3..]
            .iter()
            .all(|r| r.error.is_none() && r.candidates > 0)
    );
    assert!(records[..2].iter().all(|r| r.error.is_none()));
}

#[test]
fn oracle_centres_the_search_on_the_current_ground_truth() {
    // The native 7 × 7 × 3 exhaustive grid contains the zero offset, so with the oracle one
    // candidate is the ground truth itself on every frame; from the previous result it is not
    // (the car moves 0.5 m per frame, between the 1 m grid steps).
    let (frames, tracklets) = scene(1, 4);
    let config = tracker_config();
    let run = |oracle| {
        run_tracklets(
            &frames,
            &tracklets,
            |_| SingleObjectTracker::new(&config, &options_with(SearchKind::Exhaustive, 147)),
            &RunOptions {
                oracle,
                best_proposal: true,
                ..RunOptions::default()
            },
        )
        .unwrap()
    };
    let with = run(true);
    assert!(
        with.iter()
            .all(|r| r.best_proposal.as_ref().unwrap().iou3d > 1.0 - 1e-9)
    );
    let without = run(false);
    assert!(
        without[1..]
            .iter()
            .any(|r| r.best_proposal.as_ref().unwrap().iou3d < 0.99)
    );
}

#[test]
fn records_are_sorted_and_independent_of_threads() {
    let (frames, tracklets) = scene(4, 4);
    let config = tracker_config();
    let run = |threads| {
        let mut reversed = tracklets.clone();
        reversed.reverse();
        run_tracklets(
            &frames,
            &reversed,
            |_| SingleObjectTracker::new(&config, &options(SearchKind::Particle)),
            &RunOptions {
                threads,
                seed: 42,
                ..RunOptions::default()
            },
        )
        .unwrap()
    };
    let one = run(1);
    let keys: Vec<(i64, u32)> = one.iter().map(|r| (r.track_id, r.frame)).collect();
    let mut sorted = keys.clone();
    sorted.sort();
    assert_eq!(keys, sorted, "sorted by (class, scene, track_id, frame)");
    assert_eq!(one.len(), 16);
    assert_eq!(without_latency(one), without_latency(run(3)));
}

#[test]
fn tracklet_seeds_depend_on_seed_scene_and_track_only() {
    let s = tracklet_seed(7, 19, 3);
    assert_eq!(s, tracklet_seed(7, 19, 3));
    assert_ne!(s, tracklet_seed(8, 19, 3));
    assert_ne!(s, tracklet_seed(7, 20, 3));
    assert_ne!(s, tracklet_seed(7, 19, 4));
    assert_ne!(tracklet_seed(0, 1, 0), tracklet_seed(0, 0, 1));
}

#[test]
fn a_missing_frame_aborts_with_an_error_and_zero_threads_are_rejected() {
    let (mut frames, tracklets) = scene(1, 3);
    frames.0.remove(&(20, 2));
    let config = tracker_config();
    let make = |_| SingleObjectTracker::new(&config, &options(SearchKind::Kalman));
    let err = run_tracklets(&frames, &tracklets, make, &RunOptions::default()).unwrap_err();
    assert!(err.to_string().contains("20/2"), "{err}");
    let err = run_tracklets(
        &frames,
        &tracklets,
        make,
        &RunOptions {
            threads: 0,
            ..RunOptions::default()
        },
    )
    .unwrap_err();
    assert!(err.to_string().contains("threads"), "{err}");
}
