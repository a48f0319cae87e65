//! photonstore: a view-independent global-illumination solution, computed once by particle
//! tracing and density estimation, stored, refined on request, and rendered from any viewpoint.
//!
//! The module map follows the direction of dependencies (ARCHITECTURE.md):
//! `scene -> geom`. Later phases (`pipeline`, `storage`, `service`, `http`) stand on these.

pub mod geom;
pub mod http;
pub mod material;
pub mod pipeline;
pub mod reference;
pub mod scene;
pub mod service;
pub mod storage;
pub mod tools;
