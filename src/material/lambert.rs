//! The Lambertian (ideal diffuse) lobe, for reflection (MGF `rd`) and transmission (`td`).
//!
//! `f(wi, wo) = rho / pi` (sr^-1) for `wi` on the lobe's side; sampled by a cosine-weighted
//! hemisphere (Malley's method: a concentric-disk point lifted to the hemisphere, Shirley &
//! Chiu 1997), pdf `cos(theta) / pi`, so the sample weight `f cos / pdf` is exactly `rho`.
//! Transmission uses the same hemisphere mirrored to the other side (`z -> -z`).

use std::f64::consts::FRAC_1_PI;

use glam::{DVec2, DVec3};

/// Lambertian BRDF value for unit reflectance: `1 / pi` sr^-1 when `wi` and `wo` are on the
/// same side, strictly off the surface (`wi.z * wo.z > 0`), else 0.
#[inline]
pub fn eval_reflect(wi: DVec3, wo: DVec3) -> f64 {
    if wi.z * wo.z > 0.0 { FRAC_1_PI } else { 0.0 }
}

/// Lambertian BTDF value for unit transmittance: `1 / pi` sr^-1 when `wi` and `wo` are on
/// opposite sides (`wi.z * wo.z < 0`), else 0.
#[inline]
pub fn eval_transmit(wi: DVec3, wo: DVec3) -> f64 {
    if wi.z * wo.z < 0.0 { FRAC_1_PI } else { 0.0 }
}

/// Cosine-weighted unit direction on the `+z` hemisphere from `u` in `[0, 1)^2`; pdf
/// [`cosine_hemisphere_pdf`]. `z >= 0`; `z = 0` only on the rim of the disk (measure zero).
/// It is [`crate::geom::sampling::square_to_cosine_hemisphere`] (one concentric map for
/// the emitters and the lobes); its guards are stated there.
#[inline]
pub fn sample_cosine_hemisphere(u: DVec2) -> DVec3 {
    crate::geom::sampling::square_to_cosine_hemisphere(u)
}

/// Solid-angle pdf (sr^-1) of [`sample_cosine_hemisphere`]: `max(w.z, 0) / pi`.
#[inline]
pub fn cosine_hemisphere_pdf(w: DVec3) -> f64 {
    w.z.max(0.0) * FRAC_1_PI
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::testutil::{SplitMix, chi2_critical, chi2_statistic};
    use std::f64::consts::{PI, TAU};

    #[test]
    fn cosine_hemisphere_matches_its_pdf() {
        // Bins of equal probability: cos^2 theta is uniform for a cosine lobe, phi uniform.
        let (nc, np, n) = (20, 16, 1_000_000);
        let mut observed = vec![0u64; nc * np];
        let mut rng = SplitMix::new(42);
        for _ in 0..n {
            let w = sample_cosine_hemisphere(rng.next_2d());
            assert!((w.length() - 1.0).abs() < 1e-12 && w.z >= 0.0);
            let ci = ((w.z * w.z * nc as f64) as usize).min(nc - 1);
            let p = w.y.atan2(w.x) + PI;
            let pi = ((p / TAU * np as f64) as usize).min(np - 1);
            observed[ci * np + pi] += 1;
        }
        let expected = vec![n as f64 / (nc * np) as f64; nc * np];
        let (stat, dof) = chi2_statistic(&observed, &expected);
        assert!(stat < chi2_critical(dof, 1e-4), "chi2 {stat} ({dof} dof)");
        assert_eq!(sample_cosine_hemisphere(DVec2::splat(0.5)), DVec3::Z);
        for u in [
            DVec2::ZERO,
            DVec2::new(1.0 - 1e-16, 0.0),
            DVec2::new(0.0, 1.0 - 1e-16),
        ] {
            let w = sample_cosine_hemisphere(u);
            assert!(w.is_finite() && w.z >= 0.0 && (w.length() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn eval_respects_sides() {
        let up = DVec3::new(0.0, 0.6, 0.8);
        assert_eq!(eval_reflect(up, DVec3::Z), FRAC_1_PI);
        assert_eq!(eval_reflect(-up, DVec3::Z), 0.0);
        assert_eq!(eval_transmit(-up, DVec3::Z), FRAC_1_PI);
        assert_eq!(eval_transmit(up, DVec3::Z), 0.0);
        assert_eq!(eval_reflect(DVec3::X, DVec3::Z), 0.0);
        assert_eq!(cosine_hemisphere_pdf(-DVec3::Z), 0.0);
    }
}
