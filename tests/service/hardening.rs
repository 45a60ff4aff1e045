//! What a hostile or broken client can do to the server, against a real server on port 0: a
//! step that panics closes only its session; bodies and messages are bounded by the point
//! limit; one session cannot pile up frames; ids and candidate counts are bounded.

use std::sync::Arc;
use std::time::Duration;

use crate::support::*;
use bevtrack::geometry::PointCloud;
use bevtrack::server::ServiceSettings;
use bevtrack::server::proto;
use serde_json::json;
use tonic::Code;

fn cloud_of(n: usize) -> PointCloud {
    PointCloud {
        points: (0..n)
            .map(|i| [10.0 + (i % 50) as f32 * 0.01, 0.0, -0.9, 0.5])
            .collect(),
    }
}

fn create(id: &str) -> proto::CreateSessionRequest {
    proto::CreateSessionRequest {
        start: Some(start_message(id, &tiny_box(), &tiny_cloud(), 1)),
    }
}

async fn slow_server(step: Duration) -> TestServer {
    let server =
        TestServer::start_with(test_settings(), Arc::new(SlowBackend::new(step, true))).await;
    server.wait_ready().await;
    server
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_panicking_step_closes_only_its_session() {
    let _cores = shared().await;
    let server = slow_server(Duration::ZERO).await;
    let mut client = server.client().await;
    for id in ["victim", "bystander"] {
        client.create_session(create(id)).await.unwrap();
    }
    let e = client
        .track_frame(frame_unary("victim", 1, &cloud_of(PANICKING_FRAME_POINTS)))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::Internal, "{e:?}");
    assert!(
        e.message().contains("closed after an internal error"),
        "{}",
        e.message()
    );
    // The half-updated state is gone, not stepped again.
    let e = client
        .track_frame(frame_unary("victim", 2, &tiny_cloud()))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound, "{e:?}");
    let ok = client
        .track_frame(frame_unary("bystander", 1, &tiny_cloud()))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(ok.seq, 1);

    // On a stream the panic ends the stream with INTERNAL; the worker lives on.
    let mut stream = TrackStream::open(&mut client).await;
    stream
        .ok(start_request(start_message(
            "streamed",
            &tiny_box(),
            &tiny_cloud(),
            1,
        )))
        .await;
    let end = stream
        .call(frame_request(1, &cloud_of(PANICKING_FRAME_POINTS)))
        .await
        .unwrap_err();
    assert_eq!(end.code(), Code::Internal, "{end:?}");
    let ok = client
        .track_frame(frame_unary("bystander", 2, &tiny_cloud()))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(ok.seq, 2);

    let text = server.metrics_text().await;
    assert_eq!(
        metric(&text, "bevtrack_sessions_evicted_total{reason=\"failed\"}"),
        2.0
    );
    assert_eq!(metric(&text, "bevtrack_sessions_active"), 1.0);
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_session_cannot_pile_up_frames() {
    let _cores = shared().await;
    let server = slow_server(Duration::from_millis(400)).await;
    let client = server.client().await;
    client
        .clone()
        .create_session(create("eager"))
        .await
        .unwrap();
    let call = |seq: u64| {
        let mut c = client.clone();
        async move {
            c.track_frame(frame_unary("eager", seq, &tiny_cloud()))
                .await
        }
    };
    // Frame 1 steps for 400 ms; of the two sent meanwhile one may wait, the other is refused.
    let first = tokio::spawn(call(1));
    tokio::time::sleep(Duration::from_millis(100)).await;
    let (second, third) = tokio::join!(call(2), call(3));
    assert!(first.await.unwrap().is_ok());
    let results = [second, third];
    let piled: Vec<_> = results
        .iter()
        .filter_map(|r| r.as_ref().err())
        .filter(|s| s.code() == Code::ResourceExhausted)
        .collect();
    assert_eq!(piled.len(), 1, "{results:?}");
    assert!(
        piled[0]
            .message()
            .contains("already has 2 frames in flight"),
        "{}",
        piled[0].message()
    );
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bodies_and_messages_are_bounded_by_the_point_limit() {
    let _cores = shared().await;
    let settings = ServiceSettings {
        max_points_per_frame: 1000,
        ..test_settings()
    };
    let limit_http = settings.http_body_limit();
    let limit_grpc = settings.grpc_message_limit();
    assert_eq!(limit_grpc, 1000 * 16 + 64 * 1024);
    let server = TestServer::start(settings).await;
    server.wait_ready().await;
    let mut client = server.client().await;
    client.create_session(create("bounded")).await.unwrap();

    // A body over the limit, declared by its length: 413 before anything is read.
    let http = reqwest::Client::new();
    let huge = format!(
        "{{\"seq\": 1, \"points\": [{}]}}",
        vec!["[1,2,3]"; limit_http / 4].join(",")
    );
    let r = http
        .post(server.url("/v1/sessions/bounded/frames"))
        .header("content-type", "application/json")
        .body(huge.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 413);
    let body: serde_json::Value = r.json().await.unwrap();
    assert_eq!(body["error"]["code"], "OUT_OF_RANGE");
    assert!(
        body["error"]["message"]
            .as_str()
            .unwrap()
            .contains(&limit_http.to_string()),
        "{body}"
    );
    // The same without a declared length (chunked): stopped at the limit while reading.
    let chunks = futures_util::stream::iter(
        huge.into_bytes()
            .chunks(64 * 1024)
            .map(|c| Ok::<_, std::io::Error>(c.to_vec()))
            .collect::<Vec<_>>(),
    );
    let r = http
        .post(server.url("/v1/sessions/bounded/frames"))
        .header("content-type", "application/json")
        .body(reqwest::Body::wrap_stream(chunks))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 413);
    // Rows past the point limit inside an allowed body: 400 naming the limit.
    let r = http
        .post(server.url("/v1/sessions/bounded/frames"))
        .json(&json!({"seq": 1, "points": vec![[10.0, 0.0, -0.9]; 1001]}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 400);
    let text = r.text().await.unwrap();
    assert!(text.contains("limit of 1000 points"), "{text}");

    // gRPC: tonic refuses a message over the derived limit.
    let e = client
        .track_frame(frame_unary("bounded", 1, &cloud_of(6000)))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::OutOfRange, "{e:?}");
    // The session took none of it.
    let ok = client
        .track_frame(frame_unary("bounded", 1, &tiny_cloud()))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(ok.seq, 1);
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ids_and_candidate_counts_are_bounded() {
    let _cores = shared().await;
    let server = TestServer::start(test_settings()).await;
    server.wait_ready().await;
    let mut client = server.client().await;
    let long = "x".repeat(1 << 20);
    let e = client
        .get_session(proto::GetSessionRequest {
            session_id: long.clone(),
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().len() < 512, "the id is not echoed back whole");
    for call in [
        client
            .close_session(proto::CloseSessionRequest {
                session_id: long.clone(),
            })
            .await
            .map(|_| ()),
        client
            .track_frame(frame_unary(&long, 1, &tiny_cloud()))
            .await
            .map(|_| ()),
    ] {
        let e = call.unwrap_err();
        assert_eq!(
            e.code(),
            Code::InvalidArgument,
            "{}",
            &e.message()[..e.message().len().min(300)]
        );
    }
    let r = reqwest::get(server.url("/v1/sessions/a%20b"))
        .await
        .unwrap();
    assert_eq!(r.status(), 400);

    let mut start = start_message("greedy", &tiny_box(), &tiny_cloud(), 1);
    start.candidates = Some(2000);
    start.scorer = Some("siamese".to_string());
    let e = client
        .create_session(proto::CreateSessionRequest { start: Some(start) })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(
        e.message().contains("siamese scorer") && e.message().contains("at most 1024"),
        "{}",
        e.message()
    );
    server.shutdown().await;
}

/// The whole adversarial suite beside a bystander of another tenant, on the server's default
/// (learned) tracker when the models are there: every answer is one its case allows, and the
/// bystander's frames keep flowing with the boxes a quiet server gives.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_adversarial_suite_gets_its_answers_and_spares_the_bystander() {
    use bevtrack::fleet::attack::{Scale, Target, measure};
    let _cores = alone().await;
    let keys = tempfile::tempdir().unwrap();
    let keys_file = keys.path().join("keys");
    std::fs::write(
        &keys_file,
        "attacker attacker-key-0123456789\nbystander bystander-key-0123456789\n",
    )
    .unwrap();
    let models = crate::learned_support::models_dir("the adversarial suite on the learned tracker");
    let base = match &models {
        Some(dir) => ServiceSettings {
            workers: Some(2),
            models: Some(dir.clone()),
            ..ServiceSettings::default()
        },
        None => test_settings(),
    };
    let settings = ServiceSettings {
        api_keys_file: Some(keys_file),
        ..base
    };
    let server = TestServer::start(settings).await;
    server.wait_ready().await;
    let target = |key: &str| {
        let url = format!("http://{}", server.grpc);
        let key = key.to_string();
        let http = server.http;
        let learned = models.is_some();
        async move {
            let fleet = bevtrack::fleet::Fleet::connect(
                &[url],
                bevtrack::fleet::Access::key(Some(key.clone())),
                Duration::from_secs(30),
            )
            .await
            .unwrap();
            Target {
                fleet,
                http,
                api_key: Some(key),
                learned,
            }
        }
    };
    let attacker = target("attacker-key-0123456789").await;
    let bystander = target("bystander-key-0123456789").await;
    let figures = measure(
        &tokio::runtime::Handle::current(),
        &attacker,
        &bystander,
        Scale::FULL,
        Duration::from_millis(50),
        20,
    )
    .await
    .unwrap();
    let names: Vec<&str> = figures.cases.iter().map(|c| c.name).collect();
    assert!(
        names.contains(&"another tenant's session by its id"),
        "{names:?}"
    );
    for case in &figures.cases {
        assert!(case.passed(), "{case:?}");
    }
    let abandoned = figures
        .cases
        .iter()
        .find(|c| c.name == "sessions created and abandoned")
        .unwrap();
    assert_eq!(
        abandoned.seen.get("OK"),
        Some(&256),
        "the tenant quota: {abandoned:?}"
    );
    for run in [&figures.idle, &figures.attacked, &figures.reference] {
        assert!(run.errors.is_empty(), "{:?}", run.errors);
    }
    assert!(
        figures.attacked.boxes.len() >= 20,
        "{:?}",
        figures.attacked.boxes.len()
    );
    assert!(
        figures.boxes_match(),
        "the bystander's boxes changed under attack"
    );
    server.shutdown().await;
}
