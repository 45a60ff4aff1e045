//! gRPC unary client: `CreateSession`, one `TrackFrame` per scan, `GetSession`, `CloseSession` —
//! for clients that cannot hold a stream open (each call may go through a load balancer that
//! hashes the `x-session-id` header, see deploy/).
//!
//!     cargo run --release --example track_unary -- [http://127.0.0.1:50051] [frames]

use bevtrack::geometry::PointCloud;
use bevtrack::server::grpc::box_to_proto;
use bevtrack::server::input::encode_packed;
use bevtrack::server::proto::{
    CloseSessionRequest, CreateSessionRequest, Frame, GetSessionRequest, PointCloud as WirePoints,
    Start, TrackFrameRequest, tracker_client::TrackerClient,
};
use bevtrack::tracker::synthetic::{SceneSpec, moving_object_sequence};
use tonic::Request;

fn wire_points(cloud: &PointCloud) -> WirePoints {
    WirePoints {
        data: encode_packed(&cloud.points, 4).into(),
        num_points: cloud.points.len() as u32,
        point_dim: 4,
    }
}

/// A request carrying the session id as `x-session-id`, the header session-affine load
/// balancers hash on.
fn with_session<T>(message: T, session: &str) -> Result<Request<T>, Box<dyn std::error::Error>> {
    let mut request = Request::new(message);
    request
        .metadata_mut()
        .insert("x-session-id", session.parse()?);
    Ok(request)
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
        11,
    );
    let mut client = TrackerClient::connect(url)
        .await?
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20);

    let session_id = format!("unary-example-{}", std::process::id());
    let info = client
        .create_session(with_session(
            CreateSessionRequest {
                start: Some(Start {
                    session_id: session_id.clone(),
                    object_class: "Car".to_string(),
                    init_box: Some(box_to_proto(&seq.boxes[0])),
                    init_points: Some(wire_points(&seq.frames[0])),
                    ..Start::default()
                }),
            },
            &session_id,
        )?)
        .await?
        .into_inner();
    println!("created {} (seed {})", info.session_id, info.seed);

    for (i, frame) in seq.frames.iter().enumerate().skip(1) {
        let r = client
            .track_frame(with_session(
                TrackFrameRequest {
                    session_id: session_id.clone(),
                    frame: Some(Frame {
                        seq: i as u64,
                        timestamp_us: i as i64 * 100_000,
                        points: Some(wire_points(frame)),
                        ..Default::default()
                    }),
                    top_k: None,
                },
                &session_id,
            )?)
            .await?
            .into_inner();
        let b = r.r#box.unwrap_or_default();
        println!(
            "seq {:>3}: box ({:7.2}, {:6.2}, yaw {:5.2}) score {:6.3}",
            r.seq, b.x, b.y, b.yaw, r.score
        );
    }

    let info = client
        .get_session(with_session(
            GetSessionRequest {
                session_id: session_id.clone(),
            },
            &session_id,
        )?)
        .await?
        .into_inner();
    println!("session has tracked {} frames", info.frames);
    client
        .close_session(with_session(
            CloseSessionRequest {
                session_id: session_id.clone(),
            },
            &session_id,
        )?)
        .await?;
    println!("closed {session_id}");
    Ok(())
}
