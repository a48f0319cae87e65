//! The one error type of the service: what went wrong in a use case, in terms a client can
//! act on. The HTTP layer maps each variant to a status code in one place
//! (`http::error`); the CLI prints it.

use serde::Serialize;

use crate::storage::StorageError;

/// Structured details of an error (`details` of the HTTP error body).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Details {
    /// The limit that was exceeded.
    Limit {
        /// Its value.
        limit: u64,
    },
    /// The names that would have been accepted.
    Lights {
        /// The scene's light names.
        lights: Vec<String>,
    },
    /// Where an uploaded scene failed to read.
    At(SceneLocation),
}

/// Where a scene file failed to read: the file and, where known, line, column or JSON path.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneLocation {
    /// The uploaded file.
    pub file: String,
    /// Line, 1-based.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub line: Option<u64>,
    /// Column, 1-based.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub column: Option<u64>,
    /// JSON path of the offending value (`surfaces[3].material`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub path: Option<String>,
}

/// Why a use case failed.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The request is malformed: a value that does not parse, an empty or badly named
    /// upload.
    #[error("{message}")]
    BadRequest {
        /// What is wrong.
        message: String,
        /// Structured details.
        details: Option<Details>,
    },
    /// The request is well formed but refused: a value out of range, a limit, parameters
    /// that do not fit together.
    #[error("{message}")]
    Invalid {
        /// What is wrong.
        message: String,
        /// Structured details.
        details: Option<Details>,
    },
    /// The uploaded scene does not read (syntax, an unknown name, no lights).
    #[error("{message}")]
    SceneInvalid {
        /// The reader's message, with file and line.
        message: String,
        /// Where.
        at: SceneLocation,
    },
    /// No such scene, or no such light.
    #[error("{message}")]
    NotFound {
        /// What was looked for.
        message: String,
        /// Structured details (the names that exist).
        details: Option<Details>,
    },
    /// The service holds as many scenes as it may.
    #[error("{limit} scenes are stored, the most allowed; delete some")]
    TooManyScenes {
        /// The limit.
        limit: i64,
    },
    /// The scene has no complete version to render yet.
    #[error("{message}")]
    NoVersion {
        /// Which scene, and where it stands.
        message: String,
    },
    /// Too much work is waiting: try again after `retry_after_s`.
    #[error("{message}")]
    Busy {
        /// What is full.
        message: String,
        /// The stable name of what is full (`busy`: renders, `queue_full`: jobs).
        what: BusyWith,
        /// Seconds after which a new try is reasonable.
        retry_after_s: u32,
    },
    /// Stored data is damaged: the service keeps serving everything else.
    #[error("{message}")]
    Corrupt {
        /// Which scene and what is damaged.
        message: String,
    },
    /// The storage failed (database or files) for a reason the client cannot fix.
    #[error(transparent)]
    Storage(StorageError),
    /// A pipeline phase or a worker failed for a reason the client cannot fix.
    #[error("{0}")]
    Pipeline(String),
}

/// What a [`ServiceError::Busy`] is full of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusyWith {
    /// Render slots and their queue.
    Renders,
    /// The job queue.
    Jobs,
    /// The database or the object store does not answer now (scale-out mode: a
    /// restarting PostgreSQL, an unreachable store): nothing was changed.
    Storage,
}

impl From<StorageError> for ServiceError {
    /// A storage that cannot be reached now is a 503 the client may retry; any other
    /// storage failure stays [`ServiceError::Storage`].
    fn from(e: StorageError) -> ServiceError {
        if e.is_unavailable() {
            ServiceError::Busy {
                message: format!("storage unavailable, try again shortly: {e}"),
                what: BusyWith::Storage,
                retry_after_s: 2,
            }
        } else {
            ServiceError::Storage(e)
        }
    }
}

impl ServiceError {
    /// [`ServiceError::BadRequest`] without details.
    pub fn bad_request(message: impl Into<String>) -> ServiceError {
        ServiceError::BadRequest {
            message: message.into(),
            details: None,
        }
    }

    /// [`ServiceError::Invalid`] without details.
    pub fn invalid(message: impl Into<String>) -> ServiceError {
        ServiceError::Invalid {
            message: message.into(),
            details: None,
        }
    }

    /// [`ServiceError::NotFound`] without details.
    pub fn not_found(message: impl Into<String>) -> ServiceError {
        ServiceError::NotFound {
            message: message.into(),
            details: None,
        }
    }

    /// The error for scene `id` when it is not stored.
    pub fn no_scene(id: &str) -> ServiceError {
        ServiceError::not_found(format!("no scene with id '{id}'"))
    }
}
