//! `info` and `convert`: what a scene file holds, and the scene in the native JSON format.

use std::path::PathBuf;

use anyhow::Context;

/// `photonstore info`.
#[derive(Debug, clap::Args)]
pub struct InfoArgs {
    /// Path to a .mgf or .json scene.
    pub scene: PathBuf,
}

/// Prints one JSON object summarising the scene: counts, lights, area, bounds.
///
/// # Errors
/// Reader errors, naming the file and line.
pub fn info(a: InfoArgs) -> anyhow::Result<()> {
    let loaded = crate::scene::load_path(&a.scene)?;
    let info = crate::scene::info::summarise(&loaded);
    println!("{}", serde_json::to_string_pretty(&info)?);
    Ok(())
}

/// `photonstore convert`.
#[derive(Debug, clap::Args)]
pub struct ConvertArgs {
    /// Path to a .mgf or .json scene.
    pub scene: PathBuf,
    /// Output file; standard output when absent.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Writes the scene in the native JSON format (reader warnings on standard error).
///
/// # Errors
/// Reader or I/O errors.
pub fn convert(a: ConvertArgs) -> anyhow::Result<()> {
    let loaded = crate::scene::load_path(&a.scene)?;
    for w in &loaded.warnings {
        eprintln!("warning: {w}");
    }
    let text = crate::scene::json::to_string(&loaded.scene);
    match a.out {
        Some(path) => std::fs::write(&path, text + "\n")
            .with_context(|| format!("writing {}", path.display()))?,
        None => println!("{text}"),
    }
    Ok(())
}
