//! Glossy shading (paper §2.4 and §3.4; PAPER-NOTES.md formulas 5 and 8) with the
//! energy-conserving Ward lobe of [`crate::material::ward`].
//!
//! Where the side has stored directional irradiance, the glossy part is formula 5,
//! `L_o(w_o) = rho_s sum_i L_i(w_i) f(w_i, w_o) omega_i` with `L_i = D_i(u,v) E(u,v)`
//! (formula 3 solved for L_i; E the stored, border-corrected irradiance) over the
//! hemisphere cells. No cosine appears: L_i is irradiance per steradian.
//!
//! # Low roughness (§3.4, PAPER-NOTES.md item 8)
//!
//! The lobe of f in w_i for a fixed w_o covers about `pi (2 alpha)^2` sr (where
//! `tan theta_h <= alpha`, the mirror direction's deviation being twice the half vector's).
//! When fewer than `min_lobe_samples` grid cells fall in that solid angle, every cell within
//! `6 alpha` (f below e^-9 of its peak beyond) plus one cell diagonal of the mirror
//! direction is split into `s x s` sub-cells with
//! `s = ceil(sqrt(min_lobe_samples / cells in the lobe))` (at most 32), each with its exact
//! solid angle, and L_i at a sub-cell centre is the bilinear interpolation in
//! (theta, phi) of the four surrounding grid directions' L_i. The lobe then always holds
//! at least `min_lobe_samples` samples (the paper's heuristic `d_needed = 100 alpha^2` asks
//! for the same thing: a sample spacing that shrinks with the lobe).
//!
//! Sides without D (roughness under [`crate::pipeline::params::ReconstructParams::glossy_trace_alpha`],
//! too few hits, or D switched off) are shaded by tracing `glossy_trace_samples`
//! stratified Ward-lobe samples into the stored solution at the first hit (one deeper), each
//! weighted by its closed-form sample weight (bounded by 2 rho_s). Beyond the first hit a
//! lobe sample goes on with probability `q = min(1, max(rho_s w))`, w its sample weight, and
//! weighs `w / q` (Russian roulette: the same expectation). Why: in a real office much of the
//! surface is glossy (the Graz office: 46% of its area, mostly rho_s 0.05), and without it a
//! lobe ray went on from glossy side to glossy side, one more ray each time up to the depth
//! cap, for a term of order rho_s^2 of the radiance there.

#![expect(
    clippy::neg_cmp_op_on_partial_ord,
    reason = "NaN-safe guards: `!(x > 0.0)` is also true for NaN"
)]

use std::f64::consts::PI;

use glam::{DVec2, DVec3};

use super::{IrradianceField, RenderContext, multi_jitter};
use crate::geom::frame::Frame;
use crate::geom::rng::Rng;
use crate::material::Ward;
use crate::pipeline::glossy_table::{DirectionGrid, GlossyTable, SpatialLattice};
use crate::pipeline::mesh::IrradianceMesh;
use crate::pipeline::reconstruct::directional::{
    HemisphereGrid, dir, ring_solid_angle, to_group_dir,
};
use crate::pipeline::reconstruct::groups::MemberMap;
use crate::scene::Material;
use crate::scene::accel::SurfaceHit;

/// Fraction of the largest cell weight `f omega` below which a cell of a wide lobe is not
/// looked up (its weight goes to the core's mean D). For the Ward lobe
/// `exp(-tan^2 theta_h / alpha^2)` the cut lies near 2.5 alpha (half-vector tangent) and
/// leaves about 0.2% of the weight outside. Measured: the Graz desk's D render (64x64,
/// 1 spp) 5.68 s -> 1.01 s, the image changed by 1.2e-5 relative RMSE; against formula 5
/// over every cell with a D that varies 19-fold over the hemisphere, within 1% (a cutoff
/// of 0.02 was 10.6 times faster but 2.7% off there; 0.005, 1.0%).
pub const LOBE_WEIGHT_CUTOFF: f64 = 0.002;

/// Most sub-cells per axis the densification uses.
pub const MAX_SUBDIVISION: usize = 32;

/// The stored directional irradiance of one side, loaded for rendering.
pub struct DirectionalSide {
    /// The hemisphere grid.
    pub hemisphere: HemisphereGrid,
    /// Per cell, its D slice (sr^-1 per channel); `None` for an empty slice (D = 0).
    pub slices: Vec<Option<IrradianceMesh>>,
    dirs: Vec<DVec3>,
    omegas: Vec<f64>,
    /// Per cell, whether its slice is non-empty: the weight loop reads this instead of the
    /// large `Option<IrradianceMesh>` (a cache miss per cell).
    present: Vec<bool>,
    /// The slices resampled on their shared lattice, point-major (`None` when they do not
    /// share one, or the table would pass [`MAX_DENSE_BYTES`]).
    dense: Option<DenseSlices>,
}

/// Largest table [`DenseSlices`] builds for one side (bytes).
pub const MAX_DENSE_BYTES: usize = 256 << 20;

/// Every cell's D at every point of the slices' shared lattice, the cells of one point
/// contiguous: `values[(j nu + i) cells + c]`.
///
/// Why: a shading point of a glossy side with D reads D in each cell of the lobe's core
/// (about 150 cells on the Graz office's desk, 14,400 cells at alpha 0.08). With one mesh
/// per cell every read was a point location in another mesh, and the reads missed the
/// cache: `TriangleIndex::lookup` was 36% and `from_directional` 27% of a Graz render (1 spp
/// at 512x512: 25.3 s). Here the four lattice corners around the point are found once and
/// the core's cells are read from four runs of contiguous memory. D is sampled on the
/// lattice its grid was reconstructed on (the slices are meshes of those grids), so at the
/// lattice points the table holds the meshes' values exactly; between them it interpolates
/// bilinearly where the mesh interpolates linearly per triangle (both within the meshing
/// threshold of the grid).
struct DenseSlices {
    lattice: SpatialLattice,
    cells: usize,
    values: Vec<[f32; 3]>,
}

/// Cells whose lattice columns [`DenseSlices::build`] holds at once (256 cells of a 15 x 14
/// lattice: 645 kB).
const DENSE_BUILD_BLOCK: usize = 256;

impl DenseSlices {
    /// The table of `slices` (one per cell), or `None` without a non-empty slice, when the
    /// non-empty slices differ in lattice or rectangle, or beyond [`MAX_DENSE_BYTES`].
    fn build(slices: &[Option<IrradianceMesh>]) -> Option<DenseSlices> {
        use rayon::prelude::*;
        let first = slices.iter().flatten().next()?;
        let (bounds, (nu, nv)) = (first.bounds(), first.lattice());
        if slices
            .iter()
            .flatten()
            .any(|m| m.bounds() != bounds || m.lattice() != (nu, nv))
        {
            return None;
        }
        let (nu, nv, cells) = (nu as usize, nv as usize, slices.len());
        // Guard: a lattice of at least 2 x 2 over a rectangle of positive extent.
        let lattice = SpatialLattice::new(bounds, nu, nv)?;
        if nu.saturating_mul(nv).saturating_mul(cells) > MAX_DENSE_BYTES / 12 {
            return None;
        }
        // Per cell its column over the lattice (one mesh at a time: its index stays in
        // cache), then written into the point-major table. A block of cells at a time
        // (in parallel within the block): all columns at once held the table twice, 72 MB
        // at peak on the Graz desk for a 36 MB table.
        let column = |m: &IrradianceMesh| -> Vec<[f32; 3]> {
            (0..nu * nv)
                .map(|p| {
                    let v = m.lookup(lattice.point(p));
                    // Never negative or NaN in the table (as `DirectionalSide::d`).
                    let v = if v.is_finite() {
                        v.max(DVec3::ZERO)
                    } else {
                        DVec3::ZERO
                    };
                    [v.x as f32, v.y as f32, v.z as f32]
                })
                .collect()
        };
        let mut values = vec![[0.0f32; 3]; nu * nv * cells];
        for (b, block) in slices.chunks(DENSE_BUILD_BLOCK).enumerate() {
            let columns: Vec<Vec<[f32; 3]>> = block
                .par_iter()
                .map(|m| m.as_ref().map(column).unwrap_or_default())
                .collect();
            for (k, col) in columns.iter().enumerate() {
                let c = b * DENSE_BUILD_BLOCK + k;
                for (p, v) in col.iter().enumerate() {
                    values[p * cells + c] = *v;
                }
            }
        }
        Some(DenseSlices {
            lattice,
            cells,
            values,
        })
    }

    /// The four lattice corners around chart point `uv` (offsets of their cell runs) and
    /// their bilinear weights; `uv` is clamped onto the rectangle (NaN to its corner).
    fn corners(&self, uv: DVec2) -> ([usize; 4], [f64; 4]) {
        let (p, w) = self.lattice.corners(uv);
        (p.map(|p| p * self.cells), w)
    }

    /// D of `cell` at the corners `k` with weights `w` of [`DenseSlices::corners`].
    #[inline]
    fn at(&self, k: &[usize; 4], w: &[f64; 4], cell: usize) -> DVec3 {
        let mut v = DVec3::ZERO;
        for n in 0..4 {
            let x = self.values[k[n] + cell];
            v += DVec3::new(x[0] as f64, x[1] as f64, x[2] as f64) * w[n];
        }
        v
    }

    fn memory_bytes(&self) -> usize {
        self.values.len() * 12
    }
}

/// Where a shading point reads D: the dense table at its corners, or the slices at a chart
/// point.
enum DPoint<'a> {
    Dense(&'a DenseSlices, [usize; 4], [f64; 4]),
    Mesh(DVec2),
}

impl DirectionalSide {
    /// A side from its grid and slices (`slices.len()` must equal the grid's cell count;
    /// missing cells are padded with `None`).
    pub fn new(hemisphere: HemisphereGrid, mut slices: Vec<Option<IrradianceMesh>>) -> Self {
        slices.resize_with(hemisphere.cells(), || None);
        let dirs = (0..hemisphere.cells())
            .map(|c| hemisphere.direction(c))
            .collect();
        let omegas = (0..hemisphere.cells())
            .map(|c| hemisphere.solid_angle(c))
            .collect();
        let dense = DenseSlices::build(&slices);
        let present = slices.iter().map(Option::is_some).collect();
        DirectionalSide {
            hemisphere,
            slices,
            dirs,
            omegas,
            present,
            dense,
        }
    }

    /// Where D is read at group chart point `uv`.
    fn locate(&self, uv: DVec2) -> DPoint<'_> {
        match &self.dense {
            Some(d) => {
                let (k, w) = d.corners(uv);
                DPoint::Dense(d, k, w)
            }
            None => DPoint::Mesh(uv),
        }
    }

    /// D of `cell` at a located point (0 for an empty slice; never negative).
    #[inline]
    fn d_at(&self, at: &DPoint<'_>, cell: usize) -> DVec3 {
        match at {
            DPoint::Dense(d, k, w) => d.at(k, w, cell),
            DPoint::Mesh(uv) => self.d(cell, *uv),
        }
    }

    /// Bytes held in memory by the slices and the dense table.
    pub fn memory_bytes(&self) -> usize {
        self.dense.as_ref().map_or(0, |d| d.memory_bytes())
            + self
                .slices
                .iter()
                .flatten()
                .map(|m| m.memory_bytes())
                .sum::<usize>()
    }

    /// D of `cell` at group chart point `uv` (0 for an empty slice; never negative).
    fn d(&self, cell: usize, uv: DVec2) -> DVec3 {
        match &self.slices[cell] {
            Some(m) => {
                let v = m.lookup(uv);
                if v.is_finite() {
                    v.max(DVec3::ZERO)
                } else {
                    DVec3::ZERO
                }
            }
            None => DVec3::ZERO,
        }
    }
}

impl DirectionalSide {
    /// The glossy table of this side for `ward` over the directions `dirs`: formula 5's
    /// weights ([`lobe_weights`]) applied to D at every point of its dense table. `None`
    /// without a dense table (slices on different lattices, or none).
    pub fn glossy_table(
        &self,
        ward: &Ward,
        min_lobe_samples: u32,
        dirs: DirectionGrid,
    ) -> Option<GlossyTable> {
        let dense = self.dense.as_ref()?;
        Some(GlossyTable::build(
            dense.lattice,
            dense.cells,
            &dense.values,
            dirs,
            |wo, out| lobe_weights(self, wo, ward, min_lobe_samples, out),
        ))
    }
}

/// A side's glossy table as one member surface sees it.
pub struct GlossyRef<'a> {
    /// The table.
    pub table: &'a GlossyTable,
    /// The member's chart (and tangent axes) in the group's.
    pub map: MemberMap,
}

/// The glossy outgoing radiance (W/sr/m^2 per channel, `rho_s` included) at member chart
/// point `uv` toward `wo_local` (the member's tangent frame, z >= 0 on the shaded side)
/// from the side's glossy table and the stored irradiance `e` there: formula 5 as a lookup,
/// `rho_s E G(u, v, w_o)`. Never NaN or negative.
pub fn from_table(tref: &GlossyRef<'_>, uv: DVec2, wo_local: DVec3, e: DVec3, rs: DVec3) -> DVec3 {
    let wo = to_group_dir(&tref.map, wo_local).normalize_or_zero();
    if !(wo.z > 0.0) || !e.is_finite() || e.max_element() <= 0.0 {
        return DVec3::ZERO;
    }
    let out = rs * e * tref.table.lookup(tref.map.to_group(uv), wo);
    if out.is_finite() {
        out.max(DVec3::ZERO)
    } else {
        DVec3::ZERO
    }
}

/// A side's directional irradiance as one member surface sees it.
pub struct DirectionalRef<'a> {
    /// The side.
    pub side: &'a DirectionalSide,
    /// The member's chart (and tangent axes) in the group's.
    pub map: MemberMap,
}

/// The glossy outgoing radiance (W/sr/m^2 per channel, `rho_s` included) at
/// member chart point `uv` toward `wo_local` (the member's tangent frame, z >= 0 on the
/// shaded side), from D and the stored irradiance `e` there (module comment): formula 5,
/// `rho_s E sum_c w_c D_c(u, v)` with the weights of [`lobe_weights`].
/// Never NaN or negative.
pub fn from_directional(
    dref: &DirectionalRef<'_>,
    uv: DVec2,
    wo_local: DVec3,
    e: DVec3,
    ward: &Ward,
    rs: DVec3,
    min_lobe_samples: u32,
) -> DVec3 {
    let side = dref.side;
    let wo = to_group_dir(&dref.map, wo_local).normalize_or_zero();
    if !(wo.z > 0.0) || !e.is_finite() || e.max_element() <= 0.0 {
        return DVec3::ZERO;
    }
    let mut weights = Vec::new();
    lobe_weights(side, wo, ward, min_lobe_samples, &mut weights);
    let at = side.locate(dref.map.to_group(uv));
    let mut sum = DVec3::ZERO;
    for &(c, w) in &weights {
        sum += side.d_at(&at, c as usize) * w;
    }
    let out = rs * e * sum;
    if out.is_finite() {
        out.max(DVec3::ZERO)
    } else {
        DVec3::ZERO
    }
}

/// Fills `out` with the weights of formula 5 for outgoing direction `wo` (the side's group
/// frame, unit, z > 0; module comment): (cell, weight) pairs, cells ascending, weights
/// positive, with `L_o / (rho_s E) = sum_c w_c D_c(u, v)` (sr^-1).
///
/// Where the grid holds `min_lobe_samples` cells in the lobe, the weights are `f omega`
/// over the lobe's core, rescaled to the non-empty cells' total weight; else they come from
/// `s x s` sub-cells per cell, each bilinear in (theta, phi) between the four surrounding
/// grid directions, so that each sub-cell's weight `f omega` is shared among those four
/// cells. They depend on the side's hemisphere grid, its empty slices, the lobe and the
/// outgoing direction, never on the point: the renderer applies them to D at one point,
/// the glossy table ([`crate::pipeline::glossy_table`]) to every lattice point at once.
pub fn lobe_weights(
    side: &DirectionalSide,
    wo: DVec3,
    ward: &Ward,
    min_lobe_samples: u32,
    out: &mut Vec<(u32, f64)>,
) {
    out.clear();
    let hemi = side.hemisphere;
    if !(wo.z > 0.0) {
        return;
    }
    let alpha = ward.alpha_x().max(ward.alpha_y());
    let cells = hemi.cells();
    // Grid cells in the lobe (solid angle pi (2 alpha)^2, at most the hemisphere).
    let lobe = (PI * 4.0 * alpha * alpha).min(2.0 * PI);
    let in_lobe = lobe / (2.0 * PI / cells as f64);
    let need = min_lobe_samples.max(1) as f64;
    let (dt, dp) = (hemi.d_theta(), hemi.d_phi());
    let window = LobeWindow::new(&hemi, wo, alpha);
    if in_lobe >= need {
        // Formula 5 over the grid cells within the lobe's reach (f below e^-9 of its peak
        // beyond). Every cell of the hemisphere was summed before: a fine grid (the Graz
        // office's floor: 14,400 cells at alpha 0.08) then cost 14,400 mesh lookups per
        // shading point, 91% of the render.
        //
        // The weights f omega are cheap and the D lookups are not, so D is read only where
        // the weight is at least LOBE_WEIGHT_CUTOFF of the largest: the lobe's core. The
        // skipped tail's weight is then given the core's weighted mean D (the core's
        // weights are rescaled by the non-empty cells' total weight over the core's); empty
        // cells (D = 0) count as known zeros.
        let mut w_max = 0.0f64;
        for i in window.i0..=window.i1 {
            let (j_lo, j_hi) = window.sectors(i as f64 * dt);
            for jj in j_lo..=j_hi {
                let c = hemi.index(i, jj.rem_euclid(hemi.n_phi as i64) as usize);
                // The cap test first: one dot product instead of a lobe evaluation (exp and
                // two divisions) for the rectangle's cells beyond the reach.
                if side.dirs[c].dot(window.r) < window.cos_reach || !side.present[c] {
                    continue;
                }
                let w = ward.eval(side.dirs[c], wo) * side.omegas[c];
                if w > 0.0 {
                    w_max = w_max.max(w);
                    out.push((c as u32, w));
                }
            }
        }
        let w_all: f64 = out.iter().map(|&(_, w)| w).sum();
        out.retain(|&(_, w)| w >= LOBE_WEIGHT_CUTOFF * w_max);
        let w_core: f64 = out.iter().map(|&(_, w)| w).sum();
        // Guard: w_core >= w_max > 0 whenever a weight was kept, and w_all >= w_core.
        if w_core > 0.0 {
            let k = w_all / w_core;
            for (_, w) in out.iter_mut() {
                *w *= k;
            }
        }
        out.sort_unstable_by_key(|&(c, _)| c);
        return;
    }
    // Densified (module comment).
    let s = ((need / in_lobe.max(1e-9)).sqrt().ceil() as usize).clamp(1, MAX_SUBDIVISION);
    // Per cell its running weight, and the cells that have one.
    let mut dense = vec![0.0f64; cells];
    let mut touched: Vec<u32> = Vec::new();
    let mut add = |c: usize, w: f64| {
        if !side.present[c] || w <= 0.0 {
            return;
        }
        if dense[c] == 0.0 {
            touched.push(c as u32);
        }
        dense[c] += w;
    };
    for i in window.i0..=window.i1 {
        let t0 = i as f64 * dt;
        let (j_lo, j_hi) = window.sectors(t0);
        for jj in j_lo..=j_hi {
            let j = jj.rem_euclid(hemi.n_phi as i64) as usize;
            for a in 0..s {
                let ta = t0 + a as f64 * dt / s as f64;
                let tb = ta + dt / s as f64;
                let t = 0.5 * (ta + tb);
                let om = ring_solid_angle(ta, tb, dp / s as f64);
                for bb in 0..s {
                    let p = (j as f64 + (bb as f64 + 0.5) / s as f64) * dp;
                    let f = ward.eval(dir(t, p), wo);
                    if f <= 0.0 {
                        continue;
                    }
                    // Bilinear in (theta, phi) between the surrounding centres.
                    let ft = (t / dt - 0.5).clamp(0.0, (hemi.n_theta - 1) as f64);
                    let ia = (ft.floor() as usize).min(hemi.n_theta - 1);
                    let ib = (ia + 1).min(hemi.n_theta - 1);
                    let u = ft - ia as f64;
                    let fp = p / dp - 0.5;
                    let ja = fp.floor() as i64;
                    let v = fp - ja as f64;
                    let ja_ = ja.rem_euclid(hemi.n_phi as i64) as usize;
                    let jb_ = (ja + 1).rem_euclid(hemi.n_phi as i64) as usize;
                    let w = f * om;
                    add(hemi.index(ia, ja_), w * (1.0 - v) * (1.0 - u));
                    add(hemi.index(ia, jb_), w * v * (1.0 - u));
                    add(hemi.index(ib, ja_), w * (1.0 - v) * u);
                    add(hemi.index(ib, jb_), w * v * u);
                }
            }
        }
    }
    touched.sort_unstable();
    out.extend(touched.iter().map(|&c| (c, dense[c as usize])));
}

/// The hemisphere cells within reach of a Ward lobe around the mirror direction of `wo`:
/// rings `i0..=i1` and, per ring, a range of sectors (indices may leave `0..n_phi`; wrap
/// them). Reach is `6 alpha` plus one cell diagonal: beyond it f is below e^-9 of its peak.
struct LobeWindow {
    i0: usize,
    i1: usize,
    /// Polar angle and azimuth of the mirror direction.
    tr: f64,
    pr: f64,
    reach: f64,
    dp: f64,
    n_phi: usize,
    /// The mirror direction, and the cosine of `reach`: a cell whose centre is farther from
    /// the mirror direction than `reach` (`dir . r < cos_reach`) is outside the lobe's
    /// reach. The (theta, phi) rectangle of `i0..=i1` and `sectors` holds the cap of that
    /// radius with room to spare (about twice its cells at the Graz desk's angles).
    r: DVec3,
    cos_reach: f64,
}

impl LobeWindow {
    fn new(hemi: &HemisphereGrid, wo: DVec3, alpha: f64) -> LobeWindow {
        let (dt, dp) = (hemi.d_theta(), hemi.d_phi());
        let r = DVec3::new(-wo.x, -wo.y, wo.z);
        // Guard: acos of a clamped cosine.
        let tr = r.z.clamp(-1.0, 1.0).acos();
        let pr = r.y.atan2(r.x).rem_euclid(std::f64::consts::TAU);
        let reach = 6.0 * alpha + (dt * dt + dp * dp).sqrt();
        LobeWindow {
            i0: ((tr - reach) / dt).floor().max(0.0) as usize,
            i1: (((tr + reach) / dt).ceil().max(0.0) as usize).min(hemi.n_theta - 1),
            tr,
            pr,
            reach,
            dp,
            n_phi: hemi.n_phi,
            r,
            cos_reach: reach.min(PI).cos(),
        }
    }

    /// Sectors of the ring starting at polar angle `t0` within reach of the mirror azimuth
    /// (all of them near the pole). Along a ring the angular distance is at least
    /// (2/pi) sin(theta) dphi, theta the smaller polar angle of the two points.
    fn sectors(&self, t0: f64) -> (i64, i64) {
        let st = t0.sin().min(self.tr.sin());
        // Guard: the division needs sin > 0; at the pole every sector is in reach.
        let wphi = if st > 0.0 {
            (self.reach * std::f64::consts::FRAC_PI_2 / st).min(PI)
        } else {
            PI
        };
        let all = (0, self.n_phi as i64 - 1);
        if wphi >= PI {
            return all;
        }
        let (lo, hi) = (
            ((self.pr - wphi) / self.dp).floor() as i64,
            ((self.pr + wphi) / self.dp).ceil() as i64,
        );
        // A range as long as the ring would visit a sector twice after wrapping.
        if hi - lo + 1 >= self.n_phi as i64 {
            all
        } else {
            (lo, hi)
        }
    }
}

/// The glossy part by tracing lobe samples into the stored solution (module comment):
/// `lobe` stratified samples at depth 0 (`glossy_trace_samples` for a pixel's first
/// samples), one deeper.
pub(super) fn traced<F: IrradianceField>(
    ctx: &RenderContext<'_, F>,
    h: &SurfaceHit,
    m: &Material,
    wo: DVec3,
    depth: u32,
    lobe: u32,
    rng: &mut Rng,
) -> DVec3 {
    let Some(ward) = Ward::of_material(m) else {
        return DVec3::ZERO;
    };
    // The surface's own tangents, so an anisotropic lobe lies along (u, v) as in photon
    // tracing; z flipped on the back (the lobe depends on squared tangent components only).
    let s = h.surface as usize;
    let [t, b, n] = ctx.scene.surfaces[s]
        .shape
        .tangent_frame_in(ctx.accel.frame(s), h.uv);
    let n = if h.front { n } else { -n };
    let frame = Frame { s: t, t: b, n };
    let wo_l = frame.to_local(wo);
    let count = if depth == 0 { lobe.max(1) as usize } else { 1 };
    let us = if count == 1 {
        vec![rng.next_2d_f64()]
    } else {
        multi_jitter(count, rng)
    };
    let mut sum = DVec3::ZERO;
    for u in us {
        let Some(wi_l) = ward.sample_direction(wo_l, u) else {
            continue;
        };
        let mut weight = Ward::sample_weight(wi_l, wo_l);
        // Russian roulette beyond the first hit (module comment): the sample goes on with
        // probability q = min(1, max(rs w)) and weighs w / q. Guard: q > 0 when it goes on.
        if depth > 0 {
            let q = (m.rs * weight).max_element();
            if q < 1.0 {
                if !(q > 0.0) || rng.next_f64() >= q {
                    continue;
                }
                weight /= q;
            }
        }
        let wi = frame.to_world(wi_l).normalize();
        sum += weight * ctx.radiance_leaving(h, wi, depth + 1, rng);
    }
    m.rs * sum / count as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::grid::Grid;
    use crate::pipeline::mesh::simplify;
    use crate::pipeline::params::MeshParams;
    use crate::scene::surface::ChartBounds;

    /// A side whose D is `cos theta / pi` in every cell (uniform radiance), constant over
    /// the surface.
    fn uniform_side(hemi: HemisphereGrid) -> DirectionalSide {
        let bounds = ChartBounds {
            min: DVec2::ZERO,
            max: DVec2::ONE,
        };
        let slices = (0..hemi.cells())
            .map(|c| {
                let mut g = Grid::zeros(bounds, 3, 3);
                // The cell average of cos / pi over its solid angle.
                let i = c / hemi.n_phi;
                let (t0, t1) = (i as f64 * hemi.d_theta(), (i + 1) as f64 * hemi.d_theta());
                let v = (0.5 * (t1.sin().powi(2) - t0.sin().powi(2)) / (t0.cos() - t1.cos()) / PI)
                    as f32;
                g.values.fill([v; 3]);
                Some(simplify(&g, &MeshParams::default()).0)
            })
            .collect();
        DirectionalSide::new(hemi, slices)
    }

    /// `side` as seen by a member whose chart is the group's.
    fn whole_chart(side: &DirectionalSide) -> DirectionalRef<'_> {
        DirectionalRef {
            side,
            map: MemberMap {
                surface: 0,
                origin: DVec2::ZERO,
                x: DVec2::X,
                y: DVec2::Y,
            },
        }
    }

    fn albedo(ward: &Ward, wo: DVec3) -> f64 {
        let (nt, np) = (400, 800);
        let mut s = 0.0;
        for i in 0..nt {
            for j in 0..np {
                let (t0, t1) = (
                    i as f64 * PI / 2.0 / nt as f64,
                    (i + 1) as f64 * PI / 2.0 / nt as f64,
                );
                let p = (j as f64 + 0.5) * 2.0 * PI / np as f64;
                let t = 0.5 * (t0 + t1);
                let w = dir(t, p);
                s += ward.eval(w, wo) * w.z * ring_solid_angle(t0, t1, 2.0 * PI / np as f64);
            }
        }
        s
    }

    #[test]
    fn uniform_radiance_gives_the_directional_albedo_with_and_without_densification() {
        let hemi = HemisphereGrid::with_spacing(0.06);
        let side = uniform_side(hemi);
        let dref = whole_chart(&side);
        // Uniform L = 1: E = pi.
        let e = DVec3::splat(PI);
        for (alpha, theta_o, min) in [
            (0.5, 0.6, 100),
            (0.2, 0.3, 100),
            (0.05, 0.5, 100),
            (0.05, 0.5, 1),
        ] {
            let ward = Ward::isotropic(alpha).unwrap();
            let wo = dir(theta_o, 0.4);
            let got = from_directional(&dref, DVec2::splat(0.5), wo, e, &ward, DVec3::ONE, min).x;
            let want = albedo(&ward, wo);
            assert!(
                (got / want - 1.0).abs() < 0.03,
                "alpha {alpha} min {min}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn the_lobe_core_sum_matches_the_full_sum_of_formula_5() {
        // D varying with direction (a factor 0.1..1.9 across the hemisphere), constant over
        // the surface: the sum over the lobe's core, rescaled, against formula 5 over every
        // cell.
        let hemi = HemisphereGrid::with_spacing(0.03);
        let bounds = ChartBounds {
            min: DVec2::ZERO,
            max: DVec2::ONE,
        };
        let d_of = |c: usize| {
            let w = hemi.direction(c);
            (1.0 + 0.9 * (3.0 * w.x + 2.0 * w.y).sin()) * w.z / PI
        };
        let slices = (0..hemi.cells())
            .map(|c| {
                let mut g = Grid::zeros(bounds, 3, 3);
                g.values.fill([d_of(c) as f32; 3]);
                Some(simplify(&g, &MeshParams::default()).0)
            })
            .collect();
        let side = DirectionalSide::new(hemi, slices);
        let dref = whole_chart(&side);
        for (alpha, theta_o, phi_o) in [(0.08, 0.5, 0.3), (0.2, 1.2, 2.0), (0.5, 0.1, 4.0)] {
            let ward = Ward::isotropic(alpha).unwrap();
            let wo = dir(theta_o, phi_o);
            let got = from_directional(
                &dref,
                DVec2::splat(0.5),
                wo,
                DVec3::ONE,
                &ward,
                DVec3::ONE,
                100,
            )
            .x;
            let want: f64 = (0..hemi.cells())
                .map(|c| {
                    f64::from(d_of(c) as f32)
                        * ward.eval(hemi.direction(c), wo)
                        * hemi.solid_angle(c)
                })
                .sum();
            assert!(
                (got / want - 1.0).abs() < 0.01,
                "alpha {alpha}: core sum {got} vs full sum {want}"
            );
        }
    }

    /// The dense table holds the slices' meshes exactly at the lattice points, interpolates
    /// them between (bilinear against linear per triangle), clamps outside the rectangle,
    /// and is left out (the meshes read instead) when the slices do not share a lattice.
    #[test]
    fn the_dense_table_holds_the_slices_at_their_lattice_points_and_between() {
        // Fine enough that the table is built in more than one block of cells.
        let hemi = HemisphereGrid::with_spacing(0.1);
        assert!(
            hemi.cells() > 2 * DENSE_BUILD_BLOCK,
            "{} cells",
            hemi.cells()
        );
        let bounds = ChartBounds {
            min: DVec2::new(-1.0, 0.5),
            max: DVec2::new(2.0, 1.5),
        };
        let slice = |c: usize, nu: usize, nv: usize| {
            let mut g = Grid::zeros(bounds, nu, nv);
            for j in 0..nv {
                for i in 0..nu {
                    let v = (1.0 + 0.1 * c as f64 + (0.3 * i as f64).sin() + 0.3 * j as f64) as f32;
                    g.values[j * nu + i] = [v, 0.5 * v, 2.0 * v];
                }
            }
            simplify(&g, &MeshParams::default()).0
        };
        let (nu, nv) = (7, 5);
        let slices = (0..hemi.cells())
            .map(|c| (c % 5 != 3).then(|| slice(c, nu, nv)))
            .collect();
        let side = DirectionalSide::new(hemi, slices);
        assert!(side.dense.is_some());
        let step = (bounds.max - bounds.min) / DVec2::new((nu - 1) as f64, (nv - 1) as f64);
        let mut rng = Rng::new(5, 0, 0);
        for c in 0..hemi.cells() {
            for j in 0..nv {
                for i in 0..nu {
                    let uv = bounds.min + step * DVec2::new(i as f64, j as f64);
                    let got = side.d_at(&side.locate(uv), c);
                    let want = side.d(c, uv);
                    assert!((got - want).abs().max_element() <= 1e-5 * want.max_element().max(1.0));
                }
            }
            for _ in 0..20 {
                let uv = bounds.min + (bounds.max - bounds.min) * rng.next_2d_f64();
                let (got, want) = (side.d_at(&side.locate(uv), c), side.d(c, uv));
                // Two interpolations of one smooth function (a grid spacing is 0.3 rad of
                // its sine): within 2%.
                assert!(
                    (got - want).abs().max_element() <= 0.02 * want.max_element(),
                    "{c} {uv}: {got} vs {want}"
                );
                assert_eq!(got == DVec3::ZERO, c % 5 == 3);
            }
            // Outside the rectangle: the nearest edge's value, finite.
            let far = side.d_at(&side.locate(DVec2::new(50.0, f64::NAN)), c);
            assert!(far.is_finite() && far.min_element() >= 0.0);
        }
        // Slices on different lattices: no table, the meshes are read.
        let mixed = (0..hemi.cells())
            .map(|c| Some(slice(c, if c == 0 { 9 } else { nu }, nv)))
            .collect();
        let side = DirectionalSide::new(hemi, mixed);
        assert!(side.dense.is_none());
        let uv = DVec2::new(0.3, 0.9);
        assert_eq!(side.d_at(&side.locate(uv), 2), side.d(2, uv));
    }

    #[test]
    fn zero_irradiance_and_empty_slices_give_zero() {
        let hemi = HemisphereGrid::with_spacing(0.3);
        let side = DirectionalSide::new(hemi, vec![]);
        let dref = whole_chart(&side);
        let ward = Ward::isotropic(0.01).unwrap();
        for e in [DVec3::ZERO, DVec3::ONE, DVec3::splat(f64::NAN)] {
            let v = from_directional(&dref, DVec2::ZERO, DVec3::Z, e, &ward, DVec3::ONE, 100);
            assert_eq!(v, DVec3::ZERO);
        }
    }
}
