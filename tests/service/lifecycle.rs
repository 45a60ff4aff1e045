//! Server lifecycle and load behaviour, with a scriptable slow backend: readiness through
//! warm-up and drain, idle eviction, overload (queue and session limits), deadlines, batching
//! across sessions, and graceful shutdown.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use crate::support::*;
use bevtrack::server::ServiceSettings;
use bevtrack::server::proto;
use serde_json::json;
use tonic::Code;
use tonic_health::pb::health_check_response::ServingStatus;

const SERVING: i32 = ServingStatus::Serving as i32;
const NOT_SERVING: i32 = ServingStatus::NotServing as i32;

fn create(id: &str) -> proto::CreateSessionRequest {
    proto::CreateSessionRequest {
        start: Some(start_message(id, &tiny_box(), &tiny_cloud(), 1)),
    }
}

async fn readyz(server: &TestServer) -> (u16, String) {
    let r = reqwest::get(server.url("/readyz")).await.unwrap();
    (r.status().as_u16(), r.text().await.unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn readiness_waits_for_warm_up_and_turns_off_at_drain() {
    let _cores = alone().await;
    let backend = SlowBackend::new(Duration::ZERO, false);
    let gate = backend.gate();
    let settings = ServiceSettings {
        drain_delay_ms: 1_000,
        ..test_settings()
    };
    let mut server = TestServer::start_with(settings, Arc::new(backend)).await;
    let mut client = server.client().await;

    // Warm-up is blocked: alive, not ready, gRPC health NOT_SERVING on "" too.
    assert_eq!(
        reqwest::get(server.url("/livez")).await.unwrap().status(),
        200
    );
    assert_eq!(readyz(&server).await, (503, "warming up\n".to_string()));
    assert_eq!(server.health_status("").await, NOT_SERVING);
    assert_eq!(
        server.health_status("bevtrack.v1.Tracker").await,
        NOT_SERVING
    );
    let e = client.create_session(create("early")).await.unwrap_err();
    assert_eq!(e.code(), Code::Unavailable);

    open_gate(&gate);
    server.wait_ready().await;
    assert_eq!(server.health_status("").await, SERVING);
    assert_eq!(server.health_status("bevtrack.v1.Tracker").await, SERVING);
    client.create_session(create("s")).await.unwrap();

    // Drain: readiness and health go off first, while the listeners still answer.
    let started = Instant::now();
    server.signal_shutdown();
    let deadline = Instant::now() + Duration::from_millis(800);
    while readyz(&server).await.0 != 503 {
        assert!(Instant::now() < deadline, "readiness never went off");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(readyz(&server).await.1, "draining\n");
    assert_eq!(
        reqwest::get(server.url("/v2/health/ready"))
            .await
            .unwrap()
            .status(),
        503
    );
    assert_eq!(server.health_status("").await, NOT_SERVING);
    let e = client.create_session(create("late")).await.unwrap_err();
    assert_eq!(e.code(), Code::Unavailable);
    let e = client
        .track_frame(frame_unary("s", 1, &tiny_cloud()))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::Unavailable, "no new frames while draining");
    server.join().await.unwrap();
    assert!(
        started.elapsed() >= Duration::from_millis(1_000),
        "drain delay honoured"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_sessions_are_evicted_and_active_ones_kept() {
    let _cores = alone().await;
    let settings = ServiceSettings {
        session_idle_timeout_ms: 300,
        ..test_settings()
    };
    let server =
        TestServer::start_with(settings, Arc::new(SlowBackend::new(Duration::ZERO, true))).await;
    server.wait_ready().await;
    let mut client = server.client().await;
    client.create_session(create("idle")).await.unwrap();
    client.create_session(create("active")).await.unwrap();
    for seq in 1..=9 {
        tokio::time::sleep(Duration::from_millis(100)).await;
        client
            .track_frame(frame_unary("active", seq, &tiny_cloud()))
            .await
            .unwrap();
    }
    let get = |id: &str| proto::GetSessionRequest {
        session_id: id.into(),
    };
    assert_eq!(
        client.get_session(get("idle")).await.unwrap_err().code(),
        Code::NotFound
    );
    assert_eq!(
        client
            .get_session(get("active"))
            .await
            .unwrap()
            .into_inner()
            .last_seq,
        9
    );
    let text = server.metrics_text().await;
    assert_eq!(
        metric(&text, "bevtrack_sessions_evicted_total{reason=\"idle\"}"),
        1.0
    );
    assert_eq!(metric(&text, "bevtrack_sessions_active"), 1.0);
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn overload_is_refused_with_retry_after_and_recovers() {
    let _cores = alone().await;
    let settings = ServiceSettings {
        workers: Some(1),
        max_batch_size: 1,
        max_queue_size: 1,
        max_sessions: 6,
        ..test_settings()
    };
    let server = TestServer::start_with(
        settings,
        Arc::new(SlowBackend::new(Duration::from_millis(300), true)),
    )
    .await;
    server.wait_ready().await;
    let client = server.client().await;
    let ids: Vec<String> = (0..5).map(|i| format!("s{i}")).collect();
    for id in &ids {
        client.clone().create_session(create(id)).await.unwrap();
    }
    // One frame steps, one waits in the one-slot queue, the rest are refused at once (the
    // server admits a full queue plus one batch per worker).
    let calls = ids.iter().map(|id| {
        let mut c = client.clone();
        let request = frame_unary(id, 1, &tiny_cloud());
        async move { c.track_frame(request).await }
    });
    let results = futures_util::future::join_all(calls).await;
    let refused: Vec<_> = results.iter().filter_map(|r| r.as_ref().err()).collect();
    let ok = results.iter().filter(|r| r.is_ok()).count();
    assert!(
        ok >= 1 && refused.len() >= 3,
        "ok {ok}, refused {}",
        refused.len()
    );
    for status in &refused {
        assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
        // Refused at admission, or (when a frame is answered in between) by the full queue.
        let m = status.message();
        assert!(
            m.contains("2 frames in flight") || m.contains("queue is full"),
            "{m}"
        );
        assert_eq!(status.metadata().get("retry-after").unwrap(), "1");
    }

    // The same over HTTP: 429 with Retry-After. Each session gets its next seq.
    let http = reqwest::Client::new();
    let posts = ids.iter().zip(&results).map(|(id, r)| {
        let seq = if r.is_ok() { 2 } else { 1 };
        http.post(server.url(&format!("/v1/sessions/{id}/frames")))
            .json(&json!({"seq": seq, "points": [[10.0, 0.0, -0.9]]}))
            .send()
    });
    let responses = futures_util::future::join_all(posts).await;
    let too_many: Vec<_> = responses
        .iter()
        .map(|r| r.as_ref().unwrap())
        .filter(|r| r.status() == 429)
        .collect();
    assert!(too_many.len() >= 3, "{} of 5 refused", too_many.len());
    assert!(too_many.iter().all(|r| r.headers()["retry-after"] == "1"));

    // Once the load is gone every session takes its next frame: refused frames left the
    // session state untouched.
    for id in &ids {
        let mut c = client.clone();
        let info = c
            .get_session(proto::GetSessionRequest {
                session_id: id.clone(),
            })
            .await
            .unwrap()
            .into_inner();
        let next = info.last_seq + 1;
        let r = c.track_frame(frame_unary(id, next, &tiny_cloud())).await;
        assert_eq!(r.unwrap().into_inner().seq, next, "{id}");
    }

    // Session capacity: the sixth is fine, the seventh is refused.
    client.clone().create_session(create("s5")).await.unwrap();
    let e = client
        .clone()
        .create_session(create("s6"))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted);
    assert!(
        e.message().contains("maximum of 6 sessions"),
        "{}",
        e.message()
    );
    let r = http
        .post(server.url("/v1/sessions"))
        .json(&json!({
            "session_id": "s7",
            "init_box": {"x": 10.0, "y": 0.0, "z": -0.9, "l": 4.0, "w": 1.7, "h": 1.5, "yaw": 0.0},
            "init_points": [[10.0, 0.0, -0.9]],
        }))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 429);
    let text = server.metrics_text().await;
    assert!(metric(&text, "bevtrack_frames_total{outcome=\"overloaded\"}") >= 6.0);
    assert_eq!(metric(&text, "bevtrack_sessions_rejected_total"), 2.0);
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stale_frames_and_client_deadlines_give_deadline_exceeded() {
    let _cores = alone().await;
    let settings = ServiceSettings {
        workers: Some(1),
        max_batch_size: 1,
        frame_timeout_ms: 150,
        ..test_settings()
    };
    let server = TestServer::start_with(
        settings,
        Arc::new(SlowBackend::new(Duration::from_millis(400), true)),
    )
    .await;
    server.wait_ready().await;
    let client = server.client().await;
    for id in ["a", "b", "c"] {
        client.clone().create_session(create(id)).await.unwrap();
    }
    let mut ca = client.clone();
    let first =
        tokio::spawn(async move { ca.track_frame(frame_unary("a", 1, &tiny_cloud())).await });
    tokio::time::sleep(Duration::from_millis(50)).await;
    // Queued behind a's 400 ms step with a 150 ms frame timeout: dropped, not stepped.
    let e = client
        .clone()
        .track_frame(frame_unary("b", 1, &tiny_cloud()))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::DeadlineExceeded, "{e:?}");
    assert!(e.message().contains("past its deadline"), "{}", e.message());
    assert!(first.await.unwrap().is_ok());
    // b's state is unchanged: seq 1 is still the next frame.
    let r = client
        .clone()
        .track_frame(frame_unary("b", 1, &tiny_cloud()))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.seq, 1);

    // A client deadline shorter than the step. (The header alone: tonic's client would
    // enforce `set_timeout` itself and report CANCELLED before the server answers.)
    let mut request = tonic::Request::new(frame_unary("c", 1, &tiny_cloud()));
    request
        .metadata_mut()
        .insert("grpc-timeout", "100m".parse().unwrap());
    let started = Instant::now();
    let e = client.clone().track_frame(request).await.unwrap_err();
    assert_eq!(e.code(), Code::DeadlineExceeded, "{e:?}");
    assert!(started.elapsed() < Duration::from_millis(350));
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_of_different_sessions_share_batches_but_one_session_never_twice() {
    let _cores = alone().await;
    let settings = ServiceSettings {
        workers: Some(1),
        max_batch_size: 8,
        ..test_settings()
    };
    let backend = SlowBackend::new(Duration::from_millis(40), true);
    let max_batch = backend.max_batch_seen.clone();
    let duplicates = backend.duplicate_batches.clone();
    let server = TestServer::start_with(settings, Arc::new(backend)).await;
    server.wait_ready().await;
    let client = server.client().await;
    let mut tasks = Vec::new();
    for n in 0..8 {
        let mut client = client.clone();
        tasks.push(tokio::spawn(async move {
            let mut stream = TrackStream::open(&mut client).await;
            let start = tiny_box();
            stream
                .ok(start_request(start_message(
                    &format!("b{n}"),
                    &start,
                    &tiny_cloud(),
                    1,
                )))
                .await;
            let mut batch_sizes = Vec::new();
            for seq in 1..=5u64 {
                let r = stream.ok(frame_request(seq, &tiny_cloud())).await;
                // The fake moves each session's own box 0.5 m per applied frame.
                let x = r.r#box.unwrap().x;
                assert!(
                    (x - (start.x + 0.5 * seq as f64)).abs() < 1e-9,
                    "b{n} seq {seq}: x {x}"
                );
                batch_sizes.push(r.batch_size);
            }
            batch_sizes
        }));
    }
    let mut largest = 0;
    for t in tasks {
        largest = largest.max(*t.await.unwrap().iter().max().unwrap());
    }
    assert!(
        largest > 1,
        "frames of concurrent sessions were never batched"
    );
    assert!(max_batch.load(Ordering::SeqCst) > 1);
    assert_eq!(
        duplicates.load(Ordering::SeqCst),
        0,
        "two frames of one session in a batch"
    );
    let text = server.metrics_text().await;
    let frames = metric(&text, "bevtrack_inference_count_total");
    let batches = metric(&text, "bevtrack_execution_count_total");
    assert!(frames / batches > 1.0, "mean batch {frames}/{batches}");
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn drain_finishes_in_flight_frames_then_ends_streams_unavailable() {
    let _cores = alone().await;
    let settings = ServiceSettings {
        workers: Some(1),
        ..test_settings()
    };
    let mut server = TestServer::start_with(
        settings,
        Arc::new(SlowBackend::new(Duration::from_millis(500), true)),
    )
    .await;
    server.wait_ready().await;
    let mut client = server.client().await;
    let mut busy = TrackStream::open(&mut client).await;
    busy.ok(start_request(start_message(
        "busy",
        &tiny_box(),
        &tiny_cloud(),
        1,
    )))
    .await;
    let mut idle = TrackStream::open(&mut client).await;
    idle.ok(start_request(start_message(
        "idle",
        &tiny_box(),
        &tiny_cloud(),
        1,
    )))
    .await;
    busy.tx.send(frame_request(1, &tiny_cloud())).await.unwrap();
    tokio::time::sleep(Duration::from_millis(100)).await;

    let started = Instant::now();
    server.signal_shutdown();
    // The in-flight frame is answered...
    let r = busy.rx.message().await.unwrap().unwrap();
    assert_eq!(r.seq, 1);
    assert!(r.error.is_none());
    // ... then both streams end UNAVAILABLE.
    let e = busy.rx.message().await.unwrap_err();
    assert_eq!(e.code(), Code::Unavailable);
    assert!(e.message().contains("draining"), "{}", e.message());
    assert_eq!(
        idle.rx.message().await.unwrap_err().code(),
        Code::Unavailable
    );
    server.join().await.unwrap();
    assert!(
        started.elapsed() < Duration::from_secs(3),
        "{:?}",
        started.elapsed()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_never_outlasts_the_grace_period() {
    let _cores = alone().await;
    let settings = ServiceSettings {
        workers: Some(1),
        shutdown_grace_ms: 600,
        ..test_settings()
    };
    let mut server = TestServer::start_with(
        settings,
        Arc::new(SlowBackend::new(Duration::from_secs(4), true)),
    )
    .await;
    server.wait_ready().await;
    let mut client = server.client().await;
    client.create_session(create("stuck")).await.unwrap();
    let mut c = client.clone();
    let stuck =
        tokio::spawn(async move { c.track_frame(frame_unary("stuck", 1, &tiny_cloud())).await });
    tokio::time::sleep(Duration::from_millis(100)).await;
    let started = Instant::now();
    server.signal_shutdown();
    server.join().await.unwrap();
    let took = started.elapsed();
    assert!(
        took < Duration::from_millis(1_500),
        "shutdown took {took:?}"
    );
    assert!(
        took >= Duration::from_millis(500),
        "shutdown did not wait for the frame: {took:?}"
    );
    // (In this test process the runtime lives on, so the stuck call is not awaited; in
    // `bevtrack serve` the process exits here.)
    stuck.abort();
}
