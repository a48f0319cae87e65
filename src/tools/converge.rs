//! The convergence study (`photonstore converge`): error against run time of stored
//! solutions at increasing photon budgets, beside the reference path tracer's own error at
//! increasing samples per pixel, for one camera.
//!
//! Each budget is solved **from scratch** in a fresh folder (so its phase seconds are what a
//! user pays for that budget), rendered from the stored solution, and compared with the
//! reference image. Metrics (all channels, linear radiance):
//!
//! * `rel_rmse = sqrt(mean((x - r)^2)) / mean(r)` (the metric of `../shared/refs/`);
//! * `rel_mse = mean((x - r)^2 / (r^2 + 0.01))`;
//! * both again without the worst 0.1 % of pixels (ranked by the pixel's own term), which
//!   removes fireflies and a light's edge pixels from the figure.

#![expect(
    clippy::neg_cmp_op_on_partial_ord,
    reason = "NaN-safe guards: `!(x > 0.0)` is also true for NaN, `x <= 0.0` is not"
)]

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;

use serde::{Deserialize, Serialize};

use crate::pipeline::render::{Image, PinholeCamera};
use crate::pipeline::trace::Budget;
use crate::reference::{ReferenceParams, render_reference};
use crate::scene::{Camera, Scene};

use crate::cli::progress::Progress;
use crate::cli::{CameraArgs, TempDir, read_exr};
use crate::process::peak_rss_bytes;
use crate::service::render::{LoadedVersion, RenderRequest, View};
use crate::service::solve::{self, PhaseSeconds, SolveParams};

/// `photonstore converge`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Path to a .mgf or .json scene.
    pub scene: PathBuf,
    /// The camera.
    #[command(flatten)]
    pub view: CameraArgs,
    /// Reference EXR of this camera; without it one is rendered with the reference
    /// path tracer at --reference-spp.
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// A second reference EXR of the same camera, rendered independently (another
    /// seed): the study compares against the mean of the two and also reports the
    /// error with the references' own noise removed (estimated from their difference).
    #[arg(long, requires = "reference")]
    pub reference2: Option<PathBuf>,
    /// Photon budgets, comma-separated (1e4 notation allowed).
    #[arg(long, default_value = "1e4,3e4,1e5,3e5,1e6,3e6")]
    pub photons: String,
    /// Samples per pixel of the renders from stored solutions.
    #[arg(long, default_value_t = 16)]
    pub spp: u32,
    /// Samples per pixel of the reference tracer's curve, comma-separated.
    #[arg(long, default_value = "1,4,16,64,256")]
    pub curve_spp: String,
    /// Samples per pixel of a reference rendered here (without --reference).
    #[arg(long, default_value_t = 1024)]
    pub reference_spp: u32,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output JSON report.
    #[arg(long)]
    pub out: PathBuf,
    /// Output SVG plot (log-log error against seconds).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// No progress on standard error.
    #[arg(long)]
    pub quiet: bool,
}

/// A comma-separated list of counts (`1e4` notation allowed).
fn parse_list(s: &str) -> anyhow::Result<Vec<u64>> {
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
}

/// Runs the study and writes the report (and the plot); prints the report too.
///
/// # Errors
/// Reader, reference, solve or I/O errors.
pub fn run(a: Args) -> anyhow::Result<()> {
    let loaded = crate::scene::load_path(&a.scene)?;
    let read = |p: Option<PathBuf>| -> anyhow::Result<Option<(PathBuf, Image)>> {
        p.map(|p| Ok((p.clone(), read_exr(&p)?))).transpose()
    };
    let work = TempDir::new("converge");
    let study = Study {
        photons: parse_list(&a.photons)?,
        camera: a.view.camera(256),
        render_spp: a.spp,
        curve_spp: parse_list(&a.curve_spp)?
            .into_iter()
            .map(|v| v.clamp(1, u32::MAX as u64) as u32)
            .collect(),
        reference_spp: a.reference_spp,
        reference: read(a.reference)?,
        reference2: read(a.reference2)?,
        seed: a.seed,
        work: work.0.clone(),
    };
    let progress = Progress::new(a.quiet);
    let report = run_study(
        &loaded.scene,
        &a.scene.display().to_string(),
        study,
        &mut |m| {
            progress.line(m);
            progress.message(m);
        },
    )
    .map_err(anyhow::Error::msg)?;
    drop(progress);
    let text = serde_json::to_string_pretty(&report)?;
    std::fs::write(&a.out, &text).with_context(|| format!("writing {}", a.out.display()))?;
    if let Some(p) = a.plot {
        let svg = plot(&report).map_err(anyhow::Error::msg)?;
        std::fs::write(&p, svg).with_context(|| format!("writing {}", p.display()))?;
    }
    println!("{text}");
    Ok(())
}

/// Image error metrics against a reference.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// sqrt(mean((x - r)^2)) / mean(r).
    pub rel_rmse: f64,
    /// mean((x - r)^2 / (r^2 + 0.01)).
    pub rel_mse: f64,
    /// `rel_rmse` without the worst 0.1 % of pixels.
    pub rel_rmse_trimmed: f64,
    /// `rel_mse` without the worst 0.1 % of pixels.
    pub rel_mse_trimmed: f64,
}

/// Compares `x` with reference `r`. `None` when sizes differ or `r` is black.
pub fn metrics(x: &Image, r: &Image) -> Option<Metrics> {
    if x.width != r.width || x.height != r.height || r.pixels.is_empty() {
        return None;
    }
    let n = r.pixels.len();
    let mut se = Vec::with_capacity(n);
    let mut rel = Vec::with_capacity(n);
    let mut sum_r = Vec::with_capacity(n);
    for (p, q) in x.pixels.iter().zip(&r.pixels) {
        let (mut a, mut b, mut s) = (0.0, 0.0, 0.0);
        for c in 0..3 {
            let (xv, rv) = (p[c] as f64, q[c] as f64);
            let d = xv - rv;
            a += d * d;
            // Guard: r^2 + 0.01 >= 0.01 > 0.
            b += d * d / (rv * rv + 0.01);
            s += rv;
        }
        se.push(a);
        rel.push(b);
        sum_r.push(s);
    }
    let mean_r = sum_r.iter().sum::<f64>() / (3 * n) as f64;
    // Guard: a black reference has no relative error.
    if !(mean_r > 0.0) {
        return None;
    }
    let drop = (n as f64 * 0.001).ceil() as usize;
    let trimmed = |v: &[f64], with_mean: bool| -> f64 {
        let mut idx: Vec<usize> = (0..n).collect();
        idx.sort_by(|&i, &j| v[j].total_cmp(&v[i]));
        let keep = &idx[drop.min(n - 1)..];
        let m = keep.len() as f64;
        let s: f64 = keep.iter().map(|&i| v[i]).sum();
        if with_mean {
            let mr = keep.iter().map(|&i| sum_r[i]).sum::<f64>() / (3.0 * m);
            if mr > 0.0 {
                (s / (3.0 * m)).sqrt() / mr
            } else {
                0.0
            }
        } else {
            s / (3.0 * m)
        }
    };
    Some(Metrics {
        rel_rmse: (se.iter().sum::<f64>() / (3 * n) as f64).sqrt() / mean_r,
        rel_mse: rel.iter().sum::<f64>() / (3 * n) as f64,
        rel_rmse_trimmed: trimmed(&se, true),
        rel_mse_trimmed: trimmed(&rel, false),
    })
}

/// One photon budget of the study.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Point {
    /// Photons emitted.
    pub photons: u64,
    /// Wall seconds per phase (trace, reconstruct, mesh, render).
    pub seconds: PhaseSeconds,
    /// Sum of the four phases.
    pub total_seconds: f64,
    /// Peak resident memory of the process after this budget, bytes (monotone: the peak
    /// of the whole run so far).
    pub peak_rss_bytes: u64,
    /// Stored hits.
    pub hits: u64,
    /// Bytes of the stored solution.
    pub solution_bytes: u64,
    /// The metrics against the reference.
    #[serde(flatten)]
    pub metrics: Metrics,
    /// The split-half estimate of the solution's relative standard error of E (no
    /// reference needed; variance only).
    pub estimated_rel_std_error: Option<f64>,
    /// `rel_rmse` with the references' own noise removed (with two references; see
    /// [`noise_corrected`]).
    pub rel_rmse_noise_corrected: Option<f64>,
}

/// One point of the reference renderer's own curve.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ReferencePoint {
    /// Samples per pixel.
    pub spp: u32,
    /// Wall seconds of the render (BVH build included).
    pub seconds: f64,
    /// The metrics against the reference.
    #[serde(flatten)]
    pub metrics: Metrics,
    /// `rel_rmse` with the references' own noise removed (with two references).
    pub rel_rmse_noise_corrected: Option<f64>,
}

/// Where the reference image came from.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ReferenceSource {
    /// The file given with `--reference`, if any.
    pub file: Option<String>,
    /// When rendered here: samples per pixel, seed and seconds.
    pub rendered_spp: Option<u32>,
    /// Seed of the rendered reference.
    pub rendered_seed: Option<u64>,
    /// Seconds to render it.
    pub rendered_seconds: Option<f64>,
    /// Seed of the reference-curve renders (independent of the rendered reference).
    pub curve_seed: u64,
    /// A second, independent reference (`--reference2`): the study compares against the
    /// mean of the two.
    pub second_file: Option<String>,
    /// Relative RMS noise of the reference used (the mean of the two), estimated from their
    /// difference; `None` with one reference.
    pub noise_rel_rmse: Option<f64>,
}

/// The report (`report.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// Scene file.
    pub scene: String,
    /// The camera.
    pub camera: Camera,
    /// Samples per pixel of the renders from stored solutions.
    pub render_spp: u32,
    /// Where the reference came from.
    pub reference: ReferenceSource,
    /// One point per photon budget.
    pub points: Vec<Point>,
    /// The reference path tracer's error against run time.
    pub reference_curve: Vec<ReferencePoint>,
    /// Worker threads.
    pub threads: usize,
    /// Messages (how the reference was made, where the error stops falling).
    pub notes: Vec<String>,
}

/// Inputs of the study.
#[derive(Debug, Clone)]
pub struct Study {
    /// Photon budgets.
    pub photons: Vec<u64>,
    /// The camera.
    pub camera: Camera,
    /// Samples per pixel of the renders from stored solutions.
    pub render_spp: u32,
    /// Samples per pixel of the reference curve.
    pub curve_spp: Vec<u32>,
    /// Samples per pixel of a reference made here (without `reference`).
    pub reference_spp: u32,
    /// The reference image, if given.
    pub reference: Option<(PathBuf, Image)>,
    /// A second reference of the same camera rendered independently (another seed), if
    /// given; needs `reference`.
    pub reference2: Option<(PathBuf, Image)>,
    /// Seed of the solutions and renders.
    pub seed: u64,
    /// Work folder (solutions are made and deleted under it).
    pub work: PathBuf,
}

/// Runs the study on `scene` (named `scene_name` in the report). `progress` receives one
/// line per step.
///
/// # Errors
/// Camera, solve, storage or size-mismatch errors, as text.
pub fn run_study(
    scene: &Scene,
    scene_name: &str,
    study: Study,
    progress: &mut dyn FnMut(&str),
) -> Result<Report, String> {
    PinholeCamera::new(&study.camera)?;
    let mut notes = Vec::new();
    let reference_seed = study.seed.wrapping_add(1_000_003);
    let curve_seed = study.seed.wrapping_add(2_000_003);
    let (reference, source) = match study.reference {
        Some((path, img)) => {
            if img.width != study.camera.width || img.height != study.camera.height {
                return Err(format!(
                    "{}: {}x{} pixels, but the camera is {}x{}",
                    path.display(),
                    img.width,
                    img.height,
                    study.camera.width,
                    study.camera.height
                ));
            }
            let mut source = ReferenceSource {
                file: Some(path.display().to_string()),
                rendered_spp: None,
                rendered_seed: None,
                rendered_seconds: None,
                curve_seed,
                second_file: None,
                noise_rel_rmse: None,
            };
            match study.reference2 {
                Some((path2, img2)) => {
                    let (mean, noise) = combine_references(&img, &img2).ok_or_else(|| {
                        format!(
                            "{} and {}: the two references differ in size or are black",
                            path.display(),
                            path2.display()
                        )
                    })?;
                    let msg = format!(
                        "two references: comparing against their mean, whose own noise (estimated from their difference) is {noise:.4} rel RMSE; rel_rmse_noise_corrected removes it"
                    );
                    progress(&msg);
                    notes.push(msg);
                    source.second_file = Some(path2.display().to_string());
                    source.noise_rel_rmse = Some(noise);
                    (mean, source)
                }
                None => (img, source),
            }
        }
        None => {
            let msg = format!(
                "no --reference given: rendering one with the reference path tracer at {} spp (seed {reference_seed}); the reference curve uses the independent seed {curve_seed}",
                study.reference_spp
            );
            progress(&msg);
            notes.push(msg);
            let t = Instant::now();
            let (img, st) = render_reference(
                scene,
                &study.camera,
                ReferenceParams {
                    spp: study.reference_spp,
                    seed: reference_seed,
                    ..Default::default()
                },
            )?;
            notes.extend(st.warnings);
            (
                img,
                ReferenceSource {
                    file: None,
                    rendered_spp: Some(study.reference_spp),
                    rendered_seed: Some(reference_seed),
                    rendered_seconds: Some(t.elapsed().as_secs_f64()),
                    curve_seed,
                    second_file: None,
                    noise_rel_rmse: None,
                },
            )
        }
    };
    let noise = source.noise_rel_rmse;
    std::fs::create_dir_all(&study.work).map_err(|e| format!("{}: {e}", study.work.display()))?;
    let mut points = Vec::new();
    let mut params = SolveParams::default();
    params.trace.seed = study.seed;
    for (k, &photons) in study.photons.iter().enumerate() {
        let dir = study.work.join(format!("budget-{k}-{photons}"));
        let _ = std::fs::remove_dir_all(&dir);
        let st = solve::solve(
            scene,
            &params,
            &dir,
            Budget::All { count: photons },
            Vec::new(),
        )
        .map_err(|e| e.to_string())?;
        let sol = LoadedVersion::open(&dir).map_err(|e| e.to_string())?;
        let t = Instant::now();
        let img = sol.render(&RenderRequest {
            camera: study.camera.clone(),
            spp: study.render_spp,
            seed: study.seed,
            view: View::Beauty,
        })?;
        let render_s = t.elapsed().as_secs_f64();
        let m = metrics(&img, &reference).ok_or("the reference is black")?;
        let mut seconds = st.seconds.clone();
        seconds.render = render_s;
        let total = seconds.trace + seconds.reconstruct + seconds.mesh + seconds.render;
        progress(&format!(
            "{photons} photons: {total:.2} s, rel RMSE {:.4} (trimmed {:.4}), relMSE {:.5}",
            m.rel_rmse, m.rel_rmse_trimmed, m.rel_mse
        ));
        points.push(Point {
            photons,
            seconds,
            total_seconds: total,
            peak_rss_bytes: peak_rss_bytes(),
            hits: st.hits,
            solution_bytes: st.solution_bytes,
            metrics: m,
            estimated_rel_std_error: st
                .error_estimate
                .as_ref()
                .filter(|e| e.sides > 0)
                .map(|e| e.rel_std_error),
            rel_rmse_noise_corrected: noise.map(|n| noise_corrected(m.rel_rmse, n)),
        });
        drop(sol);
        let _ = std::fs::remove_dir_all(&dir);
    }
    let mut curve = Vec::new();
    for &spp in &study.curve_spp {
        let t = Instant::now();
        let (img, _) = render_reference(
            scene,
            &study.camera,
            ReferenceParams {
                spp,
                seed: curve_seed,
                ..Default::default()
            },
        )?;
        let seconds = t.elapsed().as_secs_f64();
        let m = metrics(&img, &reference).ok_or("the reference is black")?;
        progress(&format!(
            "reference tracer {spp} spp: {seconds:.2} s, rel RMSE {:.4}",
            m.rel_rmse
        ));
        curve.push(ReferencePoint {
            spp,
            seconds,
            metrics: m,
            rel_rmse_noise_corrected: noise.map(|n| noise_corrected(m.rel_rmse, n)),
        });
    }
    let raw: Vec<(u64, f64)> = points
        .iter()
        .map(|p| (p.photons, p.metrics.rel_rmse))
        .collect();
    if let Some(n) = floor_note(&raw, "rel RMSE") {
        notes.push(n);
    }
    let corrected: Vec<(u64, f64)> = points
        .iter()
        .filter_map(|p| Some((p.photons, p.rel_rmse_noise_corrected?)))
        .collect();
    if let Some(n) = floor_note(&corrected, "noise-corrected rel RMSE") {
        notes.push(n);
    }
    Ok(Report {
        scene: scene_name.to_string(),
        camera: study.camera,
        render_spp: study.render_spp,
        reference: source,
        points,
        reference_curve: curve,
        threads: rayon::current_num_threads(),
        notes,
    })
}

/// The mean of two independent references of one camera, and the relative RMS noise of
/// that mean: `sqrt(mean((a - b)^2) / 4) / mean((a + b) / 2)`. For independent unbiased
/// estimates with per-pixel variance s^2, `E (a - b)^2 = 2 s^2` and the mean has variance
/// `s^2 / 2`. `None` when the sizes differ or the mean is black.
pub fn combine_references(a: &Image, b: &Image) -> Option<(Image, f64)> {
    if a.width != b.width || a.height != b.height || a.pixels.is_empty() {
        return None;
    }
    let mut mean = a.clone();
    let (mut sq, mut sum) = (0.0f64, 0.0f64);
    for (m, q) in mean.pixels.iter_mut().zip(&b.pixels) {
        for c in 0..3 {
            let (x, y) = (m[c] as f64, q[c] as f64);
            sq += (x - y) * (x - y);
            sum += 0.5 * (x + y);
            m[c] = (0.5 * (x + y)) as f32;
        }
    }
    let n = (3 * a.pixels.len()) as f64;
    let mean_r = sum / n;
    // Guard: the division needs a non-black mean; both sums are finite for finite images.
    if !(mean_r > 0.0 && sq.is_finite()) {
        return None;
    }
    Some((mean, (sq / n / 4.0).sqrt() / mean_r))
}

/// The rel RMSE against the true image, from `rel_rmse` against a reference with relative
/// RMS noise `noise` (independent of the image): `E |x - r|^2 = |x - r_true|^2 + noise^2`,
/// so `sqrt(max(0, rel_rmse^2 - noise^2))`. Clamped at 0 where the noise estimate exceeds
/// the measured error (the difference is then below what the references resolve).
pub fn noise_corrected(rel_rmse: f64, noise: f64) -> f64 {
    (rel_rmse * rel_rmse - noise * noise).max(0.0).sqrt()
}

/// Where the error stops falling: the earliest budget from which every further photon
/// increase (3x steps) lowers the error by less than 10 %, with the local slopes.
/// `points` are (photons, error); `what` names the error in the note.
pub fn floor_note(points: &[(u64, f64)], what: &str) -> Option<String> {
    let mut slopes = Vec::new();
    for w in points.windows(2) {
        let ((pa, ea), (pb, eb)) = (w[0], w[1]);
        // Guard: logs of positive values only.
        if pa > 0 && pb > pa && ea > 0.0 && eb > 0.0 {
            let s = (eb / ea).ln() / (pb as f64 / pa as f64).ln();
            slopes.push((pa, pb, s, eb / ea));
        }
    }
    if slopes.is_empty() {
        return None;
    }
    let text: Vec<String> = slopes
        .iter()
        .map(|(a, b, s, _)| format!("{a}->{b}: slope {s:.2}"))
        .collect();
    // The floor starts at the earliest budget from which every later step gains < 10 %.
    let start = slopes
        .iter()
        .rposition(|(_, _, _, r)| *r <= 0.9)
        .map_or(0, |i| i + 1);
    let floor = slopes.get(start);
    Some(match floor {
        Some((a, _, _, _)) => format!(
            "log-log slopes of {what} against photons: {}; the error stops falling (less than 10% per step) from about {a} photons: the floor (kernel bias, or the reference's own noise where it is not removed)",
            text.join(", ")
        ),
        None => format!(
            "log-log slopes of {what} against photons: {}; no floor reached within the budgets",
            text.join(", ")
        ),
    })
}

/// The plot of a report: rel RMSE against total seconds, log-log, both curves (and the
/// trimmed photonstore curve dashed), as SVG.
///
/// # Errors
/// The plot backend's message.
pub fn plot(report: &Report) -> Result<String, String> {
    use super::plot::{Series, log_log_svg};
    let label = |n: u64| format!("{:.0e}", n as f64).replace("e", "e");
    let mut series = vec![
        Series {
            label: format!("photonstore, {} spp render", report.render_spp),
            colour: [200, 40, 40],
            points: report
                .points
                .iter()
                .map(|p| (p.total_seconds, p.metrics.rel_rmse))
                .collect(),
            point_labels: report.points.iter().map(|p| label(p.photons)).collect(),
            dashed: false,
        },
        Series {
            label: "photonstore, worst 0.1% px removed".into(),
            colour: [240, 150, 60],
            points: report
                .points
                .iter()
                .map(|p| (p.total_seconds, p.metrics.rel_rmse_trimmed))
                .collect(),
            point_labels: Vec::new(),
            dashed: true,
        },
        Series {
            label: "reference path tracer (spp)".into(),
            colour: [40, 80, 200],
            points: report
                .reference_curve
                .iter()
                .map(|p| (p.seconds, p.metrics.rel_rmse))
                .collect(),
            point_labels: report
                .reference_curve
                .iter()
                .map(|p| format!("{}", p.spp))
                .collect(),
            dashed: false,
        },
    ];
    if report.reference.noise_rel_rmse.is_some() {
        series.push(Series {
            label: "photonstore, reference noise removed".into(),
            colour: [120, 20, 120],
            points: report
                .points
                .iter()
                .filter_map(|p| Some((p.total_seconds, p.rel_rmse_noise_corrected?)))
                .filter(|q| q.1 > 0.0)
                .collect(),
            point_labels: Vec::new(),
            dashed: true,
        });
    }
    let name = Path::new(&report.scene)
        .file_name()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    log_log_svg(
        &format!("error against run time: {name}"),
        "wall seconds (trace+reconstruct+mesh+render)",
        "relative RMSE vs reference",
        &series,
        900,
        600,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_of_known_images() {
        let mut r = Image::new(10, 100);
        for p in &mut r.pixels {
            *p = [1.0, 1.0, 1.0];
        }
        let mut x = r.clone();
        assert_eq!(metrics(&x, &r).unwrap().rel_rmse, 0.0);
        // One pixel of 1000 off by 10: rmse sqrt(100/1000), gone once trimmed.
        x.pixels[3] = [11.0, 11.0, 11.0];
        let m = metrics(&x, &r).unwrap();
        assert!((m.rel_rmse - 0.1f64.sqrt()).abs() < 1e-12);
        assert!((m.rel_mse - 100.0 / 1.01 / 1000.0).abs() < 1e-9);
        assert_eq!(m.rel_rmse_trimmed, 0.0);
        assert_eq!(m.rel_mse_trimmed, 0.0);
        assert!(metrics(&x, &Image::new(10, 100)).is_none());
    }

    #[test]
    fn two_noisy_references_estimate_their_noise_and_it_can_be_removed() {
        // Truth 1 everywhere; a and b add independent noise of standard deviation 0.2, the
        // image under test has a bias of 0.05: rel RMSE against the mean reference is
        // sqrt(0.05^2 + 0.2^2 / 2), and removing the estimated noise leaves about 0.05.
        let (w, h) = (200, 200);
        let mut rng = crate::geom::rng::Rng::new(5, 0, 0);
        let mut noisy = || {
            let mut im = Image::new(w, h);
            for p in &mut im.pixels {
                for c in p.iter_mut() {
                    // Uniform noise on [-a, a] has standard deviation a / sqrt(3).
                    *c = 1.0 + (rng.next_f32() * 2.0 - 1.0) * 0.2 * 3f32.sqrt();
                }
            }
            im
        };
        let (a, b) = (noisy(), noisy());
        let (mean, noise) = combine_references(&a, &b).unwrap();
        assert!((noise - 0.2 / 2f64.sqrt()).abs() < 0.003, "noise {noise}");
        let mut x = Image::new(w, h);
        for p in &mut x.pixels {
            *p = [1.05; 3];
        }
        let m = metrics(&x, &mean).unwrap();
        let expected = (0.05f64 * 0.05 + 0.02).sqrt();
        assert!((m.rel_rmse - expected).abs() < 0.004, "{}", m.rel_rmse);
        let c = noise_corrected(m.rel_rmse, noise);
        assert!((c - 0.05).abs() < 0.01, "corrected {c}");
        assert_eq!(noise_corrected(0.1, 0.2), 0.0);
        assert!(combine_references(&a, &Image::new(w, h + 1)).is_none());
        assert!(combine_references(&Image::new(w, h), &Image::new(w, h)).is_none());
    }

    #[test]
    fn the_floor_note_finds_where_the_error_stops_falling() {
        let pts = [
            (1000, 0.4),
            (3000, 0.25),
            (10000, 0.15),
            (30000, 0.14),
            (100000, 0.139),
        ];
        let n = floor_note(&pts, "rel RMSE").unwrap();
        assert!(n.contains("from about 10000 photons"), "{n}");
        let falling = [(1000, 0.4), (3000, 0.23), (10000, 0.13)];
        assert!(floor_note(&falling, "x").unwrap().contains("no floor"));
        assert!(floor_note(&[(1000, 0.1)], "x").is_none());
    }
}
