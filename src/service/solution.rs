//! A published solution version, loaded: the stored meshes of every side as an
//! [`IrradianceField`] the renderer reads, with the map of each surface into its chart
//! group. Loading checks every function file (a damaged one is an error, never garbage
//! pixels).

use std::path::Path;

use glam::{DVec2, DVec3};

use crate::pipeline::glossy_table::GlossyTable;
use crate::pipeline::mesh::IrradianceMesh;
use crate::pipeline::reconstruct::directional::decode_slices;
use crate::pipeline::reconstruct::groups::{MemberMap, chart_groups_with};
use crate::pipeline::render::glossy::{DirectionalRef, DirectionalSide, GlossyRef};
use crate::pipeline::render::{IrradianceField, LookupHint, SideIrradiance};
use crate::scene::{Scene, json};
use crate::storage::solution::{SolutionManifest, SolutionStore};

use super::solve::{SolveError, SolveParams};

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
    /// [`SolveError::NoVersion`] before the first version; [`SolveError::Invalid`] or storage
    /// errors for damaged files.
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
        let store = SolutionStore::open_existing(dir)?;
        let scene_json = store
            .read_scene()?
            .ok_or_else(|| SolveError::Invalid(format!("{} holds no solution", dir.display())))?;
        let scene = json::read_bytes("scene.json", &scene_json)
            .map_err(|e| SolveError::Invalid(e.to_string()))?
            .scene;
        let manifest = store.manifest()?.ok_or_else(|| {
            SolveError::NoVersion(format!("{} has no complete version yet", dir.display()))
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

/// The per-light scale factors: `given` (empty or absent: 1 for every light), checked.
pub(crate) fn light_scale_for(
    scene: &Scene,
    given: Option<&[f64]>,
) -> Result<Vec<f64>, SolveError> {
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
