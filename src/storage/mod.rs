//! Storage at the edge: every file the pipeline keeps, written atomically; the object store
//! of the scale-out mode; and the service's index (SQLite, or PostgreSQL when scaled out). Nothing here knows the pipeline's types: it stores bytes and rows.
//! `sqlx` is named in this folder only ([`StorageError`] wraps its errors).

pub mod atomic;
pub mod db;
pub mod error;
pub mod hits;
pub mod lock;
pub mod objects;
pub mod solution;

pub use error::StorageError;
