//! The HTTP transport: JSON REST mirroring the unary gRPC API, health probes, model metadata
//! and Prometheus metrics, and the live page (`page`). Health, models, metrics and the page
//! (which holds no data) stay open when API keys are set.

use std::sync::Arc;
use std::time::Instant;

use axum::body::{Body, Bytes};
use axum::extract::{DefaultBodyLimit, Extension, Path, Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use http_body_util::{BodyExt, LengthLimitError, Limited};
use serde::{Deserialize, Serialize};

use super::auth::{Auth, Tenant};
use super::error::ServiceError;
use super::input::InputLimits;
use super::json_body::{JsonBox, parse_create_body, parse_frame_body};
use super::service::Service;
use super::session::{ReplyBody, Session, Timing, TrackReply};
use super::target::TargetReply;
use crate::tracker::TrackState;

#[derive(Debug, Serialize, Deserialize)]
pub struct JsonSession {
    pub session_id: String,
    pub object_class: Option<String>,
    pub last_seq: u64,
    pub last_box: JsonBox,
    pub last_score: f32,
    pub frames: u64,
    pub idle_seconds: f64,
    /// Frames per second since the session's first frame (0 before the second).
    #[serde(default)]
    pub frame_rate_hz: f64,
    pub seed: u64,
    pub top_k: u32,
    /// The last frame's confidence (null on seq 0 and without a calibration) and state.
    #[serde(default)]
    pub last_confidence: Option<f32>,
    #[serde(default)]
    pub state: TrackState,
    /// A multi-target session's targets and their last results (the fields above show its
    /// first target's); absent for a single-target session.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub targets: Vec<JsonTargetInfo>,
}

#[derive(Debug, Serialize, Deserialize)]
pub struct JsonTargetInfo {
    pub target_id: String,
    pub object_class: Option<String>,
    pub last_box: JsonBox,
    pub last_score: f32,
    #[serde(default)]
    pub last_confidence: Option<f32>,
    #[serde(default)]
    pub state: TrackState,
}

impl From<&Session> for JsonSession {
    fn from(s: &Session) -> JsonSession {
        let summary = s.summary();
        JsonSession {
            session_id: s.id.to_string(),
            object_class: s.class.map(|c| c.as_str().to_string()),
            last_seq: summary.last_seq,
            last_box: JsonBox::from(&summary.last_box),
            last_score: summary.last_score,
            frames: summary.frames,
            idle_seconds: summary.last_active.elapsed().as_secs_f64(),
            frame_rate_hz: summary.frame_rate_hz(),
            seed: s.seed,
            top_k: s.top_k,
            last_confidence: summary.last_confidence,
            state: summary.state,
            targets: summary
                .targets
                .iter()
                .filter(|_| s.multi_target)
                .map(|t| JsonTargetInfo {
                    target_id: t.id.to_string(),
                    object_class: t.class.map(|c| c.as_str().to_string()),
                    last_box: JsonBox::from(&t.last.pred),
                    last_score: t.last.score,
                    last_confidence: t.last.confidence,
                    state: t.last.state,
                })
                .collect(),
        }
    }
}

#[derive(Debug, Serialize, Deserialize)]
pub struct JsonCandidate {
    #[serde(rename = "box")]
    pub bbox: JsonBox,
    pub score: f32,
}

#[derive(Debug, Serialize, Deserialize)]
pub struct JsonTiming {
    pub queue_us: u64,
    pub inference_us: u64,
    pub total_us: u64,
}

#[derive(Debug, Serialize, Deserialize)]
pub struct JsonTrackResponse {
    pub session_id: String,
    pub seq: u64,
    pub timestamp_us: i64,
    /// A single-target session's result (its fields at the top level); absent from a
    /// multi-target session's answer, which has `targets`.
    #[serde(flatten, default, skip_serializing_if = "Option::is_none")]
    pub single: Option<JsonSingleResult>,
    pub timing: JsonTiming,
    pub batch_size: u32,
    /// A multi-target session's answer, one line per target (the gRPC `TargetResult`s).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub targets: Vec<JsonTargetResult>,
}

/// A single-target session's result in its answer.
#[derive(Debug, Serialize, Deserialize)]
pub struct JsonSingleResult {
    #[serde(rename = "box")]
    pub bbox: JsonBox,
    pub score: f32,
    pub candidates: Vec<JsonCandidate>,
    /// The calibrated probability that `box` is on the target; null on seq 0 and without a
    /// calibration for the session's class and settings.
    #[serde(default)]
    pub confidence: Option<f32>,
    /// TRACKING, LOST or REACQUIRED.
    #[serde(default)]
    pub state: TrackState,
}

/// One target's line in a multi-target answer: a result, or an error.
#[derive(Debug, Serialize, Deserialize)]
pub struct JsonTargetResult {
    pub target_id: String,
    #[serde(default)]
    pub joined: bool,
    #[serde(rename = "box", default, skip_serializing_if = "Option::is_none")]
    pub bbox: Option<JsonBox>,
    #[serde(default)]
    pub score: f32,
    #[serde(default)]
    pub candidates: Vec<JsonCandidate>,
    #[serde(default)]
    pub confidence: Option<f32>,
    #[serde(default)]
    pub state: TrackState,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timing: Option<JsonTiming>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<JsonTargetError>,
}

/// Why a target has no result on a frame: the HTTP status its error maps to, and the message.
#[derive(Debug, Serialize, Deserialize)]
pub struct JsonTargetError {
    pub status: u16,
    pub message: String,
}

fn micros(d: std::time::Duration) -> u64 {
    u64::try_from(d.as_micros()).unwrap_or(u64::MAX)
}

impl From<&Timing> for JsonTiming {
    fn from(t: &Timing) -> JsonTiming {
        JsonTiming {
            queue_us: micros(t.queue),
            inference_us: micros(t.inference),
            total_us: micros(t.total),
        }
    }
}

fn json_candidates(candidates: &[(crate::geometry::Box3, f32, u32)]) -> Vec<JsonCandidate> {
    candidates
        .iter()
        .map(|(b, s, _)| JsonCandidate {
            bbox: JsonBox::from(b),
            score: *s,
        })
        .collect()
}

impl From<&TargetReply> for JsonTargetResult {
    fn from(t: &TargetReply) -> JsonTargetResult {
        let mut line = JsonTargetResult {
            target_id: t.id.to_string(),
            joined: t.joined,
            bbox: None,
            score: 0.0,
            candidates: Vec::new(),
            confidence: None,
            state: TrackState::Tracking,
            timing: None,
            error: None,
        };
        match &t.result {
            Ok(r) => {
                line.bbox = Some(JsonBox::from(&r.pred));
                line.score = r.score;
                line.candidates = json_candidates(&r.candidates);
                line.confidence = r.confidence;
                line.state = r.state;
                line.timing = Some(JsonTiming::from(&r.timing));
            }
            Err(e) => {
                line.error = Some(JsonTargetError {
                    status: e.http_status().as_u16(),
                    message: e.to_string(),
                })
            }
        }
        line
    }
}

impl From<&TrackReply> for JsonTrackResponse {
    fn from(r: &TrackReply) -> JsonTrackResponse {
        let (single, targets) = match &r.body {
            ReplyBody::Single(t) => (
                Some(JsonSingleResult {
                    bbox: JsonBox::from(&t.pred),
                    score: t.score,
                    candidates: json_candidates(&t.candidates),
                    confidence: t.confidence,
                    state: t.state,
                }),
                Vec::new(),
            ),
            ReplyBody::Multi(lines) => (None, lines.iter().map(JsonTargetResult::from).collect()),
        };
        JsonTrackResponse {
            session_id: r.session_id.to_string(),
            seq: r.seq,
            timestamp_us: r.timestamp_us,
            single,
            timing: JsonTiming::from(&r.timing),
            batch_size: r.batch_size,
            targets,
        }
    }
}

/// Reads a JSON body of at most `limit` bytes. A declared length over the limit is refused
/// before anything is read.
async fn read_json_body(
    headers: &HeaderMap,
    body: Body,
    limit: usize,
) -> Result<Bytes, ServiceError> {
    let is_json = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .is_some_and(|mime| mime.trim().eq_ignore_ascii_case("application/json"));
    if !is_json {
        return Err(ServiceError::InvalidArgument(
            "malformed JSON body: send it with `Content-Type: application/json`".to_string(),
        ));
    }
    let too_large = || {
        ServiceError::PayloadTooLarge(format!(
            "the body is larger than the server's limit of {limit} bytes (set by --max-points-per-frame, or --max-message-bytes)"
        ))
    };
    let declared = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    if declared.is_some_and(|n| n > limit as u64) {
        return Err(too_large());
    }
    match Limited::new(body, limit).collect().await {
        Ok(collected) => Ok(collected.to_bytes()),
        Err(e) if e.is::<LengthLimitError>() => Err(too_large()),
        Err(e) => Err(ServiceError::InvalidArgument(format!(
            "could not read the request body: {e}"
        ))),
    }
}

/// Reads and parses a body under a decode permit, the parse on a blocking thread: a 20 MB
/// JSON body takes a core for a while and must not stall the runtime's other requests.
async fn decode_body<T: Send + 'static>(
    svc: &Service,
    headers: &HeaderMap,
    body: Body,
    parse: fn(&[u8], InputLimits) -> Result<T, ServiceError>,
) -> Result<T, ServiceError> {
    let bytes = read_json_body(headers, body, svc.settings.http_body_limit()).await?;
    let limits = svc.limits();
    tokio::task::spawn_blocking(move || parse(&bytes, limits))
        .await
        .map_err(|e| ServiceError::Internal(format!("decoding the body failed: {e}")))?
}

async fn create_session(
    State(svc): State<Arc<Service>>,
    Extension(tenant): Extension<Tenant>,
    headers: HeaderMap,
    body: Body,
) -> Result<(StatusCode, Json<JsonSession>), ServiceError> {
    let deadline = svc.frame_deadline(Instant::now(), None);
    let _permit = svc.admit_decode(deadline).await?;
    let input = decode_body(&svc, &headers, body, parse_create_body).await?;
    let session = svc.create_session(&tenant, input).await?;
    Ok((StatusCode::CREATED, Json(JsonSession::from(&*session))))
}

async fn track_frame(
    State(svc): State<Arc<Service>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
    headers: HeaderMap,
    body: Body,
) -> Result<Json<JsonTrackResponse>, ServiceError> {
    let received = Instant::now();
    let deadline = svc.frame_deadline(received, None);
    let admitted = async {
        // A frame for a session another server started is taken over from the store.
        let session = svc.session_or_take_over(&tenant, &id).await?;
        let mut ticket = svc.admit_frame(session, received)?;
        let permit = svc.admit_decode(deadline).await?;
        let input = decode_body(&svc, &headers, body, parse_frame_body).await?;
        drop(permit);
        ticket.mark_decoded();
        Ok((ticket, input))
    };
    let (ticket, input) = admitted
        .await
        .inspect_err(|e| svc.metrics.frame_rejected(e))?;
    let reply = svc.track(ticket, input, deadline).await?;
    Ok(Json(JsonTrackResponse::from(&reply)))
}

async fn get_session(
    State(svc): State<Arc<Service>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
) -> Result<Json<JsonSession>, ServiceError> {
    Ok(Json(JsonSession::from(&*svc.session_for(&tenant, &id)?)))
}

async fn close_session(
    State(svc): State<Arc<Service>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
) -> Result<Json<JsonSession>, ServiceError> {
    Ok(Json(JsonSession::from(&*svc.close_session(&tenant, &id)?)))
}

#[derive(Debug, Serialize, Deserialize)]
pub struct JsonSessionList {
    pub sessions: Vec<JsonSession>,
}

async fn list_sessions(
    State(svc): State<Arc<Service>>,
    Extension(tenant): Extension<Tenant>,
) -> Json<JsonSessionList> {
    let sessions = svc
        .sessions_of(&tenant)
        .iter()
        .map(|s| JsonSession::from(&**s))
        .collect();
    Json(JsonSessionList { sessions })
}

async fn live() -> &'static str {
    "ok\n"
}

async fn ready(State(svc): State<Arc<Service>>) -> Response {
    if svc.is_ready() {
        // Still ready: frames flow without the store, only their sessions are not saved.
        let body = match svc.store_up() {
            Some(false) => "ready; state store unreachable: sessions are not saved\n",
            _ => "ready\n",
        };
        (StatusCode::OK, body).into_response()
    } else if svc.is_draining() {
        (StatusCode::SERVICE_UNAVAILABLE, "draining\n").into_response()
    } else {
        (StatusCode::SERVICE_UNAVAILABLE, "warming up\n").into_response()
    }
}

async fn models(State(svc): State<Arc<Service>>) -> Json<serde_json::Value> {
    Json(serde_json::json!({ "models": [svc.model] }))
}

async fn metrics(State(svc): State<Arc<Service>>) -> Response {
    svc.metrics.targets_active.set(svc.targets_active() as i64);
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        svc.metrics.render(),
    )
        .into_response()
}

async fn not_found_route(request: Request) -> ServiceError {
    ServiceError::NotFound(format!(
        "no route {} {}",
        request.method(),
        request.uri().path()
    ))
}

/// Resolves the caller's tenant (the handlers' `Extension<Tenant>`), or answers 401.
async fn authenticate(State(auth): State<Arc<Auth>>, mut request: Request, next: Next) -> Response {
    let header = request
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok());
    match auth.identify(header) {
        Some(tenant) => {
            request.extensions_mut().insert(tenant);
            next.run(request).await
        }
        None => ServiceError::Unauthenticated(
            "missing or wrong API key: send `Authorization: Bearer <key>`".to_string(),
        )
        .into_response(),
    }
}

pub fn router(svc: Arc<Service>) -> Router {
    let auth = svc.auth.clone();
    let data_plane = Router::new()
        .route("/v1/sessions", post(create_session).get(list_sessions))
        .route("/v1/sessions/{id}", get(get_session).delete(close_session))
        .route("/v1/sessions/{id}/frames", post(track_frame))
        .route(
            "/v1/sessions/{id}/thumbnail.png",
            get(super::page::thumbnail),
        )
        .route_layer(middleware::from_fn_with_state(auth, authenticate));
    let open = Router::new()
        .route("/", get(super::page::index))
        .route("/livez", get(live))
        .route("/v2/health/live", get(live))
        .route("/readyz", get(ready))
        .route("/v2/health/ready", get(ready))
        .route("/v1/models", get(models))
        .route("/metrics", get(metrics));
    Router::new()
        .merge(data_plane)
        .merge(open)
        .fallback(not_found_route)
        // The data-plane handlers read their bodies themselves, under a decode permit and
        // the limit the point limit sets.
        .layer(DefaultBodyLimit::disable())
        .with_state(svc)
}
