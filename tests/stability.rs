//! Stability on stiff and extreme cases (issue 7): one test per case, each asserting finite,
//! non-negative, bounded results and the physics that holds for the case. The reference
//! path tracer and the photon pipeline (solve + render from the stored solution) are both
//! exercised where the case concerns them.

mod common;

use glam::{DVec2, DVec3};
use photonstore::geom::rng::Rng;
use photonstore::material::{Bsdf, ScatterEvent, Ward};
use photonstore::pipeline::params::TraceParams;
use photonstore::pipeline::render::{Image, PinholeCamera, RenderContext, RenderParams};
use photonstore::pipeline::trace::{Budget, allocate, target_counts};
use photonstore::reference::{PathTracer, ReferenceParams, render_reference};
use photonstore::scene::accel::SceneAccel;
use photonstore::scene::{Camera, Material, Scene};
use photonstore::service::solve::{self, SolveParams, SolveStats};
use rayon::prelude::*;

fn tmp(name: &str) -> common::TempDir {
    common::TempDir::new(&format!("stab-{name}"))
}

fn scene(json: &str) -> Scene {
    photonstore::scene::json::read_bytes("case.json", json.as_bytes())
        .unwrap()
        .scene
}

fn furnace(rd: f64) -> Scene {
    let mut s = common::load("scenes/furnace.json");
    s.materials[0].rd = DVec3::splat(rd);
    s
}

fn sane(img: &Image, bound: f32) {
    for p in &img.pixels {
        for &c in p {
            assert!(c.is_finite() && c >= 0.0 && c <= bound, "pixel {c}");
        }
    }
}

fn cam(eye: DVec3, look: DVec3, size: u32, fov: f64) -> Camera {
    Camera {
        eye,
        look,
        up: DVec3::Y,
        fov_deg: fov,
        width: size,
        height: size,
    }
}

fn reference(scene: &Scene, c: &Camera, spp: u32) -> Image {
    let (img, st) = render_reference(
        scene,
        c,
        ReferenceParams {
            spp,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(st.non_finite, 0);
    img
}

fn solve_render(scene: &Scene, photons: u64, c: &Camera, name: &str) -> (SolveStats, Image) {
    let t = tmp(name);
    let st = solve::solve(
        scene,
        &SolveParams::default(),
        &t.0,
        Budget::All { count: photons },
        Vec::new(),
    )
    .unwrap();
    let sol = photonstore::service::solution::Solution::open(&t.0).unwrap();
    let accel = SceneAccel::new(&sol.scene);
    let ctx = RenderContext::new(
        &sol.scene,
        &accel,
        &sol,
        RenderParams {
            spp: 4,
            ..RenderParams::default()
        },
    );
    let img = ctx.render(&PinholeCamera::new(c).unwrap());
    (st, img)
}

fn mean(img: &Image) -> f64 {
    img.mean().iter().sum::<f64>() / 3.0
}

/// Albedo 0.999 in a closed box whose walls all emit Le = 1: the radiance everywhere is
/// Le / (1 - rho) = 1000. Paths are ~1000 bounces long.
#[test]
fn albedo_0999_closed_box_reference_tracer_is_exact_and_terminates() {
    let s = furnace(0.999);
    let accel = SceneAccel::new(&s);
    let pt = PathTracer::new(&s, &accel, ReferenceParams::default());
    let n = 16_000u64;
    let (sum, capped, longest) = (0..n)
        .into_par_iter()
        .map(|k| {
            let mut rng = Rng::new(7, 0, k);
            // Centre of the box toward the centre of a wall, jittered slightly.
            let j = (rng.next_2d_f64() - 0.5) * 0.05;
            let d = DVec3::new(j.x, j.y, 1.0).normalize();
            let (l, v, c) = pt.radiance(DVec3::splat(0.5), d, &mut rng);
            (l.x, c as u64, v)
        })
        .reduce(|| (0.0, 0, 0), |a, b| (a.0 + b.0, a.1 + b.1, a.2.max(b.2)));
    let l = sum / n as f64;
    assert!((l / 1000.0 - 1.0).abs() < 0.02, "radiance {l}, want 1000");
    // Termination: the depth cap (10,000) is reported and almost never reached.
    assert!(capped * 1000 < n, "{capped} capped");
    assert!(longest > 2000, "paths are long: {longest}");
}

/// The photon tracer in the same box: a bounce cap of 512 (the former default) stops a
/// large share of the photons and says so; with the default cap (16,384: found here, the
/// old default lost 60% of the photons' paths) the mean irradiance inside equals
/// pi Le / (1 - rho) within 2 %.
#[test]
fn albedo_0999_closed_box_photon_pipeline_reports_the_cap_and_converges() {
    let s = furnace(0.999);
    let t = tmp("albedo-trace");
    let r = photonstore::service::trace_job::trace_batch(
        &s,
        &TraceParams {
            max_bounces: 512,
            ..TraceParams::default()
        },
        &t.0,
        Budget::All { count: 300 },
        &mut |_, _| {},
    )
    .unwrap();
    // 0.999^512 = 60 % of photons reach a cap of 512: reported, not silent.
    let share = r.stats.capped as f64 / r.stats.photons as f64;
    assert!(share > 0.45 && share < 0.75, "capped share {share}");
    let t = tmp("albedo-solve");
    let p = SolveParams::default();
    let st = solve::solve(&s, &p, &t.0, Budget::All { count: 1500 }, Vec::new()).unwrap();
    let sol = photonstore::service::solution::Solution::open(&t.0).unwrap();
    let want = std::f64::consts::PI * 1000.0;
    let mut sides = 0;
    for g in &sol.manifest.groups {
        for e in [&g.front, &g.back].into_iter().flatten() {
            assert!(e.mean.iter().all(|m| m.is_finite() && *m >= 0.0));
            if e.mean[0] > 1.0 {
                sides += 1;
                assert!(
                    (e.mean[0] / want - 1.0).abs() < 0.02,
                    "E {} want {want}",
                    e.mean[0]
                );
            }
        }
    }
    assert_eq!(sides, 6, "{st:?}");
}

/// Ward alpha from 0.5 down to 0.001 and alpha = 0 (a mirror), at normal and 89.9 degree
/// incidence: evaluation, sampling and the sample weight stay finite, non-negative and
/// bounded (GMD: weight <= 2 rho_s), and the directional albedo stays <= rho_s.
#[test]
fn ward_alpha_sweep_and_grazing_incidence() {
    for alpha in [0.5, 0.2, 0.1, 0.05, 0.01, 0.005, 0.001, 0.0] {
        let m = Material {
            name: "g".into(),
            rs: DVec3::splat(0.9),
            alpha_r: alpha,
            ..Material::default()
        };
        let b = Bsdf::new(&m);
        for theta in [0.0f64, 60.0, 89.0, 89.9] {
            let t = theta.to_radians();
            let wo = DVec3::new(t.sin(), 0.0, t.cos());
            let mut rng = Rng::new(3, alpha.to_bits(), theta.to_bits());
            let n = 20_000;
            let mut albedo = 0.0;
            for _ in 0..n {
                match b.sample_photon(wo, true, rng.next_f64(), rng.next_2d_f64()) {
                    ScatterEvent::Scattered {
                        wi_local, weight, ..
                    } => {
                        assert!(wi_local.is_finite() && wi_local.z > 0.0);
                        assert!(weight.is_finite() && weight.min_element() >= 0.0);
                        assert!(weight.max_element() <= b.weight_bound() + 1e-12);
                        let f = b.eval(wi_local, wo);
                        assert!(
                            f.is_finite() && f.min_element() >= 0.0,
                            "{alpha} {theta}: {f}"
                        );
                        albedo += weight.x / n as f64;
                    }
                    ScatterEvent::Absorbed => {}
                    ScatterEvent::PassThrough => panic!("front face exists"),
                }
            }
            assert!(
                albedo <= 0.9 * 1.02,
                "alpha {alpha} theta {theta}: albedo {albedo}"
            );
            if let Some(w) = Ward::isotropic(alpha) {
                let wi = DVec3::new(-t.sin(), 0.0, t.cos());
                let (f, p) = (w.eval(wi, wo), w.pdf(wi, wo));
                assert!(f.is_finite() && f >= 0.0 && p.is_finite() && p >= 0.0);
            }
        }
    }
    // Rendered: a glossy floor lit by a lamp, every alpha, both tracers finite.
    for alpha in [0.5, 0.01, 0.001, 0.0] {
        let s = scene(&format!(
            r#"{{"format":"photonstore-scene","version":1,
            "materials":[{{"name":"g","rd":[0.1,0.1,0.1],"rs":[0.8,0.8,0.8],"alpha_r":{alpha}}},
                         {{"name":"lamp","emission":[10,10,10],"two_sided":false}}],
            "surfaces":[{{"name":"floor","material":"g","shape":{{"type":"polygon","vertices":[[-5,0,-5],[-5,0,5],[5,0,5],[5,0,-5]]}}}},
                        {{"name":"lamp","material":"lamp","shape":{{"type":"polygon","vertices":[[-0.5,1,-0.5],[0.5,1,-0.5],[0.5,1,0.5],[-0.5,1,0.5]]}}}}]}}"#
        ));
        // Camera at 89.9 degrees from the floor's normal (nearly grazing).
        let c = cam(
            DVec3::new(0.0, 0.01, -5.7),
            DVec3::new(0.0, 0.0, 0.0),
            16,
            30.0,
        );
        sane(&reference(&s, &c, 8), 1e4);
        let (_, img) = solve_render(&s, 20_000, &c, &format!("ward-{alpha}"));
        sane(&img, 1e4);
    }
}

/// A 1e-8 m^2 surface beside a 1e8 m^2 one, and surfaces with 0 and 1 hits: no NaN, no
/// panic; the huge floor's irradiance under a point-like lamp is the inverse-square value.
#[test]
fn tiny_and_huge_surfaces_and_zero_and_one_hit() {
    let s = scene(
        r#"{"format":"photonstore-scene","version":1,
        "materials":[{"name":"w","rd":[0.5,0.5,0.5]}],
        "surfaces":[
          {"name":"huge","material":"w","shape":{"type":"polygon","vertices":[[-5000,0,-5000],[-5000,0,5000],[5000,0,5000],[5000,0,-5000]]}},
          {"name":"tiny","material":"w","shape":{"type":"polygon","vertices":[[0,0.5,0],[0.0001,0.5,0],[0.0001,0.5,0.0001],[0,0.5,0.0001]]}},
          {"name":"unlit","material":"w","shape":{"type":"polygon","vertices":[[0,-1,0],[1,-1,0],[1,-1,1],[0,-1,1]]}}],
        "lights":[{"name":"bulb","type":"point","position":[0,1,0],"intensity":[1,1,1]}]}"#,
    );
    let c = cam(
        DVec3::new(0.0, 0.6, -0.01),
        DVec3::new(0.0, 0.0, 0.0),
        16,
        40.0,
    );
    let (st, img) = solve_render(&s, 50_000, &c, "tiny-huge");
    sane(&img, 10.0);
    assert!(st.warnings.iter().all(|w| !w.contains("NaN")));
    let img = reference(&s, &c, 16);
    sane(&img, 10.0);
    // Straight below the bulb at 1 m: E = I / d^2 = 1, L = rho E / pi (plus a little from
    // the tiny square's shadow, which is far too small to see).
    let centre = img.pixels[8 * 16 + 8];
    let want = 0.5 / std::f64::consts::PI;
    assert!(
        (centre[0] as f64 / want - 1.0).abs() < 0.05,
        "{centre:?} vs {want}"
    );
}

/// A surface with exactly one hit (one photon of a narrow spot straight down onto a plane;
/// the bounce leaves into empty space): the solution is finite, non-negative and renders.
#[test]
fn a_surface_with_exactly_one_hit() {
    let s = scene(
        r#"{"format":"photonstore-scene","version":1,
        "materials":[{"name":"w","rd":[0.5,0.5,0.5]}],
        "surfaces":[{"name":"floor","material":"w","shape":{"type":"polygon","vertices":[[-1,0,-1],[-1,0,1],[1,0,1],[1,0,-1]]}}],
        "lights":[{"name":"spot","type":"spot","position":[0,1,0],"direction":[0,-1,0],"intensity":[1,1,1],"cutoff_deg":5}]}"#,
    );
    let c = cam(DVec3::new(0.0, 0.5, -0.001), DVec3::ZERO, 8, 60.0);
    let (st, img) = solve_render(&s, 1, &c, "one-hit");
    assert_eq!((st.photons, st.hits), (1, 1), "{st:?}");
    sane(&img, 1e3);
}

/// Lights of 1e-6 W and 1e6 W in one scene, over two floors 100 m apart with a black
/// screen between them: both light their floor with the inverse-square value (the light
/// choice of next-event estimation mixes a uniform share into the power share, so the weak
/// light is still sampled).
///
/// Found and fixed: the photon budget was shared by power alone, so the 1e-6 W light got 0
/// photons of any practical budget and its floor was black in the stored solution. Now
/// `trace::EVEN_SHARE` of every budget is split evenly among the lights, and the per-light
/// scale Phi_i / m_i keeps both floors right.
#[test]
fn lights_of_1e_minus_6_and_1e6_watts() {
    let i_small = 1e-6 / (4.0 * std::f64::consts::PI);
    let i_big = 1e6 / (4.0 * std::f64::consts::PI);
    let s = scene(&format!(
        r#"{{"format":"photonstore-scene","version":1,
        "materials":[{{"name":"w","rd":[0.5,0.5,0.5]}},{{"name":"black"}}],
        "surfaces":[
          {{"name":"a","material":"w","shape":{{"type":"polygon","vertices":[[-1,0,-1],[-1,0,1],[1,0,1],[1,0,-1]]}}}},
          {{"name":"b","material":"w","shape":{{"type":"polygon","vertices":[[99,0,-1],[99,0,1],[101,0,1],[101,0,-1]]}}}},
          {{"name":"screen","material":"black","shape":{{"type":"polygon","vertices":[[50,0,-50],[50,0,50],[50,50,50],[50,50,-50]]}}}}],
        "lights":[{{"name":"small","type":"point","position":[0,1,0],"intensity":[{i_small},{i_small},{i_small}]}},
                  {{"name":"big","type":"point","position":[100,1,0],"intensity":[{i_big},{i_big},{i_big}]}}]}}"#
    ));
    let rho_pi = 0.5 / std::f64::consts::PI;
    for (x, i) in [(0.0, i_small), (100.0, i_big)] {
        let c = cam(DVec3::new(x, 0.5, -0.001), DVec3::new(x, 0.0, 0.0), 8, 20.0);
        let img = reference(&s, &c, 16);
        sane(&img, 1e6);
        let v = img.pixels[4 * 8 + 4][0] as f64;
        // E = I cos / d^2 at the centre (d = 1, cos = 1 within the 20 degree view: 3 %).
        assert!(
            (v / (rho_pi * i) - 1.0).abs() < 0.06,
            "x {x}: {v} vs {}",
            rho_pi * i
        );
    }
    let c = cam(
        DVec3::new(100.0, 0.5, -0.001),
        DVec3::new(100.0, 0.0, 0.0),
        8,
        20.0,
    );
    let (st, img) = solve_render(&s, 400_000, &c, "two-lights");
    sane(&img, 1e6);
    assert!(st.emitted[0] >= 10_000, "weak light: {:?}", st.emitted);
    let v = img.pixels[4 * 8 + 4][0] as f64;
    assert!((v / (rho_pi * i_big) - 1.0).abs() < 0.1, "big: {v}");
    let c = cam(DVec3::new(0.0, 0.5, -0.001), DVec3::ZERO, 8, 20.0);
    // The weak light's floor (the same solution, solved again for this camera): visible and
    // at its level. Its 10,000 photons give a few thousand hits, so the kernels are wide
    // (up to the cap of half the floor's size) and blur the peak under it: measured -16%
    // with the adaptive width, whose consistency rule accepts a bias of about the narrow
    // kernel's noise; the bound says the floor is lit at its level, not black or saturated.
    let (_, img) = solve_render(&s, 400_000, &c, "two-lights-weak");
    sane(&img, 1e6);
    let v = img.pixels[4 * 8 + 4][0] as f64;
    assert!(
        (v / (rho_pi * i_small) - 1.0).abs() < 0.25,
        "small: {v} vs {}",
        rho_pi * i_small
    );
}

/// The same 1 m furnace box translated 1e5 m from the origin renders like the original
/// (no acne, no leaks).
///
/// Found and fixed: with the BVH in world f32 coordinates, `geom::ray::offset_ray_origin`
/// moved origins by up to 256 ULPs, 2 m at 1e5 m, and this box leaked (mean 1.63 instead
/// of 2: rays leaving the walls perpendicular to x started outside it). `SceneAccel` now
/// stores the triangles relative to the scene's bounding-box centre and offsets there.
#[test]
fn geometry_1e5_metres_from_the_origin() {
    const SIZE: f64 = 1.0;
    let box_at = |o: f64| {
        let s = furnace(0.5);
        let text = photonstore::scene::json::to_string(&s);
        // Shift every x coordinate of the polygons by o through the JSON text.
        let mut doc: serde_json::Value = serde_json::from_str(&text).unwrap();
        for surf in doc["surfaces"].as_array_mut().unwrap() {
            for v in surf["shape"]["vertices"].as_array_mut().unwrap() {
                for k in 0..3 {
                    v[k] = serde_json::json!(v[k].as_f64().unwrap() * SIZE);
                }
                v[0] = serde_json::json!(v[0].as_f64().unwrap() + o);
            }
        }
        scene(&doc.to_string())
    };
    for o in [0.0, 1e5] {
        let s = box_at(o);
        let c = cam(
            DVec3::new(o + 0.5, 0.5, 0.05),
            DVec3::new(o + 0.5, 0.5, 1.0),
            16,
            60.0,
        );
        let img = reference(&s, &c, 32);
        sane(&img, 10.0);
        // Furnace: L = Le / (1 - rho) = 2 everywhere.
        assert!(
            (mean(&img) / 2.0 - 1.0).abs() < 0.03,
            "offset {o}: mean {}",
            mean(&img)
        );
        let (_, img) = solve_render(&s, 100_000, &c, &format!("far-{o}"));
        sane(&img, 10.0);
        assert!(
            (mean(&img) / 2.0 - 1.0).abs() < 0.05,
            "pipeline offset {o}: {}",
            mean(&img)
        );
    }
}

/// No lights: black images and a warning. A spot light facing away from everything: black
/// too, without NaN.
#[test]
fn no_lights_and_a_light_facing_away() {
    let dark = scene(
        r#"{"format":"photonstore-scene","version":1,
        "materials":[{"name":"w","rd":[0.5,0.5,0.5]}],
        "surfaces":[{"name":"a","material":"w","shape":{"type":"polygon","vertices":[[-1,0,-1],[-1,0,1],[1,0,1],[1,0,-1]]}}]}"#,
    );
    let c = cam(DVec3::new(0.0, 1.0, -1.0), DVec3::ZERO, 8, 40.0);
    let (img, st) = render_reference(&dark, &c, ReferenceParams::default()).unwrap();
    assert!(img.pixels.iter().flatten().all(|v| *v == 0.0));
    assert!(
        st.warnings.iter().any(|w| w.contains("no lights")),
        "{:?}",
        st.warnings
    );
    let (_, img) = solve_render(&dark, 1000, &c, "dark");
    assert!(img.pixels.iter().flatten().all(|v| *v == 0.0));

    let away = scene(
        r#"{"format":"photonstore-scene","version":1,
        "materials":[{"name":"w","rd":[0.5,0.5,0.5]}],
        "surfaces":[{"name":"a","material":"w","shape":{"type":"polygon","vertices":[[-1,0,-1],[-1,0,1],[1,0,1],[1,0,-1]]}}],
        "lights":[{"name":"up","type":"spot","position":[0,1,0],"direction":[0,1,0],"intensity":[100,100,100],"cutoff_deg":30}]}"#,
    );
    let img = reference(&away, &c, 8);
    assert!(img.pixels.iter().flatten().all(|v| *v == 0.0));
    let (_, img) = solve_render(&away, 1000, &c, "away");
    assert!(img.pixels.iter().flatten().all(|v| *v == 0.0));
}

/// Photon budgets of 0 and 1 solve; 2^33 is refused with a clear message; the u64 counter
/// arithmetic past u32 is exact.
#[test]
fn photon_budgets_0_1_and_2_pow_33() {
    let s = furnace(0.5);
    let c = cam(
        DVec3::new(0.5, 0.5, 0.05),
        DVec3::new(0.5, 0.5, 1.0),
        8,
        60.0,
    );
    for n in [0u64, 1] {
        let (st, img) = solve_render(&s, n, &c, &format!("budget-{n}"));
        assert_eq!(st.photons, n);
        sane(&img, 10.0);
    }
    let t = tmp("budget-huge");
    let e = solve::solve(
        &s,
        &SolveParams::default(),
        &t.0,
        Budget::All { count: 1 << 33 },
        Vec::new(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("exceeds the limit") && e.contains("8589934592"),
        "{e}"
    );
    // Counter arithmetic: shares of 2^33 + 3 photons over lights of power 1:2 sum exactly.
    let total = (1u64 << 33) + 3;
    let c = target_counts(&[1.0 / 3.0, 2.0 / 3.0], total);
    assert_eq!(c.iter().sum::<u64>(), total);
    assert!(c[0] > u32::MAX as u64 / 2 && c[1] > u32::MAX as u64);
    let two = scene(
        r#"{"format":"photonstore-scene","version":1,
        "materials":[{"name":"w","rd":[0.5,0.5,0.5]}],
        "surfaces":[{"name":"a","material":"w","shape":{"type":"polygon","vertices":[[-1,0,-1],[-1,0,1],[1,0,1],[1,0,-1]]}}],
        "lights":[{"name":"p","type":"point","position":[0,1,0],"intensity":[1,1,1]},
                  {"name":"q","type":"point","position":[0,2,0],"intensity":[2,2,2]}]}"#,
    );
    let emitted = [1u64 << 32, 1u64 << 33];
    let add = allocate(&two, &emitted, Budget::All { count: 3 << 32 });
    assert_eq!(
        add.iter().sum::<u64>() + emitted.iter().sum::<u64>(),
        6 << 32
    );
}

/// Total internal reflection, ir = 1 (invisible glass) and ir = 10: a glass slab over a lit
/// floor. With ir = 1 the image equals the image without the slab (within noise); every
/// index gives finite, bounded images.
#[test]
fn dielectric_tir_ir_1_and_ir_10() {
    let make = |ior: Option<f64>| {
        let glass = if ior.is_some() {
            r#",{"name":"glass","material":"glass","shape":{"type":"sphere","center":[0,0.3,0],"radius":0.25}}"#
        } else {
            ""
        };
        let n = ior.unwrap_or(1.5);
        scene(&format!(
            r#"{{"format":"photonstore-scene","version":1,
            "materials":[{{"name":"w","rd":[0.5,0.5,0.5]}},{{"name":"glass","ts":[1,1,1],"ior":{n},"two_sided":false}},
                         {{"name":"lamp","emission":[5,5,5],"two_sided":false}}],
            "surfaces":[{{"name":"floor","material":"w","shape":{{"type":"polygon","vertices":[[-2,0,-2],[-2,0,2],[2,0,2],[2,0,-2]]}}}},
                        {{"name":"lamp","material":"lamp","shape":{{"type":"polygon","vertices":[[-0.5,2,-0.5],[0.5,2,-0.5],[0.5,2,0.5],[-0.5,2,0.5]]}}}}{glass}]}}"#
        ))
    };
    let c = cam(
        DVec3::new(0.0, 1.5, -1.5),
        DVec3::new(0.0, 0.2, 0.0),
        24,
        40.0,
    );
    let plain = reference(&make(None), &c, 64);
    let invisible = reference(&make(Some(1.0)), &c, 64);
    sane(&invisible, 100.0);
    let rel = photonstore::pipeline::render::image::relative_rmse(&invisible, &plain).unwrap();
    // Shadow rays do not pass through glass, so light under the sphere arrives by BSDF
    // paths only (unbiased, noisier): compare means tightly and pixels loosely.
    assert!(rel < 0.35, "ir = 1 glass is visible: rel RMSE {rel}");
    let ratio = mean(&invisible) / mean(&plain);
    assert!((ratio - 1.0).abs() < 0.03, "mean ratio {ratio}");
    for n in [1.5, 10.0] {
        let s = make(Some(n));
        let img = reference(&s, &c, 16);
        sane(&img, 100.0);
        let (_, img) = solve_render(&s, 50_000, &c, &format!("glass-{n}"));
        sane(&img, 100.0);
    }
    // TIR: from inside glass of index 1.5 beyond the critical angle everything reflects.
    let b = Bsdf::new(&Material {
        name: "g".into(),
        ts: DVec3::ONE,
        ior: 1.5,
        two_sided: false,
        ..Material::default()
    });
    let t = 60f64.to_radians();
    let wo = DVec3::new(t.sin(), 0.0, -t.cos()); // arriving on the back (inside)
    for k in 0..100 {
        let u = k as f64 / 100.0;
        match b.sample_photon(wo, false, 0.5, DVec2::new(u, 0.5)) {
            ScatterEvent::Scattered {
                wi_local, weight, ..
            } => {
                assert!(wi_local.z < 0.0, "TIR keeps the photon inside: {wi_local}");
                assert!((weight - DVec3::ONE).abs().max_element() < 1e-12);
            }
            e => panic!("{e:?}"),
        }
    }
}

/// Coincident and nearly coincident faces, sliver triangles, a light flush against a wall
/// and a camera inside a solid: finite, non-negative, bounded images from both tracers.
#[test]
fn coincident_faces_slivers_flush_light_and_camera_inside_a_solid() {
    let s = scene(
        r#"{"format":"photonstore-scene","version":1,
        "materials":[{"name":"w","rd":[0.5,0.5,0.5]},{"name":"r","rd":[0.6,0.1,0.1]},
                     {"name":"lamp","emission":[5,5,5],"two_sided":false}],
        "surfaces":[
          {"name":"floor","material":"w","shape":{"type":"polygon","vertices":[[-2,0,-2],[-2,0,2],[2,0,2],[2,0,-2]]}},
          {"name":"same","material":"r","shape":{"type":"polygon","vertices":[[-1,0,-1],[-1,0,1],[1,0,1],[1,0,-1]]}},
          {"name":"near","material":"r","shape":{"type":"polygon","vertices":[[-1,1e-7,1],[-1,1e-7,1.5],[1,1e-7,1.5],[1,1e-7,1]]}},
          {"name":"sliver","material":"w","shape":{"type":"polygon","vertices":[[-1,0.3,0],[1,0.3,0],[1,0.3000001,0.000001]]}},
          {"name":"wall","material":"w","shape":{"type":"polygon","vertices":[[-2,0,2],[-2,2,2],[2,2,2],[2,0,2]]}},
          {"name":"lamp","material":"lamp","shape":{"type":"polygon","vertices":[[-0.5,1,1.999999],[0.5,1,1.999999],[0.5,1.5,1.999999],[-0.5,1.5,1.999999]]}},
          {"name":"solid","material":"w","shape":{"type":"sphere","center":[0,0.5,-1],"radius":0.3}}]}"#,
    );
    for (eye, look) in [
        (DVec3::new(0.0, 1.5, -1.8), DVec3::new(0.0, 0.0, 0.5)),
        // Inside the sphere.
        (DVec3::new(0.0, 0.5, -1.0), DVec3::new(0.0, 0.5, 0.0)),
    ] {
        let c = cam(eye, look, 16, 50.0);
        sane(&reference(&s, &c, 8), 100.0);
        let (_, img) = solve_render(&s, 30_000, &c, "coincident");
        sane(&img, 100.0);
    }
}

/// The solution's split-half error estimate: present in each version's stats and in the
/// per-version history, and it predicts the actual noise of E in the furnace (uniform E =
/// 2 pi inside: no kernel bias, so the whole error is variance) within a factor 2. Formula 6
/// keeps about pi C1^2 hits in each kernel, so the relative noise per point does not fall
/// with the photon count (h shrinks instead); it must stay near sqrt(R(k)) / C1 = 0.023.
#[test]
fn split_half_error_estimate_predicts_the_noise_of_e() {
    use photonstore::pipeline::render::IrradianceField;
    let s = furnace(0.5);
    let t = tmp("estimate");
    let p = SolveParams::default();
    let a = solve::solve(&s, &p, &t.0, Budget::All { count: 20_000 }, Vec::new()).unwrap();
    let b = solve::solve(&s, &p, &t.0, Budget::All { count: 60_000 }, Vec::new()).unwrap();
    let (ea, eb) = (
        a.error_estimate.clone().unwrap(),
        b.error_estimate.clone().unwrap(),
    );
    assert_eq!(ea.sides, 6);
    for e in [&ea, &eb] {
        assert!(e.rel_std_error > 0.01 && e.rel_std_error < 0.2, "{e:?}");
    }
    assert_eq!(b.convergence.len(), 2);
    assert_eq!(b.convergence[1].photons, 80_000);
    assert!(b.convergence[1].cumulative_seconds > b.convergence[0].cumulative_seconds);
    let sol = photonstore::service::solution::Solution::open(&t.0).unwrap();
    let stored: SolveStats = serde_json::from_value(sol.manifest.stats.clone()).unwrap();
    assert_eq!(stored.convergence, b.convergence);
    // Actual relative RMS error of E over the walls (inside faces), against 2 pi.
    let want = 2.0 * std::f64::consts::PI;
    let (mut se, mut n) = (0.0, 0);
    let mut rng = Rng::new(11, 0, 0);
    for (i, surf) in s.surfaces.iter().enumerate() {
        let bounds = surf.shape.chart_bounds();
        for _ in 0..2000 {
            let u = rng.next_2d_f64();
            let uv = bounds.min + (bounds.max - bounds.min) * u;
            let e = sol.irradiance(i as u32, true, uv, surf.shape.point_at(uv));
            let e = (e.x + e.y + e.z) / 3.0;
            se += (e / want - 1.0).powi(2);
            n += 1;
        }
    }
    let actual = (se / n as f64).sqrt();
    let ratio = eb.rel_std_error / actual;
    eprintln!(
        "split-half estimate {} vs actual {actual} (ratio {ratio})",
        eb.rel_std_error
    );
    assert!(
        ratio > 0.5 && ratio < 2.0,
        "estimate {} vs actual {actual}",
        eb.rel_std_error
    );
}
