//! The renderer's camera-ray bins against the BVH: the same first triangle for camera rays
//! (up to ties between coplanar triangles and rounding on edges), no cracks in a closed
//! box seen from inside, the BVH asked where the bins cannot answer, and the same images.
//! And the flat fast path of camera samples against the general one: the same images from
//! a stored solution, and the fast path taken where it should be.

mod common;

use glam::{DVec2, DVec3};
use photonstore::geom::rng::Rng;
use photonstore::pipeline::render::eye_bins::{BinsHit, EyeBins, EyeHit};
use photonstore::pipeline::render::glossy::DirectionalRef;
use photonstore::pipeline::render::{
    IrradianceField, LookupHint, PinholeCamera, RenderContext, RenderParams, SideIrradiance,
};
use photonstore::pipeline::trace::Budget;
use photonstore::scene::accel::SceneAccel;
use photonstore::scene::{Camera, Scene};
use photonstore::service::solution::Solution;
use photonstore::service::solve::{SolveParams, solve};
use std::sync::atomic::{AtomicUsize, Ordering};

fn scene(name: &str) -> Scene {
    common::load(name)
}

fn camera(eye: DVec3, look: DVec3, up: DVec3, fov: f64, width: u32, height: u32) -> PinholeCamera {
    PinholeCamera::new(&Camera {
        eye,
        look,
        up,
        fov_deg: fov,
        width,
        height,
    })
    .unwrap()
}

/// Cameras on the Cornell box: the reference view, views from inside (the floor and walls
/// reach behind the eye), from above and below, a narrow and a wide lens, and images that
/// are not square or not a whole number of tiles.
fn cornell_cameras() -> Vec<PinholeCamera> {
    let y = DVec3::Y;
    vec![
        camera(
            DVec3::new(278.0, 273.0, -800.0),
            DVec3::new(278.0, 273.0, 0.0),
            y,
            39.3,
            256,
            256,
        ),
        camera(
            DVec3::new(100.0, 100.0, 300.0),
            DVec3::new(556.0, 548.0, 559.0),
            y,
            90.0,
            200,
            120,
        ),
        camera(
            DVec3::new(278.0, 20.0, 100.0),
            DVec3::new(278.0, 0.0, 559.0),
            y,
            120.0,
            97,
            203,
        ),
        camera(
            DVec3::new(278.0, 540.0, 280.0),
            DVec3::new(278.0, 0.0, 280.0),
            DVec3::Z,
            70.0,
            128,
            128,
        ),
        camera(
            DVec3::new(500.0, 300.0, -2000.0),
            DVec3::new(186.0, 165.0, 169.0),
            y,
            2.0,
            64,
            64,
        ),
    ]
}

/// How the bins' answers compare with the BVH's closest hit over `n` random positions.
#[derive(Debug, Default)]
struct Agreement {
    same: usize,
    asked: usize,
    /// A different triangle at the same depth (coplanar triangles).
    ties: usize,
    /// A different triangle, the hit within rounding of an edge.
    edges: usize,
    /// Anything else: a wrong answer.
    wrong: usize,
}

fn agreement(scene: &Scene, accel: &SceneAccel, cam: &PinholeCamera, n: usize) -> Agreement {
    let bins = EyeBins::new(accel, cam.ray_plane(), cam.width(), cam.height()).unwrap();
    let mut rng = Rng::new(17, cam.width() as u64, cam.height() as u64);
    let mut a = Agreement::default();
    for _ in 0..n {
        let p = DVec2::new(
            rng.next_f64() * cam.width() as f64,
            rng.next_f64() * cam.height() as f64,
        );
        let (o, d) = cam.ray(p);
        match (
            bins.query(p),
            accel.closest_hit(scene, o, d, 0.0, f64::INFINITY),
        ) {
            (EyeHit::Ask, _) => a.asked += 1,
            (EyeHit::Miss, None) => a.same += 1,
            (EyeHit::Hit { triangle, bary, t }, Some(h)) => {
                if triangle == h.triangle {
                    a.same += 1;
                    // The same point: the distance agrees to f32 rounding.
                    assert!((t - h.t).abs() <= 1e-5 * t, "t {t} against {}", h.t);
                } else if (t - h.t).abs() <= 1e-5 * t {
                    a.ties += 1;
                } else if bary[0].min(bary[1]).min(1.0 - bary[0] - bary[1]) < 1e-5 {
                    a.edges += 1;
                } else {
                    a.wrong += 1;
                }
            }
            _ => a.wrong += 1,
        }
    }
    a
}

#[test]
fn bins_find_the_bvh_hit_for_every_cornell_camera() {
    let scene = scene("scenes/cornell-measured.mgf");
    let accel = SceneAccel::new(&scene);
    for (k, cam) in cornell_cameras().iter().enumerate() {
        let bins = EyeBins::new(&accel, cam.ray_plane(), cam.width(), cam.height()).unwrap();
        // 32 triangles: every tile is answered by the bins, so this tests them alone.
        assert_eq!(bins.answered_share(), 1.0, "camera {k}");
        let a = agreement(&scene, &accel, cam, 40_000);
        assert_eq!(a.asked, 0, "camera {k}: {a:?}");
        assert_eq!(a.wrong, 0, "camera {k}: {a:?}");
        assert!(a.ties + a.edges <= 4, "camera {k}: {a:?}");
    }
}

/// A solid tile's triangle is what the per-pixel query finds at every position of the
/// tile, with the same weights, and the BVH agrees there; and nearly every tile whose
/// positions all see one triangle is found solid.
#[test]
fn a_solid_tile_is_what_the_query_finds_at_every_position() {
    let scene = scene("scenes/cornell-measured.mgf");
    let accel = SceneAccel::new(&scene);
    let mut rng = Rng::new(8, 0, 0);
    for (k, cam) in cornell_cameras().iter().enumerate() {
        let bins = EyeBins::new(&accel, cam.ray_plane(), cam.width(), cam.height()).unwrap();
        let (tx, ty) = bins.tiles();
        let (w, h) = (cam.width() as f64, cam.height() as f64);
        let tile = photonstore::pipeline::render::eye_bins::TILE as f64;
        let (mut solid, mut mixed_tiles, mut one_not_solid, mut checked) = (0, 0, 0, 0);
        let mut quarters = 0;
        for j in 0..ty {
            for i in 0..tx {
                let (x0, y0) = (i as f64 * tile, j as f64 * tile);
                let (x1, y1) = ((x0 + tile).min(w), (y0 + tile).min(h));
                // Pixel centres, the tile's corners (just inside) and random positions.
                let mut ps: Vec<DVec2> = Vec::new();
                let mut y = y0 + 0.5;
                while y < y1 {
                    let mut x = x0 + 0.5;
                    while x < x1 {
                        ps.push(DVec2::new(x, y));
                        x += 1.0;
                    }
                    y += 1.0;
                }
                let e = 1e-9;
                ps.extend([
                    DVec2::new(x0, y0),
                    DVec2::new(x1 - e, y0),
                    DVec2::new(x0, y1 - e),
                    DVec2::new(x1 - e, y1 - e),
                ]);
                for _ in 0..32 {
                    ps.push(DVec2::new(
                        x0 + rng.next_f64() * (x1 - x0),
                        y0 + rng.next_f64() * (y1 - y0),
                    ));
                }
                let seen: Vec<_> = ps.iter().map(|&p| bins.query_weights(p)).collect();
                let first = |b: &BinsHit| match b {
                    BinsHit::Hit { triangle, .. } => Some(*triangle),
                    _ => None,
                };
                let one = seen
                    .iter()
                    .all(|b| first(b).is_some() && first(b) == first(&seen[0]));
                match bins.solid_tile(i, j) {
                    Some(t) => {
                        solid += 1;
                        for (p, b) in ps.iter().zip(&seen) {
                            let BinsHit::Hit { triangle, bary, .. } = *b else {
                                panic!("camera {k} tile ({i}, {j}) at {p}: {b:?}");
                            };
                            assert_eq!(triangle, t.triangle(), "camera {k} at {p}");
                            assert_eq!(t.weights(*p), Some(bary), "camera {k} at {p}");
                            checked += 1;
                        }
                        // And the BVH sees that triangle at the tile's centre.
                        let (o, d) = cam.ray(DVec2::new(0.5 * (x0 + x1), 0.5 * (y0 + y1)));
                        let hit = accel.closest_hit(&scene, o, d, 0.0, f64::INFINITY).unwrap();
                        assert_eq!(hit.triangle, t.triangle(), "camera {k} tile ({i}, {j})");
                    }
                    None => {
                        if one {
                            one_not_solid += 1;
                        } else {
                            mixed_tiles += 1;
                        }
                    }
                }
                // A NaN position gets no weights.
                if let Some(t) = bins.solid_tile(i, j) {
                    assert_eq!(t.weights(DVec2::NAN), None);
                }
                // The quarters of the tile (the blocks the renderer tries when the tile is
                // not solid) hold to the same: where one is solid, every position in it
                // sees its triangle.
                let (xi, yi) = (i * tile as usize, j * tile as usize);
                let half = tile as usize / 2;
                for (qx, qy) in [(0, 0), (half, 0), (0, half), (half, half)] {
                    let (bx0, by0) = (xi + qx, yi + qy);
                    let Some(t) = bins.solid_block(bx0, by0, bx0 + half, by0 + half) else {
                        continue;
                    };
                    quarters += 1;
                    for (p, b) in ps.iter().zip(&seen) {
                        let inside = p.x >= bx0 as f64
                            && p.x < (bx0 + half) as f64
                            && p.y >= by0 as f64
                            && p.y < (by0 + half) as f64;
                        if !inside {
                            continue;
                        }
                        let BinsHit::Hit { triangle, bary, .. } = *b else {
                            panic!("camera {k} quarter at {p}: {b:?}");
                        };
                        assert_eq!(triangle, t.triangle(), "camera {k} at {p}");
                        assert_eq!(t.weights(*p), Some(bary), "camera {k} at {p}");
                    }
                }
            }
        }
        // The test is sufficient, not necessary, but misses few of the tiles whose
        // positions all saw one triangle.
        assert!(
            solid > 0 && one_not_solid * 20 <= solid,
            "camera {k}: {solid} solid tiles, {one_not_solid} more saw one triangle"
        );
        assert!(mixed_tiles > 0 && checked > 0, "camera {k}");
        // Every solid tile's quarters are solid too, and some more.
        assert!(
            quarters > 4 * solid,
            "camera {k}: {quarters} solid quarters"
        );
        assert!(bins.solid_tile(tx, 0).is_none() && bins.solid_tile(0, ty).is_none());
    }
}

#[test]
fn bins_leave_no_crack_in_a_closed_box_seen_from_inside() {
    // The furnace is a closed box: every camera ray from inside meets a wall, also on the
    // edges and corners where triangles meet and at the tiles' borders.
    let scene = scene("scenes/furnace.json");
    let accel = SceneAccel::new(&scene);
    let (lo, hi) = scene.bbox().unwrap();
    let c = 0.5 * (lo + hi);
    let ext = hi - lo;
    let mut rng = Rng::new(5, 0, 0);
    for k in 0..6 {
        let eye =
            c + (DVec3::new(rng.next_f64(), rng.next_f64(), rng.next_f64()) - 0.5) * ext * 0.8;
        let look = c + (DVec3::new(rng.next_f64(), rng.next_f64(), rng.next_f64()) - 0.5) * ext;
        let cam = camera(
            eye,
            look,
            DVec3::new(0.3, 1.0, 0.1),
            100.0 + 10.0 * k as f64,
            96,
            80,
        );
        let bins = EyeBins::new(&accel, cam.ray_plane(), 96, 80).unwrap();
        let mut misses = 0;
        let mut check = |p: DVec2| {
            if !matches!(bins.query(p), EyeHit::Hit { .. }) {
                misses += 1;
            }
        };
        for _ in 0..20_000 {
            check(DVec2::new(rng.next_f64() * 96.0, rng.next_f64() * 80.0));
        }
        // Pixel corners, tile borders included.
        for y in 0..80 {
            for x in 0..96 {
                check(DVec2::new(x as f64, y as f64));
            }
        }
        assert_eq!(misses, 0, "camera {k}");
        let a = agreement(&scene, &accel, &cam, 10_000);
        assert_eq!(a.wrong, 0, "camera {k}: {a:?}");
    }
}

#[test]
fn bins_ask_the_bvh_outside_the_image_and_for_an_eye_in_a_plane() {
    let scene = scene("scenes/cornell-measured.mgf");
    let accel = SceneAccel::new(&scene);
    let cam = &cornell_cameras()[0];
    let bins = EyeBins::new(&accel, cam.ray_plane(), cam.width(), cam.height()).unwrap();
    for p in [
        DVec2::new(f64::NAN, 3.0),
        DVec2::new(3.0, f64::INFINITY),
        DVec2::new(-0.5, 3.0),
        DVec2::new(256.0, 3.0),
        DVec2::new(3.0, 256.0),
    ] {
        assert_eq!(bins.query(p), EyeHit::Ask, "{p}");
    }
    // The floor is the plane y = 0: an eye on it sees the floor edge-on, where the BVH may
    // still report hits near t = 0. The bins give the camera to the BVH.
    let on_floor = camera(
        DVec3::new(278.0, 0.0, 280.0),
        DVec3::new(278.0, 273.0, 559.0),
        DVec3::Y,
        60.0,
        64,
        64,
    );
    assert!(EyeBins::new(&accel, on_floor.ray_plane(), 64, 64).is_none());
    // In the floor's plane but outside the box (in front of its open side), the floor is
    // seen edge-on: the bins answer, and agree with the BVH.
    let floor_level = camera(
        DVec3::new(278.0, 0.0, -800.0),
        DVec3::new(278.0, 273.0, 279.0),
        DVec3::Y,
        40.0,
        64,
        64,
    );
    assert!(EyeBins::new(&accel, floor_level.ray_plane(), 64, 64).is_some());
    let a = agreement(&scene, &accel, &floor_level, 20_000);
    assert_eq!(a.wrong, 0, "{a:?}");
    assert!(a.ties + a.edges <= 4, "{a:?}");
}

/// Irradiance that varies over each surface (a wrong chart point or side shows).
struct Varying;
impl IrradianceField for Varying {
    fn irradiance(&self, surface: u32, front: bool, uv: DVec2, _p: DVec3) -> DVec3 {
        let s = if front { 1.0 } else { 0.5 };
        DVec3::new(
            1.0 + (uv.x * 0.01).sin().abs(),
            1.0 + (uv.y * 0.013).cos().abs(),
            1.0 + surface as f64 * 0.1,
        ) * s
    }
}

#[test]
fn renders_with_and_without_bins_agree() {
    for name in ["scenes/cornell-measured.mgf", "scenes/cornell-glossy.mgf"] {
        let scene = scene(name);
        let accel = SceneAccel::new(&scene);
        for cam in &cornell_cameras()[..3] {
            let render = |eye_bins| {
                let params = RenderParams {
                    spp: 1,
                    eye_bins,
                    ..RenderParams::default()
                };
                RenderContext::new(&scene, &accel, &Varying, params).render(cam)
            };
            let (with, without) = (render(true), render(false));
            let differ = with
                .pixels
                .iter()
                .zip(&without.pixels)
                .filter(|(a, b)| {
                    (0..3).any(|c| (a[c] - b[c]).abs() > 1e-4 * a[c].abs().max(b[c].abs()))
                })
                .count();
            // Every pixel the same up to f32 rounding of the hit, but for a sample that
            // falls within rounding of an edge.
            assert!(
                differ * 1000 <= with.pixels.len(),
                "{name}: {differ} of {} pixels differ",
                with.pixels.len()
            );
            assert!(with.pixels.iter().flatten().all(|v| v.is_finite()));
        }
    }
}

/// A stored solution seen through the general path only (no
/// [`IrradianceField::side_irradiance`]), counting its per-sample lookups; or, with
/// `sides`, with the fast path's access too.
struct Through<'a> {
    sol: &'a Solution,
    sides: bool,
    lookups: AtomicUsize,
}

impl IrradianceField for Through<'_> {
    fn irradiance(&self, surface: u32, front: bool, uv: DVec2, p: DVec3) -> DVec3 {
        self.lookups.fetch_add(1, Ordering::Relaxed);
        self.sol.irradiance(surface, front, uv, p)
    }
    fn irradiance_near(
        &self,
        surface: u32,
        front: bool,
        uv: DVec2,
        p: DVec3,
        hint: &mut LookupHint,
    ) -> DVec3 {
        self.lookups.fetch_add(1, Ordering::Relaxed);
        self.sol.irradiance_near(surface, front, uv, p, hint)
    }
    fn directional(&self, surface: u32, front: bool) -> Option<DirectionalRef<'_>> {
        self.sol.directional(surface, front)
    }
    fn side_irradiance(&self, surface: u32, front: bool) -> Option<SideIrradiance<'_>> {
        if self.sides {
            self.sol.side_irradiance(surface, front)
        } else {
            None
        }
    }
}

#[test]
fn the_flat_fast_path_renders_what_the_general_path_renders() {
    // Solved Cornell boxes, diffuse and with glossy and mirror parts: the same images at 1
    // and 4 samples per pixel whether flat diffuse triangles take the fast path or not, up
    // to rounding (the fast path interpolates the mesh's lattice coordinates across a
    // triangle; the general path maps each hit's world point to its chart). And the fast
    // path is taken: the diffuse box renders with almost no per-sample lookups, the glossy
    // one with fewer (none to about half, by the view: its glossy and mirror parts are
    // shaded generally).
    for (name, photons) in [
        ("scenes/cornell-measured.mgf", 100_000),
        ("scenes/cornell-glossy.mgf", 50_000),
    ] {
        let dir = common::temp_path(&format!("flat-{}", name.replace('/', "-")));
        solve(
            &scene(name),
            &SolveParams::default(),
            &dir,
            Budget::All { count: photons },
            vec![],
        )
        .unwrap();
        let sol = Solution::open(&dir).unwrap();
        let accel = SceneAccel::new(&sol.scene);
        for cam in &cornell_cameras()[..3] {
            for spp in [1, 4] {
                let params = RenderParams {
                    spp,
                    ..RenderParams::default()
                };
                let render = |sides| {
                    let field = Through {
                        sol: &sol,
                        sides,
                        lookups: AtomicUsize::new(0),
                    };
                    let img =
                        RenderContext::new(&sol.scene, &accel, &field, params.clone()).render(cam);
                    (img, field.lookups.into_inner())
                };
                let ((fast, fast_lookups), (general, general_lookups)) =
                    (render(true), render(false));
                let n = fast.pixels.len();
                let differ = fast
                    .pixels
                    .iter()
                    .zip(&general.pixels)
                    .filter(|(a, b)| {
                        (0..3).any(|c| (a[c] - b[c]).abs() > 1e-4 * a[c].abs().max(b[c].abs()))
                    })
                    .count();
                assert!(
                    differ * 1000 <= n,
                    "{name} spp {spp}: {differ} of {n} pixels differ"
                );
                assert!(
                    fast.pixels
                        .iter()
                        .flatten()
                        .all(|v| v.is_finite() && *v >= 0.0)
                );
                assert!(general_lookups >= n, "{name}: {general_lookups} lookups");
                if name.contains("measured") {
                    assert!(
                        fast_lookups * 100 < general_lookups,
                        "{name}: {fast_lookups} against {general_lookups} lookups"
                    );
                } else {
                    assert!(
                        fast_lookups * 4 < general_lookups * 3,
                        "{name}: {fast_lookups} against {general_lookups} lookups"
                    );
                }
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn one_sample_per_pixel_is_the_pixel_centre() {
    // At 1 sample per pixel the first pass samples each pixel's centre: without the second
    // pass (adaptive_factor 1) the image does not depend on the seed, and every pixel is
    // the radiance of the ray through its centre. At 4 samples the positions are random
    // and the seed shows.
    let scene = scene("scenes/cornell-measured.mgf");
    let accel = SceneAccel::new(&scene);
    let cam = &cornell_cameras()[0];
    let render = |spp, seed| {
        let params = RenderParams {
            spp,
            seed,
            adaptive_factor: 1,
            ..RenderParams::default()
        };
        RenderContext::new(&scene, &accel, &Varying, params.clone()).render(cam)
    };
    assert_eq!(render(1, 1).pixels, render(1, 2).pixels);
    assert_ne!(render(4, 1).pixels, render(4, 2).pixels);
    let img = render(1, 7);
    let ctx = RenderContext::new(&scene, &accel, &Varying, RenderParams::default());
    let mut rng = Rng::new(1, 0, 0);
    let w = cam.width() as usize;
    for (k, px) in img.pixels.iter().enumerate().step_by(37) {
        let (o, d) = cam.ray(DVec2::new((k % w) as f64 + 0.5, (k / w) as f64 + 0.5));
        let want = ctx.radiance(o, d, 0, &mut rng);
        for c in 0..3 {
            let (a, b) = (px[c] as f64, want[c]);
            assert!(
                (a - b).abs() <= 1e-4 * a.abs().max(b.abs()),
                "pixel {k}: {px:?} against {want}"
            );
        }
    }
}

/// The query among a pixel's candidates is the tile's query at every position of the
/// pixel (its corners just inside, its centre and random positions), on every Cornell
/// camera and on the LBL office; most pixels keep one candidate; pixels outside the image
/// have none.
#[test]
fn a_pixels_candidates_answer_as_its_tile_does() {
    let mut rng = Rng::new(12, 0, 0);
    let Some(office) = common::load_shared("scenes/rpk-office3/office.mgf") else {
        return;
    };
    let office_accel = SceneAccel::new(&office);
    let cornell = scene("scenes/cornell-measured.mgf");
    let cornell_accel = SceneAccel::new(&cornell);
    let mut cases: Vec<(&SceneAccel, PinholeCamera)> = cornell_cameras()
        .into_iter()
        .map(|c| (&cornell_accel, c))
        .collect();
    let (lo, hi) = office.bbox().unwrap();
    let mid = (lo + hi) * 0.5;
    cases.push((
        &office_accel,
        camera(
            mid + (hi - mid) * DVec3::new(0.7, 0.3, 0.6),
            mid,
            DVec3::Z,
            60.0,
            160,
            120,
        ),
    ));
    let mut candidates = Vec::new();
    let (mut pixels, mut single, mut positions) = (0usize, 0usize, 0usize);
    for (accel, cam) in &cases {
        let Some(bins) = EyeBins::new(accel, cam.ray_plane(), cam.width(), cam.height()) else {
            continue;
        };
        let (w, h) = (cam.width() as usize, cam.height() as usize);
        assert!(!bins.pixel_candidates(w, 0, &mut candidates));
        assert!(!bins.pixel_candidates(0, h, &mut candidates));
        for y in 0..h {
            for x in 0..w {
                if !bins.pixel_candidates(x, y, &mut candidates) {
                    continue;
                }
                pixels += 1;
                let (xf, yf) = (x as f64, y as f64);
                let e = 1e-9;
                let mut ps = vec![
                    DVec2::new(xf, yf),
                    DVec2::new(xf + 1.0 - e, yf),
                    DVec2::new(xf, yf + 1.0 - e),
                    DVec2::new(xf + 1.0 - e, yf + 1.0 - e),
                    DVec2::new(xf + 0.5, yf + 0.5),
                ];
                for _ in 0..4 {
                    ps.push(DVec2::new(xf + rng.next_f64(), yf + rng.next_f64()));
                }
                for p in ps {
                    assert_eq!(
                        bins.query_weights_among(&candidates, p),
                        bins.query_weights(p),
                        "pixel ({x}, {y}) at {p}"
                    );
                    positions += 1;
                }
                if candidates.len() == 1 {
                    single += 1;
                }
            }
        }
    }
    assert!(pixels > 50_000 && positions > 400_000, "{pixels} pixels");
    // Most pixels lie inside one triangle and away from the others of their tile.
    assert!(
        single > pixels / 2,
        "{single} of {pixels} pixels with one candidate"
    );
}
