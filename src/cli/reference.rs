//! `reference`: the unbiased path tracer, independent of any stored solution.

use std::path::PathBuf;

use super::progress::Progress;
use super::{CameraArgs, write_image};
use crate::reference::{ReferenceParams, render_reference};
use crate::service::render::ExrCompression;

/// `photonstore reference`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Path to a .mgf or .json scene.
    pub scene: PathBuf,
    /// The camera.
    #[command(flatten)]
    pub view: CameraArgs,
    /// Samples per pixel.
    #[arg(long, default_value_t = 64)]
    pub spp: u32,
    /// Random seed (different seeds give independent images).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output image: .exr (linear radiance) or .png (sRGB, auto exposure).
    #[arg(long)]
    pub out: PathBuf,
    /// No progress on standard error.
    #[arg(long)]
    pub quiet: bool,
}

/// Renders the reference image and prints its statistics as JSON.
///
/// # Errors
/// Reader, camera, encoding or I/O errors.
pub fn run(a: Args) -> anyhow::Result<()> {
    let loaded = crate::scene::load_path(&a.scene)?;
    let params = ReferenceParams {
        spp: a.spp,
        seed: a.seed,
        ..Default::default()
    };
    let progress = Progress::new(a.quiet);
    progress.message(&format!("path tracing at {} spp", a.spp));
    let (img, mut st) =
        render_reference(&loaded.scene, &a.view.camera(256), params).map_err(anyhow::Error::msg)?;
    drop(progress);
    for w in &st.warnings {
        eprintln!("warning: {w}");
    }
    st.warnings
        .extend(loaded.warnings.iter().map(ToString::to_string));
    write_image(&img, &a.out, ExrCompression::Zip, "auto")?;
    println!("{}", serde_json::to_string_pretty(&st)?);
    Ok(())
}
