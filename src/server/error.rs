//! The service's one error type, mapped to both a gRPC status and an HTTP response so the two
//! transports always agree on what a failure means (docs/serving.md#errors).

use std::time::Duration;

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};

/// Why a request failed. The message always names what was wrong (the field, the session, the
/// limit) so a client can fix its request without reading server logs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ServiceError {
    #[error("{0}")]
    InvalidArgument(String),
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    AlreadyExists(String),
    /// Out-of-order frame or a request the session's state does not allow.
    #[error("{0}")]
    FailedPrecondition(String),
    /// The queue is full or the server holds its maximum number of sessions.
    #[error("{message}")]
    Overloaded {
        message: String,
        retry_after: Duration,
    },
    /// Not ready yet, or draining.
    #[error("{0}")]
    Unavailable(String),
    #[error("{0}")]
    DeadlineExceeded(String),
    #[error("{0}")]
    Unauthenticated(String),
    #[error("{0}")]
    Internal(String),
    /// A body or message larger than the server takes (HTTP 413; OUT_OF_RANGE, as tonic answers
    /// an oversized gRPC message).
    #[error("{0}")]
    PayloadTooLarge(String),
    /// The tracker step panicked: the session's state may be half-updated, so the session is
    /// closed (INTERNAL) and the stream ends; other sessions go on.
    #[error("{0}")]
    SessionFailed(String),
    /// One target of a multi-target session failed (its step panicked): it leaves the session
    /// (INTERNAL, in that target's line of the answer) and the other targets go on.
    #[error("{0}")]
    TargetFailed(String),
    /// The tracker failed on one frame (INTERNAL): the stream survives, as a local evaluation
    /// records the failure and goes on.
    #[error("{0}")]
    StepFailed(String),
    /// Another server took the session over (its snapshot in the state store has a newer
    /// generation): FAILED_PRECONDITION / 409, and the stream ends, so the client resumes it
    /// where it went.
    #[error("{0}")]
    Moved(String),
    /// A stored snapshot that cannot be read (DATA_LOSS / 500): only its session is lost.
    #[error("{0}")]
    DataLoss(String),
}

/// The retry hint sent with RESOURCE_EXHAUSTED / 429.
pub const RETRY_AFTER: Duration = Duration::from_secs(1);

impl ServiceError {
    pub fn overloaded(message: impl Into<String>) -> ServiceError {
        ServiceError::Overloaded {
            message: message.into(),
            retry_after: RETRY_AFTER,
        }
    }

    /// The same error with its message rewritten by `f` (to say which part it is about).
    pub fn map_message(self, f: impl FnOnce(String) -> String) -> ServiceError {
        use ServiceError as E;
        match self {
            E::InvalidArgument(m) => E::InvalidArgument(f(m)),
            E::NotFound(m) => E::NotFound(f(m)),
            E::AlreadyExists(m) => E::AlreadyExists(f(m)),
            E::FailedPrecondition(m) => E::FailedPrecondition(f(m)),
            E::Overloaded {
                message,
                retry_after,
            } => E::Overloaded {
                message: f(message),
                retry_after,
            },
            E::Unavailable(m) => E::Unavailable(f(m)),
            E::DeadlineExceeded(m) => E::DeadlineExceeded(f(m)),
            E::Unauthenticated(m) => E::Unauthenticated(f(m)),
            E::Internal(m) => E::Internal(f(m)),
            E::PayloadTooLarge(m) => E::PayloadTooLarge(f(m)),
            E::SessionFailed(m) => E::SessionFailed(f(m)),
            E::TargetFailed(m) => E::TargetFailed(f(m)),
            E::StepFailed(m) => E::StepFailed(f(m)),
            E::Moved(m) => E::Moved(f(m)),
            E::DataLoss(m) => E::DataLoss(f(m)),
        }
    }

    pub fn grpc_code(&self) -> tonic::Code {
        match self {
            ServiceError::InvalidArgument(_) => tonic::Code::InvalidArgument,
            ServiceError::NotFound(_) => tonic::Code::NotFound,
            ServiceError::AlreadyExists(_) => tonic::Code::AlreadyExists,
            ServiceError::FailedPrecondition(_) | ServiceError::Moved(_) => {
                tonic::Code::FailedPrecondition
            }
            ServiceError::DataLoss(_) => tonic::Code::DataLoss,
            ServiceError::Overloaded { .. } => tonic::Code::ResourceExhausted,
            ServiceError::Unavailable(_) => tonic::Code::Unavailable,
            ServiceError::DeadlineExceeded(_) => tonic::Code::DeadlineExceeded,
            ServiceError::Unauthenticated(_) => tonic::Code::Unauthenticated,
            ServiceError::PayloadTooLarge(_) => tonic::Code::OutOfRange,
            ServiceError::Internal(_)
            | ServiceError::StepFailed(_)
            | ServiceError::TargetFailed(_)
            | ServiceError::SessionFailed(_) => tonic::Code::Internal,
        }
    }

    pub fn http_status(&self) -> StatusCode {
        match self {
            ServiceError::InvalidArgument(_) => StatusCode::BAD_REQUEST,
            ServiceError::NotFound(_) => StatusCode::NOT_FOUND,
            ServiceError::AlreadyExists(_)
            | ServiceError::FailedPrecondition(_)
            | ServiceError::Moved(_) => StatusCode::CONFLICT,
            ServiceError::Overloaded { .. } => StatusCode::TOO_MANY_REQUESTS,
            ServiceError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            ServiceError::DeadlineExceeded(_) => StatusCode::GATEWAY_TIMEOUT,
            ServiceError::Unauthenticated(_) => StatusCode::UNAUTHORIZED,
            ServiceError::PayloadTooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            ServiceError::Internal(_)
            | ServiceError::StepFailed(_)
            | ServiceError::TargetFailed(_)
            | ServiceError::SessionFailed(_)
            | ServiceError::DataLoss(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    /// A frame-level failure a stream survives: the session state is unchanged and the client
    /// can send a corrected or later frame (Triton's in-band stream errors).
    pub fn is_recoverable_in_stream(&self) -> bool {
        matches!(
            self,
            ServiceError::InvalidArgument(_)
                | ServiceError::PayloadTooLarge(_)
                | ServiceError::FailedPrecondition(_)
                | ServiceError::Overloaded { .. }
                | ServiceError::DeadlineExceeded(_)
                | ServiceError::StepFailed(_)
        )
    }

    fn retry_after(&self) -> Option<Duration> {
        match self {
            ServiceError::Overloaded { retry_after, .. } => Some(*retry_after),
            _ => None,
        }
    }
}

/// Whole seconds for a `retry-after` header, at least 1 (the header has no fractions).
fn retry_after_secs(d: Duration) -> u64 {
    d.as_secs_f64().ceil().max(1.0) as u64
}

impl From<ServiceError> for tonic::Status {
    fn from(e: ServiceError) -> tonic::Status {
        let mut status = tonic::Status::new(e.grpc_code(), e.to_string());
        if let Some(d) = e.retry_after()
            && let Ok(v) = retry_after_secs(d).to_string().parse()
        {
            status.metadata_mut().insert("retry-after", v);
        }
        status
    }
}

impl From<crate::Error> for ServiceError {
    fn from(e: crate::Error) -> ServiceError {
        match e {
            crate::Error::InvalidArgument(m) => ServiceError::InvalidArgument(m),
            crate::Error::Snapshot(m) => ServiceError::DataLoss(m),
            e @ crate::Error::Tracker(_) => ServiceError::StepFailed(e.to_string()),
            other => ServiceError::Internal(other.to_string()),
        }
    }
}

/// The JSON error body: `{"error": {"code": "INVALID_ARGUMENT", "message": "..."}}`, with the
/// gRPC code name so HTTP and gRPC clients see the same vocabulary.
#[derive(serde::Serialize)]
struct ErrorBody<'a> {
    error: ErrorDetail<'a>,
}

#[derive(serde::Serialize)]
struct ErrorDetail<'a> {
    code: &'static str,
    message: &'a str,
}

pub fn grpc_code_name(code: tonic::Code) -> &'static str {
    match code {
        tonic::Code::Ok => "OK",
        tonic::Code::Cancelled => "CANCELLED",
        tonic::Code::Unknown => "UNKNOWN",
        tonic::Code::InvalidArgument => "INVALID_ARGUMENT",
        tonic::Code::DeadlineExceeded => "DEADLINE_EXCEEDED",
        tonic::Code::NotFound => "NOT_FOUND",
        tonic::Code::AlreadyExists => "ALREADY_EXISTS",
        tonic::Code::PermissionDenied => "PERMISSION_DENIED",
        tonic::Code::ResourceExhausted => "RESOURCE_EXHAUSTED",
        tonic::Code::FailedPrecondition => "FAILED_PRECONDITION",
        tonic::Code::Aborted => "ABORTED",
        tonic::Code::OutOfRange => "OUT_OF_RANGE",
        tonic::Code::Unimplemented => "UNIMPLEMENTED",
        tonic::Code::Internal => "INTERNAL",
        tonic::Code::Unavailable => "UNAVAILABLE",
        tonic::Code::DataLoss => "DATA_LOSS",
        tonic::Code::Unauthenticated => "UNAUTHENTICATED",
    }
}

impl IntoResponse for ServiceError {
    fn into_response(self) -> Response {
        let message = self.to_string();
        let body = ErrorBody {
            error: ErrorDetail {
                code: grpc_code_name(self.grpc_code()),
                message: &message,
            },
        };
        let mut response = (self.http_status(), axum::Json(body)).into_response();
        if let Some(d) = self.retry_after()
            && let Ok(v) = HeaderValue::from_str(&retry_after_secs(d).to_string())
        {
            response.headers_mut().insert(header::RETRY_AFTER, v);
        }
        if matches!(self, ServiceError::Unauthenticated(_)) {
            response
                .headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        response
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overloaded_maps_to_resource_exhausted_with_retry_after() {
        let status: tonic::Status = ServiceError::overloaded("queue full (4 frames)").into();
        assert_eq!(status.code(), tonic::Code::ResourceExhausted);
        assert_eq!(status.message(), "queue full (4 frames)");
        assert_eq!(
            status
                .metadata()
                .get("retry-after")
                .and_then(|v| v.to_str().ok()),
            Some("1")
        );
        let response = ServiceError::overloaded("x").into_response();
        assert_eq!(response.status(), StatusCode::TOO_MANY_REQUESTS);
        assert_eq!(response.headers()[header::RETRY_AFTER], "1");
    }

    #[test]
    fn each_error_has_matching_codes() {
        let cases = [
            (
                ServiceError::InvalidArgument("a".into()),
                400,
                tonic::Code::InvalidArgument,
            ),
            (
                ServiceError::NotFound("a".into()),
                404,
                tonic::Code::NotFound,
            ),
            (
                ServiceError::FailedPrecondition("a".into()),
                409,
                tonic::Code::FailedPrecondition,
            ),
            (
                ServiceError::Unavailable("a".into()),
                503,
                tonic::Code::Unavailable,
            ),
            (
                ServiceError::DeadlineExceeded("a".into()),
                504,
                tonic::Code::DeadlineExceeded,
            ),
            (
                ServiceError::Unauthenticated("a".into()),
                401,
                tonic::Code::Unauthenticated,
            ),
            (
                ServiceError::PayloadTooLarge("a".into()),
                413,
                tonic::Code::OutOfRange,
            ),
            (
                ServiceError::SessionFailed("a".into()),
                500,
                tonic::Code::Internal,
            ),
        ];
        for (e, http, grpc) in cases {
            assert_eq!(e.http_status().as_u16(), http, "{e:?}");
            assert_eq!(e.grpc_code(), grpc, "{e:?}");
        }
    }
}
