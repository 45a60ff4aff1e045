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
use tonic::Code;

use super::connect::{Fleet, ServerHandle};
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

/// A cloud as the `Track` messages carry it: packed little-endian f32, four values a point.
pub(super) fn packed(cloud: &PointCloud) -> proto::PointCloud {
    proto::PointCloud {
        data: encode_packed(&cloud.points, 4).into(),
        num_points: cloud.points.len() as u32,
        point_dim: 4,
    }
}

fn box_from_proto(b: &proto::Box3D) -> Box3 {
    Box3::new([b.x, b.y, b.z], [b.l, b.w, b.h], b.yaw)
}

pub(super) fn elapsed_ms(since: Instant) -> f64 {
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
    check_options(options)?;
    all_records(tracklets.iter(), tracklets, options, |t, progress| {
        let source = source.clone();
        async move { track_one(fleet, source, t, options, &progress).await }
    })
    .await
}

/// Runs `units` (tracklets, scenes) `options.concurrency` at a time under one progress bar over
/// the frames of `tracklets`, and returns their records sorted as the local evaluator sorts
/// them.
pub(super) async fn all_records<U, F, Fut>(
    units: impl IntoIterator<Item = U>,
    tracklets: &[Tracklet],
    options: &FleetOptions,
    run: F,
) -> Result<Vec<FrameRecord>>
where
    F: Fn(U, ProgressBar) -> Fut,
    Fut: std::future::Future<Output = Result<Vec<FrameRecord>>>,
{
    let total: usize = tracklets.iter().map(|t| t.frames.len()).sum();
    let progress =
        crate::eval::runner::progress_bar("fleet eval", total as u64, options.run.progress);
    let per_unit: Vec<Vec<FrameRecord>> = futures_util::stream::iter(units)
        .map(|u| run(u, progress.clone()))
        .buffer_unordered(options.concurrency)
        .try_collect()
        .await?;
    progress.finish_and_clear();
    let mut records: Vec<FrameRecord> = per_unit.into_iter().flatten().collect();
    records.sort_by_key(record_order);
    Ok(records)
}

/// Refuses options no fleet run can use.
pub(super) fn check_options(options: &FleetOptions) -> Result<()> {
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
    Ok(())
}

pub(super) async fn load<S: PointSource + Send + 'static>(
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
pub(super) struct Stream {
    tx: mpsc::Sender<proto::TrackRequest>,
    rx: tonic::Streaming<proto::TrackResponse>,
    session_id: String,
    url: String,
}

/// Why a tracklet's stream stopped.
pub(super) enum Failure {
    /// The stream or its server went away (or the session moved): resumable elsewhere.
    Stream(Error),
    /// The server answered, and the answer ends the tracklet.
    Fatal(Error),
    /// A session of this id exists already (a start that reached a server before it went).
    Exists(Error),
}

impl Failure {
    pub(super) fn into_error(self) -> Error {
        match self {
            Failure::Stream(e) | Failure::Fatal(e) | Failure::Exists(e) => e,
        }
    }
}

impl Stream {
    /// Ends the session; best effort (the records are complete, and an unclosed session idles
    /// out). Waiting for the server to end the stream keeps the process from exiting with the
    /// `end` unsent.
    pub(super) async fn close(&mut self) {
        let end = proto::TrackRequest {
            kind: Some(track_request::Kind::End(proto::End {})),
        };
        if self.tx.send(end).await.is_ok() {
            let _ = tokio::time::timeout(Duration::from_secs(5), self.rx.message()).await;
        }
    }

    /// Sends one message and waits for its response; a stream-level failure is an error naming
    /// the server and the session.
    pub(super) async fn call(
        &mut self,
        request: proto::TrackRequest,
    ) -> Result<proto::TrackResponse, Failure> {
        let what = |detail: String| {
            Failure::Stream(Error::Server(format!(
                "{}: session {:?}: {detail}",
                self.url, self.session_id
            )))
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

    /// Opens session `start` on `server`: the stream and the answer to its start (for a
    /// resume, the session's last applied frame).
    async fn open(
        fleet: &Fleet,
        server: &ServerHandle,
        start: proto::Start,
    ) -> Result<(Stream, proto::TrackResponse), Failure> {
        let session_id = start.session_id.clone();
        let (tx, rx) = mpsc::channel(2);
        // Queued before the call, so the start travels with the stream's opening.
        tx.send(proto::TrackRequest {
            kind: Some(track_request::Kind::Start(start)),
        })
        .await
        .map_err(|_| Failure::Fatal(Error::Server("the request channel closed".into())))?;
        let mut client = server.client.clone();
        let request = fleet
            .request(ReceiverStream::new(rx), Some(&session_id))
            .map_err(Failure::Fatal)?;
        let refused = |what: &str, s: &tonic::Status| {
            let e = Error::Server(format!(
                "{}: {what} session {session_id:?}: {:?}: {}",
                server.url,
                s.code(),
                s.message()
            ));
            match s.code() {
                Code::AlreadyExists => Failure::Exists(e),
                // Requests and keys do not get better on another server.
                Code::InvalidArgument | Code::PermissionDenied | Code::Unauthenticated => {
                    Failure::Fatal(e)
                }
                _ => Failure::Stream(e),
            }
        };
        let response = client
            .track(request)
            .await
            .map_err(|s| refused("cannot open the Track stream of", &s))?;
        let mut stream = Stream {
            tx,
            rx: response.into_inner(),
            session_id: session_id.clone(),
            url: server.url.clone(),
        };
        let reply = match stream.rx.message().await {
            Ok(Some(r)) => r,
            Ok(None) => {
                return Err(Failure::Stream(Error::Server(format!(
                    "{}: no reply to the start of session {session_id:?}",
                    server.url
                ))));
            }
            Err(s) => return Err(refused("the server refused", &s)),
        };
        if let Some(e) = reply.error {
            return Err(Failure::Fatal(Error::Server(format!(
                "{}: start of session {session_id:?}: {}",
                server.url, e.message
            ))));
        }
        Ok((stream, reply))
    }
}

/// Starts a tracklet's session on its first server that answers, in `routes` order from
/// `at`; a start that reached a server which then went is resumed instead.
pub(super) async fn open_start(
    fleet: &Fleet,
    routes: &[&ServerHandle],
    at: &mut usize,
    start: proto::Start,
) -> Result<(Stream, proto::TrackResponse)> {
    let session_id = start.session_id.clone();
    let mut tried = 0;
    loop {
        let failure = match Stream::open(fleet, routes[*at], start.clone()).await {
            Ok(opened) => return Ok(opened),
            Err(f) => f,
        };
        match failure {
            Failure::Exists(e) if tried > 0 => {
                return fail_over(fleet, routes, at, &session_id, e).await;
            }
            Failure::Stream(e) if tried + 1 < routes.len() => {
                tracing::warn!(session = %session_id, error = %e, "starting the session on the next server");
                tried += 1;
                *at = (*at + 1) % routes.len();
            }
            other => return Err(other.into_error()),
        }
    }
}

/// How often a tracklet's session may be resumed on another server before it fails.
pub(super) const MAX_FAILOVERS: usize = 4;

/// A tracklet's session resumed on the servers after the one whose stream failed (through a
/// load balancer, the same address reaches another replica): the new stream and the answer
/// of the session's last applied frame there.
pub(super) async fn fail_over(
    fleet: &Fleet,
    routes: &[&ServerHandle],
    at: &mut usize,
    session_id: &str,
    mut cause: Error,
) -> Result<(Stream, proto::TrackResponse)> {
    for attempt in 1..=MAX_FAILOVERS {
        *at = (*at + 1) % routes.len();
        let server = routes[*at];
        tracing::warn!(session = session_id, server = %server.url, attempt, error = %cause, "resuming the session on another server");
        if attempt > 1 {
            tokio::time::sleep(Duration::from_millis(100 * attempt as u64)).await;
        }
        let resume = proto::Start {
            session_id: session_id.to_string(),
            resume: true,
            ..Default::default()
        };
        match Stream::open(fleet, server, resume).await {
            Ok(opened) => return Ok(opened),
            Err(Failure::Fatal(e) | Failure::Exists(e)) => return Err(e),
            Err(Failure::Stream(e)) => cause = e,
        }
    }
    Err(Error::Server(format!(
        "session {session_id:?} could not be resumed on any server after {MAX_FAILOVERS} tries (its servers need a shared --state-store to continue it elsewhere): {cause}"
    )))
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
    let routes = fleet.routes(&key);
    let mut at = 0;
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
        ..Default::default()
    };
    let started = Instant::now();
    let (mut stream, _) = open_start(fleet, &routes, &mut at, start).await?;
    let mut records = TrackletRecords::start(
        tracklet,
        first,
        &points,
        elapsed_ms(started),
        run.best_proposal,
        progress,
    );
    // The frames the server applied, by seq (a frame the tracker failed on is not applied,
    // so its seq is reused): what a resumed session may need again.
    let mut applied: Vec<u32> = Vec::with_capacity(rest.len());
    let mut next = 0;
    let mut failovers = 0;
    while let Some(gt) = rest.get(next) {
        let seq = applied.len() as u64 + 1;
        let points = load(&source, tracklet.scene, gt.frame).await?;
        let frame = proto::Frame {
            seq,
            timestamp_us: i64::from(gt.frame) * 100_000,
            points: Some(packed(&points)),
            oracle_box: run.oracle.then(|| box_to_proto(&gt.bbox)),
            ..Default::default()
        };
        let what = frame_of(tracklet, gt.frame);
        let (reply, latency_ms) = match send_frame(&mut stream, frame, &what).await {
            Ok(answered) => answered,
            Err(Failure::Fatal(e) | Failure::Exists(e)) => return Err(e),
            // Resumed on the next server; with one address (a load balancer) the same one,
            // which reaches another replica.
            Err(Failure::Stream(e)) if failovers < MAX_FAILOVERS => {
                failovers += 1;
                let resumed_at = Instant::now();
                let (resumed, last) = fail_over(fleet, &routes, &mut at, &session_id, e).await?;
                stream = resumed;
                match last.seq.cmp(&seq) {
                    // The frame in flight was applied before its server went: its answer is
                    // the resumed session's last.
                    std::cmp::Ordering::Equal => (last, elapsed_ms(resumed_at)),
                    std::cmp::Ordering::Greater => {
                        return Err(Error::Server(format!(
                            "session {session_id:?} resumed at seq {}, past the {seq} sent",
                            last.seq
                        )));
                    }
                    std::cmp::Ordering::Less => {
                        // The store may be behind (it was unreachable): replay what it lacks.
                        replay(
                            &mut stream,
                            &source,
                            tracklet,
                            &applied,
                            last.seq,
                            run.oracle,
                        )
                        .await?;
                        continue;
                    }
                }
            }
            Err(Failure::Stream(e)) => return Err(e),
        };
        let result = match &reply.error {
            Some(e) => Err(e.message.clone()),
            None => {
                // Applied by the server, even if the check below rejects it: the next frame
                // moves on.
                applied.push(gt.frame);
                step_result(Answer::from(&reply), run.best_proposal)
            }
        };
        records.frame(gt, &points, result, latency_ms);
        next += 1;
    }
    stream.close().await;
    Ok(records.finish())
}

/// Sends again the applied frames after seq `from` (their answers were recorded already and
/// are the same: the session continues exactly).
async fn replay<S: PointSource + Send + 'static>(
    stream: &mut Stream,
    source: &Arc<S>,
    tracklet: &Tracklet,
    applied: &[u32],
    from: u64,
    oracle: bool,
) -> Result<()> {
    for (i, &frame_no) in applied.iter().enumerate().skip(from as usize) {
        let points = load(source, tracklet.scene, frame_no).await?;
        let gt = tracklet
            .frames
            .iter()
            .find(|f| f.frame == frame_no)
            .ok_or_else(|| Error::Server(format!("frame {frame_no} is not in the tracklet")))?;
        let frame = proto::Frame {
            seq: i as u64 + 1,
            timestamp_us: i64::from(frame_no) * 100_000,
            points: Some(packed(&points)),
            oracle_box: oracle.then(|| box_to_proto(&gt.bbox)),
            ..Default::default()
        };
        send_frame(stream, frame, &frame_of(tracklet, frame_no))
            .await
            .map_err(Failure::into_error)?;
    }
    Ok(())
}

/// Where a frame belongs, for error messages.
fn frame_of(tracklet: &Tracklet, frame_no: u32) -> String {
    format!(
        "scene {} track {} frame {frame_no}",
        tracklet.scene, tracklet.track_id
    )
}

/// Sends a frame until it is answered with a result or a tracker failure: an overloaded or
/// stale frame (not applied) is resent after a pause; any other in-band error is fatal.
pub(super) async fn send_frame(
    stream: &mut Stream,
    frame: proto::Frame,
    what: &str,
) -> Result<(proto::TrackResponse, f64), Failure> {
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
                return Err(Failure::Fatal(Error::Server(format!(
                    "{}: session {:?} ({what}): {}",
                    stream.url, stream.session_id, e.message
                ))));
            }
        }
    }
}

/// One target's answer as the evaluator reads it: a single-target response, or one line of a
/// multi-target response.
pub(super) struct Answer<'a> {
    pub r#box: Option<&'a proto::Box3D>,
    pub score: f32,
    pub candidates: &'a [proto::Candidate],
    pub num_candidates: u32,
    pub confidence: Option<f32>,
    pub state: i32,
}

/// An answer read from a message that names its fields alike.
macro_rules! answer_from {
    ($message:ty) => {
        impl<'a> From<&'a $message> for Answer<'a> {
            fn from(r: &'a $message) -> Answer<'a> {
                Answer {
                    r#box: r.r#box.as_ref(),
                    score: r.score,
                    candidates: &r.candidates,
                    num_candidates: r.num_candidates,
                    confidence: r.confidence,
                    state: r.state,
                }
            }
        }
    };
}

answer_from!(proto::TrackResponse);
answer_from!(proto::TargetResult);

/// The answer as the tracker's own output (checked as the local evaluator checks it), with
/// how many candidates were scored: every candidate, in proposal order, when they were asked
/// for.
pub(super) fn step_result(
    answer: Answer<'_>,
    want_candidates: bool,
) -> std::result::Result<(StepOutput, usize), String> {
    let n = answer.num_candidates as usize;
    step_output(answer, want_candidates)
        .and_then(|out| checked(out).map_err(|e| e.to_string()))
        .map(|out| (out, n))
}

fn step_output(
    reply: Answer<'_>,
    want_candidates: bool,
) -> std::result::Result<StepOutput, String> {
    let pred = reply
        .r#box
        .map(box_from_proto)
        .ok_or_else(|| "the server's reply has no box".to_string())?;
    let mut candidates: Vec<(u32, Box3, f32)> = Vec::new();
    if want_candidates {
        for c in reply.candidates {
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
