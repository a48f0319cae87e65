//! Directional irradiance of a glossy side (paper §2.2 and §3.2; PAPER-NOTES.md formulas 3,
//! 4 and 7): a hemisphere grid of incoming directions and, per grid direction, one 2D
//! function over the surface, the relative directional irradiance
//! `D(u,v,theta,psi) = L_i(u,v,theta,psi) / E(u,v)` (formula 3, sr^-1).
//!
//! # The hemisphere grid
//!
//! Azimuth x elevation with every point shifted by half a cell in both directions (the
//! paper's figure 2), so no point sits at the pole or the horizon: `n_theta` rings over
//! `[0, pi/2]` and `n_phi` sectors over `[0, 2 pi)`, spacing as close to
//! `d = C4 sqrt(2 pi / n_k)` as whole counts allow (formula 7). Cell (i, j) spans polar
//! angles `[i, i + 1] dtheta` and azimuths `[j, j + 1] dphi`; its exact solid angle is
//! `dphi (cos theta_0 - cos theta_1)`, and the cells tile the hemisphere exactly (2 pi).
//! Directions are in the frame of the chart group: z the side's normal (|z| on the back),
//! x and y the group chart's axes (a member's tangent frame mapped by its [`MemberMap`]).
//!
//! # The estimate (formula 4)
//!
//! `L_i(x, y_s) = 1/h^2 sum_j phi_j k(|x - x_j| / h) w_j(y_s)` with the spatial kernel k and
//! width h of E (formula 2 and 6), and the directional weight
//! `w_j(y_s) = k(|y_s - y_j| / h') / sum_s' k(|y_s' - y_j| / h') omega_s'` where
//! `h' = C3 sqrt(2 pi / n_k)` (formula 7) and `|y - y_j|` the 3D chord distance (the paper's
//! simplification). The denominator replaces formula 4's `1/h'^2`: it gives each hit unit
//! volume *over the discrete hemisphere grid*, which is the paper's border correction (§3.2)
//! applied to the hemisphere's horizon, and it makes the estimate conserve energy exactly:
//! `sum_s L_i(x, y_s) omega_s = E_raw(x)`, the uncorrected spatial estimate of E at x.
//! A hit whose kernel reaches no grid point (only when h' is under the spacing) puts its
//! whole weight `1 / omega` on the cell holding its direction (guard).
//!
//! D is then `L_i / E_raw` per channel, where `E_raw` uses the very same spatial kernels: the
//! kernel mass that a border cuts off cancels in the ratio, so D needs no spatial border
//! correction of its own, and `sum_s D_s omega_s = 1` wherever E_raw > 0. The renderer
//! multiplies D by the border-corrected, stored E. Guard: where E_raw = 0 in a channel (no
//! hit within h), that channel of D is 0 on the surface; lattice points with E_raw = 0 in all
//! channels take the D of the nearest point that has hits (so interpolation near an empty
//! patch or the chart's border reads a sane value), and a slice with no point at all is
//! left out.
//!
//! D varies slowly over the surface (the paper's reason for storing it relative to E), so
//! its spatial lattice is coarser than E's: spacing `h * ReconstructParams::d_spatial_ratio`.
//! A slice whose values are all zero (no hit's directional kernel reaches it) has no energy
//! and is not stored.

#![expect(
    clippy::neg_cmp_op_on_partial_ord,
    reason = "NaN-safe guards: `!(x > 0.0)` is also true for NaN"
)]

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use glam::{DVec2, DVec3};
use rayon::prelude::*;

use super::border::{Lattice, extrapolate};
use super::groups::{ChartGroup, MemberMap, group_domain};
use super::irradiance::inside_flags;
use crate::cancel::{CancelToken, Cancelled};
use crate::pipeline::grid::Grid;
use crate::pipeline::params::ReconstructParams;
use crate::pipeline::trace::hit::Hit;
use crate::scene::Scene;

/// The azimuth x elevation grid of the hemisphere, points shifted by half a cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HemisphereGrid {
    /// Rings of polar angle over `[0, pi/2]` (>= 1).
    pub n_theta: usize,
    /// Sectors of azimuth over `[0, 2 pi)` (>= 4).
    pub n_phi: usize,
}

impl HemisphereGrid {
    /// Most rings a grid may have (a 0.35 degree spacing).
    pub const MAX_THETA: usize = 256;

    /// The grid whose spacing is closest to `d` radians in both directions (formula 7):
    /// `round(pi/2 / d)` rings, `round(2 pi / d)` sectors. Guard: a non-finite or
    /// non-positive `d` gives the coarsest grid (1 x 4).
    pub fn with_spacing(d: f64) -> HemisphereGrid {
        if !(d.is_finite() && d > 0.0) {
            return HemisphereGrid {
                n_theta: 1,
                n_phi: 4,
            };
        }
        HemisphereGrid {
            n_theta: ((FRAC_PI_2 / d).round() as usize).clamp(1, Self::MAX_THETA),
            n_phi: ((TAU / d).round() as usize).clamp(4, 4 * Self::MAX_THETA),
        }
    }

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.n_theta * self.n_phi
    }

    /// Polar spacing, radians.
    pub fn d_theta(&self) -> f64 {
        FRAC_PI_2 / self.n_theta as f64
    }

    /// Azimuth spacing, radians.
    pub fn d_phi(&self) -> f64 {
        TAU / self.n_phi as f64
    }

    /// Cell index of ring `i`, sector `j`.
    pub fn index(&self, i: usize, j: usize) -> usize {
        i * self.n_phi + j
    }

    /// (polar angle, azimuth) of the centre of `cell`: the half-cell shift.
    pub fn centre(&self, cell: usize) -> (f64, f64) {
        let (i, j) = (cell / self.n_phi, cell % self.n_phi);
        (
            (i as f64 + 0.5) * self.d_theta(),
            (j as f64 + 0.5) * self.d_phi(),
        )
    }

    /// Unit direction of the centre of `cell` (z up).
    pub fn direction(&self, cell: usize) -> DVec3 {
        let (t, p) = self.centre(cell);
        dir(t, p)
    }

    /// Exact solid angle of `cell`, sr: `dphi (cos theta_0 - cos theta_1)`.
    pub fn solid_angle(&self, cell: usize) -> f64 {
        let i = cell / self.n_phi;
        ring_solid_angle(
            i as f64 * self.d_theta(),
            (i + 1) as f64 * self.d_theta(),
            self.d_phi(),
        )
    }

    /// (ring, sector) of the cell holding unit direction `w` (z >= 0; a direction below the
    /// horizon is counted in the last ring).
    pub fn cell_of(&self, w: DVec3) -> (usize, usize) {
        let t = w.z.clamp(-1.0, 1.0).acos();
        let mut p = w.y.atan2(w.x);
        if p < 0.0 {
            p += TAU;
        }
        (
            ((t / self.d_theta()) as usize).min(self.n_theta - 1),
            ((p / self.d_phi()) as usize).min(self.n_phi - 1),
        )
    }
}

/// Unit vector of polar angle `t` and azimuth `p`.
pub fn dir(t: f64, p: f64) -> DVec3 {
    let (st, ct) = t.sin_cos();
    let (sp, cp) = p.sin_cos();
    DVec3::new(st * cp, st * sp, ct)
}

/// Solid angle between polar angles `t0 < t1` over an azimuth range `dp`.
pub fn ring_solid_angle(t0: f64, t1: f64, dp: f64) -> f64 {
    dp * (t0.cos() - t1.cos())
}

/// The directional irradiance of one side: the hemisphere grid and its non-empty slices.
#[derive(Debug, Clone, PartialEq)]
pub struct Directional {
    /// The hemisphere grid.
    pub hemisphere: HemisphereGrid,
    /// Directional kernel width h' (chord length on the unit sphere, ~radians).
    pub h_dir: f64,
    /// Hemisphere spacing aimed at, radians.
    pub d_dir: f64,
    /// Spatial kernel width used (E's h), metres.
    pub h: f64,
    /// Non-empty slices: (cell, D over the group chart in sr^-1 per channel).
    pub slices: Vec<(u32, Grid)>,
    /// Slices left out because no energy arrives from their direction.
    pub empty: usize,
    /// Hits used.
    pub hits_used: usize,
    /// What was adjusted (spatial lattice coarsened), if anything.
    pub note: Option<String>,
}

/// One hit as the directional estimator sees it.
#[derive(Debug, Clone, Copy)]
struct DirSample {
    uv: DVec2,
    dir: DVec3,
    phi: DVec3,
}

/// Maps a member's local direction (its tangent frame, z the front normal) into the group
/// frame of side `front`: x, y through the member map's axes, z = |z|. The renderer maps
/// outgoing directions the same way ([`crate::pipeline::render::glossy`]).
pub fn to_group_dir(map: &MemberMap, w: DVec3) -> DVec3 {
    let xy = map.x * w.x + map.y * w.y;
    DVec3::new(xy.x, xy.y, w.z.abs())
}

/// Kernel width h' and spacing d of the hemisphere grid for `n` hits (formula 7), with the
/// guards: h' at most 2 (the largest chord), d at most pi/4.
pub fn hemisphere_bandwidth(n: usize, params: &ReconstructParams) -> (f64, f64) {
    let s = (TAU / n.max(1) as f64).sqrt();
    ((params.c3 * s).min(2.0), (params.c4 * s).min(PI / 4.0))
}

/// Reconstructs D on side `front` of `group` from its members' hits (see the module
/// comment), with the spatial kernel width `h` of that side's E. `power_per_photon` as for
/// [`super::reconstruct_group`] (D does not depend on its scale).
///
/// `alpha` is the side's Ward roughness: when `alpha < glossy_trace_ratio * h'` the
/// kernel is wider than the lobe and would flatten the highlight (measured in
/// `tests/glossy.rs`), so no D is built.
///
/// # Errors
/// The reason there is no D, for the stats: fewer than [`ReconstructParams::min_hits`]
/// hits on the side, a non-positive `h` (E has no grid either), a lobe narrower than the
/// kernel, or a chart without lattice. The renderer then traces the lobe. Never produces
/// NaN or Inf.
#[expect(
    clippy::too_many_arguments,
    reason = "the side, its hits and E's bandwidth"
)]
pub fn reconstruct_directional(
    scene: &Scene,
    group: &ChartGroup,
    hits_per_member: &[(u32, Vec<Hit>)],
    front: bool,
    power_per_photon: &[DVec3],
    h: f64,
    alpha: f64,
    params: &ReconstructParams,
) -> Result<Directional, String> {
    let side = (hits_per_member, front, power_per_photon);
    estimate_directional(scene, group, side, h, alpha, params, &CancelToken::never())
}

/// [`reconstruct_directional`] that stops once `cancel` is cancelled: checked by every
/// band of lattice rows and by every row.
///
/// # Errors
/// [`Cancelled`] once `cancel` is cancelled (no partial D is returned); otherwise
/// [`reconstruct_directional`]'s result.
#[expect(
    clippy::too_many_arguments,
    reason = "reconstruct_directional's arguments and the token"
)]
pub fn reconstruct_directional_cancellable(
    scene: &Scene,
    group: &ChartGroup,
    hits_per_member: &[(u32, Vec<Hit>)],
    front: bool,
    power_per_photon: &[DVec3],
    h: f64,
    alpha: f64,
    params: &ReconstructParams,
    cancel: &CancelToken,
) -> Result<Result<Directional, String>, Cancelled> {
    cancel.check()?;
    let side = (hits_per_member, front, power_per_photon);
    let d = estimate_directional(scene, group, side, h, alpha, params, cancel);
    // Sticky: a D cut short by the token is never returned.
    cancel.check()?;
    Ok(d)
}

/// A side to reconstruct D on: its members' hits, which side, Phi_i / m_i per light.
type DirectionalSideHits<'h> = (&'h [(u32, Vec<Hit>)], bool, &'h [DVec3]);

/// The estimate of [`reconstruct_directional`]; meaningless (an `Err`) once `cancel` is
/// cancelled.
fn estimate_directional(
    scene: &Scene,
    group: &ChartGroup,
    (hits_per_member, front, power_per_photon): DirectionalSideHits<'_>,
    h: f64,
    alpha: f64,
    params: &ReconstructParams,
    cancel: &CancelToken,
) -> Result<Directional, String> {
    let maps = group.member_maps(scene);
    let domain = group_domain(scene, group, &maps);
    // The side's samples in the group chart and frame.
    let mut samples = Vec::new();
    for (s, hits) in hits_per_member {
        let Some(m) = maps.iter().find(|m| m.surface == *s) else {
            continue;
        };
        for hit in hits.iter().filter(|h| h.front() == front) {
            let Some(p) = power_per_photon.get(hit.light as usize) else {
                continue;
            };
            let phi = *p * hit.rho;
            let uv = m.to_group(hit.uv);
            let d = to_group_dir(m, hit.dir).normalize_or_zero();
            if uv.is_finite() && phi.is_finite() && phi.min_element() >= 0.0 && d.z > 0.0 {
                samples.push(DirSample { uv, dir: d, phi });
            }
        }
    }
    let n = samples.len();
    if n < params.min_hits.max(1) || !(h.is_finite() && h > 0.0) {
        return Err(format!("{n} hits: no E grid, no D"));
    }
    let (h_dir, d_dir) = hemisphere_bandwidth(n, params);
    if alpha < params.glossy_trace_ratio * h_dir {
        return Err(format!(
            "alpha {alpha} under glossy_trace_ratio x h' = {:.3}",
            params.glossy_trace_ratio * h_dir
        ));
    }
    let hemi = HemisphereGrid::with_spacing(d_dir);
    let cells = hemi.cells();

    // The spatial lattice: spacing h * d_spatial_ratio, coarsened to the point budget.
    let b = domain.bounds;
    let ext = b.max - b.min;
    let mut spacing = h * params.d_spatial_ratio;
    let count = |sp: f64| {
        (
            ((ext.x / sp).ceil() as usize + 1).clamp(2, 4096),
            ((ext.y / sp).ceil() as usize + 1).clamp(2, 4096),
        )
    };
    let (mut nu, mut nv) = count(spacing);
    let mut note = None;
    while nu * nv * cells > params.max_directional_points && (nu > 3 || nv > 3) {
        spacing *= 1.25;
        (nu, nv) = count(spacing);
        note = Some(format!(
            "directional lattice coarsened to {nu} x {nv} x {cells} (max_directional_points)"
        ));
    }
    let lat = Lattice {
        min: b.min,
        du: ext.x / (nu - 1) as f64,
        dv: ext.y / (nv - 1) as f64,
        nu,
        nv,
    };
    // Guard: a zero-width chart has no lattice.
    if !(lat.du > 0.0 && lat.dv > 0.0) {
        return Err("the chart rectangle has zero width".into());
    }

    // Hits sorted by v (stable, so the summation order depends on the data only).
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| samples[a].uv.y.total_cmp(&samples[b].uv.y));
    let sorted_v: Vec<f64> = order.iter().map(|&k| samples[k].uv.y).collect();
    let kernel = params.kernel;
    let inv_h2 = 1.0 / (h * h);
    // The v images of a row (a chart wrapping in v sees hits across the seam).
    let mut images = vec![0.0];
    if let Some(pv) = domain.period_v {
        images.extend([-pv, pv]);
    }
    // The sorted positions of the hits within reach of the rows from y0 to y1 through
    // image `shift` (a row's own: y0 = y1 = its y).
    let reach = |shift: f64, y0: f64, y1: f64| {
        sorted_v.partition_point(|&v| v + shift <= y0 - h)
            ..sorted_v.partition_point(|&v| v + shift < y1 + h)
    };

    // One lattice row j from its band's weights: D = L_i / E_raw at its points, and which
    // of them have hits.
    let directional_row = |j: usize, weights: &[BandWeights]| {
        let y = lat.min.y + j as f64 * lat.dv;
        let su = domain.su(y);
        let mut acc = vec![[0.0f64; 3]; nu * cells];
        let mut e_raw = vec![DVec3::ZERO; nu];
        for (&shift, band) in images.iter().zip(weights) {
            for p in reach(shift, y, y) {
                let k = order[p];
                let wk = band.of(p);
                let s = &samples[k];
                let dy = s.uv.y + shift - y;
                // Columns within reach (all of them on a chart wrapping in u).
                let (c0, c1) = if domain.period_u.is_none() && su > 0.0 {
                    let r = h / su;
                    (
                        (((s.uv.x - r - lat.min.x) / lat.du).floor().max(0.0) as usize).min(nu - 1),
                        (((s.uv.x + r - lat.min.x) / lat.du).ceil().max(0.0) as usize).min(nu - 1),
                    )
                } else {
                    (0, nu - 1)
                };
                for i in c0..=c1 {
                    let x = lat.min.x + i as f64 * lat.du;
                    let mut dx = s.uv.x - x;
                    if let Some(pu) = domain.period_u {
                        dx -= pu * (dx / pu).round();
                    }
                    let dx = dx * su;
                    let r2 = (dx * dx + dy * dy) * inv_h2;
                    let kx = kernel.eval_r2(r2) * inv_h2;
                    if kx <= 0.0 {
                        continue;
                    }
                    let p = s.phi * kx;
                    e_raw[i] += p;
                    let row = &mut acc[i * cells..(i + 1) * cells];
                    for &(c, w) in wk {
                        let a = &mut row[c as usize];
                        let w = w as f64;
                        a[0] += p.x * w;
                        a[1] += p.y * w;
                        a[2] += p.z * w;
                    }
                }
            }
        }
        // D = L_i / E_raw per channel (guard: 0 where E_raw is 0).
        let mut d = vec![[0.0f32; 3]; nu * cells];
        let valid: Vec<bool> = e_raw.iter().map(|e| e.max_element() > 0.0).collect();
        for i in 0..nu {
            let e = e_raw[i];
            for c in 0..cells {
                let a = acc[i * cells + c];
                let q = |num: f64, den: f64| {
                    if den > 0.0 {
                        let v = num / den;
                        if v.is_finite() {
                            v.max(0.0) as f32
                        } else {
                            0.0
                        }
                    } else {
                        0.0
                    }
                };
                d[i * cells + c] = [q(a[0], e.x), q(a[1], e.y), q(a[2], e.z)];
            }
        }

        (d, valid)
    };

    // Rows in bands (one rayon task per band: deterministic, as every row sums the same
    // terms in the same order whatever the banding). A band first computes the
    // directional weights (module comment) of the hits within its rows' reach, so that
    // only the running bands' weights are held: every hit's weights at once were 8 bytes
    // per cell within reach of each hit, 245 MB for two of Graz's glossy groups at 1e7
    // photons. A quarter of the rows per thread and band keeps the pool busy; a hit near
    // the edge of a band has its weights computed by both bands.
    let band_rows = nv.div_ceil(4 * rayon::current_num_threads().max(1)).max(1);
    let bands: Vec<Vec<DirectionalRow>> = (0..nv.div_ceil(band_rows))
        .into_par_iter()
        .map(|b| {
            let (j0, j1) = (b * band_rows, ((b + 1) * band_rows).min(nv));
            if cancel.is_cancelled() {
                return Vec::new();
            }
            let (y0, y1) = (
                lat.min.y + j0 as f64 * lat.dv,
                lat.min.y + (j1 - 1) as f64 * lat.dv,
            );
            let mut scratch = Vec::new();
            let weights: Vec<BandWeights> = images
                .iter()
                .map(|&shift| {
                    let range = reach(shift, y0, y1);
                    let mut w = BandWeights {
                        first: range.start,
                        ends: Vec::with_capacity(range.len()),
                        entries: Vec::new(),
                    };
                    for &k in &order[range] {
                        direction_weights_into(
                            &hemi,
                            samples[k].dir,
                            h_dir,
                            params,
                            &mut scratch,
                            &mut w.entries,
                        );
                        w.ends.push(w.entries.len());
                    }
                    w
                })
                .collect();
            (j0..j1)
                .map_while(|j| (!cancel.is_cancelled()).then(|| directional_row(j, &weights)))
                .collect()
        })
        .collect();
    if cancel.is_cancelled() {
        return Err("cancelled".into());
    }
    let rows: Vec<DirectionalRow> = bands.into_iter().flatten().collect();

    // The samples are spent; freed before the slices are built beside `rows`.
    drop((order, sorted_v, samples));
    // Points without hits take the nearest point's D (index trick: extrapolate indices).
    let npts = nu * nv;
    let valid: Vec<bool> = rows.iter().flat_map(|(_, v)| v.iter().copied()).collect();
    let mut src: Vec<DVec3> = (0..npts).map(|k| DVec3::splat(k as f64)).collect();
    if !extrapolate(&mut src, &valid, nu, nv) {
        return Err("no lattice point within h of a hit".into());
    }
    let inside = inside_flags(&domain, &lat);
    let mut slices = Vec::new();
    let mut empty = 0;
    for c in 0..cells {
        let values: Vec<[f32; 3]> = (0..npts)
            .map(|k| {
                let s = src[k].x as usize;
                let (j, i) = (s / nu, s % nu);
                rows[j].0[i * cells + c]
            })
            .collect();
        if values.iter().all(|v| v.iter().all(|&x| x <= 0.0)) {
            empty += 1;
            continue;
        }
        slices.push((
            c as u32,
            Grid {
                bounds: b,
                nu,
                nv,
                values,
                inside: inside.clone(),
            },
        ));
    }
    Ok(Directional {
        hemisphere: hemi,
        h_dir,
        d_dir,
        h,
        slices,
        empty,
        hits_used: n,
        note,
    })
}

/// One lattice row of D: per point and cell the RGB value, and per point whether any hit
/// reached it.
type DirectionalRow = (Vec<[f32; 3]>, Vec<bool>);

/// The directional weights of a band's hits through one image: those of the hit at sorted
/// position `first + i` are `entries[ends[i - 1]..ends[i]]` (from 0 for i = 0), one list
/// for all of them rather than a vector per hit.
struct BandWeights {
    first: usize,
    ends: Vec<usize>,
    entries: Vec<(u32, f32)>,
}

impl BandWeights {
    /// The weights of the hit at sorted position `p` (within the band's reach).
    fn of(&self, p: usize) -> &[(u32, f32)] {
        let i = p - self.first;
        let start = if i == 0 { 0 } else { self.ends[i - 1] };
        &self.entries[start..self.ends[i]]
    }
}

/// The normalised directional weights `w_j(y_s)` of one hit direction `y` (module comment):
/// the cells within chord distance `h_dir`, each `k(r) / sum k(r') omega'`.
#[cfg(test)]
fn direction_weights(
    hemi: &HemisphereGrid,
    y: DVec3,
    h_dir: f64,
    params: &ReconstructParams,
) -> Vec<(u32, f32)> {
    let mut out = Vec::new();
    direction_weights_into(hemi, y, h_dir, params, &mut Vec::new(), &mut out);
    out
}

/// [`direction_weights`] appended to `weights`, with `out` as the scratch list of
/// unnormalised weights (cleared first).
fn direction_weights_into(
    hemi: &HemisphereGrid,
    y: DVec3,
    h_dir: f64,
    params: &ReconstructParams,
    out: &mut Vec<(u32, f64)>,
    weights: &mut Vec<(u32, f32)>,
) {
    out.clear();
    let (ty, py) = {
        let t = y.z.clamp(-1.0, 1.0).acos();
        let mut p = y.y.atan2(y.x);
        if p < 0.0 {
            p += TAU;
        }
        (t, p)
    };
    let (dt, dp) = (hemi.d_theta(), hemi.d_phi());
    // The chord h' subtends the arc 2 asin(h'/2).
    let arc = 2.0 * (h_dir / 2.0).min(1.0).asin();
    let i0 = (((ty - arc) / dt - 0.5).floor().max(0.0)) as usize;
    let i1 = ((((ty + arc) / dt - 0.5).ceil()).max(0.0) as usize).min(hemi.n_theta - 1);
    let inv_h2 = 1.0 / (h_dir * h_dir);
    let mut total = 0.0;
    let (sty, cty) = ty.sin_cos();
    for i in i0..=i1 {
        let t = (i as f64 + 0.5) * dt;
        let (st, ct) = t.sin_cos();
        // |y_s - y|^2 = 2 - 2 (ct cty + st sty cos dphi) < h'^2.
        let den = 2.0 * st * sty;
        let num = 2.0 - h_dir * h_dir - 2.0 * ct * cty;
        let (j_lo, j_hi) = if den <= 1e-12 {
            if num < 0.0 {
                (0i64, hemi.n_phi as i64 - 1)
            } else {
                continue;
            }
        } else {
            let c = num / den;
            if c >= 1.0 {
                continue;
            }
            if c <= -1.0 {
                (0, hemi.n_phi as i64 - 1)
            } else {
                let w = c.acos();
                let lo = ((py - w) / dp - 0.5).floor() as i64;
                let hi = ((py + w) / dp - 0.5).ceil() as i64;
                if hi - lo + 1 >= hemi.n_phi as i64 {
                    (0, hemi.n_phi as i64 - 1)
                } else {
                    (lo, hi)
                }
            }
        };
        let omega = hemi.solid_angle(hemi.index(i, 0));
        for jj in j_lo..=j_hi {
            let j = jj.rem_euclid(hemi.n_phi as i64) as usize;
            let c = hemi.index(i, j);
            let r2 = (hemi.direction(c) - y).length_squared() * inv_h2;
            let k = params.kernel.eval_r2(r2);
            if k > 0.0 {
                out.push((c as u32, k));
                total += k * omega;
            }
        }
    }
    if !(total > 0.0) {
        // Guard: no grid point within h' (h' under the spacing): the hit's cell takes it.
        let (i, j) = hemi.cell_of(y);
        let c = hemi.index(i, j);
        weights.push((c as u32, (1.0 / hemi.solid_angle(c)) as f32));
        return;
    }
    out.sort_unstable_by_key(|&(c, _)| c);
    weights.extend(out.iter().map(|&(c, k)| (c, (k / total) as f32)));
}

/// Bytes of a set of meshed slices in one file: magic `PSDS`, u32 format 1, u32 n_theta,
/// u32 n_phi, u32 count, then per slice u32 cell, u32 length and a mesh function file
/// (each with its own checksum). Little-endian.
pub fn encode_slices(hemi: &HemisphereGrid, slices: &[(u32, Vec<u8>)]) -> Vec<u8> {
    let mut out = Vec::new();
    out.extend_from_slice(b"PSDS");
    for x in [
        1u32,
        hemi.n_theta as u32,
        hemi.n_phi as u32,
        slices.len() as u32,
    ] {
        out.extend_from_slice(&x.to_le_bytes());
    }
    for (c, b) in slices {
        out.extend_from_slice(&c.to_le_bytes());
        out.extend_from_slice(&(b.len() as u32).to_le_bytes());
        out.extend_from_slice(b);
    }
    out
}

/// (cell, mesh function file bytes) per stored slice.
pub type SliceBytes<'a> = Vec<(u32, &'a [u8])>;

/// Decodes [`encode_slices`]: the grid and (cell, mesh bytes) per slice.
///
/// # Errors
/// A message for a truncated file, a bad magic or format, or a cell outside the grid.
pub fn decode_slices(bytes: &[u8]) -> Result<(HemisphereGrid, SliceBytes<'_>), String> {
    let r32 = |at: usize| -> Result<u32, String> {
        bytes
            .get(at..at + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .ok_or_else(|| "directional file truncated".to_string())
    };
    if bytes.get(0..4) != Some(b"PSDS") {
        return Err("not a directional slice file (bad magic)".into());
    }
    if r32(4)? != 1 {
        return Err(format!("unsupported directional file format {}", r32(4)?));
    }
    let (nt, np, count) = (r32(8)? as usize, r32(12)? as usize, r32(16)? as usize);
    if !(1..=HemisphereGrid::MAX_THETA).contains(&nt)
        || !(4..=4 * HemisphereGrid::MAX_THETA).contains(&np)
    {
        return Err(format!("bad hemisphere grid {nt} x {np}"));
    }
    let hemi = HemisphereGrid {
        n_theta: nt,
        n_phi: np,
    };
    let mut at = 20;
    let mut out = Vec::with_capacity(count.min(hemi.cells()));
    for _ in 0..count {
        let c = r32(at)?;
        let len = r32(at + 4)? as usize;
        at += 8;
        if c as usize >= hemi.cells() {
            return Err(format!("slice cell {c} outside the {nt} x {np} grid"));
        }
        let b = bytes
            .get(at..at + len)
            .ok_or_else(|| "directional file truncated".to_string())?;
        out.push((c, b));
        at += len;
    }
    Ok((hemi, out))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_grid_at_c4_50_and_a_million_hits() {
        let p = ReconstructParams {
            c4: 50.0,
            ..ReconstructParams::default()
        };
        let (_, d) = hemisphere_bandwidth(1_000_000, &p);
        assert!((d - 0.1253).abs() < 1e-3, "{d}");
        let g = HemisphereGrid::with_spacing(d);
        assert_eq!((g.n_phi, g.n_theta), (50, 13));
    }

    #[test]
    fn cells_tile_the_hemisphere_and_centres_avoid_pole_and_horizon() {
        for d in [0.05, 0.122, 0.4, 1.0, 5.0, f64::NAN] {
            let g = HemisphereGrid::with_spacing(d);
            let total: f64 = (0..g.cells()).map(|c| g.solid_angle(c)).sum();
            assert!((total - TAU).abs() < 1e-9, "{d}: {total}");
            for c in 0..g.cells() {
                let (t, _) = g.centre(c);
                assert!(t > 0.0 && t < FRAC_PI_2);
                assert_eq!(
                    g.index(g.cell_of(g.direction(c)).0, g.cell_of(g.direction(c)).1),
                    c
                );
            }
        }
    }

    #[test]
    fn weights_have_unit_volume_over_the_grid_even_at_the_horizon() {
        let g = HemisphereGrid::with_spacing(0.15);
        let p = ReconstructParams::default();
        for (t, ph, hd) in [
            (0.0, 0.0, 0.4),
            (1.5, 1.0, 0.4),
            (FRAC_PI_2, 6.2, 0.3),
            (0.7, 3.0, 0.01),
            (0.3, 0.1, 2.0),
        ] {
            let w = direction_weights(&g, dir(t, ph), hd, &p);
            let vol: f64 = w
                .iter()
                .map(|&(c, x)| x as f64 * g.solid_angle(c as usize))
                .sum();
            assert!((vol - 1.0).abs() < 1e-5, "{t} {ph} {hd}: {vol}");
            assert!(w.iter().all(|&(_, x)| x.is_finite() && x > 0.0));
        }
    }

    #[test]
    fn slice_files_round_trip_and_reject_damage() {
        let g = HemisphereGrid {
            n_theta: 3,
            n_phi: 8,
        };
        let b = encode_slices(&g, &[(2, vec![1, 2, 3]), (23, vec![])]);
        let (g2, s) = decode_slices(&b).unwrap();
        assert_eq!(g2, g);
        assert_eq!(s, vec![(2, &[1u8, 2, 3][..]), (23, &[][..])]);
        assert!(decode_slices(&b[..b.len() - 1]).is_err());
        assert!(decode_slices(&encode_slices(&g, &[(24, vec![])])).is_err());
        assert!(decode_slices(b"PSDX").is_err());
    }
}
