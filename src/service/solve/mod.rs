//! Solving and refining a stored solution: trace a batch, reconstruct and mesh what changed,
//! publish a new version atomically. One file per phase: [`plan`] (which sides change),
//! [`reconstruct`] (E), [`directional`] (D on glossy sides), [`mesh`] (function files),
//! [`publish`] (the manifest and the statistics).
//!
//! What is left out, and reported in [`SolveStats::left_out`]:
//! - no hit records on surfaces without a diffuse or glossy part (mirrors, glass, black);
//! - no E grid where rd and td are zero (unless the side is glossy and keeps D, which is
//!   relative to E);
//! - no directional irradiance D on surfaces without a glossy part, nor on glossy surfaces
//!   rougher-than-nothing but below `glossy_trace_alpha` (rendered by tracing lobe samples);
//! - no D slice for a hemisphere cell no energy arrives from;
//! - after a refinement, a side whose hits all come from one light and that received no new
//!   hits is not recomputed: its function file stores the light-independent density
//!   S = sum rho k / h^2 and E = Phi_i / m_i * S at lookup, exact for any m_i.

mod directional;
mod mesh;
mod plan;
mod publish;
mod reconstruct;

use std::path::Path;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::cancel::CancelToken;
use crate::pipeline::params::{MeshParams, ReconstructParams, TraceParams};
use crate::pipeline::trace::Budget;
use crate::scene::{Material, Scene, json};
use crate::storage::StorageError;
use crate::storage::solution::{SolutionManifest, SolutionStore};

use super::trace_job::{TraceJobError, open_store, trace_into};
use crate::pipeline::error_estimate::ErrorEstimate;

/// Every parameter of a solution.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolveParams {
    /// Particle tracing.
    pub trace: TraceParams,
    /// Reconstruction.
    pub reconstruct: ReconstructParams,
    /// Meshing.
    pub mesh: MeshParams,
    /// Skip the split-half error estimate ([`crate::pipeline::error_estimate`]; it costs about a
    /// quarter of the reconstruct phase). Default false: every version carries one.
    pub no_error_estimate: bool,
}

/// One thing the solution leaves out because the scene does not need it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct LeftOut {
    /// What was left out.
    pub what: String,
    /// How many (surfaces, groups or sides).
    pub count: u64,
    /// Why.
    pub reason: String,
}

/// One row of a solution's convergence history (for the service's
/// `GET /scenes/{id}/convergence`): one per published version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConvergenceRow {
    /// Solution version.
    pub version: u64,
    /// Photons emitted in all by that version.
    pub photons: u64,
    /// Seconds of trace + reconstruct + mesh summed over this and earlier versions.
    pub cumulative_seconds: f64,
    /// The split-half relative standard error of E ([`ErrorEstimate::rel_std_error`]),
    /// `None` when the version has none.
    pub rel_std_error: Option<f64>,
}

/// Wall seconds per phase.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PhaseSeconds {
    /// Particle tracing (with the BVH build).
    pub trace: f64,
    /// Reconstruction.
    pub reconstruct: f64,
    /// Meshing (and writing function files).
    pub mesh: f64,
    /// Rendering (filled in by the render command).
    pub render: f64,
    /// Reconstruction of directional irradiance D (wall seconds, after E's).
    #[serde(default)]
    pub directional_reconstruct: f64,
    /// Meshing of D's slices and writing their files (wall seconds, the glossy tables
    /// included).
    #[serde(default)]
    pub directional_mesh: f64,
    /// Building and writing the glossy tables: seconds summed over the sides (which run in
    /// parallel), part of `directional_mesh`.
    #[serde(default)]
    pub glossy_table: f64,
}

/// Stored bytes of one side of one chart group: E and D.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SideBytes {
    /// Chart group index.
    pub group: u64,
    /// Names of the member surfaces.
    pub surfaces: Vec<String>,
    /// Front (true) or back side.
    pub front: bool,
    /// Bytes of the E function file.
    pub e_bytes: u64,
    /// Bytes of the D slice file (0 without D).
    pub d_bytes: u64,
    /// D slices stored.
    pub d_slices: u64,
    /// Hemisphere grid, rings x sectors (0 x 0 without D).
    pub hemisphere: [u32; 2],
    /// How the glossy part renders: `directional`, `traced`, or `none` (no glossy part).
    pub glossy: String,
}

/// What a solve or refine did, and the solution it published.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SolveStats {
    /// Solution version published.
    pub version: u64,
    /// Photons emitted in all (sum of m_i).
    pub photons: u64,
    /// Photons emitted per light.
    pub emitted: Vec<u64>,
    /// Hits stored in all.
    pub hits: u64,
    /// Bytes per stored hit.
    pub bytes_per_hit: usize,
    /// Wall seconds per phase.
    pub seconds: PhaseSeconds,
    /// Dense grid points of the current version.
    pub grid_points: u64,
    /// Mesh vertices of the current version.
    pub mesh_vertices: u64,
    /// Mesh triangles of the current version.
    pub mesh_triangles: u64,
    /// Chart groups, and how many sides were recomputed by this run.
    pub groups: u64,
    /// Sides recomputed by this run.
    pub sides_recomputed: u64,
    /// Bytes of the stored solution (function files and manifest; hits excluded).
    pub solution_bytes: u64,
    /// Bytes of the hit files.
    pub hit_bytes: u64,
    /// Peak resident memory of the process, bytes.
    pub peak_rss_bytes: u64,
    /// `true` when this run raised one light alone (biases the solution).
    pub single_light: bool,
    /// What the scene does not need, with counts.
    pub left_out: Vec<LeftOut>,
    /// D slices stored in all (0 for a scene without glossy sides).
    #[serde(default)]
    pub directional_grids: u64,
    /// The roughness under which glossy sides trace lobe samples instead of storing D.
    #[serde(default)]
    pub glossy_trace_alpha: f64,
    /// Glossy sides with alpha under this multiple of their kernel width h' trace too.
    #[serde(default)]
    pub glossy_trace_ratio: f64,
    /// Glossy sides of this run that got no D, and why (lobe narrower than the kernel, too
    /// few hits).
    #[serde(default)]
    pub directional_declined: Vec<String>,
    /// Bytes of E and D per stored side.
    #[serde(default)]
    pub sides: Vec<SideBytes>,
    /// Warnings (reader, reconstruction notes).
    pub warnings: Vec<String>,
    /// Split-half error estimate of E for this version (variance only, no kernel bias);
    /// `None` when turned off.
    #[serde(default)]
    pub error_estimate: Option<ErrorEstimate>,
    /// One row per published version up to this one (photons, cumulative seconds,
    /// estimated error), oldest first.
    #[serde(default)]
    pub convergence: Vec<ConvergenceRow>,
}

/// Why a solve failed.
#[derive(Debug, thiserror::Error)]
pub enum SolveError {
    /// Tracing failed.
    #[error(transparent)]
    Trace(#[from] TraceJobError),
    /// Storage failed.
    #[error(transparent)]
    Store(#[from] StorageError),
    /// The folder holds something else, or its stored data does not fit together.
    #[error("{0}")]
    Invalid(String),
    /// The folder holds no complete version yet.
    #[error("{0}")]
    NoVersion(String),
}

/// A phase of a running solve, as progress reports and scene statuses name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    /// Particle tracing.
    Tracing,
    /// Reconstruction of E (and D).
    Reconstructing,
    /// Meshing and writing function files.
    Meshing,
}

/// A progress report: phase, work done, work in all.
pub type ProgressFn<'a> = &'a (dyn Fn(Phase, u64, u64) + Sync);

/// What the service adds to a solve: relighting, a photon total to reach, progress
/// reports and cancellation.
#[derive(Default)]
pub struct SolveOptions<'a> {
    /// Per light: the factor its power is scaled by from this version on (`None`: keep the
    /// previous version's, 1 for a new solution). Sides whose hits all come from one light
    /// are rescaled at lookup; the others are reconstructed again.
    pub light_scale: Option<&'a [f64]>,
    /// Photons the hit store should hold in all once the batch is traced: the batch adds
    /// at most what is missing (a job run again after a crash traces only the rest).
    pub until_total: Option<u64>,
    /// Called with the running phase and the work done and in all of that phase.
    pub progress: Option<ProgressFn<'a>>,
    /// Once cancelled (by another thread, or by its deadline), every phase stops within its
    /// bounded check interval with [`TraceJobError::Cancelled`]; nothing new is published.
    pub cancel: CancelToken,
}

impl SolveOptions<'_> {
    fn report(&self, phase: Phase, done: u64, total: u64) {
        if let Some(p) = self.progress {
            p(phase, done, total);
        }
    }

    fn cancelled(&self) -> bool {
        self.cancel.is_cancelled()
    }
}

/// Traces `budget` more photons into the solution in `dir` (creating it for `scene`), then
/// reconstructs and meshes every side that changed and publishes the next version.
///
/// # Errors
/// [`SolveError`]; the previous version stays current on any error.
pub fn solve(
    scene: &Scene,
    params: &SolveParams,
    dir: &Path,
    budget: Budget,
    warnings: Vec<String>,
) -> Result<SolveStats, SolveError> {
    solve_with(
        scene,
        params,
        dir,
        budget,
        warnings,
        &SolveOptions::default(),
    )
}

/// [`solve`] with the service's options: the phases in order, each in its own module.
///
/// # Errors
/// [`SolveError`]; the previous version stays current on any error.
pub fn solve_with(
    scene: &Scene,
    params: &SolveParams,
    dir: &Path,
    budget: Budget,
    warnings: Vec<String>,
    opts: &SolveOptions<'_>,
) -> Result<SolveStats, SolveError> {
    let store = SolutionStore::open(dir)?;
    let previous = check_folder(&store, scene, params)?;
    // Phase 1: trace, into the hit store opened once for the whole solve.
    let t0 = Instant::now();
    let mut hits = open_store(scene, &params.trace, &store.hits_dir())?;
    let budget = until_total(budget, hits.emitted(), opts.until_total);
    let report = trace_into(
        &mut hits,
        scene,
        &params.trace,
        budget,
        &mut |done, total| opts.report(Phase::Tracing, done, total),
        &opts.cancel,
    )?;
    let trace_s = t0.elapsed().as_secs_f64();
    let plan = plan::Plan::new(scene, params, &hits, &report, previous.as_ref(), opts)?;
    // Phase 2: E of the sides that changed; then D of the glossy ones among them.
    let t1 = Instant::now();
    let recon = reconstruct::reconstruct_sides(scene, params, &plan, &hits, opts)?;
    let reconstruct_s = t1.elapsed().as_secs_f64();
    let t1b = Instant::now();
    let d = directional::reconstruct_directional_sides(
        scene,
        params,
        &plan,
        &hits,
        &recon,
        &opts.cancel,
    )?;
    let directional_reconstruct_s = t1b.elapsed().as_secs_f64();
    // Phase 3: mesh D's slices, then E's grids, writing their function files.
    let t2b = Instant::now();
    let (d_by_side, declined, glossy_table_s) =
        directional::mesh_directional(scene, &plan, &store, params, d, &opts.cancel)?;
    let directional_mesh_s = t2b.elapsed().as_secs_f64();
    let t2 = Instant::now();
    if opts.cancelled() {
        return Err(TraceJobError::Cancelled.into());
    }
    let meshed = mesh::mesh_sides(&store, params, plan.version, recon, &d_by_side, opts)?;
    let mesh_s = t2.elapsed().as_secs_f64();
    // Phase 4: the manifest of the new version, published atomically.
    let seconds = PhaseSeconds {
        trace: trace_s,
        reconstruct: reconstruct_s,
        mesh: mesh_s,
        render: 0.0,
        directional_reconstruct: directional_reconstruct_s,
        directional_mesh: directional_mesh_s,
        glossy_table: glossy_table_s,
    };
    let run = publish::Run {
        scene,
        params,
        plan: &plan,
        hits: &hits,
        previous: previous.as_ref(),
        seconds,
        single_light: report.single_light,
        declined,
        warnings,
    };
    publish::publish(&store, run, meshed)
}

/// The folder's previous manifest, after checking that the folder holds this scene (storing
/// it in a new folder) and was made with these parameters.
fn check_folder(
    store: &SolutionStore,
    scene: &Scene,
    params: &SolveParams,
) -> Result<Option<SolutionManifest>, SolveError> {
    let scene_json = json::to_string(scene);
    match store.read_scene()? {
        Some(b) if b != scene_json.as_bytes() => {
            return Err(SolveError::Invalid(format!(
                "{} holds the solution of another scene",
                store.dir().display()
            )));
        }
        Some(_) => {}
        None => store.write_scene(scene_json.as_bytes())?,
    }
    let previous = store.manifest()?;
    if let Some(p) = &previous {
        let stored: SolveParams = serde_json::from_value(p.params.clone())
            .map_err(|e| SolveError::Invalid(format!("stored parameters unreadable: {e}")))?;
        if &stored != params {
            return Err(SolveError::Invalid(
                "the solution was made with other parameters; refine it with those".into(),
            ));
        }
    }
    Ok(previous)
}

/// `budget` cut to what the store still lacks of `total` photons (all of it when `total`
/// is `None`).
fn until_total(budget: Budget, emitted: &[u64], total: Option<u64>) -> Budget {
    let Some(total) = total else { return budget };
    let have = emitted.iter().fold(0u64, |a, &b| a.saturating_add(b));
    let missing = total.saturating_sub(have);
    match budget {
        Budget::All { count } => Budget::All {
            count: count.min(missing),
        },
        Budget::Light { light, count } => Budget::Light {
            light,
            count: count.min(missing),
        },
    }
}

/// `true` when a side of this material stores directional irradiance D: a glossy part
/// (rs > 0, alpha > 0) at least as rough as `glossy_trace_alpha`, with D switched on.
pub fn wants_directional(m: &Material, params: &ReconstructParams) -> bool {
    params.directional && m.has_glossy() && {
        // The narrower axis of an anisotropic lobe decides.
        let (au, av) = m.alpha_r_uv();
        au.min(av) >= crate::material::ALPHA_MIN.max(params.glossy_trace_alpha)
    }
}

/// `true` when a side of this material needs E: a diffuse part, or D (which is relative
/// to E, formula 3).
pub fn needs_e(m: &Material, params: &ReconstructParams) -> bool {
    m.has_diffuse() || wants_directional(m, params)
}
