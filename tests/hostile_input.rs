//! Hostile input below the service (issue 30, part A): pathological polygons are refused or
//! triangulated within a stated work bound, cameras that overflow say so, and every
//! pipeline phase stops on a cancelled token with a typed error and no partial output.

use std::collections::BTreeMap;

use glam::{DVec2, DVec3};
use photonstore::cancel::{CancelToken, Cancelled};
use photonstore::pipeline::grid::Grid;
use photonstore::pipeline::mesh::{MeshParams, simplify, simplify_cancellable};
use photonstore::pipeline::params::TraceParams;
use photonstore::pipeline::render::{IrradianceField, PinholeCamera, RenderContext, RenderParams};
use photonstore::pipeline::trace::{Budget, TraceContext, allocate, run_batch, work_units};
use photonstore::scene::accel::SceneAccel;
use photonstore::scene::mgf::{MemorySource, MgfOptions, read_source};
use photonstore::scene::surface::ChartBounds;
use photonstore::scene::triangulate::{
    MAX_POLYGON_VERTICES, PolygonError, triangulate, work_bound,
};
use photonstore::scene::{Camera, Polygon, Shape};

/// A small valid MGF scene (a lamp above a floor) with one more face: `f` and `refs`.
fn scene_with_face(refs: &str) -> String {
    format!(
        "v a =\n p 0 0 0\nv b =\n p 1 0 0\nv c =\n p 0 1 0\n\
         m white =\n c\n rd 0.5\nm lamp =\n ed 100\n\
         v l1 =\n p 0.2 0.2 1\nv l2 =\n p 0.4 0.2 1\nv l3 =\n p 0.4 0.4 1\nv l4 =\n p 0.2 0.4 1\n\
         m lamp\nf l4 l3 l2 l1\nm white\nf{refs}\n"
    )
}

fn read(text: &str) -> Result<photonstore::scene::Loaded, photonstore::scene::mgf::MgfError> {
    let src = MemorySource::new().with("upload.mgf", text.as_bytes().to_vec());
    read_source("upload.mgf", &src, &MgfOptions::default())
}

/// The reproduction: `f` followed by ` a b c` many times. Ear clipping took
/// 1.3 / 9.4 / 78 s for 1,500 / 3,000 / 6,000 references; the polygon winds around the
/// triangle 500 to 20,000 times and is now refused, naming the line, in O(n) walk steps.
#[test]
fn a_face_that_winds_around_many_times_is_refused_naming_its_line() {
    for repeats in [500, 1000, 2000, 20_000] {
        let text = scene_with_face(&" a b c".repeat(repeats));
        let e = read(&text).unwrap_err();
        let line = text.lines().count() as u32;
        assert_eq!((e.at.file.as_str(), e.at.line), ("upload.mgf", line), "{e}");
        assert!(
            e.at.message.contains(&format!("winding number {repeats}")),
            "{e}"
        );
        // The work: one walk step per contour edge (each edge already exists).
        let p = Polygon {
            vertices: [DVec3::ZERO, DVec3::X, DVec3::Y].repeat(repeats),
            holes: vec![],
            normals: None,
        };
        assert_eq!(
            triangulate(&p, MAX_POLYGON_VERTICES),
            Err(PolygonError::Overlapping {
                winding: repeats as i64
            })
        );
    }
}

#[test]
fn a_polygon_past_the_vertex_limit_is_refused_naming_the_limit() {
    let n = MAX_POLYGON_VERTICES + 1;
    let refs: String = (0..n).map(|k| [" a", " b", " c"][k % 3]).collect();
    let e = read(&scene_with_face(&refs)).unwrap_err();
    assert!(
        e.at.message.contains(&format!(
            "{n} vertex references, more than the limit of {MAX_POLYGON_VERTICES}"
        )),
        "{e}"
    );
    assert!(e.at.line > 0);
}

/// Area of a triangulation of `p`, m^2.
fn triangulated_area(p: &Polygon, tris: &[[u32; 3]]) -> f64 {
    let pts: Vec<DVec3> = p.contours().flatten().copied().collect();
    tris.iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| pts[i as usize]);
            0.5 * (b - a).cross(c - a).length()
        })
        .sum()
}

/// Large valid polygons (a 90,000-gon with a seam to a hole, and a comb whose long teeth
/// make constraint edges cross many Delaunay edges) triangulate within the work bound, in
/// n - 2 + 2 * holes triangles whose area is the polygon's.
#[test]
fn large_valid_polygons_triangulate_within_the_work_bound() {
    let ring = |n: usize, r: f64, cw: bool| -> Vec<DVec3> {
        (0..n)
            .map(|k| {
                let t = std::f64::consts::TAU * k as f64 / n as f64;
                let t = if cw { -t } else { t };
                DVec3::new(r * t.cos(), r * t.sin(), 0.0)
            })
            .collect()
    };
    // An explicit hole.
    let outer = ring(60_000, 10.0, false);
    let hole = ring(30_000, 3.0, true);
    let with_hole = Polygon {
        vertices: outer,
        holes: vec![hole],
        normals: None,
    };
    // A comb: 2,000 teeth of width 1 and height 1,000 on a base.
    let mut comb = vec![DVec3::new(0.0, -1.0, 0.0), DVec3::new(4000.0, -1.0, 0.0)];
    for k in (0..2000).rev() {
        let x = 2.0 * k as f64;
        comb.extend([
            DVec3::new(x + 2.0, 0.0, 0.0),
            DVec3::new(x + 1.5, 1000.0, 0.0),
            DVec3::new(x + 1.0, 1000.0, 0.0),
            DVec3::new(x + 0.5, 0.0, 0.0),
        ]);
    }
    comb.push(DVec3::new(0.0, 0.0, 0.0));
    let comb = Polygon {
        vertices: comb,
        holes: vec![],
        normals: None,
    };
    for p in [with_hole, comb] {
        let n: usize = p.contours().map(Vec::len).sum();
        let t = triangulate(&p, MAX_POLYGON_VERTICES).unwrap();
        assert!(t.work <= work_bound(n), "{} > {}", t.work, work_bound(n));
        assert_eq!(t.triangles.len(), n - 2 + 2 * p.holes.len());
        let want = Shape::Polygon(p.clone()).area();
        let got = triangulated_area(&p, &t.triangles);
        assert!((got - want).abs() <= 1e-9 * want, "{got} vs {want}");
    }
}

/// An MGF seam (a hole joined to the outer contour by an edge traversed both ways) is one
/// polygon with a hole; a bow tie and a hole outside its polygon are refused.
#[test]
fn seams_are_holes_and_crossing_contours_are_refused() {
    let v = |x: f64, y: f64| DVec3::new(x, y, 0.0);
    let seam = Polygon {
        vertices: vec![
            v(0.0, 0.0),
            v(4.0, 0.0),
            v(4.0, 4.0),
            v(1.0, 1.0),
            v(1.0, 3.0),
            v(3.0, 3.0),
            v(3.0, 1.0),
            v(1.0, 1.0),
            v(4.0, 4.0),
            v(0.0, 4.0),
        ],
        holes: vec![],
        normals: None,
    };
    let t = triangulate(&seam, MAX_POLYGON_VERTICES).unwrap();
    assert!((triangulated_area(&seam, &t.triangles) - 12.0).abs() < 1e-12);
    assert!((Shape::Polygon(seam).area() - 12.0).abs() < 1e-12);
    let bow_tie = Polygon {
        vertices: vec![
            v(0.0, 0.0),
            v(1.0, 1.0),
            v(1.0, 0.0),
            v(0.0, 1.0),
            v(-1.0, 0.5),
        ],
        holes: vec![],
        normals: None,
    };
    assert!(matches!(
        triangulate(&bow_tie, MAX_POLYGON_VERTICES),
        Err(PolygonError::Crossing { .. })
    ));
    let outside = Polygon {
        vertices: vec![v(0.0, 0.0), v(1.0, 0.0), v(1.0, 1.0), v(0.0, 1.0)],
        holes: vec![vec![v(2.0, 2.0), v(2.0, 3.0), v(3.0, 3.0), v(3.0, 2.0)]],
        normals: None,
    };
    assert_eq!(
        triangulate(&outside, MAX_POLYGON_VERTICES),
        Err(PolygonError::Overlapping { winding: -1 })
    );
}

#[test]
fn a_camera_at_1e308_is_an_overflow_not_coincident_points() {
    let cam = Camera {
        eye: DVec3::new(1e308, 273.0, -800.0),
        look: DVec3::new(278.0, 273.0, 0.0),
        up: DVec3::Y,
        fov_deg: 39.3,
        width: 64,
        height: 64,
    };
    let e = cam.validate().unwrap_err();
    assert!(e.contains("eye") && e.contains("overflows"), "{e}");
    assert!(!e.contains("coincide"), "{e}");
}

// ---------------------------------------------------------------------------------------
// Cancellation

fn cornell() -> photonstore::scene::Scene {
    photonstore::scene::load_path(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/cornell-measured.mgf"),
    )
    .unwrap()
    .scene
}

/// A batch cancelled from its progress report after the first wave hands the sink no
/// further wave and ends in `Cancelled`; with a token cancelled before it starts, the
/// sink sees nothing.
#[test]
fn a_cancelled_trace_hands_on_no_further_wave() {
    let scene = cornell();
    let accel = SceneAccel::new(&scene);
    let params = TraceParams {
        unit_photons: 1000,
        wave_units: 4,
        ..TraceParams::default()
    };
    let emitted = vec![0; scene.lights.len()];
    let add = allocate(&scene, &emitted, Budget::All { count: 40_000 });
    let units = work_units(&emitted, &add, &params);
    let token = CancelToken::new();
    let ctx = TraceContext::new(&scene, &accel, params.clone()).with_cancel(token.clone());
    let mut files: BTreeMap<u32, usize> = BTreeMap::new();
    let mut waves = 0;
    let r = run_batch::<Cancelled>(
        &ctx,
        &units,
        &mut |s, b| {
            *files.entry(s).or_default() += b.len();
            Ok(())
        },
        &mut |_, _| {
            waves += 1;
            token.cancel();
        },
    );
    assert_eq!(r.unwrap_err(), Cancelled::Requested);
    assert_eq!(waves, 1, "one wave written, then the cancellation");
    assert!(!files.is_empty());
    let before = CancelToken::new();
    before.cancel();
    let ctx = TraceContext::new(&scene, &accel, params).with_cancel(before);
    let mut calls = 0;
    let r = run_batch::<Cancelled>(
        &ctx,
        &units,
        &mut |_, _| {
            calls += 1;
            Ok(())
        },
        &mut |_, _| {},
    );
    assert_eq!((r.unwrap_err(), calls), (Cancelled::Requested, 0));
}

/// A grid of `n x n` points with a bump, for meshing.
fn bump(n: usize) -> Grid {
    let mut g = Grid::zeros(
        ChartBounds {
            min: DVec2::ZERO,
            max: DVec2::ONE,
        },
        n,
        n,
    );
    for j in 0..n {
        for i in 0..n {
            let (x, y) = (i as f32 / n as f32 - 0.5, j as f32 / n as f32 - 0.5);
            let z = (-(x * x + y * y) * 40.0).exp() + 0.3 * (x * 31.0).sin() * (y * 17.0).cos();
            g.values[j * n + i] = [z.abs(), z.abs(), 1.0];
            g.inside[j * n + i] = true;
        }
    }
    g
}

#[test]
fn a_cancelled_mesh_returns_cancelled_and_an_uncancelled_one_the_same_mesh() {
    let grid = bump(200);
    let params = MeshParams::default();
    let (mesh, stats) = simplify(&grid, &params);
    let (again, stats2) = simplify_cancellable(&grid, &params, &CancelToken::new()).unwrap();
    assert_eq!(mesh.to_bytes(), again.to_bytes());
    assert_eq!(stats.vertices, stats2.vertices);
    let token = CancelToken::new();
    token.cancel();
    assert_eq!(
        simplify_cancellable(&grid, &params, &token).err(),
        Some(Cancelled::Requested)
    );
    // Cancelled by a deadline while it runs: stopped, never a partial mesh.
    let late = CancelToken::new().child_until(std::time::Instant::now());
    assert_eq!(
        simplify_cancellable(&grid, &params, &late).err(),
        Some(Cancelled::Deadline)
    );
}

struct Flat;
impl IrradianceField for Flat {
    fn irradiance(&self, _surface: u32, _front: bool, _uv: DVec2, _p: DVec3) -> DVec3 {
        DVec3::splat(1.0)
    }
}

/// A render cancelled by another thread while it runs returns `Cancelled`; the same render
/// not cancelled gives `render`'s image.
#[test]
fn a_cancelled_render_returns_cancelled_and_never_a_partial_image() {
    let scene = cornell();
    let accel = SceneAccel::new(&scene);
    let ctx = RenderContext::new(&scene, &accel, &Flat, RenderParams::default());
    let cam = PinholeCamera::new(&cornell_camera(64)).unwrap();
    let plain = ctx.render(&cam);
    let same = ctx.render_cancellable(&cam, &CancelToken::new()).unwrap();
    assert_eq!(plain.pixels, same.pixels);
    let token = CancelToken::new();
    token.cancel();
    assert_eq!(
        ctx.render_cancellable(&cam, &token).err(),
        Some(Cancelled::Requested)
    );
    // Cancelled from another thread while it runs: either it finished before (and its
    // image is the whole render) or it says it was cancelled.
    let big = PinholeCamera::new(&cornell_camera(512)).unwrap();
    let token = CancelToken::new();
    let r = std::thread::scope(|s| {
        s.spawn(|| {
            std::thread::sleep(std::time::Duration::from_millis(5));
            token.cancel();
        });
        ctx.render_cancellable(&big, &token)
    });
    match r {
        Ok(img) => assert_eq!(img.pixels, ctx.render(&big).pixels),
        Err(e) => assert_eq!(e, Cancelled::Requested),
    }
}

fn cornell_camera(size: u32) -> Camera {
    Camera {
        eye: DVec3::new(278.0, 273.0, -800.0),
        look: DVec3::new(278.0, 273.0, 0.0),
        up: DVec3::Y,
        fov_deg: 39.3,
        width: size,
        height: size,
    }
}

// ---------------------------------------------------------------------------------------
// Studies (`cargo test --test hostile_input -- --ignored --nocapture`): figures, no
// timing asserted.

/// Reading the reproduction (and a 60,000-reference one) through the MGF reader:
/// the time to the refusal, median of 5.
#[test]
#[ignore = "a study: prints figures"]
fn study_pathological_face_read_time() {
    for refs in [1500, 3000, 6000, 60_000] {
        let text = scene_with_face(&" a b c".repeat(refs / 3));
        let mut t: Vec<f64> = (0..5)
            .map(|_| {
                let t0 = std::time::Instant::now();
                let e = read(&text).unwrap_err();
                assert!(e.at.message.contains("winding"));
                t0.elapsed().as_secs_f64()
            })
            .collect();
        t.sort_by(f64::total_cmp);
        println!(
            "{refs} references: refused in {:.3} ms (median of 5)",
            t[2] * 1e3
        );
    }
}

/// Cancellation latency on the largest shared scene (Graz): a trace and a render cancelled
/// after 1 s, the time from `cancel` to the phase's return.
#[test]
#[ignore = "a study: prints figures; needs ../shared/scenes/rpk-office1-graz"]
fn study_cancellation_latency_on_graz() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/scenes/rpk-office1-graz/graz.mgf");
    if !path.exists() {
        eprintln!("SKIPPED: {} is absent", path.display());
        return;
    }
    let loaded = photonstore::scene::load_path(&path).unwrap();
    let bbox = photonstore::scene::info::summarise(&loaded).bbox.unwrap();
    let scene = loaded.scene;
    let accel = SceneAccel::new(&scene);
    let latency = |run: &(dyn Fn(&CancelToken) -> bool + Sync)| -> f64 {
        let token = CancelToken::new();
        let cancelled_at = std::sync::Mutex::new(None);
        let (stopped, at) = std::thread::scope(|s| {
            s.spawn(|| {
                std::thread::sleep(std::time::Duration::from_secs(1));
                *cancelled_at.lock().unwrap() = Some(std::time::Instant::now());
                token.cancel();
            });
            let stopped = run(&token);
            (stopped, std::time::Instant::now())
        });
        assert!(
            stopped,
            "the phase finished within 1 s: no latency to measure"
        );
        let c = cancelled_at.lock().unwrap().unwrap();
        at.saturating_duration_since(c).as_secs_f64()
    };
    let params = TraceParams::default();
    let emitted = vec![0; scene.lights.len()];
    let add = allocate(&scene, &emitted, Budget::All { count: 50_000_000 });
    let units = work_units(&emitted, &add, &params);
    let trace = latency(&|token: &CancelToken| {
        let ctx = TraceContext::new(&scene, &accel, params.clone()).with_cancel(token.clone());
        run_batch::<Cancelled>(&ctx, &units, &mut |_, _| Ok(()), &mut |_, _| {}).is_err()
    });
    println!(
        "Graz trace: returned {:.0} ms after the cancel",
        trace * 1e3
    );
    let ctx = RenderContext::new(
        &scene,
        &accel,
        &Flat,
        RenderParams {
            spp: 64,
            ..RenderParams::default()
        },
    );
    // From the centre of the bounding box, along its longest horizontal axis.
    let (lo, hi) = (DVec3::from(bbox[0]), DVec3::from(bbox[1]));
    let centre = 0.5 * (lo + hi);
    let cam = PinholeCamera::new(&Camera {
        eye: centre,
        look: centre + DVec3::new(hi.x - lo.x, 0.0, 0.0),
        up: DVec3::Y,
        fov_deg: 60.0,
        width: 512,
        height: 512,
    })
    .unwrap();
    let render = latency(&|token: &CancelToken| ctx.render_cancellable(&cam, token).is_err());
    println!(
        "Graz render (64 spp): returned {:.0} ms after the cancel",
        render * 1e3
    );
    let grid = bump(4096);
    let mesh = latency(&|token: &CancelToken| {
        simplify_cancellable(&grid, &MeshParams::default(), token).is_err()
    });
    println!(
        "4096 x 4096 grid mesh: returned {:.0} ms after the cancel",
        mesh * 1e3
    );
}

/// Parsing checks its token too: a cancelled read of a large upload stops with an error
/// naming the line instead of running to its budget; the same file reads without one.
#[test]
fn a_cancelled_mgf_read_stops_with_an_error() {
    let mut text = String::from(
        "m w =\n c\n rd .5\n ed 1\nv a =\n p 0 0 0\nv b =\n p 1 0 0\nv c =\n p 0 1 0\n",
    );
    for _ in 0..20_000 {
        text.push_str("f a b c\n");
    }
    let src = MemorySource::new().with("big.mgf", text.into_bytes());
    let cancel = CancelToken::new();
    cancel.cancel();
    let opts = MgfOptions {
        cancel,
        ..MgfOptions::default()
    };
    let err = read_source("big.mgf", &src, &opts).unwrap_err().to_string();
    assert!(
        err.contains("reading stopped") && err.contains("big.mgf:"),
        "{err}"
    );
    let loaded = read_source("big.mgf", &src, &MgfOptions::default()).unwrap();
    assert_eq!(loaded.scene.surfaces.len(), 20_000);
}
