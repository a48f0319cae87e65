//! The MGF reader on the real scenes of `../shared/scenes` (counts checked against an
//! independent line scanner) and on small hand-written scenes with known answers.

mod common;

use std::collections::HashMap;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use std::time::Instant;

use glam::DVec3;
use photonstore::scene::colour::{Colour, RADIANCE_EFFICACY};
use photonstore::scene::mgf::{MemorySource, MgfOptions, read_file, read_source};
use photonstore::scene::surface::newell;
use photonstore::scene::{Loaded, Polygon, Shape};

/// The shared scene folder, or `None` (with a loud skip) when it is absent.
fn scenes() -> Option<PathBuf> {
    common::shared("scenes")
}

/// The top-level scenes of the README's "Geometry after following includes and arrays"
/// table, plus the Cornell box.
const TOP_LEVEL: [&str; 16] = [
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

// ------------------------------------------------------------------ independent scanner

/// Surfaces by kind and emitting surfaces, as counted by [`scan`].
#[derive(Debug, Default, Clone, PartialEq, Eq)]
struct Counts {
    polygon: usize,
    sphere: usize,
    cylinder: usize,
    cone: usize,
    ring: usize,
    torus: usize,
    lights: usize,
}

/// Just enough context to know whether the current material emits: named materials and
/// colours, and whether the current colour has y = 0 (no luminance, so it cannot emit).
#[derive(Default)]
struct ScanState {
    mat_emits: HashMap<String, bool>,
    mat: Option<String>,
    unnamed_emits: bool,
    colour_black: HashMap<String, bool>,
    colour: Option<String>,
    unnamed_black: bool,
}

impl ScanState {
    fn emits(&self) -> bool {
        match &self.mat {
            Some(n) => self.mat_emits.get(n).copied().unwrap_or(false),
            None => self.unnamed_emits,
        }
    }
    fn black(&self) -> bool {
        match &self.colour {
            Some(n) => self.colour_black.get(n).copied().unwrap_or(false),
            None => self.unnamed_black,
        }
    }
}

/// Logical lines (backslash continuations joined) split on white space.
fn logical_lines(path: &Path) -> Vec<Vec<String>> {
    let text = String::from_utf8_lossy(&std::fs::read(path).unwrap())
        .replace("\r\n", "\n")
        .replace('\r', "\n");
    let mut out = Vec::new();
    let mut buf = String::new();
    for l in text.split('\n') {
        if let Some(s) = l.strip_suffix('\\') {
            buf.push_str(s);
            buf.push(' ');
            continue;
        }
        buf.push_str(l);
        let toks: Vec<String> = buf.split_whitespace().map(String::from).collect();
        buf.clear();
        if !toks.is_empty() {
            out.push(toks);
        }
    }
    out
}

/// Product of the `-a N` counts in a transform argument list.
fn array_product(args: &[String]) -> usize {
    let mut n = 1;
    for w in args.windows(2) {
        if w[0] == "-a" {
            n *= w[1].parse::<usize>().unwrap();
        }
    }
    n
}

/// Counts first tokens, following `i` and multiplying by enclosing `-a` counts.
fn scan(path: &Path, mult: usize, st: &mut ScanState, c: &mut Counts) {
    let mut stack = vec![mult];
    for t in logical_lines(path) {
        let m = *stack.last().unwrap();
        let add = |st: &ScanState, c: &mut Counts, n: usize| {
            if st.emits() {
                c.lights += n;
            }
        };
        match t[0].as_str() {
            "xf" if t.len() > 1 => stack.push(m * array_product(&t[1..])),
            "xf" => {
                stack.pop();
            }
            "i" => {
                let inc = path.parent().unwrap().join(&t[1]);
                scan(&inc, m * array_product(&t[2..]), st, c);
            }
            "m" => match t.len() {
                1 => {
                    st.mat = None;
                    st.unnamed_emits = false;
                }
                2 => st.mat = Some(t[1].clone()),
                _ => {
                    let v = t.get(3).map(|k| st.mat_emits[k]).unwrap_or(false);
                    st.mat_emits.insert(t[1].clone(), v);
                    st.mat = Some(t[1].clone());
                }
            },
            "c" => match t.len() {
                1 => {
                    st.colour = None;
                    st.unnamed_black = false;
                }
                2 => st.colour = Some(t[1].clone()),
                _ => {
                    let v = t.get(3).map(|k| st.colour_black[k]).unwrap_or(false);
                    st.colour_black.insert(t[1].clone(), v);
                    st.colour = Some(t[1].clone());
                }
            },
            "cxy" | "cspec" | "cct" | "cmix" => {
                let black = t[0] == "cxy" && t[2].parse::<f64>().unwrap() == 0.0;
                match st.colour.clone() {
                    Some(n) => {
                        st.colour_black.insert(n, black);
                    }
                    None => st.unnamed_black = black,
                }
            }
            "ed" => {
                let e = t[1].parse::<f64>().unwrap() > 0.0 && !st.black();
                match st.mat.clone() {
                    Some(n) => {
                        st.mat_emits.insert(n, e);
                    }
                    None => st.unnamed_emits = e,
                }
            }
            "f" | "fh" => {
                c.polygon += m;
                add(st, c, m);
            }
            "prism" => {
                // keyword, N vertices, length: N side quads and 2 caps.
                let n = (t.len() - 2 + 2) * m;
                c.polygon += n;
                add(st, c, n);
            }
            "sph" | "cyl" | "cone" | "ring" | "torus" => {
                match t[0].as_str() {
                    "sph" => c.sphere += m,
                    "cyl" => c.cylinder += m,
                    "cone" => c.cone += m,
                    "ring" => c.ring += m,
                    _ => c.torus += m,
                }
                add(st, c, m);
            }
            _ => {}
        }
    }
}

/// Counts of what the reader produced.
fn counts_of(l: &Loaded) -> Counts {
    let mut c = Counts::default();
    for s in &l.scene.surfaces {
        match s.shape {
            Shape::Polygon(_) => c.polygon += 1,
            Shape::Sphere { .. } => c.sphere += 1,
            Shape::Cylinder { .. } => c.cylinder += 1,
            Shape::Cone { .. } => c.cone += 1,
            Shape::Ring { .. } => c.ring += 1,
            Shape::Torus { .. } => c.torus += 1,
        }
    }
    c.lights = l.scene.lights.len();
    c
}

fn load(rel: &str) -> Loaded {
    let root = common::shared_root().join("scenes");
    read_file(&root.join(rel), &MgfOptions::default()).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

#[test]
fn every_real_scene_loads_with_independently_counted_surfaces() {
    let Some(root) = scenes() else { return };
    let t_all = Instant::now();
    for rel in TOP_LEVEL {
        let t = Instant::now();
        let l = load(rel);
        let dt = t.elapsed();
        let mut want = Counts::default();
        scan(&root.join(rel), 1, &mut ScanState::default(), &mut want);
        let got = counts_of(&l);
        // The reader skips degenerate faces with one warning each.
        let skipped = l
            .warnings
            .iter()
            .filter(|w| w.message.contains("skipped (degenerate)"))
            .count();
        let total = |c: &Counts| c.polygon + c.sphere + c.cylinder + c.cone + c.ring + c.torus;
        assert_eq!(
            total(&want) - total(&got),
            skipped,
            "{rel}: {got:?} vs {want:?}"
        );
        if skipped == 0 {
            assert_eq!(got, want, "{rel}");
        }
        println!(
            "{rel}: {} surfaces, {} lights, {} materials, {} warnings, {:.1} ms",
            l.scene.surfaces.len(),
            l.scene.lights.len(),
            l.scene.materials.len(),
            l.warnings.len(),
            dt.as_secs_f64() * 1e3
        );
        for w in &l.warnings {
            assert!(w.line > 0 || w.message.contains("no surfaces"), "{w}");
        }
    }
    println!("all scenes: {:.0} ms", t_all.elapsed().as_secs_f64() * 1e3);
}

#[test]
fn the_readme_primitive_table_is_reproduced() {
    if scenes().is_none() {
        return;
    }
    // (scene, f + prism polygons, sph, cyl, cone, ring, torus) from scenes/README.md; the
    // README counts a prism as one primitive, the reader as N + 2 polygons.
    let table: [(&str, usize, usize, usize, usize, usize, usize); 6] = [
        ("radiance-sawtooth/sawtooth.mgf", 205, 208, 510, 0, 0, 0),
        ("rpk-office3/office.mgf", 319, 77, 114, 16, 13, 0),
        ("rpk-soda/soda.mgf", 331, 274, 575, 461, 70, 0),
        ("rpk-corridor/corridor.mgf", 67, 1, 2, 0, 0, 1),
        ("rpk-hospital/hospital/hosp.mgf", 4959, 122, 82, 22, 2, 0),
        ("rpk-hospital/hospital/main.mgf", 2574, 61, 41, 11, 1, 0),
    ];
    for (rel, f, sph, cyl, cone, ring, torus) in table {
        let c = counts_of(&load(rel));
        assert_eq!(
            (c.polygon, c.sphere, c.cylinder, c.cone, c.ring, c.torus),
            (f, sph, cyl, cone, ring, torus),
            "{rel}"
        );
    }
    let graz = counts_of(&load("rpk-office1-graz/graz.mgf"));
    assert_eq!((graz.polygon, graz.ring), (13780, 1));
}

#[test]
fn real_scene_quirks_are_warnings() {
    if scenes().is_none() {
        return;
    }
    let hosp = load("rpk-hospital/hospital/main.mgf");
    let has = |l: &Loaded, file: &str, line: u32, text: &str| {
        l.warnings
            .iter()
            .any(|w| w.file == file && w.line == line && w.message.contains(text))
    };
    assert!(has(&hosp, "main.mgf", 971, "unknown entity '#reception'"));
    assert!(has(&hosp, "rectlight.mgf", 4, "unknown entity '0'"));
    assert!(has(&hosp, "squarelight.mgf", 4, "unknown entity '0'"));
    // Warned once per file although both lights are included many times.
    let zeros = hosp
        .warnings
        .iter()
        .filter(|w| w.message.contains("unknown entity '0'"))
        .count();
    assert_eq!(zeros, 2);
    let graz = load("rpk-office1-graz/graz.mgf");
    let paths = graz
        .warnings
        .iter()
        .filter(|w| {
            w.message
                .contains("unknown entity '/usr/people27/lechner/rad/")
        })
        .count();
    assert_eq!(paths, 3, "three distinct bare-path keywords");
}

#[test]
fn graz_loads_fast() {
    if scenes().is_none() {
        return;
    }
    let t = Instant::now();
    let l = load("rpk-office1-graz/graz.mgf");
    let dt = t.elapsed().as_secs_f64();
    assert_eq!(l.scene.surfaces.len(), 13781);
    // Reported, not asserted: timing belongs in benchmarks (release takes ~30 ms).
    println!("graz.mgf read in {dt:.3} s");
}

// ------------------------------------------------------------------ real scenes in detail

#[test]
fn cornell_box_structure_and_light() {
    let Some(root) = scenes() else { return };
    let l = load("cornell-box/cornell.mgf");
    let mut want = Counts::default();
    scan(
        &root.join("cornell-box/cornell.mgf"),
        1,
        &mut ScanState::default(),
        &mut want,
    );
    assert_eq!(want.polygon, 16);
    let s = &l.scene;
    assert_eq!(s.surfaces.len(), 16);
    let names: Vec<&str> = s.surfaces.iter().map(|x| x.name.as_str()).collect();
    for wall in [
        "floor",
        "ceiling",
        "back",
        "right_green",
        "left_red",
        "light",
    ] {
        assert_eq!(names.iter().filter(|n| **n == wall).count(), 1, "{wall}");
    }
    for block in ["short_block", "tall_block"] {
        let n = names.iter().filter(|n| n.starts_with(block)).count();
        assert_eq!(n, 5, "{block}");
    }
    assert_eq!(s.lights.len(), 1);
    assert_eq!(s.lights[0].name, "light");
    let light = s.material_of(names.iter().position(|n| *n == "light").unwrap());
    assert!(!light.two_sided);
    let want = Colour::from_cxy(0.400095, 0.389674)
        .unwrap()
        .to_rgb(8258.0514)
        / (PI * RADIANCE_EFFICACY);
    assert!(
        (light.emission - want).abs().max_element() <= 1e-12 * want.max_element(),
        "{} vs {want}",
        light.emission
    );
    let white = Colour::from_cxy(0.357061, 0.337436)
        .unwrap()
        .to_rgb(0.746319);
    assert!((light.rd - white).abs().max_element() < 1e-12);
    // The light faces down into the box (-y).
    let i = names.iter().position(|n| *n == "light").unwrap();
    let Shape::Polygon(p) = &s.surfaces[i].shape else {
        panic!()
    };
    assert!(newell(&p.vertices).normalize().dot(DVec3::NEG_Y) > 0.999);
}

#[test]
fn testspecmat_gives_each_component_its_own_colour() {
    if scenes().is_none() {
        return;
    }
    let l = load("radiance-testspecmat/testspecmat.mgf");
    assert_eq!(l.scene.materials.len(), 1);
    let m = &l.scene.materials[0];
    assert_eq!(m.name, "SpectralDiffuser");
    let walnut = [
        0.0677, 0.0733, 0.0791, 0.0843, 0.0883, 0.0922, 0.0967, 0.1014, 0.1054, 0.1095, 0.1141,
        0.1191, 0.1245, 0.1309, 0.1385, 0.1468, 0.1558, 0.166, 0.1767, 0.1875, 0.199, 0.211,
        0.2226, 0.2348, 0.2469, 0.2592, 0.2722, 0.286, 0.3013, 0.3167, 0.3321,
    ];
    let rd = Colour::from_cspec(400.0, 700.0, &walnut)
        .unwrap()
        .to_rgb(0.161852);
    let rs = Colour::default().to_rgb(0.04);
    let ts = Colour::from_cxy(0.2215, 0.2878).unwrap().to_rgb(0.2);
    assert!((m.rd - rd).abs().max_element() < 1e-12, "{} vs {rd}", m.rd);
    assert!((m.rs - rs).abs().max_element() < 1e-12);
    assert!((m.ts - ts).abs().max_element() < 1e-12);
    assert!((m.alpha_r - 0.11).abs() < 1e-15 && (m.alpha_t - 0.08).abs() < 1e-15);
    // rd (walnut, reddish) and rs (grey) really differ in colour.
    assert!(m.rd.x > m.rd.z * 1.5);
    assert!((m.rs.x - m.rs.z).abs() < 1e-9);
    // td took the apple colour (yellow: more red/green than blue).
    assert!(m.td.x > m.td.z && m.td.y > m.td.z);
}

#[test]
fn scene8_unnamed_materials_are_snapshots() {
    if scenes().is_none() {
        return;
    }
    let l = load("lightsprint-scene8/scene8.mgf");
    let s = &l.scene;
    assert_eq!(s.surfaces.len(), 3138);
    assert_eq!(
        s.materials.len(),
        8,
        "eight bare 'm' contexts, all different"
    );
    // Unnamed snapshots share a name in the file; the scene makes names unique.
    assert!(
        s.materials
            .iter()
            .all(|m| m.name == "(unnamed)" || m.name.starts_with("(unnamed)#"))
    );
    let emitters: Vec<_> = s.materials.iter().filter(|m| m.is_emitter()).collect();
    assert_eq!(emitters.len(), 1);
    assert!(!emitters[0].two_sided);
    assert!((emitters[0].rd - DVec3::splat(0.5)).abs().max_element() < 1e-9);
    // Every material is used; no surface uses the (black) defaults.
    let mut used = vec![0; s.materials.len()];
    for x in &s.surfaces {
        used[x.material as usize] += 1;
    }
    assert!(used.iter().all(|&u| u > 0));
}

/// Unit normal of a polygon's outer contour.
fn normal_of(p: &Polygon) -> DVec3 {
    newell(&p.vertices).normalize()
}

#[test]
fn examp1_array_and_mirror() {
    if scenes().is_none() {
        return;
    }
    let l = load("mgflib-examp1/examp1.mgf");
    let s = &l.scene;
    // 15 vanes of 4 faces, named per instance.
    for k in 0..15 {
        let n = s
            .surfaces
            .iter()
            .filter(|x| x.name == format!("a{k}/reflector.vane"))
            .count();
        assert_eq!(n, 4, "vane a{k}");
    }
    let vane_x = |k: usize| {
        let x = s
            .surfaces
            .iter()
            .find(|x| x.name == format!("a{k}/reflector.vane"))
            .unwrap();
        let Shape::Polygon(p) = &x.shape else {
            panic!()
        };
        p.vertices.iter().map(|v| v.x).sum::<f64>() / p.vertices.len() as f64
    };
    for k in 1..15 {
        // 3 inches apart, starting at -21 inches.
        assert!((vane_x(k) - vane_x(k - 1) - 3.0 * 0.0254).abs() < 1e-12);
    }
    assert!((vane_x(0) + 21.0 * 0.0254).abs() < 1e-12);
    // The -my instance: the same face, mirrored, keeps its front: its normal is the
    // mirror image of the original's (y negated), not the reverse of it.
    let outer = |inst: &str| -> Vec<&Polygon> {
        s.surfaces
            .iter()
            .filter(|x| x.name == format!("{inst}/casing/outer"))
            .map(|x| match &x.shape {
                Shape::Polygon(p) => p,
                _ => panic!(),
            })
            .collect()
    };
    let (a0, a1) = (outer("a0"), outer("a1"));
    assert_eq!((a0.len(), a1.len()), (12, 12));
    for (p0, p1) in a0.iter().zip(&a1) {
        let (n0, n1) = (normal_of(p0), normal_of(p1));
        let mirrored = DVec3::new(n0.x, -n0.y, n0.z);
        assert!((n1 - mirrored).length() < 1e-9, "{n0} -> {n1}");
        // The shading normals agree with the winding in both instances.
        for p in [p0, p1] {
            let ns = p.normals.as_ref().expect("casing vertices have normals");
            let avg: DVec3 = ns.iter().copied().sum();
            assert!(avg.dot(normal_of(p)) > 0.0);
        }
    }
    // Two emitting cylinders (one per mirror instance).
    assert_eq!(s.lights.len(), 2);
    // Prisms: 2 x (13 + 2 vertices) -> 2 x 17 polygons per instance.
    let ends = s
        .surfaces
        .iter()
        .filter(|x| x.name.ends_with("casing/end-") || x.name.ends_with("casing/end+"))
        .count();
    assert_eq!(ends, 2 * 2 * 17);
}

#[test]
fn blinds20c_expands_two_faces_to_66() {
    if scenes().is_none() {
        return;
    }
    let l = load("radiance-blinds20c/blinds20c.mgf");
    let s = &l.scene;
    assert_eq!(s.surfaces.len(), 66);
    let centre_y = |name: &str| {
        let x = s.surfaces.iter().find(|x| x.name == name).unwrap();
        let Shape::Polygon(p) = &x.shape else {
            panic!()
        };
        p.vertices.iter().map(|v| v.y).sum::<f64>() / 4.0
    };
    for k in 0..33 {
        for slat in ["mSlat", "gSlat"] {
            let name = format!("VenetianBlinds/a{k}/{slat}");
            assert_eq!(s.surfaces.iter().filter(|x| x.name == name).count(), 1);
        }
        // Rotated first (the leading -rx), then moved k times by 0.03 in y.
        let want = centre_y("VenetianBlinds/a0/mSlat") + 0.03 * k as f64;
        assert!((centre_y(&format!("VenetianBlinds/a{k}/mSlat")) - want).abs() < 1e-12);
    }
    assert_eq!(s.materials.len(), 2);
}

// ------------------------------------------------------------------ hand-written scenes

fn mem(files: &[(&str, &str)]) -> MemorySource {
    let mut m = MemorySource::new();
    for (p, c) in files {
        m = m.with(p, c.as_bytes().to_vec());
    }
    m
}

fn read_mem(files: &[(&str, &str)]) -> Loaded {
    read_source(files[0].0, &mem(files), &MgfOptions::default()).unwrap()
}

#[test]
fn nested_xf_applies_the_inner_transform_first() {
    // MGF-NOTES §7.2: xf -t 5 0 0 around xf -rx 180 is -rx 180 -t 5 0 0.
    let l = read_mem(&[(
        "main.mgf",
        "v c =\n p 0 10 0\n n 0 0 1\nxf -t 5 0 0\nxf -rx 180\nring c 0 1\nxf\nxf\n",
    )]);
    let Shape::Ring { center, normal, .. } = l.scene.surfaces[0].shape else {
        panic!()
    };
    assert!(
        (center - DVec3::new(5.0, -10.0, 0.0)).length() < 1e-12,
        "{center}"
    );
    assert!((normal - DVec3::NEG_Z).length() < 1e-12, "{normal}");
}

#[test]
fn xf_flags_act_in_written_order_and_arrays_multiply() {
    // DOC example: 3 x 4 x 5 spheres at (15+i, 30+j, 45+k).
    let l = read_mem(&[(
        "main.mgf",
        "v o =\n p 0 0 0\nxf -a 3 -t 1 0 0 -a 4 -t 0 1 0 -a 5 -t 0 0 1 -i 1 -t 15 30 45\n\
         sph o 0.1\nxf\n",
    )]);
    let s = &l.scene.surfaces;
    assert_eq!(s.len(), 60);
    for (n, x) in s.iter().enumerate() {
        let (i, j, k) = (n / 20, (n / 5) % 4, n % 5);
        assert_eq!(x.name, format!("a{i}.{j}.{k}"));
        let Shape::Sphere { center, .. } = x.shape else {
            panic!()
        };
        let want = DVec3::new(15.0 + i as f64, 30.0 + j as f64, 45.0 + k as f64);
        assert!((center - want).length() < 1e-12);
    }
}

#[test]
fn include_with_transform_arguments_and_arrays() {
    let ball = "o ball\nv c =\n p 0 0 0\nsph c 0.5\no\n";
    let l = read_mem(&[
        (
            "scene/main.mgf",
            "i ../lib/ball.mgf -s 2 -t 1 2 3\no row\ni ../lib/ball.mgf -a 3 -t 0 0 1\no\n",
        ),
        ("lib/ball.mgf", ball),
    ]);
    let s = &l.scene.surfaces;
    assert_eq!(s.len(), 4);
    let Shape::Sphere { center, radius, .. } = s[0].shape else {
        panic!()
    };
    assert!((center - DVec3::new(1.0, 2.0, 3.0)).length() < 1e-12);
    assert!((radius - 1.0).abs() < 1e-12, "radius scaled by -s 2");
    assert_eq!(s[0].name, "ball");
    for k in 0..3 {
        assert_eq!(s[1 + k].name, format!("row/a{k}/ball"));
        let Shape::Sphere { center, .. } = s[1 + k].shape else {
            panic!()
        };
        assert!((center.z - k as f64).abs() < 1e-12);
    }
}

#[test]
fn fh_face_with_a_hole() {
    let l = read_mem(&[(
        "main.mgf",
        "v a =\n p 0 0 0\nv b =\n p 4 0 0\nv c =\n p 4 4 0\nv d =\n p 0 4 0\n\
         v h1 =\n p 1 1 0\nv h2 =\n p 1 2 0\nv h3 =\n p 2 2 0\nv h4 =\n p 2 1 0\n\
         fh a b c d - h1 h2 h3 h4\n",
    )]);
    let s = &l.scene.surfaces[0].shape;
    assert!((s.area() - 15.0).abs() < 1e-12, "{}", s.area());
    let Shape::Polygon(p) = s else { panic!() };
    assert_eq!(p.holes.len(), 1);
    assert!((normal_of(p) - DVec3::Z).length() < 1e-12);
}

/// The six faces of a unit-square prism of length `len` (optionally under `xf`).
fn prism(len: f64, xf: &str) -> Vec<Polygon> {
    let src = format!(
        "v a =\n p 0 0 0\nv b =\n p 1 0 0\nv c =\n p 1 1 0\nv d =\n p 0 1 0\n{}prism a b c d {len}\n{}",
        if xf.is_empty() {
            String::new()
        } else {
            format!("xf {xf}\n")
        },
        if xf.is_empty() { "" } else { "xf\n" }
    );
    let l = read_mem(&[("main.mgf", &src)]);
    l.scene
        .surfaces
        .iter()
        .map(|s| match &s.shape {
            Shape::Polygon(p) => p.clone(),
            _ => panic!(),
        })
        .collect()
}

#[test]
fn prism_areas_and_normals() {
    for (len, xf, outward) in [
        (2.0, "", true),
        (-2.0, "", false),
        (2.0, "-mz", true),
        (2.0, "-s -3 -rx 30", true),
        (-0.5, "-my -t 1 2 3", false),
    ] {
        let faces = prism(len, xf);
        assert_eq!(faces.len(), 6);
        let scale = if xf.contains("-s -3") { 3.0 } else { 1.0 };
        let area: f64 = faces
            .iter()
            .map(|p| 0.5 * newell(&p.vertices).length())
            .sum();
        let want = (2.0 + 4.0 * len.abs()) * scale * scale;
        assert!((area - want).abs() < 1e-9, "{len} {xf}: {area} vs {want}");
        let all: Vec<DVec3> = faces.iter().flat_map(|p| p.vertices.clone()).collect();
        let centre = all.iter().copied().sum::<DVec3>() / all.len() as f64;
        for p in &faces {
            let c = p.vertices.iter().copied().sum::<DVec3>() / p.vertices.len() as f64;
            let d = normal_of(p).dot(c - centre);
            assert!(if outward { d > 0.0 } else { d < 0.0 }, "{len} {xf}: {d}");
        }
    }
    // len > 0 extrudes behind the given face (along -z for a counter-clockwise xy square).
    let faces = prism(2.0, "");
    let zmin = faces
        .iter()
        .flat_map(|p| p.vertices.iter().map(|v| v.z))
        .fold(f64::INFINITY, f64::min);
    assert!((zmin + 2.0).abs() < 1e-12);
    // Under -mz the solid is the mirror image: it lies at z in [0, 2], not reflected in the
    // base plane back to [-2, 0].
    let faces = prism(2.0, "-mz");
    let zmax = faces
        .iter()
        .flat_map(|p| p.vertices.iter().map(|v| v.z))
        .fold(f64::NEG_INFINITY, f64::max);
    assert!((zmax - 2.0).abs() < 1e-12, "{zmax}");
}

#[test]
fn mirrored_faces_keep_their_front() {
    let src = "v a =\n p 0 0 0\nv b =\n p 1 0 0\nv c =\n p 0 1 0\n\
               f a b c\nxf -mx\nf a b c\nxf\nxf -s -1\nf a b c\nxf\nxf -mx -my\nf a b c\nxf\n";
    let l = read_mem(&[("main.mgf", src)]);
    let n: Vec<DVec3> = l
        .scene
        .surfaces
        .iter()
        .map(|s| match &s.shape {
            Shape::Polygon(p) => normal_of(p),
            _ => panic!(),
        })
        .collect();
    assert!((n[0] - DVec3::Z).length() < 1e-12);
    assert!(
        (n[1] - DVec3::Z).length() < 1e-12,
        "-mx keeps a z-facing front"
    );
    assert!(
        (n[2] - DVec3::NEG_Z).length() < 1e-12,
        "-s -1 mirrors z too"
    );
    assert!(
        (n[3] - DVec3::Z).length() < 1e-12,
        "two mirrors: a rotation"
    );
}

#[test]
fn materials_are_snapshots_and_deduplicated() {
    let src = "v a =\n p 0 0 0\nv b =\n p 1 0 0\nv c =\n p 0 1 0\n\
               m grey =\n rd .5\nf a b c\nf a b c\nrd .6\nf a b c\n\
               m other = grey\nf a b c\nm grey\nrd .5\nf a b c\nm\nf a b c\n";
    let l = read_mem(&[("main.mgf", src)]);
    let s = &l.scene;
    let idx: Vec<u32> = s.surfaces.iter().map(|x| x.material).collect();
    assert_eq!(idx[0], idx[1]);
    assert_ne!(
        idx[1], idx[2],
        "editing after use affects later surfaces only"
    );
    assert_ne!(idx[2], idx[3], "a copy has another name");
    assert_eq!(
        idx[4], idx[0],
        "same name and values again: the same material"
    );
    assert_eq!(s.materials.len(), 4);
    assert_eq!(s.materials[idx[5] as usize].name, "(unnamed)");
    assert_eq!(
        s.surfaces[0].name, "grey",
        "no object: named after the material"
    );
    assert!((s.materials[idx[3] as usize].rd.x - 0.6).abs() < 1e-3);
}

#[test]
fn vertex_normals_are_transformed_and_normalised() {
    let src = "v a =\n p 0 0 0\n n 0 0 5\nv b =\n p 1 0 0\n n 0 0 2\nv c =\n p 0 1 0\n n 0 0 1\n\
               xf -rx 90 -s 3\nf a b c\nxf\n";
    let l = read_mem(&[("main.mgf", src)]);
    let Shape::Polygon(p) = &l.scene.surfaces[0].shape else {
        panic!()
    };
    for n in p.normals.as_ref().unwrap() {
        assert!((*n - DVec3::NEG_Y).length() < 1e-12, "{n}");
    }
}

#[test]
fn curved_primitives_follow_the_transform() {
    let src = "v a =\n p 0 0 0\nv b =\n p 0 0 1\nv c =\n p 1 0 0\n n 0 0 1\n\
               xf -s 2 -t 1 0 0\nsph a -1\ncyl a 0.5 b\ncone a -1 b 0\ntorus c 1 2\n\
               torus c -1 -2\nxf\n";
    let l = read_mem(&[("main.mgf", src)]);
    let s: Vec<&Shape> = l.scene.surfaces.iter().map(|x| &x.shape).collect();
    assert_eq!(
        *s[0],
        Shape::Sphere {
            center: DVec3::new(1.0, 0.0, 0.0),
            radius: 2.0,
            inward: true
        }
    );
    let Shape::Cylinder { top, radius, .. } = *s[1] else {
        panic!()
    };
    assert!((top - DVec3::new(1.0, 0.0, 2.0)).length() < 1e-12 && radius == 1.0);
    let Shape::Cone {
        base_radius,
        top_radius,
        inward,
        ..
    } = *s[2]
    else {
        panic!()
    };
    assert_eq!((base_radius, top_radius, inward), (2.0, 0.0, true));
    let Shape::Torus {
        center,
        r_inner,
        r_outer,
        inward,
        ..
    } = *s[3]
    else {
        panic!()
    };
    assert!((center - DVec3::new(3.0, 0.0, 0.0)).length() < 1e-12);
    assert_eq!((r_inner, r_outer, inward), (2.0, 4.0, false));
    let Shape::Torus { inward, .. } = *s[4] else {
        panic!()
    };
    assert!(inward);
}

#[test]
fn emission_and_colour_units() {
    let src = "v a =\n p 0 0 0\nv b =\n p 1 0 0\nv c =\n p 0 1 0\n\
               m lamp =\n c\n  cct 3000\n ed 1000\n c\n rd .2\n sides 1\nf a b c\n";
    let l = read_mem(&[("main.mgf", src)]);
    let m = &l.scene.materials[0];
    let want = Colour::from_cct(3000.0)
        .unwrap()
        .to_rgb(1000.0 / (PI * 179.0));
    assert!((m.emission - want).abs().max_element() < 1e-12);
    assert!(m.emission.x > m.emission.z, "3000 K is reddish");
    assert!(
        (m.rd - DVec3::splat(0.2)).abs().max_element() < 1e-9,
        "grey rd"
    );
    assert!(!m.two_sided);
    assert_eq!(l.scene.lights.len(), 1);
}
