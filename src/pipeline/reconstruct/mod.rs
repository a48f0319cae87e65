//! Reconstruction (paper §2.2; PAPER-NOTES.md formulas 2 and 6): from the hits of one
//! surface, or of a group of coplanar polygons, a dense grid of irradiance E(u,v).
//!
//! | file | algorithm |
//! |---|---|
//! | `kernel.rs` | the 2D kernels (Epanechnikov, biweight), unit volume |
//! | `bandwidth.rs` | kernel width h and grid spacing d from formula 6, with the caps |
//! | `domain.rs` | the chart domain: rectangle, periods, metric, the region on the surface |
//! | `border.rs` | border correction (the paper's, renormalisation, local linear) and extrapolation off the surface |
//! | `adaptive.rs` | adaptive kernel width: wider kernels where formula 6's h is too noisy, refused across features |
//! | `irradiance.rs` | the splatting estimator at one kernel width (formula 6's), which `adaptive.rs` combines |
//! | `direct.rs` | exact direct light: the irradiance from the lights with shadow rays at grid points |
//! | `directional.rs` | the hemisphere grid and the directional irradiance D = L_i / E of glossy sides (formulas 3, 4, 7) |
//! | `groups.rs` | grouping adjacent coplanar polygons into one chart ([`chart_groups`], [`reconstruct_group`]) |
//!
//! Parameters are in [`crate::pipeline::params::ReconstructParams`]; their defaults were
//! measured with the closed-form scenes of `tests/reconstruct.rs`.

mod adaptive;
pub mod bandwidth;
pub mod border;
pub mod direct;
pub mod directional;
mod domain;
pub mod groups;
pub mod irradiance;
pub mod kernel;

use glam::DVec3;

pub use adaptive::AdaptiveSummary;
pub(crate) use adaptive::MAX_SCALES;
pub use border::BorderCorrection;
pub use groups::{ChartGroup, chart_groups, reconstruct_group};
pub use irradiance::{SplitHalf, half_of};
pub use kernel::KernelKind;

use crate::cancel::CancelToken;
use crate::pipeline::grid::Grid;
use crate::pipeline::params::ReconstructParams;
use crate::pipeline::trace::hit::Hit;
use crate::scene::surface::Shape;
use domain::Domain;
use irradiance::{Sample, side_samples};

/// The result of reconstructing one side of one surface (or group).
#[derive(Debug, Clone, PartialEq)]
pub struct Reconstruction {
    /// The irradiance grid, W/m^2 per channel; `None` when there were too few hits or the
    /// chart cannot hold a grid (then `note` says why).
    pub grid: Option<Grid>,
    /// Hits of the requested side that entered the estimate.
    pub hits_used: usize,
    /// Kernel width used, metres on the surface (0 without a grid).
    pub h: f64,
    /// Grid spacing aimed at, metres of chart (0 without a grid).
    pub d: f64,
    /// Total power of the hits used over the area, W/m^2 per channel: the mean irradiance,
    /// defined with or without a grid (0 without hits).
    pub mean_irradiance: DVec3,
    /// Why there is no grid, or what was adjusted (h capped, grid coarsened, hits dropped).
    pub note: Option<String>,
    /// What the adaptive kernel width did (`None`: formula 6's h alone).
    pub adaptive: Option<AdaptiveSummary>,
    /// The split-half estimate of the grid's noise, made in the same pass (`None` without a
    /// grid, or with a half without hits).
    pub split_half: Option<SplitHalf>,
}

impl Reconstruction {
    /// Appends a sentence to the note.
    pub(crate) fn add_note(&mut self, s: String) {
        self.note = Some(match self.note.take() {
            Some(n) => format!("{n}; {s}"),
            None => s,
        });
    }
}

/// Reconstructs the irradiance E (W/m^2 per channel) on one side of a surface from its hits
/// (formula 2 with the kernel width and grid of formula 6, border-corrected as
/// [`ReconstructParams::border`] says).
///
/// `front` selects the hits with `dir.z > 0` (else those with `dir.z <= 0`): a two-sided
/// surface has one E per side, and photons of one side never reach the other's grid.
/// `power_per_photon[i]` is `Phi_i / m_i` of light i (W per channel per emitted photon).
///
/// Never fails and never produces NaN: with fewer than [`ReconstructParams::min_hits`]
/// hits, or a chart that cannot hold a grid, `grid` is `None` and `note` says why.
pub fn reconstruct_irradiance(
    shape: &Shape,
    hits: &[Hit],
    front: bool,
    power_per_photon: &[DVec3],
    params: &ReconstructParams,
) -> Reconstruction {
    let mut samples = Vec::new();
    let dropped = side_samples(hits, front, false, power_per_photon, |uv| uv, &mut samples);
    let domain = Domain::of_shape(shape);
    let mut r = reconstruct_domain(&domain, &samples, params, &CancelToken::never());
    if dropped > 0 {
        r.add_note(format!(
            "{dropped} hits dropped (light index without power, or non-finite values)"
        ));
    }
    r
}

/// The estimator over a prepared domain: one kernel width (formula 6's), or several
/// combined point by point where [`ReconstructParams::adaptive_scales`] asks
/// ([`adaptive`]). Once `cancel` is cancelled the estimate stops early and its
/// result is meaningless: the caller checks the token (sticky) and discards it.
pub(crate) fn reconstruct_domain(
    domain: &Domain,
    samples: &[Sample],
    params: &ReconstructParams,
    cancel: &CancelToken,
) -> Reconstruction {
    adaptive::reconstruct_adaptive(domain, samples, params, cancel)
}
