//! Knowing when the target is lost, on a synthetic car that drives behind an occluder: the
//! confidence falls, the track goes LOST after the configured run of low frames, the model
//! point cloud stays frozen while it is LOST, and the widened search finds the car again where
//! the usual search does not.

use std::sync::Arc;

use bevtrack::config::Config;
use bevtrack::geometry::{PointCloud, iou3d};
use bevtrack::tracker::synthetic::{SceneSpec, Sequence, occluded_sequence, points_calibration};
use bevtrack::tracker::{
    Aggregation, LostSetup, ReacquireMode, ScorerKind, SearchKind, SingleObjectTracker, TrackState,
    TrackerOptions,
};

const FRAMES: usize = 30;
/// The car is hidden on these frames (its points removed).
const HIDDEN: std::ops::Range<usize> = 8..16;

fn options() -> TrackerOptions {
    TrackerOptions {
        search: SearchKind::Exhaustive,
        candidates: 147,
        aggregation: Aggregation::All,
        scorer: ScorerKind::Chamfer,
    }
}

/// A car driving 1 m a frame; on the hidden frames nothing of it is left, so when it comes back
/// it is 8 m from where the track last saw it, beyond the ±3 m grid.
fn occluded() -> Sequence {
    let spec = SceneSpec {
        frames: FRAMES,
        speed: 1.0,
        yaw_rate_deg: 0.0,
        ..SceneSpec::default()
    };
    occluded_sequence(&spec, HIDDEN, 11)
}

struct Track {
    states: Vec<TrackState>,
    ious: Vec<f64>,
    confidences: Vec<Option<f64>>,
    /// The model's points after each step.
    models: Vec<PointCloud>,
}

fn track(seq: &Sequence, mode: ReacquireMode, calibrated: bool) -> Track {
    let config = Config::load(None).expect("embedded config");
    let mut tracker = SingleObjectTracker::new(&config.tracker, &options()).expect("tracker");
    // The model stays frozen for the whole hidden stretch (the default never freezes it).
    let lost = bevtrack::tracker::LostConfig {
        max_frozen_frames: 1000,
        ..config.lost.clone()
    };
    tracker.set_lost_setup(Some(LostSetup {
        config: lost,
        mode,
        calibration: calibrated.then(|| Arc::new(points_calibration("Car", options()))),
    }));
    tracker.start(&seq.boxes[0], &seq.frames[0], 3);
    let mut t = Track {
        states: Vec::new(),
        ious: Vec::new(),
        confidences: Vec::new(),
        models: Vec::new(),
    };
    for (gt, frame) in seq.boxes.iter().zip(&seq.frames).skip(1) {
        let out = tracker.step(frame, None).expect("a step");
        assert_eq!(out.state, tracker.state());
        assert!(out.features.is_some(), "a lost setup computes the features");
        t.states.push(out.state);
        t.ious.push(iou3d(&out.pred, gt));
        t.confidences.push(out.confidence);
        t.models.push(tracker.model().clone());
    }
    t
}

/// Index of frame `k` in a track's per-step vectors (frame 0 is the start).
fn at(k: usize) -> usize {
    k - 1
}

#[test]
fn a_hidden_car_is_flagged_lost_with_its_model_frozen() {
    let seq = occluded();
    let lost = Config::load(None).expect("config").lost;
    let t = track(&seq, ReacquireMode::Off, true);
    assert!(
        t.confidences[..at(HIDDEN.start)]
            .iter()
            .all(|c| c.is_some_and(|c| c > 0.9)),
        "the visible car is trusted: {:?}",
        t.confidences
    );
    assert!(
        t.states[..at(HIDDEN.start)]
            .iter()
            .all(|s| *s == TrackState::Tracking)
    );
    // The first hidden frames are low but not yet lost (hysteresis), then LOST.
    let first_lost = at(HIDDEN.start) + lost.lost_frames as usize - 1;
    assert!(
        t.states[at(HIDDEN.start)..first_lost]
            .iter()
            .all(|s| *s == TrackState::Tracking),
        "{:?}",
        t.states
    );
    assert!(
        t.states[first_lost..at(HIDDEN.end)]
            .iter()
            .all(|s| *s == TrackState::Lost),
        "{:?}",
        t.states
    );
    // Frozen: the model after each LOST step is the one before the track went LOST.
    for i in first_lost..at(HIDDEN.end) {
        assert_eq!(
            t.models[i],
            t.models[first_lost - 1],
            "model changed at step {i}"
        );
    }
    // Without a calibration the same track is never LOST and its model keeps growing.
    let plain = track(&seq, ReacquireMode::Tiles, false);
    assert!(plain.states.iter().all(|s| *s == TrackState::Tracking));
    assert!(plain.confidences.iter().all(Option::is_none));
    assert_ne!(plain.models[at(HIDDEN.end)], plain.models[first_lost - 1]);
}

#[test]
fn the_widened_search_finds_the_car_where_it_reappears_and_the_usual_one_does_not() {
    let seq = occluded();
    let lost = Config::load(None).expect("config").lost;
    let back = at(HIDDEN.end);
    let tail = at(FRAMES - 5)..at(FRAMES);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let off = track(&seq, ReacquireMode::Off, true);
    assert!(
        off.ious[back] < 0.2,
        "the usual search is not where the car reappears: {:?}",
        off.ious
    );
    for mode in [ReacquireMode::Tiles, ReacquireMode::Scan] {
        let t = track(&seq, mode, true);
        assert!(t.ious[back] > 0.5, "{mode:?}: {:?}", t.ious);
        let found = t.states.iter().position(|s| *s == TrackState::Reacquired);
        assert_eq!(
            found,
            Some(back + lost.found_frames as usize - 1),
            "{mode:?} is REACQUIRED after found_frames trusted frames: {:?}",
            t.states
        );
        assert!(
            t.states[back + lost.found_frames as usize..]
                .iter()
                .all(|s| *s == TrackState::Tracking),
            "{mode:?}: {:?}",
            t.states
        );
        assert!(mean(&t.ious[tail.clone()]) > 0.6, "{mode:?}: {:?}", t.ious);
    }
}
