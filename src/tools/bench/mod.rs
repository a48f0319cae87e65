//! `photonstore bench`: one run that measures every phase of the pipeline against its
//! ceiling, so that speed claims come from one honest, repeatable measurement.
//!
//! What one scene's suite measures (medians over repetitions; each repetition a fresh
//! solution folder):
//! - the ceiling: closest-hit queries per second of the scene's BVH on random rays (origins
//!   uniform in the bounding box, directions uniform, drawn beforehand and not timed), all
//!   rayon threads. It is what a photon tracer that did nothing but cast rays would reach;
//! - tracing: a batch of N photons into the solution's hit store, photons/s and rays/s
//!   (BVH build excluded, reported apart), and their ratio to the ceiling (each
//!   repetition's trace against the mean of the ceilings measured just before and just
//!   after it, the median of those ratios);
//! - reconstruction and meshing of every side, seconds per million stored hits (the D grids
//!   of glossy surfaces: `null` when no side keeps D);
//! - rendering 512 x 512 from the stored solution at 1 and 16 samples per pixel (solution
//!   load and render BVH build reported apart);
//! - bytes per hit, hit and solution bytes, and peak resident memory per phase.
//!
//! Peak memory per phase: Linux lets a process reset its own high-water mark (write `5` to
//! `/proc/self/clear_refs`, since 4.0), so each phase's `VmHWM` is its own peak in this one
//! process; where the reset is refused the figures are cumulative high-water marks and
//! `peak_rss_per_phase` says so.

mod command;
pub mod family;

pub use command::{Args, run};

use std::path::{Path, PathBuf};
use std::time::Instant;

use glam::DVec3;
use rayon::prelude::*;
use serde::Serialize;

use crate::geom::rng::Rng;
use crate::geom::sampling::square_to_uniform_sphere;
use crate::pipeline::render::PinholeCamera;
use crate::pipeline::trace::Budget;
use crate::scene::accel::SceneAccel;
use crate::scene::{Camera, Scene};

use crate::process::{peak_rss_bytes, reset_peak_rss};
use crate::service::render::{Image, LoadedVersion, RenderRequest, View};
use crate::service::solve::{SolveError, SolveParams, solve};
use crate::service::trace_job::{TraceJobError, trace_batch};

/// Why a benchmark failed.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// Tracing failed.
    #[error(transparent)]
    Trace(#[from] TraceJobError),
    /// Solving or loading the solution failed.
    #[error(transparent)]
    Solve(#[from] SolveError),
    /// Something else (empty scene, bad camera, image I/O).
    #[error("{0}")]
    Invalid(String),
}

/// The median (upper median for an even count; 0 for none).
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

/// Least-squares slope of ln y against ln x: the exponent b of y ~ a x^b. `None` with fewer
/// than two distinct positive x.
pub fn loglog_slope(points: &[(f64, f64)]) -> Option<f64> {
    let p: Vec<(f64, f64)> = points
        .iter()
        .filter(|(x, y)| *x > 0.0 && *y > 0.0)
        .map(|(x, y)| (x.ln(), y.ln()))
        .collect();
    let n = p.len() as f64;
    let (mx, my) = (
        p.iter().map(|q| q.0).sum::<f64>() / n,
        p.iter().map(|q| q.1).sum::<f64>() / n,
    );
    let sxx: f64 = p.iter().map(|q| (q.0 - mx).powi(2)).sum();
    let sxy: f64 = p.iter().map(|q| (q.0 - mx) * (q.1 - my)).sum();
    (p.len() >= 2 && sxx > 1e-12).then(|| sxy / sxx)
}

/// Closest-hit queries per second of `accel`'s BVH on `rays` random rays (origins uniform in
/// `scene`'s bounding box, directions uniform on the sphere; repetition `rep` of the bench
/// draws its own set), all rayon threads; `None` for an empty scene.
///
/// Only the queries are timed: the rays are drawn beforehand, [`CEILING_CHUNK`] at a time
/// (untimed), and the query times of the chunks are summed. Drawing them inside the timed
/// loop (a counter-based generator per ray, a `sincos`) took about as long as the queries
/// themselves and made the ceiling, the raw closest-hit rate, read half its value.
pub fn ceiling(scene: &Scene, accel: &SceneAccel, rays: u64, rep: u64, seed: u64) -> Option<f64> {
    let (lo, hi) = scene.bbox()?;
    let mut chunk: Vec<(glam::Vec3, glam::Vec3)> = Vec::with_capacity(CEILING_CHUNK as usize);
    let mut timed = std::time::Duration::ZERO;
    let mut hits = 0u64;
    for first in (0..rays).step_by(CEILING_CHUNK as usize) {
        let end = (first + CEILING_CHUNK).min(rays);
        chunk.clear();
        (first as usize..end as usize)
            .into_par_iter()
            .map(|i| {
                let mut rng = Rng::new(seed, 1 << 40 | rep, i as u64);
                let o = lo + (hi - lo) * DVec3::new(rng.next_f64(), rng.next_f64(), rng.next_f64());
                let d = square_to_uniform_sphere(rng.next_2d_f64());
                (accel.to_local(o), d.as_vec3())
            })
            .collect_into_vec(&mut chunk);
        let t = Instant::now();
        hits += chunk
            .par_iter()
            .map(|&(o, d)| accel.bvh().closest_hit(o, d, 0.0, f32::INFINITY).is_some() as u64)
            .sum::<u64>();
        timed += t.elapsed();
    }
    std::hint::black_box(hits);
    Some(rays as f64 / timed.as_secs_f64().max(1e-9))
}

/// Rays drawn at a time for [`ceiling`]: enough that a chunk's queries take milliseconds
/// (the timer's overhead and the pool's start-up are negligible), few enough to stay in
/// the cache (1.5 MB).
pub const CEILING_CHUNK: u64 = 65_536;

/// Peak resident memory of each phase, bytes.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct PhaseRss {
    /// Tracing into the hit store.
    pub trace: u64,
    /// Reconstruction and meshing (one call: their peaks cannot be told apart).
    pub reconstruct_mesh: u64,
    /// Loading the stored solution and rendering from it.
    pub render: u64,
}

/// One repetition of the whole pipeline.
#[derive(Debug, Clone, Default, Serialize)]
pub struct PipelineRun {
    /// Photons traced.
    pub photons: u64,
    /// The new-view series: (spp, render seconds, relative RMSE).
    pub new_view: Vec<(u32, f64, f64)>,
    /// Rays cast by the tracer.
    pub rays: u64,
    /// Hits stored.
    pub hits: u64,
    /// BVH build inside the trace batch, s.
    pub build_s: f64,
    /// Tracing, BVH build excluded, s.
    pub trace_s: f64,
    /// Reconstruction, s.
    pub reconstruct_s: f64,
    /// Meshing and writing function files, s.
    pub mesh_s: f64,
    /// Reconstruction of the directional irradiance D on glossy sides, s.
    pub reconstruct_d_s: f64,
    /// Meshing of D's slices and writing their files, s.
    pub mesh_d_s: f64,
    /// D slices stored (0 without glossy sides that keep D).
    pub directional_grids: u64,
    /// Loading the solution and building the render BVH, s.
    pub load_s: f64,
    /// 512 x 512 at 1 spp, s.
    pub render_1spp_s: f64,
    /// 512 x 512 at 16 spp, s (`None` when not asked for).
    pub render_16spp_s: Option<f64>,
    /// The glTF export of the loaded version (exposure 1), s.
    pub export_s: f64,
    /// Bytes of the GLB.
    pub export_bytes: u64,
    /// Vertices and triangles of the GLB.
    pub export_geometry: (u64, u64),
    /// Bytes of one stored hit record.
    pub record_bytes: usize,
    /// Bytes of the hit files.
    pub hit_bytes: u64,
    /// Bytes of the stored solution (function files and manifest).
    pub solution_bytes: u64,
    /// Dense grid points reconstructed.
    pub grid_points: u64,
    /// Mesh vertices and triangles stored.
    pub mesh_vertices: u64,
    /// Mesh triangles stored.
    pub mesh_triangles: u64,
    /// Chart groups.
    pub groups: u64,
    /// Peak memory per phase.
    pub rss: PhaseRss,
}

impl PipelineRun {
    /// All four phases: BVH build and trace, reconstruction, meshing, solution load and a
    /// 512 x 512 render at 1 spp.
    pub fn pipeline_s(&self) -> f64 {
        self.build_s
            + self.trace_s
            + self.reconstruct_s
            + self.mesh_s
            + self.reconstruct_d_s
            + self.mesh_d_s
            + self.load_s
            + self.render_1spp_s
    }
}

/// A temporary folder removed when dropped.
struct TempDir(PathBuf);
impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// What [`run_pipeline`] renders.
#[derive(Debug, Clone)]
pub struct RenderPlan {
    /// The camera (its size is replaced by 512 x 512).
    pub camera: Camera,
    /// Also time 16 spp.
    pub spp16: bool,
    /// Write the 16 spp (else 1 spp) image as PNG here.
    pub png: Option<PathBuf>,
    /// Also render this reference's camera at [`NEW_VIEW_SPP`] and score each image.
    pub reference: Option<ReferenceView>,
}

/// Samples per pixel of the new-view series.
pub const NEW_VIEW_SPP: [u32; 3] = [1, 4, 16];

/// An independent reference image and its camera, for the new-view series: what a user
/// asking for a view the solution was not made for gets, and how fast.
#[derive(Debug, Clone)]
pub struct ReferenceView {
    /// Where the reference came from.
    pub name: String,
    /// Its camera (size included).
    pub camera: Camera,
    /// The image.
    pub image: crate::pipeline::render::Image,
}

impl ReferenceView {
    /// Reads `exr` and its camera from the JSON beside it (same stem, `.json`, with
    /// `camera: {eye, look, up, fov, width, height}` as `../shared/refs/` writes it).
    ///
    /// # Errors
    /// A message naming the file and what is missing or wrong.
    pub fn load(exr: &Path) -> Result<ReferenceView, String> {
        let json = exr.with_extension("json");
        let text = std::fs::read_to_string(&json)
            .map_err(|e| format!("reading {}: {e}", json.display()))?;
        let doc: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| format!("{}: {e}", json.display()))?;
        let c = &doc["camera"];
        let v3 = |k: &str| -> Result<glam::DVec3, String> {
            let a = c[k]
                .as_array()
                .filter(|a| a.len() == 3)
                .ok_or_else(|| format!("{}: camera.{k} is not an array of 3", json.display()))?;
            let f = |i: usize| a[i].as_f64().unwrap_or(f64::NAN);
            Ok(glam::DVec3::new(f(0), f(1), f(2)))
        };
        let num = |k: &str| {
            c[k].as_f64()
                .ok_or_else(|| format!("{}: camera.{k} is not a number", json.display()))
        };
        let camera = Camera {
            eye: v3("eye")?,
            look: v3("look")?,
            up: v3("up")?,
            fov_deg: num("fov")?,
            width: num("width")? as u32,
            height: num("height")? as u32,
        };
        PinholeCamera::new(&camera).map_err(|e| format!("{}: {e}", json.display()))?;
        let bytes = std::fs::read(exr).map_err(|e| format!("reading {}: {e}", exr.display()))?;
        let image = crate::pipeline::render::Image::from_exr(&bytes)
            .map_err(|e| format!("{}: {e}", exr.display()))?;
        if (image.width, image.height) != (camera.width, camera.height) {
            return Err(format!(
                "{}: {}x{} pixels, its camera says {}x{}",
                exr.display(),
                image.width,
                image.height,
                camera.width,
                camera.height
            ));
        }
        Ok(ReferenceView {
            name: exr.display().to_string(),
            camera,
            image,
        })
    }
}

/// One point of the new-view series.
#[derive(Debug, Clone, Serialize)]
pub struct NewViewPoint {
    /// Samples per pixel.
    pub spp: u32,
    /// Render time from the loaded solution, ms (median of the repetitions).
    pub render_ms: f64,
    /// Relative RMSE against the reference (`sqrt(mean((x-r)^2)) / mean(r)`).
    pub relative_rmse: f64,
}

/// Runs the whole pipeline once on `scene` with `photons` photons in a fresh folder under
/// `work`: trace into the solution's hit store (so that rays are counted), solve the traced
/// hits (reconstruct and mesh every side), load the published version and render it.
/// `after_trace` runs right after the trace, outside every phase's timing and peak memory
/// (the suite measures the ceiling there).
///
/// # Errors
/// [`BenchError`] from any phase.
pub fn run_pipeline(
    scene: &Scene,
    params: &SolveParams,
    photons: u64,
    render: &RenderPlan,
    work: &Path,
    after_trace: &mut dyn FnMut(),
) -> Result<PipelineRun, BenchError> {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = TempDir(work.join(format!("photonstore-bench-{}-{n}", std::process::id())));
    let _ = std::fs::remove_dir_all(&dir.0);
    let mut run = PipelineRun {
        photons,
        ..PipelineRun::default()
    };
    // Phase 1: trace into the store the solve reads (`solve` with no new photons then
    // reconstructs every side, since no version exists yet).
    reset_peak_rss();
    let report = trace_batch(
        scene,
        &params.trace,
        &dir.0.join("hits"),
        Budget::All { count: photons },
        &mut |_, _| {},
    )?;
    run.rss.trace = peak_rss_bytes();
    after_trace();
    run.rays = report.stats.rays;
    run.hits = report.stats.hits;
    run.build_s = report.build_s;
    run.trace_s = report.trace_s;
    run.hit_bytes = report.store_bytes;
    run.record_bytes = report.bytes_per_hit;
    // Phases 2 and 3.
    reset_peak_rss();
    let st = solve(scene, params, &dir.0, Budget::All { count: 0 }, Vec::new())?;
    run.rss.reconstruct_mesh = peak_rss_bytes();
    run.reconstruct_s = st.seconds.reconstruct;
    run.mesh_s = st.seconds.mesh;
    run.reconstruct_d_s = st.seconds.directional_reconstruct;
    run.mesh_d_s = st.seconds.directional_mesh;
    run.directional_grids = st.directional_grids;
    run.solution_bytes = st.solution_bytes;
    run.grid_points = st.grid_points;
    run.mesh_vertices = st.mesh_vertices;
    run.mesh_triangles = st.mesh_triangles;
    run.groups = st.groups;
    // Phase 4: the stored version, as `render --solution` reads it.
    reset_peak_rss();
    let t = Instant::now();
    let loaded = LoadedVersion::open(&dir.0)?;
    run.load_s = t.elapsed().as_secs_f64();
    let cam = Camera {
        width: 512,
        height: 512,
        ..render.camera.clone()
    };
    PinholeCamera::new(&cam).map_err(BenchError::Invalid)?;
    let mut last = None;
    for spp in [1, 16] {
        if spp == 16 && !render.spp16 {
            continue;
        }
        let (img, s) = timed_render(&loaded, &cam, spp)?;
        if spp == 1 {
            run.render_1spp_s = s;
        } else {
            run.render_16spp_s = Some(s);
        }
        last = Some(img);
    }
    run.rss.render = peak_rss_bytes();
    // The glTF export of the same loaded version (not one of the four phases).
    let t = Instant::now();
    let glb = crate::service::export::export_loaded(&loaded, 1.0)
        .map_err(|e| BenchError::Invalid(format!("the glTF export: {e}")))?;
    run.export_s = t.elapsed().as_secs_f64();
    run.export_bytes = glb.glb.len() as u64;
    run.export_geometry = (glb.vertices as u64, glb.triangles as u64);
    if let Some(r) = &render.reference {
        for spp in NEW_VIEW_SPP {
            let (img, s) = timed_render(&loaded, &r.camera, spp)?;
            let rel =
                crate::pipeline::render::image::relative_rmse(&img, &r.image).unwrap_or(f64::NAN);
            run.new_view.push((spp, s, rel));
        }
    }
    if let (Some(p), Some(img)) = (&render.png, last) {
        let bytes = img
            .to_png(img.auto_exposure())
            .map_err(|e| BenchError::Invalid(format!("encoding {}: {e}", p.display())))?;
        std::fs::write(p, bytes)
            .map_err(|e| BenchError::Invalid(format!("writing {}: {e}", p.display())))?;
    }
    Ok(run)
}

/// Renders `camera` from the loaded version at `spp` with the default parameters, through
/// the service's render entry point: the image and the render's wall seconds.
fn timed_render(
    loaded: &LoadedVersion,
    camera: &Camera,
    spp: u32,
) -> Result<(Image, f64), BenchError> {
    let req = RenderRequest {
        camera: camera.clone(),
        spp,
        seed: crate::pipeline::render::RenderParams::default().seed,
        view: View::Beauty,
    };
    let t = Instant::now();
    let img = loaded.render(&req).map_err(BenchError::Invalid)?;
    Ok((img, t.elapsed().as_secs_f64()))
}

/// Peak resident memory of the phases, bytes, and how it was measured.
#[derive(Debug, Clone, Serialize)]
pub struct PeakRss {
    /// `per-phase` (the high-water mark reset before each phase) or `cumulative`.
    pub mode: &'static str,
    /// Tracing.
    pub trace: u64,
    /// Reconstruction and meshing.
    pub reconstruct_mesh: u64,
    /// Solution load and rendering.
    pub render: u64,
}

/// Seconds of each phase (medians).
#[derive(Debug, Clone, Serialize)]
pub struct PhaseTimes {
    /// BVH build for tracing.
    pub bvh_build: f64,
    /// Tracing.
    pub trace: f64,
    /// Reconstruction.
    pub reconstruct: f64,
    /// Meshing.
    pub mesh: f64,
    /// Solution load and render BVH build.
    pub load: f64,
    /// 512 x 512 at 1 spp.
    pub render_1spp: f64,
}

/// One scene's suite: the figures the issue asks for (medians over `repetitions`).
#[derive(Debug, Clone, Serialize)]
pub struct SceneReport {
    /// What was measured (a file name or a generated family member).
    pub scene: String,
    /// Surfaces in the scene.
    pub surfaces: usize,
    /// Triangles in its BVH.
    pub triangles: usize,
    /// Lights.
    pub lights: usize,
    /// Photons per repetition.
    pub photons: u64,
    /// Repetitions the medians are over.
    pub repetitions: usize,
    /// Random rays per ceiling repetition.
    pub ceiling_rays: u64,
    /// Closest-hit queries per second on random rays, all threads.
    pub ceiling_rays_per_s: f64,
    /// Photons per second of the trace batch (BVH build excluded).
    pub trace_photons_per_s: f64,
    /// Rays per second of the trace batch.
    pub trace_rays_per_s: f64,
    /// Median over the repetitions of the trace's rays per second over the mean of the
    /// ceilings measured just before and just after it (each ratio of rates of one moment).
    pub trace_to_ceiling: f64,
    /// Rays per photon.
    pub rays_per_photon: f64,
    /// Hits stored per photon.
    pub hits_per_photon: f64,
    /// Hits stored.
    pub hits: u64,
    /// Reconstruction of the E grids, seconds per million stored hits.
    pub reconstruct_s_per_mhit: f64,
    /// Meshing of the E grids, seconds per million stored hits.
    pub mesh_s_per_mhit: f64,
    /// Reconstruction of directional (D) grids, seconds per million glossy hits: `null`
    /// until D grids are built (and for scenes without a glossy part).
    pub reconstruct_d_s_per_mhit: Option<f64>,
    /// Meshing of D grids: `null` likewise.
    pub mesh_d_s_per_mhit: Option<f64>,
    /// `true` when the scene has glossy surfaces (whose D grids are not measured yet).
    pub has_glossy: bool,
    /// 512 x 512 at 1 spp from the stored solution, ms (render only).
    pub render_ms_512_1spp: f64,
    /// 512 x 512 at 16 spp, ms (`null` when skipped).
    pub render_ms_512_16spp: Option<f64>,
    /// The reference the new-view series is scored against (`null`: no series).
    pub new_view_reference: Option<String>,
    /// New views: render time and error against an independent reference, per spp.
    pub new_view: Vec<NewViewPoint>,
    /// Bytes per stored hit record.
    pub bytes_per_hit: f64,
    /// Bytes of the hit files per hit, file headers included.
    pub hit_file_bytes_per_hit: f64,
    /// Bytes of the hit files.
    pub hit_bytes: u64,
    /// Bytes of the stored solution (function files and manifest; hits excluded).
    pub solution_bytes: u64,
    /// The glTF export of the stored version (`photonstore export`), ms.
    pub export_ms: f64,
    /// Bytes of the exported GLB.
    pub export_bytes: u64,
    /// Vertices of the exported GLB.
    pub export_vertices: u64,
    /// Triangles of the exported GLB.
    pub export_triangles: u64,
    /// Grid points reconstructed.
    pub grid_points: u64,
    /// Mesh vertices stored.
    pub mesh_vertices: u64,
    /// Mesh triangles stored.
    pub mesh_triangles: u64,
    /// Chart groups.
    pub groups: u64,
    /// Largest peak resident memory of any phase, bytes (the whole run's high-water mark
    /// when the per-phase reset is unavailable).
    pub peak_rss_bytes: u64,
    /// Peak resident memory per phase.
    pub peak_rss_per_phase: PeakRss,
    /// All four phases, s (the median of the repetitions' sums).
    pub pipeline_s: f64,
    /// Each phase, s.
    pub phase_s: PhaseTimes,
    /// The camera rendered.
    pub camera: Camera,
}

/// How a suite runs.
#[derive(Debug, Clone)]
pub struct SuiteConfig {
    /// Photons per repetition.
    pub photons: u64,
    /// Repetitions.
    pub repetitions: usize,
    /// Solve parameters.
    pub params: SolveParams,
    /// Random rays per ceiling repetition.
    pub ceiling_rays: u64,
    /// Also render at 16 spp.
    pub spp16: bool,
    /// Folder for the temporary solutions.
    pub work: PathBuf,
    /// Folder for PNG images of the renders (none when `None`).
    pub images: Option<PathBuf>,
    /// A reference view to score new-view renders against (the main scene's suite only).
    pub reference: Option<ReferenceView>,
}

fn slug(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect()
}

/// Runs one scene's suite.
///
/// # Errors
/// [`BenchError`] from any phase.
pub fn bench_scene(
    name: &str,
    scene: &Scene,
    camera: &Camera,
    cfg: &SuiteConfig,
) -> Result<SceneReport, BenchError> {
    let reps = cfg.repetitions.max(1);
    if scene.bbox().is_none() {
        return Err(BenchError::Invalid(format!("{name}: the scene is empty")));
    }
    let mut triangles = 0;
    // Per repetition: the ceiling measured right before its trace and right after it.
    let mut ceilings: Vec<[Option<f64>; 2]> = Vec::with_capacity(reps);
    let mut runs = Vec::with_capacity(reps);
    for rep in 0..reps {
        // The ceiling is measured right before and right after each repetition's trace,
        // and the ratio is taken against their mean, repetition by repetition: this
        // machine's speed moves by up to 2x from one minute to the next. With every ceiling
        // measured first, a drift between the two phases moved the ratio by 0.05 either
        // way; with the ceiling before the trace alone, a drift during the trace stayed in
        // the ratio, where against the mean of both sides a steady drift cancels to first
        // order. The BVH is built again for each ceiling and dropped, so that the trace's
        // peak memory is its own.
        let measure = |second: bool| {
            let accel = SceneAccel::build(scene, cfg.params.trace.segments);
            let rays_per_s = ceiling(
                scene,
                &accel,
                cfg.ceiling_rays,
                2 * rep as u64 + u64::from(second),
                cfg.params.trace.seed,
            );
            (accel.triangle_count(), rays_per_s)
        };
        let (t, before) = measure(false);
        triangles = t;
        let mut after = None;
        let plan = RenderPlan {
            camera: camera.clone(),
            spp16: cfg.spp16,
            png: cfg
                .images
                .as_ref()
                .filter(|_| rep == 0)
                .map(|d| d.join(format!("{}.png", slug(name)))),
            reference: cfg.reference.clone(),
        };
        runs.push(run_pipeline(
            scene,
            &cfg.params,
            cfg.photons,
            &plan,
            &cfg.work,
            &mut || after = measure(true).1,
        )?);
        ceilings.push([before, after]);
    }
    let med = |f: &dyn Fn(&PipelineRun) -> f64| median(runs.iter().map(f).collect());
    let trace_to_ceiling = median(
        runs.iter()
            .zip(&ceilings)
            .filter_map(|(r, c)| {
                let c: Vec<f64> = c.iter().flatten().copied().collect();
                // Guard: no ceiling (an empty scene, refused above) gives no ratio.
                (!c.is_empty()).then(|| {
                    let mean = c.iter().sum::<f64>() / c.len() as f64;
                    r.rays as f64 / r.trace_s.max(1e-9) / mean.max(1e-9)
                })
            })
            .collect(),
    );
    let ceiling_rays_per_s = median(ceilings.iter().flatten().flatten().copied().collect());
    let trace_s = med(&|r| r.trace_s);
    let photons_per_s = med(&|r| r.photons as f64 / r.trace_s.max(1e-9));
    let rays_per_s = med(&|r| r.rays as f64 / r.trace_s.max(1e-9));
    let last = runs.last().cloned().unwrap_or_default();
    let mhits = (last.hits as f64 / 1e6).max(1e-12);
    let max_rss = |f: &dyn Fn(&PhaseRss) -> u64| runs.iter().map(|r| f(&r.rss)).max().unwrap_or(0);
    let per_phase = reset_peak_rss();
    let rss = PeakRss {
        mode: if per_phase { "per-phase" } else { "cumulative" },
        trace: max_rss(&|r| r.trace),
        reconstruct_mesh: max_rss(&|r| r.reconstruct_mesh),
        render: max_rss(&|r| r.render),
    };
    let has_glossy = scene.materials.iter().any(|m| m.has_glossy());
    Ok(SceneReport {
        scene: name.to_string(),
        surfaces: scene.surfaces.len(),
        triangles,
        lights: scene.lights.len(),
        photons: cfg.photons,
        repetitions: reps,
        ceiling_rays: cfg.ceiling_rays,
        ceiling_rays_per_s,
        trace_photons_per_s: photons_per_s,
        trace_rays_per_s: rays_per_s,
        trace_to_ceiling,
        rays_per_photon: last.rays as f64 / last.photons.max(1) as f64,
        hits_per_photon: last.hits as f64 / last.photons.max(1) as f64,
        hits: last.hits,
        reconstruct_s_per_mhit: med(&|r| r.reconstruct_s) / mhits,
        mesh_s_per_mhit: med(&|r| r.mesh_s) / mhits,
        // Per million stored hits of the whole scene (like E's), when any side keeps D.
        reconstruct_d_s_per_mhit: (last.directional_grids > 0)
            .then(|| med(&|r| r.reconstruct_d_s) / mhits),
        mesh_d_s_per_mhit: (last.directional_grids > 0).then(|| med(&|r| r.mesh_d_s) / mhits),
        has_glossy,
        render_ms_512_1spp: 1e3 * med(&|r| r.render_1spp_s),
        render_ms_512_16spp: cfg
            .spp16
            .then(|| 1e3 * med(&|r| r.render_16spp_s.unwrap_or(0.0))),
        new_view_reference: cfg.reference.as_ref().map(|r| r.name.clone()),
        new_view: (0..last.new_view.len())
            .map(|i| NewViewPoint {
                spp: last.new_view[i].0,
                render_ms: 1e3 * med(&|r| r.new_view.get(i).map_or(0.0, |p| p.1)),
                relative_rmse: last.new_view[i].2,
            })
            .collect(),
        bytes_per_hit: last.record_bytes as f64,
        hit_file_bytes_per_hit: last.hit_bytes as f64 / last.hits.max(1) as f64,
        hit_bytes: last.hit_bytes,
        solution_bytes: last.solution_bytes,
        export_ms: 1e3 * med(&|r| r.export_s),
        export_bytes: last.export_bytes,
        export_vertices: last.export_geometry.0,
        export_triangles: last.export_geometry.1,
        grid_points: last.grid_points,
        mesh_vertices: last.mesh_vertices,
        mesh_triangles: last.mesh_triangles,
        groups: last.groups,
        peak_rss_bytes: rss.trace.max(rss.reconstruct_mesh).max(rss.render),
        peak_rss_per_phase: rss,
        pipeline_s: med(&PipelineRun::pipeline_s),
        phase_s: PhaseTimes {
            bvh_build: med(&|r| r.build_s),
            trace: trace_s,
            reconstruct: med(&|r| r.reconstruct_s),
            mesh: med(&|r| r.mesh_s),
            load: med(&|r| r.load_s),
            render_1spp: med(&|r| r.render_1spp_s),
        },
        camera: Camera {
            width: 512,
            height: 512,
            ..camera.clone()
        },
    })
}

/// One point of a scaling series.
#[derive(Debug, Clone, Serialize)]
pub struct ScalePoint {
    /// The variable: photons, or surfaces.
    pub x: f64,
    /// Surfaces of the scene.
    pub surfaces: usize,
    /// Chart groups (what reconstruction sees).
    pub groups: u64,
    /// Photons.
    pub photons: u64,
    /// Median total of the four phases, s.
    pub pipeline_s: f64,
    /// Median tracing (with BVH build), s.
    pub trace_s: f64,
    /// Median reconstruction plus meshing, s.
    pub reconstruct_mesh_s: f64,
}

/// A scaling series and its log-log exponent.
#[derive(Debug, Clone, Serialize)]
pub struct ScaleSeries {
    /// What varies, and in which scene family.
    pub what: String,
    /// The points.
    pub points: Vec<ScalePoint>,
    /// Exponent b of pipeline_s ~ x^b (least squares on logs).
    pub exponent: Option<f64>,
    /// The same for tracing alone.
    pub trace_exponent: Option<f64>,
    /// The same for reconstruction plus meshing.
    pub reconstruct_mesh_exponent: Option<f64>,
}

/// Runs `reps` pipelines per scene of `family` (x, scene) and fits the exponents.
///
/// # Errors
/// [`BenchError`] from any run.
pub fn scale_series(
    what: &str,
    family: &[(f64, Scene, u64)],
    camera: &Camera,
    cfg: &SuiteConfig,
) -> Result<ScaleSeries, BenchError> {
    let mut points = Vec::new();
    for (x, scene, photons) in family {
        let plan = RenderPlan {
            camera: camera.clone(),
            spp16: false,
            png: None,
            reference: None,
        };
        let runs = (0..cfg.repetitions.max(1))
            .map(|_| run_pipeline(scene, &cfg.params, *photons, &plan, &cfg.work, &mut || {}))
            .collect::<Result<Vec<_>, _>>()?;
        let med = |f: &dyn Fn(&PipelineRun) -> f64| median(runs.iter().map(f).collect());
        points.push(ScalePoint {
            x: *x,
            surfaces: scene.surfaces.len(),
            groups: runs.first().map_or(0, |r| r.groups),
            photons: *photons,
            pipeline_s: med(&PipelineRun::pipeline_s),
            trace_s: med(&|r| r.build_s + r.trace_s),
            reconstruct_mesh_s: med(&|r| r.reconstruct_s + r.mesh_s),
        });
    }
    let fit = |f: &dyn Fn(&ScalePoint) -> f64| {
        loglog_slope(&points.iter().map(|p| (p.x, f(p))).collect::<Vec<_>>())
    };
    Ok(ScaleSeries {
        what: what.to_string(),
        exponent: fit(&|p| p.pipeline_s),
        trace_exponent: fit(&|p| p.trace_s),
        reconstruct_mesh_exponent: fit(&|p| p.reconstruct_mesh_s),
        points,
    })
}

/// The machine the figures come from.
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    /// Rayon threads (the figures' parallelism).
    pub threads: usize,
    /// Cores the OS offers this process.
    pub cores: usize,
    /// 1-minute load average when the run started (other work on the machine slows every
    /// figure; ratios within one run are the robust ones).
    pub load_average_1m: Option<f64>,
}

impl Machine {
    /// This machine, now.
    pub fn now() -> Machine {
        Machine {
            threads: rayon::current_num_threads(),
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            load_average_1m: crate::process::load_average_1m(),
        }
    }
}

/// A real scene that was asked for but is absent.
#[derive(Debug, Clone, Serialize)]
pub struct Skipped {
    /// The path looked for.
    pub scene: String,
    /// Why it was skipped.
    pub reason: String,
}

/// Everything `photonstore bench` prints: the main scene's figures at the top level, then the
/// optional scaling series and real-scene suites.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Rayon threads.
    pub threads: usize,
    /// The machine.
    pub machine: Machine,
    /// The main scene's suite (flattened: its keys are the report's).
    #[serde(flatten)]
    pub main: SceneReport,
    /// Scaling series (`--scale`), empty otherwise.
    pub scaling: Vec<ScaleSeries>,
    /// Real scenes at scale (`--real`), empty otherwise.
    pub real_scenes: Vec<SceneReport>,
    /// Real scenes asked for but absent.
    pub skipped: Vec<Skipped>,
    /// Wall seconds of the whole benchmark.
    pub bench_wall_s: f64,
}

/// The human-readable table of one scene's figures.
pub fn table(r: &SceneReport) -> String {
    let mb = |b: u64| b as f64 / 1e6;
    let opt =
        |v: Option<f64>, unit: &str| v.map_or("null".to_string(), |x| format!("{x:.3} {unit}"));
    let mut rows: Vec<(String, String)> = vec![
        (
            "scene".into(),
            format!(
                "{} ({} surfaces, {} triangles, {} lights, {} groups)",
                r.scene, r.surfaces, r.triangles, r.lights, r.groups
            ),
        ),
        (
            "photons x repetitions".into(),
            format!("{} x {}", r.photons, r.repetitions),
        ),
        (
            "ceiling (random rays, closest hit)".into(),
            format!("{:.2} M rays/s", r.ceiling_rays_per_s / 1e6),
        ),
        (
            "trace".into(),
            format!(
                "{:.3} M photons/s, {:.2} M rays/s = {:.2} of ceiling ({:.2} rays, {:.2} hits per photon)",
                r.trace_photons_per_s / 1e6,
                r.trace_rays_per_s / 1e6,
                r.trace_to_ceiling,
                r.rays_per_photon,
                r.hits_per_photon
            ),
        ),
        (
            "reconstruct E".into(),
            format!(
                "{:.3} s/Mhit ({:.3} s for {:.2} M hits)",
                r.reconstruct_s_per_mhit,
                r.phase_s.reconstruct,
                r.hits as f64 / 1e6
            ),
        ),
        (
            "mesh E".into(),
            format!("{:.3} s/Mhit ({:.3} s)", r.mesh_s_per_mhit, r.phase_s.mesh),
        ),
        (
            "reconstruct / mesh D".into(),
            format!(
                "{} / {}{}",
                opt(r.reconstruct_d_s_per_mhit, "s/Mhit"),
                opt(r.mesh_d_s_per_mhit, "s/Mhit"),
                match (r.has_glossy, r.reconstruct_d_s_per_mhit) {
                    (true, None) => " (glossy surfaces present; every glossy side traces its lobe)",
                    _ => "",
                }
            ),
        ),
        (
            "render 512x512 from the solution".into(),
            format!(
                "1 spp {:.1} ms, 16 spp {} (load {:.3} s)",
                r.render_ms_512_1spp,
                r.render_ms_512_16spp
                    .map_or("skipped".to_string(), |x| format!("{x:.1} ms")),
                r.phase_s.load
            ),
        ),
        (
            "new view vs reference".into(),
            if r.new_view.is_empty() {
                "no reference".to_string()
            } else {
                r.new_view
                    .iter()
                    .map(|p| {
                        format!(
                            "{} spp {:.1} ms rel RMSE {:.4}",
                            p.spp, p.render_ms, p.relative_rmse
                        )
                    })
                    .collect::<Vec<_>>()
                    .join("; ")
            },
        ),
        (
            "storage".into(),
            format!(
                "{:.0} bytes/hit ({:.2} with file headers), hits {:.1} MB, solution {:.2} MB ({} mesh vertices)",
                r.bytes_per_hit,
                r.hit_file_bytes_per_hit,
                mb(r.hit_bytes),
                mb(r.solution_bytes),
                r.mesh_vertices
            ),
        ),
        (
            "glTF export".into(),
            format!(
                "{:.1} ms, {:.2} MB ({} vertices, {} triangles)",
                r.export_ms,
                mb(r.export_bytes),
                r.export_vertices,
                r.export_triangles
            ),
        ),
        (
            format!("peak RSS ({})", r.peak_rss_per_phase.mode),
            format!(
                "trace {:.1} MB, reconstruct+mesh {:.1} MB, render {:.1} MB",
                mb(r.peak_rss_per_phase.trace),
                mb(r.peak_rss_per_phase.reconstruct_mesh),
                mb(r.peak_rss_per_phase.render)
            ),
        ),
        (
            "all four phases".into(),
            format!(
                "{:.3} s (build {:.3} + trace {:.3} + reconstruct {:.3} + mesh {:.3} + load {:.3} + render {:.3})",
                r.pipeline_s,
                r.phase_s.bvh_build,
                r.phase_s.trace,
                r.phase_s.reconstruct,
                r.phase_s.mesh,
                r.phase_s.load,
                r.phase_s.render_1spp
            ),
        ),
    ];
    let w = rows.iter().map(|(k, _)| k.len()).max().unwrap_or(0);
    rows.iter_mut()
        .map(|(k, v)| format!("  {k:<w$}  {v}\n"))
        .collect()
}

/// The human-readable lines of a scaling series.
pub fn scale_table(s: &ScaleSeries) -> String {
    let mut out = format!(
        "  {}: exponent {} (trace {}, reconstruct+mesh {})\n",
        s.what,
        s.exponent.map_or("-".into(), |e| format!("{e:.2}")),
        s.trace_exponent.map_or("-".into(), |e| format!("{e:.2}")),
        s.reconstruct_mesh_exponent
            .map_or("-".into(), |e| format!("{e:.2}")),
    );
    for p in &s.points {
        out += &format!(
            "    x {:>10}  surfaces {:>6}  groups {:>5}  photons {:>9}  total {:.3} s  trace {:.3} s  reconstruct+mesh {:.3} s\n",
            p.x, p.surfaces, p.groups, p.photons, p.pipeline_s, p.trace_s, p.reconstruct_mesh_s
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loglog_slope_recovers_a_power_law() {
        let pts: Vec<(f64, f64)> = [1e5, 1e6, 1e7]
            .iter()
            .map(|&x: &f64| (x, 3.0 * x.powf(0.9)))
            .collect();
        assert!((loglog_slope(&pts).unwrap() - 0.9).abs() < 1e-9);
        assert_eq!(loglog_slope(&[(1.0, 2.0)]), None);
    }

    #[test]
    fn median_takes_the_middle() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![]), 0.0);
    }
}
