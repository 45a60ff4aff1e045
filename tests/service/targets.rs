//! Multi-target sessions against a real server on port 0: every target of a session is tracked
//! exactly as its own single-target session would be (gRPC and REST), targets join and leave
//! mid-stream, refused changes and a failing target stay on their own line, and the limits.

use std::sync::Arc;

use crate::support::*;
use bevtrack::geometry::{Box3, PointCloud};
use bevtrack::server::ServiceSettings;
use bevtrack::server::http::{JsonSession, JsonTrackResponse};
use bevtrack::server::proto::{self, track_request};
use serde_json::{Value, json};
use tonic::Code;

/// Two cars driving side by side, 15 m apart, in one stream of frames.
struct TwoCars {
    frames: Vec<PointCloud>,
    a: Vec<Box3>,
    b: Vec<Box3>,
}

fn two_cars() -> TwoCars {
    let (a, b) = (car_sequence(7), car_sequence(11));
    let shift = |b: &Box3| Box3::new([b.x, b.y + 15.0, b.z], [b.l, b.w, b.h], b.yaw);
    let frames = a
        .frames
        .iter()
        .zip(&b.frames)
        .map(|(fa, fb)| {
            let mut points = fa.points.clone();
            points.extend(fb.points.iter().map(|p| [p[0], p[1] + 15.0, p[2], p[3]]));
            PointCloud { points }
        })
        .collect();
    TwoCars {
        frames,
        a: a.boxes,
        b: b.boxes.iter().map(shift).collect(),
    }
}

pub(crate) fn target(id: &str, b: &Box3, seed: u64) -> proto::Target {
    proto::Target {
        target_id: id.to_string(),
        object_class: "Car".to_string(),
        init_box: Some(proto_box(b)),
        seed: Some(seed),
        ..Default::default()
    }
}

pub(crate) fn multi_start(
    id: &str,
    cloud: &PointCloud,
    targets: Vec<proto::Target>,
) -> proto::Start {
    proto::Start {
        session_id: id.to_string(),
        init_points: Some(packed(cloud, 4)),
        targets,
        ..Default::default()
    }
}

pub(crate) fn frame_with(
    seq: u64,
    cloud: &PointCloud,
    add: Vec<proto::Target>,
    drop: &[&str],
) -> proto::TrackRequest {
    proto::TrackRequest {
        kind: Some(track_request::Kind::Frame(proto::Frame {
            seq,
            timestamp_us: seq as i64 * 100_000,
            points: Some(packed(cloud, 4)),
            add_targets: add,
            drop_targets: drop.iter().map(|d| d.to_string()).collect(),
            ..Default::default()
        })),
    }
}

/// The boxes a single-target session of this server predicts for `frames` from `init` (the
/// box in `frames[0]`), one per later frame.
async fn solo_boxes(
    server: &TestServer,
    init: &Box3,
    frames: &[PointCloud],
    seed: u64,
) -> Vec<Box3> {
    let mut client = server.client().await;
    let mut stream = TrackStream::open(&mut client).await;
    stream
        .ok(start_request(start_message("", init, &frames[0], seed)))
        .await;
    let mut boxes = Vec::new();
    for (i, frame) in frames.iter().enumerate().skip(1) {
        let r = stream.ok(frame_request(i as u64, frame)).await;
        boxes.push(from_proto_box(r.r#box.as_ref().unwrap()));
    }
    boxes
}

pub(crate) fn line<'a>(r: &'a proto::TrackResponse, id: &str) -> Option<&'a proto::TargetResult> {
    r.targets.iter().find(|t| t.target_id == id)
}

pub(crate) fn line_box(r: &proto::TrackResponse, id: &str) -> Box3 {
    let l = line(r, id).unwrap_or_else(|| panic!("seq {}: no line for {id}", r.seq));
    assert!(l.error.is_none(), "seq {}: {id}: {:?}", r.seq, l.error);
    from_proto_box(l.r#box.as_ref().unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_target_tracks_exactly_like_its_own_session_as_targets_join_and_leave() {
    let _cores = shared().await;
    let server = TestServer::start(test_settings()).await;
    server.wait_ready().await;
    let scene = two_cars();
    let n = scene.frames.len();
    let solo_a = solo_boxes(&server, &scene.a[0], &scene.frames, 5).await;
    let solo_b = solo_boxes(&server, &scene.b[0], &scene.frames, 7).await;
    // Target c joins at frame 4, on car b.
    let solo_c = solo_boxes(&server, &scene.b[4], &scene.frames[4..], 9).await;

    let mut client = server.client().await;
    let mut stream = TrackStream::open(&mut client).await;
    let start = stream
        .ok(start_request(multi_start(
            "multi",
            &scene.frames[0],
            vec![target("a", &scene.a[0], 5), target("b", &scene.b[0], 7)],
        )))
        .await;
    assert!(
        start.r#box.is_none(),
        "a multi-target answer has no top-level box"
    );
    let ids: Vec<&str> = start.targets.iter().map(|t| t.target_id.as_str()).collect();
    assert_eq!(ids, ["a", "b"]);
    assert!(start.targets.iter().all(|t| t.joined));
    assert_eq!(line_box(&start, "a"), scene.a[0]);

    for (i, frame) in scene.frames.iter().enumerate().skip(1) {
        let (add, drop): (Vec<proto::Target>, &[&str]) = match i {
            // c joins; a second "a" and an unknown drop are refused on their own lines.
            4 => (
                vec![target("c", &scene.b[4], 9), target("a", &scene.a[4], 1)],
                &["nobody"],
            ),
            8 => (Vec::new(), &["a"]),
            _ => (Vec::new(), &[]),
        };
        let r = stream.ok(frame_with(i as u64, frame, add, drop)).await;
        assert_eq!(r.seq, i as u64);
        if i < 8 {
            assert_eq!(line_box(&r, "a"), solo_a[i - 1], "frame {i}: target a");
        } else {
            assert!(line(&r, "a").is_none(), "frame {i}: a was dropped");
        }
        assert_eq!(line_box(&r, "b"), solo_b[i - 1], "frame {i}: target b");
        match i {
            ..4 => assert!(line(&r, "c").is_none()),
            4 => {
                let c = line(&r, "c").unwrap();
                assert!(c.joined, "c joins on frame 4");
                assert_eq!(line_box(&r, "c"), scene.b[4]);
                let refused: Vec<(&str, i32)> = r
                    .targets
                    .iter()
                    .filter_map(|t| Some((t.target_id.as_str(), t.error.as_ref()?.code)))
                    .collect();
                assert_eq!(
                    refused,
                    [
                        ("nobody", Code::NotFound as i32),
                        ("a", Code::AlreadyExists as i32)
                    ]
                );
            }
            _ => assert_eq!(line_box(&r, "c"), solo_c[i - 5], "frame {i}: target c"),
        }
        let stepped = r.targets.iter().filter(|t| t.error.is_none() && !t.joined);
        assert!(
            stepped
                .clone()
                .all(|t| t.timing.as_ref().unwrap().inference_us > 0)
        );
    }

    let info = client
        .get_session(proto::GetSessionRequest {
            session_id: "multi".into(),
        })
        .await
        .unwrap()
        .into_inner();
    let held: Vec<&str> = info.targets.iter().map(|t| t.target_id.as_str()).collect();
    assert_eq!(held, ["b", "c"]);
    assert_eq!(info.last_seq, n as u64 - 1);
    assert_eq!(
        from_proto_box(info.targets[0].last_box.as_ref().unwrap()),
        solo_b[n - 2]
    );

    // The REST mirror tracks the same targets to the same boxes.
    let http = reqwest::Client::new();
    let rows = |c: &PointCloud| json!(c.points.iter().map(|p| p.to_vec()).collect::<Vec<_>>());
    let jbox = |b: &Box3| json!({"x": b.x, "y": b.y, "z": b.z, "l": b.l, "w": b.w, "h": b.h, "yaw": b.yaw});
    let created = http
        .post(server.url("/v1/sessions"))
        .json(&json!({
            "session_id": "rest-multi",
            "init_points": rows(&scene.frames[0]),
            "targets": [
                {"target_id": "a", "object_class": "Car", "init_box": jbox(&scene.a[0]), "seed": 5},
                {"target_id": "b", "object_class": "Car", "init_box": jbox(&scene.b[0]), "seed": 7},
            ],
        }))
        .send()
        .await
        .unwrap();
    assert_eq!(created.status(), 201);
    let created: JsonSession = created.json().await.unwrap();
    assert_eq!(created.targets.len(), 2);
    for i in 1..4 {
        let body: Value = json!({"seq": i, "points": rows(&scene.frames[i])});
        let r = http
            .post(server.url("/v1/sessions/rest-multi/frames"))
            .json(&body)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        let r: JsonTrackResponse = r.json().await.unwrap();
        assert!(
            r.single.is_none(),
            "no single-target fields in a multi-target answer"
        );
        for (id, solo) in [("a", &solo_a), ("b", &solo_b)] {
            let t = r.targets.iter().find(|t| t.target_id == id).unwrap();
            let b = t.bbox.unwrap();
            assert_eq!(
                (b.x, b.y, b.yaw),
                (solo[i - 1].x, solo[i - 1].y, solo[i - 1].yaw),
                "REST frame {i}: target {id}"
            );
        }
    }
    let metrics = server.metrics_text().await;
    // multi holds b and c, rest-multi a and b (the solo streams closed their sessions).
    assert_eq!(metric(&metrics, "bevtrack_targets_active"), 4.0);
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn target_changes_are_bounded_and_belong_to_multi_target_sessions() {
    let _cores = shared().await;
    let settings = ServiceSettings {
        max_targets_per_session: 2,
        max_targets: 3,
        ..test_settings()
    };
    let server = TestServer::start(settings).await;
    server.wait_ready().await;
    let scene = two_cars();
    let mut client = server.client().await;

    let three = (0..3)
        .map(|i| target(&format!("t{i}"), &scene.a[0], i))
        .collect();
    let refused = client
        .create_session(proto::CreateSessionRequest {
            start: Some(multi_start("too-many", &scene.frames[0], three)),
        })
        .await
        .unwrap_err();
    assert_eq!(refused.code(), Code::InvalidArgument);
    assert!(
        refused.message().contains("--max-targets-per-session"),
        "{}",
        refused.message()
    );

    let mut both = multi_start("both", &scene.frames[0], vec![target("a", &scene.a[0], 1)]);
    both.init_box = Some(proto_box(&scene.a[0]));
    let refused = client
        .create_session(proto::CreateSessionRequest { start: Some(both) })
        .await
        .unwrap_err();
    assert_eq!(refused.code(), Code::InvalidArgument);
    assert!(
        refused.message().contains("start.init_box"),
        "{}",
        refused.message()
    );

    let mut bad_id = multi_start(
        "bad-id",
        &scene.frames[0],
        vec![target("a b", &scene.a[0], 1)],
    );
    bad_id.top_k = 1;
    let refused = client
        .create_session(proto::CreateSessionRequest {
            start: Some(bad_id),
        })
        .await
        .unwrap_err();
    assert!(
        refused.message().contains("start.targets[0].target_id"),
        "{}",
        refused.message()
    );

    // An empty multi-target session: targets join with frames, up to the limit.
    let mut empty = multi_start("empty", &scene.frames[0], Vec::new());
    empty.multi_target = true;
    let mut stream = TrackStream::open(&mut client).await;
    let start = stream.ok(start_request(empty)).await;
    assert!(start.targets.is_empty() && start.r#box.is_none());
    let four = (0..4)
        .map(|i| target(&format!("t{i}"), &scene.a[1], i))
        .collect();
    let r = stream
        .call(frame_with(1, &scene.frames[1], four, &[]))
        .await;
    let e = r
        .unwrap()
        .unwrap()
        .error
        .expect("a list past the limit is refused whole");
    assert!(
        e.message.contains("frame.add_targets lists 4"),
        "{}",
        e.message
    );
    let r = stream
        .ok(frame_with(
            1,
            &scene.frames[1],
            vec![target("a", &scene.a[1], 1), target("b", &scene.b[1], 2)],
            &[],
        ))
        .await;
    assert!(r.targets.iter().all(|t| t.joined && t.error.is_none()));
    let r = stream
        .call(frame_with(
            2,
            &scene.frames[2],
            vec![target("c", &scene.b[2], 3)],
            &[],
        ))
        .await
        .unwrap()
        .unwrap();
    let lines: Vec<(&str, bool, Option<i32>)> = r
        .targets
        .iter()
        .map(|t| {
            (
                t.target_id.as_str(),
                t.joined,
                t.error.as_ref().map(|e| e.code),
            )
        })
        .collect();
    assert_eq!(
        lines,
        [
            ("a", false, None),
            ("b", false, None),
            ("c", false, Some(Code::InvalidArgument as i32))
        ]
    );
    // A multi-target session's oracle goes per target.
    let mut oracle = frame_with(3, &scene.frames[3], Vec::new(), &[]);
    if let Some(track_request::Kind::Frame(f)) = &mut oracle.kind {
        f.oracle_box = Some(proto_box(&scene.a[2]));
    }
    let r = stream.call(oracle).await.unwrap().unwrap();
    let e = r.error.expect("refused in band");
    assert_eq!(e.code, Code::InvalidArgument as i32);
    assert!(e.message.contains("target_oracles"), "{}", e.message);
    let mut unknown_hold = frame_with(3, &scene.frames[3], Vec::new(), &["a"]);
    if let Some(track_request::Kind::Frame(f)) = &mut unknown_hold.kind {
        f.hold_targets = vec!["ghost".into()];
    }
    let r = stream.ok(unknown_hold).await;
    let lines: Vec<(&str, Option<i32>)> = r
        .targets
        .iter()
        .map(|t| (t.target_id.as_str(), t.error.as_ref().map(|e| e.code)))
        .collect();
    assert_eq!(
        lines,
        [("b", None), ("ghost", Some(Code::NotFound as i32))],
        "a left, b stepped, the unknown hold answered on its own line"
    );

    // A single-target session takes no target changes.
    let mut single = TrackStream::open(&mut client).await;
    single
        .ok(start_request(start_message(
            "single",
            &scene.a[0],
            &scene.frames[0],
            1,
        )))
        .await;
    let r = single
        .call(frame_with(
            1,
            &scene.frames[1],
            vec![target("x", &scene.a[1], 1)],
            &[],
        ))
        .await
        .unwrap()
        .unwrap();
    let e = r.error.expect("refused in band");
    assert_eq!(e.code, Code::InvalidArgument as i32);
    assert!(e.message.contains("multi-target"), "{}", e.message);
    let r = single.ok(frame_request(1, &scene.frames[1])).await;
    assert!(
        r.r#box.is_some(),
        "the single session goes on at the same seq"
    );
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_target_whose_step_panics_leaves_and_the_others_go_on() {
    let _cores = shared().await;
    let backend = Arc::new(SlowBackend::new(std::time::Duration::ZERO, true));
    let server = TestServer::start_with(test_settings(), backend).await;
    server.wait_ready().await;
    let cloud = tiny_cloud();
    let low = tiny_box();
    let high = Box3::new([10.0, 5.0, PANICKING_BOX_Z + 1.0], [4.0, 1.7, 1.5], 0.0);
    let mut client = server.client().await;
    let mut stream = TrackStream::open(&mut client).await;
    stream
        .ok(start_request(multi_start(
            "panics",
            &cloud,
            vec![target("ok", &low, 1), target("bad", &high, 2)],
        )))
        .await;
    let r = stream.ok(frame_with(1, &cloud, Vec::new(), &[])).await;
    let bad = line(&r, "bad").unwrap().error.as_ref().expect("bad failed");
    assert_eq!(bad.code, Code::Internal as i32);
    assert!(
        bad.message.contains("target \"bad\" left the session"),
        "{}",
        bad.message
    );
    // The slow backend moves a box 0.5 m along x per step.
    assert_eq!(line_box(&r, "ok").x, low.x + 0.5);
    let r = stream.ok(frame_with(2, &cloud, Vec::new(), &[])).await;
    let ids: Vec<&str> = r.targets.iter().map(|t| t.target_id.as_str()).collect();
    assert_eq!(ids, ["ok"]);
    assert_eq!(line_box(&r, "ok").x, low.x + 1.0);
    // The session, and the server, go on; the failed target may join again.
    let r = stream
        .ok(frame_with(3, &cloud, vec![target("bad", &low, 3)], &[]))
        .await;
    assert!(line(&r, "bad").unwrap().joined);
    let metrics = server.metrics_text().await;
    assert_eq!(metric(&metrics, "bevtrack_targets_active"), 2.0);
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frames_targets_step_side_by_side_and_a_client_that_leaves_strands_none() {
    // Its client gives up after 50 ms on a frame whose steps take 300 ms.
    let _cores = alone().await;
    let backend = Arc::new(SlowBackend::new(
        std::time::Duration::from_millis(300),
        true,
    ));
    let concurrent = backend.max_concurrent.clone();
    let server = TestServer::start_with(test_settings(), backend).await;
    server.wait_ready().await;
    let (cloud, b) = (tiny_cloud(), tiny_box());
    let mut client = server.client().await;
    client
        .create_session(proto::CreateSessionRequest {
            start: Some(multi_start(
                "side",
                &cloud,
                vec![target("p", &b, 1), target("q", &b, 2)],
            )),
        })
        .await
        .unwrap();
    let mut hasty = tonic::Request::new(frame_unary("side", 1, &cloud));
    hasty.set_timeout(std::time::Duration::from_millis(50));
    let gone = client.track_frame(hasty).await.unwrap_err();
    assert_eq!(gone.code(), Code::DeadlineExceeded);
    // The frame was applied all the same, to both targets: resending it replays its answer.
    let replay = client
        .track_frame(frame_unary("side", 1, &cloud))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(replay.seq, 1);
    for id in ["p", "q"] {
        assert_eq!(line_box(&replay, id).x, b.x + 0.5, "target {id}");
    }
    let next = client
        .track_frame(frame_unary("side", 2, &cloud))
        .await
        .unwrap()
        .into_inner();
    for id in ["p", "q"] {
        assert_eq!(line_box(&next, id).x, b.x + 1.0, "target {id}");
    }
    // One session's two targets were stepped on the two workers at once.
    assert_eq!(concurrent.load(std::sync::atomic::Ordering::SeqCst), 2);
    server.shutdown().await;
}
