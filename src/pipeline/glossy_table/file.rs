//! The glossy table's file: the bytes of one [`GlossyTable`].
//!
//! Layout, all little-endian (72-byte header, body, 4-byte trailer):
//!
//! | bytes | field |
//! |---|---|
//! | 4 | magic `PSGT` |
//! | 2 | format version ([`FORMAT_VERSION`]) |
//! | 2 | flags, 0 |
//! | 4 | direction layout: 0 equal-area, 1 lat-long |
//! | 4 + 4 | direction grid size na, nb |
//! | 4 + 4 | spatial lattice size nu, nv |
//! | 4 x 8 | chart bounds min.x, min.y, max.x, max.y (f64, metres) |
//! | 3 x 4 | largest value of each channel (f32) |
//! | nu nv na nb x 3 x 2 | values, point-major then direction, each channel relative to its largest in the function files' 16-bit code |
//! | 4 | CRC-32 (IEEE) of everything before it |
//!
//! Decoding checks the magic, version, flags, sizes against the length (so no allocation
//! exceeds the input), the checksum, the maxima and every code. Garbage gives a
//! [`TableError`], never a panic.

use glam::DVec2;

use super::{DirectionGrid, DirectionLayout, GlossyTable, MAX_PER_AXIS, SpatialLattice};
use crate::pipeline::mesh::UNIT_ONE;
use crate::scene::surface::ChartBounds;

/// First four bytes of a table file.
pub const MAGIC: [u8; 4] = *b"PSGT";

/// The format version written, and the only one read.
pub const FORMAT_VERSION: u16 = 1;

const HEADER: usize = 72;

/// Largest spatial lattice side a file may declare.
const MAX_LATTICE: u32 = 1 << 16;

/// Why table bytes do not decode.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TableError {
    /// Fewer bytes than a header and checksum.
    #[error("glossy table file too short: {0} bytes")]
    TooShort(usize),
    /// The first bytes are not [`MAGIC`].
    #[error("not a glossy table file (bad magic)")]
    BadMagic,
    /// A format version this build does not read.
    #[error("unsupported glossy table file version {0}")]
    UnsupportedVersion(u16),
    /// The length does not match the sizes in the header.
    #[error("glossy table file length {actual} does not match its header ({expected} bytes)")]
    Length {
        /// Length the header implies.
        expected: u64,
        /// Length found.
        actual: usize,
    },
    /// The stored CRC-32 does not match the content.
    #[error("glossy table checksum mismatch (stored {stored:08x}, computed {computed:08x})")]
    Checksum {
        /// CRC-32 in the file.
        stored: u32,
        /// CRC-32 of the content.
        computed: u32,
    },
    /// The content decodes but does not describe a valid table.
    #[error("invalid glossy table: {0}")]
    Invalid(String),
}

impl GlossyTable {
    /// The table's file (module doc). Decoding gives back the same table.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(HEADER + self.codes.len() * 6 + 4);
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&0u16.to_le_bytes());
        let layout: u32 = match self.dirs.layout {
            DirectionLayout::EqualArea => 0,
            DirectionLayout::LatLong => 1,
        };
        for x in [
            layout,
            self.dirs.na as u32,
            self.dirs.nb as u32,
            self.lattice.nu as u32,
            self.lattice.nv as u32,
        ] {
            out.extend_from_slice(&x.to_le_bytes());
        }
        let b = self.lattice.bounds;
        for x in [b.min.x, b.min.y, b.max.x, b.max.y] {
            out.extend_from_slice(&x.to_le_bytes());
        }
        for x in self.max {
            out.extend_from_slice(&x.to_le_bytes());
        }
        for c in &self.codes {
            for x in c {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    /// Decodes [`GlossyTable::to_bytes`].
    ///
    /// # Errors
    /// [`TableError`] for anything but a valid table file; never panics.
    pub fn from_bytes(bytes: &[u8]) -> Result<GlossyTable, TableError> {
        if bytes.len() < HEADER + 4 {
            return Err(TableError::TooShort(bytes.len()));
        }
        if bytes[..4] != MAGIC {
            return Err(TableError::BadMagic);
        }
        let u16_at = |at: usize| u16::from_le_bytes([bytes[at], bytes[at + 1]]);
        let u32_at = |at: usize| {
            u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
        };
        let f64_at = |at: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&bytes[at..at + 8]);
            f64::from_le_bytes(b)
        };
        let version = u16_at(4);
        if version != FORMAT_VERSION {
            return Err(TableError::UnsupportedVersion(version));
        }
        let flags = u16_at(6);
        let (layout, na, nb, nu, nv) = (u32_at(8), u32_at(12), u32_at(16), u32_at(20), u32_at(24));
        let values = na as u64 * nb as u64 * nu as u64 * nv as u64;
        let expected = HEADER as u64 + values * 6 + 4;
        if expected != bytes.len() as u64 {
            return Err(TableError::Length {
                expected,
                actual: bytes.len(),
            });
        }
        let body = bytes.len() - 4;
        let (stored, computed) = (u32_at(body), crc32fast::hash(&bytes[..body]));
        if stored != computed {
            return Err(TableError::Checksum { stored, computed });
        }
        if flags != 0 {
            return Err(TableError::Invalid(format!("unknown flags {flags:#06x}")));
        }
        let layout = match layout {
            0 => DirectionLayout::EqualArea,
            1 => DirectionLayout::LatLong,
            k => return Err(TableError::Invalid(format!("unknown direction layout {k}"))),
        };
        let most = MAX_PER_AXIS as u32;
        if !(2..=most).contains(&na) || !(2..=most).contains(&nb) {
            return Err(TableError::Invalid(format!("direction grid {na} x {nb}")));
        }
        if !(2..=MAX_LATTICE).contains(&nu) || !(2..=MAX_LATTICE).contains(&nv) {
            return Err(TableError::Invalid(format!("lattice {nu} x {nv}")));
        }
        let bounds = ChartBounds {
            min: DVec2::new(f64_at(28), f64_at(36)),
            max: DVec2::new(f64_at(44), f64_at(52)),
        };
        let lattice = SpatialLattice::new(bounds, nu as usize, nv as usize).ok_or_else(|| {
            TableError::Invalid(format!(
                "chart bounds {:?}..{:?} have no extent",
                bounds.min, bounds.max
            ))
        })?;
        let max = [60, 64, 68].map(|at| f32::from_bits(u32_at(at)));
        if !max.iter().all(|m| m.is_finite() && *m >= 0.0) {
            return Err(TableError::Invalid(format!("channel maxima {max:?}")));
        }
        let mut codes = Vec::with_capacity(values as usize);
        for (k, c) in bytes[HEADER..body].chunks_exact(6).enumerate() {
            let v = [0, 2, 4].map(|o| u16::from_le_bytes([c[o], c[o + 1]]));
            if v.iter().any(|&x| x > UNIT_ONE) {
                return Err(TableError::Invalid(format!(
                    "value {k} codes {v:?} exceed 1.0"
                )));
            }
            codes.push(v);
        }
        Ok(GlossyTable {
            lattice,
            dirs: DirectionGrid {
                layout,
                na: na as usize,
                nb: nb as usize,
            },
            max,
            codes,
        })
    }
}

#[cfg(test)]
mod tests {
    use glam::DVec3;

    use super::*;

    fn table(layout: DirectionLayout) -> GlossyTable {
        let lattice = SpatialLattice::new(
            ChartBounds {
                min: DVec2::new(-2.0, 1.0),
                max: DVec2::new(3.0, 1.5),
            },
            3,
            2,
        )
        .unwrap();
        let dirs = DirectionGrid::with_spacing(layout, 0.7);
        let d: Vec<[f32; 3]> = (0..6 * 3)
            .map(|i| [i as f32, 0.5, (i % 4) as f32 * 1e-3])
            .collect();
        GlossyTable::build(lattice, 3, &d, dirs, |w, out| {
            out.clear();
            out.extend([(0, 1.0 + w.z), (2, w.x.abs())]);
        })
    }

    #[test]
    fn tables_round_trip_exactly() {
        for layout in [DirectionLayout::EqualArea, DirectionLayout::LatLong] {
            let t = table(layout);
            let back = GlossyTable::from_bytes(&t.to_bytes()).unwrap();
            assert_eq!(back, t);
            assert_eq!(
                back.lookup(DVec2::new(0.1, 1.2), DVec3::new(0.3, 0.2, 0.9).normalize()),
                t.lookup(DVec2::new(0.1, 1.2), DVec3::new(0.3, 0.2, 0.9).normalize())
            );
        }
    }

    #[test]
    fn damaged_files_are_refused_without_panicking() {
        let b = table(DirectionLayout::EqualArea).to_bytes();
        assert!(matches!(
            GlossyTable::from_bytes(&b[..b.len() - 1]),
            Err(TableError::Length { .. })
        ));
        assert!(matches!(
            GlossyTable::from_bytes(&b[..10]),
            Err(TableError::TooShort(10))
        ));
        let mut bad = b.clone();
        bad[0] = b'X';
        assert_eq!(GlossyTable::from_bytes(&bad), Err(TableError::BadMagic));
        // A flipped bit anywhere past the magic is caught (checksum or header checks).
        for at in (4..b.len()).step_by(7) {
            let mut bad = b.clone();
            bad[at] ^= 0x10;
            assert!(GlossyTable::from_bytes(&bad).is_err(), "byte {at}");
        }
        // A valid checksum over an invalid code.
        let mut bad = b.clone();
        let body = bad.len() - 4;
        bad[HEADER..HEADER + 2].copy_from_slice(&u16::MAX.to_le_bytes());
        let crc = crc32fast::hash(&bad[..body]);
        bad[body..].copy_from_slice(&crc.to_le_bytes());
        assert!(matches!(
            GlossyTable::from_bytes(&bad),
            Err(TableError::Invalid(_))
        ));
        // Sizes whose product overflows a small length are a length error, not an
        // allocation.
        let mut huge = b.clone();
        huge[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(matches!(
            GlossyTable::from_bytes(&huge),
            Err(TableError::Length { .. })
        ));
    }
}
