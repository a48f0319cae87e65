//! The scene service: the one door to stored scenes. Every use case the HTTP layer (and
//! anything else that serves scenes) offers is a method of [`Service`]: create a scene,
//! refine it, relight it, delete it, report its status, list them all, render an image of
//! the current version, and its convergence history. The service owns the database, the
//! data folder, the job queue, the loaded versions and the render slots; callers pass plain
//! values and get typed answers or a [`ServiceError`].

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::cancel::CancelToken;
use crate::scene::{Scene, json};
use crate::storage::db::{
    Admission, AdmissionLimits, Db, JobKind, NewScene, Queuing, SceneRow, SceneStatus, VersionRow,
};
use crate::storage::lock::DataLock;
use crate::storage::solution::{SolutionStore, folder_bytes};

use super::error::{BusyWith, Details, ServiceError};
use super::jobs::{self, JobPayload, Jobs, Progress};
use super::limits::Limits;
use super::render::{Encoding, LoadedVersion, RenderError, RenderRequest, VersionCache};
use super::scale::{ScaleOut, ScaleOutConfig};
use super::solve::{LeftOut, SolveError, SolveParams, SolveStats};
use super::trace_job::check_batch;
use super::upload::{Preset, Upload, new_id};

/// The folder of a scene's files under the data folder.
pub fn scene_dir(data: &Path, id: &str) -> PathBuf {
    data.join("scenes").join(id)
}

/// The scene as uploaded by servers before the scene was stored once (read only when its
/// folder has no `scene.json`).
pub const UPLOAD_FILE: &str = "upload.json";

/// Loads the stored scene of the solution folder `dir`: its `scene.json`, the one copy of
/// the expanded scene.
///
/// # Errors
/// A message when the file is missing or unreadable.
pub fn load_upload(dir: &Path) -> Result<Scene, String> {
    let store = SolutionStore::open_existing(dir).map_err(|e| e.to_string())?;
    let (name, bytes) = match store.read_scene().map_err(|e| e.to_string())? {
        Some(b) => ("scene.json", b),
        None => {
            let p = dir.join(UPLOAD_FILE);
            let b = std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))?;
            (UPLOAD_FILE, b)
        }
    };
    json::read_bytes(name, &bytes)
        .map(|l| l.scene)
        .map_err(|e| e.to_string())
}

/// What a client asks for when creating a scene, besides its files (every field optional).
#[derive(Debug, Clone, Default)]
pub struct CreateRequest {
    /// Photons of the first solve (default: the preset's).
    pub photons: Option<u64>,
    /// Quality preset (default draft).
    pub preset: Option<Preset>,
    /// Display name (default: the main file's stem).
    pub name: Option<String>,
    /// Random seed.
    pub seed: Option<u64>,
    /// Reconstruction constant C1.
    pub c1: Option<f64>,
    /// Reconstruction constant C2.
    pub c2: Option<f64>,
    /// Meshing threshold, relative.
    pub rel_threshold: Option<f64>,
    /// Meshing vertex budget.
    pub max_vertices: Option<usize>,
}

/// A checked [`CreateRequest`]: the photon count and the parameters of the first solve.
#[derive(Debug, Clone)]
pub struct CreatePlan {
    photons: u64,
    params: SolveParams,
    name: Option<String>,
}

/// A scene just created: its id and the photons its first solve traces.
#[derive(Debug, Clone, Serialize)]
pub struct Created {
    /// The scene's id.
    pub id: String,
    /// Photons of the first solve.
    pub photons: u64,
}

/// What `/healthz` reports besides "ok".
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct Health {
    /// Solutions loaded in memory (the cache of loaded versions).
    pub loaded_versions: usize,
    /// Their estimated bytes (bounded by `serve --version-cache-bytes`).
    pub loaded_bytes: u64,
    /// Loads of a version from storage so far (concurrent requests for one version share
    /// one load).
    pub version_loads: u64,
    /// Jobs running now.
    pub jobs_running: usize,
    /// Renders running or waiting for a slot.
    pub renders_pending: usize,
}

/// A job just queued.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct Queued {
    /// The scene's id.
    pub id: String,
    /// The job's id.
    pub job: i64,
    /// Photons asked for in all, this job included.
    pub photons_requested: i64,
    /// Whether one light is raised alone (biases the solution).
    pub biased: bool,
}

/// A new power for one light: exactly one of the two.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LightChange {
    /// Factor on the light's power as uploaded.
    pub scale: Option<f64>,
    /// New power, watts (mean over the RGB channels).
    pub power: Option<f64>,
}

/// A relighting just queued.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct Relit {
    /// The scene's id.
    pub id: String,
    /// The job's id.
    pub job: i64,
    /// The light.
    pub light: String,
    /// Its new scale factor.
    pub scale: f64,
}

/// One light of a scene's status.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct LightStatus {
    /// Its name.
    pub name: String,
    /// Its power now (as uploaded times `scale`), watts per channel.
    pub power: Vec<f64>,
    /// Its scale factor.
    pub scale: f64,
    /// Photons it has emitted in the latest version.
    pub photons_emitted: u64,
}

/// Wall seconds of the latest version.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct VersionSeconds {
    /// Its trace phase.
    pub trace: f64,
    /// Its reconstruction.
    pub reconstruct: f64,
    /// Its meshing.
    pub mesh: f64,
    /// Every version's solve seconds up to this one.
    pub cumulative: f64,
}

/// Stored bytes of a scene.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct StorageBytes {
    /// Hit files of the latest version.
    pub hits: i64,
    /// Function files and manifest of the latest version.
    pub solution: i64,
    /// Every byte under the scene's folder now: hits, solution, the stored scene, and the
    /// files of a running job.
    pub total: i64,
}

/// A scene's status: `GET /scenes/{id}`.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct SceneView {
    /// Its id.
    pub id: String,
    /// Display name.
    pub name: String,
    /// Where it stands (a running job's phase).
    pub status: SceneStatus,
    /// Why it failed.
    pub reason: Option<String>,
    /// Latest complete version (0 before the first).
    pub version: i64,
    /// Progress of the running job.
    pub progress: Option<Progress>,
    /// Photons emitted in the latest version.
    pub photons: i64,
    /// Photons asked for in all, queued jobs included.
    pub photons_requested: i64,
    /// The lights.
    pub lights: Vec<LightStatus>,
    /// Seconds of the latest version.
    pub seconds: Option<VersionSeconds>,
    /// Stored bytes.
    pub storage_bytes: StorageBytes,
    /// What the latest version leaves out.
    pub left_out: Option<Vec<LeftOut>>,
    /// Reader warnings.
    pub warnings: serde_json::Value,
    /// Hash of the uploaded files and parameters.
    pub content_hash: String,
    /// The solution's parameters.
    pub params: serde_json::Value,
    /// Split-half error estimate of the latest version.
    pub error_estimate: Option<f64>,
    /// Seconds since the epoch.
    pub created_at: f64,
    /// Where its images are.
    pub image_url: String,
}

/// One version of a scene's convergence history.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct ConvergencePoint {
    /// The version.
    pub version: i64,
    /// Photons emitted.
    pub photons: i64,
    /// Solve seconds up to this version.
    pub seconds: f64,
    /// Its split-half error estimate.
    pub error_estimate: Option<f64>,
}

/// A scene's convergence history: `GET /scenes/{id}/convergence`.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct Convergence {
    /// The scene.
    pub id: String,
    /// One point per version, oldest first.
    pub versions: Vec<ConvergencePoint>,
}

/// An encoded image of a scene's version.
#[derive(Debug, Clone)]
pub struct RenderedImage {
    /// The version rendered.
    pub version: u64,
    /// The encoded image.
    pub bytes: Vec<u8>,
    /// Its content type.
    pub content_type: &'static str,
}

/// A light as stored with its scene: name and power as uploaded.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct StoredLight {
    name: String,
    power: Vec<f64>,
}

/// The service (see the module documentation).
pub struct Service {
    pub(crate) db: Db,
    pub(crate) data: PathBuf,
    pub(crate) jobs: Jobs,
    limits: Limits,
    versions: VersionCache,
    /// Renders running at once (tokio's semaphore is fair: waiters are served in order).
    render_slots: Arc<tokio::sync::Semaphore>,
    /// Renders running or waiting for a slot.
    renders_pending: Arc<AtomicUsize>,
    /// Cancelled by [`Service::shutdown`]; every job's and render's token is its child.
    shutdown: CancelToken,
    /// The data folder's exclusive lock, held while the service lives.
    _lock: DataLock,
    /// The scale-out mode's object store and worker identity; `None` in the embedded mode
    /// (SQLite and the data folder), which is then exactly what it always was.
    pub(crate) scale: Option<ScaleOut>,
}

impl Service {
    /// Opens the data folder (database, migrations), queues again the jobs that were
    /// running when the process last stopped, and starts the workers on the current tokio
    /// runtime.
    ///
    /// # Errors
    /// Storage errors.
    pub async fn open(data: PathBuf, limits: Limits) -> Result<Arc<Service>, ServiceError> {
        let scenes = data.join("scenes");
        std::fs::create_dir_all(&scenes).map_err(crate::storage::error::io_error(&scenes))?;
        let lock = DataLock::acquire(&data)?;
        let db = Db::open(&data).await?;
        let svc = Service::assemble(db, data, limits, lock, None);
        let requeued = svc.db.requeue_running().await?;
        if requeued > 0 {
            tracing::info!(requeued, "resuming jobs interrupted by the last stop");
        }
        let swept = svc.sweep_orphans().await?;
        if swept > 0 {
            tracing::info!(
                swept,
                "removed scene folders with no scene (left by a stop)"
            );
        }
        for _ in 0..svc.limits.workers.max(1) {
            tokio::spawn(jobs::worker(svc.clone()));
        }
        Ok(svc)
    }

    /// Opens the scale-out mode: the PostgreSQL database at `cfg.database` (migrations
    /// run), the object store at `cfg.store`, and `cfg.cache` as this process's own local
    /// cache (locked like a data folder; everything in it can be fetched again). Starts
    /// `limits.workers` leased workers (0 for an API server that runs no jobs). Nothing is
    /// queued again at start: a job whose worker died is claimed again when its lease
    /// expires.
    ///
    /// # Errors
    /// Storage errors; [`ServiceError::Invalid`] for a database URL that is not PostgreSQL.
    pub async fn open_scaled(
        cfg: ScaleOutConfig,
        limits: Limits,
    ) -> Result<Arc<Service>, ServiceError> {
        if !(cfg.database.starts_with("postgres://") || cfg.database.starts_with("postgresql://")) {
            return Err(ServiceError::invalid(format!(
                "--database {}: the scale-out mode runs on PostgreSQL (postgres://...); \
                 leave --database out for the embedded SQLite default",
                cfg.database
            )));
        }
        let scale = ScaleOut::open(&cfg)?;
        let scenes = cfg.cache.join("scenes");
        std::fs::create_dir_all(&scenes).map_err(crate::storage::error::io_error(&scenes))?;
        let lock = DataLock::acquire(&cfg.cache)?;
        let db = Db::connect_postgres(&cfg.database).await?;
        let svc = Service::assemble(db, cfg.cache, limits, lock, Some(scale));
        // The cache of a process that stopped is stale: start from the store.
        for sub in ["scenes", "work"] {
            let dir = svc.data.join(sub);
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).map_err(crate::storage::error::io_error(&dir))?;
        }
        for _ in 0..svc.limits.workers {
            tokio::spawn(jobs::worker(svc.clone()));
        }
        Ok(svc)
    }

    fn assemble(
        db: Db,
        data: PathBuf,
        limits: Limits,
        lock: DataLock,
        scale: Option<ScaleOut>,
    ) -> Arc<Service> {
        let shutdown = CancelToken::new();
        Arc::new(Service {
            db,
            data,
            jobs: Jobs::new(shutdown.clone()),
            versions: VersionCache::new(limits.version_cache_bytes),
            render_slots: Arc::new(tokio::sync::Semaphore::new(limits.render_slots.max(1))),
            renders_pending: Arc::new(AtomicUsize::new(0)),
            limits,
            shutdown,
            _lock: lock,
            scale,
        })
    }

    /// Stops the service: workers claim nothing more, running jobs and renders are
    /// cancelled (a job stopped this way stays in the queue and resumes at the next start),
    /// and this waits up to `grace` for them to stop.
    pub async fn shutdown(&self, grace: Duration) {
        self.shutdown.cancel();
        self.jobs.wake();
        let until = Instant::now() + grace;
        while (self.jobs.running_count() > 0 || self.renders_pending.load(Ordering::Relaxed) > 0)
            && Instant::now() < until
        {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// Removes every scene folder that no scene row names (a scene deleted while its job
    /// ran, when the process stopped before the job noticed). Returns how many went.
    async fn sweep_orphans(&self) -> Result<usize, ServiceError> {
        let known: std::collections::HashSet<String> =
            self.db.scenes().await?.into_iter().map(|r| r.id).collect();
        let scenes = self.data.join("scenes");
        let entries =
            std::fs::read_dir(&scenes).map_err(crate::storage::error::io_error(&scenes))?;
        let mut swept = 0;
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if e.path().is_dir() && !known.contains(&name) {
                std::fs::remove_dir_all(e.path())
                    .map_err(crate::storage::error::io_error(&e.path()))?;
                swept += 1;
            }
        }
        Ok(swept)
    }

    /// The scale-out worker identity of this process (`None` in the embedded mode).
    pub fn worker_id(&self) -> Option<&str> {
        self.scale.as_ref().map(|s| s.owner.as_str())
    }

    /// The limits the service enforces.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The data folder.
    pub fn data(&self) -> &Path {
        &self.data
    }

    /// Checks that the database answers, and reports what the process holds: loaded
    /// versions and their estimated bytes, running jobs and renders.
    ///
    /// # Errors
    /// [`ServiceError::Storage`].
    pub async fn health(&self) -> Result<Health, ServiceError> {
        self.db.ping().await?;
        if let Some(scale) = &self.scale {
            scale.blobs.ping().await?;
        }
        let (loaded_versions, loaded_bytes) = self.versions.usage();
        Ok(Health {
            loaded_versions,
            loaded_bytes,
            version_loads: self.versions.loads(),
            jobs_running: self.jobs.running_count(),
            renders_pending: self.renders_pending.load(Ordering::Relaxed),
        })
    }

    /// Checks a creation request before its files are read: the photon count against the
    /// limits, the parameters against their ranges.
    ///
    /// # Errors
    /// [`ServiceError::Invalid`].
    pub fn plan_create(&self, req: CreateRequest) -> Result<CreatePlan, ServiceError> {
        let photons = req
            .photons
            .unwrap_or_else(|| req.preset.unwrap_or(Preset::Draft).photons());
        self.check_photons(photons, 0)?;
        let mut params = SolveParams::default();
        if let Some(seed) = req.seed {
            params.trace.seed = seed;
        }
        if let Some(c1) = req.c1 {
            params.reconstruct.c1 = c1;
        }
        if let Some(c2) = req.c2 {
            params.reconstruct.c2 = c2;
        }
        if let Some(t) = req.rel_threshold {
            params.mesh.rel_threshold = t;
        }
        if let Some(n) = req.max_vertices {
            params.mesh.max_vertices = n;
        }
        params
            .trace
            .validate()
            .and_then(|()| params.reconstruct.validate())
            .and_then(|()| params.mesh.validate())
            .map_err(|e| ServiceError::invalid(format!("parameters: {e}")))?;
        Ok(CreatePlan {
            photons,
            params,
            name: req.name,
        })
    }

    /// Stores an uploaded scene and queues its first solve.
    ///
    /// # Errors
    /// [`ServiceError::BadRequest`] for an empty upload or a long name,
    /// [`ServiceError::TooManyScenes`], [`ServiceError::SceneInvalid`] for a scene that does
    /// not read or has no light, storage errors.
    pub async fn create_scene(
        &self,
        plan: CreatePlan,
        upload: Upload,
    ) -> Result<Created, ServiceError> {
        if upload.is_blank() {
            return Err(ServiceError::bad_request("the scene is empty"));
        }
        // Early answers before the parse; the insert checks both limits again atomically.
        if self.db.count_scenes().await? >= self.limits.max_scenes {
            return Err(ServiceError::TooManyScenes {
                limit: self.limits.max_scenes,
            });
        }
        self.check_queue().await?;
        // Parse off the async threads: a large MGF file is real work.
        let content_hash = upload.content_hash(&plan.params);
        let max_surfaces = self.limits.max_surfaces;
        let default_name = upload.stem();
        // Stopped when this request's future is dropped (the client went away) or by the
        // shutdown.
        let guard = self.shutdown.child().drop_guard();
        let cancel = guard.token();
        let (scene, warnings) =
            tokio::task::spawn_blocking(move || upload.read(max_surfaces, &cancel))
                .await
                .map_err(|e| ServiceError::Pipeline(format!("reading the upload: {e}")))??;
        if scene.lights.is_empty() {
            return Err(ServiceError::invalid(
                "the scene has no lights (no emitting material, point or spot light)",
            ));
        }
        let name = plan.name.unwrap_or(default_name);
        if name.len() > 200 {
            return Err(ServiceError::bad_request("name: at most 200 bytes"));
        }
        let scene_json = json::to_string(&scene);
        let max_scene = self.limits.max_scene_bytes;
        if scene_json.len() as u64 > max_scene {
            return Err(ServiceError::Invalid {
                message: format!(
                    "the scene expands to {} bytes of geometry and materials; the limit is {max_scene}",
                    scene_json.len()
                ),
                details: Some(Details::Limit { limit: max_scene }),
            });
        }
        // Store the scene file (once: the solution folder's own copy), then the row that
        // refers to it; a refused row takes its folder with it.
        let id = new_id(&content_hash);
        let dir = scene_dir(&self.data, &id);
        SolutionStore::open(&dir)?.write_scene(scene_json.as_bytes())?;
        if let Some(scale) = &self.scale {
            // The store holds the scene before the row that names it.
            scale.put_scene(&dir, &id).await?;
        }
        let lights: Vec<StoredLight> = scene
            .lights
            .iter()
            .enumerate()
            .map(|(i, l)| StoredLight {
                name: l.name.clone(),
                power: scene.light_power(i).to_array().to_vec(),
            })
            .collect();
        let payload = JobPayload {
            count: plan.photons,
            light: None,
            target: plan.photons,
            light_scale: None,
        };
        let admission = self
            .db
            .insert_scene(
                &NewScene {
                    id: &id,
                    name: &name,
                    content_hash: &content_hash,
                    params: &to_json(&plan.params)?,
                    lights: &to_json(&lights)?,
                    light_scale: &to_json(&vec![1.0; scene.lights.len()])?,
                    warnings: &to_json(&warnings)?,
                },
                plan.photons,
                &to_json(&payload)?,
                self.admission(),
            )
            .await;
        match admission {
            Ok(Admission::Admitted) => {}
            refused => {
                let _ = std::fs::remove_dir_all(&dir);
                if let Some(scale) = &self.scale {
                    let _ = scale.remove_scene(&id).await;
                }
                match refused? {
                    Admission::TooManyScenes => {
                        return Err(ServiceError::TooManyScenes {
                            limit: self.limits.max_scenes,
                        });
                    }
                    _ => return Err(self.queue_full()),
                }
            }
        }
        self.jobs.wake();
        Ok(Created {
            id,
            photons: plan.photons,
        })
    }

    /// Every scene's status, oldest first.
    ///
    /// # Errors
    /// Storage errors.
    pub async fn list(&self) -> Result<Vec<SceneView>, ServiceError> {
        let mut out = Vec::new();
        for row in self.db.scenes().await? {
            out.push(self.describe(&row).await?);
        }
        Ok(out)
    }

    /// Scene `id`'s status.
    ///
    /// # Errors
    /// [`ServiceError::NotFound`], storage errors.
    pub async fn status(&self, id: &str) -> Result<SceneView, ServiceError> {
        let row = self.scene(id).await?;
        self.describe(&row).await
    }

    /// Scene `id`'s versions: photons, cumulative solve seconds and error estimate each.
    ///
    /// # Errors
    /// [`ServiceError::NotFound`], storage errors.
    pub async fn convergence(&self, id: &str) -> Result<Convergence, ServiceError> {
        self.scene(id).await?;
        let versions = self
            .db
            .versions(id)
            .await?
            .iter()
            .map(|v| ConvergencePoint {
                version: v.version,
                photons: v.photons,
                seconds: v.cumulative_s,
                error_estimate: v.error_estimate,
            })
            .collect();
        Ok(Convergence {
            id: id.to_string(),
            versions,
        })
    }

    /// Deletes scene `id`: rows first (so nothing new starts), then the files; a running
    /// job is cancelled, finishes its batch, and its worker removes the folder then.
    ///
    /// # Errors
    /// [`ServiceError::NotFound`], storage errors.
    pub async fn delete(&self, id: &str) -> Result<(), ServiceError> {
        if !self.db.delete_scene(id).await? {
            return Err(ServiceError::no_scene(id));
        }
        self.jobs.cancel(id);
        self.versions.remove(id);
        if let Some(scale) = &self.scale {
            // A worker elsewhere sees its lease gone at its next renewal, stops, and
            // deletes what it uploaded; this process's cache is only a cache.
            scale.remove_scene(id).await?;
            if !self.jobs.is_running(id) {
                let _ = std::fs::remove_dir_all(scene_dir(&self.data, id));
            }
            return Ok(());
        }
        if !self.jobs.is_running(id) {
            let _ = std::fs::remove_dir_all(scene_dir(&self.data, id));
        }
        Ok(())
    }

    /// Queues a refinement of scene `id` by `count` photons, for one light alone when
    /// `light` names one (which biases the solution).
    ///
    /// # Errors
    /// [`ServiceError::NotFound`] for the scene or the light, [`ServiceError::Invalid`]
    /// beyond a photon limit, [`ServiceError::Busy`] when the job queue is full.
    pub async fn refine(
        &self,
        id: &str,
        count: u64,
        light: Option<&str>,
    ) -> Result<Queued, ServiceError> {
        let row = self.scene(id).await?;
        self.check_photons(count, row.photons_requested.max(0) as u64)?;
        let light = match light {
            None => None,
            Some(name) => Some(light_index(&row, name)? as u32),
        };
        let queuing = self
            .db
            .queue_job(
                id,
                JobKind::Refine,
                count,
                None,
                self.admission(),
                |target| {
                    serde_json::to_string(&JobPayload {
                        count,
                        light,
                        target: target.max(0) as u64,
                        light_scale: None,
                    })
                    .unwrap_or_default()
                },
            )
            .await?;
        let (job, total) = self.queued(id, queuing)?;
        self.jobs.wake();
        Ok(Queued {
            id: id.to_string(),
            job,
            photons_requested: total,
            biased: light.is_some(),
        })
    }

    /// Queues a relighting of light `name` of scene `id`: reconstruction and meshing only
    /// (the hits keep their light's number).
    ///
    /// # Errors
    /// [`ServiceError::NotFound`] for the scene or the light, [`ServiceError::Invalid`] for
    /// a change that is not exactly one finite factor in [0, 1e6], [`ServiceError::Busy`]
    /// when the job queue is full.
    pub async fn relight(
        &self,
        id: &str,
        name: &str,
        change: LightChange,
    ) -> Result<Relit, ServiceError> {
        let row = self.scene(id).await?;
        let i = light_index(&row, name)?;
        let lights = stored_lights(&row);
        let base: f64 = lights[i].power.iter().sum::<f64>() / 3.0;
        let k = match (change.scale, change.power) {
            (Some(s), None) => s,
            (None, Some(p)) if base > 0.0 => p / base,
            (None, Some(_)) => {
                return Err(ServiceError::invalid("the light has no power to scale"));
            }
            _ => {
                return Err(ServiceError::invalid(
                    "give exactly one of \"scale\" and \"power\"",
                ));
            }
        };
        if !(k.is_finite() && (0.0..=1e6).contains(&k)) {
            return Err(ServiceError::invalid(format!(
                "scale {k}: expected a finite number in [0, 1e6]"
            )));
        }
        let mut scale: Vec<f64> = serde_json::from_str(&row.light_scale).unwrap_or_default();
        scale.resize(lights.len(), 1.0);
        scale[i] = k;
        let scale_json = to_json(&scale)?;
        let queuing = self
            .db
            .queue_job(
                id,
                JobKind::Relight,
                0,
                Some(&scale_json),
                self.admission(),
                |target| {
                    serde_json::to_string(&JobPayload {
                        count: 0,
                        light: None,
                        target: target.max(0) as u64,
                        light_scale: Some(scale.clone()),
                    })
                    .unwrap_or_default()
                },
            )
            .await?;
        let (job, _) = self.queued(id, queuing)?;
        self.jobs.wake();
        Ok(Relit {
            id: id.to_string(),
            job,
            light: name.to_string(),
            scale: k,
        })
    }

    /// The latest complete version of scene `id` (what an image shows, and its ETag's).
    ///
    /// # Errors
    /// [`ServiceError::NotFound`]; [`ServiceError::NoVersion`] before the first version.
    pub async fn current_version(&self, id: &str) -> Result<u64, ServiceError> {
        let row = self.scene(id).await?;
        if row.version <= 0 {
            return Err(ServiceError::NoVersion {
                message: format!(
                    "scene '{id}' has no complete solution yet (status {}); poll /scenes/{id}",
                    status_name(row.status)
                ),
            });
        }
        Ok(row.version as u64)
    }

    /// Checks an image request against the limits (pixels, samples per pixel) and the
    /// camera's own validity.
    ///
    /// # Errors
    /// [`ServiceError::BadRequest`] naming the limit or the camera's problem.
    pub fn check_image(&self, req: &RenderRequest) -> Result<(), ServiceError> {
        let (width, height) = (req.camera.width, req.camera.height);
        let pixels = u64::from(width) * u64::from(height);
        if pixels > self.limits.max_image_pixels {
            return Err(ServiceError::BadRequest {
                message: format!(
                    "image {width}x{height} has {pixels} pixels; the limit is {}",
                    self.limits.max_image_pixels
                ),
                details: Some(Details::Limit {
                    limit: self.limits.max_image_pixels,
                }),
            });
        }
        if req.spp > self.limits.max_spp {
            return Err(ServiceError::bad_request(format!(
                "spp = {} exceeds the limit of {}",
                req.spp, self.limits.max_spp
            )));
        }
        let samples = pixels.saturating_mul(u64::from(req.spp.max(1)));
        let max = self.limits.max_render_samples;
        if samples > max {
            return Err(ServiceError::BadRequest {
                message: format!(
                    "{width}x{height} at {} spp is {samples} samples; the limit is {max} samples \
                     per render (fewer pixels or fewer spp)",
                    req.spp
                ),
                details: Some(Details::Limit { limit: max }),
            });
        }
        req.camera.validate().map_err(ServiceError::bad_request)
    }

    /// Renders `req` of scene `id`'s latest complete version and encodes it. Renders run
    /// `render_slots` at a time in arrival order with at most `render_queue` waiting;
    /// beyond that the answer is [`ServiceError::Busy`].
    ///
    /// # Errors
    /// [`ServiceError::Busy`]; [`ServiceError::NoVersion`]; [`ServiceError::Corrupt`] for a
    /// damaged stored solution; [`ServiceError::BadRequest`] for an unusable camera.
    pub async fn render_image(
        &self,
        id: &str,
        req: RenderRequest,
        encoding: Encoding,
    ) -> Result<RenderedImage, ServiceError> {
        let pending = PendingRender::enter(&self.renders_pending);
        let (slots, queue) = (self.limits.render_slots, self.limits.render_queue);
        if pending.count > slots.max(1) + queue {
            return Err(ServiceError::Busy {
                message: format!(
                    "{slots} renders are running and {queue} waiting; try again shortly"
                ),
                what: BusyWith::Renders,
                retry_after_s: 1,
            });
        }
        let permit = self
            .render_slots
            .clone()
            .acquire_owned()
            .await
            .map_err(|e| ServiceError::Pipeline(format!("render slots: {e}")))?;
        let loaded = self.loaded(id).await?;
        let version = loaded.version;
        // Cancelled when this future is dropped (the client went away), when the time limit
        // passes, or by the shutdown.
        let timeout = super::limits::seconds(self.limits.render_timeout_s);
        let guard = self
            .shutdown
            .child_until(Instant::now() + timeout)
            .drop_guard();
        let cancel = guard.token();
        let bytes = tokio::task::spawn_blocking(move || {
            let _permit = permit;
            let _pending = pending;
            let img = match loaded.render_cancellable(&req, &cancel) {
                Ok(img) => img,
                Err(RenderError::Camera(m)) => return Err(ServiceError::bad_request(m)),
                Err(RenderError::Cancelled(c)) => return Err(render_stopped(c, timeout)),
            };
            encoding.encode(&img).map_err(ServiceError::Pipeline)
        })
        .await
        .map_err(|e| ServiceError::Pipeline(format!("the render panicked: {e}")))??;
        drop(guard);
        Ok(RenderedImage {
            version,
            bytes,
            content_type: encoding.content_type(),
        })
    }

    /// Exports scene `id`'s latest complete version as GLB with `exposure` baked in
    /// ([`super::export::export_loaded`]). Only the latest version's files are stored, so a
    /// `version` asked for must name it. The export holds a render slot: it costs what a
    /// render does, and waits and is refused as renders are.
    ///
    /// # Errors
    /// [`ServiceError::BadRequest`] for an exposure that is not a positive number;
    /// [`ServiceError::NoVersion`] before the first version or for a version not stored;
    /// [`ServiceError::Busy`]; [`ServiceError::Invalid`] for a scene too large for one GLB.
    pub async fn export_glb(
        &self,
        id: &str,
        version: Option<u64>,
        exposure: f64,
    ) -> Result<super::export::ExportedGlb, ServiceError> {
        if !(exposure.is_finite() && exposure > 0.0) {
            return Err(ServiceError::bad_request(format!(
                "exposure = {exposure}: expected a positive number"
            )));
        }
        let pending = PendingRender::enter(&self.renders_pending);
        let (slots, queue) = (self.limits.render_slots, self.limits.render_queue);
        if pending.count > slots.max(1) + queue {
            return Err(ServiceError::Busy {
                message: format!(
                    "{slots} renders are running and {queue} waiting; try again shortly"
                ),
                what: BusyWith::Renders,
                retry_after_s: 1,
            });
        }
        let permit = self
            .render_slots
            .clone()
            .acquire_owned()
            .await
            .map_err(|e| ServiceError::Pipeline(format!("render slots: {e}")))?;
        let loaded = self.loaded(id).await?;
        if let Some(v) = version.filter(|v| *v != loaded.version) {
            return Err(ServiceError::NoVersion {
                message: format!(
                    "scene '{id}' stores version {} only; version {v} is not available",
                    loaded.version
                ),
            });
        }
        let version = loaded.version;
        let glb = tokio::task::spawn_blocking(move || {
            let _permit = permit;
            let _pending = pending;
            super::export::export_loaded(&loaded, exposure)
        })
        .await
        .map_err(|e| ServiceError::Pipeline(format!("the export panicked: {e}")))?
        .map_err(|e| match e {
            crate::pipeline::export::ExportError::Exposure(_)
            | crate::pipeline::export::ExportError::TooLarge(_) => {
                ServiceError::invalid(e.to_string())
            }
            other => ServiceError::Pipeline(other.to_string()),
        })?;
        Ok(super::export::ExportedGlb {
            version,
            glb: glb.glb,
        })
    }

    /// The loaded latest version of scene `id`, from memory or from its folder.
    async fn loaded(&self, id: &str) -> Result<Arc<LoadedVersion>, ServiceError> {
        let version = self.current_version(id).await?;
        self.versions
            .get_or_load(id, version, || self.load_version(id, version))
            .await
    }

    /// Reads scene `id`'s newest version (at least `version`) and caches it.
    async fn load_version(
        &self,
        id: &str,
        version: u64,
    ) -> Result<Arc<LoadedVersion>, ServiceError> {
        let dir = match &self.scale {
            Some(scale) => scale.version_dir(self, id, version).await?,
            None => scene_dir(&self.data, id),
        };
        let open = || {
            let dir = dir.clone();
            tokio::task::spawn_blocking(move || LoadedVersion::open(&dir))
        };
        let mut l = open()
            .await
            .map_err(|e| ServiceError::Pipeline(format!("loading the solution: {e}")))?;
        // A version published during the load deletes the files the load was reading:
        // load the new one.
        if l.is_err()
            && self
                .db
                .scene(id)
                .await?
                .is_some_and(|r| r.version as u64 != version)
        {
            l = open()
                .await
                .map_err(|e| ServiceError::Pipeline(format!("loading the solution: {e}")))?;
        }
        let l = match l {
            Ok(l) => Arc::new(l),
            // A DELETE that raced this load removed the folder: the scene is gone, not
            // damaged.
            Err(_) if self.db.scene(id).await?.is_none() => {
                return Err(ServiceError::no_scene(id));
            }
            Err(e) => return Err(load_error(id, e)),
        };
        // A scene deleted while it loaded is not cached again.
        if self.db.scene(id).await?.is_none() {
            return Err(ServiceError::no_scene(id));
        }
        self.versions.put(id, l.clone());
        Ok(l)
    }

    async fn scene(&self, id: &str) -> Result<SceneRow, ServiceError> {
        self.db
            .scene(id)
            .await?
            .ok_or_else(|| ServiceError::no_scene(id))
    }

    async fn describe(&self, row: &SceneRow) -> Result<SceneView, ServiceError> {
        let versions = self.db.versions(&row.id).await?;
        let mut view = describe(row, versions.last(), self.jobs.progress(&row.id));
        if self.scale.is_some() {
            // The objects of the latest version (the local folder is only a cache).
            return Ok(view);
        }
        let dir = scene_dir(&self.data, &row.id);
        let on_disk = tokio::task::spawn_blocking(move || folder_bytes(&dir))
            .await
            .unwrap_or(0);
        view.storage_bytes.total = i64::try_from(on_disk).unwrap_or(i64::MAX);
        Ok(view)
    }

    /// Checks `count` more photons against the limits, with `have` asked for already.
    fn check_photons(&self, count: u64, have: u64) -> Result<(), ServiceError> {
        let lim = &self.limits;
        if count == 0 {
            return Err(ServiceError::invalid("photons: at least 1"));
        }
        if count > lim.max_photons_per_request {
            return Err(ServiceError::Invalid {
                message: format!(
                    "photons = {count} exceeds the limit of {} per request",
                    lim.max_photons_per_request
                ),
                details: Some(Details::Limit {
                    limit: lim.max_photons_per_request,
                }),
            });
        }
        if have.saturating_add(count) > lim.max_photons_per_scene {
            return Err(ServiceError::Invalid {
                message: format!(
                    "the scene would reach {} photons; the limit is {} per scene",
                    have.saturating_add(count),
                    lim.max_photons_per_scene
                ),
                details: Some(Details::Limit {
                    limit: lim.max_photons_per_scene,
                }),
            });
        }
        check_batch(count, have).map_err(ServiceError::invalid)
    }

    async fn check_queue(&self) -> Result<(), ServiceError> {
        if self.db.pending_jobs().await? >= self.limits.max_queued_jobs {
            return Err(self.queue_full());
        }
        Ok(())
    }

    fn queue_full(&self) -> ServiceError {
        ServiceError::Busy {
            message: format!(
                "{} jobs are queued or running; try again later",
                self.limits.max_queued_jobs
            ),
            what: BusyWith::Jobs,
            retry_after_s: 5,
        }
    }

    /// The limits the database admits scenes and jobs under.
    fn admission(&self) -> AdmissionLimits {
        let lim = &self.limits;
        AdmissionLimits {
            max_scenes: lim.max_scenes,
            max_queued_jobs: lim.max_queued_jobs,
            max_photons_per_scene: i64::try_from(lim.max_photons_per_scene).unwrap_or(i64::MAX),
        }
    }

    /// The job and photon total of a queuing, or the limit that refused it.
    fn queued(&self, id: &str, q: Queuing) -> Result<(i64, i64), ServiceError> {
        match q {
            Queuing::Queued { job, total } => Ok((job, total)),
            Queuing::NoScene => Err(ServiceError::no_scene(id)),
            Queuing::QueueFull => Err(self.queue_full()),
            Queuing::TooManyPhotons { total } => Err(ServiceError::Invalid {
                message: format!(
                    "the scene would reach {total} photons; the limit is {} per scene",
                    self.limits.max_photons_per_scene
                ),
                details: Some(Details::Limit {
                    limit: self.limits.max_photons_per_scene,
                }),
            }),
        }
    }
}

/// The status of `row` with its latest version and its running job's progress.
fn describe(row: &SceneRow, latest: Option<&VersionRow>, progress: Option<Progress>) -> SceneView {
    let stats: Option<SolveStats> = latest.and_then(|v| serde_json::from_str(&v.stats).ok());
    let emitted: Vec<u64> = latest
        .and_then(|v| serde_json::from_str(&v.emitted).ok())
        .unwrap_or_default();
    let scale: Vec<f64> = serde_json::from_str(&row.light_scale).unwrap_or_default();
    let lights = stored_lights(row)
        .into_iter()
        .enumerate()
        .map(|(i, l)| {
            let k = scale.get(i).copied().unwrap_or(1.0);
            LightStatus {
                name: l.name,
                power: l.power.iter().map(|p| p * k).collect(),
                scale: k,
                photons_emitted: emitted.get(i).copied().unwrap_or(0),
            }
        })
        .collect();
    let status = match &progress {
        Some(p) => p.phase.status(),
        None => row.status,
    };
    let (hits, solution) = latest.map_or((0, 0), |v| (v.hit_bytes, v.solution_bytes));
    SceneView {
        id: row.id.clone(),
        name: row.name.clone(),
        status,
        reason: row.reason.clone(),
        version: row.version,
        progress,
        photons: latest.map_or(0, |v| v.photons),
        photons_requested: row.photons_requested,
        lights,
        seconds: latest.map(|v| VersionSeconds {
            trace: v.trace_s,
            reconstruct: v.reconstruct_s,
            mesh: v.mesh_s,
            cumulative: v.cumulative_s,
        }),
        storage_bytes: StorageBytes {
            hits,
            solution,
            total: hits + solution,
        },
        left_out: stats.map(|s| s.left_out),
        warnings: serde_json::from_str(&row.warnings).unwrap_or(serde_json::Value::Null),
        content_hash: row.content_hash.clone(),
        params: serde_json::from_str(&row.params).unwrap_or(serde_json::Value::Null),
        error_estimate: latest.and_then(|v| v.error_estimate),
        created_at: row.created_at,
        image_url: format!("/scenes/{}/image", row.id),
    }
}

fn stored_lights(row: &SceneRow) -> Vec<StoredLight> {
    serde_json::from_str(&row.lights).unwrap_or_default()
}

/// The index of light `name` of the scene in `row`.
fn light_index(row: &SceneRow, name: &str) -> Result<usize, ServiceError> {
    let lights = stored_lights(row);
    lights
        .iter()
        .position(|l| l.name == name)
        .ok_or_else(|| ServiceError::NotFound {
            message: format!("no light named '{name}'"),
            details: Some(Details::Lights {
                lights: lights.into_iter().map(|l| l.name).collect(),
            }),
        })
}

/// The status's name as the API spells it.
fn status_name(s: SceneStatus) -> String {
    serde_json::to_value(s)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

fn to_json<T: Serialize + ?Sized>(v: &T) -> Result<String, ServiceError> {
    serde_json::to_string(v).map_err(|e| ServiceError::Pipeline(format!("encoding JSON: {e}")))
}

/// The answer for a render its token stopped: past its time limit (503, try smaller), or
/// stopped by the shutdown or a client that left (nobody reads it).
fn render_stopped(c: crate::cancel::Cancelled, timeout: Duration) -> ServiceError {
    let message = match c {
        crate::cancel::Cancelled::Deadline => format!(
            "the render ran past its limit of {} s; ask for fewer pixels or spp",
            timeout.as_secs_f64()
        ),
        crate::cancel::Cancelled::Requested => "the render was stopped".to_string(),
    };
    ServiceError::Busy {
        message,
        what: BusyWith::Renders,
        retry_after_s: 1,
    }
}

/// A solution that cannot be loaded: damaged files are reported as such (the data on the
/// server is bad), a missing version as [`ServiceError::NoVersion`].
fn load_error(id: &str, e: SolveError) -> ServiceError {
    match e {
        SolveError::NoVersion(_) => ServiceError::NoVersion {
            message: format!("scene '{id}' has no complete solution yet"),
        },
        other => {
            let msg = other.to_string();
            tracing::error!(scene = %id, error = %msg, "stored solution damaged");
            ServiceError::Corrupt {
                message: format!("the stored solution of scene '{id}' is damaged: {msg}"),
            }
        }
    }
}

/// A render counted in the pending renders until it is dropped (also when the client goes
/// away while it waits).
struct PendingRender {
    counter: Arc<AtomicUsize>,
    /// Renders pending including this one, when it entered.
    count: usize,
}

impl PendingRender {
    fn enter(counter: &Arc<AtomicUsize>) -> PendingRender {
        let count = counter.fetch_add(1, Ordering::SeqCst) + 1;
        PendingRender {
            counter: counter.clone(),
            count,
        }
    }
}

impl Drop for PendingRender {
    fn drop(&mut self) {
        self.counter.fetch_sub(1, Ordering::SeqCst);
    }
}
