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
/// and the grouping of coplanar polygons (PAPER-NOTES.md formulas 2 and 6). The defaults
/// were chosen by measurement: `docs/tuning.md`, "Reconstruction defaults".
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
    /// How the light that arrives straight from the lights enters E: computed at the grid
    /// points (`exact`, the default: Lambert's closed form for polygon lights times a
    /// shadow-ray visibility ratio, shadow-ray samples for other lights), or estimated from
    /// its hits with the rest (`density`, the paper's; see docs/validation/cornell.md).
    /// Parameters stored without it are the paper's (their solutions were made so).
    #[serde(default = "DirectLight::stored_default")]
    pub direct: DirectLight,
    /// With `direct = exact`: shadow rays per light and grid point toward an area light
    /// (a rotated Hammersley set over its area, the visibility ratio of a polygon light;
    /// point and spot lights take one).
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

/// How the glossy defaults were chosen (the study this names): `docs/tuning.md`,
/// "Glossy defaults".
pub const GLOSSY_MEASUREMENTS: &str = "tests/glossy.rs measure_glossy_defaults";

/// How the adaptive-width defaults were chosen (the study this names): `docs/tuning.md`,
/// "Adaptive kernel widths".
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
            direct: DirectLight::Exact,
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
