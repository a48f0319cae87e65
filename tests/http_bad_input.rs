//! Malformed requests: each is a 4xx with a JSON error that says what is wrong, and the server
//! goes on serving the other scenes.

mod common;

use common::server::{CORNELL, CORNELL_CAM, Server, temp_data};
use reqwest::Method;
use reqwest::blocking::multipart::{Form, Part};
use serde_json::Value;

struct Case {
    what: &'static str,
    method: Method,
    path: String,
    ctype: Option<&'static str>,
    body: Vec<u8>,
    multipart: Option<Form>,
    status: u16,
    says: &'static str,
}

fn case(what: &'static str, method: Method, path: String, status: u16, says: &'static str) -> Case {
    Case {
        what,
        method,
        path,
        ctype: None,
        body: Vec::new(),
        multipart: None,
        status,
        says,
    }
}

fn with(mut c: Case, ctype: &'static str, body: &str) -> Case {
    c.ctype = Some(ctype);
    c.body = body.as_bytes().to_vec();
    c
}

fn mp(mut c: Case, parts: &[(&str, &str)]) -> Case {
    let mut f = Form::new();
    for (name, text) in parts {
        f = f.part(name.to_string(), Part::text(text.to_string()));
    }
    c.multipart = Some(f);
    c
}

/// The status codes the OpenAPI document `doc` lists for `method` on `path` (its query
/// dropped), matching `{...}` template segments against any segment; `None` for a path
/// that no template matches (the router's own 404).
fn documented_statuses(doc: &Value, method: &Method, path: &str) -> Option<Vec<String>> {
    let path = path.split('?').next().unwrap_or(path);
    let segs: Vec<&str> = path.split('/').collect();
    let (_, item) = doc["paths"].as_object()?.iter().find(|(t, _)| {
        let ts: Vec<&str> = t.split('/').collect();
        ts.len() == segs.len()
            && ts
                .iter()
                .zip(&segs)
                .all(|(a, b)| a == b || a.starts_with('{'))
    })?;
    let op = &item[method.as_str().to_lowercase()];
    Some(op["responses"].as_object()?.keys().cloned().collect())
}

#[test]
fn malformed_requests_get_clear_4xx_answers_and_the_server_keeps_serving() {
    let srv = Server::start(&temp_data("bad"), &["--max-body-bytes", "200000"]);
    let good = srv.post_mgf(CORNELL, "photons=200000");
    srv.wait_version(&good, 1);
    let img = |q: &str| format!("/scenes/{good}/image?{q}");
    let cam = CORNELL_CAM;
    let post = Method::POST;
    let get = Method::GET;
    let json = "application/json";
    let mgf = "model/vnd.mgf";
    let cases = vec![
        with(
            case(
                "bad JSON scene",
                post.clone(),
                "/scenes".into(),
                422,
                "scene.json:1:",
            ),
            json,
            "{\"format\": ",
        ),
        with(
            case(
                "unknown field in a JSON scene",
                post.clone(),
                "/scenes".into(),
                422,
                "unknown field",
            ),
            json,
            r#"{"format":"photonstore-scene","version":1,"materials":[],"surfaces":[],"colour":1}"#,
        ),
        with(
            case(
                "MGF syntax error names file and line",
                post.clone(),
                "/scenes".into(),
                422,
                "scene.mgf:2",
            ),
            mgf,
            "v p0 =\n\tp 0 0 zero\n",
        ),
        with(
            case(
                "scene without lights",
                post.clone(),
                "/scenes".into(),
                422,
                "no lights",
            ),
            mgf,
            "m w =\n\tc\n\trd .5\nv a =\n\tp 0 0 0\nv b =\n\tp 1 0 0\nv c =\n\tp 0 1 0\nf a b c\n",
        ),
        with(
            case("empty body", post.clone(), "/scenes".into(), 400, "empty"),
            mgf,
            "",
        ),
        with(
            case(
                "negative photon count",
                post.clone(),
                "/scenes?photons=-5".into(),
                400,
                "photons",
            ),
            mgf,
            CORNELL,
        ),
        with(
            case(
                "enormous photon count",
                post.clone(),
                "/scenes?photons=100000000000000".into(),
                422,
                "limit",
            ),
            mgf,
            CORNELL,
        ),
        with(
            case(
                "photon count not a number",
                post.clone(),
                "/scenes?photons=lots".into(),
                400,
                "photons",
            ),
            mgf,
            CORNELL,
        ),
        with(
            case(
                "unknown preset",
                post.clone(),
                "/scenes?preset=ultra".into(),
                400,
                "preset",
            ),
            mgf,
            CORNELL,
        ),
        with(
            case(
                "unknown query parameter",
                post.clone(),
                "/scenes?photon=5".into(),
                400,
                "unknown query parameter 'photon'",
            ),
            mgf,
            CORNELL,
        ),
        with(
            case(
                "NaN reconstruction constant",
                post.clone(),
                "/scenes?c1=NaN".into(),
                400,
                "c1",
            ),
            mgf,
            CORNELL,
        ),
        with(
            case(
                "unsupported content type",
                post.clone(),
                "/scenes".into(),
                415,
                "Content-Type",
            ),
            "image/gif",
            "GIF89a",
        ),
        mp(
            case(
                "include path traversal",
                post.clone(),
                "/scenes".into(),
                422,
                "main.mgf:1",
            ),
            &[("main", "i ../../etc/passwd\n")],
        ),
        mp(
            case(
                "include of a file not uploaded",
                post.clone(),
                "/scenes".into(),
                422,
                "not among the uploaded files",
            ),
            &[("main", "i other.mgf\n")],
        ),
        mp(
            case(
                "part name climbing out of the upload",
                post.clone(),
                "/scenes".into(),
                400,
                "relative path",
            ),
            &[("main", "i x.mgf\n"), ("../x.mgf", "# nothing\n")],
        ),
        with(
            case(
                "oversize body",
                post.clone(),
                "/scenes".into(),
                413,
                "exceeds",
            ),
            mgf,
            &"#".repeat(300_000),
        ),
        case(
            "unknown scene id",
            get.clone(),
            "/scenes/s0000000000000000".into(),
            404,
            "no scene",
        ),
        case(
            "image of an unknown scene",
            get.clone(),
            format!("/scenes/nope/image?{cam}"),
            404,
            "no scene",
        ),
        case(
            "0x0 image",
            get.clone(),
            img(&format!("{cam}&width=0&height=0")),
            400,
            "width",
        ),
        case(
            "100000x100000 image",
            get.clone(),
            img(&format!("{cam}&width=100000&height=100000")),
            400,
            "pixels",
        ),
        case(
            "NaN camera",
            get.clone(),
            img("eye=NaN,0,0&look=0,0,1"),
            400,
            "eye",
        ),
        case(
            "eye == look",
            get.clone(),
            img("eye=1,2,3&look=1,2,3"),
            400,
            "coincide",
        ),
        case(
            "up parallel to the view",
            get.clone(),
            img("eye=0,0,0&look=0,5,0&up=0,1,0"),
            400,
            "parallel",
        ),
        case("missing eye", get.clone(), img("look=0,0,0"), 400, "eye"),
        case(
            "unknown format",
            get.clone(),
            img(&format!("{cam}&format=gif")),
            400,
            "png or exr",
        ),
        case(
            "unknown EXR compression",
            get.clone(),
            img(&format!("{cam}&format=exr&compression=gzip")),
            400,
            "none, rle, zip or piz",
        ),
        case(
            "compression without EXR",
            get.clone(),
            img(&format!("{cam}&compression=zip")),
            400,
            "format=exr only",
        ),
        case(
            "too many samples",
            get.clone(),
            img(&format!("{cam}&spp=100000")),
            400,
            "spp",
        ),
        case(
            "unknown view",
            get.clone(),
            img(&format!("{cam}&view=xray")),
            400,
            "view",
        ),
        case(
            "negative exposure",
            get.clone(),
            img(&format!("{cam}&exposure=-1")),
            400,
            "exposure",
        ),
        with(
            case(
                "negative refinement",
                post.clone(),
                format!("/scenes/{good}/photons"),
                422,
                "count",
            ),
            json,
            r#"{"count": -1}"#,
        ),
        with(
            case(
                "zero refinement",
                post.clone(),
                format!("/scenes/{good}/photons"),
                422,
                "at least 1",
            ),
            json,
            r#"{"count": 0}"#,
        ),
        with(
            case(
                "unknown field in a refinement",
                post.clone(),
                format!("/scenes/{good}/photons"),
                422,
                "unknown field",
            ),
            json,
            r#"{"count": 10, "colour": 1}"#,
        ),
        with(
            case(
                "refinement of an unknown light",
                post.clone(),
                format!("/scenes/{good}/photons"),
                404,
                "no light",
            ),
            json,
            r#"{"count": 10, "light": "sun"}"#,
        ),
        with(
            case(
                "refinement without JSON",
                post.clone(),
                format!("/scenes/{good}/photons"),
                415,
                "Content-Type",
            ),
            "text/plain",
            "10",
        ),
        with(
            case(
                "refinement that is not JSON",
                post.clone(),
                format!("/scenes/{good}/photons"),
                400,
                "JSON",
            ),
            json,
            "\u{0}",
        ),
        case(
            "relight without a body",
            Method::PATCH,
            format!("/scenes/{good}/lights/light"),
            415,
            "Content-Type",
        ),
        with(
            case(
                "relight an unknown light",
                Method::PATCH,
                format!("/scenes/{good}/lights/sun"),
                404,
                "no light",
            ),
            json,
            r#"{"scale": 2}"#,
        ),
        with(
            case(
                "negative light scale",
                Method::PATCH,
                format!("/scenes/{good}/lights/light"),
                422,
                "scale",
            ),
            json,
            r#"{"scale": -1}"#,
        ),
        with(
            case(
                "scale and power together",
                Method::PATCH,
                format!("/scenes/{good}/lights/light"),
                422,
                "exactly one",
            ),
            json,
            r#"{"scale": 1, "power": 3}"#,
        ),
        case(
            "delete an unknown scene",
            Method::DELETE,
            "/scenes/nope".into(),
            404,
            "no scene",
        ),
        case(
            "unknown route",
            get.clone(),
            "/nowhere".into(),
            404,
            "no such route",
        ),
    ];
    assert!(cases.len() >= 20);
    // A fresh connection per request: after a 413 the server closes a connection whose body
    // it did not read, and a pooled client would race that close.
    let http = reqwest::blocking::Client::builder()
        .pool_max_idle_per_host(0)
        .build()
        .unwrap();
    let (_, openapi) = srv.get_json("/openapi.json");
    for c in cases {
        // Every answer is one the OpenAPI document lists for that operation (schemathesis
        // found 400 and 415 missing from the refinement and relight operations).
        if let Some(listed) = documented_statuses(&openapi, &c.method, &c.path) {
            assert!(
                listed.contains(&c.status.to_string()),
                "{}: {} is not among the documented {listed:?}",
                c.what,
                c.status
            );
        }
        let mut rb = http.request(c.method.clone(), srv.url(&c.path));
        if let Some(f) = c.multipart {
            rb = rb.multipart(f);
        } else {
            if let Some(t) = c.ctype {
                rb = rb.header("Content-Type", t);
            }
            rb = rb.body(c.body);
        }
        let r = rb.send().unwrap_or_else(|e| panic!("{}: {e}", c.what));
        let status = r.status().as_u16();
        let body: Value = r.json().unwrap_or(Value::Null);
        assert_eq!(status, c.status, "{}: {body}", c.what);
        let msg = body["error"]["message"]
            .as_str()
            .unwrap_or_else(|| panic!("{}: no message in {body}", c.what));
        assert!(body["error"]["code"].is_string(), "{}: {body}", c.what);
        assert!(
            msg.contains(c.says),
            "{}: '{msg}' does not say '{}'",
            c.what,
            c.says
        );
    }
    // The good scene still renders, the server is alive, and only it is stored.
    let (s, _) = srv.get_bytes(&img(&format!("{cam}&width=16&height=16&spp=1")));
    assert_eq!(s, 200);
    assert_eq!(srv.get_json("/healthz").0, 200);
    assert_eq!(
        srv.get_json("/scenes").1["scenes"]
            .as_array()
            .unwrap()
            .len(),
        1
    );
}

#[test]
fn an_image_before_the_first_version_is_409_and_deleting_cancels_the_work() {
    let srv = Server::start(&temp_data("early"), &[]);
    let id = srv.post_mgf(CORNELL, "photons=20000000");
    let (s, e) = srv.get_json(&format!(
        "/scenes/{id}/image?{CORNELL_CAM}&width=8&height=8"
    ));
    assert_eq!(s, 409, "{e}");
    assert_eq!(e["error"]["code"], "no_version");
    let r = srv
        .http
        .delete(srv.url(&format!("/scenes/{id}")))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 204);
    assert_eq!(srv.get_json(&format!("/scenes/{id}")).0, 404);
    assert_eq!(srv.get_json("/healthz").0, 200);
}
