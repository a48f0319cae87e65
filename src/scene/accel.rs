//! Ray casting against a scene: every surface triangulated into one BVH, hits mapped back to
//! (surface, u, v, exact normal, side).

use glam::{DVec2, DVec3};
use rayon::prelude::*;

use super::Scene;
use super::surface::{ChartFrame, DEFAULT_SEGMENTS};
use crate::geom::bvh::TriangleBvh;

/// A ray's hit on a surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceHit {
    /// Index of the surface hit.
    pub surface: u32,
    /// Chart coordinates of the hit, metres (see [`super::surface`]).
    pub uv: DVec2,
    /// Ray parameter of the hit (distance for a unit direction), metres.
    pub t: f64,
    /// Hit point, metres (on the triangulation).
    pub point: DVec3,
    /// Unit normal of the exact surface on its front side.
    pub normal: DVec3,
    /// Unit geometric normal of the triangle hit, on the front side (for ray offsets).
    pub triangle_normal: DVec3,
    /// `true` when the ray arrived from the front side (against `normal`).
    pub front: bool,
    /// Index of the triangle hit in the triangulation.
    pub triangle: u32,
}

/// The scene's ray-casting structure.
pub struct SceneAccel {
    bvh: TriangleBvh,
    /// Triangles of surface i are `first[i]..first[i + 1]` in the BVH's input order.
    first: Vec<usize>,
    segments: u32,
    /// Per surface: its chart frame, computed once.
    frames: Vec<ChartFrame>,
}

impl SceneAccel {
    /// Triangulates every surface (`segments` per full circle for curved ones; see
    /// [`DEFAULT_SEGMENTS`]) and builds the BVH, in parallel over surfaces.
    pub fn build(scene: &Scene, segments: u32) -> SceneAccel {
        let per_surface: Vec<Vec<[DVec3; 3]>> = scene
            .surfaces
            .par_iter()
            .map(|s| s.shape.tessellate(segments))
            .collect();
        let count: usize = per_surface.iter().map(Vec::len).sum();
        let mut tris = Vec::with_capacity(count);
        let mut tags = Vec::with_capacity(count);
        let mut first = Vec::with_capacity(per_surface.len() + 1);
        for (i, list) in per_surface.iter().enumerate() {
            first.push(tris.len());
            for t in list {
                tris.push(t.map(|p| p.as_vec3()));
                tags.push(i as u32);
            }
        }
        first.push(tris.len());
        SceneAccel {
            bvh: TriangleBvh::new(&tris, &tags),
            first,
            segments,
            frames: scene.surfaces.iter().map(|s| s.shape.frame()).collect(),
        }
    }

    /// [`SceneAccel::build`] with [`DEFAULT_SEGMENTS`].
    pub fn new(scene: &Scene) -> SceneAccel {
        SceneAccel::build(scene, DEFAULT_SEGMENTS)
    }

    /// Number of triangles in the BVH.
    pub fn triangle_count(&self) -> usize {
        self.bvh.triangle_count()
    }

    /// Segments per full circle the curved surfaces were triangulated with.
    pub fn segments(&self) -> u32 {
        self.segments
    }

    /// The chart frame of `surface` (cached [`super::Shape::frame`]).
    pub fn frame(&self, surface: usize) -> &ChartFrame {
        &self.frames[surface]
    }

    /// Indices (into [`TriangleBvh::triangle`]) of the triangles of `surface`.
    pub fn surface_triangles(&self, surface: usize) -> std::ops::Range<usize> {
        self.first[surface]..self.first[surface + 1]
    }

    /// The underlying triangle BVH.
    pub fn bvh(&self) -> &TriangleBvh {
        &self.bvh
    }

    /// The nearest hit along `o + t d` for `t` in `(tmin, tmax)`, or `None`. `scene` must be
    /// the scene the structure was built from. Non-finite input gives `None`.
    pub fn closest_hit(
        &self,
        scene: &Scene,
        o: DVec3,
        d: DVec3,
        tmin: f64,
        tmax: f64,
    ) -> Option<SurfaceHit> {
        let h = self.bvh.closest_hit(
            o.as_vec3(),
            d.as_vec3(),
            tmin as f32,
            tmax.min(f32::MAX as f64) as f32,
        )?;
        Some(self.resolve(scene, d, h))
    }

    /// Brute-force closest hit (every triangle tested): the oracle for tests.
    pub fn closest_hit_brute_force(
        &self,
        scene: &Scene,
        o: DVec3,
        d: DVec3,
        tmin: f64,
        tmax: f64,
    ) -> Option<SurfaceHit> {
        let h = self.bvh.closest_hit_brute_force(
            o.as_vec3(),
            d.as_vec3(),
            tmin as f32,
            tmax.min(f32::MAX as f64) as f32,
        )?;
        Some(self.resolve(scene, d, h))
    }

    /// `true` when anything lies on `o + t d` for `t` in `(tmin, tmax)` (shadow rays).
    pub fn occluded(&self, o: DVec3, d: DVec3, tmin: f64, tmax: f64) -> bool {
        self.bvh.any_hit(
            o.as_vec3(),
            d.as_vec3(),
            tmin as f32,
            tmax.min(f32::MAX as f64) as f32,
        )
    }

    fn resolve(&self, scene: &Scene, d: DVec3, h: crate::geom::bvh::TriHit) -> SurfaceHit {
        let tri = self.bvh.triangle(h.triangle as usize).map(|p| p.as_dvec3());
        let (b1, b2) = (h.bary[0] as f64, h.bary[1] as f64);
        // Barycentric interpolation in f64 is more precise than o + t d far from the origin.
        let point = tri[0] * (1.0 - b1 - b2) + tri[1] * b1 + tri[2] * b2;
        let shape = &scene.surfaces[h.tag as usize].shape;
        let frame = &self.frames[h.tag as usize];
        let uv = shape.uv_of_in(frame, point);
        let normal = shape.normal_at_in(frame, uv);
        SurfaceHit {
            surface: h.tag,
            uv,
            t: h.t as f64,
            point,
            normal,
            triangle_normal: h.ng.as_dvec3(),
            front: d.dot(normal) < 0.0,
            triangle: h.triangle,
        }
    }
}
