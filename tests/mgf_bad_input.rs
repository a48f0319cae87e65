//! Malformed MGF input: each case asserts the error (or warning) text and its file:line.
//! Everything goes through a `MemorySource`, as an HTTP upload would.

use std::time::Instant;

use photonstore::scene::mgf::{MemorySource, MgfError, MgfOptions, read_source};
use photonstore::scene::{Diagnostic, Loaded, Shape};

/// Three vertices of a unit right triangle, lines 1-6.
const TRI: &str = "v a =\n p 0 0 0\nv b =\n p 1 0 0\nv c =\n p 0 1 0\n";

fn source(files: &[(&str, &[u8])]) -> MemorySource {
    let mut m = MemorySource::new();
    for (p, c) in files {
        m = m.with(p, c.to_vec());
    }
    m
}

fn read_with(files: &[(&str, &[u8])], opts: &MgfOptions) -> Result<Loaded, MgfError> {
    read_source(files[0].0, &source(files), opts)
}

fn read(text: &str) -> Result<Loaded, MgfError> {
    read_with(&[("main.mgf", text.as_bytes())], &MgfOptions::default())
}

/// The error of a scene that must fail.
fn error(text: &str) -> Diagnostic {
    match read(text) {
        Ok(_) => panic!("expected an error for:\n{text}"),
        Err(e) => e.at,
    }
}

/// Asserts an error at `file:line` whose message contains `text`.
#[track_caller]
fn assert_error(d: &Diagnostic, file: &str, line: u32, text: &str) {
    assert_eq!((d.file.as_str(), d.line), (file, line), "{d}");
    assert!(d.message.contains(text), "'{}' lacks '{text}'", d.message);
}

/// The scene of an input that must load.
fn loads(text: &str) -> Loaded {
    read(text).unwrap_or_else(|e| panic!("{e}"))
}

/// Warnings whose message contains `text`.
fn warnings<'a>(l: &'a Loaded, text: &str) -> Vec<&'a Diagnostic> {
    l.warnings
        .iter()
        .filter(|w| w.message.contains(text))
        .collect()
}

// ------------------------------------------------------------------ names and arguments

#[test]
fn unknown_vertex_name() {
    let d = error(&format!("{TRI}f a b zz\n"));
    assert_error(&d, "main.mgf", 7, "f: undefined vertex 'zz'");
}

#[test]
fn too_few_vertices() {
    let d = error(&format!("{TRI}f a b\n"));
    assert_error(&d, "main.mgf", 7, "f: needs at least 3 vertices, got 2");
}

#[test]
fn wrong_argument_counts() {
    assert_error(
        &error(&format!("{TRI}sph a\n")),
        "main.mgf",
        7,
        "sph: expects 2 arguments, got 1",
    );
    assert_error(
        &error("v a =\n p 1 2\n"),
        "main.mgf",
        2,
        "p: expects 3 arguments, got 2",
    );
    assert_error(
        &error("m x = y z\n"),
        "main.mgf",
        1,
        "m: too many arguments",
    );
    assert_error(
        &error("o a b\n"),
        "main.mgf",
        1,
        "o: expects at most 1 argument",
    );
}

#[test]
fn non_numeric_argument() {
    let d = error("v a =\n p 1 x 3\n");
    assert_error(&d, "main.mgf", 2, "p: argument 2 ('x') is not a number");
}

#[test]
fn nan_and_inf_are_rejected_everywhere() {
    let d = error("v a =\n p nan 0 0\n");
    assert_error(
        &d,
        "main.mgf",
        2,
        "p: argument 1 ('nan') is not a finite number",
    );
    let d = error("m x =\n rd inf\n");
    assert_error(
        &d,
        "main.mgf",
        2,
        "rd: argument 1 ('inf') is not a finite number",
    );
    let d = error("c x =\n cxy NaN 0.3\n");
    assert_error(
        &d,
        "main.mgf",
        2,
        "cxy: argument 1 ('NaN') is not a finite number",
    );
    let d = error("m x =\n rs 0.5 infinity\n");
    assert_error(
        &d,
        "main.mgf",
        2,
        "rs: argument 2 ('infinity') is not a finite number",
    );
    let d = error("v a =\n p 1e999 0 0\n");
    assert_error(&d, "main.mgf", 2, "not a finite number");
    let d = error("xf -t 1e999 0 0\nxf\n");
    assert_error(&d, "main.mgf", 1, "not finite");
    let d = error("xf -rx nan\nxf\n");
    assert_error(&d, "main.mgf", 1, "not finite");
}

#[test]
fn undefined_colour_and_material() {
    assert_error(
        &error("c nope\n"),
        "main.mgf",
        1,
        "c: undefined colour 'nope'",
    );
    assert_error(
        &error("m nope\n"),
        "main.mgf",
        1,
        "m: undefined material 'nope'",
    );
    assert_error(
        &error("m x = nope\n"),
        "main.mgf",
        1,
        "m: undefined material 'nope'",
    );
    assert_error(
        &error("c r =\n cxy .6 .3\nc s =\n cmix 1 r 2 nope\n"),
        "main.mgf",
        4,
        "cmix: undefined colour 'nope'",
    );
}

#[test]
fn colour_entities_check_their_values() {
    assert_error(
        &error("c x =\n cxy 0.7 0.5\n"),
        "main.mgf",
        2,
        "cxy: x + y = 1.2 exceeds 1",
    );
    assert_error(
        &error("c x =\n cxy -0.1 0.5\n"),
        "main.mgf",
        2,
        "cxy: x = -0.1 is negative",
    );
    assert_error(
        &error("c x =\n cspec 400 700 1\n"),
        "main.mgf",
        2,
        "cspec: expects lambda_min, lambda_max and at least 2 samples, got 3 arguments",
    );
    assert_error(&error("c x =\n cct 500\n"), "main.mgf", 2, "below 1000 K");
    assert_error(
        &error("c r =\n cxy .6 .3\nc x =\n cmix 1 r\n"),
        "main.mgf",
        4,
        "cmix: expects (weight, colour) pairs",
    );
}

#[test]
fn cxy_with_y_zero_is_black_with_a_warning() {
    // blokken2.mgf (RenderPark hospital) does this; the spec allows y = 0.
    let l = loads(&format!(
        "{TRI}m lamp =\n c\n  cxy 0.4 0\n ed 1000\n c\n rd .5\nf a b c\n"
    ));
    let w = warnings(&l, "y = 0");
    assert_eq!(w.len(), 1);
    assert_eq!(w[0].line, 9);
    assert!(!l.scene.materials[0].is_emitter());
    assert!(l.scene.lights.is_empty());
}

// ------------------------------------------------------------------ material values

#[test]
fn reflectance_above_one_is_an_error() {
    assert_error(
        &error("m x =\n rd 1.2\n"),
        "main.mgf",
        2,
        "rd: value 1.2 must be in [0, 1]",
    );
    assert_error(
        &error("m x =\n ts -0.1 0\n"),
        "main.mgf",
        2,
        "ts: value -0.1 must be in [0, 1]",
    );
    assert_error(
        &error("m x =\n rs 0.1 -1\n"),
        "main.mgf",
        2,
        "rs: roughness -1 must be >= 0",
    );
    assert_error(
        &error("m x =\n ed -5\n"),
        "main.mgf",
        2,
        "ed: emittance -5 must be >= 0",
    );
    assert_error(
        &error("m x =\n ir 0 0\n"),
        "main.mgf",
        2,
        "ir: real part 0 of the index of refraction must be positive",
    );
}

#[test]
fn sides_must_be_one_or_two() {
    assert_error(
        &error("m x =\n sides 3\n"),
        "main.mgf",
        2,
        "sides: must be 1 or 2, got 3",
    );
    assert_error(
        &error("m x =\n sides 1.5\n"),
        "main.mgf",
        2,
        "not an integer",
    );
}

#[test]
fn reflectances_summing_above_one_warn_and_are_scaled() {
    let l = loads(&format!(
        "{TRI}m x =\n rd .6\n rs .3 .1\n td .3\nf a b c\nf a b c\n"
    ));
    let w = warnings(&l, "exceeds 1");
    assert_eq!(w.len(), 1, "{:?}", l.warnings);
    assert_eq!((w[0].file.as_str(), w[0].line), ("main.mgf", 10));
    assert!(w[0].message.starts_with("td: rd + td + rs + ts = 1.2"));
    let m = &l.scene.materials[0];
    let sum = m.rd + m.td + m.rs + m.ts;
    assert!((sum.max_element() - 1.0).abs() < 1e-9, "{sum}");
    assert!((m.rd.x / m.rs.x - 2.0).abs() < 1e-9, "scaled together");
    assert_eq!(l.scene.materials.len(), 1);
}

#[test]
fn saturated_colours_are_scaled_once_per_material() {
    // Photometric sum 0.9, but the red channel of this saturated red exceeds 1.
    let l = loads(&format!(
        "{TRI}m red =\n c\n  cxy .64 .33\n rd .9\nf a b c\nf a b c\n"
    ));
    let w = warnings(&l, "in an RGB channel");
    assert_eq!(w.len(), 1, "{:?}", l.warnings);
    assert_eq!(w[0].line, 11, "the first surface using the material");
    let m = &l.scene.materials[0];
    assert!((m.energy_sum().max_element() - 1.0).abs() < 1e-9);
}

// ------------------------------------------------------------------ transforms and balance

#[test]
fn unbalanced_xf_open() {
    let d = error(&format!("{TRI}xf -t 1 0 0\nf a b c\n"));
    assert_error(&d, "main.mgf", 7, "xf: never closed");
}

#[test]
fn unbalanced_xf_close() {
    let d = error(&format!("{TRI}xf -t 1 0 0\nxf\nxf\n"));
    assert_error(&d, "main.mgf", 9, "xf: unmatched close");
}

#[test]
fn xf_cannot_close_in_an_included_file() {
    let d = read_with(
        &[
            ("main.mgf", b"xf -t 1 0 0\ni inc.mgf\n"),
            ("inc.mgf", b"xf\n"),
        ],
        &MgfOptions::default(),
    )
    .unwrap_err()
    .at;
    assert_error(&d, "main.mgf", 1, "xf: never closed");
}

#[test]
fn unbalanced_o_close() {
    let d = error("o a\no\no\n");
    assert_error(&d, "main.mgf", 3, "o: unmatched close");
}

#[test]
fn unbalanced_o_open_at_end_of_file() {
    let d = read_with(
        &[
            ("main.mgf", b"i sub/inc.mgf\n"),
            ("sub/inc.mgf", b"o a\no b\no\n"),
        ],
        &MgfOptions::default(),
    )
    .unwrap_err()
    .at;
    assert_error(
        &d,
        "sub/inc.mgf",
        1,
        "o: object 'a' is never closed (end of file sub/inc.mgf)",
    );
}

#[test]
fn o_inside_an_array_must_close_inside_it() {
    let d = error(&format!("{TRI}xf -a 2 -t 1 0 0\no x\nf a b c\nxf\no\n"));
    assert_error(&d, "main.mgf", 8, "o: object 'x' opened inside an xf array");
    // An array body may not pop the object its instance started with.
    let d = error(&format!("{TRI}o outer\nxf -a 2 -t 1 0 0\no\nxf\no\n"));
    assert_error(&d, "main.mgf", 9, "o: unmatched close");
}

#[test]
fn bad_xf_arguments() {
    assert_error(
        &error("xf -q 1\nxf\n"),
        "main.mgf",
        1,
        "xf: unknown flag '-q'",
    );
    assert_error(&error("xf -t 1 2\nxf\n"), "main.mgf", 1, "xf -t: expects 3");
    assert_error(
        &error("xf -s 0\nxf\n"),
        "main.mgf",
        1,
        "xf: '-s 0' (transform argument 1) is not allowed",
    );
}

#[test]
fn array_of_zero_instances() {
    let d = error(&format!("{TRI}xf -a 0 -t 1 0 0\nf a b c\nxf\n"));
    assert_error(&d, "main.mgf", 7, "array count '0' must be at least 1");
}

#[test]
fn array_larger_than_max_surfaces() {
    let opts = MgfOptions {
        max_surfaces: 1000,
        ..MgfOptions::default()
    };
    let text = format!("{TRI}xf -a 100 -t 1 0 0\nxf -a 20 -t 0 1 0\nf a b c\nxf\nxf\n");
    let d = read_with(&[("main.mgf", text.as_bytes())], &opts)
        .unwrap_err()
        .at;
    assert_error(
        &d,
        "main.mgf",
        8,
        "xf: array of 20 instances (2000 with the enclosing arrays) exceeds the limit of 1000",
    );
    // An absurd array errors at once, before any instance is read.
    let t = Instant::now();
    let d = error(&format!(
        "{TRI}xf -a 100000 -a 100000 -a 100000 -t 1 0 0\nf a b c\nxf\n"
    ));
    assert_error(&d, "main.mgf", 7, "exceeds the limit");
    // Timing is reported, not asserted (a loaded machine is no clock); the error itself
    // proves the reader stopped at the limit instead of expanding the array.
    println!("absurd array refused in {:?}", t.elapsed());
}

#[test]
fn too_many_surfaces() {
    let opts = MgfOptions {
        max_surfaces: 2,
        ..MgfOptions::default()
    };
    let text = format!("{TRI}f a b c\nf a b c\nf a b c\n");
    let d = read_with(&[("main.mgf", text.as_bytes())], &opts)
        .unwrap_err()
        .at;
    assert_error(&d, "main.mgf", 9, "more than 2 surfaces");
}

#[test]
fn deep_nesting_does_not_overflow_the_stack() {
    // 100 000 nested xf and o: the reader keeps its own heap stack.
    let mut text = String::from(TRI);
    for _ in 0..100_000 {
        text.push_str("xf -t 0 0 0\no x\n");
    }
    text.push_str("f a b c\n");
    for _ in 0..100_000 {
        text.push_str("o\nxf\n");
    }
    let l = loads(&text);
    assert_eq!(l.scene.surfaces.len(), 1);
}

// ------------------------------------------------------------------ includes

#[test]
fn include_cycle() {
    let d = read_with(
        &[
            ("main.mgf", b"i a.mgf\n"),
            ("a.mgf", b"# a\ni sub/b.mgf\n"),
            ("sub/b.mgf", b"i ../a.mgf -t 1 0 0\n"),
        ],
        &MgfOptions::default(),
    )
    .unwrap_err()
    .at;
    assert_error(
        &d,
        "sub/b.mgf",
        1,
        "i: include cycle: a.mgf -> sub/b.mgf -> a.mgf",
    );
    let d = error("i main.mgf\n");
    assert_error(&d, "main.mgf", 1, "include cycle: main.mgf -> main.mgf");
}

#[test]
fn include_of_a_missing_file() {
    let d = error("\n\ni nope.mgf\n");
    assert_error(
        &d,
        "main.mgf",
        3,
        "i: cannot open 'nope.mgf': not among the uploaded files",
    );
}

#[test]
fn include_with_an_absolute_path_or_drive_letter() {
    assert_error(&error("i /etc/passwd\n"), "main.mgf", 1, "absolute path");
    assert_error(&error("i C:/scene.mgf\n"), "main.mgf", 1, "drive letter");
    assert_error(&error("i ..\\x.mgf\n"), "main.mgf", 1, "backslash");
}

#[test]
fn include_escaping_the_root() {
    let d = read_with(
        &[("scene/main.mgf", b"i ../../x.mgf\n"), ("x.mgf", b"")],
        &MgfOptions::default(),
    )
    .unwrap_err()
    .at;
    assert_error(&d, "main.mgf", 1, "escapes the scene root");
    // One level up stays inside the uploaded set, and is named relative to main's folder.
    let l = read_with(
        &[
            ("scene/main.mgf", b"i ./../lib/x.mgf\n"),
            ("lib/x.mgf", b"\nfoo\n"),
        ],
        &MgfOptions::default(),
    )
    .unwrap();
    let w = warnings(&l, "unknown entity 'foo'");
    assert_eq!((w[0].file.as_str(), w[0].line), ("../lib/x.mgf", 2));
}

#[test]
fn include_depth_is_limited() {
    let opts = MgfOptions {
        max_include_depth: 3,
        ..MgfOptions::default()
    };
    let files: Vec<(String, Vec<u8>)> = (0..6)
        .map(|k| {
            (
                format!("f{k}.mgf"),
                format!("i f{}.mgf\n", k + 1).into_bytes(),
            )
        })
        .collect();
    let refs: Vec<(&str, &[u8])> = files
        .iter()
        .map(|(p, c)| (p.as_str(), c.as_slice()))
        .collect();
    let d = read_with(&refs, &opts).unwrap_err().at;
    assert_error(&d, "f3.mgf", 1, "includes nested more than 3 deep");
}

#[test]
fn errors_in_included_files_name_that_file() {
    let d = read_with(
        &[
            ("main.mgf", b"# header\ni parts/p.mgf -t 1 0 0\n"),
            ("parts/p.mgf", b"v a =\n\n  p 1 2 three\n"),
        ],
        &MgfOptions::default(),
    )
    .unwrap_err()
    .at;
    assert_error(
        &d,
        "parts/p.mgf",
        3,
        "p: argument 3 ('three') is not a number",
    );
}

// ------------------------------------------------------------------ geometry

#[test]
fn degenerate_zero_area_face_is_skipped_with_a_warning() {
    let l = loads(&format!("{TRI}f a a b\nf a b c\n"));
    assert_eq!(l.scene.surfaces.len(), 1);
    let w = warnings(&l, "skipped (degenerate)");
    assert_eq!(w.len(), 1);
    assert_eq!((w[0].file.as_str(), w[0].line), ("main.mgf", 7));
    assert!(w[0].message.starts_with("f: polygon skipped (degenerate)"));
}

#[test]
fn collinear_face_is_skipped_with_a_warning() {
    let l = loads(&format!("{TRI}v d =\n p 2 0 0\nf a b d\nf a b c\n"));
    assert_eq!(l.scene.surfaces.len(), 1);
    let w = warnings(&l, "skipped (degenerate)");
    assert_eq!(w.len(), 1);
    assert_eq!(w[0].line, 9);
}

#[test]
fn negative_sphere_radius_is_inward_and_zero_is_an_error() {
    let l = loads("v c =\n p 1 2 3\nsph c -2\n");
    assert_eq!(
        l.scene.surfaces[0].shape,
        Shape::Sphere {
            center: glam::DVec3::new(1.0, 2.0, 3.0),
            radius: 2.0,
            inward: true
        }
    );
    let d = error("v c =\n p 1 2 3\nsph c 0\n");
    assert_error(&d, "main.mgf", 3, "sph: radius must not be 0");
    let d = error("v c =\n p 1 2 3\ncyl c 1 c\n");
    assert_error(
        &d,
        "main.mgf",
        3,
        "cyl: end vertices 'c' and 'c' are at the same position",
    );
}

#[test]
fn cone_radii_must_share_a_sign() {
    let d = error("v a =\n p 0 0 0\nv b =\n p 0 0 1\ncone a 1 b -1\n");
    assert_error(
        &d,
        "main.mgf",
        5,
        "cone: radii 1 and -1 have different signs",
    );
    let d = error("v a =\n p 0 0 0\nv b =\n p 0 0 1\ncone a 0 b 0\n");
    assert_error(&d, "main.mgf", 5, "cone: both radii are 0");
    let l = loads("v a =\n p 0 0 0\nv b =\n p 0 0 1\ncone a -1 b -0.5\n");
    assert!(matches!(
        l.scene.surfaces[0].shape,
        Shape::Cone { inward: true, .. }
    ));
}

#[test]
fn ring_and_torus_need_a_normal_and_ordered_radii() {
    let d = error("v c =\n p 0 0 0\nring c 0 1\n");
    assert_error(&d, "main.mgf", 3, "ring: centre vertex 'c' has no normal");
    let d = error("v c =\n p 0 0 0\ntorus c 1 2\n");
    assert_error(&d, "main.mgf", 3, "torus: centre vertex 'c' has no normal");
    let d = error("v c =\n p 0 0 0\n n 0 0 1\nring c 2 1\n");
    assert_error(
        &d,
        "main.mgf",
        4,
        "ring: radii 2 and 1 must satisfy 0 <= rmin < rmax",
    );
    let d = error("v c =\n p 0 0 0\n n 0 0 1\ntorus c -1 2\n");
    assert_error(&d, "main.mgf", 4, "torus: radii -1 and 2 must satisfy");
}

#[test]
fn prism_needs_a_length_and_an_area() {
    let d = error(&format!("{TRI}prism a b c 0\n"));
    assert_error(&d, "main.mgf", 7, "prism: length 0 is (nearly) 0");
    let d = error(&format!("{TRI}prism a b a 1\n"));
    assert_error(&d, "main.mgf", 7, "prism: the base face has zero area");
    let d = error(&format!("{TRI}prism a b 1\n"));
    assert_error(
        &d,
        "main.mgf",
        7,
        "prism: needs at least 3 vertices and a length",
    );
}

#[test]
fn huge_coordinates_error_cleanly() {
    // 1e300 is a finite number, so it parses; geometry that far out is refused, because
    // its areas would overflow.
    let d = error("v a =\n p 1e300 0 0\nv b =\n p 0 1 0\nv c =\n p 0 0 1\nf a b c\n");
    assert_error(&d, "main.mgf", 7, "f: vertex 'a' lies at");
    assert!(d.message.contains("beyond the 1e100 m coordinate limit"));
    let d = error("v c =\n p 0 0 0\nsph c 1e300\n");
    assert_error(&d, "main.mgf", 3, "sph: radius");
    // Large but sane coordinates load.
    let l = loads("v a =\n p 1e50 0 0\nv b =\n p 0 1e50 0\nv c =\n p 0 0 1e50\nf a b c\n");
    assert!(l.scene.total_area().is_finite());
}

#[test]
fn partial_vertex_normals_are_dropped_with_one_warning_per_file() {
    let l = loads(&format!(
        "{TRI}v d =\n p 1 1 0\n n 0 0 1\nf a b d\nf b c d\n"
    ));
    assert_eq!(warnings(&l, "some but not all vertices").len(), 1);
    for s in &l.scene.surfaces {
        let Shape::Polygon(p) = &s.shape else {
            panic!()
        };
        assert!(p.normals.is_none());
    }
}

// ------------------------------------------------------------------ lexical

#[test]
fn line_of_100_mb_errors_fast() {
    let mut big = b"f ".to_vec();
    big.resize(100 << 20, b'a');
    let t = Instant::now();
    let d = read_with(&[("main.mgf", &big)], &MgfOptions::default())
        .unwrap_err()
        .at;
    let dt = t.elapsed().as_secs_f64();
    assert_error(&d, "main.mgf", 1, "line too long");
    println!("100 MB line refused in {dt:.3} s");
    // Continuation lines count toward the same logical line.
    let mut cont = Vec::new();
    for _ in 0..20 {
        cont.extend_from_slice(b"# ");
        cont.resize(cont.len() + (1 << 20), b'x');
        cont.extend_from_slice(b"\\\n");
    }
    let d = read_with(&[("main.mgf", &cont)], &MgfOptions::default())
        .unwrap_err()
        .at;
    assert_error(&d, "main.mgf", 1, "line too long");
}

#[test]
fn empty_file_is_an_empty_scene_with_a_warning() {
    for text in ["", "\n\n", "# only a comment\n"] {
        let l = loads(text);
        assert!(l.scene.surfaces.is_empty());
        let w = warnings(&l, "no surfaces");
        assert_eq!(w.len(), 1);
        assert_eq!((w[0].file.as_str(), w[0].line), ("main.mgf", 0));
    }
}

#[test]
fn binary_garbage_is_not_text() {
    // A deterministic xorshift byte stream, NUL bytes and invalid UTF-8 included.
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let bytes: Vec<u8> = (0..4096)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 32) as u8
        })
        .collect();
    let d = read_with(&[("main.mgf", &bytes)], &MgfOptions::default())
        .unwrap_err()
        .at;
    assert!(d.message.contains("not text"), "{d}");
    let d = read_with(
        &[("main.mgf", b"v a =\n p 0\x00 0 0\n")],
        &MgfOptions::default(),
    )
    .unwrap_err()
    .at;
    assert_error(&d, "main.mgf", 2, "not text: control character 0x00");
    let d = read_with(&[("main.mgf", b"o caf\xe9\n")], &MgfOptions::default())
        .unwrap_err()
        .at;
    assert_error(&d, "main.mgf", 1, "not text: invalid UTF-8");
    // Latin-1 inside comments is fine.
    assert!(read_with(&[("main.mgf", b"# caf\xe9\n")], &MgfOptions::default()).is_ok());
}

#[test]
fn unknown_entity_warns_once_per_file() {
    let l = loads("foo 1 2\nfoo 3\n#bar\nfoo\n");
    let w = warnings(&l, "unknown entity 'foo'");
    assert_eq!(w.len(), 1);
    assert_eq!(w[0].line, 1);
    assert_eq!(warnings(&l, "unknown entity '#bar'").len(), 1);
}

#[test]
fn ies_is_skipped_with_a_warning() {
    let l = loads("ies lamp.ies -m 2\nies other.ies\n");
    let w = warnings(&l, "unsupported");
    assert_eq!(w.len(), 1);
    assert_eq!(w[0].line, 1);
}

#[test]
fn line_endings_and_continuations_keep_line_numbers() {
    // CR LF, lone CR and a continued line (physical lines 4-5): the error is reported at
    // the line the logical line starts on.
    let text = b"v a =\r\n p 0 0 0\rv b =\n p 1 \\\n 0 zz\n";
    let d = read_with(&[("main.mgf", text)], &MgfOptions::default())
        .unwrap_err()
        .at;
    assert_error(&d, "main.mgf", 4, "p: argument 3 ('zz') is not a number");
}

#[test]
fn main_file_paths_are_checked() {
    let src = source(&[("main.mgf", b"")]);
    let e = read_source("/main.mgf", &src, &MgfOptions::default()).unwrap_err();
    assert!(e.at.message.contains("absolute"));
    let e = read_source("../main.mgf", &src, &MgfOptions::default()).unwrap_err();
    assert!(e.at.message.contains("escapes"));
    let e = read_source("missing.mgf", &src, &MgfOptions::default()).unwrap_err();
    assert_error(&e.at, "missing.mgf", 0, "cannot open");
}

#[test]
fn surface_names_stay_short_under_deep_or_long_objects() {
    let long = "n".repeat(100_000);
    let mut text = format!("{TRI}o {long}\nf a b c\no\n");
    for _ in 0..50_000 {
        text.push_str("o deep\nf a b c\n");
    }
    for _ in 0..50_000 {
        text.push_str("o\n");
    }
    let t = Instant::now();
    let l = loads(&text);
    println!("50,000 nested objects read in {:?}", t.elapsed());
    assert_eq!(l.scene.surfaces.len(), 50_001);
    for s in &l.scene.surfaces {
        assert!(s.name.len() <= 300, "{} bytes", s.name.len());
    }
    assert!(l.scene.surfaces[1].name == "deep");
    assert!(l.scene.surfaces[50_000].name.starts_with("…/deep/deep"));
}

#[test]
fn empty_arrays_cannot_loop_forever() {
    // Each array is within max_surfaces, but together they would run for hours.
    let opts = MgfOptions {
        max_surfaces: 100_000,
        ..MgfOptions::default()
    };
    let text = "xf -a 100000 -t 0 0 0\nxf\n".repeat(1000);
    let t = Instant::now();
    let d = read_with(&[("main.mgf", text.as_bytes())], &opts)
        .unwrap_err()
        .at;
    assert!(d.message.contains("the scene expands to more than"), "{d}");
    println!("refused in {:?}", t.elapsed());
}
