//! The job queue and its workers: solves, refinements and relightings of stored scenes,
//! run one at a time per scene in the order they were queued, off the async threads.
//!
//! Each job drives [`solve::solve_with`], the same entry point as the CLI's `solve` and
//! `refine`, so no phase exists twice. A job records the photon total the scene should reach
//! (`target`), not only how many it adds: a job that was running when the process died is
//! queued again on start-up and traces only what the hit store lacks (an interrupted batch
//! was never committed, so the store is at its last committed batch), then publishes.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::pipeline::trace::Budget;
use crate::scene::{Scene, json};
use crate::service::solve::{self, SolveOptions, SolveParams, SolveStats};
use crate::service::trace_job::open_store;
use crate::storage::db::{Db, JobRow, VersionRow, now};

/// What a queued job does (stored as the job's JSON payload).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobPayload {
    /// Photons this job adds.
    pub count: u64,
    /// Light index when one light is raised alone.
    pub light: Option<u32>,
    /// Photons emitted in all once this job is done (makes a re-run after a crash trace only
    /// what is missing).
    pub target: u64,
    /// New per-light scale factors (relighting); `None` keeps the current ones.
    pub light_scale: Option<Vec<f64>>,
}

/// Progress of the phase a scene's running job is in.
#[derive(Debug, Clone, Serialize)]
pub struct Progress {
    /// tracing|reconstructing|meshing.
    pub phase: String,
    /// Fraction of the phase done, in [0, 1].
    pub fraction: f64,
    /// Estimated seconds until the phase ends (`None` until something is done).
    pub eta_s: Option<f64>,
    /// Seconds the phase has run.
    pub elapsed_s: f64,
}

struct LiveProgress {
    phase: String,
    done: u64,
    total: u64,
    since: Instant,
}

/// The scene service: database, data folder, live progress and the workers' wake-up.
pub struct Service {
    /// The database.
    pub db: Db,
    /// The data folder.
    pub data: PathBuf,
    progress: Mutex<HashMap<String, LiveProgress>>,
    /// Scenes with a running job, each with the flag that cancels it.
    running: Mutex<HashMap<String, Arc<AtomicBool>>>,
    wake: tokio::sync::Notify,
}

/// The folder of a scene's files under the data folder.
pub fn scene_dir(data: &Path, id: &str) -> PathBuf {
    data.join("scenes").join(id)
}

/// The scene as uploaded (native JSON), next to its solution.
pub const UPLOAD_FILE: &str = "upload.json";

impl Service {
    /// A service over `db` and `data`.
    pub fn new(db: Db, data: PathBuf) -> Arc<Service> {
        Arc::new(Service {
            db,
            data,
            progress: Mutex::new(HashMap::new()),
            running: Mutex::new(HashMap::new()),
            wake: tokio::sync::Notify::new(),
        })
    }

    /// Wakes a worker (after queuing a job).
    pub fn wake(&self) {
        self.wake.notify_waiters();
    }

    /// Whether a job of scene `id` is running now.
    pub fn is_running(&self, id: &str) -> bool {
        self.running
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .contains_key(id)
    }

    /// Asks the running job of scene `id` (if any) to stop: it stops at its next wave of
    /// photons or next side, discards its batch and publishes nothing. Used by `DELETE`.
    pub fn cancel(&self, id: &str) {
        if let Some(flag) = self
            .running
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(id)
        {
            flag.store(true, Ordering::Relaxed);
        }
    }

    /// Progress of scene `id`'s running job.
    pub fn progress(&self, id: &str) -> Option<Progress> {
        let map = self.progress.lock().unwrap_or_else(|p| p.into_inner());
        let p = map.get(id)?;
        let fraction = if p.total > 0 {
            (p.done as f64 / p.total as f64).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let elapsed = p.since.elapsed().as_secs_f64();
        Some(Progress {
            phase: p.phase.clone(),
            fraction,
            eta_s: (fraction > 0.0).then(|| elapsed / fraction * (1.0 - fraction)),
            elapsed_s: elapsed,
        })
    }

    fn set_progress(&self, id: &str, phase: &str, done: u64, total: u64) {
        let mut map = self.progress.lock().unwrap_or_else(|p| p.into_inner());
        match map.get_mut(id) {
            Some(p) if p.phase == phase => {
                p.done = done;
                p.total = total;
            }
            _ => {
                map.insert(
                    id.to_string(),
                    LiveProgress {
                        phase: phase.to_string(),
                        done,
                        total,
                        since: Instant::now(),
                    },
                );
            }
        }
    }

    /// Starts `n` workers on the current tokio runtime, after queuing again the jobs that were
    /// running when the process last stopped.
    ///
    /// # Errors
    /// SQLite errors.
    pub async fn start(self: &Arc<Self>, n: usize) -> Result<(), sqlx::Error> {
        let requeued = self.db.requeue_running().await?;
        if requeued > 0 {
            tracing::info!(requeued, "resuming jobs interrupted by the last stop");
        }
        for _ in 0..n.max(1) {
            let svc = self.clone();
            tokio::spawn(async move { svc.worker().await });
        }
        Ok(())
    }

    async fn worker(self: Arc<Self>) {
        loop {
            let notified = self.wake.notified();
            match self.db.claim_job().await {
                Ok(Some(job)) => self.run(job).await,
                Ok(None) => {
                    // Wait for a new job (or poll again: a wake-up may race the claim).
                    let _ = tokio::time::timeout(Duration::from_millis(500), notified).await;
                }
                Err(e) => {
                    tracing::error!(error = %e, "claiming a job failed");
                    tokio::time::sleep(Duration::from_secs(1)).await;
                }
            }
        }
    }

    async fn run(self: &Arc<Self>, job: JobRow) {
        let id = job.scene_id.clone();
        let Ok(Some(row)) = self.db.scene(&id).await else {
            let _ = self
                .db
                .finish_job(job.id, Some("the scene was deleted"))
                .await;
            return;
        };
        let cancel = Arc::new(AtomicBool::new(false));
        self.running
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(id.clone(), cancel.clone());
        let _ = self.db.set_status(&id, "tracing", None).await;
        let svc = self.clone();
        let (sid, params) = (id.clone(), row.params.clone());
        let result = tokio::task::spawn_blocking(move || {
            let progress = |phase: &str, done: u64, total: u64| {
                svc.set_progress(&sid, phase, done, total);
            };
            run_job(&svc.data, &sid, &params, &job.payload, &progress, &cancel)
        })
        .await
        .unwrap_or_else(|e| Err(format!("the job panicked: {e}")));
        self.progress
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .remove(&id);
        // Publish the outcome, unless the scene was deleted meanwhile.
        let still_there = matches!(self.db.scene(&id).await, Ok(Some(_)));
        match (&result, still_there) {
            (_, false) => {}
            (Ok(stats), true) => {
                let versions = self.db.versions(&id).await.unwrap_or_default();
                let before: f64 = versions
                    .iter()
                    .rfind(|v| v.version < stats.version as i64)
                    .map_or(0.0, |v| v.cumulative_s);
                let s = &stats.seconds;
                let v = VersionRow {
                    scene_id: id.clone(),
                    version: stats.version as i64,
                    created_at: now(),
                    photons: stats.photons as i64,
                    emitted: serde_json::to_string(&stats.emitted).unwrap_or_default(),
                    trace_s: s.trace,
                    reconstruct_s: s.reconstruct,
                    mesh_s: s.mesh,
                    cumulative_s: before + s.trace + s.reconstruct + s.mesh,
                    error_estimate: error_estimate(stats),
                    solution_bytes: stats.solution_bytes as i64,
                    hit_bytes: stats.hit_bytes as i64,
                    stats: serde_json::to_string(stats).unwrap_or_default(),
                };
                if let Err(e) = self.db.insert_version(&v).await {
                    tracing::error!(error = %e, "recording a version failed");
                }
            }
            (Err(e), true) => tracing::warn!(scene = %id, error = %e, "job failed"),
        }
        let _ = self
            .db
            .finish_job(job.id, result.as_ref().err().map(String::as_str))
            .await;
        if still_there {
            let (status, reason) = match &result {
                Ok(_) => ("ready", None),
                Err(e) => ("failed", Some(e.as_str())),
            };
            // Later jobs of the scene keep it busy: it is queued, not ready, until they run.
            let status = if self.db.has_pending(&id).await.unwrap_or(false) && result.is_ok() {
                "queued"
            } else {
                status
            };
            let _ = self.db.set_status(&id, status, reason).await;
        }
        self.running
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .remove(&id);
        if !still_there {
            let _ = std::fs::remove_dir_all(scene_dir(&self.data, &id));
        }
    }
}

/// The error estimate a version reports: the split-half relative standard error of E,
/// area-weighted over the scene ([`crate::service::error_estimate`]); `None` when the solve
/// skipped it.
fn error_estimate(stats: &SolveStats) -> Option<f64> {
    stats
        .error_estimate
        .as_ref()
        .map(|e| e.rel_std_error)
        .filter(|x| x.is_finite())
}

/// Loads the uploaded scene of `id`.
///
/// # Errors
/// A message when the file is missing or unreadable.
pub fn load_upload(data: &Path, id: &str) -> Result<Scene, String> {
    let p = scene_dir(data, id).join(UPLOAD_FILE);
    let bytes = std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))?;
    json::read_bytes(UPLOAD_FILE, &bytes)
        .map(|l| l.scene)
        .map_err(|e| e.to_string())
}

/// Runs one job to completion on the calling (blocking) thread.
fn run_job(
    data: &Path,
    id: &str,
    params: &str,
    payload: &str,
    progress: &(dyn Fn(&str, u64, u64) + Sync),
    cancel: &AtomicBool,
) -> Result<SolveStats, String> {
    let job: JobPayload =
        serde_json::from_str(payload).map_err(|e| format!("job payload unreadable: {e}"))?;
    let params: SolveParams =
        serde_json::from_str(params).map_err(|e| format!("parameters unreadable: {e}"))?;
    let scene = load_upload(data, id)?;
    let dir = scene_dir(data, id);
    // Trace only what the hit store lacks (all of it, unless this is a re-run).
    let have: u64 = open_store(&scene, &params.trace, &dir.join("hits"))
        .map_err(|e| e.to_string())?
        .emitted()
        .iter()
        .sum();
    let count = job.target.saturating_sub(have).min(job.count);
    let budget = match job.light {
        Some(light) => Budget::Light { light, count },
        None => Budget::All { count },
    };
    let opts = SolveOptions {
        light_scale: job.light_scale.as_deref(),
        progress: Some(progress),
        cancel: Some(cancel),
    };
    solve::solve_with(&scene, &params, &dir, budget, Vec::new(), &opts).map_err(|e| e.to_string())
}
