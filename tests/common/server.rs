//! A real `photonstore serve` process on an ephemeral port with a real SQLite file in a
//! fresh temporary folder, and the small HTTP helpers the service tests share.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

/// The Cornell box shipped with the repository.
pub const CORNELL: &str = include_str!("../../scenes/cornell-measured.mgf");
/// Its camera, as image query parameters.
pub const CORNELL_CAM: &str = "eye=278,273,-800&look=278,273,0&fov=39.3077";

/// A running server; killed (by its own process id) and its folder removed on drop.
pub struct Server {
    child: Option<Child>,
    /// `http://127.0.0.1:PORT`.
    pub base: String,
    /// The data folder.
    pub data: PathBuf,
    keep_data: bool,
    /// Kept open so that the server never writes into a closed pipe.
    _stdout: BufReader<std::process::ChildStdout>,
    /// The client.
    pub http: reqwest::blocking::Client,
}

/// A fresh temporary data folder named after `tag`.
pub fn temp_data(tag: &str) -> PathBuf {
    super::temp_path(tag)
}

impl Server {
    /// Starts a server on `data` with extra flags.
    pub fn start(data: &Path, flags: &[&str]) -> Server {
        let mut child = Command::new(env!("CARGO_BIN_EXE_photonstore"))
            .args(["serve", "--addr", "127.0.0.1:0", "--data"])
            .arg(data)
            .args(flags)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start photonstore serve");
        let stdout = child.stdout.take().expect("stdout");
        let mut line = String::new();
        let mut stdout = BufReader::new(stdout);
        stdout
            .read_line(&mut line)
            .expect("read the listening line");
        let base = line
            .trim()
            .strip_prefix("listening on ")
            .unwrap_or_else(|| panic!("unexpected first line: {line:?}"))
            .to_string();
        Server {
            child: Some(child),
            base,
            data: data.to_path_buf(),
            keep_data: false,
            _stdout: stdout,
            http: reqwest::blocking::Client::builder()
                .timeout(Duration::from_secs(120))
                .build()
                .expect("client"),
        }
    }

    /// Kills the process with SIGKILL (no shutdown of any kind) and keeps the data folder.
    pub fn kill(mut self) -> PathBuf {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
        self.keep_data = true;
        self.data.clone()
    }

    /// Sends SIGTERM and waits (at most `limit`) for the process to exit; returns the exit
    /// code and the seconds it took, keeping the data folder. `None` when it did not exit
    /// (then it is killed).
    pub fn terminate(mut self, limit: Duration) -> (Option<(Option<i32>, f64)>, PathBuf) {
        self.keep_data = true;
        let data = self.data.clone();
        let Some(mut c) = self.child.take() else {
            return (None, data);
        };
        let t = Instant::now();
        // SAFETY: kill(2) on our own child's pid; no memory is shared.
        unsafe {
            libc::kill(c.id() as i32, libc::SIGTERM);
        }
        while t.elapsed() < limit {
            if let Ok(Some(status)) = c.try_wait() {
                return (Some((status.code(), t.elapsed().as_secs_f64())), data);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = c.kill();
        let _ = c.wait();
        (None, data)
    }

    /// The URL of `path`.
    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    /// GET returning (status, JSON body or Null).
    pub fn get_json(&self, path: &str) -> (u16, Value) {
        let r = self.http.get(self.url(path)).send().expect("GET");
        let s = r.status().as_u16();
        (s, r.json().unwrap_or(Value::Null))
    }

    /// GET returning (status, bytes).
    pub fn get_bytes(&self, path: &str) -> (u16, Vec<u8>) {
        let r = self.http.get(self.url(path)).send().expect("GET");
        let s = r.status().as_u16();
        (s, r.bytes().map(|b| b.to_vec()).unwrap_or_default())
    }

    /// POSTs an MGF scene; returns its id.
    pub fn post_mgf(&self, mgf: &str, query: &str) -> String {
        let r = self
            .http
            .post(self.url(&format!("/scenes?{query}")))
            .header("Content-Type", "model/vnd.mgf")
            .body(mgf.to_string())
            .send()
            .expect("POST /scenes");
        assert_eq!(r.status().as_u16(), 202);
        let v: Value = r.json().expect("json");
        assert_eq!(
            v["status_url"].as_str(),
            Some(format!("/scenes/{}", v["id"].as_str().unwrap()).as_str())
        );
        v["id"].as_str().expect("id").to_string()
    }

    /// POSTs JSON to `path`: (status, body).
    pub fn send_json(&self, method: reqwest::Method, path: &str, body: &str) -> (u16, Value) {
        let r = self
            .http
            .request(method, self.url(path))
            .header("Content-Type", "application/json")
            .body(body.to_string())
            .send()
            .expect("request");
        let s = r.status().as_u16();
        (s, r.json().unwrap_or(Value::Null))
    }

    /// Polls the scene until `done` holds of its status JSON (failing on `failed` without a
    /// version, or after a generous guard time so that a broken build cannot hang CI).
    pub fn wait_for(&self, id: &str, done: impl Fn(&Value) -> bool) -> Value {
        let t = Instant::now();
        loop {
            let (s, v) = self.get_json(&format!("/scenes/{id}"));
            assert_eq!(s, 200, "{v}");
            if done(&v) {
                return v;
            }
            assert!(v["status"] != "failed", "the job failed: {v}");
            assert!(
                t.elapsed() < Duration::from_secs(300),
                "gave up waiting: {v}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Polls until the scene's version is at least `version` and it is idle.
    pub fn wait_version(&self, id: &str, version: i64) -> Value {
        self.wait_for(id, |v| {
            v["version"].as_i64().unwrap_or(0) >= version && v["status"] == "ready"
        })
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
        if !self.keep_data {
            let _ = std::fs::remove_dir_all(&self.data);
        }
    }
}

/// Decodes an EXR answer.
pub fn exr(bytes: &[u8]) -> photonstore::pipeline::render::Image {
    photonstore::pipeline::render::Image::from_exr(bytes).expect("a valid EXR")
}
