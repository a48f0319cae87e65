//! `trace`, `solve`, `refine`, `render` and `compare`: the pipeline on files, through the
//! same solve use case and render entry point as the service.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;

use super::progress::Progress;
use super::{
    CameraArgs, TempDir, parse_emission, parse_exr_compression, print_stats, read_exr, write_image,
};
use crate::pipeline::params::{EmissionSampling, TraceParams};
use crate::pipeline::render::GlossyShading;
use crate::pipeline::trace::Budget;
use crate::scene::Scene;
use crate::service::render::{ExrCompression, LoadedVersion, RenderRequest, View};
use crate::service::solution::Solution;
use crate::service::solve::{self, SolveOptions, SolveParams, SolveStats};
use crate::service::trace_job;

const SINGLE_LIGHT_NOTE: &str =
    "note: one light was raised alone; the paper notes that this biases the solution";

/// The photons of one light named `light`, or of all lights.
fn budget_for(scene: &Scene, photons: u64, light: Option<String>) -> anyhow::Result<Budget> {
    Ok(match light {
        None => Budget::All { count: photons },
        Some(name) => {
            let i = scene
                .lights
                .iter()
                .position(|l| l.name == name)
                .with_context(|| format!("no light named '{name}'"))?;
            Budget::Light {
                light: i as u32,
                count: photons,
            }
        }
    })
}

/// `photonstore trace`.
#[derive(Debug, clap::Args)]
pub struct TraceArgs {
    /// Path to a .mgf or .json scene.
    pub scene: PathBuf,
    /// Photons to add (shared among the lights by power, or for `--light` alone).
    #[arg(long, default_value_t = 1_000_000)]
    pub photons: u64,
    /// Add photons for this light only (biases the solution: reported).
    #[arg(long)]
    pub light: Option<String>,
    /// Folder of the hit store.
    #[arg(long)]
    pub out: PathBuf,
    /// Random seed (a store keeps the seed it was made with).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// Traces photons into the hit store and prints the batch's report.
///
/// # Errors
/// Reader, light or store errors.
pub fn trace(a: TraceArgs) -> anyhow::Result<()> {
    let scene = crate::scene::load_path(&a.scene)?.scene;
    let budget = budget_for(&scene, a.photons, a.light)?;
    let params = TraceParams {
        seed: a.seed,
        ..TraceParams::default()
    };
    let report = trace_job::trace_batch(&scene, &params, &a.out, budget, &mut |_, _| {})?;
    if report.single_light {
        eprintln!("{SINGLE_LIGHT_NOTE}");
    }
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

/// `photonstore solve`.
#[derive(Debug, clap::Args)]
pub struct SolveArgs {
    /// Path to a .mgf or .json scene.
    pub scene: PathBuf,
    /// Photons to trace.
    #[arg(long, default_value_t = 1_000_000)]
    pub photons: u64,
    /// Folder of the solution (created).
    #[arg(long)]
    pub out: PathBuf,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Emission numbers: random or halton.
    #[arg(long, default_value = "halton", value_parser = parse_emission)]
    pub emission: EmissionSampling,
    /// Write the statistics JSON here too.
    #[arg(long)]
    pub stats: Option<PathBuf>,
    /// No progress on standard error.
    #[arg(long)]
    pub quiet: bool,
}

/// Loads a scene file and solves it with the default parameters (seed and emission
/// overridden) into `out`, with progress on standard error.
fn solve_file(
    scene: &Path,
    photons: u64,
    seed: u64,
    emission: EmissionSampling,
    out: &Path,
    quiet: bool,
) -> anyhow::Result<SolveStats> {
    let loaded = crate::scene::load_path(scene)?;
    let warnings = loaded.warnings.iter().map(ToString::to_string).collect();
    let mut params = SolveParams::default();
    params.trace.seed = seed;
    params.trace.emission = emission;
    let progress = Progress::new(quiet);
    let report = |phase, done, total| progress.phase(phase, done, total);
    let opts = SolveOptions {
        progress: Some(&report),
        ..SolveOptions::default()
    };
    Ok(solve::solve_with(
        &loaded.scene,
        &params,
        out,
        Budget::All { count: photons },
        warnings,
        &opts,
    )?)
}

/// Traces, reconstructs and meshes; publishes version 1 and prints its statistics.
///
/// # Errors
/// Reader or solve errors.
pub fn solve(a: SolveArgs) -> anyhow::Result<()> {
    let st = solve_file(&a.scene, a.photons, a.seed, a.emission, &a.out, a.quiet)?;
    print_stats(&st, a.stats.as_deref())
}

/// `photonstore refine`.
#[derive(Debug, clap::Args)]
pub struct RefineArgs {
    /// Folder of the solution.
    pub dir: PathBuf,
    /// Photons to add.
    #[arg(long, default_value_t = 1_000_000)]
    pub photons: u64,
    /// Add photons for this light only (biases the solution: reported).
    #[arg(long)]
    pub light: Option<String>,
    /// Write the statistics JSON here too.
    #[arg(long)]
    pub stats: Option<PathBuf>,
    /// No progress on standard error.
    #[arg(long)]
    pub quiet: bool,
}

/// Adds photons to a stored solution and publishes the next version.
///
/// # Errors
/// Storage, light or solve errors.
pub fn refine(a: RefineArgs) -> anyhow::Result<()> {
    let sol = Solution::open(&a.dir)?;
    let params: SolveParams = serde_json::from_value(sol.manifest.params.clone())?;
    let budget = budget_for(&sol.scene, a.photons, a.light)?;
    let progress = Progress::new(a.quiet);
    let report = |phase, done, total| progress.phase(phase, done, total);
    let opts = SolveOptions {
        progress: Some(&report),
        ..SolveOptions::default()
    };
    let st = solve::solve_with(&sol.scene, &params, &a.dir, budget, Vec::new(), &opts)?;
    drop(progress);
    if st.single_light {
        eprintln!("{SINGLE_LIGHT_NOTE}");
    }
    print_stats(&st, a.stats.as_deref())
}

/// Parses `--glossy`.
fn parse_glossy(s: &str) -> Result<GlossyShading, String> {
    match s {
        "table" => Ok(GlossyShading::Table),
        "formula5" => Ok(GlossyShading::Formula5),
        _ => Err(format!("{s}: expected table or formula5")),
    }
}

/// `photonstore render`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// Path to a .mgf or .json scene (omit with --solution).
    pub scene: Option<PathBuf>,
    /// Render this stored solution.
    #[arg(long)]
    pub solution: Option<PathBuf>,
    /// Photons when solving on the fly.
    #[arg(long, default_value_t = 1_000_000)]
    pub photons: u64,
    /// The camera.
    #[command(flatten)]
    pub view: CameraArgs,
    /// Samples per pixel.
    #[arg(long, default_value_t = 4)]
    pub spp: u32,
    /// Random seed (photons and pixels).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Emission numbers when solving on the fly: random or halton.
    #[arg(long, default_value = "halton", value_parser = parse_emission)]
    pub emission: EmissionSampling,
    /// Exposure factor for PNG output (ignored for EXR); "auto" maps the 99th percentile
    /// of luminance to white.
    #[arg(long, default_value = "auto")]
    pub exposure: String,
    /// Compression of EXR output: none (fastest), rle, zip or piz (smallest).
    #[arg(long, default_value = "zip", value_parser = parse_exr_compression)]
    pub exr_compression: ExrCompression,
    /// Glossy shading where a side has a glossy table: table (a lookup) or formula5 (the
    /// sum over D, the table's oracle; loads D).
    #[arg(long, default_value = "table", value_parser = parse_glossy)]
    pub glossy: GlossyShading,
    /// Output image: .exr (linear radiance) or .png (sRGB).
    #[arg(long)]
    pub out: PathBuf,
    /// Write the statistics JSON here.
    #[arg(long)]
    pub stats: Option<PathBuf>,
    /// No progress on standard error.
    #[arg(long)]
    pub quiet: bool,
}

/// Renders a stored solution (or a scene solved on the fly) through the service's render
/// entry point, relit emitters included; prints the statistics.
///
/// # Errors
/// Reader, solve, camera, encoding or I/O errors.
pub fn render(a: RenderArgs) -> anyhow::Result<()> {
    let (dir, solved, _tmp) = match (a.solution, a.scene) {
        (Some(dir), None) => (dir, None, None),
        (None, Some(scene)) => {
            let tmp = TempDir::new("render");
            let st = solve_file(&scene, a.photons, a.seed, a.emission, &tmp.0, a.quiet)?;
            (tmp.0.clone(), Some(st), Some(tmp))
        }
        _ => anyhow::bail!("give either a SCENE or --solution DIR"),
    };
    let loaded = LoadedVersion::open_with(&dir, a.glossy)?;
    let req = RenderRequest {
        camera: a.view.camera(512),
        spp: a.spp,
        seed: a.seed,
        view: View::Beauty,
    };
    let t = Instant::now();
    let img = loaded.render(&req).map_err(anyhow::Error::msg)?;
    let render_s = t.elapsed().as_secs_f64();
    write_image(&img, &a.out, a.exr_compression, &a.exposure)?;
    let mut st = match solved {
        Some(s) => s,
        None => serde_json::from_value(loaded.solution.manifest.stats.clone()).unwrap_or_default(),
    };
    st.seconds.render = render_s;
    st.peak_rss_bytes = crate::process::peak_rss_bytes();
    print_stats(&st, a.stats.as_deref())
}

/// `photonstore compare`.
#[derive(Debug, clap::Args)]
pub struct CompareArgs {
    /// The image.
    pub image: PathBuf,
    /// The reference.
    pub reference: PathBuf,
    /// Compare the means of N x N pixel blocks (1: pixels).
    #[arg(long, default_value_t = 1)]
    pub block: usize,
}

/// Prints the relative RMSE of an EXR image against a reference EXR, and both means.
///
/// # Errors
/// I/O or decoding errors; images of different sizes or a black reference.
pub fn compare(a: CompareArgs) -> anyhow::Result<()> {
    let (img, r) = (read_exr(&a.image)?, read_exr(&a.reference)?);
    let block_means = crate::pipeline::render::image::block_means;
    let (img, r) = (block_means(&img, a.block), block_means(&r, a.block));
    let rel = crate::pipeline::render::image::relative_rmse(&img, &r)
        .context("the images differ in size, or the reference is black")?;
    println!(
        "{}",
        serde_json::json!({
            "relative_rmse": rel,
            "mean": img.mean(),
            "reference_mean": r.mean(),
        })
    );
    Ok(())
}
