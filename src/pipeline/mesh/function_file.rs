//! The function file: the byte encoding of one [`IrradianceMesh`] (PAPER-NOTES.md: "each
//! stored grid keeps its maximum RGB value and every sample relative to it in 3 x 2 bytes").
//!
//! Layout, all little-endian (68-byte header, body, 4-byte trailer):
//!
//! | bytes | field |
//! |---|---|
//! | 4 | magic `PSMF` |
//! | 2 | format version ([`FORMAT_VERSION`]) |
//! | 2 | flags, 0 |
//! | 4 + 4 | lattice size nu, nv |
//! | 4 x 8 | chart bounds min.x, min.y, max.x, max.y (f64, metres) |
//! | 4 + 4 | vertex count n, triangle count m |
//! | 3 x 4 | maximum of each channel over the vertices (f32) |
//! | n x 2 x 2 | vertex lattice indices i, j (u16: exact) |
//! | n x 3 x 2 | vertex values, each channel relative to its maximum (u16 code below) |
//! | m x 3 x 4 | triangles, counter-clockwise vertex indices (u32) |
//! | 4 | CRC-32 (IEEE) of everything before it |
//!
//! Value code. Each channel keeps its own maximum (a dim blue channel beside a bright red
//! one keeps its precision), and `x = value / max` in [0, 1] is stored as a small unsigned
//! float rather than linearly: 5 exponent bits and 11 mantissa bits, `x = 1.m * 2^(e - 31)`
//! for e >= 1 and `x = m * 2^-41` for e = 0, with 1.0 the code `31 << 11`. The relative error
//! is at most 2^-12 = 2.4e-4 for every x >= 2^-30 (a linear u16 would give 0.8% at 1e-3 of
//! the maximum and 8% at 1e-4); the maximum itself and 0 are exact.
//!
//! Decoding checks everything: magic, version, flags, the length against the counts (so no
//! allocation exceeds the input), the checksum, the codes, then every mesh invariant
//! ([`IrradianceMesh::new`]). Garbage gives a [`MeshError`], never a panic.

use glam::DVec2;

use super::{IrradianceMesh, MeshError};
use crate::scene::surface::ChartBounds;

/// First four bytes of a function file.
pub const MAGIC: [u8; 4] = *b"PSMF";

/// The format version written, and the only one read.
pub const FORMAT_VERSION: u16 = 1;

/// Bytes before the vertex data.
const HEADER: usize = 68;

/// The code of x = 1.0 (the largest valid code).
const ONE: u16 = 31 << 11;

/// [`ONE`], for other files that use the code.
pub(crate) const UNIT_ONE: u16 = ONE;

/// Encodes `x` in [0, 1] (clamped; NaN as 0) as the 16-bit unsigned float of the module doc,
/// rounding to nearest.
pub(crate) fn encode_unit(x: f32) -> u16 {
    if x.is_nan() || x <= 0.0 {
        return 0;
    }
    if x >= 1.0 {
        return ONE;
    }
    let bits = x.to_bits();
    if bits >> 23 > 96 {
        // Normal range x >= 2^-30: rebias the exponent (127 -> 31) and round off 12 bits;
        // a mantissa carry moves into the exponent, as it should.
        let t = bits - (96 << 23);
        (((t + 0x800) >> 12) as u16).min(ONE)
    } else {
        // Subnormal range: steps of 2^-41.
        (x as f64 * 2f64.powi(41)).round() as u16
    }
}

/// Decodes a code of [`encode_unit`] (exact in f32).
pub(crate) fn decode_unit(c: u16) -> f32 {
    let (e, m) = ((c >> 11) as u32, (c & 0x7ff) as u32);
    if e == 0 {
        m as f32 * 2f32.powi(-41)
    } else {
        f32::from_bits(((e + 96) << 23) | (m << 12))
    }
}

/// CRC-32 (IEEE) of `bytes`, the checksum every function file ends with.
pub(crate) fn crc32(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

/// A little-endian reader over a slice whose length was checked beforehand.
struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        out.copy_from_slice(&self.b[self.at..self.at + N]);
        self.at += N;
        out
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
}

impl IrradianceMesh {
    /// Encodes the mesh as a function file (layout and value code in the module doc of
    /// function_file.rs). Values come back from [`IrradianceMesh::from_bytes`] within a
    /// relative 2.4e-4 of themselves (exactly for 0 and each channel's maximum); everything
    /// else is exact.
    pub fn to_bytes(&self) -> Vec<u8> {
        let n = self.vertices.len();
        let mut out = Vec::with_capacity(HEADER + n * 10 + self.triangles.len() * 12 + 4);
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&0u16.to_le_bytes());
        out.extend_from_slice(&self.nu.to_le_bytes());
        out.extend_from_slice(&self.nv.to_le_bytes());
        for x in [
            self.bounds.min.x,
            self.bounds.min.y,
            self.bounds.max.x,
            self.bounds.max.y,
        ] {
            out.extend_from_slice(&x.to_le_bytes());
        }
        out.extend_from_slice(&(n as u32).to_le_bytes());
        out.extend_from_slice(&(self.triangles.len() as u32).to_le_bytes());
        let max = [0, 1, 2].map(|c| self.values.iter().map(|v| v[c]).fold(0.0f32, f32::max));
        for m in max {
            out.extend_from_slice(&m.to_le_bytes());
        }
        for &[i, j] in &self.vertices {
            out.extend_from_slice(&i.to_le_bytes());
            out.extend_from_slice(&j.to_le_bytes());
        }
        for v in &self.values {
            for c in 0..3 {
                let x = if max[c] > 0.0 {
                    (v[c] as f64 / max[c] as f64) as f32
                } else {
                    0.0
                };
                out.extend_from_slice(&encode_unit(x).to_le_bytes());
            }
        }
        for t in &self.triangles {
            for k in t {
                out.extend_from_slice(&k.to_le_bytes());
            }
        }
        let crc = crc32(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    /// Decodes a function file written by [`IrradianceMesh::to_bytes`] and builds its
    /// lookup index.
    ///
    /// # Errors
    /// [`MeshError::TooShort`], [`MeshError::BadMagic`], [`MeshError::UnsupportedVersion`],
    /// [`MeshError::Length`] (counts disagree with the size), [`MeshError::Checksum`], or
    /// [`MeshError::Invalid`] (flags, maxima, codes, or a mesh invariant). Never panics.
    pub fn from_bytes(bytes: &[u8]) -> Result<IrradianceMesh, MeshError> {
        // Header, length and checksum first.
        if bytes.len() < HEADER + 4 {
            return Err(MeshError::TooShort(bytes.len()));
        }
        if bytes[..4] != MAGIC {
            return Err(MeshError::BadMagic);
        }
        let mut r = Reader { b: bytes, at: 4 };
        let version = r.u16();
        if version != FORMAT_VERSION {
            return Err(MeshError::UnsupportedVersion(version));
        }
        let flags = r.u16();
        let (nu, nv) = (r.u32(), r.u32());
        let [x0, y0, x1, y1] = [r.f64(), r.f64(), r.f64(), r.f64()];
        let (n, m) = (r.u32() as usize, r.u32() as usize);
        let expected = HEADER as u64 + n as u64 * 10 + m as u64 * 12 + 4;
        if expected != bytes.len() as u64 {
            return Err(MeshError::Length {
                expected,
                actual: bytes.len(),
            });
        }
        let body = bytes.len() - 4;
        let stored = u32::from_le_bytes([
            bytes[body],
            bytes[body + 1],
            bytes[body + 2],
            bytes[body + 3],
        ]);
        let computed = crc32(&bytes[..body]);
        if stored != computed {
            return Err(MeshError::Checksum { stored, computed });
        }
        if flags != 0 {
            return Err(MeshError::Invalid(format!("unknown flags {flags:#06x}")));
        }
        let max = [r.f32(), r.f32(), r.f32()];
        if !max.iter().all(|m| m.is_finite() && *m >= 0.0) {
            return Err(MeshError::Invalid(format!("channel maxima {max:?}")));
        }

        // Body.
        let vertices: Vec<[u16; 2]> = (0..n).map(|_| [r.u16(), r.u16()]).collect();
        let mut values = Vec::with_capacity(n);
        for k in 0..n {
            let codes = [r.u16(), r.u16(), r.u16()];
            if codes.iter().any(|&c| c > ONE) {
                return Err(MeshError::Invalid(format!(
                    "vertex {k} value codes {codes:?} exceed 1.0"
                )));
            }
            values.push([0, 1, 2].map(|c| decode_unit(codes[c]) * max[c]));
        }
        let triangles: Vec<[u32; 3]> = (0..m).map(|_| [r.u32(), r.u32(), r.u32()]).collect();
        let bounds = ChartBounds {
            min: DVec2::new(x0, y0),
            max: DVec2::new(x1, y1),
        };
        IrradianceMesh::new(bounds, nu, nv, vertices, values, triangles)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_code_is_monotone_exact_at_ends_and_precise() {
        assert_eq!(encode_unit(0.0), 0);
        assert_eq!(encode_unit(f32::NAN), 0);
        assert_eq!(encode_unit(1.0), ONE);
        assert_eq!(encode_unit(2.0), ONE);
        assert_eq!(decode_unit(ONE), 1.0);
        let mut prev = -1.0f32;
        for c in 0..=ONE {
            let x = decode_unit(c);
            assert!(x > prev, "code {c}");
            assert_eq!(encode_unit(x), c, "code {c} round trip");
            prev = x;
        }
        // Relative precision over six decades, and the absolute floor below 2^-30.
        let mut x = 1e-6f64;
        while x <= 1.0 {
            let y = decode_unit(encode_unit(x as f32)) as f64;
            assert!(((y - x) / x).abs() <= 2.45e-4, "x {x} -> {y}");
            x *= 1.001;
        }
        let tiny = 3e-11f32;
        assert!((decode_unit(encode_unit(tiny)) - tiny).abs() <= 2f32.powi(-42));
    }

    #[test]
    fn crc32_matches_the_standard_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }
}
