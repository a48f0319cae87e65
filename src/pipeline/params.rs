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
