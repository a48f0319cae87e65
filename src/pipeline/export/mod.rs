//! Export of a stored solution as glTF 2.0 binary (GLB) with the light baked per vertex.
//!
//! Pure: the scene and an [`IrradianceField`] in, the GLB bytes out. Geometry is each
//! side's sheet ([`sheet`]): the surface triangulated at the resolution of that side's
//! Garland-Heckbert mesh. `COLOR_0` (linear float RGB) holds the side's outgoing diffuse
//! radiance, rd/pi E of the side plus td/pi E of the other side, in W/sr/m^2 times the
//! exposure, divided by one scale for the whole file (`colour_scale` in the asset's
//! `extras`, the largest baked channel and at least 1), because glTF keeps `COLOR_0` in
//! 0..1. Emission is divided by the same scale. Materials: see [`gltf_material`] (the
//! README states the approximation).
//!
//! Two-sided surfaces become two sheets, each single-sided (`doubleSided: false`, so a
//! viewer culls the one facing away) and moved a little toward the side it faces
//! (`sheet_offset_m` in the asset's `extras`), so that a renderer that does not cull
//! still meets the near side's sheet first.

mod glb;
pub mod sheet;

use glam::DVec3;
use rayon::prelude::*;
use thiserror::Error;

use crate::material::Bsdf;
use crate::pipeline::render::IrradianceField;
use crate::scene::Scene;
use crate::scene::surface::DEFAULT_SEGMENTS;

pub use glb::gltf_material;
use sheet::{Sheet, Term};

/// Why an export failed.
#[derive(Debug, Error)]
pub enum ExportError {
    /// The field cannot say what a side's irradiance is.
    #[error("the solution has no irradiance for side {side} of surface {surface}")]
    NoIrradiance {
        /// Surface index.
        surface: u32,
        /// "front" or "back".
        side: &'static str,
    },
    /// The exposure is not a positive finite number.
    #[error("exposure must be a positive finite number, got {0}")]
    Exposure(f64),
    /// More vertices in one material's primitive than 32-bit indices address, or a GLB over
    /// 4 GiB.
    #[error("the export is too large for glTF: {0}")]
    TooLarge(String),
    /// The glTF crate refused to write.
    #[error("writing the GLB failed: {0}")]
    Write(String),
}

/// What the caller chooses.
#[derive(Debug, Clone)]
pub struct ExportOptions {
    /// Display scale baked into `COLOR_0` and the emissive strength (1: physical radiance).
    pub exposure: f64,
    /// Segments per full circle of curved shapes (the renderer's default, so that the
    /// exported geometry is the rendered one).
    pub segments: u32,
    /// More facts for the asset's `extras` (solution version, photons): a JSON object.
    pub extras: serde_json::Map<String, serde_json::Value>,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            exposure: 1.0,
            segments: DEFAULT_SEGMENTS,
            extras: serde_json::Map::new(),
        }
    }
}

/// The export and what it holds.
#[derive(Debug, Clone)]
pub struct Export {
    /// The GLB file.
    pub glb: Vec<u8>,
    /// Vertices in all primitives.
    pub vertices: usize,
    /// Triangles in all primitives.
    pub triangles: usize,
    /// Primitives (one per material and emission state).
    pub primitives: usize,
}

/// A glTF material of the export: the scene material, and whether the sheets using it emit
/// (an emitter's back sheet does not, unless two-sided).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct MaterialKey {
    /// Index into `scene.materials`.
    pub material: u32,
    /// The sheets emit the material's radiance.
    pub emits: bool,
}

/// Exports `field`'s solution of `scene` as GLB.
///
/// # Errors
/// [`ExportError`] for a bad exposure, a side the field cannot describe, or a scene too
/// large for one GLB.
pub fn export_glb<F: IrradianceField>(
    scene: &Scene,
    field: &F,
    opts: &ExportOptions,
) -> Result<Export, ExportError> {
    if !(opts.exposure.is_finite() && opts.exposure > 0.0) {
        return Err(ExportError::Exposure(opts.exposure));
    }
    let offset = sheet_offset(scene);
    let bsdfs: Vec<Bsdf> = scene.materials.iter().map(Bsdf::new).collect();
    let per_surface: Vec<Result<Vec<(MaterialKey, Sheet)>, ExportError>> = scene
        .surfaces
        .par_iter()
        .enumerate()
        .map(|(s, surface)| {
            let m = &scene.materials[surface.material as usize];
            let mut out = Vec::with_capacity(2);
            for front in [true, false] {
                if !bsdfs[surface.material as usize].exists_from(front) {
                    continue;
                }
                let side_of = |f: bool| {
                    field
                        .side_irradiance(s as u32, f)
                        .ok_or(ExportError::NoIrradiance {
                            surface: s as u32,
                            side: if f { "front" } else { "back" },
                        })
                };
                let pi = std::f64::consts::PI;
                let mut terms = Vec::with_capacity(2);
                if m.rd.max_element() > 0.0 {
                    terms.push(Term {
                        side: side_of(front)?,
                        weight: m.rd / pi * opts.exposure,
                    });
                }
                if m.td.max_element() > 0.0 {
                    terms.push(Term {
                        side: side_of(!front)?,
                        weight: m.td / pi * opts.exposure,
                    });
                }
                let emits = m.is_emitter() && (front || m.two_sided);
                if let Some(sh) = sheet::build(
                    &surface.shape,
                    front,
                    &terms,
                    terms.is_empty(),
                    opts.segments,
                    offset,
                ) {
                    let key = MaterialKey {
                        material: surface.material,
                        emits,
                    };
                    out.push((key, sh));
                }
            }
            Ok(out)
        })
        .collect();
    let mut merged: std::collections::BTreeMap<MaterialKey, Sheet> = Default::default();
    for list in per_surface {
        for (key, sh) in list? {
            let dst = merged.entry(key).or_default();
            let base = dst.positions.len() as u64;
            if base + sh.positions.len() as u64 > u32::MAX as u64 {
                return Err(ExportError::TooLarge(format!(
                    "material {} has over 2^32 vertices",
                    scene.materials[key.material as usize].name
                )));
            }
            dst.positions.extend_from_slice(&sh.positions);
            dst.normals.extend_from_slice(&sh.normals);
            dst.colours.extend_from_slice(&sh.colours);
            dst.triangles
                .extend(sh.triangles.iter().map(|t| t.map(|k| k + base as u32)));
        }
    }
    // glTF requires float COLOR_0 in 0..1 (the validator's ACCESSOR_NON_CLAMPED): every
    // baked value is divided by one scale, the largest channel of any vertex (at least 1,
    // so that an export whose exposure already fits is stored as it is).
    let colour_scale = merged
        .values()
        .flat_map(|sh| sh.colours.iter().flatten())
        .fold(1.0f64, |m, &c| m.max(f64::from(c)));
    let inv = 1.0 / colour_scale;
    for sh in merged.values_mut() {
        for c in sh.colours.iter_mut().flatten() {
            *c = (f64::from(*c) * inv).clamp(0.0, 1.0) as f32;
        }
    }
    let mut extras = serde_json::Map::new();
    extras.insert("generator".into(), "photonstore".into());
    extras.insert("units".into(), "metres".into());
    extras.insert(
        "colour".into(),
        "COLOR_0 x colour_scale is the baked outgoing diffuse radiance (rd/pi E, plus td/pi \
         E of the other side) times exposure, linear RGB in W/sr/m^2 (nominal CRT \
         primaries, equal-energy white); emissiveFactor x KHR_materials_emissive_strength x \
         colour_scale is the emitted radiance times exposure; a surface shows COLOR_0 + \
         emission. glTF keeps COLOR_0 in 0..1, so colour_scale is the largest baked channel \
         (at least 1): a viewer that ignores it shows the brightest diffuse point white"
            .into(),
    );
    extras.insert("colour_scale".into(), colour_scale.into());
    extras.insert("exposure".into(), opts.exposure.into());
    extras.insert("sheet_offset_m".into(), offset.into());
    extras.insert("segments".into(), opts.segments.into());
    for (k, v) in &opts.extras {
        extras.insert(k.clone(), v.clone());
    }
    glb::write(scene, &merged, opts.exposure * inv, extras)
}

/// How far each sheet moves toward the side it faces: 1e-5 of the scene's bounding-box
/// diagonal (far above f32 rounding of the positions, far below anything visible).
fn sheet_offset(scene: &Scene) -> f64 {
    let (mut lo, mut hi) = (DVec3::INFINITY, DVec3::NEG_INFINITY);
    for s in &scene.surfaces {
        let (a, b) = s.shape.bbox();
        lo = lo.min(a);
        hi = hi.max(b);
    }
    let d = (hi - lo).length();
    // Guard: an empty or degenerate scene gets no offset.
    if d.is_finite() { 1e-5 * d } else { 0.0 }
}

#[cfg(test)]
mod tests;
