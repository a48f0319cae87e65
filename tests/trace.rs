//! Particle tracing against closed forms: the furnace, a point light over a plane, and the
//! determinism of the hit streams.

use std::collections::BTreeMap;
use std::f64::consts::PI;
mod common;

use glam::{DVec2, DVec3};
use photonstore::pipeline::params::TraceParams;
use photonstore::pipeline::trace::{
    self, Budget, TraceContext, TraceStats, allocate, hit, run_batch, work_units,
};
use photonstore::scene::accel::SceneAccel;
use photonstore::scene::{Light, LightKind, Material, Polygon, Scene, Shape, Surface};

fn load(rel: &str) -> Scene {
    common::load(rel)
}

/// Traces a batch into memory: surface -> concatenated records.
fn trace_to_memory(
    scene: &Scene,
    accel: &SceneAccel,
    params: &TraceParams,
    emitted: &[u64],
    budget: Budget,
    files: &mut BTreeMap<u32, Vec<u8>>,
) -> (TraceStats, Vec<u64>) {
    let ctx = TraceContext::new(scene, accel, params.clone());
    let add = allocate(scene, emitted, budget);
    let units = work_units(emitted, &add, params);
    let stats = run_batch::<photonstore::cancel::Cancelled>(
        &ctx,
        &units,
        &mut |s, b| {
            files.entry(s).or_default().extend_from_slice(b);
            Ok(())
        },
        &mut |_, _| {},
    )
    .unwrap();
    (stats, add)
}

#[test]
fn furnace_hits_per_photon_and_absorbed_power_match_closed_forms() {
    use photonstore::pipeline::params::EmissionSampling;
    for emission in [EmissionSampling::Halton, EmissionSampling::Random] {
        furnace_with(TraceParams {
            emission,
            ..TraceParams::default()
        });
    }
}

fn furnace_with(params: TraceParams) {
    let scene = load("scenes/furnace.json");
    let accel = SceneAccel::new(&scene);
    let mut files = BTreeMap::new();
    let n = 400_000;
    let (stats, add) = trace_to_memory(
        &scene,
        &accel,
        &params,
        &vec![0; scene.lights.len()],
        Budget::All { count: n },
        &mut files,
    );
    assert_eq!(stats.photons, n);
    assert_eq!(add.iter().sum::<u64>(), n);
    assert_eq!(stats.escaped, 0, "a closed box leaks no photon");
    assert_eq!(stats.capped, 0);
    // Hits per photon: geometric with continuation 0.5, mean 1/(1 - 0.5) = 2, variance 2.
    let mean = stats.hits as f64 / n as f64;
    let sigma = (2.0f64 / n as f64).sqrt();
    assert!((mean - 2.0).abs() < 4.0 * sigma, "hits per photon {mean}");
    // Absorbed power: every hit's power Phi_i / m_i * rho times the absorptance 1 - rd.
    let mut absorbed = DVec3::ZERO;
    for (s, bytes) in &files {
        let bounds = scene.surfaces[*s as usize].shape.chart_bounds();
        for rec in bytes.chunks_exact(hit::HIT_BYTES) {
            let h = hit::decode(rec.try_into().unwrap(), &bounds);
            let light = h.light as usize;
            absorbed += scene.light_power(light) / add[light] as f64 * h.rho * 0.5;
            assert!(h.front(), "photons inside the box hit the inner faces");
        }
    }
    let emitted: DVec3 = (0..scene.lights.len()).map(|i| scene.light_power(i)).sum();
    let rel = ((absorbed - emitted) / emitted).abs().max_element();
    assert!(
        rel < 4.0 * sigma / 2.0 + 1e-3,
        "absorbed {absorbed} vs emitted {emitted}"
    );
}

/// A point light of intensity I at height h over a large one-sided diffuse plane.
fn point_over_plane(h: f64) -> Scene {
    let half = 50.0;
    let plane = Surface {
        name: "plane".into(),
        material: 0,
        shape: Shape::Polygon(Polygon {
            vertices: vec![
                DVec3::new(-half, 0.0, -half),
                DVec3::new(-half, 0.0, half),
                DVec3::new(half, 0.0, half),
                DVec3::new(half, 0.0, -half),
            ],
            holes: vec![],
            normals: None,
        }),
    };
    let m = Material {
        name: "grey".into(),
        rd: DVec3::splat(0.5),
        ..Material::default()
    };
    let light = Light {
        name: "bulb".into(),
        kind: LightKind::Point {
            position: DVec3::new(0.0, h, 0.0),
            intensity: DVec3::ONE,
        },
    };
    Scene::new(vec![m], vec![plane], vec![light], vec![]).unwrap()
}

#[test]
fn point_light_hit_density_follows_the_inverse_square_cosine_law() {
    let h = 1.0;
    let scene = point_over_plane(h);
    let accel = SceneAccel::new(&scene);
    let mut files = BTreeMap::new();
    let n = 1_000_000;
    let (stats, _) = trace_to_memory(
        &scene,
        &accel,
        &TraceParams::default(),
        &[0],
        Budget::All { count: n },
        &mut files,
    );
    // Half the photons go down; the plane's reflections escape upward.
    let phi = 4.0 * PI / n as f64; // W per photon (I = 1 W/sr)
    let bounds = scene.surfaces[0].shape.chart_bounds();
    let frame = scene.surfaces[0].shape.frame();
    let centre = frame.local(DVec3::ZERO).truncate();
    let edges = [0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0];
    let mut power = [0.0; 6];
    for rec in files[&0].chunks_exact(hit::HIT_BYTES) {
        let hh = hit::decode(rec.try_into().unwrap(), &bounds);
        let r = (hh.uv - centre).length();
        if let Some(i) = edges.windows(2).position(|w| r >= w[0] && r < w[1]) {
            power[i] += phi * hh.rho.x;
        }
        // The incoming direction points back at the light.
        let p = frame.world(hh.uv.extend(0.0));
        let to_light = (DVec3::new(0.0, h, 0.0) - p).normalize();
        let dir_world = frame.x * hh.dir.x + frame.y * hh.dir.y + frame.z * hh.dir.z;
        assert!(
            dir_world.dot(to_light) > 0.99999,
            "direction {dir_world} vs {to_light}"
        );
    }
    assert!(stats.hits as f64 > 0.49 * n as f64);
    for i in 0..6 {
        let (r0, r1) = (edges[i], edges[i + 1]);
        // Flux through the annulus from E = I cos / r^2 = I h / (h^2 + r^2)^(3/2):
        // 2 pi I h [1/sqrt(h^2 + r0^2) - 1/sqrt(h^2 + r1^2)] ... times h/h.
        let want = 2.0 * PI * (h / (h * h + r0 * r0).sqrt() - h / (h * h + r1 * r1).sqrt());
        let count = want / phi;
        let rel = (power[i] - want).abs() / want;
        assert!(
            rel < 4.0 / count.sqrt(),
            "annulus {r0}..{r1}: {} vs {want}",
            power[i]
        );
    }
    let _ = DVec2::ZERO;
}

#[test]
fn hit_streams_do_not_depend_on_threads_or_on_batching() {
    let scene = load("scenes/glossy-plane.json");
    let accel = SceneAccel::new(&scene);
    let params = TraceParams {
        unit_photons: 1000,
        wave_units: 3,
        ..TraceParams::default()
    };
    let lights = scene.lights.len();
    let run = |threads: usize, batches: &[u64]| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut files = BTreeMap::new();
            let mut emitted = vec![0; lights];
            for &b in batches {
                let (_, add) = trace_to_memory(
                    &scene,
                    &accel,
                    &params,
                    &emitted,
                    Budget::All { count: b },
                    &mut files,
                );
                for (e, a) in emitted.iter_mut().zip(add) {
                    *e += a;
                }
            }
            (files, emitted)
        })
    };
    let (one, e1) = run(1, &[20_000]);
    let (two, e2) = run(2, &[20_000]);
    assert_eq!(one, two, "1 and 2 threads give identical hit files");
    assert_eq!(e1, e2);
    let (split, e3) = run(2, &[7_001, 12_999]);
    assert_eq!(e1, e3, "two batches reach the same per-light counts as one");
    // With several lights a batch lays out light 0's photons, then light 1's: the files of
    // two batches hold the same records in another order. Compare them sorted.
    for (s, bytes) in &one {
        let sort = |b: &[u8]| {
            let mut v: Vec<&[u8]> = b.chunks_exact(hit::HIT_BYTES).collect();
            v.sort();
            v.concat()
        };
        assert_eq!(sort(bytes), sort(&split[s]), "surface {s}");
    }
    // With one light the bytes are identical in order too.
    let single = point_over_plane(1.0);
    let acc = SceneAccel::new(&single);
    let mut a = BTreeMap::new();
    trace_to_memory(
        &single,
        &acc,
        &params,
        &[0],
        Budget::All { count: 9_000 },
        &mut a,
    );
    let mut b = BTreeMap::new();
    trace_to_memory(
        &single,
        &acc,
        &params,
        &[0],
        Budget::All { count: 4_321 },
        &mut b,
    );
    trace_to_memory(
        &single,
        &acc,
        &params,
        &[4_321],
        Budget::All { count: 4_679 },
        &mut b,
    );
    assert_eq!(
        a, b,
        "trace(a) then trace(b) equals trace(a + b) byte for byte"
    );
    let _ = trace::power_shares(&single);
}
