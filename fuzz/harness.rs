//! The fuzz harnesses, one function per fuzz target. The targets (`fuzz/fuzz_targets/*.rs`, nightly,
//! cargo-fuzz) run them on what libFuzzer generates; the replay tests of the main crate
//! (`tests/data/fuzz_replay.rs`, `tests/service/fuzz_replay.rs`, stable) include this same file
//! and run them on every file of `fuzz/corpus/<target>/`, so CI replays exactly what was fuzzed.
//!
//! A harness returns normally on every input. Bad input must come back as an error; a panic is a
//! finding. Where an invariant must hold (a decoded cloud has the announced number of points, a
//! client's mistake is INVALID_ARGUMENT and never a server error) the harness asserts it.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use bevtrack::config::Config;
use bevtrack::geometry::{Box3, PointCloud};
use bevtrack::kitti::{self, Calib, LabelRow};
use bevtrack::learned::{LearnedConfig, Manifest, check_manifest};
use bevtrack::server::BaselineBackend;
use bevtrack::server::ServiceError;
use bevtrack::server::backend::{
    BackendWorker, BatchItem, SessionStart, SessionState, TrackerBackend,
};
use bevtrack::server::config::{
    DEFAULT_CANDIDATES, DEFAULT_MAX_BOX_POSITION_M, DEFAULT_MAX_BOX_SIZE_M,
    DEFAULT_MAX_TARGETS_PER_SESSION,
};
use bevtrack::server::grpc::{create_from_proto, frame_from_proto, start_from_proto, unary_frame};
use bevtrack::server::input::{InputLimits, validate_box, validate_session_id};
use bevtrack::server::json_body::{parse_create_body, parse_frame_body};
use bevtrack::server::proto::{self, TrackRequest, track_request};
use bevtrack::server::service::{FrameInput, StartInput};
use bevtrack::tracker::{Aggregation, ScorerKind, SearchKind, TrackerOptions};
use prost::Message;

/// The server's box limits, with a point limit small enough that one input tracks in
/// milliseconds (the server's default is 200,000; the code path is the same).
pub const LIMITS: InputLimits = InputLimits {
    max_points: 4096,
    max_box_size_m: DEFAULT_MAX_BOX_SIZE_M,
    max_box_position_m: DEFAULT_MAX_BOX_POSITION_M,
    max_targets: DEFAULT_MAX_TARGETS_PER_SESSION,
};

/// Messages of one `track_request` input that are looked at.
pub const MAX_MESSAGES: usize = 8;

/// A session may ask for up to 4,096 candidates; the harness tracks with at most this many so an
/// input stays fast (the candidate count is validated before this cap applies).
pub const MAX_CANDIDATES: usize = 64;

/// The server's settings for sessions that override nothing: the classical baseline.
pub const SERVER_OPTIONS: TrackerOptions = TrackerOptions {
    search: SearchKind::Kalman,
    candidates: DEFAULT_CANDIDATES,
    aggregation: Aggregation::All,
    scorer: ScorerKind::Chamfer,
};

fn config() -> &'static Config {
    static CONFIG: OnceLock<Config> = OnceLock::new();
    CONFIG.get_or_init(|| Config::load(None).expect("the embedded configuration loads"))
}

fn backend() -> &'static BaselineBackend {
    static BACKEND: OnceLock<BaselineBackend> = OnceLock::new();
    BACKEND.get_or_init(|| {
        BaselineBackend::new(config().tracker.clone(), SERVER_OPTIONS)
            .expect("the baseline backend builds from the embedded configuration")
    })
}

/// A client's mistake is a client error (4xx: INVALID_ARGUMENT, or 413 for too much) with a
/// message, never a server error.
fn assert_client_error(what: &str, e: &ServiceError) {
    assert!(
        e.http_status().is_client_error() && !e.to_string().is_empty(),
        "{what}: bad client input must be a client error with a message, got {e:?}"
    );
}

fn assert_points(what: &str, cloud: &PointCloud, announced: Option<&proto::PointCloud>) {
    let announced = announced.map_or(0, |p| p.num_points as usize);
    assert_eq!(cloud.len(), announced, "{what}: decoded point count");
    assert_points_within_limits(what, cloud);
}

/// Starts a valid start's first target (a multi-target start's targets are each checked the
/// same way; the harness steps one).
fn start_session(input: StartInput) -> Option<SessionState> {
    let points = std::sync::Arc::new(input.points);
    let mut first = None;
    for target in &input.targets {
        let settings = target.settings.over(&input.settings);
        let options = match settings.tracker_options(SERVER_OPTIONS) {
            Ok(options) => options.map(|o| TrackerOptions {
                candidates: o.candidates.min(MAX_CANDIDATES),
                ..o
            }),
            Err(e) => {
                assert_client_error("start options", &e);
                return None;
            }
        };
        let start = SessionStart {
            init_box: target.init_box,
            points: points.clone(),
            seed: settings.seed.unwrap_or(0),
            options,
            class: settings.class,
            reacquire: settings.reacquire,
        };
        match backend().start_session(&start) {
            Ok(state) => {
                first.get_or_insert(state);
            }
            Err(e) => {
                assert_client_error("session start", &e);
                return None;
            }
        }
    }
    first
}

/// A Track stream's messages, each length-delimited (a varint length, then the encoded
/// `TrackRequest`): every `start` is decoded and validated as the server does and, when valid,
/// starts a real baseline session; every `frame` is decoded and validated and, once a session
/// is open, stepped through the real tracker.
pub fn track_request(data: &[u8]) {
    let mut rest = data;
    let mut session: Option<SessionState> = None;
    let mut worker = backend().new_worker(0).expect("a baseline worker");
    for _ in 0..MAX_MESSAGES {
        if rest.is_empty() {
            break;
        }
        let Ok(request) = TrackRequest::decode_length_delimited(&mut rest) else {
            break;
        };
        match request.kind {
            Some(track_request::Kind::Start(start)) => {
                let announced = start.init_points.clone();
                match start_from_proto(start, LIMITS) {
                    Ok(input) => {
                        assert_points("start.init_points", &input.points, announced.as_ref());
                        session = start_session(input);
                    }
                    Err(e) => assert_client_error("start", &e),
                }
            }
            Some(track_request::Kind::Frame(frame)) => {
                let announced = frame.points.clone();
                let input = match frame_from_proto(frame, None, LIMITS) {
                    Ok(input) => input,
                    Err(e) => {
                        assert_client_error("frame", &e);
                        continue;
                    }
                };
                assert_points("frame.points", &input.points, announced.as_ref());
                if let Some(state) = session.as_mut() {
                    step_checked(worker.as_mut(), state, &input);
                }
            }
            Some(track_request::Kind::End(_)) | None => {}
        }
    }
}

/// Steps `input` in `state` through the real tracker: a frame that passed validation tracks
/// to a finite box, or fails as a client error.
fn step_checked(worker: &mut dyn BackendWorker, state: &mut SessionState, input: &FrameInput) {
    let mut item = BatchItem {
        session_id: "fuzz",
        state,
        frame: &input.points,
        oracle: input.oracle.as_ref(),
        alone: true,
    };
    // `step` itself, not `step_batch`, whose panic guard would turn a panic into an error
    // answer.
    match worker.step(&mut item) {
        Ok(step) => {
            assert!(step.pred.is_finite(), "non-finite box {:?}", step.pred);
            assert!(step.score.is_finite(), "non-finite score {}", step.score);
            assert!(!step.candidates.is_empty(), "a step without candidates");
        }
        Err(e) => assert_client_error("step", &e),
    }
}

/// A valid session of the server's default settings for fuzzed frames to step in: a car's box
/// and points on its sides.
fn fixed_session() -> SessionState {
    let init_box = Box3::new([10.0, 2.0, -0.9], [3.9, 1.6, 1.5], 0.1);
    let points = (0..32)
        .map(|i| {
            let t = i as f32 / 32.0 - 0.5;
            [
                10.0 + 3.9 * t,
                2.0 + if i % 2 == 0 { 0.8 } else { -0.8 },
                -0.9 + t,
                0.5,
            ]
        })
        .collect();
    let start = SessionStart {
        init_box,
        points: std::sync::Arc::new(PointCloud { points }),
        seed: 7,
        options: None,
        class: None,
        reacquire: None,
    };
    backend()
        .start_session(&start)
        .expect("the fixed session starts")
}

/// A unary `TrackFrame` request (one encoded `TrackFrameRequest`): its session id checked and
/// its frame decoded and validated as the server does, then stepped through the real tracker
/// in a valid session.
pub fn track_frame_request(data: &[u8]) {
    let Ok(request) = proto::TrackFrameRequest::decode(data) else {
        return;
    };
    let announced = request.frame.as_ref().and_then(|f| f.points.clone());
    let decoded =
        unary_frame(request).and_then(|(_, frame, top_k)| frame_from_proto(frame, top_k, LIMITS));
    let input = match decoded {
        Ok(input) => input,
        Err(e) => return assert_client_error("track frame", &e),
    };
    assert_points("frame.points", &input.points, announced.as_ref());
    let mut state = fixed_session();
    let mut worker = backend().new_worker(0).expect("a baseline worker");
    step_checked(worker.as_mut(), &mut state, &input);
}

/// A unary `CreateSession` request (one encoded `CreateSessionRequest`): decoded and validated
/// as the server does; a valid one starts a real baseline session, which then steps its own
/// first points again as frame 1.
pub fn create_session_request(data: &[u8]) {
    let Ok(request) = proto::CreateSessionRequest::decode(data) else {
        return;
    };
    let announced = request.start.as_ref().and_then(|s| s.init_points.clone());
    let input = match create_from_proto(request, LIMITS) {
        Ok(input) => input,
        Err(e) => return assert_client_error("create session", &e),
    };
    assert_points("start.init_points", &input.points, announced.as_ref());
    if let Some(id) = &input.session_id {
        assert!(validate_session_id(id).is_ok(), "session id {id:?}");
    }
    let frame = FrameInput::plain(1, 0, input.points.clone());
    let Some(mut state) = start_session(input) else {
        return;
    };
    let mut worker = backend().new_worker(0).expect("a baseline worker");
    step_checked(worker.as_mut(), &mut state, &frame);
}

/// A REST JSON body, parsed as a `POST /v1/sessions` body and as a
/// `POST /v1/sessions/{id}/frames` body by the server's parsers with the harness's limits.
pub fn rest_body(data: &[u8]) {
    match parse_create_body(data, LIMITS) {
        Ok(start) => {
            assert_points_within_limits("init_points", &start.points);
            if let Some(id) = &start.session_id {
                assert!(validate_session_id(id).is_ok(), "session id {id:?}");
            }
            assert!(start.targets.len() <= LIMITS.max_targets);
            for t in &start.targets {
                assert!(validate_box("init_box", t.init_box, LIMITS).is_ok());
                if let Err(e) = t
                    .settings
                    .over(&start.settings)
                    .tracker_options(SERVER_OPTIONS)
                {
                    assert_client_error("create body options", &e);
                }
            }
        }
        Err(e) => assert_client_error("create body", &e),
    }
    match parse_frame_body(data, LIMITS) {
        Ok(frame) => assert_points_within_limits("points", &frame.points),
        Err(e) => assert_client_error("frame body", &e),
    }
}

fn assert_points_within_limits(what: &str, cloud: &PointCloud) {
    assert!(!cloud.is_empty(), "{what}: an empty cloud passed");
    assert!(
        cloud.len() <= LIMITS.max_points,
        "{what}: over the point limit"
    );
    assert!(
        cloud.points.iter().flatten().all(|v| v.is_finite()),
        "{what}: a decoded point is not finite"
    );
}

fn fuzz_path(name: &str) -> PathBuf {
    Path::new("fuzz").join(name)
}

/// What a reader's rows must satisfy: the tracking line the writer makes of each reads back.
fn check_rows(rows: &[LabelRow], text: &str) {
    assert!(rows.len() <= text.lines().count(), "more rows than lines");
    let calib = Calib::kitti_default();
    for row in rows {
        let line = row.to_line();
        let back = kitti::parse_label_text(&line, &fuzz_path("written.txt"))
            .unwrap_or_else(|e| panic!("the written line {line:?} does not read back: {e}"));
        assert_eq!(back.len(), 1, "{line:?}");
        assert_eq!(
            (back[0].frame, back[0].track_id, back[0].class),
            (row.frame, row.track_id, row.class),
            "{line:?}"
        );
        let _ = calib.label_to_box(row, true);
    }
}

/// A label file as text, read as a tracking file (`label_02`) and as an object-benchmark file
/// (`label_2`).
pub fn kitti_label(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(rows) = kitti::parse_label_text(text, &fuzz_path("label_02.txt")) {
        check_rows(&rows, text);
    }
    if let Ok(rows) = kitti::parse_detection_label_text(text, &fuzz_path("label_2.txt")) {
        check_rows(&rows, text);
    }
}

/// A calibration file as text; a calibration that reads maps boxes both ways.
pub fn kitti_calib(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(calib) = Calib::parse(text, &fuzz_path("calib.txt")) else {
        return;
    };
    assert!(
        calib.is_invertible(),
        "a calibration that reads is invertible"
    );
    let row = LabelRow {
        h: 1.5,
        w: 1.6,
        l: 3.9,
        x: 1.0,
        y: 1.6,
        z: 15.0,
        rotation_y: 0.3,
        ..LabelRow::dont_care(0, [0.0; 4])
    };
    for rect in [true, false] {
        let b = calib.label_to_box(&row, rect);
        let _ = calib.box_to_label_pose(&b, rect);
        let _ = calib.project_to_image2([b.x, b.y, b.z], rect);
    }
}

/// A velodyne scan's bytes.
pub fn kitti_velodyne(data: &[u8]) {
    match kitti::parse_velodyne(data, &fuzz_path("000000.bin")) {
        Ok(cloud) => {
            assert!(
                data.len().is_multiple_of(16),
                "a scan that reads is whole points"
            );
            assert_eq!(cloud.len(), data.len() / 16, "one point per 16 bytes");
            assert!(cloud.points.iter().flatten().all(|v| v.is_finite()));
        }
        Err(e) => {
            let m = e.to_string();
            assert!(m.contains("000000.bin"), "the error names the file: {m}");
        }
    }
}

fn learned_config() -> &'static LearnedConfig {
    static LEARNED: OnceLock<LearnedConfig> = OnceLock::new();
    LEARNED.get_or_init(|| {
        LearnedConfig::from_config(config()).expect("the embedded learned configuration")
    })
}

/// A model manifest (`manifest.json`) as text: parsed, then checked against our configuration
/// as a model directory is at start-up, short of reading the graph files.
pub fn model_manifest(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(manifest) = Manifest::parse(text, fuzz_path("manifest.json")) else {
        return;
    };
    let _ = manifest.dir();
    let _ = manifest.graph("no-such-graph");
    if let Ok(checked) = check_manifest(&manifest, learned_config()) {
        assert!(checked.shape_points > 0);
        assert!(checked.shape_points <= bevtrack::learned::manifest::MAX_TRAINED_POINTS);
    }
}

/// Runs `harness` on every file of `corpus/<target>/` (the replay tests); panics naming each
/// file whose run panicked, and when the corpus is missing or empty. Returns the file count.
pub fn replay(corpus: &Path, target: &str, harness: fn(&[u8])) -> usize {
    let dir = corpus.join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("corpus {}: {e}", dir.display()))
        .map(|entry| entry.map(|e| e.path()))
        .collect::<Result<_, _>>()
        .unwrap_or_else(|e| panic!("corpus {}: {e}", dir.display()));
    files.retain(|p| p.is_file());
    files.sort();
    assert!(!files.is_empty(), "corpus {} is empty", dir.display());
    let failed: Vec<String> = files
        .iter()
        .filter(|path| {
            let data = std::fs::read(path)
                .unwrap_or_else(|e| panic!("corpus file {}: {e}", path.display()));
            std::panic::catch_unwind(|| harness(&data)).is_err()
        })
        .map(|path| path.display().to_string())
        .collect();
    assert!(
        failed.is_empty(),
        "{target}: {} of {} corpus files panicked: {failed:?}",
        failed.len(),
        files.len()
    );
    files.len()
}

/// A session snapshot as a state store holds it (one encoded `SessionRecord`): decoded and
/// checked as a server taking the session over does. A corrupt or foreign one must be refused
/// with DATA_LOSS or FAILED_PRECONDITION and a message; one that reads is continued in the
/// baseline backend and steps a frame, to a finite box or an error, never a panic.
pub fn session_snapshot(data: &[u8]) {
    use bevtrack::server::backend::SessionResume;
    let snap = match bevtrack::server::snapshot::decode("fuzz", data, &config().tracker, LIMITS) {
        Ok(snap) => snap,
        Err(e) => {
            assert!(
                matches!(
                    e,
                    ServiceError::DataLoss(_) | ServiceError::FailedPrecondition(_)
                ) && !e.to_string().is_empty(),
                "a bad snapshot must be DATA_LOSS or FAILED_PRECONDITION with a message, got {e:?}"
            );
            return;
        }
    };
    assert!(snap.targets.len() <= LIMITS.max_targets.max(1));
    let frame = PointCloud {
        points: (0..64)
            .map(|i| [i as f32 * 0.3 - 10.0, (i % 7) as f32 - 3.0, -1.0, 0.2])
            .collect(),
    };
    let mut worker = backend().new_worker(0).expect("a baseline worker");
    for target in snap.targets {
        let mut tracker = target.tracker;
        tracker.options.candidates = tracker.options.candidates.min(MAX_CANDIDATES);
        let resume = SessionResume {
            tracker,
            class: target.class,
            reacquire: target.reacquire,
        };
        let Ok(mut state) = backend().resume_session(resume) else {
            continue;
        };
        let mut item = BatchItem {
            session_id: "fuzz",
            state: &mut state,
            frame: &frame,
            oracle: None,
            alone: true,
        };
        if let Ok(step) = worker.step(&mut item) {
            assert!(step.pred.is_finite(), "non-finite box {:?}", step.pred);
        }
    }
}
