//! The gRPC transport: the `bevtrack.v1.Tracker` service over [`Service`], and the
//! interceptor that resolves the caller's tenant from its Bearer API key.

use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use crate::geometry::Box3;
use crate::kitti::ObjectClass;
use crate::tracker::TrackState;

use super::auth::{Auth, Tenant};
use super::error::ServiceError;
use super::input::{
    InputLimits, decode_packed, parse_choice, session_candidates, validate_box,
    validate_session_id, validate_target_id, validate_top_k,
};
use super::proto::{self, track_request};
use super::service::{FrameInput, FrameTicket, Service, StartInput};
use super::session::{ReplyBody, Session, Timing, TrackReply};
use super::target::TargetReply;
use super::target_input::{TargetInput, TargetSettings};
use super::until_true;

pub struct TrackerService {
    svc: Arc<Service>,
}

impl TrackerService {
    pub fn new(svc: Arc<Service>) -> TrackerService {
        TrackerService { svc }
    }
}

pub fn box_to_proto(b: &Box3) -> proto::Box3D {
    proto::Box3D {
        x: b.x,
        y: b.y,
        z: b.z,
        l: b.l,
        w: b.w,
        h: b.h,
        yaw: b.yaw,
    }
}

fn box_from_proto(
    field: &str,
    b: Option<proto::Box3D>,
    limits: InputLimits,
) -> Result<Box3, ServiceError> {
    let b = b.ok_or_else(|| ServiceError::InvalidArgument(format!("{field} is missing")))?;
    validate_box(
        field,
        Box3::new([b.x, b.y, b.z], [b.l, b.w, b.h], b.yaw),
        limits,
    )
}

fn points_from_proto(
    field: &str,
    p: Option<proto::PointCloud>,
    limits: InputLimits,
) -> Result<crate::geometry::PointCloud, ServiceError> {
    let p = p.ok_or_else(|| ServiceError::InvalidArgument(format!("{field} is missing")))?;
    decode_packed(field, &p.data, p.num_points, p.point_dim, limits)
}

pub fn parse_class(field: &str, text: &str) -> Result<Option<ObjectClass>, ServiceError> {
    if text.is_empty() {
        return Ok(None);
    }
    text.parse::<ObjectClass>().map(Some).map_err(|_| {
        ServiceError::InvalidArgument(format!(
            "{field} {text:?} is not a KITTI class (Car, Van, Truck, Pedestrian, Person_sitting, Cyclist, Tram, Misc)"
        ))
    })
}

/// A stream's or CreateSession's `start`, decoded and validated against `limits`.
pub fn start_from_proto(s: proto::Start, limits: InputLimits) -> Result<StartInput, ServiceError> {
    let session_id = if s.session_id.is_empty() {
        None
    } else {
        validate_session_id(&s.session_id)?;
        Some(s.session_id)
    };
    let multi_target = s.multi_target || !s.targets.is_empty();
    check_target_count("start.targets", s.targets.len(), limits)?;
    let settings = TargetSettings {
        class: parse_class("start.object_class", &s.object_class)?,
        seed: s.seed,
        top_k: Some(validate_top_k("start.top_k", s.top_k)?),
        search: parse_choice("start.search", s.search.as_deref())?,
        candidates: s.candidates.map(session_candidates).transpose()?,
        aggregation: parse_choice("start.aggregation", s.aggregation.as_deref())?,
        scorer: parse_choice("start.scorer", s.scorer.as_deref())?,
        reacquire: parse_choice("start.reacquire", s.reacquire.as_deref())?,
    };
    let targets = if multi_target {
        if s.init_box.is_some() {
            return Err(ServiceError::InvalidArgument(
                "start.init_box is set beside start.targets: a multi-target session's boxes are its targets' init_box; leave start.init_box unset".to_string(),
            ));
        }
        s.targets
            .into_iter()
            .enumerate()
            .map(|(i, t)| target_from_proto(&format!("start.targets[{i}]"), t, limits))
            .collect::<Result<Vec<_>, _>>()?
    } else {
        vec![TargetInput {
            id: String::new(),
            init_box: box_from_proto("start.init_box", s.init_box, limits)?,
            settings: TargetSettings::default(),
        }]
    };
    Ok(StartInput {
        session_id,
        points: points_from_proto("start.init_points", s.init_points, limits)?,
        settings,
        targets,
        multi_target,
    })
}

/// Refuses a list of more targets than a session may follow, before any is decoded.
pub fn check_target_count(field: &str, n: usize, limits: InputLimits) -> Result<(), ServiceError> {
    if n > limits.max_targets {
        return Err(ServiceError::InvalidArgument(format!(
            "{field} lists {n} targets; a session may follow at most {} (--max-targets-per-session)",
            limits.max_targets
        )));
    }
    Ok(())
}

/// A start's or an added target, decoded and validated.
pub fn target_from_proto(
    field: &str,
    t: proto::Target,
    limits: InputLimits,
) -> Result<TargetInput, ServiceError> {
    validate_target_id(&format!("{field}.target_id"), &t.target_id)?;
    let f = |name: &str| format!("{field}.{name}");
    Ok(TargetInput {
        init_box: box_from_proto(&f("init_box"), t.init_box, limits)?,
        settings: TargetSettings {
            class: parse_class(&f("object_class"), &t.object_class)?,
            seed: t.seed,
            top_k: t
                .top_k
                .map(|k| validate_top_k(&f("top_k"), k))
                .transpose()?,
            search: parse_choice(&f("search"), t.search.as_deref())?,
            candidates: t.candidates.map(session_candidates).transpose()?,
            aggregation: parse_choice(&f("aggregation"), t.aggregation.as_deref())?,
            scorer: parse_choice(&f("scorer"), t.scorer.as_deref())?,
            reacquire: parse_choice(&f("reacquire"), t.reacquire.as_deref())?,
        },
        id: t.target_id,
    })
}

/// A `frame`, decoded and validated against `limits`; `top_k` is TrackFrame's override.
pub fn frame_from_proto(
    f: proto::Frame,
    top_k: Option<u32>,
    limits: InputLimits,
) -> Result<FrameInput, ServiceError> {
    check_target_count("frame.add_targets", f.add_targets.len(), limits)?;
    check_target_count("frame.drop_targets", f.drop_targets.len(), limits)?;
    check_target_count("frame.target_oracles", f.target_oracles.len(), limits)?;
    check_target_count("frame.hold_targets", f.hold_targets.len(), limits)?;
    for id in &f.drop_targets {
        validate_target_id("frame.drop_targets", id)?;
    }
    for id in &f.hold_targets {
        validate_target_id("frame.hold_targets", id)?;
    }
    let add_targets = f
        .add_targets
        .into_iter()
        .enumerate()
        .map(|(i, t)| target_from_proto(&format!("frame.add_targets[{i}]"), t, limits))
        .collect::<Result<Vec<_>, _>>()?;
    let target_oracles = f
        .target_oracles
        .into_iter()
        .enumerate()
        .map(|(i, o)| {
            let field = format!("frame.target_oracles[{i}]");
            validate_target_id(&format!("{field}.target_id"), &o.target_id)?;
            let b = box_from_proto(&format!("{field}.oracle_box"), o.oracle_box, limits)?;
            Ok((o.target_id, b))
        })
        .collect::<Result<Vec<_>, ServiceError>>()?;
    Ok(FrameInput {
        seq: f.seq,
        timestamp_us: f.timestamp_us,
        points: points_from_proto("frame.points", f.points, limits)?,
        top_k: top_k.map(|k| validate_top_k("top_k", k)).transpose()?,
        oracle: f
            .oracle_box
            .map(|b| box_from_proto("frame.oracle_box", Some(b), limits))
            .transpose()?,
        drop_targets: f.drop_targets,
        add_targets,
        target_oracles,
        hold_targets: f.hold_targets,
    })
}

/// A `CreateSession` request's start, decoded and validated against `limits`.
pub fn create_from_proto(
    request: proto::CreateSessionRequest,
    limits: InputLimits,
) -> Result<StartInput, ServiceError> {
    let start = request
        .start
        .ok_or_else(|| ServiceError::InvalidArgument("start is missing".to_string()))?;
    start_from_proto(start, limits)
}

/// A `TrackFrame` request's session id (checked), frame (present, not yet decoded: that waits
/// for the frame's admission) and `top_k` override.
pub fn unary_frame(
    request: proto::TrackFrameRequest,
) -> Result<(String, proto::Frame, Option<u32>), ServiceError> {
    validate_session_id(&request.session_id)?;
    let frame = request
        .frame
        .ok_or_else(|| ServiceError::InvalidArgument("frame is missing".to_string()))?;
    Ok((request.session_id, frame, request.top_k))
}

/// Admits a frame of `session` (see [`Service::admit_frame`]) and decodes it.
fn admit_and_decode(
    svc: &Service,
    session: Arc<Session>,
    frame: proto::Frame,
    top_k: Option<u32>,
    received: Instant,
) -> Result<(FrameTicket, FrameInput), ServiceError> {
    let mut ticket = svc.admit_frame(session, received)?;
    let input = frame_from_proto(frame, top_k, svc.limits())?;
    ticket.mark_decoded();
    Ok((ticket, input))
}

fn duration_us(d: Duration) -> u64 {
    u64::try_from(d.as_micros()).unwrap_or(u64::MAX)
}

fn timing_to_proto(t: &Timing) -> proto::Timing {
    proto::Timing {
        queue_us: duration_us(t.queue),
        inference_us: duration_us(t.inference),
        total_us: duration_us(t.total),
    }
}

fn candidates_to_proto(candidates: &[(Box3, f32, u32)]) -> Vec<proto::Candidate> {
    candidates
        .iter()
        .map(|(b, s, i)| proto::Candidate {
            r#box: Some(box_to_proto(b)),
            score: *s,
            index: *i,
        })
        .collect()
}

fn frame_error(e: &ServiceError) -> proto::FrameError {
    proto::FrameError {
        code: e.grpc_code() as i32,
        message: e.to_string(),
    }
}

/// Sets a result's fields on a message that names them alike (a single-target
/// `TrackResponse`, a multi-target `TargetResult` line).
macro_rules! set_result {
    ($message:expr, $result:expr) => {{
        let (m, r) = (&mut $message, $result);
        m.r#box = Some(box_to_proto(&r.pred));
        m.score = r.score;
        m.candidates = candidates_to_proto(&r.candidates);
        m.num_candidates = r.num_candidates;
        m.confidence = r.confidence;
        m.state = state_to_proto(r.state) as i32;
    }};
}

fn target_to_proto(t: &TargetReply) -> proto::TargetResult {
    let mut line = proto::TargetResult {
        target_id: t.id.to_string(),
        joined: t.joined,
        ..Default::default()
    };
    match &t.result {
        Ok(r) => {
            set_result!(line, r);
            line.timing = Some(timing_to_proto(&r.timing));
        }
        Err(e) => line.error = Some(frame_error(e)),
    }
    line
}

pub fn reply_to_proto(r: &TrackReply) -> proto::TrackResponse {
    let mut response = proto::TrackResponse {
        session_id: r.session_id.to_string(),
        seq: r.seq,
        timestamp_us: r.timestamp_us,
        timing: Some(timing_to_proto(&r.timing)),
        batch_size: r.batch_size,
        ..Default::default()
    };
    match &r.body {
        ReplyBody::Single(t) => set_result!(response, t),
        ReplyBody::Multi(lines) => response.targets = lines.iter().map(target_to_proto).collect(),
    }
    response
}

pub fn state_to_proto(s: TrackState) -> proto::TrackState {
    match s {
        TrackState::Tracking => proto::TrackState::Tracking,
        TrackState::Lost => proto::TrackState::Lost,
        TrackState::Reacquired => proto::TrackState::Reacquired,
    }
}

/// A reply's state; an unset one (a server before states existed) is TRACKING.
pub fn state_from_proto(s: i32) -> TrackState {
    match proto::TrackState::try_from(s) {
        Ok(proto::TrackState::Lost) => TrackState::Lost,
        Ok(proto::TrackState::Reacquired) => TrackState::Reacquired,
        _ => TrackState::Tracking,
    }
}

fn error_response(session_id: &str, seq: u64, e: &ServiceError) -> proto::TrackResponse {
    proto::TrackResponse {
        session_id: session_id.to_string(),
        seq,
        error: Some(frame_error(e)),
        ..Default::default()
    }
}

pub fn session_info(s: &Session) -> proto::SessionInfo {
    let summary = s.summary();
    proto::SessionInfo {
        session_id: s.id.to_string(),
        object_class: s.class.map(|c| c.as_str().to_string()).unwrap_or_default(),
        last_seq: summary.last_seq,
        last_box: Some(box_to_proto(&summary.last_box)),
        last_score: summary.last_score,
        frames: summary.frames,
        idle_seconds: summary.last_active.elapsed().as_secs_f64(),
        seed: s.seed,
        top_k: s.top_k,
        last_confidence: summary.last_confidence,
        state: state_to_proto(summary.state) as i32,
        targets: if s.multi_target {
            summary
                .targets
                .iter()
                .map(|t| proto::TargetInfo {
                    target_id: t.id.to_string(),
                    object_class: t.class.map(|c| c.as_str().to_string()).unwrap_or_default(),
                    last_box: Some(box_to_proto(&t.last.pred)),
                    last_score: t.last.score,
                    last_confidence: t.last.confidence,
                    state: state_to_proto(t.last.state) as i32,
                })
                .collect()
        } else {
            Vec::new()
        },
    }
}

/// How much before the client's deadline the service gives up on a unary frame: tonic's own
/// `GrpcTimeout` layer fires at the deadline itself and answers CANCELLED ("Timeout expired"),
/// while the gRPC spec (and clients) expect DEADLINE_EXCEEDED, so the service answers first.
const DEADLINE_MARGIN: Duration = Duration::from_millis(5);

/// The client's deadline from the `grpc-timeout` header ("<digits><H|M|S|m|u|n>"), less
/// [`DEADLINE_MARGIN`].
fn grpc_deadline(metadata: &tonic::metadata::MetadataMap, received: Instant) -> Option<Instant> {
    let text = metadata.get("grpc-timeout")?.to_str().ok()?;
    let (digits, unit) = text.split_at(text.len().checked_sub(1)?);
    let n: u64 = digits.parse().ok()?;
    let d = match unit {
        "H" => Duration::from_secs(n.saturating_mul(3600)),
        "M" => Duration::from_secs(n.saturating_mul(60)),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    };
    received.checked_add(d.saturating_sub(DEADLINE_MARGIN))
}

/// What [`Authenticate`] made of the request's key.
#[derive(Clone)]
enum Caller {
    Known(Tenant),
    Refused,
}

const REFUSED_KEY: &str = "missing or wrong API key: send `authorization: Bearer <key>`";

/// The tenant [`Authenticate`] put on the request, or the refusal of its key.
fn caller<T>(request: &Request<T>) -> Result<Tenant, ServiceError> {
    match request.extensions().get::<Caller>() {
        Some(Caller::Known(tenant)) => Ok(tenant.clone()),
        Some(Caller::Refused) => Err(ServiceError::Unauthenticated(REFUSED_KEY.to_string())),
        None => Err(ServiceError::Internal(
            "the request has no tenant: the Tracker service runs without its authentication interceptor"
                .to_string(),
        )),
    }
}

/// How long a refused `Track` stream waits for the client's first message.
const REFUSED_STREAM_WAIT: Duration = Duration::from_secs(5);

/// A `Track` stream whose key was refused: the refusal comes after the client's first message.
/// Refused at once, the stream is reset while the client is still writing its start, and a
/// client's gRPC library may then report its own failed write (INTERNAL) instead of the status.
fn refused_stream(
    mut inbound: Streaming<proto::TrackRequest>,
    error: ServiceError,
) -> ResponseStream {
    let (tx, rx) = mpsc::channel(1);
    tokio::spawn(async move {
        let _ = tokio::time::timeout(REFUSED_STREAM_WAIT, inbound.message()).await;
        let _ = tx.send(Err(Status::from(error))).await;
    });
    Box::pin(ReceiverStream::new(rx))
}

type ResponseStream =
    Pin<Box<dyn tokio_stream::Stream<Item = Result<proto::TrackResponse, Status>> + Send>>;

#[tonic::async_trait]
impl proto::tracker_server::Tracker for TrackerService {
    type TrackStream = ResponseStream;

    async fn track(
        &self,
        request: Request<Streaming<proto::TrackRequest>>,
    ) -> Result<Response<Self::TrackStream>, Status> {
        let tenant = match caller(&request) {
            Ok(tenant) => tenant,
            Err(e @ ServiceError::Unauthenticated(_)) => {
                return Ok(Response::new(refused_stream(request.into_inner(), e)));
            }
            Err(e) => return Err(e.into()),
        };
        let inbound = request.into_inner();
        let (tx, rx) = mpsc::channel(4);
        tokio::spawn(run_stream(self.svc.clone(), tenant, inbound, tx));
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn create_session(
        &self,
        request: Request<proto::CreateSessionRequest>,
    ) -> Result<Response<proto::SessionInfo>, Status> {
        let svc = &self.svc;
        let tenant = caller(&request)?;
        let input = create_from_proto(request.into_inner(), svc.limits())?;
        let session = svc.create_session(&tenant, input).await?;
        Ok(Response::new(session_info(&session)))
    }

    async fn track_frame(
        &self,
        request: Request<proto::TrackFrameRequest>,
    ) -> Result<Response<proto::TrackResponse>, Status> {
        let received = Instant::now();
        let client_deadline = grpc_deadline(request.metadata(), received);
        let tenant = caller(&request)?;
        let svc = &self.svc;
        let deadline = svc.frame_deadline(received, client_deadline);
        let req = request.into_inner();
        let admitted = match unary_frame(req) {
            // A frame for a session another server started is taken over from the store.
            Ok((id, frame, top_k)) => match svc.session_or_take_over(&tenant, &id).await {
                Ok(session) => admit_and_decode(svc, session, frame, top_k, received),
                Err(e) => Err(e),
            },
            Err(e) => Err(e),
        };
        let (ticket, input) = admitted.inspect_err(|e| svc.metrics.frame_rejected(e))?;
        let track = svc.track(ticket, input, deadline);
        let reply = match client_deadline {
            None => track.await?,
            Some(d) => tokio::time::timeout_at(d.into(), track)
                .await
                .map_err(|_| {
                    ServiceError::DeadlineExceeded(
                        "the client's deadline (grpc-timeout) passed before the frame was tracked"
                            .to_string(),
                    )
                })??,
        };
        Ok(Response::new(reply_to_proto(&reply)))
    }

    async fn get_session(
        &self,
        request: Request<proto::GetSessionRequest>,
    ) -> Result<Response<proto::SessionInfo>, Status> {
        let tenant = caller(&request)?;
        let session = self
            .svc
            .session_for(&tenant, &request.into_inner().session_id)?;
        Ok(Response::new(session_info(&session)))
    }

    async fn list_sessions(
        &self,
        request: Request<proto::ListSessionsRequest>,
    ) -> Result<Response<proto::ListSessionsResponse>, Status> {
        let tenant = caller(&request)?;
        let sessions = self
            .svc
            .sessions_of(&tenant)
            .iter()
            .map(|s| session_info(s))
            .collect();
        Ok(Response::new(proto::ListSessionsResponse { sessions }))
    }

    async fn close_session(
        &self,
        request: Request<proto::CloseSessionRequest>,
    ) -> Result<Response<proto::SessionInfo>, Status> {
        let tenant = caller(&request)?;
        let session = self
            .svc
            .close_session(&tenant, &request.into_inner().session_id)?;
        Ok(Response::new(session_info(&session)))
    }
}

fn draining_status() -> Status {
    ServiceError::Unavailable(
        "the server is draining; resume the session on another server (start with resume = true)"
            .to_string(),
    )
    .into()
}

/// Opens (or resumes) the stream's session from its first message.
async fn open_stream_session(
    svc: &Service,
    tenant: &Tenant,
    first: Result<Option<proto::TrackRequest>, Status>,
) -> Result<Option<(Arc<Session>, TrackReply)>, Status> {
    let start = match first? {
        None => return Ok(None),
        Some(proto::TrackRequest {
            kind: Some(track_request::Kind::Start(start)),
        }) => start,
        Some(_) => {
            return Err(ServiceError::InvalidArgument(
                "the first message of a Track stream must be `start`".to_string(),
            )
            .into());
        }
    };
    if start.resume {
        if svc.is_draining() {
            return Err(draining_status());
        }
        let session = svc.resume_session(tenant, &start.session_id).await?;
        session.touch();
        let reply = session.last_reply().await;
        return Ok(Some((session, reply)));
    }
    let input = start_from_proto(start, svc.limits())?;
    let session = svc.create_session(tenant, input).await?;
    let reply = session.last_reply().await;
    Ok(Some((session, reply)))
}

type Outbound = mpsc::Sender<Result<proto::TrackResponse, Status>>;

async fn run_stream(
    svc: Arc<Service>,
    tenant: Tenant,
    mut inbound: Streaming<proto::TrackRequest>,
    tx: Outbound,
) {
    let drain = svc.drain_signal();
    let first = tokio::select! {
        _ = until_true(drain.clone()) => {
            let _ = tx.send(Err(draining_status())).await;
            return;
        }
        m = inbound.message() => m,
    };
    let (session, start_reply) = match open_stream_session(&svc, &tenant, first).await {
        Ok(Some(opened)) => opened,
        Ok(None) => return,
        Err(status) => {
            let _ = tx.send(Err(status)).await;
            return;
        }
    };
    let id = session.id.clone();
    if tx.send(Ok(reply_to_proto(&start_reply))).await.is_err() {
        return;
    }
    // The reader decodes frame n + 1 while frame n steps, so a client that sends ahead does
    // not wait for the decode; one message waits between them, within the session's
    // MAX_PENDING_FRAMES_PER_SESSION, and only while the server has a read-ahead place.
    let (ahead, mut arrived) = mpsc::channel(1);
    let _reader = AbortOnDrop(tokio::spawn(read_ahead(
        svc.clone(),
        session,
        inbound,
        ahead,
    )));
    loop {
        // A frame already being tracked finishes before the drain ends the stream.
        let next = tokio::select! {
            biased;
            _ = until_true(drain.clone()) => {
                let _ = tx.send(Err(draining_status())).await;
                return;
            }
            m = arrived.recv() => m,
        };
        let Some((next, turn)) = next else {
            // The client went away; the session stays until it is resumed or idles out.
            return;
        };
        let (seq, admitted, deadline) = match next {
            Arrival::Frame {
                seq,
                admitted,
                deadline,
            } => (seq, admitted, deadline),
            Arrival::Unexpected(e) => {
                if tx.send(Ok(error_response(&id, 0, &e))).await.is_err() {
                    return;
                }
                continue;
            }
            Arrival::End => {
                // End message or half-close: the client is done with the session.
                let _ = svc.close_session(&tenant, &id);
                return;
            }
            Arrival::Unparsable(status) => {
                // The session stays, to be resumed.
                let _ = tx.send(Err(status)).await;
                return;
            }
        };
        let tracked = match *admitted {
            Ok((ticket, input)) => svc.track(ticket, input, deadline).await,
            Err(e) => {
                svc.metrics.frame_rejected(&e);
                Err(e)
            }
        };
        // Answered: the next message the client sends after reading this is not read ahead.
        drop(turn);
        let response = match tracked {
            Ok(reply) => Ok(reply_to_proto(&reply)),
            Err(e) if e.is_recoverable_in_stream() => Ok(error_response(&id, seq, &e)),
            Err(e) => Err(Status::from(e)),
        };
        let fatal = response.is_err();
        if tx.send(response).await.is_err() || fatal {
            return;
        }
    }
}

/// What a stream's reader hands its tracking loop, in the order the client sent it.
enum Arrival {
    Frame {
        seq: u64,
        admitted: Box<Result<(FrameTicket, FrameInput), ServiceError>>,
        deadline: Instant,
    },
    Unexpected(ServiceError),
    End,
    /// A message that did not parse (src/server/codec.rs): the stream ends with its status.
    Unparsable(Status),
}

struct AbortOnDrop(tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// Reads, admits and decodes a stream's messages one ahead of its tracking loop. A place in
/// `ahead` is taken before a message is read, so no more than one decoded frame waits; and
/// each message holds a turn until it is answered: the stream's own (free when nothing of it
/// is in flight) or, for a message that arrives while its last frame is unanswered, one of
/// the server's read-ahead places. Without a free one, the next message is read once the last
/// is answered, as if the client did not send ahead.
async fn read_ahead(
    svc: Arc<Service>,
    session: Arc<Session>,
    mut inbound: Streaming<proto::TrackRequest>,
    ahead: mpsc::Sender<(Arrival, OwnedSemaphorePermit)>,
) {
    let own = Arc::new(Semaphore::new(1));
    loop {
        let Ok(place) = ahead.reserve().await else {
            return;
        };
        let (message, turn) = match own.clone().try_acquire_owned() {
            Ok(turn) => (inbound.message().await, turn),
            Err(_) => match svc.try_read_ahead() {
                // Read ahead only what comes while the last frame is in flight: a place is not
                // held while the stream waits on its client.
                Some(place) => tokio::select! {
                    turn = own.clone().acquire_owned() => {
                        drop(place);
                        let Ok(turn) = turn else { return };
                        (inbound.message().await, turn)
                    }
                    message = inbound.message() => {
                        svc.metrics.frames_read_ahead.inc();
                        (message, place)
                    }
                },
                None => {
                    let Ok(turn) = own.clone().acquire_owned().await else {
                        return;
                    };
                    (inbound.message().await, turn)
                }
            },
        };
        let received = Instant::now();
        let arrival = match message {
            Ok(Some(proto::TrackRequest {
                kind: Some(track_request::Kind::Frame(frame)),
            })) => Arrival::Frame {
                seq: frame.seq,
                deadline: svc.frame_deadline(received, None),
                admitted: Box::new(admit_and_decode(
                    &svc,
                    session.clone(),
                    frame,
                    None,
                    received,
                )),
            },
            Ok(Some(proto::TrackRequest {
                kind: Some(track_request::Kind::End(_)),
            }))
            | Ok(None) => Arrival::End,
            Ok(Some(other)) => {
                let what = if other.kind.is_some() {
                    "a second `start`"
                } else {
                    "an empty message"
                };
                Arrival::Unexpected(ServiceError::InvalidArgument(format!(
                    "unexpected {what} on the stream of session {:?}; send `frame` or `end`",
                    session.id
                )))
            }
            Err(status) if status.code() == tonic::Code::InvalidArgument => {
                Arrival::Unparsable(status)
            }
            Err(status) => {
                tracing::debug!(session = %session.id, %status, "track stream broke");
                return;
            }
        };
        let last = matches!(arrival, Arrival::End | Arrival::Unparsable(_));
        place.send((arrival, turn));
        if last {
            return;
        }
    }
}

/// Resolves the caller's tenant from `authorization: Bearer <key>` and puts it on the request
/// for the handlers, which refuse a missing or unknown key when keys are configured.
#[derive(Clone)]
pub struct Authenticate {
    auth: Arc<Auth>,
}

impl Authenticate {
    pub fn new(auth: Arc<Auth>) -> Authenticate {
        Authenticate { auth }
    }
}

impl tonic::service::Interceptor for Authenticate {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        let header = request
            .metadata()
            .get("authorization")
            .and_then(|v| v.to_str().ok());
        let caller = match self.auth.identify(header) {
            Some(tenant) => Caller::Known(tenant),
            None => Caller::Refused,
        };
        request.extensions_mut().insert(caller);
        Ok(request)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grpc_timeout_header_parses_every_unit() {
        let now = Instant::now();
        let mut md = tonic::metadata::MetadataMap::new();
        for (text, expect) in [
            ("5S", Duration::from_secs(5)),
            ("250m", Duration::from_millis(250)),
            ("2M", Duration::from_secs(120)),
            ("1H", Duration::from_secs(3600)),
            ("700u", Duration::from_micros(700)),
            ("9n", Duration::from_nanos(9)),
        ] {
            md.insert("grpc-timeout", text.parse().unwrap());
            let want = now + expect.saturating_sub(DEADLINE_MARGIN);
            assert_eq!(grpc_deadline(&md, now), Some(want), "{text}");
        }
        md.insert("grpc-timeout", "5x".parse().unwrap());
        assert_eq!(grpc_deadline(&md, now), None);
    }

    #[test]
    fn the_interceptor_puts_the_callers_tenant_on_the_request() {
        use tonic::service::Interceptor;
        let settings = super::super::ServiceSettings {
            api_key: Some("s3cret".into()),
            ..Default::default()
        };
        let mut check = Authenticate::new(Arc::new(Auth::from_settings(&settings).unwrap()));
        let mut request = Request::new(());
        request
            .metadata_mut()
            .insert("authorization", "Bearer s3cret".parse().unwrap());
        let request = check.call(request).unwrap();
        assert_eq!(caller(&request).unwrap().name(), "default");
        // A wrong key passes the interceptor marked refused: the handler answers it (a stream
        // after the client's first message).
        let refused = check.call(Request::new(())).unwrap();
        let Err(ServiceError::Unauthenticated(why)) = caller(&refused) else {
            panic!("a request without a key is refused");
        };
        assert!(why.contains("API key"), "{why}");
        assert!(matches!(
            caller(&Request::new(())),
            Err(ServiceError::Internal(_))
        ));
    }

    #[test]
    fn service_name_matches_the_proto() {
        use tonic::server::NamedService;
        assert_eq!(
            <proto::tracker_server::TrackerServer<TrackerService> as NamedService>::NAME,
            super::super::service::TRACKER_SERVICE
        );
    }
}
