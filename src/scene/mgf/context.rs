//! MGF's named contexts (MGF-NOTES §3.1): vertices (`v`), colours (`c`) and materials
//! (`m`), each with one unnamed context and any number of named ones, and the four forms of
//! the controlling keyword.
//!
//! | form | effect |
//! |---|---|
//! | `m` | switch to the unnamed context, reset to the defaults |
//! | `m name` | make the existing `name` current (error if undefined) |
//! | `m name =` | (re)create `name` from the defaults and make it current |
//! | `m name = other` | (re)create `name` as a copy of `other` |

use std::collections::HashMap;
use std::f64::consts::PI;

use glam::DVec3;

use crate::scene::colour::{Colour, RADIANCE_EFFICACY};
use crate::scene::material::{Material, Rgb};

/// A set of contexts of one kind: slot 0 is the unnamed context.
#[derive(Debug)]
pub struct Contexts<T> {
    values: Vec<T>,
    /// Name of each slot ("" for the unnamed slot 0).
    slot_names: Vec<String>,
    names: HashMap<String, usize>,
    current: usize,
    /// "vertex", "colour" or "material", for messages.
    what: &'static str,
}

impl<T: Clone + Default> Contexts<T> {
    /// Only the unnamed context, current, with the defaults.
    pub fn new(what: &'static str) -> Self {
        Contexts {
            values: vec![T::default()],
            slot_names: vec![String::new()],
            names: HashMap::new(),
            current: 0,
            what,
        }
    }

    /// Applies the controlling keyword with arguments `args` (the four forms).
    ///
    /// # Errors
    /// An undefined name or template, a second argument other than `=`, or more than three
    /// arguments.
    pub fn select(&mut self, args: &[&str]) -> Result<(), String> {
        match args {
            [] => {
                self.values[0] = T::default();
                self.current = 0;
            }
            [name] => {
                self.current = self.index(name)?;
            }
            [name, "="] => {
                self.current = self.define(name, T::default());
            }
            [name, "=", template] => {
                let v = self.values[self.index(template)?].clone();
                self.current = self.define(name, v);
            }
            [_, eq] | [_, eq, _] => {
                return Err(format!(
                    "expected '=' after the {} name, found '{eq}'",
                    self.what
                ));
            }
            _ => {
                return Err(format!(
                    "too many arguments ({}; at most 3: name = template)",
                    args.len()
                ));
            }
        }
        Ok(())
    }

    fn define(&mut self, name: &str, value: T) -> usize {
        match self.names.get(name) {
            Some(&i) => {
                self.values[i] = value;
                i
            }
            None => {
                let i = self.values.len();
                self.values.push(value);
                self.slot_names.push(name.to_string());
                self.names.insert(name.to_string(), i);
                i
            }
        }
    }

    /// Slot of the named context `name`.
    ///
    /// # Errors
    /// "undefined vertex 'x'" (or colour, material).
    pub fn index(&self, name: &str) -> Result<usize, String> {
        self.names
            .get(name)
            .copied()
            .ok_or_else(|| format!("undefined {} '{name}'", self.what))
    }

    /// The named context `name`.
    ///
    /// # Errors
    /// As [`Contexts::index`].
    pub fn get(&self, name: &str) -> Result<&T, String> {
        self.index(name).map(|i| &self.values[i])
    }

    /// The current context.
    pub fn current(&self) -> &T {
        &self.values[self.current]
    }

    /// The current context, for the field entities that modify it in place.
    pub fn current_mut(&mut self) -> &mut T {
        &mut self.values[self.current]
    }

    /// Name of the current context; `None` for the unnamed one.
    pub fn current_name(&self) -> Option<&str> {
        if self.current == 0 {
            None
        } else {
            Some(&self.slot_names[self.current])
        }
    }
}

/// A vertex context: position and normal, untransformed (MGF-NOTES §4 *Vertex*).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Vertex {
    /// Position, file units.
    pub p: DVec3,
    /// Unit normal, or zero for "no normal".
    pub n: DVec3,
}

/// A colour context. `black` marks `cxy x 0`: the spec allows y = 0, which has no luminance
/// and cannot be converted (X = Y x / y); such a colour makes the component black.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tint {
    /// The colour (default grey while `black`).
    pub colour: Colour,
    /// `cxy` with y = 0: no luminance.
    pub black: bool,
}

impl Tint {
    /// Linear RGB of this colour at luminance `y` (zero when black).
    pub fn rgb(&self, y: f64) -> Rgb {
        if self.black {
            Rgb::ZERO
        } else {
            self.colour.to_rgb(y)
        }
    }
}

/// One material component: its photometric value and the colour current when it was set.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Component {
    /// Photometric value: a fraction for rd/td/rs/ts, lm/m^2 for ed.
    pub value: f64,
    /// Spectral shape.
    pub tint: Tint,
}

/// A material context in MGF terms (photometric values plus colours), before conversion
/// to the model's RGB [`Material`].
#[derive(Debug, Clone, PartialEq)]
pub struct MaterialCtx {
    /// 1 or 2.
    pub sides: u8,
    /// Diffuse reflectance.
    pub rd: Component,
    /// Diffuse transmittance.
    pub td: Component,
    /// Diffuse emittance, lm/m^2.
    pub ed: Component,
    /// Specular reflectance.
    pub rs: Component,
    /// Roughness of the specular reflection.
    pub alpha_r: f64,
    /// Specular transmittance.
    pub ts: Component,
    /// Roughness of the specular transmission.
    pub alpha_t: f64,
    /// Index of refraction, real part.
    pub ior: f64,
    /// Index of refraction, imaginary part.
    pub ior_imag: f64,
    /// Index of the output material this context resolved to, while it is unchanged.
    pub resolved: Option<u32>,
    /// A warning about the sum of reflectances was already given for these values.
    pub sum_warned: bool,
}

impl Default for MaterialCtx {
    /// Two-sided black, ior (1, 0) (MGF-NOTES §3.1).
    fn default() -> Self {
        MaterialCtx {
            sides: 2,
            rd: Component::default(),
            td: Component::default(),
            ed: Component::default(),
            rs: Component::default(),
            alpha_r: 0.0,
            ts: Component::default(),
            alpha_t: 0.0,
            ior: 1.0,
            ior_imag: 0.0,
            resolved: None,
            sum_warned: false,
        }
    }
}

impl MaterialCtx {
    /// Photometric rd + td + rs + ts.
    pub fn photometric_sum(&self) -> f64 {
        self.rd.value + self.td.value + self.rs.value + self.ts.value
    }

    /// The model material: colours to linear RGB with Y = each component's value, emission
    /// radiance = rgb(ed) / (pi * 179) W/sr/m^2, not yet energy-conserved.
    pub fn to_material(&self, name: &str) -> Material {
        Material {
            name: name.to_string(),
            rd: self.rd.tint.rgb(self.rd.value),
            td: self.td.tint.rgb(self.td.value),
            rs: self.rs.tint.rgb(self.rs.value),
            alpha_r: self.alpha_r,
            // MGF has no anisotropic lobe.
            alpha_r_v: None,
            ts: self.ts.tint.rgb(self.ts.value),
            alpha_t: self.alpha_t,
            ior: self.ior,
            ior_imag: self.ior_imag,
            emission: self.ed.tint.rgb(self.ed.value / (PI * RADIANCE_EFFICACY)),
            two_sided: self.sides != 1,
        }
    }
}

/// Bit-exact identity of a model material, for deduplicating snapshots.
pub type MaterialKey = (String, [u64; 19], bool);

/// The [`MaterialKey`] of `m`: its name, the bits of every number, and its sidedness.
pub fn material_key(m: &Material) -> MaterialKey {
    let v = [
        m.rd.x,
        m.rd.y,
        m.rd.z,
        m.td.x,
        m.td.y,
        m.td.z,
        m.rs.x,
        m.rs.y,
        m.rs.z,
        m.ts.x,
        m.ts.y,
        m.ts.z,
        m.emission.x,
        m.emission.y,
        m.emission.z,
        m.alpha_r,
        m.alpha_t,
        m.ior,
        m.ior_imag,
    ];
    (m.name.clone(), v.map(f64::to_bits), m.two_sided)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_forms_of_a_context_keyword() {
        let mut c: Contexts<Vertex> = Contexts::new("vertex");
        c.current_mut().p = DVec3::ONE;
        c.select(&["a", "="]).unwrap();
        assert_eq!(c.current().p, DVec3::ZERO);
        c.current_mut().p = DVec3::X;
        c.select(&[]).unwrap();
        assert_eq!(
            c.current().p,
            DVec3::ZERO,
            "bare keyword resets the unnamed context"
        );
        c.select(&["b", "=", "a"]).unwrap();
        assert_eq!(c.current().p, DVec3::X);
        c.current_mut().p = DVec3::Y;
        assert_eq!(c.get("a").unwrap().p, DVec3::X, "a template copies values");
        c.select(&["a"]).unwrap();
        assert_eq!(c.current_name(), Some("a"));
        assert!(
            c.select(&["zz"])
                .unwrap_err()
                .contains("undefined vertex 'zz'")
        );
        assert!(c.select(&["a", "x"]).unwrap_err().contains("expected '='"));
        assert!(
            c.select(&["a", "=", "b", "c"])
                .unwrap_err()
                .contains("too many")
        );
    }
}
