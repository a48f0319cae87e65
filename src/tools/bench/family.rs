//! Scenes and cameras the benchmark generates in code: the surface-scaling families (the same
//! scene with more surfaces) and a camera for scenes that carry none.
//!
//! Two families, because they measure different things: subdividing every quad into n x n
//! coplanar pieces multiplies the surfaces the tracer and the BVH see, but reconstruction
//! groups coplanar pieces of one material back into one chart, so its work hardly changes;
//! replicating the whole scene k times multiplies the charts too (each copy its own room
//! with its own light), which is what "more surfaces" costs a radiosity method.

use std::path::Path;

use glam::DVec3;

use crate::scene::surface::{Polygon, Shape, Surface};
use crate::scene::{Camera, Scene, SceneError};

/// The standard Cornell box camera (the Mitsuba reference's: eye (278, 273, -800), looking
/// along +z, vertical field of view 39.3 degrees), at `width` x `height`.
pub fn cornell_camera(width: u32, height: u32) -> Camera {
    Camera {
        eye: DVec3::new(278.0, 273.0, -800.0),
        look: DVec3::new(278.0, 273.0, 0.0),
        up: DVec3::Y,
        fov_deg: 39.307_648_116_106_62,
        width,
        height,
    }
}

/// A camera inside a room-like scene: the up axis is the bounding box's shortest (a room's
/// height), the eye sits near one upper corner (0.4 of the half-extents in from the middle,
/// 0.2 above it) and looks at the opposite lower corner region, 60 degrees vertical field of
/// view. `None` for an empty scene.
pub fn room_camera(scene: &Scene, width: u32, height: u32) -> Option<Camera> {
    let (lo, hi) = scene.bbox()?;
    let ext = hi - lo;
    let centre = 0.5 * (lo + hi);
    let up_axis = if ext.x <= ext.y && ext.x <= ext.z {
        0
    } else if ext.y <= ext.z {
        1
    } else {
        2
    };
    let mut up = DVec3::ZERO;
    up[up_axis] = 1.0;
    let horizontal = ext - up * ext;
    Some(Camera {
        eye: centre + 0.4 * horizontal + 0.2 * up * ext,
        look: centre - 0.4 * horizontal - 0.15 * up * ext,
        up,
        fov_deg: 60.0,
        width,
        height,
    })
}

/// The camera the benchmark renders `scene` (read from `path`) with: the scene's first
/// camera; else the Cornell camera for files named like the Cornell box; else
/// [`room_camera`].
pub fn camera_for(path: &Path, scene: &Scene, width: u32, height: u32) -> Option<Camera> {
    if let Some(c) = scene.cameras.first() {
        return Some(Camera {
            width,
            height,
            ..c.camera.clone()
        });
    }
    let name = path.file_name()?.to_string_lossy().to_lowercase();
    if name.contains("cornell") {
        return Some(cornell_camera(width, height));
    }
    room_camera(scene, width, height)
}

/// `scene` with every non-emitting quad (four vertices, no holes) cut into `n` x `n`
/// coplanar quads by bilinear subdivision (orientation and shading normals kept). Emitters
/// stay whole so that the lights, and so the photons' paths, stay the same.
///
/// # Errors
/// [`SceneError`] if a piece fails validation (it cannot for a valid planar quad).
pub fn subdivided(scene: &Scene, n: usize) -> Result<Scene, SceneError> {
    let n = n.max(1);
    let mut surfaces = Vec::new();
    for s in &scene.surfaces {
        let quad = match &s.shape {
            Shape::Polygon(p)
                if p.vertices.len() == 4
                    && p.holes.is_empty()
                    && !scene.materials[s.material as usize].is_emitter() =>
            {
                p
            }
            _ => {
                surfaces.push(s.clone());
                continue;
            }
        };
        let v = &quad.vertices;
        let at = |a: f64, b: f64| -> DVec3 {
            (1.0 - a) * (1.0 - b) * v[0]
                + a * (1.0 - b) * v[1]
                + a * b * v[2]
                + (1.0 - a) * b * v[3]
        };
        let nat = |a: f64, b: f64| -> Option<DVec3> {
            quad.normals.as_ref().map(|nm| {
                ((1.0 - a) * (1.0 - b) * nm[0]
                    + a * (1.0 - b) * nm[1]
                    + a * b * nm[2]
                    + (1.0 - a) * b * nm[3])
                    .normalize_or(nm[0])
            })
        };
        let step = 1.0 / n as f64;
        for j in 0..n {
            for i in 0..n {
                let (a0, a1) = (i as f64 * step, (i + 1) as f64 * step);
                let (b0, b1) = (j as f64 * step, (j + 1) as f64 * step);
                let corners = [(a0, b0), (a1, b0), (a1, b1), (a0, b1)];
                let normals = corners
                    .iter()
                    .map(|&(a, b)| nat(a, b))
                    .collect::<Option<Vec<_>>>();
                surfaces.push(Surface {
                    name: format!("{}/{i}_{j}", s.name),
                    material: s.material,
                    shape: Shape::Polygon(Polygon {
                        vertices: corners.iter().map(|&(a, b)| at(a, b)).collect(),
                        holes: Vec::new(),
                        normals,
                    }),
                });
            }
        }
    }
    rebuild(scene, surfaces)
}

/// `k` copies of `scene` (k rounded up to a square number m x m) laid out on a grid over the
/// two longer axes of its bounding box, a quarter of the box apart: each copy a room with its
/// own lights, so surfaces, charts and lights all grow k-fold. The first copy stays in
/// place, so the scene's camera still sees it.
///
/// # Errors
/// [`SceneError`] if the copies fail validation (they cannot: translation keeps validity).
pub fn replicated(scene: &Scene, k: usize) -> Result<Scene, SceneError> {
    let m = (k.max(1) as f64).sqrt().ceil() as usize;
    let Some((lo, hi)) = scene.bbox() else {
        return rebuild(scene, scene.surfaces.clone());
    };
    let ext = hi - lo;
    let up_axis = if ext.x <= ext.y && ext.x <= ext.z {
        0
    } else if ext.y <= ext.z {
        1
    } else {
        2
    };
    let (a, b) = match up_axis {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    };
    let mut surfaces = Vec::with_capacity(scene.surfaces.len() * m * m);
    for c in 0..m * m {
        let mut t = DVec3::ZERO;
        t[a] = (c % m) as f64 * 1.25 * ext[a];
        t[b] = (c / m) as f64 * 1.25 * ext[b];
        for s in &scene.surfaces {
            surfaces.push(Surface {
                name: if c == 0 {
                    s.name.clone()
                } else {
                    format!("copy{c}/{}", s.name)
                },
                material: s.material,
                shape: translated(&s.shape, t),
            });
        }
    }
    rebuild(scene, surfaces)
}

fn rebuild(scene: &Scene, surfaces: Vec<Surface>) -> Result<Scene, SceneError> {
    Scene::new(
        scene.materials.clone(),
        surfaces,
        scene.explicit_lights().cloned().collect(),
        scene.cameras.clone(),
    )
}

fn translated(shape: &Shape, t: DVec3) -> Shape {
    let mut s = shape.clone();
    match &mut s {
        Shape::Polygon(p) => {
            for v in p.vertices.iter_mut().chain(p.holes.iter_mut().flatten()) {
                *v += t;
            }
        }
        Shape::Sphere { center, .. } | Shape::Ring { center, .. } | Shape::Torus { center, .. } => {
            *center += t
        }
        Shape::Cylinder { base, top, .. } | Shape::Cone { base, top, .. } => {
            *base += t;
            *top += t;
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::Material;

    fn square_room() -> Scene {
        let wall = Material {
            name: "wall".into(),
            rd: DVec3::splat(0.5),
            ..Material::default()
        };
        let lamp = Material {
            name: "lamp".into(),
            emission: DVec3::ONE,
            ..Material::default()
        };
        let quad = |y: f64, flip: bool, m: u32, name: &str| {
            let mut v = vec![
                DVec3::new(0.0, y, 0.0),
                DVec3::new(0.0, y, 1.0),
                DVec3::new(1.0, y, 1.0),
                DVec3::new(1.0, y, 0.0),
            ];
            if flip {
                v.reverse();
            }
            Surface {
                name: name.into(),
                material: m,
                shape: Shape::Polygon(Polygon {
                    vertices: v,
                    holes: Vec::new(),
                    normals: None,
                }),
            }
        };
        Scene::new(
            vec![wall, lamp],
            vec![quad(0.0, false, 0, "floor"), quad(0.5, true, 1, "light")],
            vec![],
            vec![],
        )
        .unwrap()
    }

    #[test]
    fn subdivision_keeps_area_and_orientation_and_leaves_emitters_whole() {
        let s = square_room();
        let d = subdivided(&s, 4).unwrap();
        assert_eq!(d.surfaces.len(), 16 + 1);
        assert_eq!(d.lights.len(), 1);
        assert!((d.total_area() - s.total_area()).abs() < 1e-9);
        let n0 = s.surfaces[0].shape.frame();
        for piece in d.surfaces.iter().filter(|x| x.material == 0) {
            let n = piece.shape.frame();
            assert!(n.z.dot(n0.z) > 0.999);
        }
    }

    #[test]
    fn replication_multiplies_surfaces_and_lights() {
        let s = square_room();
        let r = replicated(&s, 4).unwrap();
        assert_eq!(r.surfaces.len(), 8);
        assert_eq!(r.lights.len(), 4);
        assert!((r.total_area() - 4.0 * s.total_area()).abs() < 1e-9);
        assert_eq!(r.surfaces[0], s.surfaces[0]);
    }

    #[test]
    fn room_camera_is_inside_the_box_and_valid() {
        let s = square_room();
        let c = room_camera(&s, 64, 64).unwrap();
        c.validate().unwrap();
        let (lo, hi) = s.bbox().unwrap();
        assert!(c.eye.cmpge(lo).all() && c.eye.cmple(hi).all());
    }
}
