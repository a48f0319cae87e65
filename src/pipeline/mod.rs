//! The four phases of the method (PAPER-NOTES.md): particle tracing, reconstruction,
//! meshing, rendering. Pure numeric code over the scene model; storage is at the edges.

pub mod error_estimate;
pub mod export;
pub mod glossy_table;
pub mod grid;
pub mod mesh;
pub mod params;
pub mod reconstruct;
pub mod render;
pub mod trace;
