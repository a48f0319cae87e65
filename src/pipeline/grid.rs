//! The dense grid reconstruction produces and meshing simplifies: RGB values at regularly
//! spaced points of a chart rectangle (PAPER-NOTES.md formulas 2 and 6).

use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

use crate::scene::surface::ChartBounds;

/// RGB samples on a regular `nu x nv` lattice over `bounds` (chart coordinates, metres).
/// Point (i, j) sits at `bounds.min + (i * du, j * dv)` with `du = (max.x - min.x)/(nu - 1)`
/// and `dv` alike, so the four corners are samples. Values are stored row by row
/// (`j * nu + i`). Every value is finite and non-negative (outside points too: they carry an
/// extrapolation from the nearest inside points, so interpolation near a border is sane).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    /// The chart rectangle covered.
    pub bounds: ChartBounds,
    /// Points along u (>= 2).
    pub nu: usize,
    /// Points along v (>= 2).
    pub nv: usize,
    /// RGB value per point (for E: irradiance, W/m^2 per channel).
    pub values: Vec<[f32; 3]>,
    /// Whether each point lies on the surface (inside the polygon, outside its holes).
    pub inside: Vec<bool>,
}

impl Grid {
    /// A grid of `nu x nv` zeros over `bounds` (`nu`, `nv` clamped to at least 2).
    pub fn zeros(bounds: ChartBounds, nu: usize, nv: usize) -> Grid {
        let (nu, nv) = (nu.max(2), nv.max(2));
        Grid {
            bounds,
            nu,
            nv,
            values: vec![[0.0; 3]; nu * nv],
            inside: vec![true; nu * nv],
        }
    }

    /// Spacing (du, dv) of the lattice, metres of chart.
    pub fn spacing(&self) -> DVec2 {
        (self.bounds.max - self.bounds.min) / DVec2::new((self.nu - 1) as f64, (self.nv - 1) as f64)
    }

    /// Chart coordinates of point (i, j).
    pub fn point(&self, i: usize, j: usize) -> DVec2 {
        self.bounds.min + self.spacing() * DVec2::new(i as f64, j as f64)
    }

    /// Value at point (i, j) as f64.
    pub fn at(&self, i: usize, j: usize) -> DVec3 {
        let v = self.values[j * self.nu + i];
        DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64)
    }

    /// Bilinear interpolation at chart point `uv` (clamped onto the rectangle): the simple
    /// reference the meshed representation is held to.
    pub fn bilinear(&self, uv: DVec2) -> DVec3 {
        let (k, w) = self.bilinear_weights(uv);
        (0..4)
            .map(|c| self.at(k[c] % self.nu, k[c] / self.nu) * w[c])
            .sum()
    }

    /// The four point indices (`j * nu + i`) and weights of bilinear interpolation at chart
    /// point `uv` (clamped onto the rectangle), for interpolating values kept beside the
    /// grid.
    pub fn bilinear_weights(&self, uv: DVec2) -> ([usize; 4], [f64; 4]) {
        let s = self.spacing();
        // Guard: a zero-width rectangle has spacing 0; map everything to the first column.
        let fx = if s.x > 0.0 {
            (uv.x - self.bounds.min.x) / s.x
        } else {
            0.0
        };
        let fy = if s.y > 0.0 {
            (uv.y - self.bounds.min.y) / s.y
        } else {
            0.0
        };
        let fx = fx.clamp(0.0, (self.nu - 1) as f64);
        let fy = fy.clamp(0.0, (self.nv - 1) as f64);
        let (i, j) = (
            (fx as usize).min(self.nu - 2),
            (fy as usize).min(self.nv - 2),
        );
        let (tx, ty) = (fx - i as f64, fy - j as f64);
        let k = j * self.nu + i;
        (
            [k, k + 1, k + self.nu, k + self.nu + 1],
            [
                (1.0 - tx) * (1.0 - ty),
                tx * (1.0 - ty),
                (1.0 - tx) * ty,
                tx * ty,
            ],
        )
    }

    /// Largest channel value over the grid (0 for an all-zero grid).
    pub fn max_value(&self) -> f32 {
        self.values
            .iter()
            .flat_map(|v| v.iter().copied())
            .fold(0.0, f32::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_reproduces_a_linear_function() {
        let bounds = ChartBounds {
            min: DVec2::new(-1.0, 2.0),
            max: DVec2::new(3.0, 4.0),
        };
        let mut g = Grid::zeros(bounds, 5, 3);
        for j in 0..g.nv {
            for i in 0..g.nu {
                let p = g.point(i, j);
                let v = (2.0 * p.x + p.y + 10.0) as f32;
                g.values[j * g.nu + i] = [v, 2.0 * v, 0.0];
            }
        }
        for uv in [
            DVec2::new(0.3, 2.7),
            DVec2::new(-1.0, 4.0),
            DVec2::new(2.99, 2.01),
        ] {
            let want = 2.0 * uv.x + uv.y + 10.0;
            assert!((g.bilinear(uv).x - want).abs() < 1e-5);
        }
        // Clamped outside.
        assert!((g.bilinear(DVec2::new(-5.0, 2.0)).x - 10.0).abs() < 1e-5);
        assert_eq!(g.max_value(), 2.0 * (2.0 * 3.0 + 4.0 + 10.0));
    }
}
