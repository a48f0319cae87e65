//! Rays in f32 world space and robust spawning of secondary rays from hit points.

use glam::{Vec3, Vec3A};

/// A ray `o + t d` for `t` in the half-open interval `[tmin, tmax)`, f32 world space (metres).
///
/// `d` need not be unit length: `t` is measured in multiples of `|d|`. `tmax` may be
/// `f32::INFINITY`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    /// Origin (m).
    pub o: Vec3,
    /// Direction (any non-zero length).
    pub d: Vec3,
    /// Smallest accepted ray parameter (inclusive).
    pub tmin: f32,
    /// Largest ray parameter (exclusive); `f32::INFINITY` for an unbounded ray.
    pub tmax: f32,
}

impl Ray {
    /// Creates the ray `o + t d`, `t` in `[tmin, tmax)`. Never fails; see [`Ray::is_valid`].
    pub fn new(o: Vec3, d: Vec3, tmin: f32, tmax: f32) -> Ray {
        Ray { o, d, tmin, tmax }
    }

    /// Point at parameter `t` (m), computed as `o + t d` in f32.
    #[inline]
    pub fn at(&self, t: f32) -> Vec3 {
        self.o + self.d * t
    }

    /// True when the ray can be traced: `o` and `d` finite, `d` non-zero, `tmin` finite,
    /// `tmax` not NaN and `tmin <= tmax`. Queries on an invalid ray miss.
    #[inline]
    pub fn is_valid(&self) -> bool {
        self.o.is_finite()
            && self.d.is_finite()
            && self.d != Vec3::ZERO
            && self.tmin.is_finite()
            && !self.tmax.is_nan()
            && self.tmin <= self.tmax
    }

    /// The equivalent `obvhs` ray, or `None` if `!self.is_valid()` (obvhs asserts finite
    /// input in debug builds and misbehaves on NaN in release builds, so this check comes first).
    ///
    /// `-0.0` direction components become `+0.0`: obvhs takes the traversal octant from
    /// `d < 0` but the inverse direction from the sign bit, and a ray with a `-0.0`
    /// component (such as `-Vec3::Z`) then misses every box. For traversal with this crate's
    /// intersector use [`crate::geom::bvh::TriangleBvh`], which also handles obvhs' other limits.
    pub fn to_obvhs(&self) -> Option<obvhs::ray::Ray> {
        self.is_valid().then(|| {
            obvhs::ray::Ray::new(
                Vec3A::from(self.o),
                // -0.0 + 0.0 = +0.0.
                Vec3A::from(self.d) + Vec3A::ZERO,
                self.tmin,
                self.tmax,
            )
        })
    }
}

/// Below this magnitude (m) a coordinate is offset by a fixed distance instead of by ULPs
/// (Wächter & Binder's `origin()`, 1/32).
pub const OFFSET_ORIGIN: f32 = 1.0 / 32.0;
/// Fixed offset (m per unit normal component) for coordinates below [`OFFSET_ORIGIN`]
/// (Wächter & Binder's `float_scale()`, 1/65536).
pub const OFFSET_FLOAT_SCALE: f32 = 1.0 / 65536.0;
/// ULPs of offset per unit normal component for larger coordinates (Wächter & Binder's
/// `int_scale()`, 256).
pub const OFFSET_INT_SCALE: f32 = 256.0;

/// How far `|ng|^2` may be from 1 for [`offset_ray_origin`] to take `ng` as unit: 2^-20,
/// a few f32 roundings of a normalised vector, far below what would move the offset.
const UNIT_TOLERANCE: f32 = 1.0 / (1 << 20) as f32;

/// Moves the f32 hit point `p` off its surface so that a ray leaving it in direction `dir`
/// does not hit the same surface again.
///
/// The point is pushed along the geometric normal `ng`, flipped to the side of `dir`
/// (`+ng` when `dot(dir, ng) >= 0`, so also for `dir` exactly in the plane). Each
/// coordinate moves by `trunc(256 n_i)` units in the last place, so the offset grows with
/// the magnitude of the coordinate like the rounding error of the hit point does;
/// coordinates below 1/32 m move by `n_i / 65536` m instead, because ULPs vanish near
/// zero. This is the method of Wächter & Binder, "A Fast and Robust Method for Avoiding
/// Self-Intersection", Ray Tracing Gems (2019), chapter 6, with its constants.
///
/// Size of the offset: at most `256 ulp(max_i |p_i|)` along the normal, e.g. 2^-15 m
/// (3.1e-5 m) for coordinates in [1, 2) m, 2 mm at 100 m, and 2 m for coordinates in
/// [65536, 131072) m; at least about 1.5e-5 m near the origin. A surface closer than that
/// to the start point on the side of `dir` is skipped. Measured in the `bvh` tests on a
/// tilted quad 1e5 m from the origin: the offset there is 1.405 m, a parallel surface
/// 1 ULP (7.8 mm) beyond it is always found, one at the offset itself is found by 59 % of
/// the rays, one 1 ULP closer by none. (A gap like 1e-2 m cannot be resolved at 1e5 m in
/// f32 at all: one ULP there is 7.8e-3 m.)
///
/// Why 256: the ULP of a large coordinate also leaks into the normal direction through a
/// small normal component. E.g. a plane nearly perpendicular to y at x = 1e5 m
/// (n = (0.01, 1, 0)): with 64 the offset of x truncates to 0 and 2 to 40 % of the rays
/// re-hit their own quad (more for longer incoming rays); with 256, none of 40,000.
///
/// Precondition: `p` lies on the surface within about an ULP per coordinate; compute it by
/// barycentric interpolation ([`crate::geom::bvh::TriangleBvh::hit_point`]). A hit point
/// computed as `o + t d` is good enough for rays of moderate length, but not for rays from
/// far away onto such nearly-axis-perpendicular planes far from the origin (measured: 2.5 %
/// self-hits for rays from the world origin at 1e5 m). `ng` need not be unit length (it is
/// normalised here unless it is unit within [`UNIT_TOLERANCE`]).
///
/// Failure modes: if `p` is not finite, or `ng` is zero or not finite, `p` is returned
/// unchanged; if the offset would overflow to infinity (coordinates within 256 ULPs of
/// `f32::MAX`) `p` is returned unchanged as well. Never panics, never returns NaN for
/// finite `p`.
#[inline]
pub fn offset_ray_origin(p: Vec3, ng: Vec3, dir: Vec3) -> Vec3 {
    // A unit `ng` (every normal the BVH reports) is used as it is: the square root and
    // division of the normalisation dominated this function's profile in tracing. NaN
    // fails the test and goes to the normalising path, which rejects it.
    let unit = (ng.length_squared() - 1.0).abs() <= UNIT_TOLERANCE;
    if unit {
        offset_off_unit_normal(p, ng, dir)
    } else {
        offset_ray_origin_normalising(p, ng, dir)
    }
}

/// [`offset_ray_origin`] for an `ng` that is not unit: normalised first (out of line,
/// so that the common path stays small enough to inline into its callers).
#[cold]
#[inline(never)]
fn offset_ray_origin_normalising(p: Vec3, ng: Vec3, dir: Vec3) -> Vec3 {
    if !p.is_finite() {
        return p;
    }
    // try_normalize rejects zero and non-finite lengths (guard for the division).
    let Some(n) = ng.try_normalize() else {
        return p;
    };
    offset_off_unit_normal(p, n, dir)
}

/// [`offset_ray_origin`] off a unit normal `n`. `p` is returned unchanged where it is not
/// finite or where the offset point is not (overflow): both tested in one vector compare
/// (a coordinate's magnitude below infinity, false for NaN), where three scalar tests each
/// were a third of this function's instructions.
#[inline(always)]
fn offset_off_unit_normal(p: Vec3, n: Vec3, dir: Vec3) -> Vec3 {
    // NaN dir compares false and keeps +n.
    let n = if n.dot(dir) < 0.0 { -n } else { n };
    let pa = Vec3A::from(p);
    let q = offset_along_a(pa, Vec3A::from(n));
    let inf = Vec3A::splat(f32::INFINITY);
    if (pa.abs().cmplt(inf) & q.abs().cmplt(inf)).all() {
        Vec3::from(q)
    } else {
        p
    }
}

/// The offset of [`offset_ray_origin`] per coordinate, for a finite `p` and a unit `n`
/// already flipped to the side of the new ray: coordinates below [`OFFSET_ORIGIN`] move
/// by `OFFSET_FLOAT_SCALE * n_i` m, larger ones by `trunc(OFFSET_INT_SCALE * n_i)` ULPs
/// away from or toward zero as `n_i` points. One coordinate at a time.
#[cfg_attr(
    all(target_arch = "x86_64", not(test)),
    expect(
        dead_code,
        reason = "the portable form, used off x86-64 and by the tests"
    )
)]
fn offset_along_scalar(p: Vec3, n: Vec3) -> Vec3 {
    let offset = |p: f32, n: f32| -> f32 {
        if p.abs() < OFFSET_ORIGIN {
            return p + OFFSET_FLOAT_SCALE * n;
        }
        // Truncation toward zero, as the paper's C cast; |of| <= 256.
        let of = (OFFSET_INT_SCALE * n) as i32;
        // For negative p, adding to the bit pattern grows |p|, so the sign flips. |p| >=
        // 1/32 keeps the pattern far from the sign change; wrapping_add only documents that
        // the integer itself cannot overflow.
        let bits = p.to_bits() as i32;
        let moved = if p < 0.0 {
            bits.wrapping_sub(of)
        } else {
            bits.wrapping_add(of)
        };
        f32::from_bits(moved as u32)
    };
    Vec3::new(offset(p.x, n.x), offset(p.y, n.y), offset(p.z, n.z))
}

/// [`offset_along_scalar`] with the three coordinates in one SSE2 register: the same
/// operations lane by lane (the tracer offsets every ray it casts, and the scalar version
/// was 5% of a photon trace). `n` is unit, so `256 n_i` truncates to an i32 as `as` does;
/// `p_i < 0` selects the subtraction (so `-0.0` adds, as in the scalar version).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn offset_along_a(pa: Vec3A, na: Vec3A) -> Vec3A {
    use std::arch::x86_64::{
        __m128, _mm_add_epi32, _mm_castps_si128, _mm_castsi128_ps, _mm_cvttps_epi32, _mm_sub_epi32,
        _mm_xor_si128,
    };
    let small = pa.abs().cmplt(Vec3A::splat(OFFSET_ORIGIN));
    let near_zero = pa + Vec3A::splat(OFFSET_FLOAT_SCALE) * na;
    let neg = Vec3A::select(
        pa.cmplt(Vec3A::ZERO),
        Vec3A::splat(f32::from_bits(u32::MAX)),
        Vec3A::ZERO,
    );
    // SAFETY: SSE2 is part of the x86_64 baseline, so these intrinsics are always
    // available; they only reinterpret and combine register lanes.
    let moved = unsafe {
        let of = _mm_cvttps_epi32(__m128::from(Vec3A::splat(OFFSET_INT_SCALE) * na));
        // All ones where p < 0: of ^ s - s is -of there and of elsewhere.
        let s = _mm_castps_si128(__m128::from(neg));
        let signed = _mm_sub_epi32(_mm_xor_si128(of, s), s);
        Vec3A::from(_mm_castsi128_ps(_mm_add_epi32(
            _mm_castps_si128(__m128::from(pa)),
            signed,
        )))
    };
    Vec3A::select(small, near_zero, moved)
}

/// [`offset_along_scalar`] where there is no SSE2 version.
#[cfg(not(target_arch = "x86_64"))]
#[inline(always)]
fn offset_along_a(pa: Vec3A, na: Vec3A) -> Vec3A {
    Vec3A::from(offset_along_scalar(Vec3::from(pa), Vec3::from(na)))
}

/// [`offset_along_a`] of `Vec3`s (what the tests compare with the scalar version).
#[cfg(test)]
fn offset_along(p: Vec3, n: Vec3) -> Vec3 {
    Vec3::from(offset_along_a(Vec3A::from(p), Vec3A::from(n)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The SSE2 offset is the scalar one bit for bit: both sides of the 1/32 threshold,
    /// negative and signed-zero coordinates, every normal direction, large magnitudes.
    #[test]
    fn the_vector_offset_is_the_scalar_offset() {
        let mut rng = crate::geom::rng::Rng::new(11, 0, 0);
        let mut coordinate = |k: u32| -> f32 {
            let u = rng.next_f32();
            match k % 6 {
                0 => (u - 0.5) * 0.1,
                1 => (u - 0.5) * 4.0,
                2 => (u - 0.5) * 2e5,
                3 => [0.0, -0.0, OFFSET_ORIGIN, -OFFSET_ORIGIN][(u * 4.0) as usize % 4],
                4 => f32::from_bits(OFFSET_ORIGIN.to_bits() - 1) * if u < 0.5 { -1.0 } else { 1.0 },
                _ => (u - 0.5) * 3e30,
            }
        };
        for k in 0..200_000u32 {
            let p = Vec3::new(coordinate(k), coordinate(k / 6), coordinate(k / 36));
            let n = crate::geom::sampling::square_to_uniform_sphere(glam::DVec2::new(
                (k as f64 * 0.618_034) % 1.0,
                (k as f64 * 0.414_214) % 1.0,
            ))
            .as_vec3();
            let n = if k % 97 == 0 { Vec3::Z } else { n };
            let (a, b) = (offset_along(p, n), offset_along_scalar(p, n));
            assert_eq!(
                a.to_array().map(f32::to_bits),
                b.to_array().map(f32::to_bits),
                "p {p}, n {n}"
            );
        }
    }
    use proptest::prelude::*;

    #[test]
    fn offset_moves_to_the_side_of_dir() {
        let p = Vec3::new(3.0, -200.0, 0.001);
        let n = Vec3::new(0.3, -0.5, 0.8).normalize();
        for dir in [n, -n, Vec3::new(1.0, 2.0, 3.0), Vec3::new(-4.0, 0.5, -0.1)] {
            let q = offset_ray_origin(p, n, dir);
            let side = (q - p).dot(n);
            assert!(
                side != 0.0 && side.signum() == n.dot(dir).signum(),
                "{dir}: {side}"
            );
        }
        // Direction exactly in the plane (dot = 0): goes to +n.
        assert!(offset_ray_origin(p, Vec3::Z, Vec3::X).z > p.z);
        assert!(offset_ray_origin(p, -Vec3::Z, Vec3::X).z < p.z);
    }

    #[test]
    fn offset_is_256_ulps_per_unit_component() {
        let p = Vec3::new(1.0e5, -1.0e5, 1.5);
        let q = offset_ray_origin(p, Vec3::Z, Vec3::Z);
        assert_eq!(q.x, p.x);
        assert_eq!(q.y, p.y);
        assert_eq!(q.z.to_bits() - p.z.to_bits(), 256);
        let q = offset_ray_origin(p, Vec3::X, -Vec3::X);
        assert_eq!(p.x.to_bits() - q.x.to_bits(), 256);
        assert_eq!(p.x - q.x, 256.0 * 2f32.powi(-7));
        let q = offset_ray_origin(p, -Vec3::Y, -Vec3::Y);
        // y < 0 moving to -y: magnitude grows.
        assert_eq!(q.y.to_bits() - p.y.to_bits(), 256);
        // Small coordinates: fixed offset.
        let q = offset_ray_origin(Vec3::ZERO, Vec3::Z, Vec3::Z);
        assert_eq!(q, Vec3::new(0.0, 0.0, OFFSET_FLOAT_SCALE));
    }

    #[test]
    fn offset_failure_modes_return_p() {
        let p = Vec3::new(1.0, 2.0, 3.0);
        assert_eq!(offset_ray_origin(p, Vec3::ZERO, Vec3::Z), p);
        assert_eq!(
            offset_ray_origin(p, Vec3::new(f32::NAN, 0.0, 1.0), Vec3::Z),
            p
        );
        let bad = Vec3::new(f32::INFINITY, 0.0, 0.0);
        assert_eq!(offset_ray_origin(bad, Vec3::Z, Vec3::Z), bad);
        // A non-finite p is returned whatever the offset would make of it: moved by ULPs
        // toward zero, an infinite coordinate would become finite (f32::MAX's pattern
        // and below). Unit and non-unit normals (the two paths).
        for ng in [Vec3::X, -Vec3::X, Vec3::new(-3.0, 0.5, 0.0)] {
            for bad in [
                Vec3::new(f32::INFINITY, 2.0, 3.0),
                Vec3::new(1.0, f32::NEG_INFINITY, 3.0),
                Vec3::new(1.0, 2.0, f32::NAN),
            ] {
                let q = offset_ray_origin(bad, ng, Vec3::new(-1.0, 0.2, 0.1));
                assert_eq!(
                    q.to_array().map(f32::to_bits),
                    bad.to_array().map(f32::to_bits)
                );
            }
        }
        let big = Vec3::splat(f32::MAX);
        assert_eq!(offset_ray_origin(big, Vec3::ONE, Vec3::ONE), big);
        assert_eq!(offset_ray_origin(big, Vec3::X, Vec3::X), big);
        // NaN direction: still a finite offset.
        assert!(offset_ray_origin(p, Vec3::Z, Vec3::NAN).is_finite());
    }

    #[test]
    fn a_unit_normal_is_taken_as_it_is_and_any_other_is_normalised() {
        let p = Vec3::new(1.5, -3.0, 0.01);
        let n = Vec3::new(0.36, -0.48, 0.8);
        let dir = Vec3::new(0.2, -0.1, 1.0);
        let want = offset_ray_origin(p, n, dir);
        // Scaled far from unit length: normalised, the same offset within an ULP.
        for k in [0.5f32, 3.0, 1e-10, 1e10] {
            let q = offset_ray_origin(p, n * k, dir);
            assert!((q - want).abs().max_element() <= 2e-7, "{k}: {q} vs {want}");
        }
        // Just inside and just outside the tolerance: both give the unit normal's offset
        // (the taken-as-is one exactly, up to the truncation of 256 n).
        for len2 in [1.0 + 0.9 * UNIT_TOLERANCE, 1.0 + 1.1 * UNIT_TOLERANCE] {
            let q = offset_ray_origin(p, n * len2.sqrt(), dir);
            assert!(
                (q - want).abs().max_element() <= 2e-7,
                "{len2}: {q} vs {want}"
            );
        }
        // Infinite normal: unchanged point, like zero and NaN.
        assert_eq!(
            offset_ray_origin(p, Vec3::new(f32::INFINITY, 0.0, 0.0), dir),
            p
        );
    }

    #[test]
    fn ray_validity_and_obvhs_conversion() {
        let r = Ray::new(Vec3::ONE, Vec3::X, 0.0, f32::INFINITY);
        assert!(r.is_valid());
        let o = r.to_obvhs().unwrap();
        assert_eq!(o.origin, Vec3A::ONE);
        assert_eq!(o.direction, Vec3A::X);
        assert_eq!((o.tmin, o.tmax), (0.0, f32::INFINITY));
        assert_eq!(r.at(2.0), Vec3::new(3.0, 1.0, 1.0));
        let o = Ray::new(Vec3::ONE, -Vec3::Z, 0.0, 1.0).to_obvhs().unwrap();
        assert_eq!(
            o.direction.to_array().map(f32::to_bits),
            [0, 0, (-1.0f32).to_bits()]
        );
        assert!(o.inv_direction.x > 0.0 && o.inv_direction.y > 0.0);
        for bad in [
            Ray::new(Vec3::NAN, Vec3::X, 0.0, 1.0),
            Ray::new(Vec3::ONE, Vec3::ZERO, 0.0, 1.0),
            Ray::new(Vec3::ONE, Vec3::new(f32::INFINITY, 0.0, 0.0), 0.0, 1.0),
            Ray::new(Vec3::ONE, Vec3::X, f32::NAN, 1.0),
            Ray::new(Vec3::ONE, Vec3::X, 0.0, f32::NAN),
            Ray::new(Vec3::ONE, Vec3::X, 2.0, 1.0),
            Ray::new(Vec3::ONE, Vec3::X, f32::NEG_INFINITY, 1.0),
        ] {
            assert!(!bad.is_valid() && bad.to_obvhs().is_none(), "{bad:?}");
        }
    }

    proptest! {
        #[test]
        fn offset_of_finite_input_is_finite_and_on_the_right_side(
            px in -1e6f32..1e6, py in -1e6f32..1e6, pz in -1e6f32..1e6,
            nx in -1f32..1.0, ny in -1f32..1.0, nz in -1f32..1.0,
            dx in -1f32..1.0, dy in -1f32..1.0, dz in -1f32..1.0,
        ) {
            let (p, n, d) = (Vec3::new(px, py, pz), Vec3::new(nx, ny, nz), Vec3::new(dx, dy, dz));
            let q = offset_ray_origin(p, n, d);
            prop_assert!(q.is_finite());
            if let Some(nn) = n.try_normalize() {
                let s = if nn.dot(d) < 0.0 { -1.0 } else { 1.0 };
                // Evaluated in f64: the move along the normal is strictly towards the chosen side.
                let mv = (q.as_dvec3() - p.as_dvec3()).dot(nn.as_dvec3()) * s;
                prop_assert!(mv > 0.0);
            }
        }
    }
}
