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
//! | 4..8 | direction | u32: bit 31 the side (1 = back), bits 0..16 and 16..31 the hemi-octahedral coordinates a, b of the incoming direction (16 and 15 bits) | better than 0.005 degrees |
//! | 8..10 | light | u16: bits 0..15 the light index, bit 15 set when the photon came straight from the light ([`Hit::direct`]) | exact |
//! | 10..16 | rho | RGB with a shared exponent: 6-bit exponent, 3 x 14-bit mantissas | 6e-5 of the largest channel, any magnitude from 2^-60 to 8 |
//!
//! The direction's hemisphere is folded onto the square by the hemi-octahedral map
//! (Cigolle et al. 2014, "A Survey of Efficient Representations for Independent Unit
//! Vectors", section 3.3): `p = (x, y) / (|x| + |y| + |z|)` lies in the diamond
//! `|p_x| + |p_y| <= 1`, and `(a, b) = (p_x + p_y, p_x - p_y)` in `[-1, 1]^2`. No
//! trigonometry (acos and atan2 were 8% of photon tracing), and the side is an explicit bit,
//! so a grazing photon can never change sides in quantisation.

use glam::{DVec2, DVec3};

use crate::scene::surface::ChartBounds;

/// Bytes per stored hit.
pub const HIT_BYTES: usize = 16;

/// Lights a record can name (bit 15 of the light word is the direct flag).
pub const MAX_LIGHTS: usize = 1 << 15;

/// The direct flag of the light word.
const LIGHT_DIRECT: u64 = 1 << 15;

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
    /// `true` when the photon came straight from its light: no scattering event (diffuse,
    /// glossy, mirror or glass) before this hit; passing through the back of a one-sided
    /// surface is none. Exact direct light ([`crate::pipeline::params::DirectLight::Exact`])
    /// computes these hits' irradiance with shadow rays and leaves them out of the density.
    pub direct: bool,
    /// RGB attenuation: the product of the scattering weights met on the way (>= 0).
    pub rho: DVec3,
}

impl Hit {
    /// `true` when the photon arrived on the front side.
    pub fn front(&self) -> bool {
        self.dir.z > 0.0
    }
}

/// A chart rectangle prepared for quantising coordinates to u16: per axis its lower edge
/// and `65535 / extent` (0 for a zero or non-finite extent, which has nothing to resolve),
/// so that a hit's coordinate costs a multiply instead of a division and the range checks
/// of every record. Made once per surface ([`crate::pipeline::trace::TraceContext`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChartQuantiser {
    lo: DVec2,
    scale: DVec2,
}

impl ChartQuantiser {
    /// The quantiser of `bounds`.
    pub fn new(bounds: &ChartBounds) -> ChartQuantiser {
        // Guard: the division only for a positive finite extent.
        let scale = |lo: f64, hi: f64| {
            let w = hi - lo;
            if w > 0.0 && w.is_finite() {
                65535.0 / w
            } else {
                0.0
            }
        };
        ChartQuantiser {
            lo: DVec2::new(
                if bounds.min.x.is_finite() {
                    bounds.min.x
                } else {
                    0.0
                },
                if bounds.min.y.is_finite() {
                    bounds.min.y
                } else {
                    0.0
                },
            ),
            scale: DVec2::new(
                scale(bounds.min.x, bounds.max.x),
                scale(bounds.min.y, bounds.max.y),
            ),
        }
    }

    /// `(u, v)` quantised onto the rectangle: clamped to its edges, NaN to the lower edge.
    #[inline]
    #[expect(
        clippy::manual_clamp,
        reason = "max/min, not clamp: clamp passes NaN through, max turns it into the lower edge"
    )]
    fn quantise(&self, uv: DVec2) -> (u16, u16) {
        // f64::max returns the number where the other operand is NaN: NaN becomes 0.
        let q = |x: f64, lo: f64, s: f64| round_to_u16(((x - lo) * s).max(0.0).min(65535.0));
        (
            q(uv.x, self.lo.x, self.scale.x),
            q(uv.y, self.lo.y, self.scale.y),
        )
    }
}

/// `round(t)` for `t` in `[0, 65535]` (a single truncating conversion; halves round up).
#[inline]
fn round_to_u16(t: f64) -> u16 {
    truncate_in_range(t + 0.5) as u16
}

/// `t as i32` for a `t` that the caller has clamped into `[0, 2^31)` (so not NaN either),
/// by the one truncating conversion: `as` adds a saturation and a NaN select around it,
/// four instructions per conversion that the clamps make dead (seven conversions a hit).
/// Outside that range the result is unspecified but no undefined behaviour: the
/// instruction's "integer indefinite" `i32::MIN`.
#[inline(always)]
fn truncate_in_range(t: f64) -> i32 {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_cvttsd_si32, _mm_set_sd};
        // SAFETY: SSE2 is part of the x86_64 baseline, so these intrinsics are always
        // available; they only move and convert a register value.
        unsafe { _mm_cvttsd_si32(_mm_set_sd(t)) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        t as i32
    }
}

fn dequantise(q: u16, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * (q as f64 / 65535.0)
}

/// `2^e` for `e` in the normal range (|e| <= 1022), built from its bits.
fn pow2(e: i32) -> f64 {
    f64::from_bits(((1023 + e) as u64) << 52)
}

/// Bits of the hemi-octahedral `b` coordinate (`a` has 16).
const DIR_B_BITS: u32 = 15;
const DIR_A_MAX: f64 = 65535.0;
const DIR_B_MAX: f64 = ((1u32 << DIR_B_BITS) - 1) as f64;
/// The side bit of the direction word.
const DIR_BACK: u32 = 1 << 31;

/// Encodes a unit direction (local frame) as the side bit plus its hemi-octahedral
/// coordinates. The front is `z >= 0` (so `-0.0` is the front, as [`Hit::front`] decodes).
#[expect(
    clippy::manual_clamp,
    reason = "max/min, not clamp: clamp passes NaN through, max turns it into -1"
)]
fn encode_dir(d: DVec3) -> u32 {
    let back = d.z < 0.0 || d.z.is_nan();
    let l1 = d.x.abs() + d.y.abs() + d.z.abs();
    // Guard: the division only for a positive finite L1 norm; a zero or non-finite
    // direction has no hemisphere point, and the normal stands in.
    let (px, py) = if l1 > 0.0 && l1 < f64::INFINITY {
        let inv = 1.0 / l1;
        (d.x * inv, d.y * inv)
    } else {
        (0.0, 0.0)
    };
    // NaN becomes -1 (code 0).
    let q = |t: f64, max: f64| round_to_u16((t.max(-1.0).min(1.0) + 1.0) * (0.5 * max)) as u32;
    let a = q(px + py, DIR_A_MAX);
    let b = q(px - py, DIR_B_MAX);
    a | (b << 16) | if back { DIR_BACK } else { 0 }
}

/// Decodes [`encode_dir`]: a unit vector whose `z` has the stored side's sign, strictly
/// (a direction in the tangent plane decodes with `|z| = 1e-9` toward its side).
fn decode_dir(w: u32) -> DVec3 {
    let a = (w & 0xffff) as f64 / DIR_A_MAX * 2.0 - 1.0;
    let b = ((w >> 16) & ((1 << DIR_B_BITS) - 1)) as f64 / DIR_B_MAX * 2.0 - 1.0;
    let (px, py) = (0.5 * (a + b), 0.5 * (a - b));
    // |px| + |py| = max(|a|, |b|) <= 1, so z >= 0; the floor keeps the side visible.
    let z = (1.0 - px.abs() - py.abs()).max(1e-9);
    let side = if w & DIR_BACK != 0 { -1.0 } else { 1.0 };
    // The length is at least 1/sqrt(3): the division is safe.
    DVec3::new(px, py, side * z).normalize()
}

/// Encodes an RGB attenuation with a shared exponent (6 bytes).
pub fn encode_rho(rho: DVec3) -> [u8; 6] {
    let b = rho_bits(rho).to_le_bytes();
    [b[0], b[1], b[2], b[3], b[4], b[5]]
}

/// [`encode_rho`] as the low 48 bits of a u64.
#[inline]
fn rho_bits(rho: DVec3) -> u64 {
    // max with 0 turns negative and NaN channels into 0 (f64::max returns the number).
    let (r, g, b) = (rho.x.max(0.0), rho.y.max(0.0), rho.z.max(0.0));
    let m = r.max(g).max(b);
    // Guard: zero, denormal-tiny and non-finite attenuations encode as exact zero.
    if !(m > pow2(-RHO_BIAS) && m < f64::INFINITY) {
        return 0;
    }
    // m / 2^e in (0.5, 1]: e = ceil(log2 m), read off the bits (m is normal and positive
    // here), clamped to the representable range.
    let bits = m.to_bits();
    let exp = ((bits >> 52) & 0x7ff) as i32 - 1023;
    let e = exp + i32::from(bits & ((1u64 << 52) - 1) != 0);
    let e = e.clamp(-RHO_BIAS, 63 - RHO_BIAS);
    let scale = pow2(-e) * RHO_MAX_MANTISSA;
    // Every product is in [0, 2^66] (m <= 2^e unless e was clamped at 3); min caps it at
    // the largest mantissa before the conversion, which then truncates in range (c >= 0
    // and not NaN, from the max above).
    let q = |c: f64| truncate_in_range((c * scale + 0.5).min(RHO_MAX_MANTISSA)) as u64;
    ((e + RHO_BIAS) as u64) | (q(r) << 6) | (q(g) << (6 + RHO_BITS)) | (q(b) << (6 + 2 * RHO_BITS))
}

/// Decodes [`encode_rho`].
pub fn decode_rho(b: [u8; 6]) -> DVec3 {
    let bits = u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], 0, 0]);
    let e = (bits & 63) as i32 - RHO_BIAS;
    let mask = (1u64 << RHO_BITS) - 1;
    let scale = pow2(e) / RHO_MAX_MANTISSA;
    DVec3::new(
        ((bits >> 6) & mask) as f64,
        ((bits >> (6 + RHO_BITS)) & mask) as f64,
        ((bits >> (6 + 2 * RHO_BITS)) & mask) as f64,
    ) * scale
}

/// Encodes a hit for a surface with chart `bounds`.
///
/// Preconditions: `hit.light < MAX_LIGHTS` (larger indices clamp to the last); `hit.dir` non-zero (its length does not
/// matter: the direction is stored by its L1-normalised point). Coordinates outside the
/// chart are clamped onto it.
pub fn encode(hit: &Hit, bounds: &ChartBounds) -> [u8; HIT_BYTES] {
    encode_parts(
        hit.uv,
        hit.dir,
        hit.light,
        hit.direct,
        hit.rho,
        &ChartQuantiser::new(bounds),
    )
}

/// [`encode`] of a hit given by its parts, with its chart's quantiser made beforehand (the
/// tracer's path: one quantiser per surface, and no `Hit` to build).
#[inline]
pub fn encode_parts(
    uv: DVec2,
    dir: DVec3,
    light: u32,
    direct: bool,
    rho: DVec3,
    chart: &ChartQuantiser,
) -> [u8; HIT_BYTES] {
    let (u, v) = chart.quantise(uv);
    let light = light.min(MAX_LIGHTS as u32 - 1) as u64 | if direct { LIGHT_DIRECT } else { 0 };
    let low = u64::from(u) | u64::from(v) << 16 | u64::from(encode_dir(dir)) << 32;
    let high = light | rho_bits(rho) << 16;
    (u128::from(low) | u128::from(high) << 64).to_le_bytes()
}

/// Decodes [`encode`].
pub fn decode(b: &[u8; HIT_BYTES], bounds: &ChartBounds) -> Hit {
    let r16 = |i: usize| u16::from_le_bytes([b[i], b[i + 1]]);
    let u = dequantise(r16(0), bounds.min.x, bounds.max.x);
    let v = dequantise(r16(2), bounds.min.y, bounds.max.y);
    let dir = decode_dir(u32::from_le_bytes([b[4], b[5], b[6], b[7]]));
    Hit {
        uv: DVec2::new(u, v),
        dir,
        light: u32::from(r16(8)) & (MAX_LIGHTS as u32 - 1),
        direct: u64::from(r16(8)) & LIGHT_DIRECT != 0,
        rho: decode_rho([b[10], b[11], b[12], b[13], b[14], b[15]]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_to_u16_matches_round() {
        for x in [
            0.0, 0.5, 1.5, 2.5, 0.49, 65534.5, 65535.0, 3.999_999, 12345.5,
        ] {
            assert_eq!(round_to_u16(x), x.round() as u16, "{x}");
        }
    }

    /// The quantiser is the rounded, clamped position in the rectangle (within one code
    /// where the product and the quotient round differently), NaN goes to the lower edge,
    /// and a degenerate rectangle maps everything to 0.
    #[test]
    fn chart_quantiser_clamps_and_rounds() {
        let b = bounds();
        let q = ChartQuantiser::new(&b);
        let mut rng = crate::geom::rng::Rng::new(9, 0, 0);
        for _ in 0..100_000 {
            let uv = b.min + (b.max - b.min) * (rng.next_2d_f64() * 1.2 - DVec2::splat(0.1));
            let want = |x: f64, lo: f64, hi: f64| {
                (((x - lo) / (hi - lo)).clamp(0.0, 1.0) * 65535.0).round() as i32
            };
            let (u, v) = q.quantise(uv);
            assert!(
                (i32::from(u) - want(uv.x, b.min.x, b.max.x)).abs() <= 1,
                "{uv}"
            );
            assert!(
                (i32::from(v) - want(uv.y, b.min.y, b.max.y)).abs() <= 1,
                "{uv}"
            );
        }
        assert_eq!(q.quantise(b.min), (0, 0));
        assert_eq!(q.quantise(b.max), (65535, 65535));
        assert_eq!(q.quantise(DVec2::splat(f64::NAN)), (0, 0));
        assert_eq!(
            q.quantise(DVec2::new(f64::INFINITY, f64::NEG_INFINITY)),
            (65535, 0)
        );
        for degenerate in [
            ChartBounds {
                min: DVec2::ONE,
                max: DVec2::ONE,
            },
            ChartBounds {
                min: DVec2::ONE,
                max: DVec2::ZERO,
            },
            ChartBounds {
                min: DVec2::splat(f64::NEG_INFINITY),
                max: DVec2::ONE,
            },
            ChartBounds {
                min: DVec2::splat(f64::NAN),
                max: DVec2::splat(f64::NAN),
            },
        ] {
            let q = ChartQuantiser::new(&degenerate);
            for uv in [DVec2::ZERO, DVec2::splat(1e300), DVec2::splat(f64::NAN)] {
                assert_eq!(q.quantise(uv), (0, 0), "{degenerate:?} {uv}");
            }
        }
    }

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
        // Beyond the largest exponent every channel saturates at the largest mantissa
        // before its conversion: 8 for any magnitude (2^66 and above included, past what
        // an i64 holds), and a small channel beside it keeps its value.
        for huge in [1e9, 1e20, 1e30, 1e300, f64::MAX] {
            assert_eq!(
                decode_rho(encode_rho(DVec3::splat(huge))),
                DVec3::splat(8.0)
            );
            let mixed = decode_rho(encode_rho(DVec3::new(huge, 1.0, 0.0)));
            assert_eq!(mixed.x, 8.0, "{huge}");
            assert!(
                (mixed.y - 1.0).abs() < 1e-3 && mixed.z == 0.0,
                "{huge}: {mixed}"
            );
        }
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
                direct: i % 3 == 0,
                rho: DVec3::new(next(), next(), next()) * 10f64.powf(-6.0 * next()),
            };
            let back = decode(&encode(&hit, &b), &b);
            assert!((back.uv.x - hit.uv.x).abs() <= 5.0 / 65535.0);
            assert!((back.uv.y - hit.uv.y).abs() <= 0.5 / 65535.0);
            let angle = back.dir.dot(hit.dir).clamp(-1.0, 1.0).acos().to_degrees();
            assert!(angle < 0.005, "{angle} degrees");
            assert_eq!(back.front(), hit.front());
            assert_eq!(back.light, hit.light);
            assert_eq!(back.direct, hit.direct);
            let m = hit.rho.max_element();
            assert!((back.rho - hit.rho).abs().max_element() <= 1e-4 * m);
        }
    }

    #[test]
    fn directions_at_the_poles_axes_and_invalid_input() {
        for d in [
            DVec3::Z,
            -DVec3::Z,
            DVec3::X,
            -DVec3::Y,
            DVec3::new(1.0, 1.0, 0.0).normalize(),
        ] {
            let back = decode_dir(encode_dir(d));
            assert!(
                back.is_normalized() && back.dot(d) > 1.0 - 1e-9,
                "{d} -> {back}"
            );
            assert_eq!(back.z > 0.0, d.z >= 0.0);
        }
        for bad in [
            DVec3::ZERO,
            DVec3::splat(f64::NAN),
            DVec3::splat(f64::INFINITY),
        ] {
            assert!(decode_dir(encode_dir(bad)).is_finite());
        }
        // Every word decodes to a unit vector.
        for w in [0, u32::MAX, 0x7fff_ffff, 0x8000_0000, 0x1234_5678] {
            assert!(decode_dir(w).is_normalized(), "{w:#x}");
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
                direct: false,
                rho: DVec3::ONE,
            };
            let back = decode(&encode(&hit, &b), &b);
            assert_eq!(back.front(), z >= 0.0, "z = {z}");
        }
    }
}
