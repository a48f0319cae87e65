//! Storage at the edge: every file the pipeline keeps, written atomically, and the SQLite
//! index of the service. Nothing here knows the pipeline's types: it stores bytes and rows.
//! `sqlx` is named in this folder only ([`StorageError`] wraps its errors).

pub mod atomic;
pub mod db;
pub mod error;
pub mod hits;
pub mod lock;
pub mod solution;

pub use error::StorageError;
