//! The fuzz corpora of the service's request decoding (Track stream messages, REST bodies),
//! replayed through the fuzz harnesses themselves (fuzz/harness.rs) on the stable toolchain:
//! every input the fuzzer kept, and every crash fixed, must still decode, validate and track
//! without a panic or a server error.

use std::path::Path;

#[allow(dead_code)]
#[path = "../../fuzz/harness.rs"]
mod harness;

fn corpus() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz/corpus"))
}

#[test]
fn fuzz_corpus_track_request() {
    harness::replay(corpus(), "track_request", harness::track_request);
}

#[test]
fn fuzz_corpus_rest_body() {
    harness::replay(corpus(), "rest_body", harness::rest_body);
}

#[test]
fn fuzz_corpus_track_frame_request() {
    harness::replay(
        corpus(),
        "track_frame_request",
        harness::track_frame_request,
    );
}

#[test]
fn fuzz_corpus_create_session_request() {
    harness::replay(
        corpus(),
        "create_session_request",
        harness::create_session_request,
    );
}

#[test]
fn fuzz_corpus_session_snapshot() {
    harness::replay(corpus(), "session_snapshot", harness::session_snapshot);
}

/// Writes the seeds of the `session_snapshot` target: real snapshots of baseline sessions of
/// each classical search after a few frames (`cargo test --test service -- --ignored
/// write_session_snapshot_seeds`, then commit fuzz/corpus/session_snapshot/).
#[tokio::test]
#[ignore = "writes fuzz seeds into the source tree"]
async fn write_session_snapshot_seeds() {
    use bevtrack::server::backend::{BatchItem, SessionStart, TrackerBackend, start_state};
    use bevtrack::server::session::{ReplyBody, Session, SessionMeta, Timing, TrackReply};
    use bevtrack::server::target::{Target, TargetPool, TargetResult};
    use bevtrack::server::target_input::TargetSettings;
    use bevtrack::server::{BaselineBackend, auth::Tenant, snapshot};
    use bevtrack::tracker::{Aggregation, ScorerKind, SearchKind, TrackState, TrackerOptions};

    let config = bevtrack::config::Config::load(None).unwrap().tracker;
    let seq = crate::support::car_sequence(3);
    let dir = corpus().join("session_snapshot");
    std::fs::create_dir_all(&dir).unwrap();
    for (search, aggregation) in [
        (SearchKind::Kalman, Aggregation::All),
        (SearchKind::Particle, Aggregation::FirstAndPrevious),
        (SearchKind::Exhaustive, Aggregation::Previous),
    ] {
        let options = TrackerOptions {
            search,
            candidates: 32,
            aggregation,
            scorer: ScorerKind::Chamfer,
        };
        let backend = BaselineBackend::new(config.clone(), options).unwrap();
        let start = SessionStart {
            init_box: seq.boxes[0],
            points: std::sync::Arc::new(seq.frames[0].clone()),
            seed: 9,
            options: Some(options),
            class: Some(bevtrack::kitti::ObjectClass::Car),
            reacquire: None,
        };
        let mut state = start_state(&config, &options, None, 0, &start);
        let mut worker = backend.new_worker(0).unwrap();
        let mut last = None;
        for frame in &seq.frames[1..4] {
            let mut item = BatchItem {
                session_id: "fuzz",
                state: &mut state,
                frame,
                oracle: None,
                alone: true,
            };
            last = Some(worker.step(&mut item).unwrap());
        }
        let step = last.unwrap();
        let result = TargetResult {
            pred: step.pred,
            score: step.score,
            candidates: vec![(step.pred, step.score, 0)],
            num_candidates: step.candidates.len() as u32,
            timing: Timing::default(),
            batch_size: 1,
            confidence: None,
            state: TrackState::Tracking,
        };
        let pool = TargetPool::new(4);
        let target = |id: &str, state| Target {
            id: id.into(),
            class: Some(bevtrack::kitti::ObjectClass::Car),
            seed: 9,
            top_k: 1,
            reacquire: None,
            state,
            last: result.clone(),
            permit: pool.reserve().unwrap(),
        };
        let reply = TrackReply {
            session_id: "fuzz".into(),
            seq: 3,
            timestamp_us: 300_000,
            timing: Timing::default(),
            batch_size: 1,
            body: ReplyBody::Single(result.clone()),
        };
        let meta = |multi_target| SessionMeta {
            id: "fuzz".into(),
            owner: Tenant::anonymous(),
            class: Some(bevtrack::kitti::ObjectClass::Car),
            seed: 9,
            top_k: 1,
            reacquire: None,
            generation: 1,
            multi_target,
            defaults: TargetSettings::default(),
        };
        let fingerprint = |_| -> std::sync::Arc<str> { backend.fingerprint(None).into() };
        let single = Session::new(
            meta(false),
            vec![target("", state.clone())],
            3,
            reply.clone(),
        );
        let slot = single.lock_slot().await;
        let bytes = snapshot::encode(&single, &slot, fingerprint);
        let name = format!("seed-{}", format!("{search:?}").to_lowercase());
        std::fs::write(dir.join(name), bytes).unwrap();
        // The same track as two targets of a multi-target session (format version 2).
        let multi = Session::new(
            meta(true),
            vec![target("a", state.clone()), target("b", state)],
            3,
            reply,
        );
        let slot = multi.lock_slot().await;
        let bytes = snapshot::encode(&multi, &slot, fingerprint);
        let name = format!("seed-multi-{}", format!("{search:?}").to_lowercase());
        std::fs::write(dir.join(name), bytes).unwrap();
    }
}
