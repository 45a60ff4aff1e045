//! gRPC streaming client: one `Track` stream per object — `start` with the first box and frame,
//! then one `frame` per scan, responses read as they come.
//!
//!     cargo run --release --example track_stream -- [http://127.0.0.1:50051] [frames]
//!         [--resume-on http://OTHER:50051]
//!
//! `--resume-on` moves the session half-way to a second server that shares the first one's
//! state store (`serve --state-store redis://…`): a `start` with `resume = true` there, and the
//! frames go on from the last applied `seq` (docs/serving.md#sessions-that-survive-their-server).
//!
//! The frames are a synthetic car driving past (`bevtrack::tracker::synthetic`), so the example
//! needs nothing but a running `bevtrack serve`.

use bevtrack::geometry::PointCloud;
use bevtrack::server::grpc::box_to_proto;
use bevtrack::server::input::encode_packed;
use bevtrack::server::proto::{
    End, Frame, PointCloud as WirePoints, Start, TrackRequest, TrackResponse, track_request::Kind,
    tracker_client::TrackerClient,
};
use bevtrack::tracker::synthetic::{SceneSpec, moving_object_sequence};

/// Packed little-endian f32 rows of x, y, z, intensity: the wire format of every frame.
fn wire_points(cloud: &PointCloud) -> WirePoints {
    WirePoints {
        data: encode_packed(&cloud.points, 4).into(),
        num_points: cloud.points.len() as u32,
        point_dim: 4,
    }
}

/// Prints one answer; `server` says who gave it.
fn print_answer(server: &str, r: &TrackResponse, gt: &[bevtrack::geometry::Box3]) {
    if let Some(e) = &r.error {
        println!("seq {:>3}: error {} {}", r.seq, e.code, e.message);
        return;
    }
    let b = r.r#box.unwrap_or_default();
    let gt = &gt[r.seq as usize];
    let t = r.timing.unwrap_or_default();
    println!(
        "{server} {} seq {:>3}: box ({:7.2}, {:6.2}, yaw {:5.2}) score {:6.3}  gt error {:.2} m  {} candidates  {:.1} ms  {}{}",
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

/// A `Track` stream fed message by message.
struct Stream {
    tx: tokio::sync::mpsc::Sender<TrackRequest>,
    rx: tonic::Streaming<TrackResponse>,
}

impl Stream {
    async fn open(url: &str) -> Result<Stream, Box<dyn std::error::Error>> {
        // Large frames: raise tonic's 4 MiB client default like the server does.
        let mut client = TrackerClient::connect(url.to_string())
            .await?
            .max_decoding_message_size(64 << 20)
            .max_encoding_message_size(64 << 20);
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let rx = client
            .track(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await?
            .into_inner();
        Ok(Stream { tx, rx })
    }

    async fn send(
        &mut self,
        kind: Kind,
    ) -> Result<Option<TrackResponse>, Box<dyn std::error::Error>> {
        self.tx.send(TrackRequest { kind: Some(kind) }).await?;
        Ok(self.rx.message().await?)
    }
}

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let resume_on = match args.iter().position(|a| a == "--resume-on") {
        Some(i) if i + 1 < args.len() => Some(args.drain(i..=i + 1).nth(1).unwrap_or_default()),
        Some(_) => return Err("--resume-on needs a URL".into()),
        None => None,
    };
    let mut args = args.into_iter();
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

    let mut stream = Stream::open(&url).await?;
    let start = Kind::Start(Start {
        object_class: "Car".to_string(),
        init_box: Some(box_to_proto(&seq.boxes[0])),
        init_points: Some(wire_points(&seq.frames[0])),
        top_k: 3,
        ..Start::default()
    });
    let first = stream.send(start).await?.ok_or("no answer to the start")?;
    print_answer(&url, &first, &seq.boxes);
    let session_id = first.session_id.clone();
    // With --resume-on, the second half of the frames goes to another server sharing the
    // first one's state store: it takes the session over and continues it exactly.
    let mut server = url.clone();
    let mut moved_from = None;
    for (i, frame) in seq.frames.iter().enumerate().skip(1) {
        if let Some(other) = resume_on.as_ref().filter(|_| i == frames / 2) {
            let mut there = Stream::open(other).await?;
            let resume = Kind::Start(Start {
                session_id: session_id.clone(),
                resume: true,
                ..Start::default()
            });
            let last = there.send(resume).await?.ok_or("no answer to the resume")?;
            println!("resumed on {other} at seq {}", last.seq);
            // The first stream stays open until the end: ending it would close the session.
            moved_from = Some(std::mem::replace(&mut stream, there));
            server = other.clone();
        }
        let frame = Kind::Frame(Frame {
            seq: i as u64,
            timestamp_us: i as i64 * 100_000,
            points: Some(wire_points(frame)),
            ..Default::default()
        });
        match stream.send(frame).await? {
            Some(r) => print_answer(&server, &r, &seq.boxes),
            None => return Err("the server ended the stream".into()),
        }
    }
    stream.send(Kind::End(End {})).await?;
    drop(moved_from);
    Ok(())
}
