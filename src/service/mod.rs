//! Use cases that connect the pipeline to storage. (The job state machine and the HTTP
//! service arrive with the service issue.)

pub mod bench;
pub mod converge;
pub mod error_estimate;
pub mod jobs;
pub mod solve;
pub mod trace_job;
pub mod views;
