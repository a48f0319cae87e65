//! Phase 3: Garland-Heckbert meshing of every reconstructed E grid, each written as a
//! function file under a name no earlier version used.

use std::sync::atomic::{AtomicU64, Ordering};

use rayon::prelude::*;

use crate::pipeline::mesh::simplify_cancellable;
use crate::storage::solution::{SideEntry, SolutionStore};

use super::directional::DirectionalBySide;
use super::reconstruct::SideResult;
use super::{Phase, SolveError, SolveOptions, SolveParams};
use crate::service::trace_job::TraceJobError;

/// One side after meshing: (group, front, its manifest entry; `None` without hits).
pub(super) type MeshedSide = (usize, bool, Option<SideEntry>);

/// Meshes every side of `recon` and writes its function file; each entry gets its side's D.
///
/// # Errors
/// Storage errors writing the files; [`TraceJobError::Cancelled`] once `opts.cancel` is.
pub(super) fn mesh_sides(
    store: &SolutionStore,
    params: &SolveParams,
    version: u64,
    recon: Vec<SideResult>,
    d_by_side: &DirectionalBySide,
    opts: &SolveOptions<'_>,
) -> Result<Vec<MeshedSide>, SolveError> {
    let n_mesh = recon.iter().filter(|r| r.2.is_some()).count() as u64;
    let meshes_done = AtomicU64::new(0);
    opts.report(Phase::Meshing, 0, n_mesh);
    let meshed: Vec<Result<MeshedSide, SolveError>> = recon
        .into_par_iter()
        .map(|(g, front, r)| {
            let Some(r) = r else {
                return Ok((g, front, None));
            };
            let k = meshes_done.fetch_add(1, Ordering::Relaxed) + 1;
            opts.report(Phase::Meshing, k, n_mesh);
            let mut entry = r.entry;
            entry.directional = d_by_side.get(&(g, front)).cloned();
            if let Some(grid) = r.grid {
                let (mesh, ms) = simplify_cancellable(&grid, &params.mesh, &opts.cancel)
                    .map_err(|_| SolveError::from(TraceJobError::Cancelled))?;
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
    meshed.into_iter().collect()
}
