//! Storage at the edge: every file the pipeline keeps, written atomically. (SQL arrives with
//! the service issue.) Nothing here knows the pipeline's types: it stores bytes.

pub mod atomic;
pub mod db;
pub mod hits;
pub mod solution;
