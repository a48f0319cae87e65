//! Which sides a run recomputes: those whose surfaces got new hits (in this batch, or in a
//! batch committed but never published), those whose group changed, those mixing several
//! lights when a light's count or power changed. Single-light sides that got nothing new
//! keep their stored density (exact for any photon count, see the module above).

use std::collections::HashSet;

use glam::DVec3;

use crate::pipeline::reconstruct::ChartGroup;
use crate::pipeline::reconstruct::groups::chart_groups_with;
use crate::scene::Scene;
use crate::service::solution::light_scale_for;
use crate::service::trace_job::TraceReport;
use crate::storage::hits::HitStore;
use crate::storage::solution::{GroupEntry, SideEntry, SolutionManifest};

use super::{SolveError, SolveOptions, SolveParams, needs_e};

/// The sides of one run, and what they are reconstructed with.
pub(super) struct Plan {
    /// The scene's chart groups.
    pub groups: Vec<ChartGroup>,
    /// The version this run publishes.
    pub version: u64,
    /// Photons emitted per light after the batch.
    pub emitted: Vec<u64>,
    /// Committed hits per surface after the batch.
    pub surface_hits: Vec<u64>,
    /// The previous version's groups, when they are the same groups.
    pub prev_groups: Option<Vec<GroupEntry>>,
    /// Per light: the scale factor of this version.
    pub light_scale: Vec<f64>,
    /// Per light: its power times its scale factor.
    pub power: Vec<DVec3>,
    /// The sides to reconstruct, (group, front), in group order.
    pub jobs: Vec<(usize, bool)>,
    /// Surfaces whose hits changed since the previous version.
    touched: HashSet<u32>,
    /// Whether a light's scale factor changed.
    rescaled: bool,
}

impl Plan {
    /// The plan of a run that traced `report` into `hits`, after `previous`.
    ///
    /// # Errors
    /// [`SolveError::Invalid`] for scale factors that do not fit the scene.
    pub fn new(
        scene: &Scene,
        params: &SolveParams,
        hits: &HitStore,
        report: &TraceReport,
        previous: Option<&SolutionManifest>,
        opts: &SolveOptions<'_>,
    ) -> Result<Plan, SolveError> {
        let groups = chart_groups_with(scene, &params.reconstruct);
        let surface_hits: Vec<u64> = hits.manifest().surfaces.iter().map(|e| e.count).collect();
        let mut touched: HashSet<u32> = report.surfaces_touched.iter().copied().collect();
        if let Some(p) = previous {
            for (s, &n) in surface_hits.iter().enumerate() {
                if p.surface_hits.get(s) != Some(&n) {
                    touched.insert(s as u32);
                }
            }
        }
        let previous_scale = previous.map(|p| p.light_scale.as_slice());
        let light_scale = light_scale_for(scene, opts.light_scale.or(previous_scale))?;
        let rescaled = light_scale != light_scale_for(scene, previous_scale)?;
        let power = (0..scene.lights.len())
            .map(|i| scene.light_power(i) * light_scale[i])
            .collect();
        let mut plan = Plan {
            version: previous.map_or(0, |p| p.version) + 1,
            emitted: hits.emitted().to_vec(),
            surface_hits,
            prev_groups: previous
                .filter(|p| p.groups.len() == groups.len())
                .map(|p| p.groups.clone()),
            groups,
            light_scale,
            power,
            jobs: Vec::new(),
            touched,
            rescaled,
        };
        plan.jobs = (0..plan.groups.len())
            .flat_map(|g| [(g, true), (g, false)])
            .filter(|&(g, front)| plan.needs(g, front))
            .filter(|&(g, _)| {
                plan.groups[g]
                    .surfaces
                    .iter()
                    .any(|&s| needs_e(scene.material_of(s as usize), &params.reconstruct))
            })
            .collect();
        Ok(plan)
    }

    /// Whether side `front` of group `g` is reconstructed again by this run.
    pub fn needs(&self, g: usize, front: bool) -> bool {
        let Some(pg) = &self.prev_groups else {
            return true;
        };
        let group = &self.groups[g];
        if group.surfaces.iter().any(|s| self.touched.contains(s))
            || pg[g].surfaces != group.surfaces
        {
            return true;
        }
        match previous_side(&pg[g], front) {
            None => false,
            // A side mixing several lights stores E for the counts (and powers) it was
            // made with; a single-light side stores a light-independent density.
            Some(e) => e.light.is_none() && (e.emitted_at != self.emitted || self.rescaled),
        }
    }

    /// The previous version's entry of side `front` of group `g`, when this run keeps it.
    pub fn kept(&self, g: usize, front: bool) -> Option<SideEntry> {
        let entry = self.prev_groups.as_ref()?.get(g)?;
        (!self.needs(g, front))
            .then(|| previous_side(entry, front).cloned())
            .flatten()
    }
}

fn previous_side(e: &GroupEntry, front: bool) -> Option<&SideEntry> {
    if front {
        e.front.as_ref()
    } else {
        e.back.as_ref()
    }
}
