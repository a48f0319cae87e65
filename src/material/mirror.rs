//! The ideal mirror: MGF `rs` with roughness below [`crate::material::ALPHA_MIN`] (MGF's
//! `alpha = 0`).
//!
//! A delta lobe: `f(wi, wo) = rho_s delta(wi - reflect(wo)) / |cos theta_i|`, so a sampled
//! reflection carries weight exactly `rho_s` and has no finite pdf or BRDF value (evaluation
//! code skips it; the renderer traces a recursive ray instead).

use glam::DVec3;

/// Mirror reflection of `wo` about the local normal: `(-wo.x, -wo.y, wo.z)`. The result is on
/// the same side as `wo`, has the same length, and needs no guard (no division).
#[inline]
pub fn reflect(wo: DVec3) -> DVec3 {
    DVec3::new(-wo.x, -wo.y, wo.z)
}

/// Reflection of `w` about an arbitrary unit vector `n`: `2 (w . n) n - w` (for microfacet
/// normals). No division, no guard needed; `|result| = |w|` when `|n| = 1`.
#[inline]
pub fn reflect_about(w: DVec3, n: DVec3) -> DVec3 {
    2.0 * w.dot(n) * n - w
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reflection_keeps_the_side_and_angle() {
        let w = DVec3::new(0.36, -0.48, 0.8);
        let r = reflect(w);
        assert_eq!(r, DVec3::new(-0.36, 0.48, 0.8));
        assert_eq!(reflect(r), w);
        assert!((reflect_about(w, DVec3::Z) - r).length() < 1e-15);
        assert_eq!(reflect(-DVec3::Z), -DVec3::Z);
        assert_eq!(reflect(DVec3::X).z, 0.0);
    }
}
