//! An error estimate of a stored solution that needs no reference: split-half
//! reconstruction, made in the reconstruction's own pass.
//!
//! # Method
//!
//! The hits of each side are split into two halves A and B by a hash of the stored record
//! ([`half_of`]: a fixed pseudo-random assignment, the same in every version, so that a hit
//! stays in its half across refinements). Let A and B be the estimates of E from one half
//! each, with the power per photon doubled, the **same kernel width** at every point as
//! the full estimate F (for the adaptive width, the scale F chose there) and the same
//! border correction. Then `F = (A + B) / 2` and, hits being independent,
//! `Var(F) ~= E[(A - B)^2] / 4`. Per side the relative standard error is
//! `sqrt(mean_inside(((A - B) / 2)^2)) / mean_inside(F)`, channels summed; for the scene it
//! is the area-weighted mean over sides with a grid.
//!
//! The estimator is linear in the hits, so `(A - B) / 2` is the estimator applied to the
//! hits' powers signed by their half: the reconstruction accumulates it in the same splat
//! as F (two more sums per grid point,
//! [`crate::pipeline::reconstruct::SplitHalf`]), on F's own grid, instead of running two
//! more reconstructions, each of which would choose its own adaptive widths from its
//! noisier data.
//!
//! # What it captures and what it does not
//!
//! * Captures: the **variance** (noise) of the reconstructed irradiance E at the kernel width
//!   used, which is what falls like 1/sqrt(photons).
//! * Does not capture: the **kernel bias** (E blurred over h: corners, shadow edges,
//!   caustics), which falls only as h shrinks, nor the meshing error (reported separately
//!   as each side's `max_error`/`rms_error`), nor the rendering noise, nor the error of sides
//!   without a grid (too few hits: their mean only is stored).
//! * Approximations: hits of one photon path on the same side are correlated, and a
//!   per-hit split treats them as independent (slight underestimate where paths revisit a
//!   surface); with Halton emission the true noise is lower than the Monte Carlo variance
//!   this measures (then it is conservative). Glossy directional grids (D) are not covered.

use serde::{Deserialize, Serialize};

pub use super::reconstruct::half_of;

/// The scene-wide estimate stored in a version's stats.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ErrorEstimate {
    /// Area-weighted mean relative standard error of E over the sides with a grid.
    pub rel_std_error: f64,
    /// Sides estimated.
    pub sides: u64,
    /// Sides with a grid but no estimate (a half without hits, or a black grid).
    pub sides_without_estimate: u64,
    /// Area (m^2) the estimate covers.
    pub area: f64,
    /// The largest side estimates, worst first: `(surfaces of the group, front, rel. SE)`.
    pub worst: Vec<(Vec<u32>, bool, f64)>,
    /// What the number means.
    pub note: String,
}

/// The note stored with every estimate.
pub const NOTE: &str = "split-half estimate: variance (noise) of E only, at the kernel width used; kernel bias, meshing and rendering errors are not included";

/// Combines per-side estimates `(surfaces, front, area, estimate)` into the scene figure.
pub fn combine(sides: &[(Vec<u32>, bool, f64, Option<f64>)]) -> ErrorEstimate {
    let mut e = ErrorEstimate {
        note: NOTE.into(),
        ..ErrorEstimate::default()
    };
    let mut weighted = 0.0;
    let mut all = Vec::new();
    for (surfaces, front, area, r) in sides {
        match r {
            Some(r) if r.is_finite() && area.is_finite() => {
                e.sides += 1;
                e.area += area;
                weighted += r * area;
                all.push((surfaces.clone(), *front, *r));
            }
            _ => e.sides_without_estimate += 1,
        }
    }
    // Guard: no estimated area -> 0 (and sides = 0 says there is no estimate).
    e.rel_std_error = if e.area > 0.0 { weighted / e.area } else { 0.0 };
    all.sort_by(|a, b| b.2.total_cmp(&a.2));
    all.truncate(10);
    e.worst = all;
    e
}
