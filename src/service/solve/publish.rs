//! Phase 4: the manifest of the new version (kept sides carried over, new ones in place),
//! its statistics, and the atomic publication.

use super::ConvergenceRow;
use crate::pipeline::error_estimate::{self, ErrorEstimate};
use crate::pipeline::params::ReconstructParams;
use crate::pipeline::reconstruct::ChartGroup;
use crate::pipeline::trace::hit::HIT_BYTES;
use crate::scene::Scene;
use crate::storage::hits::HitStore;
use crate::storage::solution::{GroupEntry, MANIFEST_VERSION, SolutionManifest, SolutionStore};

use super::mesh::MeshedSide;
use super::plan::Plan;
use super::{LeftOut, PhaseSeconds, SideBytes, SolveError, SolveParams, SolveStats};
use super::{needs_e, wants_directional};

/// What a run did before publishing, for its statistics.
pub(super) struct Run<'a> {
    /// The scene.
    pub scene: &'a Scene,
    /// The solution's parameters.
    pub params: &'a SolveParams,
    /// The run's plan.
    pub plan: &'a Plan,
    /// The hit store after the batch.
    pub hits: &'a HitStore,
    /// The previous version's manifest.
    pub previous: Option<&'a SolutionManifest>,
    /// Wall seconds of the phases.
    pub seconds: PhaseSeconds,
    /// Whether the batch raised one light alone.
    pub single_light: bool,
    /// Glossy sides that got no D, with the reason.
    pub declined: Vec<String>,
    /// Reader warnings.
    pub warnings: Vec<String>,
}

/// Builds the manifest of the new version from the meshed sides and the kept ones, and
/// publishes it: its function files are written already, so the replacement of the
/// manifest is the one step that makes the version current.
///
/// # Errors
/// Storage errors; the previous version stays current.
pub(super) fn publish(
    store: &SolutionStore,
    run: Run<'_>,
    meshed: Vec<MeshedSide>,
) -> Result<SolveStats, SolveError> {
    let plan = run.plan;
    let mut entries: Vec<GroupEntry> = plan
        .groups
        .iter()
        .enumerate()
        .map(|(g, grp)| GroupEntry {
            surfaces: grp.surfaces.clone(),
            front: plan.kept(g, true),
            back: plan.kept(g, false),
        })
        .collect();
    let mut recomputed = 0;
    for (g, front, e) in meshed {
        recomputed += e.is_some() as u64;
        if front {
            entries[g].front = e;
        } else {
            entries[g].back = e;
        }
    }
    let mut stats = SolveStats {
        version: plan.version,
        photons: plan.emitted.iter().sum(),
        emitted: plan.emitted.clone(),
        hits: plan.surface_hits.iter().sum(),
        bytes_per_hit: HIT_BYTES,
        seconds: run.seconds,
        groups: plan.groups.len() as u64,
        sides_recomputed: recomputed,
        hit_bytes: run.hits.bytes(),
        single_light: run.single_light,
        left_out: left_out(
            run.scene,
            &plan.groups,
            &entries,
            &plan.jobs,
            plan.prev_groups.is_some(),
            &run.params.reconstruct,
        ),
        glossy_trace_alpha: run.params.reconstruct.glossy_trace_alpha,
        glossy_trace_ratio: run.params.reconstruct.glossy_trace_ratio,
        directional_declined: run.declined,
        warnings: run.warnings,
        ..SolveStats::default()
    };
    side_stats(&mut stats, run.scene, &plan.groups, &entries);
    if !run.params.no_error_estimate {
        stats.error_estimate = Some(scene_error_estimate(&plan.groups, &entries));
    }
    let mut history = previous_history(run.previous);
    history.push(stats.clone());
    stats.convergence = convergence_rows(&history);
    let light_scale = plan.light_scale.clone();
    let mut manifest = SolutionManifest {
        format: MANIFEST_VERSION,
        version: plan.version,
        emitted: plan.emitted.clone(),
        groups: entries,
        surface_hits: plan.surface_hits.clone(),
        light_scale: if light_scale.iter().all(|&k| k == 1.0) {
            Vec::new()
        } else {
            light_scale
        },
        params: serde_json::to_value(run.params).unwrap_or_default(),
        stats: serde_json::Value::Null,
    };
    stats.peak_rss_bytes = crate::process::peak_rss_bytes();
    manifest.stats = serde_json::to_value(&stats).unwrap_or_default();
    store.publish(&manifest)?;
    stats.solution_bytes = store.solution_bytes();
    Ok(stats)
}

/// Per-side bytes, the totals of grid points, vertices and triangles, the reconstruction's
/// notes, and the glossy sides without D.
fn side_stats(
    stats: &mut SolveStats,
    scene: &Scene,
    groups: &[ChartGroup],
    entries: &[GroupEntry],
) {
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
}

/// The scene's split-half estimate from its sides with a grid.
fn scene_error_estimate(groups: &[ChartGroup], entries: &[GroupEntry]) -> ErrorEstimate {
    let sides: Vec<(Vec<u32>, bool, f64, Option<f64>)> = entries
        .iter()
        .zip(groups)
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
    error_estimate::combine(&sides)
}

/// The previous versions' convergence rows, re-expressed as stats so that the cumulative
/// sum is rebuilt with this version's seconds.
fn previous_history(previous: Option<&SolutionManifest>) -> Vec<SolveStats> {
    previous
        .and_then(|p| serde_json::from_value::<SolveStats>(p.stats.clone()).ok())
        .map(|p| {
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
                        error_estimate: r.rel_std_error.map(|x| ErrorEstimate {
                            rel_std_error: x,
                            sides: 1,
                            ..Default::default()
                        }),
                        ..SolveStats::default()
                    };
                    *prev = r.cumulative_seconds;
                    Some(s)
                })
                .collect()
        })
        .unwrap_or_default()
}

/// The convergence rows of a list of version stats (oldest first), as the solve commands
/// return them or as stored in each version's manifest (`SolutionManifest::stats`).
fn convergence_rows(stats: &[SolveStats]) -> Vec<ConvergenceRow> {
    let mut total = 0.0;
    stats
        .iter()
        .map(|s| {
            total += s.seconds.trace + s.seconds.reconstruct + s.seconds.mesh;
            ConvergenceRow {
                version: s.version,
                photons: s.photons,
                cumulative_seconds: total,
                rel_std_error: s
                    .error_estimate
                    .as_ref()
                    .filter(|e| e.sides > 0)
                    .map(|e| e.rel_std_error),
            }
        })
        .collect()
}

/// What the solution leaves out, with counts (see the module above).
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
