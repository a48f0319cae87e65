//! The whole pipeline on real scenes: the Cornell box against the independent Mitsuba
//! reference in ../shared/refs/, and refinement giving exactly the solution of one run.

mod common;

use std::path::{Path, PathBuf};

use photonstore::pipeline::render::image::relative_rmse;
use photonstore::pipeline::render::{Image, PinholeCamera, RenderContext, RenderParams};
use photonstore::pipeline::trace::Budget;
use photonstore::scene::accel::SceneAccel;
use photonstore::scene::{Camera, Scene};
use photonstore::service::solution::Solution;
use photonstore::service::solve::{SolveParams, solve};

use common::shared;

fn tmp(name: &str) -> PathBuf {
    common::temp_path(&format!("pipeline-{name}"))
}

fn cornell_camera() -> Camera {
    common::cornell_camera(256, 256)
}

fn render(dir: &Path, camera: &Camera, spp: u32) -> Image {
    let sol = Solution::open(dir).unwrap();
    let accel = SceneAccel::new(&sol.scene);
    let params = RenderParams {
        spp,
        ..RenderParams::default()
    };
    let ctx = RenderContext::new(&sol.scene, &accel, &sol, params);
    ctx.render(&PinholeCamera::new(camera).unwrap())
}

fn load(path: &Path) -> Scene {
    common::load_path(path)
}

#[test]
fn cornell_box_matches_the_independent_reference() {
    let (Some(scene), Some(refp)) = (
        shared("scenes/cornell-box/cornell.mgf"),
        shared("refs/cornell_cam1.exr"),
    ) else {
        return;
    };
    let scene = load(&scene);
    let dir = tmp("cornell");
    let stats = solve(
        &scene,
        &SolveParams::default(),
        &dir,
        Budget::All { count: 1_000_000 },
        vec![],
    )
    .unwrap();
    assert_eq!(stats.photons, 1_000_000);
    let img = render(&dir, &cornell_camera(), 16);
    let reference = Image::from_exr(&std::fs::read(refp).unwrap()).unwrap();
    assert!(
        img.pixels
            .iter()
            .flatten()
            .all(|c| c.is_finite() && *c >= 0.0)
    );
    let rel = relative_rmse(&img, &reference).unwrap();
    let (m, r) = (img.mean(), reference.mean());
    eprintln!(
        "cornell_cam1 at 1e6 photons, 16 spp: relative RMSE {rel:.4}; mean {m:.4?} vs reference {r:.4?}"
    );
    for c in 0..3 {
        assert!(
            (m[c] - r[c]).abs() < 0.02 * r[c],
            "channel {c}: mean {} vs {}",
            m[c],
            r[c]
        );
    }
    // The bound of ../shared/refs/README.md is 0.05 and its aim 0.03. Measured 0.0247 with
    // the adaptive kernel width (0.0279 with formula 6's single width; it was 0.0474 while
    // the pixels along the light's edge kept 16 samples: one pixel at the light's corner,
    // whose 16 samples all hit the light, held 75% of the squared error).
    assert!(rel <= 0.03, "relative RMSE {rel} exceeds the aim of 0.03");

    // One sample per pixel, as the viewer asks while the camera moves: the second pass
    // resamples only the pixels along edges. Measured 0.0292 (0.0320 with the single width;
    // 1.12 when no pixel was resampled at 1 spp, 0.114 with the light's edges alone
    // resampled at 16 samples).
    let one = render(&dir, &cornell_camera(), 1);
    let rel1 = relative_rmse(&one, &reference).unwrap();
    eprintln!("cornell_cam1 at 1e6 photons, 1 spp: relative RMSE {rel1:.4}");
    assert!(rel1 <= 0.035, "1 spp: relative RMSE {rel1} above 0.035");
    // Without the second pass the same image is far off: the test measures the pass.
    let dir_params = RenderParams {
        spp: 1,
        adaptive_factor: 1,
        ..RenderParams::default()
    };
    let sol = Solution::open(&dir).unwrap();
    let accel = SceneAccel::new(&sol.scene);
    let plain = RenderContext::new(&sol.scene, &accel, &sol, dir_params)
        .render(&PinholeCamera::new(&cornell_camera()).unwrap());
    let rel_plain = relative_rmse(&plain, &reference).unwrap();
    assert!(rel_plain > 3.0 * rel1, "{rel_plain} vs {rel1}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn solving_2n_equals_solving_n_then_refining_n_to_the_byte() {
    let Some(path) = shared("scenes/cornell-box/cornell.mgf") else {
        return;
    };
    let scene = load(&path);
    let params = SolveParams::default();
    let once = tmp("once");
    let twice = tmp("twice");
    solve(
        &scene,
        &params,
        &once,
        Budget::All { count: 200_000 },
        vec![],
    )
    .unwrap();
    solve(
        &scene,
        &params,
        &twice,
        Budget::All { count: 100_000 },
        vec![],
    )
    .unwrap();
    let refined = solve(
        &scene,
        &params,
        &twice,
        Budget::All { count: 100_000 },
        vec![],
    )
    .unwrap();
    assert_eq!(refined.version, 2);
    assert_eq!(refined.photons, 200_000);
    let mut cam = cornell_camera();
    cam.width = 64;
    cam.height = 64;
    let a = render(&once, &cam, 4);
    let b = render(&twice, &cam, 4);
    assert_eq!(a.to_exr().unwrap(), b.to_exr().unwrap(), "images differ");
    std::fs::remove_dir_all(&once).unwrap();
    std::fs::remove_dir_all(&twice).unwrap();
}

#[test]
fn a_solution_folder_refuses_another_scene_and_keeps_its_version() {
    let Some(path) = shared("scenes/cornell-box/cornell.mgf") else {
        return;
    };
    let cornell = load(&path);
    let furnace = load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/furnace.json"));
    let dir = tmp("other");
    solve(
        &cornell,
        &SolveParams::default(),
        &dir,
        Budget::All { count: 20_000 },
        vec![],
    )
    .unwrap();
    let e = solve(
        &furnace,
        &SolveParams::default(),
        &dir,
        Budget::All { count: 1000 },
        vec![],
    )
    .err()
    .unwrap();
    assert!(e.to_string().contains("another scene"), "{e}");
    let sol = Solution::open(&dir).unwrap();
    assert_eq!(sol.manifest.version, 1);
    assert_eq!(sol.manifest.emitted, vec![20_000]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn hinted_irradiance_lookups_equal_the_plain_ones() {
    // The renderer looks E up with the hint of the previous pixel of its stripe
    // (`irradiance_near`): along the pixel rows of a Cornell view, across walls and
    // sides, the values equal the plain lookup's.
    use photonstore::pipeline::render::{IrradianceField, LookupHint};
    let scene = load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/cornell-measured.mgf"));
    let dir = tmp("hint");
    solve(
        &scene,
        &SolveParams::default(),
        &dir,
        Budget::All { count: 100_000 },
        vec![],
    )
    .unwrap();
    let sol = Solution::open(&dir).unwrap();
    let accel = SceneAccel::new(&sol.scene);
    let cam = PinholeCamera::new(&Camera {
        width: 96,
        height: 96,
        ..cornell_camera()
    })
    .unwrap();
    let mut hint = LookupHint::default();
    let (mut n, mut top) = (0, 0.0f64);
    let mut worst = 0.0f64;
    for y in 0..96 {
        for x in 0..96 {
            let (o, d) = cam.ray(glam::DVec2::new(x as f64 + 0.5, y as f64 + 0.5));
            let Some(h) = accel.closest_hit(&sol.scene, o, d, 0.0, f64::INFINITY) else {
                continue;
            };
            for front in [h.front, !h.front] {
                let want = sol.irradiance(h.surface, front, h.uv, h.point);
                let got = sol.irradiance_near(h.surface, front, h.uv, h.point, &mut hint);
                worst = worst.max((got - want).abs().max_element());
                top = top.max(want.max_element());
                n += 1;
            }
        }
    }
    assert!(n > 10_000 && top > 0.0, "{n} {top}");
    assert!(worst <= 1e-9 * top, "worst difference {worst} of {top}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn furnace_solution_renders_near_the_closed_form() {
    // Every inner face of the furnace sees radiance L_e / (1 - rd) = 2 (E = 2 pi): pi of
    // it direct, exact up to the edges and corners (tests/reconstruct.rs), the rest a density
    // estimate with border correction, whose error is largest where three faces meet (the
    // worst pixel sees a corner of the box).
    let scene = load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/furnace.json"));
    let dir = tmp("furnace");
    solve(
        &scene,
        &SolveParams::default(),
        &dir,
        Budget::All { count: 300_000 },
        vec![],
    )
    .unwrap();
    let img = render(&dir, &scene.cameras[0].camera, 4);
    let mean = img.mean();
    for c in mean {
        assert!((c - 2.0).abs() < 0.01, "mean radiance {mean:?}, want 2");
    }
    let (at, worst) = img
        .pixels
        .iter()
        .map(|p| (p[0] as f64 - 2.0).abs())
        .enumerate()
        .fold((0, 0.0), |a, (i, e)| if e > a.1 { (i, e) } else { a });
    eprintln!(
        "furnace: worst at pixel {} {}",
        at % img.width as usize,
        at / img.width as usize
    );
    eprintln!("furnace: mean {mean:?}, worst pixel off by {worst:.4}");
    assert!(worst < 0.25, "a pixel is off by {worst}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_batch_committed_but_never_published_is_picked_up_by_the_next_run() {
    // A crash between the hit store's commit and the solution's publication leaves hits the
    // published version does not reflect; the next run must reconstruct those surfaces.
    let Some(path) = shared("scenes/cornell-box/cornell.mgf") else {
        return;
    };
    let scene = load(&path);
    let params = SolveParams::default();
    let clean = tmp("clean");
    let crashed = tmp("crashed");
    solve(
        &scene,
        &params,
        &clean,
        Budget::All { count: 100_001 },
        vec![],
    )
    .unwrap();
    solve(
        &scene,
        &params,
        &crashed,
        Budget::All { count: 50_000 },
        vec![],
    )
    .unwrap();
    // The "crashed" run: photons traced and committed to the hits, nothing published.
    photonstore::service::trace_job::trace_batch(
        &scene,
        &params.trace,
        &crashed.join("hits"),
        Budget::All { count: 50_000 },
        &mut |_, _| {},
    )
    .unwrap();
    // The last complete version is still servable.
    assert_eq!(
        Solution::open(&crashed).unwrap().manifest.emitted,
        vec![50_000]
    );
    // One more photon: it touches one or two surfaces; every other surface still has to be
    // reconstructed from the unpublished batch's hits.
    let st = solve(&scene, &params, &crashed, Budget::All { count: 1 }, vec![]).unwrap();
    assert_eq!(st.photons, 100_001);
    let mut cam = cornell_camera();
    cam.width = 48;
    cam.height = 48;
    let a = render(&clean, &cam, 4);
    let b = render(&crashed, &cam, 4);
    assert_eq!(a.to_exr().unwrap(), b.to_exr().unwrap(), "images differ");
    std::fs::remove_dir_all(&clean).unwrap();
    std::fs::remove_dir_all(&crashed).unwrap();
}

#[test]
fn exact_direct_light_solutions_do_not_depend_on_the_thread_count() {
    // The default solve (exact direct light) of a lit box with blocks: one thread and three
    // give the same image to the byte (every grid point's shadow-ray set has its own stream).
    let scene = load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/cornell-measured.mgf"));
    let run = |threads: usize| {
        let dir = tmp(&format!("threads-{threads}"));
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            solve(
                &scene,
                &SolveParams::default(),
                &dir,
                Budget::All { count: 60_000 },
                vec![],
            )
        })
        .unwrap();
        let img = render(&dir, &cornell_camera(), 1);
        std::fs::remove_dir_all(&dir).unwrap();
        img.to_exr().unwrap()
    };
    assert!(run(1) == run(3), "images differ between 1 and 3 threads");
}

#[test]
fn a_point_light_solved_with_exact_direct_light_follows_the_inverse_square_law() {
    // A bulb 1 m over a grey square, nothing else: E = I h / (h^2 + r^2)^1.5 at every
    // point, no scattered light. The stored E at points of the plane must follow it; what
    // is left is the stored grid's interpolation of the curved falloff at the spacing the
    // photon count sets (6% at 2e4 photons, 2.8% at 2e5, largest at the corners).
    let scene = photonstore::scene::json::read_bytes(
        "bulb.json",
        br#"{"format":"photonstore-scene","version":1,
        "materials":[{"name":"w","rd":[0.5,0.5,0.5],"two_sided":false}],
        "surfaces":[{"name":"floor","material":"w","shape":{"type":"polygon","vertices":[[-1,0,-1],[-1,0,1],[1,0,1],[1,0,-1]]}}],
        "lights":[{"name":"bulb","type":"point","position":[0,1,0],"intensity":[1,1,1]}]}"#,
    )
    .unwrap()
    .scene;
    let dir = tmp("bulb-exact");
    solve(
        &scene,
        &SolveParams::default(),
        &dir,
        Budget::All { count: 200_000 },
        vec![],
    )
    .unwrap();
    let mut worst = 0.0f64;
    for (k, e) in floor_irradiance(&dir, 0.9).into_iter().enumerate() {
        let (x, z) = floor_point(k, 0.9);
        let want = 1.0 / (1.0 + x * x + z * z).powf(1.5);
        worst = worst.max((e / want - 1.0).abs());
    }
    eprintln!("point light: worst relative error of E {worst:.5}");
    assert!(worst < 0.04, "E off the inverse-square law by {worst}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_scene_lit_only_through_glass_keeps_its_light_with_exact_direct_light() {
    // The lamp shines down through a clear pane under it: no shadow ray reaches the floor
    // (glass blocks them; that light has scattered), so the density estimate carries it
    // all. The floor must still receive the lamp's light through the pane: its mean E
    // equals the same solve's under the paper's method to within their noise.
    let scene = photonstore::scene::json::read_bytes(
        "pane.json",
        br#"{"format":"photonstore-scene","version":1,
        "materials":[{"name":"w","rd":[0.5,0.5,0.5],"two_sided":false},
                     {"name":"glass","ts":[1,1,1],"ior":1.5},
                     {"name":"lamp","emission":[5,5,5],"two_sided":false}],
        "surfaces":[{"name":"floor","material":"w","shape":{"type":"polygon","vertices":[[-2,0,-2],[-2,0,2],[2,0,2],[2,0,-2]]}},
                    {"name":"pane","material":"glass","shape":{"type":"polygon","vertices":[[-3,1.5,-3],[-3,1.5,3],[3,1.5,3],[3,1.5,-3]]}},
                    {"name":"lamp","material":"lamp","shape":{"type":"polygon","vertices":[[-0.5,2,-0.5],[0.5,2,-0.5],[0.5,2,0.5],[-0.5,2,0.5]]}}]}"#,
    )
    .unwrap()
    .scene;
    let floor_mean = |direct: &str| {
        let dir = tmp(&format!("pane-{direct}"));
        let mut params = SolveParams::default();
        params.reconstruct.direct =
            photonstore::pipeline::params::DirectLight::parse(direct).unwrap();
        solve(
            &scene,
            &params,
            &dir,
            Budget::All { count: 100_000 },
            vec![],
        )
        .unwrap();
        let mean = floor_irradiance(&dir, 1.5).iter().sum::<f64>() / 64.0;
        std::fs::remove_dir_all(&dir).unwrap();
        mean
    };
    let (exact, density) = (floor_mean("exact"), floor_mean("density"));
    eprintln!("through glass: floor mean E exact {exact} density {density}");
    assert!(
        exact > 0.0 && (exact / density - 1.0).abs() < 0.02,
        "{exact} vs {density}"
    );
}

/// Point `k` of an 8 x 8 lattice over `[-half, half]^2` of the plane y = 0.
fn floor_point(k: usize, half: f64) -> (f64, f64) {
    let t = |i: usize| -half + 2.0 * half * i as f64 / 7.0;
    (t(k % 8), t(k / 8))
}

/// The stored E (green) seen from above at the 64 [`floor_point`]s of the solution in `dir`.
fn floor_irradiance(dir: &Path, half: f64) -> Vec<f64> {
    use photonstore::pipeline::render::IrradianceField;
    let sol = Solution::open(dir).unwrap();
    let accel = SceneAccel::new(&sol.scene);
    (0..64)
        .map(|k| {
            let (x, z) = floor_point(k, half);
            let h = accel
                .closest_hit(
                    &sol.scene,
                    glam::DVec3::new(x, 1.0, z),
                    glam::DVec3::NEG_Y,
                    0.0,
                    f64::INFINITY,
                )
                .unwrap();
            sol.irradiance(h.surface, h.front, h.uv, h.point).y
        })
        .collect()
}
