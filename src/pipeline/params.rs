//! Every constant of the pipeline, with its default and where the default comes from.

use serde::{Deserialize, Serialize};

use crate::scene::surface::DEFAULT_SEGMENTS;

/// Parameters of the particle-tracing phase.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TraceParams {
    /// Seed of every random stream: photon k of light i draws from `Rng::new(seed, i, k)`.
    pub seed: u64,
    /// Hard cap on surface interactions of one photon. Russian roulette ends paths on its
    /// own (expected length 1/(1 - albedo)); the cap guards albedo-near-1 scenes, and photons
    /// that reach it are counted in [`crate::pipeline::trace::TraceStats::capped`].
    /// Default 16384: a closed box of albedo 0.999 reaches it with probability
    /// 0.999^16384 = 8e-8 (the former 512 stopped 60% of such photons).
    pub max_bounces: u32,
    /// Cap on pass-throughs (backs of one-sided surfaces) of one photon, against loops in
    /// coincident geometry. Default 64.
    pub max_pass_through: u32,
    /// Segments per full circle when curved primitives are triangulated (default
    /// [`DEFAULT_SEGMENTS`]).
    pub segments: u32,
    /// Photons per work unit (the unit of parallel work and of determinism). Default 4096.
    pub unit_photons: u64,
    /// How emission draws its six numbers per photon: `random` (the photon's own stream)
    /// or `halton` (point k of a Halton sequence, shifted per light; the paper's future
    /// work). Default `halton`: on the Cornell box (256x256, 16 spp, relative RMSE against
    /// the Mitsuba reference, three seeds, paired by seed) it lowered the error in all six
    /// pairs: 1e5 photons 0.0601/0.0649/0.0730 -> 0.0596/0.0599/0.0680, 1e6 photons
    /// 0.0290/0.0302/0.0464 -> 0.0267/0.0275/0.0448.
    pub emission: EmissionSampling,
    /// Work units traced together before their hits are written (bounds memory: about
    /// `wave_units * unit_photons * hits per photon * 20` bytes). Default 32.
    pub wave_units: usize,
}

/// The numbers emission draws from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EmissionSampling {
    /// Pseudo-random, from `Rng::new(seed, light, k)`.
    Random,
    /// Halton point k with a Cranley-Patterson shift drawn from `Rng::new(seed, light,
    /// u64::MAX)`.
    #[default]
    Halton,
}

impl Default for TraceParams {
    fn default() -> Self {
        TraceParams {
            seed: 1,
            max_bounces: 16_384,
            max_pass_through: 64,
            segments: DEFAULT_SEGMENTS,
            unit_photons: 4096,
            emission: EmissionSampling::Halton,
            wave_units: 32,
        }
    }
}

impl TraceParams {
    /// Checks the ranges.
    ///
    /// # Errors
    /// A message naming the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.max_bounces == 0 {
            return Err("max_bounces must be at least 1".into());
        }
        if self.segments < 3 {
            return Err("segments must be at least 3".into());
        }
        if self.unit_photons == 0 || self.wave_units == 0 {
            return Err("unit_photons and wave_units must be at least 1".into());
        }
        Ok(())
    }
}

/// Parameters of the meshing phase (Garland-Heckbert greedy insertion, PAPER-NOTES.md
/// "Details the paper gives"; see [`crate::pipeline::mesh`]).
///
/// The error of a grid point is the largest of its three channel errors,
/// `max_c |value_c - plane_c|` (L-infinity over RGB): a triangle is good enough only when
/// every channel is, so no colour can drift further than the others.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MeshParams {
    /// Stop inserting once the largest error is at most this fraction of the grid's largest
    /// channel value (the max over the points the error is measured at). Default 0.01,
    /// measured on a 256 x 256 point-light falloff with a soft shadow edge: noise-free it
    /// keeps 0.25% of the points (0.14% at 0.02). With the noise reconstruction leaves
    /// (relative sd 0.65/C1, correlated over the kernel's 2 grid spacings) it keeps 7% of
    /// the points at C1 = 40 and 17% at C1 = 20, and the mesh's rms error against the
    /// noise-free truth is 8% and 1% above the grid's own; at 0.02 it keeps 2% and 7% but
    /// is 50% and 11% above. Meshing should not add visibly to the reconstruction's error.
    pub rel_threshold: f64,
    /// Absolute vertex budget per mesh (the four corners always count). Default 262,144.
    pub max_vertices: usize,
    /// Vertex budget as a fraction of the grid points; the budget is the smaller of the two.
    /// Default 0.25: a mesh that needs more than a quarter of its grid is mostly noise.
    pub max_vertex_fraction: f64,
    /// Measure the error only at inside points and their 8 lattice neighbours: outside
    /// points hold an extrapolation that a surface point reads only within one cell of the
    /// border (slivers thinner than a grid spacing aside). Default true: a triangular chart
    /// or one with holes then spends no vertices on points no surface point reads.
    pub inside_only_error: bool,
}

impl Default for MeshParams {
    fn default() -> Self {
        MeshParams {
            rel_threshold: 0.01,
            max_vertices: 1 << 18,
            max_vertex_fraction: 0.25,
            inside_only_error: true,
        }
    }
}

impl MeshParams {
    /// Checks the ranges.
    ///
    /// # Errors
    /// A message naming the field.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.rel_threshold >= 0.0 && self.rel_threshold.is_finite()) {
            return Err("rel_threshold must be finite and >= 0".into());
        }
        if !(self.max_vertex_fraction > 0.0 && self.max_vertex_fraction <= 1.0) {
            return Err("max_vertex_fraction must be in (0, 1]".into());
        }
        if self.max_vertices < 4 {
            return Err("max_vertices must be at least 4 (the chart corners)".into());
        }
        Ok(())
    }

    /// The vertex budget for a grid of `grid_points` points: the smaller of the two caps,
    /// never under the 4 corners.
    pub fn vertex_budget(&self, grid_points: usize) -> usize {
        let frac = (grid_points as f64 * self.max_vertex_fraction).floor() as usize;
        self.max_vertices.min(frac).max(4)
    }
}

/// Parameters of the reconstruction phase: kernel width, grid spacing, border correction
/// and the grouping of coplanar polygons (PAPER-NOTES.md formulas 2 and 6).
///
/// The defaults were measured (`cargo test --release --test reconstruct -- --ignored
/// --nocapture measure_`), at 1e6 photons:
///
/// **C1** (RMS of the relative error of E at the grid points, C2 = C1/2; "bright": where E
/// exceeds half its peak; Cornell, with C2 = C1/3: relative RMSE of the rendered image of
/// `../shared/scenes/cornell-box/cornell.mgf` against the Mitsuba reference
/// `../shared/refs/cornell_cam1.exr`, 16 spp, meshing and render noise included):
///
/// | C1 | point light 1 m over 4x4 m: all / bright | 0.2 m lamp 0.5 m over 4x4 m: all / bright | spot on 1 m square (flat E): all | Cornell image |
/// |---|---|---|---|---|
/// | 14 | 7.10% / 2.67% | 16.1% / 1.43% | 4.84% | 0.0535 |
/// | 20 | 5.35% / 2.02% | 12.0% / 1.31% | 3.47% | 0.0496 |
/// | 28 | 4.25% / 1.89% | 9.26% / 1.89% | 2.58% | **0.0486** |
/// | 40 (paper) | 3.62% / 2.58% | 7.31% / 3.51% | 1.84% | 0.0506 |
/// | 56 | 4.14% / 4.37% | 6.65% / 5.97% | 1.38% | 0.0557 |
///
/// Small C1 is noisy (the dim far parts of the planes), large C1 blurs the peaks (the
/// lamp's peak is 3% low at C1 = 40, 5% at 56) and the Cornell box's shadows and corners.
/// C1 = 28 (about 2500 hits per kernel) is the best image and the best sum of the bright
/// errors; the paper's 40 wins only where E is flat.
///
/// **C2** at C1 = 40 (the lamp's bright region; the grid's own error is 3.5%):
/// bilinear interpolation between grid points adds 2.5% RMS at d = h/2 (C2 = C1/2, the
/// paper's), 1.6% at h/3, 1.0% at h/5; the Cornell image is 0.0490 at h/2, 0.0486 at h/3
/// and h/5. Default h/3: the grid costs 2.25x the points of h/2 and about 28 points per hit.
///
/// **Border** (C1 = 40, C2 = C1/2; the band within h of the sides of a 1 m square; mean
/// relative error, then RMS; uniform: synthetic E = 1, 4 seeds; point: a point light 0.5 m
/// over the square's centre, E at the corners 19% of the peak, 2 seeds):
///
/// | correction | uniform corner | uniform edge | point corner | point edge | Cornell image (C1 = 28) |
/// |---|---|---|---|---|---|
/// | none | -53% / 56% | -31% / 37% | -34% / 41% | -19% / 27% | 0.0774 |
/// | paper (per-hit scaling) | -39% / 44% | -22% / 29% | -21% / 30% | -11% / 20% | 0.0635 |
/// | renormalise | +0.1% / 3.1% | -0.2% / 2.0% | +7.9% / 9.5% | +4.3% / 6.5% | 0.0492 |
/// | local linear, no cap | -0.5% / 5.7% | -0.1% / 3.2% | +2.2% / 5.5% | +0.3% / 3.7% | 0.0487 |
/// | local linear, cap 2 (default) | -0.1% / 4.0% | -0.2% / 2.5% | +4.7% / 6.8% | +1.6% / 4.0% | 0.0486 |
///
/// (interior: 1.6% RMS for every correction). The cap trades a little of local linear's
/// slope correction at corners for half its variance there; at C1 = 20 it lowers the corner
/// RMS from 11% to 7% (uniform) and from 15% to 8% (point).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReconstructParams {
    /// C1 of formula 6: kernel width `h = C1 sqrt(A / n)` on a surface (or coplanar group)
    /// of area A with n hits on the side reconstructed. The kernel then holds about
    /// `pi C1^2` hits and the interior relative noise is about `sqrt(R(k)) / C1`
    /// (0.65 / C1 for Epanechnikov). With one width (`adaptive_scales` = 1) 28 is the
    /// measured best (table above; the paper's range is 30..50). Default 10: the narrowest
    /// width of the adaptive ladder (10, 20, 40), which uses it only where E has structure
    /// ([`ADAPTIVE_MEASUREMENTS`]).
    pub c1: f64,
    /// C2 of formula 6: grid spacing `d = C2 sqrt(A / n)`. Applied as `d = h C2 / C1`, so
    /// that the grid resolves the kernel by the same ratio when h is capped. With one
    /// width, C1/3 was measured best (above); default C1/2 (the paper's ratio) for the
    /// narrow C1 = 10: `d = 5 sqrt(A / n)`, finer than C1 = 28's 9.3 (h/3 was better by 0.0002
    /// in the Cornell image for 2.25 times the points, [`ADAPTIVE_MEASUREMENTS`]).
    pub c2: f64,
    /// The kernel k (default Epanechnikov, the paper's; the biweight at C1 = 32 renders the
    /// Cornell box equally, 0.0486).
    pub kernel: crate::pipeline::reconstruct::kernel::KernelKind,
    /// How kernels cut by the surface's border are corrected (default local linear,
    /// measured above).
    pub border: crate::pipeline::reconstruct::border::BorderCorrection,
    /// Local linear border correction: largest variance of a border estimate, as a multiple
    /// of the renormalised estimate's there; the linear weight is shrunk toward
    /// renormalisation beyond it (1: pure renormalisation; 1e9: pure local linear). Finite,
    /// so that the parameters round-trip through JSON. Default 2 (measured above).
    pub border_variance_cap: f64,
    /// Cap on h as a fraction of the surface's size: for polygons the inradius-like width
    /// `2 A / perimeter` (the inradius of any polygon with an incircle: half the side of a
    /// square), for curved surfaces the smaller of the radius and the non-periodic extent.
    /// Default 0.5 (not measured): a kernel never spans more than the surface's width, so a
    /// small surface with few hits keeps a variation across it instead of one blurred level.
    pub max_h_fraction: f64,
    /// Hits on a side beyond which C1 grows as `(n / c1_growth_hits)^(1/3)`, so that h
    /// falls as `n^(-1/6)` (the MSE-optimal rate of a second-order kernel in two
    /// dimensions) instead of formula 6's `n^(-1/2)`. With C1 fixed, a kernel holds about
    /// `pi C1^2` hits whatever n is, so the relative noise never falls however many photons
    /// a refinement adds; only the bias does. Measured on a small lamp over a plane
    /// (`measure_lamp_photons`): RMS error at the plane's corners 11.3%, 10.0%, 12.0% at
    /// 1e6, 4e6, 1.6e7 photons with C1 fixed; 11.3%, 5.6%, 4.3% with the growth (edges
    /// 6.9%, 7.7%, 7.6% against 6.9%, 4.5%, 2.7%; interior 1.6%, 2.3%, 2.7% against 1.6%,
    /// 1.1%, 0.64%). Default 1e6 (not tuned: sides below
    /// it keep formula 6 exactly, as every default above was measured there).
    pub c1_growth_hits: f64,
    /// Kernel widths per side, combined point by point ([`crate::pipeline::reconstruct`]'s
    /// `adaptive.rs`): formula 6's h and `adaptive_ratio^k h` for k up to
    /// `adaptive_scales - 1`. Where a point's estimate at h is noisier than
    /// `adaptive_target` (dim parts, corners), a wider one is used, unless the wider
    /// estimate disagrees with the narrower ones (a shadow edge, a peak: the
    /// intersection-of-confidence-intervals rule, `adaptive_gamma`). 1 turns it off.
    /// See [`ADAPTIVE_MEASUREMENTS`] for the defaults. Parameters stored before this field
    /// existed read as 1, so that those solutions refine exactly as they were made.
    #[serde(default = "single_scale")]
    pub adaptive_scales: u32,
    /// Ratio of successive kernel widths (default 2).
    pub adaptive_ratio: f64,
    /// Grid spacing of the wider scales as a fraction of their h (default 0.5: a wider
    /// estimate is smooth, and its grid costs about 13 points per hit instead of 28).
    pub adaptive_spacing: f64,
    /// Relative standard deviation a point's estimate should reach: wider kernels are tried
    /// until one does. Beyond `c1_growth_hits` hits it falls as C1 grows, `(n /
    /// c1_growth_hits)^(-1/3)`, so that more photons keep lowering the noise. See
    /// [`ADAPTIVE_MEASUREMENTS`].
    pub adaptive_target: f64,
    /// Half-width of each scale's confidence interval, in standard deviations: a scale whose
    /// interval misses the intersection of the narrower scales' is refused. See
    /// [`ADAPTIVE_MEASUREMENTS`].
    pub adaptive_gamma: f64,
    /// Fewest hits on the side for a grid; below it [`crate::pipeline::reconstruct`]
    /// returns no grid and a note (and the mean irradiance). Default 100: the mean of 100
    /// hits is already 10% noisy, so any spatial variation would be noise.
    pub min_hits: usize,
    /// Most grid points per surface; a finer grid is coarsened (d grows, and h with it so
    /// that h >= 2 d). Default 262144 (512 x 512: 6 MB of f64 sums).
    pub max_grid_points: usize,
    /// Fewest grid points per side (default 3: a grid has a centre line).
    pub min_grid_points: usize,
    /// Sub-cells per kernel radius for the kernel moments of border grid points (default
    /// 16, at most 16 per grid cell; curved charts integrate 8x this many rows per radius).
    /// Sub-cells carry their exact covered fraction, so a straight edge at any position and
    /// angle gives the half-disc mass to 0.1%.
    pub quadrature: u32,
    /// Coplanar grouping: largest angle between two polygons' normals, radians (default
    /// 1e-6; on the Graz office 1e-6 to 1e-2 give 12053 to 11979 groups).
    pub group_angle_tol: f64,
    /// Coplanar grouping: largest distance between planes, and the tolerance of shared
    /// edges and overlaps, as a fraction of the scene's bounding-box diagonal (default 1e-6).
    pub group_distance_tol: f64,
    /// Build directional irradiance D (formulas 3, 4) for glossy sides. Default true;
    /// `false` renders every glossy part by tracing lobe samples into the stored solution
    /// (the switch the diffuse-only identity test flips).
    pub directional: bool,
    /// C3 of formula 7: directional kernel width `h' = C3 sqrt(2 pi / n)` (chord length on
    /// the unit hemisphere). See [`GLOSSY_MEASUREMENTS`] for the default.
    pub c3: f64,
    /// C4 of formula 7: hemisphere grid spacing `d = C4 sqrt(2 pi / n)`, radians. See
    /// [`GLOSSY_MEASUREMENTS`] for the default.
    pub c4: f64,
    /// C1 of D's spatial kernel: D uses E's h scaled by `d_spatial_c1 / c1`. Default 28 (the
    /// single C1 the glossy defaults below were measured with, before E's width became
    /// adaptive: E's C1 is the narrowest of its ladder).
    pub d_spatial_c1: f64,
    /// Spatial spacing of the D lattice as a fraction of D's spatial kernel width. Default 0.5
    /// (the paper's C2 = C1/2): D = L_i / E varies slowly over the surface (paper §2.2).
    pub d_spatial_ratio: f64,
    /// Most points (spatial x hemisphere) of one side's D before meshing; the spatial
    /// lattice is coarsened beyond it. Default 2^22 (50 MB of f32 RGB while it is built).
    pub max_directional_points: usize,
    /// Glossy sides whose Ward roughness is below this get no D: the renderer traces
    /// reflected lobe samples into the stored solution there (paper §3.4: the grid cannot
    /// carry the lobe). See [`GLOSSY_MEASUREMENTS`] for the default.
    pub glossy_trace_alpha: f64,
    /// Glossy sides whose roughness is under this multiple of their directional kernel
    /// width h' get no D either (the kernel would flatten the lobe; h' shrinks as photons
    /// are added, so more photons let D carry sharper lobes). See [`GLOSSY_MEASUREMENTS`].
    pub glossy_trace_ratio: f64,
    /// How the light that arrives straight from the lights enters E: estimated from its hits
    /// with the rest (`density`, the paper's, the default), or computed with shadow rays at
    /// the grid points (`exact`; not yet the default: at the shared edge of two emitting
    /// faces its point samples of the 1/r^2 integrand spike, see docs/validation/cornell.md).
    /// Parameters stored without it are the paper's.
    #[serde(default = "DirectLight::stored_default")]
    pub direct: DirectLight,
    /// With `direct = exact`: shadow rays per light and grid point toward an area light
    /// (a rotated Hammersley set over its area; point and spot lights take one).
    pub direct_samples: u32,
    /// Build the glossy table (formula 5 precomputed over outgoing directions,
    /// [`crate::pipeline::glossy_table`]) of every side with D, so that rendering looks the
    /// glossy part up. Default true.
    pub glossy_table: bool,
    /// Spacing of the glossy table's outgoing directions as a fraction of the side's Ward
    /// roughness alpha (the lobe's width in the mirror direction is about 2 alpha). Default
    /// 0.5, measured in `tests/glossy.rs` (`measure_glossy_table`).
    pub glossy_table_spacing: f64,
}

/// How the glossy defaults were chosen (`cargo test --test glossy -- --ignored --nocapture
/// measure_`): the paper's figure 3/4 scene (red and blue 0.6 m emitters 1.5 m over a
/// glossy plane, rs 0.8, 3e5 photons, about 2.4e5 hits on the plane), the highlight peak of
/// the D grid against the direct-lighting integral, red / blue, C4 = C3 / 2:
///
/// | C3 | h' (rad) | alpha 0.2 | alpha 0.1 | alpha 0.05 |
/// |---|---|---|---|---|
/// | 50 | 0.26 | -20.3% | | |
/// | 25 | 0.13 | -8.8% / -8.8% | -25.3% / -27.8% | -38.0% / -43.5% |
/// | 15 | 0.077 | -6.3% / -7.0% | -16.6% / -20.8% | -24.2% / -32.4% |
///
/// (halving the D lattice spacing to h/4 changed nothing: -8.1% / -8.6% at C3 = 25, 0.2).
/// The error is a function of alpha / h': about -7% at 2.6, -9% at 1.6, -19% at 1.3, -27% at
/// 0.7. Hence `glossy_trace_ratio` = 1.5 (D only where alpha >= 1.5 h', within about 15%)
/// and C3 = 25 (the paper's 75..200 flattens every lobe under alpha 0.3 at these photon
/// counts; smaller C3 costs hemisphere cells, memory and noise). `glossy_trace_alpha` =
/// 0.02 is a floor where no affordable photon count makes h' small enough.
/// The alpha = 0.5 plane under uniform radiance (`tests/glossy.rs`, 4e5 photons) reflects
/// 0.9956 of the analytic albedo at C3 = 25 (1.0045 at C3 = 50).
pub const GLOSSY_MEASUREMENTS: &str = "tests/glossy.rs measure_glossy_defaults";

/// How the adaptive-width defaults were chosen, at 1e6 photons. The Cornell box image
/// (256x256 against `../shared/refs/cornell_cam1.exr`, relative RMSE, trace seeds 1, 2, 3;
/// a scratch driver of `solve` and `render`), C1 the narrowest width, spacing `d = h / 2`
/// unless said:
///
/// | setting | 16 spp | 1 spp | reconstruct (s, no error estimate) |
/// |---|---|---|---|
/// | one width, C1 = 28, d = h/3 (the former default) | 0.0279 / 0.0275 / 0.0275 | 0.0320 / 0.0320 / 0.0315 | 0.54 / 0.68 / 0.56 |
/// | one width, C1 = 20 | 0.0287 / 0.0283 / 0.0284 | 0.0329 / 0.0329 / 0.0328 | |
/// | one width, C1 = 10 | 0.0448 / 0.0440 / 0.0445 | 0.0504 / 0.0495 / 0.0500 | |
/// | C1 = 10, 3 scales, target 0.02, gamma 1.5 (**default**) | 0.0247 / 0.0238 / 0.0236 | 0.0292 / 0.0286 / 0.0283 | 0.75 / 0.65 / 0.59 |
/// | the same, every hit splatted at every scale (no merging per bin) | 0.0246 / 0.0237 / 0.0236 | 0.0292 / 0.0285 / 0.0283 | 0.82 / 0.80 / 0.90 |
/// | the same, gamma 2, d = h/3 | 0.0256 / 0.0245 / 0.0245 | 0.0302 / 0.0292 / 0.0290 | |
/// | the same, 4 scales | 0.0248 / 0.0237 / 0.0237 | 0.0294 / 0.0286 / 0.0284 | 0.73 / 0.59 / 0.62 |
/// | the same, wider scales at spacing 0.75 h | 0.0253 / 0.0243 / 0.0244 | | |
///
/// The ladder keeps the narrow kernel where E has structure (shadows, the corners of the
/// room) and the wide one where it is flat: better than any single width. The closed-form
/// scenes of `tests/reconstruct.rs` (`measure_adaptive`; RMS error at corners / edges /
/// interior / all, the bands within each setting's h of the sides, so the default's bands
/// are 2.8 times narrower than C1 = 28's):
///
/// | scene | one width, C1 = 28 | one width, C1 = 10 | default | 4 scales |
/// |---|---|---|---|---|
/// | 0.2 m lamp over 2x2 m (corners at 1% of the peak) | 11.3 / 6.9 / 1.6 / 3.2% | 42.6 / 22.8 / 8.4 / 9.9% | 21.6 / 8.6 / 1.3 / 2.6% | 10.4 / 4.5 / 1.5 / 1.9% |
/// | point light 1 m over 4x4 m | 2.9 / 2.1 / 0.56 / 1.2% | 12.1 / 5.8 / 1.2 / 2.2% | 2.0 / 1.3 / 0.90 / 0.94% | 4.3 / 3.2 / 1.3 / 1.6% |
/// | flat spot on 1 m square | 0.55 / 0.50 / 0.08 / 0.22% | 2.8 / 2.2 / 0.52 / 0.75% | 1.3 / 0.68 / 0.07 / 0.20% | 0.72 / 0.36 / 0.07 / 0.12% |
///
/// Capping the wider scales' local linear variance as the narrowest's (`border_variance_cap`
/// 2) left a first-order bias at corners that grows with h: +6.9% at the point light's
/// corners and +8.1% at the lamp's, against -0.9% and +0.7% uncapped; so the wider scales
/// are uncapped (measured before hits were merged per bin for the wider scales). Four
/// scales halve the lamp's corner error but double the point light's (the widest kernel's
/// curvature bias at its corners, -4.1%) for the same Cornell image, so the default is
/// three. Merging per bin (h_k / 12) made the wider scales nearly free; near borders it
/// moves the wide estimate by a few tenths of a percent (the spot's edges -0.31% against
/// -0.03%). The corners of the lamp (1% of
/// its peak, a quarter kernel of hits) stay the worst place: about 20 hits per narrowest
/// kernel there.
pub const ADAPTIVE_MEASUREMENTS: &str = "tests/reconstruct.rs measure_adaptive";

/// How direct light (photons straight from a light, [`crate::pipeline::trace::hit::Hit::direct`])
/// enters the irradiance E.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DirectLight {
    /// The paper's: every hit into the kernel estimate (biased at shadow edges and contact
    /// lines, noisy where few hits fall).
    Density,
    /// Direct irradiance evaluated with shadow rays at every grid point
    /// ([`crate::pipeline::reconstruct::direct`]); the density estimate carries only the
    /// hits after a scattering event. Needs a hit store that flags direct hits.
    Exact,
}

impl DirectLight {
    /// The method of parameters stored before the field existed.
    fn stored_default() -> DirectLight {
        DirectLight::Density
    }

    /// Parses the name (`density`, `exact`).
    ///
    /// # Errors
    /// Any other name.
    pub fn parse(name: &str) -> Result<DirectLight, String> {
        match name {
            "density" => Ok(DirectLight::Density),
            "exact" => Ok(DirectLight::Exact),
            o => Err(format!("direct light '{o}': expected density or exact")),
        }
    }
}

/// `adaptive_scales` of parameters stored without it (formula 6's single width).
fn single_scale() -> u32 {
    1
}

impl Default for ReconstructParams {
    /// The measured defaults of the table above.
    fn default() -> Self {
        ReconstructParams {
            c1: 10.0,
            c2: 5.0,
            kernel: crate::pipeline::reconstruct::kernel::KernelKind::Epanechnikov,
            border: crate::pipeline::reconstruct::border::BorderCorrection::LocalLinear,
            border_variance_cap: 2.0,
            max_h_fraction: 0.5,
            c1_growth_hits: 1e6,
            min_hits: 100,
            adaptive_scales: 3,
            adaptive_ratio: 2.0,
            adaptive_spacing: 0.5,
            adaptive_target: 0.02,
            adaptive_gamma: 1.5,
            max_grid_points: 1 << 18,
            min_grid_points: 3,
            quadrature: 16,
            group_angle_tol: 1e-6,
            group_distance_tol: 1e-6,
            directional: true,
            c3: 25.0,
            c4: 12.5,
            d_spatial_c1: 28.0,
            d_spatial_ratio: 0.5,
            max_directional_points: 1 << 22,
            glossy_trace_alpha: 0.02,
            glossy_trace_ratio: 1.5,
            direct: DirectLight::Density,
            direct_samples: 32,
            glossy_table: true,
            glossy_table_spacing: 0.5,
        }
    }
}

impl ReconstructParams {
    /// Checks the ranges.
    ///
    /// # Errors
    /// A message naming the field.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |name: &str, x: f64| {
            if x.is_finite() && x > 0.0 {
                Ok(())
            } else {
                Err(format!("{name} = {x} must be finite and > 0"))
            }
        };
        positive("c1", self.c1)?;
        positive("c2", self.c2)?;
        positive("max_h_fraction", self.max_h_fraction)?;
        let most = crate::pipeline::reconstruct::MAX_SCALES;
        if !(1..=most as u32).contains(&self.adaptive_scales) {
            return Err(format!(
                "adaptive_scales = {} must be 1 (off) to {most}",
                self.adaptive_scales
            ));
        }
        if !(self.adaptive_ratio.is_finite() && self.adaptive_ratio > 1.0) {
            return Err(format!(
                "adaptive_ratio = {} must be finite and > 1",
                self.adaptive_ratio
            ));
        }
        positive("adaptive_spacing", self.adaptive_spacing)?;
        positive("adaptive_target", self.adaptive_target)?;
        positive("adaptive_gamma", self.adaptive_gamma)?;
        // Finite, so that the parameters round-trip through JSON (use 1e9 for no cap).
        if !self.border_variance_cap.is_finite() || self.border_variance_cap < 1.0 {
            return Err("border_variance_cap must be finite and >= 1 (1e9: no cap)".into());
        }
        if !(self.group_angle_tol.is_finite() && self.group_angle_tol >= 0.0) {
            return Err("group_angle_tol must be finite and >= 0".into());
        }
        if !(self.group_distance_tol.is_finite() && self.group_distance_tol >= 0.0) {
            return Err("group_distance_tol must be finite and >= 0".into());
        }
        if self.min_grid_points < 2 {
            return Err("min_grid_points must be at least 2".into());
        }
        if self.max_grid_points < self.min_grid_points * self.min_grid_points {
            return Err("max_grid_points must be at least min_grid_points^2".into());
        }
        positive("c3", self.c3)?;
        positive("c4", self.c4)?;
        positive("d_spatial_ratio", self.d_spatial_ratio)?;
        positive("d_spatial_c1", self.d_spatial_c1)?;
        if !(1..=4096).contains(&self.direct_samples) {
            return Err(format!(
                "direct_samples = {} must be 1 to 4096",
                self.direct_samples
            ));
        }
        if !(self.glossy_trace_ratio.is_finite() && self.glossy_trace_ratio >= 0.0) {
            return Err("glossy_trace_ratio must be finite and >= 0".into());
        }
        if !(self.glossy_trace_alpha.is_finite() && self.glossy_trace_alpha >= 0.0) {
            return Err("glossy_trace_alpha must be finite and >= 0".into());
        }
        positive("glossy_table_spacing", self.glossy_table_spacing)?;
        if self.max_directional_points < 4 {
            return Err("max_directional_points must be at least 4".into());
        }
        if self.quadrature < 2 {
            return Err("quadrature must be at least 2".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameters_stored_before_the_adaptive_width_keep_one_width() {
        // The parameters as a solution stored them before the adaptive fields existed.
        let mut old = serde_json::to_value(ReconstructParams {
            c1: 28.0,
            c2: 28.0 / 3.0,
            ..ReconstructParams::default()
        })
        .unwrap();
        for f in [
            "adaptive_scales",
            "adaptive_ratio",
            "adaptive_spacing",
            "adaptive_target",
            "adaptive_gamma",
            "d_spatial_c1",
        ] {
            old.as_object_mut().unwrap().remove(f);
        }
        let p: ReconstructParams = serde_json::from_value(old).unwrap();
        assert_eq!((p.adaptive_scales, p.c1, p.d_spatial_c1), (1, 28.0, 28.0));
        assert!(p.validate().is_ok());
        // New parameters round-trip with the ladder on.
        let d = ReconstructParams::default();
        let back: ReconstructParams =
            serde_json::from_value(serde_json::to_value(&d).unwrap()).unwrap();
        assert_eq!(back, d);
        assert_eq!(back.adaptive_scales, 3);
    }
}
