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
//! | `irradiance.rs` | the splatting estimator and [`reconstruct_irradiance`] |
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
pub use irradiance::{SplitHalf, half_of, reconstruct_irradiance};
pub use kernel::KernelKind;

use crate::pipeline::grid::Grid;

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
