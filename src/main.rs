//! The `photonstore` command: thin wrapper over the library's subcommands.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use glam::DVec3;
use photonstore::http::Limits;
use photonstore::pipeline::params::{EmissionSampling, TraceParams};
use photonstore::pipeline::render::image::ExrCompression;
use photonstore::pipeline::render::{PinholeCamera, RenderContext, RenderParams};
use photonstore::pipeline::trace::Budget;
use photonstore::scene::accel::SceneAccel;
use photonstore::service::solve::{self, SolveParams, SolveStats};
use photonstore::service::trace_job;
use std::time::Instant;

/// Parses `random` or `halton`.
fn parse_emission(s: &str) -> Result<EmissionSampling, String> {
    match s {
        "random" => Ok(EmissionSampling::Random),
        "halton" => Ok(EmissionSampling::Halton),
        _ => Err(format!("'{s}': expected random or halton")),
    }
}

fn parse_glossy(s: &str) -> Result<photonstore::pipeline::render::GlossyShading, String> {
    match s {
        "table" => Ok(photonstore::pipeline::render::GlossyShading::Table),
        "formula5" => Ok(photonstore::pipeline::render::GlossyShading::Formula5),
        _ => Err(format!("{s}: expected table or formula5")),
    }
}

fn parse_exr_compression(s: &str) -> Result<ExrCompression, String> {
    ExrCompression::from_name(s).ok_or_else(|| format!("'{s}': expected none, rle, zip or piz"))
}

/// Parses `x,y,z`.
fn parse_vec3(s: &str) -> Result<DVec3, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>().map_err(|e| format!("'{t}': {e}")))
        .collect::<Result<_, _>>()?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(DVec3::new(*x, *y, *z)),
        _ => Err(format!("'{s}': expected three finite numbers x,y,z")),
    }
}

/// A temporary folder removed when dropped.
struct TempDir(PathBuf);
impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn budget_for(
    scene: &photonstore::scene::Scene,
    photons: u64,
    light: Option<String>,
) -> anyhow::Result<Budget> {
    Ok(match light {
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
    })
}

/// Loads a scene file and solves it with the default parameters (seed and emission
/// overridden) into `out`.
fn solve_file(
    scene: &std::path::Path,
    photons: u64,
    seed: u64,
    emission: EmissionSampling,
    out: &std::path::Path,
) -> anyhow::Result<SolveStats> {
    let loaded = photonstore::scene::load_path(scene)?;
    let warnings = loaded.warnings.iter().map(ToString::to_string).collect();
    let mut params = SolveParams::default();
    params.trace.seed = seed;
    params.trace.emission = emission;
    Ok(solve::solve(
        &loaded.scene,
        &params,
        out,
        Budget::All { count: photons },
        warnings,
    )?)
}

fn print_stats(st: &SolveStats, file: Option<&std::path::Path>) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(st)?;
    if let Some(f) = file {
        std::fs::write(f, &text).with_context(|| format!("writing {}", f.display()))?;
    }
    println!("{text}");
    Ok(())
}

/// What `photonstore bench` was asked for.
struct BenchArgs {
    scene: Option<PathBuf>,
    photons: u64,
    reps: usize,
    ceiling_rays: u64,
    out: Option<PathBuf>,
    scale: bool,
    real: bool,
    real_reps: usize,
    scenes_dir: PathBuf,
    spp16: bool,
    images: Option<PathBuf>,
    reference: Option<PathBuf>,
}

/// Runs the benchmark suite (see `photonstore::service::bench`), printing progress on
/// standard error and the table on standard output.
fn bench(a: BenchArgs) -> anyhow::Result<()> {
    use photonstore::service::bench::{self as b, family};
    let started = Instant::now();
    let machine = b::Machine::now();
    let default_scene = a.scene.is_none();
    let main_path = match a.scene {
        Some(p) => p,
        None => {
            let shared = a.scenes_dir.join("cornell-box/cornell.mgf");
            if shared.exists() {
                shared
            } else {
                PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenes/cornell-measured.mgf")
            }
        }
    };
    if let Some(d) = &a.images {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let cfg = b::SuiteConfig {
        photons: a.photons,
        repetitions: a.reps,
        params: SolveParams::default(),
        ceiling_rays: a.ceiling_rays,
        spp16: a.spp16,
        work: std::env::temp_dir(),
        images: a.images.clone(),
        reference: None,
    };
    // The new-view series: the given reference, else the shared Cornell reference when the
    // scene is the default shared Cornell box.
    let reference = a.reference.clone().or_else(|| {
        let r = a.scenes_dir.join("../refs/cornell_cam1.exr");
        (default_scene && main_path.starts_with(&a.scenes_dir) && r.exists()).then_some(r)
    });
    let cfg = b::SuiteConfig {
        reference: reference
            .map(|r| b::ReferenceView::load(&r))
            .transpose()
            .map_err(anyhow::Error::msg)?,
        ..cfg
    };
    let load = |p: &std::path::Path| -> anyhow::Result<(photonstore::scene::Scene, photonstore::scene::Camera)> {
        let scene = photonstore::scene::load_path(p)
            .with_context(|| format!("loading {}", p.display()))?
            .scene;
        let cam = family::camera_for(p, &scene, 512, 512)
            .with_context(|| format!("{}: no camera for an empty scene", p.display()))?;
        Ok((scene, cam))
    };
    println!(
        "photonstore bench: {} threads, {} cores, load average {} at the start",
        machine.threads,
        machine.cores,
        machine
            .load_average_1m
            .map_or("unknown".to_string(), |l| format!("{l:.2}"))
    );
    let (scene, camera) = load(&main_path)?;
    let name = main_path.display().to_string();
    eprintln!("bench: {name}, {} photons x {}", a.photons, a.reps);
    let main = b::bench_scene(&name, &scene, &camera, &cfg)?;
    print!("{}", b::table(&main));
    let mut scaling = Vec::new();
    if a.scale {
        let photon_family: Vec<_> = [100_000u64, 1_000_000, 10_000_000]
            .iter()
            .map(|&n| (n as f64, scene.clone(), n))
            .collect();
        let mut sub = Vec::new();
        let mut rep = Vec::new();
        for (n, k) in [(1usize, 1usize), (2, 4), (4, 16)] {
            let s = family::subdivided(&scene, n)?;
            sub.push((s.surfaces.len() as f64, s, a.photons));
            let r = family::replicated(&scene, k)?;
            rep.push((r.surfaces.len() as f64, r, a.photons));
        }
        for (what, fam) in [
            ("total time in photons (1e5, 1e6, 1e7)", photon_family),
            (
                "total time in surfaces, every non-emitting quad cut 1x1, 2x2, 4x4 (coplanar pieces regroup into one chart)",
                sub,
            ),
            (
                "total time in surfaces, the scene replicated 1, 4, 16 times",
                rep,
            ),
        ] {
            eprintln!("bench: scaling, {what}");
            let s = b::scale_series(what, &fam, &camera, &cfg)?;
            print!("{}", b::scale_table(&s));
            scaling.push(s);
        }
    }
    let mut real_scenes = Vec::new();
    let mut skipped = Vec::new();
    if a.real {
        for (rel, photons) in [
            ("rpk-office3/office.mgf", 2_500_000u64),
            ("rpk-office1-graz/graz.mgf", 10_000_000),
        ] {
            let p = a.scenes_dir.join(rel);
            if !p.exists() {
                eprintln!("bench: skipping {}: absent", p.display());
                skipped.push(b::Skipped {
                    scene: p.display().to_string(),
                    reason: "absent".into(),
                });
                continue;
            }
            let (s, cam) = load(&p)?;
            eprintln!(
                "bench: {}, {photons} photons x {}",
                p.display(),
                a.real_reps
            );
            let r = b::bench_scene(
                &p.display().to_string(),
                &s,
                &cam,
                &b::SuiteConfig {
                    photons,
                    repetitions: a.real_reps,
                    reference: None,
                    ..cfg.clone()
                },
            )?;
            print!("{}", b::table(&r));
            real_scenes.push(r);
        }
    }
    let report = b::BenchReport {
        threads: machine.threads,
        machine,
        main,
        scaling,
        real_scenes,
        skipped,
        bench_wall_s: started.elapsed().as_secs_f64(),
    };
    let text = serde_json::to_string_pretty(&report)?;
    match &a.out {
        Some(f) => {
            std::fs::write(f, text + "\n").with_context(|| format!("writing {}", f.display()))?
        }
        None => println!("{text}"),
    }
    Ok(())
}

/// A pinhole camera on the command line (`reference`, `converge`).
#[derive(clap::Args)]
struct ViewArgs {
    /// Eye position x,y,z (metres).
    #[arg(long, value_parser = parse_vec3)]
    eye: DVec3,
    /// Point looked at x,y,z.
    #[arg(long, value_parser = parse_vec3)]
    look: DVec3,
    /// Up direction x,y,z.
    #[arg(long, value_parser = parse_vec3, default_value = "0,1,0")]
    up: DVec3,
    /// Vertical field of view, degrees.
    #[arg(long, default_value_t = 40.0)]
    fov: f64,
    /// Image width, pixels.
    #[arg(long, default_value_t = 256)]
    width: u32,
    /// Image height, pixels.
    #[arg(long, default_value_t = 256)]
    height: u32,
}

impl ViewArgs {
    fn camera(&self) -> photonstore::scene::Camera {
        photonstore::scene::Camera {
            eye: self.eye,
            look: self.look,
            up: self.up,
            fov_deg: self.fov,
            width: self.width,
            height: self.height,
        }
    }
}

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
    /// Compute a solution: trace photons, reconstruct and mesh, store it in DIR.
    Solve {
        /// Path to a .mgf or .json scene.
        scene: PathBuf,
        /// Photons to trace.
        #[arg(long, default_value_t = 1_000_000)]
        photons: u64,
        /// Folder of the solution (created).
        #[arg(long)]
        out: PathBuf,
        /// Random seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Emission numbers: random or halton.
        #[arg(long, default_value = "halton", value_parser = parse_emission)]
        emission: EmissionSampling,
        /// Write the statistics JSON here too.
        #[arg(long)]
        stats: Option<PathBuf>,
    },
    /// Add photons to a stored solution (all lights, or one) and publish the next version.
    Refine {
        /// Folder of the solution.
        dir: PathBuf,
        /// Photons to add.
        #[arg(long, default_value_t = 1_000_000)]
        photons: u64,
        /// Add photons for this light only (biases the solution: reported).
        #[arg(long)]
        light: Option<String>,
        /// Write the statistics JSON here too.
        #[arg(long)]
        stats: Option<PathBuf>,
    },
    /// Render an image: of a stored solution (--solution DIR), or of a scene solved on the
    /// fly with --photons.
    Render {
        /// Path to a .mgf or .json scene (omit with --solution).
        scene: Option<PathBuf>,
        /// Render this stored solution.
        #[arg(long)]
        solution: Option<PathBuf>,
        /// Photons when solving on the fly.
        #[arg(long, default_value_t = 1_000_000)]
        photons: u64,
        /// Eye position x,y,z (metres).
        #[arg(long, value_parser = parse_vec3)]
        eye: DVec3,
        /// Point looked at x,y,z.
        #[arg(long, value_parser = parse_vec3)]
        look: DVec3,
        /// Up direction x,y,z.
        #[arg(long, value_parser = parse_vec3, default_value = "0,1,0")]
        up: DVec3,
        /// Vertical field of view, degrees.
        #[arg(long, default_value_t = 40.0)]
        fov: f64,
        /// Image width, pixels.
        #[arg(long, default_value_t = 512)]
        width: u32,
        /// Image height, pixels.
        #[arg(long, default_value_t = 512)]
        height: u32,
        /// Samples per pixel.
        #[arg(long, default_value_t = 4)]
        spp: u32,
        /// Random seed (photons and pixels).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Emission numbers when solving on the fly: random or halton.
        #[arg(long, default_value = "halton", value_parser = parse_emission)]
        emission: EmissionSampling,
        /// Exposure factor for PNG output (ignored for EXR); "auto" maps the 99th percentile
        /// of luminance to white.
        #[arg(long, default_value = "auto")]
        exposure: String,
        /// Compression of EXR output: none (fastest), rle, zip or piz (smallest).
        #[arg(long, default_value = "zip", value_parser = parse_exr_compression)]
        exr_compression: ExrCompression,
        /// Glossy shading where a side has a glossy table: table (a lookup) or formula5
        /// (the sum over D, the table's oracle; loads D).
        #[arg(long, default_value = "table", value_parser = parse_glossy)]
        glossy: photonstore::pipeline::render::GlossyShading,
        /// Output image: .exr (linear radiance) or .png (sRGB).
        #[arg(long)]
        out: PathBuf,
        /// Write the statistics JSON here.
        #[arg(long)]
        stats: Option<PathBuf>,
    },
    /// Compare an EXR image with a reference EXR: relative RMSE and means, as JSON.
    Compare {
        /// The image.
        image: PathBuf,
        /// The reference.
        reference: PathBuf,
        /// Compare the means of N x N pixel blocks (1: pixels).
        #[arg(long, default_value_t = 1)]
        block: usize,
    },
    /// Measure every phase against its ceiling in one run: ray-cast ceiling, tracing,
    /// reconstruction, meshing, rendering, storage and memory; with --scale the scaling
    /// exponents, with --real the shared office scenes at scale. Prints a table; the JSON
    /// goes to --out (or to standard output after the table).
    Bench {
        /// Scene (.mgf or .json); default the Cornell box (../shared/scenes/cornell-box/
        /// cornell.mgf, else the project's scenes/cornell-measured.mgf).
        #[arg(long)]
        scene: Option<PathBuf>,
        /// The scene, given as a positional argument (as `--scene`).
        #[arg(conflicts_with = "scene")]
        scene_arg: Option<PathBuf>,
        /// Photons per repetition of the main suite (and of the surface-scaling series).
        #[arg(long, default_value_t = 1_000_000)]
        photons: u64,
        /// Repetitions (medians are reported).
        #[arg(long, visible_alias = "repetitions", default_value_t = 3)]
        reps: usize,
        /// Random rays per ceiling repetition.
        #[arg(long, default_value_t = 2_000_000)]
        ceiling_rays: u64,
        /// Write the JSON report here.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Also measure the scaling exponents: total time in photons (1e5, 1e6, 1e7) and in
        /// surfaces (the scene subdivided 2x2 and 4x4, and replicated 4 and 16 times).
        #[arg(long)]
        scale: bool,
        /// Also run the shared real scenes at scale: the LBL office (rpk-office3) at 2.5e6
        /// photons and the Graz office (rpk-office1-graz) at 1e7 (skipped when absent).
        #[arg(long)]
        real: bool,
        /// Repetitions of each real-scene suite.
        #[arg(long, default_value_t = 1)]
        real_reps: usize,
        /// Folder of the shared scenes.
        #[arg(long, default_value = "../shared/scenes")]
        scenes_dir: PathBuf,
        /// Skip the 16 spp render.
        #[arg(long)]
        no_16spp: bool,
        /// Write a PNG of each suite's render into this folder.
        #[arg(long)]
        images: Option<PathBuf>,
        /// Reference EXR (its camera in the JSON beside it, as ../shared/refs/ has them):
        /// render that camera at 1, 4 and 16 spp from the stored solution and report time
        /// and error. Default: ../shared/refs/cornell_cam1.exr for the default scene.
        #[arg(long)]
        reference: Option<PathBuf>,
    },
    /// Render a reference image with the unbiased path tracer (next-event estimation, MIS),
    /// independent of any stored solution; prints its statistics as JSON.
    Reference {
        /// Path to a .mgf or .json scene.
        scene: PathBuf,
        #[command(flatten)]
        view: ViewArgs,
        /// Samples per pixel.
        #[arg(long, default_value_t = 64)]
        spp: u32,
        /// Random seed (different seeds give independent images).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output image: .exr (linear radiance) or .png (sRGB, auto exposure).
        #[arg(long)]
        out: PathBuf,
    },
    /// Convergence study: error against run time of stored solutions at increasing photon
    /// budgets, beside the reference path tracer's own curve; writes JSON (and a PNG plot).
    Converge {
        /// Path to a .mgf or .json scene.
        scene: PathBuf,
        #[command(flatten)]
        view: ViewArgs,
        /// Reference EXR of this camera; without it one is rendered with the reference
        /// path tracer at --reference-spp.
        #[arg(long)]
        reference: Option<PathBuf>,
        /// A second reference EXR of the same camera, rendered independently (another
        /// seed): the study compares against the mean of the two and also reports the
        /// error with the references' own noise removed (estimated from their difference).
        #[arg(long, requires = "reference")]
        reference2: Option<PathBuf>,
        /// Photon budgets, comma-separated (1e4 notation allowed).
        #[arg(long, default_value = "1e4,3e4,1e5,3e5,1e6,3e6")]
        photons: String,
        /// Samples per pixel of the renders from stored solutions.
        #[arg(long, default_value_t = 16)]
        spp: u32,
        /// Samples per pixel of the reference tracer's curve, comma-separated.
        #[arg(long, default_value = "1,4,16,64,256")]
        curve_spp: String,
        /// Samples per pixel of a reference rendered here (without --reference).
        #[arg(long, default_value_t = 1024)]
        reference_spp: u32,
        /// Random seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output JSON report.
        #[arg(long)]
        out: PathBuf,
        /// Output PNG plot (log-log error against seconds).
        #[arg(long)]
        plot: Option<PathBuf>,
    },
    /// Start the HTTP service: creates the data folder and its SQLite database, runs the
    /// migrations, resumes interrupted jobs, serves the API and the viewer.
    Serve {
        /// Address to listen on.
        #[arg(long, default_value = "127.0.0.1:8080")]
        addr: String,
        /// Data folder (SQLite database and blob files).
        #[arg(long, default_value = "./data")]
        data: PathBuf,
        /// Largest request body, bytes.
        #[arg(long, default_value_t = Limits::default().max_body_bytes)]
        max_body_bytes: usize,
        /// Largest image, pixels.
        #[arg(long, default_value_t = Limits::default().max_image_pixels)]
        max_image_pixels: u64,
        /// Largest samples per pixel.
        #[arg(long, default_value_t = Limits::default().max_spp)]
        max_spp: u32,
        /// Most photons per request.
        #[arg(long, default_value_t = Limits::default().max_photons_per_request)]
        max_photons_per_request: u64,
        /// Most photons per scene.
        #[arg(long, default_value_t = Limits::default().max_photons_per_scene)]
        max_photons_per_scene: u64,
        /// Most scenes stored.
        #[arg(long, default_value_t = Limits::default().max_scenes)]
        max_scenes: i64,
        /// Most surfaces an uploaded MGF scene may expand to.
        #[arg(long, default_value_t = Limits::default().max_surfaces)]
        max_surfaces: usize,
        /// Renders at once (each uses every core).
        #[arg(long, default_value_t = Limits::default().render_slots)]
        render_slots: usize,
        /// Renders waiting for a slot, in arrival order (more get 503 with Retry-After).
        #[arg(long, default_value_t = Limits::default().render_queue)]
        render_queue: usize,
        /// Queued jobs in all (more get 503).
        #[arg(long, default_value_t = Limits::default().max_queued_jobs)]
        max_queued_jobs: i64,
        /// Bytes of encoded images kept for repeated requests (0 turns the cache off).
        #[arg(long, default_value_t = Limits::default().image_cache_bytes)]
        image_cache_bytes: usize,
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
            let budget = budget_for(&scene, photons, light)?;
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
            scene_arg,
            photons,
            reps,
            ceiling_rays,
            out,
            scale,
            real,
            real_reps,
            scenes_dir,
            no_16spp,
            images,
            reference,
        } => bench(BenchArgs {
            scene: scene.or(scene_arg),
            photons,
            reps,
            ceiling_rays,
            out,
            scale,
            real,
            real_reps,
            scenes_dir,
            spp16: !no_16spp,
            images,
            reference,
        })?,
        Command::Solve {
            scene,
            photons,
            out,
            seed,
            emission,
            stats,
        } => {
            let st = solve_file(&scene, photons, seed, emission, &out)?;
            print_stats(&st, stats.as_deref())?;
        }
        Command::Refine {
            dir,
            photons,
            light,
            stats,
        } => {
            let sol = solve::Solution::open(&dir)?;
            let params: SolveParams = serde_json::from_value(sol.manifest.params.clone())?;
            let budget = budget_for(&sol.scene, photons, light)?;
            let st = solve::solve(&sol.scene, &params, &dir, budget, Vec::new())?;
            if st.single_light {
                eprintln!(
                    "note: one light was raised alone; the paper notes that this biases the solution"
                );
            }
            print_stats(&st, stats.as_deref())?;
        }
        Command::Render {
            scene,
            solution,
            photons,
            eye,
            look,
            up,
            fov,
            width,
            height,
            spp,
            seed,
            emission,
            exposure,
            exr_compression,
            glossy,
            out,
            stats,
        } => {
            let (dir, mut st, _tmp) = match (solution, scene) {
                (Some(dir), None) => (dir, None, None),
                (None, Some(scene)) => {
                    let tmp = std::env::temp_dir()
                        .join(format!("photonstore-render-{}", std::process::id()));
                    let _ = std::fs::remove_dir_all(&tmp);
                    let st = solve_file(&scene, photons, seed, emission, &tmp)?;
                    (tmp.clone(), Some(st), Some(TempDir(tmp)))
                }
                _ => anyhow::bail!("give either a SCENE or --solution DIR"),
            };
            let formula5 = glossy == photonstore::pipeline::render::GlossyShading::Formula5;
            let sol = solve::Solution::open_with(&dir, formula5)?;
            let camera = photonstore::scene::Camera {
                eye,
                look,
                up,
                fov_deg: fov,
                width,
                height,
            };
            let cam = PinholeCamera::new(&camera).map_err(anyhow::Error::msg)?;
            let accel = SceneAccel::new(&sol.scene);
            let params = RenderParams {
                spp,
                seed,
                glossy,
                ..RenderParams::default()
            };
            let t = Instant::now();
            let ctx = RenderContext::new(&sol.scene, &accel, &sol, params);
            let img = ctx.render(&cam);
            let render_s = t.elapsed().as_secs_f64();
            let bytes = match out.extension().and_then(|e| e.to_str()) {
                Some("exr") => img.to_exr_with(exr_compression)?,
                Some("png") => {
                    let k = if exposure == "auto" {
                        img.auto_exposure()
                    } else {
                        exposure
                            .parse::<f64>()
                            .with_context(|| format!("--exposure {exposure}: not a number"))?
                    };
                    img.to_png(k)?
                }
                _ => anyhow::bail!("{}: the output must end in .exr or .png", out.display()),
            };
            std::fs::write(&out, bytes).with_context(|| format!("writing {}", out.display()))?;
            let mut st = match st.take() {
                Some(s) => s,
                None => serde_json::from_value(sol.manifest.stats.clone()).unwrap_or_default(),
            };
            st.seconds.render = render_s;
            st.peak_rss_bytes = photonstore::service::bench::peak_rss_bytes();
            print_stats(&st, stats.as_deref())?;
        }
        Command::Compare {
            image,
            reference,
            block,
        } => {
            let read = |p: &PathBuf| -> anyhow::Result<photonstore::pipeline::render::Image> {
                let b = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
                photonstore::pipeline::render::Image::from_exr(&b)
                    .with_context(|| format!("decoding {}", p.display()))
            };
            let (a, r) = (read(&image)?, read(&reference)?);
            let (a, r) = (
                photonstore::pipeline::render::image::block_means(&a, block),
                photonstore::pipeline::render::image::block_means(&r, block),
            );
            let rel = photonstore::pipeline::render::image::relative_rmse(&a, &r)
                .context("the images differ in size, or the reference is black")?;
            println!(
                "{}",
                serde_json::json!({
                    "relative_rmse": rel,
                    "mean": a.mean(),
                    "reference_mean": r.mean(),
                })
            );
        }
        Command::Reference {
            scene,
            view,
            spp,
            seed,
            out,
        } => {
            let loaded = photonstore::scene::load_path(&scene)?;
            let camera = view.camera();
            let params = photonstore::reference::ReferenceParams {
                spp,
                seed,
                ..Default::default()
            };
            let (img, mut st) =
                photonstore::reference::render_reference(&loaded.scene, &camera, params)
                    .map_err(anyhow::Error::msg)?;
            for w in &st.warnings {
                eprintln!("warning: {w}");
            }
            st.warnings
                .extend(loaded.warnings.iter().map(ToString::to_string));
            let bytes = match out.extension().and_then(|e| e.to_str()) {
                Some("exr") => img.to_exr()?,
                Some("png") => img.to_png(img.auto_exposure())?,
                _ => anyhow::bail!("{}: the output must end in .exr or .png", out.display()),
            };
            std::fs::write(&out, bytes).with_context(|| format!("writing {}", out.display()))?;
            println!("{}", serde_json::to_string_pretty(&st)?);
        }
        Command::Converge {
            scene,
            view,
            reference,
            reference2,
            photons,
            spp,
            curve_spp,
            reference_spp,
            seed,
            out,
            plot,
        } => {
            let loaded = photonstore::scene::load_path(&scene)?;
            let parse_list = |s: &str| -> anyhow::Result<Vec<u64>> {
                s.split(',')
                    .map(|t| {
                        let v: f64 = t
                            .trim()
                            .parse()
                            .with_context(|| format!("'{t}': not a number"))?;
                        anyhow::ensure!((0.0..=1e12).contains(&v), "'{t}': out of range");
                        Ok(v.round() as u64)
                    })
                    .collect()
            };
            let read_exr = |p: Option<PathBuf>| -> anyhow::Result<_> {
                match p {
                    Some(p) => {
                        let b = std::fs::read(&p)
                            .with_context(|| format!("reading {}", p.display()))?;
                        let img = photonstore::pipeline::render::Image::from_exr(&b)
                            .with_context(|| format!("decoding {}", p.display()))?;
                        Ok(Some((p, img)))
                    }
                    None => Ok(None),
                }
            };
            let reference = read_exr(reference)?;
            let reference2 = read_exr(reference2)?;
            let work =
                std::env::temp_dir().join(format!("photonstore-converge-{}", std::process::id()));
            let _tmp = TempDir(work.clone());
            let study = photonstore::service::converge::Study {
                photons: parse_list(&photons)?,
                camera: view.camera(),
                render_spp: spp,
                curve_spp: parse_list(&curve_spp)?
                    .into_iter()
                    .map(|v| v.clamp(1, u32::MAX as u64) as u32)
                    .collect(),
                reference_spp,
                reference,
                reference2,
                seed,
                work,
            };
            let report = photonstore::service::converge::run(
                &loaded.scene,
                &scene.display().to_string(),
                study,
                &mut |m| eprintln!("{m}"),
            )
            .map_err(anyhow::Error::msg)?;
            let text = serde_json::to_string_pretty(&report)?;
            std::fs::write(&out, &text).with_context(|| format!("writing {}", out.display()))?;
            if let Some(p) = plot {
                let png =
                    photonstore::service::converge::plot(&report).map_err(anyhow::Error::msg)?;
                std::fs::write(&p, png).with_context(|| format!("writing {}", p.display()))?;
            }
            println!("{text}");
        }
        Command::Serve {
            addr,
            data,
            max_body_bytes,
            max_image_pixels,
            max_spp,
            max_photons_per_request,
            max_photons_per_scene,
            max_scenes,
            max_surfaces,
            render_slots,
            render_queue,
            max_queued_jobs,
            image_cache_bytes,
        } => {
            let limits = Limits {
                max_body_bytes,
                max_image_pixels,
                max_spp,
                max_photons_per_request,
                max_photons_per_scene,
                max_scenes,
                max_surfaces,
                render_slots,
                render_queue,
                max_queued_jobs,
                image_cache_bytes,
                ..Limits::default()
            };
            tracing_subscriber::fmt()
                .with_env_filter(
                    tracing_subscriber::EnvFilter::try_from_default_env()
                        .unwrap_or_else(|_| "info".into()),
                )
                .with_writer(std::io::stderr)
                .init();
            let rt = tokio::runtime::Runtime::new()?;
            rt.block_on(async {
                let listener = tokio::net::TcpListener::bind(&addr)
                    .await
                    .with_context(|| format!("binding {addr}"))?;
                // Tests and scripts read the bound address (port 0 picks a free one).
                println!("listening on http://{}", listener.local_addr()?);
                photonstore::http::serve(listener, data, limits).await
            })?;
        }
    }
    Ok(ExitCode::SUCCESS)
}
