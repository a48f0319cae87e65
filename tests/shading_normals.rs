//! Shading normals (MGF `n` on polygon vertices, JSON `normals`): interpolated for shading
//! in the path tracer and the renderer, and carried by the photon tracer with the adjoint
//! correction (Veach 1997, section 5.3). A faceted sphere with its true vertex normals is
//! measured against closed forms of the smooth sphere (a spot light; a furnace), on both
//! the radiance side (the path tracer) and the photon side (a stored solution); normals
//! that point through the face leak no light; a scene without normals takes none of the
//! new paths.

mod common;

use glam::{DVec2, DVec3};
use photonstore::pipeline::params::TraceParams;
use photonstore::pipeline::render::{Image, PinholeCamera, RenderContext, RenderParams};
use photonstore::pipeline::trace::transport::{
    SHADING_FACTOR_MAX, TraceContext, TraceStats, trace_photon,
};
use photonstore::pipeline::trace::{Budget, hit};
use photonstore::reference::{ReferenceParams, render_reference};
use photonstore::scene::accel::SceneAccel;
use photonstore::scene::{Camera, Light, LightKind, Material, Polygon, Scene, Shape, Surface};
use photonstore::service::solution::Solution;
use photonstore::service::solve::{SolveParams, solve};
use std::f64::consts::PI;

/// The unit icosphere: the icosahedron's faces split `subdivisions` times into four, the
/// vertices pushed onto the sphere; counter-clockwise seen from outside. 20 * 4^s faces.
fn icosphere(subdivisions: u32) -> Vec<[DVec3; 3]> {
    let g = (1.0 + 5f64.sqrt()) / 2.0;
    let v: Vec<DVec3> = [
        (-1.0, g, 0.0),
        (1.0, g, 0.0),
        (-1.0, -g, 0.0),
        (1.0, -g, 0.0),
        (0.0, -1.0, g),
        (0.0, 1.0, g),
        (0.0, -1.0, -g),
        (0.0, 1.0, -g),
        (g, 0.0, -1.0),
        (g, 0.0, 1.0),
        (-g, 0.0, -1.0),
        (-g, 0.0, 1.0),
    ]
    .iter()
    .map(|&(x, y, z)| DVec3::new(x, y, z).normalize())
    .collect();
    let f = [
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    let mut tris: Vec<[DVec3; 3]> = f.iter().map(|t| t.map(|i| v[i])).collect();
    for _ in 0..subdivisions {
        tris = tris
            .iter()
            .flat_map(|&[a, b, c]| {
                let (ab, bc, ca) = (
                    (a + b).normalize(),
                    (b + c).normalize(),
                    (c + a).normalize(),
                );
                [[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]
            })
            .collect();
    }
    for t in &tris {
        let outward = (t[1] - t[0]).cross(t[2] - t[0]).dot(t[0] + t[1] + t[2]) > 0.0;
        assert!(
            outward,
            "icosphere faces wind counter-clockwise from outside"
        );
    }
    tris
}

/// The icosphere as one polygon per face, with the sphere's normals (its vertices) when
/// `normals`.
fn faceted_sphere(subdivisions: u32, normals: bool) -> Vec<Shape> {
    icosphere(subdivisions)
        .into_iter()
        .map(|[a, b, c]| {
            Shape::Polygon(Polygon {
                vertices: vec![a, b, c],
                holes: Vec::new(),
                // On a unit sphere at the origin the normal is the position.
                normals: normals.then(|| vec![a, b, c]),
            })
        })
        .collect()
}

fn smooth_sphere() -> Vec<Shape> {
    vec![Shape::Sphere {
        center: DVec3::ZERO,
        radius: 1.0,
        inward: false,
    }]
}

const ALBEDO: f64 = 0.7;

fn grey(name: &str, rd: f64) -> Material {
    Material {
        name: name.into(),
        rd: DVec3::splat(rd),
        ..Material::default()
    }
}

fn surfaces(shapes: Vec<Shape>, material: u32, tag: &str) -> Vec<Surface> {
    shapes
        .into_iter()
        .enumerate()
        .map(|(i, shape)| Surface {
            name: format!("{tag}{i}"),
            material,
            shape,
        })
        .collect()
}

/// The spot light of the sphere scenes: its cone (9 degrees) just holds the unit sphere
/// (8.1 degrees seen from the light), so nearly every photon lands on it, and the
/// intensity is the same throughout (exponent 0).
const SPOT_AT: DVec3 = DVec3::new(3.0, 4.0, 5.0);
const SPOT_INTENSITY: f64 = 40.0;

fn spot_scene(shapes: Vec<Shape>) -> Scene {
    let light = Light {
        name: "spot".into(),
        kind: LightKind::Spot {
            position: SPOT_AT,
            direction: -SPOT_AT.normalize(),
            intensity: DVec3::splat(SPOT_INTENSITY),
            cutoff_deg: 9.0,
            exponent: 0.0,
        },
    };
    Scene::new(
        vec![grey("white", ALBEDO)],
        surfaces(shapes, 0, "s"),
        vec![light],
        Vec::new(),
    )
    .unwrap()
}

fn sphere_camera(eye: DVec3, fov_deg: f64, size: u32) -> Camera {
    Camera {
        eye,
        look: DVec3::ZERO,
        up: DVec3::Y,
        fov_deg,
        width: size,
        height: size,
    }
}

/// Where the ray `o + t d` meets the unit sphere first (`None`: it misses).
fn unit_sphere_hit(o: DVec3, d: DVec3) -> Option<DVec3> {
    let b = o.dot(d);
    let disc = b * b - (o.length_squared() - 1.0);
    // Guard: the square root only of a positive discriminant.
    (disc > 0.0).then(|| o + d * (-b - disc.sqrt()))
}

/// Per pixel whose centre and four corners all see the smooth unit sphere: its index and
/// the sphere's point under its centre (pixels on the silhouette are left out: there the
/// faceted outline differs from the sphere's).
fn interior_pixels(camera: &Camera) -> Vec<(usize, DVec3)> {
    let cam = PinholeCamera::new(camera).unwrap();
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut out = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let at = |dx: f64, dy: f64| {
                let (o, d) = cam.ray(DVec2::new(x as f64 + dx, y as f64 + dy));
                unit_sphere_hit(o, d)
            };
            // Two pixels of margin: the facets stand inside the sphere by up to 1.5%.
            let m = 2.0;
            let corners = [(-m, -m), (1.0 + m, -m), (-m, 1.0 + m), (1.0 + m, 1.0 + m)];
            if corners.iter().all(|&(dx, dy)| at(dx, dy).is_some())
                && let Some(p) = at(0.5, 0.5)
            {
                out.push((y * w + x, p));
            }
        }
    }
    out
}

/// Closed form of the smooth sphere under the spot light: `rd / pi * I cos / r^2`.
fn spot_radiance(p: DVec3) -> f64 {
    let v = SPOT_AT - p;
    let r2 = v.length_squared();
    ALBEDO / PI * SPOT_INTENSITY * (p.dot(v) / r2.sqrt()).max(0.0) / r2
}

fn luminance(px: [f32; 3]) -> f64 {
    px.iter().map(|&c| c as f64).sum::<f64>() / 3.0
}

/// (relative RMS error, mean ratio) of `img` against `truth` over `pixels`, the RMS
/// relative to the mean of the truth. Pixels the truth calls dark (the terminator and
/// beyond) count as zero.
fn against(img: &Image, pixels: &[(usize, DVec3)], truth: impl Fn(DVec3) -> f64) -> (f64, f64) {
    let (mut se, mut sum_t, mut sum_i) = (0.0, 0.0, 0.0);
    for &(k, p) in pixels {
        let (t, v) = (truth(p), luminance(img.pixels[k]));
        se += (v - t) * (v - t);
        sum_t += t;
        sum_i += v;
    }
    let n = pixels.len() as f64;
    ((se / n).sqrt() / (sum_t / n), sum_i / sum_t)
}

fn reference(scene: &Scene, camera: &Camera, spp: u32) -> Image {
    let params = ReferenceParams {
        spp,
        seed: 3,
        ..Default::default()
    };
    render_reference(scene, camera, params).unwrap().0
}

/// Solves `scene` with `photons` and renders `camera` from the stored solution.
fn stored(scene: &Scene, camera: &Camera, photons: u64, tag: &str) -> Image {
    let dir = common::TempDir::new(tag);
    solve(
        scene,
        &SolveParams::default(),
        dir.path(),
        Budget::All { count: photons },
        Vec::new(),
    )
    .unwrap();
    let sol = Solution::open(dir.path()).unwrap();
    let accel = SceneAccel::new(&sol.scene);
    let params = RenderParams {
        spp: 4,
        ..RenderParams::default()
    };
    RenderContext::new(&sol.scene, &accel, &sol, params)
        .render(&PinholeCamera::new(camera).unwrap())
}

/// The furnaces' enclosure: radiance 1, reflecting nothing.
fn glow() -> Material {
    Material {
        name: "glow".into(),
        emission: DVec3::ONE,
        ..Material::default()
    }
}

/// The red flux the first `photons` photons of light 0 deposit, over all records.
fn deposited(scene: &Scene, photons: u64) -> f64 {
    let accel = SceneAccel::new(scene);
    let ctx = TraceContext::new(scene, &accel, TraceParams::default());
    let (mut out, mut stats) = (Vec::new(), TraceStats::default());
    for k in 0..photons {
        trace_photon(&ctx, 0, k, &mut out, &mut stats);
    }
    out.iter()
        .map(|(_, r)| hit::decode_rho([r[10], r[11], r[12], r[13], r[14], r[15]]).x)
        .sum()
}

/// The radiance side: the path tracer on 320 facets with their true normals gives the
/// smooth sphere's closed form, as the sphere primitive does, and far closer than the same
/// facets shaded flat.
#[test]
fn path_tracer_shades_true_vertex_normals_as_the_smooth_sphere() {
    let camera = sphere_camera(DVec3::new(1.0, 2.0, 4.0), 32.0, 64);
    let pixels = interior_pixels(&camera);
    assert!(pixels.len() > 1000, "{}", pixels.len());
    let score = |shapes| {
        against(
            &reference(&spot_scene(shapes), &camera, 16),
            &pixels,
            spot_radiance,
        )
    };
    let primitive = score(smooth_sphere());
    let with = score(faceted_sphere(2, true));
    let flat = score(faceted_sphere(2, false));
    eprintln!(
        "path tracer against the closed form (rel RMSE, mean ratio): primitive {primitive:.4?}, \
         facets with normals {with:.4?}, flat facets {flat:.4?}"
    );
    // The facets stand up to 1.5% inside the sphere, so their image is about 1% darker
    // than the sphere's, shaded smooth or flat.
    assert!(
        primitive.0 < 0.03 && (primitive.1 - 1.0).abs() < 0.01,
        "{primitive:?}"
    );
    assert!(with.0 < 0.03 && (with.1 - 1.0).abs() < 0.02, "{with:?}");
    assert!(with.0 < 0.5 * flat.0, "{with:?} vs flat {flat:?}");
}

/// The photon side: a stored solution of the same facets with their normals renders the
/// closed form (the arrival factor |a.ns| / |a.ng| at deposit), and closer to it than the
/// flat facets' solution does.
#[test]
fn stored_solution_shades_true_vertex_normals_as_the_smooth_sphere() {
    let camera = sphere_camera(DVec3::new(1.0, 2.0, 4.0), 32.0, 64);
    let pixels = interior_pixels(&camera);
    let score = |normals: bool, tag: &str| {
        let img = stored(
            &spot_scene(faceted_sphere(2, normals)),
            &camera,
            600_000,
            tag,
        );
        against(&img, &pixels, spot_radiance)
    };
    let with = score(true, "normals-spot-with");
    let flat = score(false, "normals-spot-flat");
    // The radiance side on the same facets: the two sides of the adjoint agree.
    let traced = against(
        &reference(&spot_scene(faceted_sphere(2, true)), &camera, 16),
        &pixels,
        spot_radiance,
    );
    eprintln!(
        "stored solution against the closed form (rel RMSE, mean ratio): facets with \
         normals {with:.4?}, flat facets {flat:.4?}; the path tracer on the facets with \
         normals {traced:.4?}"
    );
    assert!(with.0 < 0.04 && (with.1 - 1.0).abs() < 0.03, "{with:?}");
    assert!(with.0 < 0.6 * flat.0, "{with:?} vs flat {flat:?}");
    assert!(
        (with.1 / traced.1 - 1.0).abs() < 0.01,
        "{with:?} vs path tracer {traced:?}"
    );
}

/// The furnace: the faceted sphere (albedo 0.7) inside an emitting sphere of radiance 1
/// that reflects nothing. The exact answer is 0.7 everywhere on the smooth sphere; with
/// shading normals the irradiance about `ns` over the face's hemisphere is
/// pi (1 + cos theta) / 2 with theta the normals' tilt from the face (under 10 degrees
/// here), so at most 0.8% is lost and nothing may be created: the path tracer's image, and
/// the photons' deposits (the same photons with and without the normals: the arrival
/// factor alone), say so; the stored solution's image agrees within its noise.
#[test]
fn faceted_sphere_in_a_furnace_neither_creates_nor_loses_energy() {
    let furnace = |normals: bool| {
        let mut all = surfaces(faceted_sphere(2, normals), 0, "s");
        all.push(Surface {
            name: "enclosure".into(),
            material: 1,
            shape: Shape::Sphere {
                center: DVec3::ZERO,
                radius: 1.6,
                inward: true,
            },
        });
        Scene::new(
            vec![grey("white", ALBEDO), glow()],
            all,
            Vec::new(),
            Vec::new(),
        )
        .unwrap()
    };
    let scene = furnace(true);
    let camera = sphere_camera(DVec3::new(0.3, 0.4, 1.4), 50.0, 48);
    let pixels = interior_pixels(&camera);
    assert!(pixels.len() > 1000, "{}", pixels.len());
    let truth = |_: DVec3| ALBEDO;
    let traced = against(&reference(&scene, &camera, 16), &pixels, truth);
    let photons = against(
        &stored(&scene, &camera, 400_000, "normals-furnace"),
        &pixels,
        truth,
    );
    // The deposits of the same photons, with the normals against without (every deposit is
    // a first hit: the sphere is convex and the enclosure black).
    let flux = deposited(&scene, 200_000) / deposited(&furnace(false), 200_000);
    eprintln!(
        "furnace, against 0.7 (rel RMSE, mean ratio): path tracer {traced:.4?}, stored \
         solution {photons:.4?}; deposited flux with normals / without {flux:.5}"
    );
    assert!(
        traced.1 < 1.003 && traced.1 > 0.99,
        "path tracer: mean ratio {}",
        traced.1
    );
    assert!(flux < 1.0 && flux > 0.99, "deposits: {flux}");
    // 80 facets in view, each its own density estimate: noise of a few percent in the mean.
    assert!(
        (photons.1 - 1.0).abs() < 0.04,
        "stored: mean ratio {}",
        photons.1
    );
    assert!(traced.0 < 0.07, "path tracer: rel RMSE {}", traced.0);
}

/// The arrival factor against its integral: a one-sided square plate in a furnace (an
/// emitting sphere close around it) with every normal tilted by 60 degrees takes, in
/// deposited flux, (1 + cos 60) / 2 = 0.75 of what the plain plate takes from the same
/// photons (the irradiance about the tilted normal over the face's hemisphere), less the
/// clamp's loss: the expectation of min(cos_s / cos_g, 32) over cosine-distributed
/// arrivals, by quadrature, is 0.744.
#[test]
fn tilted_normals_in_a_furnace_deposit_the_sky_factor() {
    let one_sided = Material {
        two_sided: false,
        ..grey("plate", 0.5)
    };
    let tilt = 60f64.to_radians();
    let furnace = |normals: bool| {
        let n = DVec3::new(tilt.sin(), 0.0, tilt.cos());
        let plate = Shape::Polygon(Polygon {
            vertices: vec![
                DVec3::new(-0.5, -0.5, 0.0),
                DVec3::new(0.5, -0.5, 0.0),
                DVec3::new(0.5, 0.5, 0.0),
                DVec3::new(-0.5, 0.5, 0.0),
            ],
            holes: Vec::new(),
            normals: normals.then(|| vec![n; 4]),
        });
        let enclosure = Shape::Sphere {
            center: DVec3::ZERO,
            radius: 0.75,
            inward: true,
        };
        let all = vec![
            Surface {
                name: "plate".into(),
                material: 0,
                shape: plate,
            },
            Surface {
                name: "enclosure".into(),
                material: 1,
                shape: enclosure,
            },
        ];
        Scene::new(vec![one_sided.clone(), glow()], all, Vec::new(), Vec::new()).unwrap()
    };
    // Every deposit is a first hit: the plate is flat and the enclosure black.
    let ratio = deposited(&furnace(true), 1_000_000) / deposited(&furnace(false), 1_000_000);
    // E[min(cos_s / cos_g, M) if cos_s > 0] for cosine-distributed arrivals (midpoint rule
    // over the cosine warp's square).
    let k = 1000;
    let mut expected = 0.0;
    for i in 0..k {
        for j in 0..k {
            let (u1, u2) = ((i as f64 + 0.5) / k as f64, (j as f64 + 0.5) / k as f64);
            let (r, phi) = (u1.sqrt(), 2.0 * PI * u2);
            let (x, z) = (r * phi.cos(), (1.0 - u1).sqrt());
            let cos_s = x * tilt.sin() + z * tilt.cos();
            if cos_s > 0.0 {
                expected += (cos_s / z).min(SHADING_FACTOR_MAX);
            }
        }
    }
    expected /= (k * k) as f64;
    let sky = (1.0 + tilt.cos()) / 2.0;
    eprintln!(
        "plate with normals tilted 60 degrees: deposited flux ratio {ratio:.4}; expected \
         {expected:.4} (sky factor {sky}, less the clamp)"
    );
    assert!(expected < sky && expected > 0.98 * sky, "{expected}");
    assert!(
        (ratio / expected - 1.0).abs() < 0.015,
        "{ratio} against {expected}"
    );
}

/// Normals that point through the face (all of them behind: a file giving them for the
/// back; some behind, some along the face) leak no light: a floor under the lit one, that
/// no light reaches, stays black in the path tracer and in the stored solution, and the
/// lit floor with its normals given for the back shades as the plain one.
#[test]
fn normals_through_the_face_leak_no_light() {
    let quad = |y: f64, half: f64, normals: Option<Vec<DVec3>>| {
        Shape::Polygon(Polygon {
            vertices: vec![
                DVec3::new(-half, y, half),
                DVec3::new(half, y, half),
                DVec3::new(half, y, -half),
                DVec3::new(-half, y, -half),
            ],
            holes: Vec::new(),
            normals,
        })
    };
    let odd = vec![
        DVec3::new(0.0, -1.0, 0.0),
        DVec3::new(1.0, 0.0, 0.0),
        DVec3::new(0.3, 1.0, 0.0).normalize(),
        DVec3::new(-1.0, -0.2, 0.0).normalize(),
    ];
    let light = || Light {
        name: "bulb".into(),
        kind: LightKind::Point {
            position: DVec3::new(0.0, 1.0, 0.0),
            intensity: DVec3::splat(5.0),
        },
    };
    let scene = |top: Option<Vec<DVec3>>| {
        let shapes = vec![quad(0.0, 2.0, top), quad(-0.5, 1.0, None)];
        Scene::new(
            vec![grey("white", 0.8)],
            surfaces(shapes, 0, "q"),
            vec![light()],
            Vec::new(),
        )
        .unwrap()
    };
    // Below the lit floor, looking down at the hidden one.
    let below = Camera {
        eye: DVec3::new(0.0, -0.1, 0.0),
        look: DVec3::new(0.0, -0.5, 0.0),
        up: DVec3::Z,
        fov_deg: 60.0,
        width: 24,
        height: 24,
    };
    let odd_scene = scene(Some(odd));
    let dark = |img: &Image| img.pixels.iter().map(|&p| luminance(p)).fold(0.0, f64::max);
    let traced = dark(&reference(&odd_scene, &below, 16));
    let photons = dark(&stored(&odd_scene, &below, 100_000, "normals-leak"));
    eprintln!("hidden floor, brightest pixel: path tracer {traced}, stored {photons}");
    assert_eq!(traced, 0.0);
    assert_eq!(photons, 0.0);
    // Normals given for the back are turned to the front: the floor shades as plain.
    let above = Camera {
        eye: DVec3::new(0.0, 0.8, 1.5),
        look: DVec3::ZERO,
        up: DVec3::Y,
        fov_deg: 50.0,
        width: 32,
        height: 32,
    };
    let down = vec![DVec3::NEG_Y; 4];
    let plain = reference(&scene(None), &above, 16);
    let flipped = reference(&scene(Some(down)), &above, 16);
    assert_eq!(plain.pixels, flipped.pixels, "normals given for the back");
}

/// The project's Cornell box with its floor's shading normals tilted by 27 degrees toward
/// the red wall: the path tracer's floor changes, and the stored solution (photons with the
/// adjoint correction, scattered on by a non-convex scene) follows it.
#[test]
fn tilted_floor_normals_in_the_stored_solution_match_the_path_tracer() {
    let plain = common::load("scenes/cornell-measured.mgf");
    let mut all = plain.surfaces.clone();
    let floor = all.iter().position(|s| s.name.contains("floor")).unwrap();
    let Shape::Polygon(p) = &mut all[floor].shape else {
        panic!("the floor is a polygon")
    };
    let tilted = DVec3::new(0.5, 1.0, 0.0).normalize();
    p.normals = Some(vec![tilted; p.vertices.len()]);
    let scene = Scene::new(
        plain.materials.clone(),
        all,
        plain.explicit_lights().cloned().collect(),
        Vec::new(),
    )
    .unwrap();
    let camera = common::cornell_camera(64, 64);
    let (r_tilted, r_plain) = (
        reference(&scene, &camera, 64),
        reference(&plain, &camera, 64),
    );
    let ours = stored(&scene, &camera, 400_000, "normals-tilted");
    let mean = |img: &Image, rows: std::ops::Range<usize>| {
        let w = img.width as usize;
        let px = &img.pixels[rows.start * w..rows.end * w];
        px.iter().map(|&p| luminance(p)).sum::<f64>() / px.len() as f64
    };
    // The floor fills the bottom rows of this view.
    let rows = 52..64;
    let (t, p, o) = (
        mean(&r_tilted, rows.clone()),
        mean(&r_plain, rows.clone()),
        mean(&ours, rows),
    );
    let (mo, mt) = (mean(&ours, 0..64), mean(&r_tilted, 0..64));
    eprintln!(
        "floor rows: path tracer tilted {t:.5}, plain {p:.5}, stored tilted {o:.5}; image \
         means stored {mo:.5}, path tracer {mt:.5}"
    );
    assert!(
        (t / p - 1.0).abs() > 0.08,
        "the tilt should matter: {t} vs {p}"
    );
    assert!(
        (o / t - 1.0).abs() < 0.03,
        "stored {o} against the path tracer's {t}"
    );
    assert!((mo / mt - 1.0).abs() < 0.03, "image means {mo} vs {mt}");
}

/// A scene without vertex normals takes none of the new paths: the ray caster knows of no
/// shading normals and every hit shades with its face's own normal, bit for bit (so the
/// renderer, the path tracer and the photon tracer compute exactly what they did without
/// shading normals).
#[test]
fn a_scene_without_normals_shades_with_its_face_normals_bit_for_bit() {
    let scene = common::load("scenes/cornell-measured.mgf");
    let accel = SceneAccel::new(&scene);
    assert!(!accel.has_shading_normals());
    assert!((0..scene.surfaces.len()).all(|s| !accel.surface_has_shading_normals(s)));
    let cam = PinholeCamera::new(&common::cornell_camera(32, 32)).unwrap();
    let mut hits = 0;
    for y in 0..32 {
        for x in 0..32 {
            let (o, d) = cam.ray(DVec2::new(x as f64 + 0.5, y as f64 + 0.5));
            if let Some(h) = accel.closest_hit(&scene, o, d, 0.0, f64::INFINITY) {
                assert_eq!(h.shading_normal.to_array(), h.normal.to_array());
                hits += 1;
            }
        }
    }
    assert!(hits > 900, "{hits}");
}
