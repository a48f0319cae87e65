//! Orthonormal shading frames and spherical-coordinate helpers in the local frame.
//!
//! Local coordinates put the normal on +z: a direction `w` has `cos_theta(w) = w.z` and
//! azimuth `phi(w)` measured from +x (the frame's `s`) towards +y (`t`).

use std::f64::consts::TAU;

use glam::DVec3;

/// A right-handed orthonormal frame `(s, t, n)`: `s x t = n`.
///
/// `to_local` and `to_world` are exact inverses up to rounding when the frame is orthonormal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    /// First tangent (local +x).
    pub s: DVec3,
    /// Second tangent (local +y).
    pub t: DVec3,
    /// Normal (local +z).
    pub n: DVec3,
}

impl Frame {
    /// Builds a frame around the unit normal `n` (Duff et al. 2017, "Building an
    /// Orthonormal Basis, Revisited", JCGT 6(1), listing 3: branchless, continuous except
    /// across `n.z = 0` where the sign flips).
    ///
    /// Precondition: `n` has unit length (the result is orthonormal to about 1e-15 for
    /// `|n| = 1 ± 1e-15`). A non-unit `n` gives a non-orthonormal frame and a non-finite
    /// `n` a non-finite frame; never panics. Use [`Frame::from_vector`] for arbitrary input.
    pub fn from_normal(n: DVec3) -> Frame {
        // sign has the sign of n.z (copysign also maps -0.0 to -1), so |sign + n.z| >= 1:
        // the division below never divides by (nearly) zero.
        let sign = 1.0f64.copysign(n.z);
        let a = -1.0 / (sign + n.z);
        let b = n.x * n.y * a;
        let s = DVec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x);
        let t = DVec3::new(b, sign + n.y * n.y * a, -n.y);
        Frame { s, t, n }
    }

    /// Builds a frame around `v / |v|`; `None` if `v` is zero, too small to normalise, or
    /// not finite.
    pub fn from_vector(v: DVec3) -> Option<Frame> {
        v.try_normalize().map(Frame::from_normal)
    }

    /// Expresses the world-space vector `v` in this frame (`(v.s, v.t, v.n)`).
    #[inline]
    pub fn to_local(&self, v: DVec3) -> DVec3 {
        DVec3::new(v.dot(self.s), v.dot(self.t), v.dot(self.n))
    }

    /// Maps the local vector `v` back to world space (`s v.x + t v.y + n v.z`).
    #[inline]
    pub fn to_world(&self, v: DVec3) -> DVec3 {
        self.s * v.x + self.t * v.y + self.n * v.z
    }
}

/// Cosine of the polar angle of the local direction `w` (its z component). `w` should be
/// unit length; the result is then in `[-1, 1]`.
#[inline]
pub fn cos_theta(w: DVec3) -> f64 {
    w.z
}

/// Squared sine of the polar angle of the unit local direction `w`, clamped to `[0, 1]` so
/// that rounding in `w` never makes it negative.
#[inline]
pub fn sin2_theta(w: DVec3) -> f64 {
    (1.0 - w.z * w.z).clamp(0.0, 1.0)
}

/// Sine of the polar angle of the unit local direction `w`, in `[0, 1]`.
/// Guard: the argument of the square root is clamped to `[0, 1]` (see [`sin2_theta`]).
#[inline]
pub fn sin_theta(w: DVec3) -> f64 {
    sin2_theta(w).sqrt()
}

/// Polar angle of the unit local direction `w` in radians, in `[0, pi]`.
/// Guard: `cos_theta` is clamped to `[-1, 1]` before `acos`, so a slightly non-unit `w`
/// gives 0 or pi rather than NaN.
#[inline]
pub fn theta(w: DVec3) -> f64 {
    w.z.clamp(-1.0, 1.0).acos()
}

/// Azimuth of the local direction `w` in radians, in `[0, 2 pi)`, measured from `s` towards
/// `t`. A direction along the normal (`w.x = w.y = 0`) has azimuth 0 (`atan2(0, 0) = 0`,
/// no division involved). NaN input gives NaN.
#[inline]
pub fn phi(w: DVec3) -> f64 {
    let p = w.y.atan2(w.x);
    // atan2 is in [-pi, pi]; shift negatives up. -0.0 + TAU would give TAU, so test < 0.
    let p = if p < 0.0 { p + TAU } else { p };
    // Rounding of (tiny negative) + TAU can give exactly TAU: wrap it to 0.
    if p >= TAU { 0.0 } else { p }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::rng::Rng;
    use proptest::prelude::*;

    fn assert_orthonormal(f: &Frame, tol: f64) {
        for (name, v) in [("s", f.s), ("t", f.t), ("n", f.n)] {
            assert!(
                (v.length() - 1.0).abs() < tol,
                "|{name}| = {} for {f:?}",
                v.length()
            );
        }
        assert!(f.s.dot(f.t).abs() < tol, "{f:?}");
        assert!(f.s.dot(f.n).abs() < tol, "{f:?}");
        assert!(f.t.dot(f.n).abs() < tol, "{f:?}");
        assert!(
            (f.s.cross(f.t) - f.n).length() < tol,
            "not right-handed: {f:?}"
        );
    }

    #[test]
    fn frames_near_poles_are_orthonormal() {
        let mut normals = vec![DVec3::Z, -DVec3::Z];
        for e in [1e-3, 1e-7, 1e-10, 1e-15, 1e-30] {
            for sz in [1.0, -1.0] {
                for (x, y) in [(e, 0.0), (0.0, e), (e, -e), (-e, e)] {
                    normals.push(DVec3::new(x, y, sz).normalize());
                }
            }
        }
        // On the equator too, where the sign of z flips.
        for (x, y, z) in [
            (1.0, 0.0, 0.0),
            (0.0, 1.0, 0.0),
            (1.0, 1.0, 1e-300),
            (1.0, -1.0, -0.0),
        ] {
            normals.push(DVec3::new(x, y, z).normalize());
        }
        for n in normals {
            assert_orthonormal(&Frame::from_normal(n), 1e-14);
        }
    }

    #[test]
    fn random_frames_are_orthonormal_and_round_trip() {
        let mut r = Rng::new(1, 0, 0);
        for _ in 0..100_000 {
            let v = DVec3::new(r.next_f64() - 0.5, r.next_f64() - 0.5, r.next_f64() - 0.5);
            let Some(f) = Frame::from_vector(v) else {
                continue;
            };
            assert_orthonormal(&f, 1e-14);
            let w = DVec3::new(r.next_f64(), r.next_f64(), r.next_f64());
            assert!((f.to_world(f.to_local(w)) - w).length() < 1e-14);
            assert!((f.to_local(f.n) - DVec3::Z).length() < 1e-14);
        }
    }

    #[test]
    fn from_vector_rejects_zero_and_non_finite() {
        assert!(Frame::from_vector(DVec3::ZERO).is_none());
        assert!(Frame::from_vector(DVec3::new(f64::NAN, 0.0, 1.0)).is_none());
        assert!(Frame::from_vector(DVec3::new(f64::INFINITY, 0.0, 1.0)).is_none());
        assert!(Frame::from_vector(DVec3::new(0.0, 0.0, 5.0)).is_some());
    }

    #[test]
    fn angle_helpers_are_guarded() {
        // Slightly non-unit: no NaN.
        let w = DVec3::new(0.0, 0.0, 1.0 + 1e-12);
        assert_eq!(sin2_theta(w), 0.0);
        assert_eq!(sin_theta(w), 0.0);
        assert_eq!(theta(w), 0.0);
        assert_eq!(theta(-w), std::f64::consts::PI);
        assert_eq!(phi(DVec3::Z), 0.0);
        assert_eq!(phi(DVec3::new(-1.0, -0.0, 0.0)), std::f64::consts::PI);
        assert_eq!(phi(DVec3::new(1.0, -1e-300, 0.0)), 0.0);
        let q = phi(DVec3::new(0.0, -1.0, 0.0));
        assert!((q - 1.5 * std::f64::consts::PI).abs() < 1e-15);
        let w = DVec3::new(0.6, 0.0, 0.8);
        assert!((sin_theta(w) - 0.6).abs() < 1e-15);
        assert_eq!(cos_theta(w), 0.8);
    }

    proptest! {
        #[test]
        fn frame_of_any_vector_is_orthonormal(x in -1e3f64..1e3, y in -1e3f64..1e3, z in -1e3f64..1e3) {
            if let Some(f) = Frame::from_vector(DVec3::new(x, y, z)) {
                assert_orthonormal(&f, 1e-13);
            }
        }

        #[test]
        fn phi_is_in_range(x in -1.0f64..1.0, y in -1.0f64..1.0) {
            let p = phi(DVec3::new(x, y, 0.0));
            prop_assert!((0.0..TAU).contains(&p));
        }
    }
}
