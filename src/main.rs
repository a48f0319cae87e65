//! The `photonstore` command: thin wrapper over the library's subcommands.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use photonstore::pipeline::params::TraceParams;
use photonstore::pipeline::trace::Budget;
use photonstore::service::trace_job;

/// photonstore: view-independent global illumination, stored and rendered on demand.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print one JSON object summarising a scene (.mgf or .json): counts, lights, area, bounds.
    Info {
        /// Path to a .mgf or .json scene.
        scene: PathBuf,
    },
    /// Convert a scene (.mgf or .json) to the native JSON format.
    Convert {
        /// Path to a .mgf or .json scene.
        scene: PathBuf,
        /// Output file; standard output when absent.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Trace photons into a scene's hit store (creating it, or adding a batch to it).
    Trace {
        /// Path to a .mgf or .json scene.
        scene: PathBuf,
        /// Photons to add (shared among the lights by power, or for `--light` alone).
        #[arg(long, default_value_t = 1_000_000)]
        photons: u64,
        /// Add photons for this light only (biases the solution: reported).
        #[arg(long)]
        light: Option<String>,
        /// Folder of the hit store.
        #[arg(long)]
        out: PathBuf,
        /// Random seed (a store keeps the seed it was made with).
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Benchmark photon tracing on a scene against the ray-cast ceiling; prints JSON.
    Bench {
        /// Path to a .mgf or .json scene.
        scene: PathBuf,
        /// Photons per batch.
        #[arg(long, default_value_t = 1_000_000)]
        photons: u64,
        /// Repetitions (medians are reported).
        #[arg(long, default_value_t = 3)]
        repetitions: usize,
    },
    /// Start the HTTP service (not built yet: the service issue adds it).
    Serve {
        /// Address to listen on.
        #[arg(long, default_value = "127.0.0.1:8080")]
        addr: String,
        /// Data folder (SQLite database and blob files).
        #[arg(long, default_value = "./data")]
        data: PathBuf,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Info { scene } => {
            let loaded = photonstore::scene::load_path(&scene)?;
            let info = photonstore::scene::info::summarise(&loaded);
            println!("{}", serde_json::to_string_pretty(&info)?);
        }
        Command::Convert { scene, out } => {
            let loaded = photonstore::scene::load_path(&scene)?;
            for w in &loaded.warnings {
                eprintln!("warning: {w}");
            }
            let text = photonstore::scene::json::to_string(&loaded.scene);
            match out {
                Some(path) => std::fs::write(&path, text + "\n")
                    .with_context(|| format!("writing {}", path.display()))?,
                None => println!("{text}"),
            }
        }
        Command::Trace {
            scene,
            photons,
            light,
            out,
            seed,
        } => {
            let loaded = photonstore::scene::load_path(&scene)?;
            let scene = loaded.scene;
            let budget = match light {
                None => Budget::All { count: photons },
                Some(name) => {
                    let i = scene
                        .lights
                        .iter()
                        .position(|l| l.name == name)
                        .with_context(|| format!("no light named '{name}'"))?;
                    Budget::Light {
                        light: i as u32,
                        count: photons,
                    }
                }
            };
            let params = TraceParams {
                seed,
                ..TraceParams::default()
            };
            let report = trace_job::trace_batch(&scene, &params, &out, budget, &mut |_, _| {})?;
            if report.single_light {
                eprintln!(
                    "note: one light was raised alone; the paper notes that this biases the solution"
                );
            }
            println!("{}", serde_json::to_string_pretty(&report)?);
        }
        Command::Bench {
            scene,
            photons,
            repetitions,
        } => {
            let loaded = photonstore::scene::load_path(&scene)?;
            let report = photonstore::service::bench::bench_trace(
                &loaded.scene,
                photons,
                repetitions,
                &TraceParams::default(),
            )?;
            println!("{}", serde_json::to_string_pretty(&report)?);
        }
        Command::Serve { addr, data } => {
            eprintln!(
                "photonstore serve (addr {addr}, data {}): the HTTP service is not built yet; \
                 it is the subject of the service issue. Use `photonstore info` meanwhile.",
                data.display()
            );
            return Ok(ExitCode::from(2));
        }
    }
    Ok(ExitCode::SUCCESS)
}
