//! The `photonstore` command: the subcommands and where each one runs. Every subcommand is
//! a clap `Args` struct and a `run` function in the library (`cli` for the product's
//! commands, `tools` for the measuring ones); a new one is one variant and one line below.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use photonstore::{cli, tools};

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
    Info(cli::scene::InfoArgs),
    /// Convert a scene (.mgf or .json) to the native JSON format.
    Convert(cli::scene::ConvertArgs),
    /// Trace photons into a scene's hit store (creating it, or adding a batch to it).
    Trace(cli::solve::TraceArgs),
    /// Compute a solution: trace photons, reconstruct and mesh, store it in DIR.
    Solve(cli::solve::SolveArgs),
    /// Add photons to a stored solution (all lights, or one) and publish the next version.
    Refine(cli::solve::RefineArgs),
    /// Export the current version of a stored solution as glTF 2.0 binary (GLB) with the
    /// light baked into the vertex colours (linear radiance; see the README).
    Export(cli::export::Args),
    /// Render an image: of a stored solution (--solution DIR), or of a scene solved on the
    /// fly with --photons.
    Render(cli::solve::RenderArgs),
    /// Compare an EXR image with a reference EXR: relative RMSE and means, as JSON.
    Compare(cli::solve::CompareArgs),
    /// Measure every phase against its ceiling in one run: ray-cast ceiling, tracing,
    /// reconstruction, meshing, rendering, storage and memory; with --scale the scaling
    /// exponents, with --real the shared office scenes at scale. Prints a table; the JSON
    /// goes to --out (or to standard output after the table).
    Bench(tools::bench::Args),
    /// Render a reference image with the unbiased path tracer (next-event estimation, MIS),
    /// independent of any stored solution; prints its statistics as JSON.
    Reference(cli::reference::Args),
    /// Score a validation set of cameras against the reference path tracer, per method
    /// (see docs/validation/).
    Validate(tools::validate::Args),
    /// Convergence study: error against run time of stored solutions at increasing photon
    /// budgets, beside the reference path tracer's own curve; writes JSON (and an SVG plot).
    Converge(tools::converge::Args),
    /// Start the HTTP service: creates the data folder and its SQLite database, runs the
    /// migrations, resumes interrupted jobs, serves the API and the viewer.
    Serve(cli::serve::Args),
    /// Run jobs of the scale-out mode (`--database postgres://... --store s3://...`):
    /// claims leased jobs, publishes versions, serves no HTTP.
    Worker(cli::serve::WorkerArgs),
}

fn main() -> ExitCode {
    let result = match Cli::parse().command {
        Command::Info(a) => cli::scene::info(a),
        Command::Convert(a) => cli::scene::convert(a),
        Command::Trace(a) => cli::solve::trace(a),
        Command::Solve(a) => cli::solve::solve(a),
        Command::Refine(a) => cli::solve::refine(a),
        Command::Export(a) => cli::export::run(a),
        Command::Render(a) => cli::solve::render(a),
        Command::Compare(a) => cli::solve::compare(a),
        Command::Bench(a) => tools::bench::run(a),
        Command::Reference(a) => cli::reference::run(a),
        Command::Validate(a) => tools::validate::run(a),
        Command::Converge(a) => tools::converge::run(a),
        Command::Serve(a) => cli::serve::run(a),
        Command::Worker(a) => cli::serve::worker(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
