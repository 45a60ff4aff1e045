//! The track state in the API, against a real server on port 0 whose model directory holds a
//! calibration for Car: a car driving behind an occluder goes LOST and comes back REACQUIRED in
//! the gRPC answers, the REST answers and the session carry the same confidence and state, a
//! class without a calibration stays TRACKING with no confidence, and /metrics counts the
//! transitions.

use crate::support::*;
use bevtrack::compose::calibration_path;
use bevtrack::kitti::ObjectClass;
use bevtrack::server::http::{JsonSession, JsonTrackResponse};
use bevtrack::server::proto;
use bevtrack::tracker::synthetic::{SceneSpec, occluded_sequence, points_calibration};
use bevtrack::tracker::{Aggregation, ScorerKind, SearchKind, TrackState, TrackerOptions};
use serde_json::json;

const HIDDEN: std::ops::Range<usize> = 6..14;

fn options() -> TrackerOptions {
    TrackerOptions {
        search: SearchKind::Exhaustive,
        candidates: 147,
        aggregation: Aggregation::All,
        scorer: ScorerKind::Chamfer,
    }
}

fn rows(cloud: &bevtrack::geometry::PointCloud) -> serde_json::Value {
    json!(cloud.points.iter().map(|p| p.to_vec()).collect::<Vec<_>>())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lost_car_is_reported_lost_then_reacquired_and_counted() {
    let _cores = shared().await;
    let models = tempfile::tempdir().unwrap();
    points_calibration("Car", options())
        .write(&calibration_path(
            models.path(),
            ObjectClass::Car,
            &options(),
        ))
        .unwrap();
    let server = TestServer::start(bevtrack::server::ServiceSettings {
        search: SearchKind::Exhaustive,
        models: Some(models.path().to_path_buf()),
        reacquire: Some(bevtrack::tracker::ReacquireMode::Tiles),
        ..test_settings()
    })
    .await;
    server.wait_ready().await;
    let spec = SceneSpec {
        frames: 22,
        speed: 1.0,
        yaw_rate_deg: 0.0,
        ground_points: 1500,
        ..SceneSpec::default()
    };
    let seq = occluded_sequence(&spec, HIDDEN, 5);

    let mut client = server.client().await;
    let mut stream = TrackStream::open(&mut client).await;
    stream
        .ok(start_request(start_message(
            "lost-1",
            &seq.boxes[0],
            &seq.frames[0],
            5,
        )))
        .await;
    let mut states = Vec::new();
    for (i, frame) in seq.frames.iter().enumerate().skip(1) {
        let r = stream.ok(frame_request(i as u64, frame)).await;
        assert!(r.confidence.is_some(), "frame {i}: a calibrated session");
        states.push(proto::TrackState::try_from(r.state).unwrap());
    }
    use proto::TrackState as S;
    let first_lost = states.iter().position(|s| *s == S::Lost).expect("LOST");
    let found = states
        .iter()
        .position(|s| *s == S::Reacquired)
        .expect("REACQUIRED");
    assert!(
        first_lost + 1 >= HIDDEN.start && found + 1 >= HIDDEN.end && found > first_lost,
        "{states:?}"
    );
    assert!(
        states[..first_lost]
            .iter()
            .chain(&states[found + 1..])
            .all(|s| *s == S::Tracking),
        "{states:?}"
    );

    // The REST answer and the session carry the same fields; a Pedestrian session has no
    // calibration here, so its confidence is null and it stays TRACKING.
    let http = reqwest::Client::new();
    let box_json = |b: &bevtrack::geometry::Box3| json!({"x": b.x, "y": b.y, "z": b.z, "l": b.l, "w": b.w, "h": b.h, "yaw": b.yaw});
    for (id, class) in [("rest-car", "Car"), ("rest-ped", "Pedestrian")] {
        let created = http
            .post(server.url("/v1/sessions"))
            .json(&json!({
                "session_id": id,
                "object_class": class,
                "init_box": box_json(&seq.boxes[0]),
                "init_points": rows(&seq.frames[0]),
                "seed": 5,
            }))
            .send()
            .await
            .unwrap();
        assert_eq!(created.status(), 201);
        let mut last: Option<JsonTrackResponse> = None;
        for (i, frame) in seq.frames.iter().enumerate().skip(1).take(HIDDEN.start + 2) {
            let r = http
                .post(server.url(&format!("/v1/sessions/{id}/frames")))
                .json(&json!({"seq": i, "points": rows(frame)}))
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), 200);
            last = Some(r.json().await.unwrap());
        }
        let last = last.unwrap().single.expect("a single-target answer");
        let session: JsonSession = http
            .get(server.url(&format!("/v1/sessions/{id}")))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(
            (session.state, session.last_confidence),
            (last.state, last.confidence)
        );
        if class == "Car" {
            assert_eq!(last.state, TrackState::Lost, "two hidden frames in");
            assert!(
                last.confidence.is_some_and(|c| c < 0.3),
                "{:?}",
                last.confidence
            );
        } else {
            assert_eq!((last.state, last.confidence), (TrackState::Tracking, None));
        }
    }

    let text = server.metrics_text().await;
    let t = |from: &str, to: &str| {
        metric(
            &text,
            &format!("bevtrack_track_state_transitions_total{{from=\"{from}\",to=\"{to}\"}}"),
        )
    };
    // The stream: TRACKING → LOST → REACQUIRED → TRACKING; the REST Car: TRACKING → LOST.
    assert_eq!(t("TRACKING", "LOST"), 2.0, "{text}");
    assert_eq!(t("LOST", "REACQUIRED"), 1.0);
    assert_eq!(t("REACQUIRED", "TRACKING"), 1.0);
    assert_eq!(t("LOST", "TRACKING"), 0.0);
    server.shutdown().await;
}
