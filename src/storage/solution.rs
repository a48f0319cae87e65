//! A stored solution: a folder with the scene, its hit store, one function file per
//! (chart group, side) and a manifest that says which files make the current version.
//!
//! ```text
//! DIR/scene.json        the scene, native JSON (so a solution renders without its source)
//! DIR/solution.json     the manifest (this file's `SolutionManifest`), replaced atomically
//! DIR/hits/             the hit store (storage::hits)
//! DIR/meshes/*.mesh     function files, named by group, side and the version that wrote them
//! ```
//!
//! Publishing a version writes the new function files (each atomically, under names no
//! earlier version used), then replaces the manifest atomically, then deletes files no longer
//! referenced. A crash at any point leaves the previous version complete and servable.

use std::collections::HashSet;
use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::StorageError;
use super::atomic::write_atomic;
use super::error::io_error as io;

/// Current manifest format version.
pub const MANIFEST_VERSION: u32 = 1;
const MANIFEST: &str = "solution.json";

/// Bytes of every file under `dir`, recursively (0 for a folder that is gone); links are
/// not followed.
pub fn folder_bytes(dir: &Path) -> u64 {
    let Ok(entries) = fs::read_dir(dir) else {
        return 0;
    };
    entries
        .flatten()
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => folder_bytes(&e.path()),
            Ok(t) if t.is_file() => e.metadata().map_or(0, |m| m.len()),
            _ => 0,
        })
        .sum()
}

/// One side of one chart group in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SideEntry {
    /// Function file name under `meshes/`; `None` when there were too few hits for a grid
    /// (then `mean` stands for the whole side).
    pub file: Option<String>,
    /// Mean value over the side (same units as the file's values), the stand-in without a
    /// grid.
    pub mean: [f64; 3],
    /// Why there is no grid, or what reconstruction adjusted.
    pub note: Option<String>,
    /// Hits the grid was reconstructed from.
    pub hits: u64,
    /// Kernel width h, metres.
    pub h: f64,
    /// Grid spacing d, metres.
    pub d: f64,
    /// Dense grid points.
    pub grid_points: u64,
    /// Mesh vertices.
    pub vertices: u64,
    /// Mesh triangles.
    pub triangles: u64,
    /// Largest and RMS meshing error, relative to the grid's maximum.
    pub max_error: f64,
    /// RMS meshing error, relative to the grid's maximum.
    pub rms_error: f64,
    /// When `Some(i)`, every hit came from light i and the file stores the light-independent
    /// density S = sum rho k / h^2 (per photon emitted): E = Phi_i / m_i * S at lookup, so
    /// more photons elsewhere never require recomputing it. `None`: the file stores E for
    /// the emitted counts `emitted_at`.
    pub light: Option<u32>,
    /// Photons emitted per light when the file was computed.
    pub emitted_at: Vec<u64>,
    /// Split-half relative standard error of E on this side
    /// ([`crate::pipeline::error_estimate`]); `None` when not estimated.
    #[serde(default)]
    pub rel_std_error: Option<f64>,
    /// Bytes of the E function file (0 without one). Absent in older manifests.
    #[serde(default)]
    pub bytes: u64,
    /// The side's directional irradiance D (glossy sides only). Absent in older manifests
    /// and on sides without a glossy part.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub directional: Option<DirectionalEntry>,
}

/// The directional irradiance D = L_i / E of one glossy side (formulas 3, 4, 7): one file
/// holding a meshed 2D function per non-empty hemisphere cell
/// ([`crate::pipeline::reconstruct::directional::encode_slices`]). D is a ratio, so it
/// does not depend on the photon counts: a side kept after a refinement keeps its D.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DirectionalEntry {
    /// The slice file under `meshes/`.
    pub file: String,
    /// Rings of the hemisphere grid.
    pub n_theta: u32,
    /// Sectors of the hemisphere grid.
    pub n_phi: u32,
    /// Directional kernel width h' (chord on the unit hemisphere).
    pub h_dir: f64,
    /// Hemisphere spacing aimed at, radians.
    pub d_dir: f64,
    /// Slices stored.
    pub slices: u64,
    /// Slices left out: no energy arrives from their direction.
    pub empty_slices: u64,
    /// Dense grid points of all stored slices.
    pub grid_points: u64,
    /// Mesh vertices of all stored slices.
    pub vertices: u64,
    /// Mesh triangles of all stored slices.
    pub triangles: u64,
    /// Bytes of the slice file.
    pub bytes: u64,
    /// The side's glossy table, built from these slices (absent in older manifests, and
    /// where no table was built): the renderer looks the glossy part up there.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub table: Option<GlossyTableEntry>,
}

/// The glossy table of one side ([`crate::pipeline::glossy_table`]): formula 5 precomputed
/// over D's lattice and a grid of outgoing directions, one file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GlossyTableEntry {
    /// The table file under `meshes/`.
    pub file: String,
    /// Outgoing directions (the grid's two sizes).
    pub directions: [u32; 2],
    /// Spatial lattice points.
    pub points: u64,
    /// Bytes of the file.
    pub bytes: u64,
}

/// One chart group: its member surfaces and, per side, the stored grid (if any).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupEntry {
    /// Member surface indices.
    pub surfaces: Vec<u32>,
    /// Front side, `None` when it has no grid (no hits, or not needed).
    pub front: Option<SideEntry>,
    /// Back side.
    pub back: Option<SideEntry>,
}

/// The manifest of a solution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolutionManifest {
    /// Format version.
    pub format: u32,
    /// Solution version: 0 before the first complete solution, +1 per publication.
    pub version: u64,
    /// Photons emitted per light in this version.
    pub emitted: Vec<u64>,
    /// Chart groups in a fixed order.
    pub groups: Vec<GroupEntry>,
    /// Committed hit records per surface when this version was computed: a later run
    /// recomputes every surface whose count differs (also after a batch that was committed
    /// to the hit store but never published, e.g. a crash between the two).
    #[serde(default)]
    pub surface_hits: Vec<u64>,
    /// Per light: the factor its power is scaled by (relighting without re-tracing: the
    /// hits keep the light's number, so a new power needs only reconstruction). Empty means
    /// 1 for every light.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub light_scale: Vec<f64>,
    /// Parameters used (opaque JSON; the service checks them).
    pub params: serde_json::Value,
    /// Statistics of the run that published this version (opaque JSON).
    pub stats: serde_json::Value,
}

/// A solution folder.
pub struct SolutionStore {
    dir: PathBuf,
}

impl SolutionStore {
    /// Opens (creating) the folder `dir`.
    ///
    /// # Errors
    /// I/O errors creating it.
    pub fn open(dir: &Path) -> Result<SolutionStore, StorageError> {
        fs::create_dir_all(dir.join("meshes")).map_err(io(dir))?;
        Ok(SolutionStore {
            dir: dir.to_path_buf(),
        })
    }

    /// Opens the folder `dir` to read it, creating nothing (a reader racing a deletion
    /// must not bring an empty folder back).
    ///
    /// # Errors
    /// I/O errors, [`std::io::ErrorKind::NotFound`] among them, when it is not a folder.
    pub fn open_existing(dir: &Path) -> Result<SolutionStore, StorageError> {
        let meta = fs::metadata(dir).map_err(io(dir))?;
        if !meta.is_dir() {
            return Err(StorageError::Corrupt {
                path: dir.display().to_string(),
                message: "not a folder".into(),
            });
        }
        Ok(SolutionStore {
            dir: dir.to_path_buf(),
        })
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The hit store's folder.
    pub fn hits_dir(&self) -> PathBuf {
        self.dir.join("hits")
    }

    /// The stored scene JSON, if any.
    ///
    /// # Errors
    /// I/O errors other than absence.
    pub fn read_scene(&self) -> Result<Option<Vec<u8>>, StorageError> {
        let p = self.dir.join("scene.json");
        match fs::read(&p) {
            Ok(b) => Ok(Some(b)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(io(&p)(e)),
        }
    }

    /// Stores the scene JSON (atomically).
    ///
    /// # Errors
    /// I/O errors.
    pub fn write_scene(&self, json: &[u8]) -> Result<(), StorageError> {
        let p = self.dir.join("scene.json");
        write_atomic(&p, json).map_err(io(&p))
    }

    /// The current manifest, or `None` before the first publication.
    ///
    /// # Errors
    /// I/O errors; [`StorageError::Corrupt`] for an unreadable manifest.
    pub fn manifest(&self) -> Result<Option<SolutionManifest>, StorageError> {
        let p = self.dir.join(MANIFEST);
        let bytes = match fs::read(&p) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(io(&p)(e)),
        };
        let m: SolutionManifest =
            serde_json::from_slice(&bytes).map_err(|e| StorageError::Corrupt {
                path: p.display().to_string(),
                message: format!("unreadable manifest: {e}"),
            })?;
        if m.format != MANIFEST_VERSION {
            return Err(StorageError::Corrupt {
                path: p.display().to_string(),
                message: format!(
                    "manifest format {} (this build reads {MANIFEST_VERSION})",
                    m.format
                ),
            });
        }
        Ok(Some(m))
    }

    /// Writes one function file (atomically) under `meshes/`.
    ///
    /// # Errors
    /// I/O errors.
    pub fn write_mesh(&self, file: &str, bytes: &[u8]) -> Result<(), StorageError> {
        let p = self.dir.join("meshes").join(file);
        write_atomic(&p, bytes).map_err(io(&p))
    }

    /// Reads one function file.
    ///
    /// # Errors
    /// I/O errors.
    pub fn read_mesh(&self, file: &str) -> Result<Vec<u8>, StorageError> {
        let p = self.dir.join("meshes").join(file);
        fs::read(&p).map_err(io(&p))
    }

    /// Publishes `manifest` (its function files must be written already), then deletes the
    /// function files it no longer references.
    ///
    /// # Errors
    /// I/O errors; the previous version stays current when the manifest write fails.
    pub fn publish(&self, manifest: &SolutionManifest) -> Result<(), StorageError> {
        let p = self.dir.join(MANIFEST);
        let bytes = serde_json::to_vec_pretty(manifest).map_err(|e| StorageError::Corrupt {
            path: p.display().to_string(),
            message: e.to_string(),
        })?;
        write_atomic(&p, &bytes).map_err(io(&p))?;
        let keep: HashSet<&str> = manifest
            .groups
            .iter()
            .flat_map(|g| [&g.front, &g.back])
            .flatten()
            .flat_map(|s| {
                [
                    s.file.as_deref(),
                    s.directional.as_ref().map(|d| d.file.as_str()),
                    s.directional
                        .as_ref()
                        .and_then(|d| d.table.as_ref())
                        .map(|t| t.file.as_str()),
                ]
            })
            .flatten()
            .collect();
        if let Ok(entries) = fs::read_dir(self.dir.join("meshes")) {
            for e in entries.flatten() {
                let name = e.file_name();
                let name = name.to_string_lossy();
                if name.ends_with(".mesh") && !keep.contains(name.as_ref()) {
                    let _ = fs::remove_file(e.path());
                }
            }
        }
        Ok(())
    }

    /// Bytes of the stored solution: function files plus the manifest (hits excluded).
    pub fn solution_bytes(&self) -> u64 {
        let mut total = fs::metadata(self.dir.join(MANIFEST)).map_or(0, |m| m.len());
        if let Ok(entries) = fs::read_dir(self.dir.join("meshes")) {
            for e in entries.flatten() {
                total += e.metadata().map_or(0, |m| m.len());
            }
        }
        total
    }
}
