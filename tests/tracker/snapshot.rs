//! A track as data: a snapshot taken after any frame, read back and stepped on with freshly
//! built parts, gives exactly the boxes, scores and states of the uninterrupted track — for
//! every proposal generator and aggregation, judged or not (the occluded car goes LOST and is
//! found again) — and a damaged snapshot is an error that names what is wrong, never a panic.

use std::sync::Arc;

use bevtrack::config::Config;
use bevtrack::tracker::snapshot::{GeneratorMessage, TrackMessage};
use bevtrack::tracker::synthetic::{SceneSpec, Sequence, occluded_sequence, points_calibration};
use bevtrack::tracker::{
    Aggregation, LostSetup, ReacquireMode, ScorerKind, SearchKind, SingleObjectTracker, TrackState,
    TrackerConfig, TrackerOptions, TrackerState, classical_generator, classical_scorer,
};
use proptest::prelude::*;
use prost::Message;

/// What a client sees of one step.
#[derive(Debug, Clone, PartialEq)]
struct Seen {
    pred: [f64; 7],
    score: f32,
    confidence: Option<f64>,
    state: TrackState,
}

fn config() -> TrackerConfig {
    Config::load(None).expect("embedded config").tracker
}

fn options(search: SearchKind, aggregation: Aggregation) -> TrackerOptions {
    TrackerOptions {
        search,
        candidates: 64,
        aggregation,
        scorer: ScorerKind::Chamfer,
    }
}

fn scene() -> Sequence {
    let spec = SceneSpec {
        frames: 24,
        speed: 1.0,
        yaw_rate_deg: 0.0,
        ..SceneSpec::default()
    };
    occluded_sequence(&spec, 8..13, 5)
}

fn judged(options: TrackerOptions) -> LostSetup {
    let lost = Config::load(None).expect("embedded config").lost;
    LostSetup {
        config: lost,
        mode: ReacquireMode::Tiles,
        calibration: Some(Arc::new(points_calibration("Car", options))),
    }
}

fn seen(out: &bevtrack::tracker::StepOutput) -> Seen {
    let b = out.pred;
    Seen {
        pred: [b.x, b.y, b.z, b.l, b.w, b.h, b.yaw],
        score: out.score,
        confidence: out.confidence,
        state: out.state,
    }
}

/// Every step of the track; with `cut = Some(k)`, the track after frame k goes through its
/// snapshot's bytes and continues from the decoded state with parts built anew.
fn run(
    seq: &Sequence,
    options: TrackerOptions,
    setup: Option<LostSetup>,
    cut: Option<usize>,
) -> Vec<Seen> {
    let config = config();
    let mut tracker = SingleObjectTracker::new(&config, &options).expect("tracker");
    tracker.set_lost_setup(setup.clone());
    tracker.start(&seq.boxes[0], &seq.frames[0], 7);
    let mut out = Vec::new();
    let frames = &seq.frames[1..];
    let k = cut.unwrap_or(frames.len());
    for frame in &frames[..k] {
        out.push(seen(&tracker.step(frame, None).expect("a step")));
    }
    if cut.is_none() {
        return out;
    }
    let bytes = tracker.track().expect("started").encode();
    let mut state =
        TrackerState::decode(&bytes, &config, 200_000).expect("the snapshot reads back");
    assert_eq!(
        &state,
        tracker.track().unwrap(),
        "decoding gives the state that was encoded"
    );
    let mut generator = classical_generator(&config, options.search).expect("classical");
    let mut scorer = classical_scorer(&config, options.scorer).expect("classical");
    for frame in &frames[k..] {
        let step = state
            .step(
                &config,
                setup.as_ref(),
                frame,
                None,
                generator.as_mut(),
                scorer.as_mut(),
            )
            .expect("a step");
        out.push(seen(&step));
    }
    out
}

#[test]
fn a_track_continued_from_its_snapshot_equals_the_uninterrupted_track() {
    let seq = scene();
    let cases = [
        (SearchKind::Exhaustive, Aggregation::All),
        (SearchKind::Kalman, Aggregation::FirstAndPrevious),
        (SearchKind::Particle, Aggregation::Previous),
        (SearchKind::Kalman, Aggregation::First),
    ];
    for (search, aggregation) in cases {
        let o = options(search, aggregation);
        for setup in [None, Some(judged(o))] {
            let whole = run(&seq, o, setup.clone(), None);
            assert_eq!(whole.len(), seq.frames.len() - 1);
            for cut in [1, 6, 10, 17] {
                assert_eq!(
                    run(&seq, o, setup.clone(), Some(cut)),
                    whole,
                    "{search:?} / {aggregation:?}, judged {}, cut after frame {cut}",
                    setup.is_some()
                );
            }
        }
    }
}

#[test]
fn the_judged_scene_goes_lost_so_the_watch_state_is_covered() {
    let o = options(SearchKind::Exhaustive, Aggregation::All);
    let whole = run(&scene(), o, Some(judged(o)), None);
    assert!(
        whole.iter().any(|s| s.state == TrackState::Lost),
        "{:?}",
        whole.iter().map(|s| s.state).collect::<Vec<_>>()
    );
}

/// A snapshot of a Kalman track after a few frames (made once).
fn kalman_snapshot() -> (Vec<u8>, TrackerConfig) {
    static MADE: std::sync::OnceLock<(Vec<u8>, TrackerConfig)> = std::sync::OnceLock::new();
    MADE.get_or_init(make_kalman_snapshot).clone()
}

fn make_kalman_snapshot() -> (Vec<u8>, TrackerConfig) {
    let seq = scene();
    let config = config();
    let o = options(SearchKind::Kalman, Aggregation::All);
    let mut tracker = SingleObjectTracker::new(&config, &o).unwrap();
    tracker.set_lost_setup(Some(judged(o)));
    tracker.start(&seq.boxes[0], &seq.frames[0], 7);
    for frame in &seq.frames[1..4] {
        tracker.step(frame, None).unwrap();
    }
    (tracker.track().unwrap().encode(), config)
}

fn spoiled(spoil: impl Fn(&mut TrackMessage)) -> String {
    let (bytes, config) = kalman_snapshot();
    let mut m = TrackMessage::decode(bytes.as_slice()).unwrap();
    spoil(&mut m);
    TrackerState::decode(&m.encode_to_vec(), &config, 200_000)
        .expect_err("a spoiled snapshot is refused")
        .to_string()
}

#[test]
fn a_damaged_snapshot_names_what_is_wrong() {
    type Spoil = fn(&mut TrackMessage);
    let cases: [(&str, Spoil); 8] = [
        ("last_box", |m| m.last_box[0] = f64::NAN),
        ("last_box holds 6", |m| {
            m.last_box.pop();
        }),
        ("options.search \"teleport\"", |m| {
            m.options.as_mut().unwrap().search = "teleport".into()
        }),
        ("search particle keeps that of the particle filter", |m| {
            m.options.as_mut().unwrap().search = "particle".into()
        }),
        ("rng.seed holds 3 bytes", |m| {
            m.rng.as_mut().unwrap().seed = vec![1, 2, 3]
        }),
        ("model.reservoir holds 17 bytes", |m| {
            m.model.as_mut().unwrap().reservoir.truncate(17)
        }),
        ("kalman.sum_wx holds 2 values", |m| {
            if let Some(GeneratorMessage::Kalman(k)) = &mut m.generator {
                k.sum_wx.pop();
            }
        }),
        ("watch.state \"LOSTISH\"", |m| {
            m.watch.as_mut().unwrap().state = "LOSTISH".into()
        }),
    ];
    for (expected, spoil) in cases {
        let message = spoiled(spoil);
        assert!(message.starts_with("snapshot: "), "{message}");
        assert!(
            message.contains(expected),
            "{expected:?} not in {message:?}"
        );
    }
}

#[test]
fn a_reservoir_over_the_model_cap_is_refused() {
    let (bytes, mut config) = kalman_snapshot();
    config.model_max_points = 3;
    let e = TrackerState::decode(&bytes, &config, 200_000).unwrap_err();
    assert!(e.to_string().contains("more than 3"), "{e}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    /// Truncated or bit-flipped snapshots read back as an error or as some valid state: never a
    /// panic.
    #[test]
    fn damaged_bytes_never_panic(cut in 0usize..4096, flip in 0usize..4096, bit in 0u8..8) {
        let (mut bytes, config) = kalman_snapshot();
        if flip < bytes.len() {
            bytes[flip] ^= 1 << bit;
        }
        bytes.truncate(cut.min(bytes.len()));
        let _ = TrackerState::decode(&bytes, &config, 200_000);
    }
}
