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
    /// Default 512: a closed box of albedo 0.99 reaches it with probability 0.99^512 = 0.6%.
    pub max_bounces: u32,
    /// Cap on pass-throughs (backs of one-sided surfaces) of one photon, against loops in
    /// coincident geometry. Default 64.
    pub max_pass_through: u32,
    /// Segments per full circle when curved primitives are triangulated (default
    /// [`DEFAULT_SEGMENTS`]).
    pub segments: u32,
    /// Photons per work unit (the unit of parallel work and of determinism). Default 4096.
    pub unit_photons: u64,
    /// Work units traced together before their hits are written (bounds memory: about
    /// `wave_units * unit_photons * hits per photon * 20` bytes). Default 32.
    pub wave_units: usize,
}

impl Default for TraceParams {
    fn default() -> Self {
        TraceParams {
            seed: 1,
            max_bounces: 512,
            max_pass_through: 64,
            segments: DEFAULT_SEGMENTS,
            unit_photons: 4096,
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReconstructParams {
    /// C1 of formula 6: kernel width `h = C1 sqrt(A / n)` on a surface (or coplanar group)
    /// of area A with n hits on the side reconstructed. The kernel then holds about
    /// `pi C1^2` hits and the interior relative noise is about `sqrt(R(k)) / C1`
    /// (0.65 / C1 for Epanechnikov). Default: see [`ReconstructParams::default`].
    pub c1: f64,
    /// C2 of formula 6: grid spacing `d = C2 sqrt(A / n)`. Applied as `d = h C2 / C1`, so
    /// that the grid resolves the kernel by the same ratio when h is capped. Default C1/2,
    /// the paper's upper end (C2 = C1/5..C1/2): d = h/2 keeps bilinear interpolation error
    /// of the kernel-smoothed E below a tenth of its noise.
    pub c2: f64,
    /// The kernel k (default Epanechnikov, the paper's).
    pub kernel: crate::pipeline::reconstruct::kernel::KernelKind,
    /// How kernels cut by the surface's border are corrected (default local linear).
    pub border: crate::pipeline::reconstruct::border::BorderCorrection,
    /// Local linear border correction: largest variance of a border estimate, as a multiple
    /// of the renormalised estimate's there; the linear weight is shrunk toward
    /// renormalisation beyond it (infinite: pure local linear; 1: pure renormalisation).
    /// Default: see [`ReconstructParams::default`].
    pub border_variance_cap: f64,
    /// Cap on h as a fraction of the surface's size: for polygons the inradius-like width
    /// `2 A / perimeter` (the inradius of any polygon with an incircle: half the side of a
    /// square), for curved surfaces the smaller of the radius and the non-periodic extent.
    /// Default 0.5: a kernel never spans more than the surface's width, so a small surface
    /// with few hits keeps at least a 2-kernel-wide variation.
    pub max_h_fraction: f64,
    /// Fewest hits on the side for a grid; below it [`crate::pipeline::reconstruct`]
    /// returns no grid and a note. Default 100: the mean irradiance of 100 hits is already
    /// 10% noisy, so any spatial variation would be noise.
    pub min_hits: usize,
    /// Most grid points per surface; a finer grid is coarsened (d grows, and h with it so
    /// that h >= 2 d). Default 262144 (512 x 512, 2.4 MB of accumulators per row band).
    pub max_grid_points: usize,
    /// Fewest grid points per side (default 3: a grid has a centre line).
    pub min_grid_points: usize,
    /// Quadrature samples per kernel radius for the kernel moments of border grid points
    /// (default 16: a straight edge's kernel mass is then exact to 0.1%).
    pub quadrature: u32,
    /// Coplanar grouping: largest angle between two polygons' normals, radians (default
    /// 1e-6).
    pub group_angle_tol: f64,
    /// Coplanar grouping: largest distance between planes, and the tolerance of shared
    /// edges and overlaps, as a fraction of the scene's bounding-box diagonal (default 1e-6).
    pub group_distance_tol: f64,
}

impl Default for ReconstructParams {
    /// Defaults (measured: see the fields and `tests/reconstruct.rs`).
    fn default() -> Self {
        ReconstructParams {
            c1: 20.0,
            c2: 10.0,
            kernel: crate::pipeline::reconstruct::kernel::KernelKind::Epanechnikov,
            border: crate::pipeline::reconstruct::border::BorderCorrection::LocalLinear,
            border_variance_cap: 2.0,
            max_h_fraction: 0.5,
            min_hits: 100,
            max_grid_points: 1 << 18,
            min_grid_points: 3,
            quadrature: 16,
            group_angle_tol: 1e-6,
            group_distance_tol: 1e-6,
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
        if !(self.border_variance_cap >= 1.0) {
            return Err("border_variance_cap must be >= 1 (infinity allowed)".into());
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
        if self.quadrature < 2 {
            return Err("quadrature must be at least 2".into());
        }
        Ok(())
    }
}
