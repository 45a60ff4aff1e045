//! The HTTP side against a real server on port 0: REST tracking (JSON rows and base64 packed
//! points), every bad input, health and model endpoints, and a /metrics scrape parsed as
//! Prometheus text.

use std::collections::{HashMap, HashSet};

use crate::support::*;
use base64::Engine as _;
use bevtrack::geometry::PointCloud;
use bevtrack::server::http::{JsonSession, JsonSessionList, JsonTrackResponse};
use bevtrack::server::input::encode_packed;
use serde_json::{Value, json};

fn rows(cloud: &PointCloud) -> Value {
    json!(cloud.points.iter().map(|p| p.to_vec()).collect::<Vec<_>>())
}

fn packed_json(cloud: &PointCloud) -> Value {
    json!({
        "data": base64::engine::general_purpose::STANDARD.encode(encode_packed(&cloud.points, 4)),
        "num_points": cloud.points.len(),
        "point_dim": 4,
    })
}

fn box_json(b: &bevtrack::geometry::Box3) -> Value {
    json!({"x": b.x, "y": b.y, "z": b.z, "l": b.l, "w": b.w, "h": b.h, "yaw": b.yaw})
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rest_tracks_like_grpc_and_manages_sessions() {
    let _cores = shared().await;
    let server = TestServer::start(test_settings()).await;
    server.wait_ready().await;
    let http = reqwest::Client::new();
    let seq = car_sequence(7);

    // The gRPC stream of the same data and seed is the reference.
    let mut client = server.client().await;
    let mut stream = TrackStream::open(&mut client).await;
    stream
        .ok(start_request(start_message(
            "ref",
            &seq.boxes[0],
            &seq.frames[0],
            7,
        )))
        .await;

    let created = http
        .post(server.url("/v1/sessions"))
        .json(&json!({
            "session_id": "rest-1",
            "object_class": "Car",
            "init_box": box_json(&seq.boxes[0]),
            "init_points": rows(&seq.frames[0]),
            "seed": 7,
            "top_k": 3,
        }))
        .send()
        .await
        .unwrap();
    assert_eq!(created.status(), 201);
    let created: JsonSession = created.json().await.unwrap();
    assert_eq!(
        (created.session_id.as_str(), created.last_seq),
        ("rest-1", 0)
    );

    for (i, frame) in seq.frames.iter().enumerate().skip(1).take(5) {
        // Alternate the two point encodings.
        let points = if i % 2 == 0 {
            rows(frame)
        } else {
            packed_json(frame)
        };
        let r = http
            .post(server.url("/v1/sessions/rest-1/frames"))
            .json(&json!({"seq": i, "timestamp_us": 42, "points": points}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200, "frame {i}");
        let r: JsonTrackResponse = r.json().await.unwrap();
        let reference = stream.ok(frame_request(i as u64, frame)).await;
        let b = reference.r#box.unwrap();
        assert_eq!(
            {
                let b = r.single.as_ref().expect("a single-target answer").bbox;
                (b.x, b.y, b.yaw)
            },
            (b.x, b.y, b.yaw),
            "frame {i}: REST and gRPC disagree"
        );
        assert_eq!((r.seq, r.timestamp_us), (i as u64, 42));
        assert_eq!(r.single.as_ref().unwrap().candidates.len(), 3);
    }

    let got: JsonSession = http
        .get(server.url("/v1/sessions/rest-1"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(
        (got.last_seq, got.frames, got.object_class.as_deref()),
        (5, 5, Some("Car"))
    );
    let list: JsonSessionList = http
        .get(server.url("/v1/sessions"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let ids: Vec<_> = list
        .sessions
        .iter()
        .map(|s| s.session_id.as_str())
        .collect();
    assert_eq!(ids, ["ref", "rest-1"]);
    let deleted = http
        .delete(server.url("/v1/sessions/rest-1"))
        .send()
        .await
        .unwrap();
    assert_eq!(deleted.status(), 200);
    let gone = http
        .get(server.url("/v1/sessions/rest-1"))
        .send()
        .await
        .unwrap();
    assert_eq!(gone.status(), 404);
    let again = http
        .delete(server.url("/v1/sessions/rest-1"))
        .send()
        .await
        .unwrap();
    assert_eq!(again.status(), 404);
    server.shutdown().await;
}

/// Posts `body` (raw text) and returns (status, error code, error message).
async fn post_raw(http: &reqwest::Client, url: String, body: String) -> (u16, String, String) {
    let r = http
        .post(url)
        .header("content-type", "application/json")
        .body(body)
        .send()
        .await
        .unwrap();
    let status = r.status().as_u16();
    let v: Value = r.json().await.unwrap();
    (
        status,
        v["error"]["code"].as_str().unwrap_or_default().to_string(),
        v["error"]["message"]
            .as_str()
            .unwrap_or_default()
            .to_string(),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_bad_input_is_a_clear_4xx_and_the_session_survives() {
    let _cores = shared().await;
    let settings = bevtrack::server::ServiceSettings {
        max_points_per_frame: 100,
        ..test_settings()
    };
    let server = TestServer::start(settings).await;
    server.wait_ready().await;
    let http = reqwest::Client::new();
    let cloud = tiny_cloud();
    let good_box = box_json(&tiny_box());
    let create = |body: Value| post_raw(&http, server.url("/v1/sessions"), body.to_string());

    let (status, code, msg) = post_raw(&http, server.url("/v1/sessions"), "{not json".into()).await;
    assert_eq!((status, code.as_str()), (400, "INVALID_ARGUMENT"));
    assert!(msg.contains("malformed JSON"), "{msg}");
    let (status, _, msg) = create(json!({"init_points": rows(&cloud)})).await;
    assert_eq!(status, 400);
    assert!(msg.contains("init_box"), "{msg}");
    let mut flat = good_box.clone();
    flat["h"] = json!(-1.0);
    let (status, _, msg) = create(json!({"init_box": flat, "init_points": rows(&cloud)})).await;
    assert_eq!(status, 400);
    assert!(msg.contains("init_box.h = -1 m is outside"), "{msg}");
    // Boxes that once exhausted memory (100 km sides) or answered 500 (1e30 m away).
    for (key, value, needle) in [
        ("l", 1.0e5, "init_box.l = 100000 m is outside [0.01, 30] m"),
        ("w", 1.0e-30, "init_box.w"),
        ("x", 1.0e30, "init_box.x"),
        ("yaw", 1.0e300, "init_box.yaw"),
    ] {
        let mut bad = good_box.clone();
        bad[key] = json!(value);
        let (status, code, msg) =
            create(json!({"init_box": bad, "init_points": rows(&cloud)})).await;
        assert_eq!((status, code.as_str()), (400, "INVALID_ARGUMENT"), "{msg}");
        assert!(msg.contains(needle), "{needle}: {msg}");
    }
    let (status, _, msg) = create(
        json!({"init_box": good_box, "init_points": rows(&cloud), "top_k": 4_000_000_000u32}),
    )
    .await;
    assert_eq!(status, 400);
    assert!(msg.contains("top_k must be 0 to 4096"), "{msg}");
    let (status, _, msg) =
        create(json!({"init_box": good_box, "init_points": [], "session_id": "s"})).await;
    assert_eq!(status, 400);
    assert!(msg.contains("init_points is empty"), "{msg}");

    let (status, _, _) = create(json!({
        "session_id": "s", "init_box": good_box, "init_points": rows(&cloud)
    }))
    .await;
    assert_eq!(status, 201);
    let (status, code, _) = create(json!({
        "session_id": "s", "init_box": good_box, "init_points": rows(&cloud)
    }))
    .await;
    assert_eq!((status, code.as_str()), (409, "ALREADY_EXISTS"));

    let frame =
        |body: Value| post_raw(&http, server.url("/v1/sessions/s/frames"), body.to_string());
    let b64 = |bytes: Vec<u8>| base64::engine::general_purpose::STANDARD.encode(bytes);
    let mut nan = cloud.clone();
    nan.points[1][0] = f32::NAN;
    let cases: Vec<(Value, u16, &str)> = vec![
        (
            json!({"seq": 1, "points": {"data": "*".repeat(44), "num_points": 2, "point_dim": 4}}),
            400,
            "not valid base64",
        ),
        (
            json!({"seq": 1, "points": {"data": "***", "num_points": 2, "point_dim": 4}}),
            400,
            "3 base64 characters but num_points × point_dim × 4 = 32 bytes take 44",
        ),
        (
            json!({"seq": 1, "points": {"data": b64(encode_packed(&cloud.points, 4)), "num_points": 3, "point_dim": 4}}),
            400,
            "num_points × point_dim × 4",
        ),
        (
            json!({"seq": 1, "points": {"data": b64(encode_packed(&cloud.points, 4)), "num_points": 2, "point_dim": 2}}),
            400,
            "point_dim must be 3",
        ),
        (
            json!({"seq": 1, "points": {"data": b64(encode_packed(&nan.points, 4)), "num_points": 2, "point_dim": 4}}),
            400,
            "point 1 has a non-finite x",
        ),
        (
            json!({"seq": 1, "points": [[1.0, 2.0, 3.0], [1.0, 2.0]]}),
            400,
            "point 1 has 2 values",
        ),
        (json!({"seq": 1, "points": []}), 400, "empty"),
        (
            json!({"seq": 1, "points": vec![[0.0, 0.0, 0.0]; 101]}),
            400,
            "limit of 100",
        ),
        (json!({"points": rows(&cloud)}), 400, "seq"),
        (
            json!({"seq": 1, "points": rows(&cloud), "bogus": 1}),
            400,
            "bogus",
        ),
        (
            json!({"seq": 1, "points": rows(&cloud), "top_k": 4_000_000_000u32}),
            400,
            "top_k must be 0 to 4096",
        ),
        (json!({"seq": 2, "points": rows(&cloud)}), 409, "expects 1"),
    ];
    for (body, want_status, needle) in cases {
        let (status, _, msg) = frame(body.clone()).await;
        assert_eq!(status, want_status, "{body}: {msg}");
        assert!(msg.contains(needle), "{needle}: {msg}");
    }
    let (status, code, msg) = post_raw(
        &http,
        server.url("/v1/sessions/ghost/frames"),
        json!({"seq": 1, "points": rows(&cloud)}).to_string(),
    )
    .await;
    assert_eq!((status, code.as_str()), (404, "NOT_FOUND"));
    assert!(msg.contains("ghost"), "{msg}");
    let unknown_route = http.get(server.url("/v2/nothing")).send().await.unwrap();
    assert_eq!(unknown_route.status(), 404);

    // After all that, the session and the server still work.
    let ok = http
        .post(server.url("/v1/sessions/s/frames"))
        .json(&json!({"seq": 1, "points": rows(&cloud)}))
        .send()
        .await
        .unwrap();
    assert_eq!(ok.status(), 200);
    let text = server.metrics_text().await;
    assert_eq!(
        metric(&text, "bevtrack_frames_total{outcome=\"invalid\"}"),
        11.0
    );
    assert_eq!(
        metric(&text, "bevtrack_frames_total{outcome=\"out_of_order\"}"),
        1.0
    );
    assert_eq!(
        metric(&text, "bevtrack_frames_total{outcome=\"not_found\"}"),
        1.0
    );
    server.shutdown().await;
}

/// A minimal Prometheus text-format (0.0.4) parser: families from `# TYPE`, samples as
/// (name, labels, value). Panics on any line it cannot read.
struct Scrape {
    types: HashMap<String, String>,
    samples: Vec<(String, HashMap<String, String>, f64)>,
}

fn parse_prometheus(text: &str) -> Scrape {
    let mut types = HashMap::new();
    let mut samples = Vec::new();
    for line in text.lines().filter(|l| !l.is_empty()) {
        if let Some(rest) = line.strip_prefix("# TYPE ") {
            let (name, kind) = rest.split_once(' ').expect("TYPE line");
            assert!(
                ["counter", "gauge", "histogram", "summary", "untyped"].contains(&kind),
                "{line}"
            );
            assert!(
                types.insert(name.to_string(), kind.to_string()).is_none(),
                "dup {name}"
            );
            continue;
        }
        if line.starts_with("# HELP ") {
            continue;
        }
        assert!(!line.starts_with('#'), "stray comment {line}");
        let (series, value) = line.rsplit_once(' ').expect("sample line");
        let value: f64 = match value {
            "+Inf" => f64::INFINITY,
            v => v.parse().unwrap_or_else(|_| panic!("bad value in {line}")),
        };
        let (name, labels) = match series.split_once('{') {
            None => (series.to_string(), HashMap::new()),
            Some((name, rest)) => {
                let body = rest.strip_suffix('}').expect("closing brace");
                let labels = body
                    .split("\",")
                    .filter(|kv| !kv.is_empty())
                    .map(|kv| {
                        let (k, v) = kv.split_once("=\"").expect("label");
                        (k.to_string(), v.trim_end_matches('"').to_string())
                    })
                    .collect();
                (name.to_string(), labels)
            }
        };
        assert!(
            name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'),
            "bad name {name}"
        );
        samples.push((name, labels, value));
    }
    Scrape { types, samples }
}

impl Scrape {
    fn family_of<'a>(&'a self, sample: &'a str) -> Option<&'a str> {
        if self.types.contains_key(sample) {
            return Some(sample);
        }
        ["_bucket", "_sum", "_count"]
            .iter()
            .filter_map(|s| sample.strip_suffix(s))
            .find(|base| self.types.get(*base).map(String::as_str) == Some("histogram"))
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_health_and_models() {
    let _cores = shared().await;
    let server = TestServer::start(test_settings()).await;
    server.wait_ready().await;
    let http = reqwest::Client::new();
    for path in ["/livez", "/v2/health/live", "/readyz", "/v2/health/ready"] {
        assert_eq!(
            http.get(server.url(path)).send().await.unwrap().status(),
            200,
            "{path}"
        );
    }
    let models: Value = http
        .get(server.url("/v1/models"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let model = &models["models"][0];
    assert_eq!(model["name"], "baseline");
    assert_eq!(model["version"], "kalman-147-all");
    assert_eq!(model["sha256"], "baseline");

    // Some traffic: a session with 3 frames, a replay and a bad frame.
    let seq = car_sequence(2);
    let mut client = server.client().await;
    let mut stream = TrackStream::open(&mut client).await;
    stream
        .ok(start_request(start_message(
            "metrics-session-id",
            &seq.boxes[0],
            &seq.frames[0],
            2,
        )))
        .await;
    for i in 1..=3 {
        stream.ok(frame_request(i, &seq.frames[i as usize])).await;
    }
    stream.ok(frame_request(3, &seq.frames[3])).await;
    let r = stream
        .call(frame_request(9, &seq.frames[3]))
        .await
        .unwrap()
        .unwrap();
    assert!(r.error.is_some());

    let response = http.get(server.url("/metrics")).send().await.unwrap();
    assert!(
        response.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/plain; version=0.0.4")
    );
    let text = response.text().await.unwrap();
    assert!(
        !text.contains("metrics-session-id"),
        "a session id leaked into metrics"
    );
    let scrape = parse_prometheus(&text);
    for (name, _, _) in &scrape.samples {
        assert!(scrape.family_of(name).is_some(), "{name} has no # TYPE");
        assert!(name.starts_with("bevtrack_"), "{name}");
    }
    let get = |name: &str, label: Option<(&str, &str)>| -> f64 {
        scrape
            .samples
            .iter()
            .find(|(n, l, _)| {
                n == name && label.is_none_or(|(k, v)| l.get(k).map(String::as_str) == Some(v))
            })
            .unwrap_or_else(|| panic!("no {name} {label:?}"))
            .2
    };
    // Client frames only; the warm-up's do not count as requests.
    assert_eq!(get("bevtrack_frames_total", Some(("outcome", "ok"))), 3.0);
    assert_eq!(
        get("bevtrack_frames_total", Some(("outcome", "replayed"))),
        1.0
    );
    assert_eq!(
        get("bevtrack_frames_total", Some(("outcome", "out_of_order"))),
        1.0
    );
    assert_eq!(get("bevtrack_sessions_started_total", None), 1.0);
    assert_eq!(get("bevtrack_sessions_active", None), 1.0);
    assert_eq!(
        get("bevtrack_build_info", Some(("backend", "baseline"))),
        1.0
    );
    assert_eq!(scrape.types["bevtrack_frames_total"], "counter");
    assert_eq!(scrape.types["bevtrack_queue_depth"], "gauge");

    // Every histogram: buckets non-decreasing, +Inf bucket == _count.
    let histograms: HashSet<&str> = scrape
        .types
        .iter()
        .filter(|(_, t)| t.as_str() == "histogram")
        .map(|(n, _)| n.as_str())
        .collect();
    for stage in [
        "bevtrack_frame_duration_seconds",
        "bevtrack_queue_duration_seconds",
        "bevtrack_inference_duration_seconds",
        "bevtrack_decode_duration_seconds",
        "bevtrack_batch_size",
    ] {
        assert!(histograms.contains(stage), "{stage}");
    }
    for h in histograms {
        let buckets: Vec<(f64, f64)> = scrape
            .samples
            .iter()
            .filter(|(n, _, _)| *n == format!("{h}_bucket"))
            .map(|(_, l, v)| {
                let le = match l["le"].as_str() {
                    "+Inf" => f64::INFINITY,
                    x => x.parse().unwrap(),
                };
                (le, *v)
            })
            .collect();
        assert!(buckets.len() > 3, "{h}: explicit buckets expected");
        assert!(
            buckets
                .windows(2)
                .all(|w| w[0].0 < w[1].0 && w[0].1 <= w[1].1),
            "{h}"
        );
        assert_eq!(buckets.last().unwrap().0, f64::INFINITY);
        assert_eq!(
            buckets.last().unwrap().1,
            get(&format!("{h}_count"), None),
            "{h}"
        );
    }
    // Warm-up (a frame per worker: 2) + 3 tracked frames went through the workers.
    assert_eq!(get("bevtrack_inference_count_total", None), 5.0);
    assert_eq!(get("bevtrack_frame_duration_seconds_count", None), 3.0);
    server.shutdown().await;
}
