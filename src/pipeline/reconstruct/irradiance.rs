//! Irradiance on one surface or coplanar group: the kernel density estimate of formula 2,
//! `E(x) = 1/h^2 sum_j phi_j k(|x - x_j| / h)`, on a regular grid, border-corrected.
//!
//! Distances are metres on the surface: a chart step (du, dv) from grid point x measures
//! `sqrt((su(x) du)^2 + dv^2)` (the chart's metric with su taken at the grid point; sv = 1
//! on every chart), and u (and v on the torus) wraps by its period to the nearest image.
//!
//! Each hit is *splatted* into the grid points within its support: O(n * support). The
//! grid's rows are cut into bands of [`BAND_ROWS`] rows; each band (one rayon task) owns
//! its rows' accumulators and scans the hits that reach it, grouped by grid row (a stable
//! counting sort, O(n)) and in input order within a row. The sums (f64) therefore run in an
//! order fixed by the data, not by the thread count, and the result is bit-for-bit the same
//! for any number of threads (a different input order changes the last bits only). Values
//! are stored as f32. `splatting_equals_the_brute_force_sum` holds the splat to the obvious
//! all-pairs sum on a polygon, a sphere, a torus and a cone.

use glam::{DVec2, DVec3};
use rayon::prelude::*;

use super::Reconstruction;
use super::bandwidth::plan_grid;
use super::border::{
    BorderCorrection, CellMask, Lattice, MomentTable, Moments, copy_seams, extrapolate,
    flat_moments, row_moments, support_cells,
};
use super::domain::{Domain, Region, in_spans};
use crate::cancel::CancelToken;
use crate::pipeline::grid::Grid;
use crate::pipeline::params::ReconstructParams;
use crate::pipeline::trace::hit::Hit;

/// Grid rows per parallel band (fixed, so that the summation order does not depend on the
/// thread count).
pub const BAND_ROWS: usize = 8;

/// One hit as the estimator sees it: chart position and power (W per channel), and its
/// signed channel-summed power for the split-half error estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Sample {
    pub uv: DVec2,
    pub phi: DVec3,
    /// `+-(phi.x + phi.y + phi.z)`, the sign by the hit's half ([`half_of`]): splatted like
    /// `phi`, it sums to `(A - B) / 2` of the two half estimates (see [`SplitHalf`]).
    pub split: f64,
}

impl Sample {
    /// A sample with its split sign: `+` for half A.
    pub(crate) fn new(uv: DVec2, phi: DVec3, half_a: bool) -> Sample {
        let w = phi.element_sum();
        Sample {
            uv,
            phi,
            split: if half_a { w } else { -w },
        }
    }
}

/// Which half of the split-half error estimate a stored hit belongs to: a fixed hash of its
/// record's fields (the same in every version, so that a hit stays in its half across
/// refinements).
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

/// The split-half estimate of one side's noise, made in the same pass as the estimate.
///
/// Each hit's half is [`half_of`]. Let A and B be the estimates from one half each, with
/// twice the power per hit, the same kernel width at every point (for the adaptive width:
/// the scale the full estimate chose there) and the same border correction. The estimator
/// is linear in the hits, so `F = (A + B) / 2` and `(A - B) / 2` is the same estimator
/// applied to the signed powers [`Sample::split`]: it costs two more accumulators in the
/// splat, not two more reconstructions. Hits being independent, `Var(F) ~= E[(A - B)^2] / 4`
/// per point; over the side, channels summed,
/// `rel_std_error = sqrt(mean_inside(((A - B) / 2)^2)) / mean_inside(F)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SplitHalf {
    /// Relative standard error of E over the side (dimensionless).
    pub rel_std_error: f64,
    /// Grid points compared (those on the surface).
    pub points: usize,
}

/// The [`SplitHalf`] of a grid from its channel-summed values and signed differences per
/// point: `None` with no point on the surface, a black grid, or one half without hits
/// (`hits_per_half`).
pub(crate) fn split_half_of(
    grid: &Grid,
    diff: &[f64],
    hits_per_half: [usize; 2],
) -> Option<SplitHalf> {
    if hits_per_half.contains(&0) {
        return None;
    }
    let (mut se, mut sum, mut n) = (0.0, 0.0, 0usize);
    for ((x, d), _) in grid
        .values
        .iter()
        .zip(diff)
        .zip(&grid.inside)
        .filter(|(_, inside)| **inside)
    {
        se += d * d;
        sum += (x[0] + x[1] + x[2]) as f64;
        n += 1;
    }
    // Guard: an empty or black grid has no relative error (n > 0 and sum > 0 before the
    // divisions; `sum <= 0.0` is false for NaN, so NaN is refused by name).
    if n == 0 || sum <= 0.0 || sum.is_nan() {
        return None;
    }
    let r = (se / n as f64).sqrt() / (sum / n as f64);
    r.is_finite().then_some(SplitHalf {
        rel_std_error: r,
        points: n,
    })
}

/// Hits per half of unmerged samples (`split >= 0`: half A; a black hit counts in A).
pub(crate) fn hits_per_half(samples: &[Sample]) -> [usize; 2] {
    let a = samples.iter().filter(|s| s.split >= 0.0).count();
    [a, samples.len() - a]
}

/// Turns the hits of one side into samples: `phi = power_per_photon[light] * rho`
/// (PAPER-NOTES.md formula 1). Returns the samples and the number of hits of that side
/// dropped (unknown light, non-finite position or power). With `indirect_only`, direct hits
/// ([`Hit::direct`]) become samples of no power: exact direct light carries their energy,
/// and they still count in formula 6's n, so the grid keeps the resolution its shadows need.
pub(crate) fn side_samples(
    hits: &[Hit],
    front: bool,
    indirect_only: bool,
    power_per_photon: &[DVec3],
    map: impl Fn(DVec2) -> DVec2,
    out: &mut Vec<Sample>,
) -> usize {
    // Exactly the side's hits (most are kept): growing by doubling left up to a third of
    // the vector unused, 38 MB at Graz's largest surface.
    out.reserve(hits.iter().filter(|h| h.front() == front).count());
    let mut dropped = 0;
    for h in hits {
        if h.front() != front {
            continue;
        }
        let Some(p) = power_per_photon.get(h.light as usize) else {
            dropped += 1;
            continue;
        };
        let phi = if indirect_only && h.direct {
            DVec3::ZERO
        } else {
            *p * h.rho
        };
        let uv = map(h.uv);
        if !(uv.is_finite() && phi.is_finite() && phi.min_element() >= 0.0) {
            dropped += 1;
            continue;
        }
        out.push(Sample::new(uv, phi, half_of(h)));
    }
    dropped
}

/// A fixed-width estimate ([`estimate_fixed`]) with what the adaptive width and the
/// split-half error estimate need per grid point.
pub(crate) struct FixedEstimate {
    pub rec: Reconstruction,
    /// The variance factor `V = int k^2 (1 - c.delta)^2 / (M0 - c.M1)^2` (kernel units; the
    /// full kernel's roughness R(k) inside): the estimate's variance is `q E V / h^2` for
    /// hits of mean power-weighted power q. Empty when there is no grid.
    pub variance: Vec<f64>,
    /// The estimator applied to the signed powers [`Sample::split`]: `(A - B) / 2`,
    /// channels summed (see [`SplitHalf`]). Empty when there is no grid.
    pub diff: Vec<f64>,
}

/// The fixed-width estimate over a prepared domain. Points off the surface carry their
/// nearest valid point's variance factor and difference. `hits` is the number of hits the
/// samples stand for (more than `samples.len()` where hits were merged per bin): formula 6
/// counts hits. Once `cancel` is cancelled it returns early without a grid (checked
/// between stages and by every row band of the splat).
pub(crate) fn estimate_fixed(
    domain: &Domain,
    samples: &[Sample],
    hits: usize,
    params: &ReconstructParams,
    cancel: &CancelToken,
) -> FixedEstimate {
    let empty = |rec| FixedEstimate {
        rec,
        variance: Vec::new(),
        diff: Vec::new(),
    };
    let n = hits;
    let total: DVec3 = samples.iter().map(|s| s.phi).sum();
    // Guard: every domain has positive area (validated shapes); if not, no mean.
    let mean = if domain.area > 0.0 {
        total / domain.area
    } else {
        DVec3::ZERO
    };
    let mut out = Reconstruction {
        grid: None,
        hits_used: n,
        h: 0.0,
        d: 0.0,
        mean_irradiance: mean,
        note: None,
        adaptive: None,
        split_half: None,
    };
    if n < params.min_hits.max(1) {
        out.note = Some(format!(
            "{n} hits, fewer than min_hits = {}: no grid",
            params.min_hits.max(1)
        ));
        return empty(out);
    }
    if cancel.is_cancelled() {
        return empty(out);
    }
    let periods = (domain.period_u, domain.period_v);
    let plan = match plan_grid(domain.area, n, &domain.bounds, domain.size, periods, params) {
        Ok(p) => p,
        Err(e) => {
            out.note = Some(format!("no grid: {e}"));
            return empty(out);
        }
    };
    out.h = plan.h;
    out.d = plan.d;
    let b = domain.bounds;
    let lat = Lattice {
        min: b.min,
        du: (b.max.x - b.min.x) / (plan.nu - 1) as f64,
        dv: (b.max.y - b.min.y) / (plan.nv - 1) as f64,
        nu: plan.nu,
        nv: plan.nv,
    };
    // Guard: every later index computation divides by du and dv.
    if !(lat.du > 0.0 && lat.dv > 0.0) {
        out.note = Some("no grid: the chart rectangle has zero width".into());
        return empty(out);
    }
    let (h, kernel) = (plan.h, params.kernel);
    let inside = inside_flags(domain, &lat);

    let moments = border_moments(domain, &lat, &inside, h, params);
    if cancel.is_cancelled() {
        return empty(out);
    }
    let full = Moments::full(kernel);
    let (coef, s1_index, s1_count) = linear_weights(&moments, &inside, full, params);

    // The paper's correction scales each hit by its lattice points' ratio.
    let scaled: Vec<Sample>;
    let samples = if params.border == BorderCorrection::PaperHitScaling {
        scaled = samples
            .par_iter()
            .map(|s| {
                let f = paper_factor(domain, &lat, &inside, s.uv, h);
                Sample {
                    uv: s.uv,
                    phi: s.phi * f,
                    split: s.split * f,
                }
            })
            .collect();
        &scaled[..]
    } else {
        samples
    };

    let (acc0, acc1) = splat_bands(
        samples, domain, &lat, &s1_index, s1_count, h, kernel, cancel,
    );
    if cancel.is_cancelled() {
        return empty(out);
    }

    let (mut values, variance, diff, valid) = point_estimates(
        &coef, &moments, full, &s1_index, &acc0, &acc1, &lat, h, domain,
    );
    if !extrapolate(&mut values, &valid, lat.nu, lat.nv) {
        values.fill(mean);
        out.add_note(
            "no grid point lies on the surface with enough kernel mass: the grid holds the mean irradiance"
                .into(),
        );
    }
    if plan.h_capped {
        out.add_note(format!(
            "h capped at {:.3e} m (max_h_fraction of the surface's size)",
            plan.h
        ));
    }
    if plan.coarsened {
        out.add_note(format!(
            "grid coarsened to {} x {} (max_grid_points)",
            plan.nu, plan.nv
        ));
    }
    out.grid = Some(Grid {
        bounds: domain.bounds,
        nu: lat.nu,
        nv: lat.nv,
        values: values
            .iter()
            .map(|v| [v.x as f32, v.y as f32, v.z as f32])
            .collect(),
        inside,
    });
    FixedEstimate {
        rec: out,
        variance,
        diff,
    }
}

/// The estimate at every grid point on the surface from the splatted sums (the local
/// linear combination where a point has first-moment sums), with its variance factor and
/// split-half difference; seams copied, and the variance and difference extrapolated off
/// the surface. `valid` marks the points that got an estimate (the values are
/// extrapolated by the caller, which must handle a grid with none).
#[expect(
    clippy::too_many_arguments,
    reason = "the sums and weights as the estimate has prepared them"
)]
fn point_estimates(
    coef: &[LinearWeight],
    moments: &[Option<Moments>],
    full: Moments,
    s1_index: &[u32],
    acc0: &[[f64; 4]],
    acc1: &[[f64; 8]],
    lat: &Lattice,
    h: f64,
    domain: &Domain,
) -> (Vec<DVec3>, Vec<f64>, Vec<f64>, Vec<bool>) {
    let npts = lat.nu * lat.nv;
    let inv_h2 = 1.0 / (h * h);
    let mut values = vec![DVec3::ZERO; npts];
    let mut variance = vec![0.0f64; npts];
    let mut diff = vec![0.0f64; npts];
    let mut valid = vec![false; npts];
    for k in 0..npts {
        let Some((c, denom)) = coef[k] else {
            continue;
        };
        variance[k] = moments[k].unwrap_or(full).variance(c);
        let a0 = &acc0[k];
        let mut e = DVec3::new(a0[0], a0[1], a0[2]);
        let mut d = a0[3];
        if s1_index[k] != NO_S1 {
            let a = &acc1[s1_index[k] as usize];
            e -= DVec3::new(a[0], a[1], a[2]) * c.x + DVec3::new(a[3], a[4], a[5]) * c.y;
            d -= a[6] * c.x + a[7] * c.y;
        }
        // Guard: denom >= 0.1 M0 >= 0.002 (or 1) by `coefficients`.
        let scale = inv_h2 / denom;
        values[k] = (e * scale).max(DVec3::ZERO);
        // The difference is signed: no clamp.
        diff[k] = d * scale;
        valid[k] = true;
    }
    // A wrapping chart's last column (row) is its first.
    let periods = (domain.period_u, domain.period_v);
    copy_seams(&mut values, lat.nu, lat.nv, periods);
    copy_seams(&mut variance, lat.nu, lat.nv, periods);
    copy_seams(&mut diff, lat.nu, lat.nv, periods);
    copy_seams(&mut valid, lat.nu, lat.nv, periods);
    extrapolate(&mut variance, &valid, lat.nu, lat.nv);
    extrapolate(&mut diff, &valid, lat.nu, lat.nv);
    (values, variance, diff, valid)
}

/// The kernel moments of the grid points whose support leaves the surface (`None` where
/// the whole kernel lies on it, or where no correction asks for them): exact sub-cell
/// moments over the polygon mask, or per row on a rectangular chart.
fn border_moments(
    domain: &Domain,
    lat: &Lattice,
    inside: &[bool],
    h: f64,
    params: &ReconstructParams,
) -> Vec<Option<Moments>> {
    let (kernel, npts) = (params.kernel, lat.nu * lat.nv);
    let corrected = matches!(
        params.border,
        BorderCorrection::Renormalise | BorderCorrection::LocalLinear
    );
    let q = params.quadrature.max(2) as usize;
    let mut moments: Vec<Option<Moments>> = vec![None; npts];
    if corrected {
        match domain.region {
            Region::Polygons(_) => {
                // Sub-cells per cell: q per kernel radius (at most 16).
                let s = ((q as f64 * lat.du.max(lat.dv) / h).ceil() as usize).clamp(2, 16);
                let mask = CellMask::build(domain, lat, s);
                let table = MomentTable::new(lat, h, s, kernel);
                let border: Vec<usize> = (0..npts)
                    .into_par_iter()
                    .filter(|&k| {
                        let (ci0, ci1, cj0, cj1) =
                            support_cells(lat, lat.point(k % lat.nu, k / lat.nu), h);
                        inside[k] && !mask.box_inside(ci0, ci1, cj0, cj1)
                    })
                    .collect();
                let m: Vec<Moments> = border
                    .par_iter()
                    .map(|&k| flat_moments(&mask, &table, lat, k % lat.nu, k / lat.nu, h, kernel))
                    .collect();
                for (k, m) in border.into_iter().zip(m) {
                    moments[k] = Some(m);
                }
            }
            Region::Rect => {
                let rows: Vec<Moments> = (0..lat.nv)
                    .into_par_iter()
                    .map(|j| row_moments(domain, lat.point(0, j).y, h, kernel, 2 * q))
                    .collect();
                for (j, m) in rows.into_iter().enumerate() {
                    for i in 0..lat.nu {
                        moments[j * lat.nu + i] = Some(m);
                    }
                }
            }
        }
    }
    moments
}

/// A point's local linear weights: the first-moment coefficients and the denominator
/// (`None` off the surface).
type LinearWeight = Option<(DVec2, f64)>;

/// The local linear weights of each point on the surface (its moments, or the full
/// kernel's), and the index of the points that carry first-moment sums: only local linear
/// points with moments do.
fn linear_weights(
    moments: &[Option<Moments>],
    inside: &[bool],
    full: Moments,
    params: &ReconstructParams,
) -> (Vec<LinearWeight>, Vec<u32>, u32) {
    let npts = inside.len();
    let coef: Vec<Option<(DVec2, f64)>> = (0..npts)
        .map(|k| {
            inside[k]
                .then(|| {
                    moments[k]
                        .unwrap_or(full)
                        .coefficients(params.border, params.border_variance_cap)
                })
                .flatten()
        })
        .collect();
    let mut s1_index = vec![NO_S1; npts];
    let mut s1_count = 0u32;
    for k in 0..npts {
        if let Some((c, _)) = coef[k]
            && c != DVec2::ZERO
        {
            s1_index[k] = s1_count;
            s1_count += 1;
        }
    }

    (coef, s1_index, s1_count)
}

/// Splats `samples` band by band ([`BAND_ROWS`] rows each, one rayon task per band, so that
/// the sums run in an order fixed by the data): the zeroth-moment sums of every point and
/// the first-moment sums of the points `s1_index` names. Stops early once `cancel` is
/// cancelled (the caller checks it).
#[expect(
    clippy::too_many_arguments,
    reason = "the splat's inputs as the estimate has prepared them"
)]
fn splat_bands(
    samples: &[Sample],
    domain: &Domain,
    lat: &Lattice,
    s1_index: &[u32],
    s1_count: u32,
    h: f64,
    kernel: super::kernel::KernelKind,
    cancel: &CancelToken,
) -> (Vec<[f64; 4]>, Vec<[f64; 8]>) {
    let npts = lat.nu * lat.nv;
    let buckets = RowBuckets::new(samples, lat, domain.period_v.is_some());
    let su_rows: Vec<f64> = (0..lat.nv).map(|j| domain.su(lat.point(0, j).y)).collect();
    let mut acc0 = vec![[0.0f64; 4]; npts];
    let mut acc1 = vec![[0.0f64; 8]; s1_count as usize];
    // Guard: a zero su (pole, apex) has an infinite reciprocal: the whole row is in reach.
    let inv_su_rows: Vec<f64> = su_rows
        .iter()
        .map(|&su| if su > 0.0 { 1.0 / su } else { f64::INFINITY })
        .collect();
    let splat = Splat {
        lat,
        su_rows: &su_rows,
        inv_su_rows: &inv_su_rows,
        s1_index,
        h,
        inv_h: 1.0 / h,
        inv_du: 1.0 / lat.du,
        kernel,
        period_u: domain.period_u,
        period_v: domain.period_v,
    };
    {
        let mut bands: Vec<Band<'_>> = Vec::new();
        let mut rest0: &mut [[f64; 4]] = &mut acc0;
        let mut rest1: &mut [[f64; 8]] = &mut acc1;
        let mut j0 = 0;
        while j0 < lat.nv {
            let j1 = (j0 + BAND_ROWS).min(lat.nv);
            let (a, r0) = std::mem::take(&mut rest0).split_at_mut((j1 - j0) * lat.nu);
            let count = s1_index[j0 * lat.nu..j1 * lat.nu]
                .iter()
                .filter(|&&x| x != NO_S1)
                .count();
            let (b1, r1) = std::mem::take(&mut rest1).split_at_mut(count);
            bands.push((j0, a, b1));
            rest0 = r0;
            rest1 = r1;
            j0 = j1;
        }
        bands.into_par_iter().for_each(|(j0, a0, a1)| {
            if !cancel.is_cancelled() {
                splat.band(a0, a1, j0, &buckets);
            }
        });
    }
    (acc0, acc1)
}

/// One band's rows: first row, the S0 sums of its points, the S1 sums of those that have
/// them.
type Band<'a> = (usize, &'a mut [[f64; 4]], &'a mut [[f64; 8]]);

/// No first-moment accumulator for this point.
const NO_S1: u32 = u32::MAX;

/// Samples grouped by the grid row below them (a stable counting sort: within a row, in
/// input order), stored contiguously so a band reads its samples in sequence.
struct RowBuckets {
    /// Bucket b holds `samples[start[b]..start[b + 1]]`.
    start: Vec<usize>,
    samples: Vec<Sample>,
    /// Buckets (rows) that carry samples: nv, or nv - 1 for a chart wrapping in v.
    rows: usize,
}

impl RowBuckets {
    fn new(input: &[Sample], lat: &Lattice, wrap_v: bool) -> RowBuckets {
        let rows = if wrap_v { lat.nv - 1 } else { lat.nv };
        let inv_dv = 1.0 / lat.dv;
        let row_of = |s: &Sample| {
            let f = floor_i((s.uv.y - lat.min.y) * inv_dv);
            if wrap_v {
                f.rem_euclid(rows as i64) as usize
            } else {
                f.clamp(0, rows as i64 - 1) as usize
            }
        };
        let bucket: Vec<u32> = input.par_iter().map(|s| row_of(s) as u32).collect();
        let mut start = vec![0usize; rows + 1];
        for &b in &bucket {
            start[b as usize + 1] += 1;
        }
        for b in 0..rows {
            start[b + 1] += start[b];
        }
        let mut fill = start.clone();
        let mut samples = vec![
            Sample {
                uv: DVec2::ZERO,
                phi: DVec3::ZERO,
                split: 0.0,
            };
            input.len()
        ];
        for (s, &b) in input.iter().zip(&bucket) {
            samples[fill[b as usize]] = *s;
            fill[b as usize] += 1;
        }
        RowBuckets {
            start,
            samples,
            rows,
        }
    }
}

/// Whether each grid point lies on the surface; points within 1e-9 of the rectangle's
/// diagonal of a border count as on it (the polygon's own corners and edges are samples).
pub(super) fn inside_flags(domain: &Domain, lat: &Lattice) -> Vec<bool> {
    if matches!(domain.region, Region::Rect) {
        return vec![true; lat.nu * lat.nv];
    }
    let eps = 1e-9 * (domain.bounds.max - domain.bounds.min).length();
    let rows: Vec<Vec<bool>> = (0..lat.nv)
        .into_par_iter()
        .map(|j| {
            let y = lat.point(0, j).y;
            let (mut s0, mut s1, mut s2) = (Vec::new(), Vec::new(), Vec::new());
            domain.spans(y, &mut s0);
            domain.spans(y - eps, &mut s1);
            domain.spans(y + eps, &mut s2);
            (0..lat.nu)
                .map(|i| {
                    let x = lat.point(i, j).x;
                    in_spans(&s0, x)
                        || [&s1, &s2]
                            .iter()
                            .any(|s| in_spans(s, x - eps) || in_spans(s, x + eps))
                })
                .collect()
        })
        .collect();
    rows.concat()
}

/// The paper's per-hit factor: lattice points within the hit's support (the lattice
/// continued beyond the chart rectangle) over those on the surface; 0 when none is on it.
fn paper_factor(domain: &Domain, lat: &Lattice, inside: &[bool], uv: DVec2, h: f64) -> f64 {
    let j0 = ((uv.y - h - lat.min.y) / lat.dv).ceil() as i64;
    let j1 = ((uv.y + h - lat.min.y) / lat.dv).floor() as i64;
    let (mut all, mut on) = (0.0f64, 0.0f64);
    let nuq = if domain.period_u.is_some() {
        lat.nu - 1
    } else {
        lat.nu
    } as i64;
    let nvq = if domain.period_v.is_some() {
        lat.nv - 1
    } else {
        lat.nv
    } as i64;
    for jj in j0..=j1 {
        let y = lat.min.y + jj as f64 * lat.dv;
        let dy = y - uv.y;
        let rem = h * h - dy * dy;
        if rem <= 0.0 {
            continue;
        }
        let j = if domain.period_v.is_some() {
            Some(jj.rem_euclid(nvq))
        } else {
            (0..nvq).contains(&jj).then_some(jj)
        };
        let su = domain.su(y.clamp(domain.bounds.min.y, domain.bounds.max.y));
        let w = if su > 0.0 {
            rem.sqrt() / su
        } else {
            f64::INFINITY
        };
        let lo = ((uv.x - w - lat.min.x) / lat.du).ceil();
        let hi = ((uv.x + w - lat.min.x) / lat.du).floor();
        let count = if domain.period_u.is_some() {
            (hi - lo + 1.0).clamp(0.0, nuq as f64)
        } else {
            (hi - lo + 1.0).max(0.0)
        };
        all += count;
        let Some(j) = j else { continue };
        if count <= 0.0 {
            continue;
        }
        let (i0, i1) = if domain.period_u.is_some() && count >= nuq as f64 {
            (0, nuq - 1)
        } else {
            (lo as i64, hi as i64)
        };
        for ii in i0..=i1 {
            let i = if domain.period_u.is_some() {
                ii.rem_euclid(nuq)
            } else if (0..nuq).contains(&ii) {
                ii
            } else {
                continue;
            };
            if inside[j as usize * lat.nu + i as usize] {
                on += 1.0;
            }
        }
    }
    // Guard: no lattice point of the support on the surface means the hit reaches no
    // estimate at all.
    if on > 0.0 { all / on } else { 0.0 }
}

/// `floor(t)` as an integer without a libm call (baseline x86-64 has no rounding
/// instruction); exact for |t| < 2^52, saturating beyond.
#[inline(always)]
fn floor_i(t: f64) -> i64 {
    let i = t as i64;
    if (i as f64) > t { i - 1 } else { i }
}

/// `ceil(t)` as an integer, like [`floor_i`].
#[inline(always)]
fn ceil_i(t: f64) -> i64 {
    let i = t as i64;
    if (i as f64) < t { i + 1 } else { i }
}

/// What every band's splatting shares.
struct Splat<'a> {
    lat: &'a Lattice,
    /// su per row, and its reciprocal (infinite where su = 0).
    su_rows: &'a [f64],
    inv_su_rows: &'a [f64],
    s1_index: &'a [u32],
    h: f64,
    inv_h: f64,
    inv_du: f64,
    kernel: super::kernel::KernelKind,
    period_u: Option<f64>,
    period_v: Option<f64>,
}

impl Splat<'_> {
    /// Splats every sample that reaches rows `j0..` (as many as `acc0` holds) into them;
    /// `acc1` holds the first-moment sums of those rows' points that have one, in order.
    fn band(&self, acc0: &mut [[f64; 4]], acc1: &mut [[f64; 8]], j0: usize, buckets: &RowBuckets) {
        // One monomorphised loop per kernel: no dispatch per grid point.
        match self.kernel {
            super::kernel::KernelKind::Epanechnikov => {
                self.band_with(acc0, acc1, j0, buckets, |r2: f64| {
                    std::f64::consts::FRAC_2_PI * (1.0 - r2)
                })
            }
            super::kernel::KernelKind::Biweight => {
                self.band_with(acc0, acc1, j0, buckets, |r2: f64| {
                    let t = (1.0 - r2).max(0.0);
                    3.0 / std::f64::consts::PI * t * t
                })
            }
        }
    }

    /// [`Splat::band`] with the kernel `k(r2)`, which must be <= 0 for r2 >= 1 (it is
    /// clamped at 0).
    fn band_with(
        &self,
        acc0: &mut [[f64; 4]],
        acc1: &mut [[f64; 8]],
        j0: usize,
        buckets: &RowBuckets,
        k: impl Fn(f64) -> f64 + Copy,
    ) {
        let lat = self.lat;
        let nu = lat.nu;
        // Rows that carry their own values (a wrapping chart's last row copies the first).
        let last_row = if self.period_v.is_some() {
            lat.nv - 2
        } else {
            lat.nv - 1
        };
        let j1 = (j0 + acc0.len() / nu - 1).min(last_row);
        if j0 > j1 {
            return;
        }
        let s1_base = self.s1_index[j0 * nu..]
            .iter()
            .find(|&&x| x != NO_S1)
            .copied()
            .unwrap_or(0);
        let inv_dv = 1.0 / lat.dv;
        // Buckets (rows below a sample) that can reach rows j0..=j1.
        let reach = ceil_i(self.h * inv_dv) + 1;
        let (b0, b1) = (j0 as i64 - reach, j1 as i64 + reach);
        let nb = buckets.rows as i64;
        for bb in b0..=b1 {
            let (bucket, shift) = match self.period_v {
                Some(p) => {
                    let b = bb.rem_euclid(nb);
                    (b, ((bb - b) / nb) as f64 * p)
                }
                None if (0..nb).contains(&bb) => (bb, 0.0),
                None => continue,
            };
            let range = buckets.start[bucket as usize]..buckets.start[bucket as usize + 1];
            for s in &buckets.samples[range] {
                let v = s.uv.y + shift;
                let r0 = ceil_i((v - self.h - lat.min.y) * inv_dv).max(j0 as i64);
                let r1 = floor_i((v + self.h - lat.min.y) * inv_dv).min(j1 as i64);
                for j in r0..=r1 {
                    let j = j as usize;
                    let row0 = &mut acc0[(j - j0) * nu..(j - j0 + 1) * nu];
                    let idx = &self.s1_index[j * nu..(j + 1) * nu];
                    let dv = v - (lat.min.y + j as f64 * lat.dv);
                    let su = (self.su_rows[j], self.inv_su_rows[j]);
                    self.row(row0, acc1, idx, s1_base, su, dv, s, k);
                }
            }
        }
    }

    /// Splats sample `s` into one row at v-offset `dv` (sample minus row) with scale su.
    #[expect(
        clippy::too_many_arguments,
        reason = "the splat's inner row: inlined, its inputs are the caller's loop variables"
    )]
    #[inline(always)]
    fn row(
        &self,
        row0: &mut [[f64; 4]],
        acc1: &mut [[f64; 8]],
        idx: &[u32],
        s1_base: u32,
        (su, inv_su): (f64, f64),
        dv: f64,
        s: &Sample,
        k: impl Fn(f64) -> f64 + Copy,
    ) {
        let lat = self.lat;
        let rem = self.h * self.h - dv * dv;
        if rem <= 0.0 {
            return;
        }
        let inv_h = self.inv_h;
        let b = dv * inv_h;
        let b2 = b * b;
        let sa = su * inv_h;
        // Half-width of the support in chart u; a zero su (pole, apex) has an infinite
        // reciprocal and reaches the whole row.
        let w = rem.sqrt() * inv_su;
        let (phi, split) = (s.phi, s.split);
        let mut add = |i: usize, du: f64| {
            let a = sa * du;
            // The column range is the support's chord, so r2 < 1 up to rounding; the clamp
            // (not a branch) zeroes what rounding lets through.
            let kv = k(a * a + b2).max(0.0);
            let p = phi * kv;
            let ps = split * kv;
            let acc = &mut row0[i];
            acc[0] += p.x;
            acc[1] += p.y;
            acc[2] += p.z;
            acc[3] += ps;
            let x = idx[i];
            if x != NO_S1 {
                let m = &mut acc1[(x - s1_base) as usize];
                m[0] += p.x * a;
                m[1] += p.y * a;
                m[2] += p.z * a;
                m[3] += p.x * b;
                m[4] += p.y * b;
                m[5] += p.z * b;
                m[6] += ps * a;
                m[7] += ps * b;
            }
        };
        let inv_du = self.inv_du;
        match self.period_u {
            None => {
                let lo = if w.is_finite() {
                    ceil_i((s.uv.x - w - lat.min.x) * inv_du).max(0)
                } else {
                    0
                };
                let hi = if w.is_finite() {
                    floor_i((s.uv.x + w - lat.min.x) * inv_du).min(lat.nu as i64 - 1)
                } else {
                    lat.nu as i64 - 1
                };
                let mut du = s.uv.x - (lat.min.x + lo as f64 * lat.du);
                for i in lo..=hi {
                    add(i as usize, du);
                    du -= lat.du;
                }
            }
            Some(p) => {
                let nuq = lat.nu - 1;
                let (lo, hi) = if 2.0 * w < p {
                    (
                        ceil_i((s.uv.x - w - lat.min.x) * inv_du),
                        floor_i((s.uv.x + w - lat.min.x) * inv_du),
                    )
                } else {
                    (0, i64::MAX)
                };
                if hi == i64::MAX || hi - lo + 1 >= nuq as i64 {
                    // Every column once, at its nearest image.
                    for i in 0..nuq {
                        let du = s.uv.x - (lat.min.x + i as f64 * lat.du);
                        add(i, du - p * (du / p).round());
                    }
                } else {
                    for ii in lo..=hi {
                        let i = ii.rem_euclid(nuq as i64) as usize;
                        add(i, s.uv.x - (lat.min.x + ii as f64 * lat.du));
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::rng::Rng;
    use crate::pipeline::reconstruct::kernel::KernelKind;
    use crate::pipeline::reconstruct::reconstruct_domain;
    use crate::scene::surface::Shape;

    /// Formula 2 the obvious way: every hit against every grid point, distances in the
    /// chart's metric at the grid point, wrapped to the nearest image.
    fn brute_force(
        domain: &Domain,
        samples: &[Sample],
        grid: &Grid,
        h: f64,
        k: KernelKind,
    ) -> Vec<DVec3> {
        let wrap = |d: f64, p: Option<f64>| match p {
            Some(p) => d - p * (d / p).round(),
            None => d,
        };
        let mut out = Vec::new();
        for j in 0..grid.nv {
            for i in 0..grid.nu {
                let x = grid.point(i, j);
                let su = domain.su(x.y);
                let mut e = DVec3::ZERO;
                for s in samples {
                    let du = wrap(s.uv.x - x.x, domain.period_u) * su;
                    let dv = wrap(s.uv.y - x.y, domain.period_v);
                    e += s.phi * k.eval_r2((du * du + dv * dv) / (h * h));
                }
                out.push(e / (h * h));
            }
        }
        out
    }

    fn random_samples(shape: &Shape, n: usize, seed: u64) -> Vec<Sample> {
        let b = shape.chart_bounds();
        let mut rng = Rng::new(seed, 0, 0);
        (0..n)
            .map(|k| {
                Sample::new(
                    b.min + (b.max - b.min) * rng.next_2d_f64(),
                    DVec3::new(rng.next_f64(), rng.next_f64(), 1.0) * 1e-3,
                    k % 2 == 0,
                )
            })
            .collect()
    }

    /// A quadrilateral, a sphere, a torus and a cone: every chart kind (flat, poles,
    /// wrapping in u and v, an apex).
    fn chart_kinds() -> [Shape; 4] {
        [
            Shape::Polygon(crate::scene::Polygon {
                vertices: vec![
                    glam::DVec3::ZERO,
                    glam::DVec3::new(1.3, 0.0, 0.0),
                    glam::DVec3::new(1.0, 0.8, 0.0),
                    glam::DVec3::new(0.1, 0.6, 0.0),
                ],
                holes: vec![],
                normals: None,
            }),
            Shape::Sphere {
                center: glam::DVec3::ZERO,
                radius: 0.4,
                inward: false,
            },
            Shape::Torus {
                center: glam::DVec3::ZERO,
                normal: glam::DVec3::Z,
                r_inner: 0.3,
                r_outer: 0.7,
                inward: false,
            },
            Shape::Cone {
                base: glam::DVec3::ZERO,
                base_radius: 0.5,
                top: glam::DVec3::Z,
                top_radius: 0.0,
                inward: false,
            },
        ]
    }

    #[test]
    fn splatting_equals_the_brute_force_sum() {
        let shapes = chart_kinds();
        for kernel in [KernelKind::Epanechnikov, KernelKind::Biweight] {
            for shape in &shapes {
                let domain = Domain::of_shape(shape);
                let samples = random_samples(shape, 3000, 4);
                let params = ReconstructParams {
                    c1: 6.0,
                    c2: 2.0,
                    kernel,
                    border: BorderCorrection::None,
                    adaptive_scales: 1,
                    ..ReconstructParams::default()
                };
                let r = reconstruct_domain(&domain, &samples, &params, &CancelToken::never());
                let g = r.grid.as_ref().unwrap();
                let want = brute_force(&domain, &samples, g, r.h, kernel);
                let scale = want.iter().map(|v| v.max_element()).fold(0.0, f64::max);
                for (k, w) in want.iter().enumerate() {
                    if !g.inside[k] {
                        continue;
                    }
                    let got = g.at(k % g.nu, k / g.nu);
                    assert!(
                        (got - *w).abs().max_element() <= 1e-6 * scale,
                        "{} {kernel:?} point {k}: {got} vs {w}",
                        shape.kind()
                    );
                }
            }
        }
    }

    /// The split-half difference accumulated in the estimate's own splat is `(A - B) / 2`
    /// of the two halves reconstructed apart (twice the power, the same kernel width and
    /// lattice: `estimate_fixed` plans both from the full hit count), border correction
    /// included; and the estimate is their mean.
    #[test]
    fn the_split_half_difference_is_the_two_halves_reconstructed_apart() {
        // The polygon and the torus (a flat chart with borders, one wrapping both ways).
        let [polygon, _, torus, _] = chart_kinds();
        let shapes = [polygon, torus];
        for shape in &shapes {
            let domain = Domain::of_shape(shape);
            let samples = random_samples(shape, 4000, 9);
            let n = samples.len();
            let params = ReconstructParams::default();
            let half = |a: bool| -> Vec<Sample> {
                samples
                    .iter()
                    .filter(|s| (s.split >= 0.0) == a)
                    .map(|s| Sample::new(s.uv, s.phi * 2.0, a))
                    .collect()
            };
            let never = CancelToken::never();
            let f = estimate_fixed(&domain, &samples, n, &params, &never);
            let a = estimate_fixed(&domain, &half(true), n, &params, &never);
            let b = estimate_fixed(&domain, &half(false), n, &params, &never);
            let (gf, ga, gb) = (
                f.rec.grid.as_ref().unwrap(),
                a.rec.grid.as_ref().unwrap(),
                b.rec.grid.as_ref().unwrap(),
            );
            assert_eq!((ga.nu, ga.nv), (gf.nu, gf.nv));
            let sum = |g: &Grid, k: usize| g.values[k].iter().map(|&x| x as f64).sum::<f64>();
            let scale = (0..gf.values.len()).map(|k| sum(gf, k)).fold(0.0, f64::max);
            let mut checked = 0;
            for k in 0..gf.values.len() {
                // Off the surface the values are extrapolated, and a negative estimate is
                // clamped to 0 in each grid but not in the difference.
                let clamped = gf.values[k]
                    .iter()
                    .chain(&ga.values[k])
                    .chain(&gb.values[k])
                    .any(|&x| x <= 0.0);
                if !gf.inside[k] || clamped {
                    continue;
                }
                let (sa, sb) = (sum(ga, k), sum(gb, k));
                assert!(
                    (f.diff[k] - (sa - sb) / 2.0).abs() <= 1e-5 * scale,
                    "{} point {k}: {} vs {}",
                    shape.kind(),
                    f.diff[k],
                    (sa - sb) / 2.0
                );
                assert!((sum(gf, k) - (sa + sb) / 2.0).abs() <= 1e-5 * scale);
                checked += 1;
            }
            assert!(checked > gf.values.len() / 2, "{checked}");
            // The side's figure: the noise of 4000 hits, a few percent.
            let [na, nb] = hits_per_half(&samples);
            let e = split_half_of(gf, &f.diff, [na, nb]).unwrap();
            assert!(e.rel_std_error > 0.005 && e.rel_std_error < 0.3, "{e:?}");
        }
    }

    /// No estimate from a side whose hits all fell in one half, or from a black grid.
    #[test]
    fn the_split_half_figure_needs_both_halves_and_power() {
        let grid = Grid {
            bounds: crate::scene::surface::ChartBounds {
                min: DVec2::ZERO,
                max: DVec2::ONE,
            },
            nu: 2,
            nv: 2,
            values: vec![[1.0; 3]; 4],
            inside: vec![true; 4],
        };
        let diff = [0.1, -0.1, 0.1, -0.1];
        let e = split_half_of(&grid, &diff, [5, 5]).unwrap();
        assert!((e.rel_std_error - 0.1 / 3.0).abs() < 1e-9, "{e:?}");
        assert_eq!(split_half_of(&grid, &diff, [10, 0]), None);
        let black = Grid {
            values: vec![[0.0; 3]; 4],
            ..grid.clone()
        };
        assert_eq!(split_half_of(&black, &diff, [5, 5]), None);
        let outside = Grid {
            inside: vec![false; 4],
            ..grid
        };
        assert_eq!(split_half_of(&outside, &diff, [5, 5]), None);
    }

    #[test]
    fn integer_rounding_matches_floor_and_ceil() {
        for t in [-3.5, -3.0, -0.2, 0.0, 0.7, 2.0, 1e6 + 0.5, -1e6 - 0.5] {
            assert_eq!(floor_i(t), t.floor() as i64, "{t}");
            assert_eq!(ceil_i(t), t.ceil() as i64, "{t}");
        }
    }
}
