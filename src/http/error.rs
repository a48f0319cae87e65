//! The one HTTP error type: `{"error": {"code", "message", "details"?}}` with a status code.
//! Only this layer knows status codes: [`ServiceError`] maps to them here, in one place;
//! internal details are logged, and the message says what the client can act on.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use serde_json::Value;
use utoipa::ToSchema;

use crate::service::ServiceError;
use crate::service::error::BusyWith;

/// The body of every error answer.
#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorBody {
    /// The error.
    pub error: ErrorDetail,
}

/// What went wrong.
#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorDetail {
    /// Stable machine-readable code (`bad_request`, `not_found`, `invalid`, `scene_invalid`,
    /// `no_version`, `busy`, `queue_full`, ...).
    pub code: &'static str,
    /// Structured details (file and line of a parse error, limits).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub details: Option<Value>,
    /// What went wrong, for people.
    pub message: String,
}

/// An error answer.
#[derive(Debug)]
pub struct ApiError {
    /// HTTP status.
    pub status: StatusCode,
    /// Stable machine-readable code.
    pub code: &'static str,
    /// What went wrong, for people.
    pub message: String,
    /// Structured details (file and line of a parse error, limits).
    pub details: Option<Value>,
    /// Seconds for `Retry-After` (503).
    pub retry_after: Option<u32>,
}

impl ApiError {
    /// An error with `status`, `code` and `message`.
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> ApiError {
        ApiError {
            status,
            code,
            message: message.into(),
            details: None,
            retry_after: None,
        }
    }

    /// 400 `bad_request`.
    pub fn bad_request(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::BAD_REQUEST, "bad_request", message)
    }

    /// 404 `not_found`.
    pub fn not_found(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::NOT_FOUND, "not_found", message)
    }

    /// 500 `internal`, logging the cause.
    pub fn internal(cause: impl std::fmt::Display) -> ApiError {
        tracing::error!(error = %cause, "internal error");
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            "internal error (logged on the server)",
        )
    }

    /// Adds details.
    pub fn with_details(mut self, details: Value) -> ApiError {
        self.details = Some(details);
        self
    }

    fn with_service_details<T: serde::Serialize>(self, details: Option<T>) -> ApiError {
        match details.and_then(|d| serde_json::to_value(d).ok()) {
            Some(d) => self.with_details(d),
            None => self,
        }
    }
}

impl From<ServiceError> for ApiError {
    /// The status code and stable code of every service error.
    fn from(e: ServiceError) -> ApiError {
        use StatusCode as S;
        match e {
            ServiceError::BadRequest { message, details } => {
                ApiError::new(S::BAD_REQUEST, "bad_request", message).with_service_details(details)
            }
            ServiceError::Invalid { message, details } => {
                ApiError::new(S::UNPROCESSABLE_ENTITY, "invalid", message)
                    .with_service_details(details)
            }
            ServiceError::SceneInvalid { message, at } => {
                ApiError::new(S::UNPROCESSABLE_ENTITY, "scene_invalid", message)
                    .with_service_details(Some(at))
            }
            ServiceError::NotFound { message, details } => {
                ApiError::new(S::NOT_FOUND, "not_found", message).with_service_details(details)
            }
            e @ ServiceError::TooManyScenes { .. } => {
                ApiError::new(S::CONFLICT, "too_many_scenes", e.to_string())
            }
            ServiceError::NoVersion { message } => {
                ApiError::new(S::CONFLICT, "no_version", message)
            }
            ServiceError::Busy {
                message,
                what,
                retry_after_s,
            } => {
                let code = match what {
                    BusyWith::Renders => "busy",
                    BusyWith::Jobs => "queue_full",
                    BusyWith::Storage => "storage_unavailable",
                };
                let mut e = ApiError::new(S::SERVICE_UNAVAILABLE, code, message);
                e.retry_after = Some(retry_after_s);
                e
            }
            ServiceError::Corrupt { message } => {
                ApiError::new(S::INTERNAL_SERVER_ERROR, "corrupt_solution", message)
            }
            e @ (ServiceError::Storage(_) | ServiceError::Pipeline(_)) => ApiError::internal(e),
        }
    }
}

impl ApiError {
    /// The JSON body of the answer.
    pub fn body(self) -> ErrorBody {
        ErrorBody {
            error: ErrorDetail {
                code: self.code,
                details: self.details,
                message: self.message,
            },
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let (status, retry_after) = (self.status, self.retry_after);
        let mut res = (status, axum::Json(self.body())).into_response();
        if let Some(s) = retry_after {
            res.headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(s));
        }
        res
    }
}

/// Turns the plain-text error answers of axum's extractors, the body limit layer and the
/// router (404, 405, 413, 415, ...) into the JSON error format, so that every error a client
/// sees has the same shape.
pub async fn json_errors(res: Response) -> Response {
    let status = res.status();
    let is_json = res
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return res;
    }
    let retry = res.headers().get(header::RETRY_AFTER).cloned();
    let text = axum::body::to_bytes(res.into_body(), 64 * 1024)
        .await
        .map(|b| String::from_utf8_lossy(&b).into_owned())
        .unwrap_or_default();
    let code = match status {
        StatusCode::NOT_FOUND => "not_found",
        StatusCode::METHOD_NOT_ALLOWED => "method_not_allowed",
        StatusCode::PAYLOAD_TOO_LARGE => "body_too_large",
        StatusCode::UNSUPPORTED_MEDIA_TYPE => "unsupported_media_type",
        StatusCode::REQUEST_TIMEOUT => "timeout",
        s if s.is_server_error() => "internal",
        _ => "bad_request",
    };
    let message = if status == StatusCode::PAYLOAD_TOO_LARGE {
        "the request body exceeds the size limit (serve --max-body-bytes)".to_string()
    } else if text.trim().is_empty() {
        status.canonical_reason().unwrap_or("error").to_string()
    } else {
        text.trim().to_string()
    };
    let mut out = ApiError::new(status, code, message).into_response();
    if let Some(r) = retry {
        out.headers_mut().insert(header::RETRY_AFTER, r);
    }
    out
}
