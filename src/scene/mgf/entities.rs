//! Colour, material and vertex entities (MGF-NOTES §4): they select or modify the current
//! context; nothing is emitted.
//!
//! `rd`, `td`, `ed`, `rs` and `ts` copy the colour current at their line into the material
//! component. Each reflectance must lie in [0, 1]; when their photometric sum exceeds 1 the
//! reader warns at that line, and the material is scaled to conserve energy when a surface
//! takes it ([`crate::scene::Material::conserve_energy`]).

use super::MgfError;
use super::context::{Component, MaterialCtx, Tint};
use super::parse::{exactly, integer, number, numbers};
use super::reader::{At, Here, Reader};
use crate::scene::colour::Colour;

/// Slack on the photometric reflectance sum before warning.
const SUM_SLACK: f64 = 1e-9;

/// Smallest accepted real index of refraction (the reference parser's double-precision
/// check).
const MIN_IOR: f64 = 1e-6;

type R = Result<(), MgfError>;

impl Reader<'_> {
    // ---------------------------------------------------------------- colour

    /// `c [name [= [template]]]`.
    pub(super) fn e_c(&mut self, args: &[&str], here: &Here) -> R {
        self.colours.select(args).at(here)
    }

    /// `cxy x y`. The spec allows y = 0 (x ≥ 0, x + y ≤ 1); such a colour has no luminance
    /// and makes the components that use it black, with a warning.
    pub(super) fn e_cxy(&mut self, args: &[&str], here: &Here) -> R {
        exactly(args, 2).at(here)?;
        let [x, y] = numbers::<2>(args, 0).at(here)?;
        let tint = if y == 0.0 && (0.0..=1.0).contains(&x) {
            let key = format!("{}\0{}\0cxy-y0", here.file, here.line);
            self.warn_once(
                key,
                here.diag(format!(
                    "y = 0 ({x} 0) has no luminance: components using this colour are black"
                )),
            );
            Tint {
                colour: Colour::default(),
                black: true,
            }
        } else {
            Tint {
                colour: Colour::from_cxy(x, y).map_err(|e| here.raw(e))?,
                black: false,
            }
        };
        *self.colours.current_mut() = tint;
        Ok(())
    }

    /// `cspec lambda_min lambda_max v1 ... vN`, N >= 2.
    pub(super) fn e_cspec(&mut self, args: &[&str], here: &Here) -> R {
        if args.len() < 4 {
            return Err(here.fail(format!(
                "expects lambda_min, lambda_max and at least 2 samples, got {} argument{}",
                args.len(),
                if args.len() == 1 { "" } else { "s" }
            )));
        }
        let values = (0..args.len())
            .map(|i| number(args, i))
            .collect::<Result<Vec<f64>, String>>()
            .at(here)?;
        let colour =
            Colour::from_cspec(values[0], values[1], &values[2..]).map_err(|e| here.raw(e))?;
        *self.colours.current_mut() = Tint {
            colour,
            black: false,
        };
        Ok(())
    }

    /// `cct kelvin`.
    pub(super) fn e_cct(&mut self, args: &[&str], here: &Here) -> R {
        exactly(args, 1).at(here)?;
        let t = number(args, 0).at(here)?;
        let colour = Colour::from_cct(t).map_err(|e| here.raw(e))?;
        *self.colours.current_mut() = Tint {
            colour,
            black: false,
        };
        Ok(())
    }

    /// `cmix w1 c1 w2 c2 ...`: named colours weighted by luminance.
    pub(super) fn e_cmix(&mut self, args: &[&str], here: &Here) -> R {
        if args.len() < 4 || !args.len().is_multiple_of(2) {
            return Err(here.fail(format!(
                "expects (weight, colour) pairs, at least 2, got {} argument{}",
                args.len(),
                if args.len() == 1 { "" } else { "s" }
            )));
        }
        let mut ingredients: Vec<(f64, Colour)> = Vec::with_capacity(args.len() / 2);
        for k in (0..args.len()).step_by(2) {
            let w = number(args, k).at(here)?;
            let name = args[k + 1];
            let tint = self.colours.get(name).at(here)?;
            if tint.black {
                return Err(here.fail(format!(
                    "colour '{name}' has y = 0 (no luminance) and cannot be mixed"
                )));
            }
            ingredients.push((w, tint.colour.clone()));
        }
        let refs: Vec<(f64, &Colour)> = ingredients.iter().map(|(w, c)| (*w, c)).collect();
        let colour = Colour::mix(&refs).map_err(|e| here.raw(e))?;
        *self.colours.current_mut() = Tint {
            colour,
            black: false,
        };
        Ok(())
    }

    // ---------------------------------------------------------------- material

    /// `m [name [= [template]]]`. A (re)defined material starts a new snapshot.
    pub(super) fn e_m(&mut self, args: &[&str], here: &Here) -> R {
        self.materials.select(args).at(here)?;
        if args.len() >= 2 {
            let m = self.materials.current_mut();
            m.resolved = None;
            m.sum_warned = false;
        }
        Ok(())
    }

    /// The current material, about to be modified: its snapshot is outdated.
    fn material_mut(&mut self) -> &mut MaterialCtx {
        let m = self.materials.current_mut();
        m.resolved = None;
        m
    }

    /// `sides 1|2`.
    pub(super) fn e_sides(&mut self, args: &[&str], here: &Here) -> R {
        exactly(args, 1).at(here)?;
        let n = integer(args, 0).at(here)?;
        if n != 1 && n != 2 {
            return Err(here.fail(format!("must be 1 or 2, got {n}")));
        }
        self.material_mut().sides = n as u8;
        Ok(())
    }

    /// `rd`, `td` (in [0, 1]) and `ed` (lm/m^2, >= 0): one value, with the current colour.
    pub(super) fn e_diffuse(&mut self, args: &[&str], here: &Here) -> R {
        exactly(args, 1).at(here)?;
        let v = number(args, 0).at(here)?;
        let emitter = here.keyword == "ed";
        if emitter && v < 0.0 {
            return Err(here.fail(format!("emittance {v} must be >= 0")));
        }
        if !emitter && !(0.0..=1.0).contains(&v) {
            return Err(here.fail(format!("value {v} must be in [0, 1]")));
        }
        let c = Component {
            value: v,
            tint: self.colours.current().clone(),
        };
        let m = self.material_mut();
        match here.keyword {
            "rd" => m.rd = c,
            "td" => m.td = c,
            _ => m.ed = c,
        }
        if !emitter {
            self.check_sum(here);
        }
        Ok(())
    }

    /// `rs`, `ts`: value in [0, 1] and roughness >= 0, with the current colour.
    pub(super) fn e_specular(&mut self, args: &[&str], here: &Here) -> R {
        exactly(args, 2).at(here)?;
        let [v, alpha] = numbers::<2>(args, 0).at(here)?;
        if !(0.0..=1.0).contains(&v) {
            return Err(here.fail(format!("value {v} must be in [0, 1]")));
        }
        if alpha < 0.0 {
            return Err(here.fail(format!("roughness {alpha} must be >= 0")));
        }
        let c = Component {
            value: v,
            tint: self.colours.current().clone(),
        };
        let m = self.material_mut();
        if here.keyword == "rs" {
            m.rs = c;
            m.alpha_r = alpha;
        } else {
            m.ts = c;
            m.alpha_t = alpha;
        }
        self.check_sum(here);
        Ok(())
    }

    /// Warns (once per line) when rd + td + rs + ts exceeds 1.
    fn check_sum(&mut self, here: &Here) {
        let sum = self.materials.current().photometric_sum();
        if sum > 1.0 + SUM_SLACK {
            self.materials.current_mut().sum_warned = true;
            let key = format!("{}\0{}\0sum", here.file, here.line);
            self.warn_once(
                key,
                here.diag(format!(
                    "rd + td + rs + ts = {sum:.4} exceeds 1; the reflectances are scaled to sum \
                     to 1"
                )),
            );
        }
    }

    /// `ir n_real n_imag`.
    pub(super) fn e_ir(&mut self, args: &[&str], here: &Here) -> R {
        exactly(args, 2).at(here)?;
        let [re, im] = numbers::<2>(args, 0).at(here)?;
        if re <= MIN_IOR {
            return Err(here.fail(format!(
                "real part {re} of the index of refraction must be positive"
            )));
        }
        let m = self.material_mut();
        m.ior = re;
        m.ior_imag = im;
        Ok(())
    }

    // ---------------------------------------------------------------- vertex

    /// `v [name [= [template]]]`.
    pub(super) fn e_v(&mut self, args: &[&str], here: &Here) -> R {
        self.vertices.select(args).at(here)
    }

    /// `p x y z`.
    pub(super) fn e_p(&mut self, args: &[&str], here: &Here) -> R {
        exactly(args, 3).at(here)?;
        let [x, y, z] = numbers::<3>(args, 0).at(here)?;
        self.vertices.current_mut().p = glam::DVec3::new(x, y, z);
        Ok(())
    }

    /// `n dx dy dz`, normalised; (0, 0, 0) means no normal.
    pub(super) fn e_n(&mut self, args: &[&str], here: &Here) -> R {
        exactly(args, 3).at(here)?;
        let [x, y, z] = numbers::<3>(args, 0).at(here)?;
        // Scale first so that huge or tiny components normalise without overflow.
        let v = glam::DVec3::new(x, y, z);
        let big = v.abs().max_element();
        let n = if big > 0.0 {
            (v / big).normalize_or_zero()
        } else {
            glam::DVec3::ZERO
        };
        self.vertices.current_mut().n = n;
        Ok(())
    }
}
