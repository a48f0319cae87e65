//! A triangle BVH: a binary tree from obvhs' PLOC builder, traversed by
//! [`bvh4::Bvh4`], with the watertight intersector of [`crate::geom::intersect`] for
//! the triangles.
//!
//! What makes the node test conservative:
//! - **Padded boxes.** Each triangle's box grows by 1.5 to 2.5 times `p = 2^-18 D + 2^-24` m
//!   on every side, where `D` is the largest absolute vertex coordinate. That covers the
//!   rounding of the f32 slab test for ray origins within a few `D` of the world origin (a
//!   hit point is never culled), at no measurable traversal cost. The box is also shifted by
//!   a deterministic amount below `p / 2` per triangle: coincident triangles otherwise tie in
//!   PLOC's merge cost and build a chain as deep as the number of copies, which overflowed
//!   the thread stack in the build (and obvhs' own 32-entry traversal stack, which silently
//!   dropped unrelated nodes; [`bvh4`]'s stack spills to the heap instead).
//! - **Its own traversal ray.** Zero and near-zero direction components get an inverse of
//!   `2^40` (relative to the largest component) instead of infinity, so no `0 * inf` NaN
//!   reaches the slab test; `-0.0` gets `+2^40` like `+0.0`, and the slab test takes its
//!   near and far planes from the inverse's sign, so the two always agree. (`obvhs::ray::Ray::new` took the
//!   octant from `d < 0` but the inverse from the sign bit, and a `-0.0` component made
//!   every slab interval empty.)
//! - **A scaled traversal parameter.** The traversal runs with `t` multiplied by
//!   `2^floor(log2 max|d_i|)`, so the inverse direction has the range above whatever the
//!   length of `d`; the factor is a power of two, so the intersector's `t` and the
//!   traversal's agree bit for bit.
//!
//! With these, rays aimed exactly at the vertices and edges of a closed mesh do not escape
//! (`rays_at_vertices_and_edges_never_escape_a_closed_mesh`). Limits: triangles and ray
//! origins beyond [`MAX_COORDINATE`] (1e18 m) are ignored, and the padding argument holds
//! for ray origins within a few `D` of the world origin.

mod bvh4;

use glam::{DVec3, Vec3, Vec3A};
use obvhs::{BvhBuildParams, aabb::Aabb};

use bvh4::{Bvh4, TraversalRay};

use crate::geom::intersect::{PackedRay, PackedTriangle, TriangleHit, WatertightRay};
use crate::geom::rng::Rng;

/// The closest intersection of a ray with a [`TriangleBvh`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriHit {
    /// Index of the triangle in the slice given to [`TriangleBvh::new`].
    pub triangle: u32,
    /// The caller's tag of that triangle (e.g. a surface id).
    pub tag: u32,
    /// Ray parameter of the hit, in units of `|d|`; in `[max(tmin, 0), tmax)`.
    pub t: f32,
    /// Barycentric weights of `v1` and `v2`; `v0` gets `1 - bary[0] - bary[1]`.
    pub bary: [f32; 2],
    /// Unit geometric normal `normalize((v1 - v0) x (v2 - v0))` (computed in f64): points to
    /// the front side for counter-clockwise winding seen from the front.
    pub ng: Vec3,
    /// True when the ray arrives on the front side: `dot(d, ng) < 0`.
    pub front: bool,
}

/// A static set of triangles with one `u32` tag each, for closest-hit and any-hit queries.
///
/// Built once (in parallel on the global rayon pool), then `Send + Sync` and read-only.
/// Triangles with zero area (their f64 normal is zero) or a coordinate that is not finite
/// or beyond [`MAX_COORDINATE`] are kept for indexing but never hit. Memory: 105 bytes per
/// triangle (its vertices twice, once packed for the four-lane test) plus the four-wide
/// nodes, 128 bytes each.
#[derive(Clone, Debug)]
pub struct TriangleBvh {
    /// `None` when no triangle can be hit.
    bvh: Option<Bvh4>,
    /// Triangles in leaf order (`bvh.primitive_indices` applied once), packed for the
    /// four-lane test.
    leaf_tris: Vec<PackedTriangle>,
    /// Caller index of each leaf slot.
    leaf_index: Vec<u32>,
    /// Triangles in caller order.
    tris: Vec<[Vec3; 3]>,
    /// Tags in caller order.
    tags: Vec<u32>,
    /// Whether each caller triangle can be hit (finite and non-degenerate).
    traceable: Vec<bool>,
    /// Unit geometric normal of each caller triangle (zero for untraceable ones), computed
    /// once: recomputing it per hit cost 5% of photon tracing.
    normals: Vec<Vec3>,
}

/// Unnormalised geometric normal `(v1 - v0) x (v2 - v0)` in f64 (the differences and
/// products of f32 inputs lose almost nothing there).
fn normal_f64(v: &[Vec3; 3]) -> DVec3 {
    let [a, b, c] = v.map(|p| p.as_dvec3());
    (b - a).cross(c - a)
}

/// Largest absolute coordinate (m) of a traceable triangle or a ray origin. Beyond about
/// 1.8e19 m obvhs' build overflows box areas to infinity (and then panics), and the
/// scaled slab test of [`Query`] needs coordinates times 2^56 to stay finite.
pub const MAX_COORDINATE: f32 = 1e18;

/// The unit geometric normal, or `None` for a degenerate triangle or one with a coordinate
/// that is not finite or exceeds [`MAX_COORDINATE`].
fn unit_normal(v: &[Vec3; 3]) -> Option<Vec3> {
    if !v
        .iter()
        .all(|p| p.is_finite() && p.abs().max_element() <= MAX_COORDINATE)
    {
        return None;
    }
    // try_normalize rejects zero and non-finite lengths (guard for the division).
    normal_f64(v).try_normalize().map(|n| n.as_vec3())
}

/// Largest inverse direction component used by the traversal (relative to max|d_i| = 1).
const MAX_INV_DIR_LOG2: i32 = 40;
/// Directions whose largest component lies outside `[2^-60, 2^60]` are rejected.
const DIR_EXPONENT_LIMIT: i32 = 60;

/// `2^k` as f32 for `k` in the normal range.
fn pow2(k: i32) -> f32 {
    f32::from_bits(((k + 127) as u32) << 23)
}

/// A prepared query: the exact intersector ray plus the traversal ray, whose parameter is
/// `f` times ours: `f = 2^e` with `2^e <= max|d_i| < 2^(e + 1)` (see the module
/// documentation).
struct Query {
    wr: WatertightRay,
    ray: TraversalRay,
    f: f32,
}

impl Query {
    /// `None` for an invalid ray (see [`crate::geom::ray::Ray::is_valid`]), an origin with a
    /// coordinate beyond [`MAX_COORDINATE`], or a direction whose largest component is
    /// outside `[2^-60, 2^60]`.
    fn new(o: Vec3, d: Vec3, tmin: f32, tmax: f32) -> Option<Query> {
        // Hits behind the origin are never reported.
        let tmin = tmin.max(0.0);
        let wr = WatertightRay::new(o, d, tmin, tmax)?;
        if o.abs().max_element() > MAX_COORDINATE {
            return None;
        }
        let m = d.abs().max_element();
        // m is finite and > 0 here; its binary exponent (m normal, as m >= 2^-60).
        if !(m >= pow2(-DIR_EXPONENT_LIMIT) && m < pow2(DIR_EXPONENT_LIMIT)) {
            return None;
        }
        let e = ((m.to_bits() >> 23) as i32) - 127;
        // Our t times f is the traversal's t: d_s = d 2^-e has its largest component in
        // [1, 2), and the traversal's inverse direction is 1 / d_s = f / d. f is a power of
        // two, so t * f is exact.
        let f = pow2(e);
        // Guard: no division result from a (near-)zero component is used: where
        // |d_s| < 2^-40 the inverse is capped at 2^40 with the sign of `d_s < 0` (so -0.0
        // gets +2^40, like +0.0).
        let ds = Vec3A::from(d) * pow2(-e);
        let cap = pow2(MAX_INV_DIR_LOG2);
        let capped = Vec3A::select(ds.cmplt(Vec3A::ZERO), Vec3A::splat(-cap), Vec3A::splat(cap));
        let inv = Vec3A::select(
            ds.abs().cmplt(Vec3A::splat(1.0 / cap)),
            capped,
            Vec3A::ONE / ds,
        );
        let ray = TraversalRay {
            origin: Vec3A::from(o),
            inv_direction: inv,
            tmin: tmin * f,
            tmax: tmax * f,
        };
        Some(Query { wr, ray, f })
    }
}

impl TriangleBvh {
    /// Builds the BVH over `tris` (f32 world-space vertices, m; the winding defines the
    /// front side, see [`TriHit::ng`]) with one caller tag per triangle.
    ///
    /// Uses obvhs' `medium_build()` preset with leaves of at most two triangles. Empty
    /// input is fine: every query misses.
    ///
    /// # Panics
    /// If `tags.len() != tris.len()`, or if there are more than `u32::MAX` triangles.
    pub fn new(tris: &[[Vec3; 3]], tags: &[u32]) -> TriangleBvh {
        assert_eq!(
            tris.len(),
            tags.len(),
            "TriangleBvh::new: one tag per triangle"
        );
        assert!(
            u32::try_from(tris.len()).is_ok(),
            "TriangleBvh::new: more than u32::MAX triangles"
        );
        let normals: Vec<Option<Vec3>> = tris.iter().map(unit_normal).collect();
        let traceable: Vec<bool> = normals.iter().map(Option::is_some).collect();
        let normals: Vec<Vec3> = normals
            .into_iter()
            .map(|n| n.unwrap_or(Vec3::ZERO))
            .collect();
        let live: Vec<u32> = (0..tris.len() as u32)
            .filter(|&i| traceable[i as usize])
            .collect();

        // Padded boxes (see the module documentation).
        let extent = live
            .iter()
            .flat_map(|&i| tris[i as usize])
            .fold(0.0f32, |m, p| m.max(p.abs().max_element()));
        let pad = extent * pow2(-18) + pow2(-24);
        let boxes: Vec<Aabb> = live
            .iter()
            .map(|&i| {
                let [a, b, c] = tris[i as usize].map(Vec3A::from);
                // Shift each box by a different amount below pad/2 (deterministic in i), so
                // that coincident triangles do not tie in PLOC's merge cost: exact ties build
                // a chain as deep as the number of copies (see coincident test).
                let mut r = Rng::new(0x5eed_b0c5, 0, u64::from(i));
                let s = Vec3A::new(r.next_f32(), r.next_f32(), r.next_f32()) * pad
                    - Vec3A::splat(0.5 * pad);
                Aabb::new(
                    a.min(b).min(c) - Vec3A::splat(2.0 * pad) + s,
                    a.max(b).max(c) + Vec3A::splat(2.0 * pad) + s,
                )
            })
            .collect();

        let (bvh, leaf_tris, leaf_index) = if boxes.is_empty() {
            (None, Vec::new(), Vec::new())
        } else {
            // Leaves of at most two triangles: of 1, 2, 4 and 8, two gave the fastest
            // random rays in the Cornell box and the Graz office (examples A/B, 2026-12-13).
            let params = BvhBuildParams {
                max_prims_per_leaf: 2,
                ..BvhBuildParams::medium_build()
            };
            let bvh = Bvh4::build(&boxes, params);
            let leaf_index: Vec<u32> = bvh
                .primitive_indices
                .iter()
                .map(|&k| live[k as usize])
                .collect();
            let leaf_tris = leaf_index
                .iter()
                .map(|&i| PackedTriangle::new(&tris[i as usize]))
                .collect();
            (Some(bvh), leaf_tris, leaf_index)
        };
        TriangleBvh {
            bvh,
            leaf_tris,
            leaf_index,
            tris: tris.to_vec(),
            tags: tags.to_vec(),
            traceable,
            normals,
        }
    }

    /// Number of triangles given to [`TriangleBvh::new`] (including untraceable ones).
    pub fn triangle_count(&self) -> usize {
        self.tris.len()
    }

    /// Triangle `i` in the caller's order, exactly as given.
    ///
    /// # Panics
    /// If `i >= self.triangle_count()`.
    pub fn triangle(&self, i: usize) -> [Vec3; 3] {
        self.tris[i]
    }

    /// Whether triangle `i` can be hit (finite and non-degenerate), and then its unit
    /// geometric normal (as [`TriHit::ng`] reports it).
    ///
    /// # Panics
    /// If `i >= self.triangle_count()`.
    pub fn traceable_normal(&self, i: usize) -> Option<Vec3> {
        self.traceable[i].then_some(self.normals[i])
    }

    /// Tag of triangle `i` in the caller's order.
    ///
    /// # Panics
    /// If `i >= self.triangle_count()`.
    pub fn tag(&self, i: usize) -> u32 {
        self.tags[i]
    }

    /// The hit point of `hit` (m), interpolated from its barycentrics in f64 and rounded
    /// once: within about an ULP of the triangle's plane, the input that
    /// [`crate::geom::ray::offset_ray_origin`] expects (better than `o + t d`).
    ///
    /// # Panics
    /// If `hit.triangle` is not a triangle index of this BVH.
    #[inline]
    pub fn hit_point(&self, hit: &TriHit) -> Vec3 {
        // Converted one by one: `[T; 3]::map` was left as a call in the tracer's loop.
        let [a, b, c] = self.tris[hit.triangle as usize];
        let (a, b, c) = (a.as_dvec3(), b.as_dvec3(), c.as_dvec3());
        let (b1, b2) = (f64::from(hit.bary[0]), f64::from(hit.bary[1]));
        (a + (b - a) * b1 + (c - a) * b2).as_vec3()
    }

    fn make_hit(&self, i: u32, h: TriangleHit, d: Vec3) -> TriHit {
        // Traceable triangles have a unit normal; ZERO cannot occur.
        let ng = self.normals[i as usize];
        TriHit {
            triangle: i,
            tag: self.tags[i as usize],
            t: h.t,
            bary: h.bary,
            ng,
            front: d.dot(ng) < 0.0,
        }
    }

    /// Closest hit of the ray `o + t d` with `t` in `[max(tmin, 0), tmax)`, or `None`.
    ///
    /// `o` in metres; `d` any non-zero length (t is in units of `|d|`). Watertight: a ray
    /// through a shared edge or vertex of a closed mesh hits one of its triangles. When
    /// two triangles are hit at exactly the same `t`, either may be reported.
    ///
    /// Misses (never panics) for invalid input: non-finite `o`, `d`, `tmin`, NaN `tmax`,
    /// zero `d`, `tmin > tmax`, an origin coordinate beyond [`MAX_COORDINATE`], or a
    /// direction whose largest component is outside `[2^-60, 2^60]`.
    pub fn closest_hit(&self, o: Vec3, d: Vec3, tmin: f32, tmax: f32) -> Option<TriHit> {
        self.closest_hit_leaving(o, d, tmin, tmax, u32::MAX)
    }

    /// [`TriangleBvh::closest_hit`] for a ray that leaves triangle `from` (a caller index;
    /// `u32::MAX` for none): `o` offset off `from`'s plane to the side `d` points to, as
    /// [`crate::geom::ray::offset_ray_origin`] places it. `from` is not tested: such a ray
    /// cannot meet the plane of `from` again (it starts on one side and moves away from it
    /// or parallel to it), and the offset is what makes its test fail, yet its line crosses
    /// `from` behind the origin, so all three edge tests pass before `t` rejects it. That
    /// was one of the 2 to 3 triangle tests of a photon's ray.
    // Never inlined: the tracer's loop and the bench's ceiling then run this same machine
    // code for every query, so that the trace-to-ceiling ratio compares the work around
    // the query and nothing else.
    #[inline(never)]
    pub fn closest_hit_leaving(
        &self,
        o: Vec3,
        d: Vec3,
        tmin: f32,
        tmax: f32,
        from: u32,
    ) -> Option<TriHit> {
        let bvh = self.bvh.as_ref()?;
        let q = Query::new(o, d, tmin, tmax)?;
        let pr = PackedRay::new(&q.wr);
        let mut best: Option<(u32, TriangleHit)> = None;
        let mut t_best = q.wr.tmax;
        bvh.traverse(&q.ray, |first, count, tmax| {
            for slot in first as usize..(first + count) as usize {
                if self.leaf_index[slot] == from {
                    continue;
                }
                if let Some(h) = pr.intersect_before(&self.leaf_tris[slot], t_best) {
                    t_best = h.t;
                    best = Some((self.leaf_index[slot], h));
                    // Exact (power-of-two scale): the traversal's tmax is exactly ours.
                    *tmax = h.t * q.f;
                }
            }
        });
        best.map(|(i, h)| self.make_hit(i, h, d))
    }

    /// True if the ray `o + t d` hits any triangle with `t` in `[max(tmin, 0), tmax)`
    /// (occlusion / shadow query; stops at the first hit, `ray_traverse_miss`).
    ///
    /// Same conventions and invalid-input behaviour (returns `false`) as
    /// [`TriangleBvh::closest_hit`].
    pub fn any_hit(&self, o: Vec3, d: Vec3, tmin: f32, tmax: f32) -> bool {
        let Some(bvh) = self.bvh.as_ref() else {
            return false;
        };
        let Some(q) = Query::new(o, d, tmin, tmax) else {
            return false;
        };
        let pr = PackedRay::new(&q.wr);
        let mut hit = false;
        bvh.traverse(&q.ray, |first, count, tmax| {
            let tris = &self.leaf_tris[first as usize..(first + count) as usize];
            if tris
                .iter()
                .any(|t| pr.intersect_before(t, q.wr.tmax).is_some())
            {
                hit = true;
                // Below tmin: ends the traversal.
                *tmax = f32::NEG_INFINITY;
            }
        });
        hit
    }

    /// [`TriangleBvh::closest_hit`] by a linear scan over all triangles in caller order with
    /// the same intersector (the test oracle; O(n) per ray). On exact ties the lowest index wins.
    pub fn closest_hit_brute_force(
        &self,
        o: Vec3,
        d: Vec3,
        tmin: f32,
        tmax: f32,
    ) -> Option<TriHit> {
        let q = Query::new(o, d, tmin, tmax)?;
        let mut best: Option<(u32, TriangleHit)> = None;
        let mut t_best = q.wr.tmax;
        for (i, tri) in self.tris.iter().enumerate() {
            if !self.traceable[i] {
                continue;
            }
            if let Some(h) = q.wr.intersect_before(tri, t_best) {
                t_best = h.t;
                best = Some((i as u32, h));
            }
        }
        best.map(|(i, h)| self.make_hit(i, h, d))
    }

    /// [`TriangleBvh::any_hit`] by a linear scan over all triangles (the test oracle).
    pub fn any_hit_brute_force(&self, o: Vec3, d: Vec3, tmin: f32, tmax: f32) -> bool {
        let Some(q) = Query::new(o, d, tmin, tmax) else {
            return false;
        };
        self.tris
            .iter()
            .zip(&self.traceable)
            .any(|(tri, &ok)| ok && q.wr.intersect(tri).is_some())
    }
}

#[cfg(test)]
mod tests;
