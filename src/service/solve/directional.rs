//! Phases 2b and 3b: the directional irradiance D of the glossy sides that were
//! reconstructed (formulas 3, 4, 7), from E's kernel width, and the meshing of every slice
//! into one file per side.

use std::collections::HashMap;
use std::sync::Mutex;

use glam::DVec3;
use rayon::prelude::*;

use crate::cancel::CancelToken;
use crate::material::Ward;
use crate::pipeline::glossy_table::{DirectionGrid, DirectionLayout};
use crate::pipeline::mesh::{IrradianceMesh, MeshStats, simplify};
use crate::pipeline::reconstruct::directional::{
    Directional, HemisphereGrid, encode_slices, reconstruct_directional_cancellable,
};
use crate::pipeline::render::RenderParams;
use crate::pipeline::render::glossy::DirectionalSide;
use crate::scene::Scene;
use crate::service::trace_job::TraceJobError;
use crate::storage::StorageError;
use crate::storage::hits::HitStore;
use crate::storage::solution::{DirectionalEntry, GlossyTableEntry, SolutionStore};

use super::plan::Plan;
use super::reconstruct::{SideResult, read_group_hits};
use super::{SolveError, SolveParams, wants_directional};

/// One glossy side's D, or why it has none: (group, front, D or the reason).
pub(super) type DirectionalResult = (usize, bool, Result<Directional, String>);

/// Reconstructs D on every reconstructed side whose group has a material that keeps D.
///
/// # Errors
/// Storage errors reading hits; [`TraceJobError::Cancelled`] once `cancel` is.
pub(super) fn reconstruct_directional_sides(
    scene: &Scene,
    params: &SolveParams,
    plan: &Plan,
    hits_store: &HitStore,
    recon: &[SideResult],
    cancel: &CancelToken,
) -> Result<Vec<DirectionalResult>, SolveError> {
    let groups = &plan.groups;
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
    let read_err = Mutex::new(None);
    let directional: Vec<DirectionalResult> = d_jobs
        .par_iter()
        .map(
            |(g, front, h, alpha, ppp)| match read_group_hits(scene, &groups[*g], hits_store) {
                Ok(hits) => (
                    *g,
                    *front,
                    // A cancelled side reads as declined; the check below reports it.
                    reconstruct_directional_cancellable(
                        scene,
                        &groups[*g],
                        &hits,
                        *front,
                        ppp,
                        *h,
                        *alpha,
                        &params.reconstruct,
                        cancel,
                    )
                    .unwrap_or_else(|c| Err(c.to_string())),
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
    cancel.check().map_err(TraceJobError::from)?;
    Ok(directional)
}

/// The stored D of each side, by (group, front).
pub(super) type DirectionalBySide = HashMap<(usize, bool), DirectionalEntry>;

/// Meshes every slice of every side's D and writes one slice file per side, then builds
/// and writes each side's glossy table from the slices as the renderer reads them. Returns
/// the entries by side, the sides that got no D with the reason, and the tables' seconds
/// summed over the sides.
///
/// # Errors
/// Storage errors writing the files; [`TraceJobError::Cancelled`] once `cancel` is.
pub(super) fn mesh_directional(
    scene: &Scene,
    plan: &Plan,
    store: &SolutionStore,
    params: &SolveParams,
    directional: Vec<DirectionalResult>,
    cancel: &CancelToken,
) -> Result<(DirectionalBySide, Vec<String>, f64), SolveError> {
    let (groups, version) = (&plan.groups, plan.version);
    let declined: Vec<String> = directional
        .iter()
        .filter_map(|(g, front, d)| {
            d.as_ref()
                .err()
                .map(|e| format!("group {g} {}: {e}", if *front { "front" } else { "back" }))
        })
        .collect();
    let table_s = Mutex::new(0.0f64);
    let d_entries: Vec<Result<(usize, bool, DirectionalEntry), StorageError>> = directional
        .into_par_iter()
        .filter_map(|(g, front, d)| d.ok().map(|d| (g, front, d)))
        // A side's slices are meshed whole; sides not started once cancelled are skipped.
        .filter(|_| !cancel.is_cancelled())
        .map(|(g, front, d)| {
            let meshed: Vec<(u32, IrradianceMesh, MeshStats)> = d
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
                let t = std::time::Instant::now();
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
    cancel.check().map_err(TraceJobError::from)?;
    let mut by_side = HashMap::new();
    for r in d_entries {
        let (g, front, e) = r?;
        by_side.insert((g, front), e);
    }
    let table_s = table_s.into_inner().unwrap_or_else(|p| p.into_inner());
    Ok((by_side, declined, table_s))
}
