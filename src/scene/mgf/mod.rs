//! MGF reader (Greg Ward's Materials and Geometry Format; `../shared/MGF-NOTES.md`).
//!
//! Reads an MGF file and everything it includes into a validated [`Scene`](super::Scene):
//! every geometric entity becomes a [`Surface`](super::Surface) in world coordinates
//! (metres, after all transforms), with a snapshot of the material current when it was read;
//! identical snapshots share one [`Material`](super::Material).
//!
//! | file | what |
//! |---|---|
//! | `lexer` | bytes to logical lines with line numbers (continuations, CR/LF/CRLF) |
//! | `include` | include paths: resolution, normalisation, diagnostic names |
//! | `context` | vertex, colour and material contexts (named and unnamed) |
//! | `reader` | the reading loop: files, `xf` blocks and arrays, `i`, `o`, dispatch |
//! | `entities` | colour, material and vertex entities |
//! | `primitives` | geometry entities (`f`, `fh`, `sph`, `cyl`, `cone`, `ring`, `torus`, `prism`) |
//! | [`transform`] | `xf` argument lists, arrays, the affine maps |
//!
//! # Include roots
//! Every include path is relative to the folder of the file that contains the `i` line and
//! is normalised (`.`, `..`, repeated `/`) against the root of the [`FileSource`]; absolute
//! paths, drive letters, backslashes and paths that climb above the root are errors.
//! [`read_source`] takes the root from its source: a [`MemorySource`] is rooted at the
//! uploaded set (an include must name another uploaded file), an [`FsSource`] at its folder.
//! [`read_file`] roots its [`FsSource`] at the **parent of the main file's folder**, so a scene
//! folder may reach one sibling folder (`i ../Materials/dupont.mgf`, as the RenderPark hospital
//! does) and nothing above it.
//!
//! # Diagnostics
//! Errors ([`MgfError`]) and warnings ([`Loaded::warnings`]) name the file relative to the
//! main file's folder as an include would write it (`hosp.mgf`, `../Materials/dupont.mgf`)
//! and the 1-based line; line 0 means the whole file.

mod context;
mod entities;
mod include;
mod lexer;
mod parse;
mod primitives;
mod reader;
pub mod transform;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::{Diagnostic, Loaded};

pub use lexer::MAX_LINE_BYTES;
pub use primitives::MAX_COORDINATE;

/// Largest file [`FsSource`] reads, in bytes (the lexer addresses files with 32-bit offsets).
pub const MAX_FILE_BYTES: u64 = u32::MAX as u64;

/// Reader options.
#[derive(Debug, Clone)]
pub struct MgfOptions {
    /// Largest number of surfaces a scene may expand to (arrays and includes multiply).
    pub max_surfaces: usize,
    /// Largest include depth.
    pub max_include_depth: usize,
    /// Checked every [`CANCEL_CHECK_LINES`] executed lines: a cancelled read (a client
    /// gone, a shutdown) stops with an error instead of running to its budget.
    pub cancel: crate::cancel::CancelToken,
}

/// Executed entity lines and array instances between two looks at [`MgfOptions::cancel`]
/// (well under a millisecond of reading).
pub const CANCEL_CHECK_LINES: u64 = 4096;

impl Default for MgfOptions {
    fn default() -> Self {
        MgfOptions {
            max_surfaces: 5_000_000,
            max_include_depth: 64,
            cancel: crate::cancel::CancelToken::never(),
        }
    }
}

/// A fatal MGF error: where it happened and what.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{at}")]
pub struct MgfError {
    /// File, line and message.
    pub at: Diagnostic,
}

impl MgfError {
    /// An error at `file:line`.
    pub(crate) fn new(file: &str, line: u32, message: impl Into<String>) -> MgfError {
        MgfError {
            at: Diagnostic {
                file: file.to_string(),
                line,
                message: message.into(),
            },
        }
    }
}

/// Where the reader gets file contents from: the file system below a root folder, or an
/// in-memory set of uploaded files (HTTP multipart).
pub trait FileSource {
    /// Reads the file at `path` (relative, `/`-separated, already normalised).
    ///
    /// # Errors
    /// A human-readable reason (not found, unreadable).
    fn read(&self, path: &str) -> Result<Vec<u8>, String>;
}

/// Files below a root folder of the file system.
///
/// Paths are relative to `root`; [`FileSource::read`] refuses paths that are not normalised
/// and relative (absolute, drive letter, backslash, `.` or `..` components; the reader never
/// produces them) and files larger than [`MAX_FILE_BYTES`]. Symbolic links are followed as
/// the operating system does.
#[derive(Debug, Clone)]
pub struct FsSource {
    /// The root folder.
    pub root: PathBuf,
}

impl FsSource {
    /// A source rooted at `root`.
    pub fn new(root: impl Into<PathBuf>) -> FsSource {
        FsSource { root: root.into() }
    }
}

impl FileSource for FsSource {
    fn read(&self, path: &str) -> Result<Vec<u8>, String> {
        if include::normalise_main(path).as_deref() != Ok(path) {
            return Err(format!("'{path}' is not a normalised relative path"));
        }
        let full = self.root.join(path);
        let io = |e: std::io::Error| match e.kind() {
            std::io::ErrorKind::NotFound => "file not found".to_string(),
            _ => e.to_string(),
        };
        let meta = std::fs::metadata(&full).map_err(io)?;
        if meta.is_dir() {
            return Err(format!("'{path}' is a folder"));
        }
        if meta.len() > MAX_FILE_BYTES {
            return Err(format!(
                "file too large ({} bytes; at most {MAX_FILE_BYTES})",
                meta.len()
            ));
        }
        std::fs::read(&full).map_err(io)
    }
}

/// An in-memory set of files (for example an HTTP multipart upload), keyed by normalised
/// relative paths such as `hosp.mgf` or `Materials/dupont.mgf`.
#[derive(Debug, Clone, Default)]
pub struct MemorySource(pub HashMap<String, Vec<u8>>);

impl MemorySource {
    /// An empty set.
    pub fn new() -> MemorySource {
        MemorySource::default()
    }

    /// Adds (or replaces) the file at `path`; returns `self` for chaining.
    pub fn with(mut self, path: &str, contents: impl Into<Vec<u8>>) -> MemorySource {
        self.0.insert(path.to_string(), contents.into());
        self
    }
}

impl FileSource for MemorySource {
    fn read(&self, path: &str) -> Result<Vec<u8>, String> {
        self.0
            .get(path)
            .cloned()
            .ok_or_else(|| "not among the uploaded files".to_string())
    }
}

/// Reads the MGF file `main` (a relative path inside `source`) and everything it includes.
///
/// # Errors
/// [`MgfError`] naming the file (relative to `main`'s folder) and line of the first fatal
/// problem: unreadable or non-text file, syntax or argument error, undefined name,
/// unbalanced `xf`/`o`, include cycle, path outside the source, or a scene beyond the limits
/// of `opts`.
pub fn read_source(
    main: &str,
    source: &dyn FileSource,
    opts: &MgfOptions,
) -> Result<Loaded, MgfError> {
    reader::read(main, source, opts)
}

/// Reads an MGF file and everything it includes from the file system.
///
/// The source is rooted at the parent of the file's folder (see the module documentation),
/// so includes may reach sibling folders of the scene folder but nothing above.
///
/// # Errors
/// [`MgfError`] naming the file and line of the first fatal problem (see [`read_source`]);
/// a main file that cannot be found is reported with line 0.
pub fn read_file(path: &Path, opts: &MgfOptions) -> Result<Loaded, MgfError> {
    let shown = path.display().to_string();
    let full = std::fs::canonicalize(path)
        .map_err(|e| MgfError::new(&shown, 0, format!("cannot open: {e}")))?;
    let name = full
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| MgfError::new(&shown, 0, "file name is not valid UTF-8"))?
        .to_string();
    let folder = full.parent().unwrap_or(Path::new("/"));
    let (root, main) = match (folder.parent(), folder.file_name().and_then(|n| n.to_str())) {
        (Some(parent), Some(dir)) => (parent.to_path_buf(), format!("{dir}/{name}")),
        _ => (folder.to_path_buf(), name),
    };
    read_source(&main, &FsSource::new(root), opts)
}
