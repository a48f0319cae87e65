//! Geometry benchmarks: BVH build, closest-hit and any-hit rays/s, RNG throughput.
//!
//! Run with `cargo bench --bench geom`; rays/s and draws/s appear as criterion's
//! "thrpt" (elements/s).

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use glam::Vec3;
use photonstore::geom::bvh::TriangleBvh;
use photonstore::geom::rng::Rng;
use photonstore::geom::sampling::square_to_uniform_sphere;

/// icosphere(5): 20,480 triangles on the unit sphere.
fn icosphere5() -> Vec<[Vec3; 3]> {
    obvhs::test_util::geometry::icosphere(5)
        .iter()
        .map(|t| [t.v0.into(), t.v1.into(), t.v2.into()])
        .collect()
}

/// `n` rays from random points inside the sphere in uniform random directions.
fn rays(n: usize) -> Vec<(Vec3, Vec3)> {
    let mut r = Rng::new(1, 0, 0);
    (0..n)
        .map(|_| {
            let o = (Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5) * 1.0;
            (o, square_to_uniform_sphere(r.next_2d_f64()).as_vec3())
        })
        .collect()
}

fn bvh(c: &mut Criterion) {
    let tris = icosphere5();
    let tags = vec![0u32; tris.len()];
    let mut g = c.benchmark_group("bvh");
    g.throughput(Throughput::Elements(tris.len() as u64));
    g.bench_function("build_icosphere5", |b| {
        b.iter(|| TriangleBvh::new(black_box(&tris), &tags))
    });

    let bvh = TriangleBvh::new(&tris, &tags);
    let rays = rays(10_000);
    g.throughput(Throughput::Elements(rays.len() as u64));
    g.bench_function("closest_hit_icosphere5", |b| {
        b.iter(|| {
            rays.iter()
                .filter(|(o, d)| bvh.closest_hit(*o, *d, 0.0, f32::INFINITY).is_some())
                .count()
        })
    });
    g.bench_function("any_hit_icosphere5", |b| {
        b.iter(|| {
            rays.iter()
                .filter(|(o, d)| bvh.any_hit(*o, *d, 0.0, 0.5))
                .count()
        })
    });
    g.finish();
}

fn rng(c: &mut Criterion) {
    const N: u64 = 100_000;
    let mut g = c.benchmark_group("rng");
    g.throughput(Throughput::Elements(N));
    g.bench_function("next_f64", |b| {
        let mut r = Rng::new(1, 2, 3);
        b.iter(|| (0..N).map(|_| r.next_f64()).sum::<f64>())
    });
    g.bench_function("new_per_key", |b| {
        b.iter(|| {
            (0..N)
                .map(|i| Rng::new(1, 2, black_box(i)).next_u64())
                .fold(0, u64::wrapping_add)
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
    targets = bvh, rng
}
criterion_main!(benches);
