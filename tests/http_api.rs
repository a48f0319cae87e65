//! The service end to end: a real server process, a real SQLite file, real HTTP.

mod common;

use std::collections::BTreeSet;

use common::server::{CORNELL, CORNELL_CAM, Server, exr, temp_data};
use reqwest::Method;
use serde_json::Value;

#[test]
fn a_scene_goes_from_upload_to_images_to_refinement_to_deletion() {
    let srv = Server::start(&temp_data("lifecycle"), &[]);
    let id = srv.post_mgf(CORNELL, "photons=200000&name=cornell");
    let v1 = srv.wait_version(&id, 1);
    assert_eq!(v1["photons"], 200_000);
    assert_eq!(v1["name"], "cornell");
    assert_eq!(v1["lights"][0]["name"], "light");
    assert_eq!(v1["lights"][0]["photons_emitted"], 200_000);
    assert!(v1["content_hash"].as_str().unwrap().starts_with("fnv1a64:"));
    assert!(v1["storage_bytes"]["hits"].as_u64().unwrap() > 0);
    assert!(v1["seconds"]["trace"].as_f64().unwrap() > 0.0);
    assert!(v1["left_out"].is_array());
    let (s, list) = srv.get_json("/scenes");
    assert_eq!(s, 200);
    assert_eq!(list["scenes"].as_array().unwrap().len(), 1);

    // PNG: decodes, has the asked size and is not flat.
    let png_path = format!("/scenes/{id}/image?{CORNELL_CAM}&width=64&height=48&spp=1");
    let r = srv.http.get(srv.url(&png_path)).send().unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(r.headers()["content-type"], "image/png");
    let etag = r.headers()["etag"].to_str().unwrap().to_string();
    assert_eq!(r.headers()["x-photonstore-cache"], "miss");
    let body1 = r.bytes().unwrap();
    let png = image::load_from_memory(&body1).unwrap().to_rgb8();
    assert_eq!(png.dimensions(), (64, 48));
    let distinct: BTreeSet<[u8; 3]> = png.pixels().map(|p| p.0).collect();
    assert!(distinct.len() > 50, "only {} colours", distinct.len());
    // Same version and camera: 304.
    let r = srv
        .http
        .get(srv.url(&png_path))
        .header("If-None-Match", &etag)
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 304);
    // The same request again comes from the image cache; the same camera asked differently
    // (the default seed spelled out, parameters reordered) renders anew, and rendering is
    // deterministic, so all three bodies are equal byte for byte.
    let r = srv.http.get(srv.url(&png_path)).send().unwrap();
    assert_eq!(r.headers()["x-photonstore-cache"], "hit");
    assert_eq!(r.bytes().unwrap(), body1);
    let again = format!("/scenes/{id}/image?spp=1&seed=1&height=48&width=64&{CORNELL_CAM}");
    let r = srv.http.get(srv.url(&again)).send().unwrap();
    assert_eq!(r.headers()["x-photonstore-cache"], "miss");
    assert_eq!(r.bytes().unwrap(), body1);

    // EXR: linear radiance, the light brighter than the walls.
    let exr_path = format!("/scenes/{id}/image?{CORNELL_CAM}&width=64&height=64&spp=1&format=exr");
    let (s, b) = srv.get_bytes(&exr_path);
    assert_eq!(s, 200);
    let img1 = exr(&b);
    assert_eq!((img1.width, img1.height), (64, 64));
    let mean = img1.mean();
    assert!(mean.iter().all(|&c| c > 0.0 && c.is_finite()), "{mean:?}");
    let peak = img1.pixels.iter().map(|p| p[0]).fold(0.0f32, f32::max);
    assert!(f64::from(peak) > 5.0 * mean[0], "peak {peak} mean {mean:?}");
    // Uncompressed by default (12 bytes a pixel plus the header); every compression asked
    // for gives the same pixels in other bytes.
    assert!(b.len() >= 64 * 64 * 12, "{} bytes", b.len());
    for c in ["none", "rle", "zip", "piz"] {
        let (s, bc) = srv.get_bytes(&format!("{exr_path}&compression={c}"));
        assert_eq!(s, 200, "compression {c}");
        assert_eq!(exr(&bc).pixels, img1.pixels, "compression {c}");
        assert_eq!(bc == b, c == "none", "compression {c}");
    }

    // Debug views render too.
    for view in ["irradiance", "hits", "mesh"] {
        let (s, b) = srv.get_bytes(&format!(
            "/scenes/{id}/image?{CORNELL_CAM}&width=32&height=32&spp=1&view={view}"
        ));
        assert_eq!(s, 200, "view {view}");
        assert!(image::load_from_memory(&b).is_ok());
    }

    // Refine: a new version with twice the photons; the old one stays servable meanwhile.
    let (s, q) = srv.send_json(
        Method::POST,
        &format!("/scenes/{id}/photons"),
        r#"{"count": 200000}"#,
    );
    assert_eq!(s, 202, "{q}");
    assert_eq!(q["photons_requested"], 400_000);
    let (s, _) = srv.get_bytes(&exr_path);
    assert_eq!(s, 200, "the previous version is served while refining");
    let v2 = srv.wait_version(&id, 2);
    assert_eq!(v2["photons"], 400_000);
    let (s, b) = srv.get_bytes(&exr_path);
    assert_eq!(s, 200);
    let img2 = exr(&b);
    assert_ne!(img1.pixels, img2.pixels, "the refined image differs");
    if let (Some(e1), Some(e2)) = (v1["error_estimate"].as_f64(), v2["error_estimate"].as_f64()) {
        assert!(e2 < e1, "error estimate {e1} -> {e2}");
    }
    let (s, c) = srv.get_json(&format!("/scenes/{id}/convergence"));
    assert_eq!(s, 200);
    let pts = c["versions"].as_array().unwrap();
    assert_eq!(pts.len(), 2);
    assert!(pts[1]["seconds"].as_f64() > pts[0]["seconds"].as_f64());

    // Delete: rows and files go.
    let r = srv
        .http
        .delete(srv.url(&format!("/scenes/{id}")))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 204);
    assert_eq!(srv.get_json(&format!("/scenes/{id}")).0, 404);
    assert!(!srv.data.join("scenes").join(&id).exists());
}

#[test]
fn relighting_doubles_the_radiance_without_tracing() {
    let srv = Server::start(&temp_data("relight"), &[]);
    let id = srv.post_mgf(CORNELL, "photons=200000");
    let v1 = srv.wait_version(&id, 1);
    let path = format!("/scenes/{id}/image?{CORNELL_CAM}&width=48&height=48&spp=1&format=exr");
    let a = exr(&srv.get_bytes(&path).1);
    let (s, r) = srv.send_json(
        Method::PATCH,
        &format!("/scenes/{id}/lights/light"),
        r#"{"scale": 2}"#,
    );
    assert_eq!(s, 202, "{r}");
    let v2 = srv.wait_version(&id, 2);
    assert_eq!(v2["photons"], v1["photons"], "no photons traced");
    assert_eq!(v2["storage_bytes"]["hits"], v1["storage_bytes"]["hits"]);
    assert_eq!(v2["lights"][0]["scale"], 2.0);
    let p1 = v1["lights"][0]["power"][0].as_f64().unwrap();
    let p2 = v2["lights"][0]["power"][0].as_f64().unwrap();
    assert!((p2 / p1 - 2.0).abs() < 1e-9);
    let b = exr(&srv.get_bytes(&path).1);
    let peak = a.pixels.iter().map(|p| p[1]).fold(0.0f32, f32::max);
    let (mut emitter, mut lit) = (0, 0);
    for (pa, pb) in a.pixels.iter().zip(&b.pixels) {
        for c in 0..3 {
            if pa[c] > 1e-3 * peak {
                let ratio = pb[c] / pa[c];
                assert!(
                    (ratio - 2.0).abs() < 0.02,
                    "ratio {ratio} at {pa:?} -> {pb:?}"
                );
            }
        }
        if pa[1] > 0.5 * peak {
            emitter += 1;
        } else if pa[1] > 1e-3 * peak {
            lit += 1;
        }
    }
    assert!(emitter > 0 && lit > 500, "emitter {emitter} lit {lit}");
}

#[test]
fn a_damaged_blob_is_reported_and_the_server_keeps_serving() {
    let srv = Server::start(&temp_data("corrupt"), &[]);
    let bad = srv.post_mgf(CORNELL, "photons=200000");
    let good = srv.post_mgf(CORNELL, "photons=200000&seed=2");
    srv.wait_version(&bad, 1);
    srv.wait_version(&good, 1);
    // Flip bytes in the middle of every function file of one scene.
    let meshes = srv.data.join("scenes").join(&bad).join("meshes");
    let mut n = 0;
    for e in std::fs::read_dir(&meshes).unwrap() {
        let p = e.unwrap().path();
        let mut b = std::fs::read(&p).unwrap();
        let mid = b.len() / 2;
        b[mid] ^= 0x5a;
        b[mid + 1] ^= 0xa5;
        std::fs::write(&p, b).unwrap();
        n += 1;
    }
    assert!(n > 0);
    let (s, e) = srv.get_json(&format!(
        "/scenes/{bad}/image?{CORNELL_CAM}&width=16&height=16&spp=1"
    ));
    assert_eq!(s, 500, "{e}");
    assert_eq!(e["error"]["code"], "corrupt_solution");
    assert!(
        e["error"]["message"].as_str().unwrap().contains(".mesh"),
        "{e}"
    );
    assert_eq!(srv.get_json("/healthz").0, 200);
    let (s, _) = srv.get_bytes(&format!(
        "/scenes/{good}/image?{CORNELL_CAM}&width=16&height=16&spp=1"
    ));
    assert_eq!(s, 200);
}

#[test]
fn the_openapi_document_lists_exactly_the_routes_of_the_router() {
    let srv = Server::start(&temp_data("openapi"), &[]);
    let (s, doc) = srv.get_json("/openapi.json");
    assert_eq!(s, 200);
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."));
    let mut documented = BTreeSet::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for method in item.as_object().unwrap().keys() {
            documented.insert((method.clone(), path.clone()));
        }
    }
    let routed: BTreeSet<(String, String)> = photonstore::http::route_table().into_iter().collect();
    assert_eq!(documented, routed);
    // And each one answers on the live server (not the router's own 404 or 405).
    for (method, path) in &routed {
        let url = srv.url(
            &path
                .replace("{id}", "nope")
                .replace("{name}", "nope")
                .replace("{file}", "nope"),
        );
        let m = Method::from_bytes(method.to_uppercase().as_bytes()).unwrap();
        let r = srv.http.request(m, url).send().unwrap();
        let status = r.status().as_u16();
        let body: Value = r.json().unwrap_or(Value::Null);
        assert_ne!(status, 405, "{method} {path}");
        assert_ne!(body["error"]["code"], "no_route", "{method} {path}");
    }
}

#[test]
fn deleting_a_scene_stops_its_running_job() {
    let data = temp_data("cancel");
    let srv = Server::start(&data, &[]);
    // 1e8 photons: more than a minute of tracing on two cores.
    let id = srv.post_mgf(CORNELL, "photons=100000000");
    let v = srv.wait_for(&id, |v| {
        v["status"] == "tracing" && v["progress"]["fraction"].as_f64().unwrap_or(0.0) > 0.0
    });
    assert_eq!(v["version"], 0);
    let t = std::time::Instant::now();
    let (s, _) = srv.send_json(Method::DELETE, &format!("/scenes/{id}"), "");
    assert_eq!(s, 204);
    // The one worker is free again at once: a small scene queued now is ready long before
    // the deleted scene's tracing could have finished, and its files are gone.
    let small = srv.post_mgf(CORNELL, "photons=20000");
    srv.wait_version(&small, 1);
    let dir = data.join("scenes").join(&id);
    while dir.exists() && t.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    assert!(!dir.exists(), "{} still there", dir.display());
    assert!(
        t.elapsed().as_secs() < 30,
        "the deleted job kept the worker for {:?}",
        t.elapsed()
    );
    let (s, _) = srv.get_json(&format!("/scenes/{id}"));
    assert_eq!(s, 404);
}

#[test]
fn renders_beyond_the_slots_and_the_queue_get_503_with_retry_after() {
    let srv = Server::start(
        &temp_data("busy"),
        &[
            "--render-slots",
            "1",
            "--render-queue",
            "1",
            "--image-cache-bytes",
            "0",
        ],
    );
    let id = srv.post_mgf(CORNELL, "photons=20000");
    srv.wait_version(&id, 1);
    // Six slow renders at once: one runs, one waits, the others are turned away.
    let path = format!("/scenes/{id}/image?{CORNELL_CAM}&width=512&height=512&spp=16");
    let answers: Vec<(u16, Option<String>, String)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..6)
            .map(|_| {
                s.spawn(|| {
                    let r = srv.http.get(srv.url(&path)).send().unwrap();
                    let retry = r
                        .headers()
                        .get("retry-after")
                        .map(|v| v.to_str().unwrap().to_string());
                    (r.status().as_u16(), retry, r.text().unwrap_or_default())
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let ok = answers.iter().filter(|a| a.0 == 200).count();
    let busy: Vec<_> = answers.iter().filter(|a| a.0 == 503).collect();
    assert!(ok >= 1 && ok + busy.len() == 6, "{answers:?}");
    assert!(!busy.is_empty(), "no request was turned away");
    for (_, retry, body) in &busy {
        assert_eq!(retry.as_deref(), Some("1"));
        let v: Value = serde_json::from_str(body).unwrap();
        assert_eq!(v["error"]["code"], "busy", "{v}");
    }
    // Once the burst is over, renders are served again.
    let (s, _) = srv.get_bytes(&format!(
        "/scenes/{id}/image?{CORNELL_CAM}&width=32&height=32"
    ));
    assert_eq!(s, 200);
}

/// The property names of the JSON schema that `doc` gives for `method path`'s `status`
/// answer, following its `$ref`.
fn documented_keys(doc: &Value, method: &str, path: &str, status: &str) -> BTreeSet<String> {
    let schema =
        &doc["paths"][path][method]["responses"][status]["content"]["application/json"]["schema"];
    let name = schema["$ref"]
        .as_str()
        .unwrap_or_else(|| panic!("{method} {path} {status}: no schema reference: {schema}"))
        .trim_start_matches("#/components/schemas/");
    doc["components"]["schemas"][name]["properties"]
        .as_object()
        .unwrap_or_else(|| panic!("schema {name} has no properties"))
        .keys()
        .cloned()
        .collect()
}

fn keys(v: &Value) -> BTreeSet<String> {
    v.as_object().unwrap().keys().cloned().collect()
}

#[test]
fn the_answers_have_exactly_the_shapes_the_openapi_document_gives_them() {
    let srv = Server::start(&temp_data("shapes"), &[]);
    let (_, doc) = srv.get_json("/openapi.json");
    let id = srv.post_mgf(CORNELL, "photons=20000");
    let status = srv.wait_version(&id, 1);
    assert_eq!(
        keys(&status),
        documented_keys(&doc, "get", "/scenes/{id}", "200")
    );
    let (_, health) = srv.get_json("/healthz");
    assert_eq!(
        keys(&health),
        documented_keys(&doc, "get", "/healthz", "200")
    );
    let (_, conv) = srv.get_json(&format!("/scenes/{id}/convergence"));
    assert_eq!(
        keys(&conv),
        documented_keys(&doc, "get", "/scenes/{id}/convergence", "200")
    );
    let (s, queued) = srv.send_json(
        Method::POST,
        &format!("/scenes/{id}/photons"),
        r#"{"count": 20000}"#,
    );
    assert_eq!(s, 202);
    assert_eq!(
        keys(&queued),
        documented_keys(&doc, "post", "/scenes/{id}/photons", "202")
    );
    let (s, err) = srv.get_json("/scenes/nope");
    assert_eq!(s, 404);
    assert_eq!(
        keys(&err),
        documented_keys(&doc, "get", "/scenes/{id}", "404")
    );
    // Every documented query parameter of an image is one the parser knows.
    let params = doc["paths"]["/scenes/{id}/image"]["get"]["parameters"]
        .as_array()
        .unwrap();
    let query: Vec<&str> = params
        .iter()
        .filter(|p| p["in"] == "query")
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    assert!(
        query.contains(&"eye") && query.contains(&"spp"),
        "{query:?}"
    );
    for name in query {
        let (_, e) = srv.get_json(&format!("/scenes/{id}/image?{CORNELL_CAM}&{name}=%01"));
        let message = e["error"]["message"].as_str().unwrap_or("");
        assert!(!message.contains("unknown query"), "{name}: {message}");
    }
}

#[test]
fn the_latest_version_exports_as_glb_and_other_versions_are_refused() {
    let srv = Server::start(&temp_data("export"), &[]);
    let id = srv.post_mgf(CORNELL, "photons=100000&name=cornell");
    srv.wait_version(&id, 1);
    let r = srv
        .http
        .get(srv.url(&format!("/scenes/{id}/export.glb?version=1")))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(r.headers()["content-type"], "model/gltf-binary");
    let glb = r.bytes().unwrap();
    let g = gltf::Gltf::from_slice(&glb).expect("a GLB");
    assert!(
        g.meshes()
            .next()
            .is_some_and(|m| m.primitives().count() > 1)
    );
    let extras = g.document.as_json().asset.extras.as_ref().unwrap().get();
    let extras: Value = serde_json::from_str(extras).unwrap();
    assert_eq!(extras["units"], "metres");
    assert_eq!(extras["version"], 1);
    assert_eq!(extras["exposure"], 1.0);
    // An exposure is baked in; a version that is not stored, a bad exposure, an unknown
    // parameter and an unknown scene are refused with a clear error.
    let (s, half) = srv.get_bytes(&format!("/scenes/{id}/export.glb?exposure=0.5"));
    assert_eq!(s, 200);
    let g = gltf::Gltf::from_slice(&half).expect("a GLB");
    let half_extras = g.document.as_json().asset.extras.as_ref().unwrap().get();
    let half_extras: Value = serde_json::from_str(half_extras).unwrap();
    assert_eq!(half_extras["exposure"], 0.5);
    // COLOR_0 is stored over the file's colour scale, the largest baked channel and at
    // least 1: half the exposure halves it, down to 1.
    let (full_scale, half_scale) = (
        extras["colour_scale"].as_f64().unwrap(),
        half_extras["colour_scale"].as_f64().unwrap(),
    );
    assert!(full_scale > 1.0, "{full_scale}");
    let want = (full_scale * 0.5).max(1.0);
    assert!(
        (half_scale - want).abs() < 1e-6 * want,
        "{half_scale} {full_scale}"
    );
    for (q, status) in [
        ("version=2", 409),
        ("exposure=-1", 400),
        ("exposure=abc", 400),
        ("colour=red", 400),
    ] {
        let (s, body) = srv.get_json(&format!("/scenes/{id}/export.glb?{q}"));
        assert_eq!(s, status, "{q}: {body}");
        assert!(
            body["error"]["message"].as_str().unwrap().len() > 10,
            "{body}"
        );
    }
    let (s, _) = srv.get_json("/scenes/nope/export.glb");
    assert_eq!(s, 404);
}
