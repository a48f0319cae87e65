//! Phase 2: kernel density estimates of E on every side the plan names, in parallel over
//! chart groups; each group's hits are read once for both of its sides.

use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use glam::DVec3;
use rayon::prelude::*;

use crate::pipeline::params::DirectLight;
use crate::pipeline::reconstruct::direct::{DirectLighting, DirectPass};
use crate::scene::accel::SceneAccel;
use crate::storage::hits::DIRECT_FLAG_VERSION;

use crate::pipeline::grid::Grid;
use crate::pipeline::reconstruct::groups::{
    GroupSamples, group_samples, reconstruct_group_samples,
};
use crate::pipeline::reconstruct::{ChartGroup, Reconstruction};
use crate::pipeline::trace::hit::{self, HIT_BYTES, Hit};
use crate::scene::Scene;
use crate::service::trace_job::TraceJobError;
use crate::storage::StorageError;
use crate::storage::hits::HitStore;
use crate::storage::solution::SideEntry;

use super::plan::Plan;
use super::{Phase, SolveError, SolveOptions, SolveParams, wants_directional};

/// A reconstructed side before meshing.
pub(super) struct Reconstructed {
    /// The dense grid (`None`: too few hits, the mean stands for the side).
    pub grid: Option<Grid>,
    /// Its manifest entry, completed by meshing.
    pub entry: SideEntry,
    /// The power per photon the side was reconstructed with (D reuses it).
    pub ppp: Vec<DVec3>,
}

/// One side's lights, its samples and the mean power density of its direct hits.
type PreparedSide = (SideLights, (GroupSamples, DVec3));

/// One side of the plan: (group, front, its reconstruction; `None` without hits).
pub(super) type SideResult = (usize, bool, Option<Reconstructed>);

/// Reconstructs E on every side of `plan.jobs`.
///
/// # Errors
/// Storage errors reading hits; [`TraceJobError::Cancelled`] when cancelled.
pub(super) fn reconstruct_sides(
    scene: &Scene,
    params: &SolveParams,
    plan: &Plan,
    hits_store: &HitStore,
    opts: &SolveOptions<'_>,
) -> Result<Vec<SideResult>, SolveError> {
    let exact = params.reconstruct.direct == DirectLight::Exact;
    if exact && hits_store.manifest().version < DIRECT_FLAG_VERSION {
        return Err(SolveError::Invalid(format!(
            "the hit store is of version {}, whose records do not say which are direct light: \
             solve it with direct = density, or trace it again",
            hits_store.manifest().version
        )));
    }
    // The shadow rays of exact direct light, on the tracer's triangulation.
    let accel = exact.then(|| SceneAccel::build(scene, params.trace.segments));
    let lighting = accel.as_ref().map(|a| DirectLighting::new(scene, a));
    let direct = lighting.as_ref().map(|lighting| DirectPass {
        lighting,
        light_scale: &plan.light_scale,
        seed: params.trace.seed,
        samples: params.reconstruct.direct_samples,
    });
    let read_err = Mutex::new(None);
    let done = AtomicU64::new(0);
    let n_jobs = plan.jobs.len() as u64;
    opts.report(Phase::Reconstructing, 0, n_jobs);
    // One task per group, reading its hits once for both of its sides (reading them per
    // side read, sorted and decoded every two-sided group's hits twice, and held two copies
    // of a large group at once).
    let mut by_group: Vec<(usize, Vec<bool>)> = Vec::new();
    for &(g, front) in &plan.jobs {
        match by_group.last_mut() {
            Some((last, sides)) if *last == g => sides.push(front),
            _ => by_group.push((g, vec![front])),
        }
    }
    let groups = &plan.groups;
    let recon: Vec<SideResult> = by_group
        .par_iter()
        .flat_map_iter(|(g, sides)| {
            let g = *g;
            // A glossy side that keeps D keeps the density estimate of E too: D is relative
            // to the E of the same hits and kernels (formula 3), and the pair renders L_i.
            let exact = exact
                && !groups[g].surfaces.iter().any(|&s| {
                    wants_directional(scene.material_of(s as usize), &params.reconstruct)
                });
            let hits = if opts.cancelled() {
                None
            } else {
                match read_group_hits(scene, &groups[g], hits_store) {
                    Ok(h) => Some(h),
                    Err(e) => {
                        *read_err.lock().unwrap_or_else(|p| p.into_inner()) = Some(e);
                        None
                    }
                }
            };
            // Every side's samples first, then the hits are freed: a large surface's
            // decoded hits no longer sit beside its estimate.
            let prepared: Vec<(bool, Option<PreparedSide>)> = sides
                .iter()
                .map(|&front| {
                    let p = hits.as_ref().and_then(|hits| {
                        let lights = side_lights(hits, front, exact, &plan.power, &plan.emitted)?;
                        let samples =
                            group_samples(scene, &groups[g], hits, front, exact, &lights.ppp);
                        let direct_mean = direct_hits_mean(hits, front, &lights.ppp)
                            / groups[g].area.max(f64::MIN_POSITIVE);
                        Some((lights, (samples, direct_mean)))
                    });
                    (front, p)
                })
                .collect();
            drop(hits);
            prepared
                .into_iter()
                .map(|(front, p)| {
                    let r = p.filter(|_| !opts.cancelled()).and_then(
                        |(lights, (samples, direct_mean))| {
                            // A cancelled estimate is None, as a skipped side; the check after
                            // the loop reports the cancellation.
                            let mut rec = reconstruct_group_samples(
                                scene,
                                &groups[g],
                                &samples,
                                &params.reconstruct,
                                &opts.cancel,
                            )
                            .ok()?;
                            drop(samples);
                            if let Some(pass) = direct.as_ref().filter(|_| exact) {
                                pass.add_to(scene, &groups[g], g, front, direct_mean, &mut rec);
                            }
                            Some(reconstructed_side(rec, lights, &plan.emitted, params))
                        },
                    );
                    let k = done.fetch_add(1, Ordering::Relaxed) + 1;
                    opts.report(Phase::Reconstructing, k, n_jobs);
                    (g, front, r)
                })
                .collect::<Vec<_>>()
        })
        .collect();
    if let Some(e) = read_err.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e.into());
    }
    if opts.cancelled() {
        return Err(TraceJobError::Cancelled.into());
    }
    Ok(recon)
}

/// Reads and decodes the committed hits of every member of `group`, each member's records
/// sorted first (as 128-bit keys) so that the estimate does not depend on the order batches laid
/// them down in (identical hit sets give bit-identical grids).
pub(super) fn read_group_hits(
    scene: &Scene,
    group: &ChartGroup,
    store: &HitStore,
) -> Result<Vec<(u32, Vec<Hit>)>, StorageError> {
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
/// With exact direct light (`exact`) no side is single-light: its stored E holds the direct
/// part at the lights' powers, which a count-only rescaling would get wrong.
fn side_lights(
    hits: &[(u32, Vec<Hit>)],
    front: bool,
    exact: bool,
    power: &[DVec3],
    emitted: &[u64],
) -> Option<SideLights> {
    let mut lights = hits
        .iter()
        .flat_map(|(_, h)| h.iter())
        .filter(|h| h.front() == front)
        .map(|h| h.light);
    let first = lights.next()?;
    let single = !exact && lights.all(|l| l == first);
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

/// Power of the direct hits of side `front` (W per channel, `ppp` per photon).
fn direct_hits_mean(hits: &[(u32, Vec<Hit>)], front: bool, ppp: &[DVec3]) -> DVec3 {
    hits.iter()
        .flat_map(|(_, h)| h.iter())
        .filter(|h| h.front() == front && h.direct)
        .filter_map(|h| ppp.get(h.light as usize).map(|p| *p * h.rho))
        .filter(|phi| phi.is_finite())
        .sum()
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
