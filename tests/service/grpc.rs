//! The gRPC API end to end against a real server on port 0: streaming and unary tracking with
//! the baseline tracker (results equal the in-process tracker's), 32 concurrent sessions, bad
//! input, large frames, reflection, API-key auth.

use crate::support::*;
use bevtrack::config::Config;
use bevtrack::geometry::{Box3, PointCloud, iou3d};
use bevtrack::server::ServiceSettings;
use bevtrack::server::proto::{self, track_request};
use bevtrack::tracker::{Aggregation, SearchKind, SingleObjectTracker, TrackerOptions};
use tonic::Code;

/// The boxes the in-process tracker (the service's default options) predicts for `seq`.
fn in_process_track(boxes: &[Box3], frames: &[PointCloud], seed: u64) -> Vec<Box3> {
    let cfg = Config::load(None).unwrap().tracker;
    let options = TrackerOptions {
        search: SearchKind::Kalman,
        candidates: 147,
        aggregation: Aggregation::All,
        scorer: bevtrack::tracker::ScorerKind::Chamfer,
    };
    let mut t = SingleObjectTracker::new(&cfg, &options).unwrap();
    t.start(&boxes[0], &frames[0], seed);
    frames[1..]
        .iter()
        .map(|f| t.step(f, None).unwrap().pred)
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streaming_tracks_a_moving_car_exactly_like_the_in_process_tracker() {
    let _cores = shared().await;
    let server = TestServer::start(test_settings()).await;
    server.wait_ready().await;
    let seq = car_sequence(7);
    let expected = in_process_track(&seq.boxes, &seq.frames, 7);

    let mut client = server.client().await;
    let mut stream = TrackStream::open(&mut client).await;
    let start = stream
        .ok(start_request(start_message(
            "",
            &seq.boxes[0],
            &seq.frames[0],
            7,
        )))
        .await;
    assert_eq!(start.seq, 0);
    assert!(!start.session_id.is_empty(), "the server issues an id");
    assert_eq!(from_proto_box(start.r#box.as_ref().unwrap()), seq.boxes[0]);

    let mut iou = 0.0;
    for (i, frame) in seq.frames.iter().enumerate().skip(1) {
        let r = stream.ok(frame_request(i as u64, frame)).await;
        assert_eq!(r.seq, i as u64);
        assert_eq!(r.timestamp_us, i as i64 * 100_000);
        assert_eq!(r.session_id, start.session_id);
        let pred = from_proto_box(r.r#box.as_ref().unwrap());
        assert_eq!(
            pred,
            expected[i - 1],
            "frame {i}: served result differs from in-process"
        );
        let timing = r.timing.unwrap();
        assert!(timing.total_us >= timing.inference_us && timing.inference_us > 0);
        assert!(r.batch_size >= 1);
        iou += iou3d(&pred, &seq.boxes[i]);
    }
    let mean_iou = iou / (seq.frames.len() - 1) as f64;
    assert!(mean_iou > 0.7, "mean IoU {mean_iou:.3}: the car was lost");
    // A client that waits for each answer has nothing read ahead of it.
    let read_ahead = metric(
        &server.metrics_text().await,
        "bevtrack_frames_read_ahead_total",
    );
    assert_eq!(read_ahead, 0.0);

    // `end` closes the stream and the session.
    stream
        .tx
        .send(proto::TrackRequest {
            kind: Some(track_request::Kind::End(proto::End {})),
        })
        .await
        .unwrap();
    assert!(stream.rx.message().await.unwrap().is_none());
    let gone = client
        .get_session(proto::GetSessionRequest {
            session_id: start.session_id.clone(),
        })
        .await
        .unwrap_err();
    assert_eq!(gone.code(), Code::NotFound);
    server.shutdown().await;
}

/// A client may send frames before the last is answered: the server reads and decodes the next
/// while one steps, answers each in the order sent, and a refused frame refuses those sent
/// after it (out of order) without losing the session.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_that_sends_ahead_is_answered_in_order_like_one_at_a_time() {
    let _cores = shared().await;
    let server = TestServer::start(test_settings()).await;
    server.wait_ready().await;
    let seq = car_sequence(11);
    let expected = in_process_track(&seq.boxes, &seq.frames, 11);
    let mut client = server.client().await;
    let mut stream = TrackStream::open(&mut client).await;
    let start = start_message("ahead", &seq.boxes[0], &seq.frames[0], 11);
    stream.ok(start_request(start)).await;

    // Frames 1..=5 all at once (more than the two a session may have in flight: the server
    // reads on as places free up), then frame 6 with a NaN, then 7 and 8.
    let mut nan = seq.frames[6].clone();
    nan.points[3][1] = f32::NAN;
    let sent: Vec<proto::TrackRequest> = (1..=5)
        .map(|i| frame_request(i, &seq.frames[i as usize]))
        .chain([frame_request(6, &nan)])
        .chain((7..=8).map(|i| frame_request(i, &seq.frames[i as usize])))
        .collect();
    let tx = stream.tx.clone();
    let writer = tokio::spawn(async move {
        for request in sent {
            tx.send(request).await.expect("stream open");
        }
    });
    for i in 1..=5u64 {
        let r = stream.rx.message().await.unwrap().expect("an answer");
        assert!(r.error.is_none(), "frame {i}: {:?}", r.error);
        assert_eq!(r.seq, i);
        let pred = from_proto_box(r.r#box.as_ref().unwrap());
        assert_eq!(pred, expected[i as usize - 1], "frame {i}");
    }
    let refused = stream.rx.message().await.unwrap().expect("an answer");
    let e = refused.error.expect("the NaN frame is refused in band");
    assert_eq!(e.code, Code::InvalidArgument as i32);
    assert!(e.message.contains("non-finite y"), "{}", e.message);
    for i in 7..=8u64 {
        let r = stream.rx.message().await.unwrap().expect("an answer");
        let e = r
            .error
            .expect("a frame after the refused one is out of order");
        assert_eq!(e.code, Code::FailedPrecondition as i32, "frame {i}");
        assert!(e.message.contains("expects 6"), "{}", e.message);
    }
    writer.await.unwrap();
    let read_ahead = metric(
        &server.metrics_text().await,
        "bevtrack_frames_read_ahead_total",
    );
    assert!(read_ahead >= 1.0, "no frame was read ahead: {read_ahead}");
    // The session is as it was after frame 5: the rest goes on from 6.
    for i in 6..seq.frames.len() {
        let r = stream.ok(frame_request(i as u64, &seq.frames[i])).await;
        assert_eq!(from_proto_box(r.r#box.as_ref().unwrap()), expected[i - 1]);
    }
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unary_api_orders_frames_replays_duplicates_and_closes() {
    let _cores = shared().await;
    let server = TestServer::start(test_settings()).await;
    server.wait_ready().await;
    let mut client = server.client().await;
    let seq = car_sequence(3);
    let mut start = start_message("car-a", &seq.boxes[0], &seq.frames[0], 3);
    start.top_k = 2;
    let info = client
        .create_session(proto::CreateSessionRequest {
            start: Some(start.clone()),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(info.session_id, "car-a");
    assert_eq!((info.last_seq, info.frames, info.seed), (0, 0, 3));
    assert_eq!(info.object_class, "Car");

    let dup = client
        .create_session(proto::CreateSessionRequest { start: Some(start) })
        .await
        .unwrap_err();
    assert_eq!(dup.code(), Code::AlreadyExists);

    let r1 = client
        .track_frame(frame_unary("car-a", 1, &seq.frames[1]))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r1.candidates.len(), 2, "session top_k");
    assert!(
        r1.candidates[0].score >= r1.candidates[1].score,
        "best first"
    );
    assert_eq!(
        r1.candidates[0].score, r1.score,
        "the chosen box is the best candidate"
    );
    let r2 = client
        .track_frame(frame_unary("car-a", 2, &seq.frames[2]))
        .await
        .unwrap()
        .into_inner();
    // A resent seq replays the last response without stepping again.
    let again = client
        .track_frame(frame_unary("car-a", 2, &seq.frames[2]))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(again, r2);
    for bad_seq in [1, 4] {
        let e = client
            .track_frame(frame_unary("car-a", bad_seq, &seq.frames[3]))
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::FailedPrecondition, "seq {bad_seq}");
        assert!(e.message().contains("expects 3"), "{}", e.message());
    }
    let mut more = frame_unary("car-a", 3, &seq.frames[3]);
    more.top_k = Some(5);
    let r3 = client.track_frame(more).await.unwrap().into_inner();
    assert_eq!(r3.candidates.len(), 5, "per-frame top_k override");

    let info = client
        .get_session(proto::GetSessionRequest {
            session_id: "car-a".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!((info.last_seq, info.frames), (3, 3));
    assert_eq!(info.last_box, r3.r#box);

    let list = client
        .list_sessions(proto::ListSessionsRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(list.sessions.len(), 1);
    client
        .close_session(proto::CloseSessionRequest {
            session_id: "car-a".into(),
        })
        .await
        .unwrap();
    let e = client
        .track_frame(frame_unary("car-a", 4, &seq.frames[4]))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    assert!(e.message().contains("car-a"), "{}", e.message());
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn thirty_two_concurrent_streams_are_tracked_independently() {
    let _cores = shared().await;
    let server = TestServer::start(test_settings()).await;
    server.wait_ready().await;
    let seq = std::sync::Arc::new({
        let mut s = car_sequence(11);
        s.frames.truncate(5);
        s.boxes.truncate(5);
        s
    });
    let expected = in_process_track(&seq.boxes, &seq.frames, 11);
    let client = server.client().await;
    let mut tasks = Vec::new();
    for n in 0..32 {
        let mut client = client.clone();
        let seq = seq.clone();
        tasks.push(tokio::spawn(async move {
            let mut stream = TrackStream::open(&mut client).await;
            let id = format!("car-{n:02}");
            stream
                .ok(start_request(start_message(
                    &id,
                    &seq.boxes[0],
                    &seq.frames[0],
                    11,
                )))
                .await;
            let mut preds = Vec::new();
            for (i, f) in seq.frames.iter().enumerate().skip(1) {
                let r = stream.ok(frame_request(i as u64, f)).await;
                assert_eq!((r.seq, r.session_id.as_str()), (i as u64, id.as_str()));
                preds.push(from_proto_box(r.r#box.as_ref().unwrap()));
            }
            preds
        }));
    }
    for t in tasks {
        // Same data and seed in every session: batching must not mix their states.
        assert_eq!(t.await.unwrap(), expected);
    }
    let text = server.metrics_text().await;
    assert_eq!(metric(&text, "bevtrack_sessions_started_total"), 32.0);
    // A warm-up frame per worker (2) + 32 × 4.
    assert_eq!(metric(&text, "bevtrack_inference_count_total"), 2.0 + 128.0);
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_is_rejected_in_band_and_the_session_keeps_working() {
    let _cores = shared().await;
    let settings = ServiceSettings {
        max_points_per_frame: 5_000,
        ..test_settings()
    };
    let server = TestServer::start(settings).await;
    server.wait_ready().await;
    let mut client = server.client().await;
    let seq = car_sequence(5);

    // The first message must be a start.
    let mut s = TrackStream::open(&mut client).await;
    let e = s.call(frame_request(1, &seq.frames[1])).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("must be `start`"), "{}", e.message());

    // Bad starts end the stream with INVALID_ARGUMENT naming the field.
    let bad_starts = [
        (
            {
                let mut m = start_message("", &seq.boxes[0], &seq.frames[0], 1);
                m.init_box.as_mut().unwrap().l = 0.0;
                m
            },
            "init_box.l = 0 m is outside",
        ),
        (
            {
                let mut m = start_message("", &seq.boxes[0], &seq.frames[0], 1);
                m.init_box.as_mut().unwrap().w = 1.0e5;
                m
            },
            "start.init_box.w = 100000 m is outside [0.01, 30] m",
        ),
        (
            {
                let mut m = start_message("", &seq.boxes[0], &seq.frames[0], 1);
                m.init_box.as_mut().unwrap().z = -1.0e30;
                m
            },
            "start.init_box.z",
        ),
        (
            {
                let mut m = start_message("", &seq.boxes[0], &seq.frames[0], 1);
                m.top_k = 4_000_000_000;
                m
            },
            "start.top_k must be 0 to 4096",
        ),
        (
            {
                let mut m = start_message("", &seq.boxes[0], &seq.frames[0], 1);
                m.init_box = None;
                m
            },
            "init_box is missing",
        ),
        (
            {
                let mut m = start_message("", &seq.boxes[0], &seq.frames[0], 1);
                m.object_class = "Spaceship".into();
                m
            },
            "not a KITTI class",
        ),
        (
            {
                let mut m = start_message("bad id", &seq.boxes[0], &seq.frames[0], 1);
                m.object_class.clear();
                m
            },
            "session_id",
        ),
    ];
    for (start, needle) in bad_starts {
        let mut s = TrackStream::open(&mut client).await;
        let e = s.call(start_request(start)).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument);
        assert!(e.message().contains(needle), "{needle}: {}", e.message());
    }

    let mut s = TrackStream::open(&mut client).await;
    let start = s
        .ok(start_request(start_message(
            "car-b",
            &seq.boxes[0],
            &seq.frames[0],
            5,
        )))
        .await;
    assert_eq!(start.session_id, "car-b");
    let good = packed(&seq.frames[1], 4);
    let mut nan = seq.frames[1].clone();
    nan.points[7][2] = f32::NAN;
    let bad_frames: Vec<(proto::PointCloud, &str)> = vec![
        (packed(&nan, 4), "point 7 has a non-finite z"),
        (
            proto::PointCloud {
                num_points: good.num_points + 1,
                ..good.clone()
            },
            "num_points × point_dim × 4",
        ),
        (
            proto::PointCloud {
                point_dim: 5,
                ..good.clone()
            },
            "point_dim must be 3",
        ),
        (
            proto::PointCloud {
                data: Default::default(),
                num_points: 0,
                point_dim: 4,
            },
            "empty",
        ),
        (
            packed(
                &PointCloud {
                    points: vec![[1.0, 1.0, 1.0, 0.0]; 5_001],
                },
                3,
            ),
            "limit of 5000",
        ),
    ];
    for (points, needle) in bad_frames {
        let r = s
            .call(proto::TrackRequest {
                kind: Some(track_request::Kind::Frame(proto::Frame {
                    seq: 1,
                    timestamp_us: 0,
                    points: Some(points),
                    ..Default::default()
                })),
            })
            .await
            .unwrap()
            .unwrap();
        let err = r.error.expect("in-band error");
        assert_eq!(err.code, Code::InvalidArgument as i32, "{needle}");
        assert!(err.message.contains(needle), "{needle}: {}", err.message);
        assert!(r.r#box.is_none());
    }
    // A gap is in-band FAILED_PRECONDITION.
    let r = s
        .call(frame_request(3, &seq.frames[1]))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(r.error.unwrap().code, Code::FailedPrecondition as i32);
    // ... and the session still tracks.
    let r = s.ok(frame_request(1, &seq.frames[1])).await;
    assert_eq!(r.seq, 1);
    let r = s.ok(frame_request(2, &seq.frames[2])).await;
    assert_eq!(r.seq, 2);

    let unknown = client
        .track_frame(frame_unary("nobody", 1, &seq.frames[1]))
        .await
        .unwrap_err();
    assert_eq!(unknown.code(), Code::NotFound);
    let missing = client
        .track_frame(proto::TrackFrameRequest {
            session_id: "car-b".into(),
            frame: None,
            top_k: None,
        })
        .await
        .unwrap_err();
    assert_eq!(missing.code(), Code::InvalidArgument);
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_above_tonics_4_mib_default_are_accepted() {
    let _cores = shared().await;
    let settings = ServiceSettings {
        max_points_per_frame: 400_000,
        ..test_settings()
    };
    let server = TestServer::start(settings).await;
    server.wait_ready().await;
    let mut client = server.client().await;
    let seq = car_sequence(9);
    client
        .create_session(proto::CreateSessionRequest {
            start: Some(start_message("big", &seq.boxes[0], &seq.frames[0], 9)),
        })
        .await
        .unwrap();
    // 300k points × 4 × 4 bytes = 4.8 MB, beyond tonic's 4 MiB decode default.
    let mut big = seq.frames[1].clone();
    let far = [80.0f32, 80.0, 0.0, 0.0];
    big.points.resize(300_000, far);
    let request = frame_unary("big", 1, &big);
    assert!(
        request
            .frame
            .as_ref()
            .unwrap()
            .points
            .as_ref()
            .unwrap()
            .data
            .len()
            > 4 * 1024 * 1024
    );
    let r = client.track_frame(request).await.unwrap().into_inner();
    assert_eq!(r.seq, 1);
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reflection_lists_the_services() {
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;

    let _cores = shared().await;
    let server = TestServer::start(test_settings()).await;
    let mut client = ServerReflectionClient::new(server.channel().await);
    let request = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut responses = client
        .server_reflection_info(tokio_stream::iter([request]))
        .await
        .unwrap()
        .into_inner();
    let response = responses.message().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(list)) = response.message_response else {
        panic!("unexpected reflection response {response:?}");
    };
    let names: Vec<_> = list.service.iter().map(|s| s.name.as_str()).collect();
    assert!(names.contains(&"bevtrack.v1.Tracker"), "{names:?}");
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn api_key_guards_the_data_plane_only() {
    let _cores = shared().await;
    let settings = ServiceSettings {
        api_key: Some("s3cret".into()),
        ..test_settings()
    };
    let server = TestServer::start(settings).await;
    server.wait_ready().await;
    let mut client = server.client().await;
    let list = || tonic::Request::new(proto::ListSessionsRequest {});
    assert_eq!(
        client.list_sessions(list()).await.unwrap_err().code(),
        Code::Unauthenticated
    );
    let mut wrong = list();
    wrong
        .metadata_mut()
        .insert("authorization", "Bearer nope".parse().unwrap());
    assert_eq!(
        client.list_sessions(wrong).await.unwrap_err().code(),
        Code::Unauthenticated
    );
    let mut right = list();
    right
        .metadata_mut()
        .insert("authorization", "Bearer s3cret".parse().unwrap());
    assert!(client.list_sessions(right).await.is_ok());

    // A Track stream with a wrong key is refused after its start has gone out, so the client
    // reads the refusal instead of failing its own write (the Python client's INTERNAL).
    for _ in 0..20 {
        let (tx, rx) = tokio::sync::mpsc::channel(1);
        let mut stream = tonic::Request::new(tokio_stream::wrappers::ReceiverStream::new(rx));
        stream
            .metadata_mut()
            .insert("authorization", "Bearer nope".parse().unwrap());
        let start = start_message("refused", &tiny_box(), &tiny_cloud(), 1);
        tx.send(start_request(start)).await.unwrap();
        let mut responses = client.track(stream).await.unwrap().into_inner();
        let refused = responses.message().await.unwrap_err();
        assert_eq!(refused.code(), Code::Unauthenticated, "{refused:?}");
        assert!(refused.message().contains("API key"), "{refused:?}");
    }

    // gRPC health stays open.
    assert_eq!(
        server.health_status("").await,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );

    let http = reqwest::Client::new();
    let denied = http.get(server.url("/v1/sessions")).send().await.unwrap();
    assert_eq!(denied.status(), 401);
    let allowed = http
        .get(server.url("/v1/sessions"))
        .bearer_auth("s3cret")
        .send()
        .await
        .unwrap();
    assert_eq!(allowed.status(), 200);
    for open in ["/metrics", "/readyz", "/livez", "/v1/models"] {
        assert_eq!(
            http.get(server.url(open)).send().await.unwrap().status(),
            200,
            "{open}"
        );
    }
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_resumes_an_existing_session_where_it_stopped() {
    let _cores = shared().await;
    let server = TestServer::start(test_settings()).await;
    server.wait_ready().await;
    let mut client = server.client().await;
    let seq = car_sequence(4);
    let expected = in_process_track(&seq.boxes[..4], &seq.frames[..4], 4);
    client
        .create_session(proto::CreateSessionRequest {
            start: Some(start_message("resumable", &seq.boxes[0], &seq.frames[0], 4)),
        })
        .await
        .unwrap();
    let first = client
        .track_frame(frame_unary("resumable", 1, &seq.frames[1]))
        .await
        .unwrap()
        .into_inner();

    let resume = |id: &str| proto::Start {
        session_id: id.to_string(),
        resume: true,
        ..Default::default()
    };
    let mut stream = TrackStream::open(&mut client).await;
    let resumed = stream.ok(start_request(resume("resumable"))).await;
    assert_eq!(
        resumed, first,
        "a resumed stream starts from the last applied frame"
    );
    for i in 2..4 {
        let r = stream.ok(frame_request(i as u64, &seq.frames[i])).await;
        assert_eq!(from_proto_box(r.r#box.as_ref().unwrap()), expected[i - 1]);
    }

    let mut other = TrackStream::open(&mut client).await;
    let e = other
        .call(start_request(resume("never-created")))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    server.shutdown().await;
}

/// Prints the 1-session serving overhead (gRPC stream vs in-process step on the same frames).
/// A measurement, not a check: run with `cargo test --release --test service --
/// measure_one_session_overhead --ignored --nocapture`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore]
async fn measure_one_session_overhead() {
    let _cores = alone().await;
    let server = TestServer::start(test_settings()).await;
    server.wait_ready().await;
    let spec = bevtrack::tracker::synthetic::SceneSpec {
        frames: 40,
        yaw_rate_deg: 0.0,
        ..Default::default()
    };
    let seq = bevtrack::tracker::synthetic::moving_object_sequence(&spec, 1);
    let started = std::time::Instant::now();
    let expected = in_process_track(&seq.boxes, &seq.frames, 1);
    let in_process = started.elapsed();
    let mut client = server.client().await;
    let mut stream = TrackStream::open(&mut client).await;
    stream
        .ok(start_request(start_message(
            "",
            &seq.boxes[0],
            &seq.frames[0],
            1,
        )))
        .await;
    let requests: Vec<_> = (1..seq.frames.len())
        .map(|i| frame_request(i as u64, &seq.frames[i]))
        .collect();
    let started = std::time::Instant::now();
    for (i, r) in requests.into_iter().enumerate() {
        let r = stream.ok(r).await;
        assert_eq!(from_proto_box(r.r#box.as_ref().unwrap()), expected[i]);
    }
    let served = started.elapsed();
    let n = (seq.frames.len() - 1) as f64;
    println!(
        "per frame: in-process {:.2} ms, served {:.2} ms, overhead {:.1} %",
        in_process.as_secs_f64() * 1e3 / n,
        served.as_secs_f64() * 1e3 / n,
        100.0 * (served.as_secs_f64() / in_process.as_secs_f64() - 1.0)
    );
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_half_close_ends_the_stream_and_closes_the_session() {
    let _cores = shared().await;
    let server = TestServer::start(test_settings()).await;
    server.wait_ready().await;
    let mut client = server.client().await;
    let mut stream = TrackStream::open(&mut client).await;
    stream
        .ok(start_request(start_message(
            "finished",
            &tiny_box(),
            &tiny_cloud(),
            1,
        )))
        .await;
    stream.ok(frame_request(1, &tiny_cloud())).await;
    // The request side ends: the client says it is done.
    let TrackStream { tx, mut rx } = stream;
    drop(tx);
    assert!(
        rx.message().await.unwrap().is_none(),
        "the stream ends cleanly"
    );
    let e = client
        .get_session(proto::GetSessionRequest {
            session_id: "finished".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    server.shutdown().await;
}
