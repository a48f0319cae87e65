//! A hostile or careless client against one real server (issue "Hostile input and load"):
//! one regression test per item that did not hold, each reproducing the item's request.
//! Time bounds here are generous guards (a broken build must fail, a slow machine must
//! not); the measured figures live in `docs/hostile.md`.

mod common;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use common::server::{CORNELL, CORNELL_CAM, Server, temp_data};
use reqwest::Method;
use serde_json::Value;

/// Photons enough that a solve runs far longer than any test waits.
const ENDLESS: &str = "photons=90000000";

fn wait_status(srv: &Server, id: &str, want: &str) {
    let t = Instant::now();
    loop {
        let (_, v) = srv.get_json(&format!("/scenes/{id}"));
        if v["status"] == want {
            return;
        }
        assert!(t.elapsed() < Duration::from_secs(60), "never {want}: {v}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn post(srv: &Server, body: &str, ctype: &str, query: &str) -> (u16, Value) {
    let r = srv
        .http
        .post(srv.url(&format!("/scenes?{query}")))
        .header("Content-Type", ctype)
        .body(body.to_string())
        .send()
        .expect("POST /scenes");
    let s = r.status().as_u16();
    (s, r.json().unwrap_or(Value::Null))
}

fn message(v: &Value) -> String {
    v["error"]["message"]
        .as_str()
        .unwrap_or_default()
        .to_string()
}

/// Item 1: `DELETE` answered 204 but the job ran on. Now the job stops and its worker
/// removes the folder within about a second.
#[test]
fn delete_stops_a_running_job_and_its_folder_goes() {
    let srv = Server::start(&temp_data("hostile-delete"), &[]);
    let id = srv.post_mgf(CORNELL, ENDLESS);
    wait_status(&srv, &id, "tracing");
    let dir = srv.data.join("scenes").join(&id);
    assert!(dir.exists());
    let t = Instant::now();
    let (s, _) = srv.send_json(Method::DELETE, &format!("/scenes/{id}"), "");
    assert_eq!(s, 204);
    while dir.exists() {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "the deleted scene's job still runs after {:?}",
            t.elapsed()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let (_, h) = srv.get_json("/healthz");
    assert_eq!(h["jobs_running"], 0, "{h}");
}

/// Item 1: SIGTERM stopped the listener but the process did not exit. Now it drains and
/// exits, and the interrupted job resumes at the next start.
#[test]
fn sigterm_exits_promptly_and_the_interrupted_job_resumes() {
    let srv = Server::start(&temp_data("hostile-term"), &[]);
    let id = srv.post_mgf(CORNELL, ENDLESS);
    wait_status(&srv, &id, "tracing");
    let (exit, data) = srv.terminate(Duration::from_secs(20));
    let (code, secs) = exit.expect("the server did not exit within 20 s of SIGTERM");
    assert_eq!(code, Some(0), "exit code after SIGTERM");
    assert!(secs < 20.0);
    let srv = Server::start(&data, &[]);
    let (s, v) = srv.get_json(&format!("/scenes/{id}"));
    assert_eq!(s, 200, "{v}");
    assert!(
        ["queued", "tracing"].contains(&v["status"].as_str().unwrap_or_default()),
        "the interrupted job was not queued again: {v}"
    );
}

/// Item 2: a GET racing a DELETE answered 500 and brought back an empty folder.
#[test]
fn a_get_racing_a_delete_is_never_a_server_error_and_leaves_no_folder() {
    let srv = Server::start(&temp_data("hostile-race"), &[]);
    for round in 0..3 {
        let id = srv.post_mgf(CORNELL, "photons=20000");
        srv.wait_version(&id, 1);
        let statuses: Vec<u16> = std::thread::scope(|sc| {
            let gets: Vec<_> = (0..7)
                .map(|i| {
                    let (srv, id) = (&srv, &id);
                    sc.spawn(move || {
                        let q = format!(
                            "/scenes/{id}/image?{CORNELL_CAM}&width={}&height=24&spp=1&format=exr",
                            24 + i + 8 * round
                        );
                        srv.get_bytes(&q).0
                    })
                })
                .collect();
            let del = sc.spawn(|| {
                srv.send_json(Method::DELETE, &format!("/scenes/{id}"), "")
                    .0
            });
            let mut out: Vec<u16> = gets.into_iter().map(|g| g.join().unwrap()).collect();
            out.push(del.join().unwrap());
            out
        });
        assert!(
            statuses.iter().all(|s| [200, 204, 404].contains(s)),
            "round {round}: {statuses:?}"
        );
        std::thread::sleep(Duration::from_millis(200));
        assert!(
            !srv.data.join("scenes").join(&id).exists(),
            "round {round}: the deleted scene's folder came back"
        );
    }
}

/// Items 3 and 4: `--max-scenes` did not hold under concurrency and `POST /scenes` ignored
/// `--max-queued-jobs`.
#[test]
fn scene_and_queue_limits_hold_under_concurrent_creates() {
    let srv = Server::start(&temp_data("hostile-limits"), &["--max-scenes", "3"]);
    srv.post_mgf(CORNELL, "photons=1000");
    let codes: Vec<u16> = std::thread::scope(|sc| {
        let hs: Vec<_> = (0..8)
            .map(|_| sc.spawn(|| post(&srv, CORNELL, "model/vnd.mgf", "photons=1000").0))
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(codes.iter().filter(|&&c| c == 202).count(), 2, "{codes:?}");
    assert!(
        codes
            .iter()
            .all(|&c| c == 202 || c == 409 || c == 429 || c == 503),
        "{codes:?}"
    );
    let (_, list) = srv.get_json("/scenes");
    assert_eq!(list["scenes"].as_array().map(Vec::len), Some(3), "{list}");

    let srv = Server::start(
        &temp_data("hostile-queue"),
        &["--max-queued-jobs", "2", "--workers", "1"],
    );
    let running = srv.post_mgf(CORNELL, ENDLESS);
    wait_status(&srv, &running, "tracing");
    let answers: Vec<(u16, Value)> = std::thread::scope(|sc| {
        let hs: Vec<_> = (0..6)
            .map(|_| sc.spawn(|| post(&srv, CORNELL, "model/vnd.mgf", "photons=1000")))
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let admitted = answers.iter().filter(|(c, _)| *c == 202).count();
    assert_eq!(admitted, 1, "{answers:?}");
    let refused = answers.iter().find(|(c, _)| *c == 503).expect("a 503");
    assert!(message(&refused.1).contains("jobs"), "{}", refused.1);
}

/// Item 5: one render could take half an hour, and an abandoned one ran on.
#[test]
fn renders_are_bounded_by_samples_by_time_and_by_their_client() {
    let srv = Server::start(
        &temp_data("hostile-render"),
        &[
            "--render-slots",
            "1",
            "--max-render-samples",
            "100000000000",
            "--render-timeout-s",
            "600",
        ],
    );
    let id = srv.post_mgf(CORNELL, "photons=20000");
    srv.wait_version(&id, 1);
    let huge = format!("/scenes/{id}/image?{CORNELL_CAM}&width=2048&height=2048&spp=512");
    // A client that gives up after half a second: its render must stop, or the one slot
    // stays taken for minutes.
    let quitter = reqwest::blocking::Client::builder()
        .timeout(Duration::from_millis(500))
        .build()
        .unwrap();
    assert!(quitter.get(srv.url(&huge)).send().is_err());
    let t = Instant::now();
    let small = format!("/scenes/{id}/image?{CORNELL_CAM}&width=16&height=16&spp=1&format=exr");
    assert_eq!(srv.get_bytes(&small).0, 200);
    assert!(
        t.elapsed() < Duration::from_secs(30),
        "the abandoned render held the slot for {:?}",
        t.elapsed()
    );
    let (exit, data) = srv.terminate(Duration::from_secs(20));
    assert!(exit.is_some());

    // Defaults: the sample budget refuses it outright, naming the limit.
    let srv = Server::start(&data, &["--render-timeout-s", "0.3"]);
    let r = srv.http.get(srv.url(&huge)).send().unwrap();
    assert_eq!(r.status().as_u16(), 400);
    let v: Value = r.json().unwrap();
    assert!(message(&v).contains("samples per render"), "{v}");
    assert!(v["error"]["details"]["limit"].as_u64().is_some(), "{v}");
    // Within the budget but past the time limit: 503 that says so.
    let slow = format!("/scenes/{id}/image?{CORNELL_CAM}&width=1024&height=1024&spp=16");
    let r = srv.http.get(srv.url(&slow)).send().unwrap();
    assert_eq!(r.status().as_u16(), 503);
    assert!(r.headers().get("retry-after").is_some());
    let v: Value = r.json().unwrap();
    assert!(message(&v).contains("limit"), "{v}");
}

/// Item 6: the cache of loaded solutions had no bound.
#[test]
fn loaded_solutions_stay_within_their_byte_bound() {
    let srv = Server::start(&temp_data("hostile-cache"), &["--version-cache-bytes", "1"]);
    let ids: Vec<String> = (0..3)
        .map(|_| srv.post_mgf(CORNELL, "photons=5000"))
        .collect();
    for id in &ids {
        srv.wait_version(id, 1);
        let q = format!("/scenes/{id}/image?{CORNELL_CAM}&width=8&height=8&spp=1&format=exr");
        assert_eq!(srv.get_bytes(&q).0, 200);
    }
    let (_, h) = srv.get_json("/healthz");
    assert_eq!(h["loaded_versions"], 1, "{h}");
    let srv2 = Server::start(&temp_data("hostile-cache-big"), &[]);
    for _ in 0..2 {
        let id = srv2.post_mgf(CORNELL, "photons=5000");
        srv2.wait_version(&id, 1);
        let q = format!("/scenes/{id}/image?{CORNELL_CAM}&width=8&height=8&spp=1&format=exr");
        assert_eq!(srv2.get_bytes(&q).0, 200);
    }
    let (_, h) = srv2.get_json("/healthz");
    assert_eq!(h["loaded_versions"], 2, "{h}");
    assert!(h["loaded_bytes"].as_u64().unwrap_or(0) > 0, "{h}");
}

/// Item 6 (latency under load): after a version is published, every client's next render
/// needed it, and each read it from storage on its own.
#[test]
fn concurrent_first_renders_of_a_version_share_one_load() {
    let srv = Server::start(&temp_data("hostile-one-load"), &[]);
    let id = srv.post_mgf(CORNELL, "photons=20000");
    srv.wait_version(&id, 1);
    let loads = |srv: &Server| {
        srv.get_json("/healthz").1["version_loads"]
            .as_u64()
            .unwrap()
    };
    assert_eq!(loads(&srv), 0);
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..6)
            .map(|i| {
                let path =
                    format!("/scenes/{id}/image?{CORNELL_CAM}&width=16&height=16&spp=1&seed={i}");
                let srv = &srv;
                s.spawn(move || srv.get_bytes(&path).0)
            })
            .collect();
        for h in handles {
            assert_eq!(h.join().unwrap(), 200);
        }
    });
    assert_eq!(loads(&srv), 1, "six concurrent renders of version 1");
    let (s, _) = srv.send_json(
        Method::POST,
        &format!("/scenes/{id}/photons"),
        r#"{"count": 20000}"#,
    );
    assert_eq!(s, 202);
    srv.wait_version(&id, 2);
    let path = format!("/scenes/{id}/image?{CORNELL_CAM}&width=16&height=16&spp=1");
    assert_eq!(srv.get_bytes(&path).0, 200);
    assert_eq!(loads(&srv), 2, "a new version is loaded once more");
}

/// Item 7: half-sent requests stayed open for ever, and enough of them made `/healthz`
/// unreachable.
#[test]
fn half_sent_requests_are_closed_and_healthz_still_answers() {
    let srv = Server::start(
        &temp_data("hostile-slow"),
        &["--max-connections", "8", "--header-timeout-s", "1"],
    );
    let addr = srv.base.trim_start_matches("http://").to_string();
    let mut slow: Vec<TcpStream> = (0..20)
        .map(|_| {
            let mut c = TcpStream::connect(&addr).unwrap();
            c.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")
                .unwrap();
            c
        })
        .collect();
    let t = Instant::now();
    let (s, _) = srv.get_json("/healthz");
    assert_eq!(s, 200);
    assert!(t.elapsed() < Duration::from_secs(30), "{:?}", t.elapsed());
    // The first ones were closed by the server (read gives end of file, or a reset).
    let first = &mut slow[0];
    first
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut buf = [0u8; 256];
    match first.read(&mut buf) {
        Ok(n) => assert!(
            n == 0 || String::from_utf8_lossy(&buf[..n]).starts_with("HTTP/1.1 408"),
            "{:?}",
            String::from_utf8_lossy(&buf[..n])
        ),
        Err(e) => assert!(
            !matches!(
                e.kind(),
                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
            ),
            "still open: {e}"
        ),
    }
}

/// Item 8: a deleted scene's folder leaked when the server stopped during its job. Every
/// orphaned folder goes at the next start.
#[test]
fn orphaned_scene_folders_are_swept_at_start() {
    let data = temp_data("hostile-orphan");
    let srv = Server::start(&data, &[]);
    let keep = srv.post_mgf(CORNELL, "photons=5000");
    srv.wait_version(&keep, 1);
    let (_, data) = srv.terminate(Duration::from_secs(20));
    let orphan = data.join("scenes").join("s00000000deadbeef");
    std::fs::create_dir_all(orphan.join("hits")).unwrap();
    std::fs::write(orphan.join("hits").join("x.hits"), vec![0u8; 4096]).unwrap();
    let srv = Server::start(&data, &[]);
    assert!(!orphan.exists(), "the orphaned folder is still there");
    assert!(data.join("scenes").join(&keep).exists());
    assert_eq!(srv.get_json(&format!("/scenes/{keep}")).0, 200);
}

/// Item 9: a small upload wrote the expanded scene twice and `storage_bytes` said a
/// fraction of what was on disk.
#[test]
fn storage_bytes_counts_every_byte_and_expansion_has_a_limit() {
    let srv = Server::start(
        &temp_data("hostile-bytes"),
        &["--max-scene-bytes", "2000000"],
    );
    // One box, repeated by an array transform: 330 bytes that expand a thousandfold.
    let small = "m white =\n c\n rd .5\nm light =\n c\n ed 100\n\
                 v a =\n p 0 0 0\nv b =\n p 1 0 0\nv c =\n p 1 1 0\nv d =\n p 0 1 0\n\
                 v e =\n p 0 0 3\nv f =\n p 1 0 3\nv g =\n p 1 1 3\n\
                 m light\nf e f g\nm white\nxf -a 10000 -t 0 0 0.0001\nf a b c d\nxf\n";
    let (s, v) = post(&srv, small, "model/vnd.mgf", "photons=1000");
    assert_eq!(s, 422, "{v}");
    assert!(message(&v).contains("limit is 2000000"), "{v}");
    assert!(v["error"]["details"]["limit"].as_u64().is_some(), "{v}");

    let id = srv.post_mgf(CORNELL, "photons=20000");
    let st = srv.wait_version(&id, 1);
    let dir = srv.data.join("scenes").join(&id);
    fn walk(p: &std::path::Path, files: &mut Vec<std::path::PathBuf>) {
        for e in std::fs::read_dir(p).unwrap().flatten() {
            if e.path().is_dir() {
                walk(&e.path(), files);
            } else {
                files.push(e.path());
            }
        }
    }
    let mut files = Vec::new();
    walk(&dir, &mut files);
    let on_disk: u64 = files
        .iter()
        .map(|f| std::fs::metadata(f).unwrap().len())
        .sum();
    assert_eq!(st["storage_bytes"]["total"].as_u64(), Some(on_disk), "{st}");
    let scene_copies = files
        .iter()
        .filter(|f| {
            let n = f.file_name().unwrap().to_string_lossy();
            n == "scene.json" || n == "upload.json"
        })
        .count();
    assert_eq!(scene_copies, 1, "{files:?}");
}

/// Items 10 and 11: the JSON reader accepted coordinates MGF refuses, and a camera at 1e308
/// was reported as coincident points.
#[test]
fn json_and_mgf_accept_one_numeric_range_and_overflows_say_so() {
    let srv = Server::start(&temp_data("hostile-range"), &[]);
    let far = r#"{"format":"photonstore-scene","version":1,
        "materials":[{"name":"w","rd":[0.5,0.5,0.5],"emission":[1,1,1]}],
        "surfaces":[{"name":"s","material":"w","shape":{"type":"sphere",
            "center":[1e308,1e308,1e308],"radius":1}}]}"#;
    let (s, v) = post(&srv, far, "application/json", "photons=1000");
    assert_eq!(s, 422, "{v}");
    assert!(message(&v).contains("overflows"), "{v}");
    let mgf_far = "m w =\n c\n rd .5\n ed 1\nv c =\n p 1e308 1e308 1e308\nsph c 1\n";
    let (s, v) = post(&srv, mgf_far, "model/vnd.mgf", "photons=1000");
    assert_eq!(s, 422, "{v}");

    let id = srv.post_mgf(CORNELL, "photons=5000");
    srv.wait_version(&id, 1);
    let (s, v) = srv.get_json(&format!(
        "/scenes/{id}/image?eye=1e308,273,-800&look=278,273,0&width=8&height=8"
    ));
    assert_eq!(s, 400, "{v}");
    assert!(message(&v).contains("overflows"), "{v}");
}

/// Item 12: a 200 KB query got a 414 with an empty body; a kept-alive connection's later
/// request too.
#[test]
fn an_overlong_request_line_gets_the_json_error_shape() {
    let srv = Server::start(&temp_data("hostile-uri"), &[]);
    // By hand: HTTP client crates refuse to build such a request at all.
    let mut c = TcpStream::connect(srv.base.trim_start_matches("http://")).unwrap();
    let q = "a".repeat(200_000);
    let _ = c.write_all(format!("GET /scenes?q={q} HTTP/1.1\r\nHost: x\r\n\r\n").as_bytes());
    let mut answer = String::new();
    c.read_to_string(&mut answer).unwrap();
    assert!(answer.starts_with("HTTP/1.1 414"), "{:.200}", answer);
    let body = answer.split("\r\n\r\n").nth(1).unwrap_or_default();
    let v: Value = serde_json::from_str(body).expect("a JSON body");
    assert_eq!(v["error"]["code"], "uri_too_long", "{v}");

    // The same for a later request on a kept-alive connection.
    let mut c = TcpStream::connect(srv.base.trim_start_matches("http://")).unwrap();
    c.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        .unwrap();
    let mut first = Vec::new();
    let mut byte = [0u8; 1];
    // The first answer, up to the end of its JSON body (`/healthz` is one object).
    while !first.ends_with(b"}") {
        assert_eq!(c.read(&mut byte).unwrap(), 1, "the connection closed early");
        first.push(byte[0]);
    }
    assert!(
        first.starts_with(b"HTTP/1.1 200"),
        "{}",
        String::from_utf8_lossy(&first)
    );
    // Over the 16 KiB limit but under the 64 KiB that `http::Uri` parses at all (above it,
    // hyper answers its own 414 without a body).
    let q = "b".repeat(30_000);
    c.write_all(format!("GET /scenes?q={q} HTTP/1.1\r\nHost: x\r\n\r\n").as_bytes())
        .unwrap();
    let mut answer = String::new();
    c.read_to_string(&mut answer).unwrap();
    assert!(answer.starts_with("HTTP/1.1 414"), "{:.200}", answer);
    let body = answer.split("\r\n\r\n").nth(1).unwrap_or_default();
    let v: Value = serde_json::from_str(body).expect("a JSON body");
    assert_eq!(v["error"]["code"], "uri_too_long", "{v}");
    assert_eq!(srv.get_json("/healthz").0, 200);
}

/// Item 13: two servers on one data folder were not prevented.
#[test]
fn a_second_server_on_one_data_folder_refuses_to_start() {
    let srv = Server::start(&temp_data("hostile-lock"), &[]);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_photonstore"))
        .args(["serve", "--addr", "127.0.0.1:0", "--data"])
        .arg(&srv.data)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("another photonstore server"), "{err}");
    assert!(
        !String::from_utf8_lossy(&out.stdout).contains("listening"),
        "it listened before refusing"
    );
    assert_eq!(srv.get_json("/healthz").0, 200);
}
