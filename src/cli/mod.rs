//! The command line's subcommands: one clap `Args` struct and one `run` function each, so
//! that `main.rs` only lists them and dispatches. The shared parts live here: the camera
//! arguments (every vector accepts negative numbers: `--eye -1,2,3`), image output and
//! progress on standard error.

pub mod export;
pub mod progress;
pub mod reference;
pub mod scene;
pub mod serve;
pub mod solve;

use std::path::{Path, PathBuf};

use anyhow::Context;
use glam::DVec3;

use crate::scene::Camera;
use crate::service::render::{Encoding, ExrCompression, Image};
use crate::service::solve::SolveStats;

/// Parses `x,y,z` (three finite numbers, any sign).
///
/// # Errors
/// A message naming the text.
pub fn parse_vec3(s: &str) -> Result<DVec3, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>().map_err(|e| format!("'{t}': {e}")))
        .collect::<Result<_, _>>()?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(DVec3::new(*x, *y, *z)),
        _ => Err(format!("'{s}': expected three finite numbers x,y,z")),
    }
}

/// A pinhole camera on the command line, shared by every subcommand that renders. Vectors
/// may start with a minus sign (`--eye -1,2,3`).
#[derive(Debug, Clone, clap::Args)]
pub struct CameraArgs {
    /// Eye position x,y,z (metres).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    pub eye: DVec3,
    /// Point looked at x,y,z.
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    pub look: DVec3,
    /// Up direction x,y,z.
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true, default_value = "0,1,0")]
    pub up: DVec3,
    /// Vertical field of view, degrees.
    #[arg(long, default_value_t = 40.0)]
    pub fov: f64,
    /// Image width, pixels (default 512 for `render`, 256 for the studies).
    #[arg(long)]
    pub width: Option<u32>,
    /// Image height, pixels (default as the width's).
    #[arg(long)]
    pub height: Option<u32>,
}

impl CameraArgs {
    /// The camera, `default_size` pixels on a side where width or height are not given.
    pub fn camera(&self, default_size: u32) -> Camera {
        Camera {
            eye: self.eye,
            look: self.look,
            up: self.up,
            fov_deg: self.fov,
            width: self.width.unwrap_or(default_size),
            height: self.height.unwrap_or(default_size),
        }
    }
}

/// Parses `random` or `halton`.
///
/// # Errors
/// A message naming the text.
pub fn parse_emission(s: &str) -> Result<crate::pipeline::params::EmissionSampling, String> {
    use crate::pipeline::params::EmissionSampling;
    match s {
        "random" => Ok(EmissionSampling::Random),
        "halton" => Ok(EmissionSampling::Halton),
        _ => Err(format!("'{s}': expected random or halton")),
    }
}

/// Parses an EXR compression name.
///
/// # Errors
/// A message naming the text.
pub fn parse_exr_compression(s: &str) -> Result<ExrCompression, String> {
    ExrCompression::from_name(s).ok_or_else(|| format!("'{s}': expected none, rle, zip or piz"))
}

/// Writes `img` to `out`, as EXR (with `exr`) or PNG (with `exposure`: `auto` or a factor)
/// by the file's extension.
///
/// # Errors
/// An unknown extension, an unreadable exposure, encoding or I/O errors.
pub fn write_image(
    img: &Image,
    out: &Path,
    exr: ExrCompression,
    exposure: &str,
) -> anyhow::Result<()> {
    let encoding = match out.extension().and_then(|e| e.to_str()) {
        Some("exr") => Encoding::Exr { compression: exr },
        Some("png") => Encoding::Png {
            exposure: if exposure == "auto" {
                None
            } else {
                Some(
                    exposure
                        .parse::<f64>()
                        .with_context(|| format!("--exposure {exposure}: not a number"))?,
                )
            },
        },
        _ => anyhow::bail!("{}: the output must end in .exr or .png", out.display()),
    };
    let bytes = encoding.encode(img).map_err(anyhow::Error::msg)?;
    std::fs::write(out, bytes).with_context(|| format!("writing {}", out.display()))
}

/// Reads an EXR image.
///
/// # Errors
/// I/O or decoding errors, naming the file.
pub fn read_exr(p: &Path) -> anyhow::Result<Image> {
    let b = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
    Image::from_exr(&b).with_context(|| format!("decoding {}", p.display()))
}

/// Prints the statistics JSON, and writes it to `file` too.
///
/// # Errors
/// I/O errors.
pub fn print_stats(st: &SolveStats, file: Option<&Path>) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(st)?;
    if let Some(f) = file {
        std::fs::write(f, &text).with_context(|| format!("writing {}", f.display()))?;
    }
    println!("{text}");
    Ok(())
}

/// A temporary folder under the system's, removed when dropped.
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// A fresh folder named after `tag` and this process.
    pub fn new(tag: &str) -> TempDir {
        let p = std::env::temp_dir().join(format!("photonstore-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        TempDir(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
