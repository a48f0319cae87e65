//! Every subcommand as a user runs it, one test each, with cameras whose coordinates are
//! negative (`--eye -200,273,-800`): clap must take them as values, not as flags. Small
//! budgets: these check the commands, not the figures.

mod common;

use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

const CORNELL: &str = "scenes/cornell-measured.mgf";
/// A view of the Cornell box from the left of the reference camera: every vector has a
/// negative component, the eye's first.
const VIEW: [&str; 6] = [
    "--eye",
    "-200,273,-800",
    "--look",
    "278,-1.5e1,0",
    "--up",
    "-0.1,1,0",
];

fn photonstore(args: &[&str], extra: &[&Path]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_photonstore"))
        .current_dir(common::root())
        .args(args)
        .args(extra)
        .output()
        .expect("run photonstore")
}

fn ok(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or(Value::Null)
}

fn solved(tag: &str) -> common::TempDir {
    let dir = common::TempDir::new(tag);
    ok(&photonstore(
        &["solve", CORNELL, "--photons", "20000", "--quiet", "--out"],
        &[dir.path()],
    ));
    dir
}

#[test]
fn info_and_convert_describe_and_rewrite_a_scene() {
    let info = ok(&photonstore(&["info", CORNELL], &[]));
    assert_eq!(info["lights"].as_array().map(Vec::len), Some(1));
    let out = common::TempDir::new("cli-convert");
    std::fs::create_dir_all(out.path()).unwrap();
    let json = out.path().join("cornell.json");
    ok(&photonstore(&["convert", CORNELL, "--out"], &[&json]));
    let again = ok(&photonstore(&["info"], &[&json]));
    assert_eq!(again["surfaces"], info["surfaces"]);
}

#[test]
fn trace_adds_a_batch_to_a_hit_store() {
    let dir = common::TempDir::new("cli-trace");
    let first = ok(&photonstore(
        &["trace", CORNELL, "--photons", "5000", "--out"],
        &[dir.path()],
    ));
    let second = ok(&photonstore(
        &["trace", CORNELL, "--photons", "5000", "--out"],
        &[dir.path()],
    ));
    assert_eq!(first["emitted"][0], 5000);
    assert_eq!(second["emitted"][0], 10000);
}

#[test]
fn solve_then_refine_publishes_two_versions() {
    let dir = solved("cli-refine");
    let st = ok(&photonstore(
        &["refine", "--photons", "10000", "--quiet"],
        &[dir.path()],
    ));
    assert_eq!(st["version"], 2);
    assert_eq!(st["photons"], 30000);
}

#[test]
fn render_takes_negative_coordinates_from_a_solution_and_on_the_fly() {
    let dir = solved("cli-render");
    let png = dir.path().join("view.png");
    let mut args = vec!["render", "--width", "24", "--height", "16", "--spp", "1"];
    args.extend(VIEW);
    args.extend(["--out"]);
    ok(&photonstore(
        &args,
        &[&png, Path::new("--solution"), dir.path()],
    ));
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (24, 16));
    // On the fly, EXR: the same camera gives the same pixels as the stored solution with
    // the same photons and seed.
    let exr = dir.path().join("fly.exr");
    let mut fly = vec![
        "render",
        CORNELL,
        "--photons",
        "20000",
        "--quiet",
        "--width",
        "24",
        "--height",
        "16",
        "--spp",
        "1",
    ];
    fly.extend(VIEW);
    fly.extend(["--out"]);
    ok(&photonstore(&fly, &[&exr]));
    let stored = dir.path().join("stored.exr");
    ok(&photonstore(
        &args,
        &[&stored, Path::new("--solution"), dir.path()],
    ));
    let cmp = ok(&photonstore(&["compare"], &[&exr, &stored]));
    assert_eq!(cmp["relative_rmse"].as_f64(), Some(0.0), "{cmp}");
}

#[test]
fn compare_reports_the_error_of_two_images() {
    let dir = solved("cli-compare");
    let (a, b) = (dir.path().join("a.exr"), dir.path().join("b.exr"));
    for (out, spp) in [(&a, "1"), (&b, "4")] {
        let mut args = vec!["render", "--width", "16", "--height", "16", "--spp", spp];
        args.extend(VIEW);
        args.push("--out");
        ok(&photonstore(
            &args,
            &[out, Path::new("--solution"), dir.path()],
        ));
    }
    let cmp = ok(&photonstore(&["compare"], &[&a, &b]));
    let rel = cmp["relative_rmse"].as_f64().unwrap();
    assert!(rel.is_finite() && rel > 0.0 && rel < 1.0, "{cmp}");
}

#[test]
fn reference_renders_a_negative_camera() {
    let dir = common::TempDir::new("cli-reference");
    std::fs::create_dir_all(dir.path()).unwrap();
    let out = dir.path().join("ref.exr");
    let mut args = vec![
        "reference",
        CORNELL,
        "--spp",
        "2",
        "--width",
        "12",
        "--height",
        "8",
        "--quiet",
    ];
    args.extend(VIEW);
    args.push("--out");
    let st = ok(&photonstore(&args, &[&out]));
    assert!(st.is_object(), "{st}");
    let img = photonstore::service::render::Image::from_exr(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!((img.width, img.height), (12, 8));
}

#[test]
fn converge_runs_a_tiny_study_and_plots_it_as_svg() {
    let dir = common::TempDir::new("cli-converge");
    std::fs::create_dir_all(dir.path()).unwrap();
    let (report, plot) = (dir.path().join("r.json"), dir.path().join("r.svg"));
    let mut args = vec![
        "converge",
        CORNELL,
        "--photons",
        "2e3,4e3",
        "--spp",
        "1",
        "--curve-spp",
        "1",
        "--reference-spp",
        "2",
        "--width",
        "8",
        "--height",
        "8",
        "--quiet",
    ];
    args.extend(VIEW);
    ok(&photonstore(
        &args,
        &[Path::new("--out"), &report, Path::new("--plot"), &plot],
    ));
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["points"].as_array().map(Vec::len), Some(2));
    assert_eq!(r["camera"]["eye"][0], -200.0);
    assert!(std::fs::read_to_string(&plot).unwrap().starts_with("<svg"));
}

#[test]
fn a_bad_vector_is_refused_with_its_text() {
    let out = photonstore(
        &[
            "render", CORNELL, "--eye", "-1,2", "--look", "0,0,0", "--out", "x.png",
        ],
        &[],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("-1,2") && err.contains("three"), "{err}");
}
