//! An error estimate of a stored solution that needs no reference: split-half
//! reconstruction.
//!
//! # Method
//!
//! The hits of each side are split into two halves A and B by a hash of the stored 16-byte
//! record (a fixed pseudo-random assignment, the same in every version, so that a hit stays
//! in its half across refinements). Each half is reconstructed with the power per photon
//! doubled and with the **same kernel width h** as the full estimate (C1 is scaled by
//! `sqrt(n_half / n)`), so that `F ~= (A + B) / 2` and, hits being independent,
//! `Var(F) ~= E[(A - B)^2] / 4`. Per grid point the standard error of E is `|A - B| / 2`;
//! per side the relative standard error is
//! `sqrt(mean_inside((A - B)^2) / 4) / mean_inside((A + B) / 2)`, channels summed; for the
//! scene it is the area-weighted mean over sides with a grid.
//!
//! The halves are evaluated on a grid [`COARSEN`] times coarser than the stored one: the
//! variance of a kernel estimate at a point depends on h, not on where the points are, and
//! splatting costs (h / d)^2 per hit, so the two halves together cost about
//! `2 / COARSEN^2` of a full reconstruction.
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

#![expect(
    clippy::neg_cmp_op_on_partial_ord,
    reason = "NaN-safe guards: `!(x > 0.0)` is also true for NaN, `x <= 0.0` is not"
)]

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::pipeline::grid::Grid;
use crate::pipeline::params::ReconstructParams;
use crate::pipeline::reconstruct::{ChartGroup, reconstruct_group};
use crate::pipeline::trace::hit::Hit;
use crate::scene::Scene;

/// How much coarser the half grids are than the stored one (per axis).
pub const COARSEN: f64 = 3.0;

/// The estimate of one side.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SideError {
    /// Relative standard error of E over the side (dimensionless).
    pub rel_std_error: f64,
    /// Grid points compared.
    pub points: usize,
}

/// The scene-wide estimate stored in a version's stats.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ErrorEstimate {
    /// Area-weighted mean relative standard error of E over the sides with a grid.
    pub rel_std_error: f64,
    /// Sides estimated.
    pub sides: u64,
    /// Sides with a grid but no estimate (too few hits in a half, or no grid in a half).
    pub sides_without_estimate: u64,
    /// Area (m^2) the estimate covers.
    pub area: f64,
    /// The largest side estimates, worst first: `(surfaces of the group, front, rel. SE)`.
    pub worst: Vec<(Vec<u32>, bool, f64)>,
    /// Thread-seconds spent on the two half reconstructions (summed over the parallel jobs
    /// of the reconstruct phase, whose wall time includes them).
    pub thread_seconds: f64,
    /// `thread_seconds` over the thread-seconds of the whole reconstruct phase: the share of
    /// reconstruction the estimate costs.
    pub share_of_reconstruct: f64,
    /// What the number means.
    pub note: String,
}

/// The note stored with every estimate.
pub const NOTE: &str = "split-half estimate: variance (noise) of E only, at the kernel width used; kernel bias, meshing and rendering errors are not included";

/// Which half a stored hit belongs to: a fixed hash of its record fields.
pub fn half_of(h: &Hit) -> bool {
    // SplitMix64 finaliser over the bits of the record's fields.
    let mut x = h.uv.x.to_bits()
        ^ h.uv.y.to_bits().rotate_left(21)
        ^ h.dir.x.to_bits().rotate_left(42)
        ^ h.dir.y.to_bits().rotate_left(7)
        ^ h.dir.z.to_bits().rotate_left(13)
        ^ h.rho.x.to_bits().rotate_left(29)
        ^ (h.light as u64).rotate_left(55);
    x ^= x >> 30;
    x = x.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x ^= x >> 27;
    x = x.wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^= x >> 31;
    x & 1 == 1
}

/// Relative standard error of two half grids of equal shape: `None` when shapes differ or
/// the mean is zero.
pub fn compare_halves(a: &Grid, b: &Grid) -> Option<SideError> {
    if a.nu != b.nu || a.nv != b.nv {
        return None;
    }
    let (mut se, mut sum, mut n) = (0.0, 0.0, 0usize);
    for k in 0..a.values.len() {
        if !(a.inside[k] && b.inside[k]) {
            continue;
        }
        let (x, y) = (a.values[k], b.values[k]);
        let (sx, sy) = ((x[0] + x[1] + x[2]) as f64, (y[0] + y[1] + y[2]) as f64);
        se += (sx - sy) * (sx - sy) / 4.0;
        sum += (sx + sy) / 2.0;
        n += 1;
    }
    // Guard: an empty or black comparison has no relative error.
    if n == 0 || !(sum > 0.0) {
        return None;
    }
    let mean = sum / n as f64;
    let r = (se / n as f64).sqrt() / mean;
    r.is_finite().then_some(SideError {
        rel_std_error: r,
        points: n,
    })
}

/// Estimates the relative standard error of one side's E from its hits (as
/// [`reconstruct_group`] takes them), with power per photon `ppp` and the parameters of the
/// full reconstruction. `None` when a half has too few hits for a grid.
pub fn side_error(
    scene: &Scene,
    group: &ChartGroup,
    hits: &[(u32, Vec<Hit>)],
    front: bool,
    ppp: &[DVec3],
    params: &ReconstructParams,
) -> Option<SideError> {
    let mut halves: [Vec<(u32, Vec<Hit>)>; 2] = [Vec::new(), Vec::new()];
    let (mut n, mut counts) = (0usize, [0usize; 2]);
    for (s, list) in hits {
        let mut parts = [Vec::new(), Vec::new()];
        for h in list {
            let k = half_of(h) as usize;
            if h.front() == front {
                n += 1;
                counts[k] += 1;
            }
            parts[k].push(*h);
        }
        let [p0, p1] = parts;
        halves[0].push((*s, p0));
        halves[1].push((*s, p1));
    }
    let ppp2: Vec<DVec3> = ppp.iter().map(|p| *p * 2.0).collect();
    let mut grids = Vec::with_capacity(2);
    for k in 0..2 {
        // Guard: both counts > 0 before the ratio and its square root.
        if counts[k] == 0 || n == 0 {
            return None;
        }
        let ratio = (counts[k] as f64 / n as f64).sqrt();
        let mut p = params.clone();
        // Same h as the full estimate: h = C1 sqrt(A / n) = (C1 ratio) sqrt(A / n_half).
        p.c1 = params.c1 * ratio;
        // d = h C2 / C1, COARSEN times the stored spacing.
        p.c2 = params.c2 * ratio * COARSEN;
        p.min_hits = params.min_hits.div_ceil(2).max(1);
        let r = reconstruct_group(scene, group, &halves[k], front, &ppp2, &p);
        grids.push(r.grid?);
    }
    compare_halves(&grids[0], &grids[1])
}

/// Combines per-side estimates `(surfaces, front, area, estimate)` into the scene figure.
pub fn combine(
    sides: &[(Vec<u32>, bool, f64, Option<f64>)],
    thread_seconds: f64,
    reconstruct_thread_seconds: f64,
) -> ErrorEstimate {
    let mut e = ErrorEstimate {
        thread_seconds,
        // Guard: no reconstruction time -> no share.
        share_of_reconstruct: if reconstruct_thread_seconds > 0.0 {
            thread_seconds / reconstruct_thread_seconds
        } else {
            0.0
        },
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

/// One row of a solution's convergence history (for the service's
/// `GET /scenes/{id}/convergence`): one per published version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConvergenceRow {
    /// Solution version.
    pub version: u64,
    /// Photons emitted in all by that version.
    pub photons: u64,
    /// Seconds of trace + reconstruct + mesh summed over this and earlier versions.
    pub cumulative_seconds: f64,
    /// The split-half relative standard error of E ([`ErrorEstimate::rel_std_error`]),
    /// `None` when the version has none.
    pub rel_std_error: Option<f64>,
}

/// The convergence rows of a list of version stats (oldest first), as the solve commands
/// return them or as stored in each version's manifest (`SolutionManifest::stats`).
pub fn convergence_rows(stats: &[crate::service::solve::SolveStats]) -> Vec<ConvergenceRow> {
    let mut total = 0.0;
    stats
        .iter()
        .map(|s| {
            total += s.seconds.trace + s.seconds.reconstruct + s.seconds.mesh;
            ConvergenceRow {
                version: s.version,
                photons: s.photons,
                cumulative_seconds: total,
                rel_std_error: s
                    .error_estimate
                    .as_ref()
                    .filter(|e| e.sides > 0)
                    .map(|e| e.rel_std_error),
            }
        })
        .collect()
}
