//! Watertight ray/triangle intersection (Woop, Benthin & Wald 2013, "Watertight
//! Ray/Triangle Intersection", JCGT 2(1)), f32 with an exact f64 fallback on edges.
//!
//! The ray is mapped to +z by a permutation and a shear that depend on the ray only, so
//! every vertex is transformed identically for all triangles that share it. The three 2D
//! edge functions of a shared edge are then exact negatives of each other in the two
//! triangles, and a ray can never slip between them. When an edge function rounds to
//! exactly zero it is recomputed in f64, where the products of f32 inputs are exact and the
//! difference rounds once, so its sign is the exact sign of the f32 data.
//!
//! Two-sided: no back-face culling. Hits are accepted for `t` in `[tmin, tmax)`.

use glam::{Vec3, Vec4, Vec4Swizzles};

use crate::geom::ray::Ray;

/// A ray-triangle hit: ray parameter and barycentric weights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriangleHit {
    /// Ray parameter: the hit point is `o + t d` (in units of `|d|`).
    pub t: f32,
    /// Barycentric weights of `v1` and `v2`; `v0` gets `1 - bary[0] - bary[1]`. Each in `[0, 1]`.
    pub bary: [f32; 2],
}

/// A ray prepared for many watertight triangle tests (the per-ray permutation and shear).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WatertightRay {
    o: Vec3,
    /// Rows of the per-ray permutation-and-shear: a vertex `p` (relative to `o`) maps to
    /// `(mx . p, my . p, mz . p)`. Each row has one or two non-zero entries (`mx = e_kx -
    /// sx e_kz`, `my = e_ky - sy e_kz`, `mz = sz e_kz`), so the dot products round exactly
    /// as Woop et al.'s `p[kx] - sx p[kz]` (the zero term adds an exact 0, and finite
    /// inputs give no `0 * inf`), without the per-vertex indexing by kx, ky, kz that made
    /// the test 3 to 4 times slower.
    mx: Vec3,
    my: Vec3,
    mz: Vec3,
    /// Smallest accepted ray parameter (inclusive).
    pub tmin: f32,
    /// Largest ray parameter (exclusive).
    pub tmax: f32,
}

impl WatertightRay {
    /// Prepares `o + t d`, `t` in `[tmin, tmax)`. `None` if the ray is not valid
    /// ([`Ray::is_valid`]: non-finite `o`/`d`, zero `d`, NaN bounds or `tmin > tmax`).
    pub fn new(o: Vec3, d: Vec3, tmin: f32, tmax: f32) -> Option<WatertightRay> {
        if !Ray::new(o, d, tmin, tmax).is_valid() {
            return None;
        }
        let a = d.abs();
        // kz: the dominant axis of d, so |d[kz]| > 0 (d is non-zero) and the shear
        // factors below are in [-1, 1].
        let kz = if a.x > a.y {
            if a.x > a.z { 0 } else { 2 }
        } else if a.y > a.z {
            1
        } else {
            2
        };
        let (mut kx, mut ky) = ((kz + 1) % 3, (kz + 2) % 3);
        // Swapping keeps the winding (the sign of the edge functions) independent of d's sign.
        if d.to_array()[kz] < 0.0 {
            std::mem::swap(&mut kx, &mut ky);
        }
        // Guard: d[kz] != 0 (dominant component of a non-zero vector).
        let da = d.to_array();
        let sz = 1.0 / da[kz];
        let (sx, sy) = (da[kx] * sz, da[ky] * sz);
        // Plain arrays: glam's IndexMut on Vec3 is a match per store.
        let (mut mx, mut my, mut mz) = ([0.0f32; 3], [0.0f32; 3], [0.0f32; 3]);
        mx[kx] = 1.0;
        mx[kz] = -sx;
        my[ky] = 1.0;
        my[kz] = -sy;
        mz[kz] = sz;
        Some(WatertightRay {
            o,
            mx: Vec3::from_array(mx),
            my: Vec3::from_array(my),
            mz: Vec3::from_array(mz),
            tmin,
            tmax,
        })
    }

    /// Prepares `ray`; `None` if `!ray.is_valid()`.
    pub fn from_ray(ray: &Ray) -> Option<WatertightRay> {
        WatertightRay::new(ray.o, ray.d, ray.tmin, ray.tmax)
    }

    /// Intersects the triangle `tri` with this ray on `[self.tmin, self.tmax)`.
    /// `None` on a miss, for a degenerate triangle seen with zero projected area, and for
    /// non-finite vertices. Never NaN.
    #[inline]
    pub fn intersect(&self, tri: &[Vec3; 3]) -> Option<TriangleHit> {
        self.intersect_before(tri, self.tmax)
    }

    /// Like [`WatertightRay::intersect`] but with `tmax` replaced (exclusive), as the
    /// closest-hit traversal shrinks it.
    #[inline]
    pub fn intersect_before(&self, tri: &[Vec3; 3], tmax: f32) -> Option<TriangleHit> {
        // Vertices relative to the origin, then permuted and sheared so that the ray is the
        // +z axis (see the fields).
        let a = tri[0] - self.o;
        let b = tri[1] - self.o;
        let c = tri[2] - self.o;
        let (ax, ay, az) = (self.mx.dot(a), self.my.dot(a), self.mz.dot(a));
        let (bx, by, bz) = (self.mx.dot(b), self.my.dot(b), self.mz.dot(b));
        let (cx, cy, cz) = (self.mx.dot(c), self.my.dot(c), self.mz.dot(c));
        // Edge functions: u for edge bc (weight of v0), v for ca (v1), w for ab (v2).
        let u = cx * by - cy * bx;
        let v = ax * cy - ay * cx;
        let w = bx * ay - by * ax;
        // Inside iff all three have one sign (NaN compares false everywhere and is caught
        // by the finiteness test of det below). Non-short-circuit `|` and `&`: one
        // well-predicted branch instead of up to six random ones (a ray misses most of the
        // triangles it is tested against, at random edges).
        let mixed = ((u < 0.0) | (v < 0.0) | (w < 0.0)) & ((u > 0.0) | (v > 0.0) | (w > 0.0));
        let any_zero = (u == 0.0) | (v == 0.0) | (w == 0.0);
        if mixed | any_zero {
            if any_zero {
                return self.finish_f64([ax, ay, bx, by, cx, cy], [az, bz, cz], tmax);
            }
            return None;
        }
        self.finish_f32(u, v, w, [az, bz, cz], tmax)
    }

    /// The rest of the f32 test once the edge functions `u`, `v`, `w` share a sign.
    #[inline(always)]
    fn finish_f32(&self, u: f32, v: f32, w: f32, z: [f32; 3], tmax: f32) -> Option<TriangleHit> {
        let [az, bz, cz] = z;
        let det = u + v + w;
        // Guard for the divisions: det is non-zero and finite (all terms share a sign, so
        // det == 0 only for a zero projected area).
        if det == 0.0 || !det.is_finite() {
            return None;
        }
        let t = (u * az + v * bz + w * cz) / det;
        if !(t >= self.tmin && t < tmax && t.is_finite()) {
            return None;
        }
        let inv = 1.0 / det;
        Some(TriangleHit {
            t,
            bary: [(v * inv).clamp(0.0, 1.0), (w * inv).clamp(0.0, 1.0)],
        })
    }

    /// The rest of the test in f64, for when an f32 edge function is exactly zero.
    #[cold]
    #[inline(never)]
    fn finish_f64(&self, xy: [f32; 6], z: [f32; 3], tmax: f32) -> Option<TriangleHit> {
        let [ax, ay, bx, by, cx, cy] = xy.map(f64::from);
        let [az, bz, cz] = z.map(f64::from);
        // Products of two f32 values are exact in f64; each difference rounds once, so the
        // signs are exact.
        let u = cx * by - cy * bx;
        let v = ax * cy - ay * cx;
        let w = bx * ay - by * ax;
        if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
            return None;
        }
        let det = u + v + w;
        // Guard for the divisions, as in the f32 path.
        if det == 0.0 || !det.is_finite() {
            return None;
        }
        let t = ((u * az + v * bz + w * cz) / det) as f32;
        if !(t >= self.tmin && t < tmax && t.is_finite()) {
            return None;
        }
        Some(TriangleHit {
            t,
            bary: [
                ((v / det) as f32).clamp(0.0, 1.0),
                ((w / det) as f32).clamp(0.0, 1.0),
            ],
        })
    }
}

/// A triangle laid out for [`PackedRay::intersect_before`]: per axis, the coordinates of
/// `v0`, `v1`, `v2` in lanes 0 to 2 (lane 3 repeats `v0`; it never decides anything).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PackedTriangle {
    x: Vec4,
    y: Vec4,
    z: Vec4,
}

impl PackedTriangle {
    /// Packs `tri`.
    pub fn new(tri: &[Vec3; 3]) -> PackedTriangle {
        let [a, b, c] = *tri;
        PackedTriangle {
            x: Vec4::new(a.x, b.x, c.x, a.x),
            y: Vec4::new(a.y, b.y, c.y, a.y),
            z: Vec4::new(a.z, b.z, c.z, a.z),
        }
    }
}

/// A [`WatertightRay`] with its origin and shear rows splatted over four lanes, so that
/// the three vertices of a [`PackedTriangle`] are transformed and their edge functions
/// formed together: one lane per vertex, the same operations in the same order as the
/// scalar test, so every value rounds to the same bits and the answer is the scalar
/// test's, hit for hit (tested against it). The scalar test was about 145 instructions a
/// triangle, 2.7 tests a photon ray in the Cornell box.
#[derive(Clone, Copy, Debug)]
pub struct PackedRay {
    ray: WatertightRay,
    o: [Vec4; 3],
    mx: [Vec4; 3],
    my: [Vec4; 3],
    mz: [Vec4; 3],
}

impl PackedRay {
    /// Splats `ray`.
    #[inline(always)]
    pub fn new(ray: &WatertightRay) -> PackedRay {
        let splat = |v: Vec3| [Vec4::splat(v.x), Vec4::splat(v.y), Vec4::splat(v.z)];
        PackedRay {
            ray: *ray,
            o: splat(ray.o),
            mx: splat(ray.mx),
            my: splat(ray.my),
            mz: splat(ray.mz),
        }
    }

    /// [`WatertightRay::intersect_before`] of the packed triangle `tri`.
    #[inline(always)]
    pub fn intersect_before(&self, tri: &PackedTriangle, tmax: f32) -> Option<TriangleHit> {
        // Vertices relative to the origin, lane k for vertex k.
        let p = [tri.x - self.o[0], tri.y - self.o[1], tri.z - self.o[2]];
        // (m . p) as glam's scalar dot rounds it: (m.x p.x + m.y p.y) + m.z p.z.
        let dot = |m: &[Vec4; 3]| m[0] * p[0] + m[1] * p[1] + m[2] * p[2];
        let (xs, ys, zs) = (dot(&self.mx), dot(&self.my), dot(&self.mz));
        // Lanes (u, v, w): u = cx by - cy bx, v = ax cy - ay cx, w = bx ay - by ax.
        let e = xs.zxyw() * ys.yzxw() - ys.zxyw() * xs.yzxw();
        let zero = Vec4::ZERO;
        let neg = e.cmplt(zero).bitmask() & 7;
        let pos = e.cmpgt(zero).bitmask() & 7;
        let any_zero = e.cmpeq(zero).bitmask() & 7 != 0;
        if (neg != 0 && pos != 0) || any_zero {
            if any_zero {
                let (x, y) = (xs.to_array(), ys.to_array());
                let z = zs.to_array();
                return self.ray.finish_f64(
                    [x[0], y[0], x[1], y[1], x[2], y[2]],
                    [z[0], z[1], z[2]],
                    tmax,
                );
            }
            return None;
        }
        let [u, v, w, _] = e.to_array();
        let [az, bz, cz, _] = zs.to_array();
        self.ray.finish_f32(u, v, w, [az, bz, cz], tmax)
    }
}

/// One-shot watertight test of `ray` against triangle `tri`; `None` on a miss or an
/// invalid ray. Prefer [`WatertightRay`] when testing one ray against many triangles.
pub fn intersect_triangle(ray: &Ray, tri: &[Vec3; 3]) -> Option<TriangleHit> {
    WatertightRay::from_ray(ray)?.intersect(tri)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::rng::Rng;
    use proptest::prelude::*;

    fn rng_vec(r: &mut Rng, s: f32) -> Vec3 {
        Vec3::new(r.next_f32() - 0.5, r.next_f32() - 0.5, r.next_f32() - 0.5) * (2.0 * s)
    }

    #[test]
    fn hit_reports_t_and_barycentrics() {
        let tri = [
            Vec3::new(0.0, 0.0, 5.0),
            Vec3::new(4.0, 0.0, 5.0),
            Vec3::new(0.0, 4.0, 5.0),
        ];
        let h = intersect_triangle(
            &Ray::new(Vec3::new(1.0, 1.0, 0.0), Vec3::Z, 0.0, f32::INFINITY),
            &tri,
        )
        .unwrap();
        assert_eq!(h.t, 5.0);
        assert_eq!(h.bary, [0.25, 0.25]);
        // Back side, non-unit direction: t in units of |d|.
        let h = intersect_triangle(
            &Ray::new(Vec3::new(1.0, 2.0, 9.0), -2.0 * Vec3::Z, 0.0, 10.0),
            &tri,
        )
        .unwrap();
        assert_eq!(h.t, 2.0);
        assert_eq!(h.bary, [0.25, 0.5]);
    }

    #[test]
    fn misses_outside_and_respects_t_range() {
        let tri = [Vec3::ZERO, Vec3::X, Vec3::Y];
        let down = |x, y| Ray::new(Vec3::new(x, y, 1.0), -Vec3::Z, 0.0, f32::INFINITY);
        for (x, y) in [
            (-0.01, 0.5),
            (0.5, -0.01),
            (0.51, 0.5),
            (2.0, 2.0),
            (-1.0, -1.0),
        ] {
            assert!(
                intersect_triangle(&down(x, y), &tri).is_none(),
                "({x}, {y})"
            );
        }
        assert!(intersect_triangle(&down(0.2, 0.2), &tri).is_some());
        // The hit is at t = 1: inside [tmin, tmax) only.
        let o = Vec3::new(0.2, 0.2, 1.0);
        for (tmin, tmax, hit) in [
            (0.0, 1.0, false),
            (0.0, 1.000_001, true),
            (1.0, 2.0, true),
            (1.000_001, 2.0, false),
            (-5.0, 0.5, false),
        ] {
            let r = Ray::new(o, -Vec3::Z, tmin, tmax);
            assert_eq!(
                intersect_triangle(&r, &tri).is_some(),
                hit,
                "[{tmin}, {tmax})"
            );
        }
        // Behind the origin.
        assert!(intersect_triangle(&Ray::new(o, Vec3::Z, 0.0, f32::INFINITY), &tri).is_none());
        // A negative tmin reaches behind.
        assert_eq!(
            intersect_triangle(&Ray::new(o, Vec3::Z, -2.0, 0.0), &tri)
                .unwrap()
                .t,
            -1.0
        );
    }

    /// A fan of `n` triangles around the centre `c` of a polygon on the plane z = 0.
    fn fan(c: Vec3, n: usize, radius: f32) -> (Vec<[Vec3; 3]>, Vec<Vec3>) {
        let rim: Vec<Vec3> = (0..n)
            .map(|i| {
                let a = std::f32::consts::TAU * i as f32 / n as f32;
                c + Vec3::new(a.cos(), a.sin(), 0.0) * radius
            })
            .collect();
        let tris = (0..n).map(|i| [c, rim[i], rim[(i + 1) % n]]).collect();
        (tris, rim)
    }

    #[test]
    fn shared_edges_and_vertices_of_a_fan_are_never_missed() {
        let mut r = Rng::new(77, 0, 0);
        let mut rays = 0;
        for (c, radius) in [
            (Vec3::new(0.3, -0.2, 0.0), 1.0),
            (Vec3::new(1234.5, -987.25, 0.0), 17.0),
        ] {
            let (tris, rim) = fan(c, 7, radius);
            // Targets exactly on shared edges (f32 points of the segment c..rim[i], which
            // round off the segment by up to an ULP: either side is fine, but not neither),
            // the vertices themselves and the centre.
            let mut targets = vec![c];
            targets.extend(&rim);
            for &q in &rim {
                for k in 1..200 {
                    targets.push(c.lerp(q, k as f32 / 200.0));
                }
            }
            for &p in &targets {
                for _ in 0..40 {
                    // Origins above and below, from steep to grazing.
                    let mut o = rng_vec(&mut r, 3.0 * radius);
                    o.z =
                        (r.next_f32() - 0.5) * radius * if r.next_f32() < 0.3 { 0.01 } else { 2.0 };
                    if o.z == 0.0 {
                        continue;
                    }
                    let o = p + o;
                    let d = p - o;
                    let wr = WatertightRay::new(o, d, 0.0, f32::INFINITY).unwrap();
                    let hits = tris.iter().filter(|t| wr.intersect(t).is_some()).count();
                    let on_rim = rim.contains(&p);
                    // A rim vertex sits on the polygon's boundary: only there may the ray exit.
                    assert!(
                        hits >= 1 || on_rim,
                        "ray {o} -> {p} slipped through the fan"
                    );
                    rays += 1;
                }
            }
        }
        assert!(rays > 50_000);
    }

    #[test]
    fn two_triangles_sharing_an_edge_are_watertight_for_random_rays() {
        // Every ray through the diagonal of a planar convex quad hits one of its two
        // triangles. (A non-planar quad may fold over in projection near its silhouette,
        // where a miss is correct.)
        let plane = |x: f32, y: f32| Vec3::new(x, y, 0.3 + 0.1 * x - 0.2 * y);
        let q = [
            plane(-1.1, -0.9),
            plane(1.2, -1.0),
            plane(0.9, 1.1),
            plane(-1.0, 1.0),
        ];
        let t0 = [q[0], q[1], q[2]];
        let t1 = [q[0], q[2], q[3]];
        let mut r = Rng::new(78, 0, 0);
        for _ in 0..200_000 {
            // Aim exactly at points of the shared diagonal q0..q2.
            let p = q[0].lerp(q[2], r.next_f32());
            let o = p + rng_vec(&mut r, 4.0);
            let wr = WatertightRay::new(o, p - o, 0.0, f32::INFINITY).unwrap();
            assert!(
                wr.intersect(&t0).is_some() || wr.intersect(&t1).is_some(),
                "{o} -> {p}"
            );
        }
    }

    #[test]
    fn the_packed_test_gives_the_scalar_answer_bit_for_bit() {
        // Random triangles and rays, rays aimed exactly at vertices and edges (edge
        // functions of zero: the f64 fallback), degenerate and extreme triangles, and the
        // tmax argument: the four-lane test must agree with the scalar one exactly.
        let mut r = Rng::new(80, 0, 0);
        let mut tris: Vec<[Vec3; 3]> = (0..400)
            .map(|_| {
                let c = rng_vec(&mut r, 3.0);
                [0, 1, 2].map(|_| c + rng_vec(&mut r, 1.0))
            })
            .collect();
        let (a, b) = (Vec3::new(0.1, 0.2, 0.3), Vec3::new(1.0, -0.5, 0.7));
        tris.extend([[a, a, a], [a, a, b], [a, b, -a]]);
        tris.push([Vec3::splat(1e30), Vec3::new(-1e30, 0.0, 1.0), Vec3::Z]);
        tris.push([Vec3::splat(f32::MAX), Vec3::ZERO, Vec3::Y]);
        let (mut hits, mut aimed) = (0, 0);
        for k in 0..40_000 {
            let tri = tris[k % tris.len()];
            let o = rng_vec(&mut r, 6.0);
            let target = match k % 4 {
                0 => tri[k % 3],
                1 => tri[k % 3].lerp(tri[(k + 1) % 3], r.next_f32()),
                _ => rng_vec(&mut r, 4.0),
            };
            let d = if k % 7 == 0 {
                -(target - o)
            } else {
                target - o
            };
            let Some(wr) = WatertightRay::new(o, d, 0.0, f32::INFINITY) else {
                continue;
            };
            let packed = PackedRay::new(&wr);
            let pt = PackedTriangle::new(&tri);
            for tmax in [f32::INFINITY, 1.0, 0.5] {
                let s = wr.intersect_before(&tri, tmax);
                assert_eq!(packed.intersect_before(&pt, tmax), s, "{tri:?} {o} {d}");
                hits += usize::from(s.is_some());
            }
            aimed += usize::from(k % 4 < 2);
        }
        assert!(
            hits > 5_000 && aimed > 10_000,
            "{hits} hits, {aimed} aimed at an edge"
        );
    }

    #[test]
    fn degenerate_triangles_never_hit() {
        let mut r = Rng::new(79, 0, 0);
        let a = Vec3::new(0.1, 0.2, 0.3);
        let b = Vec3::new(1.0, -0.5, 0.7);
        for _ in 0..100_000 {
            let o = rng_vec(&mut r, 5.0);
            let p = a.lerp(b, r.next_f32());
            let wr = WatertightRay::new(o, p - o, -f32::MAX, f32::INFINITY).unwrap();
            for tri in [[a, a, a], [a, a, b], [a, b, a], [b, a, a]] {
                assert!(wr.intersect(&tri).is_none(), "{tri:?} hit by {o} -> {p}");
            }
        }
    }

    #[test]
    fn invalid_rays_and_triangles_miss_without_nan() {
        let tri = [Vec3::ZERO, Vec3::X, Vec3::Y];
        assert!(WatertightRay::new(Vec3::NAN, Vec3::Z, 0.0, 1.0).is_none());
        assert!(WatertightRay::new(Vec3::ZERO, Vec3::ZERO, 0.0, 1.0).is_none());
        let wr =
            WatertightRay::new(Vec3::new(0.2, 0.2, 1.0), -Vec3::Z, 0.0, f32::INFINITY).unwrap();
        for bad in [
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MAX,
            -f32::MAX,
        ] {
            for k in 0..3 {
                let mut t = tri;
                t[k].x = bad;
                t[(k + 1) % 3].y = bad;
                if let Some(h) = wr.intersect(&t) {
                    assert!(
                        h.t.is_finite() && h.bary.iter().all(|b| b.is_finite()),
                        "{t:?}: {h:?}"
                    );
                }
            }
        }
    }

    proptest! {
        #[test]
        fn never_nan_on_arbitrary_input(
            o in prop::array::uniform3(prop::num::f32::ANY),
            d in prop::array::uniform3(prop::num::f32::ANY),
            v in prop::array::uniform9(prop::num::f32::ANY),
            tmin in prop::num::f32::ANY,
            tmax in prop::num::f32::ANY,
        ) {
            let tri = [Vec3::new(v[0], v[1], v[2]), Vec3::new(v[3], v[4], v[5]), Vec3::new(v[6], v[7], v[8])];
            let ray = Ray::new(Vec3::from_array(o), Vec3::from_array(d), tmin, tmax);
            if let Some(h) = intersect_triangle(&ray, &tri) {
                prop_assert!(h.t.is_finite() && h.t >= tmin && h.t < tmax);
                prop_assert!(h.bary.iter().all(|b| (0.0..=1.0).contains(b)));
            }
        }

        #[test]
        fn hit_point_lies_on_the_triangle(
            v in prop::array::uniform9(-10f32..10.0),
            o in prop::array::uniform3(-10f32..10.0),
            b in prop::array::uniform2(0f32..1.0),
        ) {
            let tri = [Vec3::new(v[0], v[1], v[2]), Vec3::new(v[3], v[4], v[5]), Vec3::new(v[6], v[7], v[8])];
            let (b1, b2) = if b[0] + b[1] > 1.0 { (1.0 - b[0], 1.0 - b[1]) } else { (b[0], b[1]) };
            let p = tri[0] + (tri[1] - tri[0]) * b1 + (tri[2] - tri[0]) * b2;
            let o = Vec3::from_array(o);
            let area = (tri[1] - tri[0]).cross(tri[2] - tri[0]).length();
            let d = p - o;
            // Skip nearly edge-on views and slivers, where the hit is ill-conditioned.
            prop_assume!(area > 1e-2 && d.length() > 1e-2);
            let n = (tri[1] - tri[0]).cross(tri[2] - tri[0]) / area;
            prop_assume!(n.dot(d.normalize()).abs() > 1e-2);
            let h = intersect_triangle(&Ray::new(o, d, 0.0, f32::INFINITY), &tri);
            if let Some(h) = h {
                prop_assert!((h.t - 1.0).abs() < 1e-3, "t = {}", h.t);
                let q = tri[0] + (tri[1] - tri[0]) * h.bary[0] + (tri[2] - tri[0]) * h.bary[1];
                prop_assert!((q - p).length() < 1e-3 * (1.0 + p.length()), "{q} vs {p}");
            } else {
                // Only a point that rounded off the triangle's boundary may miss.
                prop_assert!(b1 < 1e-4 || b2 < 1e-4 || b1 + b2 > 1.0 - 1e-4, "missed {b1} {b2}");
            }
        }
    }
}
