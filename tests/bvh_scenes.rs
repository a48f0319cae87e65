//! The scene BVH against brute force on real scenes: the closest hit of 1e5 random rays per
//! scene must be the one a linear scan over every triangle finds, and the photon tracer's
//! hit (`trace_hit_leaving`, local origins, polygons' (u, v) from their vertices) must be
//! the general hit's surface, triangle, side, (u, v) and point.

mod common;

use std::path::PathBuf;

use glam::DVec3;
use photonstore::geom::rng::Rng;
use photonstore::scene::accel::SceneAccel;
use rayon::prelude::*;

fn shared(rel: &str) -> Option<PathBuf> {
    common::shared(&format!("scenes/{rel}"))
}

fn check_scene(rel: &str, segments: u32) {
    let Some(path) = shared(rel) else { return };
    let scene = photonstore::scene::load_path(&path).unwrap().scene;
    let accel = SceneAccel::build(&scene, segments);
    let (lo, hi) = scene.bbox().unwrap();
    let pad = (hi - lo) * 0.05;
    let (lo, hi) = (lo - pad, hi + pad);
    let rays = 100_000u64;
    let mismatches: Vec<String> = (0..rays)
        .into_par_iter()
        .filter_map(|i| {
            let mut rng = Rng::new(7, 0, i);
            let o = lo + (hi - lo) * DVec3::new(rng.next_f64(), rng.next_f64(), rng.next_f64());
            let z = 2.0 * rng.next_f64() - 1.0;
            let phi = std::f64::consts::TAU * rng.next_f64();
            let r = (1.0 - z * z).max(0.0).sqrt();
            let d = DVec3::new(r * phi.cos(), r * phi.sin(), z);
            let a = accel.closest_hit(&scene, o, d, 0.0, f64::INFINITY);
            let b = accel.closest_hit_brute_force(&scene, o, d, 0.0, f64::INFINITY);
            let traced = accel.trace_hit_leaving(&scene, accel.to_local(o), d, u32::MAX);
            let agrees = match (a, traced) {
                (None, None) => true,
                (Some(a), Some(t)) => {
                    let size = (hi - lo).max_element();
                    (a.surface, a.triangle, a.front) == (t.surface, t.triangle, t.front)
                        && (a.uv - t.uv).abs().max_element()
                            <= 1e-9 * (size + a.uv.abs().max_element())
                        && (accel.to_local(a.point) - t.local_point)
                            .abs()
                            .max_element()
                            <= 1e-6 * size as f32
                }
                _ => false,
            };
            if !agrees {
                return Some(format!(
                    "ray {i}: general hit {a:?} vs the tracer's {traced:?}"
                ));
            }
            let same = match (a, b) {
                (None, None) => true,
                (Some(a), Some(b)) => {
                    a.triangle == b.triangle || (a.t - b.t).abs() <= 1e-5 * a.t.max(1e-3)
                }
                _ => false,
            };
            (!same).then(|| format!("ray {i}: bvh {a:?} vs brute force {b:?}"))
        })
        .collect();
    assert!(
        mismatches.is_empty(),
        "{rel}: {} of {rays} rays differ, first: {}",
        mismatches.len(),
        mismatches[0]
    );
    eprintln!(
        "{rel}: {rays} rays, {} triangles, BVH = brute force",
        accel.triangle_count()
    );
}

#[test]
fn bvh_matches_brute_force_on_the_cornell_box() {
    check_scene("cornell-box/cornell.mgf", 32);
}

#[test]
fn bvh_matches_brute_force_on_the_lbl_office() {
    // Curved primitives at 8 segments per circle keep the brute-force oracle affordable.
    check_scene("rpk-office3/office.mgf", 8);
}

#[test]
fn bvh_matches_brute_force_on_the_classroom() {
    check_scene("rpk-classroom/classroom.mgf", 8);
}
