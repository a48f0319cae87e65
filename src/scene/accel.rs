//! Ray casting against a scene: every surface triangulated into one BVH, hits mapped back to
//! (surface, u, v, exact normal, side).
//!
//! The BVH holds f32 coordinates *relative to the centre of the scene's bounding box*
//! ([`SceneAccel::origin`], f64), and every query, hit point and ray offset is converted at
//! this boundary. A scene placed far from the world origin (a site 1e5 m from its survey
//! datum) then has the f32 precision of its own size, not of its distance: stored at world
//! f32 coordinates, a vertex at 1e5 m rounds to 7.8 mm and the self-intersection offset of
//! [`offset_ray_origin`] (up to 256 ULPs) grows to 2 m, which let rays start outside a 1 m
//! box (stability case `geometry_1e5_metres_from_the_origin`).

use glam::{DVec2, DVec3, Vec3};
use rayon::prelude::*;

use super::Scene;
use super::surface::{ChartFrame, DEFAULT_SEGMENTS};
use crate::geom::bvh::TriangleBvh;
use crate::geom::ray::offset_ray_origin;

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
    /// Unit normal of the exact surface on its front side (the side test's normal).
    pub normal: DVec3,
    /// Unit normal for shading on the front side: the polygon's vertex normals
    /// interpolated (MGF-NOTES.md section 4: they replace the plane normal for shading),
    /// else `normal`.
    pub shading_normal: DVec3,
    /// Unit geometric normal of the triangle hit, on the front side (for ray offsets).
    pub triangle_normal: DVec3,
    /// `true` when the ray arrived from the front side (against `normal`).
    pub front: bool,
    /// Index of the triangle hit in the triangulation.
    pub triangle: u32,
}

/// A ray's hit as the photon tracer needs it: what [`SurfaceHit`] holds, with the hit point
/// in the BVH's local f32 coordinates (where the next ray starts) and no world point,
/// exact normal or distance, which the tracer does not read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceHit {
    /// Index of the surface hit.
    pub surface: u32,
    /// Index of the triangle hit in the triangulation.
    pub triangle: u32,
    /// Chart coordinates of the hit, metres.
    pub uv: DVec2,
    /// `true` when the ray arrived from the front side (against the exact normal).
    pub front: bool,
    /// Hit point relative to [`SceneAccel::origin`] (see [`TriangleBvh::hit_point`]).
    pub local_point: Vec3,
    /// Unit geometric normal of the triangle hit, on the front side (for ray offsets).
    pub triangle_normal: Vec3,
}

/// Per triangle of `per_surface` (the tessellation, surface by surface): the index of its
/// vertex normals in the second list, or `u32::MAX` where its polygon has none (both empty
/// when no polygon has normals). A polygon's triangles are made of its own vertices (the
/// triangulation adds none), so each corner's normal is the one of the vertex at that
/// position.
///
/// Orientation, the rule against leaks: a polygon whose given normals point, on the whole,
/// behind its face (their sum against the face's normal) is taken as giving them for the
/// back and has them all negated; a single normal that still points behind the face is
/// kept, and where the interpolated normal falls behind the face the face's own normal
/// shades ([`SceneAccel::shading_normal_at`]).
fn vertex_normals(
    scene: &Scene,
    per_surface: &[Vec<[DVec3; 3]>],
    frames: &[ChartFrame],
) -> (Vec<u32>, Vec<[DVec3; 3]>) {
    let any = scene
        .surfaces
        .iter()
        .any(|s| matches!(&s.shape, super::Shape::Polygon(p) if p.normals.is_some()));
    if !any {
        return (Vec::new(), Vec::new());
    }
    let mut index = Vec::new();
    let mut normals = Vec::new();
    for (i, tris) in per_surface.iter().enumerate() {
        let poly = match &scene.surfaces[i].shape {
            super::Shape::Polygon(p) => p.normals.as_ref().map(|n| (p, n)),
            _ => None,
        };
        let Some((p, given)) = poly else {
            index.extend(std::iter::repeat_n(u32::MAX, tris.len()));
            continue;
        };
        let z = frames[i].z;
        let sign = if given.iter().sum::<DVec3>().dot(z) < 0.0 {
            -1.0
        } else {
            1.0
        };
        // Position -> vertex index, first occurrence (a seam repeats positions): a map, so
        // that a large polygon costs O(n), not O(n^2).
        let mut at = std::collections::HashMap::new();
        for (k, v) in p.contours().flatten().enumerate() {
            at.entry(v.to_array().map(f64::to_bits)).or_insert(k);
        }
        for t in tris {
            let corner = |v: DVec3| -> DVec3 {
                let n = at
                    .get(&v.to_array().map(f64::to_bits))
                    .and_then(|&k| given.get(k).copied());
                // Guard: a corner without a normal (cannot happen for the triangulation's
                // own vertices) takes the face's.
                n.map_or(z, |n| sign * n)
            };
            index.push(normals.len() as u32);
            normals.push(t.map(corner));
        }
    }
    (index, normals)
}

/// The scene's ray-casting structure.
pub struct SceneAccel {
    /// Triangles relative to `origin`, in f32.
    bvh: TriangleBvh,
    /// World position (m) of the BVH's coordinate origin: the centre of the bounding box of
    /// the finite triangle vertices (zero when there are none).
    origin: DVec3,
    /// Triangles of surface i are `first[i]..first[i + 1]` in the BVH's input order.
    first: Vec<usize>,
    segments: u32,
    /// Per surface: its chart frame, computed once.
    frames: Vec<ChartFrame>,
    /// Per triangle of a polygon: the chart coordinates of its three vertices (`None` for
    /// curved surfaces). A polygon's chart is affine in the plane, so a hit's (u, v) is
    /// its barycentric mix of these: no hit point to project, no shape to dispatch on
    /// (the general path was 7% of a photon trace).
    planar_uv: Vec<Option<[DVec2; 3]>>,
    /// Per triangle: its index in `shading_normals` when its polygon has vertex normals,
    /// else `u32::MAX`; empty when no surface has them.
    shading_index: Vec<u32>,
    /// The unit vertex normals of the triangles that have them, oriented to the front.
    shading_normals: Vec<[DVec3; 3]>,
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
        let (lo, hi) = per_surface
            .iter()
            .flatten()
            .flatten()
            .filter(|p| p.is_finite())
            .fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(*p), hi.max(*p))
            });
        let origin = if lo.x <= hi.x {
            0.5 * (lo + hi)
        } else {
            DVec3::ZERO
        };
        let mut tris = Vec::with_capacity(count);
        let mut tags = Vec::with_capacity(count);
        let mut first = Vec::with_capacity(per_surface.len() + 1);
        for (i, list) in per_surface.iter().enumerate() {
            first.push(tris.len());
            for t in list {
                tris.push(t.map(|p| (p - origin).as_vec3()));
                tags.push(i as u32);
            }
        }
        first.push(tris.len());
        let frames: Vec<ChartFrame> = scene.surfaces.iter().map(|s| s.shape.frame()).collect();
        let bvh = TriangleBvh::new(&tris, &tags);
        // The vertices as the BVH holds them (f32, relative to the origin), so that the
        // barycentric mix is the chart position of the same point the general path projects.
        let planar_uv = (0..tris.len())
            .map(|i| {
                let surface = tags[i] as usize;
                let shape = &scene.surfaces[surface].shape;
                matches!(shape, super::Shape::Polygon(_)).then(|| {
                    bvh.triangle(i)
                        .map(|p| shape.uv_of_in(&frames[surface], p.as_dvec3() + origin))
                })
            })
            .collect();
        let (shading_index, shading_normals) = vertex_normals(scene, &per_surface, &frames);
        SceneAccel {
            bvh,
            origin,
            first,
            segments,
            frames,
            planar_uv,
            shading_index,
            shading_normals,
        }
    }

    /// Whether any triangle has vertex normals.
    pub fn has_shading_normals(&self) -> bool {
        !self.shading_normals.is_empty()
    }

    /// Whether surface `surface`'s triangles have vertex normals.
    pub fn surface_has_shading_normals(&self, surface: usize) -> bool {
        !self.shading_index.is_empty()
            && self
                .surface_triangles(surface)
                .any(|t| self.shading_index[t] != u32::MAX)
    }

    /// The shading normal of triangle `triangle` at barycentric weights `(b1, b2)` of its
    /// second and third vertices, when its polygon has vertex normals: their barycentric
    /// mix, normalised, on the front side. `None` without vertex normals, or where the
    /// mix degenerates (zero, or not in front of the face; then the face's own normal
    /// shades).
    #[inline]
    pub fn shading_normal_at(&self, triangle: u32, b1: f64, b2: f64) -> Option<DVec3> {
        let &k = self.shading_index.get(triangle as usize)?;
        if k == u32::MAX {
            return None;
        }
        let [n0, n1, n2] = self.shading_normals[k as usize];
        let n = n0 * (1.0 - b1 - b2) + n1 * b1 + n2 * b2;
        let z = self.bvh.traceable_normal(triangle as usize)?.as_dvec3();
        // Guard: try_normalize refuses zero and non-finite mixes.
        let n = n.try_normalize()?;
        (n.dot(z) > 1e-6).then_some(n)
    }

    /// [`SceneAccel::shading_normal_at`] at chart point `uv` of a polygon's triangle (the
    /// photon tracer's hits carry `uv`, not barycentric weights).
    pub fn shading_normal_uv(&self, triangle: u32, uv: DVec2) -> Option<DVec3> {
        let &k = self.shading_index.get(triangle as usize)?;
        if k == u32::MAX {
            return None;
        }
        let [a, b, c] = self.planar_uv[triangle as usize]?;
        let (e1, e2, q) = (b - a, c - a, uv - a);
        let det = e1.perp_dot(e2);
        // Guard: a triangle with no chart area (dropped by the tessellation) has no weights.
        let has_area = det.abs() > 0.0;
        if !has_area {
            return None;
        }
        let b1 = q.perp_dot(e2) / det;
        let b2 = e1.perp_dot(q) / det;
        self.shading_normal_at(triangle, b1, b2)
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

    /// The underlying triangle BVH, in coordinates relative to [`SceneAccel::origin`]
    /// (convert points with [`SceneAccel::to_local`]).
    pub fn bvh(&self) -> &TriangleBvh {
        &self.bvh
    }

    /// World position (m) of the BVH's coordinate origin (see the module documentation).
    pub fn origin(&self) -> DVec3 {
        self.origin
    }

    /// `p` (world, m) in the BVH's f32 coordinates.
    pub fn to_local(&self, p: DVec3) -> Vec3 {
        (p - self.origin).as_vec3()
    }

    /// Triangle `i` of the triangulation (see [`SceneAccel::surface_triangles`]) in world
    /// coordinates, m.
    ///
    /// # Panics
    /// If `i >= self.triangle_count()`.
    pub fn triangle(&self, i: usize) -> [DVec3; 3] {
        self.bvh.triangle(i).map(|p| p.as_dvec3() + self.origin)
    }

    /// A ray origin moved off the hit point `p` (world, m; as [`SurfaceHit::point`]) of a
    /// triangle with normal `ng`, to the side of `dir`: [`offset_ray_origin`] applied in the
    /// BVH's coordinates, so the offset scales with the scene's size, not its distance from
    /// the world origin.
    pub fn offset_origin(&self, p: DVec3, ng: DVec3, dir: DVec3) -> DVec3 {
        offset_ray_origin(self.to_local(p), ng.as_vec3(), dir.as_vec3()).as_dvec3() + self.origin
    }

    /// [`SceneAccel::offset_origin`] off hit `h` (its point and triangle normal) toward `dir`.
    pub fn offset_from(&self, h: &SurfaceHit, dir: DVec3) -> DVec3 {
        self.offset_origin(h.point, h.triangle_normal, dir)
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
            self.to_local(o),
            d.as_vec3(),
            tmin as f32,
            tmax.min(f32::MAX as f64) as f32,
        )?;
        Some(self.resolve(scene, d, h))
    }

    /// [`SceneAccel::closest_hit`] on `(0, inf)` for a ray that leaves a hit on triangle
    /// `from` (its [`SurfaceHit::triangle`]; `u32::MAX` for none): `o` is
    /// [`SceneAccel::offset_from`] that hit toward `d`. `from` is not tested (see
    /// [`crate::geom::bvh::TriangleBvh::closest_hit_leaving`]).
    pub fn closest_hit_leaving(
        &self,
        scene: &Scene,
        o: DVec3,
        d: DVec3,
        from: u32,
    ) -> Option<SurfaceHit> {
        let h = self
            .bvh
            .closest_hit_leaving(self.to_local(o), d.as_vec3(), 0.0, f32::MAX, from)?;
        Some(self.resolve(scene, d, h))
    }

    /// [`SceneAccel::closest_hit_leaving`] for the photon tracer: the origin `o` in local
    /// coordinates (as [`TraceHit::local_point`] and [`SceneAccel::offset_local`] give it),
    /// the hit as a [`TraceHit`]. The same hit, surface, (u, v) and side, without the world
    /// round trip of the origin and the fields the tracer does not read.
    #[inline(always)]
    pub fn trace_hit_leaving(
        &self,
        scene: &Scene,
        o: Vec3,
        d: DVec3,
        from: u32,
    ) -> Option<TraceHit> {
        let h = self
            .bvh
            .closest_hit_leaving(o, d.as_vec3(), 0.0, f32::MAX, from)?;
        let i = h.triangle as usize;
        let (uv, normal) = match &self.planar_uv[i] {
            Some([a, b, c]) => {
                let (b1, b2) = (h.bary[0] as f64, h.bary[1] as f64);
                let uv = *a * (1.0 - b1 - b2) + *b * b1 + *c * b2;
                (uv, self.frames[h.tag as usize].z)
            }
            None => {
                let s = self.resolve(scene, d, h);
                (s.uv, s.normal)
            }
        };
        Some(TraceHit {
            surface: h.tag,
            triangle: h.triangle,
            uv,
            front: d.dot(normal) < 0.0,
            local_point: self.bvh.hit_point(&h),
            triangle_normal: h.ng,
        })
    }

    /// [`offset_ray_origin`] of a local point (as [`TraceHit::local_point`]) off a triangle
    /// with unit normal `ng` toward `dir`, staying in local coordinates. Not inlined on
    /// purpose: inlined into the tracer's loop, it made a 3e6-photon trace 3% slower
    /// (1.94 against 1.89 s of CPU, alternated runs), for 0.5% fewer instructions.
    pub fn offset_local(&self, p: Vec3, ng: Vec3, dir: DVec3) -> Vec3 {
        offset_ray_origin(p, ng, dir.as_vec3())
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
            self.to_local(o),
            d.as_vec3(),
            tmin as f32,
            tmax.min(f32::MAX as f64) as f32,
        )?;
        Some(self.resolve(scene, d, h))
    }

    /// `true` when anything lies on `o + t d` for `t` in `(tmin, tmax)` (shadow rays).
    pub fn occluded(&self, o: DVec3, d: DVec3, tmin: f64, tmax: f64) -> bool {
        self.bvh.any_hit(
            self.to_local(o),
            d.as_vec3(),
            tmin as f32,
            tmax.min(f32::MAX as f64) as f32,
        )
    }

    /// The hit of direction `d` on traceable triangle `triangle` at barycentric weights
    /// `bary` (of its second and third vertex) and ray parameter `t`, found by another
    /// visibility method than the BVH (the renderer's camera-ray bins): mapped back to
    /// (surface, u, v, exact normal, side) exactly as a BVH hit is. `None` for an
    /// untraceable triangle (the BVH never reports one either).
    ///
    /// # Panics
    /// If `triangle >= self.triangle_count()`.
    pub fn hit_on_triangle(
        &self,
        scene: &Scene,
        d: DVec3,
        triangle: u32,
        bary: [f32; 2],
        t: f32,
    ) -> Option<SurfaceHit> {
        let ng = self.bvh.traceable_normal(triangle as usize)?;
        let h = crate::geom::bvh::TriHit {
            triangle,
            tag: self.bvh.tag(triangle as usize),
            t,
            bary,
            ng,
            front: d.as_vec3().dot(ng) < 0.0,
        };
        Some(self.resolve(scene, d, h))
    }

    fn resolve(&self, scene: &Scene, d: DVec3, h: crate::geom::bvh::TriHit) -> SurfaceHit {
        let tri = self.bvh.triangle(h.triangle as usize).map(|p| p.as_dvec3());
        let (b1, b2) = (h.bary[0] as f64, h.bary[1] as f64);
        let b0 = 1.0 - b1 - b2;
        // Barycentric interpolation in f64 is more precise than o + t d far from the origin.
        let point = tri[0] * b0 + tri[1] * b1 + tri[2] * b2 + self.origin;
        let frame = &self.frames[h.tag as usize];
        let (uv, normal) = match &self.planar_uv[h.triangle as usize] {
            // A polygon: the chart is affine in the plane, its normal the frame's z.
            Some([a, b, c]) => (*a * b0 + *b * b1 + *c * b2, frame.z),
            None => {
                let shape = &scene.surfaces[h.tag as usize].shape;
                let uv = shape.uv_of_in(frame, point);
                (uv, shape.normal_at_in(frame, uv))
            }
        };
        let shading_normal = self.shading_normal_at(h.triangle, b1, b2).unwrap_or(normal);
        SurfaceHit {
            surface: h.tag,
            uv,
            t: h.t as f64,
            point,
            normal,
            shading_normal,
            triangle_normal: h.ng.as_dvec3(),
            front: d.dot(normal) < 0.0,
            triangle: h.triangle,
        }
    }
}
