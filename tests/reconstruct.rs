//! Reconstruction against closed forms: uniformly lit squares (border correction), a point
//! light and a small square area light over a plane (formula 2 with the bandwidth of
//! formula 6), two-sided panels, degenerate inputs, and coplanar grouping on real scenes.
//!
//! The `#[ignore]`d tests are the measurements behind the defaults of
//! `ReconstructParams`; run them with
//! `cargo test --release --test reconstruct -- --ignored --nocapture`.

use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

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
    run_batch::<()>(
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

#[test]
#[ignore = "measurement: prints the table behind the C1 default"]
fn measure_c1() {
    let cases: Vec<(&str, Scene, Box<dyn Fn(DVec3) -> f64>)> = {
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
        for c1 in [10.0, 14.0, 20.0, 28.0, 40.0, 56.0, 80.0] {
            let p = ReconstructParams {
                c1,
                c2: c1 / 2.0,
                ..ReconstructParams::default()
            };
            let r = reconstruct_irradiance(shape, h0, true, &ppp, &p);
            let g = grid_of(&r);
            let e = Errors::of(shape, g, r.h, |x| truth(x));
            let (bright, bias) = bright_errors(shape, g, |x| truth(x));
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
#[ignore = "measurement: prints the border-correction table"]
fn measure_border() {
    let shape = unit_square_shape();
    let hits = uniform_hits(1_000_000, 5);
    let ppp = [DVec3::splat(1e-6)];
    let (scene, truth) = point_over_plane(0.5, 0.5);
    let (thits, tppp) = trace(&scene, 1_000_000, 3);
    println!(
        "border            case      C1   rms corner  rms edge  rms inner  bias corner  bias edge  bias inner  max corner  max edge"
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
        println!("cap {cap}");
        for c1 in [10.0, 20.0, 40.0] {
            let p = ReconstructParams {
                c1,
                c2: c1 / 2.0,
                border,
                border_variance_cap: cap,
                ..ReconstructParams::default()
            };
            let t = std::time::Instant::now();
            let r = reconstruct_irradiance(&shape, &hits, true, &ppp, &p);
            let dt = t.elapsed();
            let e = Errors::of(&shape, grid_of(&r), r.h, |_| 1.0);
            println!(
                "{border:17?} uniform  {c1:4} {} {} {} {} {} {} {} {} ({dt:?})",
                pct(e.rms[0]),
                pct(e.rms[1]),
                pct(e.rms[2]),
                pct(e.bias[0]),
                pct(e.bias[1]),
                pct(e.bias[2]),
                pct(e.max[0]),
                pct(e.max[1])
            );
            let s = &scene.surfaces[0].shape;
            let r = reconstruct_irradiance(s, &thits[&0], true, &tppp, &p);
            let e = Errors::of(s, grid_of(&r), r.h, &truth);
            println!(
                "{border:17?} point    {c1:4} {} {} {} {} {} {} {} {}",
                pct(e.rms[0]),
                pct(e.rms[1]),
                pct(e.rms[2]),
                pct(e.bias[0]),
                pct(e.bias[1]),
                pct(e.bias[2]),
                pct(e.max[0]),
                pct(e.max[1])
            );
        }
    }
}

#[test]
#[ignore = "timing"]
fn zz_timing_uniform() {
    let shape = unit_square_shape();
    let hits = uniform_hits(1_000_000, 5);
    let ppp = [DVec3::splat(1e-6)];
    for _ in 0..3 {
        let t = std::time::Instant::now();
        let r = reconstruct_irradiance(&shape, &hits, true, &ppp, &ReconstructParams::default());
        println!("{:?} {}x{}", t.elapsed(), grid_of(&r).nu, grid_of(&r).nv);
    }
}

fn shared(rel: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/scenes")
        .join(rel);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("skipping: {} is absent", p.display());
        None
    }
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
    for _ in 0..3 {
        let t = std::time::Instant::now();
        let out: Vec<Reconstruction> = pool.install(|| {
            use rayon::prelude::*;
            groups
                .par_iter()
                .flat_map_iter(|g| {
                    let mine: Vec<(u32, Vec<Hit>)> = g
                        .surfaces
                        .iter()
                        .filter_map(|s| hits.get(s).map(|h| (*s, h.clone())))
                        .collect();
                    [true, false].map(|front| {
                        reconstruct_group(
                            &scene,
                            g,
                            &mine,
                            front,
                            &ppp,
                            &ReconstructParams::default(),
                        )
                    })
                })
                .collect()
        });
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
