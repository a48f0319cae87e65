//! photonstore: a view-independent global-illumination solution, computed once by particle
//! tracing and density estimation, stored, refined on request, and rendered from any viewpoint.
//!
//! The module map follows the direction of dependencies (ARCHITECTURE.md):
//! `http -> service -> {storage, pipeline} -> scene -> geom`; `cli` and `tools` stand on the
//! service and the pipeline, and nothing below depends on them. `cancel` depends on nothing
//! and is used by every layer.

pub mod cancel;
pub mod cli;
pub mod geom;
pub mod http;
pub mod material;
pub mod pipeline;
pub mod process;
pub mod reference;
pub mod scene;
pub mod service;
pub mod storage;
pub mod tools;
