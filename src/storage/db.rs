//! The service's SQLite index: scenes, published versions and jobs. Every SQL statement of
//! the project lives here (runtime queries, so CI needs no `DATABASE_URL`; the schema is in
//! `migrations/`, embedded into the binary).
//!
//! Rows only point at blobs; the blobs themselves (hit files, function files, the solution
//! manifest) are files under the data folder, written atomically before a row refers to them.

use std::path::Path;
use std::str::FromStr;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};

use super::StorageError;
use super::error::io_error;

/// The embedded migrations (`migrations/`, relative to Cargo.toml).
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations");

/// The limits a new scene or job is admitted under (checked atomically by the database).
#[derive(Debug, Clone, Copy)]
pub struct AdmissionLimits {
    /// Most scenes stored.
    pub max_scenes: i64,
    /// Most jobs queued or running, in all.
    pub max_queued_jobs: i64,
    /// Most photons a scene may have asked for, in all.
    pub max_photons_per_scene: i64,
}

/// What [`Db::insert_scene`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    /// The scene and its first job are stored.
    Admitted,
    /// Nothing stored: the scene limit is reached.
    TooManyScenes,
    /// Nothing stored: the job queue is full.
    QueueFull,
}

/// What [`Db::queue_job`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Queuing {
    /// Queued: the job's id and the scene's photons asked for in all.
    Queued {
        /// The job's id.
        job: i64,
        /// Photons the scene has asked for in all, this job included.
        total: i64,
    },
    /// Nothing stored: no such scene (deleted meanwhile).
    NoScene,
    /// Nothing stored: the job queue is full.
    QueueFull,
    /// Nothing stored: the scene would pass its photon limit.
    TooManyPhotons {
        /// The total it would have reached.
        total: i64,
    },
}

/// Seconds since the Unix epoch, for timestamps.
pub fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// A scene's status: the `status` column, and the `status` of the service's answers
/// (where a running job's phase stands in for `tracing`). Stored and serialised as the
/// lowercase names.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, sqlx::Type, utoipa::ToSchema,
)]
#[serde(rename_all = "lowercase")]
#[sqlx(rename_all = "lowercase")]
pub enum SceneStatus {
    /// Waiting for its next job.
    Queued,
    /// A job is tracing photons.
    Tracing,
    /// A job is reconstructing irradiance.
    Reconstructing,
    /// A job is meshing and writing function files.
    Meshing,
    /// Idle, with its latest version published.
    Ready,
    /// Its last job failed (`reason` says why).
    Failed,
}

/// What a job does: the `kind` column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, sqlx::Type)]
#[serde(rename_all = "lowercase")]
#[sqlx(rename_all = "lowercase")]
pub enum JobKind {
    /// The first solve of an uploaded scene.
    Solve,
    /// More photons.
    Refine,
    /// New light powers (reconstruction only).
    Relight,
}

/// Where a job stands: the `state` column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, sqlx::Type)]
#[serde(rename_all = "lowercase")]
#[sqlx(rename_all = "lowercase")]
pub enum JobState {
    /// Waiting for a worker.
    Queued,
    /// Claimed by a worker.
    Running,
    /// Finished and published.
    Done,
    /// Finished with an error.
    Failed,
}

/// The database handle (cheap to clone).
#[derive(Clone)]
pub struct Db {
    pool: SqlitePool,
}

/// One scene row.
#[derive(Debug, Clone, sqlx::FromRow, Serialize)]
pub struct SceneRow {
    /// Opaque id.
    pub id: String,
    /// Display name.
    pub name: String,
    /// Seconds since the epoch.
    pub created_at: f64,
    /// Hash of the uploaded files and parameters.
    pub content_hash: String,
    /// `SolveParams` JSON.
    pub params: String,
    /// Lights JSON (as uploaded: name and power).
    pub lights: String,
    /// Per-light scale JSON.
    pub light_scale: String,
    /// Status as stored (a running job's live phase is the service's).
    pub status: SceneStatus,
    /// Why it failed.
    pub reason: Option<String>,
    /// Latest complete version (0 before the first).
    pub version: i64,
    /// Photons asked for in all (queued included).
    pub photons_requested: i64,
    /// Reader warnings JSON.
    pub warnings: String,
}

/// One version row.
#[derive(Debug, Clone, sqlx::FromRow, Serialize)]
pub struct VersionRow {
    /// Scene id.
    pub scene_id: String,
    /// Version number.
    pub version: i64,
    /// Seconds since the epoch.
    pub created_at: f64,
    /// Photons emitted in all.
    pub photons: i64,
    /// Photons per light JSON.
    pub emitted: String,
    /// Seconds of this version's trace phase.
    pub trace_s: f64,
    /// Seconds of this version's reconstruction.
    pub reconstruct_s: f64,
    /// Seconds of this version's meshing.
    pub mesh_s: f64,
    /// Solve seconds of all versions up to this one.
    pub cumulative_s: f64,
    /// Error estimate, when the pipeline provides one.
    pub error_estimate: Option<f64>,
    /// Bytes of function files and manifest.
    pub solution_bytes: i64,
    /// Bytes of hit files.
    pub hit_bytes: i64,
    /// `SolveStats` JSON.
    pub stats: String,
}

/// One job row.
#[derive(Debug, Clone, sqlx::FromRow, Serialize)]
pub struct JobRow {
    /// Job id (run order).
    pub id: i64,
    /// Scene id.
    pub scene_id: String,
    /// What the job does.
    pub kind: JobKind,
    /// Kind-specific JSON.
    pub payload: String,
    /// Where it stands.
    pub state: JobState,
}

/// A new scene.
pub struct NewScene<'a> {
    /// Opaque id.
    pub id: &'a str,
    /// Display name.
    pub name: &'a str,
    /// Hash of files and parameters.
    pub content_hash: &'a str,
    /// `SolveParams` JSON.
    pub params: &'a str,
    /// Lights JSON.
    pub lights: &'a str,
    /// Per-light scale JSON.
    pub light_scale: &'a str,
    /// Reader warnings JSON.
    pub warnings: &'a str,
}

const SCENE_COLUMNS: &str = "id, name, created_at, content_hash, params, lights, light_scale, \
     status, reason, version, photons_requested, warnings";

impl Db {
    /// Opens (creating) `data/photonstore.db` in WAL mode and runs the migrations.
    ///
    /// # Errors
    /// SQLite or migration errors.
    pub async fn open(data: &Path) -> Result<Db, StorageError> {
        std::fs::create_dir_all(data).map_err(io_error(data))?;
        let opts = SqliteConnectOptions::from_str("sqlite:")?
            .filename(data.join("photonstore.db"))
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(Duration::from_secs(10))
            .foreign_keys(true);
        let pool = SqlitePoolOptions::new()
            .max_connections(8)
            .connect_with(opts)
            .await?;
        MIGRATOR.run(&pool).await?;
        Ok(Db { pool })
    }

    /// Inserts a scene with its first job (one transaction: no scene without its solve),
    /// unless the scenes stored or the jobs queued have reached their limits: the counts
    /// are read by the inserting statement itself, which holds the database's write lock,
    /// so concurrent creations cannot pass one limit together.
    ///
    /// # Errors
    /// SQLite errors.
    pub async fn insert_scene(
        &self,
        s: &NewScene<'_>,
        photons: u64,
        job_payload: &str,
        limits: AdmissionLimits,
    ) -> Result<Admission, StorageError> {
        let mut tx = self.pool.begin().await?;
        let inserted = sqlx::query(
            "INSERT INTO scenes (id, name, created_at, content_hash, params, lights, light_scale, \
             status, version, photons_requested, warnings) \
             SELECT ?, ?, ?, ?, ?, ?, ?, 'queued', 0, ?, ? \
             WHERE (SELECT COUNT(*) FROM scenes) < ? \
             AND (SELECT COUNT(*) FROM jobs WHERE state IN ('queued', 'running')) < ?",
        )
        .bind(s.id)
        .bind(s.name)
        .bind(now())
        .bind(s.content_hash)
        .bind(s.params)
        .bind(s.lights)
        .bind(s.light_scale)
        .bind(photons as i64)
        .bind(s.warnings)
        .bind(limits.max_scenes)
        .bind(limits.max_queued_jobs)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if inserted == 0 {
            // Which limit: read again under the same transaction.
            let scenes: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM scenes")
                .fetch_one(&mut *tx)
                .await?;
            tx.rollback().await?;
            return Ok(if scenes >= limits.max_scenes {
                Admission::TooManyScenes
            } else {
                Admission::QueueFull
            });
        }
        sqlx::query(
            "INSERT INTO jobs (scene_id, kind, payload, state, created_at) \
             VALUES (?, 'solve', ?, 'queued', ?)",
        )
        .bind(s.id)
        .bind(job_payload)
        .bind(now())
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(Admission::Admitted)
    }

    /// Number of stored scenes.
    ///
    /// # Errors
    /// SQLite errors.
    pub async fn count_scenes(&self) -> Result<i64, StorageError> {
        Ok(sqlx::query_scalar("SELECT COUNT(*) FROM scenes")
            .fetch_one(&self.pool)
            .await?)
    }

    /// One scene.
    ///
    /// # Errors
    /// SQLite errors.
    pub async fn scene(&self, id: &str) -> Result<Option<SceneRow>, StorageError> {
        Ok(sqlx::query_as::<_, SceneRow>(&format!(
            "SELECT {SCENE_COLUMNS} FROM scenes WHERE id = ?"
        ))
        .bind(id)
        .fetch_optional(&self.pool)
        .await?)
    }

    /// All scenes, oldest first.
    ///
    /// # Errors
    /// SQLite errors.
    pub async fn scenes(&self) -> Result<Vec<SceneRow>, StorageError> {
        Ok(sqlx::query_as::<_, SceneRow>(&format!(
            "SELECT {SCENE_COLUMNS} FROM scenes ORDER BY created_at, id"
        ))
        .fetch_all(&self.pool)
        .await?)
    }

    /// Sets a scene's status (and failure reason).
    ///
    /// # Errors
    /// SQLite errors.
    pub async fn set_status(
        &self,
        id: &str,
        status: SceneStatus,
        reason: Option<&str>,
    ) -> Result<(), StorageError> {
        sqlx::query("UPDATE scenes SET status = ?, reason = ? WHERE id = ?")
            .bind(status)
            .bind(reason)
            .bind(id)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// Queues a job and adds `photons` to the scene's requested total, in one transaction;
    /// returns the job id and the new total. `light_scale` replaces the scene's when given.
    ///
    /// # Errors
    /// SQLite errors.
    pub async fn queue_job(
        &self,
        scene: &str,
        kind: JobKind,
        photons: u64,
        light_scale: Option<&str>,
        limits: AdmissionLimits,
        payload: impl FnOnce(i64) -> String,
    ) -> Result<Queuing, StorageError> {
        let mut tx = self.pool.begin().await?;
        // The update takes the write lock first, so the checks below see every committed
        // job and no other writer can pass them at the same time.
        let Some(total): Option<i64> = sqlx::query_scalar(
            "UPDATE scenes SET photons_requested = photons_requested + ?, \
             light_scale = COALESCE(?, light_scale) WHERE id = ? RETURNING photons_requested",
        )
        .bind(photons as i64)
        .bind(light_scale)
        .bind(scene)
        .fetch_optional(&mut *tx)
        .await?
        else {
            tx.rollback().await?;
            return Ok(Queuing::NoScene);
        };
        let pending: i64 =
            sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE state IN ('queued', 'running')")
                .fetch_one(&mut *tx)
                .await?;
        if pending >= limits.max_queued_jobs {
            tx.rollback().await?;
            return Ok(Queuing::QueueFull);
        }
        if total > limits.max_photons_per_scene {
            tx.rollback().await?;
            return Ok(Queuing::TooManyPhotons { total });
        }
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO jobs (scene_id, kind, payload, state, created_at) \
             VALUES (?, ?, ?, 'queued', ?) RETURNING id",
        )
        .bind(scene)
        .bind(kind)
        .bind(payload(total))
        .bind(now())
        .fetch_one(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(Queuing::Queued { job: id, total })
    }

    /// Jobs queued or running, in all.
    ///
    /// # Errors
    /// SQLite errors.
    pub async fn pending_jobs(&self) -> Result<i64, StorageError> {
        Ok(
            sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE state IN ('queued', 'running')")
                .fetch_one(&self.pool)
                .await?,
        )
    }

    /// Claims the oldest queued job of a scene that has no running job, marking it running.
    ///
    /// # Errors
    /// SQLite errors.
    pub async fn claim_job(&self) -> Result<Option<JobRow>, StorageError> {
        // One statement: it takes the write lock before it reads, so two workers never
        // claim one job and a claim never fails on a stale read snapshot.
        Ok(sqlx::query_as::<_, JobRow>(
            "UPDATE jobs SET state = 'running', started_at = ? WHERE id = ( \
               SELECT id FROM jobs j WHERE state = 'queued' \
               AND NOT EXISTS (SELECT 1 FROM jobs r WHERE r.scene_id = j.scene_id \
                               AND (r.state = 'running' OR (r.state = 'queued' AND r.id < j.id))) \
               ORDER BY id LIMIT 1) \
             RETURNING id, scene_id, kind, payload, state",
        )
        .bind(now())
        .fetch_optional(&self.pool)
        .await?)
    }

    /// Marks a job done or failed.
    ///
    /// # Errors
    /// SQLite errors.
    pub async fn finish_job(&self, id: i64, error: Option<&str>) -> Result<(), StorageError> {
        sqlx::query("UPDATE jobs SET state = ?, error = ?, finished_at = ? WHERE id = ?")
            .bind(if error.is_some() {
                JobState::Failed
            } else {
                JobState::Done
            })
            .bind(error)
            .bind(now())
            .bind(id)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// Puts jobs that were running when the process stopped back in the queue (they resume
    /// from the hit store's last committed batch); returns how many.
    ///
    /// # Errors
    /// SQLite errors.
    pub async fn requeue_running(&self) -> Result<u64, StorageError> {
        let r = sqlx::query(
            "UPDATE jobs SET state = 'queued', started_at = NULL WHERE state = 'running'",
        )
        .execute(&self.pool)
        .await?;
        Ok(r.rows_affected())
    }

    /// Whether a scene still has queued or running jobs.
    ///
    /// # Errors
    /// SQLite errors.
    pub async fn has_pending(&self, scene: &str) -> Result<bool, StorageError> {
        let n: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM jobs WHERE scene_id = ? AND state IN ('queued', 'running')",
        )
        .bind(scene)
        .fetch_one(&self.pool)
        .await?;
        Ok(n > 0)
    }

    /// Records a published version and makes it the scene's current one.
    ///
    /// # Errors
    /// SQLite errors.
    pub async fn insert_version(&self, v: &VersionRow) -> Result<(), StorageError> {
        let mut tx = self.pool.begin().await?;
        sqlx::query(
            "INSERT OR REPLACE INTO versions (scene_id, version, created_at, photons, emitted, \
             trace_s, reconstruct_s, mesh_s, cumulative_s, error_estimate, solution_bytes, \
             hit_bytes, stats) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
        )
        .bind(&v.scene_id)
        .bind(v.version)
        .bind(v.created_at)
        .bind(v.photons)
        .bind(&v.emitted)
        .bind(v.trace_s)
        .bind(v.reconstruct_s)
        .bind(v.mesh_s)
        .bind(v.cumulative_s)
        .bind(v.error_estimate)
        .bind(v.solution_bytes)
        .bind(v.hit_bytes)
        .bind(&v.stats)
        .execute(&mut *tx)
        .await?;
        sqlx::query("UPDATE scenes SET version = MAX(version, ?) WHERE id = ?")
            .bind(v.version)
            .bind(&v.scene_id)
            .execute(&mut *tx)
            .await?;
        Ok(tx.commit().await?)
    }

    /// A scene's versions, oldest first.
    ///
    /// # Errors
    /// SQLite errors.
    pub async fn versions(&self, scene: &str) -> Result<Vec<VersionRow>, StorageError> {
        Ok(sqlx::query_as::<_, VersionRow>(
            "SELECT scene_id, version, created_at, photons, emitted, trace_s, reconstruct_s, \
             mesh_s, cumulative_s, error_estimate, solution_bytes, hit_bytes, stats \
             FROM versions WHERE scene_id = ? ORDER BY version",
        )
        .bind(scene)
        .fetch_all(&self.pool)
        .await?)
    }

    /// Deletes a scene with its versions and jobs; `false` when it did not exist.
    ///
    /// # Errors
    /// SQLite errors.
    pub async fn delete_scene(&self, id: &str) -> Result<bool, StorageError> {
        let mut tx = self.pool.begin().await?;
        sqlx::query("DELETE FROM jobs WHERE scene_id = ?")
            .bind(id)
            .execute(&mut *tx)
            .await?;
        sqlx::query("DELETE FROM versions WHERE scene_id = ?")
            .bind(id)
            .execute(&mut *tx)
            .await?;
        let n = sqlx::query("DELETE FROM scenes WHERE id = ?")
            .bind(id)
            .execute(&mut *tx)
            .await?
            .rows_affected();
        tx.commit().await?;
        Ok(n > 0)
    }

    /// Checks that the database answers.
    ///
    /// # Errors
    /// SQLite errors.
    pub async fn ping(&self) -> Result<(), StorageError> {
        sqlx::query_scalar::<_, i64>("SELECT 1")
            .fetch_one(&self.pool)
            .await?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene<'a>(id: &'a str) -> NewScene<'a> {
        NewScene {
            id,
            name: "n",
            content_hash: "h",
            params: "{}",
            lights: "[]",
            light_scale: "[]",
            warnings: "[]",
        }
    }

    const LOOSE: AdmissionLimits = AdmissionLimits {
        max_scenes: 100,
        max_queued_jobs: 100,
        max_photons_per_scene: 1_000_000,
    };

    #[tokio::test]
    async fn concurrent_creations_and_jobs_never_pass_their_limits_together() {
        let dir = std::env::temp_dir().join(format!("photonstore-db-adm-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let db = std::sync::Arc::new(Db::open(&dir).await.unwrap());
        let limits = AdmissionLimits {
            max_scenes: 3,
            max_queued_jobs: 5,
            max_photons_per_scene: 100,
        };
        let ids: Vec<String> = (0..8).map(|i| format!("s{i}")).collect();
        let mut tasks = Vec::new();
        for id in ids.clone() {
            let db = db.clone();
            tasks.push(tokio::spawn(async move {
                db.insert_scene(&scene(&id), 10, "{}", limits)
                    .await
                    .unwrap()
            }));
        }
        let mut admitted = 0;
        for t in tasks {
            admitted += usize::from(t.await.unwrap() == Admission::Admitted);
        }
        assert_eq!(admitted, 3);
        assert_eq!(db.count_scenes().await.unwrap(), 3);
        // Three solves are queued; of eight refinements at once, two fit the queue.
        let stored: Vec<String> = db
            .scenes()
            .await
            .unwrap()
            .into_iter()
            .map(|r| r.id)
            .collect();
        let mut tasks = Vec::new();
        for i in 0..8 {
            let (db, id) = (db.clone(), stored[i % 3].clone());
            tasks.push(tokio::spawn(async move {
                db.queue_job(&id, JobKind::Refine, 10, None, limits, |_| "{}".into())
                    .await
                    .unwrap()
            }));
        }
        let mut queued = 0;
        for t in tasks {
            queued += usize::from(matches!(t.await.unwrap(), Queuing::Queued { .. }));
        }
        assert_eq!(queued, 2);
        assert_eq!(db.pending_jobs().await.unwrap(), 5);
        let few_photons = AdmissionLimits {
            max_photons_per_scene: 100,
            ..LOOSE
        };
        let over = db
            .queue_job(&stored[0], JobKind::Refine, 95, None, few_photons, |_| {
                "{}".into()
            })
            .await
            .unwrap();
        assert!(matches!(over, Queuing::TooManyPhotons { .. }), "{over:?}");
        let gone = db
            .queue_job("nope", JobKind::Refine, 1, None, LOOSE, |_| "{}".into())
            .await
            .unwrap();
        assert_eq!(gone, Queuing::NoScene);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[tokio::test]
    async fn jobs_run_one_at_a_time_per_scene_in_order_and_requeue_after_a_crash() {
        let dir = std::env::temp_dir().join(format!("photonstore-db-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let db = Db::open(&dir).await.unwrap();
        let a = db.insert_scene(&scene("a"), 10, "{}", LOOSE).await.unwrap();
        let b = db.insert_scene(&scene("b"), 10, "{}", LOOSE).await.unwrap();
        assert_eq!((a, b), (Admission::Admitted, Admission::Admitted));
        let q = db
            .queue_job("a", JobKind::Refine, 5, None, LOOSE, |t| {
                format!("{{\"t\":{t}}}")
            })
            .await
            .unwrap();
        assert!(matches!(q, Queuing::Queued { total: 15, .. }), "{q:?}");
        let j1 = db.claim_job().await.unwrap().unwrap();
        assert_eq!((j1.scene_id.as_str(), j1.kind), ("a", JobKind::Solve));
        // a's refinement waits for a's solve; b's solve may run beside it.
        let j2 = db.claim_job().await.unwrap().unwrap();
        assert_eq!(j2.scene_id, "b");
        assert!(db.claim_job().await.unwrap().is_none());
        assert_eq!(db.requeue_running().await.unwrap(), 2);
        let again = db.claim_job().await.unwrap().unwrap();
        assert_eq!(again.id, j1.id);
        db.finish_job(again.id, None).await.unwrap();
        let next = db.claim_job().await.unwrap().unwrap();
        assert_eq!(next.id, j2.id);
        let refine = db.claim_job().await.unwrap().unwrap();
        assert_eq!(refine.payload, "{\"t\":15}");
        assert!(db.delete_scene("a").await.unwrap());
        assert!(!db.delete_scene("a").await.unwrap());
        assert_eq!(db.count_scenes().await.unwrap(), 1);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
