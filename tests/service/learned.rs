//! The learned tracker served from the shared ONNX Runtime pool, against a real server on port
//! 0 with the exported models: concurrent streams give exactly the in-process learned tracker's
//! boxes (the worker-owned sessions lent to each session change nothing), `/v1/models` names
//! the models, and per-session settings over REST are applied or refused with a clear message.
//! Skips cleanly when no model directory is present.

use crate::learned_support;
use crate::support::*;
use bevtrack::geometry::{Box3, PointCloud};
use bevtrack::learned::ModelBundle;
use bevtrack::server::ServiceSettings;
use bevtrack::tracker::{Aggregation, ScorerKind, SearchKind, TrackerOptions};

fn learned_settings(models: std::path::PathBuf) -> ServiceSettings {
    ServiceSettings {
        workers: Some(2),
        shutdown_grace_ms: 5_000,
        models: Some(models),
        ..ServiceSettings::default()
    }
}

fn in_process(bundle: &ModelBundle, boxes: &[Box3], frames: &[PointCloud], seed: u64) -> Vec<Box3> {
    let cfg = learned_support::config().tracker;
    let options = TrackerOptions {
        search: SearchKind::Rpn,
        candidates: 16,
        aggregation: Aggregation::All,
        scorer: ScorerKind::Siamese,
    };
    let mut t = bevtrack::compose::build_tracker(&cfg, &options, Some(bundle)).unwrap();
    t.start(&boxes[0], &frames[0], seed);
    frames[1..]
        .iter()
        .map(|f| t.step(f, None).unwrap().pred)
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pooled_sessions_track_exactly_like_the_in_process_learned_tracker() {
    let _cores = shared().await;
    let Some(dir) = learned_support::models_dir("pooled_sessions_track_exactly_like_...") else {
        return;
    };
    let server = TestServer::start(learned_settings(dir.clone())).await;
    server.wait_ready().await;

    let models: serde_json::Value = reqwest::get(server.url("/v1/models"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let text = models.to_string();
    assert!(text.contains("onnxruntime"), "{text}");
    assert!(text.contains("rpn-16-all-siamese"), "{text}");
    let manifest = bevtrack::learned::Manifest::read(&dir).unwrap();
    for name in bevtrack::learned::GRAPH_NAMES {
        let g = manifest.graph(name).unwrap();
        assert!(
            text.contains(&g.file) && text.contains(&g.sha256),
            "{name}: {text}"
        );
    }

    let bundle = learned_support::bundle(&dir);
    let sessions: Vec<(u64, Vec<Box3>, bevtrack::tracker::synthetic::Sequence)> = (0..6u64)
        .map(|s| {
            let seq = car_sequence(100 + s);
            let expected = in_process(&bundle, &seq.boxes, &seq.frames, 100 + s);
            (100 + s, expected, seq)
        })
        .collect();

    let mut tasks = Vec::new();
    for (seed, expected, seq) in sessions {
        let mut client = server.client().await;
        tasks.push(tokio::spawn(async move {
            let mut stream = TrackStream::open(&mut client).await;
            stream
                .ok(start_request(start_message(
                    &format!("pooled-{seed}"),
                    &seq.boxes[0],
                    &seq.frames[0],
                    seed,
                )))
                .await;
            for (i, frame) in seq.frames.iter().enumerate().skip(1) {
                let r = stream.ok(frame_request(i as u64, frame)).await;
                assert_eq!(r.num_candidates, 16, "seed {seed} frame {i}");
                assert_eq!(
                    from_proto_box(r.r#box.as_ref().unwrap()),
                    expected[i - 1],
                    "seed {seed} frame {i}: the pooled result differs from in-process"
                );
            }
        }));
    }
    for t in tasks {
        t.await.unwrap();
    }
    server.shutdown().await;
}

/// A server on the whole model directory serves each session from its class's set: every
/// class's stream gives exactly the in-process tracker on that class's set, and a session that
/// names no class runs on the Car set.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_class_is_tracked_by_its_own_model_set() {
    let _cores = shared().await;
    let Some(car_dir) = learned_support::models_dir("each_class_is_tracked_by_its_own_...") else {
        return;
    };
    let sets = learned_support::model_set_dirs();
    let root = bevtrack::learned::default_models_dir();
    let server = TestServer::start(learned_settings(root)).await;
    server.wait_ready().await;
    let seq = car_sequence(7);
    let mut cases: Vec<(String, Vec<Box3>)> = sets
        .iter()
        .map(|dir| {
            let bundle = learned_support::bundle(dir);
            let expected = in_process(&bundle, &seq.boxes, &seq.frames, 7);
            (bundle.class.to_string(), expected)
        })
        .collect();
    let car = in_process(
        &learned_support::bundle(&car_dir),
        &seq.boxes,
        &seq.frames,
        7,
    );
    cases.push((String::new(), car));
    let mut client = server.client().await;
    for (class, expected) in &cases {
        let mut stream = TrackStream::open(&mut client).await;
        let mut start = start_message(&format!("class-{class}"), &seq.boxes[0], &seq.frames[0], 7);
        start.object_class = class.clone();
        stream.ok(start_request(start)).await;
        for (i, frame) in seq.frames.iter().enumerate().skip(1) {
            let r = stream.ok(frame_request(i as u64, frame)).await;
            assert_eq!(
                from_proto_box(r.r#box.as_ref().unwrap()),
                expected[i - 1],
                "class '{class}' frame {i}: not the tracker of its own model set"
            );
        }
    }
    let distinct: std::collections::BTreeSet<String> =
        cases.iter().map(|(_, b)| format!("{b:?}")).collect();
    println!(
        "{} model sets, {} distinct tracks",
        sets.len(),
        distinct.len()
    );
    if sets.len() > 1 {
        assert!(
            distinct.len() > 1,
            "every set tracked alike: the test cannot tell them apart"
        );
    }
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rest_sessions_take_their_own_tracker_settings_and_bad_ones_are_named() {
    let _cores = shared().await;
    let Some(dir) = learned_support::models_dir("rest_sessions_take_their_own_...") else {
        return;
    };
    let server = TestServer::start(learned_settings(dir)).await;
    server.wait_ready().await;
    let http = reqwest::Client::new();
    let seq = car_sequence(5);
    let rows = |c: &PointCloud| -> Vec<[f32; 4]> { c.points.clone() };
    let b = seq.boxes[0];
    let start = |extra: serde_json::Value| {
        let mut body = serde_json::json!({
            "object_class": "Car",
            "init_box": {"x": b.x, "y": b.y, "z": b.z, "l": b.l, "w": b.w, "h": b.h, "yaw": b.yaw},
            "init_points": rows(&seq.frames[0]),
            "seed": 5,
        });
        for (k, v) in extra.as_object().unwrap() {
            body[k] = v.clone();
        }
        body
    };

    // A Kalman session with 20 candidates and the learned scorer on the learned server.
    let r = http
        .post(server.url("/v1/sessions"))
        .json(&start(
            serde_json::json!({"search": "kalman", "candidates": 20, "scorer": "siamese"}),
        ))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201, "{}", r.text().await.unwrap());
    let session: serde_json::Value = r.json().await.unwrap();
    let id = session["session_id"].as_str().unwrap().to_string();
    let r = http
        .post(server.url(&format!("/v1/sessions/{id}/frames")))
        .json(&serde_json::json!({"seq": 1, "points": rows(&seq.frames[1]), "top_k": 50}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let frame: serde_json::Value = r.json().await.unwrap();
    let n = frame["candidates"].as_array().unwrap().len();
    assert_eq!(
        n, 20,
        "top_k 50 returns all 20 candidates of the session: {frame}"
    );

    for (extra, field) in [
        (serde_json::json!({"scorer": "neural"}), "scorer"),
        (serde_json::json!({"search": "grid"}), "search"),
        (serde_json::json!({"candidates": 0}), "candidates"),
        (
            serde_json::json!({"aggregation": "everything"}),
            "aggregation",
        ),
    ] {
        let r = http
            .post(server.url("/v1/sessions"))
            .json(&start(extra.clone()))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 400, "{extra}");
        let text = r.text().await.unwrap();
        assert!(text.contains(field), "{extra}: {text}");
    }
    // The server keeps serving after the refusals.
    let r = http
        .get(server.url(&format!("/v1/sessions/{id}")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    server.shutdown().await;
}
