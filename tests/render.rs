//! Rendering against closed forms, with analytic irradiance fields in place of a stored
//! solution: the furnace, a mirror in front of a lit wall, a glass slab at normal incidence.

use glam::{DVec2, DVec3};
use photonstore::pipeline::render::{IrradianceField, PinholeCamera, RenderContext, RenderParams};
use photonstore::scene::accel::SceneAccel;
use photonstore::scene::{Camera, Material, Polygon, Scene, Shape, Surface};

/// Irradiance per surface, the same on both sides.
struct Constant(Vec<DVec3>);
impl IrradianceField for Constant {
    fn irradiance(&self, surface: u32, _front: bool, _uv: DVec2, _p: DVec3) -> DVec3 {
        self.0[surface as usize]
    }
}

fn quad(name: &str, material: u32, c: DVec3, a: DVec3, b: DVec3) -> Surface {
    // Counter-clockwise seen from a x b.
    Surface {
        name: name.into(),
        material,
        shape: Shape::Polygon(Polygon {
            vertices: vec![c - a - b, c + a - b, c + a + b, c - a + b],
            holes: vec![],
            normals: None,
        }),
    }
}

fn mat(name: &str) -> Material {
    Material {
        name: name.into(),
        ..Material::default()
    }
}

fn camera(eye: DVec3, look: DVec3, size: u32, fov: f64) -> PinholeCamera {
    PinholeCamera::new(&Camera {
        eye,
        look,
        up: DVec3::Y,
        fov_deg: fov,
        width: size,
        height: size,
    })
    .unwrap()
}

#[test]
fn furnace_renders_the_closed_form_radiance() {
    let loaded = photonstore::scene::load_path(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/furnace.json"),
    )
    .unwrap();
    let scene = loaded.scene;
    let accel = SceneAccel::new(&scene);
    // Inside the furnace L = L_e / (1 - rd) = 2 everywhere, so E = pi * 2.
    let field = Constant(vec![
        DVec3::splat(2.0 * std::f64::consts::PI);
        scene.surfaces.len()
    ]);
    let ctx = RenderContext::new(&scene, &accel, &field, RenderParams::default());
    let cam = PinholeCamera::new(&scene.cameras[0].camera).unwrap();
    let img = ctx.render(&cam);
    for p in &img.pixels {
        for c in p {
            assert!((c - 2.0).abs() < 1e-5, "{p:?}");
        }
    }
}

#[test]
fn mirror_shows_its_reflectance_times_the_wall() {
    // A diffuse wall at z = 0 facing -z with E = pi (radiance 0.5 * pi / pi = 0.5), and a
    // mirror at z = -2 facing +z; the camera looks through a gap at the mirror... simpler:
    // the camera at z = -1 looks toward -z at the mirror, which reflects the wall behind it.
    let mut wall = mat("wall");
    wall.rd = DVec3::splat(0.5);
    let mut mirror = mat("mirror");
    mirror.rs = DVec3::splat(0.9);
    let surfaces = vec![
        quad(
            "wall",
            0,
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::X * 10.0,
            DVec3::NEG_Y * 10.0,
        ),
        quad(
            "mirror",
            1,
            DVec3::new(0.0, 0.0, -2.0),
            DVec3::X * 10.0,
            DVec3::Y * 10.0,
        ),
    ];
    let scene = Scene::new(vec![wall, mirror], surfaces, vec![], vec![]).unwrap();
    assert!((scene.surfaces[0].shape.frame().z - DVec3::NEG_Z).length() < 1e-12);
    let accel = SceneAccel::new(&scene);
    let field = Constant(vec![DVec3::splat(std::f64::consts::PI), DVec3::ZERO]);
    let ctx = RenderContext::new(&scene, &accel, &field, RenderParams::default());
    // Looking at the wall directly: 0.5. Looking at the mirror: 0.9 * 0.5.
    let direct = ctx.render(&camera(DVec3::new(0.0, 0.0, -1.0), DVec3::ZERO, 8, 20.0));
    let mirrored = ctx.render(&camera(
        DVec3::new(0.0, 0.0, -1.0),
        DVec3::new(0.0, 0.0, -2.0),
        8,
        20.0,
    ));
    for (a, b) in direct.pixels.iter().zip(&mirrored.pixels) {
        assert!((a[0] - 0.5).abs() < 1e-6, "{a:?}");
        assert!((b[0] - 0.45).abs() < 1e-6, "{b:?}");
    }
}

#[test]
fn glass_slab_transmits_one_minus_r_over_one_plus_r() {
    // An emitting wall (radiance 1) behind a closed glass slab (ir 1.5, one-sided solid
    // dielectric): at normal incidence the slab shows 1 * (1 - R) / (1 + R), R = 0.04.
    let mut lamp = mat("lamp");
    lamp.emission = DVec3::ONE;
    lamp.two_sided = false;
    let mut glass = mat("glass");
    glass.ts = DVec3::ONE;
    glass.ior = 1.5;
    glass.two_sided = false;
    let (x, y, z) = (DVec3::X, DVec3::Y, DVec3::Z);
    let c = DVec3::new(0.0, 0.0, 1.0);
    let t = 0.1;
    let s = 3.0;
    let surfaces = vec![
        // The lamp at z = 5 facing -z.
        quad("lamp", 0, DVec3::new(0.0, 0.0, 5.0), x * 50.0, -y * 50.0),
        // The slab: six faces with outward normals.
        quad("front", 1, c - z * t, x * s, -y * s),
        quad("back", 1, c + z * t, x * s, y * s),
        quad("left", 1, c - x * s, z * t, y * s),
        quad("right", 1, c + x * s, z * t, -y * s),
        quad("bottom", 1, c - y * s, x * s, z * t),
        quad("top", 1, c + y * s, x * s, -z * t),
    ];
    let scene = Scene::new(vec![lamp, glass], surfaces, vec![], vec![]).unwrap();
    // Check the outward normals we rely on.
    for (i, want) in [(1, -z), (2, z), (3, -x), (4, x), (5, -y), (6, y)] {
        let n = scene.surfaces[i].shape.frame().z;
        assert!((n - want).length() < 1e-12, "surface {i}: {n}");
    }
    let accel = SceneAccel::new(&scene);
    let field = Constant(vec![DVec3::ZERO; 7]);
    let ctx = RenderContext::new(&scene, &accel, &field, RenderParams::default());
    let img = ctx.render(&camera(
        DVec3::new(0.0, 0.0, -1.0),
        DVec3::new(0.0, 0.0, 1.0),
        4,
        1.0,
    ));
    let r: f64 = 0.04;
    let want = (1.0 - r) / (1.0 + r);
    for p in &img.pixels {
        let rel = (p[0] as f64 - want).abs() / want;
        assert!(rel < 0.01, "{p:?} vs {want}");
    }
}

#[test]
fn one_sided_surfaces_are_invisible_from_behind_and_pixels_are_deterministic() {
    let mut lamp = mat("lamp");
    lamp.emission = DVec3::splat(3.0);
    lamp.two_sided = false;
    // Faces -z (toward a camera at z = -1)... then seen from z = +1 it is invisible.
    let surfaces = vec![quad("lamp", 0, DVec3::ZERO, DVec3::X, DVec3::NEG_Y)];
    let scene = Scene::new(vec![lamp], surfaces, vec![], vec![]).unwrap();
    let accel = SceneAccel::new(&scene);
    let field = Constant(vec![DVec3::ZERO]);
    let params = RenderParams {
        spp: 9,
        ..RenderParams::default()
    };
    let ctx = RenderContext::new(&scene, &accel, &field, params);
    let front = ctx.render(&camera(DVec3::new(0.0, 0.0, -1.0), DVec3::ZERO, 4, 10.0));
    let back = ctx.render(&camera(DVec3::new(0.0, 0.0, 1.0), DVec3::ZERO, 4, 10.0));
    assert!(front.pixels.iter().all(|p| (p[0] - 3.0).abs() < 1e-6));
    assert!(back.pixels.iter().all(|p| p[0] == 0.0));
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let again =
        one.install(|| ctx.render(&camera(DVec3::new(0.3, 0.1, -1.0), DVec3::ZERO, 16, 90.0)));
    let two = ctx.render(&camera(DVec3::new(0.3, 0.1, -1.0), DVec3::ZERO, 16, 90.0));
    assert_eq!(again, two);
}
