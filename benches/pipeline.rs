//! Hot kernels of the pipeline on the project's Cornell box (scenes/cornell-measured.mgf):
//! a ray cast through the scene (BVH plus mapping the hit back to surface, chart point and
//! normal), one photon traced to its end (the bounce loop), the kernel splat of
//! reconstruction on one wall, and shading of camera rays from a stored solution.
//! (Greedy insertion and mesh lookup are in `benches/mesh.rs`, the BVH alone in
//! `benches/geom.rs`, one scattering event in `benches/material.rs`.)
//!
//! Run with `cargo bench --bench pipeline`; rays, photons, hits and samples per second appear
//! as criterion's "thrpt" (elements/s, one thread).

use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use glam::{DVec2, DVec3};
use photonstore::geom::rng::Rng;
use photonstore::geom::sampling::square_to_uniform_sphere;
use photonstore::pipeline::params::{ReconstructParams, TraceParams};
use photonstore::pipeline::reconstruct::reconstruct_irradiance;
use photonstore::pipeline::render::{IrradianceField, PinholeCamera, RenderContext, RenderParams};
use photonstore::pipeline::trace::hit::Hit;
use photonstore::pipeline::trace::{Budget, TraceContext, TraceStats, trace_photon};
use photonstore::scene::Scene;
use photonstore::scene::accel::SceneAccel;
use photonstore::service::solution::Solution;
use photonstore::service::solve::{SolveParams, solve};
use photonstore::tools::bench::family::cornell_camera;

fn cornell() -> Scene {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/cornell-measured.mgf");
    photonstore::scene::load_path(&p)
        .expect("the project's Cornell box")
        .scene
}

/// `n` rays from random points in the box's bounds in uniform random directions.
fn random_rays(scene: &Scene, n: usize) -> Vec<(DVec3, DVec3)> {
    let (lo, hi) = scene.bbox().unwrap();
    let mut r = Rng::new(3, 0, 0);
    (0..n)
        .map(|_| {
            let o = lo + (hi - lo) * DVec3::new(r.next_f64(), r.next_f64(), r.next_f64());
            (o, square_to_uniform_sphere(r.next_2d_f64()))
        })
        .collect()
}

fn ray_cast(c: &mut Criterion) {
    let scene = cornell();
    let accel = SceneAccel::new(&scene);
    let rays = random_rays(&scene, 10_000);
    let mut g = c.benchmark_group("ray_cast");
    g.throughput(Throughput::Elements(rays.len() as u64));
    g.bench_function("cornell_closest_hit_resolved", |b| {
        b.iter(|| {
            rays.iter()
                .filter_map(|&(o, d)| accel.closest_hit(&scene, o, d, 0.0, f64::INFINITY))
                .map(|h| h.uv.x)
                .sum::<f64>()
        })
    });
    g.finish();
}

fn photon_bounce(c: &mut Criterion) {
    let scene = cornell();
    let params = TraceParams::default();
    let accel = SceneAccel::build(&scene, params.segments);
    let ctx = TraceContext::new(&scene, &accel, params);
    const N: u64 = 4096;
    let mut g = c.benchmark_group("photon");
    g.throughput(Throughput::Elements(N));
    let mut out = Vec::with_capacity(4 * N as usize);
    let mut start = 0u64;
    g.bench_function("cornell_trace_photon", |b| {
        b.iter(|| {
            out.clear();
            let mut stats = TraceStats::default();
            for k in start..start + N {
                trace_photon(&ctx, 0, k, &mut out, &mut stats);
            }
            start += N;
            black_box(stats.rays)
        })
    });
    g.finish();
}

fn kernel_splat(c: &mut Criterion) {
    let scene = cornell();
    // The floor: the first polygon of the box.
    let shape = &scene.surfaces[0].shape;
    let bounds = shape.chart_bounds();
    let mut rng = Rng::new(4, 0, 0);
    let mut g = c.benchmark_group("reconstruct");
    g.sample_size(10).measurement_time(Duration::from_secs(5));
    for n in [100_000usize, 1_000_000] {
        let hits: Vec<Hit> = (0..n)
            .map(|_| Hit {
                uv: bounds.min + (bounds.max - bounds.min) * rng.next_2d_f64(),
                dir: DVec3::new(0.0, 0.6, 0.8),
                light: 0,
                direct: false,
                rho: DVec3::ONE,
            })
            .filter(|h| shape.contains(h.uv))
            .collect();
        let ppp = [DVec3::splat(1.0 / n as f64)];
        let params = ReconstructParams::default();
        g.throughput(Throughput::Elements(hits.len() as u64));
        g.bench_function(format!("floor_{n}_hits"), |b| {
            b.iter(|| reconstruct_irradiance(shape, black_box(&hits), true, &ppp, &params))
        });
    }
    g.finish();
}

fn shading(c: &mut Criterion) {
    let scene = cornell();
    let dir =
        std::env::temp_dir().join(format!("photonstore-bench-shading-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    solve(
        &scene,
        &SolveParams::default(),
        &dir,
        Budget::All { count: 200_000 },
        Vec::new(),
    )
    .expect("solve the Cornell box");
    let sol = Solution::open(&dir).expect("open the solution");
    let _ = std::fs::remove_dir_all(&dir);
    let accel = SceneAccel::new(&sol.scene);
    let ctx = RenderContext::new(&sol.scene, &accel, &sol, RenderParams::default());
    let cam = PinholeCamera::new(&cornell_camera(64, 64)).unwrap();
    let pixels: Vec<(DVec3, DVec3)> = (0..64 * 64)
        .map(|k| cam.ray(DVec2::new((k % 64) as f64 + 0.5, (k / 64) as f64 + 0.5)))
        .collect();
    let mut g = c.benchmark_group("shading");
    g.throughput(Throughput::Elements(pixels.len() as u64));
    g.bench_function("cornell_camera_rays", |b| {
        let mut rng = Rng::new(5, 0, 0);
        b.iter(|| {
            pixels
                .iter()
                .map(|&(o, d)| ctx.radiance(o, d, 0, &mut rng).x)
                .sum::<f64>()
        })
    });
    // The stored-solution lookup alone, at the chart points the camera rays hit.
    let hits: Vec<_> = pixels
        .iter()
        .filter_map(|&(o, d)| accel.closest_hit(&sol.scene, o, d, 0.0, f64::INFINITY))
        .collect();
    g.throughput(Throughput::Elements(hits.len() as u64));
    g.bench_function("cornell_solution_lookup", |b| {
        b.iter(|| {
            hits.iter()
                .map(|h| sol.irradiance(h.surface, h.front, h.uv, h.point).x)
                .sum::<f64>()
        })
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    targets = ray_cast, photon_bounce, kernel_splat, shading
}
criterion_main!(benches);
