//! SIGKILL in the middle of a refinement: after a restart the last complete version is served
//! unchanged and the refinement completes from the last committed batch.

mod common;

use common::server::{CORNELL, CORNELL_CAM, Server, exr, temp_data};
use reqwest::Method;

#[test]
fn a_killed_refinement_resumes_after_restart_and_the_old_version_stays_served() {
    let data = temp_data("crash");
    let srv = Server::start(&data, &[]);
    let id = srv.post_mgf(CORNELL, "photons=200000");
    srv.wait_version(&id, 1);
    let path = format!("/scenes/{id}/image?{CORNELL_CAM}&width=32&height=32&spp=1&format=exr");
    let (s, before) = srv.get_bytes(&path);
    assert_eq!(s, 200);
    let (s, _) = srv.send_json(
        Method::POST,
        &format!("/scenes/{id}/photons"),
        r#"{"count": 4000000}"#,
    );
    assert_eq!(s, 202);
    srv.wait_for(&id, |v| {
        v["status"] == "tracing" && v["progress"]["fraction"].as_f64().unwrap_or(0.0) > 0.0
    });
    let (s, during) = srv.get_bytes(&path);
    assert_eq!(s, 200);
    assert_eq!(during, before, "version 1 is served while refining");
    let data = srv.kill();

    let srv = Server::start(&data, &[]);
    let (s, v) = srv.get_json(&format!("/scenes/{id}"));
    assert_eq!(s, 200);
    assert_eq!(v["version"], 1);
    let (s, after) = srv.get_bytes(&path);
    assert_eq!(s, 200);
    assert_eq!(
        after, before,
        "the last complete version is served unchanged"
    );
    let v2 = srv.wait_version(&id, 2);
    assert_eq!(
        v2["photons"], 4_200_000,
        "the refinement completed exactly once"
    );
    let refined = exr(&srv.get_bytes(&path).1);
    assert_ne!(refined.pixels, exr(&before).pixels);
}
