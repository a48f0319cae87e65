//! Benchmarks printed as JSON by `photonstore bench`: throughput figures measured in one run,
//! medians of repetitions, with the machine's thread count.

use std::time::Instant;

use glam::DVec3;
use rayon::prelude::*;
use serde::Serialize;

use crate::geom::rng::Rng;
use crate::geom::sampling::square_to_uniform_sphere;
use crate::pipeline::params::TraceParams;
use crate::pipeline::trace::Budget;
use crate::scene::Scene;
use crate::scene::accel::SceneAccel;

use super::trace_job::{TraceJobError, trace_batch};

/// Figures of `photonstore bench`.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Rayon threads used.
    pub threads: usize,
    /// Triangles in the scene's BVH.
    pub triangles: usize,
    /// Seconds to build the BVH (median).
    pub bvh_build_s: f64,
    /// Closest-hit queries per second on random rays (origins uniform in the scene's bounds,
    /// directions uniform), all threads: the ceiling for photon tracing.
    pub ceiling_rays_per_s: f64,
    /// Photons per second of a trace batch written to a hit store (median).
    pub trace_photons_per_s: f64,
    /// Rays per second inside that trace batch.
    pub trace_rays_per_s: f64,
    /// trace_rays_per_s / ceiling_rays_per_s.
    pub trace_to_ceiling: f64,
    /// Photons per batch.
    pub photons: u64,
    /// Hits stored per photon.
    pub hits_per_photon: f64,
    /// Bytes per stored hit on disk.
    pub bytes_per_hit: usize,
    /// Size of the hit files after one batch, bytes.
    pub store_bytes: u64,
    /// Peak resident memory of the process, bytes (VmHWM), 0 where unknown.
    pub peak_rss_bytes: u64,
    /// Repetitions the medians are taken over.
    pub repetitions: usize,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

/// Peak resident set size of this process, bytes (Linux `VmHWM`; 0 elsewhere).
pub fn peak_rss_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

/// Measures the ray-cast ceiling and photon tracing on `scene`.
///
/// # Errors
/// A trace failure (store I/O under a temporary folder).
pub fn bench_trace(
    scene: &Scene,
    photons: u64,
    repetitions: usize,
    params: &TraceParams,
) -> Result<BenchReport, TraceJobError> {
    let reps = repetitions.max(1);
    let mut build = Vec::new();
    let mut accel = None;
    for _ in 0..reps {
        let t = Instant::now();
        accel = Some(SceneAccel::build(scene, params.segments));
        build.push(t.elapsed().as_secs_f64());
    }
    let accel = accel.expect("at least one repetition");
    let (lo, hi) = scene
        .bbox()
        .ok_or_else(|| TraceJobError::Invalid("the scene is empty".into()))?;
    let rays = photons.clamp(10_000, 2_000_000);
    let mut ceiling = Vec::new();
    for rep in 0..reps {
        let t = Instant::now();
        let hits: u64 = (0..rays)
            .into_par_iter()
            .map(|i| {
                let mut rng = Rng::new(params.seed, 1 << 40 | rep as u64, i);
                let o = lo + (hi - lo) * DVec3::new(rng.next_f64(), rng.next_f64(), rng.next_f64());
                let d = square_to_uniform_sphere(rng.next_2d_f64());
                accel
                    .bvh()
                    .closest_hit(o.as_vec3(), d.as_vec3(), 0.0, f32::INFINITY)
                    .is_some() as u64
            })
            .sum();
        std::hint::black_box(hits);
        ceiling.push(rays as f64 / t.elapsed().as_secs_f64().max(1e-9));
    }
    let mut photon_rates = Vec::new();
    let mut ray_rates = Vec::new();
    let mut last = None;
    for rep in 0..reps {
        let dir =
            std::env::temp_dir().join(format!("photonstore-bench-{}-{rep}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let r = trace_batch(
            scene,
            params,
            &dir,
            Budget::All { count: photons },
            &mut |_, _| {},
        )?;
        let _ = std::fs::remove_dir_all(&dir);
        photon_rates.push(r.photons_per_s);
        ray_rates.push(r.stats.rays as f64 / r.trace_s.max(1e-9));
        last = Some(r);
    }
    let last = last.expect("at least one repetition");
    let ceiling_rays_per_s = median(ceiling);
    let trace_rays_per_s = median(ray_rates);
    Ok(BenchReport {
        threads: rayon::current_num_threads(),
        triangles: accel.triangle_count(),
        bvh_build_s: median(build),
        ceiling_rays_per_s,
        trace_photons_per_s: median(photon_rates),
        trace_rays_per_s,
        trace_to_ceiling: trace_rays_per_s / ceiling_rays_per_s.max(1e-9),
        photons,
        hits_per_photon: last.stats.hits as f64 / last.stats.photons.max(1) as f64,
        bytes_per_hit: last.bytes_per_hit,
        store_bytes: last.store_bytes,
        peak_rss_bytes: peak_rss_bytes(),
        repetitions: reps,
    })
}
