//! The live page: `GET /` serves one self-contained HTML page (no external assets) that lists
//! the caller's live sessions with their class, frame rate, last score and a thumbnail of the
//! last frame, refreshing itself; `GET /v1/sessions/{id}/thumbnail.png` draws the thumbnail.
//!
//! The page itself is public and holds no data: its script reads the sessions through the
//! same authenticated REST calls as any client (the API key from the URL's `#key=` fragment,
//! which browsers never send to the server, or from a form), so a tenant sees only its own.

use std::sync::Arc;

use axum::extract::{Extension, Path, State};
use axum::http::header;
use axum::response::{Html, IntoResponse, Response};

use super::auth::Tenant;
use super::error::ServiceError;
use super::service::Service;
use super::thumbnail::thumbnail_png;

const PAGE: &str = include_str!("page.html");

pub async fn index() -> Response {
    ([(header::CACHE_CONTROL, "no-store")], Html(PAGE)).into_response()
}

/// The session's last-frame thumbnail; another tenant's session is missing, as everywhere.
pub async fn thumbnail(
    State(svc): State<Arc<Service>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
) -> Result<Response, ServiceError> {
    let view = svc.session_for(&tenant, &id)?.summary().last_view;
    let png = thumbnail_png(&view).map_err(|e| ServiceError::Internal(e.to_string()))?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/png"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        png,
    )
        .into_response())
}
