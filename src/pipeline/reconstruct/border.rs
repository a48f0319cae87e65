//! Border correction: what to do where a kernel's support leaves the surface, and the
//! values of grid points that lie off the surface.
//!
//! A kernel centred within h of a border loses the part of its support outside the surface,
//! so the plain estimate (formula 2) falls to about 1/2 at a straight edge and 1/4 at a
//! right-angle corner (NUMERICS.md C.1.1). Four corrections are offered:
//!
//! * [`BorderCorrection::None`]: formula 2 as is (for measurements).
//! * [`BorderCorrection::PaperHitScaling`]: the paper's: each hit's contribution is scaled
//!   by (lattice points in its support) / (those on the surface), so that its volume on the
//!   grid stays one. It conserves power but does not restore the level at the border: the
//!   hits that reach a border point are scaled by their *own* loss, not the point's.
//! * [`BorderCorrection::Renormalise`]: the estimate at x is divided by the kernel mass
//!   `M0(x) = int_S k(|x - y| / h) dA(y) / h^2` that lies on the surface (Jones 1993's
//!   "cut-and-normalise"). Exact for a constant E; a gradient at the border leaves a bias of
//!   `h E' m1 / M0` (0.34 h E' at a straight edge for Epanechnikov).
//! * [`BorderCorrection::LocalLinear`] (default): local linear density estimation (Jones
//!   1993, "Simple boundary correction for kernel density estimation", Statistics and
//!   Computing 3; used for photon density by Walter et al. 1997, "Global illumination using
//!   local linear density estimation", ACM TOG 16(3)). With the kernel moments over the
//!   surface `M0`, `M1 = int k delta`, `M2 = int k delta delta^T` (delta = (y - x) / h),
//!   `E(x) = sum_j phi_j k_j (1 - c . delta_j) / (h^2 (M0 - c . M1))`, `c = M2^-1 M1`:
//!   exact for any E linear over the support, so the border bias is O(h^2) as inside. Where
//!   M2 is ill-conditioned (a sliver of support) or the denominator falls below a tenth of
//!   M0 (variance blow-up), it falls back to renormalisation.
//!
//! The moments of a grid point whose support is wholly on a flat surface are the full
//! kernel's (1, 0, mu2 I): no work. Others are integrated numerically over a sub-sampled
//! mask of the surface: each grid cell crossed by a polygon edge carries the exactly covered
//! fraction of each of its s x s sub-cells (so an edge at any position and angle cuts the
//! right mass, to 0.1% of the half-disc's), wholly covered cells add precomputed per-offset
//! sums, and all sums are divided by the same quadrature over the whole support, which
//! cancels the quadrature's own error to first order. Curved charts wrap in u, so their
//! moments depend on the row alone: exact across u (the kernels are polynomials), a
//! midpoint rule along v cut exactly at the chart's ends, with the chart's area element
//! su(v), which also corrects the metric's distortion near poles and apexes.
//!
//! Grid points off the surface (and the rare on-surface point whose support holds less
//! than [`MIN_MASS`] of the kernel) take the value of the nearest valid point (multi-source
//! breadth-first search over the 8-neighbourhood), so that interpolation near a border
//! sees a continuation of the inside values and never 0.

use std::collections::VecDeque;

use glam::DVec2;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::domain::{Domain, in_spans};
use super::kernel::KernelKind;

/// How the estimate is corrected where the kernel's support leaves the surface.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BorderCorrection {
    /// No correction (formula 2 as is).
    None,
    /// The paper's per-hit scaling by lattice-point counts.
    PaperHitScaling,
    /// Divide by the kernel mass on the surface.
    Renormalise,
    /// Local linear estimation (default).
    #[default]
    LocalLinear,
}

/// Smallest kernel mass on the surface for which a grid point's estimate is used; below it
/// the point is extrapolated from its neighbours like an outside point.
pub const MIN_MASS: f64 = 0.02;

/// Kernel moments over the surface at one grid point, in units of h (delta = (y - x) / h),
/// with the moments of k^2 that give the estimate's variance.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Moments {
    /// Mass `int k dA / h^2` (1 for a full support).
    pub m0: f64,
    /// First moment `int k delta`.
    pub m1: DVec2,
    /// Second moment `int k delta delta^T` as (xx, xy, yy).
    pub m2: [f64; 3],
    /// `int k^2`.
    pub k0: f64,
    /// `int k^2 delta`.
    pub k1: DVec2,
    /// `int k^2 delta delta^T` as (xx, xy, yy).
    pub k2: [f64; 3],
}

impl Moments {
    /// The moments of a support wholly on a flat surface (only m0, m1, m2 are used there).
    pub fn full(kernel: KernelKind) -> Moments {
        Moments {
            m0: 1.0,
            m2: [kernel.mu2(), 0.0, kernel.mu2()],
            k0: kernel.roughness(),
            ..Moments::default()
        }
    }

    /// Adds weight-k sample at delta `d` (both k and k^2 moments).
    #[inline]
    fn add(&mut self, k: f64, d: DVec2) {
        self.m0 += k;
        self.m1 += d * k;
        self.m2[0] += d.x * d.x * k;
        self.m2[1] += d.x * d.y * k;
        self.m2[2] += d.y * d.y * k;
        let k2 = k * k;
        self.k0 += k2;
        self.k1 += d * k2;
        self.k2[0] += d.x * d.x * k2;
        self.k2[1] += d.x * d.y * k2;
        self.k2[2] += d.y * d.y * k2;
    }

    fn add_all(&mut self, o: &Moments) {
        self.m0 += o.m0;
        self.m1 += o.m1;
        self.k0 += o.k0;
        self.k1 += o.k1;
        for i in 0..3 {
            self.m2[i] += o.m2[i];
            self.k2[i] += o.k2[i];
        }
    }

    /// Multiplies the k moments by `a` and the k^2 moments by `b`.
    fn scaled(&self, a: f64, b: f64) -> Moments {
        Moments {
            m0: self.m0 * a,
            m1: self.m1 * a,
            m2: self.m2.map(|m| m * a),
            k0: self.k0 * b,
            k1: self.k1 * b,
            k2: self.k2.map(|m| m * b),
        }
    }

    /// The linear weight `c` and the denominator of the estimate
    /// `(S0 - c . S1) / (h^2 denom)`, or `None` when the support holds too little of the
    /// kernel for an estimate. `variance_cap` bounds the local linear estimate's variance
    /// at that many times the renormalised estimate's, by shrinking c toward 0.
    pub fn coefficients(
        &self,
        border: BorderCorrection,
        variance_cap: f64,
    ) -> Option<(DVec2, f64)> {
        match border {
            BorderCorrection::None | BorderCorrection::PaperHitScaling => Some((DVec2::ZERO, 1.0)),
            BorderCorrection::Renormalise => {
                (self.m0 >= MIN_MASS).then_some((DVec2::ZERO, self.m0))
            }
            BorderCorrection::LocalLinear => {
                if self.m0.is_nan() || self.m0 < MIN_MASS {
                    return None;
                }
                let [a, b, d] = self.m2;
                let det = a * d - b * b;
                let tr = a + d;
                // Guard: invert M2 only when well conditioned (det > 1e-4 tr^2: the smaller
                // eigenvalue is above 1e-4 of the larger).
                if det.is_nan() || det <= 1e-4 * tr * tr {
                    return Some((DVec2::ZERO, self.m0));
                }
                let c =
                    DVec2::new(d * self.m1.x - b * self.m1.y, a * self.m1.y - b * self.m1.x) / det;
                let t = self.shrink(c, variance_cap);
                let c = c * t;
                let denom = self.m0 - c.dot(self.m1);
                // Guard: `shrink` keeps denom >= 0.1 M0 > 0.
                Some((c, denom))
            }
        }
    }

    /// Variance of the estimate with linear weight `c`, relative units:
    /// `int k^2 (1 - c.delta)^2 / (M0 - c.M1)^2` (infinite when the denominator is not
    /// positive).
    pub(crate) fn variance(&self, c: DVec2) -> f64 {
        let den = self.m0 - c.dot(self.m1);
        if den.is_nan() || den <= 0.0 {
            return f64::INFINITY;
        }
        let k2c = DVec2::new(
            self.k2[0] * c.x + self.k2[1] * c.y,
            self.k2[1] * c.x + self.k2[2] * c.y,
        );
        (self.k0 - 2.0 * c.dot(self.k1) + c.dot(k2c)) / (den * den)
    }

    /// Largest t in [0, 1] with `variance(t c) <= cap * variance(0)` and
    /// `M0 - t c.M1 >= 0.1 M0` (bisection; both hold at t = 0).
    fn shrink(&self, c: DVec2, cap: f64) -> f64 {
        let v0 = self.variance(DVec2::ZERO);
        let ok = |t: f64| {
            self.m0 - t * c.dot(self.m1) >= 0.1 * self.m0
                && (!cap.is_finite() || self.variance(c * t) <= cap * v0)
        };
        if ok(1.0) {
            return 1.0;
        }
        let (mut lo, mut hi) = (0.0, 1.0);
        for _ in 0..30 {
            let mid = 0.5 * (lo + hi);
            if ok(mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    }
}

/// A regular lattice: point (i, j) at `min + (i du, j dv)`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Lattice {
    pub min: DVec2,
    pub du: f64,
    pub dv: f64,
    pub nu: usize,
    pub nv: usize,
}

impl Lattice {
    #[inline]
    pub fn point(&self, i: usize, j: usize) -> DVec2 {
        self.min + DVec2::new(i as f64 * self.du, j as f64 * self.dv)
    }
}

const OUT: u8 = 0;
const IN: u8 = 1;
const MIXED: u8 = 2;

/// The surface's mask over the grid's cells: each cell wholly on the surface, wholly off it,
/// or crossed by an edge; the latter carry the covered fraction of each of their s x s
/// sub-cells, exact for straight edges up to second order: each sub-cell row is split at the
/// polygon vertices inside it, and the covered length of each piece is measured exactly at
/// the piece's mid-height (the inside spans are linear in y between vertices).
pub(crate) struct CellMask {
    ncu: usize,
    ncv: usize,
    /// Sub-cells per cell side.
    pub s: usize,
    state: Vec<u8>,
    /// Per cell: offset of its s*s coverage fractions in `cover` (mixed cells only).
    offset: Vec<u32>,
    cover: Vec<f32>,
}

/// What [`CellMask::cell`] reports.
pub(crate) enum Cell<'a> {
    Out,
    In,
    Mixed(&'a [f32]),
}

impl CellMask {
    /// Rasterises the polygon region of `domain` over the cells of `lat`.
    pub fn build(domain: &Domain, lat: &Lattice, s: usize) -> CellMask {
        let s = s.clamp(1, 16);
        let (ncu, ncv) = (lat.nu - 1, lat.nv - 1);
        let mut state = vec![OUT; ncu * ncv];
        let edges = domain.edges();
        // Cells touched by an edge (with a margin of 1e-9 of a cell) are mixed.
        let (eu, ev) = (1e-9 * lat.du, 1e-9 * lat.dv);
        for [a, b] in &edges {
            let (ylo, yhi) = (a.y.min(b.y), a.y.max(b.y));
            let cj0 = (((ylo - ev - lat.min.y) / lat.dv).floor().max(0.0)) as usize;
            let cj1 = (((yhi + ev - lat.min.y) / lat.dv).floor() as i64).min(ncv as i64 - 1);
            for cj in cj0 as i64..=cj1 {
                let cj = cj as usize;
                let y0 = lat.min.y + cj as f64 * lat.dv - ev;
                let y1 = y0 + lat.dv + 2.0 * ev;
                // The segment's x range within the band [y0, y1].
                let (x0, x1) = if (b.y - a.y).abs() <= f64::MIN_POSITIVE {
                    (a.x.min(b.x), a.x.max(b.x))
                } else {
                    let t0 = ((y0 - a.y) / (b.y - a.y)).clamp(0.0, 1.0);
                    let t1 = ((y1 - a.y) / (b.y - a.y)).clamp(0.0, 1.0);
                    let xa = a.x + t0 * (b.x - a.x);
                    let xb = a.x + t1 * (b.x - a.x);
                    (xa.min(xb), xa.max(xb))
                };
                let ci0 = ((x0 - eu - lat.min.x) / lat.du).floor().max(0.0) as usize;
                let ci1 = (((x1 + eu - lat.min.x) / lat.du).floor() as i64).min(ncu as i64 - 1);
                for ci in ci0 as i64..=ci1 {
                    state[cj * ncu + ci as usize] = MIXED;
                }
            }
        }
        // Vertex heights, where the inside spans change slope.
        let mut ys: Vec<f64> = edges.iter().map(|e| e[0].y).collect();
        ys.sort_by(f64::total_cmp);
        ys.dedup();
        // Classify the other cells by their centres, and measure the mixed ones.
        let rows: Vec<(Vec<u8>, Vec<f32>)> = (0..ncv)
            .into_par_iter()
            .map(|cj| {
                let mut st = state[cj * ncu..(cj + 1) * ncu].to_vec();
                let mut spans = Vec::new();
                domain.spans(lat.min.y + (cj as f64 + 0.5) * lat.dv, &mut spans);
                for (ci, c) in st.iter_mut().enumerate() {
                    if *c != MIXED {
                        let x = lat.min.x + (ci as f64 + 0.5) * lat.du;
                        *c = if in_spans(&spans, x) { IN } else { OUT };
                    }
                }
                let mixed: Vec<usize> = (0..ncu).filter(|&ci| st[ci] == MIXED).collect();
                let mut cover = vec![0f32; mixed.len() * s * s];
                if mixed.is_empty() {
                    return (st, cover);
                }
                let (sy, sx) = (lat.dv / s as f64, lat.du / s as f64);
                let mut cuts = Vec::new();
                for b in 0..s {
                    let ya = lat.min.y + cj as f64 * lat.dv + b as f64 * sy;
                    let yb = ya + sy;
                    // Pieces of the sub-row between vertex heights.
                    let k0 = ys.partition_point(|&y| y <= ya);
                    let k1 = ys.partition_point(|&y| y < yb);
                    cuts.clear();
                    cuts.push(ya);
                    cuts.extend_from_slice(&ys[k0..k1]);
                    cuts.push(yb);
                    for w in cuts.windows(2) {
                        let weight = (w[1] - w[0]) / sy;
                        if weight <= 0.0 {
                            continue;
                        }
                        domain.spans(0.5 * (w[0] + w[1]), &mut spans);
                        for (m, &ci) in mixed.iter().enumerate() {
                            for a in 0..s {
                                let xa = lat.min.x + ci as f64 * lat.du + a as f64 * sx;
                                let len = overlap(&spans, xa, xa + sx);
                                cover[(m * s + b) * s + a] += (weight * len / sx) as f32;
                            }
                        }
                    }
                }
                (st, cover)
            })
            .collect();
        let mut state = Vec::with_capacity(ncu * ncv);
        let mut offset = vec![u32::MAX; ncu * ncv];
        let mut cover = Vec::new();
        for (cj, (st, c)) in rows.into_iter().enumerate() {
            let mut m = 0;
            for (ci, &x) in st.iter().enumerate() {
                if x == MIXED {
                    offset[cj * ncu + ci] = (cover.len() + m * s * s) as u32;
                    m += 1;
                }
            }
            state.extend(st);
            cover.extend(c);
        }
        CellMask {
            ncu,
            ncv,
            s,
            state,
            offset,
            cover,
        }
    }

    /// Whether every cell in the index box `[ci0, ci1] x [cj0, cj1]` exists and lies wholly
    /// on the surface.
    pub fn box_inside(&self, ci0: i64, ci1: i64, cj0: i64, cj1: i64) -> bool {
        if ci0 < 0 || cj0 < 0 || ci1 >= self.ncu as i64 || cj1 >= self.ncv as i64 {
            return false;
        }
        (cj0..=cj1).all(|cj| {
            let row = &self.state[cj as usize * self.ncu..(cj as usize + 1) * self.ncu];
            row[ci0 as usize..=ci1 as usize].iter().all(|&c| c == IN)
        })
    }

    /// Cell (ci, cj); cells off the grid are off the surface.
    #[inline]
    pub fn cell(&self, ci: i64, cj: i64) -> Cell<'_> {
        if ci < 0 || cj < 0 || ci >= self.ncu as i64 || cj >= self.ncv as i64 {
            return Cell::Out;
        }
        let k = cj as usize * self.ncu + ci as usize;
        match self.state[k] {
            IN => Cell::In,
            MIXED => {
                let o = self.offset[k] as usize;
                Cell::Mixed(&self.cover[o..o + self.s * self.s])
            }
            _ => Cell::Out,
        }
    }
}

/// Length of `[x0, x1]` covered by the sorted, disjoint intervals `spans`.
fn overlap(spans: &[(f64, f64)], x0: f64, x1: f64) -> f64 {
    let mut len = 0.0;
    let k = spans.partition_point(|s| s.1 <= x0);
    for sp in &spans[k..] {
        if sp.0 >= x1 {
            break;
        }
        len += sp.1.min(x1) - sp.0.max(x0);
    }
    len.max(0.0)
}

/// The support's cell-index box of a kernel of width `h` at chart point `x`.
pub(crate) fn support_cells(lat: &Lattice, x: DVec2, h: f64) -> (i64, i64, i64, i64) {
    let ci0 = ((x.x - h - lat.min.x) / lat.du).floor() as i64;
    let ci1 = ((x.x + h - lat.min.x) / lat.du).floor() as i64;
    let cj0 = ((x.y - h - lat.min.y) / lat.dv).floor() as i64;
    let cj1 = ((x.y + h - lat.min.y) / lat.dv).floor() as i64;
    (ci0, ci1, cj0, cj1)
}

/// Per-cell kernel moments of wholly covered cells at every offset from a grid point:
/// the lattice is regular and grid points sit at cell corners, so a covered cell at offset
/// (oi, oj) contributes the same sums to every grid point.
pub(crate) struct MomentTable {
    reach_u: i64,
    reach_v: i64,
    width: usize,
    cells: Vec<Moments>,
    /// The sums over every offset (the quadrature's value of the full kernel).
    all: f64,
}

impl MomentTable {
    /// The table for kernel width `h` on lattice `lat` with s x s sub-samples per cell.
    pub fn new(lat: &Lattice, h: f64, s: usize, kernel: KernelKind) -> MomentTable {
        let reach_u = (h / lat.du).ceil() as i64 + 1;
        let reach_v = (h / lat.dv).ceil() as i64 + 1;
        let width = (2 * reach_u) as usize;
        let mut cells = Vec::with_capacity(width * (2 * reach_v) as usize);
        let mut all = 0.0;
        for oj in -reach_v..reach_v {
            for oi in -reach_u..reach_u {
                let mut m = Moments::default();
                for b in 0..s {
                    let dy = (oj as f64 + (b as f64 + 0.5) / s as f64) * lat.dv / h;
                    for a in 0..s {
                        let dx = (oi as f64 + (a as f64 + 0.5) / s as f64) * lat.du / h;
                        let k = kernel.eval_r2(dx * dx + dy * dy);
                        if k > 0.0 {
                            m.add(k, DVec2::new(dx, dy));
                        }
                    }
                }
                all += m.m0;
                cells.push(m);
            }
        }
        MomentTable {
            reach_u,
            reach_v,
            width,
            cells,
            all,
        }
    }
}

/// Kernel moments over a flat polygon region at grid point (i, j), by quadrature over the
/// cell mask, normalised by the same quadrature over the whole support (which cancels the
/// quadrature's own error to first order and gives the area factor).
pub(crate) fn flat_moments(
    mask: &CellMask,
    table: &MomentTable,
    lat: &Lattice,
    i: usize,
    j: usize,
    h: f64,
    kernel: KernelKind,
) -> Moments {
    let s = mask.s;
    let mut m = Moments::default();
    for oj in -table.reach_v..table.reach_v {
        let cj = j as i64 + oj;
        for oi in -table.reach_u..table.reach_u {
            let ci = i as i64 + oi;
            let entry = &table.cells
                [((oj + table.reach_v) as usize) * table.width + (oi + table.reach_u) as usize];
            let cover = match mask.cell(ci, cj) {
                Cell::Out => continue,
                Cell::In => {
                    m.add_all(entry);
                    continue;
                }
                Cell::Mixed(c) => c,
            };
            if entry.m0 <= 0.0 {
                continue;
            }
            for b in 0..s {
                let dy = (oj as f64 + (b as f64 + 0.5) / s as f64) * lat.dv / h;
                for a in 0..s {
                    let c = cover[b * s + a] as f64;
                    if c <= 0.0 {
                        continue;
                    }
                    let dx = (oi as f64 + (a as f64 + 0.5) / s as f64) * lat.du / h;
                    let k = kernel.eval_r2(dx * dx + dy * dy);
                    if k > 0.0 {
                        // A partly covered sub-cell holds c of its hits and c of its area.
                        let mut one = Moments::default();
                        one.add(k, DVec2::new(dx, dy));
                        m.add_all(&one.scaled(c, c));
                    }
                }
            }
        }
    }
    // Guard: the table's sum is positive whenever a sub-sample falls within h (h spans at
    // least half a cell by construction); otherwise report no mass.
    if table.all <= 0.0 {
        return Moments::default();
    }
    // k moments carry one area factor (1 / all); k^2 moments carry dA/h^2 = 1/all too.
    let a = 1.0 / table.all;
    m.scaled(a, a)
}

/// `int_{-m}^{m} a^(2p) (t - a^2)^q da` by the binomial expansion.
fn poly_int(t: f64, m: f64, p: i32, q: i32) -> f64 {
    let mut sum = 0.0;
    let mut binom = 1.0;
    for i in 0..=q {
        let e = 2 * i + 2 * p + 1;
        let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
        sum += sign * binom * t.powi(q - i) * 2.0 * m.powi(e) / e as f64;
        binom = binom * (q - i) as f64 / (i + 1) as f64;
    }
    sum
}

/// Kernel moments at a point of a curved chart's row v = `v`, in the local coordinates
/// (a, b) = (su(v) du, dv) / h, over the part of the support on the surface (cut at the
/// chart's v ends unless it wraps in v), weighted by the area element su(v') / su(v).
/// The integral across u is exact (the kernels are polynomials in a^2, cut at the chord or
/// at half the period); along v a midpoint rule of `8 q` nodes runs over the part of
/// [v - h, v + h] on the chart, so a cut at a chart end is exact too.
pub(crate) fn row_moments(
    domain: &Domain,
    v: f64,
    h: f64,
    kernel: KernelKind,
    q: usize,
) -> Moments {
    let su_g = domain.su(v);
    let period_u = domain.period_u.unwrap_or(f64::INFINITY);
    let (c, power) = match kernel {
        KernelKind::Epanechnikov => (std::f64::consts::FRAC_2_PI, 1),
        KernelKind::Biweight => (3.0 / std::f64::consts::PI, 2),
    };
    let (vmin, vmax) = (domain.bounds.min.y, domain.bounds.max.y);
    let (lo, hi) = match domain.period_v {
        Some(_) => (v - h, v + h),
        None => ((v - h).max(vmin), (v + h).min(vmax)),
    };
    let mut m = Moments::default();
    if hi.is_nan() || lo.is_nan() || hi <= lo {
        return m;
    }
    let n = 8 * q.max(2);
    let step = (hi - lo) / n as f64;
    for k in 0..n {
        let vv = lo + (k as f64 + 0.5) * step;
        let b = (vv - v) / h;
        let t = 1.0 - b * b;
        if t <= 0.0 {
            continue;
        }
        let vs = match domain.period_v {
            Some(p) => vmin + (vv - vmin).rem_euclid(p),
            None => vv,
        };
        let su = domain.su(vs);
        let db = step / h;
        // Across u: a runs over the chord |a| < sqrt(t), or over half the period.
        let (i0, i2, k0, k2) = if su_g > 1e-300 {
            let half = (su_g * 0.5 * period_u / h).min(t.sqrt());
            let w = su / su_g * db;
            (
                w * c * poly_int(t, half, 0, power),
                w * c * poly_int(t, half, 1, power),
                w * c * c * poly_int(t, half, 0, 2 * power),
                w * c * c * poly_int(t, half, 1, 2 * power),
            )
        } else {
            // su = 0 at the point (a pole, an apex): the distance is |dv| alone, and the
            // whole circle at v' (length period * su(v')) is in reach.
            let kv = c * t.powi(power);
            let w = period_u * su / h * db;
            (w * kv, 0.0, w * kv * kv, 0.0)
        };
        m.m0 += i0;
        m.m1.y += b * i0;
        m.m2[0] += i2;
        m.m2[2] += b * b * i0;
        m.k0 += k0;
        m.k1.y += b * k0;
        m.k2[0] += k2;
        m.k2[2] += b * b * k0;
    }
    m
}

/// Copies a wrapping chart's first column (row) onto its last, which is the same place:
/// `period_u` (`period_v`) says whether the chart wraps in u (v).
pub(crate) fn copy_seams<T: Copy>(
    values: &mut [T],
    nu: usize,
    nv: usize,
    (period_u, period_v): (Option<f64>, Option<f64>),
) {
    if period_u.is_some() {
        for j in 0..nv {
            values[j * nu + nu - 1] = values[j * nu];
        }
    }
    if period_v.is_some() {
        for i in 0..nu {
            values[(nv - 1) * nu + i] = values[i];
        }
    }
}

/// Fills every point not marked `valid` with the value of the nearest valid point (breadth
/// first over the 8-neighbourhood, in index order, so the result is deterministic).
/// Returns `false` when no point is valid (values untouched).
pub(crate) fn extrapolate<T: Copy>(values: &mut [T], valid: &[bool], nu: usize, nv: usize) -> bool {
    let mut done = valid.to_vec();
    let mut queue: VecDeque<usize> = (0..values.len()).filter(|&k| valid[k]).collect();
    if queue.is_empty() {
        return false;
    }
    while let Some(k) = queue.pop_front() {
        let (i, j) = ((k % nu) as i64, (k / nu) as i64);
        for dj in -1..=1i64 {
            for di in -1..=1i64 {
                let (ni, nj) = (i + di, j + dj);
                if ni < 0 || nj < 0 || ni >= nu as i64 || nj >= nv as i64 {
                    continue;
                }
                let n = nj as usize * nu + ni as usize;
                if !done[n] {
                    done[n] = true;
                    values[n] = values[k];
                    queue.push_back(n);
                }
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::surface::ChartBounds;
    use glam::DVec3;

    fn square_domain() -> (Domain, Lattice) {
        let b = ChartBounds {
            min: DVec2::ZERO,
            max: DVec2::ONE,
        };
        let poly = vec![vec![
            DVec2::new(0.0, 0.0),
            DVec2::new(1.0, 0.0),
            DVec2::new(1.0, 1.0),
            DVec2::new(0.0, 1.0),
        ]];
        let d = Domain::of_polygons(vec![poly], 1.0, b);
        let lat = Lattice {
            min: DVec2::ZERO,
            du: 0.05,
            dv: 0.05,
            nu: 21,
            nv: 21,
        };
        (d, lat)
    }

    #[test]
    fn moments_at_an_edge_and_a_corner_match_closed_forms() {
        let (d, lat) = square_domain();
        let mask = CellMask::build(&d, &lat, 8);
        let k = KernelKind::Epanechnikov;
        let h = 0.1;
        let table = MomentTable::new(&lat, h, 8, k);
        let full = flat_moments(&mask, &table, &lat, 10, 10, h, k);
        assert!((full.m0 - 1.0).abs() < 1e-12 && full.m1.length() < 1e-9);
        assert!((full.m2[0] - k.mu2()).abs() < 2e-3, "{:?}", full.m2);
        assert!((full.k0 - k.roughness()).abs() < 2e-3, "{}", full.k0);
        // Edge: half the mass, centroid 8/(15 pi) inward.
        let edge = flat_moments(&mask, &table, &lat, 10, 0, h, k);
        assert!((edge.m0 - 0.5).abs() < 1e-3, "{}", edge.m0);
        let c = 8.0 / (15.0 * std::f64::consts::PI);
        assert!(
            (edge.m1.y - c).abs() < 2e-3 && edge.m1.x.abs() < 1e-9,
            "{}",
            edge.m1
        );
        // Corner: a quarter.
        let corner = flat_moments(&mask, &table, &lat, 20, 20, h, k);
        assert!((corner.m0 - 0.25).abs() < 1e-3, "{}", corner.m0);
        // Pure local linear stays well defined at the corner...
        let ll = BorderCorrection::LocalLinear;
        let (cc, den) = corner.coefficients(ll, f64::INFINITY).unwrap();
        assert!(
            cc.x < 0.0 && cc.y < 0.0 && den > 0.025 && den < 0.05,
            "{cc} {den}"
        );
        // ... with a variance several times the renormalised estimate's; the cap shrinks it.
        let v_rn = corner.variance(DVec2::ZERO);
        assert!(corner.variance(cc) > 3.0 * v_rn);
        let (c2, _) = corner.coefficients(ll, 2.0).unwrap();
        assert!((corner.variance(c2) / v_rn - 2.0).abs() < 1e-6);
        assert!(c2.length() < cc.length());
        let (c1, d1) = corner.coefficients(ll, 1.0).unwrap();
        assert!(c1.length() < 1e-6 && (d1 - corner.m0).abs() < 1e-6);
    }

    #[test]
    fn an_edge_at_any_position_and_angle_cuts_half_the_kernel() {
        // A half-plane y' > 0 through (0.5, 0.5) at several angles (clipped to a large
        // quadrilateral), and horizontal edges between grid lines: the moments at a point on
        // the edge are the half-disc's.
        let k = KernelKind::Epanechnikov;
        let h = 0.1;
        let lat = Lattice {
            min: DVec2::ZERO,
            du: h / 3.0,
            dv: h / 3.0,
            nu: 31,
            nv: 31,
        };
        let b = ChartBounds {
            min: DVec2::ZERO,
            max: DVec2::ONE,
        };
        let c = 8.0 / (15.0 * std::f64::consts::PI);
        for angle in [0.0f64, 0.1, 0.3, 0.8, 1.2, 1.5] {
            for offset in [0.0, 0.0123, 0.0317] {
                let t = DVec2::new(angle.cos(), angle.sin());
                let n = DVec2::new(-t.y, t.x);
                let o = DVec2::new(0.5, 0.5) + n * offset;
                // A big quadrilateral on the +n side of the line through o.
                let poly = vec![vec![
                    o - t * 3.0,
                    o + t * 3.0,
                    o + t * 3.0 + n * 3.0,
                    o - t * 3.0 + n * 3.0,
                ]];
                let d = Domain::of_polygons(vec![poly], 1.0, b);
                let mask = CellMask::build(&d, &lat, 6);
                let table = MomentTable::new(&lat, h, 6, k);
                // Moments at grid point (15, 15) = (0.5, 0.5), at distance `offset` from the
                // edge: compare with the half-disc's at offset 0.
                let m = flat_moments(&mask, &table, &lat, 15, 15, h, k);
                if offset == 0.0 {
                    assert!((m.m0 - 0.5).abs() < 1e-3, "angle {angle}: m0 {}", m.m0);
                    assert!((m.m1.dot(n) - c).abs() < 2e-3, "angle {angle}: m1 {}", m.m1);
                    assert!(m.m1.dot(t).abs() < 2e-3);
                } else {
                    // The mass beyond a chord at distance a: m0 = 1/2 - int_0^a (8/3pi)(1-y^2)^1.5.
                    let a = offset / h;
                    let steps = 2000;
                    let cut: f64 = (0..steps)
                        .map(|i| {
                            let y = (i as f64 + 0.5) * a / steps as f64;
                            8.0 / (3.0 * std::f64::consts::PI) * (1.0 - y * y).powf(1.5) * a
                                / steps as f64
                        })
                        .sum();
                    assert!(
                        (m.m0 - (0.5 - cut)).abs() < 1.5e-3,
                        "angle {angle} offset {offset}: {} vs {}",
                        m.m0,
                        0.5 - cut
                    );
                }
            }
        }
    }

    #[test]
    fn local_linear_weights_reproduce_linear_functions() {
        // For E(y) = 1 + g . (y - x) / h, the weighted sum int k E (1 - c . delta) / denom
        // over the support on the surface equals E(x) = 1.
        let (d, lat) = square_domain();
        let mask = CellMask::build(&d, &lat, 8);
        let k = KernelKind::Biweight;
        let g = DVec2::new(0.3, -0.7);
        let table = MomentTable::new(&lat, 0.1, 8, k);
        for (i, j) in [(0, 10), (19, 1), (10, 10), (20, 20)] {
            let m = flat_moments(&mask, &table, &lat, i, j, 0.1, k);
            let x = (i, j);
            let (c, den) = m
                .coefficients(BorderCorrection::LocalLinear, f64::INFINITY)
                .unwrap();
            // int k (1 + g.delta)(1 - c.delta) = M0 + g.M1 - c.M1 - g^T M2 c
            let m2c = DVec2::new(m.m2[0] * c.x + m.m2[1] * c.y, m.m2[1] * c.x + m.m2[2] * c.y);
            let e = (m.m0 + g.dot(m.m1) - c.dot(m.m1) - g.dot(m2c)) / den;
            assert!((e - 1.0).abs() < 1e-9, "{x:?}: {e}");
        }
    }

    #[test]
    fn curved_rows_have_unit_mass_away_from_ends_and_half_at_an_open_end() {
        let cyl = crate::scene::surface::Shape::Cylinder {
            base: glam::DVec3::ZERO,
            top: glam::DVec3::Z,
            radius: 0.5,
            inward: false,
        };
        let d = Domain::of_shape(&cyl);
        let k = KernelKind::Epanechnikov;
        let mid = row_moments(&d, 0.5, 0.1, k, 16);
        assert!((mid.m0 - 1.0).abs() < 1e-5, "{}", mid.m0);
        assert!((mid.m2[0] - k.mu2()).abs() < 1e-5 && (mid.m2[2] - k.mu2()).abs() < 1e-5);
        assert!((mid.k0 - k.roughness()).abs() < 1e-5, "{}", mid.k0);
        let end = row_moments(&d, 0.0, 0.1, k, 16);
        assert!((end.m0 - 0.5).abs() < 1e-5, "{}", end.m0);
        // A cut a third of h from the point: int_{-1/3}^{1} (8 / 3 pi) (1 - b^2)^1.5 db.
        let n = 200_000;
        let want: f64 = (0..n)
            .map(|i| {
                let b = -1.0 / 3.0 + (i as f64 + 0.5) * (4.0 / 3.0) / n as f64;
                8.0 / (3.0 * std::f64::consts::PI) * (1.0 - b * b).powf(1.5) * (4.0 / 3.0)
                    / n as f64
            })
            .sum();
        let third = row_moments(&d, 0.1 / 3.0, 0.1, k, 16);
        assert!((third.m0 - want).abs() < 1e-5, "{} vs {want}", third.m0);
        // Sphere: at the pole row the mass is the cap's, about 1 for h << R.
        let s = crate::scene::surface::Shape::Sphere {
            center: glam::DVec3::ZERO,
            radius: 1.0,
            inward: false,
        };
        let d = Domain::of_shape(&s);
        let pole = row_moments(&d, 0.0, 0.1, k, 32);
        assert!((pole.m0 - 1.0).abs() < 0.02, "{}", pole.m0);
    }

    #[test]
    fn extrapolation_copies_the_nearest_valid_value() {
        let mut v = vec![DVec3::ZERO; 9];
        let mut valid = vec![false; 9];
        v[4] = DVec3::ONE;
        valid[4] = true;
        v[0] = DVec3::splat(5.0);
        valid[0] = true;
        assert!(extrapolate(&mut v, &valid, 3, 3));
        assert_eq!(v[8], DVec3::ONE);
        assert_eq!(v[1], DVec3::splat(5.0));
        assert!(!extrapolate(&mut v, &[false; 9], 3, 3));
    }
}
