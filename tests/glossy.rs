//! Glossy surfaces end to end (issue 5): directional irradiance D, Ward shading from it,
//! the low-roughness switch, and what a scene without glossy parts leaves out.
//!
//! References are independent of the pipeline: the highlight of an emitter over a glossy
//! plane is the direct-lighting integral of `L_e f_r cos` over the emitter's area (the
//! plane sees nothing else: the emitters are black, the background escapes), and a plane
//! under uniform radiance L reflects `L` times the Ward lobe's directional albedo, both
//! integrated numerically here.

mod common;

use std::f64::consts::PI;
use std::path::PathBuf;

use glam::{DVec2, DVec3};
use photonstore::geom::rng::Rng;
use photonstore::material::Ward;
use photonstore::pipeline::grid::Grid;
use photonstore::pipeline::mesh::simplify;
use photonstore::pipeline::params::{MeshParams, ReconstructParams};
use photonstore::pipeline::reconstruct::directional::{HemisphereGrid, reconstruct_directional};
use photonstore::pipeline::reconstruct::groups::{MemberMap, chart_groups};
use photonstore::pipeline::render::glossy::{DirectionalRef, DirectionalSide, from_directional};
use photonstore::pipeline::render::{PinholeCamera, RenderContext, RenderParams};
use photonstore::pipeline::trace::Budget;
use photonstore::pipeline::trace::hit::Hit;
use photonstore::scene::accel::SceneAccel;
use photonstore::scene::{Camera, Material, Polygon, Scene, Shape, Surface};
use photonstore::service::solution::Solution;
use photonstore::service::solve::{SolveParams, SolveStats, solve};

fn tmp(name: &str) -> PathBuf {
    common::temp_path(&format!("glossy-{name}"))
}

/// A parallelogram centred at `c` with half-axes `a`, `b`; its front is `a x b`.
fn quad(name: &str, material: u32, c: DVec3, a: DVec3, b: DVec3) -> Surface {
    Surface {
        name: name.into(),
        material,
        shape: Shape::Polygon(Polygon {
            vertices: vec![c - a - b, c + a - b, c + a + b, c - a + b],
            holes: vec![],
            normals: None,
        }),
    }
}

fn lamp(name: &str, e: DVec3) -> Material {
    Material {
        name: name.into(),
        emission: e,
        two_sided: false,
        ..Material::default()
    }
}

fn gloss(alpha: f64, rs: f64) -> Material {
    Material {
        name: "gloss".into(),
        rs: DVec3::splat(rs),
        alpha_r: alpha,
        ..Material::default()
    }
}

/// The paper's figures 3 and 4: a red and a blue emitter (0.6 m squares facing down,
/// 1.5 m up) over a 4 x 4 m glossy plane (rs 0.8, no diffuse part).
fn emitters_scene(alpha: f64) -> Scene {
    let materials = vec![
        gloss(alpha, 0.8),
        lamp("red", DVec3::new(10.0, 0.5, 0.5)),
        lamp("blue", DVec3::new(0.5, 0.5, 10.0)),
    ];
    let surfaces = vec![
        quad("plane", 0, DVec3::ZERO, DVec3::X * 2.0, DVec3::Z * -2.0),
        quad("red", 1, RED_C, DVec3::X * 0.3, DVec3::Z * 0.3),
        quad("blue", 2, BLUE_C, DVec3::X * 0.3, DVec3::Z * 0.3),
    ];
    Scene::new(materials, surfaces, vec![], vec![]).unwrap()
}

const RED_C: DVec3 = DVec3::new(-0.8, 1.5, 0.0);
const BLUE_C: DVec3 = DVec3::new(0.8, 1.5, 0.0);
const EYE: DVec3 = DVec3::new(0.0, 1.2, -3.5);

/// Plane-local direction (z = the plane's normal +y).
fn local(w: DVec3) -> DVec3 {
    DVec3::new(w.x, w.z, w.y)
}

/// Direct-lighting reference at plane point `p` seen from `EYE`: sum over both emitters of
/// `int L_e rs f(wi, wo) cos_i cos_e / r^2 dA`, midpoint rule on 80 x 80 cells each.
fn highlight_reference(p: DVec3, alpha: f64) -> DVec3 {
    let ward = Ward::isotropic(alpha).unwrap();
    let wo = local((EYE - p).normalize());
    let mut sum = DVec3::ZERO;
    for (c, e) in [
        (RED_C, DVec3::new(10.0, 0.5, 0.5)),
        (BLUE_C, DVec3::new(0.5, 0.5, 10.0)),
    ] {
        let n = 80;
        let da = (0.6 / n as f64) * (0.6 / n as f64);
        for i in 0..n {
            for j in 0..n {
                let q = c + DVec3::new(
                    -0.3 + (i as f64 + 0.5) * 0.6 / n as f64,
                    0.0,
                    -0.3 + (j as f64 + 0.5) * 0.6 / n as f64,
                );
                let d = q - p;
                let r2 = d.length_squared();
                let wi = d / r2.sqrt();
                // cos_i = wi.y (plane normal +y), cos_e = wi.y (emitter faces -y).
                sum += e * 0.8 * ward.eval(local(wi), wo) * wi.y * wi.y / r2 * da;
            }
        }
    }
    sum
}

/// The point where the eye sees the mirror image of emitter centre `c`.
fn mirror_point(c: DVec3) -> DVec3 {
    let e = DVec3::new(EYE.x, -EYE.y, EYE.z);
    let t = e.y / (e.y - c.y);
    e + (c - e) * t
}

fn solve_scene(
    scene: &Scene,
    name: &str,
    photons: u64,
    params: &SolveParams,
) -> (PathBuf, SolveStats) {
    let dir = tmp(name);
    let stats = solve(scene, params, &dir, Budget::All { count: photons }, vec![]).unwrap();
    (dir, stats)
}

fn radiance_at(ctx: &RenderContext<'_, Solution>, p: DVec3, seed: u64, reps: u64) -> DVec3 {
    let d = (p - EYE).normalize();
    let mut s = DVec3::ZERO;
    for k in 0..reps {
        let mut rng = Rng::new(seed, k, 7);
        s += ctx.radiance(EYE, d, 0, &mut rng);
    }
    s / reps as f64
}

/// Peak errors of the D grid against the direct integral for C3 (C4 = C3/2) and the D
/// lattice spacing: `cargo test --test glossy -- --ignored --nocapture measure_`.
#[test]
#[ignore]
fn measure_glossy_defaults() {
    let sweep: Vec<(f64, f64)> = std::env::var("GLOSSY_SWEEP")
        .ok()
        .map(|s| {
            s.split(';')
                .map(|p| {
                    let v: Vec<f64> = p.split(',').map(|x| x.parse().unwrap()).collect();
                    (v[0], v[1])
                })
                .collect()
        })
        .unwrap_or(vec![(25.0, 0.5), (15.0, 0.5), (25.0, 0.25)]);
    for (c3, ratio) in sweep {
        for alpha in [0.2, 0.1, 0.05] {
            let mut params = SolveParams::default();
            params.reconstruct.c3 = c3;
            params.reconstruct.c4 = c3 / 2.0;
            params.reconstruct.d_spatial_ratio = ratio;
            params.reconstruct.glossy_trace_alpha = 0.0;
            params.reconstruct.glossy_trace_ratio = 0.0;
            let scene = emitters_scene(alpha);
            let (dir, _) = solve_scene(
                &scene,
                &format!("measure-{c3}-{ratio}-{alpha}"),
                300_000,
                &params,
            );
            let sol = Solution::open(&dir).unwrap();
            let accel = SceneAccel::new(&sol.scene);
            let ctx = RenderContext::new(&sol.scene, &accel, &sol, RenderParams::default());
            let mut errs = Vec::new();
            for (c, ch) in [(RED_C, 0usize), (BLUE_C, 2usize)] {
                let m = mirror_point(c);
                let (mut rp, mut gp) = (0.0f64, 0.0f64);
                for i in -7..=7 {
                    for j in -7..=7 {
                        let p = m + DVec3::new(i as f64 * 0.04, 0.0, j as f64 * 0.06);
                        rp = rp.max(highlight_reference(p, alpha).to_array()[ch]);
                        gp = gp.max(radiance_at(&ctx, p, 3, 1).to_array()[ch]);
                    }
                }
                errs.push(format!("{:+.1}%", 100.0 * (gp / rp - 1.0)));
            }
            eprintln!("C3 {c3} ratio {ratio} alpha {alpha}: peaks {errs:?}");
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
}

#[test]
fn each_emitters_highlight_is_present_and_its_peak_matches_the_direct_integral() {
    for alpha in [0.2, 0.1, 0.05] {
        let scene = emitters_scene(alpha);
        let (dir, stats) = solve_scene(
            &scene,
            &format!("fig34-{alpha}"),
            400_000,
            &SolveParams::default(),
        );
        // alpha 0.2 is carried by D; 0.1 and 0.05 are under 1.5 h' at this photon count.
        let traced = alpha < 0.15;
        assert_eq!(
            stats.directional_grids == 0,
            traced,
            "alpha {alpha}: {:?}",
            stats.sides
        );
        let sol = Solution::open(&dir).unwrap();
        let accel = SceneAccel::new(&sol.scene);
        let params = RenderParams {
            glossy_trace_samples: 64,
            ..RenderParams::default()
        };
        let ctx = RenderContext::new(&sol.scene, &accel, &sol, params);
        for (name, c, ch) in [("red", RED_C, 0usize), ("blue", BLUE_C, 2usize)] {
            let m = mirror_point(c);
            let (mut ref_peak, mut got_peak, mut got_at_ref) = (0.0f64, 0.0f64, 0.0f64);
            let mut best = 0.0;
            for i in -7..=7 {
                for j in -7..=7 {
                    let p = m + DVec3::new(i as f64 * 0.04, 0.0, j as f64 * 0.06);
                    let r = highlight_reference(p, alpha).to_array()[ch];
                    let g = radiance_at(&ctx, p, 3, 4);
                    assert!(g.is_finite() && g.min_element() >= 0.0, "{g:?}");
                    let g = g.to_array()[ch];
                    if r > ref_peak {
                        ref_peak = r;
                        got_at_ref = g;
                    }
                    if g > got_peak {
                        got_peak = g;
                        best = r;
                    }
                }
            }
            eprintln!(
                "alpha {alpha} {name}: reference peak {ref_peak:.4}, rendered peak {got_peak:.4} ({:+.1}%), rendered at the reference peak {got_at_ref:.4}, reference at the rendered peak {best:.4}",
                100.0 * (got_peak / ref_peak - 1.0)
            );
            assert!(ref_peak > 0.1, "the reference has a highlight");
            assert!(
                (got_peak / ref_peak - 1.0).abs() < 0.2,
                "alpha {alpha} {name}: peak {got_peak} vs {ref_peak}"
            );
            // Present where it should be: the rendered peak sits on the reference highlight.
            assert!(best > 0.5 * ref_peak && got_at_ref > 0.5 * ref_peak);
        }
        // No pixel NaN or negative.
        let cam = PinholeCamera::new(&Camera {
            eye: EYE,
            look: DVec3::new(0.0, 0.0, -1.0),
            up: DVec3::Y,
            fov_deg: 50.0,
            width: 48,
            height: 32,
        })
        .unwrap();
        let img = ctx.render(&cam);
        assert!(
            img.pixels
                .iter()
                .flatten()
                .all(|c| c.is_finite() && *c >= 0.0)
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// A 2 x 2 m glossy floor inside a 0.5 m high box whose walls and ceiling emit radiance 1
/// inward and reflect nothing: the floor sees L = 1 from every direction.
fn sky_scene(alpha: f64) -> Scene {
    let materials = vec![gloss(alpha, 0.8), lamp("sky", DVec3::ONE)];
    let (x, y, z) = (DVec3::X, DVec3::Y, DVec3::Z);
    let surfaces = vec![
        quad("floor", 0, DVec3::ZERO, x, -z),
        quad("ceiling", 1, y * 0.5, x, z),
        quad("north", 1, DVec3::new(0.0, 0.25, 1.0), y * 0.25, x),
        quad("south", 1, DVec3::new(0.0, 0.25, -1.0), x, y * 0.25),
        quad("east", 1, DVec3::new(1.0, 0.25, 0.0), z, y * 0.25),
        quad("west", 1, DVec3::new(-1.0, 0.25, 0.0), y * 0.25, z),
    ];
    Scene::new(materials, surfaces, vec![], vec![]).unwrap()
}

fn ward_albedo(ward: &Ward, wo: DVec3) -> f64 {
    let (nt, np) = (500, 1000);
    let (dt, dp) = (PI / 2.0 / nt as f64, 2.0 * PI / np as f64);
    let mut s = 0.0;
    for i in 0..nt {
        let (t0, t1) = (i as f64 * dt, (i + 1) as f64 * dt);
        let t = 0.5 * (t0 + t1);
        let om = dp * (t0.cos() - t1.cos());
        for j in 0..np {
            let p = (j as f64 + 0.5) * dp;
            let w = DVec3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos());
            s += ward.eval(w, wo) * w.z * om;
        }
    }
    s
}

#[test]
fn a_rough_plane_under_uniform_radiance_reflects_its_directional_albedo() {
    let alpha = 0.5;
    let scene = sky_scene(alpha);
    let (dir, stats) = solve_scene(&scene, "sky", 1_600_000, &SolveParams::default());
    assert!(stats.directional_grids > 0);
    let sol = Solution::open(&dir).unwrap();
    let accel = SceneAccel::new(&sol.scene);
    let ctx = RenderContext::new(&sol.scene, &accel, &sol, RenderParams::default());
    let ward = Ward::isotropic(alpha).unwrap();
    let eye = DVec3::new(0.0, 0.45, -0.95);
    let (mut got_sum, mut want_sum) = (0.0, 0.0);
    for i in -2..=2 {
        for j in -2..=2 {
            let p = DVec3::new(i as f64 * 0.25, 0.0, j as f64 * 0.25 + 0.1);
            let d = (p - eye).normalize();
            let mut rng = Rng::new(1, 0, 0);
            let got = ctx.radiance(eye, d, 0, &mut rng);
            assert!(got.is_finite());
            let want = 0.8 * ward_albedo(&ward, local(-d));
            eprintln!("point {i},{j}: {:.4} vs albedo {want:.4}", got.x);
            assert!((got.x / want - 1.0).abs() < 0.08, "{got:?} vs {want}");
            got_sum += got.x;
            want_sum += want;
        }
    }
    eprintln!("mean ratio {:.4}", got_sum / want_sum);
    assert!((got_sum / want_sum - 1.0).abs() < 0.03);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A diffuse floor under a lamp, and a diffuse wall.
fn diffuse_scene() -> Scene {
    let materials = vec![
        Material {
            name: "white".into(),
            rd: DVec3::splat(0.7),
            ..Material::default()
        },
        lamp("lamp", DVec3::splat(5.0)),
    ];
    let surfaces = vec![
        quad("floor", 0, DVec3::ZERO, DVec3::X, DVec3::Z * -1.0),
        quad(
            "wall",
            0,
            DVec3::new(0.0, 0.5, 1.0),
            DVec3::Y * 0.5,
            DVec3::X,
        ),
        quad(
            "lamp",
            1,
            DVec3::new(0.0, 1.0, 0.0),
            DVec3::X * 0.2,
            DVec3::Z * 0.2,
        ),
    ];
    Scene::new(materials, surfaces, vec![], vec![]).unwrap()
}

#[test]
fn a_diffuse_scene_stores_no_directional_grid_and_renders_the_same_without_the_glossy_path() {
    let scene = diffuse_scene();
    let on = SolveParams::default();
    let mut off = SolveParams::default();
    off.reconstruct.directional = false;
    let cam = Camera {
        eye: DVec3::new(0.0, 0.6, -1.8),
        look: DVec3::new(0.0, 0.3, 0.0),
        up: DVec3::Y,
        fov_deg: 50.0,
        width: 48,
        height: 48,
    };
    let mut images = Vec::new();
    for (name, p) in [("on", &on), ("off", &off)] {
        let (dir, stats) = solve_scene(&scene, &format!("diffuse-{name}"), 50_000, p);
        assert_eq!(stats.directional_grids, 0);
        assert!(
            stats
                .sides
                .iter()
                .all(|s| s.d_bytes == 0 && s.glossy == "none")
        );
        let lo = stats
            .left_out
            .iter()
            .find(|l| l.what == "directional irradiance grids")
            .unwrap();
        assert_eq!(lo.count, 3, "every surface: {lo:?}");
        let sol = Solution::open(&dir).unwrap();
        let accel = SceneAccel::new(&sol.scene);
        let ctx = RenderContext::new(&sol.scene, &accel, &sol, RenderParams::default());
        images.push(ctx.render(&PinholeCamera::new(&cam).unwrap()));
        let _ = std::fs::remove_dir_all(&dir);
    }
    assert!(images[0].mean()[0] > 0.0);
    assert_eq!(images[0].pixels, images[1].pixels);
}

#[test]
fn glossy_sides_below_the_threshold_trace_and_say_so() {
    let scene = emitters_scene(0.01);
    let (dir, stats) = solve_scene(&scene, "traced", 20_000, &SolveParams::default());
    assert_eq!(stats.directional_grids, 0);
    let lo = stats
        .left_out
        .iter()
        .find(|l| {
            l.what
                .starts_with("directional irradiance grids on glossy surfaces below")
        })
        .unwrap();
    assert_eq!(lo.count, 1);
    assert_eq!(
        stats.glossy_trace_alpha,
        ReconstructParams::default().glossy_trace_alpha
    );
    // Without a diffuse part the traced plane needs no E either: nothing is stored for it.
    assert!(stats.sides.iter().all(|s| s.glossy != "directional"));
    let _ = std::fs::remove_dir_all(&dir);
    // The same plane at 0.2 stores D, and its empty slices are counted.
    let scene = emitters_scene(0.05);
    let (dir, stats) = solve_scene(&scene, "declined", 20_000, &SolveParams::default());
    assert_eq!(stats.directional_grids, 0);
    assert!(
        stats.directional_declined.len() == 1
            && stats.directional_declined[0].contains("glossy_trace_ratio"),
        "{:?}",
        stats.directional_declined
    );
    let _ = std::fs::remove_dir_all(&dir);
    let scene = emitters_scene(0.2);
    let mut params = SolveParams::default();
    params.reconstruct.glossy_trace_ratio = 0.0;
    let (dir, stats) = solve_scene(&scene, "grid", 50_000, &params);
    let side = stats
        .sides
        .iter()
        .find(|s| s.glossy == "directional")
        .unwrap();
    assert!(side.d_bytes > 0 && side.e_bytes > 0 && side.d_slices > 0);
    let empty = stats
        .left_out
        .iter()
        .find(|l| l.what == "hemisphere slices of D with no energy")
        .unwrap();
    // Two small emitters light a part of the hemisphere only.
    assert!(empty.count > 0, "{empty:?} vs {side:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_glossy_surface_with_no_hits_renders_finite() {
    // The lamp faces up, away from the plane under it: the plane gets no photon.
    let mut scene_m = vec![gloss(0.2, 0.8), lamp("lamp", DVec3::splat(5.0))];
    scene_m[0].rd = DVec3::splat(0.1);
    let surfaces = vec![
        quad("plane", 0, DVec3::ZERO, DVec3::X, DVec3::Z * -1.0),
        quad(
            "lamp",
            1,
            DVec3::new(0.0, 1.0, 0.0),
            DVec3::X * 0.2,
            DVec3::Z * -0.2,
        ),
    ];
    let scene = Scene::new(scene_m, surfaces, vec![], vec![]).unwrap();
    let (dir, stats) = solve_scene(&scene, "nohits", 10_000, &SolveParams::default());
    assert_eq!(stats.directional_grids, 0);
    let sol = Solution::open(&dir).unwrap();
    let accel = SceneAccel::new(&sol.scene);
    let ctx = RenderContext::new(&sol.scene, &accel, &sol, RenderParams::default());
    let img = ctx.render(
        &PinholeCamera::new(&Camera {
            eye: DVec3::new(0.0, 0.5, -2.0),
            look: DVec3::ZERO,
            up: DVec3::Y,
            fov_deg: 60.0,
            width: 32,
            height: 32,
        })
        .unwrap(),
    );
    assert!(
        img.pixels
            .iter()
            .flatten()
            .all(|c| c.is_finite() && *c >= 0.0)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_glossy_surface_with_one_hit_reconstructs_and_renders_finite() {
    let scene = emitters_scene(0.1);
    let group = chart_groups(&scene)
        .into_iter()
        .find(|g| g.surfaces == vec![0])
        .unwrap();
    let params = ReconstructParams {
        min_hits: 1,
        glossy_trace_ratio: 0.0,
        ..ReconstructParams::default()
    };
    // One hit at the plane's corner, arriving at a grazing angle.
    for (uv, dirn) in [
        (
            DVec2::new(0.0, 0.0),
            DVec3::new(0.9999, 0.0, 0.01).normalize(),
        ),
        (DVec2::new(2.0, 2.0), DVec3::Z),
    ] {
        let hit = Hit {
            uv,
            dir: dirn,
            light: 0,
            direct: false,
            rho: DVec3::ONE,
        };
        let h = 0.5;
        let d = reconstruct_directional(
            &scene,
            &group,
            &[(0, vec![hit])],
            true,
            &[DVec3::ONE; 2],
            h,
            0.1,
            &params,
        )
        .unwrap();
        assert!(!d.slices.is_empty());
        for (_, g) in &d.slices {
            assert!(
                g.values
                    .iter()
                    .flatten()
                    .all(|v| v.is_finite() && *v >= 0.0)
            );
        }
        // D sums to one over the hemisphere where the hit reaches.
        let at = |g: &Grid| g.bilinear(uv).x;
        let total: f64 = d
            .slices
            .iter()
            .map(|(c, g)| at(g) * d.hemisphere.solid_angle(*c as usize))
            .sum();
        assert!((total - 1.0).abs() < 1e-3, "{total}");
        let mut slices = Vec::new();
        slices.resize_with(d.hemisphere.cells(), || None);
        for (c, g) in &d.slices {
            slices[*c as usize] = Some(simplify(g, &MeshParams::default()).0);
        }
        let side = DirectionalSide::new(d.hemisphere, slices);
        let dref = DirectionalRef {
            side: &side,
            map: MemberMap {
                surface: 0,
                origin: DVec2::ZERO,
                x: DVec2::X,
                y: DVec2::Y,
            },
        };
        let ward = Ward::isotropic(0.1).unwrap();
        for e in [DVec3::ZERO, DVec3::ONE, DVec3::splat(1e30)] {
            for wo in [
                DVec3::Z,
                DVec3::new(-0.9999, 0.0, 0.01).normalize(),
                DVec3::new(0.3, 0.4, 0.0),
            ] {
                for min in [1, 100, 10_000] {
                    let v = from_directional(&dref, uv, wo, e, &ward, DVec3::ONE, min);
                    assert!(v.is_finite() && v.min_element() >= 0.0, "{v:?}");
                }
            }
        }
    }
    // Zero hits: no D.
    assert!(
        reconstruct_directional(
            &scene,
            &group,
            &[(0, vec![])],
            true,
            &[DVec3::ONE; 2],
            0.5,
            0.1,
            &params
        )
        .is_err()
    );
    let _ = HemisphereGrid::with_spacing(0.1);
}

/// D is accumulated in bands of lattice rows whose size follows the thread count; every row
/// sums the same terms in the same order whatever the banding, so D is the same to the bit
/// with 1, 2 and 5 threads. A torus wraps in both chart directions, so hits reach rows
/// across both seams (the v images of the accumulation); a plane does not wrap.
#[test]
fn directional_irradiance_does_not_depend_on_the_thread_count() {
    let torus = Surface {
        name: "ring".into(),
        material: 0,
        shape: Shape::Torus {
            center: DVec3::ZERO,
            normal: DVec3::Z,
            r_inner: 0.5,
            r_outer: 1.5,
            inward: false,
        },
    };
    let plane = quad("plane", 0, DVec3::ZERO, DVec3::X * 2.0, DVec3::Z * -2.0);
    for surface in [torus, plane] {
        let scene = Scene::new(vec![gloss(0.2, 0.8)], vec![surface], vec![], vec![]).unwrap();
        let group = chart_groups(&scene).into_iter().next().unwrap();
        let b = scene.surfaces[0].shape.chart_bounds();
        let mut rng = Rng::new(11, 0, 0);
        let hits: Vec<Hit> = (0..20_000)
            .map(|_| {
                let uv = b.min + (b.max - b.min) * DVec2::new(rng.next_f64(), rng.next_f64());
                let (a, z) = (rng.next_f64() * 2.0 * PI, 0.05 + 0.95 * rng.next_f64());
                let s = (1.0 - z * z).sqrt();
                Hit {
                    uv,
                    dir: DVec3::new(s * a.cos(), s * a.sin(), z),
                    light: 0,
                    direct: false,
                    rho: DVec3::splat(0.5 + rng.next_f64()),
                }
            })
            .collect();
        let params = ReconstructParams {
            glossy_trace_ratio: 0.0,
            ..ReconstructParams::default()
        };
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| {
                    reconstruct_directional(
                        &scene,
                        &group,
                        &[(0, hits.clone())],
                        true,
                        &[DVec3::ONE],
                        0.3,
                        0.2,
                        &params,
                    )
                    .unwrap()
                })
        };
        let one = run(1);
        assert!(one.slices.len() > 10, "{}", one.slices.len());
        for threads in [2, 5] {
            let other = run(threads);
            assert_eq!(other.slices.len(), one.slices.len());
            for ((c1, g1), (c2, g2)) in one.slices.iter().zip(&other.slices) {
                assert_eq!(c1, c2);
                let bits = |g: &Grid| -> Vec<u32> {
                    g.values.iter().flatten().map(|v| v.to_bits()).collect()
                };
                assert_eq!(bits(g1), bits(g2), "cell {c1}, {threads} threads");
            }
        }
    }
}

/// The glossy table against formula 5, its oracle: the same solution rendered both ways,
/// compared on 4x4 blocks (the second pass may resample other pixels), and per point and
/// direction on the side's lattice.
#[test]
fn the_glossy_table_renders_formula_5_within_one_percent() {
    let alpha = 0.2;
    let scene = emitters_scene(alpha);
    let (dir, stats) = solve_scene(&scene, "table", 400_000, &SolveParams::default());
    assert!(stats.directional_grids > 0, "{:?}", stats.sides);
    let sol = Solution::open_with(&dir, true).unwrap();
    let table_side = sol.manifest.groups.iter().flat_map(|g| [&g.front, &g.back]);
    assert_eq!(
        table_side
            .flatten()
            .filter_map(|s| s.directional.as_ref())
            .filter(|d| d.table.is_some())
            .count(),
        1,
        "one glossy side, one table"
    );
    let accel = SceneAccel::new(&sol.scene);
    let cam = PinholeCamera::new(&Camera {
        eye: EYE,
        look: DVec3::new(0.0, 0.0, 0.0),
        up: DVec3::Y,
        fov_deg: 60.0,
        width: 96,
        height: 64,
    })
    .unwrap();
    let render = |glossy| {
        let params = RenderParams {
            spp: 1,
            glossy,
            ..RenderParams::default()
        };
        RenderContext::new(&sol.scene, &accel, &sol, params).render(&cam)
    };
    use photonstore::pipeline::render::GlossyShading;
    use photonstore::pipeline::render::image::{block_means, relative_rmse};
    let table = block_means(&render(GlossyShading::Table), 4);
    let oracle = block_means(&render(GlossyShading::Formula5), 4);
    let rel = relative_rmse(&table, &oracle).unwrap();
    eprintln!("table against formula 5, 4x4 blocks: relative RMSE {rel:.5}");
    assert!(rel < 0.01, "{rel}");
    assert!(rel > 0.0, "the two paths are different computations");
    // Per point and direction: random lattice points and outgoing directions up to 80
    // degrees from the normal (beyond, the equal-area grid's rim extension dominates;
    // docs/performance.md), the lookup against formula 5 at the same point.
    {
        use photonstore::pipeline::render::IrradianceField;
        let dref = sol.directional(0, true).unwrap();
        let table = sol.glossy_table(0, true).unwrap().table;
        let ward = Ward::isotropic(alpha).unwrap();
        let whole = DirectionalRef {
            side: dref.side,
            map: MemberMap {
                surface: 0,
                origin: DVec2::ZERO,
                x: DVec2::X,
                y: DVec2::Y,
            },
        };
        let b = table.lattice().bounds;
        let mut rng = Rng::new(3, 0, 0);
        let (mut se, mut sum, n) = (0.0, 0.0, 3000);
        for _ in 0..n {
            let uv = b.min + (b.max - b.min) * rng.next_2d_f64();
            let u = rng.next_2d_f64();
            let z = (80f64.to_radians().cos() + u.x * (1.0 - 80f64.to_radians().cos())).min(1.0);
            let r = (1.0 - z * z).max(0.0).sqrt();
            let wo = DVec3::new(r * (2.0 * PI * u.y).cos(), r * (2.0 * PI * u.y).sin(), z);
            let want = from_directional(&whole, uv, wo, DVec3::ONE, &ward, DVec3::ONE, 100).x;
            let got = table.lookup(uv, wo).x;
            se += (got - want) * (got - want);
            sum += want;
        }
        let rel = (se / n as f64).sqrt() / (sum / n as f64);
        eprintln!(
            "table against formula 5, points and directions under 80 degrees: relative RMSE {rel:.5}"
        );
        assert!(rel < 0.01, "{rel}");
    }
    // A solution opened for rendering reads the table alone, and renders the same.
    let plain = Solution::open(&dir).unwrap();
    let plain_img = RenderContext::new(
        &plain.scene,
        &accel,
        &plain,
        RenderParams {
            spp: 1,
            ..RenderParams::default()
        },
    )
    .render(&cam);
    assert_eq!(block_means(&plain_img, 4).pixels, table.pixels);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Representations of the outgoing glossy radiance against formula 5 on the glossy sides
/// of stored solutions (`PHOTONSTORE_TABLE_STUDY=DIR1,DIR2`, else the figure-3 scene
/// solved here): relative RMSE over random lattice points and directions, bytes, build
/// time. `cargo test --release --test glossy -- --ignored --nocapture measure_glossy_table`.
#[test]
#[ignore]
fn measure_glossy_table() {
    use photonstore::pipeline::glossy_table::{DirectionGrid, DirectionLayout};
    use photonstore::pipeline::render::IrradianceField;
    let dirs: Vec<PathBuf> = match std::env::var("PHOTONSTORE_TABLE_STUDY") {
        Ok(v) => v.split(',').map(PathBuf::from).collect(),
        Err(_) => {
            let (d, _) = solve_scene(
                &emitters_scene(0.2),
                "study",
                400_000,
                &SolveParams::default(),
            );
            vec![d]
        }
    };
    for dir in dirs {
        let sol = Solution::open_with(&dir, true).unwrap();
        for s in 0..sol.scene.surfaces.len() as u32 {
            for front in [true, false] {
                let Some(dref) = sol.directional(s, front) else {
                    continue;
                };
                // Each group once: its first member.
                if sol.scene.surfaces[..s as usize]
                    .iter()
                    .enumerate()
                    .any(|(k, _)| {
                        sol.directional(k as u32, front)
                            .is_some_and(|d| std::ptr::eq(d.side, dref.side))
                    })
                {
                    continue;
                }
                let m = sol.scene.material_of(s as usize);
                let ward = Ward::of_material(m).unwrap();
                let alpha = ward.alpha_x().min(ward.alpha_y());
                let whole = DirectionalRef {
                    side: dref.side,
                    map: MemberMap {
                        surface: s,
                        origin: DVec2::ZERO,
                        x: DVec2::X,
                        y: DVec2::Y,
                    },
                };
                for layout in [DirectionLayout::EqualArea, DirectionLayout::LatLong] {
                    for k in [1.0, 0.5, 0.25] {
                        let grid = DirectionGrid::with_spacing(layout, k * alpha);
                        let t0 = std::time::Instant::now();
                        let Some(t) = dref.side.glossy_table(&ward, 100, grid) else {
                            continue;
                        };
                        let build = t0.elapsed().as_secs_f64();
                        let b = t.lattice().bounds;
                        let mut rng = Rng::new(11, 0, 0);
                        let (mut se, mut se_lin, mut sum, n) = (0.0, 0.0, 0.0, 4000);
                        for _ in 0..n {
                            let uv = b.min + (b.max - b.min) * rng.next_2d_f64();
                            // Directions uniform over the hemisphere.
                            let u = rng.next_2d_f64();
                            let z = u.x;
                            let r = (1.0 - z * z).max(0.0).sqrt();
                            let p = 2.0 * PI * u.y;
                            let wo = DVec3::new(r * p.cos(), r * p.sin(), z);
                            let want = from_directional(
                                &whole,
                                uv,
                                wo,
                                DVec3::ONE,
                                &ward,
                                DVec3::ONE,
                                100,
                            )
                            .x;
                            let got = t.lookup(uv, wo).x;
                            let lin = t.lookup_bilinear(uv, wo).x;
                            se += (got - want) * (got - want);
                            se_lin += (lin - want) * (lin - want);
                            sum += want;
                        }
                        eprintln!(
                            "{} surface {s} front {front} alpha {alpha}: {layout:?} spacing {k} alpha, {} x {} directions x {} points: rel RMSE bicubic {:.5}, bilinear {:.5}, {:.1} MB, build {:.2} s",
                            dir.display(),
                            grid.na,
                            grid.nb,
                            t.lattice().points(),
                            (se / n as f64).sqrt() / (sum / n as f64),
                            (se_lin / n as f64).sqrt() / (sum / n as f64),
                            t.memory_bytes() as f64 / 1e6,
                            build
                        );
                    }
                }
            }
        }
    }
}
