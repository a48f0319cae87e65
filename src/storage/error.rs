//! The one error type of the storage layer: files (hit store, solution folders), the object
//! store and the database index. Nothing outside `storage/` sees `sqlx` or `std::io` errors from here.

use std::io;
use std::path::Path;

/// Why storage failed.
#[derive(Debug, thiserror::Error)]
pub enum StorageError {
    /// An I/O error on a named file.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: String,
        /// The operating system's error.
        #[source]
        source: io::Error,
    },
    /// The stored data does not match what the caller opened it with, or is damaged.
    #[error("{path}: {message}")]
    Corrupt {
        /// The file.
        path: String,
        /// What is wrong with it.
        message: String,
    },
    /// The database failed.
    #[error("database: {0}")]
    Database(#[from] sqlx::Error),
    /// Another process holds the data folder's lock.
    #[error(
        "{}: another photonstore server uses this data folder; stop it or choose another --data",
        folder.display()
    )]
    Locked {
        /// The data folder.
        folder: std::path::PathBuf,
    },
    /// The operation needs the other engine (e.g. leased jobs need PostgreSQL).
    #[error("{0}")]
    Unsupported(String),
    /// The object store failed (the scale-out mode's blobs).
    #[error("object store: {0}")]
    Objects(String),
    /// The embedded migrations could not be applied.
    #[error("database migrations: {0}")]
    Migration(#[from] sqlx::migrate::MigrateError),
}

impl StorageError {
    /// Whether the error says the database or the object store cannot be reached now (a
    /// lost connection, a full pool): the request may succeed later.
    pub fn is_unavailable(&self) -> bool {
        match self {
            StorageError::Database(sqlx::Error::Database(d)) => {
                // PostgreSQL's classes 08 (connection exception) and 57P (operator
                // intervention: shutdown, cannot connect now).
                d.code()
                    .is_some_and(|c| c.starts_with("08") || c.starts_with("57P"))
            }
            StorageError::Database(e) => matches!(
                e,
                sqlx::Error::Io(_)
                    | sqlx::Error::PoolTimedOut
                    | sqlx::Error::PoolClosed
                    | sqlx::Error::Tls(_)
                    | sqlx::Error::Protocol(_)
            ),
            StorageError::Objects(_) => true,
            _ => false,
        }
    }

    /// Whether the error says stored data is damaged or unreadable (as opposed to the
    /// database being unavailable).
    pub fn is_damage(&self) -> bool {
        matches!(self, StorageError::Corrupt { .. } | StorageError::Io { .. })
    }
}

/// Maps an I/O error on `path` into [`StorageError::Io`].
pub fn io_error(path: &Path) -> impl FnOnce(io::Error) -> StorageError + '_ {
    move |source| StorageError::Io {
        path: path.display().to_string(),
        source,
    }
}
