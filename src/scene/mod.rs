//! The scene model: surfaces with (u,v) charts, materials, lights and named cameras,
//! validated on construction, and the readers that build it (MGF and the native JSON).

pub mod accel;
pub mod camera;
pub mod colour;
pub mod info;
pub mod json;
pub mod light;
pub mod material;
pub mod mgf;
pub mod surface;
pub mod triangulate;

use std::collections::HashMap;
use std::fmt;
use std::path::Path;

use glam::DVec3;
use serde::{Deserialize, Serialize};

pub use camera::{Camera, NamedCamera};

/// Largest magnitude, in metres, of a world coordinate, radius or length, for every reader
/// (MGF and native JSON) and every camera. Far beyond any scene (the observable universe is
/// ~1e27 m), and small enough that areas, normals and differences computed from such values
/// cannot overflow `f64`.
pub const MAX_COORDINATE: f64 = 1e100;
pub use light::{Light, LightKind};
pub use material::{Material, MaterialClass, Rgb};
pub use surface::{Polygon, Shape, Surface};

/// A warning (or error) with the place in the input it refers to.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Diagnostic {
    /// File name as the reader saw it (relative to the main file's folder for includes).
    pub file: String,
    /// 1-based line number; 0 when the message concerns the whole file.
    pub line: u32,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line > 0 {
            write!(f, "{}:{}: {}", self.file, self.line, self.message)
        } else {
            write!(f, "{}: {}", self.file, self.message)
        }
    }
}

/// Why a scene is invalid (raised by [`Scene::new`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneError {
    /// A material breaks a rule.
    #[error(transparent)]
    Material(#[from] material::MaterialError),
    /// A surface refers to a material that does not exist.
    #[error(
        "surface {surface} ('{name}') uses material index {material}, but there are {count} materials"
    )]
    MissingMaterial {
        /// The surface's index.
        surface: usize,
        /// Its name.
        name: String,
        /// The material index it names.
        material: u32,
        /// Materials in the scene.
        count: usize,
    },
    /// A surface's shape is invalid.
    #[error("surface {surface} ('{name}'): {error}")]
    Shape {
        /// The surface's index.
        surface: usize,
        /// Its name.
        name: String,
        /// What is wrong with the shape.
        error: surface::ShapeError,
    },
    /// A light's parameters are invalid.
    #[error("light '{name}': {message}")]
    Light {
        /// The light's name.
        name: String,
        /// What is wrong.
        message: String,
    },
    /// Two lights or two cameras share a name.
    #[error("duplicate {what} name '{name}'")]
    DuplicateName {
        /// `light` or `camera`.
        what: &'static str,
        /// The shared name.
        name: String,
    },
    /// A camera is invalid.
    #[error("camera '{name}': {message}")]
    Camera {
        /// The camera's name.
        name: String,
        /// What is wrong.
        message: String,
    },
    /// Point and spot lights only: area lights are derived from emitting surfaces.
    #[error("light '{0}': area lights come from emitting materials and cannot be listed")]
    ExplicitAreaLight(String),
}

/// A validated scene. Construct it with [`Scene::new`]; the fields are public for reading,
/// and the invariants (valid materials and shapes, one area light per emitting surface,
/// unique light and camera names) hold for any `Scene` built that way.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// All materials; surfaces refer to them by index.
    pub materials: Vec<Material>,
    /// All surfaces.
    pub surfaces: Vec<Surface>,
    /// Area lights (one per emitting surface, in surface order) first, then point and spot
    /// lights.
    pub lights: Vec<Light>,
    /// Named cameras.
    pub cameras: Vec<NamedCamera>,
}

/// A scene with the warnings its reader produced.
#[derive(Debug, Clone)]
pub struct Loaded {
    /// The scene.
    pub scene: Scene,
    /// Warnings, each naming file and line.
    pub warnings: Vec<Diagnostic>,
}

/// Why a scene file could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The MGF reader failed.
    #[error(transparent)]
    Mgf(#[from] mgf::MgfError),
    /// The JSON reader failed.
    #[error(transparent)]
    Json(#[from] json::JsonError),
    /// The extension is neither `.mgf` nor `.json`.
    #[error("{0}: unknown scene format (expected a .mgf or .json file)")]
    UnknownFormat(String),
}

/// Renames materials whose names repeat (MGF lets a material be redefined after surfaces
/// used it, so two snapshots can share a name): the second gets `#2`, the third `#3`, ...
/// so that names identify materials, as [`Scene::new`] requires.
pub fn make_material_names_unique(materials: &mut [Material]) {
    let mut seen: HashMap<String, u32> = HashMap::new();
    let mut taken: std::collections::HashSet<String> =
        materials.iter().map(|m| m.name.clone()).collect();
    for m in materials.iter_mut() {
        let k = seen.entry(m.name.clone()).or_insert(0);
        *k += 1;
        if *k > 1 {
            let mut n = *k;
            while taken.contains(&format!("{}#{n}", m.name)) {
                n += 1;
            }
            *k = n;
            m.name = format!("{}#{n}", m.name);
            taken.insert(m.name.clone());
        }
    }
}

impl Scene {
    /// Builds and validates a scene. Area lights are derived: one per surface whose
    /// material emits, named after the surface. `extra_lights` holds point and spot lights.
    ///
    /// # Errors
    /// [`SceneError`] for the first violated rule.
    pub fn new(
        materials: Vec<Material>,
        surfaces: Vec<Surface>,
        extra_lights: Vec<Light>,
        cameras: Vec<NamedCamera>,
    ) -> Result<Scene, SceneError> {
        let mut names = std::collections::HashSet::new();
        for m in &materials {
            m.validate()?;
            if !names.insert(m.name.as_str()) {
                return Err(SceneError::DuplicateName {
                    what: "material",
                    name: m.name.clone(),
                });
            }
        }
        for (i, s) in surfaces.iter().enumerate() {
            if s.material as usize >= materials.len() {
                return Err(SceneError::MissingMaterial {
                    surface: i,
                    name: s.name.clone(),
                    material: s.material,
                    count: materials.len(),
                });
            }
            s.shape.validate().map_err(|error| SceneError::Shape {
                surface: i,
                name: s.name.clone(),
                error,
            })?;
        }
        let mut lights = Vec::new();
        let mut used: HashMap<String, u32> = HashMap::new();
        for (i, s) in surfaces.iter().enumerate() {
            if materials[s.material as usize].is_emitter() {
                let base = if s.name.is_empty() {
                    materials[s.material as usize].name.clone()
                } else {
                    s.name.clone()
                };
                let k = used.entry(base.clone()).or_insert(0);
                *k += 1;
                let name = if *k == 1 { base } else { format!("{base}#{k}") };
                lights.push(Light {
                    name,
                    kind: LightKind::Area { surface: i as u32 },
                });
            }
        }
        for l in extra_lights {
            if matches!(l.kind, LightKind::Area { .. }) {
                return Err(SceneError::ExplicitAreaLight(l.name));
            }
            l.kind.validate().map_err(|message| SceneError::Light {
                name: l.name.clone(),
                message,
            })?;
            lights.push(l);
        }
        let mut names = std::collections::HashSet::new();
        for l in &lights {
            if !names.insert(l.name.as_str()) {
                return Err(SceneError::DuplicateName {
                    what: "light",
                    name: l.name.clone(),
                });
            }
        }
        let mut names = std::collections::HashSet::new();
        for c in &cameras {
            if !names.insert(c.name.as_str()) {
                return Err(SceneError::DuplicateName {
                    what: "camera",
                    name: c.name.clone(),
                });
            }
            c.camera.validate().map_err(|message| SceneError::Camera {
                name: c.name.clone(),
                message,
            })?;
        }
        Ok(Scene {
            materials,
            surfaces,
            lights,
            cameras,
        })
    }

    /// The material of surface `i`.
    pub fn material_of(&self, surface: usize) -> &Material {
        &self.materials[self.surfaces[surface].material as usize]
    }

    /// Total emitted power of light `i`, W per channel. An area light emits pi * L * A from
    /// each emitting face (two faces for a two-sided material).
    pub fn light_power(&self, i: usize) -> Rgb {
        match &self.lights[i].kind {
            LightKind::Area { surface } => {
                let s = &self.surfaces[*surface as usize];
                let m = &self.materials[s.material as usize];
                light::lambertian_power(m.emission, s.shape.area(), m.emitting_sides())
            }
            k => k.analytic_power().unwrap_or(Rgb::ZERO),
        }
    }

    /// Point and spot lights (those not derived from surfaces).
    pub fn explicit_lights(&self) -> impl Iterator<Item = &Light> {
        self.lights
            .iter()
            .filter(|l| !matches!(l.kind, LightKind::Area { .. }))
    }

    /// Axis-aligned bounding box of all surfaces and point/spot lights, metres; `None` for
    /// an empty scene.
    pub fn bbox(&self) -> Option<(DVec3, DVec3)> {
        let mut min = DVec3::splat(f64::INFINITY);
        let mut max = DVec3::splat(f64::NEG_INFINITY);
        for s in &self.surfaces {
            let (a, b) = s.shape.bbox();
            min = min.min(a);
            max = max.max(b);
        }
        for l in self.explicit_lights() {
            if let LightKind::Point { position, .. } | LightKind::Spot { position, .. } = l.kind {
                min = min.min(position);
                max = max.max(position);
            }
        }
        (min.x <= max.x).then_some((min, max))
    }

    /// Total surface area, m^2.
    pub fn total_area(&self) -> f64 {
        self.surfaces.iter().map(|s| s.shape.area()).sum()
    }
}

/// Loads a scene from a `.mgf` or `.json` file.
///
/// # Errors
/// [`LoadError`] naming the file (and the line, for MGF) of the first fatal problem.
pub fn load_path(path: &Path) -> Result<Loaded, LoadError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("mgf") | Some("inc") => Ok(mgf::read_file(path, &mgf::MgfOptions::default())?),
        Some("json") => Ok(json::read_file(path)?),
        _ => Err(LoadError::UnknownFormat(path.display().to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(material: u32) -> Surface {
        Surface {
            name: "sq".into(),
            material,
            shape: Shape::Polygon(Polygon {
                vertices: vec![DVec3::ZERO, DVec3::X, DVec3::X + DVec3::Y, DVec3::Y],
                holes: vec![],
                normals: None,
            }),
        }
    }

    #[test]
    fn repeated_material_names_are_made_unique_and_required_unique() {
        let m = |name: &str| Material {
            name: name.into(),
            ..Material::default()
        };
        let mut list = vec![m("a"), m("a"), m("a#2"), m("a")];
        make_material_names_unique(&mut list);
        let names: Vec<_> = list.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(names, ["a", "a#3", "a#2", "a#4"]);
        let e = Scene::new(vec![m("x"), m("x")], vec![], vec![], vec![]).unwrap_err();
        assert!(e.to_string().contains("duplicate material name 'x'"), "{e}");
    }

    #[test]
    fn emitting_surfaces_become_uniquely_named_area_lights() {
        let lamp = Material {
            name: "lamp".into(),
            emission: Rgb::ONE,
            two_sided: false,
            ..Material::default()
        };
        let s = Scene::new(vec![lamp], vec![square(0), square(0)], vec![], vec![]).unwrap();
        assert_eq!(s.lights.len(), 2);
        assert_eq!(s.lights[0].name, "sq");
        assert_eq!(s.lights[1].name, "sq#2");
        // One-sided, area 1, radiance 1: pi watts per channel.
        assert!((s.light_power(0).x - std::f64::consts::PI).abs() < 1e-12);
        let e = Scene::new(vec![Material::default()], vec![square(3)], vec![], vec![]).unwrap_err();
        assert!(e.to_string().contains("material index 3"), "{e}");
    }
}
