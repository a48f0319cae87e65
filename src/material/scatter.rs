//! An MGF material as the photon tracer and the renderer see it: [`Bsdf`].
//!
//! # Lobes
//!
//! | lobe | MGF | direction | per-sample weight before selection |
//! |---|---|---|---|
//! | diffuse reflection | `rd` | cosine hemisphere, arrival side | `rd` |
//! | diffuse transmission | `td` | cosine hemisphere, other side | `td` |
//! | rough specular reflection | `rs`, `alpha_r >= ALPHA_MIN` | GMD Ward sampling | `rs * 2cos_i/(cos_i+cos_o)` |
//! | mirror | `rs`, `alpha_r < ALPHA_MIN` | `reflect(wo)` | `rs` |
//! | specular transmission, solid dielectric | `ts`, `sides 1`, `ior > 1.01` | Fresnel: reflect with probability R, else refract | `ts` |
//! | specular transmission, thin pane | `ts` otherwise | straight through `-wo` (`alpha_t < ALPHA_MIN`) or the Ward lobe of `alpha_t` mirrored through the surface, centred on `-wo` | `ts` (times the Ward weight) |
//!
//! The Fresnel split of a solid dielectric chooses the direction only: both branches carry
//! `ts`, so the lobe's energy is `ts` at every angle (reflection is tinted by `ts` too, an
//! approximation; `rs` remains an independent lobe). `alpha_t` of a solid dielectric is
//! ignored (smooth refraction). The photon weight is never scaled by eta^2
//! ([`crate::material::dielectric`]). `ts` is applied at every crossing of a solid's
//! boundary (MGF defines it for a 5 mm pane; a tracer wanting Beer's law inside the solid
//! must attenuate by distance itself).
//!
//! # Sides
//!
//! `sides 2` (`two_sided`): both faces behave alike. `sides 1`: the back face does not exist
//! ([`ScatterEvent::PassThrough`]: continue the ray unchanged, record no hit, count no
//! bounce), except for a solid dielectric (`ior > 1.01` and `ts > 0`), whose boundary acts on
//! both sides with the relative index `ior` entering through the front and `1 / ior` leaving
//! through the back.
//!
//! # Russian roulette (the event choice) and why the weights are bounded
//!
//! Each lobe `k` has an albedo colour `c_k` (`rd`, `td`, `rs`, `ts`) and the selection mass
//! `m_k = max_c c_k[c]` (maximum over the RGB channels). With `S = sum_k m_k`, lobe `k` is
//! chosen with probability `p_k = m_k / max(1, S)` and the photon is absorbed with
//! probability `1 - sum_k p_k = 1 - min(1, S)`. The weight of lobe `k` is `c_k / p_k` per
//! channel, so `E[weight] = sum_k p_k (c_k / p_k) a_k = sum_k c_k a_k` per channel, where
//! `a_k` is the lobe's directional albedo for unit colour (1 for Lambertian, mirror,
//! straight-through and Fresnel lobes; the GMD albedo `<= 1` for Ward lobes): unbiased.
//!
//! Bound. For every channel `c`, `c_k[c] <= m_k`, hence
//! `c_k[c] / p_k = c_k[c] max(1, S) / m_k <= max(1, S)`. When `S <= 1` (every grey material,
//! and every material whose lobe maxima sum to at most one) every weight is at most 1 per
//! channel: the photon's attenuation never grows. When `S > 1` (saturated lobes of different
//! hues, e.g. `rd = (0.9, 0, 0)` with `rs = (0, 0.9, 0)`) no choice of probabilities can
//! keep every weight `<= 1` (that needs `p_k >= m_k` for all `k`, i.e. `S <= 1`), and
//! `p_k ∝ m_k` minimises the largest weight, which is then `S`; since the per-channel sums
//! are at most 1, `S <= sum_c sum_k c_k[c] <= 3`. The Ward lobes multiply by their sampling
//! weight `2 cos_i / (cos_i + cos_o) <= 2 / (1 + cos_o) <= 2` (its mean, the GMD albedo, is
//! `<= 1`). So every weight component is finite, `>= 0` and at most
//! [`Bsdf::weight_bound`] `= max(1, S) * (2 if a Ward lobe exists else 1)`. Using the mean
//! or luminance instead of the maximum would give weights above 1 that grow exponentially
//! along a path (NUMERICS.md C.4).

#![expect(
    clippy::neg_cmp_op_on_partial_ord,
    reason = "NaN-safe guards: `!(x > 0.0)` is also true for NaN, `x <= 0.0` is not"
)]

use std::f64::consts::FRAC_1_PI;

use glam::{DVec2, DVec3};

use crate::material::dielectric::{fresnel_dielectric, refract, thin_pane_transmit};
use crate::material::lambert::sample_cosine_hemisphere;
use crate::material::mirror::reflect;
use crate::material::ward::Ward;
use crate::scene::Material;

/// Smallest real index of refraction that makes a one-sided transmitting material a solid
/// dielectric (refraction with Fresnel); below it `ts` passes straight through.
pub const DIELECTRIC_IOR_MIN: f64 = 1.01;

/// How a transmitted photon left the surface.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TransmitKind {
    /// Lambertian transmission (`td`).
    Diffuse,
    /// Delta transmission: refraction of a solid dielectric or straight through a thin pane.
    Specular,
    /// Rough transmission of a thin pane (the `alpha_t` Ward lobe around `-wo`).
    Glossy,
}

/// Which lobe scattered a photon.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Lobe {
    /// Lambertian reflection (`rd`).
    Diffuse,
    /// Ward reflection (`rs` with `alpha_r >= ALPHA_MIN`).
    Glossy,
    /// Delta reflection: the mirror (`rs` with `alpha_r < ALPHA_MIN`) or the Fresnel
    /// reflection of a solid dielectric.
    Mirror,
    /// Transmission to the other side of the surface.
    Transmit(TransmitKind),
}

impl Lobe {
    /// `true` for delta lobes (mirror, refraction, straight-through), which have no finite
    /// BSDF value: [`Bsdf::eval`] leaves them out.
    pub fn is_delta(self) -> bool {
        matches!(self, Lobe::Mirror | Lobe::Transmit(TransmitKind::Specular))
    }
}

/// What happened to a photon at a surface ([`Bsdf::sample_photon`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ScatterEvent {
    /// The photon ends here (its hit is still recorded by the tracer where it records hits).
    Absorbed,
    /// The surface does not exist from this side (the back of a one-sided, non-dielectric
    /// material): continue the ray unchanged, record no hit, count no bounce.
    PassThrough,
    /// The photon continues.
    Scattered {
        /// New direction of flight, unit, local frame (`+z` = front normal): same sign of
        /// `z` as `wo_local` for reflections, opposite for transmissions; never `z = 0`.
        wi_local: DVec3,
        /// Linear RGB factor (dimensionless) to multiply the photon's attenuation by;
        /// finite, `>= 0`, at most [`Bsdf::weight_bound`] per channel.
        weight: DVec3,
        /// The lobe that scattered it.
        kind: Lobe,
    },
}

/// How the specular reflectance `rs` scatters.
#[derive(Debug, Clone, Copy, PartialEq)]
enum SpecularReflection {
    Mirror,
    Ward(Ward),
}

/// How the specular transmittance `ts` scatters.
#[derive(Debug, Clone, Copy, PartialEq)]
enum SpecularTransmission {
    /// Thin pane, smooth: straight through.
    Straight,
    /// Thin pane, rough: the Ward lobe mirrored through the surface plane.
    Ward(Ward),
    /// Solid dielectric boundary of this real index.
    Fresnel(f64),
}

/// The four lobes in selection order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum LobeId {
    DiffuseReflection,
    DiffuseTransmission,
    SpecularReflection,
    SpecularTransmission,
}

/// One selectable lobe: its cumulative selection probability and its weight `c_k / p_k`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Choice {
    id: LobeId,
    cdf: f64,
    weight: DVec3,
}

/// An MGF material prepared for scattering: per-channel lobe colours, the lobe shapes and
/// the Russian-roulette selection probabilities (see the file comment for the scheme and
/// the proof of its weight bound).
#[derive(Debug, Clone, PartialEq)]
pub struct Bsdf {
    rd: DVec3,
    td: DVec3,
    rs: DVec3,
    ts: DVec3,
    reflection: SpecularReflection,
    transmission: SpecularTransmission,
    two_sided: bool,
    solid: bool,
    choices: Vec<Choice>,
    weight_bound: f64,
    /// The one choice of a material whose only lobe is diffuse reflection (most surfaces
    /// of a scene), for [`Bsdf::sample_photon`]'s short path.
    diffuse_only: Option<Choice>,
}

/// Clamps every channel into `[0, 1]` (NaN becomes 0): a guard for unvalidated materials.
fn unit_colour(c: DVec3) -> DVec3 {
    let f = |x: f64| if x.is_nan() { 0.0 } else { x.clamp(0.0, 1.0) };
    DVec3::new(f(c.x), f(c.y), f(c.z))
}

/// [`Bsdf::sample_photon`] for a material whose only lobe is diffuse reflection (`choice`),
/// on arrival side `side` (+1 front, -1 back): the general path's result, without its
/// normalisation of `wo` (the cosine lobe does not read it) and its search of the choices.
/// Guards as the general path: a zero, tiny or non-finite `wo`, or one on the wrong side,
/// is absorbed, and so is a direction in the surface plane (the rim of the cosine disk).
#[inline(always)]
fn sample_diffuse_only(
    choice: &Choice,
    wo: DVec3,
    side: f64,
    u_event: f64,
    u_dir: DVec2,
) -> ScatterEvent {
    let l2 = wo.length_squared();
    // Exactly where try_normalize succeeds: its 1 / sqrt(l2) is finite and positive.
    let normalisable = l2 > 0.0 && l2 < f64::INFINITY;
    let on_side = side * wo.z >= 0.0;
    // The general path's `find(u_event < cdf)` over the one choice (NaN selects nothing).
    let selected = u_event < choice.cdf;
    if !(normalisable && on_side && selected) {
        return ScatterEvent::Absorbed;
    }
    let wi = sample_cosine_hemisphere(u_dir);
    if wi.z != 0.0 && wi.is_finite() && choice.weight.is_finite() {
        ScatterEvent::Scattered {
            wi_local: DVec3::new(wi.x, wi.y, side * wi.z),
            weight: choice.weight,
            kind: Lobe::Diffuse,
        }
    } else {
        ScatterEvent::Absorbed
    }
}

impl Bsdf {
    /// Prepares `material` for scattering. Expects a validated material (`Scene::new`
    /// validates); as a guard, colours are clamped to `[0, 1]` per channel (NaN to 0), a
    /// non-finite roughness means a mirror / smooth transmission, and a non-finite `ior`
    /// means no dielectric. Emission plays no part in scattering.
    pub fn new(material: &Material) -> Bsdf {
        let rd = unit_colour(material.rd);
        let td = unit_colour(material.td);
        let rs = unit_colour(material.rs);
        let ts = unit_colour(material.ts);
        let reflection = Ward::of_material(material)
            .map_or(SpecularReflection::Mirror, SpecularReflection::Ward);
        let solid = !material.two_sided
            && material.ior.is_finite()
            && material.ior > DIELECTRIC_IOR_MIN
            && ts.max_element() > 0.0;
        let transmission = if solid {
            SpecularTransmission::Fresnel(material.ior)
        } else {
            Ward::isotropic(material.alpha_t)
                .map_or(SpecularTransmission::Straight, SpecularTransmission::Ward)
        };

        // Selection masses m_k = max over channels; p_k = m_k / max(1, S).
        let lobes = [
            (LobeId::DiffuseReflection, rd),
            (LobeId::DiffuseTransmission, td),
            (LobeId::SpecularReflection, rs),
            (LobeId::SpecularTransmission, ts),
        ];
        let total: f64 = lobes.iter().map(|(_, c)| c.max_element()).sum();
        let scale = total.max(1.0);
        let mut choices = Vec::with_capacity(4);
        let mut cdf = 0.0;
        for (id, c) in lobes {
            let m = c.max_element();
            // Guard: only lobes with m > 0 are selectable, so p > 0 and c / p is defined.
            if m > 0.0 {
                let p = m / scale;
                cdf += p;
                choices.push(Choice {
                    id,
                    cdf,
                    weight: c / p,
                });
            }
        }
        // With S >= 1 nothing is absorbed: make the last threshold exactly 1 so rounding in
        // the sum never turns u_event ~ 1 into an absorption.
        if total >= 1.0
            && let Some(last) = choices.last_mut()
        {
            last.cdf = 1.0;
        }
        let has_ward = (rs.max_element() > 0.0
            && matches!(reflection, SpecularReflection::Ward(_)))
            || (ts.max_element() > 0.0 && matches!(transmission, SpecularTransmission::Ward(_)));
        let weight_bound = scale * if has_ward { 2.0 } else { 1.0 };
        Bsdf {
            rd,
            td,
            rs,
            ts,
            reflection,
            transmission,
            two_sided: material.two_sided,
            solid,
            diffuse_only: match choices.as_slice() {
                [c] if c.id == LobeId::DiffuseReflection => Some(*c),
                _ => None,
            },
            choices,
            weight_bound,
        }
    }

    /// Largest directional albedo of the material over all incident directions and sides,
    /// bounded per channel by `rd + td + rs + ts` (the Ward lobes reflect at most `rs`, the
    /// Fresnel split exactly `ts`): the maximum of that sum over the channels,
    /// dimensionless, `<= 1` for a valid material. The expected weight of
    /// [`Bsdf::sample_photon`] never exceeds it in any channel.
    pub fn albedo_bound(&self) -> f64 {
        (self.rd + self.td + self.rs + self.ts).max_element()
    }

    /// Upper bound of every component of a [`ScatterEvent::Scattered`] weight:
    /// `max(1, S) * (2 if the material has a Ward lobe, else 1)`, with `S` the sum over the
    /// lobes of their largest channel (proof in the file comment). 1 for grey non-glossy
    /// materials; at most 6 for any valid material.
    pub fn weight_bound(&self) -> f64 {
        self.weight_bound
    }

    /// Probability that [`Bsdf::sample_photon`] absorbs the photon at the event choice
    /// (`1 - min(1, S)`); Ward samples below the horizon add to it.
    pub fn absorption_probability(&self) -> f64 {
        1.0 - self.choices.last().map_or(0.0, |c| c.cdf)
    }

    /// `true` when [`Bsdf::sample_photon`] with this `u_event` takes a Lambertian lobe
    /// (diffuse reflection or transmission): the same choice it makes, so a caller can pick
    /// the frame before sampling. A Lambertian lobe's radiance does not depend on the
    /// outgoing direction, which is what lets the photon tracer scatter it about the face's
    /// own normal where shading normals differ from it.
    pub fn diffuse_event(&self, u_event: f64) -> bool {
        matches!(
            self.choices.iter().find(|c| u_event < c.cdf).map(|c| c.id),
            Some(LobeId::DiffuseReflection | LobeId::DiffuseTransmission)
        )
    }

    /// `true` when the material is a solid dielectric boundary (`sides 1`, `ior > 1.01`,
    /// `ts > 0`): photons refract into and out of it.
    pub fn is_solid_dielectric(&self) -> bool {
        self.solid
    }

    /// `true` when the face on side `front` exists (always, except the back of a one-sided
    /// material that is not a solid dielectric).
    pub fn exists_from(&self, front: bool) -> bool {
        front || self.two_sided || self.solid
    }

    /// Scatters a photon (Russian roulette over the lobes, then the chosen lobe's sampler).
    ///
    /// * `wo_local`: the direction the photon came **from** (`-incident`), local frame
    ///   with `+z` the surface's **front** normal; it points away from the surface on the side
    ///   the photon arrived (`z > 0` on the front, `z < 0` on the back). It is normalised
    ///   here (its `z` is used as a cosine), so a slightly non-unit vector is fine.
    /// * `front`: `true` when the photon hit the front face (authoritative: the tracer's
    ///   geometric test). A `wo_local` whose `z` has the other sign (shading-normal
    ///   disagreement) is absorbed; `z = 0` is allowed but lobes that would leave along the
    ///   surface (mirror, straight through, refraction at exactly grazing incidence) absorb.
    /// * `u_event` in `[0, 1)` chooses the event; `u_dir` in `[0, 1)^2` the direction
    ///   (`u_dir.x` also draws the Fresnel reflect/refract choice of a dielectric).
    ///
    /// Returns [`ScatterEvent::PassThrough`] for the back of a one-sided non-dielectric
    /// material, [`ScatterEvent::Absorbed`] for absorption (including Ward samples below the
    /// horizon and invalid input), else the new direction in the same local frame, the RGB
    /// weight (mean over events = the material's albedo per channel; every component in
    /// `[0, weight_bound()]`) and the lobe.
    #[inline(always)]
    pub fn sample_photon(
        &self,
        wo_local: DVec3,
        front: bool,
        u_event: f64,
        u_dir: DVec2,
    ) -> ScatterEvent {
        if !self.exists_from(front) {
            return ScatterEvent::PassThrough;
        }
        // Work in the arrival frame (z flipped on the back: wo.z >= 0), flip back at the end.
        let side = if front { 1.0 } else { -1.0 };
        if let Some(choice) = &self.diffuse_only {
            return sample_diffuse_only(choice, wo_local, side, u_event, u_dir);
        }
        // Guard: try_normalize rejects zero, tiny and non-finite vectors (absorbed).
        let Some(wo) = DVec3::new(wo_local.x, wo_local.y, side * wo_local.z).try_normalize() else {
            return ScatterEvent::Absorbed;
        };
        if !(wo.z >= 0.0) {
            return ScatterEvent::Absorbed;
        }
        let Some(choice) = self.choices.iter().find(|c| u_event < c.cdf) else {
            return ScatterEvent::Absorbed;
        };
        let scattered = match choice.id {
            LobeId::DiffuseReflection => Some((
                sample_cosine_hemisphere(u_dir),
                choice.weight,
                Lobe::Diffuse,
            )),
            LobeId::DiffuseTransmission => {
                let w = sample_cosine_hemisphere(u_dir);
                Some((
                    DVec3::new(w.x, w.y, -w.z),
                    choice.weight,
                    Lobe::Transmit(TransmitKind::Diffuse),
                ))
            }
            LobeId::SpecularReflection => match self.reflection {
                SpecularReflection::Mirror => Some((reflect(wo), choice.weight, Lobe::Mirror)),
                SpecularReflection::Ward(ward) => ward.sample_direction(wo, u_dir).map(|wi| {
                    (
                        wi,
                        choice.weight * Ward::sample_weight(wi, wo),
                        Lobe::Glossy,
                    )
                }),
            },
            LobeId::SpecularTransmission => match self.transmission {
                SpecularTransmission::Straight => Some((
                    thin_pane_transmit(wo),
                    choice.weight,
                    Lobe::Transmit(TransmitKind::Specular),
                )),
                SpecularTransmission::Ward(ward) => ward.sample_direction(wo, u_dir).map(|wi| {
                    let w = choice.weight * Ward::sample_weight(wi, wo);
                    (
                        DVec3::new(wi.x, wi.y, -wi.z),
                        w,
                        Lobe::Transmit(TransmitKind::Glossy),
                    )
                }),
                SpecularTransmission::Fresnel(ior) => {
                    // Entering through the front: eta = ior; leaving through the back: 1/ior.
                    // Guard: ior > 1.01 (checked in new), so 1/ior is defined.
                    let eta = if front { ior } else { 1.0 / ior };
                    let r = fresnel_dielectric(wo.z, eta);
                    // Reflect with probability R, refract with 1 - R: the Fresnel factor and
                    // the probability cancel, the weight stays ts / p (flux, no eta^2).
                    let refracted = if u_dir.x < r { None } else { refract(wo, eta) };
                    Some(match refracted {
                        Some(wt) => (wt, choice.weight, Lobe::Transmit(TransmitKind::Specular)),
                        None => (reflect(wo), choice.weight, Lobe::Mirror),
                    })
                }
            },
        };
        match scattered {
            // Guard: a direction in the surface plane (wo.z = 0 for delta lobes, the rim of
            // the cosine disk) is absorbed, so the tracer never gets a tangent ray.
            Some((wi, weight, kind)) if wi.z != 0.0 && wi.is_finite() && weight.is_finite() => {
                ScatterEvent::Scattered {
                    wi_local: DVec3::new(wi.x, wi.y, side * wi.z),
                    weight,
                    kind,
                }
            }
            _ => ScatterEvent::Absorbed,
        }
    }

    /// The non-delta part of the BSDF, `f(wi, wo)` per channel in sr^-1 (linear RGB), for
    /// rendering: `rd / pi + rs f_ward(alpha_r)` when `wi` is on `wo`'s side, `td / pi`
    /// (+ `ts f_ward(alpha_t)(mirror(wi), wo)` for a rough thin pane) on the other side.
    /// Mirror, refraction and straight-through lobes are deltas and are left out (the
    /// renderer traces them as rays). Both directions in the local frame (`+z` = front
    /// normal), pointing away from the surface; the caller multiplies by `|wi.z|`.
    ///
    /// Returns 0 for `wo.z = 0`, non-finite input, or `wo` on the back of a one-sided
    /// non-dielectric material. Symmetric under exchanging `wi` and `wo` when both faces exist.
    pub fn eval(&self, wi: DVec3, wo: DVec3) -> DVec3 {
        if wo.z == 0.0
            || wi.z == 0.0
            || !wo.is_finite()
            || !wi.is_finite()
            || !self.exists_from(wo.z > 0.0)
        {
            return DVec3::ZERO;
        }
        // Arrival frame of wo (z >= 0); wi flipped with it.
        let side = wo.z.signum();
        let wo = DVec3::new(wo.x, wo.y, side * wo.z);
        let wi = DVec3::new(wi.x, wi.y, side * wi.z);
        if wi.z > 0.0 {
            let glossy = match self.reflection {
                SpecularReflection::Ward(ward) => self.rs * ward.eval(wi, wo),
                SpecularReflection::Mirror => DVec3::ZERO,
            };
            self.rd * FRAC_1_PI + glossy
        } else {
            let glossy = match self.transmission {
                SpecularTransmission::Ward(ward) => {
                    self.ts * ward.eval(DVec3::new(wi.x, wi.y, -wi.z), wo)
                }
                _ => DVec3::ZERO,
            };
            self.td * FRAC_1_PI + glossy
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::testutil::SplitMix;
    use crate::material::ward::ALPHA_MIN;
    use proptest::prelude::*;
    use proptest::test_runner::RngSeed;
    use std::f64::consts::{PI, TAU};

    fn dir(theta: f64, phi: f64) -> DVec3 {
        DVec3::new(
            theta.sin() * phi.cos(),
            theta.sin() * phi.sin(),
            theta.cos(),
        )
    }

    fn material(
        [rd, td, rs, ts]: [DVec3; 4],
        alpha_r: f64,
        alpha_t: f64,
        ior: f64,
        two_sided: bool,
    ) -> Material {
        Material {
            name: "t".into(),
            rd,
            td,
            rs,
            ts,
            alpha_r,
            alpha_t,
            ior,
            two_sided,
            ..Material::default()
        }
    }

    /// The short path of a diffuse-only material gives the general path's events, for
    /// one- and two-sided materials, both sides, and edge inputs (zero, tiny, huge, NaN and
    /// wrong-side `wo`; `u_event` at and beyond the selection threshold).
    #[test]
    fn the_diffuse_only_path_is_the_general_path() {
        let grey = DVec3::new(0.7, 0.5, 0.2);
        let z = DVec3::ZERO;
        for two_sided in [false, true] {
            let fast = Bsdf::new(&material([grey, z, z, z], 0.0, 0.0, 1.0, two_sided));
            let cdf = fast.diffuse_only.expect("diffuse only").cdf;
            let mut general = fast.clone();
            general.diffuse_only = None;
            let mut rng = SplitMix::new(17);
            let mut wos: Vec<DVec3> = (0..2000)
                .map(|_| dir((2.0 * rng.next() - 1.0).acos(), TAU * rng.next()))
                .collect();
            wos.extend([
                DVec3::ZERO,
                DVec3::new(1e-200, 0.0, 1e-200),
                DVec3::new(0.0, 0.0, 1e300),
                DVec3::splat(f64::NAN),
                DVec3::new(0.0, 0.0, -0.0),
                DVec3::new(1.0, 0.0, 0.0),
            ]);
            for (i, wo) in wos.into_iter().enumerate() {
                for front in [true, false] {
                    let u_event = match i % 4 {
                        0 => cdf,
                        1 => cdf * (1.0 - 1e-16),
                        _ => rng.next(),
                    };
                    let u_dir = if i % 7 == 0 {
                        DVec2::splat(0.5)
                    } else {
                        rng.next_2d()
                    };
                    assert_eq!(
                        fast.sample_photon(wo, front, u_event, u_dir),
                        general.sample_photon(wo, front, u_event, u_dir),
                        "wo {wo}, front {front}, u {u_event} {u_dir}"
                    );
                }
            }
        }
        // Materials with another lobe keep the general path.
        assert!(
            Bsdf::new(&material([grey, z, grey * 0.1, z], 0.1, 0.0, 1.0, false))
                .diffuse_only
                .is_none()
        );
        assert!(
            Bsdf::new(&material([z, grey, z, z], 0.0, 0.0, 1.0, true))
                .diffuse_only
                .is_none()
        );
    }

    /// Unit-colour directional albedo of a Ward lobe for the fixed `wo` (`wo.z >= 0`): the
    /// mean of the GMD sample weight over a 512 x 512 midpoint grid of the sampler's unit
    /// square (deterministic; error about 1e-3 from the horizon cut).
    fn ward_albedo(alpha: f64, wo: DVec3) -> f64 {
        let ward = Ward::isotropic(alpha).unwrap();
        let n = 512;
        let mut s = 0.0;
        for i in 0..n {
            for j in 0..n {
                let u = DVec2::new((i as f64 + 0.5) / n as f64, (j as f64 + 0.5) / n as f64);
                s += ward
                    .sample(wo, u)
                    .map_or(0.0, |(wi, _)| Ward::sample_weight(wi, wo));
            }
        }
        s / (n * n) as f64
    }

    /// Expected weight per channel for a photon from `wo` (local frame, either side).
    fn expected_albedo(m: &Material, wo: DVec3) -> DVec3 {
        let b = Bsdf::new(m);
        let wa = DVec3::new(wo.x, wo.y, wo.z.abs());
        let spec_r = match b.reflection {
            SpecularReflection::Ward(_) => ward_albedo(m.alpha_r, wa),
            SpecularReflection::Mirror => 1.0,
        };
        let spec_t = match b.transmission {
            SpecularTransmission::Ward(_) => ward_albedo(m.alpha_t, wa),
            _ => 1.0,
        };
        b.rd + b.td + b.rs * spec_r + b.ts * spec_t
    }

    /// Runs `n` photon events with jittered-stratified `u_event` (the event counts are then
    /// almost exact; the mean is unchanged) and iid `u_dir`. Returns the mean weight, its
    /// iid standard error per channel (an upper bound for the stratified estimator), and
    /// checks every event's invariants.
    fn run_events(b: &Bsdf, wo: DVec3, front: bool, n: usize, seed: u64) -> (DVec3, DVec3) {
        let mut rng = SplitMix::new(seed);
        let (mut sum, mut sum2) = (DVec3::ZERO, DVec3::ZERO);
        for i in 0..n {
            let u_event = (i as f64 + rng.next()) / n as f64;
            match b.sample_photon(wo, front, u_event, rng.next_2d()) {
                ScatterEvent::Scattered {
                    wi_local,
                    weight,
                    kind,
                } => {
                    assert!(
                        weight.is_finite() && weight.min_element() >= 0.0,
                        "{weight}"
                    );
                    assert!(
                        weight.max_element() <= b.weight_bound() * (1.0 + 1e-12),
                        "{weight} > {}",
                        b.weight_bound()
                    );
                    assert!(
                        (wi_local.length() - 1.0).abs() < 1e-12 && wi_local.z != 0.0,
                        "{wi_local}"
                    );
                    let reflected = wi_local.z * wo.z > 0.0;
                    assert_eq!(
                        reflected,
                        !matches!(kind, Lobe::Transmit(_)),
                        "{kind:?} {wi_local} {wo}"
                    );
                    sum += weight;
                    sum2 += weight * weight;
                }
                ScatterEvent::Absorbed => {}
                ScatterEvent::PassThrough => panic!("pass-through on an existing face"),
            }
        }
        let nf = n as f64;
        let mean = sum / nf;
        let var = (sum2 / nf - mean * mean).max(DVec3::ZERO);
        (mean, (var / nf).map(f64::sqrt))
    }

    fn colour() -> impl Strategy<Value = DVec3> {
        (0.0f64..1.0, 0.0f64..1.0, 0.0f64..1.0).prop_map(|(r, g, b)| DVec3::new(r, g, b))
    }

    /// A random material with per-channel rd + td + rs + ts <= 1 (each lobe on or off).
    fn any_material() -> impl Strategy<Value = Material> {
        (
            [colour(), colour(), colour(), colour()],
            [any::<bool>(), any::<bool>(), any::<bool>(), any::<bool>()],
            prop_oneof![Just(0.0), 0.01f64..1.0],
            prop_oneof![Just(0.0), 0.01f64..0.5],
            prop_oneof![Just(1.0), 1.2f64..2.4],
            any::<bool>(),
            0.1f64..1.0,
        )
            .prop_map(|(cs, on, alpha_r, alpha_t, ior, two_sided, total)| {
                let cs: Vec<DVec3> = cs
                    .iter()
                    .zip(on)
                    .map(|(&c, on)| if on { c } else { DVec3::ZERO })
                    .collect();
                let sum = cs.iter().fold(DVec3::ZERO, |a, &c| a + c);
                // Scale so the largest channel sum is `total` (<= 1).
                let k = if sum.max_element() > 0.0 {
                    total / sum.max_element()
                } else {
                    0.0
                };
                material(
                    [cs[0] * k, cs[1] * k, cs[2] * k, cs[3] * k],
                    alpha_r,
                    alpha_t,
                    ior,
                    two_sided,
                )
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: 48,
            rng_seed: RngSeed::Fixed(20_240_617),
            failure_persistence: None,
            ..ProptestConfig::default()
        })]

        #[test]
        fn russian_roulette_is_unbiased_and_bounded(
            m in any_material(),
            theta in 0.0f64..1.55,
            phi in 0.0f64..TAU,
            front in any::<bool>(),
            seed in any::<u64>(),
        ) {
            let b = Bsdf::new(&m);
            let mut wo = dir(theta, phi);
            if !front {
                wo.z = -wo.z;
            }
            if !b.exists_from(front) {
                prop_assert_eq!(b.sample_photon(wo, front, 0.3, DVec2::splat(0.5)), ScatterEvent::PassThrough);
                return Ok(());
            }
            let (mean, se) = run_events(&b, wo, front, 100_000, seed);
            let expected = expected_albedo(&m, wo);
            for c in 0..3 {
                // 3 sigma of the estimate plus the reference's quadrature error (1e-3 of rs/ts).
                let tol = 3.0 * se[c] + 1e-3 * (b.rs[c] + b.ts[c]) + 1e-12;
                prop_assert!((mean[c] - expected[c]).abs() <= tol,
                    "channel {}: mean {} expected {} (tol {}) for {:?}", c, mean[c], expected[c], tol, m);
                prop_assert!(expected[c] <= b.albedo_bound() + 1e-3);
            }
            prop_assert!(b.albedo_bound() <= 1.0 + 1e-9);
            prop_assert!(b.weight_bound() <= 6.0);
        }
    }

    #[test]
    fn anisotropic_lobe_spreads_along_its_rough_tangent() {
        let m = Material {
            rs: DVec3::splat(0.9),
            alpha_r: 0.3,
            alpha_r_v: Some(0.05),
            ..Material::default()
        };
        let b = Bsdf::new(&m);
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
        let mut rng = crate::geom::rng::Rng::new(5, 0, 0);
        for _ in 0..20_000 {
            let u = rng.next_f64();
            if let ScatterEvent::Scattered { wi_local, .. } =
                b.sample_photon(DVec3::Z, true, u, rng.next_2d_f64())
            {
                sx += wi_local.x * wi_local.x;
                sy += wi_local.y * wi_local.y;
                n += 1.0;
            }
        }
        // Reflected about the normal, wi's tangent components are about 2 h: RMS 2 alpha.
        let (rx, ry) = ((sx / n).sqrt(), (sy / n).sqrt());
        assert!(n > 10_000.0 && rx / ry > 4.0 && rx / ry < 8.0, "{rx} {ry}");
    }

    #[test]
    fn grey_materials_have_weights_at_most_one() {
        let g = DVec3::splat;
        for m in [
            material([g(0.5), g(0.0), g(0.0), g(0.0)], 0.0, 0.0, 1.0, true),
            material([g(0.3), g(0.2), g(0.4), g(0.0)], 0.0, 0.0, 1.0, true),
            material([g(0.0), g(0.0), g(0.1), g(0.85)], 0.0, 0.0, 1.5, false),
            material(
                [DVec3::new(0.7, 0.2, 0.1), g(0.0), g(0.2), g(0.0)],
                0.0,
                0.0,
                1.0,
                true,
            ),
        ] {
            let b = Bsdf::new(&m);
            assert_eq!(b.weight_bound(), 1.0, "{m:?}");
            run_events(&b, dir(0.7, 0.2), true, 20_000, 1);
        }
        // A saturated pair of lobes of different hue: S = 1.8, the proven bound.
        let m = material(
            [
                DVec3::new(0.9, 0.0, 0.0),
                g(0.0),
                DVec3::new(0.0, 0.9, 0.0),
                g(0.0),
            ],
            0.0,
            0.0,
            1.0,
            true,
        );
        let b = Bsdf::new(&m);
        assert!((b.weight_bound() - 1.8).abs() < 1e-12);
        assert_eq!(b.absorption_probability(), 0.0);
        let (mean, _) = run_events(&b, dir(0.3, 0.0), true, 20_000, 2);
        assert!((mean - DVec3::new(0.9, 0.9, 0.0)).length() < 1e-3, "{mean}");
    }

    #[test]
    fn sides_and_transmission_directions() {
        let g = DVec3::splat;
        let wo = dir(0.6, 1.0);
        // One-sided opaque: the back passes through; the front reflects on the front.
        let m = material([g(0.8), g(0.0), g(0.0), g(0.0)], 0.0, 0.0, 1.0, false);
        let b = Bsdf::new(&m);
        assert_eq!(
            b.sample_photon(-wo, false, 0.1, DVec2::splat(0.3)),
            ScatterEvent::PassThrough
        );
        assert_eq!(b.eval(DVec3::Z, -wo), DVec3::ZERO);
        let ScatterEvent::Scattered { wi_local, .. } =
            b.sample_photon(wo, true, 0.1, DVec2::splat(0.3))
        else {
            panic!()
        };
        assert!(wi_local.z > 0.0);
        // Two-sided diffuse transmitter hit from the back: td goes to the front side.
        let m = material([g(0.0), g(0.9), g(0.0), g(0.0)], 0.0, 0.0, 1.0, true);
        let b = Bsdf::new(&m);
        let back = DVec3::new(wo.x, wo.y, -wo.z);
        let ScatterEvent::Scattered {
            wi_local,
            kind,
            weight,
        } = b.sample_photon(back, false, 0.1, DVec2::new(0.2, 0.7))
        else {
            panic!()
        };
        assert!(wi_local.z > 0.0 && kind == Lobe::Transmit(TransmitKind::Diffuse));
        assert!((weight - g(1.0)).length() < 1e-12);
        // Thin pane: straight through with ts / p (= 1 for grey ts <= 1 - rs), no bending.
        let m = material([g(0.0), g(0.0), g(0.08), g(0.8)], 0.0, 0.0, 1.5, true);
        let b = Bsdf::new(&m);
        let ScatterEvent::Scattered { wi_local, kind, .. } =
            b.sample_photon(wo, true, 0.5, DVec2::splat(0.5))
        else {
            panic!()
        };
        assert_eq!(kind, Lobe::Transmit(TransmitKind::Specular));
        assert!((wi_local + wo).length() < 1e-15);
        // Solid glass: refraction from the front goes below and bends toward the normal;
        // from inside beyond the critical angle it always reflects (total internal reflection).
        let m = material([g(0.0), g(0.0), g(0.0), g(0.9)], 0.0, 0.0, 1.5, false);
        let b = Bsdf::new(&m);
        assert!(b.is_solid_dielectric());
        let ScatterEvent::Scattered {
            wi_local,
            kind,
            weight,
        } = b.sample_photon(wo, true, 0.5, DVec2::new(0.99, 0.5))
        else {
            panic!()
        };
        assert_eq!(kind, Lobe::Transmit(TransmitKind::Specular));
        assert!(wi_local.z < 0.0 && -wi_local.z > wo.z);
        assert!((weight - g(1.0)).length() < 1e-12, "{weight}");
        let inside = DVec3::new(dir(1.2, 0.0).x, 0.0, -dir(1.2, 0.0).z); // 69 degrees > 41.8
        for k in 0..100 {
            let e = b.sample_photon(inside, false, 0.5, DVec2::new(k as f64 / 100.0, 0.5));
            let ScatterEvent::Scattered { wi_local, kind, .. } = e else {
                panic!()
            };
            assert_eq!(kind, Lobe::Mirror);
            assert!(wi_local.z < 0.0, "stays inside");
        }
        // Leaving through the back below the critical angle refracts out to the front side.
        let out = DVec3::new(dir(0.3, 0.0).x, 0.0, -dir(0.3, 0.0).z);
        let ScatterEvent::Scattered { wi_local, kind, .. } =
            b.sample_photon(out, false, 0.5, DVec2::new(0.999, 0.5))
        else {
            panic!()
        };
        assert_eq!(kind, Lobe::Transmit(TransmitKind::Specular));
        assert!(wi_local.z > 0.0);
        // Inconsistent side (wo below but reported front) is absorbed.
        assert_eq!(
            b.sample_photon(-wo, true, 0.5, DVec2::splat(0.5)),
            ScatterEvent::Absorbed
        );
    }

    #[test]
    fn eval_is_the_non_delta_part_and_symmetric() {
        let m = material(
            [
                DVec3::new(0.5, 0.4, 0.3),
                DVec3::splat(0.1),
                DVec3::splat(0.2),
                DVec3::splat(0.1),
            ],
            0.2,
            0.3,
            1.0,
            true,
        );
        let b = Bsdf::new(&m);
        let ward_r = Ward::isotropic(0.2).unwrap();
        let ward_t = Ward::isotropic(0.3).unwrap();
        let mut rng = SplitMix::new(4);
        for _ in 0..1000 {
            let a = dir(rng.next() * 0.5 * PI, rng.next() * TAU);
            let c = dir(rng.next() * 0.5 * PI, rng.next() * TAU);
            let f = b.eval(a, c);
            let want = m.rd / PI + m.rs * ward_r.eval(a, c);
            assert!((f - want).length() <= 1e-12 * want.length());
            assert!((b.eval(c, a) - f).length() <= 1e-12 * f.length());
            // Back side behaves the same (two-sided) and transmission goes across.
            let flip = |w: DVec3| DVec3::new(w.x, w.y, -w.z);
            assert!((b.eval(flip(a), flip(c)) - f).length() <= 1e-12 * f.length());
            let ft = b.eval(flip(a), c);
            let want_t = m.td / PI + m.ts * ward_t.eval(a, c);
            assert!((ft - want_t).length() <= 1e-12 * want_t.length());
            assert!((b.eval(c, flip(a)) - b.eval(flip(c), a)).length() <= 1e-12 * ft.length());
        }
        // Mirror materials have no non-delta part.
        let mirror = Bsdf::new(&material(
            [DVec3::ZERO, DVec3::ZERO, DVec3::ONE, DVec3::ZERO],
            0.0,
            0.0,
            1.0,
            true,
        ));
        assert_eq!(mirror.eval(DVec3::Z, DVec3::Z), DVec3::ZERO);
        assert_eq!(b.eval(DVec3::Z, DVec3::X), DVec3::ZERO);
    }

    #[test]
    fn no_nan_at_horizon_normal_and_alpha_floor() {
        let g = DVec3::splat;
        let mats = [
            material(
                [g(0.3), g(0.1), g(0.3), g(0.2)],
                ALPHA_MIN,
                ALPHA_MIN,
                1.0,
                true,
            ),
            material([g(0.3), g(0.1), g(0.3), g(0.2)], 1.0, 0.0, 1.5, false),
            material([g(0.0), g(0.0), g(1.0), g(0.0)], 0.0, 0.0, 1.0, true),
            material([g(0.0), g(0.0), g(0.0), g(1.0)], 0.0, 0.0, 2.4, false),
            material(
                [g(f64::NAN), g(-1.0), g(2.0), g(0.0)],
                f64::NAN,
                f64::INFINITY,
                f64::NAN,
                true,
            ),
        ];
        let wos = [
            DVec3::Z,
            DVec3::X,
            DVec3::new(0.6, 0.8, 0.0),
            DVec3::new(0.0, -1.0, -0.0),
            dir(1e-300, 0.0),
        ];
        let mut rng = SplitMix::new(8);
        for m in &mats {
            let b = Bsdf::new(m);
            assert!(b.albedo_bound().is_finite() && b.weight_bound().is_finite());
            for wo in wos {
                for front in [true, false] {
                    let wo = if front {
                        wo
                    } else {
                        DVec3::new(wo.x, wo.y, -wo.z)
                    };
                    for _ in 0..2000 {
                        let e = b.sample_photon(wo, front, rng.next(), rng.next_2d());
                        if let ScatterEvent::Scattered {
                            wi_local, weight, ..
                        } = e
                        {
                            assert!(
                                wi_local.is_finite() && weight.is_finite() && wi_local.z != 0.0,
                                "{m:?} {wo}"
                            );
                            assert!(weight.max_element() <= b.weight_bound() + 1e-12);
                        }
                        let wi = dir(rng.next() * PI, rng.next() * TAU);
                        assert!(b.eval(wi, wo).is_finite());
                        assert!(b.eval(wo, wi).is_finite());
                    }
                }
            }
            // Corner random numbers.
            for u in [0.0, 1.0 - 1e-16, 1.0] {
                let e = b.sample_photon(dir(0.4, 0.0), true, u, DVec2::new(u, u));
                if let ScatterEvent::Scattered { weight, .. } = e {
                    assert!(weight.is_finite());
                }
            }
        }
        assert_eq!(
            Bsdf::new(&mats[2]).sample_photon(DVec3::X, true, 0.5, DVec2::splat(0.5)),
            ScatterEvent::Absorbed
        );
        assert_eq!(
            Bsdf::new(&mats[2]).sample_photon(DVec3::splat(f64::NAN), true, 0.5, DVec2::splat(0.5)),
            ScatterEvent::Absorbed
        );
    }

    #[test]
    fn diffuse_event_is_the_choice_sample_photon_makes() {
        let c = DVec3::splat;
        let b = Bsdf::new(&material(
            [c(0.3), c(0.2), c(0.25), c(0.1)],
            0.05,
            0.05,
            1.0,
            true,
        ));
        let wo = dir(0.4, 0.3);
        for k in 0..1000 {
            let u = k as f64 / 1000.0;
            let kind = match b.sample_photon(wo, true, u, DVec2::splat(0.37)) {
                ScatterEvent::Scattered { kind, .. } => Some(kind),
                _ => None,
            };
            let diffuse = matches!(
                kind,
                Some(Lobe::Diffuse | Lobe::Transmit(TransmitKind::Diffuse))
            );
            // An absorbed sample of a diffuse choice cannot happen (the cosine lobe always
            // gives a direction), so the two agree wherever a lobe was chosen.
            if kind.is_some() {
                assert_eq!(b.diffuse_event(u), diffuse, "u {u}, {kind:?}");
            } else {
                assert!(!b.diffuse_event(u), "u {u}");
            }
        }
    }
}
