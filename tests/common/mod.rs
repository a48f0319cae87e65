//! Helpers the integration tests share: paths relative to the crate, the shared scenes and
//! references (`../shared` beside the crate, or the folder `PHOTONSTORE_SHARED` names),
//! scene loading, temporary folders, the Cornell box camera, and a real server process
//! ([`server`]).
//!
//! A test that needs the shared folder asks [`shared`] for its file and returns early on
//! `None`; the skip is written straight to the terminal (past the test harness's capture),
//! so that a run without the shared folder says loudly what it did not check.

#![allow(
    dead_code,
    reason = "each test binary uses its own subset of the shared helpers"
)]

pub mod server;

use std::io::Write;
use std::path::{Path, PathBuf};

use glam::DVec3;
use photonstore::scene::{Camera, Scene};

/// The crate's root folder.
pub fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A path relative to the crate's root.
pub fn crate_path(rel: &str) -> PathBuf {
    root().join(rel)
}

/// The shared folder: `$PHOTONSTORE_SHARED`, else `../shared` beside the crate.
pub fn shared_root() -> PathBuf {
    match std::env::var_os("PHOTONSTORE_SHARED") {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => root().join("../shared"),
    }
}

/// Says on the terminal, past the harness's capture, that a check was skipped and why.
pub fn skip(why: &str) {
    let _ = writeln!(
        std::io::stderr(),
        "SKIPPED: {why} (set PHOTONSTORE_SHARED to the shared folder to run it)"
    );
}

/// `rel` under the shared folder, or `None` with a loud skip when it is absent.
pub fn shared(rel: &str) -> Option<PathBuf> {
    let p = shared_root().join(rel);
    if p.exists() {
        Some(p)
    } else {
        skip(&format!("{} is absent", p.display()));
        None
    }
}

/// Loads a scene given relative to the crate's root.
pub fn load(rel: &str) -> Scene {
    load_path(&crate_path(rel))
}

/// Loads a scene file, panicking with its path and the reader's message.
pub fn load_path(path: &Path) -> Scene {
    photonstore::scene::load_path(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .scene
}

/// Loads a scene under the shared folder; `None` with a loud skip when it is absent.
pub fn load_shared(rel: &str) -> Option<Scene> {
    shared(rel).map(|p| load_path(&p))
}

/// A temporary folder, empty when made and removed when dropped.
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// A fresh folder named after `tag` and this process (not created: solves create it).
    pub fn new(tag: &str) -> TempDir {
        let p = std::env::temp_dir().join(format!("photonstore-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        TempDir(p)
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl std::ops::Deref for TempDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A fresh temporary folder path named after `tag` (removed now, not on drop).
pub fn temp_path(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("photonstore-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// The Cornell box camera of `../shared/refs/cornell_cam1` (eye (278, 273, -800), looking
/// along +z, 39.3 degrees vertical), at `width` x `height`.
pub fn cornell_camera(width: u32, height: u32) -> Camera {
    Camera {
        eye: DVec3::new(278.0, 273.0, -800.0),
        look: DVec3::new(278.0, 273.0, 0.0),
        up: DVec3::Y,
        fov_deg: 39.307_648_116_106_62,
        width,
        height,
    }
}
