//! The glTF document and its binary chunk, written with the `gltf` crate's JSON types
//! and GLB writer.

use std::borrow::Cow;
use std::collections::BTreeMap;

use gltf::json;
use json::validation::{Checked::Valid, USize64};

use super::sheet::Sheet;
use super::{Export, ExportError, MaterialKey};
use crate::scene::{Material, Scene};

/// Channel mean of an RGB value.
fn mean(v: glam::DVec3) -> f64 {
    (v.x + v.y + v.z) / 3.0
}

/// The glTF material for a scene material (and whether its sheets emit), with the emitted
/// radiance times `emission_scale` (the exposure over the file's colour scale):
///
/// - emitting: emissive = L / s with `KHR_materials_emissive_strength` s = max channel of
///   L (where above 1), base colour black (a viewer shows the emission; the baked
///   reflection on the emitter stays in `COLOR_0`);
/// - plainly diffuse (no rs, ts): `KHR_materials_unlit`, base colour white, so that a
///   viewer shows `COLOR_0`, the baked radiance, as it is;
/// - with a specular part (mirror, glossy, glass): metallic-roughness PBR, base colour
///   rd + rs (clamped to 1), metallic rs / (rd + rs) (channel means), roughness
///   sqrt(alpha_r) (Ward's RMS slope read as GGX's alpha = roughness^2; 0 for a mirror);
///   with ts, `KHR_materials_transmission` (factor = max channel of ts) and
///   `KHR_materials_ior`. A PBR viewer lights these with its own lights; the baked diffuse
///   part stays in `COLOR_0`.
pub fn gltf_material(m: &Material, emits: bool, emission_scale: f64) -> json::Material {
    let mut out = json::Material {
        name: Some(m.name.clone()),
        double_sided: false,
        ..Default::default()
    };
    let mut ext = json::extensions::material::Material::default();
    let specular = m.rs.max_element() > 0.0 || m.ts.max_element() > 0.0;
    if emits {
        let l = m.emission * emission_scale;
        let s = l.max_element();
        let (factor, strength) = if s > 1.0 { (l / s, s) } else { (l, 1.0) };
        out.emissive_factor = json::material::EmissiveFactor(factor.as_vec3().to_array());
        if strength > 1.0 {
            ext.emissive_strength = Some(json::extensions::material::EmissiveStrength {
                emissive_strength: json::extensions::material::EmissiveStrengthFactor(
                    strength as f32,
                ),
            });
        }
        out.pbr_metallic_roughness.base_color_factor =
            json::material::PbrBaseColorFactor([0.0, 0.0, 0.0, 1.0]);
        out.pbr_metallic_roughness.metallic_factor = json::material::StrengthFactor(0.0);
        out.pbr_metallic_roughness.roughness_factor = json::material::StrengthFactor(1.0);
    } else if !specular {
        ext.unlit = Some(json::extensions::material::Unlit {});
        out.pbr_metallic_roughness.base_color_factor =
            json::material::PbrBaseColorFactor([1.0, 1.0, 1.0, 1.0]);
        out.pbr_metallic_roughness.metallic_factor = json::material::StrengthFactor(0.0);
        out.pbr_metallic_roughness.roughness_factor = json::material::StrengthFactor(1.0);
    } else {
        let base = (m.rd + m.rs + m.ts).min(glam::DVec3::ONE);
        let (d, s) = (mean(m.rd), mean(m.rs));
        // Guard: no specular reflection means no metal (and no 0/0).
        let metallic = if s > 0.0 { s / (d + s) } else { 0.0 };
        out.pbr_metallic_roughness.base_color_factor =
            json::material::PbrBaseColorFactor([base.x as f32, base.y as f32, base.z as f32, 1.0]);
        out.pbr_metallic_roughness.metallic_factor =
            json::material::StrengthFactor(metallic.clamp(0.0, 1.0) as f32);
        let alpha = if m.ts.max_element() > m.rs.max_element() {
            m.alpha_t
        } else {
            m.alpha_r
        };
        out.pbr_metallic_roughness.roughness_factor =
            json::material::StrengthFactor(alpha.max(0.0).sqrt().min(1.0) as f32);
        if m.ts.max_element() > 0.0 {
            ext.transmission = Some(json::extensions::material::Transmission {
                transmission_factor: json::extensions::material::TransmissionFactor(
                    m.ts.max_element().min(1.0) as f32,
                ),
                transmission_texture: None,
                extras: None,
            });
            if m.ior >= 1.0 {
                ext.ior = Some(json::extensions::material::Ior {
                    ior: json::extensions::material::IndexOfRefraction(m.ior as f32),
                    extras: None,
                });
            }
        }
    }
    let any = ext.unlit.is_some()
        || ext.emissive_strength.is_some()
        || ext.transmission.is_some()
        || ext.ior.is_some();
    out.extensions = any.then_some(ext);
    out
}

/// The extension names `material` uses.
fn extensions_of(material: &json::Material) -> Vec<&'static str> {
    let Some(e) = &material.extensions else {
        return Vec::new();
    };
    let mut v = Vec::new();
    if e.unlit.is_some() {
        v.push("KHR_materials_unlit");
    }
    if e.emissive_strength.is_some() {
        v.push("KHR_materials_emissive_strength");
    }
    if e.transmission.is_some() {
        v.push("KHR_materials_transmission");
    }
    if e.ior.is_some() {
        v.push("KHR_materials_ior");
    }
    v
}

/// The binary chunk under construction and the views into it.
struct Bin {
    bytes: Vec<u8>,
}

impl Bin {
    /// Appends `data` as a new buffer view (4-byte aligned) and returns its index.
    fn view(
        &mut self,
        root: &mut json::Root,
        data: &[u8],
        target: json::buffer::Target,
    ) -> json::Index<json::buffer::View> {
        while !self.bytes.len().is_multiple_of(4) {
            self.bytes.push(0);
        }
        let offset = self.bytes.len();
        self.bytes.extend_from_slice(data);
        root.push(json::buffer::View {
            buffer: json::Index::new(0),
            byte_length: USize64::from(data.len()),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            extensions: None,
            extras: None,
            name: None,
            target: Some(Valid(target)),
        })
    }
}

fn f32_bytes(v: &[[f32; 3]]) -> Vec<u8> {
    v.iter().flatten().flat_map(|x| x.to_le_bytes()).collect()
}

fn accessor(
    root: &mut json::Root,
    view: json::Index<json::buffer::View>,
    count: usize,
    component: json::accessor::ComponentType,
    type_: json::accessor::Type,
    min: Option<serde_json::Value>,
    max: Option<serde_json::Value>,
) -> json::Index<json::Accessor> {
    root.push(json::Accessor {
        buffer_view: Some(view),
        byte_offset: None,
        count: USize64::from(count),
        component_type: Valid(json::accessor::GenericComponentType(component)),
        extensions: None,
        extras: None,
        type_: Valid(type_),
        min,
        max,
        name: None,
        normalized: false,
        sparse: None,
    })
}

/// Writes the merged sheets (one primitive per material key, colours already in 0..1) as
/// GLB, emission times `emission_scale`.
pub fn write(
    scene: &Scene,
    merged: &BTreeMap<MaterialKey, Sheet>,
    emission_scale: f64,
    extras: serde_json::Map<String, serde_json::Value>,
) -> Result<Export, ExportError> {
    let mut root = json::Root {
        asset: json::Asset {
            generator: Some(format!("photonstore {}", env!("CARGO_PKG_VERSION"))),
            version: "2.0".into(),
            extras: Some(
                serde_json::value::to_raw_value(&extras)
                    .map_err(|e| ExportError::Write(e.to_string()))?,
            ),
            ..Default::default()
        },
        ..Default::default()
    };
    let mut bin = Bin { bytes: Vec::new() };
    let mut primitives = Vec::new();
    let mut used: Vec<&'static str> = Vec::new();
    let (mut vertices, mut triangles) = (0, 0);
    for (key, sh) in merged {
        let m = &scene.materials[key.material as usize];
        let material = gltf_material(m, key.emits, emission_scale);
        for e in extensions_of(&material) {
            if !used.contains(&e) {
                used.push(e);
            }
        }
        let unlit = material
            .extensions
            .as_ref()
            .is_some_and(|e| e.unlit.is_some());
        let material = root.push(material);
        let n = sh.positions.len();
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for p in &sh.positions {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let mut attributes = BTreeMap::new();
        let v = bin.view(
            &mut root,
            &f32_bytes(&sh.positions),
            json::buffer::Target::ArrayBuffer,
        );
        attributes.insert(
            Valid(json::mesh::Semantic::Positions),
            accessor(
                &mut root,
                v,
                n,
                json::accessor::ComponentType::F32,
                json::accessor::Type::Vec3,
                Some(serde_json::json!(lo)),
                Some(serde_json::json!(hi)),
            ),
        );
        // An unlit material ignores normals: they would be a third of the file for nothing.
        if !unlit {
            let v = bin.view(
                &mut root,
                &f32_bytes(&sh.normals),
                json::buffer::Target::ArrayBuffer,
            );
            attributes.insert(
                Valid(json::mesh::Semantic::Normals),
                accessor(
                    &mut root,
                    v,
                    n,
                    json::accessor::ComponentType::F32,
                    json::accessor::Type::Vec3,
                    None,
                    None,
                ),
            );
        }
        let v = bin.view(
            &mut root,
            &f32_bytes(&sh.colours),
            json::buffer::Target::ArrayBuffer,
        );
        attributes.insert(
            Valid(json::mesh::Semantic::Colors(0)),
            accessor(
                &mut root,
                v,
                n,
                json::accessor::ComponentType::F32,
                json::accessor::Type::Vec3,
                None,
                None,
            ),
        );
        let (bytes, component) = if n <= u16::MAX as usize {
            let b: Vec<u8> = sh
                .triangles
                .iter()
                .flatten()
                .flat_map(|&k| (k as u16).to_le_bytes())
                .collect();
            (b, json::accessor::ComponentType::U16)
        } else {
            let b: Vec<u8> = sh
                .triangles
                .iter()
                .flatten()
                .flat_map(|&k| k.to_le_bytes())
                .collect();
            (b, json::accessor::ComponentType::U32)
        };
        let v = bin.view(&mut root, &bytes, json::buffer::Target::ElementArrayBuffer);
        let indices = accessor(
            &mut root,
            v,
            sh.triangles.len() * 3,
            component,
            json::accessor::Type::Scalar,
            None,
            None,
        );
        primitives.push(json::mesh::Primitive {
            attributes,
            extensions: None,
            extras: None,
            indices: Some(indices),
            material: Some(material),
            mode: Valid(json::mesh::Mode::Triangles),
            targets: None,
        });
        vertices += n;
        triangles += sh.triangles.len();
    }
    let count = primitives.len();
    if count > 0 {
        let mesh = root.push(json::Mesh {
            extensions: None,
            extras: None,
            name: Some("solution".into()),
            primitives,
            weights: None,
        });
        let node = root.push(json::Node {
            mesh: Some(mesh),
            name: Some("solution".into()),
            ..Default::default()
        });
        let scene_index = root.push(json::Scene {
            extensions: None,
            extras: None,
            name: Some("solution".into()),
            nodes: vec![node],
        });
        root.scene = Some(scene_index);
    }
    while !bin.bytes.len().is_multiple_of(4) {
        bin.bytes.push(0);
    }
    if bin.bytes.len() > u32::MAX as usize - (1 << 20) {
        return Err(ExportError::TooLarge(format!(
            "{} bytes of vertex data",
            bin.bytes.len()
        )));
    }
    if !bin.bytes.is_empty() {
        root.push(json::Buffer {
            byte_length: USize64::from(bin.bytes.len()),
            extensions: None,
            extras: None,
            name: None,
            uri: None,
        });
    }
    root.extensions_used = used.iter().map(|s| s.to_string()).collect();
    let text = json::serialize::to_vec(&root).map_err(|e| ExportError::Write(e.to_string()))?;
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header {
            magic: *b"glTF",
            version: 2,
            length: 0,
        },
        json: Cow::Owned(text),
        bin: (!bin.bytes.is_empty()).then_some(Cow::Owned(bin.bytes)),
    }
    .to_vec()
    .map_err(|e| ExportError::Write(e.to_string()))?;
    Ok(Export {
        glb,
        vertices,
        triangles,
        primitives: count,
    })
}
