//! Materials: MGF's surface model (diffuse + Ward-rough specular, for reflection and
//! transmission, an index of refraction, Lambertian emission, sidedness), in linear RGB.

use glam::DVec3;
use serde::{Deserialize, Serialize};

/// A linear RGB triple in the "nominal CRT" primaries with equal-energy white
/// (MGF-NOTES.md §5.5). Reflectances are fractions in [0, 1]; emission is radiance.
pub type Rgb = DVec3;

/// Tolerance on the per-channel energy sum rd + td + rs + ts (rounding in colour conversion).
pub const ENERGY_TOLERANCE: f64 = 1e-9;

/// One material, as a surface snapshots it when the surface is read (MGF-NOTES.md §3.1).
///
/// All reflectances are per-channel fractions; `emission` is the radiance in W/sr/m^2 per
/// channel of a Lambertian emitter (MGF's `ed` in lm/m^2 divided by pi * 179, the mgf2rad
/// convention).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Material {
    /// The material's name (MGF context name, or `"(unnamed)"`).
    pub name: String,
    /// Lambertian reflectance rho_d per channel.
    #[serde(default)]
    pub rd: Rgb,
    /// Lambertian transmittance tau_d per channel.
    #[serde(default)]
    pub td: Rgb,
    /// Specular (Ward) reflectance rho_s per channel.
    #[serde(default)]
    pub rs: Rgb,
    /// Ward roughness of the reflected lobe: RMS facet slope, 0 = ideal mirror. For an
    /// anisotropic lobe (see [`Material::alpha_r_v`]) the roughness along the surface's u
    /// tangent.
    #[serde(default)]
    pub alpha_r: f64,
    /// Native JSON only: roughness along the surface's v tangent for an anisotropic Ward lobe
    /// (brushed metal); absent = isotropic (`alpha_r` both ways). Must be positive exactly
    /// when `alpha_r` is. The tangents are the surface chart's (`Shape::tangent_frame`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alpha_r_v: Option<f64>,
    /// Specular transmittance tau_s per channel.
    #[serde(default)]
    pub ts: Rgb,
    /// Roughness of the transmitted lobe, 0 = ideal refraction.
    #[serde(default)]
    pub alpha_t: f64,
    /// Real part of the index of refraction (1 = none).
    #[serde(default = "one")]
    pub ior: f64,
    /// Imaginary part of the index of refraction (non-zero for metals).
    #[serde(default)]
    pub ior_imag: f64,
    /// Emitted radiance, W/sr/m^2 per channel, Lambertian.
    #[serde(default)]
    pub emission: Rgb,
    /// `true` for MGF `sides 2` (the default): both faces behave the same. A one-sided
    /// surface does not exist seen from its back.
    #[serde(default = "yes")]
    pub two_sided: bool,
}

fn one() -> f64 {
    1.0
}
fn yes() -> bool {
    true
}

/// What later phases need to know about a material, most important first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaterialClass {
    /// Emits light (it may also reflect).
    Emitter,
    /// Has a rough specular (Ward) part with alpha > 0: needs directional irradiance.
    Glossy,
    /// Has a Lambertian part (rd or td) and no rough specular part.
    Diffuse,
    /// Ideal mirror only (rs > 0 with alpha = 0, no diffuse part, no transmission).
    Mirror,
    /// Specular transmission (glass, thin panes, dielectric solids), no diffuse part.
    Dielectric,
    /// Reflects, transmits and emits nothing.
    Black,
}

impl MaterialClass {
    /// The snake_case name used in JSON output.
    pub fn as_str(self) -> &'static str {
        match self {
            MaterialClass::Emitter => "emitter",
            MaterialClass::Glossy => "glossy",
            MaterialClass::Diffuse => "diffuse",
            MaterialClass::Mirror => "mirror",
            MaterialClass::Dielectric => "dielectric",
            MaterialClass::Black => "black",
        }
    }
}

/// Why a material is invalid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MaterialError {
    /// A field is NaN or infinite.
    #[error("material '{name}': field {field} is not finite")]
    NotFinite {
        /// The material's name.
        name: String,
        /// The field.
        field: &'static str,
    },
    /// A field is below its lower bound.
    #[error("material '{name}': field {field} = {value} must be >= {min}")]
    Negative {
        /// The material's name.
        name: String,
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// The bound.
        min: f64,
    },
    /// A reflectance or transmittance exceeds 1.
    #[error("material '{name}': field {field} = {value} exceeds 1")]
    AboveOne {
        /// The material's name.
        name: String,
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
    },
    /// rd + td + rs + ts exceeds 1 in some channel (energy would be created).
    #[error("material '{name}': rd + td + rs + ts = {sum} exceeds 1 in channel {channel}")]
    EnergySum {
        /// The material's name.
        name: String,
        /// rd + td + rs + ts in that channel.
        sum: f64,
        /// The channel (0 red, 1 green, 2 blue).
        channel: usize,
    },
    /// The index of refraction is not positive.
    #[error("material '{name}': ior = {value} must be > 1e-6")]
    Ior {
        /// The material's name.
        name: String,
        /// The index given.
        value: f64,
    },
    /// The two Ward roughnesses must both be zero or both be positive.
    #[error(
        "material '{name}': alpha_r = {alpha_r} and alpha_r_v = {alpha_r_v} must both be 0 (a mirror) or both be positive (an anisotropic lobe)"
    )]
    Anisotropy {
        /// The material's name.
        name: String,
        /// Roughness along u.
        alpha_r: f64,
        /// Roughness along v.
        alpha_r_v: f64,
    },
}

impl Default for Material {
    /// MGF's default material: two-sided black, ior (1, 0).
    fn default() -> Self {
        Material {
            name: "(unnamed)".into(),
            rd: Rgb::ZERO,
            td: Rgb::ZERO,
            rs: Rgb::ZERO,
            alpha_r: 0.0,
            alpha_r_v: None,
            ts: Rgb::ZERO,
            alpha_t: 0.0,
            ior: 1.0,
            ior_imag: 0.0,
            emission: Rgb::ZERO,
            two_sided: true,
        }
    }
}

impl Material {
    /// Per-channel sum rd + td + rs + ts.
    pub fn energy_sum(&self) -> Rgb {
        self.rd + self.td + self.rs + self.ts
    }

    /// Scales rd, td, rs and ts down together so that no channel's sum exceeds 1, as MGF's
    /// parser does for reflectances that sum above 1. Returns the factor applied, or `None`
    /// when nothing needed scaling.
    pub fn conserve_energy(&mut self) -> Option<f64> {
        let max = self.energy_sum().max_element();
        // Guard: only divide when max > 1, so the factor is in (0, 1).
        if max.is_finite() && max > 1.0 + ENERGY_TOLERANCE {
            let k = 1.0 / max;
            self.rd *= k;
            self.td *= k;
            self.rs *= k;
            self.ts *= k;
            Some(k)
        } else {
            None
        }
    }

    /// Checks every field: finite, non-negative, reflectances at most 1 and their per-channel
    /// sum at most 1, ior positive.
    ///
    /// # Errors
    /// The first violated rule, naming the material and the field.
    pub fn validate(&self) -> Result<(), MaterialError> {
        let name = || self.name.clone();
        let colours = [
            ("rd", self.rd),
            ("td", self.td),
            ("rs", self.rs),
            ("ts", self.ts),
            ("emission", self.emission),
        ];
        for (field, c) in colours {
            if !c.is_finite() {
                return Err(MaterialError::NotFinite {
                    name: name(),
                    field,
                });
            }
            if c.min_element() < 0.0 {
                return Err(MaterialError::Negative {
                    name: name(),
                    field,
                    value: c.min_element(),
                    min: 0.0,
                });
            }
            if field != "emission" && c.max_element() > 1.0 + ENERGY_TOLERANCE {
                return Err(MaterialError::AboveOne {
                    name: name(),
                    field,
                    value: c.max_element(),
                });
            }
        }
        for (field, v) in [
            ("alpha_r", self.alpha_r),
            ("alpha_r_v", self.alpha_r_v.unwrap_or(self.alpha_r)),
            ("alpha_t", self.alpha_t),
            ("ior", self.ior),
            ("ior_imag", self.ior_imag),
        ] {
            if !v.is_finite() {
                return Err(MaterialError::NotFinite {
                    name: name(),
                    field,
                });
            }
        }
        for (field, v) in [
            ("alpha_r", self.alpha_r),
            ("alpha_r_v", self.alpha_r_v.unwrap_or(self.alpha_r)),
            ("alpha_t", self.alpha_t),
        ] {
            if v < 0.0 {
                return Err(MaterialError::Negative {
                    name: name(),
                    field,
                    value: v,
                    min: 0.0,
                });
            }
        }
        if let Some(v) = self.alpha_r_v
            && ((v > 0.0) != (self.alpha_r > 0.0))
        {
            return Err(MaterialError::Anisotropy {
                name: name(),
                alpha_r: self.alpha_r,
                alpha_r_v: v,
            });
        }
        if self.ior <= 1e-6 {
            return Err(MaterialError::Ior {
                name: name(),
                value: self.ior,
            });
        }
        let sum = self.energy_sum();
        for channel in 0..3 {
            if sum[channel] > 1.0 + ENERGY_TOLERANCE {
                return Err(MaterialError::EnergySum {
                    name: name(),
                    sum: sum[channel],
                    channel,
                });
            }
        }
        Ok(())
    }

    /// `true` when the material emits light.
    pub fn is_emitter(&self) -> bool {
        self.emission.max_element() > 0.0
    }
    /// `true` when the material has a Lambertian part (rd or td): its hits are stored and it
    /// gets an irradiance grid E(u,v).
    pub fn has_diffuse(&self) -> bool {
        self.rd.max_element() > 0.0 || self.td.max_element() > 0.0
    }
    /// `true` when the material has a rough specular reflection (rs > 0, alpha > 0): it needs
    /// directional irradiance D(u,v,theta,psi).
    pub fn has_glossy(&self) -> bool {
        self.rs.max_element() > 0.0 && self.alpha_r > 0.0
    }
    /// The Ward roughnesses along the surface's (u, v) tangents: `(alpha_r, alpha_r)` for
    /// an isotropic lobe.
    pub fn alpha_r_uv(&self) -> (f64, f64) {
        (self.alpha_r, self.alpha_r_v.unwrap_or(self.alpha_r))
    }
    /// `true` when the material reflects as an ideal mirror (rs > 0, alpha = 0).
    pub fn has_mirror(&self) -> bool {
        self.rs.max_element() > 0.0 && self.alpha_r == 0.0
    }
    /// `true` when the material transmits specularly (ts > 0).
    pub fn has_specular_transmission(&self) -> bool {
        self.ts.max_element() > 0.0
    }

    /// The material's class, most important trait first (emission, then glossy, diffuse,
    /// mirror, dielectric, black).
    pub fn class(&self) -> MaterialClass {
        if self.is_emitter() {
            MaterialClass::Emitter
        } else if self.has_glossy() {
            MaterialClass::Glossy
        } else if self.has_diffuse() {
            MaterialClass::Diffuse
        } else if self.has_specular_transmission() {
            MaterialClass::Dielectric
        } else if self.has_mirror() {
            MaterialClass::Mirror
        } else {
            MaterialClass::Black
        }
    }

    /// Number of faces that emit: 2 for a two-sided emitter (both faces emit, as the peers'
    /// converters and MGF-NOTES.md §10 decide), 1 for a one-sided one.
    pub fn emitting_sides(&self) -> f64 {
        if self.two_sided { 2.0 } else { 1.0 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grey(rd: f64, rs: f64, alpha: f64) -> Material {
        Material {
            name: "m".into(),
            rd: Rgb::splat(rd),
            rs: Rgb::splat(rs),
            alpha_r: alpha,
            ..Material::default()
        }
    }

    #[test]
    fn classes_follow_the_material_parts() {
        assert_eq!(Material::default().class(), MaterialClass::Black);
        assert_eq!(grey(0.5, 0.0, 0.0).class(), MaterialClass::Diffuse);
        assert_eq!(grey(0.5, 0.1, 0.1).class(), MaterialClass::Glossy);
        assert_eq!(grey(0.0, 0.9, 0.0).class(), MaterialClass::Mirror);
        let glass = Material {
            ts: Rgb::splat(0.9),
            ior: 1.5,
            ..Material::default()
        };
        assert_eq!(glass.class(), MaterialClass::Dielectric);
        let lamp = Material {
            emission: Rgb::ONE,
            rd: Rgb::splat(0.7),
            ..Material::default()
        };
        assert_eq!(lamp.class(), MaterialClass::Emitter);
        assert!(lamp.has_diffuse());
    }

    #[test]
    fn anisotropic_roughness_is_validated() {
        let mut m = grey(0.2, 0.5, 0.1);
        m.alpha_r_v = Some(0.3);
        m.validate().unwrap();
        assert_eq!(m.alpha_r_uv(), (0.1, 0.3));
        assert_eq!(grey(0.2, 0.5, 0.1).alpha_r_uv(), (0.1, 0.1));
        for (au, av, what) in [
            (0.1, 0.0, "both be 0"),
            (0.0, 0.2, "both be 0"),
            (0.1, -0.1, "alpha_r_v"),
        ] {
            m.alpha_r = au;
            m.alpha_r_v = Some(av);
            let e = m.validate().unwrap_err().to_string();
            assert!(e.contains(what), "{e}");
        }
        m.alpha_r_v = Some(f64::NAN);
        assert!(m.validate().unwrap_err().to_string().contains("alpha_r_v"));
    }

    #[test]
    fn energy_above_one_is_scaled_and_then_valid() {
        let mut m = grey(0.7, 0.5, 0.1);
        assert!(matches!(m.validate(), Err(MaterialError::EnergySum { .. })));
        let k = m.conserve_energy().unwrap();
        assert!((k - 1.0 / 1.2).abs() < 1e-12);
        m.validate().unwrap();
        assert!((m.energy_sum().x - 1.0).abs() < 1e-12);
        assert_eq!(grey(0.5, 0.2, 0.1).conserve_energy(), None);
    }

    #[test]
    fn invalid_fields_are_named() {
        let mut m = grey(0.5, 0.0, 0.0);
        m.rd.y = f64::NAN;
        assert!(m.validate().unwrap_err().to_string().contains("rd"));
        let mut m = grey(0.5, 0.0, 0.0);
        m.alpha_r = -1.0;
        assert!(m.validate().unwrap_err().to_string().contains("alpha_r"));
        let mut m = grey(0.5, 0.0, 0.0);
        m.ior = 0.0;
        assert!(m.validate().unwrap_err().to_string().contains("ior"));
    }
}
