//! Reconstruction against closed forms: uniformly lit squares (border correction), a point
//! light and a small square area light over a plane (formula 2 with the bandwidth of
//! formula 6), two-sided panels, degenerate inputs, and coplanar grouping on real scenes.
//!
//! The `#[ignore]`d tests are the measurements behind the defaults of
//! `ReconstructParams`; run them with
//! `cargo test --release --test reconstruct -- --ignored --nocapture`.

mod common;

use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::path::PathBuf;

use glam::{DVec2, DVec3};
use photonstore::pipeline::grid::Grid;
use photonstore::pipeline::params::{ReconstructParams, TraceParams};
use photonstore::pipeline::reconstruct::{
    BorderCorrection, KernelKind, Reconstruction, chart_groups, reconstruct_group,
    reconstruct_irradiance,
};
use photonstore::pipeline::trace::hit::{self, Hit};
use photonstore::pipeline::trace::{Budget, TraceContext, allocate, run_batch, work_units};
use photonstore::scene::accel::SceneAccel;
use photonstore::scene::{Light, LightKind, Material, Polygon, Scene, Shape, Surface};

// ---------------------------------------------------------------------------------------
// Scenes and tracing

/// Traces `photons` photons (seed `seed`) and decodes every surface's hits; returns the hits
/// per surface and Phi_i / m_i per light.
fn trace(scene: &Scene, photons: u64, seed: u64) -> (BTreeMap<u32, Vec<Hit>>, Vec<DVec3>) {
    let accel = SceneAccel::new(scene);
    let params = TraceParams {
        seed,
        ..TraceParams::default()
    };
    let ctx = TraceContext::new(scene, &accel, params.clone());
    let emitted = vec![0; scene.lights.len()];
    let add = allocate(scene, &emitted, Budget::All { count: photons });
    let units = work_units(&emitted, &add, &params);
    let mut files: BTreeMap<u32, Vec<u8>> = BTreeMap::new();
    run_batch::<photonstore::cancel::Cancelled>(
        &ctx,
        &units,
        &mut |s, b| {
            files.entry(s).or_default().extend_from_slice(b);
            Ok(())
        },
        &mut |_, _| {},
    )
    .unwrap();
    let hits = files
        .into_iter()
        .map(|(s, bytes)| {
            let b = scene.surfaces[s as usize].shape.chart_bounds();
            let h = bytes
                .chunks_exact(hit::HIT_BYTES)
                .map(|r| hit::decode(r.try_into().unwrap(), &b))
                .collect();
            (s, h)
        })
        .collect();
    let ppp = (0..scene.lights.len())
        .map(|i| {
            if add[i] > 0 {
                scene.light_power(i) / add[i] as f64
            } else {
                DVec3::ZERO
            }
        })
        .collect();
    (hits, ppp)
}

fn grey() -> Material {
    Material {
        name: "grey".into(),
        rd: DVec3::splat(0.5),
        ..Material::default()
    }
}

fn lamp(l: f64) -> Material {
    Material {
        name: "lamp".into(),
        emission: DVec3::splat(l),
        two_sided: false,
        ..Material::default()
    }
}

/// A horizontal square of side `2 half` centred at height `y`, facing +y (`up`) or -y.
fn square_at(half: f64, y: f64, up: bool, material: u32) -> Surface {
    let mut v = vec![
        DVec3::new(-half, y, -half),
        DVec3::new(-half, y, half),
        DVec3::new(half, y, half),
        DVec3::new(half, y, -half),
    ];
    if !up {
        v.reverse();
    }
    Surface {
        name: format!("square{y}"),
        material,
        shape: Shape::Polygon(Polygon {
            vertices: v,
            holes: vec![],
            normals: None,
        }),
    }
}

/// A 1 m square lit by a narrow uniform spot 10 m above its centre whose cone just covers
/// it: E = I H / (H^2 + r^2)^(3/2), flat to 0.75%, and 64% of the photons land.
fn spot_over_square() -> (Scene, impl Fn(DVec3) -> f64) {
    let height = 10.0;
    let cutoff = (0.5f64.hypot(0.5) * 1.02 / height).atan().to_degrees();
    let light = Light {
        name: "spot".into(),
        kind: LightKind::Spot {
            position: DVec3::new(0.0, height, 0.0),
            direction: DVec3::NEG_Y,
            intensity: DVec3::ONE,
            cutoff_deg: cutoff,
            exponent: 0.0,
        },
    };
    let scene = Scene::new(
        vec![grey()],
        vec![square_at(0.5, 0.0, true, 0)],
        vec![light],
        vec![],
    )
    .unwrap();
    let e = move |p: DVec3| {
        let r2 = p.x * p.x + p.z * p.z;
        height / (height * height + r2).powf(1.5)
    };
    (scene, e)
}

/// A point light of 1 W/sr at height `height` over a square plane of side `2 half`.
fn point_over_plane(height: f64, half: f64) -> (Scene, impl Fn(DVec3) -> f64) {
    let light = Light {
        name: "bulb".into(),
        kind: LightKind::Point {
            position: DVec3::new(0.0, height, 0.0),
            intensity: DVec3::ONE,
        },
    };
    let scene = Scene::new(
        vec![grey()],
        vec![square_at(half, 0.0, true, 0)],
        vec![light],
        vec![],
    )
    .unwrap();
    let e = move |p: DVec3| {
        let r2 = p.x * p.x + p.z * p.z;
        height / (height * height + r2).powf(1.5)
    };
    (scene, e)
}

/// Irradiance at `x` (normal `n`) from a Lambertian polygon of radiance `l` (Lambert's
/// formula: E = L/2 sum_k gamma_k n . (r_k x r_k+1) / |r_k x r_k+1|).
fn polygon_irradiance(x: DVec3, n: DVec3, poly: &[DVec3], l: f64) -> f64 {
    let mut s = 0.0;
    for k in 0..poly.len() {
        let a = (poly[k] - x).normalize();
        let b = (poly[(k + 1) % poly.len()] - x).normalize();
        let c = a.cross(b);
        let gamma = a.dot(b).clamp(-1.0, 1.0).acos();
        if c.length() > 0.0 {
            s += gamma * n.dot(c / c.length());
        }
    }
    0.5 * l * s.abs()
}

/// A square lamp of side `2 side_half` (radiance 1, one-sided, facing down) at `height`
/// over a square plane of side `2 half`.
fn lamp_over_plane(side_half: f64, height: f64, half: f64) -> (Scene, impl Fn(DVec3) -> f64) {
    let lamp_s = square_at(side_half, height, false, 1);
    let Shape::Polygon(p) = &lamp_s.shape else {
        unreachable!()
    };
    let verts = p.vertices.clone();
    let scene = Scene::new(
        vec![grey(), lamp(1.0)],
        vec![square_at(half, 0.0, true, 0), lamp_s],
        vec![],
        vec![],
    )
    .unwrap();
    let e = move |x: DVec3| polygon_irradiance(x, DVec3::Y, &verts, 1.0);
    (scene, e)
}

/// Synthetic hits uniform over the square [0, 1]^2 of the chart, front side, power such
/// that E = 1 W/m^2 (n hits of 1/n W each on 1 m^2).
fn uniform_hits(n: usize, seed: u64) -> Vec<Hit> {
    let mut rng = photonstore::geom::rng::Rng::new(seed, 0, 0);
    (0..n)
        .map(|_| Hit {
            uv: rng.next_2d_f64(),
            dir: DVec3::Z,
            light: 0,
            direct: false,
            rho: DVec3::ONE,
        })
        .collect()
}

fn unit_square_shape() -> Shape {
    Shape::Polygon(Polygon {
        vertices: vec![
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(1.0, 1.0, 0.0),
            DVec3::new(0.0, 1.0, 0.0),
        ],
        holes: vec![],
        normals: None,
    })
}

// ---------------------------------------------------------------------------------------
// Error statistics

/// Relative errors of a grid against `truth` (world point -> E), split by region of a
/// rectangle-shaped surface: corner (within `h` of two sides), edge (within `h` of one) and
/// interior.
#[derive(Debug, Default, Clone, Copy)]
struct Errors {
    rms: [f64; 3],
    bias: [f64; 3],
    max: [f64; 3],
    count: [usize; 3],
}

impl Errors {
    fn of(shape: &Shape, grid: &Grid, h: f64, truth: impl Fn(DVec3) -> f64) -> Errors {
        let b = grid.bounds;
        let mut e = Errors::default();
        for j in 0..grid.nv {
            for i in 0..grid.nu {
                if !grid.inside[j * grid.nu + i] {
                    continue;
                }
                let uv = grid.point(i, j);
                let want = truth(shape.point_at(uv));
                let got = grid.at(i, j).x;
                let rel = got / want - 1.0;
                let near_u = uv.x - b.min.x < h || b.max.x - uv.x < h;
                let near_v = uv.y - b.min.y < h || b.max.y - uv.y < h;
                let r = match (near_u, near_v) {
                    (true, true) => 0,
                    (true, false) | (false, true) => 1,
                    _ => 2,
                };
                e.rms[r] += rel * rel;
                e.bias[r] += rel;
                e.max[r] = e.max[r].max(rel.abs());
                e.count[r] += 1;
            }
        }
        for r in 0..3 {
            let c = e.count[r].max(1) as f64;
            e.rms[r] = (e.rms[r] / c).sqrt();
            e.bias[r] /= c;
        }
        e
    }

    fn all_rms(&self) -> f64 {
        let n: usize = self.count.iter().sum();
        let s: f64 = (0..3)
            .map(|r| self.rms[r].powi(2) * self.count[r] as f64)
            .sum();
        (s / n.max(1) as f64).sqrt()
    }
}

fn pct(x: f64) -> String {
    format!("{:6.2}%", 100.0 * x)
}

fn grid_of(r: &Reconstruction) -> &Grid {
    r.grid
        .as_ref()
        .unwrap_or_else(|| panic!("no grid: {:?}", r.note))
}

// ---------------------------------------------------------------------------------------
// Measurements (ignored)

/// Analytic E at a world point.
type Truth = Box<dyn Fn(DVec3) -> f64>;
/// Hits per surface and power per photon, as [`trace`] returns them.
type Traced = (BTreeMap<u32, Vec<Hit>>, Vec<DVec3>);

#[test]
#[ignore = "measurement: prints the table behind the C1 default"]
fn measure_c1() {
    let cases: Vec<(&str, Scene, Truth)> = {
        let (s1, e1) = point_over_plane(1.0, 2.0);
        let (s2, e2) = lamp_over_plane(0.1, 0.5, 2.0);
        let (s3, e3) = spot_over_square();
        vec![
            ("point 1 m over 4x4 m", s1, Box::new(e1)),
            ("0.2 m lamp 0.5 m over 4x4 m", s2, Box::new(e2)),
            ("spot over 1 m square", s3, Box::new(e3)),
        ]
    };
    for (name, scene, truth) in &cases {
        let (hits, ppp) = trace(scene, 1_000_000, 1);
        let shape = &scene.surfaces[0].shape;
        let h0 = &hits[&0];
        println!("\n{name}: {} hits", h0.len());
        println!(
            "  C1   h (m)    rms all  rms corner rms edge rms inner  bias corner bias edge bias inner  rms bright bias bright"
        );
        for c1 in [10.0, 14.0, 20.0, 28.0, 32.0, 40.0, 48.0, 56.0, 80.0] {
            let p = ReconstructParams {
                adaptive_scales: 1,
                c1,
                c2: c1 / 2.0,
                ..ReconstructParams::default()
            };
            let r = reconstruct_irradiance(shape, h0, true, &ppp, &p);
            let g = grid_of(&r);
            let e = Errors::of(shape, g, r.h, truth);
            let (bright, bias) = bright_errors(shape, g, truth);
            println!(
                "  {c1:4} {:.4} {} {} {} {}  {} {} {}  {} {}",
                r.h,
                pct(e.all_rms()),
                pct(e.rms[0]),
                pct(e.rms[1]),
                pct(e.rms[2]),
                pct(e.bias[0]),
                pct(e.bias[1]),
                pct(e.bias[2]),
                pct(bright),
                pct(bias)
            );
        }
    }
}

/// RMS and mean relative error over the grid points where E exceeds half its maximum.
fn bright_errors(shape: &Shape, g: &Grid, truth: impl Fn(DVec3) -> f64) -> (f64, f64) {
    let mut max: f64 = 0.0;
    for j in 0..g.nv {
        for i in 0..g.nu {
            max = max.max(truth(shape.point_at(g.point(i, j))));
        }
    }
    let (mut s2, mut s1, mut n) = (0.0, 0.0, 0.0);
    for j in 0..g.nv {
        for i in 0..g.nu {
            let want = truth(shape.point_at(g.point(i, j)));
            if g.inside[j * g.nu + i] && want > 0.5 * max {
                let rel = g.at(i, j).x / want - 1.0;
                s2 += rel * rel;
                s1 += rel;
                n += 1.0;
            }
        }
    }
    ((s2 / n).sqrt(), s1 / n)
}

#[test]
#[ignore = "measurement: the small lamp's error per region against the photon count"]
fn measure_lamp_photons() {
    // The configuration of small_square_lamp_over_a_plane_matches_lamberts_formula, where
    // E at the plane's corners is 1% of the peak: how the error of each region falls with
    // the photon count, with C1 fixed (formula 6) and growing (the default).
    let (scene, truth) = lamp_over_plane(0.1, 0.5, 1.0);
    let s = &scene.surfaces[0].shape;
    println!(
        "photons       C1  rms corner  rms edge  rms inner  bias corner  bias edge  bright rms"
    );
    for (photons, growth) in [
        (1_000_000u64, false),
        (4_000_000, false),
        (16_000_000, false),
        (4_000_000, true),
        (16_000_000, true),
    ] {
        let (hits, ppp) = trace(&scene, photons, 6);
        // C1 fixed (formula 6), or growing beyond 1e6 hits (the default).
        // One kernel width, C1 = 28 (the default before the adaptive width).
        let p = ReconstructParams {
            c1_growth_hits: if growth { 1e6 } else { f64::INFINITY },
            adaptive_scales: 1,
            c1: 28.0,
            c2: 28.0 / 3.0,
            ..ReconstructParams::default()
        };
        let c1 = if growth {
            p.c1 * (hits[&0].len() as f64 / 1e6).max(1.0).cbrt()
        } else {
            p.c1
        };
        let r = reconstruct_irradiance(s, &hits[&0], true, &ppp, &p);
        let g = grid_of(&r);
        let e = Errors::of(s, g, r.h, &truth);
        let (bright, _) = bright_errors(s, g, &truth);
        println!(
            "{photons:>9} {c1:>6.1} {} {} {} {} {} {}",
            pct(e.rms[0]),
            pct(e.rms[1]),
            pct(e.rms[2]),
            pct(e.bias[0]),
            pct(e.bias[1]),
            pct(bright)
        );
    }
}

#[test]
#[ignore = "measurement: the adaptive kernel width against formula 6's single h"]
fn measure_adaptive() {
    // The lamp (E at the corners 1% of the peak), the point light (1/27), the flat spot, all
    // at 1e6 photons: RMS per region, the bright region's RMS and bias.
    let (lamp, lamp_truth) = lamp_over_plane(0.1, 0.5, 1.0);
    let (point, point_truth) = point_over_plane(1.0, 2.0);
    let (spot, spot_truth) = spot_over_square();
    type Truth<'a> = &'a dyn Fn(DVec3) -> f64;
    let cases: [(&str, &Scene, Truth<'_>, u64); 3] = [
        ("lamp", &lamp, &lamp_truth, 6),
        ("point", &point, &point_truth, 4),
        ("spot", &spot, &spot_truth, 2),
    ];
    let single = |c1: f64| ReconstructParams {
        c1,
        c2: c1 / 3.0,
        adaptive_scales: 1,
        ..ReconstructParams::default()
    };
    let settings = [
        ("one width, C1 = 28", single(28.0)),
        ("one width, C1 = 10", single(10.0)),
        ("default", ReconstructParams::default()),
        (
            "4 scales",
            ReconstructParams {
                adaptive_scales: 4,
                ..ReconstructParams::default()
            },
        ),
    ];
    for (name, scene, truth, seed) in cases {
        let (hits, ppp) = trace(scene, 1_000_000, seed);
        let s = &scene.surfaces[0].shape;
        println!(
            "{name}: setting  rms corner  edge  inner  all  bright rms  bright bias  mean scale"
        );
        for (label, p) in &settings {
            let t = std::time::Instant::now();
            let r = reconstruct_irradiance(s, &hits[&0], true, &ppp, p);
            let secs = t.elapsed().as_secs_f64();
            let g = grid_of(&r);
            let e = Errors::of(s, g, r.h, truth);
            let (bright, bias) = bright_errors(s, g, truth);
            println!(
                "{name}: {label:<20} {} {} {} {} {} {} {:.2} {secs:.2}s bias c/e {} {}",
                pct(e.rms[0]),
                pct(e.rms[1]),
                pct(e.rms[2]),
                pct(e.all_rms()),
                pct(bright),
                pct(bias),
                r.adaptive.map_or(0.0, |a| a.mean_scale),
                pct(e.bias[0]),
                pct(e.bias[1])
            );
        }
    }
}

#[test]
#[ignore = "measurement: prints the border-correction table"]
fn measure_border() {
    // Uniform E = 1 on the unit square from synthetic hits (4 seeds), and the traced point
    // light 0.5 m over a 1 m square (E at the corners 19% of the centre's; 2 seeds).
    let shape = unit_square_shape();
    let ppp = [DVec3::splat(1e-6)];
    let uniform: Vec<Vec<Hit>> = (0..4).map(|s| uniform_hits(1_000_000, 5 + s)).collect();
    let (scene, truth) = point_over_plane(0.5, 0.5);
    let traced: Vec<Traced> = (0..2).map(|s| trace(&scene, 1_000_000, 3 + s)).collect();
    println!(
        "border          cap  case     C1   rms corner  rms edge  rms inner  bias corner  bias edge  bias inner  max corner  max edge"
    );
    let inf = f64::INFINITY;
    for (border, cap) in [
        (BorderCorrection::None, inf),
        (BorderCorrection::PaperHitScaling, inf),
        (BorderCorrection::Renormalise, inf),
        (BorderCorrection::LocalLinear, inf),
        (BorderCorrection::LocalLinear, 4.0),
        (BorderCorrection::LocalLinear, 2.0),
        (BorderCorrection::LocalLinear, 1.5),
    ] {
        for c1 in [20.0, 40.0] {
            let p = ReconstructParams {
                c1,
                c2: c1 / 2.0,
                adaptive_scales: 1,
                border,
                border_variance_cap: cap,
                ..ReconstructParams::default()
            };
            let mut runs: Vec<(&str, Errors)> = Vec::new();
            for hits in &uniform {
                let r = reconstruct_irradiance(&shape, hits, true, &ppp, &p);
                runs.push(("uniform", Errors::of(&shape, grid_of(&r), r.h, |_| 1.0)));
            }
            let s = &scene.surfaces[0].shape;
            for (hits, tppp) in &traced {
                let r = reconstruct_irradiance(s, &hits[&0], true, tppp, &p);
                runs.push(("point", Errors::of(s, grid_of(&r), r.h, &truth)));
            }
            for case in ["uniform", "point"] {
                let es: Vec<&Errors> = runs.iter().filter(|r| r.0 == case).map(|r| &r.1).collect();
                let n = es.len() as f64;
                let mean = |f: &dyn Fn(&Errors) -> f64| es.iter().map(|e| f(e)).sum::<f64>() / n;
                let rms = |f: &dyn Fn(&Errors) -> f64| {
                    (es.iter().map(|e| f(e).powi(2)).sum::<f64>() / n).sqrt()
                };
                println!(
                    "{border:15?} {cap:4} {case:8} {c1:4} {} {} {} {} {} {} {} {}",
                    pct(rms(&|e| e.rms[0])),
                    pct(rms(&|e| e.rms[1])),
                    pct(rms(&|e| e.rms[2])),
                    pct(mean(&|e| e.bias[0])),
                    pct(mean(&|e| e.bias[1])),
                    pct(mean(&|e| e.bias[2])),
                    pct(es.iter().map(|e| e.max[0]).fold(0.0, f64::max)),
                    pct(es.iter().map(|e| e.max[1]).fold(0.0, f64::max)),
                );
            }
        }
    }
}

#[test]
#[ignore = "measurement: interpolation error against the grid spacing"]
fn measure_c2() {
    let (scene, truth) = lamp_over_plane(0.1, 0.5, 2.0);
    let (hits, ppp) = trace(&scene, 1_000_000, 1);
    let shape = &scene.surfaces[0].shape;
    let mut rng = photonstore::geom::rng::Rng::new(9, 0, 0);
    let probes: Vec<DVec2> = (0..20000).map(|_| rng.next_2d_f64()).collect();
    println!(
        "  C1   C2    d (m)   points  rms at grid points (bright)  rms bilinear at random points (bright)"
    );
    for c2 in [40.0 / 2.0, 40.0 / 3.0, 40.0 / 5.0, 40.0 / 8.0] {
        let p = ReconstructParams {
            c1: 40.0,
            c2,
            adaptive_scales: 1,
            ..ReconstructParams::default()
        };
        let r = reconstruct_irradiance(shape, &hits[&0], true, &ppp, &p);
        let g = grid_of(&r);
        let (at, _) = bright_errors(shape, g, &truth);
        let b = g.bounds;
        let peak = truth(DVec3::ZERO);
        let (mut s2, mut n) = (0.0, 0.0);
        for q in &probes {
            let uv = b.min + (b.max - b.min) * *q;
            let want = truth(shape.point_at(uv));
            if want > 0.5 * peak {
                let rel = g.bilinear(uv).x / want - 1.0;
                s2 += rel * rel;
                n += 1.0;
            }
        }
        println!(
            "  40 {c2:5.2} {:.4} {:7} {}                    {}",
            r.d,
            g.nu * g.nv,
            pct(at),
            pct((s2 / n).sqrt())
        );
    }
}

fn shared(rel: &str) -> Option<PathBuf> {
    common::shared(&format!("scenes/{rel}"))
}

#[test]
#[ignore = "timing: run with --release"]
fn zz_timing_cornell() {
    let Some(path) = shared("cornell-box/cornell.mgf") else {
        return;
    };
    let scene = photonstore::scene::load_path(&path).unwrap().scene;
    let (hits, ppp) = trace(&scene, 1_000_000, 1);
    let total: usize = hits.values().map(Vec::len).sum();
    let groups = chart_groups(&scene);
    println!(
        "{} hits over {} surfaces, {} groups",
        total,
        hits.len(),
        groups.len()
    );
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let per_group: Vec<Vec<(u32, Vec<Hit>)>> = groups
        .iter()
        .map(|g| {
            g.surfaces
                .iter()
                .filter_map(|s| hits.get(s).map(|h| (*s, h.clone())))
                .collect()
        })
        .collect();
    for _ in 0..5 {
        let cpu0 = cpu_seconds();
        let t = std::time::Instant::now();
        let out: Vec<Reconstruction> = pool.install(|| {
            use rayon::prelude::*;
            groups
                .par_iter()
                .zip(&per_group)
                .flat_map_iter(|(g, mine)| {
                    [true, false].map(|front| {
                        reconstruct_group(
                            &scene,
                            g,
                            mine,
                            front,
                            &ppp,
                            &ReconstructParams::default(),
                        )
                    })
                })
                .collect()
        });
        print!("cpu {:.2} s, ", cpu_seconds() - cpu0);
        let pts: usize = out
            .iter()
            .filter_map(|r| r.grid.as_ref())
            .map(|g| g.nu * g.nv)
            .sum();
        println!(
            "{:?}: {} grids, {pts} points",
            t.elapsed(),
            out.iter().filter(|r| r.grid.is_some()).count()
        );
    }
}

/// User + system CPU time of this process, seconds (Linux /proc; 0 elsewhere).
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // Fields after the command name (in parentheses): utime is the 12th, stime the 13th.
    let rest = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

// ---------------------------------------------------------------------------------------
// Tests

/// Asserts RMS (per region) and mean relative error per region (corner, edge, interior).
fn assert_regions(e: &Errors, rms: [f64; 3], bias: f64, what: &str) {
    let names = ["corner", "edge", "interior"];
    for (r, name) in names.iter().enumerate() {
        assert!(e.count[r] > 0, "{what}: no {name} points");
        assert!(
            e.rms[r] < rms[r] && e.bias[r].abs() < bias,
            "{what} {name}: rms {} bias {} (limits {}, {bias})",
            rms[r],
            pct(e.rms[r]),
            pct(e.bias[r])
        );
    }
}

#[test]
fn uniformly_lit_square_is_flat_up_to_its_edges_and_corners() {
    // Synthetic hits: E = 1 exactly. With the defaults (C1 = 28) the noise alone is 2.3% RMS
    // inside and twice that at corners; the mean level holds everywhere.
    let shape = unit_square_shape();
    let hits = uniform_hits(1_000_000, 11);
    let ppp = [DVec3::splat(1e-6)];
    let p = ReconstructParams::default();
    let r = reconstruct_irradiance(&shape, &hits, true, &ppp, &p);
    let g = grid_of(&r);
    let e = Errors::of(&shape, g, r.h, |_| 1.0);
    println!("synthetic, defaults, bands of h: {e:?}");
    // The defaults' h is the narrowest of the adaptive ladder (C1 = 10): the bands within
    // h of a corner hold 16 points. Held to the bands of C1 = 28 (formula 6's single width
    // before E's became adaptive, 2.8 h), as then. The corners' mean error is noise: over
    // seeds 11..16 it was +2.2%, -0.6%, +1.2%, +1.4%, -1.0%, 0.0% (rms 3.1% to 3.9%), so
    // the mean level is held to 3% (2.5 sd).
    let e = Errors::of(&shape, g, 2.8 * r.h, |_| 1.0);
    println!("synthetic, defaults, bands of 2.8 h: {e:?}");
    assert_regions(&e, [0.05, 0.04, 0.03], 0.03, "synthetic uniform, defaults");
    assert!(
        g.values
            .iter()
            .flatten()
            .all(|v| v.is_finite() && *v >= 0.0)
    );
    // With the paper's C1 = 40 (a flat E favours wide kernels): within 3% everywhere.
    let wide = ReconstructParams {
        c1: 40.0,
        c2: 40.0 / 3.0,
        adaptive_scales: 1,
        ..p.clone()
    };
    let r = reconstruct_irradiance(&shape, &hits, true, &ppp, &wide);
    let e = Errors::of(&shape, grid_of(&r), r.h, |_| 1.0);
    println!("synthetic, C1 = 40: {e:?}");
    assert_regions(&e, [0.03; 3], 0.01, "synthetic uniform, C1 = 40");
    // Without correction the border darkens: half at an edge, a quarter at a corner.
    let none = ReconstructParams {
        border: BorderCorrection::None,
        ..p.clone()
    };
    let r = reconstruct_irradiance(&shape, &hits, true, &ppp, &none);
    let raw = grid_of(&r);
    let (c, m) = (raw.at(0, 0).x, raw.at(raw.nu / 2, 0).x);
    assert!(
        (c - 0.25).abs() < 0.06 && (m - 0.5).abs() < 0.06,
        "corner {c} edge {m}"
    );

    // Traced: a narrow spot 10 m above a 1 m square, E flat to 0.75% (analytic).
    let (scene, truth) = spot_over_square();
    let (hits, ppp) = trace(&scene, 1_000_000, 2);
    let s = &scene.surfaces[0].shape;
    for (params, rms, what) in [
        // The bound: within 3% everywhere at 1e6 photons, edges and corners included
        // (measured 0.55% / 0.50% / 0.08% with Halton emission).
        (&p, [0.03; 3], "spot, defaults"),
        (&wide, [0.03; 3], "spot, C1 = 40"),
    ] {
        let r = reconstruct_irradiance(s, &hits[&0], true, &ppp, params);
        let e = Errors::of(s, grid_of(&r), r.h, &truth);
        println!("{what}: {e:?}");
        assert_regions(&e, rms, 0.02, what);
    }
}

#[test]
fn noise_falls_with_more_hits_only_because_c1_grows() {
    // Synthetic E = 1 on the unit square. With C1 fixed (formula 6) a kernel holds about
    // pi C1^2 hits whatever their number, so 8 times the hits leave the relative noise where
    // it was; the default's growth of C1 beyond 1e6 hits (8^(1/3) = 2 here) halves it.
    let shape = unit_square_shape();
    let fixed = ReconstructParams {
        c1_growth_hits: f64::INFINITY,
        ..ReconstructParams::default()
    };
    let inner = |n: usize, p: &ReconstructParams| {
        // Power 1/n per hit on 1 m^2: E = 1.
        let ppp = [DVec3::splat(1.0 / n as f64)];
        let r = reconstruct_irradiance(&shape, &uniform_hits(n, 21), true, &ppp, p);
        Errors::of(&shape, grid_of(&r), r.h, |_| 1.0).rms[2]
    };
    let one = inner(1_000_000, &ReconstructParams::default());
    let eight_fixed = inner(8_000_000, &fixed);
    let eight = inner(8_000_000, &ReconstructParams::default());
    println!(
        "interior rms: 1e6 {}, 8e6 fixed {}, 8e6 grown {}",
        pct(one),
        pct(eight_fixed),
        pct(eight)
    );
    assert!(
        (eight_fixed / one - 1.0).abs() < 0.25,
        "{eight_fixed} vs {one}"
    );
    assert!(eight < 0.6 * one, "{eight} vs {one}");
}

#[test]
fn a_shadow_edge_stays_sharp_where_the_flat_parts_get_the_wide_kernel() {
    // Synthetic E = 1 for x < 0.5 and 0.2 beyond (a shadow edge) on the unit square. The
    // adaptive width should average the flat parts like the widest kernel and keep the
    // edge like the narrowest. Measured (flat RMS, edge band mean error): C1 = 10 8.7%,
    // 14.4%; C1 = 40 2.2%, 38.8%; adaptive 2.4%, 17.7%.
    let shape = unit_square_shape();
    let mut keep = photonstore::geom::rng::Rng::new(5, 1, 0);
    let hits: Vec<Hit> = uniform_hits(1_000_000, 31)
        .into_iter()
        .filter(|h| h.uv.x < 0.5 || keep.next_f64() < 0.2)
        .collect();
    let ppp = [DVec3::splat(1e-6)];
    let truth = |x: f64| if x < 0.5 { 1.0 } else { 0.2 };
    let single = |c1: f64| ReconstructParams {
        c1,
        c2: c1 / 2.0,
        adaptive_scales: 1,
        ..ReconstructParams::default()
    };
    // (flat parts' RMS relative error, the edge band's mean absolute relative error)
    let measure = |p: &ReconstructParams| {
        let r = reconstruct_irradiance(&shape, &hits, true, &ppp, p);
        let g = grid_of(&r);
        let (mut flat, mut nf, mut band, mut nb) = (0.0, 0, 0.0, 0);
        for j in 0..g.nv {
            for i in 0..g.nu {
                let uv = g.point(i, j);
                let rel = g.at(i, j).x / truth(uv.x) - 1.0;
                let inner_y = (0.1..0.9).contains(&uv.y);
                if inner_y && ((0.1..0.35).contains(&uv.x) || (0.65..0.9).contains(&uv.x)) {
                    flat += rel * rel;
                    nf += 1;
                }
                if inner_y && (uv.x - 0.5).abs() < 0.05 {
                    band += rel.abs();
                    nb += 1;
                }
            }
        }
        ((flat / nf as f64).sqrt(), band / nb as f64)
    };
    let narrow = measure(&single(10.0));
    let wide = measure(&single(40.0));
    let adaptive = measure(&ReconstructParams::default());
    println!(
        "flat rms / edge band error: C1 = 10 {narrow:?}, C1 = 40 {wide:?}, adaptive {adaptive:?}"
    );
    assert!(
        adaptive.0 < 0.5 * narrow.0,
        "flat: {adaptive:?} vs {narrow:?}"
    );
    assert!(adaptive.1 < 0.5 * wide.1, "edge: {adaptive:?} vs {wide:?}");
}

#[test]
fn point_light_over_a_plane_follows_the_inverse_square_cosine_law() {
    let (scene, truth) = point_over_plane(1.0, 2.0);
    let (hits, ppp) = trace(&scene, 1_000_000, 4);
    let s = &scene.surfaces[0].shape;
    let r = reconstruct_irradiance(s, &hits[&0], true, &ppp, &ReconstructParams::default());
    let g = grid_of(&r);
    let e = Errors::of(s, g, r.h, &truth);
    // E falls to 1/27 of its peak at the corners: the error there is mostly noise.
    assert!(e.all_rms() < 0.045, "rms {}", pct(e.all_rms()));
    let (bright, bias) = bright_errors(s, g, &truth);
    assert!(
        bright < 0.035 && bias.abs() < 0.03,
        "bright rms {} bias {}",
        pct(bright),
        pct(bias)
    );
    // Power is conserved: the integral of E over the plane equals the hits' power.
    let cell = g.spacing();
    let mut integral = 0.0;
    for j in 0..g.nv {
        for i in 0..g.nu {
            let w = if i == 0 || i == g.nu - 1 { 0.5 } else { 1.0 }
                * if j == 0 || j == g.nv - 1 { 0.5 } else { 1.0 };
            integral += g.at(i, j).x * w * cell.x * cell.y;
        }
    }
    let power: f64 = hits[&0].iter().map(|h| ppp[0].x * h.rho.x).sum();
    assert!(
        (integral / power - 1.0).abs() < 0.01,
        "{integral} vs {power}"
    );
}

#[test]
fn small_square_lamp_over_a_plane_matches_lamberts_formula() {
    // A 0.2 m lamp 0.5 m over a 2 x 2 m plane: E at the plane's corners is 1% of the peak.
    let (scene, truth) = lamp_over_plane(0.1, 0.5, 1.0);
    let (hits, ppp) = trace(&scene, 1_000_000, 6);
    let s = &scene.surfaces[0].shape;
    let r = reconstruct_irradiance(s, &hits[&0], true, &ppp, &ReconstructParams::default());
    let g = grid_of(&r);
    let (bright, bias) = bright_errors(s, g, &truth);
    assert!(
        bright < 0.03 && bias.abs() < 0.03,
        "bright rms {} bias {}",
        pct(bright),
        pct(bias)
    );
    let e = Errors::of(s, g, r.h, &truth);
    println!("lamp: bright rms {} bias {}; {e:?}", pct(bright), pct(bias));
    // Over the whole plane within 3% RMS (measured 2.6% with the adaptive width, 3.2% with
    // one C1 = 28; the corners, at 1% of the peak, stay the worst: 21.6% within one narrow
    // kernel width of them).
    assert!(e.rms[2] < 0.03, "interior rms {}", pct(e.rms[2]));
    assert!(e.all_rms() < 0.03, "rms {}", pct(e.all_rms()));
    // The lamp itself is black: no grid, and a note.
    let lamp_hits = hits.get(&1).map_or(0, Vec::len);
    let r = reconstruct_irradiance(
        &scene.surfaces[1].shape,
        hits.get(&1).map_or(&[][..], Vec::as_slice),
        true,
        &ppp,
        &ReconstructParams::default(),
    );
    assert!(lamp_hits == 0 && r.grid.is_none() && r.note.is_some());
}

#[test]
fn a_two_sided_panel_keeps_its_sides_apart() {
    // A 1 m two-sided panel with a spot above; then also one 3 times stronger below.
    let spot = |name: &str, y: f64, dir: DVec3, i: f64| Light {
        name: name.into(),
        kind: LightKind::Spot {
            position: DVec3::new(0.0, y, 0.0),
            direction: dir,
            intensity: DVec3::splat(i),
            cutoff_deg: (0.75f64 / 10.0).atan().to_degrees(),
            exponent: 0.0,
        },
    };
    let e = |y: f64, i: f64| move |p: DVec3| i * y / (y * y + p.x * p.x + p.z * p.z).powf(1.5);
    let above = spot("above", 10.0, DVec3::NEG_Y, 1.0);
    let below = spot("below", -10.0, DVec3::Y, 3.0);
    let panel = square_at(0.5, 0.0, true, 0);
    let p = ReconstructParams::default();
    let one = Scene::new(
        vec![grey()],
        vec![panel.clone()],
        vec![above.clone()],
        vec![],
    )
    .unwrap();
    let (hits, ppp) = trace(&one, 400_000, 8);
    let s = &one.surfaces[0].shape;
    let front = reconstruct_irradiance(s, &hits[&0], true, &ppp, &p);
    let back = reconstruct_irradiance(s, &hits[&0], false, &ppp, &p);
    assert!(front.grid.is_some() && front.hits_used > 100_000);
    assert_eq!(back.hits_used, 0);
    assert!(back.grid.is_none() && back.note.as_deref().unwrap().contains("min_hits"));
    assert_eq!(back.mean_irradiance, DVec3::ZERO);

    let two = Scene::new(vec![grey()], vec![panel], vec![above, below], vec![]).unwrap();
    let (hits, ppp) = trace(&two, 800_000, 8);
    for (front, truth) in [(true, e(10.0, 1.0)), (false, e(10.0, 3.0))] {
        let r = reconstruct_irradiance(s, &hits[&0], front, &ppp, &p);
        let g = grid_of(&r);
        let err = Errors::of(s, g, r.h, truth);
        assert!(
            err.all_rms() < 0.05 && err.bias.iter().all(|b| b.abs() < 0.02),
            "front {front}: {err:?}"
        );
    }
}

#[test]
fn few_or_odd_hits_never_give_nan() {
    let shape = unit_square_shape();
    let p = ReconstructParams::default();
    let ppp = [DVec3::splat(1e-3)];
    // No hits, and fewer than min_hits: no grid, a note, a finite mean.
    for n in [0, 1, 99] {
        let r = reconstruct_irradiance(&shape, &uniform_hits(n, 1), true, &ppp, &p);
        assert!(r.grid.is_none(), "{n} hits");
        assert!(r.note.as_deref().unwrap().contains("min_hits"));
        assert!(r.mean_irradiance.is_finite());
        assert_eq!(r.hits_used, n);
    }
    // Hits exactly on the border, on the corners and outside the chart; a light without
    // power; NaN and negative attenuations.
    let mut hits = Vec::new();
    for k in 0..2000 {
        let t = k as f64 / 1999.0;
        for uv in [
            DVec2::new(t, 0.0),
            DVec2::new(1.0, t),
            DVec2::new(0.0, 0.0),
            DVec2::new(1.0, 1.0),
            DVec2::new(1.0 + t, -t),
        ] {
            hits.push(Hit {
                uv,
                dir: DVec3::new(0.0, 0.6, 0.8),
                light: 0,
                direct: false,
                rho: DVec3::ONE,
            });
        }
    }
    let mut bad = hits[0];
    bad.light = 7;
    hits.push(bad);
    bad.light = 0;
    bad.rho = DVec3::new(f64::NAN, 1.0, 1.0);
    hits.push(bad);
    bad.rho = DVec3::new(-1.0, 1.0, 1.0);
    hits.push(bad);
    for border in [
        BorderCorrection::None,
        BorderCorrection::PaperHitScaling,
        BorderCorrection::Renormalise,
        BorderCorrection::LocalLinear,
    ] {
        for kernel in [KernelKind::Epanechnikov, KernelKind::Biweight] {
            let q = ReconstructParams {
                border,
                kernel,
                ..p.clone()
            };
            let r = reconstruct_irradiance(&shape, &hits, true, &ppp, &q);
            let g = grid_of(&r);
            assert!(
                g.values
                    .iter()
                    .flatten()
                    .all(|v| v.is_finite() && *v >= 0.0),
                "{border:?} {kernel:?}"
            );
            assert_eq!(r.hits_used, 10_000);
            assert!(r.note.as_deref().unwrap().contains("3 hits dropped"));
            assert!(g.max_value() > 0.0);
        }
    }
    // A sliver: a triangle thinner than one grid spacing still gets a finite grid.
    let sliver = Shape::Polygon(Polygon {
        vertices: vec![DVec3::ZERO, DVec3::X, DVec3::new(0.5, 1e-4, 0.0)],
        holes: vec![],
        normals: None,
    });
    let f = sliver.frame();
    let mut rng = photonstore::geom::rng::Rng::new(3, 0, 0);
    let hits: Vec<Hit> = (0..5000)
        .map(|_| {
            let (a, b) = (rng.next_f64(), rng.next_f64());
            let (a, b) = if a + b > 1.0 {
                (1.0 - a, 1.0 - b)
            } else {
                (a, b)
            };
            let w = DVec3::X * a + DVec3::new(0.5, 1e-4, 0.0) * b;
            Hit {
                uv: f.local(w).truncate(),
                dir: DVec3::Z,
                light: 0,
                direct: false,
                rho: DVec3::ONE,
            }
        })
        .collect();
    let r = reconstruct_irradiance(&sliver, &hits, true, &ppp, &p);
    let g = grid_of(&r);
    assert!(
        g.values
            .iter()
            .flatten()
            .all(|v| v.is_finite() && *v >= 0.0)
    );
}

#[test]
fn curved_charts_are_flat_under_uniform_light_across_seams_poles_and_ends() {
    // Hits uniform by area on a sphere and an open cylinder: E = n phi / A everywhere.
    let sphere = Shape::Sphere {
        center: DVec3::new(1.0, 2.0, 3.0),
        radius: 0.5,
        inward: false,
    };
    let cylinder = Shape::Cylinder {
        base: DVec3::ZERO,
        top: DVec3::new(0.0, 1.0, 0.0),
        radius: 0.3,
        inward: false,
    };
    let n = 1_000_000;
    for shape in [sphere, cylinder] {
        let mut rng = photonstore::geom::rng::Rng::new(21, 0, 0);
        let f = shape.frame();
        let hits: Vec<Hit> = (0..n)
            .map(|_| {
                let (a, b) = (rng.next_f64(), rng.next_f64());
                let p = match &shape {
                    Shape::Sphere { center, radius, .. } => {
                        let z = 1.0 - 2.0 * a;
                        let r = (1.0 - z * z).max(0.0).sqrt();
                        let phi = 2.0 * PI * b;
                        *center + DVec3::new(r * phi.cos(), r * phi.sin(), z) * *radius
                    }
                    Shape::Cylinder { .. } => {
                        let uv = shape.chart_bounds().max * DVec2::new(a, b);
                        shape.point_at_in(&f, uv)
                    }
                    _ => unreachable!(),
                };
                Hit {
                    uv: shape.uv_of_in(&f, p),
                    dir: DVec3::Z,
                    light: 0,
                    direct: false,
                    rho: DVec3::ONE,
                }
            })
            .collect();
        let ppp = [DVec3::splat(shape.area() / n as f64)];
        let r = reconstruct_irradiance(&shape, &hits, true, &ppp, &ReconstructParams::default());
        let g = grid_of(&r);
        let (mut s2, mut worst_row) = (0.0, 0.0f64);
        for j in 0..g.nv {
            let mut row = 0.0;
            for i in 0..g.nu {
                let rel = g.at(i, j).x - 1.0;
                s2 += rel * rel;
                row += rel / g.nu as f64;
            }
            worst_row = worst_row.max(row.abs());
        }
        let rms = (s2 / (g.nu * g.nv) as f64).sqrt();
        assert!(rms < 0.03, "{}: rms {}", shape.kind(), pct(rms));
        // Row means (poles, open ends) are flat too.
        assert!(
            worst_row < 0.02,
            "{}: worst row mean {}",
            shape.kind(),
            pct(worst_row)
        );
        // The seam: the first and last columns are one.
        for j in 0..g.nv {
            assert_eq!(g.at(0, j), g.at(g.nu - 1, j));
        }
    }
}

#[test]
fn reconstruction_does_not_depend_on_the_thread_count() {
    let shape = unit_square_shape();
    let hits = uniform_hits(200_000, 2);
    let ppp = [DVec3::splat(1e-6)];
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            reconstruct_irradiance(&shape, &hits, true, &ppp, &ReconstructParams::default())
        })
    };
    let (a, b, c) = (run(1), run(2), run(3));
    assert_eq!(a, b);
    assert_eq!(a, c);
}

/// Hits uniform over a polygon (rejection from its chart rectangle), E = 1.
fn uniform_hits_on(shape: &Shape, n: usize, seed: u64) -> (Vec<Hit>, [DVec3; 1]) {
    let b = shape.chart_bounds();
    let mut rng = photonstore::geom::rng::Rng::new(seed, 0, 0);
    let mut hits = Vec::with_capacity(n);
    while hits.len() < n {
        let uv = b.min + (b.max - b.min) * rng.next_2d_f64();
        if shape.contains(uv) {
            hits.push(Hit {
                uv,
                dir: DVec3::Z,
                light: 0,
                direct: false,
                rho: DVec3::ONE,
            });
        }
    }
    (hits, [DVec3::splat(shape.area() / n as f64)])
}

#[test]
fn slanted_edges_and_holes_off_the_lattice_are_corrected_too() {
    // A triangle (slanted edges, acute corners) and a square with a square hole whose
    // edges fall between grid lines: E = 1 must hold within h of every edge.
    let tri = Shape::Polygon(Polygon {
        vertices: vec![
            DVec3::ZERO,
            DVec3::new(1.2, 0.0, 0.0),
            DVec3::new(0.3, 0.9, 0.0),
        ],
        holes: vec![],
        normals: None,
    });
    let holed = Shape::Polygon(Polygon {
        vertices: vec![
            DVec3::ZERO,
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(1.0, 1.0, 0.0),
            DVec3::new(0.0, 1.0, 0.0),
        ],
        holes: vec![vec![
            DVec3::new(0.3137, 0.2771, 0.0),
            DVec3::new(0.3137, 0.6419, 0.0),
            DVec3::new(0.7023, 0.6419, 0.0),
            DVec3::new(0.7023, 0.2771, 0.0),
        ]],
        normals: None,
    });
    for shape in [tri, holed] {
        let (hits, ppp) = uniform_hits_on(&shape, 1_000_000, 17);
        let r = reconstruct_irradiance(&shape, &hits, true, &ppp, &ReconstructParams::default());
        let g = grid_of(&r);
        // Points within h of the boundary (not counting the outer square's sides for the
        // holed square, which the square test covers) against the interior.
        let f = shape.frame();
        let Shape::Polygon(p) = &shape else {
            unreachable!()
        };
        let edges: Vec<(DVec2, DVec2)> = p
            .contours()
            .flat_map(|c| {
                (0..c.len()).map(|i| {
                    (
                        f.local(c[i]).truncate(),
                        f.local(c[(i + 1) % c.len()]).truncate(),
                    )
                })
            })
            .collect();
        let dist = |x: DVec2| {
            edges
                .iter()
                .map(|(a, b)| {
                    let d = *b - *a;
                    let t = ((x - *a).dot(d) / d.length_squared()).clamp(0.0, 1.0);
                    (*a + d * t - x).length()
                })
                .fold(f64::INFINITY, f64::min)
        };
        let (mut near, mut far) = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0));
        for j in 0..g.nv {
            for i in 0..g.nu {
                if !g.inside[j * g.nu + i] {
                    continue;
                }
                let rel = g.at(i, j).x - 1.0;
                let acc = if dist(g.point(i, j)) < r.h {
                    &mut near
                } else {
                    &mut far
                };
                acc.0 += rel * rel;
                acc.1 += rel;
                acc.2 += 1.0;
            }
        }
        let rms = |a: (f64, f64, f64)| (a.0 / a.2).sqrt();
        let bias = |a: (f64, f64, f64)| a.1 / a.2;
        assert!(near.2 > 100.0 && far.2 > 100.0);
        assert!(
            rms(near) < 0.04 && bias(near).abs() < 0.01,
            "near the border: rms {} bias {}",
            pct(rms(near)),
            pct(bias(near))
        );
        assert!(rms(far) < 0.025 && bias(far).abs() < 0.005);
        // Points in the hole (off the surface) carry a continuation of the inside values.
        assert!(g.values.iter().flatten().all(|v| (*v - 1.0).abs() < 0.3));
    }
}

fn polygon(vertices: Vec<DVec3>, material: u32, name: &str) -> Surface {
    Surface {
        name: name.into(),
        material,
        shape: Shape::Polygon(Polygon {
            vertices,
            holes: vec![],
            normals: None,
        }),
    }
}

#[test]
fn a_wall_split_into_triangles_reconstructs_like_the_whole_wall() {
    // A 2 x 2 m wall in z = 0 facing +z, a point light 0.8 m in front of (0.3, 0.2).
    let p = |x: f64, y: f64| DVec3::new(x, y, 0.0);
    let whole = vec![polygon(
        vec![p(-1., -1.), p(1., -1.), p(1., 1.), p(-1., 1.)],
        0,
        "wall",
    )];
    // Four quadrants, each cut along a diagonal (alternating), all counter-clockwise.
    let mut split = Vec::new();
    for (qx, qy) in [(-1.0, -1.0), (0.0, -1.0), (-1.0, 0.0), (0.0, 0.0)] {
        let (a, b, c, d) = (
            p(qx, qy),
            p(qx + 1.0, qy),
            p(qx + 1.0, qy + 1.0),
            p(qx, qy + 1.0),
        );
        if (qx + qy) as i64 % 2 == 0 {
            split.push(polygon(vec![a, b, c], 0, "t"));
            split.push(polygon(vec![a, c, d], 0, "t"));
        } else {
            split.push(polygon(vec![a, b, d], 0, "t"));
            split.push(polygon(vec![b, c, d], 0, "t"));
        }
    }
    let light = Light {
        name: "bulb".into(),
        kind: LightKind::Point {
            position: DVec3::new(0.3, 0.2, 0.8),
            intensity: DVec3::ONE,
        },
    };
    let a = Scene::new(vec![grey()], whole, vec![light.clone()], vec![]).unwrap();
    let b = Scene::new(vec![grey()], split, vec![light], vec![]).unwrap();
    let params = ReconstructParams::default();
    let (ha, pa) = trace(&a, 1_000_000, 12);
    let (hb, pb) = trace(&b, 1_000_000, 12);
    let na: usize = ha.values().map(Vec::len).sum();
    let nb: usize = hb.values().map(Vec::len).sum();
    assert_eq!(na, nb, "the same photons land");

    let groups = chart_groups(&b);
    assert_eq!(groups.len(), 1, "the 8 triangles form one group");
    let g = &groups[0];
    assert_eq!(g.surfaces.len(), 8);
    assert!((g.area - 4.0).abs() < 1e-9);
    let members: Vec<(u32, Vec<Hit>)> = hb.iter().map(|(s, h)| (*s, h.clone())).collect();
    let rb = reconstruct_group(&b, g, &members, true, &pb, &params);
    let ra = reconstruct_irradiance(&a.surfaces[0].shape, &ha[&0], true, &pa, &params);
    assert!((ra.h - rb.h).abs() < 1e-12 * ra.h);
    let (ga, gb) = (grid_of(&ra), grid_of(&rb));
    let shape = &a.surfaces[0].shape;
    let mut worst: f64 = 0.0;
    for j in 0..ga.nv {
        for i in 0..ga.nu {
            let world = shape.point_at(ga.point(i, j));
            let uv_b = g.frame.local(world).truncate();
            assert!(
                g.contains(&b, uv_b)
                    || !ga.inside[j * ga.nu + i]
                    || i == 0
                    || j == 0
                    || i == ga.nu - 1
                    || j == ga.nv - 1
            );
            let (va, vb) = (ga.at(i, j).x, gb.bilinear(uv_b).x);
            worst = worst.max((vb / va - 1.0).abs());
        }
    }
    println!(
        "group vs whole wall: worst relative difference {}",
        pct(worst)
    );
    assert!(
        worst < 0.01,
        "group vs whole wall: worst relative difference {}",
        pct(worst)
    );

    // Each triangle alone treats the shared edges as borders: seams appear there.
    let along_diagonals: Vec<DVec3> = (1..40)
        .map(|k| {
            let t = k as f64 / 40.0;
            p(-1.0 + t, -1.0 + t) // the diagonal of the lower-left quadrant
        })
        .collect();
    let singles: Vec<(usize, Reconstruction)> = hb
        .iter()
        .map(|(s, h)| {
            let shape = &b.surfaces[*s as usize].shape;
            (
                *s as usize,
                reconstruct_irradiance(shape, h, true, &pb, &params),
            )
        })
        .collect();
    let mut seam: f64 = 0.0;
    for w in &along_diagonals {
        // The two triangles of the lower-left quadrant share this diagonal.
        let vals: Vec<f64> = singles
            .iter()
            .filter(|(s, _)| *s < 2)
            .map(|(s, r)| {
                let shape = &b.surfaces[*s].shape;
                grid_of(r).bilinear(shape.uv_of(*w)).x
            })
            .collect();
        let reference = gb.bilinear(g.frame.local(*w).truncate()).x;
        seam = seam.max((vals[0] - vals[1]).abs() / reference);
    }
    println!(
        "per-triangle grids along a shared edge: up to {} apart",
        pct(seam)
    );
    assert!(
        seam > 0.02,
        "per-triangle grids disagree along their shared edge ({})",
        pct(seam)
    );
}

#[test]
fn cornell_box_and_graz_office_group_counts() {
    let Some(path) = shared("cornell-box/cornell.mgf") else {
        return;
    };
    let scene = photonstore::scene::load_path(&path).unwrap().scene;
    let groups = chart_groups(&scene);
    // Every wall is one polygon; the blocks' faces are not coplanar with anything of their
    // material: no merge.
    assert_eq!(scene.surfaces.len(), 16);
    assert_eq!(groups.len(), 16);
    if let Some(path) = shared("rpk-office1-graz/graz.mgf") {
        let t = std::time::Instant::now();
        let scene = photonstore::scene::load_path(&path).unwrap().scene;
        let groups = chart_groups(&scene);
        let polys = scene
            .surfaces
            .iter()
            .filter(|s| matches!(s.shape, Shape::Polygon(_)))
            .count();
        let largest = groups.iter().map(|g| g.surfaces.len()).max().unwrap_or(0);
        println!(
            "graz: {} surfaces ({polys} polygons) -> {} groups (largest {largest} members) in {:?}",
            scene.surfaces.len(),
            groups.len(),
            t.elapsed()
        );
        // Graz is mostly small separate objects (9578 coarse plane classes even ignoring
        // adjacency): grouping can remove at most ~30% of the charts; it removes 12.5%.
        assert!(groups.len() < scene.surfaces.len() * 95 / 100);
        // Groups partition the surfaces.
        let mut seen = vec![false; scene.surfaces.len()];
        for g in &groups {
            for &s in &g.surfaces {
                assert!(!seen[s as usize]);
                seen[s as usize] = true;
            }
        }
        assert!(seen.iter().all(|&x| x));
    }
}

#[test]
#[ignore = "measurement: group counts of the Graz office against the tolerances"]
fn measure_graz_tolerances() {
    let Some(path) = shared("rpk-office1-graz/graz.mgf") else {
        return;
    };
    let scene = photonstore::scene::load_path(&path).unwrap().scene;
    let (lo, hi) = scene.bbox().unwrap();
    println!(
        "graz: {} surfaces, bbox diagonal {:.3} m",
        scene.surfaces.len(),
        (hi - lo).length()
    );
    println!("angle tol (rad)  distance tol (rel)  groups  largest");
    for angle in [1e-6, 1e-5, 1e-4, 1e-3, 1e-2] {
        for dist in [1e-6, 1e-5, 1e-4] {
            let p = ReconstructParams {
                group_angle_tol: angle,
                group_distance_tol: dist,
                ..ReconstructParams::default()
            };
            let g = photonstore::pipeline::reconstruct::groups::chart_groups_with(&scene, &p);
            let largest = g.iter().map(|g| g.surfaces.len()).max().unwrap_or(0);
            println!("{angle:15e}  {dist:18e}  {:6}  {largest}", g.len());
        }
    }
}

#[test]
#[ignore = "measurement: Cornell box image error against the Mitsuba reference per C1"]
fn measure_cornell_c1() {
    use photonstore::pipeline::render::image::relative_rmse;
    use photonstore::pipeline::render::{Image, PinholeCamera, RenderContext, RenderParams};
    use photonstore::pipeline::trace::Budget;
    use photonstore::service::solution::Solution;
    use photonstore::service::solve::{SolveParams, solve};
    let (Some(path), Some(refp)) = (
        shared("cornell-box/cornell.mgf"),
        shared("../refs/cornell_cam1.exr"),
    ) else {
        return;
    };
    let scene = photonstore::scene::load_path(&path).unwrap().scene;
    let reference = Image::from_exr(&std::fs::read(refp).unwrap()).unwrap();
    let camera = photonstore::scene::Camera {
        eye: DVec3::new(278.0, 273.0, -800.0),
        look: DVec3::new(278.0, 273.0, 0.0),
        up: DVec3::Y,
        fov_deg: 39.30764811610662,
        width: 256,
        height: 256,
    };
    println!(
        "  C1     C2   kernel        border           cap  relative RMSE (1e6 photons, 16 spp)"
    );
    let ll = BorderCorrection::LocalLinear;
    let epa = KernelKind::Epanechnikov;
    let configs: Vec<(f64, f64, KernelKind, BorderCorrection, f64)> = vec![
        (14.0, 14.0 / 3.0, epa, ll, 2.0),
        (20.0, 20.0 / 3.0, epa, ll, 2.0),
        (24.0, 8.0, epa, ll, 2.0),
        (28.0, 28.0 / 3.0, epa, ll, 2.0),
        (32.0, 32.0 / 3.0, epa, ll, 2.0),
        (40.0, 40.0 / 3.0, epa, ll, 2.0),
        (56.0, 56.0 / 3.0, epa, ll, 2.0),
        (28.0, 14.0, epa, ll, 2.0),
        (28.0, 28.0 / 5.0, epa, ll, 2.0),
        (28.0, 28.0 / 3.0, epa, ll, 4.0),
        (28.0, 28.0 / 3.0, epa, ll, 1e9),
        (28.0, 28.0 / 3.0, epa, BorderCorrection::Renormalise, 2.0),
        (
            28.0,
            28.0 / 3.0,
            epa,
            BorderCorrection::PaperHitScaling,
            2.0,
        ),
        (28.0, 28.0 / 3.0, epa, BorderCorrection::None, 2.0),
        (32.0, 32.0 / 3.0, KernelKind::Biweight, ll, 2.0),
    ];
    for (c1, c2, kernel, border, cap) in configs {
        let dir =
            std::env::temp_dir().join(format!("photonstore-rc-cornell-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut params = SolveParams::default();
        params.reconstruct.c1 = c1;
        params.reconstruct.c2 = c2;
        // One kernel width (the table of ReconstructParams predates the adaptive width).
        params.reconstruct.adaptive_scales = 1;
        params.reconstruct.border_variance_cap = cap;
        params.reconstruct.kernel = kernel;
        params.reconstruct.border = border;
        solve(
            &scene,
            &params,
            &dir,
            Budget::All { count: 1_000_000 },
            vec![],
        )
        .unwrap();
        let sol = match Solution::open(&dir) {
            Ok(s) => s,
            Err(e) => {
                println!("  {c1:4} {c2:6.2} cannot reopen: {e}");
                continue;
            }
        };
        let accel = SceneAccel::new(&sol.scene);
        let rp = RenderParams {
            spp: 16,
            ..RenderParams::default()
        };
        let ctx = RenderContext::new(&sol.scene, &accel, &sol, rp);
        let img = ctx.render(&PinholeCamera::new(&camera).unwrap());
        let rel = relative_rmse(&img, &reference).unwrap();
        println!("  {c1:4} {c2:6.2} {kernel:13?} {border:15?} {cap:5}  {rel:.4}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

/// Exact direct light from a polygon lamp: where nothing occludes, the closed form alone,
/// whatever the number of shadow rays (their visibility ratio is 1).
#[test]
fn exact_direct_light_of_a_polygon_lamp_is_lamberts_closed_form() {
    use photonstore::pipeline::reconstruct::direct::{DirectLighting, SurfacePoint};
    let (scene, truth) = lamp_over_plane(0.5, 1.0, 2.0);
    let accel = SceneAccel::new(&scene);
    let lighting = DirectLighting::new(&scene, &accel);
    let mut worst = 0.0f64;
    for (k, (x, z)) in [(0.0, 0.0), (0.5, 0.5), (0.3, -0.1), (1.7, 1.9), (-1.2, 0.4)]
        .into_iter()
        .enumerate()
    {
        let at = SurfacePoint {
            p: DVec3::new(x, 0.0, z),
            n: DVec3::Y,
            ng: DVec3::Y,
        };
        let want = truth(at.p);
        for samples in [1, 32] {
            let got = lighting.irradiance(0, &at, samples, (1, 2, k as u64)).x;
            worst = worst.max((got / want - 1.0).abs());
        }
    }
    assert!(worst < 1e-6, "closed form off by {worst}");
    // Behind the one-sided lamp (above it, facing up) nothing arrives.
    let above = SurfacePoint {
        p: DVec3::new(0.0, 1.5, 0.0),
        n: DVec3::NEG_Y,
        ng: DVec3::NEG_Y,
    };
    assert_eq!(lighting.irradiance(0, &above, 32, (1, 2, 9)), DVec3::ZERO);
}

/// Inside the furnace box (every inner face emitting L = 1) every point of a face sees
/// emitters over its whole hemisphere: direct irradiance pi, also on the shared edges and
/// corners, where the 1/r^2 integrand of the other face starts at zero distance.
#[test]
fn exact_direct_light_in_the_furnace_is_pi_up_to_the_edges_and_corners() {
    use photonstore::pipeline::reconstruct::direct::{DirectLighting, SurfacePoint};
    let scene = common::load("scenes/furnace.json");
    let accel = SceneAccel::new(&scene);
    let lighting = DirectLighting::new(&scene, &accel);
    let mut worst = 0.0f64;
    let points = [
        (0.5, 0.5),
        (0.0, 0.5),
        (1e-4, 0.5),
        (0.5, 1.0 - 1e-6),
        (0.0, 0.0),
        (1.0, 1.0),
        (1e-3, 1e-3),
        (0.999, 0.2),
    ];
    for (k, (x, z)) in points.into_iter().enumerate() {
        // The bottom face, y = 0, seen from inside.
        let at = SurfacePoint {
            p: DVec3::new(x, 0.0, z),
            n: DVec3::Y,
            ng: DVec3::Y,
        };
        let e: f64 = (0..lighting.len())
            .map(|l| lighting.irradiance(l, &at, 32, (1, 3, k as u64)).x)
            .sum();
        assert!(e.is_finite(), "{e} at {x} {z}");
        worst = worst.max((e / PI - 1.0).abs());
    }
    assert!(worst < 1e-3, "direct irradiance off pi by {worst}");
}
