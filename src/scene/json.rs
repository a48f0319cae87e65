//! The native JSON scene format, version 1: everything the scene model holds, with
//! materials referred to by name. Documented with an example in the README.
//!
//! ```json
//! { "format": "photonstore-scene", "version": 1,
//!   "materials": [{ "name": "white", "rd": [0.7, 0.7, 0.7] },
//!                 { "name": "lamp", "emission": [10, 10, 10], "two_sided": false }],
//!   "surfaces": [{ "name": "floor", "material": "white",
//!                  "shape": { "type": "polygon", "vertices": [[0,0,0],[1,0,0],[1,0,1],[0,0,1]] } }],
//!   "lights": [{ "name": "bulb", "type": "point", "position": [0.5, 1, 0.5], "intensity": [1, 1, 1] }],
//!   "cameras": [{ "name": "main", "eye": [0.5, 0.5, -2], "look": [0.5, 0.5, 0] }] }
//! ```
//!
//! Area lights are not listed: every surface whose material has a non-zero `emission`
//! (radiance, W/sr/m^2) is one. Rules the reader applies, like the MGF reader: a material
//! whose rd + td + rs + ts exceeds 1 in a channel is scaled down with a warning; a
//! degenerate surface (zero area) is skipped with a warning. Everything else that is wrong
//! is an error naming the JSON path (`surfaces[3].material`) or the line and column.

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{
    Diagnostic, Light, LightKind, Loaded, Material, NamedCamera, Scene, SceneError, Shape, Surface,
};

/// The value of the `format` field.
pub const FORMAT: &str = "photonstore-scene";
/// The version this reader reads and this writer writes.
pub const VERSION: u32 = 1;
/// Largest JSON scene accepted, bytes.
pub const MAX_BYTES: usize = 1 << 30;

/// Why a JSON scene could not be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JsonError {
    /// The file could not be read.
    #[error("{file}: cannot read: {reason}")]
    Io {
        /// The file.
        file: String,
        /// The operating system's reason.
        reason: String,
    },
    /// The text is not valid JSON or does not match the schema.
    #[error("{file}:{line}:{column}: {message}")]
    Syntax {
        /// The file.
        file: String,
        /// Line, from 1.
        line: usize,
        /// Column, from 1.
        column: usize,
        /// The parser's message.
        message: String,
    },
    /// A field has a value the model rejects.
    #[error("{file}: {path}: {message}")]
    Invalid {
        /// The file.
        file: String,
        /// Where in the document (`surfaces[3].material`).
        path: String,
        /// What is wrong.
        message: String,
    },
}

/// The on-disk document.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneDoc {
    /// Always `"photonstore-scene"`.
    pub format: String,
    /// Format version, 1.
    pub version: u32,
    /// Materials; names must be unique.
    #[serde(default)]
    pub materials: Vec<Material>,
    /// Surfaces; `material` names a material.
    #[serde(default)]
    pub surfaces: Vec<SurfaceDoc>,
    /// Point and spot lights (area lights come from emitting materials).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub lights: Vec<Light>,
    /// Named cameras.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cameras: Vec<CameraDoc>,
}

/// A named camera in the document (fields as [`crate::scene::Camera`]; unknown fields are
/// refused, so a misspelt `fov` is reported rather than ignored).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraDoc {
    /// Unique name.
    pub name: String,
    /// Eye position, metres.
    pub eye: glam::DVec3,
    /// Point looked at, metres.
    pub look: glam::DVec3,
    /// Up direction (default +y).
    #[serde(default = "up")]
    pub up: glam::DVec3,
    /// Vertical field of view, degrees (default 40).
    #[serde(default = "fov")]
    pub fov_deg: f64,
    /// Image width, pixels (default 256).
    #[serde(default = "side")]
    pub width: u32,
    /// Image height, pixels (default 256).
    #[serde(default = "side")]
    pub height: u32,
}

fn up() -> glam::DVec3 {
    glam::DVec3::Y
}
fn fov() -> f64 {
    40.0
}
fn side() -> u32 {
    256
}

impl From<CameraDoc> for NamedCamera {
    fn from(c: CameraDoc) -> NamedCamera {
        NamedCamera {
            name: c.name,
            camera: crate::scene::Camera {
                eye: c.eye,
                look: c.look,
                up: c.up,
                fov_deg: c.fov_deg,
                width: c.width,
                height: c.height,
            },
        }
    }
}

impl From<&NamedCamera> for CameraDoc {
    fn from(c: &NamedCamera) -> CameraDoc {
        CameraDoc {
            name: c.name.clone(),
            eye: c.camera.eye,
            look: c.camera.look,
            up: c.camera.up,
            fov_deg: c.camera.fov_deg,
            width: c.camera.width,
            height: c.camera.height,
        }
    }
}

/// A surface in the document: its material by name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurfaceDoc {
    /// Name for reports.
    #[serde(default)]
    pub name: String,
    /// Name of a material of the document.
    pub material: String,
    /// Geometry, metres.
    pub shape: Shape,
}

/// Reads a JSON scene file.
///
/// # Errors
/// [`JsonError`] naming the file and the line/column or JSON path.
pub fn read_file(path: &Path) -> Result<Loaded, JsonError> {
    let file = path.display().to_string();
    let meta = std::fs::metadata(path).map_err(|e| JsonError::Io {
        file: file.clone(),
        reason: e.to_string(),
    })?;
    if meta.len() > MAX_BYTES as u64 {
        return Err(JsonError::Io {
            file,
            reason: format!("file is larger than {MAX_BYTES} bytes"),
        });
    }
    let bytes = std::fs::read(path).map_err(|e| JsonError::Io {
        file: file.clone(),
        reason: e.to_string(),
    })?;
    read_bytes(&file, &bytes)
}

/// Reads a JSON scene from memory; `file` names it in messages.
///
/// # Errors
/// [`JsonError`] naming the file and the line/column or JSON path.
pub fn read_bytes(file: &str, bytes: &[u8]) -> Result<Loaded, JsonError> {
    if bytes.len() > MAX_BYTES {
        return Err(JsonError::Io {
            file: file.into(),
            reason: format!("input is larger than {MAX_BYTES} bytes"),
        });
    }
    let doc: SceneDoc = serde_json::from_slice(bytes).map_err(|e| JsonError::Syntax {
        file: file.into(),
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    })?;
    from_doc(file, doc)
}

/// Builds a scene from a parsed document.
///
/// # Errors
/// [`JsonError::Invalid`] naming the JSON path of the first invalid field.
pub fn from_doc(file: &str, doc: SceneDoc) -> Result<Loaded, JsonError> {
    let invalid = |path: String, message: String| JsonError::Invalid {
        file: file.into(),
        path,
        message,
    };
    if doc.format != FORMAT {
        return Err(invalid(
            "format".into(),
            format!("expected \"{FORMAT}\", got \"{}\"", doc.format),
        ));
    }
    if doc.version != VERSION {
        return Err(invalid(
            "version".into(),
            format!(
                "unsupported version {} (this reader reads {VERSION})",
                doc.version
            ),
        ));
    }
    let mut warnings = Vec::new();
    let warn = |warnings: &mut Vec<Diagnostic>, message: String| {
        warnings.push(Diagnostic {
            file: file.into(),
            line: 0,
            message,
        })
    };
    let mut by_name = HashMap::new();
    let mut materials = doc.materials;
    for (i, m) in materials.iter_mut().enumerate() {
        if by_name.insert(m.name.clone(), i as u32).is_some() {
            return Err(invalid(
                format!("materials[{i}].name"),
                format!("duplicate material name '{}'", m.name),
            ));
        }
        if let Some(k) = m.conserve_energy() {
            warn(
                &mut warnings,
                format!(
                    "materials[{i}] ('{}'): rd + td + rs + ts exceeds 1, scaled by {k:.6}",
                    m.name
                ),
            );
        }
        m.validate()
            .map_err(|e| invalid(format!("materials[{i}]"), e.to_string()))?;
    }
    let mut surfaces = Vec::with_capacity(doc.surfaces.len());
    for (i, s) in doc.surfaces.into_iter().enumerate() {
        let Some(&material) = by_name.get(&s.material) else {
            return Err(invalid(
                format!("surfaces[{i}].material"),
                format!("unknown material '{}'", s.material),
            ));
        };
        if let Err(e) = s.shape.validate() {
            if e.is_degenerate() {
                warn(
                    &mut warnings,
                    format!("surfaces[{i}] ('{}'): {e}; skipped", s.name),
                );
                continue;
            }
            return Err(invalid(format!("surfaces[{i}].shape"), e.to_string()));
        }
        surfaces.push(Surface {
            name: s.name,
            material,
            shape: s.shape,
        });
    }
    for (i, l) in doc.lights.iter().enumerate() {
        if matches!(l.kind, LightKind::Area { .. }) {
            return Err(invalid(
                format!("lights[{i}]"),
                "area lights come from emitting materials; list only point and spot lights".into(),
            ));
        }
    }
    let cameras = doc.cameras.into_iter().map(NamedCamera::from).collect();
    let scene = Scene::new(materials, surfaces, doc.lights, cameras).map_err(|e| {
        let path = match &e {
            SceneError::Light { .. } | SceneError::ExplicitAreaLight(_) => "lights",
            SceneError::Camera { .. } => "cameras",
            SceneError::DuplicateName { what: "camera", .. } => "cameras",
            SceneError::DuplicateName { .. } => "lights",
            _ => "scene",
        };
        invalid(path.into(), e.to_string())
    })?;
    if scene.surfaces.is_empty() && scene.lights.is_empty() {
        warn(
            &mut warnings,
            "the scene has no surfaces and no lights".into(),
        );
    }
    Ok(Loaded { scene, warnings })
}

/// Converts a scene to a document (material names are unique in a scene).
pub fn to_doc(scene: &Scene) -> SceneDoc {
    let materials = scene.materials.clone();
    let surfaces = scene
        .surfaces
        .iter()
        .map(|s| SurfaceDoc {
            name: s.name.clone(),
            material: materials[s.material as usize].name.clone(),
            shape: s.shape.clone(),
        })
        .collect();
    SceneDoc {
        format: FORMAT.into(),
        version: VERSION,
        materials,
        surfaces,
        lights: scene.explicit_lights().cloned().collect(),
        cameras: scene.cameras.iter().map(CameraDoc::from).collect(),
    }
}

/// Writes a scene as pretty-printed JSON.
pub fn to_string(scene: &Scene) -> String {
    // Serialising plain structs of finite numbers, strings and vectors cannot fail.
    serde_json::to_string_pretty(&to_doc(scene)).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = r#"{ "format": "photonstore-scene", "version": 1,
      "materials": [{ "name": "white", "rd": [0.7, 0.7, 0.7] },
                    { "name": "lamp", "emission": [10, 10, 10], "two_sided": false },
                    { "name": "gloss", "rd": [0.2, 0.2, 0.2], "rs": [0.5, 0.5, 0.5], "alpha_r": 0.1 }],
      "surfaces": [{ "name": "floor", "material": "white",
                     "shape": { "type": "polygon", "vertices": [[0,0,0],[0,0,1],[1,0,1],[1,0,0]] } },
                   { "name": "light", "material": "lamp",
                     "shape": { "type": "ring", "center": [0.5,1,0.5], "normal": [0,-1,0], "r_inner": 0, "r_outer": 0.1 } },
                   { "name": "ball", "material": "gloss",
                     "shape": { "type": "sphere", "center": [0.5,0.2,0.5], "radius": 0.2 } }],
      "lights": [{ "name": "bulb", "type": "point", "position": [0.5, 1, 0.5], "intensity": [1, 1, 1] }],
      "cameras": [{ "name": "main", "eye": [0.5, 0.5, -2], "look": [0.5, 0.5, 0] }] }"#;

    #[test]
    fn example_reads_and_round_trips() {
        let loaded = read_bytes("example.json", EXAMPLE.as_bytes()).unwrap();
        let s = &loaded.scene;
        assert!(loaded.warnings.is_empty(), "{:?}", loaded.warnings);
        assert_eq!(s.surfaces.len(), 3);
        assert_eq!(s.lights.len(), 2);
        assert_eq!(s.lights[0].name, "light");
        assert_eq!(s.lights[1].name, "bulb");
        let text = to_string(s);
        let again = read_bytes("again.json", text.as_bytes()).unwrap().scene;
        assert_eq!(&again, s);
        assert_eq!(to_string(&again), text);
    }

    fn err(text: &str) -> String {
        read_bytes("bad.json", text.as_bytes())
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn errors_name_the_place() {
        assert!(err("{").starts_with("bad.json:1:"));
        let e = err(r#"{"format":"photonstore-scene","version":2}"#);
        assert!(e.contains("version") && e.contains('2'), "{e}");
        let e = err(r#"{"format":"x","version":1}"#);
        assert!(e.contains("format"), "{e}");
        let e = err(r#"{"format":"photonstore-scene","version":1,"materials":[],
            "surfaces":[{"material":"nope","shape":{"type":"sphere","center":[0,0,0],"radius":1}}]}"#);
        assert!(
            e.contains("surfaces[0].material") && e.contains("nope"),
            "{e}"
        );
        let e = err(
            r#"{"format":"photonstore-scene","version":1,"materials":[{"name":"a","rdd":[1,1,1]}]}"#,
        );
        assert!(e.contains("rdd"), "{e}");
        let e = err(
            r#"{"format":"photonstore-scene","version":1,"materials":[{"name":"a"},{"name":"a"}]}"#,
        );
        assert!(e.contains("materials[1].name"), "{e}");
        let e = err(
            r#"{"format":"photonstore-scene","version":1,"materials":[{"name":"a","rd":[-1,0,0]}]}"#,
        );
        assert!(e.contains("materials[0]") && e.contains("rd"), "{e}");
        let e = err(
            r#"{"format":"photonstore-scene","version":1,"materials":[{"name":"a"}],
            "surfaces":[{"material":"a","shape":{"type":"sphere","center":[0,0,0],"radius":-1}}]}"#,
        );
        assert!(
            e.contains("surfaces[0].shape") && e.contains("radius"),
            "{e}"
        );
        let e = err(r#"{"format":"photonstore-scene","version":1,
            "lights":[{"name":"s","type":"spot","position":[0,0,0],"direction":[0,0,1],"intensity":[1,1,1],"cutoff_deg":200}]}"#);
        assert!(e.contains("lights") && e.contains("cutoff_deg"), "{e}");
        let e = err(r#"{"format":"photonstore-scene","version":1,
            "cameras":[{"name":"c","eye":[0,0,0],"look":[0,0,1],"fov":30}]}"#);
        assert!(e.contains("fov"), "{e}");
        let e = err(r#"{"format":"photonstore-scene","version":1,
            "cameras":[{"name":"c","eye":[0,0,0],"look":[0,0,0]}]}"#);
        assert!(e.contains("cameras") && e.contains("coincide"), "{e}");
    }

    #[test]
    fn coordinates_beyond_the_mgf_range_are_overflows() {
        let e = err(
            r#"{"format":"photonstore-scene","version":1,"materials":[{"name":"a"}],
            "surfaces":[{"material":"a","shape":{"type":"sphere","center":[1e308,1e308,1e308],"radius":1}}]}"#,
        );
        assert!(
            e.contains("surfaces[0].shape") && e.contains("overflows"),
            "{e}"
        );
        let e = err(
            r#"{"format":"photonstore-scene","version":1,"materials":[{"name":"a"}],
            "surfaces":[{"material":"a","shape":{"type":"polygon","vertices":[[0,0,0],[1,0,0],[0,2e100,0]]}}]}"#,
        );
        assert!(e.contains("overflows"), "{e}");
        let e = err(r#"{"format":"photonstore-scene","version":1,
            "lights":[{"name":"p","type":"point","position":[0,-1e101,0],"intensity":[1,1,1]}]}"#);
        assert!(e.contains("lights") && e.contains("overflows"), "{e}");
        // The largest magnitude both readers accept still reads.
        let ok = r#"{"format":"photonstore-scene","version":1,"materials":[{"name":"a"}],
            "surfaces":[{"material":"a","shape":{"type":"sphere","center":[1e100,0,0],"radius":1}}]}"#;
        read_bytes("ok.json", ok.as_bytes()).unwrap();
    }

    #[test]
    fn anisotropic_ward_reads_and_round_trips() {
        let text = br#"{"format":"photonstore-scene","version":1,
            "materials":[{"name":"brushed","rd":[0.1,0.1,0.1],"rs":[0.6,0.6,0.6],"alpha_r":0.05,"alpha_r_v":0.3}],
            "surfaces":[{"name":"plate","material":"brushed","shape":{"type":"polygon","vertices":[[0,0,0],[1,0,0],[1,1,0],[0,1,0]]}}]}"#;
        let loaded = read_bytes("a.json", text).unwrap();
        assert_eq!(loaded.scene.materials[0].alpha_r_uv(), (0.05, 0.3));
        let again = read_bytes("b.json", to_string(&loaded.scene).as_bytes()).unwrap();
        assert_eq!(again.scene.materials[0], loaded.scene.materials[0]);
        // Isotropic materials do not grow the field.
        let iso = br#"{"format":"photonstore-scene","version":1,
            "materials":[{"name":"g","rs":[0.5,0.5,0.5],"alpha_r":0.1}]}"#;
        let out = to_string(&read_bytes("c.json", iso).unwrap().scene);
        assert!(!out.contains("alpha_r_v"), "{out}");
        let bad = br#"{"format":"photonstore-scene","version":1,
            "materials":[{"name":"g","rs":[0.5,0.5,0.5],"alpha_r":0.1,"alpha_r_v":0}]}"#;
        let e = read_bytes("d.json", bad).unwrap_err().to_string();
        assert!(e.contains("alpha_r_v") && e.contains("'g'"), "{e}");
    }

    #[test]
    fn degenerate_surfaces_and_energy_are_warnings() {
        let loaded = read_bytes(
            "w.json",
            br#"{"format":"photonstore-scene","version":1,
            "materials":[{"name":"a","rd":[0.8,0.8,0.8],"rs":[0.4,0.4,0.4],"alpha_r":0.2}],
            "surfaces":[{"name":"flat","material":"a","shape":{"type":"polygon","vertices":[[0,0,0],[1,0,0],[2,0,0]]}}]}"#,
        )
        .unwrap();
        assert_eq!(loaded.scene.surfaces.len(), 0);
        assert_eq!(loaded.warnings.len(), 3, "{:?}", loaded.warnings);
        assert!(loaded.warnings[2].message.contains("no surfaces"));
        assert!(loaded.warnings[0].message.contains("scaled"));
        assert!(loaded.warnings[1].message.contains("flat"));
        assert!((loaded.scene.materials[0].energy_sum().x - 1.0).abs() < 1e-12);
    }
}
