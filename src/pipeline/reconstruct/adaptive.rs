//! Adaptive kernel width: formula 6's h everywhere it is precise enough, wider kernels
//! where it is not (dim parts of a surface, its corners), and never across a feature.
//!
//! Formula 6 gives a surface one h, so a kernel holds about `pi C1^2` hits *on average*: in
//! a part of the surface lit at 1% of the peak it holds 1% of that, and its relative noise
//! is ten times the bright part's. Local linear border correction adds variance at edges
//! and corners (up to [`ReconstructParams::border_variance_cap`] times). Both are where
//! a rendered room looks blotchy.
//!
//! The estimate is therefore made at a ladder of widths `h_k = adaptive_ratio^k h`
//! (k < [`ReconstructParams::adaptive_scales`]; the wider ones on coarser lattices,
//! spacing `adaptive_spacing h_k`, interpolated bilinearly at the fine grid's points), each
//! with the same border correction and with its variance
//! `sigma_k^2 = q E V_k / h_k^2` (q: the hits' power-weighted mean power; V_k: the point's
//! variance factor, see [`super::irradiance::estimate_fixed`]; E: the widest estimate as
//! the pilot, as Abramson 1982's square-root law uses a pilot density). At each grid point:
//!
//! 1. *precision*: the smallest (continuous, log-interpolated) k whose relative standard
//!    deviation `sigma_k / E` reaches [`ReconstructParams::adaptive_target`];
//! 2. *consistency*, the intersection-of-confidence-intervals rule (Goldenshluger and
//!    Nemirovski 1997, "On spatially adaptive estimation of nonparametric regression",
//!    Math. Methods of Statistics 6; Katkovnik 1999, "A new method for varying adaptive
//!    bandwidth selection", IEEE Trans. Signal Processing 47): k may not pass the first
//!    scale whose interval `e_k +- adaptive_gamma sigma_k` misses the intersection of the
//!    narrower scales' intervals. Where the wider kernel is biased (a shadow edge, a peak,
//!    a corner of the room) its estimate leaves the narrow ones' intervals and the ladder
//!    stops.
//!
//! The chosen k is smoothed over a kernel width (a box filter of radius h on the fine grid,
//! so that neighbouring points do not switch scale one by one, which would show as a
//! mosaic), and the value is interpolated linearly between the two scales around it. Power
//! is conserved up to the blending (each scale conserves it). All work is per point and
//! deterministic: the result does not depend on the thread count.

use glam::{DVec2, DVec3};
use rayon::prelude::*;

use super::Reconstruction;
use super::bandwidth::c1_growth;
use super::border::copy_seams;
use super::domain::{Domain, Metric};
use super::irradiance::{FixedEstimate, Sample, estimate_fixed, hits_per_half, split_half_of};
use crate::cancel::CancelToken;
use crate::pipeline::grid::Grid;
use crate::pipeline::params::ReconstructParams;
use crate::scene::surface::ChartBounds;

/// One wider scale: its grid, its variance factor and split-half difference per grid
/// point, its h.
struct Scale {
    grid: Grid,
    variance: Vec<f64>,
    diff: Vec<f64>,
    h: f64,
}

impl Scale {
    /// The scale's estimate (RGB), variance factor and split-half difference at chart
    /// point `uv`.
    fn at(&self, uv: DVec2) -> (DVec3, f64, f64) {
        let (k, w) = self.grid.bilinear_weights(uv);
        let mut e = DVec3::ZERO;
        let (mut v, mut d) = (0.0, 0.0);
        for c in 0..4 {
            let x = self.grid.values[k[c]];
            e += DVec3::new(x[0] as f64, x[1] as f64, x[2] as f64) * w[c];
            v += self.variance[k[c]] * w[c];
            d += self.diff[k[c]] * w[c];
        }
        (e, v, d)
    }
}

/// `border_variance_cap` of the wider scales: no cap.
const NO_VARIANCE_CAP: f64 = 1e9;

/// Most scales (the validated range of [`ReconstructParams::adaptive_scales`]).
pub(crate) const MAX_SCALES: usize = 6;

/// The estimate of [`super::reconstruct_domain`]: fixed-width where
/// `adaptive_scales` is 1 or the surface cannot hold a wider scale, adaptive otherwise;
/// with its split-half error estimate ([`super::irradiance::SplitHalf`]) at the width used
/// at each point.
pub(crate) fn reconstruct_adaptive(
    domain: &Domain,
    samples: &[Sample],
    params: &ReconstructParams,
    cancel: &CancelToken,
) -> Reconstruction {
    let halves = hits_per_half(samples);
    let with_split = |mut r: Reconstruction, diff: &[f64]| {
        r.split_half = r.grid.as_ref().and_then(|g| split_half_of(g, diff, halves));
        r
    };
    let FixedEstimate {
        rec: mut base,
        variance: v0,
        diff: d0,
    } = estimate_fixed(domain, samples, samples.len(), params, cancel);
    let wanted = (params.adaptive_scales as usize).clamp(1, MAX_SCALES);
    // (v0 is empty exactly when there is no grid.)
    if wanted == 1 || v0.is_empty() {
        return with_split(base, &d0);
    }
    // q = sum phi^2 / sum phi over channel sums (the variance of a sum of hits of unequal
    // power). Guard: no power, nothing to widen (and no division by zero).
    let (s1, s2) = samples.iter().fold((0.0f64, 0.0f64), |(a, b), s| {
        let p = s.phi.element_sum();
        (a + p, b + p * p)
    });
    if !(s1 > 0.0 && s2.is_finite()) {
        return with_split(base, &d0);
    }
    let q = s2 / s1;
    let mut wide: Vec<Scale> = Vec::new();
    let mut last_h = base.h;
    let flat = matches!(domain.metric, Metric::Flat);
    for k in 1..wanted {
        if cancel.is_cancelled() {
            break;
        }
        let f = params.adaptive_ratio.powi(k as i32);
        // Spacing adaptive_spacing h_k, but never finer than the narrowest scale's lattice
        // (the split-half error estimate asks for a coarse one).
        let c2 = (params.c1 * f * params.adaptive_spacing).max(params.c2);
        let pk = ReconstructParams {
            c1: params.c1 * f,
            c2,
            // Pure local linear: a wider kernel's variance is already lower by the ratio
            // squared, and the cap's shrinking toward renormalisation leaves a first-order
            // bias that grows with h (see ADAPTIVE_MEASUREMENTS).
            border_variance_cap: NO_VARIANCE_CAP,
            ..params.clone()
        };
        // A wide kernel does not need every hit: hits merged per bin of side h_k / BIN_DIVISOR
        // (flat charts, where chart units are metres) cost a fraction of the splat. Moving a
        // hit within its bin changes a kernel's weight by O((b / h)^2) (0.7% at b = h/12),
        // and by nothing on average: the integral of the kernel's Laplacian vanishes.
        let bin = f * base.h / BIN_DIVISOR;
        let merged = if flat {
            binned(samples, &domain.bounds, bin)
        } else {
            None
        };
        let FixedEstimate {
            rec: r,
            variance,
            diff,
        } = estimate_fixed(
            domain,
            merged.as_deref().unwrap_or(samples),
            samples.len(),
            &pk,
            cancel,
        );
        let Some(grid) = r.grid else { break };
        // A width held by the size cap (max_h_fraction) ends the ladder: a scale no wider
        // than the last adds nothing.
        if r.h <= last_h * 1.001 {
            break;
        }
        last_h = r.h;
        wide.push(Scale {
            grid,
            variance,
            diff,
            h: r.h,
        });
    }
    if wide.is_empty() || cancel.is_cancelled() {
        return with_split(base, &d0);
    }
    let Some(fine) = base.grid.as_mut() else {
        return with_split(base, &d0);
    };
    let (nu, nv) = (fine.nu, fine.nv);
    let m = wide.len() + 1;
    let h0 = base.h;
    // The target falls as C1 grows beyond c1_growth_hits (bandwidth.rs), as n^(-1/3), the
    // MSE-optimal rate: a fixed target would pin the noise however many photons are added.
    let growth = c1_growth(samples.len(), params);
    let (target, gamma) = (params.adaptive_target / growth, params.adaptive_gamma);
    // The estimate of scale k (RGB) and its split-half difference at fine point p.
    let value = |fine: &Grid, p: usize, k: usize| -> (DVec3, f64) {
        if k == 0 {
            let x = fine.values[p];
            (DVec3::new(x[0] as f64, x[1] as f64, x[2] as f64), d0[p])
        } else {
            let (e, _, d) = wide[k - 1].at(fine.point(p % nu, p / nu));
            (e, d)
        }
    };
    // The chosen scale per point, then smoothed over a kernel width, then the blend.
    let raw: Vec<f64> = (0..nu * nv)
        .into_par_iter()
        .map(|p| {
            let uv = fine.point(p % nu, p / nu);
            let (mut e, mut v, mut h) = ([0.0; MAX_SCALES], [0.0; MAX_SCALES], [0.0; MAX_SCALES]);
            (e[0], v[0], h[0]) = (value(fine, p, 0).0.element_sum(), v0[p], h0);
            for (k, s) in wide.iter().enumerate() {
                let (ek, vk, _) = s.at(uv);
                (e[k + 1], v[k + 1], h[k + 1]) = (ek.element_sum(), vk, s.h);
            }
            choose_scale(&e[..m], &v[..m], &h[..m], q, target, gamma)
        })
        .collect();
    let sp = fine.spacing();
    // Guard: spacing > 0 (estimate_fixed refuses a zero-width lattice); radius at least 1.
    let radius = ((h0 / sp.x.min(sp.y)).round() as usize).max(1);
    let t = box_blur(&raw, nu, nv, radius);
    // The blend is linear in each scale's estimate, so the same blend of the scales'
    // split-half differences is the blended estimate's own difference.
    let (blended, mut diff): (Vec<[f32; 3]>, Vec<f64>) = (0..nu * nv)
        .into_par_iter()
        .map(|p| {
            let tp = t[p].clamp(0.0, (m - 1) as f64);
            let k0 = (tp.floor() as usize).min(m - 2);
            let f = tp - k0 as f64;
            let ((v0, d0), (v1, d1)) = (value(fine, p, k0), value(fine, p, k0 + 1));
            let v = v0 * (1.0 - f) + v1 * f;
            // Each scale's values are finite and >= 0, so their blend is.
            (
                [v.x as f32, v.y as f32, v.z as f32],
                d0 * (1.0 - f) + d1 * f,
            )
        })
        .unzip();
    fine.values = blended;
    // A wrapping chart's last column (row) is its first, bit for bit.
    let periods = (domain.period_u, domain.period_v);
    copy_seams(&mut fine.values, nu, nv, periods);
    copy_seams(&mut diff, nu, nv, periods);
    let widened = t.iter().filter(|&&x| x > 0.05).count();
    let mean_t = t.iter().sum::<f64>() / t.len() as f64;
    base.adaptive = Some(AdaptiveSummary {
        scales: m,
        widened_fraction: widened as f64 / t.len() as f64,
        mean_scale: mean_t,
    });
    with_split(base, &diff)
}

/// Bin side of the wider scales as a fraction of their h (see [`binned`]).
const BIN_DIVISOR: f64 = 12.0;

/// The samples merged per square bin of side `bin` over `bounds` (each bin's power at the
/// power-weighted centroid of its hits, bins in row order, so the result is deterministic),
/// or `None` when there would be more bins than samples (or the bin is not positive).
/// Bins never cross the chart rectangle's sides, so a wrapping chart's seam is kept.
fn binned(samples: &[Sample], bounds: &ChartBounds, bin: f64) -> Option<Vec<Sample>> {
    let ext = bounds.max - bounds.min;
    // Guard: a positive finite bin before dividing by it.
    if !(bin.is_finite() && bin > 0.0) {
        return None;
    }
    let (nx, ny) = (
        ((ext.x / bin).ceil() as usize).max(1),
        ((ext.y / bin).ceil() as usize).max(1),
    );
    if nx.saturating_mul(ny) > samples.len() {
        return None;
    }
    // Power, power weight, weighted position and signed power per bin.
    let mut acc = vec![(DVec3::ZERO, 0.0f64, DVec2::ZERO, 0.0f64); nx * ny];
    let inv = 1.0 / bin;
    for s in samples {
        let d = (s.uv - bounds.min) * inv;
        let (i, j) = (
            (d.x.max(0.0) as usize).min(nx - 1),
            (d.y.max(0.0) as usize).min(ny - 1),
        );
        let w = s.phi.element_sum();
        let a = &mut acc[j * nx + i];
        a.0 += s.phi;
        a.1 += w;
        a.2 += s.uv * w;
        a.3 += s.split;
    }
    Some(
        acc.into_iter()
            // Guard: a bin without power adds nothing (and has no centroid).
            .filter(|a| a.1 > 0.0)
            .map(|(phi, w, uvw, split)| Sample {
                uv: uvw / w,
                phi,
                split,
            })
            .collect(),
    )
}

/// What the adaptive width did on one surface (for reports and tests).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptiveSummary {
    /// Scales available (formula 6's h and the wider ones the surface could hold).
    pub scales: usize,
    /// Fraction of grid points whose chosen scale is above 0.05.
    pub widened_fraction: f64,
    /// Mean chosen scale index (0: formula 6's h everywhere).
    pub mean_scale: f64,
}

/// The continuous scale index in `[0, m - 1]` for one point, from the channel-summed
/// estimates `e`, variance factors `v` and widths `h` of the m scales (narrowest first), the
/// hits' power-weighted mean power `q`, the relative precision `target` and the consistency
/// threshold `gamma` (see the module's doc).
pub(crate) fn choose_scale(
    e: &[f64],
    v: &[f64],
    h: &[f64],
    q: f64,
    target: f64,
    gamma: f64,
) -> f64 {
    let last = e.len().saturating_sub(1);
    let pilot = e[last];
    // Guard: where even the widest kernel sees no power there is nothing to average: keep h.
    // (Also a NaN pilot, which cannot occur from finite grids.)
    if last == 0 || pilot.is_nan() || pilot <= 0.0 {
        return 0.0;
    }
    // Guard: h_k > 0 (plan_grid); v >= 0 by construction, clamped against rounding.
    let sd = |k: usize| (q * v[k].max(0.0) * pilot).sqrt() / h[k];
    let rel = |k: usize| sd(k) / pilot;
    let mut want = last as f64;
    if rel(0) <= target {
        want = 0.0;
    } else {
        for k in 1..=last {
            let (a, b) = (rel(k - 1), rel(k));
            if b <= target {
                // Log-interpolated between k - 1 and k (rel falls about as 1 / h). Guard:
                // a > target >= b, so a / b > 1 and the logarithm is positive.
                let f = if a > b {
                    (a / target).ln() / (a / b).ln()
                } else {
                    1.0
                };
                want = (k - 1) as f64 + f.clamp(0.0, 1.0);
                break;
            }
        }
    }
    // The intersection of the intervals e_j +- gamma sd_j, j <= k, must stay non-empty.
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    for (k, ek) in e.iter().enumerate() {
        lo = lo.max(ek - gamma * sd(k));
        hi = hi.min(ek + gamma * sd(k));
        if lo > hi {
            return want.min(k.saturating_sub(1) as f64);
        }
    }
    want
}

/// Box filter of radius `r` points over an `nu x nv` lattice, clamped at the borders
/// (the window shrinks there), separable and exact (prefix sums per row and column).
fn box_blur(x: &[f64], nu: usize, nv: usize, r: usize) -> Vec<f64> {
    let pass = |x: &[f64], n: usize, stride: usize, lines: usize, step: usize| {
        let mut out = vec![0.0; x.len()];
        let mut prefix = vec![0.0; n + 1];
        for l in 0..lines {
            let at = |i: usize| l * step + i * stride;
            for i in 0..n {
                prefix[i + 1] = prefix[i] + x[at(i)];
            }
            for i in 0..n {
                let (a, b) = (i.saturating_sub(r), (i + r + 1).min(n));
                // Guard: b > a, the window holds point i.
                out[at(i)] = (prefix[b] - prefix[a]) / (b - a) as f64;
            }
        }
        out
    };
    let rows = pass(x, nu, 1, nv, nu);
    pass(&rows, nv, nu, nu, 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_box_blur_averages_its_window_and_keeps_constants() {
        let (nu, nv) = (7, 5);
        let c = box_blur(&vec![2.5; nu * nv], nu, nv, 2);
        assert!(c.iter().all(|v| (v - 2.5).abs() < 1e-12));
        let mut x = vec![0.0; nu * nv];
        x[2 * nu + 3] = 9.0;
        let b = box_blur(&x, nu, nv, 1);
        // A 3 x 3 window inside: 9 / 9 at the centre and its 8 neighbours, 0 beyond.
        for j in 0..nv {
            for i in 0..nu {
                let near = i.abs_diff(3) <= 1 && j.abs_diff(2) <= 1;
                assert!((b[j * nu + i] - if near { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        // At a corner the window holds 2 x 2 points.
        let mut y = vec![0.0; nu * nv];
        y[0] = 4.0;
        assert!((box_blur(&y, nu, nv, 1)[0] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_precise_point_keeps_formula_6s_width() {
        // Relative sd at h: sqrt(q V / (E h^2)) = 0.63% at E = 1e6 (q = 1, V = 0.4,
        // h = 0.1), under a 3% target.
        let (v, h) = ([0.4; 3], [0.1, 0.2, 0.4]);
        assert_eq!(choose_scale(&[1e6; 3], &v, &h, 1.0, 0.03, 2.5), 0.0);
        // At E = 1e4: 6.3% at h, 3.2% at 2h, 1.6% at 4h: just beyond scale 1.
        let t = choose_scale(&[1e4; 3], &v, &h, 1.0, 0.03, 2.5);
        assert!(t > 1.0 && t < 1.2, "{t}");
        // Dimmer still: the widest.
        assert_eq!(choose_scale(&[1e2; 3], &v, &h, 1.0, 0.03, 2.5), 2.0);
    }

    #[test]
    fn a_wider_estimate_that_disagrees_is_refused() {
        let (v, h) = ([0.4; 3], [0.1, 0.2, 0.4]);
        // Pilot 8000: sd 566, 283, 141 at h, 2h, 4h; intervals at gamma 1.5: 10000 +- 849
        // and 11000 +- 424 meet, 8000 +- 212 misses both: scale 1.
        let t = choose_scale(&[1e4, 1.1e4, 0.8e4], &v, &h, 1.0, 0.01, 1.5);
        assert_eq!(t, 1.0);
        // Pilot 12000: 10000 +- 1040 and 12000 +- 520 do not meet: formula 6's h.
        let t = choose_scale(&[1e4, 1.2e4, 1.2e4], &v, &h, 1.0, 0.01, 1.5);
        assert_eq!(t, 0.0);
        // Agreeing estimates take the precision rule's choice.
        assert_eq!(choose_scale(&[1e4; 3], &v, &h, 1.0, 0.01, 1.5), 2.0);
    }

    #[test]
    fn edge_cases_give_a_finite_scale() {
        let h = [0.1, 0.2];
        // No light at the widest scale, a single scale, a zero variance factor.
        assert_eq!(
            choose_scale(&[0.0, 0.0], &[0.4; 2], &h, 1.0, 0.03, 2.5),
            0.0
        );
        assert_eq!(choose_scale(&[5.0], &[0.4], &h[..1], 1.0, 0.03, 2.5), 0.0);
        let t = choose_scale(&[5.0, 5.0], &[0.0; 2], &h, 1.0, 0.03, 2.5);
        assert!(t.is_finite() && t == 0.0);
        // Disagreement with zero variance refuses the wider scale.
        assert_eq!(
            choose_scale(&[5.0, 6.0], &[0.0; 2], &h, 1.0, 0.0001, 2.5),
            0.0
        );
    }
}
