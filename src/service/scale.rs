//! The scale-out mode: PostgreSQL for the index, an object store for the blobs, and any
//! number of processes (`photonstore serve` for the API, `photonstore worker` for jobs),
//! none of which keeps state of its own.
//!
//! The object store is the source of truth; each process keeps a local cache folder it can
//! always rebuild. A worker that claims a job downloads the scene's latest version into a
//! fresh work folder laid out as the embedded mode's solution folder, runs the job there
//! with the same code ([`super::jobs::run_job`], so the bytes are the embedded mode's),
//! uploads the files that changed under keys no earlier version used (the job and the
//! attempt are in the key), and only then publishes: one database transaction that ends
//! its job (if its lease is still its own), inserts the version row with the list of its
//! objects and moves the scene's current version. A reader fetches a version's objects
//! into a folder of its own (`scenes/{id}/v{N}`, checked against the listed checksums), so
//! it never sees half a version, and the version being served stays servable while later
//! ones are computed.
//!
//! Jobs are rows of our own `jobs` table with a lease (owner, expiry renewed while the job
//! runs) and an attempt count, not a queue crate's: the job row must change state in the
//! same transaction that publishes the version, which is what makes a retried job's result
//! count once. A whole job (a solve, a refinement, a relighting) is the unit; a retried job
//! starts again from the published version, so photons it had traced before its worker died
//! are never added twice.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use crate::cancel::CancelToken;
use crate::storage::StorageError;
use crate::storage::db::{JobOutcome, LeasedJob, SceneStatus, now};
use crate::storage::objects::{Blobs, ObjectEntry};

use super::error::ServiceError;
use super::jobs::{run_job, version_row};
use super::scenes::{Service, scene_dir};
use super::solve::Phase;

/// Where the scale-out mode keeps its state.
#[derive(Debug, Clone)]
pub struct ScaleOutConfig {
    /// `postgres://user:password@host:port/database`.
    pub database: String,
    /// `s3://bucket/prefix` (with the `AWS_*` environment variables) or `file:///folder`.
    pub store: String,
    /// This process's local cache folder.
    pub cache: PathBuf,
    /// Seconds a claimed job's lease lasts without renewal (renewed every quarter of it).
    pub lease_s: f64,
}

/// The scale-out state of a [`Service`].
pub struct ScaleOut {
    pub(crate) blobs: Blobs,
    /// This process's worker identity (the jobs' `owner`).
    pub(crate) owner: String,
    lease_s: f64,
}

/// Tells apart the partial folders of fetches that run at once in this process.
static NEXT_FETCH: AtomicU64 = AtomicU64::new(0);

/// The object key of a scene's JSON, as uploaded (before its first version).
fn scene_key(id: &str) -> String {
    format!("{}/scene.json", Blobs::scene_prefix(id))
}

impl ScaleOut {
    /// Opens the object store of `cfg`.
    ///
    /// # Errors
    /// [`StorageError::Objects`] for a store URL that does not open.
    pub fn open(cfg: &ScaleOutConfig) -> Result<ScaleOut, StorageError> {
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_else(|_| "host".into());
        Ok(ScaleOut {
            blobs: Blobs::open(&cfg.store)?,
            owner: format!("{host}-{}-{:x}", std::process::id(), now().to_bits()),
            lease_s: cfg.lease_s.max(1.0),
        })
    }

    /// Uploads the scene JSON of the new scene `id` from its local folder `dir`.
    pub(super) async fn put_scene(&self, dir: &Path, id: &str) -> Result<(), StorageError> {
        self.blobs
            .put_file(&dir.join("scene.json"), "scene.json", &scene_key(id))
            .await
            .map(|_| ())
    }

    /// Deletes every object of scene `id`.
    pub(super) async fn remove_scene(&self, id: &str) -> Result<(), StorageError> {
        self.blobs
            .delete_prefix(&Blobs::scene_prefix(id))
            .await
            .map(|_| ())
    }

    /// The local folder holding `version` of scene `id` for rendering (its scene, manifest
    /// and function files; hit files are left in the store), fetched when this process does
    /// not have it yet. Folders of older versions of the scene are removed.
    pub(super) async fn version_dir(
        &self,
        svc: &Service,
        id: &str,
        version: u64,
    ) -> Result<PathBuf, ServiceError> {
        let scene = scene_dir(&svc.data, id);
        let dir = scene.join(format!("v{version}"));
        if dir.is_dir() {
            return Ok(dir);
        }
        let Some(objects) = svc.db.version_objects(id, version as i64).await? else {
            return Err(ServiceError::no_scene(id));
        };
        let entries: Vec<ObjectEntry> =
            serde_json::from_str(&objects).map_err(|e| StorageError::Corrupt {
                path: format!("versions({id}, {version}).objects"),
                message: e.to_string(),
            })?;
        let entries: Vec<ObjectEntry> = entries
            .into_iter()
            .filter(|e| !e.path.starts_with("hits/"))
            .collect();
        let partial = scene.join(format!(
            ".v{version}-{}-{}.partial",
            std::process::id(),
            NEXT_FETCH.fetch_add(1, Ordering::Relaxed)
        ));
        if let Err(e) = self.blobs.fetch(&entries, &partial).await {
            let _ = std::fs::remove_dir_all(&partial);
            return Err(e.into());
        }
        if std::fs::rename(&partial, &dir).is_err() {
            // Another request of this process fetched it first.
            let _ = std::fs::remove_dir_all(&partial);
            if !dir.is_dir() {
                return Err(StorageError::Corrupt {
                    path: dir.display().to_string(),
                    message: "the fetched version could not be put in place".into(),
                }
                .into());
            }
        }
        if let Ok(list) = std::fs::read_dir(&scene) {
            for e in list.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                let older = name
                    .strip_prefix('v')
                    .and_then(|n| n.parse::<u64>().ok())
                    .is_some_and(|n| n < version);
                if older {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
        Ok(dir)
    }
}

/// A scale-out worker: claims the next leased job (see [`crate::storage::db::Db::claim_leased`]),
/// runs it, and polls when there is none.
pub(super) async fn leased_worker(svc: Arc<Service>) {
    let Some(scale) = svc.scale.as_ref() else {
        return;
    };
    while !svc.jobs.shutdown_token().is_cancelled() {
        match svc.db.claim_leased(&scale.owner, scale.lease_s).await {
            Ok(Some(job)) => run_leased(&svc, scale, job).await,
            Ok(None) => svc.jobs.idle(Duration::from_millis(500)).await,
            Err(e) => {
                tracing::warn!(error = %e, "claiming a job failed; trying again");
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        }
    }
}

/// Renews the lease of `job` every quarter of its length until `stop` is cancelled; when
/// the lease is lost (expired and claimed by another worker, or the scene deleted), cancels
/// `job_token`, and the job stops and publishes nothing. A database that does not answer
/// is retried until the lease would have run out.
async fn heartbeat(svc: Arc<Service>, job: i64, job_token: CancelToken, stop: CancelToken) {
    let Some(scale) = svc.scale.as_ref() else {
        return;
    };
    let every = Duration::from_secs_f64(scale.lease_s / 4.0);
    let mut held_until = now() + scale.lease_s;
    while !stop.is_cancelled() {
        tokio::time::sleep(every).await;
        if stop.is_cancelled() {
            return;
        }
        match svc.db.renew_lease(job, &scale.owner, scale.lease_s).await {
            Ok(true) => held_until = now() + scale.lease_s,
            Ok(false) => {
                tracing::warn!(job, "lease lost: stopping the job");
                job_token.cancel();
                return;
            }
            Err(e) if now() < held_until => {
                tracing::warn!(job, error = %e, "renewing the lease failed; trying again");
            }
            Err(e) => {
                tracing::warn!(job, error = %e, "lease ran out unrenewed: stopping the job");
                job_token.cancel();
                return;
            }
        }
    }
}

/// Runs one leased job: fetch, run, upload, publish (see the module documentation).
async fn run_leased(svc: &Arc<Service>, scale: &ScaleOut, job: LeasedJob) {
    let id = job.scene_id.clone();
    let cancel = svc.jobs.shutdown_token().child();
    svc.jobs.enter(&id, cancel.clone());
    let work = svc
        .data
        .join("work")
        .join(format!("{id}-j{}-a{}", job.id, job.attempts));
    let key_prefix = format!("{}/j{}-a{}", Blobs::scene_prefix(&id), job.id, job.attempts);
    tracing::info!(scene = %id, job = job.id, attempt = job.attempts, "job claimed");
    let stop_heartbeat = CancelToken::new();
    let beat = tokio::spawn(heartbeat(
        svc.clone(),
        job.id,
        cancel.clone(),
        stop_heartbeat.clone(),
    ));
    let outcome = run_leased_in(svc, scale, &job, &work, &key_prefix, cancel.clone()).await;
    stop_heartbeat.cancel();
    beat.abort();
    match outcome {
        Ok(published) => {
            tracing::info!(scene = %id, job = job.id, published, "job ended");
        }
        Err(e) if cancel.is_cancelled() => {
            tracing::info!(scene = %id, job = job.id, error = %e, "job stopped");
        }
        Err(e) => {
            // Storage failed around the job (the store or the database): the lease runs out
            // and another attempt takes the job.
            tracing::warn!(scene = %id, job = job.id, error = %e, "job left to its lease");
        }
    }
    let _ = std::fs::remove_dir_all(&work);
    svc.jobs.leave(&id);
}

/// The body of [`run_leased`]: whether the job's outcome was published.
async fn run_leased_in(
    svc: &Arc<Service>,
    scale: &ScaleOut,
    job: &LeasedJob,
    work: &Path,
    key_prefix: &str,
    cancel: CancelToken,
) -> Result<bool, ServiceError> {
    let id = job.scene_id.as_str();
    let Some(row) = svc.db.scene(id).await? else {
        return Ok(false);
    };
    let _ = std::fs::remove_dir_all(work);
    std::fs::create_dir_all(work).map_err(crate::storage::error::io_error(work))?;
    let base: Vec<ObjectEntry> = if row.version > 0 {
        let objects = svc
            .db
            .version_objects(id, row.version)
            .await?
            .ok_or_else(|| ServiceError::no_scene(id))?;
        let base: Vec<ObjectEntry> =
            serde_json::from_str(&objects).map_err(|e| StorageError::Corrupt {
                path: format!("versions({id}, {}).objects", row.version),
                message: e.to_string(),
            })?;
        scale.blobs.fetch(&base, work).await?;
        base
    } else {
        vec![
            scale
                .blobs
                .get_file(&scene_key(id), work, "scene.json", None)
                .await?,
        ]
    };
    svc.db.set_status(id, SceneStatus::Tracing, None).await?;
    let result = {
        let (worker, sid) = (svc.clone(), id.to_string());
        let (dir, params, payload) = (work.to_path_buf(), row.params.clone(), job.payload.clone());
        let token = cancel.clone();
        tokio::task::spawn_blocking(move || {
            let progress = |phase: Phase, done: u64, total: u64| {
                worker.jobs.set_progress(&sid, phase, done, total);
            };
            run_job(&dir, &params, &payload, &progress, token)
        })
        .await
        .unwrap_or_else(|e| Err(format!("the job panicked: {e}")))
    };
    if cancel.is_cancelled() {
        // Shutdown or a lost lease: publish nothing. A stopping worker gives its job back
        // at once (it is claimed again as its next attempt).
        if svc.jobs.shutdown_token().is_cancelled() {
            svc.db.release_lease(job.id, &scale.owner).await?;
        }
        return Ok(false);
    }
    let stats = match result {
        Ok(stats) => stats,
        Err(e) => {
            tracing::warn!(scene = %id, error = %e, "job failed");
            return Ok(svc
                .db
                .finish_leased(job.id, &scale.owner, id, JobOutcome::Failed(&e))
                .await?);
        }
    };
    let (entries, moved) = scale.blobs.publish_dir(work, &base, key_prefix).await?;
    tracing::info!(
        scene = %id,
        objects = moved.objects,
        bytes = moved.bytes,
        "uploaded the version's new objects"
    );
    let v = version_row(svc, id, &stats).await;
    let objects = serde_json::to_string(&entries).map_err(|e| StorageError::Corrupt {
        path: key_prefix.to_string(),
        message: e.to_string(),
    })?;
    let published = svc
        .db
        .finish_leased(
            job.id,
            &scale.owner,
            id,
            JobOutcome::Version {
                row: &v,
                objects: &objects,
            },
        )
        .await;
    if let Ok(false) = published {
        // Not ours to publish any more: what this attempt uploaded is referenced by no
        // version. (After an error the commit may still have happened: keep the objects.)
        let _ = scale.blobs.delete_uploaded(&entries, key_prefix).await;
    }
    Ok(published?)
}
