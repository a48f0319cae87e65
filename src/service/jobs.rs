//! The job queue and its workers: solves, refinements and relightings of stored scenes,
//! run one at a time per scene in the order they were queued, off the async threads.
//!
//! Each job drives [`solve::solve_with`], the same entry point as the CLI's `solve` and
//! `refine`, so no phase exists twice. A job records the photon total the scene should reach
//! (`target`), not only how many it adds: a job that was running when the process died is
//! queued again on start-up and traces only what the hit store lacks (an interrupted batch
//! was never committed, so the store is at its last committed batch), then publishes.

use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::cancel::CancelToken;
use crate::pipeline::trace::Budget;
use crate::storage::db::{JobRow, SceneStatus, VersionRow, now};

use super::scenes::{Service, load_upload, scene_dir};
use super::solve::{self, Phase, SolveOptions, SolveParams, SolveStats};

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
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct Progress {
    /// The phase.
    pub phase: Phase,
    /// Fraction of the phase done, in [0, 1].
    pub fraction: f64,
    /// Estimated seconds until the phase ends (`None` until something is done).
    pub eta_s: Option<f64>,
    /// Seconds the phase has run.
    pub elapsed_s: f64,
}

impl Phase {
    /// The scene status a running job in this phase shows.
    pub fn status(self) -> SceneStatus {
        match self {
            Phase::Tracing => SceneStatus::Tracing,
            Phase::Reconstructing => SceneStatus::Reconstructing,
            Phase::Meshing => SceneStatus::Meshing,
        }
    }
}

struct LiveProgress {
    phase: Phase,
    done: u64,
    total: u64,
    since: Instant,
}

/// The live state of the jobs: progress, running jobs with their cancellation tokens, the
/// workers' wake-up and the shutdown token every job's token is a child of.
#[derive(Default)]
pub struct Jobs {
    progress: Mutex<HashMap<String, LiveProgress>>,
    running: Mutex<HashMap<String, CancelToken>>,
    wake: tokio::sync::Notify,
    /// Cancelled when the service stops: workers claim nothing more and running jobs stop.
    shutdown: CancelToken,
}

impl Jobs {
    /// The jobs' state under `shutdown`.
    pub fn new(shutdown: CancelToken) -> Jobs {
        Jobs {
            shutdown,
            ..Jobs::default()
        }
    }

    /// How many jobs are running now.
    pub fn running_count(&self) -> usize {
        self.running.lock().unwrap_or_else(|p| p.into_inner()).len()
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

    /// Asks the running job of scene `id` (if any) to stop: every phase checks its token
    /// at bounded intervals, so it stops within about a second, discards its batch and
    /// publishes nothing.
    pub fn cancel(&self, id: &str) {
        if let Some(token) = self
            .running
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(id)
        {
            token.cancel();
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
            phase: p.phase,
            fraction,
            eta_s: (fraction > 0.0).then(|| elapsed / fraction * (1.0 - fraction)),
            elapsed_s: elapsed,
        })
    }

    /// Registers scene `id`'s running job under `token` (what `cancel`, `is_running` and the
    /// shutdown's wait see).
    pub(super) fn enter(&self, id: &str, token: CancelToken) {
        self.running
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(id.to_string(), token);
    }

    /// Unregisters scene `id`'s job and its progress.
    pub(super) fn leave(&self, id: &str) {
        self.progress
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .remove(id);
        self.running
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .remove(id);
    }

    /// The token every job's token is a child of.
    pub(super) fn shutdown_token(&self) -> &CancelToken {
        &self.shutdown
    }

    /// Waits for a wake-up or `poll`, whichever comes first.
    pub(super) async fn idle(&self, poll: Duration) {
        let notified = self.wake.notified();
        let _ = tokio::time::timeout(poll, notified).await;
    }

    pub(super) fn set_progress(&self, id: &str, phase: Phase, done: u64, total: u64) {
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
                        phase,
                        done,
                        total,
                        since: Instant::now(),
                    },
                );
            }
        }
    }
}

/// A worker: claims the next job whose scene has none running, runs it, and waits for a
/// wake-up (or polls) when the queue is empty. In the scale-out mode it claims leased jobs
/// instead ([`super::scale::leased_worker`]).
pub async fn worker(svc: Arc<Service>) {
    if svc.scale.is_some() {
        return super::scale::leased_worker(svc).await;
    }
    while !svc.jobs.shutdown.is_cancelled() {
        let notified = svc.jobs.wake.notified();
        match svc.db.claim_job().await {
            Ok(Some(job)) => run(&svc, job).await,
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

async fn run(svc: &Arc<Service>, job: JobRow) {
    let id = job.scene_id.clone();
    // Registered before the scene is looked up, and `delete` removes the row before it
    // looks for a running job: either this sees no row, or the delete sees the job and
    // cancels it. Never a job that runs on, unseen, for a deleted scene.
    let cancel = svc.jobs.shutdown.child();
    svc.jobs
        .running
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .insert(id.clone(), cancel.clone());
    let Ok(Some(row)) = svc.db.scene(&id).await else {
        let _ = svc
            .db
            .finish_job(job.id, Some("the scene was deleted"))
            .await;
        leave_running(svc, &id).await;
        return;
    };
    let _ = svc.db.set_status(&id, SceneStatus::Tracing, None).await;
    let worker = svc.clone();
    let (sid, params) = (id.clone(), row.params.clone());
    let result = tokio::task::spawn_blocking(move || {
        let progress = |phase: Phase, done: u64, total: u64| {
            worker.jobs.set_progress(&sid, phase, done, total);
        };
        let dir = scene_dir(&worker.data, &sid);
        let run = || run_job(&dir, &params, &job.payload, &progress, cancel);
        match job_pool() {
            Some(pool) => pool.install(run),
            None => run(),
        }
    })
    .await
    .unwrap_or_else(|e| Err(format!("the job panicked: {e}")));
    svc.jobs
        .progress
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .remove(&id);
    // Publish the outcome, unless the scene was deleted meanwhile.
    let still_there = matches!(svc.db.scene(&id).await, Ok(Some(_)));
    if still_there && svc.jobs.shutdown.is_cancelled() && result.is_err() {
        // Stopped by the shutdown: the job stays `running` in the database, so the next
        // start queues it again and it traces what its batch did not commit.
        leave_running(svc, &id).await;
        return;
    }
    match (&result, still_there) {
        (_, false) => {}
        (Ok(stats), true) => record_version(svc, &id, stats).await,
        (Err(e), true) => tracing::warn!(scene = %id, error = %e, "job failed"),
    }
    let _ = svc
        .db
        .finish_job(job.id, result.as_ref().err().map(String::as_str))
        .await;
    if still_there {
        let (status, reason) = match &result {
            Ok(_) => (SceneStatus::Ready, None),
            Err(e) => (SceneStatus::Failed, Some(e.as_str())),
        };
        // Later jobs of the scene keep it busy: it is queued, not ready, until they run.
        let status = if svc.db.has_pending(&id).await.unwrap_or(false) && result.is_ok() {
            SceneStatus::Queued
        } else {
            status
        };
        let _ = svc.db.set_status(&id, status, reason).await;
    }
    leave_running(svc, &id).await;
}

/// Unregisters scene `id`'s job, then removes the scene's folder if its row is gone: a
/// `DELETE` that saw the job running left the folder to it, and one that comes after this
/// sees no job and removes the folder itself.
async fn leave_running(svc: &Service, id: &str) {
    svc.jobs
        .running
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .remove(id);
    if matches!(svc.db.scene(id).await, Ok(None)) {
        let _ = std::fs::remove_dir_all(scene_dir(&svc.data, id));
    }
}

/// The thread pool jobs run on: one thread per core at a lower scheduling priority, so that
/// renders (rayon's global pool, normal priority) take the cores first while a job runs, and
/// a render's latency stays near a calm server's. `None` if the pool cannot be built (then
/// jobs run on the global pool).
fn job_pool() -> Option<&'static rayon::ThreadPool> {
    static POOL: OnceLock<Option<rayon::ThreadPool>> = OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .thread_name(|i| format!("photonstore-job-{i}"))
            .start_handler(|_| crate::process::lower_thread_priority())
            .build()
            .map_err(|e| tracing::warn!(error = %e, "no low-priority pool for jobs"))
            .ok()
    })
    .as_ref()
}

/// Records a published version's row (its seconds summed with the earlier versions').
async fn record_version(svc: &Service, id: &str, stats: &SolveStats) {
    let v = version_row(svc, id, stats).await;
    if let Err(e) = svc.db.insert_version(&v).await {
        // A scene deleted as its job finished takes its versions with it: not an error.
        if matches!(svc.db.scene(id).await, Ok(Some(_))) {
            tracing::error!(error = %e, "recording a version failed");
        }
    }
}

/// The row of the version a job published (its seconds summed with the earlier versions').
pub(super) async fn version_row(svc: &Service, id: &str, stats: &SolveStats) -> VersionRow {
    let versions = svc.db.versions(id).await.unwrap_or_default();
    let before: f64 = versions
        .iter()
        .rfind(|v| v.version < stats.version as i64)
        .map_or(0.0, |v| v.cumulative_s);
    let s = &stats.seconds;
    VersionRow {
        scene_id: id.to_string(),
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
    }
}

/// The error estimate a version reports: the split-half relative standard error of E,
/// area-weighted over the scene ([`crate::pipeline::error_estimate`]); `None` when the solve
/// skipped it.
fn error_estimate(stats: &SolveStats) -> Option<f64> {
    stats
        .error_estimate
        .as_ref()
        .map(|e| e.rel_std_error)
        .filter(|x| x.is_finite())
}

/// Runs one job to completion on the calling (blocking) thread, in the solution folder
/// `dir`: the photon count goes from the job's payload to the solve, which opens the hit
/// store once and traces what is missing of the job's target.
pub(super) fn run_job(
    dir: &Path,
    params: &str,
    payload: &str,
    progress: &(dyn Fn(Phase, u64, u64) + Sync),
    cancel: CancelToken,
) -> Result<SolveStats, String> {
    let job: JobPayload =
        serde_json::from_str(payload).map_err(|e| format!("job payload unreadable: {e}"))?;
    let params: SolveParams =
        serde_json::from_str(params).map_err(|e| format!("parameters unreadable: {e}"))?;
    let scene = load_upload(dir)?;
    let budget = match job.light {
        Some(light) => Budget::Light {
            light,
            count: job.count,
        },
        None => Budget::All { count: job.count },
    };
    let opts = SolveOptions {
        light_scale: job.light_scale.as_deref(),
        until_total: Some(job.target),
        progress: Some(progress),
        cancel,
    };
    solve::solve_with(&scene, &params, dir, budget, Vec::new(), &opts).map_err(|e| e.to_string())
}
