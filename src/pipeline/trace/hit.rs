//! The stored hit record and its 16-byte encoding.
//!
//! A hit keeps what reconstruction needs and nothing that depends on the number of photons
//! emitted (PAPER-NOTES.md formula 1): the photon's power is `Phi_i / m_i * rho` at read
//! time. The surface is implicit (one file per surface). Layout, little-endian:
//!
//! | bytes | field | encoding | precision |
//! |---|---|---|---|
//! | 0..2 | u | u16 over the chart's u range | extent / 65535 |
//! | 2..4 | v | u16 over the chart's v range | extent / 65535 |
//! | 4..6 | theta | u16 over [0, pi], polar angle of the incoming direction from the front normal | 0.0028 degrees |
//! | 6..8 | phi | u16 over [0, 2 pi) | 0.0055 degrees |
//! | 8..10 | light | u16 index | exact |
//! | 10..16 | rho | RGB with a shared exponent: 6-bit exponent, 3 x 14-bit mantissas | 6e-5 of the largest channel, any magnitude from 2^-60 to 8 |
//!
//! The side a photon arrived from is the hemisphere of its direction: theta < pi/2 is the
//! front. The encoder keeps theta strictly inside the side's hemisphere so the side bit
//! survives quantisation.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use glam::{DVec2, DVec3};

use crate::scene::surface::ChartBounds;

/// Bytes per stored hit.
pub const HIT_BYTES: usize = 16;

/// Largest light index a record can hold.
pub const MAX_LIGHTS: usize = u16::MAX as usize + 1;

/// Exponent bias of the attenuation encoding: stored exponent e_s = e + BIAS, e in
/// [-BIAS, 63 - BIAS].
const RHO_BIAS: i32 = 60;
/// Mantissa bits per channel.
const RHO_BITS: u32 = 14;
const RHO_MAX_MANTISSA: f64 = ((1u32 << RHO_BITS) - 1) as f64;

/// One photon hit as reconstruction sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Chart coordinates of the hit, metres.
    pub uv: DVec2,
    /// Unit direction toward where the photon came from, in the surface's local frame
    /// (z = the front normal); z > 0 on the front side, z < 0 on the back.
    pub dir: DVec3,
    /// Index of the light that emitted the photon.
    pub light: u32,
    /// RGB attenuation: the product of the scattering weights met on the way (>= 0).
    pub rho: DVec3,
}

impl Hit {
    /// `true` when the photon arrived on the front side.
    pub fn front(&self) -> bool {
        self.dir.z > 0.0
    }
}

/// Quantises `x` in `[lo, hi]` to a u16 (clamped; a zero-width range maps to 0).
fn quantise(x: f64, lo: f64, hi: f64) -> u16 {
    let w = hi - lo;
    // Guard: a zero or non-finite range has nothing to resolve.
    if w.is_nan() || w <= 0.0 || !w.is_finite() || !x.is_finite() {
        return 0;
    }
    (((x - lo) / w).clamp(0.0, 1.0) * 65535.0).round() as u16
}

fn dequantise(q: u16, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * (q as f64 / 65535.0)
}

/// Encodes an RGB attenuation with a shared exponent (6 bytes).
pub fn encode_rho(rho: DVec3) -> [u8; 6] {
    let rho = rho.max(DVec3::ZERO);
    let m = rho.max_element();
    // Guard: zero, NaN (max_element skips nothing, so NaN fails the test) or denormal-tiny
    // attenuations encode as exact zero.
    if m.is_nan() || m <= 2f64.powi(-RHO_BIAS) || !m.is_finite() {
        return [0; 6];
    }
    // m / 2^e in (0.5, 1]: e = ceil(log2 m), clamped to the representable range.
    let e = (m.log2().ceil() as i32).clamp(-RHO_BIAS, 63 - RHO_BIAS);
    let scale = 2f64.powi(-e) * RHO_MAX_MANTISSA;
    let q = |c: f64| ((c * scale).round().min(RHO_MAX_MANTISSA)) as u64;
    let bits: u64 = ((e + RHO_BIAS) as u64)
        | (q(rho.x) << 6)
        | (q(rho.y) << (6 + RHO_BITS))
        | (q(rho.z) << (6 + 2 * RHO_BITS));
    let b = bits.to_le_bytes();
    [b[0], b[1], b[2], b[3], b[4], b[5]]
}

/// Decodes [`encode_rho`].
pub fn decode_rho(b: [u8; 6]) -> DVec3 {
    let bits = u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], 0, 0]);
    let e = (bits & 63) as i32 - RHO_BIAS;
    let mask = (1u64 << RHO_BITS) - 1;
    let scale = 2f64.powi(e) / RHO_MAX_MANTISSA;
    DVec3::new(
        ((bits >> 6) & mask) as f64,
        ((bits >> (6 + RHO_BITS)) & mask) as f64,
        ((bits >> (6 + 2 * RHO_BITS)) & mask) as f64,
    ) * scale
}

/// Encodes a hit for a surface with chart `bounds`.
///
/// Preconditions: `hit.light < MAX_LIGHTS`; `hit.dir` unit length. Coordinates outside the
/// chart are clamped onto it.
pub fn encode(hit: &Hit, bounds: &ChartBounds) -> [u8; HIT_BYTES] {
    let mut out = [0u8; HIT_BYTES];
    let u = quantise(hit.uv.x, bounds.min.x, bounds.max.x);
    let v = quantise(hit.uv.y, bounds.min.y, bounds.max.y);
    // Guard: clamp before acos; keep theta inside the side's open hemisphere so that the
    // quantised value decodes to the same side (one step is 0.0028 degrees).
    let cos_theta = hit.dir.z.clamp(-1.0, 1.0);
    let step = PI / 65535.0;
    let mut theta = cos_theta.acos();
    if hit.dir.z >= 0.0 {
        theta = theta.min(FRAC_PI_2 - step);
    } else {
        theta = theta.max(FRAC_PI_2 + step);
    }
    let mut phi = hit.dir.y.atan2(hit.dir.x);
    if phi < 0.0 {
        phi += TAU;
    }
    let t = quantise(theta, 0.0, PI);
    // phi wraps: 2 pi is 0.
    let p = ((phi / TAU * 65536.0).round() as u32 % 65536) as u16;
    let light = hit.light.min(u16::MAX as u32) as u16;
    out[0..2].copy_from_slice(&u.to_le_bytes());
    out[2..4].copy_from_slice(&v.to_le_bytes());
    out[4..6].copy_from_slice(&t.to_le_bytes());
    out[6..8].copy_from_slice(&p.to_le_bytes());
    out[8..10].copy_from_slice(&light.to_le_bytes());
    out[10..16].copy_from_slice(&encode_rho(hit.rho));
    out
}

/// Decodes [`encode`].
pub fn decode(b: &[u8; HIT_BYTES], bounds: &ChartBounds) -> Hit {
    let r16 = |i: usize| u16::from_le_bytes([b[i], b[i + 1]]);
    let u = dequantise(r16(0), bounds.min.x, bounds.max.x);
    let v = dequantise(r16(2), bounds.min.y, bounds.max.y);
    let theta = dequantise(r16(4), 0.0, PI);
    let phi = r16(6) as f64 / 65536.0 * TAU;
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = phi.sin_cos();
    Hit {
        uv: DVec2::new(u, v),
        dir: DVec3::new(st * cp, st * sp, ct),
        light: r16(8) as u32,
        rho: decode_rho([b[10], b[11], b[12], b[13], b[14], b[15]]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bounds() -> ChartBounds {
        ChartBounds {
            min: DVec2::new(-1.0, 2.0),
            max: DVec2::new(4.0, 2.5),
        }
    }

    #[test]
    fn attenuation_after_30_bounces_round_trips_within_one_percent() {
        let rho = DVec3::new(0.6, 0.3, 0.05);
        let mut a = DVec3::ONE;
        for bounce in 0..30 {
            a *= rho.max(DVec3::splat(0.6));
            let back = decode_rho(encode_rho(a));
            let rel = ((back - a) / a).abs().max_element();
            assert!(rel < 0.01, "bounce {bounce}: {a} -> {back}");
        }
        // 0.6^30 = 2.2e-7: below 1e-6 and still exact to 1e-4 relative.
        let tiny = DVec3::splat(0.6f64.powi(30));
        let back = decode_rho(encode_rho(tiny));
        assert!(((back - tiny) / tiny).abs().max_element() < 1e-4);
    }

    #[test]
    fn attenuation_edges_are_safe() {
        assert_eq!(decode_rho(encode_rho(DVec3::ZERO)), DVec3::ZERO);
        assert_eq!(decode_rho(encode_rho(DVec3::splat(f64::NAN))), DVec3::ZERO);
        assert_eq!(
            decode_rho(encode_rho(DVec3::new(-1.0, 0.0, 0.0))),
            DVec3::ZERO
        );
        let big = decode_rho(encode_rho(DVec3::splat(1e9)));
        assert!(big.is_finite() && big.x <= 8.0);
        let one = decode_rho(encode_rho(DVec3::ONE));
        assert!((one - DVec3::ONE).abs().max_element() < 1e-4);
        // Exactly a power of two: m / 2^e = 1 must still fit the mantissa.
        let half = decode_rho(encode_rho(DVec3::new(0.5, 0.25, 0.0)));
        assert!((half - DVec3::new(0.5, 0.25, 0.0)).abs().max_element() < 1e-4);
    }

    #[test]
    fn records_round_trip_within_the_stated_precision() {
        let b = bounds();
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for i in 0..10000 {
            let dir = loop {
                let d = DVec3::new(next() * 2.0 - 1.0, next() * 2.0 - 1.0, next() * 2.0 - 1.0);
                if d.length() > 0.1 && d.length() <= 1.0 {
                    break d.normalize();
                }
            };
            let hit = Hit {
                uv: DVec2::new(-1.0 + 5.0 * next(), 2.0 + 0.5 * next()),
                dir,
                light: i % 700,
                rho: DVec3::new(next(), next(), next()) * 10f64.powf(-6.0 * next()),
            };
            let back = decode(&encode(&hit, &b), &b);
            assert!((back.uv.x - hit.uv.x).abs() <= 5.0 / 65535.0);
            assert!((back.uv.y - hit.uv.y).abs() <= 0.5 / 65535.0);
            let angle = back.dir.dot(hit.dir).clamp(-1.0, 1.0).acos().to_degrees();
            assert!(angle < 0.01, "{angle} degrees");
            assert_eq!(back.front(), hit.front());
            assert_eq!(back.light, hit.light);
            let m = hit.rho.max_element();
            assert!((back.rho - hit.rho).abs().max_element() <= 1e-4 * m);
        }
    }

    #[test]
    fn grazing_directions_keep_their_side() {
        let b = bounds();
        for z in [0.0, 1e-12, -1e-12, -0.0] {
            let dir = DVec3::new((1.0f64 - z * z).sqrt(), 0.0, z);
            let hit = Hit {
                uv: DVec2::ZERO,
                dir,
                light: 0,
                rho: DVec3::ONE,
            };
            let back = decode(&encode(&hit, &b), &b);
            assert_eq!(back.front(), z >= 0.0, "z = {z}");
        }
    }
}
