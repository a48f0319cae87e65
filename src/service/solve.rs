//! Solving and refining a stored solution: trace a batch, reconstruct and mesh what changed,
//! publish a new version atomically; and loading a version for rendering.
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

use std::path::Path;
use std::time::Instant;

use glam::{DVec2, DVec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::material::Ward;
use crate::pipeline::glossy_table::{DirectionGrid, DirectionLayout, GlossyTable};
use crate::pipeline::mesh::{IrradianceMesh, simplify};
use crate::pipeline::params::{MeshParams, ReconstructParams, TraceParams};
use crate::pipeline::reconstruct::directional::{
    Directional, HemisphereGrid, decode_slices, encode_slices, reconstruct_directional,
};
use crate::pipeline::reconstruct::groups::MemberMap;
use crate::pipeline::reconstruct::groups::chart_groups_with;
use crate::pipeline::reconstruct::groups::{
    GroupSamples, group_samples, reconstruct_group_samples,
};
use crate::pipeline::reconstruct::{ChartGroup, Reconstruction};
use crate::pipeline::render::glossy::{DirectionalRef, DirectionalSide, GlossyRef};
use crate::pipeline::render::{IrradianceField, LookupHint, RenderParams, SideIrradiance};
use crate::pipeline::trace::Budget;
use crate::pipeline::trace::hit::{self, HIT_BYTES, Hit};
use crate::scene::Material;
use crate::scene::{Scene, json};
use crate::storage::hits::StoreError;
use crate::storage::solution::{
    DirectionalEntry, GlossyTableEntry, GroupEntry, SideEntry, SolutionManifest, SolutionStore,
};

use super::bench::peak_rss_bytes;
use super::trace_job::{TraceJobError, TraceReport, open_store, trace_batch_cancellable};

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
    /// Skip the split-half error estimate ([`super::error_estimate`]; it costs about a
    /// quarter of the reconstruct phase). Default false: every version carries one.
    pub no_error_estimate: bool,
}

/// One thing the solution leaves out because the scene does not need it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LeftOut {
    /// What was left out.
    pub what: String,
    /// How many (surfaces, groups or sides).
    pub count: u64,
    /// Why.
    pub reason: String,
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
    pub error_estimate: Option<super::error_estimate::ErrorEstimate>,
    /// One row per published version up to this one (photons, cumulative seconds,
    /// estimated error), oldest first.
    #[serde(default)]
    pub convergence: Vec<super::error_estimate::ConvergenceRow>,
}

/// Why a solve failed.
#[derive(Debug, thiserror::Error)]
pub enum SolveError {
    /// Tracing failed.
    #[error(transparent)]
    Trace(#[from] TraceJobError),
    /// Storage failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The folder holds something else.
    #[error("{0}")]
    Invalid(String),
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

/// A progress report: phase, work done, work in all.
pub type ProgressFn<'a> = &'a (dyn Fn(&str, u64, u64) + Sync);

/// What the service adds to a solve: relighting and progress reports.
#[derive(Default)]
pub struct SolveOptions<'a> {
    /// Per light: the factor its power is scaled by from this version on (`None`: keep the
    /// previous version's, 1 for a new solution). Sides whose hits all come from one light
    /// are rescaled at lookup; the others are reconstructed again.
    pub light_scale: Option<&'a [f64]>,
    /// Called with the running phase (`tracing`, `reconstructing`, `meshing`) and the work
    /// done and in all of that phase.
    pub progress: Option<ProgressFn<'a>>,
    /// When set (by another thread), the solve stops at the next wave of photons or the
    /// next side with [`TraceJobError::Cancelled`]; nothing new is published.
    pub cancel: Option<&'a std::sync::atomic::AtomicBool>,
}

/// [`solve`] with the service's options.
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
    let report_progress = |phase: &str, done: u64, total: u64| {
        if let Some(p) = opts.progress {
            p(phase, done, total);
        }
    };
    let cancelled = || {
        opts.cancel
            .is_some_and(|c| c.load(std::sync::atomic::Ordering::Relaxed))
    };
    let store = SolutionStore::open(dir)?;
    let scene_json = json::to_string(scene);
    match store.read_scene()? {
        Some(b) if b != scene_json.as_bytes() => {
            return Err(SolveError::Invalid(format!(
                "{} holds the solution of another scene",
                dir.display()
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
    // Phase 1: trace.
    let t0 = Instant::now();
    let report: TraceReport = trace_batch_cancellable(
        scene,
        &params.trace,
        &store.hits_dir(),
        budget,
        &mut |done, total| report_progress("tracing", done, total),
        opts.cancel,
    )?;
    let trace_s = t0.elapsed().as_secs_f64();
    let hits_store = open_store(scene, &params.trace, &store.hits_dir())?;
    let emitted = hits_store.emitted().to_vec();

    // Which sides to recompute.
    let groups = chart_groups_with(scene, &params.reconstruct);
    let version = previous.as_ref().map_or(0, |p| p.version) + 1;
    // Surfaces whose hits changed since the previous version: this batch's, and any batch
    // committed to the hit store but never published (a crash between the two).
    let surface_hits: Vec<u64> = hits_store
        .manifest()
        .surfaces
        .iter()
        .map(|e| e.count)
        .collect();
    let mut touched: std::collections::HashSet<u32> =
        report.surfaces_touched.iter().copied().collect();
    if let Some(p) = &previous {
        for (s, &n) in surface_hits.iter().enumerate() {
            if p.surface_hits.get(s) != Some(&n) {
                touched.insert(s as u32);
            }
        }
    }
    let prev_groups = previous
        .as_ref()
        .filter(|p| p.groups.len() == groups.len())
        .map(|p| p.groups.clone());
    let needs = |gi: usize, side: usize| -> bool {
        let Some(pg) = &prev_groups else { return true };
        let g = &groups[gi];
        if g.surfaces.iter().any(|s| touched.contains(s)) || pg[gi].surfaces != g.surfaces {
            return true;
        }
        let entry = if side == 0 {
            &pg[gi].front
        } else {
            &pg[gi].back
        };
        match entry {
            None => false,
            Some(e) => e.light.is_none() && e.emitted_at != emitted,
        }
    };
    let light_scale = light_scale_for(
        scene,
        opts.light_scale
            .or(previous.as_ref().map(|p| p.light_scale.as_slice())),
    )?;
    let prev_scale = light_scale_for(scene, previous.as_ref().map(|p| p.light_scale.as_slice()))?;
    let rescaled = light_scale != prev_scale;
    let needs = |gi: usize, side: usize| -> bool {
        needs(gi, side) || (rescaled && is_multi_light(prev_groups.as_ref(), gi, side))
    };
    let power: Vec<DVec3> = (0..scene.lights.len())
        .map(|i| scene.light_power(i) * light_scale[i])
        .collect();

    // Phase 2: reconstruct the sides that need it, in parallel over groups.
    let t1 = Instant::now();
    let jobs: Vec<(usize, bool)> = (0..groups.len())
        .flat_map(|g| [(g, true), (g, false)])
        .filter(|&(g, front)| needs(g, if front { 0 } else { 1 }))
        .filter(|&(g, _)| {
            groups[g]
                .surfaces
                .iter()
                .any(|&s| needs_e(scene.material_of(s as usize), &params.reconstruct))
        })
        .collect();
    let read_err = std::sync::Mutex::new(None);
    let done = std::sync::atomic::AtomicU64::new(0);
    let n_jobs = jobs.len() as u64;
    report_progress("reconstructing", 0, n_jobs);
    // One task per group, reading its hits once for both of its sides (reading them per
    // side read, sorted and decoded every two-sided group's hits twice, and held two copies
    // of a large group at once).
    let mut by_group: Vec<(usize, Vec<bool>)> = Vec::new();
    for &(g, front) in &jobs {
        match by_group.last_mut() {
            Some((last, sides)) if *last == g => sides.push(front),
            _ => by_group.push((g, vec![front])),
        }
    }
    let recon: Vec<(usize, bool, Option<Reconstructed>)> = by_group
        .par_iter()
        .flat_map_iter(|(g, sides)| {
            let g = *g;
            let hits = if cancelled() {
                None
            } else {
                match read_group_hits(scene, &groups[g], &hits_store) {
                    Ok(h) => Some(h),
                    Err(e) => {
                        *read_err.lock().unwrap_or_else(|p| p.into_inner()) = Some(e);
                        None
                    }
                }
            };
            // Every side's samples first, then the hits are freed: the 72-byte decoded
            // hits of Graz's largest surface (245 MB) no longer sit beside its estimate.
            let prepared: Vec<(bool, Option<(SideLights, GroupSamples)>)> = sides
                .iter()
                .map(|&front| {
                    let p = hits.as_ref().and_then(|hits| {
                        let lights = side_lights(hits, front, &power, &emitted)?;
                        let samples = group_samples(scene, &groups[g], hits, front, &lights.ppp);
                        Some((lights, samples))
                    });
                    (front, p)
                })
                .collect();
            drop(hits);
            prepared
                .into_iter()
                .map(|(front, p)| {
                    let r = p.filter(|_| !cancelled()).map(|(lights, samples)| {
                        let rec = reconstruct_group_samples(
                            scene,
                            &groups[g],
                            &samples,
                            &params.reconstruct,
                        );
                        drop(samples);
                        reconstructed_side(rec, lights, &emitted, params)
                    });
                    let k = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                    report_progress("reconstructing", k, n_jobs);
                    (g, front, r)
                })
                .collect::<Vec<_>>()
        })
        .collect();
    if let Some(e) = read_err.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e.into());
    }
    if cancelled() {
        return Err(TraceJobError::Cancelled.into());
    }
    let reconstruct_s = t1.elapsed().as_secs_f64();

    // Phase 2b: directional irradiance of the glossy sides among them, from E's h.
    let t1b = Instant::now();
    let d_jobs: Vec<(usize, bool, f64, f64, Vec<DVec3>)> = recon
        .iter()
        .filter_map(|(g, front, r)| {
            let r = r.as_ref()?;
            let alpha = groups[*g]
                .surfaces
                .iter()
                .map(|&s| scene.material_of(s as usize))
                .filter(|m| wants_directional(m, &params.reconstruct))
                .map(|m| {
                    let (au, av) = m.alpha_r_uv();
                    au.min(av)
                })
                .reduce(f64::min)?;
            // D's spatial kernel: `d_spatial_c1` in place of C1 (E's own h is the narrowest
            // of the adaptive ladder; D = L_i / E needs the wider one it was tuned with).
            let h = r.entry.h * params.reconstruct.d_spatial_c1 / params.reconstruct.c1;
            (r.entry.h > 0.0).then(|| (*g, *front, h, alpha, r.ppp.clone()))
        })
        .collect();
    let read_err = std::sync::Mutex::new(None);
    let directional: Vec<(usize, bool, Result<Directional, String>)> = d_jobs
        .par_iter()
        .map(
            |(g, front, h, alpha, ppp)| match read_group_hits(scene, &groups[*g], &hits_store) {
                Ok(hits) => (
                    *g,
                    *front,
                    reconstruct_directional(
                        scene,
                        &groups[*g],
                        &hits,
                        *front,
                        ppp,
                        *h,
                        *alpha,
                        &params.reconstruct,
                    ),
                ),
                Err(e) => {
                    *read_err.lock().unwrap_or_else(|p| p.into_inner()) = Some(e);
                    (*g, *front, Err("hits unreadable".into()))
                }
            },
        )
        .collect();
    if let Some(e) = read_err.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e.into());
    }
    let directional_reconstruct_s = t1b.elapsed().as_secs_f64();

    // Phase 3b: mesh every slice, one file per side.
    let t2b = Instant::now();
    let declined: Vec<String> = directional
        .iter()
        .filter_map(|(g, front, d)| {
            d.as_ref()
                .err()
                .map(|e| format!("group {g} {}: {e}", if *front { "front" } else { "back" }))
        })
        .collect();
    let table_s = std::sync::Mutex::new(0.0f64);
    let d_entries: Vec<Result<(usize, bool, DirectionalEntry), StoreError>> = directional
        .into_par_iter()
        .filter_map(|(g, front, d)| d.ok().map(|d| (g, front, d)))
        .map(|(g, front, d)| {
            let meshed: Vec<(u32, IrradianceMesh, crate::pipeline::mesh::MeshStats)> = d
                .slices
                .par_iter()
                .map(|(c, grid)| {
                    let (mesh, ms) = simplify(grid, &params.mesh);
                    (*c, mesh, ms)
                })
                .collect();
            let side = if front { "f" } else { "b" };
            let mut e = DirectionalEntry {
                file: format!("g{g:06}-{side}-d-v{version}.mesh"),
                n_theta: d.hemisphere.n_theta as u32,
                n_phi: d.hemisphere.n_phi as u32,
                h_dir: d.h_dir,
                d_dir: d.d_dir,
                slices: meshed.len() as u64,
                empty_slices: d.empty as u64,
                grid_points: 0,
                vertices: 0,
                triangles: 0,
                bytes: 0,
                table: None,
            };
            drop(d);
            for (_, _, ms) in &meshed {
                e.grid_points += ms.grid_points as u64;
                e.vertices += ms.vertices as u64;
                e.triangles += ms.triangles as u64;
            }
            let files: Vec<(u32, Vec<u8>)> =
                meshed.iter().map(|(c, m, _)| (*c, m.to_bytes())).collect();
            let hemi = HemisphereGrid {
                n_theta: e.n_theta as usize,
                n_phi: e.n_phi as usize,
            };
            let bytes = encode_slices(&hemi, &files);
            drop(files);
            e.bytes = bytes.len() as u64;
            store.write_mesh(&e.file, &bytes)?;
            drop(bytes);
            // The glossy table, from the slices as the renderer reads them.
            let ward = groups[g]
                .surfaces
                .iter()
                .map(|&s| scene.material_of(s as usize))
                .find(|m| wants_directional(m, &params.reconstruct))
                .and_then(Ward::of_material);
            if let (true, Some(ward)) = (params.reconstruct.glossy_table, ward) {
                let t = Instant::now();
                let mut slices: Vec<Option<IrradianceMesh>> = Vec::new();
                slices.resize_with(hemi.cells(), || None);
                for (c, m, _) in meshed {
                    slices[c as usize] = Some(m);
                }
                let dside = DirectionalSide::new(hemi, slices);
                let alpha = ward.alpha_x().min(ward.alpha_y());
                let dirs = DirectionGrid::with_spacing(
                    DirectionLayout::EqualArea,
                    params.reconstruct.glossy_table_spacing * alpha,
                );
                let min_lobe = RenderParams::default().min_lobe_samples;
                if let Some(table) = dside.glossy_table(&ward, min_lobe, dirs) {
                    drop(dside);
                    let bytes = table.to_bytes();
                    let entry = GlossyTableEntry {
                        file: format!("g{g:06}-{side}-t-v{version}.mesh"),
                        directions: [dirs.na as u32, dirs.nb as u32],
                        points: table.lattice().points() as u64,
                        bytes: bytes.len() as u64,
                    };
                    store.write_mesh(&entry.file, &bytes)?;
                    e.table = Some(entry);
                }
                *table_s.lock().unwrap_or_else(|p| p.into_inner()) += t.elapsed().as_secs_f64();
            }
            Ok((g, front, e))
        })
        .collect();
    let mut d_by_side = std::collections::HashMap::new();
    for r in d_entries {
        let (g, front, e) = r?;
        d_by_side.insert((g, front), e);
    }
    let directional_mesh_s = t2b.elapsed().as_secs_f64();

    // Phase 3: mesh and write the function files.
    let t2 = Instant::now();
    if cancelled() {
        return Err(TraceJobError::Cancelled.into());
    }
    let n_mesh = recon.iter().filter(|r| r.2.is_some()).count() as u64;
    let meshes_done = std::sync::atomic::AtomicU64::new(0);
    report_progress("meshing", 0, n_mesh);
    let meshed: Vec<MeshedSide> = recon
        .into_par_iter()
        .map(|(g, front, r)| {
            let Some(r) = r else {
                return Ok((g, front, None));
            };
            let k = meshes_done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            report_progress("meshing", k, n_mesh);
            let mut entry = r.entry;
            entry.directional = d_by_side.get(&(g, front)).cloned();
            if let Some(grid) = r.grid {
                let (mesh, ms) = simplify(&grid, &params.mesh);
                let file = format!("g{g:06}-{}-v{version}.mesh", if front { "f" } else { "b" });
                let bytes = mesh.to_bytes();
                entry.bytes = bytes.len() as u64;
                store.write_mesh(&file, &bytes)?;
                entry.file = Some(file);
                entry.grid_points = ms.grid_points as u64;
                entry.vertices = ms.vertices as u64;
                entry.triangles = ms.triangles as u64;
                entry.max_error = ms.max_error;
                entry.rms_error = ms.rms_error;
            }
            Ok((g, front, Some(entry)))
        })
        .collect();
    let mesh_s = t2.elapsed().as_secs_f64();

    // Phase 4: the manifest of the new version (kept sides carried over).
    let mut entries: Vec<GroupEntry> = groups
        .iter()
        .enumerate()
        .map(|(g, grp)| {
            let keep = prev_groups.as_ref().map(|p| &p[g]);
            GroupEntry {
                surfaces: grp.surfaces.clone(),
                front: keep.filter(|_| !needs(g, 0)).and_then(|k| k.front.clone()),
                back: keep.filter(|_| !needs(g, 1)).and_then(|k| k.back.clone()),
            }
        })
        .collect();
    let mut recomputed = 0;
    for m in meshed {
        let (g, front, e) = m?;
        recomputed += e.is_some() as u64;
        if front {
            entries[g].front = e;
        } else {
            entries[g].back = e;
        }
    }
    let mut stats = SolveStats {
        version,
        photons: emitted.iter().sum(),
        emitted: emitted.clone(),
        hits: surface_hits.iter().sum(),
        bytes_per_hit: HIT_BYTES,
        seconds: PhaseSeconds {
            trace: trace_s,
            reconstruct: reconstruct_s,
            mesh: mesh_s,
            render: 0.0,
            directional_reconstruct: directional_reconstruct_s,
            directional_mesh: directional_mesh_s,
            glossy_table: table_s.into_inner().unwrap_or_else(|p| p.into_inner()),
        },
        groups: groups.len() as u64,
        sides_recomputed: recomputed,
        hit_bytes: hits_store.bytes(),
        single_light: report.single_light,
        left_out: left_out(
            scene,
            &groups,
            &entries,
            &jobs,
            prev_groups.is_some(),
            &params.reconstruct,
        ),
        glossy_trace_alpha: params.reconstruct.glossy_trace_alpha,
        glossy_trace_ratio: params.reconstruct.glossy_trace_ratio,
        directional_declined: declined,
        warnings,
        ..SolveStats::default()
    };
    for (gi, g) in entries.iter().enumerate() {
        for (front, e) in [(true, &g.front), (false, &g.back)] {
            let Some(e) = e else { continue };
            let glossy = groups[gi]
                .surfaces
                .iter()
                .map(|&s| scene.material_of(s as usize))
                .find(|m| m.has_glossy());
            let d = e.directional.as_ref();
            stats.directional_grids += d.map_or(0, |d| d.slices);
            stats.sides.push(SideBytes {
                group: gi as u64,
                surfaces: g
                    .surfaces
                    .iter()
                    .map(|&s| scene.surfaces[s as usize].name.clone())
                    .collect(),
                front,
                e_bytes: e.bytes,
                d_bytes: d.map_or(0, |d| d.bytes),
                d_slices: d.map_or(0, |d| d.slices),
                hemisphere: d.map_or([0, 0], |d| [d.n_theta, d.n_phi]),
                glossy: match (glossy, d) {
                    (None, _) => "none",
                    (Some(_), Some(_)) => "directional",
                    (Some(_), None) => "traced",
                }
                .into(),
            });
        }
    }
    for e in entries.iter().flat_map(|g| [&g.front, &g.back]).flatten() {
        stats.grid_points += e.grid_points;
        stats.mesh_vertices += e.vertices;
        stats.mesh_triangles += e.triangles;
        if let Some(n) = &e.note
            && stats.warnings.len() < 100
        {
            stats.warnings.push(n.clone());
        }
    }
    stats.left_out.push(LeftOut {
        what: "directional irradiance grids on glossy sides whose lobe is narrower than glossy_trace_ratio x h' (or with too few hits)".into(),
        count: stats.directional_declined.len() as u64,
        reason: "the directional kernel would flatten the highlight: those sides trace reflected lobe samples into the stored solution (more photons shrink h')".into(),
    });
    if !params.no_error_estimate {
        let sides: Vec<(Vec<u32>, bool, f64, Option<f64>)> = entries
            .iter()
            .zip(&groups)
            .flat_map(|(e, g)| {
                [(true, &e.front), (false, &e.back)]
                    .into_iter()
                    .filter_map(move |(front, side)| {
                        side.as_ref()
                            .filter(|s| s.file.is_some())
                            .map(|s| (e.surfaces.clone(), front, g.area, s.rel_std_error))
                    })
            })
            .collect();
        stats.error_estimate = Some(super::error_estimate::combine(&sides));
    }
    let mut history: Vec<SolveStats> = previous
        .as_ref()
        .and_then(|p| serde_json::from_value::<SolveStats>(p.stats.clone()).ok())
        .map(|p| {
            // Previous rows, re-expressed as stats so that the cumulative sum is rebuilt.
            p.convergence
                .iter()
                .scan(0.0, |prev, r| {
                    let s = SolveStats {
                        version: r.version,
                        photons: r.photons,
                        seconds: PhaseSeconds {
                            trace: r.cumulative_seconds - *prev,
                            ..PhaseSeconds::default()
                        },
                        error_estimate: r.rel_std_error.map(|x| {
                            super::error_estimate::ErrorEstimate {
                                rel_std_error: x,
                                sides: 1,
                                ..Default::default()
                            }
                        }),
                        ..SolveStats::default()
                    };
                    *prev = r.cumulative_seconds;
                    Some(s)
                })
                .collect()
        })
        .unwrap_or_default();
    history.push(stats.clone());
    stats.convergence = super::error_estimate::convergence_rows(&history);
    let mut manifest = SolutionManifest {
        format: crate::storage::solution::MANIFEST_VERSION,
        version,
        emitted,
        groups: entries,
        surface_hits,
        light_scale: if light_scale.iter().all(|&k| k == 1.0) {
            Vec::new()
        } else {
            light_scale
        },
        params: serde_json::to_value(params).unwrap_or_default(),
        stats: serde_json::Value::Null,
    };
    stats.peak_rss_bytes = peak_rss_bytes();
    manifest.stats = serde_json::to_value(&stats).unwrap_or_default();
    store.publish(&manifest)?;
    stats.solution_bytes = store.solution_bytes();
    Ok(stats)
}

/// The per-light scale factors: `given` (empty or absent: 1 for every light), checked.
fn light_scale_for(scene: &Scene, given: Option<&[f64]>) -> Result<Vec<f64>, SolveError> {
    match given {
        None | Some([]) => Ok(vec![1.0; scene.lights.len()]),
        Some(k)
            if k.len() == scene.lights.len() && k.iter().all(|x| x.is_finite() && *x >= 0.0) =>
        {
            Ok(k.to_vec())
        }
        Some(k) => Err(SolveError::Invalid(format!(
            "light scale factors must be {} finite non-negative numbers, not {k:?}",
            scene.lights.len()
        ))),
    }
}

/// Whether a side of the previous version stores E mixed from several lights (so a new
/// light power needs it reconstructed; single-light sides are rescaled at lookup).
fn is_multi_light(prev: Option<&Vec<GroupEntry>>, g: usize, side: usize) -> bool {
    prev.and_then(|p| p.get(g))
        .and_then(|e| {
            if side == 0 {
                e.front.as_ref()
            } else {
                e.back.as_ref()
            }
        })
        .is_some_and(|e| e.light.is_none())
}

/// One side after meshing: (group, front, its manifest entry).
type MeshedSide = Result<(usize, bool, Option<SideEntry>), StoreError>;

/// A reconstructed side before meshing.
struct Reconstructed {
    grid: Option<crate::pipeline::grid::Grid>,
    entry: SideEntry,
    /// The power per photon the side was reconstructed with (D reuses it).
    ppp: Vec<DVec3>,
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

/// Reads and decodes the committed hits of every member of `group`, each member's records
/// sorted first (as 128-bit keys) so that the estimate does not depend on the order batches laid
/// them down in (identical hit sets give bit-identical grids).
fn read_group_hits(
    scene: &Scene,
    group: &ChartGroup,
    store: &crate::storage::hits::HitStore,
) -> Result<Vec<(u32, Vec<Hit>)>, StoreError> {
    let mut out = Vec::with_capacity(group.surfaces.len());
    for &s in &group.surfaces {
        let bytes = store.read(s)?;
        // Any fixed total order serves; u128 keys compare in one instruction pair.
        let mut recs: Vec<u128> = bytes
            .chunks_exact(HIT_BYTES)
            .map(|c| u128::from_le_bytes(c.try_into().unwrap_or([0; HIT_BYTES])))
            .collect();
        recs.sort_unstable();
        let bounds = scene.surfaces[s as usize].shape.chart_bounds();
        out.push((
            s,
            recs.iter()
                .map(|r| hit::decode(&r.to_le_bytes(), &bounds))
                .collect(),
        ));
    }
    Ok(out)
}

/// Which lights made one side's hits, and the power per photon its estimate weighs them by.
struct SideLights {
    /// The light of the side's first hit.
    first: u32,
    /// Whether one light made every hit.
    single: bool,
    /// Per light: the power per emitted photon, or, when one light made every hit, 1 for
    /// it and 0 for the others (the light-independent density, scaled at render time).
    ppp: Vec<DVec3>,
}

/// [`SideLights`] of side `front` of a group's hits; `None` when the side has no hit.
fn side_lights(
    hits: &[(u32, Vec<Hit>)],
    front: bool,
    power: &[DVec3],
    emitted: &[u64],
) -> Option<SideLights> {
    let mut lights = hits
        .iter()
        .flat_map(|(_, h)| h.iter())
        .filter(|h| h.front() == front)
        .map(|h| h.light);
    let first = lights.next()?;
    let single = lights.all(|l| l == first);
    let ppp: Vec<DVec3> = (0..power.len())
        .map(|i| {
            if single {
                if i as u32 == first {
                    DVec3::ONE
                } else {
                    DVec3::ZERO
                }
            } else {
                // Guard: a light with hits has emitted at least one photon.
                power[i] / emitted[i].max(1) as f64
            }
        })
        .collect();
    Some(SideLights { first, single, ppp })
}

/// The stored entry of one side from its reconstruction.
fn reconstructed_side(
    r: Reconstruction,
    lights: SideLights,
    emitted: &[u64],
    params: &SolveParams,
) -> Reconstructed {
    let SideLights { first, single, ppp } = lights;
    // The split-half estimate comes with the reconstruction (same pass).
    let rel_std_error = (!params.no_error_estimate)
        .then_some(r.split_half)
        .flatten()
        .map(|e| e.rel_std_error);
    Reconstructed {
        entry: SideEntry {
            file: None,
            mean: r.mean_irradiance.to_array(),
            note: r.note.clone(),
            hits: r.hits_used as u64,
            h: r.h,
            d: r.d,
            grid_points: 0,
            vertices: 0,
            triangles: 0,
            max_error: 0.0,
            rms_error: 0.0,
            light: single.then_some(first),
            emitted_at: emitted.to_vec(),
            rel_std_error,
            bytes: 0,
            directional: None,
        },
        grid: r.grid,
        ppp,
    }
}

fn left_out(
    scene: &Scene,
    groups: &[ChartGroup],
    entries: &[GroupEntry],
    jobs: &[(usize, bool)],
    refinement: bool,
    params: &ReconstructParams,
) -> Vec<LeftOut> {
    let no_hits = scene
        .materials
        .iter()
        .enumerate()
        .filter(|(_, m)| !(m.has_diffuse() || m.has_glossy()))
        .map(|(i, _)| {
            scene
                .surfaces
                .iter()
                .filter(|s| s.material as usize == i)
                .count() as u64
        })
        .sum();
    let no_e = groups
        .iter()
        .filter(|g| {
            g.surfaces
                .iter()
                .all(|&s| !needs_e(scene.material_of(s as usize), params))
        })
        .count() as u64;
    let mut out = vec![
        LeftOut {
            what: "hit records on surfaces without a diffuse or glossy part".into(),
            count: no_hits,
            reason: "mirrors, glass and black surfaces are rendered by recursive rays or not at all: their hits would never be read".into(),
        },
        LeftOut {
            what: "irradiance grids on chart groups whose materials have no rd or td".into(),
            count: no_e,
            reason: "nothing diffuse reads E there".into(),
        },
        LeftOut {
            what: "directional irradiance grids".into(),
            count: scene
                .surfaces
                .iter()
                .enumerate()
                .filter(|(i, _)| !scene.material_of(*i).has_glossy())
                .count() as u64,
            reason: "surfaces without a glossy part need no D(u,v,theta,psi)".into(),
        },
        LeftOut {
            what: "directional irradiance grids on glossy surfaces below glossy_trace_alpha (or with D switched off)".into(),
            count: scene
                .surfaces
                .iter()
                .enumerate()
                .filter(|(i, _)| {
                    let m = scene.material_of(*i);
                    m.has_glossy() && !wants_directional(m, params)
                })
                .count() as u64,
            reason: format!(
                "the hemisphere grid cannot carry a lobe narrower than alpha = {}: those surfaces trace reflected lobe samples into the stored solution",
                params.glossy_trace_alpha
            ),
        },
        LeftOut {
            what: "hemisphere slices of D with no energy".into(),
            count: entries
                .iter()
                .flat_map(|g| [&g.front, &g.back])
                .flatten()
                .filter_map(|e| e.directional.as_ref())
                .map(|d| d.empty_slices)
                .sum(),
            reason: "no hit's directional kernel reaches those directions: D = 0 there".into(),
        },
    ];
    if refinement {
        let sides = entries
            .iter()
            .flat_map(|g| [&g.front, &g.back])
            .flatten()
            .count();
        out.push(LeftOut {
            what: "sides not reconstructed again after this refinement".into(),
            count: sides.saturating_sub(jobs.len()) as u64,
            reason: "no new hits, and every hit from one light: the stored density is exact for the new photon counts".into(),
        });
    }
    out
}

/// A published solution version, loaded for rendering.
pub struct Solution {
    /// The scene.
    pub scene: Scene,
    /// The manifest of the loaded version.
    pub manifest: SolutionManifest,
    /// Per surface: its group's index, and the map of its chart into the group chart.
    surface_map: Vec<Option<(usize, MemberMap)>>,
    /// Per group, front and back.
    sides: Vec<[Option<LoadedSide>; 2]>,
}

struct LoadedSide {
    mesh: Option<IrradianceMesh>,
    directional: Option<DirectionalSide>,
    table: Option<GlossyTable>,
    mean: DVec3,
    /// Multiplies stored values into irradiance: Phi_i / m_i for a single-light side, 1
    /// otherwise.
    scale: DVec3,
}

impl Solution {
    /// Loads the current version of the solution in `dir` for rendering: E, the glossy
    /// tables, and D only on glossy sides without a table (versions stored before tables).
    ///
    /// # Errors
    /// [`SolveError::Invalid`] before the first version; storage errors for damaged files.
    pub fn open(dir: &Path) -> Result<Solution, SolveError> {
        Solution::open_with(dir, false)
    }

    /// [`Solution::open`], also loading every side's D when `directional` is set, for
    /// formula-5 shading ([`crate::pipeline::render::GlossyShading::Formula5`], the tables'
    /// oracle).
    ///
    /// # Errors
    /// As [`Solution::open`].
    pub fn open_with(dir: &Path, directional: bool) -> Result<Solution, SolveError> {
        let store = SolutionStore::open(dir)?;
        let scene_json = store
            .read_scene()?
            .ok_or_else(|| SolveError::Invalid(format!("{} holds no solution", dir.display())))?;
        let scene = json::read_bytes("scene.json", &scene_json)
            .map_err(|e| SolveError::Invalid(e.to_string()))?
            .scene;
        let manifest = store.manifest()?.ok_or_else(|| {
            SolveError::Invalid(format!("{} has no complete version yet", dir.display()))
        })?;
        let params: SolveParams = serde_json::from_value(manifest.params.clone())
            .map_err(|e| SolveError::Invalid(format!("stored parameters unreadable: {e}")))?;
        let groups = chart_groups_with(&scene, &params.reconstruct);
        if groups.len() != manifest.groups.len() {
            return Err(SolveError::Invalid(
                "the manifest's groups do not match the scene".into(),
            ));
        }
        let mut surface_map = vec![None; scene.surfaces.len()];
        for (gi, g) in groups.iter().enumerate() {
            for m in g.member_maps(&scene) {
                surface_map[m.surface as usize] = Some((gi, m));
            }
        }
        let light_scale = light_scale_for(&scene, Some(&manifest.light_scale))?;
        let power: Vec<DVec3> = (0..scene.lights.len())
            .map(|i| scene.light_power(i) * light_scale[i])
            .collect();
        let mut sides = Vec::with_capacity(groups.len());
        for e in &manifest.groups {
            let mut pair: [Option<LoadedSide>; 2] = [None, None];
            for (k, side) in [&e.front, &e.back].into_iter().enumerate() {
                let Some(side) = side else { continue };
                let mesh = match &side.file {
                    Some(f) => Some(
                        IrradianceMesh::from_bytes(&store.read_mesh(f)?)
                            .map_err(|e| SolveError::Invalid(format!("{f}: {e}")))?,
                    ),
                    None => None,
                };
                let scale = match side.light {
                    // Guard: m_i >= 1 whenever the side has hits of light i.
                    Some(i) => power[i as usize] / manifest.emitted[i as usize].max(1) as f64,
                    None => DVec3::ONE,
                };
                let table = match side.directional.as_ref().and_then(|d| d.table.as_ref()) {
                    Some(t) => Some(
                        GlossyTable::from_bytes(&store.read_mesh(&t.file)?)
                            .map_err(|e| SolveError::Invalid(format!("{}: {e}", t.file)))?,
                    ),
                    None => None,
                };
                let directional = match &side.directional {
                    Some(d) if directional || table.is_none() => {
                        let bytes = store.read_mesh(&d.file)?;
                        let (hemi, slices) = decode_slices(&bytes)
                            .map_err(|e| SolveError::Invalid(format!("{}: {e}", d.file)))?;
                        let mut meshes: Vec<Option<IrradianceMesh>> = Vec::new();
                        meshes.resize_with(hemi.cells(), || None);
                        for (c, b) in slices {
                            meshes[c as usize] =
                                Some(IrradianceMesh::from_bytes(b).map_err(|e| {
                                    SolveError::Invalid(format!("{} slice {c}: {e}", d.file))
                                })?);
                        }
                        Some(DirectionalSide::new(hemi, meshes))
                    }
                    _ => None,
                };
                pair[k] = Some(LoadedSide {
                    mesh,
                    directional,
                    table,
                    mean: DVec3::from_array(side.mean),
                    scale,
                });
            }
            sides.push(pair);
        }
        Ok(Solution {
            scene,
            manifest,
            surface_map,
            sides,
        })
    }
}

impl Solution {
    /// The mesh stored for side `front` of `surface`, with the map of the surface's chart
    /// into the mesh's (group) chart; `None` when the side has no mesh. For debug views.
    pub fn mesh_at(&self, surface: u32, front: bool) -> Option<(&IrradianceMesh, &MemberMap)> {
        let (g, map) = self.surface_map.get(surface as usize)?.as_ref()?;
        let side = self.sides[*g][if front { 0 } else { 1 }].as_ref()?;
        Some((side.mesh.as_ref()?, map))
    }
}

impl IrradianceField for Solution {
    /// [`IrradianceField::irradiance_near`] without a hint (an empty hint makes the mesh
    /// lookup the plain one).
    fn irradiance(&self, surface: u32, front: bool, uv: DVec2, p: DVec3) -> DVec3 {
        self.irradiance_near(surface, front, uv, p, &mut LookupHint::default())
    }

    /// The hint names the group and side (`key`) and the mesh triangle (`item`) of the
    /// last lookup; see [`crate::pipeline::mesh::IrradianceMesh::lookup_near`].
    fn irradiance_near(
        &self,
        surface: u32,
        front: bool,
        uv: DVec2,
        _p: DVec3,
        hint: &mut LookupHint,
    ) -> DVec3 {
        match self.side_irradiance(surface, front) {
            Some(side) => side.at(side.lattice_of(uv), hint),
            None => DVec3::ZERO,
        }
    }

    /// Every side of a surface in a chart group: its mesh, or its mean where it has none
    /// (scaled, never negative); a surface outside every group, or a side without a
    /// solution, has zero irradiance.
    fn side_irradiance(&self, surface: u32, front: bool) -> Option<SideIrradiance<'_>> {
        let Some((g, map)) = self
            .surface_map
            .get(surface as usize)
            .and_then(|m| m.as_ref())
        else {
            return Some(SideIrradiance::Constant(DVec3::ZERO));
        };
        let Some(side) = &self.sides[*g][if front { 0 } else { 1 }] else {
            return Some(SideIrradiance::Constant(DVec3::ZERO));
        };
        Some(match &side.mesh {
            Some(mesh) => SideIrradiance::Mesh {
                mesh,
                map: *map,
                scale: side.scale,
                key: (*g as u64) << 1 | u64::from(!front),
            },
            None => SideIrradiance::Constant((side.mean * side.scale).max(DVec3::ZERO)),
        })
    }

    fn glossy_table(&self, surface: u32, front: bool) -> Option<GlossyRef<'_>> {
        let (g, map) = self.surface_map[surface as usize].as_ref()?;
        let side = self.sides[*g][if front { 0 } else { 1 }].as_ref()?;
        Some(GlossyRef {
            table: side.table.as_ref()?,
            map: *map,
        })
    }

    fn directional(&self, surface: u32, front: bool) -> Option<DirectionalRef<'_>> {
        let (g, map) = self.surface_map[surface as usize].as_ref()?;
        let side = self.sides[*g][if front { 0 } else { 1 }].as_ref()?;
        Some(DirectionalRef {
            side: side.directional.as_ref()?,
            map: *map,
        })
    }
}
