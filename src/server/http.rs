//! The HTTP transport: JSON REST mirroring the unary gRPC API, health probes, model metadata
//! and Prometheus metrics. Health, models and metrics stay open when API keys are set.

use std::sync::Arc;
use std::time::Instant;

use axum::extract::rejection::JsonRejection;
use axum::extract::{DefaultBodyLimit, Extension, Path, Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use base64::Engine as _;
use serde::{Deserialize, Serialize};

use crate::geometry::{Box3, PointCloud};

use super::auth::{Auth, Tenant};
use super::error::ServiceError;
use super::grpc::parse_class;
use super::input::{
    InputLimits, decode_packed, decode_rows, parse_choice, session_candidates, validate_box,
    validate_session_id, validate_top_k,
};
use super::service::{FrameInput, Service, StartInput};
use super::session::{Session, TrackReply};

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JsonBox {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub l: f64,
    pub w: f64,
    pub h: f64,
    pub yaw: f64,
}

impl From<&Box3> for JsonBox {
    fn from(b: &Box3) -> JsonBox {
        JsonBox {
            x: b.x,
            y: b.y,
            z: b.z,
            l: b.l,
            w: b.w,
            h: b.h,
            yaw: b.yaw,
        }
    }
}

/// Points as base64 of packed little-endian f32 rows, or as JSON rows.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum JsonPoints {
    Packed {
        data: String,
        num_points: u32,
        point_dim: u32,
    },
    Rows(Vec<Vec<f64>>),
}

fn decode_points(
    field: &str,
    p: &JsonPoints,
    limits: InputLimits,
) -> Result<PointCloud, ServiceError> {
    match p {
        JsonPoints::Packed {
            data,
            num_points,
            point_dim,
        } => {
            let bytes = base64::engine::general_purpose::STANDARD
                .decode(data)
                .map_err(|e| {
                    ServiceError::InvalidArgument(format!("{field}.data is not valid base64: {e}"))
                })?;
            decode_packed(field, &bytes, *num_points, *point_dim, limits)
        }
        JsonPoints::Rows(rows) => decode_rows(field, rows, limits),
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreateSessionBody {
    pub session_id: Option<String>,
    pub object_class: Option<String>,
    pub init_box: JsonBox,
    pub init_points: JsonPoints,
    pub seed: Option<u64>,
    #[serde(default)]
    pub top_k: u32,
    /// Per-session tracker settings (CLI spellings); unset ones take the server's.
    pub search: Option<String>,
    pub candidates: Option<u32>,
    pub aggregation: Option<String>,
    pub scorer: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameBody {
    pub seq: u64,
    #[serde(default)]
    pub timestamp_us: i64,
    pub points: JsonPoints,
    pub top_k: Option<u32>,
}

#[derive(Debug, Serialize, Deserialize)]
pub struct JsonSession {
    pub session_id: String,
    pub object_class: Option<String>,
    pub last_seq: u64,
    pub last_box: JsonBox,
    pub last_score: f32,
    pub frames: u64,
    pub idle_seconds: f64,
    pub seed: u64,
    pub top_k: u32,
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
            seed: s.seed,
            top_k: s.top_k,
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
    #[serde(rename = "box")]
    pub bbox: JsonBox,
    pub score: f32,
    pub candidates: Vec<JsonCandidate>,
    pub timing: JsonTiming,
    pub batch_size: u32,
}

fn micros(d: std::time::Duration) -> u64 {
    u64::try_from(d.as_micros()).unwrap_or(u64::MAX)
}

impl From<&TrackReply> for JsonTrackResponse {
    fn from(r: &TrackReply) -> JsonTrackResponse {
        JsonTrackResponse {
            session_id: r.session_id.to_string(),
            seq: r.seq,
            timestamp_us: r.timestamp_us,
            bbox: JsonBox::from(&r.pred),
            score: r.score,
            candidates: r
                .candidates
                .iter()
                .map(|(b, s, _)| JsonCandidate {
                    bbox: JsonBox::from(b),
                    score: *s,
                })
                .collect(),
            timing: JsonTiming {
                queue_us: micros(r.timing.queue),
                inference_us: micros(r.timing.inference),
                total_us: micros(r.timing.total),
            },
            batch_size: r.batch_size,
        }
    }
}

fn json_body<T>(body: Result<Json<T>, JsonRejection>) -> Result<T, ServiceError> {
    body.map(|Json(b)| b).map_err(|e| {
        ServiceError::InvalidArgument(format!("malformed JSON body: {}", e.body_text()))
    })
}

fn json_box(field: &str, b: JsonBox, limits: InputLimits) -> Result<Box3, ServiceError> {
    validate_box(
        field,
        Box3::new([b.x, b.y, b.z], [b.l, b.w, b.h], b.yaw),
        limits,
    )
}

async fn create_session(
    State(svc): State<Arc<Service>>,
    Extension(tenant): Extension<Tenant>,
    body: Result<Json<CreateSessionBody>, JsonRejection>,
) -> Result<(StatusCode, Json<JsonSession>), ServiceError> {
    let body = json_body(body)?;
    if let Some(id) = &body.session_id {
        validate_session_id(id)?;
    }
    let class = parse_class("object_class", body.object_class.as_deref().unwrap_or(""))?;
    let input = StartInput {
        session_id: body.session_id,
        class,
        init_box: json_box("init_box", body.init_box, svc.limits())?,
        points: decode_points("init_points", &body.init_points, svc.limits())?,
        seed: body.seed,
        top_k: validate_top_k("top_k", body.top_k)?,
        search: parse_choice("search", body.search.as_deref())?,
        candidates: body.candidates.map(session_candidates).transpose()?,
        aggregation: parse_choice("aggregation", body.aggregation.as_deref())?,
        scorer: parse_choice("scorer", body.scorer.as_deref())?,
    };
    let session = svc.create_session(&tenant, input).await?;
    Ok((StatusCode::CREATED, Json(JsonSession::from(&*session))))
}

async fn track_frame(
    State(svc): State<Arc<Service>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
    body: Result<Json<FrameBody>, JsonRejection>,
) -> Result<Json<JsonTrackResponse>, ServiceError> {
    let received = Instant::now();
    let (session, input) = svc
        .session_for(&tenant, &id)
        .and_then(|session| {
            let b = json_body(body)?;
            let input = FrameInput {
                seq: b.seq,
                timestamp_us: b.timestamp_us,
                points: decode_points("points", &b.points, svc.limits())?,
                top_k: b.top_k.map(|k| validate_top_k("top_k", k)).transpose()?,
                oracle: None,
            };
            Ok((session, input))
        })
        .inspect_err(|e| svc.metrics.frame_rejected(e))?;
    let reply = svc.track(&session, input, received, None).await?;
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
        (StatusCode::OK, "ready\n").into_response()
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
        .route_layer(middleware::from_fn_with_state(auth, authenticate));
    let open = Router::new()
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
        .layer(DefaultBodyLimit::max(svc.settings.max_message_bytes))
        .with_state(svc)
}
