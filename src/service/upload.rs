//! What a client uploads to create a scene: its files (one MGF or JSON file, or a set of
//! files with includes among them), the quality preset, and the checks on both. The HTTP
//! layer only reads the bytes and the part names; every rule about them is here.

use std::collections::BTreeMap;

use crate::scene::mgf::{self, MemorySource, MgfOptions};
use crate::scene::{Scene, json as scene_json};
use crate::storage::hits::{FNV_OFFSET, fnv1a};

use super::error::{SceneLocation, ServiceError};
use super::solve::SolveParams;

/// Quality presets: how many photons the first solve traces when the client names none.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// 2e5 photons: a first look in seconds.
    Draft,
    /// 1e6 photons.
    Preview,
    /// 1e7 photons.
    Final,
}

impl Preset {
    /// The preset named `name` (`draft`, `preview`, `final`).
    pub fn from_name(name: &str) -> Option<Preset> {
        match name {
            "draft" => Some(Preset::Draft),
            "preview" => Some(Preset::Preview),
            "final" => Some(Preset::Final),
            _ => None,
        }
    }

    /// Photons of the first solve.
    pub fn photons(self) -> u64 {
        match self {
            Preset::Draft => 200_000,
            Preset::Preview => 1_000_000,
            Preset::Final => 10_000_000,
        }
    }
}

/// The format of a single uploaded file, from its content type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneFormat {
    /// MGF (`model/vnd.mgf`, `text/plain`).
    Mgf,
    /// The native JSON format (`application/json`).
    Json,
}

/// One uploaded part: its name (a relative path, or `main`), its file name and bytes.
#[derive(Debug, Clone)]
pub struct UploadPart {
    /// The part's name.
    pub name: String,
    /// The file name the client gave, if any.
    pub file_name: Option<String>,
    /// The content.
    pub bytes: Vec<u8>,
}

/// The uploaded files: path -> bytes, and which one is the main file.
#[derive(Debug, Clone)]
pub struct Upload {
    /// Every file, by its relative path.
    pub files: BTreeMap<String, Vec<u8>>,
    /// The path of the main file.
    pub main: String,
}

/// Checks an uploaded file's path: relative, `/`-separated, no `.` or `..` components, no
/// drive letter or backslash (so MGF includes can only name uploaded files).
fn upload_path(p: &str) -> Result<String, String> {
    let bad = p.is_empty()
        || p.starts_with('/')
        || p.contains('\\')
        || p.contains(':')
        || p.contains('\0')
        || p.len() > 1024
        || p.split('/').any(|c| c.is_empty() || c == "." || c == "..");
    if bad {
        Err(format!(
            "'{p}' is not a relative path inside the upload (no '..', '.', empty, absolute or drive components)"
        ))
    } else {
        Ok(p.to_string())
    }
}

fn main_path(m: &str) -> Result<String, ServiceError> {
    upload_path(m).map_err(|e| ServiceError::bad_request(format!("main='{m}': {e}")))
}

impl Upload {
    /// One file of `format`, at the path `main` (default `scene.mgf` or `scene.json`).
    ///
    /// # Errors
    /// [`ServiceError::BadRequest`] for a main path outside the upload.
    pub fn single(
        format: SceneFormat,
        main: Option<&str>,
        bytes: Vec<u8>,
    ) -> Result<Upload, ServiceError> {
        let main = match main {
            Some(m) => m.to_string(),
            None => match format {
                SceneFormat::Mgf => "scene.mgf".to_string(),
                SceneFormat::Json => "scene.json".to_string(),
            },
        };
        let main = main_path(&main)?;
        Ok(Upload {
            files: BTreeMap::from([(main.clone(), bytes)]),
            main,
        })
    }

    /// A multipart upload: each part named by its relative path; the main file is the part
    /// named `main` (its file name, or `main.mgf`, is its path) or the path `main` names.
    ///
    /// # Errors
    /// [`ServiceError::BadRequest`] for a part outside the upload, a file given twice, or
    /// no way to tell the main file.
    pub fn from_parts(parts: Vec<UploadPart>, main: Option<&str>) -> Result<Upload, ServiceError> {
        let mut files = BTreeMap::new();
        let mut main_part = None;
        for part in parts {
            let path = if part.name == "main" {
                let p = part
                    .file_name
                    .filter(|f| upload_path(f).is_ok())
                    .unwrap_or_else(|| "main.mgf".into());
                main_part = Some(p.clone());
                p
            } else {
                part.name.clone()
            };
            let path = upload_path(&path).map_err(|e| {
                ServiceError::bad_request(format!(
                    "multipart part '{}': its name must be a relative path inside the upload: {e}",
                    part.name
                ))
            })?;
            if files.insert(path.clone(), part.bytes).is_some() {
                return Err(ServiceError::bad_request(format!(
                    "file '{path}' uploaded twice"
                )));
            }
        }
        let main = match (main, main_part) {
            (Some(m), _) => main_path(m)?,
            (None, Some(m)) => m,
            (None, None) if files.len() == 1 => files.keys().next().cloned().unwrap_or_default(),
            (None, None) => {
                return Err(ServiceError::bad_request(
                    "several files uploaded: name the main one with a part named 'main' or ?main=path",
                ));
            }
        };
        if !files.contains_key(&main) {
            return Err(ServiceError::bad_request(format!(
                "the main file '{main}' is not among the uploaded parts"
            )));
        }
        Ok(Upload { files, main })
    }

    /// Whether every file is empty or white space.
    pub fn is_blank(&self) -> bool {
        self.files
            .values()
            .all(|b| b.iter().all(u8::is_ascii_whitespace))
    }

    /// The main file's name without folder and extension: the scene's default name.
    pub fn stem(&self) -> String {
        self.main
            .rsplit('/')
            .next()
            .unwrap_or(&self.main)
            .trim_end_matches(".mgf")
            .trim_end_matches(".json")
            .to_string()
    }

    /// A hash of the uploaded files (by path) and the parameters: two uploads with the same
    /// hash make the same solution.
    pub fn content_hash(&self, params: &SolveParams) -> String {
        let mut h = FNV_OFFSET;
        for (path, bytes) in &self.files {
            h = fnv1a(h, path.as_bytes());
            h = fnv1a(h, &(bytes.len() as u64).to_le_bytes());
            h = fnv1a(h, bytes);
        }
        h = fnv1a(
            h,
            serde_json::to_string(params).unwrap_or_default().as_bytes(),
        );
        format!("fnv1a64:{h:016x}")
    }

    /// Reads the uploaded scene: MGF (includes resolve among the uploaded files only, at
    /// most `max_surfaces` surfaces, stopping once `cancel` is cancelled) or JSON (one
    /// pass over a body the size limit bounds). Returns the scene and its warnings.
    ///
    /// # Errors
    /// [`ServiceError::SceneInvalid`] naming the file and line (or JSON path).
    pub fn read(
        &self,
        max_surfaces: usize,
        cancel: &crate::cancel::CancelToken,
    ) -> Result<(Scene, Vec<String>), ServiceError> {
        let loaded = if self.main.to_ascii_lowercase().ends_with(".json") {
            let bytes = self.files.get(&self.main).map(Vec::as_slice).unwrap_or(&[]);
            scene_json::read_bytes(&self.main, bytes).map_err(|e| {
                let at = match &e {
                    scene_json::JsonError::Syntax {
                        file, line, column, ..
                    } => SceneLocation {
                        file: file.clone(),
                        line: Some(*line as u64),
                        column: Some(*column as u64),
                        path: None,
                    },
                    scene_json::JsonError::Invalid { file, path, .. } => SceneLocation {
                        file: file.clone(),
                        line: None,
                        column: None,
                        path: Some(path.clone()),
                    },
                    scene_json::JsonError::Io { file, .. } => SceneLocation {
                        file: file.clone(),
                        line: None,
                        column: None,
                        path: None,
                    },
                };
                ServiceError::SceneInvalid {
                    message: e.to_string(),
                    at,
                }
            })?
        } else {
            let src = MemorySource(self.files.clone().into_iter().collect());
            let opts = MgfOptions {
                max_surfaces,
                cancel: cancel.clone(),
                ..MgfOptions::default()
            };
            mgf::read_source(&self.main, &src, &opts).map_err(|e| ServiceError::SceneInvalid {
                message: e.to_string(),
                at: SceneLocation {
                    file: e.at.file.clone(),
                    line: Some(u64::from(e.at.line)),
                    column: None,
                    path: None,
                },
            })?
        };
        let warnings = loaded.warnings.iter().map(ToString::to_string).collect();
        Ok((loaded.scene, warnings))
    }
}

/// An opaque scene id: unique per process and time, not guessable from the scene alone.
pub fn new_id(content_hash: &str) -> String {
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let mut h = fnv1a(FNV_OFFSET, &t.to_le_bytes());
    h = fnv1a(h, &n.to_le_bytes());
    h = fnv1a(h, &std::process::id().to_le_bytes());
    h = fnv1a(h, content_hash.as_bytes());
    format!("s{h:016x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upload_paths_stay_inside_the_upload() {
        for bad in [
            "",
            "/etc/passwd",
            "../x.mgf",
            "a/../b",
            "a//b",
            "./a",
            "c:x",
            "a\\b",
        ] {
            assert!(upload_path(bad).is_err(), "{bad:?}");
        }
        assert_eq!(upload_path("rooms/a.mgf").as_deref(), Ok("rooms/a.mgf"));
    }

    #[test]
    fn the_main_part_is_found_by_name_or_alone() {
        let part = |name: &str| UploadPart {
            name: name.into(),
            file_name: None,
            bytes: b"# x\n".to_vec(),
        };
        let u = Upload::from_parts(vec![part("main"), part("inc.mgf")], None).unwrap();
        assert_eq!(u.main, "main.mgf");
        let u = Upload::from_parts(vec![part("only.mgf")], None).unwrap();
        assert_eq!(u.main, "only.mgf");
        assert!(Upload::from_parts(vec![part("a.mgf"), part("b.mgf")], None).is_err());
        assert!(Upload::from_parts(vec![part("a.mgf")], Some("b.mgf")).is_err());
    }
}
