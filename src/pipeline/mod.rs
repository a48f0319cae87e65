//! The four phases of the method (PAPER-NOTES.md): particle tracing, reconstruction,
//! meshing, rendering. Pure numeric code over the scene model; storage is at the edges.

pub mod grid;
pub mod params;
pub mod render;
pub mod trace;
