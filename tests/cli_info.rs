//! `photonstore info` on every real scene: it succeeds, prints the documented keys, and its
//! counts agree with the library and with the JSON round trip.

mod common;

use std::path::Path;
use std::process::Command;

use serde_json::Value;

const SCENES: &[&str] = &[
    "mgflib-examp1/examp1.mgf",
    "radiance-blinds20c/blinds20c.mgf",
    "radiance-testspecmat/testspecmat.mgf",
    "radiance-sawtooth/sawtooth.mgf",
    "rpk-office3/office.mgf",
    "rpk-office2/office2.mgf",
    "rpk-office1-graz/graz.mgf",
    "rpk-classroom/classroom.mgf",
    "rpk-soda/soda.mgf",
    "rpk-cube/cube.mgf",
    "rpk-corridor/corridor.mgf",
    "rpk-floor-gloss/floor_gloss.mgf",
    "rpk-hospital/hospital/hosp.mgf",
    "rpk-hospital/hospital/main.mgf",
    "lightsprint-scene8/scene8.mgf",
    "cornell-box/cornell.mgf",
];

fn info(path: &Path) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_photonstore"))
        .arg("info")
        .arg(path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn info_succeeds_on_every_shared_scene_and_matches_the_library() {
    let Some(root) = common::shared("scenes") else {
        return;
    };
    for rel in SCENES {
        let path = root.join(rel);
        let v = info(&path);
        for key in [
            "surfaces",
            "surfaces_by_kind",
            "triangles",
            "materials_by_class",
            "lights",
            "total_area",
            "bbox",
            "warnings",
        ] {
            assert!(v.get(key).is_some(), "{rel}: key {key} missing");
        }
        let loaded = photonstore::scene::load_path(&path).unwrap();
        let scene = &loaded.scene;
        assert_eq!(v["surfaces"], scene.surfaces.len(), "{rel}");
        let by_kind: u64 = v["surfaces_by_kind"]
            .as_object()
            .unwrap()
            .values()
            .map(|n| n.as_u64().unwrap())
            .sum();
        assert_eq!(by_kind as usize, scene.surfaces.len(), "{rel}");
        let lights = v["lights"].as_array().unwrap();
        assert_eq!(lights.len(), scene.lights.len(), "{rel}");
        for l in lights {
            let p = l["power"].as_array().unwrap();
            assert_eq!(p.len(), 3);
            assert!(p.iter().all(|x| x.as_f64().unwrap() >= 0.0), "{rel}");
        }
        assert!(v["total_area"].as_f64().unwrap() > 0.0, "{rel}");
        assert_eq!(
            v["warnings"].as_array().unwrap().len(),
            loaded.warnings.len()
        );
        // The JSON conversion reads back to the same scene.
        let text = photonstore::scene::json::to_string(scene);
        let again = photonstore::scene::json::read_bytes("x.json", text.as_bytes())
            .unwrap()
            .scene;
        assert_eq!(&again, scene, "{rel}: JSON round trip");
    }
}

#[test]
fn info_reports_a_bad_file_with_its_line_and_fails() {
    let dir = std::env::temp_dir().join(format!("photonstore-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("bad.mgf");
    std::fs::write(&p, "v a =\n\tp 0 0 0\nf a b c\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_photonstore"))
        .arg("info")
        .arg(&p)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.mgf:3"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
