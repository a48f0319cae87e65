//! The service room: the use cases that connect the pipeline to storage.
//!
//! [`Service`] is the one door for serving stored scenes (create, refine, relight, delete,
//! status, list, render an image, convergence), with one error type, [`ServiceError`]. The
//! solve use case ([`solve`]), the loaded solution ([`solution`]) and the one render entry
//! point ([`render`]) are shared with the command line and the tools.

pub mod error;
pub mod export;
pub mod jobs;
pub mod limits;
pub mod render;
pub mod scale;
pub mod scenes;
pub mod solution;
pub mod solve;
pub mod trace_job;
pub mod upload;

pub use error::ServiceError;
pub use limits::Limits;
pub use scale::ScaleOutConfig;
pub use scenes::Service;
