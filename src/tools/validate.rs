//! `photonstore validate`: a validation set of cameras per scene, scored against the
//! reference path tracer, for the paper's method and ours side by side.
//!
//! A set (`docs/validation/*.json`) names a scene, an image size, the reference's samples
//! per pixel and two seeds, and its cameras: most drawn at random with a seed
//! ([`draw_cameras`]: an eye in the scene's free space looking at a random visible surface
//! point), a few placed by hand (a contact line, a grazing view along a wall, a close-up,
//! one looking up at a light). Each camera gets two independent references from the path
//! tracer, cached under `--refs-dir` by scene, camera, spp and seed (they are expensive and
//! never committed). Every method solves the scene once (one stored solution, as the
//! product serves it) and renders every camera from it. Per camera ([`score`]):
//!
//! * `rel_rmse` against the mean of the two references, and with the references' own noise
//!   removed (`converge --reference2`'s correction: `sqrt(max(0, e^2 - noise^2))`);
//! * the same of 4x4-pixel block means (noise of the block means estimated alike), which
//!   reads bias (dark bands, blotches) through the reference's pixel noise;
//! * the ratio of the image means, and the 1st and 99th percentiles of the block ratios.
//!
//! The report gives median, 90th percentile and worst over the cameras, per method, and an
//! error map (PNG) of the worst camera: ours, the reference, and the block ratio in colour.

#![expect(
    clippy::neg_cmp_op_on_partial_ord,
    reason = "NaN-safe guards: `!(x > 0.0)` is also true for NaN, `x <= 0.0` is not"
)]

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::geom::rng::Rng;
use crate::geom::sampling::square_to_uniform_sphere;
use crate::pipeline::params::DirectLight;
use crate::pipeline::render::{Image, PinholeCamera, RenderContext, RenderParams};
use crate::pipeline::trace::Budget;
use crate::reference::{ReferenceParams, render_reference};
use crate::scene::accel::SceneAccel;
use crate::scene::{Camera, Scene};
use crate::service::solve::{self, SolveParams};
use crate::tools::converge::combine_references;

/// Changes whenever the path tracer's estimator changes, so that cached references made
/// by an older one are not reused (the `-r` part of every reference's file name).
pub const REFERENCE_REVISION: u32 = 1;

/// Side of the pixel blocks of the block metrics.
pub const BLOCK: usize = 4;

/// One camera of a validation set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValidationCamera {
    /// Unique within the set; names the cached references.
    pub name: String,
    /// `random` (drawn by [`draw_cameras`]) or `hand` (placed for a purpose).
    pub kind: String,
    /// What a hand-placed camera looks at.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    /// Eye, metres.
    pub eye: DVec3,
    /// Point looked at, metres.
    pub look: DVec3,
    /// Up direction.
    pub up: DVec3,
    /// Vertical field of view, degrees.
    pub fov_deg: f64,
}

/// A validation set: a scene, how its references are made, and its cameras.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValidationSet {
    /// The scene file, relative to the crate's root (where the command runs).
    pub scene: String,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Samples per pixel of each reference.
    pub reference_spp: u32,
    /// Seeds of the two references (independent images).
    pub reference_seeds: [u64; 2],
    /// Photons of the solution (default of `--photons`).
    pub photons: u64,
    /// Samples per pixel of the renders from the solution (default of `--spp`).
    pub spp: u32,
    /// Seed of the random cameras.
    pub camera_seed: u64,
    /// The scene's up direction for the random cameras.
    pub up: DVec3,
    /// The cameras.
    pub cameras: Vec<ValidationCamera>,
}

impl ValidationCamera {
    /// The camera at the set's image size.
    pub fn camera(&self, width: u32, height: u32) -> Camera {
        Camera {
            eye: self.eye,
            look: self.look,
            up: self.up,
            fov_deg: self.fov_deg,
            width,
            height,
        }
    }
}

/// Draws `count` cameras at random (seed `seed`): an eye uniform in the scene's bounding
/// box shrunk by 5%, kept when it stands in free space (of 26 rays from it, at least half
/// hit something, under a fifth hit the back of a face, none nearer than 3% of the box's
/// diagonal: not inside an object, not against a wall), looking along a uniform random
/// direction at the first surface it meets, when that is farther than the clearance and
/// the view is not within 18 degrees of `up`; field of view uniform in [40, 70] degrees.
/// Deterministic in `seed`; gives fewer cameras when the scene offers no free space.
pub fn draw_cameras(
    scene: &Scene,
    accel: &SceneAccel,
    count: usize,
    seed: u64,
    up: DVec3,
) -> Vec<ValidationCamera> {
    let Some((lo, hi)) = scene.bbox() else {
        return Vec::new();
    };
    let diag = (hi - lo).length();
    let clearance = 0.03 * diag;
    let (lo_in, hi_in) = (lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo));
    let up = up.normalize_or_zero();
    let probe_dirs: Vec<DVec3> = {
        let mut r = Rng::new(seed, u64::MAX, 0);
        (0..26)
            .map(|_| square_to_uniform_sphere(r.next_2d_f64()))
            .collect()
    };
    let free = |p: DVec3| -> bool {
        let (mut hits, mut backs) = (0, 0);
        for &d in &probe_dirs {
            if let Some(h) = accel.closest_hit(scene, p, d, 0.0, f64::INFINITY) {
                if h.t < clearance {
                    return false;
                }
                hits += 1;
                backs += usize::from(!h.front);
            }
        }
        2 * hits >= probe_dirs.len() && 5 * backs < probe_dirs.len()
    };
    let mut out = Vec::new();
    let mut rng = Rng::new(seed, 0, 0);
    for _attempt in 0..20_000 {
        if out.len() >= count {
            break;
        }
        let u = DVec3::new(rng.next_f64(), rng.next_f64(), rng.next_f64());
        let eye = lo_in + (hi_in - lo_in) * u;
        if !free(eye) {
            continue;
        }
        let mut look = None;
        for _ in 0..64 {
            let d = square_to_uniform_sphere(rng.next_2d_f64());
            if d.dot(up).abs() > 0.95 {
                continue;
            }
            if let Some(h) = accel.closest_hit(scene, eye, d, 0.0, f64::INFINITY)
                && h.t > clearance
            {
                look = Some(h.point);
                break;
            }
        }
        let Some(look) = look else { continue };
        let fov = 40.0 + 30.0 * rng.next_f64();
        out.push(ValidationCamera {
            name: format!("random-{:02}", out.len()),
            kind: "random".into(),
            note: None,
            eye: round_vec(eye, diag),
            look: round_vec(look, diag),
            up,
            fov_deg: (fov * 10.0).round() / 10.0,
        });
    }
    out
}

/// `v` rounded to a power of ten near 1e-5 of the scene's diagonal (readable set files).
fn round_vec(v: DVec3, diag: f64) -> DVec3 {
    // Guard: a positive finite diagonal (a bounding box exists); else no rounding.
    if !(diag > 0.0 && diag.is_finite()) {
        return v;
    }
    let e = (diag * 1e-5).log10().floor() as i32;
    // Dividing by an exact power of ten (not multiplying by 10^-k) prints shortest.
    if e < 0 {
        let k = 10f64.powi(-e);
        (v * k).round() / k
    } else {
        let k = 10f64.powi(e);
        (v / k).round() * k
    }
}

/// The scores of one camera (see the module documentation).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraScore {
    /// The camera's name.
    pub name: String,
    /// `random` or `hand`.
    pub kind: String,
    /// rel RMSE against the mean reference, pixels.
    pub rel_rmse: f64,
    /// The same with the references' noise removed.
    pub rel_rmse_nc: f64,
    /// rel RMSE of 4x4 block means.
    pub block_rel_rmse: f64,
    /// The same with the block means' reference noise removed.
    pub block_rel_rmse_nc: f64,
    /// Mean of our image over the reference's (all channels).
    pub mean_ratio: f64,
    /// 1st percentile of the block ratios (blocks brighter than 5% of the mean).
    pub block_ratio_p01: f64,
    /// 99th percentile of the block ratios.
    pub block_ratio_p99: f64,
    /// Relative RMS noise of the mean reference, pixels.
    pub reference_noise: f64,
    /// The same of its block means.
    pub block_reference_noise: f64,
    /// Seconds of the render from the stored solution.
    pub render_seconds: f64,
}

/// Block means (`BLOCK` x `BLOCK` pixels; a partial last row or column is dropped).
fn block_means(img: &Image) -> Image {
    let (bw, bh) = (img.width as usize / BLOCK, img.height as usize / BLOCK);
    let mut out = Image::new(bw.max(1) as u32, bh.max(1) as u32);
    if bw == 0 || bh == 0 {
        return out;
    }
    let w = img.width as usize;
    for by in 0..bh {
        for bx in 0..bw {
            let mut s = [0.0f64; 3];
            for y in by * BLOCK..(by + 1) * BLOCK {
                for x in bx * BLOCK..(bx + 1) * BLOCK {
                    let p = img.pixels[y * w + x];
                    for c in 0..3 {
                        s[c] += p[c] as f64;
                    }
                }
            }
            out.pixels[by * bw + bx] = s.map(|v| (v / (BLOCK * BLOCK) as f64) as f32);
        }
    }
    out
}

/// `sqrt(mean((x - r)^2)) / mean(r)` over all channels; `None` for a black reference.
fn rel_rmse(x: &Image, r: &Image) -> Option<f64> {
    let (mut se, mut sr) = (0.0f64, 0.0f64);
    for (p, q) in x.pixels.iter().zip(&r.pixels) {
        for c in 0..3 {
            let d = p[c] as f64 - q[c] as f64;
            se += d * d;
            sr += q[c] as f64;
        }
    }
    let n = (3 * r.pixels.len()) as f64;
    // Guard: a black (or empty) reference has no relative error.
    if !(sr > 0.0) {
        return None;
    }
    Some((se / n).sqrt() / (sr / n))
}

/// Nearest-rank percentile `q` in [0, 1] of `v` (sorted here); 0 for none.
pub fn percentile(v: &[f64], q: f64) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return 0.0;
    }
    s.sort_by(f64::total_cmp);
    let k = ((q * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1;
    s[k]
}

/// Scores image `x` against the two references `a` and `b` of its camera.
///
/// # Errors
/// Sizes differ, or the references are black.
pub fn score(x: &Image, a: &Image, b: &Image) -> anyhow::Result<CameraScore> {
    anyhow::ensure!(
        x.width == a.width && x.height == a.height,
        "the image is {}x{}, the references {}x{}",
        x.width,
        x.height,
        a.width,
        a.height
    );
    let (r, noise) =
        combine_references(a, b).context("the two references differ in size or are black")?;
    let e = rel_rmse(x, &r).context("black reference")?;
    let (bx, ba, bb) = (block_means(x), block_means(a), block_means(b));
    let (br, bnoise) = combine_references(&ba, &bb).context("black reference blocks")?;
    let be = rel_rmse(&bx, &br).context("black reference")?;
    let sum = |im: &Image| im.mean().iter().sum::<f64>();
    let mean_r = sum(&r);
    let lum = |p: &[f32; 3]| p.iter().map(|&c| c as f64).sum::<f64>();
    let floor = 0.05 * 3.0 * (mean_r / 3.0);
    let ratios: Vec<f64> = bx
        .pixels
        .iter()
        .zip(&br.pixels)
        .filter(|(_, q)| lum(q) > floor)
        .map(|(p, q)| lum(p) / lum(q))
        .collect();
    let nc = crate::tools::converge::noise_corrected;
    Ok(CameraScore {
        rel_rmse: e,
        rel_rmse_nc: nc(e, noise),
        block_rel_rmse: be,
        block_rel_rmse_nc: nc(be, bnoise),
        // Guard: mean_r > 0, or combine_references would have refused.
        mean_ratio: sum(x) / mean_r,
        block_ratio_p01: percentile(&ratios, 0.01),
        block_ratio_p99: percentile(&ratios, 0.99),
        reference_noise: noise,
        block_reference_noise: bnoise,
        ..CameraScore::default()
    })
}

/// Median, 90th percentile and worst of one score over the cameras.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    /// Median.
    pub median: f64,
    /// 90th percentile (nearest rank).
    pub p90: f64,
    /// Largest.
    pub worst: f64,
}

impl Spread {
    /// The spread of `v`.
    pub fn of(v: &[f64]) -> Spread {
        Spread {
            median: percentile(v, 0.5),
            p90: percentile(v, 0.9),
            worst: v.iter().copied().fold(0.0, f64::max),
        }
    }
}

/// One method's scores over the set.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MethodReport {
    /// The method (`--direct`).
    pub method: String,
    /// Seconds of the solve (trace, reconstruct, mesh).
    pub solve_seconds: f64,
    /// Photons emitted.
    pub photons: u64,
    /// Per camera.
    pub cameras: Vec<CameraScore>,
    /// Over the cameras: noise-corrected rel RMSE.
    pub rel_rmse_nc: Spread,
    /// Over the cameras: noise-corrected rel RMSE of 4x4 blocks.
    pub block_rel_rmse_nc: Spread,
    /// Over the cameras: |mean ratio - 1|.
    pub mean_ratio_error: Spread,
    /// The camera with the largest noise-corrected rel RMSE.
    pub worst_camera: String,
}

/// The report of one run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// The set file.
    pub set: String,
    /// The scene file.
    pub scene: String,
    /// Image size.
    pub width: u32,
    /// Image size.
    pub height: u32,
    /// Samples per pixel of the renders.
    pub spp: u32,
    /// Samples per pixel of each reference, and their seeds.
    pub reference_spp: u32,
    /// Seeds of the two references.
    pub reference_seeds: [u64; 2],
    /// Worker threads.
    pub threads: usize,
    /// One per method, in the order asked.
    pub methods: Vec<MethodReport>,
}

/// What `--direct` names: the solve parameters of a method.
///
/// # Errors
/// An unknown method.
pub fn method_params(method: &str, base: &SolveParams) -> anyhow::Result<SolveParams> {
    let direct =
        DirectLight::parse(method).map_err(|e| anyhow::anyhow!("--direct {method}: {e}"))?;
    let mut p = base.clone();
    p.reconstruct.direct = direct;
    Ok(p)
}

/// `photonstore validate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The validation set (JSON; see docs/validation/). With --draw it is written.
    pub set: PathBuf,
    /// Draw this many random cameras into SET (keeping its hand-placed ones), then stop.
    #[arg(long)]
    pub draw: Option<usize>,
    /// With --draw: the scene (a new set; an existing set keeps its own).
    #[arg(long)]
    pub scene: Option<String>,
    /// With --draw: the scene's up direction x,y,z (a new set).
    #[arg(long, value_parser = crate::cli::parse_vec3, allow_hyphen_values = true)]
    pub up: Option<DVec3>,
    /// With --draw: the random cameras' seed.
    #[arg(long, default_value_t = 1)]
    pub camera_seed: u64,
    /// With --draw: image width and height of a new set.
    #[arg(long, num_args = 2, value_names = ["W", "H"])]
    pub size: Option<Vec<u32>>,
    /// Photons (default: the set's).
    #[arg(long)]
    pub photons: Option<f64>,
    /// Samples per pixel of the renders (default: the set's).
    #[arg(long)]
    pub spp: Option<u32>,
    /// Samples per pixel of the references (default: the set's).
    #[arg(long)]
    pub reference_spp: Option<u32>,
    /// Where references are cached (git-ignored).
    #[arg(long, default_value = "target/validation-refs")]
    pub refs_dir: PathBuf,
    /// Render the missing references, then stop.
    #[arg(long)]
    pub references_only: bool,
    /// Methods to score, comma-separated: `density` (the paper's: every hit into the
    /// kernel estimate), `exact` (direct light with shadow rays at the grid points, the
    /// density estimate for the rest).
    #[arg(long, default_value = "density,exact")]
    pub direct: String,
    /// Only these cameras (comma-separated names).
    #[arg(long)]
    pub only: Option<String>,
    /// Report JSON.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Report as a Markdown table.
    #[arg(long)]
    pub markdown: Option<PathBuf>,
    /// Error map of the worst camera of the last method (PNG).
    #[arg(long)]
    pub error_map: Option<PathBuf>,
    /// Seed of the solutions and renders.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// Reads a set file.
///
/// # Errors
/// Unreadable or invalid JSON, duplicate camera names.
pub fn read_set(path: &Path) -> anyhow::Result<ValidationSet> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let set: ValidationSet = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a validation set", path.display()))?;
    let mut names = std::collections::HashSet::new();
    for c in &set.cameras {
        anyhow::ensure!(
            names.insert(&c.name),
            "{}: camera '{}' twice",
            path.display(),
            c.name
        );
        c.camera(set.width, set.height)
            .validate()
            .map_err(|e| anyhow::anyhow!("{}: camera '{}': {e}", path.display(), c.name))?;
    }
    Ok(set)
}

/// The cache file of one reference: scene stem, a checksum of the scene's JSON and the
/// camera, camera name, spp, seed and [`REFERENCE_REVISION`].
pub fn reference_path(
    dir: &Path,
    set: &ValidationSet,
    scene: &Scene,
    cam: &ValidationCamera,
    spp: u32,
    seed: u64,
) -> PathBuf {
    let stem = Path::new(&set.scene)
        .file_stem()
        .map_or("scene".into(), |s| s.to_string_lossy().to_string());
    let key = format!(
        "{}|{}|{}x{}",
        crate::scene::json::to_string(scene),
        serde_json::to_string(cam).unwrap_or_default(),
        set.width,
        set.height
    );
    // FNV-1a, 64 bits: a cache key, not a checksum of stored data.
    let sum = key.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    });
    dir.join(format!(
        "{stem}-{:08x}-{}-{spp}spp-s{seed}-r{REFERENCE_REVISION}.exr",
        sum >> 32,
        cam.name
    ))
}

/// The two references of `cam`, rendered (and cached) where missing.
///
/// # Errors
/// Rendering, reading or writing a reference.
pub fn references(
    dir: &Path,
    set: &ValidationSet,
    scene: &Scene,
    cam: &ValidationCamera,
    spp: u32,
    progress: &mut dyn FnMut(&str),
) -> anyhow::Result<[Image; 2]> {
    let mut out = Vec::new();
    for &seed in &set.reference_seeds {
        let path = reference_path(dir, set, scene, cam, spp, seed);
        let img = if path.exists() {
            let b = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
            Image::from_exr(&b).with_context(|| format!("decoding {}", path.display()))?
        } else {
            let t = Instant::now();
            let (img, st) = render_reference(
                scene,
                &cam.camera(set.width, set.height),
                ReferenceParams {
                    spp,
                    seed,
                    ..ReferenceParams::default()
                },
            )
            .map_err(anyhow::Error::msg)?;
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            let tmp = path.with_extension("exr.tmp");
            std::fs::write(&tmp, img.to_exr()?)
                .with_context(|| format!("writing {}", tmp.display()))?;
            std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))?;
            progress(&format!(
                "reference {} seed {seed}: {spp} spp in {:.1} s{}",
                cam.name,
                t.elapsed().as_secs_f64(),
                if st.capped > 0 || st.non_finite > 0 {
                    format!(
                        " ({} capped, {} non-finite paths)",
                        st.capped, st.non_finite
                    )
                } else {
                    String::new()
                }
            ));
            img
        };
        out.push(img);
    }
    let b = out.pop().context("two seeds")?;
    let a = out.pop().context("two seeds")?;
    Ok([a, b])
}

/// Scores every camera of `set` for one method: solves `scene` once with `params` in
/// `work` (removed afterwards), renders each camera at `spp` and compares it with its
/// references. Returns the report and, per camera, our image (for the error map).
///
/// # Errors
/// Solve, render or reference errors.
#[expect(
    clippy::too_many_arguments,
    reason = "one method's scoring over a set: the set, its references and the method's settings"
)]
pub fn score_method(
    scene: &Scene,
    set: &ValidationSet,
    cameras: &[&ValidationCamera],
    refs: &[[Image; 2]],
    method: &str,
    params: &SolveParams,
    photons: u64,
    spp: u32,
    seed: u64,
    work: &Path,
    progress: &mut dyn FnMut(&str),
) -> anyhow::Result<(MethodReport, Vec<Image>)> {
    let _ = std::fs::remove_dir_all(work);
    let t = Instant::now();
    let st = solve::solve(
        scene,
        params,
        work,
        Budget::All { count: photons },
        Vec::new(),
    )?;
    let solve_seconds = t.elapsed().as_secs_f64();
    progress(&format!(
        "{method}: solved {photons} photons in {solve_seconds:.2} s"
    ));
    let sol = crate::service::solution::Solution::open(work)?;
    let accel = SceneAccel::new(&sol.scene);
    let ctx = RenderContext::new(
        &sol.scene,
        &accel,
        &sol,
        RenderParams {
            spp,
            seed,
            ..RenderParams::default()
        },
    );
    let mut scores = Vec::new();
    let mut images = Vec::new();
    for (cam, [a, b]) in cameras.iter().zip(refs) {
        let pin =
            PinholeCamera::new(&cam.camera(set.width, set.height)).map_err(anyhow::Error::msg)?;
        let t = Instant::now();
        let img = ctx.render(&pin);
        let render_seconds = t.elapsed().as_secs_f64();
        let mut s = score(&img, a, b).with_context(|| format!("camera {}", cam.name))?;
        s.name = cam.name.clone();
        s.kind = cam.kind.clone();
        s.render_seconds = render_seconds;
        progress(&format!(
            "{method} {}: rel RMSE {:.4} (noise-corrected {:.4}), 4x4 blocks {:.4} ({:.4}), mean ratio {:.4}",
            s.name, s.rel_rmse, s.rel_rmse_nc, s.block_rel_rmse, s.block_rel_rmse_nc, s.mean_ratio
        ));
        scores.push(s);
        images.push(img);
    }
    drop(ctx);
    drop(sol);
    let _ = std::fs::remove_dir_all(work);
    let col = |f: fn(&CameraScore) -> f64| scores.iter().map(f).collect::<Vec<f64>>();
    let worst_camera = scores
        .iter()
        .max_by(|a, b| a.rel_rmse_nc.total_cmp(&b.rel_rmse_nc))
        .map(|s| s.name.clone())
        .unwrap_or_default();
    Ok((
        MethodReport {
            method: method.to_string(),
            solve_seconds,
            photons: st.photons,
            rel_rmse_nc: Spread::of(&col(|s| s.rel_rmse_nc)),
            block_rel_rmse_nc: Spread::of(&col(|s| s.block_rel_rmse_nc)),
            mean_ratio_error: Spread::of(&col(|s| (s.mean_ratio - 1.0).abs())),
            cameras: scores,
            worst_camera,
        },
        images,
    ))
}

/// The error map of one camera: our image, the reference (the same exposure), and the
/// ratio of 4x4 block means (ours / reference; white 1, red up to 1.2 and more, blue down
/// to 0.8 and less, grey where the reference block is under 5% of the image mean).
///
/// # Errors
/// PNG encoding.
pub fn error_map(x: &Image, r: &Image) -> anyhow::Result<Vec<u8>> {
    use image::{Rgb, RgbImage};
    let (w, h) = (x.width as usize, x.height as usize);
    let label = 0usize;
    let mut out = RgbImage::from_pixel((3 * w + 8) as u32, (h + label) as u32, Rgb([0, 0, 0]));
    let k = r.auto_exposure();
    let to8 = |v: f32| crate::pipeline::render::image::srgb8(v as f64 * k);
    for y in 0..h {
        for xx in 0..w {
            let (p, q) = (x.pixels[y * w + xx], r.pixels[y * w + xx]);
            out.put_pixel(xx as u32, (y + label) as u32, Rgb(p.map(to8)));
            out.put_pixel((w + 4 + xx) as u32, (y + label) as u32, Rgb(q.map(to8)));
        }
    }
    let (bx, br) = (block_means(x), block_means(r));
    let bw = bx.width as usize;
    let lum = |p: &[f32; 3]| p.iter().map(|&c| c as f64).sum::<f64>();
    let floor = 0.05 * r.mean().iter().sum::<f64>();
    for y in 0..(h / BLOCK) * BLOCK {
        for xx in 0..(w / BLOCK) * BLOCK {
            let i = (y / BLOCK) * bw + xx / BLOCK;
            let (a, b) = (lum(&bx.pixels[i]), lum(&br.pixels[i]));
            let c = if b > floor {
                let t = ((a / b - 1.0) / 0.2).clamp(-1.0, 1.0);
                if t < 0.0 {
                    let g = (255.0 * (1.0 + t)) as u8;
                    [g, g, 255]
                } else {
                    let g = (255.0 * (1.0 - t)) as u8;
                    [255, g, g]
                }
            } else {
                [96, 96, 96]
            };
            out.put_pixel((2 * w + 8 + xx) as u32, (y + label) as u32, Rgb(c));
        }
    }
    let mut bytes = Vec::new();
    image::DynamicImage::ImageRgb8(out)
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .context("encoding the error map")?;
    Ok(bytes)
}

/// The report as Markdown: one table per method, then the spreads side by side.
pub fn markdown(report: &Report) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Validation: `{}`\n\n{} x {} pixels, {} spp from the stored solution; references: the path tracer at {} spp, seeds {} and {}, noise removed as `converge --reference2` does. {} threads.\n",
        report.scene,
        report.width,
        report.height,
        report.spp,
        report.reference_spp,
        report.reference_seeds[0],
        report.reference_seeds[1],
        report.threads
    );
    let _ = writeln!(
        s,
        "| method | photons | solve s | rel RMSE (nc) median / p90 / worst | 4x4 blocks (nc) median / p90 / worst | abs(mean ratio - 1) median / p90 / worst | worst camera |\n|---|---|---|---|---|---|---|"
    );
    for m in &report.methods {
        let f = |sp: &Spread| format!("{:.4} / {:.4} / {:.4}", sp.median, sp.p90, sp.worst);
        let _ = writeln!(
            s,
            "| {} | {} | {:.2} | {} | {} | {} | {} |",
            m.method,
            m.photons,
            m.solve_seconds,
            f(&m.rel_rmse_nc),
            f(&m.block_rel_rmse_nc),
            f(&m.mean_ratio_error),
            m.worst_camera
        );
    }
    for m in &report.methods {
        let _ = writeln!(
            s,
            "\n## `--direct {}`\n\n| camera | kind | rel RMSE | noise-corrected | 4x4 blocks | noise-corrected | mean ratio | block ratio p1 / p99 | reference noise (px / blocks) | render s |\n|---|---|---|---|---|---|---|---|---|---|",
            m.method
        );
        for c in &m.cameras {
            let _ = writeln!(
                s,
                "| {} | {} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} | {:.3} / {:.3} | {:.4} / {:.4} | {:.3} |",
                c.name,
                c.kind,
                c.rel_rmse,
                c.rel_rmse_nc,
                c.block_rel_rmse,
                c.block_rel_rmse_nc,
                c.mean_ratio,
                c.block_ratio_p01,
                c.block_ratio_p99,
                c.reference_noise,
                c.block_reference_noise,
                c.render_seconds
            );
        }
    }
    s
}

/// Runs `photonstore validate`.
///
/// # Errors
/// Bad arguments, unreadable files, solve and render errors.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut progress = |m: &str| eprintln!("validate: {m}");
    if let Some(count) = args.draw {
        return draw(&args, count);
    }
    let set = read_set(&args.set)?;
    let loaded = crate::scene::load_path(Path::new(&set.scene))
        .with_context(|| format!("loading {}", set.scene))?;
    let scene = loaded.scene;
    let only: Option<Vec<&str>> = args
        .only
        .as_deref()
        .map(|s| s.split(',').map(str::trim).collect());
    let cameras: Vec<&ValidationCamera> = set
        .cameras
        .iter()
        .filter(|c| only.as_ref().is_none_or(|o| o.contains(&c.name.as_str())))
        .collect();
    anyhow::ensure!(!cameras.is_empty(), "no cameras to score");
    let ref_spp = args.reference_spp.unwrap_or(set.reference_spp);
    let mut refs = Vec::new();
    for cam in &cameras {
        refs.push(references(
            &args.refs_dir,
            &set,
            &scene,
            cam,
            ref_spp,
            &mut progress,
        )?);
    }
    if args.references_only {
        progress(&format!("{} cameras have their references", cameras.len()));
        return Ok(());
    }
    let photons = match args.photons {
        Some(p) => {
            anyhow::ensure!(
                p.is_finite() && (1.0..=1e12).contains(&p),
                "--photons {p}: out of range"
            );
            p.round() as u64
        }
        None => set.photons,
    };
    let spp = args.spp.unwrap_or(set.spp);
    let mut params = SolveParams::default();
    params.trace.seed = args.seed;
    let mut report = Report {
        set: args.set.display().to_string(),
        scene: set.scene.clone(),
        width: set.width,
        height: set.height,
        spp,
        reference_spp: ref_spp,
        reference_seeds: set.reference_seeds,
        threads: rayon::current_num_threads(),
        methods: Vec::new(),
    };
    let mut last_images = Vec::new();
    for method in args.direct.split(',').map(str::trim) {
        let p = method_params(method, &params)?;
        let work = std::env::temp_dir().join(format!(
            "photonstore-validate-{}-{method}",
            std::process::id()
        ));
        let (m, images) = score_method(
            &scene,
            &set,
            &cameras,
            &refs,
            method,
            &p,
            photons,
            spp,
            args.seed,
            &work,
            &mut progress,
        )?;
        report.methods.push(m);
        last_images = images;
    }
    if let (Some(path), Some(m)) = (&args.error_map, report.methods.last()) {
        let i = m
            .cameras
            .iter()
            .position(|c| c.name == m.worst_camera)
            .unwrap_or(0);
        let (r, _) = combine_references(&refs[i][0], &refs[i][1]).context("black references")?;
        let c = &m.cameras[i];
        let title = format!(
            "{} {} --direct {}: ours, reference, 4x4 block ratio (blue 0.8, red 1.2); rel RMSE {:.4}",
            Path::new(&set.scene)
                .file_name()
                .map_or(String::new(), |f| f.to_string_lossy().to_string()),
            c.name,
            m.method,
            c.rel_rmse_nc
        );
        std::fs::write(path, error_map(&last_images[i], &r)?)
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("{}: {title}", path.display());
    }
    let text = serde_json::to_string_pretty(&report)?;
    if let Some(p) = &args.out {
        std::fs::write(p, &text).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(p) = &args.markdown {
        std::fs::write(p, markdown(&report)).with_context(|| format!("writing {}", p.display()))?;
    }
    print!("{}", markdown(&report));
    Ok(())
}

/// `--draw`: (re)draws the random cameras of a set, keeping its hand-placed ones.
fn draw(args: &Args, count: usize) -> anyhow::Result<()> {
    let mut set = if args.set.exists() {
        read_set(&args.set)?
    } else {
        let scene = args.scene.clone().context("a new set needs --scene")?;
        let size = args.size.clone().unwrap_or_else(|| vec![256, 256]);
        ValidationSet {
            scene,
            width: size[0],
            height: size[1],
            reference_spp: 1024,
            reference_seeds: [101, 202],
            photons: 1_000_000,
            spp: 16,
            camera_seed: args.camera_seed,
            up: args.up.unwrap_or(DVec3::Y),
            cameras: Vec::new(),
        }
    };
    set.camera_seed = args.camera_seed;
    let loaded = crate::scene::load_path(Path::new(&set.scene))
        .with_context(|| format!("loading {}", set.scene))?;
    let accel = SceneAccel::new(&loaded.scene);
    let drawn = draw_cameras(&loaded.scene, &accel, count, set.camera_seed, set.up);
    anyhow::ensure!(
        drawn.len() == count,
        "only {} of {count} cameras found free space",
        drawn.len()
    );
    set.cameras.retain(|c| c.kind != "random");
    let hand = std::mem::take(&mut set.cameras);
    set.cameras = drawn;
    set.cameras.extend(hand);
    std::fs::write(&args.set, serde_json::to_string_pretty(&set)? + "\n")
        .with_context(|| format!("writing {}", args.set.display()))?;
    eprintln!(
        "validate: {} cameras in {}",
        set.cameras.len(),
        args.set.display()
    );
    Ok(())
}
