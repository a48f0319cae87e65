//! `photonstore export`: a stored solution's current version as glTF 2.0 binary.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;

use crate::service::export::export_loaded;
use crate::service::render::LoadedVersion;

/// `photonstore export`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder of the solution.
    pub solution: PathBuf,
    /// Output file (.glb).
    #[arg(long)]
    pub out: PathBuf,
    /// Display scale baked into the colours and the emission (1: physical radiance).
    #[arg(long, default_value_t = 1.0)]
    pub exposure: f64,
}

/// Writes the GLB and prints what it holds as JSON (bytes, vertices, triangles,
/// primitives, seconds of the export itself).
///
/// # Errors
/// A solution that does not load, a bad exposure, a file that cannot be written.
pub fn run(a: Args) -> anyhow::Result<()> {
    let loaded = LoadedVersion::open(&a.solution)
        .with_context(|| format!("opening the solution {}", a.solution.display()))?;
    let t = Instant::now();
    let e = export_loaded(&loaded, a.exposure)?;
    let seconds = t.elapsed().as_secs_f64();
    std::fs::write(&a.out, &e.glb).with_context(|| format!("writing {}", a.out.display()))?;
    println!(
        "{}",
        serde_json::to_string_pretty(&serde_json::json!({
            "out": a.out.display().to_string(),
            "version": loaded.version,
            "bytes": e.glb.len(),
            "vertices": e.vertices,
            "triangles": e.triangles,
            "primitives": e.primitives,
            "seconds": seconds,
        }))?
    );
    Ok(())
}
