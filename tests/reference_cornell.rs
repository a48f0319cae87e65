//! The reference path tracer against the independent Mitsuba reference of the Cornell box
//! (`../shared/refs/cornell_cam1.exr`, noise 0.0056 relative RMSE).

mod common;

use photonstore::pipeline::render::Image;
use photonstore::pipeline::render::image::relative_rmse;
use photonstore::reference::{ReferenceParams, render_reference};
use photonstore::scene::Camera;

fn refs() -> Option<(photonstore::scene::Scene, Image)> {
    let scene = common::shared("scenes/cornell-box/cornell.mgf")?;
    let reference = common::shared("refs/cornell_cam1.exr")?;
    let s = common::load_path(&scene);
    let r = Image::from_exr(&std::fs::read(reference).unwrap()).unwrap();
    Some((s, r))
}

fn camera() -> Camera {
    common::cornell_camera(256, 256)
}

/// At 16 and 64 spp the path tracer's own noise dominates; its relative RMSE against the
/// reference must match what pure noise predicts (it falls like 1/sqrt(spp)) and the
/// channel means must agree within 2 % (a bias, e.g. a missing MIS weight or a wrong light
/// pdf, shows as a mean offset that does not average out).
#[test]
fn reference_tracer_matches_the_mitsuba_cornell_box() {
    let Some((scene, r)) = refs() else { return };
    let run = |spp, seed| {
        render_reference(
            &scene,
            &camera(),
            ReferenceParams {
                spp,
                seed,
                ..Default::default()
            },
        )
        .unwrap()
    };
    let (a, st) = run(16, 1);
    let (b, _) = run(64, 2);
    assert_eq!(st.capped, 0);
    assert_eq!(st.non_finite, 0);
    assert!(
        a.pixels
            .iter()
            .flatten()
            .all(|v| v.is_finite() && *v >= 0.0)
    );
    let ea = relative_rmse(&a, &r).unwrap();
    let eb = relative_rmse(&b, &r).unwrap();
    eprintln!(
        "rel RMSE 16 spp {ea:.4}, 64 spp {eb:.4}, means {:?} vs {:?}",
        b.mean(),
        r.mean()
    );
    // Noise: error^2 ~ c / spp + floor^2 (floor = the reference's 0.0056 plus any bias).
    // Four times the samples must roughly halve the error (ratio 2 for pure noise).
    assert!(
        ea / eb > 1.6,
        "error does not fall like noise: {ea} -> {eb}"
    );
    // Extrapolated floor sqrt((16 eb^2 - 4 ea^2) / 12) must be within the reference noise
    // plus a small allowance.
    let floor2 = (16.0 * eb * eb - 4.0 * ea * ea) / 12.0;
    assert!(
        floor2 < 0.02f64.powi(2),
        "bias floor {}",
        floor2.max(0.0).sqrt()
    );
    let (ma, mr) = (b.mean(), r.mean());
    for c in 0..3 {
        assert!(
            (ma[c] / mr[c] - 1.0).abs() < 0.02,
            "channel {c}: mean {} vs {}",
            ma[c],
            mr[c]
        );
    }
}
