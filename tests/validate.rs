//! The cheap version of `photonstore validate` (docs/validation/cornell.json): three of the
//! Cornell set's cameras (a contact line, a grazing view along a wall, one drawn at random),
//! small images, references rendered here at low spp, and both ways of treating direct
//! light scored against them. The committed tables (docs/validation/cornell.md) run the
//! whole set at full size.

mod common;

use photonstore::tools::validate::{
    MethodReport, ValidationCamera, method_params, read_set, references, score_method,
};

/// Side of the test's images, pixels.
const SIZE: u32 = 48;
/// Samples per pixel of each of the two references.
const REFERENCE_SPP: u32 = 64;
/// Photons of each solve.
const PHOTONS: u64 = 300_000;

fn score(methods: &[&str]) -> Option<Vec<MethodReport>> {
    common::shared("scenes/cornell-box/cornell.mgf")?;
    let mut set = read_set(&common::crate_path("docs/validation/cornell.json")).unwrap();
    set.width = SIZE;
    set.height = SIZE;
    let names = ["contact", "grazing", "random-02"];
    let cameras: Vec<&ValidationCamera> = names
        .iter()
        .map(|n| set.cameras.iter().find(|c| c.name == *n).unwrap())
        .collect();
    let scene = common::load_path(&common::crate_path(&set.scene));
    let dir = common::TempDir::new("validate-refs");
    let refs: Vec<_> = cameras
        .iter()
        .map(|c| references(dir.path(), &set, &scene, c, REFERENCE_SPP, &mut |_| {}).unwrap())
        .collect();
    let mut out = Vec::new();
    for method in methods {
        let params = method_params(method, &Default::default()).unwrap();
        let work = common::temp_path(&format!("validate-solve-{method}"));
        let (report, images) = score_method(
            &scene,
            &set,
            &cameras,
            &refs,
            method,
            &params,
            PHOTONS,
            4,
            1,
            &work,
            &mut |_| {},
        )
        .unwrap();
        assert_eq!(images.len(), 3);
        for c in &report.cameras {
            eprintln!(
                "{method} {}: rel RMSE {:.4} (nc {:.4}), blocks {:.4} (nc {:.4}), mean ratio {:.4}, p1/p99 {:.3}/{:.3}",
                c.name,
                c.rel_rmse,
                c.rel_rmse_nc,
                c.block_rel_rmse,
                c.block_rel_rmse_nc,
                c.mean_ratio,
                c.block_ratio_p01,
                c.block_ratio_p99
            );
        }
        out.push(report);
    }
    Some(out)
}

/// Exact direct light lands near the references on every camera (the image means within
/// 5%, the 4x4 blocks within 25% noise-corrected: measured 1.8% and 13% at the contact
/// line, the worst of the three), the paper's density estimate within twice that, and exact
/// direct light's worst camera at most 0.7 of the density estimate's (measured 0.4).
#[test]
fn three_cornell_cameras_score_within_bounds_for_both_methods() {
    let Some(reports) = score(&["density", "exact"]) else {
        return;
    };
    let (density, exact) = (&reports[0], &reports[1]);
    for (m, mean, blocks) in [(density, 0.25, 0.6), (exact, 0.05, 0.25)] {
        for c in &m.cameras {
            assert!(
                (c.mean_ratio - 1.0).abs() < mean,
                "{} {}: mean ratio {}",
                m.method,
                c.name,
                c.mean_ratio
            );
            assert!(
                c.block_rel_rmse_nc < blocks,
                "{} {}: 4x4 block rel RMSE {}",
                m.method,
                c.name,
                c.block_rel_rmse_nc
            );
        }
    }
    assert!(
        exact.block_rel_rmse_nc.worst < 0.7 * density.block_rel_rmse_nc.worst,
        "exact {:?} against density {:?}",
        exact.block_rel_rmse_nc,
        density.block_rel_rmse_nc
    );
}
