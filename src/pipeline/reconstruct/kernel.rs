//! Density-estimation kernels: radially symmetric, of unit volume over the plane, with
//! compact support r < 1 (PAPER-NOTES.md formula 2; NUMERICS.md C.1.2: "pick a kernel whose
//! 2D normalisation is exact and unit-test the integral").
//!
//! | kernel | k(r) on r < 1 | second moment per axis mu2 | roughness R = int k^2 |
//! |---|---|---|---|
//! | Epanechnikov (paper, default) | 2/pi (1 - r^2) | 1/6 | 4/(3 pi) = 0.424 |
//! | biweight (LuxCore's) | 3/pi (1 - r^2)^2 | 1/8 | 9/(5 pi) = 0.573 |
//!
//! The biweight is smoother (its derivative vanishes at the rim, so a grid sampled at
//! spacing d shows less of each hit's footprint) at the price of 35% more variance for the
//! same width. With n hits spread uniformly over area A and h = C1 sqrt(A/n), the relative
//! standard deviation of an interior estimate is sqrt(R) / C1.

use std::f64::consts::{FRAC_2_PI, PI};

use serde::{Deserialize, Serialize};

/// Which kernel k the irradiance estimate uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KernelKind {
    /// `2/pi (1 - r^2)`: the paper's choice, MISE-optimal among second-order kernels.
    #[default]
    Epanechnikov,
    /// `3/pi (1 - r^2)^2`: smoother, slightly noisier.
    Biweight,
}

impl KernelKind {
    /// k at squared normalised distance `r2 = (|x - x_j| / h)^2`; 0 for r2 >= 1 and for NaN.
    /// Unit volume: the integral of k over the plane (r in units of h) is 1.
    #[inline]
    pub fn eval_r2(self, r2: f64) -> f64 {
        // A NaN distance contributes nothing.
        if r2.is_nan() || r2 >= 1.0 {
            return 0.0;
        }
        let t = 1.0 - r2;
        match self {
            KernelKind::Epanechnikov => FRAC_2_PI * t,
            KernelKind::Biweight => 3.0 / PI * t * t,
        }
    }

    /// Second moment per axis, `int x^2 k(|x|) dA` (the bias of the estimate is about
    /// `h^2 mu2 / 2` times the Laplacian of E).
    pub fn mu2(self) -> f64 {
        match self {
            KernelKind::Epanechnikov => 1.0 / 6.0,
            KernelKind::Biweight => 1.0 / 8.0,
        }
    }

    /// Roughness `int k^2 dA` (the variance of the estimate is about `R E phi / h^2` for
    /// hits of power phi).
    pub fn roughness(self) -> f64 {
        match self {
            KernelKind::Epanechnikov => 4.0 / (3.0 * PI),
            KernelKind::Biweight => 9.0 / (5.0 * PI),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Midpoint-rule integral of f(x, y) k over [-1, 1]^2 with m x m cells.
    fn integrate(k: KernelKind, m: usize, f: impl Fn(f64, f64, f64) -> f64) -> f64 {
        let s = 2.0 / m as f64;
        let mut sum = 0.0;
        for j in 0..m {
            for i in 0..m {
                let x = -1.0 + (i as f64 + 0.5) * s;
                let y = -1.0 + (j as f64 + 0.5) * s;
                let kv = k.eval_r2(x * x + y * y);
                sum += f(x, y, kv) * s * s;
            }
        }
        sum
    }

    #[test]
    fn kernels_have_unit_volume_and_the_stated_moments() {
        for k in [KernelKind::Epanechnikov, KernelKind::Biweight] {
            let vol = integrate(k, 2000, |_, _, kv| kv);
            assert!((vol - 1.0).abs() < 1e-5, "{k:?} volume {vol}");
            let mu2 = integrate(k, 2000, |x, _, kv| x * x * kv);
            assert!((mu2 - k.mu2()).abs() < 1e-5, "{k:?} mu2 {mu2}");
            let r = integrate(k, 2000, |_, _, kv| kv * kv);
            assert!((r - k.roughness()).abs() < 1e-5, "{k:?} roughness {r}");
            let odd = integrate(k, 2000, |x, y, kv| (x + 3.0 * y) * kv);
            assert!(odd.abs() < 1e-9);
        }
    }

    #[test]
    fn kernels_vanish_outside_the_support_and_on_nan() {
        for k in [KernelKind::Epanechnikov, KernelKind::Biweight] {
            assert_eq!(k.eval_r2(1.0), 0.0);
            assert_eq!(k.eval_r2(7.0), 0.0);
            assert_eq!(k.eval_r2(f64::NAN), 0.0);
            assert_eq!(k.eval_r2(f64::INFINITY), 0.0);
            assert!(k.eval_r2(0.0) > 0.0 && k.eval_r2(0.999) > 0.0);
        }
    }
}
