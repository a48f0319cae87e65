//! Meshing benchmarks: greedy insertion on a 512 x 512 grid (smooth, and smooth plus the
//! noise reconstruction leaves) and lookups/s on the resulting meshes.
//!
//! Run with `cargo bench --bench mesh`; lookups/s appear as criterion's "thrpt"
//! (elements/s, one thread). The mesh sizes are printed once before the timings.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use glam::DVec2;
use photonstore::geom::rng::Rng;
use photonstore::pipeline::grid::Grid;
use photonstore::pipeline::mesh::{IrradianceMesh, MeshParams, simplify};
use photonstore::scene::surface::ChartBounds;

const N: usize = 512;

/// A point-light falloff with a soft shadow edge and two bumps over a 1.0 x 1.2 m chart,
/// times `1 + sd * noise`, the noise unit-variance and correlated over about 2 cells (as a
/// kernel of radius 2 grid spacings leaves it; sd 0.016 is C1 = 40).
fn grid(sd: f64) -> Grid {
    let bounds = ChartBounds {
        min: DVec2::ZERO,
        max: DVec2::new(1.0, 1.2),
    };
    let mut g = Grid::zeros(bounds, N, N);
    let mut rng = Rng::new(1, 0, 0);
    let white: Vec<f64> = (0..N * N)
        .map(|_| (0..12).map(|_| rng.next_f64()).sum::<f64>() - 6.0)
        .collect();
    let r = 2usize;
    for j in 0..N {
        for i in 0..N {
            let (mut s, mut n) = (0.0, 0.0f64);
            for jj in j.saturating_sub(r)..(j + r + 1).min(N) {
                for ii in i.saturating_sub(r)..(i + r + 1).min(N) {
                    s += white[jj * N + ii];
                    n += 1.0;
                }
            }
            let q = g.point(i, j);
            let h = 0.6;
            let r2 = (q - DVec2::new(0.3, 0.4)).length_squared() + h * h;
            let e = 50.0 * h / (r2 * r2.sqrt());
            let edge = ((q.x + 0.5 * q.y - 0.75) / 0.04).clamp(-1.0, 1.0);
            let shadow = 1.0 - 0.8 * (0.5 + 0.5 * edge);
            let bump = 20.0 * (-(q - DVec2::new(0.8, 0.9)).length_squared() / 0.01).exp();
            let v = (e * shadow + bump) * (1.0 + sd * s / n.sqrt());
            g.values[j * N + i] = [v as f32, (0.8 * v) as f32, (0.6 * v + 0.05) as f32];
        }
    }
    g
}

/// `n` uniform random chart points, and `n` points in raster order (a render's pattern).
fn points(mesh: &IrradianceMesh, n: usize) -> (Vec<DVec2>, Vec<DVec2>) {
    let b = mesh.bounds();
    let size = b.max - b.min;
    let mut rng = Rng::new(2, 0, 0);
    let random = (0..n).map(|_| b.min + rng.next_2d_f64() * size).collect();
    let side = (n as f64).sqrt() as usize;
    let raster = (0..side * side)
        .map(|k| {
            let t = DVec2::new((k % side) as f64 + 0.5, (k / side) as f64 + 0.5) / side as f64;
            b.min + t * size
        })
        .collect();
    (random, raster)
}

fn meshing(c: &mut Criterion) {
    let params = MeshParams::default();
    let cases = [("smooth", grid(0.0)), ("noisy", grid(0.016))];
    let mut g = c.benchmark_group("simplify_512");
    g.sample_size(10).measurement_time(Duration::from_secs(8));
    for (name, grid) in &cases {
        let (mesh, stats) = simplify(grid, &params);
        eprintln!(
            "{name}: {stats:?}, file {} bytes, resident {} bytes",
            mesh.to_bytes().len(),
            mesh.memory_bytes()
        );
        g.bench_function(*name, |b| b.iter(|| simplify(black_box(grid), &params)));
    }
    g.finish();

    let mut g = c.benchmark_group("lookup");
    for (name, grid) in &cases {
        let (mesh, _) = simplify(grid, &params);
        let (random, raster) = points(&mesh, 1 << 20);
        g.throughput(Throughput::Elements(random.len() as u64));
        g.bench_function(format!("{name}_random"), |b| {
            b.iter(|| random.iter().map(|&p| mesh.lookup(p).x).sum::<f64>())
        });
        g.throughput(Throughput::Elements(raster.len() as u64));
        g.bench_function(format!("{name}_raster"), |b| {
            b.iter(|| raster.iter().map(|&p| mesh.lookup(p).x).sum::<f64>())
        });
    }
    g.finish();

    let mut g = c.benchmark_group("function_file");
    let (mesh, _) = simplify(&cases[1].1, &params);
    let bytes = mesh.to_bytes();
    g.throughput(Throughput::Bytes(bytes.len() as u64));
    g.bench_function("encode", |b| b.iter(|| black_box(&mesh).to_bytes()));
    g.bench_function("decode_and_index", |b| {
        b.iter(|| IrradianceMesh::from_bytes(black_box(&bytes)).unwrap())
    });
    g.finish();
}

criterion_group!(benches, meshing);
criterion_main!(benches);
