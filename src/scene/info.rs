//! The summary `photonstore info` prints: counts, lights and their power, area, bounds.

use std::collections::BTreeMap;

use serde::Serialize;

use super::surface::DEFAULT_SEGMENTS;
use super::{Loaded, Rgb};

/// One light in the summary.
#[derive(Debug, Clone, Serialize)]
pub struct LightInfo {
    /// The light's unique name.
    pub name: String,
    /// `area`, `point` or `spot`.
    pub kind: &'static str,
    /// Emitted power, W per RGB channel.
    pub power: Rgb,
}

/// The summary of a loaded scene.
#[derive(Debug, Clone, Serialize)]
pub struct SceneInfo {
    /// Number of surfaces.
    pub surfaces: usize,
    /// Surfaces per shape kind (`polygon`, `sphere`, ...).
    pub surfaces_by_kind: BTreeMap<&'static str, usize>,
    /// Surfaces per material class.
    pub surfaces_by_class: BTreeMap<&'static str, usize>,
    /// Triangles of the ray-casting triangulation.
    pub triangles: usize,
    /// Number of distinct materials.
    pub materials: usize,
    /// Materials per class (`emitter`, `diffuse`, `glossy`, `mirror`, `dielectric`, `black`).
    pub materials_by_class: BTreeMap<&'static str, usize>,
    /// Every light with its power.
    pub lights: Vec<LightInfo>,
    /// Sum of all light powers, W per channel.
    pub total_power: Rgb,
    /// Total surface area, m^2 (closed forms for curved primitives).
    pub total_area: f64,
    /// Axis-aligned bounds `[[x,y,z],[x,y,z]]`, metres; `null` for an empty scene.
    pub bbox: Option<[[f64; 3]; 2]>,
    /// Named cameras.
    pub cameras: Vec<String>,
    /// The reader's warnings, each `file:line: message`.
    pub warnings: Vec<String>,
}

/// Summarises a loaded scene.
pub fn summarise(loaded: &Loaded) -> SceneInfo {
    let scene = &loaded.scene;
    let mut surfaces_by_kind = BTreeMap::new();
    let mut surfaces_by_class = BTreeMap::new();
    let mut triangles = 0;
    for (i, s) in scene.surfaces.iter().enumerate() {
        *surfaces_by_kind.entry(s.shape.kind()).or_insert(0) += 1;
        *surfaces_by_class
            .entry(scene.material_of(i).class().as_str())
            .or_insert(0) += 1;
        triangles += s.shape.tessellate(DEFAULT_SEGMENTS).len();
    }
    let mut materials_by_class = BTreeMap::new();
    for m in &scene.materials {
        *materials_by_class.entry(m.class().as_str()).or_insert(0) += 1;
    }
    let lights: Vec<LightInfo> = scene
        .lights
        .iter()
        .enumerate()
        .map(|(i, l)| LightInfo {
            name: l.name.clone(),
            kind: match l.kind {
                super::LightKind::Area { .. } => "area",
                super::LightKind::Point { .. } => "point",
                super::LightKind::Spot { .. } => "spot",
            },
            power: scene.light_power(i),
        })
        .collect();
    SceneInfo {
        surfaces: scene.surfaces.len(),
        surfaces_by_kind,
        surfaces_by_class,
        triangles,
        materials: scene.materials.len(),
        materials_by_class,
        total_power: lights.iter().map(|l| l.power).sum(),
        lights,
        total_area: scene.total_area(),
        bbox: scene.bbox().map(|(a, b)| [a.to_array(), b.to_array()]),
        cameras: scene.cameras.iter().map(|c| c.name.clone()).collect(),
        warnings: loaded.warnings.iter().map(ToString::to_string).collect(),
    }
}
