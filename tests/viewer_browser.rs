//! The viewer in headless Chromium through chromedriver's WebDriver protocol: load the page,
//! submit a bundled scene, see a rendered image appear.
//!
//! Runs when /usr/bin/chromium and /usr/bin/chromedriver exist; otherwise it skips loudly,
//! unless PHOTONSTORE_REQUIRE_BROWSER=1 (set by .ci/run), where a missing browser fails.

mod common;

use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::server::{Server, temp_data};
use serde_json::{Value, json};

struct Driver(Child);
impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

#[test]
fn the_viewer_solves_a_bundled_scene_and_shows_its_image() {
    let (chromium, driver) = ("/usr/bin/chromium", "/usr/bin/chromedriver");
    let required = std::env::var("PHOTONSTORE_REQUIRE_BROWSER").is_ok_and(|v| v == "1");
    if !(std::path::Path::new(chromium).exists() && std::path::Path::new(driver).exists()) {
        assert!(
            !required,
            "PHOTONSTORE_REQUIRE_BROWSER=1 but {chromium} or {driver} is missing"
        );
        eprintln!(
            "\n*** SKIPPED the headless viewer test: {chromium} and {driver} are not installed \
             (apt-get install chromium chromium-driver; .ci/run does) ***\n"
        );
        return;
    }
    let srv = Server::start(&temp_data("viewer"), &[]);
    let port = free_port();
    let _driver = Driver(
        Command::new(driver)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start chromedriver"),
    );
    let wd = format!("http://127.0.0.1:{port}");
    let http = reqwest::blocking::Client::builder()
        .timeout(Duration::from_secs(60))
        .build()
        .unwrap();
    // chromedriver needs a moment to listen.
    let t = Instant::now();
    while http.get(format!("{wd}/status")).send().is_err() {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "chromedriver did not start"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let profile = temp_data("viewer-profile");
    std::fs::create_dir_all(&profile).unwrap();
    let caps = json!({ "capabilities": { "alwaysMatch": {
        "browserName": "chrome",
        "goog:chromeOptions": { "binary": chromium, "args": [
            "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--disable-dev-shm-usage", format!("--user-data-dir={}", profile.display()),
        ] } } } });
    let session: Value = http
        .post(format!("{wd}/session"))
        .json(&caps)
        .send()
        .unwrap()
        .json()
        .unwrap();
    let sid = session["value"]["sessionId"]
        .as_str()
        .unwrap_or_else(|| panic!("no session: {session}"))
        .to_string();
    let s = format!("{wd}/session/{sid}");
    let exec = |script: &str| -> Value {
        let v: Value = http
            .post(format!("{s}/execute/sync"))
            .json(&json!({ "script": script, "args": [] }))
            .send()
            .unwrap()
            .json()
            .unwrap();
        v["value"].clone()
    };
    http.post(format!("{s}/url"))
        .json(&json!({ "url": srv.url("/") }))
        .send()
        .unwrap();
    // Wait for the bundled list, pick the Cornell box, solve it with few photons.
    let t = Instant::now();
    while exec("return document.getElementById('bundled').options.length") != json!(3) {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the bundled list never loaded"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    exec(
        "document.getElementById('bundled').value = 'cornell-measured';\
          document.getElementById('photons').value = '100000';\
          document.getElementById('submit-bundled').click(); return 0;",
    );
    let t = Instant::now();
    loop {
        let w = exec(
            "const i = document.getElementById('view-img');\
             return (i.complete && i.src.includes('/image')) ? i.naturalWidth : 0;",
        );
        if w.as_u64().unwrap_or(0) > 0 {
            break;
        }
        assert!(
            t.elapsed() < Duration::from_secs(180),
            "no image appeared; status: {}",
            exec("return document.getElementById('status').textContent")
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let status = exec("return document.getElementById('status').textContent");
    assert!(status.as_str().unwrap_or("").contains("ready"), "{status}");
    let _ = http.delete(&s).send();
    let _ = std::fs::remove_dir_all(&profile);
}
