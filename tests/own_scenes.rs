//! The project's own scenes in scenes/: they load, and they are what their README says.

use std::path::Path;

use glam::DVec3;
use photonstore::scene::colour::rgb_luminance;
use photonstore::scene::{Loaded, MaterialClass};

fn load(rel: &str) -> Loaded {
    photonstore::scene::load_path(&Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)).unwrap()
}

#[test]
fn measured_cornell_box_has_its_walls_blocks_and_light() {
    let l = load("scenes/cornell-measured.mgf");
    let s = &l.scene;
    assert!(l.warnings.is_empty(), "{:?}", l.warnings);
    // Floor, light, ceiling, back, two side walls, and five faces per block.
    assert_eq!(s.surfaces.len(), 16);
    assert_eq!(s.lights.len(), 1);
    let light = &s.surfaces[match s.lights[0].kind {
        photonstore::scene::LightKind::Area { surface } => surface as usize,
        _ => unreachable!("MGF lights are area lights"),
    }];
    // 130 mm x 105 mm, facing down, 0.5 mm below the ceiling.
    assert!((light.shape.area() - 13_650.0).abs() < 1e-6);
    assert!((light.shape.frame().z - DVec3::NEG_Y).length() < 1e-12);
    // The spectra's photometric reflectances survive the conversion to RGB.
    let white = s.materials.iter().find(|m| m.name == "white").unwrap();
    assert!(
        (rgb_luminance(white.rd) - 0.737955).abs() < 5e-3,
        "{}",
        white.rd
    );
    let red = s.materials.iter().find(|m| m.name == "red").unwrap();
    assert!(red.rd.x > 3.0 * red.rd.z, "red is red: {}", red.rd);
    let green = s.materials.iter().find(|m| m.name == "green").unwrap();
    assert!(
        green.rd.y > green.rd.x && green.rd.y > green.rd.z,
        "{}",
        green.rd
    );
    // The measured data's walls face into the box (its README computed it).
    let centre = DVec3::new(278.0, 274.4, 279.6);
    for name in ["floor", "ceiling", "back_wall", "green_wall", "red_wall"] {
        let w = s.surfaces.iter().find(|x| x.name == name).unwrap();
        let f = w.shape.frame();
        assert!(f.z.dot(centre - f.origin) > 0.0, "{name} faces out");
    }
}

#[test]
fn furnace_faces_point_inward_and_glossy_plane_has_two_lamps() {
    let f = load("scenes/furnace.json").scene;
    assert_eq!(f.surfaces.len(), 6);
    let centre = DVec3::splat(0.5);
    for s in &f.surfaces {
        let fr = s.shape.frame();
        assert!(fr.z.dot(centre - fr.origin) > 0.0, "{} faces out", s.name);
    }
    assert!((f.total_area() - 6.0).abs() < 1e-12);
    let g = load("scenes/glossy-plane.json").scene;
    assert_eq!(g.lights.len(), 2);
    assert_eq!(g.materials[0].class(), MaterialClass::Glossy);
    assert_eq!(g.cameras.len(), 1);
}
