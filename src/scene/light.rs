//! Lights: every emitting surface is an area light; the JSON format adds point and spot
//! lights with a directional emission distribution.

use std::f64::consts::{PI, TAU};

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::material::Rgb;

/// A light of the scene, identified by its (unique) name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Light {
    /// Unique name: the surface name for area lights (with `#k` appended when several
    /// surfaces share a name), the JSON name otherwise.
    pub name: String,
    /// What kind of light and its parameters.
    #[serde(flatten)]
    pub kind: LightKind,
}

/// The emission model of a light.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum LightKind {
    /// A Lambertian emitting surface; its radiance is its material's `emission`.
    Area {
        /// Index into the scene's surfaces.
        surface: u32,
    },
    /// An isotropic point light.
    Point {
        /// Position, metres.
        position: DVec3,
        /// Radiant intensity, W/sr per channel.
        intensity: Rgb,
    },
    /// A spot light: intensity `I0 cos^exponent(theta)` inside the cone of half-angle
    /// `cutoff_deg` around `direction`, zero outside.
    Spot {
        /// Position, metres.
        position: DVec3,
        /// Unit axis of the cone.
        direction: DVec3,
        /// Radiant intensity on the axis, W/sr per channel.
        intensity: Rgb,
        /// Half-angle of the cone, degrees, in (0, 180].
        cutoff_deg: f64,
        /// Falloff exponent, >= 0 (0 = uniform inside the cone).
        #[serde(default)]
        exponent: f64,
    },
}

impl LightKind {
    /// Total emitted power, W per channel, of a point or spot light; `None` for area lights
    /// (their power needs the surface: see [`crate::scene::Scene::light_power`]).
    pub fn analytic_power(&self) -> Option<Rgb> {
        match self {
            LightKind::Area { .. } => None,
            LightKind::Point { intensity, .. } => Some(*intensity * (2.0 * TAU)),
            LightKind::Spot {
                intensity,
                cutoff_deg,
                exponent,
                ..
            } => {
                // Integral of cos^e over the cone: 2 pi (1 - cos^(e+1) c) / (e + 1); the
                // cone may reach past the horizon (cos c < 0), where the lobe is clamped
                // to zero, so integrate only over cos >= 0 then.
                let c = cutoff_deg.to_radians().cos().max(0.0);
                let e = exponent.max(0.0);
                let lobe = TAU * (1.0 - c.powf(e + 1.0)) / (e + 1.0);
                Some(*intensity * lobe)
            }
        }
    }

    /// Checks that the parameters are finite and in range.
    ///
    /// # Errors
    /// A message naming the field.
    pub fn validate(&self) -> Result<(), String> {
        match self {
            LightKind::Area { .. } => Ok(()),
            LightKind::Point {
                position,
                intensity,
            } => {
                check_position(*position)?;
                check_colour("intensity", *intensity)
            }
            LightKind::Spot {
                position,
                direction,
                intensity,
                cutoff_deg,
                exponent,
            } => {
                check_position(*position)?;
                check_vec("direction", *direction)?;
                if (direction.length() - 1.0).abs() > 1e-6 {
                    return Err("field direction must be a unit vector".into());
                }
                check_colour("intensity", *intensity)?;
                if !(cutoff_deg.is_finite() && *cutoff_deg > 0.0 && *cutoff_deg <= 180.0) {
                    return Err(format!(
                        "field cutoff_deg = {cutoff_deg} must be in (0, 180]"
                    ));
                }
                if !(exponent.is_finite() && *exponent >= 0.0) {
                    return Err(format!("field exponent = {exponent} must be >= 0"));
                }
                Ok(())
            }
        }
    }
}

fn check_position(v: DVec3) -> Result<(), String> {
    check_vec("position", v)?;
    if v.abs().max_element() > super::MAX_COORDINATE {
        return Err(format!(
            "field position = {v} overflows: coordinates must lie within +-{:e} m",
            super::MAX_COORDINATE
        ));
    }
    Ok(())
}

fn check_vec(field: &str, v: DVec3) -> Result<(), String> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(format!("field {field} is not finite"))
    }
}

fn check_colour(field: &str, c: Rgb) -> Result<(), String> {
    check_vec(field, c)?;
    if c.min_element() < 0.0 {
        return Err(format!("field {field} is negative"));
    }
    Ok(())
}

/// Power of a Lambertian emitter of radiance `radiance` and area `area` emitting from
/// `sides` faces: pi * L * A * sides, W per channel.
pub fn lambertian_power(radiance: Rgb, area: f64, sides: f64) -> Rgb {
    radiance * (PI * area * sides)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn point_and_spot_powers_are_the_integrals_of_their_intensity() {
        let p = LightKind::Point {
            position: DVec3::ZERO,
            intensity: Rgb::ONE,
        };
        assert!((p.analytic_power().unwrap().x - 4.0 * PI).abs() < 1e-12);
        // A uniform spot over the whole hemisphere emits 2 pi I.
        let s = LightKind::Spot {
            position: DVec3::ZERO,
            direction: DVec3::Z,
            intensity: Rgb::ONE,
            cutoff_deg: 90.0,
            exponent: 0.0,
        };
        assert!((s.analytic_power().unwrap().x - TAU).abs() < 1e-9);
        // cos^1 over the hemisphere: pi.
        let s = LightKind::Spot {
            position: DVec3::ZERO,
            direction: DVec3::Z,
            intensity: Rgb::ONE,
            cutoff_deg: 90.0,
            exponent: 1.0,
        };
        assert!((s.analytic_power().unwrap().x - PI).abs() < 1e-9);
        assert!(lambertian_power(Rgb::ONE, 2.0, 1.0).x - 2.0 * PI < 1e-12);
    }

    #[test]
    fn invalid_spots_name_the_field() {
        let s = LightKind::Spot {
            position: DVec3::ZERO,
            direction: DVec3::new(0.0, 0.0, 2.0),
            intensity: Rgb::ONE,
            cutoff_deg: 30.0,
            exponent: 0.0,
        };
        assert!(s.validate().unwrap_err().contains("direction"));
    }
}
