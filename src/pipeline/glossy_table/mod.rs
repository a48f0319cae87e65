//! The glossy table: the outgoing glossy radiance of a glossy side, precomputed at solve
//! time over its lattice and a set of outgoing directions, so that rendering does a lookup
//! and an interpolation instead of formula 5's sum over the lobe.
//!
//! # What is stored
//!
//! Ward's lobe is fixed per material, so formula 5,
//! `L_o(u, v, w_o) = rho_s E(u, v) sum_c w_c(w_o) D_c(u, v)`, depends on the point only
//! through D and E, and its weights `w_c(w_o)` ([`crate::pipeline::render::glossy::lobe_weights`])
//! only on the outgoing direction. The table holds the ratio
//! `G(u, v, w_o) = L_o / (rho_s E) = sum_c w_c(w_o) D_c(u, v)` (sr^-1) at every point of
//! D's spatial lattice and every direction of a [`DirectionGrid`]. Like D it is a ratio: it
//! does not depend on the photon counts or the lights' powers, and the renderer multiplies
//! it by the stored, border-corrected E, which carries the spatial detail.
//!
//! # Exactness
//!
//! Formula 5 is linear in D, and the renderer reads D bilinearly between its lattice points
//! ([`crate::pipeline::render::glossy::DirectionalSide`]'s dense table). So the table's
//! spatial bilinear interpolation *is* formula 5 at any point, for the table's directions;
//! its only approximations are the interpolation between outgoing directions (bicubic,
//! Catmull-Rom: [`DirectionGrid::taps`]) and its values' 16-bit code (relative 2.4e-4).
//!
//! # Directions
//!
//! [`DirectionLayout::EqualArea`] (the default) maps the hemisphere onto the unit disk with
//! Lambert's azimuthal equal-area projection, `p = (x, y) / sqrt(1 + z)`, smooth everywhere
//! (the pole included) and with cells of equal solid angle, and samples the square
//! `[-1, 1]^2` around the disk at `n x n` cell centres; centres outside the disk take the
//! value of their radial projection onto the rim, so that interpolation near the horizon
//! reads sane values. [`DirectionLayout::LatLong`] samples polar angle x azimuth like D's
//! own grid. `tests/glossy_table.rs` (`measure_table_representations`) compares them, and
//! spherical harmonics, on the real scenes' glossy sides.

pub mod file;

use std::f64::consts::{FRAC_PI_2, TAU};

use glam::{DVec2, DVec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::pipeline::mesh::{decode_unit, encode_unit};
use crate::scene::surface::ChartBounds;

/// A regular `nu x nv` lattice over a chart rectangle, read bilinearly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpatialLattice {
    /// The rectangle.
    pub bounds: ChartBounds,
    /// Points along u (>= 2).
    pub nu: usize,
    /// Points along v (>= 2).
    pub nv: usize,
    /// Chart units between points, per axis.
    step: DVec2,
    /// Lattice units per chart unit, per axis (`1 / step`).
    to_lattice: DVec2,
}

impl SpatialLattice {
    /// The lattice of `nu x nv` points over `bounds`; `None` under 2 x 2 points or for a
    /// rectangle without positive, finite extent (guard: the spacing is then finite and
    /// positive).
    pub fn new(bounds: ChartBounds, nu: usize, nv: usize) -> Option<SpatialLattice> {
        let ext = bounds.max - bounds.min;
        if nu < 2 || nv < 2 || !(ext.x > 0.0 && ext.y > 0.0 && ext.is_finite()) {
            return None;
        }
        let step = ext / DVec2::new((nu - 1) as f64, (nv - 1) as f64);
        Some(SpatialLattice {
            bounds,
            nu,
            nv,
            step,
            to_lattice: DVec2::ONE / step,
        })
    }

    /// Number of points.
    pub fn points(&self) -> usize {
        self.nu * self.nv
    }

    /// Chart coordinates of point `p` (row by row, `j nu + i`).
    pub fn point(&self, p: usize) -> DVec2 {
        let (i, j) = (p % self.nu, p / self.nu);
        self.bounds.min + self.step * DVec2::new(i as f64, j as f64)
    }

    /// The four points around chart point `uv` and their bilinear weights; `uv` is clamped
    /// onto the rectangle (NaN to its corner).
    #[inline]
    pub fn corners(&self, uv: DVec2) -> ([usize; 4], [f64; 4]) {
        let x = ((uv.x - self.bounds.min.x) * self.to_lattice.x)
            .max(0.0)
            .min((self.nu - 1) as f64);
        let y = ((uv.y - self.bounds.min.y) * self.to_lattice.y)
            .max(0.0)
            .min((self.nv - 1) as f64);
        let (i, j) = ((x as usize).min(self.nu - 2), (y as usize).min(self.nv - 2));
        let (fx, fy) = (x - i as f64, y - j as f64);
        let p = j * self.nu + i;
        (
            [p, p + 1, p + self.nu, p + self.nu + 1],
            [
                (1.0 - fx) * (1.0 - fy),
                fx * (1.0 - fy),
                (1.0 - fx) * fy,
                fx * fy,
            ],
        )
    }
}

/// How a [`DirectionGrid`] lays its outgoing directions over the hemisphere.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DirectionLayout {
    /// Lambert's azimuthal equal-area map onto the unit disk, an `n x n` grid over the
    /// square around it (module comment).
    EqualArea,
    /// Polar angle x azimuth, `n_theta x n_phi` cell centres (azimuth wraps).
    LatLong,
}

/// Most directions per axis a grid may have.
pub const MAX_PER_AXIS: usize = 1024;

/// The outgoing directions of a table and its bilinear interpolation between them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DirectionGrid {
    /// The layout.
    pub layout: DirectionLayout,
    /// Equal-area: cells per side of the square; lat-long: rings of polar angle (>= 2).
    pub na: usize,
    /// Equal-area: as `na`; lat-long: sectors of azimuth (>= 4).
    pub nb: usize,
}

impl DirectionGrid {
    /// The grid of `layout` whose largest spacing is about `spacing` radians: equal-area
    /// `n = ceil(4 / spacing)` (the map's radial scale at the horizon is 2 per unit of the
    /// square, its tangential scale 1: the cells' longest side is `4 / n` there, `2.83 / n`
    /// at the pole); lat-long `ceil(pi/2 / spacing)` rings, four times as many sectors
    /// (the spacing along the horizon). Guard: a non-finite or non-positive spacing gives
    /// the coarsest grid.
    pub fn with_spacing(layout: DirectionLayout, spacing: f64) -> DirectionGrid {
        let per = |len: f64, least: usize| -> usize {
            if spacing.is_finite() && spacing > 0.0 {
                ((len / spacing).ceil() as usize).clamp(least, MAX_PER_AXIS)
            } else {
                least
            }
        };
        match layout {
            DirectionLayout::EqualArea => {
                let n = per(4.0, 2);
                DirectionGrid {
                    layout,
                    na: n,
                    nb: n,
                }
            }
            DirectionLayout::LatLong => {
                let nt = per(FRAC_PI_2, 2);
                DirectionGrid {
                    layout,
                    na: nt,
                    nb: (4 * nt).min(MAX_PER_AXIS),
                }
            }
        }
    }

    /// Number of directions.
    pub fn count(&self) -> usize {
        self.na * self.nb
    }

    /// The direction of grid point `k` (unit, z > 0; row `k / nb`, column `k % nb`).
    pub fn direction(&self, k: usize) -> DVec3 {
        let (a, b) = (k / self.nb, k % self.nb);
        match self.layout {
            DirectionLayout::EqualArea => {
                let n = self.na as f64;
                let p = DVec2::new(
                    -1.0 + (b as f64 + 0.5) * 2.0 / n,
                    -1.0 + (a as f64 + 0.5) * 2.0 / n,
                );
                from_disk(p)
            }
            DirectionLayout::LatLong => {
                let t = (a as f64 + 0.5) * FRAC_PI_2 / self.na as f64;
                let f = (b as f64 + 0.5) * TAU / self.nb as f64;
                let (st, ct) = t.sin_cos();
                let (sf, cf) = f.sin_cos();
                DVec3::new(st * cf, st * sf, ct)
            }
        }
    }

    /// Continuous grid coordinates of unit direction `w` (z >= 0; a negative z is read as
    /// its mirror): column `x`, row `y` (grid point `(a, b)` sits at `(b, a)`), and whether
    /// columns wrap (lat-long's azimuth).
    #[inline]
    fn coords(&self, w: DVec3) -> (f64, f64, bool) {
        match self.layout {
            DirectionLayout::EqualArea => {
                // Guard: 1 + |z| >= 1, so the division is safe.
                let p = DVec2::new(w.x, w.y) / (1.0 + w.z.abs()).sqrt();
                let n = self.na as f64;
                (
                    (p.x + 1.0) * 0.5 * n - 0.5,
                    (p.y + 1.0) * 0.5 * n - 0.5,
                    false,
                )
            }
            DirectionLayout::LatLong => {
                let t = w.z.abs().min(1.0).acos();
                let f = w.y.atan2(w.x).rem_euclid(TAU);
                (
                    f * self.nb as f64 / TAU - 0.5,
                    t * self.na as f64 / FRAC_PI_2 - 0.5,
                    true,
                )
            }
        }
    }

    /// The four grid points around unit direction `w` (z >= 0; a negative z is read as its
    /// mirror) and their bilinear weights.
    #[inline]
    pub fn corners(&self, w: DVec3) -> ([usize; 4], [f64; 4]) {
        let (x, y, wrap) = self.coords(w);
        // Rows (y) always clamp; columns wrap for lat-long's azimuth.
        let y = y.max(0.0).min((self.na - 1) as f64);
        let a = (y as usize).min(self.na - 2);
        let fy = y - a as f64;
        let (b0, b1, fx) = if wrap {
            // Guard: NaN (a NaN direction) becomes column 0.
            let xf = if x.is_finite() { x.floor() } else { 0.0 };
            let fx = if x.is_finite() { x - xf } else { 0.0 };
            let b0 = (xf as i64).rem_euclid(self.nb as i64) as usize;
            (b0, (b0 + 1) % self.nb, fx)
        } else {
            let x = x.max(0.0).min((self.nb - 1) as f64);
            let b = (x as usize).min(self.nb - 2);
            (b, b + 1, x - b as f64)
        };
        let (r0, r1) = (a * self.nb, (a + 1) * self.nb);
        (
            [r0 + b0, r0 + b1, r1 + b0, r1 + b1],
            [
                (1.0 - fx) * (1.0 - fy),
                fx * (1.0 - fy),
                (1.0 - fx) * fy,
                fx * fy,
            ],
        )
    }

    /// The 4 x 4 grid points around unit direction `w` (as [`DirectionGrid::corners`]) and
    /// their bicubic Catmull-Rom weights (summing to 1; some negative), row by row.
    ///
    /// Why cubic: the table's values are smooth lobes in the outgoing direction (D seen
    /// through Ward's lobe, about `2 alpha` wide), and bilinear interpolation at the default
    /// spacing of `alpha / 2` left 2.9% relative RMSE against formula 5 on the figure-3
    /// scene's 4x4 blocks, at the lobes' peaks and in their convex tails; Catmull-Rom is
    /// third order (a tenth of the error of a Gaussian lobe at that spacing) and costs 16
    /// reads instead of 4, not 4 times the memory of a grid twice as fine. Beyond the grid's
    /// edge rows and columns clamp (lat-long columns wrap).
    #[inline]
    pub fn taps(&self, w: DVec3) -> ([usize; 16], [f64; 16]) {
        let (x, y, wrap) = self.coords(w);
        // Guard: NaN becomes point 0; clamped onto the grid like the bilinear corners.
        let clamp_axis = |v: f64, n: usize| -> (i64, f64) {
            let v = if v.is_finite() { v } else { 0.0 };
            let v = v.max(0.0).min((n - 1) as f64);
            let i = (v as usize).min(n - 2);
            (i as i64, v - i as f64)
        };
        let (a, fy) = clamp_axis(y, self.na);
        let (b, fx) = if wrap {
            let x = if x.is_finite() { x } else { 0.0 };
            let xf = x.floor();
            (xf as i64, x - xf)
        } else {
            clamp_axis(x, self.nb)
        };
        let rows = std::array::from_fn::<usize, 4, _>(|r| {
            (a - 1 + r as i64).clamp(0, self.na as i64 - 1) as usize
        });
        let cols = std::array::from_fn::<usize, 4, _>(|c| {
            let j = b - 1 + c as i64;
            if wrap {
                j.rem_euclid(self.nb as i64) as usize
            } else {
                j.clamp(0, self.nb as i64 - 1) as usize
            }
        });
        let (wy, wx) = (catmull_rom(fy), catmull_rom(fx));
        let mut k = [0usize; 16];
        let mut wt = [0.0f64; 16];
        for r in 0..4 {
            for c in 0..4 {
                k[4 * r + c] = rows[r] * self.nb + cols[c];
                wt[4 * r + c] = wy[r] * wx[c];
            }
        }
        (k, wt)
    }
}

/// Catmull-Rom weights of the four points at -1, 0, 1, 2 for a position `t` in [0, 1]
/// between points 0 and 1 (they sum to 1 and interpolate: `t = 0` gives point 0).
#[inline]
fn catmull_rom(t: f64) -> [f64; 4] {
    let (t2, t3) = (t * t, t * t * t);
    [
        0.5 * (-t3 + 2.0 * t2 - t),
        0.5 * (3.0 * t3 - 5.0 * t2 + 2.0),
        0.5 * (-3.0 * t3 + 4.0 * t2 + t),
        0.5 * (t3 - t2),
    ]
}

/// The hemisphere direction of disk point `p` under Lambert's azimuthal equal-area map
/// (`z = 1 - |p|^2`, `(x, y) = p sqrt(2 - |p|^2)`); a point outside the disk is projected
/// radially onto a circle just inside the rim, so that the direction's z stays positive.
pub fn from_disk(p: DVec2) -> DVec3 {
    const RIM: f64 = 1.0 - 1e-6;
    let r2 = p.length_squared();
    let p = if r2 > RIM * RIM {
        // Guard: r2 > 0 here, so the division is safe.
        p * (RIM / r2.sqrt())
    } else {
        p
    };
    let r2 = p.length_squared();
    let xy = p * (2.0 - r2).sqrt();
    DVec3::new(xy.x, xy.y, 1.0 - r2)
}

/// Directions whose weights [`GlossyTable::build`] holds at once.
const BUILD_BLOCK: usize = 512;

/// The outgoing glossy radiance of one side over its lattice and a direction grid, as
/// 16-bit codes relative to each channel's largest value (module comment).
#[derive(Debug, Clone, PartialEq)]
pub struct GlossyTable {
    lattice: SpatialLattice,
    dirs: DirectionGrid,
    /// Largest value of each channel.
    max: [f32; 3],
    /// Per lattice point, per direction: `codes[p * dirs.count() + k]`.
    codes: Vec<[u16; 3]>,
}

impl GlossyTable {
    /// Builds the table of D given at the points of `lattice` (`d[p * cells + c]`, RGB,
    /// sr^-1) with the formula-5 weights of `weights` (called with a unit outgoing
    /// direction of the group frame, it fills (cell, weight) pairs). Directions in parallel
    /// blocks, then points in parallel; deterministic (every value is one sum in a fixed
    /// order). Never NaN, negative or infinite: such sums are stored as 0.
    ///
    /// # Panics
    /// If `d` is not `lattice.points() * cells` long.
    pub fn build<W>(
        lattice: SpatialLattice,
        cells: usize,
        d: &[[f32; 3]],
        dirs: DirectionGrid,
        weights: W,
    ) -> GlossyTable
    where
        W: Fn(DVec3, &mut Vec<(u32, f64)>) + Sync,
    {
        assert_eq!(d.len(), lattice.points() * cells, "D's dense table");
        let (np, nd) = (lattice.points(), dirs.count());
        let mut values = vec![[0.0f32; 3]; np * nd];
        for k0 in (0..nd).step_by(BUILD_BLOCK) {
            let k1 = (k0 + BUILD_BLOCK).min(nd);
            let block: Vec<Vec<(u32, f32)>> = (k0..k1)
                .into_par_iter()
                .map_init(Vec::new, |scratch, k| {
                    weights(dirs.direction(k), scratch);
                    scratch
                        .iter()
                        .filter(|&&(c, w)| (c as usize) < cells && w > 0.0 && w.is_finite())
                        .map(|&(c, w)| (c, w as f32))
                        .collect()
                })
                .collect();
            values.par_chunks_mut(nd).enumerate().for_each(|(p, row)| {
                let dp = &d[p * cells..(p + 1) * cells];
                for (k, w) in (k0..k1).zip(&block) {
                    let mut s = [0.0f32; 3];
                    for &(c, wc) in w {
                        let v = dp[c as usize];
                        s[0] += v[0] * wc;
                        s[1] += v[1] * wc;
                        s[2] += v[2] * wc;
                    }
                    row[k] = s.map(|x| if x.is_finite() && x > 0.0 { x } else { 0.0 });
                }
            });
        }
        Self::from_values(lattice, dirs, &values)
    }

    /// The table of `values` (`values[p * dirs.count() + k]`, finite and non-negative),
    /// encoded.
    fn from_values(
        lattice: SpatialLattice,
        dirs: DirectionGrid,
        values: &[[f32; 3]],
    ) -> GlossyTable {
        let mut max = [0.0f32; 3];
        for v in values {
            for ch in 0..3 {
                max[ch] = max[ch].max(v[ch]);
            }
        }
        let codes = values
            .iter()
            .map(|v| {
                std::array::from_fn(|ch| {
                    // Guard: a channel whose maximum is 0 is 0 everywhere.
                    if max[ch] > 0.0 {
                        encode_unit(v[ch] / max[ch])
                    } else {
                        0
                    }
                })
            })
            .collect();
        GlossyTable {
            lattice,
            dirs,
            max,
            codes,
        }
    }

    /// `G` (sr^-1 per channel) at group chart point `uv` toward unit direction `wo` (group
    /// frame): bilinear over the lattice (exact: formula 5 reads D bilinearly), bicubic
    /// over the directions ([`DirectionGrid::taps`]). Never negative or NaN for finite
    /// inputs (the cubic's undershoot is clamped at 0).
    #[inline]
    pub fn lookup(&self, uv: DVec2, wo: DVec3) -> DVec3 {
        let (dk, dw) = self.dirs.taps(wo);
        self.lookup_at(uv, &dk, &dw)
    }

    /// [`GlossyTable::lookup`] with bilinear interpolation between directions
    /// ([`DirectionGrid::corners`]): what the table gave before the cubic, kept for the
    /// representation study (`tests/glossy.rs`, `measure_glossy_table`).
    pub fn lookup_bilinear(&self, uv: DVec2, wo: DVec3) -> DVec3 {
        let (dk, dw) = self.dirs.corners(wo);
        self.lookup_at(uv, &dk, &dw)
    }

    /// The table at chart point `uv` for the direction taps `dk` with weights `dw`.
    #[inline]
    fn lookup_at(&self, uv: DVec2, dk: &[usize], dw: &[f64]) -> DVec3 {
        let (pk, pw) = self.lattice.corners(uv);
        let nd = self.dirs.count();
        let mut s = [0.0f64; 3];
        for (&p, &wp) in pk.iter().zip(&pw) {
            let row = &self.codes[p * nd..(p + 1) * nd];
            for (&k, &wk) in dk.iter().zip(dw) {
                let w = wp * wk;
                let c = row[k];
                for ch in 0..3 {
                    s[ch] += w * decode_unit(c[ch]) as f64;
                }
            }
        }
        let v = DVec3::new(
            s[0] * self.max[0] as f64,
            s[1] * self.max[1] as f64,
            s[2] * self.max[2] as f64,
        );
        // Guard: a cubic undershoot below 0 (or a NaN weight) reads as 0.
        if v.is_finite() {
            v.max(DVec3::ZERO)
        } else {
            DVec3::ZERO
        }
    }

    /// The value stored at lattice point `p` and direction `k`, decoded.
    pub fn at(&self, p: usize, k: usize) -> DVec3 {
        let c = self.codes[p * self.dirs.count() + k];
        DVec3::new(
            (decode_unit(c[0]) * self.max[0]) as f64,
            (decode_unit(c[1]) * self.max[1]) as f64,
            (decode_unit(c[2]) * self.max[2]) as f64,
        )
    }

    /// The spatial lattice.
    pub fn lattice(&self) -> &SpatialLattice {
        &self.lattice
    }

    /// The direction grid.
    pub fn directions(&self) -> &DirectionGrid {
        &self.dirs
    }

    /// Bytes held in memory.
    pub fn memory_bytes(&self) -> usize {
        self.codes.len() * 6 + std::mem::size_of::<Self>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_bounds() -> ChartBounds {
        ChartBounds {
            min: DVec2::new(-1.0, 0.5),
            max: DVec2::new(2.0, 1.5),
        }
    }

    #[test]
    fn the_equal_area_map_keeps_solid_angle_and_inverts() {
        // Jacobian: the disk's area pi maps to the hemisphere's 2 pi, so a disk cell's
        // solid angle is twice its area; checked by counting directions of a fine grid.
        let g = DirectionGrid {
            layout: DirectionLayout::EqualArea,
            na: 400,
            nb: 400,
        };
        let mut rng = crate::geom::rng::Rng::new(1, 2, 3);
        for _ in 0..200 {
            let u = rng.next_2d_f64();
            let w = crate::geom::sampling::square_to_uniform_hemisphere(u);
            // Inverse then forward.
            let p = DVec2::new(w.x, w.y) / (1.0 + w.z).sqrt();
            assert!(p.length() <= 1.0 + 1e-12);
            assert!((from_disk(p) - w).length() < 1e-5, "{w}");
            let (k, wt) = g.corners(w);
            assert!((wt.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            // The corners' directions surround w closely.
            for kk in k {
                assert!(g.direction(kk).dot(w) > (0.03f64).cos(), "{w}");
            }
        }
        // Directions are uniform in solid angle: of the centres inside the disk, those with
        // z > 0.5 (a cap of half the hemisphere's solid angle) are half.
        let centre = |k: usize| {
            DVec2::new(-1.0, -1.0) + (DVec2::new((k % 400) as f64, (k / 400) as f64) + 0.5) / 200.0
        };
        let inside: Vec<usize> = (0..g.count())
            .filter(|&k| centre(k).length() <= 1.0)
            .collect();
        let above = inside.iter().filter(|&&k| g.direction(k).z > 0.5).count();
        let frac = above as f64 / inside.len() as f64;
        assert!((frac - 0.5).abs() < 0.005, "{frac}");
    }

    #[test]
    fn both_layouts_interpolate_a_smooth_function_of_direction() {
        let f = |w: DVec3| 1.0 + w.x + 0.5 * w.y * w.z + w.z * w.z;
        for layout in [DirectionLayout::EqualArea, DirectionLayout::LatLong] {
            let g = DirectionGrid::with_spacing(layout, 0.02);
            let vals: Vec<f64> = (0..g.count()).map(|k| f(g.direction(k))).collect();
            let mut rng = crate::geom::rng::Rng::new(7, 0, 0);
            for _ in 0..500 {
                let w = crate::geom::sampling::square_to_uniform_hemisphere(rng.next_2d_f64());
                let (k, wt) = g.corners(w);
                let got: f64 = k.iter().zip(&wt).map(|(&k, &t)| vals[k] * t).sum();
                assert!(
                    (got - f(w)).abs() < 2e-3,
                    "{layout:?} {w}: {got} vs {}",
                    f(w)
                );
                // The cubic taps interpolate too, with weights summing to 1.
                let (k, wt) = g.taps(w);
                assert!((wt.iter().sum::<f64>() - 1.0).abs() < 1e-12);
                let got: f64 = k.iter().zip(&wt).map(|(&k, &t)| vals[k] * t).sum();
                assert!(
                    (got - f(w)).abs() < 2e-3,
                    "{layout:?} {w}: cubic {got} vs {}",
                    f(w)
                );
            }
            // Directions below the horizon read as their mirror; NaN stays finite.
            let (k, wt) = g.corners(DVec3::new(f64::NAN, 0.0, 1.0));
            assert!(k.iter().all(|&k| k < g.count()) && wt.iter().all(|w| w.is_finite()));
            let (k, wt) = g.taps(DVec3::new(f64::NAN, 0.0, 1.0));
            assert!(k.iter().all(|&k| k < g.count()) && wt.iter().all(|w| w.is_finite()));
        }
    }

    #[test]
    fn the_cubic_taps_follow_a_narrow_lobe_better_than_bilinear_corners() {
        // A Ward-like lobe exp(-d^2 / (4 alpha^2)) around a direction, alpha 0.2, on the
        // default spacing alpha / 2: the cubic's RMSE under a quarter of the bilinear's.
        let alpha = 0.2;
        let c = DVec3::new(0.5, -0.3, 0.8).normalize();
        let f =
            |w: DVec3| (-(w.dot(c).clamp(-1.0, 1.0).acos().powi(2)) / (4.0 * alpha * alpha)).exp();
        for layout in [DirectionLayout::EqualArea, DirectionLayout::LatLong] {
            let g = DirectionGrid::with_spacing(layout, 0.5 * alpha);
            let vals: Vec<f64> = (0..g.count()).map(|k| f(g.direction(k))).collect();
            let mut rng = crate::geom::rng::Rng::new(9, 0, 0);
            let (mut lin, mut cub) = (0.0, 0.0);
            for _ in 0..2000 {
                let w = crate::geom::sampling::square_to_uniform_hemisphere(rng.next_2d_f64());
                let (k, t) = g.corners(w);
                let a: f64 = k.iter().zip(&t).map(|(&k, &t)| vals[k] * t).sum();
                let (k, t) = g.taps(w);
                let b: f64 = k.iter().zip(&t).map(|(&k, &t)| vals[k] * t).sum();
                lin += (a - f(w)).powi(2);
                cub += (b - f(w)).powi(2);
            }
            assert!(cub < lin / 16.0, "{layout:?}: cubic {cub} bilinear {lin}");
        }
    }

    #[test]
    fn the_table_holds_the_weighted_sums_at_its_points_and_directions() {
        let lat = SpatialLattice::new(unit_bounds(), 4, 3).unwrap();
        let cells = 7;
        let d: Vec<[f32; 3]> = (0..lat.points() * cells)
            .map(|i| {
                let x = 0.1 + (i as f32 * 0.37).sin().abs();
                [x, 0.5 * x, 2.0 * x]
            })
            .collect();
        // Weights depending on the direction: cell c weighs (1 + c) (1 + w.x)^2.
        let weights = |w: DVec3, out: &mut Vec<(u32, f64)>| {
            out.clear();
            for c in 0..cells as u32 {
                out.push((c, (1.0 + c as f64) * (1.0 + w.x).powi(2)));
            }
        };
        let dirs = DirectionGrid::with_spacing(DirectionLayout::EqualArea, 0.5);
        let t = GlossyTable::build(lat, cells, &d, dirs, weights);
        let mut w = Vec::new();
        for p in 0..lat.points() {
            for k in 0..dirs.count() {
                weights(dirs.direction(k), &mut w);
                let want: DVec3 = w
                    .iter()
                    .map(|&(c, x)| {
                        let v = d[p * cells + c as usize];
                        DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64) * x
                    })
                    .sum();
                let got = t.at(p, k);
                assert!(
                    (got - want).abs().max_element() <= 3e-4 * want.max_element(),
                    "{p} {k}: {got} vs {want}"
                );
                // At a lattice point and a grid direction the lookup is the stored value,
                // for the centres inside the disk (one outside has the rim's direction and
                // is read only as a neighbour of the centres around that rim point).
                let n = dirs.na as f64;
                let centre = DVec2::new((k % dirs.nb) as f64 + 0.5, (k / dirs.nb) as f64 + 0.5)
                    * (2.0 / n)
                    - DVec2::ONE;
                if centre.length() < 1.0 {
                    let l = t.lookup(lat.point(p), dirs.direction(k));
                    assert!((l - got).abs().max_element() <= 1e-6 * got.max_element());
                }
            }
        }
        // Bilinear in space: between two points along u, the mean.
        let mid = 0.5 * (lat.point(0) + lat.point(1));
        let k = 5;
        let want = 0.5 * (t.at(0, k) + t.at(1, k));
        let got = t.lookup(mid, dirs.direction(k));
        assert!((got - want).abs().max_element() <= 1e-5 * want.max_element());
    }

    #[test]
    fn bad_sums_are_stored_as_zero_and_lookups_stay_finite() {
        let lat = SpatialLattice::new(unit_bounds(), 2, 2).unwrap();
        let d = vec![[f32::MAX, 1.0, -1.0]; 4 * 2];
        let dirs = DirectionGrid::with_spacing(DirectionLayout::LatLong, 1.0);
        let t = GlossyTable::build(lat, 2, &d, dirs, |_, out| {
            out.clear();
            out.extend([(0, 10.0), (1, f64::NAN), (5, 1.0)]);
        });
        for uv in [DVec2::ZERO, DVec2::splat(f64::NAN), DVec2::splat(1e300)] {
            for w in [DVec3::Z, DVec3::new(1.0, 0.0, 0.0), DVec3::splat(f64::NAN)] {
                let v = t.lookup(uv, w);
                assert!(v.is_finite() && v.min_element() >= 0.0, "{uv} {w}: {v}");
                // f32::MAX * 10 overflows: stored as 0; the negative channel as 0.
                assert_eq!((v.x, v.z), (0.0, 0.0));
                assert!((v.y - 10.0).abs() < 1e-2, "{uv} {w}: {v}");
            }
        }
        assert!(SpatialLattice::new(unit_bounds(), 1, 5).is_none());
        let flat = ChartBounds {
            min: DVec2::ZERO,
            max: DVec2::new(1.0, 0.0),
        };
        assert!(SpatialLattice::new(flat, 3, 3).is_none());
    }
}
