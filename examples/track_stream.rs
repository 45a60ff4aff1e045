//! gRPC streaming client: one `Track` stream per object — `start` with the first box and frame,
//! then one `frame` per scan, responses read as they come.
//!
//!     cargo run --release --example track_stream -- [http://127.0.0.1:50051] [frames]
//!
//! The frames are a synthetic car driving past (`bevtrack::tracker::synthetic`), so the example
//! needs nothing but a running `bevtrack serve`.

use bevtrack::geometry::PointCloud;
use bevtrack::server::grpc::box_to_proto;
use bevtrack::server::input::encode_packed;
use bevtrack::server::proto::{
    End, Frame, PointCloud as WirePoints, Start, TrackRequest, track_request::Kind,
    tracker_client::TrackerClient,
};
use bevtrack::tracker::synthetic::{SceneSpec, moving_object_sequence};

/// Packed little-endian f32 rows of x, y, z, intensity: the wire format of every frame.
fn wire_points(cloud: &PointCloud) -> WirePoints {
    WirePoints {
        data: encode_packed(&cloud.points, 4),
        num_points: cloud.points.len() as u32,
        point_dim: 4,
    }
}

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let url = args
        .next()
        .unwrap_or_else(|| "http://127.0.0.1:50051".to_string());
    let frames: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(20);
    let seq = moving_object_sequence(
        &SceneSpec {
            frames,
            ..SceneSpec::default()
        },
        7,
    );

    let mut requests = vec![TrackRequest {
        kind: Some(Kind::Start(Start {
            object_class: "Car".to_string(),
            init_box: Some(box_to_proto(&seq.boxes[0])),
            init_points: Some(wire_points(&seq.frames[0])),
            top_k: 3,
            ..Start::default()
        })),
    }];
    for (i, frame) in seq.frames.iter().enumerate().skip(1) {
        requests.push(TrackRequest {
            kind: Some(Kind::Frame(Frame {
                seq: i as u64,
                timestamp_us: i as i64 * 100_000,
                points: Some(wire_points(frame)),
                oracle_box: None,
            })),
        });
    }
    requests.push(TrackRequest {
        kind: Some(Kind::End(End {})),
    });

    // Large frames: raise tonic's 4 MiB client default like the server does.
    let mut client = TrackerClient::connect(url)
        .await?
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20);
    let mut responses = client
        .track(tokio_stream::iter(requests))
        .await?
        .into_inner();
    while let Some(r) = responses.message().await? {
        if let Some(e) = &r.error {
            println!("seq {:>3}: error {} {}", r.seq, e.code, e.message);
            continue;
        }
        let b = r.r#box.unwrap_or_default();
        let gt = &seq.boxes[r.seq as usize];
        let t = r.timing.unwrap_or_default();
        println!(
            "{} seq {:>3}: box ({:7.2}, {:6.2}, yaw {:5.2}) score {:6.3}  gt error {:.2} m  {} candidates  {:.1} ms  {}{}",
            r.session_id,
            r.seq,
            b.x,
            b.y,
            b.yaw,
            r.score,
            ((b.x - gt.x).powi(2) + (b.y - gt.y).powi(2)).sqrt(),
            r.num_candidates,
            t.total_us as f64 / 1000.0,
            r.state().as_str_name().trim_start_matches("TRACK_STATE_"),
            // Unset on seq 0 and where the server has no calibration for these settings.
            r.confidence
                .map_or_else(String::new, |c| format!(" (confidence {c:.2})"))
        );
    }
    Ok(())
}
