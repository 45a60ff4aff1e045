//! Fleet evaluation: every tracklet streamed to the servers over `Track`, many at once, giving
//! the same [`FrameRecord`]s as [`crate::eval::run_tracklets`] on the same data and settings.
//!
//! Equality with the local evaluator holds because the session carries everything the local
//! runner decides: the tracklet's seed ([`tracklet_seed`]), the tracker settings (search,
//! candidates, aggregation), the oracle box, and — for the best proposal — every candidate with
//! its proposal-order index, so ties break the same way. Ground truth never leaves the client
//! except as the oracle box when asked. `latency_ms` is the round trip of each message.

use std::sync::Arc;
use std::time::{Duration, Instant};

use futures_util::{StreamExt, TryStreamExt};
use indicatif::ProgressBar;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;

use super::connect::Fleet;
use crate::config::cli_name;
use crate::error::{Error, Result};
use crate::eval::record::record_order;
use crate::eval::runner::{TrackletRecords, checked};
use crate::eval::{FrameRecord, PointSource, RunOptions, tracklet_seed};
use crate::geometry::{Box3, PointCloud};
use crate::kitti::Tracklet;
use crate::server::grpc::{box_to_proto, state_from_proto};
use crate::server::input::encode_packed;
use crate::server::proto::{self, track_request};
use crate::tracker::{ReacquireMode, StepOutput, TrackerOptions};

/// How a fleet evaluation runs.
#[derive(Debug, Clone)]
pub struct FleetOptions {
    /// Seed, oracle, best proposal, progress (threads are not used: `concurrency` is).
    pub run: RunOptions,
    /// The tracker settings every session is started with.
    pub tracker: TrackerOptions,
    /// Sessions streaming at once, over all servers.
    pub concurrency: usize,
    /// Each session's re-acquisition mode; None takes the servers'.
    pub reacquire: Option<ReacquireMode>,
    /// Prefix of the session ids (the rest is `{scene}-{track_id}`), so two runs against one
    /// server do not collide.
    pub session_prefix: String,
}

/// gRPC codes of in-band frame errors the client handles.
const CODE_DEADLINE_EXCEEDED: i32 = 4;
const CODE_RESOURCE_EXHAUSTED: i32 = 8;
const CODE_INTERNAL: i32 = 13;
/// Overloaded or stale frames are retried this many times, backing off 50 ms more each time.
const MAX_RETRIES: u32 = 40;

fn packed(cloud: &PointCloud) -> proto::PointCloud {
    proto::PointCloud {
        data: encode_packed(&cloud.points, 4),
        num_points: cloud.points.len() as u32,
        point_dim: 4,
    }
}

fn box_from_proto(b: &proto::Box3D) -> Box3 {
    Box3::new([b.x, b.y, b.z], [b.l, b.w, b.h], b.yaw)
}

fn elapsed_ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1000.0
}

/// Streams every tracklet and returns the records sorted as the local evaluator sorts them.
pub async fn evaluate<S>(
    fleet: &Fleet,
    source: Arc<S>,
    tracklets: &[Tracklet],
    options: &FleetOptions,
) -> Result<Vec<FrameRecord>>
where
    S: PointSource + Send + 'static,
{
    if options.concurrency == 0 {
        return Err(Error::InvalidArgument(
            "--concurrency must be at least 1".into(),
        ));
    }
    if options.tracker.candidates == 0 || options.tracker.candidates > u32::MAX as usize {
        return Err(Error::InvalidArgument(format!(
            "--candidates {} is out of range",
            options.tracker.candidates
        )));
    }
    let total: usize = tracklets.iter().map(|t| t.frames.len()).sum();
    let progress =
        crate::eval::runner::progress_bar("fleet eval", total as u64, options.run.progress);
    let per_tracklet: Vec<Vec<FrameRecord>> = futures_util::stream::iter(tracklets)
        .map(|t| track_one(fleet, source.clone(), t, options, &progress))
        .buffer_unordered(options.concurrency)
        .try_collect()
        .await?;
    progress.finish_and_clear();
    let mut records: Vec<FrameRecord> = per_tracklet.into_iter().flatten().collect();
    records.sort_by_key(record_order);
    Ok(records)
}

async fn load<S: PointSource + Send + 'static>(
    source: &Arc<S>,
    scene: u32,
    frame: u32,
) -> Result<PointCloud> {
    let source = source.clone();
    tokio::task::spawn_blocking(move || source.load_points(scene, frame))
        .await
        .map_err(|e| Error::Server(format!("loading scene {scene} frame {frame} failed: {e}")))?
}

/// One tracklet's Track stream: its request sender and response stream.
struct Stream {
    tx: mpsc::Sender<proto::TrackRequest>,
    rx: tonic::Streaming<proto::TrackResponse>,
    session_id: String,
    url: String,
}

impl Stream {
    /// Sends one message and waits for its response; a stream-level failure is an error naming
    /// the server and the session.
    async fn call(&mut self, request: proto::TrackRequest) -> Result<proto::TrackResponse> {
        let what = |detail: String| {
            Error::Server(format!(
                "{}: session {:?}: {detail}",
                self.url, self.session_id
            ))
        };
        if self.tx.send(request).await.is_err() {
            return Err(what("the stream closed".into()));
        }
        match self.rx.message().await {
            Ok(Some(r)) => Ok(r),
            Ok(None) => Err(what("the server ended the stream early".into())),
            Err(s) => Err(what(format!("{:?}: {}", s.code(), s.message()))),
        }
    }
}

async fn track_one<S: PointSource + Send + 'static>(
    fleet: &Fleet,
    source: Arc<S>,
    tracklet: &Tracklet,
    options: &FleetOptions,
    progress: &ProgressBar,
) -> Result<Vec<FrameRecord>> {
    let Some((first, rest)) = tracklet.frames.split_first() else {
        return Ok(Vec::new());
    };
    let key = format!("{}-{}", tracklet.scene, tracklet.track_id);
    let session_id = format!("{}{key}", options.session_prefix);
    let server = fleet.route(&key);
    let run = &options.run;
    let candidates = options.tracker.candidates as u32;

    let points = load(&source, tracklet.scene, first.frame).await?;
    let start = proto::Start {
        session_id: session_id.clone(),
        object_class: tracklet.class.as_str().to_string(),
        init_box: Some(box_to_proto(&first.bbox)),
        init_points: Some(packed(&points)),
        seed: Some(tracklet_seed(run.seed, tracklet.scene, tracklet.track_id)),
        top_k: if run.best_proposal { candidates } else { 0 },
        resume: false,
        search: Some(cli_name(&options.tracker.search)),
        candidates: Some(candidates),
        aggregation: Some(cli_name(&options.tracker.aggregation)),
        scorer: Some(cli_name(&options.tracker.scorer)),
        reacquire: options.reacquire.map(|m| cli_name(&m)),
    };
    let (tx, rx) = mpsc::channel(2);
    let started = Instant::now();
    // Queued before the call, so the start travels with the stream's opening.
    tx.send(proto::TrackRequest {
        kind: Some(track_request::Kind::Start(start)),
    })
    .await
    .map_err(|_| Error::Server("the request channel closed".into()))?;
    let mut client = server.client.clone();
    let response = client
        .track(fleet.request(ReceiverStream::new(rx), Some(&session_id))?)
        .await
        .map_err(|s| {
            Error::Server(format!(
                "{}: cannot open the Track stream of session {session_id:?}: {:?}: {}",
                server.url,
                s.code(),
                s.message()
            ))
        })?;
    let mut stream = Stream {
        tx,
        rx: response.into_inner(),
        session_id: session_id.clone(),
        url: server.url.clone(),
    };
    let reply = match stream.rx.message().await {
        Ok(Some(r)) => r,
        Ok(None) => {
            return Err(Error::Server(format!(
                "{}: no reply to the start of session {session_id:?}",
                server.url
            )));
        }
        Err(s) => {
            return Err(Error::Server(format!(
                "{}: the server refused session {session_id:?}: {:?}: {}",
                server.url,
                s.code(),
                s.message()
            )));
        }
    };
    if let Some(e) = reply.error {
        return Err(Error::Server(format!(
            "{}: start of session {session_id:?}: {}",
            server.url, e.message
        )));
    }
    let mut records = TrackletRecords::start(
        tracklet,
        first,
        &points,
        elapsed_ms(started),
        run.best_proposal,
        progress,
    );
    // The seq of the next frame: one past the last frame the server applied (a frame the
    // tracker failed on is not applied, so its seq is reused).
    let mut seq = 1u64;
    for gt in rest {
        let points = load(&source, tracklet.scene, gt.frame).await?;
        let frame = proto::Frame {
            seq,
            timestamp_us: i64::from(gt.frame) * 100_000,
            points: Some(packed(&points)),
            oracle_box: run.oracle.then(|| box_to_proto(&gt.bbox)),
        };
        let (reply, latency_ms) = send_frame(&mut stream, frame, tracklet, gt.frame).await?;
        let result = match &reply.error {
            Some(e) => Err(e.message.clone()),
            None => {
                // Applied by the server, even if the check below rejects it: the next frame
                // moves on.
                seq += 1;
                step_output(&reply, run.best_proposal)
                    .and_then(|out| checked(out).map_err(|e| e.to_string()))
                    .map(|out| (out, reply.num_candidates as usize))
            }
        };
        records.frame(gt, &points, result, latency_ms);
    }
    // Closing is best effort: the records are complete, and an unclosed session idles out.
    // The server ends the stream once the session is closed; waiting for that keeps the process
    // from exiting with the `end` unsent.
    if stream
        .tx
        .send(proto::TrackRequest {
            kind: Some(track_request::Kind::End(proto::End {})),
        })
        .await
        .is_ok()
    {
        let _ = tokio::time::timeout(Duration::from_secs(5), stream.rx.message()).await;
    }
    Ok(records.finish())
}

/// Sends a frame until it is answered with a result or a tracker failure: an overloaded or
/// stale frame (not applied) is resent after a pause; any other in-band error is fatal.
async fn send_frame(
    stream: &mut Stream,
    frame: proto::Frame,
    tracklet: &Tracklet,
    frame_no: u32,
) -> Result<(proto::TrackResponse, f64)> {
    let mut attempt = 0;
    loop {
        let started = Instant::now();
        let reply = stream
            .call(proto::TrackRequest {
                kind: Some(track_request::Kind::Frame(frame.clone())),
            })
            .await?;
        let latency_ms = elapsed_ms(started);
        let Some(e) = &reply.error else {
            return Ok((reply, latency_ms));
        };
        match e.code {
            CODE_INTERNAL => return Ok((reply, latency_ms)),
            CODE_RESOURCE_EXHAUSTED | CODE_DEADLINE_EXCEEDED if attempt < MAX_RETRIES => {
                attempt += 1;
                tracing::debug!(session = %stream.session_id, attempt, error = %e.message, "retrying a frame");
                tokio::time::sleep(Duration::from_millis(50 * u64::from(attempt))).await;
            }
            _ => {
                return Err(Error::Server(format!(
                    "{}: session {:?} (scene {} track {} frame {frame_no}): {}",
                    stream.url, stream.session_id, tracklet.scene, tracklet.track_id, e.message
                )));
            }
        }
    }
}

/// The reply as the tracker's own output: every candidate, in proposal order, when they were
/// asked for.
fn step_output(
    reply: &proto::TrackResponse,
    want_candidates: bool,
) -> std::result::Result<StepOutput, String> {
    let pred = reply
        .r#box
        .as_ref()
        .map(box_from_proto)
        .ok_or_else(|| "the server's reply has no box".to_string())?;
    let mut candidates: Vec<(u32, Box3, f32)> = Vec::new();
    if want_candidates {
        for c in &reply.candidates {
            let b = c.r#box.as_ref().ok_or("a candidate without a box")?;
            candidates.push((c.index, box_from_proto(b), c.score));
        }
        if candidates.len() != reply.num_candidates as usize {
            return Err(format!(
                "the server returned {} of the frame's {} candidates; the best proposal needs all",
                candidates.len(),
                reply.num_candidates
            ));
        }
        candidates.sort_by_key(|c| c.0);
    }
    Ok(StepOutput {
        pred,
        score: reply.score,
        candidates: candidates.iter().map(|c| c.1).collect(),
        scores: candidates.iter().map(|c| c.2).collect(),
        confidence: reply.confidence.map(f64::from),
        state: state_from_proto(reply.state),
        features: None,
        widened: false,
    })
}
