//! The load benchmark: N sessions streaming a prepared sequence of frames over gRPC as fast as
//! the servers answer, for a fixed time; frames/s, round-trip latency percentiles, and the mean
//! batch size the server formed. Figures are printed, never asserted.

use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;

use super::connect::Fleet;
use super::eval::packed;
use crate::error::{Error, Result};
use crate::geometry::{Box3, PointCloud};
use crate::server::grpc::box_to_proto;
use crate::server::proto::{self, track_request};

/// What every session streams: the first box, then frames 0..n (frame 0 starts the session).
#[derive(Debug, Clone)]
pub struct LoadSequence {
    pub first_box: Box3,
    pub frames: Vec<PointCloud>,
}

/// The wire form of a sequence, encoded once and shared by all sessions.
struct Encoded {
    first_box: proto::Box3D,
    frames: Vec<proto::PointCloud>,
}

impl Encoded {
    fn new(seq: &LoadSequence) -> Encoded {
        Encoded {
            first_box: box_to_proto(&seq.first_box),
            frames: seq.frames.iter().map(packed).collect(),
        }
    }
}

/// One load run's figures.
#[derive(Debug, Clone)]
pub struct LoadReport {
    pub sessions: usize,
    /// Targets per session (1: the single-target form).
    pub targets: usize,
    /// Frames each session kept in flight.
    pub pipeline: usize,
    pub frames: u64,
    /// Targets stepped (a frame of a session of N targets steps N).
    pub target_steps: u64,
    /// Point bytes sent in frames (each frame once, whatever its targets).
    pub bytes_sent: u64,
    /// In-band frame errors (overloaded, stale); such frames are resent.
    pub errors: u64,
    pub seconds: f64,
    pub frames_per_second: f64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    /// Frames per executed batch (server side), estimated from each frame's batch size.
    pub mean_batch: f64,
}

#[derive(Default)]
struct SessionStats {
    latencies_ms: Vec<f64>,
    inverse_batch_sum: f64,
    errors: u64,
    target_steps: u64,
    bytes_sent: u64,
}

/// The `q` quantile (nearest rank) of sorted values; NaN when empty.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// What one load measurement streams.
#[derive(Debug, Clone, Copy)]
pub struct Shape {
    /// Concurrent sessions.
    pub sessions: usize,
    /// Targets per session (1: the single-target form).
    pub targets: usize,
    /// Frames a session sends before it waits for an answer (1: one at a time). The server
    /// holds two of a session's frames at most (one stepping, one read ahead); the rest of a
    /// deeper pipeline waits in the stream's flow control.
    pub pipeline: usize,
}

/// Streams `shape.sessions` concurrent sessions of `shape.targets` targets each for `duration`
/// (sessions restart at the end of the sequence) and measures every tracked frame. A session
/// of one target uses the single-target form; of more, every target follows the sequence's
/// object with a seed of its own.
pub async fn run(
    fleet: &Fleet,
    sequence: &LoadSequence,
    shape: Shape,
    duration: Duration,
    run_id: &str,
) -> Result<LoadReport> {
    if shape.sessions == 0 || shape.targets == 0 || shape.pipeline == 0 {
        return Err(Error::InvalidArgument(
            "--sessions, --targets and --pipeline must be at least 1".into(),
        ));
    }
    if sequence.frames.len() < 2 {
        return Err(Error::InvalidArgument(
            "the load sequence needs at least two frames".into(),
        ));
    }
    let encoded = Arc::new(Encoded::new(sequence));
    let started = Instant::now();
    let deadline = started + duration;
    let workers = (0..shape.sessions).map(|i| {
        let encoded = encoded.clone();
        let fleet = fleet.clone();
        let prefix = format!("load-{run_id}-{i}");
        tokio::spawn(async move { session_loop(&fleet, &encoded, &prefix, shape, deadline).await })
    });
    let mut all = SessionStats::default();
    for joined in futures_util::future::join_all(workers).await {
        let stats =
            joined.map_err(|e| Error::Server(format!("a load session panicked: {e}")))??;
        all.latencies_ms.extend(stats.latencies_ms);
        all.inverse_batch_sum += stats.inverse_batch_sum;
        all.errors += stats.errors;
        all.target_steps += stats.target_steps;
        all.bytes_sent += stats.bytes_sent;
    }
    let seconds = started.elapsed().as_secs_f64();
    all.latencies_ms.sort_by(f64::total_cmp);
    let frames = all.latencies_ms.len() as u64;
    Ok(LoadReport {
        sessions: shape.sessions,
        targets: shape.targets,
        pipeline: shape.pipeline,
        frames,
        target_steps: all.target_steps,
        bytes_sent: all.bytes_sent,
        errors: all.errors,
        seconds,
        frames_per_second: frames as f64 / seconds,
        p50_ms: quantile(&all.latencies_ms, 0.5),
        p99_ms: quantile(&all.latencies_ms, 0.99),
        mean_batch: if all.inverse_batch_sum > 0.0 {
            frames as f64 / all.inverse_batch_sum
        } else {
            f64::NAN
        },
    })
}

/// A load session's start: the single-target form, or `targets` targets on the same object.
fn load_start(id: &str, encoded: &Encoded, round: u64, targets: usize) -> proto::Start {
    let mut start = proto::Start {
        session_id: id.to_string(),
        object_class: "Car".into(),
        init_points: Some(encoded.frames[0].clone()),
        seed: Some(round),
        ..Default::default()
    };
    if targets == 1 {
        start.init_box = Some(encoded.first_box);
    } else {
        start.targets = (0..targets)
            .map(|t| proto::Target {
                target_id: format!("t{t}"),
                init_box: Some(encoded.first_box),
                seed: Some(round * 1000 + t as u64),
                ..Default::default()
            })
            .collect();
    }
    start
}

/// A frame sent and not yet answered.
struct Sent {
    seq: u64,
    index: usize,
    at: Instant,
}

async fn session_loop(
    fleet: &Fleet,
    encoded: &Encoded,
    prefix: &str,
    shape: Shape,
    deadline: Instant,
) -> Result<SessionStats> {
    let mut stats = SessionStats::default();
    let mut round = 0u64;
    while Instant::now() < deadline {
        let id = format!("{prefix}-{round}");
        round += 1;
        let server = fleet.route(&id);
        let (tx, rx) = mpsc::channel(shape.pipeline + 1);
        let start = load_start(&id, encoded, round, shape.targets);
        let _ = tx
            .send(proto::TrackRequest {
                kind: Some(track_request::Kind::Start(start)),
            })
            .await;
        let mut client = server.client.clone();
        let status = |s: tonic::Status| {
            Error::Server(format!(
                "{}: session {id:?}: {:?}: {}",
                server.url,
                s.code(),
                s.message()
            ))
        };
        let mut rx = client
            .track(fleet.request(ReceiverStream::new(rx), Some(&id))?)
            .await
            .map_err(status)?
            .into_inner();
        rx.message().await.map_err(status)?;
        // The next frame to send: its seq and its index in the sequence.
        let (mut seq, mut next) = (1u64, 1usize);
        let mut in_flight = std::collections::VecDeque::with_capacity(shape.pipeline);
        loop {
            while in_flight.len() < shape.pipeline
                && next < encoded.frames.len()
                && Instant::now() < deadline
            {
                let request = proto::TrackRequest {
                    kind: Some(track_request::Kind::Frame(proto::Frame {
                        seq,
                        timestamp_us: seq as i64 * 100_000,
                        points: Some(encoded.frames[next].clone()),
                        ..Default::default()
                    })),
                };
                in_flight.push_back(Sent {
                    seq,
                    index: next,
                    at: Instant::now(),
                });
                if tx.send(request).await.is_err() {
                    return Err(Error::Server(format!(
                        "{}: session {id:?}: stream closed",
                        server.url
                    )));
                }
                stats.bytes_sent += encoded.frames[next].data.len() as u64;
                seq += 1;
                next += 1;
            }
            let Some(sent) = in_flight.pop_front() else {
                break;
            };
            let reply = rx.message().await.map_err(status)?.ok_or_else(|| {
                Error::Server(format!("{}: session {id:?} ended early", server.url))
            })?;
            let Some(e) = reply.error else {
                stats
                    .latencies_ms
                    .push(sent.at.elapsed().as_secs_f64() * 1000.0);
                stats.target_steps += if shape.targets == 1 {
                    1
                } else {
                    reply.targets.iter().filter(|t| t.error.is_none()).count() as u64
                };
                stats.inverse_batch_sum += 1.0 / f64::from(reply.batch_size.max(1));
                continue;
            };
            // The frame was not applied, so the frames sent after it are out of order: their
            // answers are read and the stream goes on from its seq. A tracker failure was real
            // work and is counted; its frame is skipped (the seq is reused).
            stats.errors += 1;
            for _ in in_flight.drain(..) {
                rx.message().await.map_err(status)?;
            }
            seq = sent.seq;
            next = sent.index + usize::from(e.code == 13);
            if e.code != 13 {
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
        }
        let _ = tx
            .send(proto::TrackRequest {
                kind: Some(track_request::Kind::End(proto::End {})),
            })
            .await;
    }
    Ok(stats)
}

/// Per-frame step time of the same tracker in this process, one thread: `(p50, p99)` in ms.
pub fn in_process_latency(
    config: &crate::tracker::TrackerConfig,
    options: &crate::tracker::TrackerOptions,
    models: Option<&crate::learned::ModelBundle>,
    sequence: &LoadSequence,
    min_frames: usize,
) -> Result<(f64, f64, usize)> {
    let mut times = Vec::new();
    let mut round = 0u64;
    while times.len() < min_frames.max(1) {
        let mut tracker = crate::compose::build_tracker(config, options, models)?;
        tracker.start(&sequence.first_box, &sequence.frames[0], round);
        round += 1;
        for f in &sequence.frames[1..] {
            let t = Instant::now();
            // A failed step costs what a good one costs; the time is what is measured.
            let _ = tracker.step(f, None);
            times.push(t.elapsed().as_secs_f64() * 1000.0);
        }
    }
    times.sort_by(f64::total_cmp);
    Ok((quantile(&times, 0.5), quantile(&times, 0.99), times.len()))
}
