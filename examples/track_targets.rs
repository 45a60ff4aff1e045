//! gRPC client of a multi-target session: three cars followed through one `Track` stream, each
//! frame sent once; the third car's target joins half-way and the first's leaves near the end.
//!
//!     cargo run --release --example track_targets -- [http://127.0.0.1:50051] [frames]
//!
//! The frames are three synthetic cars driving side by side (`bevtrack::tracker::synthetic`), so
//! the example needs nothing but a running `bevtrack serve` (docs/serving.md#multi-target-sessions).

use bevtrack::geometry::{Box3, PointCloud};
use bevtrack::server::grpc::box_to_proto;
use bevtrack::server::input::encode_packed;
use bevtrack::server::proto::{
    End, Frame, PointCloud as WirePoints, Start, Target, TrackRequest, TrackResponse,
    track_request::Kind, tracker_client::TrackerClient,
};
use bevtrack::tracker::synthetic::{SceneSpec, moving_object_sequence};

/// How far (m) apart the cars drive, side by side.
const SIDE_M: f64 = 12.0;

fn wire_points(cloud: &PointCloud) -> WirePoints {
    WirePoints {
        data: encode_packed(&cloud.points, 4).into(),
        num_points: cloud.points.len() as u32,
        point_dim: 4,
    }
}

fn target(id: &str, b: &Box3) -> Target {
    Target {
        target_id: id.to_string(),
        object_class: "Car".to_string(),
        init_box: Some(box_to_proto(b)),
        ..Default::default()
    }
}

fn print_answer(r: &TrackResponse) {
    if let Some(e) = &r.error {
        println!("seq {:>3}: frame refused: {} {}", r.seq, e.code, e.message);
        return;
    }
    let lines: Vec<String> = r
        .targets
        .iter()
        .map(|t| match (&t.error, &t.r#box) {
            (Some(e), _) => format!("{}: error {}", t.target_id, e.message),
            (None, Some(b)) => format!(
                "{}{}: ({:6.2}, {:6.2}) score {:5.2}",
                t.target_id,
                if t.joined { " joins" } else { "" },
                b.x,
                b.y,
                t.score
            ),
            (None, None) => format!("{}: no box", t.target_id),
        })
        .collect();
    let ms = r.timing.unwrap_or_default().total_us as f64 / 1000.0;
    println!("seq {:>3} ({ms:5.1} ms): {}", r.seq, lines.join(" | "));
}

#[tokio::main(flavor = "current_thread")]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let url = args
        .next()
        .unwrap_or_else(|| "http://127.0.0.1:50051".to_string());
    let frames: usize = args.next().map_or(Ok(16), |n| n.parse())?;
    let spec = SceneSpec {
        frames: frames.max(4),
        ..SceneSpec::default()
    };
    let cars: Vec<_> = (1..=3).map(|s| moving_object_sequence(&spec, s)).collect();
    // Car k drives k × SIDE_M to the left of car 0.
    let shifted =
        |k: usize, x: &Box3| Box3::new([x.x, x.y + SIDE_M * k as f64, x.z], [x.l, x.w, x.h], x.yaw);
    let scans: Vec<PointCloud> = (0..spec.frames)
        .map(|i| PointCloud {
            points: cars
                .iter()
                .enumerate()
                .flat_map(|(k, car)| {
                    let dy = (SIDE_M * k as f64) as f32;
                    car.frames[i]
                        .points
                        .iter()
                        .map(move |p| [p[0], p[1] + dy, p[2], p[3]])
                })
                .collect(),
        })
        .collect();
    let at = |k: usize, i: usize| shifted(k, &cars[k].boxes[i]);

    let mut client = TrackerClient::connect(url)
        .await?
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20);
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut answers = client
        .track(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await?
        .into_inner();
    let start = Start {
        init_points: Some(wire_points(&scans[0])),
        targets: vec![target("car-a", &at(0, 0)), target("car-b", &at(1, 0))],
        ..Default::default()
    };
    tx.send(TrackRequest {
        kind: Some(Kind::Start(start)),
    })
    .await?;
    let first = answers.message().await?.ok_or("no answer to the start")?;
    println!("session {}", first.session_id);
    print_answer(&first);
    let (join_at, leave_at) = (scans.len() / 2, scans.len() - 2);
    for (i, scan) in scans.iter().enumerate().skip(1) {
        let mut frame = Frame {
            seq: i as u64,
            timestamp_us: i as i64 * 100_000,
            points: Some(wire_points(scan)),
            ..Default::default()
        };
        // Car c's target joins half-way, at its box in this frame; car a leaves near the end.
        if i == join_at {
            frame.add_targets = vec![target("car-c", &at(2, i))];
        }
        if i == leave_at {
            frame.drop_targets = vec!["car-a".to_string()];
        }
        tx.send(TrackRequest {
            kind: Some(Kind::Frame(frame)),
        })
        .await?;
        print_answer(&answers.message().await?.ok_or("the stream ended early")?);
    }
    tx.send(TrackRequest {
        kind: Some(Kind::End(End {})),
    })
    .await?;
    Ok(())
}
