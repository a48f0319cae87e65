//! `photonstore bench` on the command line: which scenes, how many photons and
//! repetitions; progress on standard error, the table on standard output and the JSON to
//! `--out` (or after the table).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;

use super::family;
use super::{
    BenchReport, Machine, ReferenceView, SceneReport, Skipped, SuiteConfig, bench_scene,
    scale_series, scale_table, table,
};
use crate::cli::progress::Progress;
use crate::scene::mgf::{MemorySource, MgfOptions};
use crate::scene::{Camera, Scene};
use crate::service::solve::SolveParams;

/// The Cornell box shipped with the binary: the default scene where the shared one is
/// absent (a fresh clone, a container image).
const BUILT_IN_CORNELL: &str = include_str!("../../../scenes/cornell-measured.mgf");
const BUILT_IN_NAME: &str = "cornell-measured.mgf (built in)";

/// `photonstore bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scene (.mgf or .json); default the Cornell box (../shared/scenes/cornell-box/
    /// cornell.mgf, else the copy of scenes/cornell-measured.mgf built into the binary).
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// The scene, given as a positional argument (as `--scene`).
    #[arg(conflicts_with = "scene")]
    pub scene_arg: Option<PathBuf>,
    /// Photons per repetition of the main suite (and of the surface-scaling series).
    #[arg(long, default_value_t = 1_000_000)]
    pub photons: u64,
    /// Repetitions (medians are reported).
    #[arg(long, visible_alias = "repetitions", default_value_t = 3)]
    pub reps: usize,
    /// Random rays per ceiling repetition.
    #[arg(long, default_value_t = 2_000_000)]
    pub ceiling_rays: u64,
    /// Write the JSON report here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also measure the scaling exponents: total time in photons (1e5, 1e6, 1e7) and in
    /// surfaces (the scene subdivided 2x2 and 4x4, and replicated 4 and 16 times).
    #[arg(long)]
    pub scale: bool,
    /// Also run the shared real scenes at scale: the LBL office (rpk-office3) at 2.5e6
    /// photons and the Graz office (rpk-office1-graz) at 1e7 (skipped when absent).
    #[arg(long)]
    pub real: bool,
    /// Repetitions of each real-scene suite.
    #[arg(long, default_value_t = 1)]
    pub real_reps: usize,
    /// Folder of the shared scenes.
    #[arg(long, default_value = "../shared/scenes")]
    pub scenes_dir: PathBuf,
    /// Skip the 16 spp render.
    #[arg(long)]
    pub no_16spp: bool,
    /// Write a PNG of each suite's render into this folder.
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// Reference EXR (its camera in the JSON beside it, as ../shared/refs/ has them):
    /// render that camera at 1, 4 and 16 spp from the stored solution and report time
    /// and error. Default: ../shared/refs/cornell_cam1.exr for the default scene.
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// No progress on standard error.
    #[arg(long)]
    pub quiet: bool,
}

/// A scene of the suite with its camera and the name the report gives it.
struct Subject {
    name: String,
    scene: Scene,
    camera: Camera,
}

fn load(p: &Path) -> anyhow::Result<Subject> {
    let scene = crate::scene::load_path(p)
        .with_context(|| format!("loading {}", p.display()))?
        .scene;
    subject(p.display().to_string(), p, scene)
}

fn subject(name: String, p: &Path, scene: Scene) -> anyhow::Result<Subject> {
    let camera = family::camera_for(p, &scene, 512, 512)
        .with_context(|| format!("{name}: no camera for an empty scene"))?;
    Ok(Subject {
        name,
        scene,
        camera,
    })
}

/// The main scene: the one asked for, else the shared Cornell box, else the built-in one.
/// Also whether it is the shared Cornell box (which has a shared reference).
fn main_subject(a: &Args) -> anyhow::Result<(Subject, bool)> {
    if let Some(p) = a.scene.as_ref().or(a.scene_arg.as_ref()) {
        return Ok((load(p)?, false));
    }
    let shared = a.scenes_dir.join("cornell-box/cornell.mgf");
    if shared.exists() {
        return Ok((load(&shared)?, true));
    }
    let src = MemorySource(
        [(
            BUILT_IN_NAME.to_string(),
            BUILT_IN_CORNELL.as_bytes().to_vec(),
        )]
        .into_iter()
        .collect(),
    );
    let scene = crate::scene::mgf::read_source(BUILT_IN_NAME, &src, &MgfOptions::default())?.scene;
    Ok((
        subject(
            BUILT_IN_NAME.into(),
            Path::new("cornell-measured.mgf"),
            scene,
        )?,
        false,
    ))
}

/// Runs the benchmark suite (see [`super`]), printing progress on standard error and the
/// table on standard output.
///
/// # Errors
/// Reader, solve or I/O errors.
pub fn run(a: Args) -> anyhow::Result<()> {
    let started = Instant::now();
    let machine = Machine::now();
    let progress = Progress::new(a.quiet);
    if let Some(d) = &a.images {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let (main, shared_cornell) = main_subject(&a)?;
    // The new-view series: the given reference, else the shared Cornell reference when the
    // scene is the shared Cornell box.
    let reference = a.reference.clone().or_else(|| {
        let r = a.scenes_dir.join("../refs/cornell_cam1.exr");
        (shared_cornell && r.exists()).then_some(r)
    });
    let cfg = SuiteConfig {
        photons: a.photons,
        repetitions: a.reps,
        params: SolveParams::default(),
        ceiling_rays: a.ceiling_rays,
        spp16: !a.no_16spp,
        work: std::env::temp_dir(),
        images: a.images.clone(),
        reference: reference
            .map(|r| ReferenceView::load(&r))
            .transpose()
            .map_err(anyhow::Error::msg)?,
    };
    println!(
        "photonstore bench: {} threads, {} cores, load average {} at the start",
        machine.threads,
        machine.cores,
        machine
            .load_average_1m
            .map_or("unknown".to_string(), |l| format!("{l:.2}"))
    );
    let step = |m: String| {
        progress.line(&m);
        progress.message(&m);
    };
    step(format!(
        "bench: {}, {} photons x {}",
        main.name, a.photons, a.reps
    ));
    let main_report = bench_scene(&main.name, &main.scene, &main.camera, &cfg)?;
    print!("{}", table(&main_report));
    let scaling = if a.scale {
        scaling(&main, &cfg, a.photons, &step)?
    } else {
        Vec::new()
    };
    let (real_scenes, skipped) = if a.real {
        real(&a, &cfg, &step)?
    } else {
        (Vec::new(), Vec::new())
    };
    drop(progress);
    let report = BenchReport {
        threads: machine.threads,
        machine,
        main: main_report,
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

/// The scaling series: photons, subdivided and replicated scenes.
fn scaling(
    main: &Subject,
    cfg: &SuiteConfig,
    photons: u64,
    step: &dyn Fn(String),
) -> anyhow::Result<Vec<super::ScaleSeries>> {
    let photon_family: Vec<_> = [100_000u64, 1_000_000, 10_000_000]
        .iter()
        .map(|&n| (n as f64, main.scene.clone(), n))
        .collect();
    let mut sub = Vec::new();
    let mut rep = Vec::new();
    for (n, k) in [(1usize, 1usize), (2, 4), (4, 16)] {
        let s = family::subdivided(&main.scene, n)?;
        sub.push((s.surfaces.len() as f64, s, photons));
        let r = family::replicated(&main.scene, k)?;
        rep.push((r.surfaces.len() as f64, r, photons));
    }
    let mut out = Vec::new();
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
        step(format!("bench: scaling, {what}"));
        let s = scale_series(what, &fam, &main.camera, cfg)?;
        print!("{}", scale_table(&s));
        out.push(s);
    }
    Ok(out)
}

/// The shared real scenes at scale, each skipped (and listed) when absent.
fn real(
    a: &Args,
    cfg: &SuiteConfig,
    step: &dyn Fn(String),
) -> anyhow::Result<(Vec<SceneReport>, Vec<Skipped>)> {
    let mut reports = Vec::new();
    let mut skipped = Vec::new();
    for (rel, photons) in [
        ("rpk-office3/office.mgf", 2_500_000u64),
        ("rpk-office1-graz/graz.mgf", 10_000_000),
    ] {
        let p = a.scenes_dir.join(rel);
        if !p.exists() {
            step(format!("bench: skipping {}: absent", p.display()));
            skipped.push(Skipped {
                scene: p.display().to_string(),
                reason: "absent".into(),
            });
            continue;
        }
        let s = load(&p)?;
        step(format!(
            "bench: {}, {photons} photons x {}",
            p.display(),
            a.real_reps
        ));
        let r = bench_scene(
            &s.name,
            &s.scene,
            &s.camera,
            &SuiteConfig {
                photons,
                repetitions: a.real_reps,
                reference: None,
                ..cfg.clone()
            },
        )?;
        print!("{}", table(&r));
        reports.push(r);
    }
    Ok((reports, skipped))
}
