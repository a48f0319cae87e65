//! Export of a loaded solution version as GLB ([`crate::pipeline::export`]): the relit
//! scene (emitters at their relighting factors) and the version's facts in the asset's
//! `extras`. The command line calls [`export_loaded`]; the service's
//! [`crate::service::Service::export_glb`] calls it under a render slot.

use crate::pipeline::export::{Export, ExportError, ExportOptions, export_glb};
use crate::service::render::LoadedVersion;

/// Exports the loaded version `l` with display scale `exposure`.
///
/// # Errors
/// [`ExportError`] for a bad exposure or a scene too large for one GLB.
pub fn export_loaded(l: &LoadedVersion, exposure: f64) -> Result<Export, ExportError> {
    let mut opts = ExportOptions {
        exposure,
        ..ExportOptions::default()
    };
    opts.extras.insert("version".into(), l.version.into());
    let photons: u64 = l.solution.manifest.emitted.iter().sum();
    opts.extras.insert("photons".into(), photons.into());
    export_glb(&l.scene, &l.solution, &opts)
}

/// A GLB export of a scene's version, as the service answers it.
#[derive(Debug, Clone)]
pub struct ExportedGlb {
    /// The version exported.
    pub version: u64,
    /// The GLB file.
    pub glb: Vec<u8>,
}
