//! The scale-out mode on a real local cluster: PostgreSQL and an S3-compatible object store
//! (SeaweedFS) started by `scripts/cluster services`, which writes the variables naming them
//! (`PHOTONSTORE_CLUSTER_DATABASE`, `PHOTONSTORE_CLUSTER_STORE`, `AWS_*`). The test starts
//! 1 API server (`serve --workers 0`) and 3 workers (`photonstore worker`) of this build
//! against them, runs a scene's life cycle, kills a worker with SIGKILL in the middle of a
//! job, and compares the final images with the embedded mode's bytes.
//!
//! Without those variables it skips with a loud message (a fresh clone's `cargo test`);
//! `.ci/run` starts the services and sets `PHOTONSTORE_REQUIRE_CLUSTER=1`, which turns the
//! skip into a failure.

mod common;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::server::{CORNELL, CORNELL_CAM, Server, exr, temp_data};
use reqwest::Method;

/// The cluster's services, from the environment.
struct Services {
    database: String,
    store: String,
}

fn services() -> Option<Services> {
    match (
        std::env::var("PHOTONSTORE_CLUSTER_DATABASE"),
        std::env::var("PHOTONSTORE_CLUSTER_STORE"),
    ) {
        (Ok(database), Ok(store)) => Some(Services { database, store }),
        _ => {
            let why = "PHOTONSTORE_CLUSTER_DATABASE / PHOTONSTORE_CLUSTER_STORE are not set: \
                       start the services with `scripts/cluster services` and source its env file";
            assert!(
                std::env::var("PHOTONSTORE_REQUIRE_CLUSTER").as_deref() != Ok("1"),
                "PHOTONSTORE_REQUIRE_CLUSTER=1 but {why}"
            );
            common::skip(why);
            None
        }
    }
}

/// A `photonstore worker` process, killed by its own id on drop.
struct Worker {
    child: Option<Child>,
    _stdout: BufReader<std::process::ChildStdout>,
    cache: PathBuf,
}

impl Worker {
    fn start(s: &Services, cache: &Path, lease_s: f64) -> Worker {
        let mut child = Command::new(env!("CARGO_BIN_EXE_photonstore"))
            .args(["worker", "--database", &s.database, "--store", &s.store])
            .arg("--data")
            .arg(cache)
            .args(["--lease-s", &lease_s.to_string()])
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start photonstore worker");
        let mut stdout = BufReader::new(child.stdout.take().expect("stdout"));
        let mut line = String::new();
        stdout
            .read_line(&mut line)
            .expect("the worker's first line");
        assert!(
            line.starts_with("worker "),
            "unexpected first line {line:?}"
        );
        Worker {
            child: Some(child),
            _stdout: stdout,
            cache: cache.to_path_buf(),
        }
    }

    fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// SIGKILL: no shutdown, no lease given back.
    fn kill9(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.kill9();
        let _ = std::fs::remove_dir_all(&self.cache);
    }
}

/// One query's single text result through `psql` (the test reads the jobs' leases).
fn psql(database: &str, sql: &str) -> String {
    let out = Command::new("psql")
        .args([database, "-tAqc", sql])
        .output()
        .expect("run psql");
    assert!(
        out.status.success(),
        "psql: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

fn objects_under(store: &str, prefix: &str) -> u64 {
    let rt = tokio::runtime::Runtime::new().expect("runtime");
    rt.block_on(async {
        let blobs = photonstore::storage::objects::Blobs::open(store).expect("open the store");
        blobs.count_prefix(prefix).await.expect("list the store")
    })
}

const SMALL: u64 = 300_000;
const MORE: u64 = 2_000_000;

#[test]
fn three_workers_run_the_life_cycle_survive_a_kill_and_match_the_embedded_bytes() {
    let Some(s) = services() else { return };
    let root = temp_data("cluster");
    let _ = std::fs::create_dir_all(&root);
    // Short leases, so that a killed worker's job is taken again within seconds.
    let lease_s = 4.0;
    let mut workers: Vec<Worker> = (0..3)
        .map(|i| Worker::start(&s, &root.join(format!("worker{i}")), lease_s))
        .collect();
    let api = Server::start(
        &root.join("api"),
        &[
            "--database",
            &s.database,
            "--store",
            &s.store,
            "--workers",
            "0",
        ],
    );
    let (status, health) = api.get_json("/healthz");
    assert_eq!(status, 200, "{health}");

    // Create, wait for version 1, take an image.
    let id = api.post_mgf(CORNELL, &format!("photons={SMALL}"));
    let v1 = api.wait_version(&id, 1);
    assert_eq!(v1["photons"], SMALL);
    let exr_path = format!("/scenes/{id}/image?{CORNELL_CAM}&width=48&height=48&spp=1&format=exr");
    let png_path = format!("/scenes/{id}/image?{CORNELL_CAM}&width=48&height=48&spp=1");
    let (st, img1) = api.get_bytes(&exr_path);
    assert_eq!(st, 200);
    let (st, png1) = api.get_bytes(&png_path);
    assert_eq!(st, 200);
    assert!(image::load_from_memory(&png1).is_ok());

    // Refine, and SIGKILL the worker that holds the job while it runs.
    let (st, q) = api.send_json(
        Method::POST,
        &format!("/scenes/{id}/photons"),
        &format!(r#"{{"count": {MORE}}}"#),
    );
    assert_eq!(st, 202, "{q}");
    let job = q["job"].as_i64().expect("job id");
    let t = Instant::now();
    let owner = loop {
        let o = psql(
            &s.database,
            &format!("SELECT owner FROM jobs WHERE id = {job} AND state = 'running'"),
        );
        if !o.is_empty() {
            break o;
        }
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the refinement never started"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let victim = workers
        .iter()
        .position(|w| owner.contains(&format!("-{}-", w.pid())))
        .unwrap_or_else(|| panic!("no worker of this test owns the job: {owner}"));
    // Let it trace a little, so that the kill lands inside the work.
    std::thread::sleep(Duration::from_millis(300));
    let still = psql(
        &s.database,
        &format!("SELECT state FROM jobs WHERE id = {job}"),
    );
    assert_eq!(
        still, "running",
        "the job ended before the kill; raise MORE"
    );
    workers[victim].kill9();
    // The served version stays servable, byte for byte, until the job is done again.
    let mut served = 0;
    loop {
        let (st, v) = api.get_json(&format!("/scenes/{id}"));
        assert_eq!(st, 200, "{v}");
        if v["version"].as_i64() == Some(2) && v["status"] == "ready" {
            break;
        }
        assert!(v["status"] != "failed", "{v}");
        let (st, b) = api.get_bytes(&exr_path);
        // Compared only when version 1 was current before and after the image request (the
        // retried job may publish version 2 in between).
        let after = api.get_json(&format!("/scenes/{id}")).1;
        if v["version"].as_i64() == Some(1) && after["version"].as_i64() == Some(1) {
            assert_eq!(st, 200);
            assert!(
                b == img1,
                "version 1 changed while its refinement was retried"
            );
            served += 1;
        }
        assert!(
            t.elapsed() < Duration::from_secs(300),
            "gave up waiting: {v}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(served > 0, "version 1 was never served during the retry");
    // Done exactly once: a second attempt, one version, the photon total of one refinement.
    let row = psql(
        &s.database,
        &format!("SELECT state || ' ' || attempts FROM jobs WHERE id = {job}"),
    );
    assert_eq!(
        row, "done 2",
        "the killed job was claimed again once and finished"
    );
    let versions = psql(
        &s.database,
        &format!(
            "SELECT string_agg(version || ':' || photons, ',' ORDER BY version) FROM versions WHERE scene_id = '{id}'"
        ),
    );
    assert_eq!(versions, format!("1:{SMALL},2:{}", SMALL + MORE));
    let (st, img2) = api.get_bytes(&exr_path);
    assert_eq!(st, 200);

    // Relight: a new version without tracing.
    let (st, r) = api.send_json(
        Method::PATCH,
        &format!("/scenes/{id}/lights/light"),
        r#"{"scale": 2}"#,
    );
    assert_eq!(st, 202, "{r}");
    let v3 = api.wait_version(&id, 3);
    assert_eq!(v3["photons"], SMALL + MORE);
    let (st, img3) = api.get_bytes(&exr_path);
    assert_eq!(st, 200);
    assert_ne!(exr(&img3).pixels, exr(&img2).pixels);

    // The embedded mode, from scratch with the same total, gives the same bytes.
    let embedded = Server::start(&root.join("embedded"), &[]);
    let eid = embedded.post_mgf(CORNELL, &format!("photons={}", SMALL + MORE));
    embedded.wait_version(&eid, 1);
    let epath = exr_path.replace(&id, &eid);
    let (st, e2) = embedded.get_bytes(&epath);
    assert_eq!(st, 200);
    assert!(
        e2 == img2,
        "the cluster's refined image differs from the embedded solve's"
    );
    let (st, _) = embedded.send_json(
        Method::PATCH,
        &format!("/scenes/{eid}/lights/light"),
        r#"{"scale": 2}"#,
    );
    assert_eq!(st, 202);
    embedded.wait_version(&eid, 2);
    let (st, e3) = embedded.get_bytes(&epath);
    assert_eq!(st, 200);
    assert!(
        e3 == img3,
        "the cluster's relit image differs from the embedded mode's"
    );

    // Delete: rows and objects go.
    let prefix = format!("scenes/{id}");
    assert!(objects_under(&s.store, &prefix) > 0);
    let r = api
        .http
        .delete(api.url(&format!("/scenes/{id}")))
        .send()
        .expect("DELETE");
    assert_eq!(r.status().as_u16(), 204);
    assert_eq!(api.get_json(&format!("/scenes/{id}")).0, 404);
    assert_eq!(
        psql(
            &s.database,
            &format!("SELECT COUNT(*) FROM jobs WHERE scene_id = '{id}'")
        ),
        "0"
    );
    assert_eq!(
        objects_under(&s.store, &prefix),
        0,
        "objects left after DELETE"
    );
    drop(workers);
    drop(api);
    drop(embedded);
    let _ = std::fs::remove_dir_all(&root);
}

/// The scale-out queue's rules on PostgreSQL itself, in a database of its own (the life
/// cycle's workers must not see these jobs): workers claiming at once never hold two jobs
/// of one scene, an expired lease is claimed again with the next attempt, and only the
/// holder of the lease publishes, once.
#[test]
fn leases_hold_one_job_per_scene_expire_and_publish_once() {
    use photonstore::storage::db::{
        AdmissionLimits, Db, JobKind, JobOutcome, NewScene, VersionRow,
    };
    let Some(s) = services() else { return };
    let name = format!("photonstore_leases_{}", std::process::id());
    psql(&s.database, &format!("DROP DATABASE IF EXISTS {name}"));
    psql(&s.database, &format!("CREATE DATABASE {name}"));
    let (base, _) = s.database.rsplit_once('/').expect("a database URL");
    let url = format!("{base}/{name}");
    let rt = tokio::runtime::Runtime::new().expect("runtime");
    rt.block_on(async {
        let db = Db::connect_postgres(&url).await.expect("connect");
        let limits = AdmissionLimits {
            max_scenes: 10,
            max_queued_jobs: 100,
            max_photons_per_scene: 1_000_000,
        };
        for id in ["a", "b"] {
            let scene = NewScene {
                id,
                name: "n",
                content_hash: "h",
                params: "{}",
                lights: "[]",
                light_scale: "[]",
                warnings: "[]",
            };
            db.insert_scene(&scene, 10, "{}", limits)
                .await
                .expect("insert");
            db.queue_job(id, JobKind::Refine, 10, None, limits, |_| "{}".into())
                .await
                .expect("queue");
        }
        // Eight workers claim at once: one job per scene, the oldest of each.
        let mut claims = Vec::new();
        for w in 0..8 {
            let db = db.clone();
            claims.push(tokio::spawn(async move {
                db.claim_leased(&format!("w{w}"), 1.0).await.expect("claim")
            }));
        }
        let mut held = Vec::new();
        for c in claims {
            if let Some(j) = c.await.expect("join") {
                held.push(j);
            }
        }
        held.sort_by(|x, y| x.scene_id.cmp(&y.scene_id));
        assert_eq!(held.len(), 2, "{held:?}");
        assert_eq!(
            (held[0].scene_id.as_str(), held[0].kind),
            ("a", JobKind::Solve)
        );
        assert_eq!(
            (held[1].scene_id.as_str(), held[1].kind),
            ("b", JobKind::Solve)
        );
        assert!(db.claim_leased("late", 1.0).await.expect("claim").is_none());
        // a's worker renews; b's lease runs out and b's solve is claimed again.
        let owner_a = psql(
            &url,
            &format!("SELECT owner FROM jobs WHERE id = {}", held[0].id),
        );
        let first_b = psql(
            &url,
            &format!("SELECT owner FROM jobs WHERE id = {}", held[1].id),
        );
        tokio::time::sleep(Duration::from_millis(600)).await;
        assert!(
            db.renew_lease(held[0].id, &owner_a, 1.0)
                .await
                .expect("renew")
        );
        tokio::time::sleep(Duration::from_millis(600)).await;
        let again = db
            .claim_leased("w9", 1.0)
            .await
            .expect("claim")
            .expect("b again");
        assert_eq!((again.id, again.attempts), (held[1].id, 2));
        // The first holder of b's job lost it: it can neither renew nor publish.
        let row = VersionRow {
            scene_id: "b".into(),
            version: 1,
            created_at: 0.0,
            photons: 10,
            emitted: "[10]".into(),
            trace_s: 0.0,
            reconstruct_s: 0.0,
            mesh_s: 0.0,
            cumulative_s: 0.0,
            error_estimate: None,
            solution_bytes: 0,
            hit_bytes: 0,
            stats: "{}".into(),
        };
        let version = JobOutcome::Version {
            row: &row,
            objects: "[]",
        };
        assert!(
            !db.renew_lease(again.id, &first_b, 1.0)
                .await
                .expect("renew")
        );
        assert!(
            !db.finish_leased(again.id, &first_b, "b", version)
                .await
                .expect("finish")
        );
        let version = JobOutcome::Version {
            row: &row,
            objects: "[]",
        };
        assert!(
            db.finish_leased(again.id, "w9", "b", version)
                .await
                .expect("finish")
        );
        let version = JobOutcome::Version {
            row: &row,
            objects: "[]",
        };
        assert!(
            !db.finish_leased(again.id, "w9", "b", version)
                .await
                .expect("finish"),
            "a job publishes once"
        );
        assert_eq!(db.versions("b").await.expect("versions").len(), 1);
        let b = db.scene("b").await.expect("scene").expect("b");
        assert_eq!(b.version, 1);
        // b's refinement comes next, now that its solve is done.
        let next = db
            .claim_leased("w9", 1.0)
            .await
            .expect("claim")
            .expect("b's refine");
        assert_eq!((next.scene_id.as_str(), next.kind), ("b", JobKind::Refine));
        db.close().await;
    });
    psql(&s.database, &format!("DROP DATABASE IF EXISTS {name}"));
}
