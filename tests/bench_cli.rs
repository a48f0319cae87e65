//! `photonstore bench` at a tiny size: the JSON report has every key the benchmark issue
//! names, each finite and positive (no timing is asserted: figures vary with the machine).

mod common;

use std::process::Command;

#[test]
fn bench_reports_every_required_key() {
    let out =
        std::env::temp_dir().join(format!("photonstore-bench-cli-{}.json", std::process::id()));
    let root = common::root();
    let reference = common::shared_root().join("refs/cornell_cam1.exr");
    let shared_scene = common::shared_root().join("scenes/cornell-box/cornell.mgf");
    // The reference was made from the shared Cornell box (our own conversion in scenes/
    // differs in its emission units).
    let with_reference = reference.exists() && shared_scene.exists();
    let scene = if with_reference {
        shared_scene
    } else {
        root.join("scenes/cornell-measured.mgf")
    };
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_photonstore"));
    if with_reference {
        cmd.arg("bench").arg("--reference").arg(&reference);
    } else {
        common::skip(&format!(
            "the new-view series: {} is absent",
            reference.display()
        ));
        cmd.arg("bench");
    }
    let run = cmd
        .args([
            "--photons",
            "20000",
            "--reps",
            "1",
            "--ceiling-rays",
            "20000",
        ])
        .arg("--scene")
        .arg(&scene)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run photonstore bench");
    assert!(
        run.status.success(),
        "bench failed: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    let table = String::from_utf8_lossy(&run.stdout);
    assert!(table.contains("ceiling"), "no table: {table}");
    let text = std::fs::read_to_string(&out).expect("the JSON report");
    let _ = std::fs::remove_file(&out);
    let v: serde_json::Value = serde_json::from_str(&text).expect("valid JSON");
    for key in [
        "threads",
        "ceiling_rays_per_s",
        "trace_photons_per_s",
        "trace_rays_per_s",
        "reconstruct_s_per_mhit",
        "mesh_s_per_mhit",
        "render_ms_512_1spp",
        "render_ms_512_16spp",
        "bytes_per_hit",
        "solution_bytes",
        "export_ms",
        "export_bytes",
        "export_triangles",
        "peak_rss_bytes",
        "pipeline_s",
    ] {
        let x = v[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{key} missing or not a number in {text}"));
        assert!(x.is_finite() && x > 0.0, "{key} = {x}");
    }
    // The directional-irradiance keys exist; null while D grids are not built (the Cornell
    // box has no glossy part anyway).
    for key in ["reconstruct_d_s_per_mhit", "mesh_d_s_per_mhit"] {
        assert!(
            v.get(key).is_some_and(|x| x.is_null()),
            "{key}: {:?}",
            v.get(key)
        );
    }
    assert_eq!(v["bytes_per_hit"].as_f64(), Some(16.0));
    // The new-view series: the reference camera at 1, 4 and 16 spp, each timed and scored
    // (about 0.10 at these 20,000 photons).
    let series = v["new_view"].as_array().expect("new_view");
    if with_reference {
        let spp: Vec<u64> = series.iter().filter_map(|p| p["spp"].as_u64()).collect();
        assert_eq!(spp, [1, 4, 16]);
        for p in series {
            let (ms, rel) = (p["render_ms"].as_f64(), p["relative_rmse"].as_f64());
            assert!(
                ms.is_some_and(|x| x.is_finite() && x > 0.0)
                    && rel.is_some_and(|x| x.is_finite() && x > 0.0 && x < 0.3),
                "{p}"
            );
        }
        assert!(table.contains("new view vs reference"));
    } else {
        assert!(series.is_empty());
    }
    assert!(v["machine"]["cores"].as_u64().is_some_and(|c| c >= 1));
    for phase in ["trace", "reconstruct_mesh", "render"] {
        assert!(
            v["peak_rss_per_phase"][phase]
                .as_u64()
                .is_some_and(|b| b > 0),
            "{phase}"
        );
    }
}

#[test]
fn bench_names_a_reference_without_its_camera() {
    let dir = std::env::temp_dir().join(format!("photonstore-bench-ref-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let exr = dir.join("lonely.exr");
    std::fs::write(&exr, b"not an exr").unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_photonstore"))
        .args(["bench", "--photons", "1000", "--reps", "1", "--reference"])
        .arg(&exr)
        .output()
        .expect("run photonstore bench");
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    assert!(err.contains("lonely.json"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
