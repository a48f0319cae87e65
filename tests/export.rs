//! The glTF export of a stored solution, checked two ways:
//!
//! - one camera rendered by a small ray tracer over the exported triangles and their
//!   vertex colours (culling back faces, as glTF's `doubleSided: false` asks) agrees with
//!   photonstore's own renderer of the same solution, glossy, mirror and glass parts left
//!   out (the export bakes only diffuse light), within 2% relative RMSE of 4x4-pixel block
//!   means, on the Cornell box and on the glossy Cornell box;
//! - with `PHOTONSTORE_GLTF_VALIDATOR` naming the official validator's command (`.ci/run`
//!   installs `gltf-validator` from npm and sets it), the validator reports no errors on the
//!   exports of the Cornell box, the glossy Cornell box, the LBL office and Graz.

mod common;

use std::path::{Path, PathBuf};

use glam::{DVec2, DVec3};
use photonstore::pipeline::render::image::relative_rmse;
use photonstore::pipeline::render::{Image, PinholeCamera, RenderContext, RenderParams};
use photonstore::pipeline::trace::Budget;
use photonstore::scene::Camera;
use photonstore::scene::accel::SceneAccel;
use photonstore::service::export::export_loaded;
use photonstore::service::render::LoadedVersion;
use photonstore::service::solve::{self, SolveParams};

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("photonstore-export-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn solved(scene: &Path, photons: u64, name: &str) -> (LoadedVersion, PathBuf) {
    let loaded = photonstore::scene::load_path(scene).expect("scene loads");
    let dir = temp(name);
    solve::solve(
        &loaded.scene,
        &SolveParams::default(),
        &dir,
        Budget::All { count: photons },
        Vec::new(),
    )
    .expect("solve");
    (LoadedVersion::open(&dir).expect("open"), dir)
}

/// The exported triangles with their per-vertex radiance (COLOR_0 + emission), world space.
struct Baked {
    tris: Vec<([DVec3; 3], [DVec3; 3])>,
}

fn baked(glb: &[u8]) -> Baked {
    let g = gltf::Gltf::from_slice(glb).expect("a GLB the gltf crate reads");
    let bin = g.blob.as_deref().expect("a BIN chunk");
    // Stored colours are radiance over the file's colour scale (glTF keeps COLOR_0 in 0..1).
    let extras = g
        .document
        .as_json()
        .asset
        .extras
        .as_ref()
        .expect("extras")
        .get();
    let extras: serde_json::Value = serde_json::from_str(extras).unwrap();
    let scale = extras["colour_scale"].as_f64().expect("colour_scale");
    let mut tris = Vec::new();
    for mesh in g.meshes() {
        for p in mesh.primitives() {
            let m = p.material();
            let e = DVec3::from(m.emissive_factor().map(f64::from))
                * f64::from(m.emissive_strength().unwrap_or(1.0))
                * scale;
            let r = p.reader(|_| Some(bin));
            let pos: Vec<DVec3> = r
                .read_positions()
                .unwrap()
                .map(|p| DVec3::from(p.map(f64::from)))
                .collect();
            let col: Vec<DVec3> = r
                .read_colors(0)
                .unwrap()
                .into_rgb_f32()
                .map(|c| DVec3::from(c.map(f64::from)) * scale + e)
                .collect();
            let idx: Vec<u32> = r.read_indices().unwrap().into_u32().collect();
            for t in idx.chunks(3) {
                let k = [t[0], t[1], t[2]].map(|i| i as usize);
                tris.push((k.map(|i| pos[i]), k.map(|i| col[i])));
            }
        }
    }
    Baked { tris }
}

/// Renders the baked triangles: one ray through each pixel centre, the nearest front-facing
/// triangle (Moller-Trumbore), its colours interpolated barycentrically.
fn trace_baked(b: &Baked, cam: &PinholeCamera) -> Image {
    let (w, h) = (cam.width(), cam.height());
    let mut img = Image::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let (o, d) = cam.ray(DVec2::new(x as f64 + 0.5, y as f64 + 0.5));
            let mut best = (f64::INFINITY, DVec3::ZERO);
            for (p, c) in &b.tris {
                let (e1, e2) = (p[1] - p[0], p[2] - p[0]);
                // Back faces are culled: the ray must meet the side the triangle faces.
                if e1.cross(e2).dot(d) >= 0.0 {
                    continue;
                }
                let q = d.cross(e2);
                let det = e1.dot(q);
                let s = o - p[0];
                let u = s.dot(q) / det;
                if !(0.0..=1.0).contains(&u) {
                    continue;
                }
                let r = s.cross(e1);
                let v = d.dot(r) / det;
                if v < 0.0 || u + v > 1.0 {
                    continue;
                }
                let t = e2.dot(r) / det;
                if t > 0.0 && t < best.0 {
                    best = (t, c[0] * (1.0 - u - v) + c[1] * u + c[2] * v);
                }
            }
            img.pixels[(y * w + x) as usize] = best.1.as_vec3().to_array();
        }
    }
    img
}

/// Means over `k` x `k` pixel blocks.
fn blocks(img: &Image, k: u32) -> Image {
    let (w, h) = (img.width / k, img.height / k);
    let mut out = Image::new(w, h);
    for by in 0..h {
        for bx in 0..w {
            let mut s = [0.0f64; 3];
            for y in 0..k {
                for x in 0..k {
                    let p = img.pixels[((by * k + y) * img.width + bx * k + x) as usize];
                    for c in 0..3 {
                        s[c] += p[c] as f64;
                    }
                }
            }
            out.pixels[(by * w + bx) as usize] = s.map(|v| (v / (k * k) as f64) as f32);
        }
    }
    out
}

/// The Cornell box's own camera, and one inside the box near the floor looking up past
/// the tall block at the light and the far corner (wide angle, the blocks' sides edge-on).
fn cameras(size: u32) -> [(&'static str, PinholeCamera); 2] {
    let cam = |eye: DVec3, look: DVec3, fov_deg: f64| {
        PinholeCamera::new(&Camera {
            eye,
            look,
            up: DVec3::Y,
            fov_deg,
            width: size,
            height: size,
        })
        .unwrap()
    };
    [
        (
            "front",
            cam(
                DVec3::new(278.0, 273.0, -800.0),
                DVec3::new(278.0, 273.0, 0.0),
                39.30764811610662,
            ),
        ),
        (
            "inside",
            cam(
                DVec3::new(500.0, 60.0, 40.0),
                DVec3::new(120.0, 480.0, 520.0),
                70.0,
            ),
        ),
    ]
}

/// Relative RMSE of 4x4 block means between the baked export and photonstore's renderer,
/// per camera of [`cameras`]. Both take one sample at each pixel's centre: the renderer's
/// adaptive resampling of edge pixels is off, since the comparison is of the exported
/// triangles and colours, and an emitter's edge pixel, antialiased on one side only,
/// differs by a fraction of the emitter's radiance (that alone gave 0.78). Specular parts
/// of every material are set to zero in the renderer's scene (the export bakes diffuse
/// light only).
fn agreement(scene: &str, name: &str) -> Vec<(&'static str, f64)> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(scene);
    let (sol, dir) = solved(&path, 300_000, name);
    let e = export_loaded(&sol, 1.0).expect("export");
    let _ = std::fs::remove_dir_all(&dir);
    let b = baked(&e.glb);
    let mut diffuse = sol.scene.clone();
    for m in &mut diffuse.materials {
        m.rs = DVec3::ZERO;
        m.ts = DVec3::ZERO;
    }
    let accel = SceneAccel::new(&diffuse);
    let params = RenderParams {
        spp: 1,
        adaptive_factor: 1,
        adaptive_edge_samples: 0,
        ..RenderParams::default()
    };
    let mut out = Vec::new();
    for (cam_name, cam) in cameras(128) {
        let ours = trace_baked(&b, &cam);
        let theirs =
            RenderContext::new(&diffuse, &accel, &sol.solution, params.clone()).render(&cam);
        if let Some(d) = std::env::var_os("PHOTONSTORE_EXPORT_IMAGES") {
            let d = PathBuf::from(d);
            let k = theirs.auto_exposure();
            let png = |img: &Image| img.to_png(k).unwrap();
            std::fs::write(d.join(format!("{name}-{cam_name}-export.png")), png(&ours)).unwrap();
            std::fs::write(
                d.join(format!("{name}-{cam_name}-render.png")),
                png(&theirs),
            )
            .unwrap();
        }
        let r = relative_rmse(&blocks(&ours, 4), &blocks(&theirs, 4)).expect("a lit image");
        eprintln!(
            "{scene} camera {cam_name}: {} vertices, {} triangles, {} bytes; 4x4-block \
             relative RMSE {r:.5}",
            e.vertices,
            e.triangles,
            e.glb.len()
        );
        out.push((cam_name, r));
    }
    out
}

#[test]
fn the_baked_cornell_box_renders_as_the_solution_does() {
    for (cam, r) in agreement("scenes/cornell-measured.mgf", "cornell") {
        assert!(r < 0.02, "camera {cam}: relative RMSE {r}");
    }
}

#[test]
fn the_baked_glossy_cornell_box_renders_as_its_diffuse_part_does() {
    for (cam, r) in agreement("scenes/cornell-glossy.mgf", "glossy") {
        assert!(r < 0.02, "camera {cam}: relative RMSE {r}");
    }
}

/// Runs the validator command on `glb`; returns its JSON report.
fn validate(cmd: &str, glb: &Path) -> serde_json::Value {
    let out = std::process::Command::new("sh")
        .arg("-c")
        .arg(format!("{cmd} \"$1\"", cmd = cmd))
        .arg("validator")
        .arg(glb)
        .output()
        .expect("run the validator");
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(&text).unwrap_or_else(|e| {
        panic!(
            "validator output is not JSON ({e}): {text} {}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

#[test]
fn the_official_validator_finds_no_errors_in_real_exports() {
    let Ok(cmd) = std::env::var("PHOTONSTORE_GLTF_VALIDATOR") else {
        eprintln!(
            "\n*** SKIPPED the glTF validator test: PHOTONSTORE_GLTF_VALIDATOR is not set \
             (.ci/run installs gltf-validator from npm and sets it) ***\n"
        );
        return;
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let shared = common::shared_root().join("scenes");
    let mut cases = vec![
        (root.join("scenes/cornell-measured.mgf"), 100_000),
        (root.join("scenes/cornell-glossy.mgf"), 100_000),
    ];
    if shared.is_dir() {
        cases.push((shared.join("cornell-box/cornell.mgf"), 100_000));
        cases.push((shared.join("rpk-office3/office.mgf"), 200_000));
        cases.push((shared.join("rpk-office1-graz/graz.mgf"), 200_000));
    } else {
        common::skip("the validator on the LBL office and Graz: the shared scenes are absent");
    }
    for (k, (scene, photons)) in cases.iter().enumerate() {
        let (sol, dir) = solved(scene, *photons, &format!("validate{k}"));
        let e = export_loaded(&sol, 1.0).expect("export");
        let glb = dir.join("scene.glb");
        std::fs::write(&glb, &e.glb).unwrap();
        let report = validate(&cmd, &glb);
        let issues = &report["issues"];
        eprintln!(
            "{}: {} bytes, validator: {} errors, {} warnings, {} infos, {} hints",
            scene.display(),
            e.glb.len(),
            issues["numErrors"],
            issues["numWarnings"],
            issues["numInfos"],
            issues["numHints"]
        );
        assert_eq!(
            issues["numErrors"],
            serde_json::json!(0),
            "{}: {}",
            scene.display(),
            issues["messages"]
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
