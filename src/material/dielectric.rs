//! Smooth interfaces: exact unpolarised Fresnel reflectance (dielectric and conductor),
//! Snell refraction, and the thin pane used for MGF `sides 2` windows.
//!
//! # Relative index and sides
//!
//! `eta = n_t / n_i` is the index of the side the light goes **into** over the index of the
//! side it comes **from**. For a photon hitting the front of a solid of index `n` from air,
//! `eta = n`; leaving it through the back of the same face, `eta = 1 / n`.
//!
//! # Photons versus radiance (why no eta^2 here)
//!
//! Refraction compresses or widens the solid angle of a beam by `eta^2`
//! (`d omega_t = d omega_i cos_i / (eta^2 cos_t)`), so *radiance* is multiplied by `eta^2`
//! (= `(n_t/n_i)^2`) on crossing, while the *flux* of the beam is only multiplied by the
//! Fresnel transmittance `T`. A photon carries flux (power), not radiance: its weight is
//! multiplied by `T` (or, when refraction is chosen with probability `T`, by 1) and **never
//! by eta^2**. Applying the radiance factor to photons would mis-scale caustics under glass
//! by `1.5^2 = 2.25` (Veach 1997, section 5.2; NUMERICS.md C.5). A radiance (camera-ray)
//! tracer crossing an interface must apply the `eta^2` factor itself.
//!
//! # Thin panes
//!
//! A window modelled as one polygon (MGF `sides 2` with `ts > 0`) is a slab of zero
//! thickness: light passes **straight through** (`wi = -wo`, no bending and no lateral
//! offset) with transmittance `ts`, and reflects with `rs` (the mirror or Ward lobe). Both
//! values are MGF's normal-incidence constants; [`thin_slab_fresnel`] gives the angular
//! dependence of an ideal non-absorbing slab for later use.

#![expect(
    clippy::neg_cmp_op_on_partial_ord,
    reason = "NaN-safe guards: `!(x > 0.0)` is also true for NaN, `x <= 0.0` is not"
)]

use glam::DVec3;

/// Cosine of the refracted direction for incidence cosine `cos_i` (`|cos_i|` is used) and
/// relative index `eta`, or `None` under total internal reflection (`sin^2 theta_t >= 1`).
///
/// Guards: `eta > 0` is required (returns `None` otherwise, and for non-finite input);
/// `1 - cos_i^2` is clamped to `>= 0` and the square root is only taken of `1 - sin^2 t > 0`.
pub fn cos_transmitted(cos_i: f64, eta: f64) -> Option<f64> {
    if !(eta > 0.0) || !eta.is_finite() || !cos_i.is_finite() {
        return None;
    }
    let c = cos_i.abs().min(1.0);
    let sin2_t = (1.0 - c * c).max(0.0) / (eta * eta);
    (sin2_t < 1.0).then(|| (1.0 - sin2_t).sqrt())
}

/// Exact unpolarised Fresnel reflectance of a smooth dielectric interface,
/// `R = (r_s^2 + r_p^2) / 2` with `r_s = (cos_i - eta cos_t) / (cos_i + eta cos_t)` and
/// `r_p = (eta cos_i - cos_t) / (eta cos_i + cos_t)` (Born & Wolf section 1.5). `cos_i` is the
/// incidence cosine (`|cos_i|` is used), `eta = n_t / n_i`. Returns 1 under total internal
/// reflection, 0 for `eta = 1` (no interface), and 1 for invalid `eta`.
///
/// Guard: the denominators vanish only when `cos_i = cos_t = 0`; `cos_t = 0` means
/// `sin^2 theta_t = 1`, which is already returned as total internal reflection.
pub fn fresnel_dielectric(cos_i: f64, eta: f64) -> f64 {
    if eta == 1.0 {
        return 0.0;
    }
    let Some(cos_t) = cos_transmitted(cos_i, eta) else {
        return 1.0;
    };
    let c = cos_i.abs().min(1.0);
    let rs = (c - eta * cos_t) / (c + eta * cos_t);
    let rp = (eta * c - cos_t) / (eta * c + cos_t);
    (0.5 * (rs * rs + rp * rp)).clamp(0.0, 1.0)
}

/// Fresnel transmittance of the same interface computed independently of
/// [`fresnel_dielectric`], from the transmission amplitudes `t_s = 2 cos_i / (cos_i + eta cos_t)`
/// and `t_p = 2 cos_i / (eta cos_i + cos_t)`: `T = (eta cos_t / cos_i) (t_s^2 + t_p^2) / 2`
/// (energy flux ratio). `R + T = 1` is an identity (tested). Returns 0 under total internal
/// reflection or at grazing incidence.
///
/// Guard: `cos_i > 0` is checked before dividing by it (T tends to 0 at grazing incidence);
/// the amplitude denominators are positive because `cos_t > 0` outside total reflection.
pub fn fresnel_dielectric_transmittance(cos_i: f64, eta: f64) -> f64 {
    let Some(cos_t) = cos_transmitted(cos_i, eta) else {
        return 0.0;
    };
    let c = cos_i.abs().min(1.0);
    if !(c > 0.0) {
        return 0.0;
    }
    let ts = 2.0 * c / (c + eta * cos_t);
    let tp = 2.0 * c / (eta * c + cos_t);
    eta * cos_t / c * 0.5 * (ts * ts + tp * tp)
}

/// Refracted unit direction for `wo` (unit, pointing away from the surface on the side the
/// light comes from, either sign of `z`) and `eta = n_t / n_i`: Snell's law,
/// `wt = -wo / eta + (cos_i / eta - cos_t) n` with `n` the normal on `wo`'s side, i.e.
/// `wt = (-wo.x / eta, -wo.y / eta, -sign(wo.z) cos_t)`. The result is on the other side
/// (`wt.z * wo.z < 0`). `None` under total internal reflection, for `wo.z = 0` (grazing:
/// no side to refract into) or for invalid `eta`.
///
/// The photon weight is **not** scaled by eta^2 (see the file comment).
pub fn refract(wo: DVec3, eta: f64) -> Option<DVec3> {
    if wo.z == 0.0 || !wo.is_finite() {
        return None;
    }
    let cos_t = cos_transmitted(wo.z, eta)?;
    // Guard: eta > 0 was checked by cos_transmitted, so the divisions are defined.
    Some(DVec3::new(-wo.x / eta, -wo.y / eta, -cos_t.copysign(wo.z)).normalize())
}

/// Exact unpolarised Fresnel reflectance of a conductor with complex relative index
/// `eta + i k` (MGF `ir n_real n_imag`), incidence cosine `cos_i` (`|cos_i|` used), from air.
/// With `a^2 + b^2 = sqrt((eta^2 - k^2 - sin^2)^2 + 4 eta^2 k^2)` and
/// `a = sqrt((a^2 + b^2 + eta^2 - k^2 - sin^2) / 2)`:
/// `R_s = (a^2+b^2 - 2a cos + cos^2) / (a^2+b^2 + 2a cos + cos^2)`,
/// `R_p = R_s (cos^2 (a^2+b^2) - 2a cos sin^2 + sin^4) / (cos^2 (a^2+b^2) + 2a cos sin^2 + sin^4)`,
/// `R = (R_s + R_p) / 2`. For `k = 0`, `eta > 1` it equals [`fresnel_dielectric`]; at normal
/// incidence `((eta - 1)^2 + k^2) / ((eta + 1)^2 + k^2)`.
///
/// Not used by [`crate::material::Bsdf`]: MGF's `rs` is already the measured specular
/// reflectance of a metal, and multiplying it by an angular Fresnel factor would change
/// its meaning. Guards: the argument of `a`'s square root is clamped to `>= 0`; a
/// denominator that is not positive (only `eta^2 + k^2 = sin^2` at `cos_i = 0`) returns 1.
pub fn fresnel_conductor(cos_i: f64, eta: f64, k: f64) -> f64 {
    let c = cos_i.abs().min(1.0);
    let c2 = c * c;
    let s2 = (1.0 - c2).max(0.0);
    let t0 = eta * eta - k * k - s2;
    let a2b2 = (t0 * t0 + 4.0 * eta * eta * k * k).sqrt();
    let a = (0.5 * (a2b2 + t0)).max(0.0).sqrt();
    let (t1, t2) = (a2b2 + c2, 2.0 * a * c);
    let (t3, t4) = (c2 * a2b2 + s2 * s2, t2 * s2);
    if !(t1 + t2 > 0.0) || !(t3 + t4 > 0.0) {
        return 1.0;
    }
    let rs = (t1 - t2) / (t1 + t2);
    let rp = rs * (t3 - t4) / (t3 + t4);
    (0.5 * (rs + rp)).clamp(0.0, 1.0)
}

/// Straight-through direction of a thin pane: `-wo` (on the other side, no bending, no
/// offset). The photon weight is the pane's transmittance `ts`.
#[inline]
pub fn thin_pane_transmit(wo: DVec3) -> DVec3 {
    -wo
}

/// Reflectance and transmittance `(R_slab, T_slab)` of a thin non-absorbing slab of relative
/// index `eta` at incidence cosine `cos_i`, summing the incoherent inter-reflections between
/// its two faces: `R_slab = 2R / (1 + R)`, `T_slab = (1 - R) / (1 + R)` with `R` the single
/// interface [`fresnel_dielectric`] (the same at both faces by reciprocity).
/// `R_slab + T_slab = 1`. Guard: `1 + R >= 1`, so the division is defined.
pub fn thin_slab_fresnel(cos_i: f64, eta: f64) -> (f64, f64) {
    let r = fresnel_dielectric(cos_i, eta);
    (2.0 * r / (1.0 + r), (1.0 - r) / (1.0 + r))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reflectance_plus_transmittance_is_one() {
        for eta in [1.33, 1.5, 2.4] {
            for e in [eta, 1.0 / eta] {
                for i in 0..=1000 {
                    let c = i as f64 / 1000.0;
                    let r = fresnel_dielectric(c, e);
                    let t = fresnel_dielectric_transmittance(c, e);
                    assert!((0.0..=1.0).contains(&r), "R = {r}");
                    if cos_transmitted(c, e).is_some() && c > 0.0 {
                        assert!(
                            (r + t - 1.0).abs() < 1e-12,
                            "eta {e} cos {c}: R {r} + T {t}"
                        );
                    } else {
                        assert_eq!(r, 1.0, "eta {e} cos {c}");
                    }
                }
            }
        }
    }

    #[test]
    fn normal_incidence_and_total_internal_reflection() {
        for eta in [1.33f64, 1.5, 2.4] {
            let r0 = ((eta - 1.0) / (eta + 1.0)).powi(2);
            assert!((fresnel_dielectric(1.0, eta) - r0).abs() < 1e-15);
            assert!((fresnel_dielectric(1.0, 1.0 / eta) - r0).abs() < 1e-15);
            assert!((fresnel_conductor(1.0, eta, 0.0) - r0).abs() < 1e-15);
            // Inside the denser medium: critical angle sin theta_c = 1 / eta.
            let cos_c = (1.0 - 1.0 / (eta * eta)).sqrt();
            assert!(fresnel_dielectric(cos_c * 0.999, 1.0 / eta) == 1.0);
            assert!(fresnel_dielectric(cos_c * 1.001, 1.0 / eta) < 1.0);
            assert!(refract(DVec3::new((1.0 - 0.01f64).sqrt(), 0.0, 0.1), 1.0 / eta).is_none());
            // From outside there is never total reflection, and grazing incidence reflects all.
            assert!(fresnel_dielectric(0.0, eta) == 1.0);
            assert!(fresnel_dielectric(1e-9, eta) < 1.0);
        }
        assert_eq!(fresnel_dielectric(0.3, 1.0), 0.0);
        assert_eq!(fresnel_dielectric(0.3, 0.0), 1.0);
        assert_eq!(fresnel_dielectric(0.3, f64::NAN), 1.0);
    }

    #[test]
    fn refraction_obeys_snell_and_reciprocity() {
        for eta in [1.33, 1.5, 2.4] {
            for i in 1..100 {
                let theta = i as f64 / 100.0 * std::f64::consts::FRAC_PI_2;
                let wo = DVec3::new(theta.sin() * 0.6, theta.sin() * 0.8, theta.cos());
                let wt = refract(wo, eta).unwrap();
                assert!((wt.length() - 1.0).abs() < 1e-14 && wt.z < 0.0);
                let sin_t = (wt.x * wt.x + wt.y * wt.y).sqrt();
                assert!((theta.sin() - eta * sin_t).abs() < 1e-14, "Snell");
                // Tangential direction is reversed (wo points away from the surface).
                assert!(wt.x * wo.x <= 0.0 && wt.y * wo.y <= 0.0);
                // Going back: light arriving from below along -wt (so its `wo` is wt)
                // refracts with 1/eta into wo.
                let back = refract(wt, 1.0 / eta).unwrap();
                assert!((back - wo).length() < 1e-13, "{back} vs {wo}");
                // Transmittance is reciprocal: T(eta, theta_i) = T(1/eta, theta_t).
                let t1 = fresnel_dielectric_transmittance(wo.z, eta);
                let t2 = fresnel_dielectric_transmittance(wt.z, 1.0 / eta);
                assert!((t1 - t2).abs() < 1e-12);
            }
        }
        assert!(refract(DVec3::X, 1.5).is_none());
        assert!(refract(DVec3::Z, -1.0).is_none());
        let down = refract(-DVec3::Z, 1.5).unwrap();
        assert!(
            (down - DVec3::Z).length() < 1e-15,
            "from below the refraction goes up"
        );
    }

    #[test]
    fn conductor_reduces_to_dielectric_and_stays_in_range() {
        for i in 0..=100 {
            let c = i as f64 / 100.0;
            for eta in [1.33, 1.5, 2.4] {
                assert!(
                    (fresnel_conductor(c, eta, 0.0) - fresnel_dielectric(c, eta)).abs() < 1e-12
                );
            }
            // Aluminium-like (n 1.2, k 7), gold-like (0.2, 3.4): in [0, 1], 1 at grazing.
            for (n, k) in [(1.2, 7.0), (0.2, 3.4), (0.05, 0.1)] {
                let r = fresnel_conductor(c, n, k);
                assert!(
                    (0.0..=1.0).contains(&r) && r.is_finite(),
                    "{n} {k} {c}: {r}"
                );
            }
        }
        let (n, k) = (1.2, 7.0);
        let r0 = ((n - 1.0) * (n - 1.0) + k * k) / ((n + 1.0) * (n + 1.0) + k * k);
        assert!((fresnel_conductor(1.0, n, k) - r0).abs() < 1e-14);
        assert!((fresnel_conductor(0.0, n, k) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn thin_pane_and_slab() {
        let wo = DVec3::new(0.6, 0.0, 0.8);
        assert_eq!(thin_pane_transmit(wo), DVec3::new(-0.6, 0.0, -0.8));
        for i in 0..=100 {
            let (r, t) = thin_slab_fresnel(i as f64 / 100.0, 1.5);
            assert!((r + t - 1.0).abs() < 1e-15 && r >= 0.0 && t >= 0.0);
        }
        // Normal incidence glass: R = 0.04 per face, the slab reflects 2R/(1+R) = 0.0769.
        let (r, _) = thin_slab_fresnel(1.0, 1.5);
        assert!((r - 0.08 / 1.04).abs() < 1e-12);
    }
}
