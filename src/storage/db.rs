//! The service's index: scenes, published versions and jobs, in SQLite (the embedded
//! default, `data/photonstore.db`) or PostgreSQL (`--database postgres://...`, the
//! scale-out mode). Every SQL statement of the project lives here (runtime queries, so CI
//! needs no `DATABASE_URL`; the schemas are in `migrations/` and `migrations/postgres/`,
//! embedded into the binary). One text serves both dialects wherever they agree (`$N`
//! placeholders, `RETURNING`, `ON CONFLICT`); what differs is named per dialect:
//!
//! - admission checks ([`Db::insert_scene`], [`Db::queue_job`]) rely on SQLite's single
//!   writer; on PostgreSQL their transaction first takes a transaction-level advisory lock
//!   ([`ADMISSION_LOCK`]), so the counts they read cannot be passed by a concurrent writer;
//! - the embedded queue claims with one `UPDATE` under SQLite's write lock
//!   ([`Db::claim_job`]); the scale-out queue ([`Db::claim_leased`]) locks the scene row with
//!   `FOR UPDATE SKIP LOCKED`, so that workers claiming at once take different scenes, and
//!   gives the job a lease its worker renews ([`Db::renew_lease`]); an expired lease is
//!   claimed again.
//!
//! Rows only point at blobs; the blobs themselves (hit files, function files, the solution
//! manifest) are files under the data folder or objects in the object store, complete before
//! a row refers to them.

use std::path::Path;
use std::str::FromStr;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use sqlx::postgres::{PgPool, PgPoolOptions};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};

use super::StorageError;
use super::error::io_error;

/// The embedded migrations (`migrations/`, relative to Cargo.toml).
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations");

/// The PostgreSQL schema (`migrations/postgres/`): the same tables, with the jobs' lease
/// columns and each version's object list.
pub static PG_MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations/postgres");

/// The key of the transaction-level advisory lock that serialises admission checks on
/// PostgreSQL (SQLite's write lock does this in the embedded mode).
pub const ADMISSION_LOCK: i64 = 0x7068_6f74_6f6e_0001;

/// Attempts a job gets before the scale-out queue fails it (a job whose workers keep
/// dying, e.g. out of memory, must not be leased forever).
pub const MAX_ATTEMPTS: i64 = 5;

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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JobKind {
    /// The first solve of an uploaded scene.
    Solve,
    /// More photons.
    Refine,
    /// New light powers (reconstruction only).
    Relight,
}

/// Where a job stands: the `state` column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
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

/// Implements sqlx's column traits for an enum stored as its lowercase name, for every
/// database whose text type it is (the same bytes as the derive gave on SQLite).
macro_rules! text_column {
    ($t:ident { $($variant:ident => $name:literal),+ $(,)? }) => {
        impl $t {
            /// The stored name.
            pub fn as_str(self) -> &'static str {
                match self { $($t::$variant => $name),+ }
            }
            fn from_name(s: &str) -> Option<$t> {
                match s { $($name => Some($t::$variant),)+ _ => None }
            }
        }
        impl<DB: sqlx::Database> sqlx::Type<DB> for $t
        where
            str: sqlx::Type<DB>,
        {
            fn type_info() -> DB::TypeInfo {
                <str as sqlx::Type<DB>>::type_info()
            }
            fn compatible(ty: &DB::TypeInfo) -> bool {
                <str as sqlx::Type<DB>>::compatible(ty)
            }
        }
        impl<'q, DB: sqlx::Database> sqlx::Encode<'q, DB> for $t
        where
            &'q str: sqlx::Encode<'q, DB>,
        {
            fn encode_by_ref(
                &self,
                buf: &mut <DB as sqlx::Database>::ArgumentBuffer<'q>,
            ) -> Result<sqlx::encode::IsNull, sqlx::error::BoxDynError> {
                <&str as sqlx::Encode<'q, DB>>::encode_by_ref(&self.as_str(), buf)
            }
        }
        impl<'r, DB: sqlx::Database> sqlx::Decode<'r, DB> for $t
        where
            &'r str: sqlx::Decode<'r, DB>,
        {
            fn decode(
                value: <DB as sqlx::Database>::ValueRef<'r>,
            ) -> Result<$t, sqlx::error::BoxDynError> {
                let s = <&'r str as sqlx::Decode<'r, DB>>::decode(value)?;
                $t::from_name(s).ok_or_else(|| {
                    format!("unknown {} {s:?}", stringify!($t)).into()
                })
            }
        }
    };
}

text_column!(SceneStatus {
    Queued => "queued",
    Tracing => "tracing",
    Reconstructing => "reconstructing",
    Meshing => "meshing",
    Ready => "ready",
    Failed => "failed",
});
text_column!(JobKind {
    Solve => "solve",
    Refine => "refine",
    Relight => "relight",
});
text_column!(JobState {
    Queued => "queued",
    Running => "running",
    Done => "done",
    Failed => "failed",
});

/// The database handle (cheap to clone).
#[derive(Clone)]
pub struct Db {
    pool: Pool,
}

/// The engine behind a [`Db`].
#[derive(Clone)]
enum Pool {
    Sqlite(SqlitePool),
    Postgres(PgPool),
}

/// Runs `$body` with `$p` bound to the pool of either engine (the body's text is the one
/// query set; sqlx types it once per engine) and `$pg` to whether it is PostgreSQL.
macro_rules! on_pool {
    ($db:expr, $p:ident, $pg:ident => $body:expr) => {
        match &$db.pool {
            Pool::Sqlite($p) => {
                #[allow(
                    unused_variables,
                    reason = "a body that does not branch on the engine ignores it"
                )]
                let $pg = false;
                $body
            }
            Pool::Postgres($p) => {
                #[allow(
                    unused_variables,
                    reason = "a body that does not branch on the engine ignores it"
                )]
                let $pg = true;
                $body
            }
        }
    };
}

/// A job claimed by a scale-out worker, with its lease.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct LeasedJob {
    /// Job id (run order).
    pub id: i64,
    /// Scene id.
    pub scene_id: String,
    /// What the job does.
    pub kind: JobKind,
    /// Kind-specific JSON.
    pub payload: String,
    /// Where it stands (running, once claimed).
    pub state: JobState,
    /// This claim's number, from 1: a job whose worker died is claimed again with the next.
    pub attempts: i64,
}

/// What a scale-out worker publishes when its job ends.
pub enum JobOutcome<'a> {
    /// A new version, with the JSON list of the objects it consists of.
    Version {
        /// The version's row.
        row: &'a VersionRow,
        /// Its objects (the object store's keys), JSON.
        objects: &'a str,
    },
    /// The job failed: why.
    Failed(&'a str),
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
        Ok(Db {
            pool: Pool::Sqlite(pool),
        })
    }

    /// Connects to a PostgreSQL database (`postgres://user:password@host:port/db`) and runs
    /// its migrations (sqlx serialises concurrent migrators with an advisory lock, so
    /// processes starting together are safe).
    ///
    /// # Errors
    /// Connection or migration errors.
    pub async fn connect_postgres(url: &str) -> Result<Db, StorageError> {
        let pool = PgPoolOptions::new()
            .max_connections(8)
            .acquire_timeout(Duration::from_secs(5))
            .connect(url)
            .await?;
        PG_MIGRATOR.run(&pool).await?;
        Ok(Db {
            pool: Pool::Postgres(pool),
        })
    }

    /// Whether this is the PostgreSQL engine (the scale-out mode).
    pub fn is_postgres(&self) -> bool {
        matches!(self.pool, Pool::Postgres(_))
    }

    /// Inserts a scene with its first job (one transaction: no scene without its solve),
    /// unless the scenes stored or the jobs queued have reached their limits: the counts
    /// are read by the inserting statement itself, which holds the database's write lock
    /// (SQLite) or after the admission lock (PostgreSQL), so concurrent creations cannot
    /// pass one limit together.
    ///
    /// # Errors
    /// Database errors.
    pub async fn insert_scene(
        &self,
        s: &NewScene<'_>,
        photons: u64,
        job_payload: &str,
        limits: AdmissionLimits,
    ) -> Result<Admission, StorageError> {
        on_pool!(self, p, pg => {
            let mut tx = p.begin().await?;
            if pg {
                sqlx::query("SELECT pg_advisory_xact_lock($1)")
                    .bind(ADMISSION_LOCK)
                    .execute(&mut *tx)
                    .await?;
            }
            let inserted = sqlx::query(
                "INSERT INTO scenes (id, name, created_at, content_hash, params, lights, \
                 light_scale, status, version, photons_requested, warnings) \
                 SELECT $1, $2, $3, $4, $5, $6, $7, 'queued', 0, $8, $9 \
                 WHERE (SELECT COUNT(*) FROM scenes) < $10 \
                 AND (SELECT COUNT(*) FROM jobs WHERE state IN ('queued', 'running')) < $11",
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
                 VALUES ($1, 'solve', $2, 'queued', $3)",
            )
            .bind(s.id)
            .bind(job_payload)
            .bind(now())
            .execute(&mut *tx)
            .await?;
            tx.commit().await?;
            Ok(Admission::Admitted)
        })
    }

    /// Number of stored scenes.
    ///
    /// # Errors
    /// Database errors.
    pub async fn count_scenes(&self) -> Result<i64, StorageError> {
        on_pool!(self, p, _pg => Ok(sqlx::query_scalar("SELECT COUNT(*) FROM scenes")
            .fetch_one(p)
            .await?))
    }

    /// One scene.
    ///
    /// # Errors
    /// Database errors.
    pub async fn scene(&self, id: &str) -> Result<Option<SceneRow>, StorageError> {
        let q = format!("SELECT {SCENE_COLUMNS} FROM scenes WHERE id = $1");
        on_pool!(self, p, _pg => Ok(sqlx::query_as::<_, SceneRow>(&q)
            .bind(id)
            .fetch_optional(p)
            .await?))
    }

    /// All scenes, oldest first.
    ///
    /// # Errors
    /// Database errors.
    pub async fn scenes(&self) -> Result<Vec<SceneRow>, StorageError> {
        let q = format!("SELECT {SCENE_COLUMNS} FROM scenes ORDER BY created_at, id");
        on_pool!(self, p, _pg => Ok(sqlx::query_as::<_, SceneRow>(&q)
            .fetch_all(p)
            .await?))
    }

    /// Sets a scene's status (and failure reason).
    ///
    /// # Errors
    /// Database errors.
    pub async fn set_status(
        &self,
        id: &str,
        status: SceneStatus,
        reason: Option<&str>,
    ) -> Result<(), StorageError> {
        on_pool!(self, p, _pg => {
            sqlx::query("UPDATE scenes SET status = $1, reason = $2 WHERE id = $3")
                .bind(status)
                .bind(reason)
                .bind(id)
                .execute(p)
                .await?;
            Ok(())
        })
    }

    /// Queues a job and adds `photons` to the scene's requested total, in one transaction;
    /// returns the job id and the new total. `light_scale` replaces the scene's when given.
    ///
    /// # Errors
    /// Database errors.
    pub async fn queue_job(
        &self,
        scene: &str,
        kind: JobKind,
        photons: u64,
        light_scale: Option<&str>,
        limits: AdmissionLimits,
        payload: impl FnOnce(i64) -> String,
    ) -> Result<Queuing, StorageError> {
        on_pool!(self, p, pg => {
            let mut tx = p.begin().await?;
            if pg {
                sqlx::query("SELECT pg_advisory_xact_lock($1)")
                    .bind(ADMISSION_LOCK)
                    .execute(&mut *tx)
                    .await?;
            }
            // The update takes the write lock first (SQLite), so the checks below see every
            // committed job and no other writer can pass them at the same time.
            let Some(total): Option<i64> = sqlx::query_scalar(
                "UPDATE scenes SET photons_requested = photons_requested + $1, \
                 light_scale = COALESCE($2, light_scale) WHERE id = $3 \
                 RETURNING photons_requested",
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
            let pending: i64 = sqlx::query_scalar(
                "SELECT COUNT(*) FROM jobs WHERE state IN ('queued', 'running')",
            )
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
                 VALUES ($1, $2, $3, 'queued', $4) RETURNING id",
            )
            .bind(scene)
            .bind(kind)
            .bind(payload(total))
            .bind(now())
            .fetch_one(&mut *tx)
            .await?;
            tx.commit().await?;
            Ok(Queuing::Queued { job: id, total })
        })
    }

    /// Jobs queued or running, in all.
    ///
    /// # Errors
    /// Database errors.
    pub async fn pending_jobs(&self) -> Result<i64, StorageError> {
        on_pool!(self, p, _pg => Ok(sqlx::query_scalar(
            "SELECT COUNT(*) FROM jobs WHERE state IN ('queued', 'running')",
        )
        .fetch_one(p)
        .await?))
    }

    /// Claims the oldest queued job of a scene that has no running job, marking it running
    /// (the embedded queue: one process, SQLite's write lock).
    ///
    /// # Errors
    /// Database errors; PostgreSQL has the leased queue instead ([`Db::claim_leased`]).
    pub async fn claim_job(&self) -> Result<Option<JobRow>, StorageError> {
        let Pool::Sqlite(p) = &self.pool else {
            return Err(StorageError::Unsupported(
                "the embedded job queue runs on SQLite; PostgreSQL leases jobs".into(),
            ));
        };
        // One statement: it takes the write lock before it reads, so two workers never
        // claim one job and a claim never fails on a stale read snapshot.
        Ok(sqlx::query_as::<_, JobRow>(
            "UPDATE jobs SET state = 'running', started_at = $1 WHERE id = ( \
               SELECT id FROM jobs j WHERE state = 'queued' \
               AND NOT EXISTS (SELECT 1 FROM jobs r WHERE r.scene_id = j.scene_id \
                               AND (r.state = 'running' OR (r.state = 'queued' AND r.id < j.id))) \
               ORDER BY id LIMIT 1) \
             RETURNING id, scene_id, kind, payload, state",
        )
        .bind(now())
        .fetch_optional(p)
        .await?)
    }

    /// Claims, for worker `owner`, the oldest unfinished job of a scene whose jobs are not
    /// held by a live lease: a queued one, or a running one whose lease expired (its worker
    /// died). The claim sets a lease of `lease_s` seconds and counts the attempt; a job past
    /// [`MAX_ATTEMPTS`] is failed instead.
    ///
    /// The scene row is locked with `FOR UPDATE SKIP LOCKED` (workers claiming at once take
    /// different scenes, without waiting), and the scene's jobs are read again under that
    /// lock by a new statement, whose snapshot holds every claim committed before: so one
    /// scene never has two live jobs.
    ///
    /// # Errors
    /// Database errors; [`StorageError::Unsupported`] on SQLite.
    pub async fn claim_leased(
        &self,
        owner: &str,
        lease_s: f64,
    ) -> Result<Option<LeasedJob>, StorageError> {
        let Pool::Postgres(p) = &self.pool else {
            return Err(StorageError::Unsupported(
                "leased jobs (photonstore worker) need PostgreSQL".into(),
            ));
        };
        // A few rounds: a scene whose head job turns out to be held, or given up, is
        // skipped by the next round's candidate query.
        for _ in 0..4 {
            let t = now();
            let mut tx = p.begin().await?;
            let scene: Option<String> = sqlx::query_scalar(
                "SELECT s.id FROM scenes s \
                 WHERE EXISTS (SELECT 1 FROM jobs j WHERE j.scene_id = s.id \
                     AND (j.state = 'queued' OR (j.state = 'running' AND j.lease_until < $1))) \
                 AND NOT EXISTS (SELECT 1 FROM jobs r WHERE r.scene_id = s.id \
                     AND r.state = 'running' AND r.lease_until >= $1) \
                 ORDER BY s.created_at, s.id LIMIT 1 FOR UPDATE OF s SKIP LOCKED",
            )
            .bind(t)
            .fetch_optional(&mut *tx)
            .await?;
            let Some(scene) = scene else {
                tx.rollback().await?;
                return Ok(None);
            };
            let head: Option<(i64, JobState, Option<f64>, i64)> = sqlx::query_as(
                "SELECT id, state, lease_until, attempts FROM jobs \
                 WHERE scene_id = $1 AND state IN ('queued', 'running') ORDER BY id LIMIT 1",
            )
            .bind(&scene)
            .fetch_optional(&mut *tx)
            .await?;
            let Some((id, state, lease, attempts)) = head else {
                tx.rollback().await?;
                continue;
            };
            if state == JobState::Running && lease.is_some_and(|l| l >= t) {
                // Claimed by another worker since the candidate query's snapshot.
                tx.rollback().await?;
                continue;
            }
            if attempts >= MAX_ATTEMPTS {
                let why = format!("gave up after {attempts} attempts (its workers stopped)");
                sqlx::query(
                    "UPDATE jobs SET state = 'failed', error = $1, finished_at = $2, \
                     owner = NULL WHERE id = $3",
                )
                .bind(&why)
                .bind(t)
                .bind(id)
                .execute(&mut *tx)
                .await?;
                sqlx::query("UPDATE scenes SET status = 'failed', reason = $1 WHERE id = $2")
                    .bind(&why)
                    .bind(&scene)
                    .execute(&mut *tx)
                    .await?;
                tx.commit().await?;
                continue;
            }
            let job = sqlx::query_as::<_, LeasedJob>(
                "UPDATE jobs SET state = 'running', owner = $1, lease_until = $2, \
                 started_at = $3, attempts = attempts + 1 WHERE id = $4 \
                 RETURNING id, scene_id, kind, payload, state, attempts",
            )
            .bind(owner)
            .bind(t + lease_s)
            .bind(t)
            .bind(id)
            .fetch_one(&mut *tx)
            .await?;
            tx.commit().await?;
            return Ok(Some(job));
        }
        Ok(None)
    }

    /// Renews worker `owner`'s lease on job `id` for `lease_s` seconds; `false` when the
    /// worker no longer holds it (the lease expired and another worker claimed the job, or
    /// the scene was deleted): then the worker stops and publishes nothing.
    ///
    /// # Errors
    /// Database errors.
    pub async fn renew_lease(
        &self,
        id: i64,
        owner: &str,
        lease_s: f64,
    ) -> Result<bool, StorageError> {
        on_pool!(self, p, _pg => Ok(sqlx::query(
            "UPDATE jobs SET lease_until = $1 WHERE id = $2 AND owner = $3 AND state = 'running'",
        )
        .bind(now() + lease_s)
        .bind(id)
        .bind(owner)
        .execute(p)
        .await?
        .rows_affected()
            == 1))
    }

    /// Gives worker `owner`'s job `id` back to the queue at once (its worker is stopping);
    /// `false` when the worker no longer held it.
    ///
    /// # Errors
    /// Database errors.
    pub async fn release_lease(&self, id: i64, owner: &str) -> Result<bool, StorageError> {
        on_pool!(self, p, _pg => Ok(sqlx::query(
            "UPDATE jobs SET state = 'queued', owner = NULL, lease_until = NULL \
             WHERE id = $1 AND owner = $2 AND state = 'running'",
        )
        .bind(id)
        .bind(owner)
        .execute(p)
        .await?
        .rows_affected()
            == 1))
    }

    /// Ends worker `owner`'s job `id` in one transaction: the job row changes state only if
    /// this worker still holds it, and only then is the outcome published (a new version
    /// row with its objects and the scene's current version, or the failure) and the
    /// scene's status set. So a job's result is committed once, whichever of its attempts
    /// gets here first, and a reader never sees half a version. Returns whether it
    /// published.
    ///
    /// # Errors
    /// Database errors; [`StorageError::Unsupported`] on SQLite.
    pub async fn finish_leased(
        &self,
        id: i64,
        owner: &str,
        scene: &str,
        outcome: JobOutcome<'_>,
    ) -> Result<bool, StorageError> {
        let Pool::Postgres(p) = &self.pool else {
            return Err(StorageError::Unsupported(
                "leased jobs (photonstore worker) need PostgreSQL".into(),
            ));
        };
        let mut tx = p.begin().await?;
        let (state, error) = match &outcome {
            JobOutcome::Version { .. } => (JobState::Done, None),
            JobOutcome::Failed(e) => (JobState::Failed, Some(*e)),
        };
        let held = sqlx::query(
            "UPDATE jobs SET state = $1, error = $2, finished_at = $3, owner = NULL \
             WHERE id = $4 AND owner = $5 AND state = 'running'",
        )
        .bind(state)
        .bind(error)
        .bind(now())
        .bind(id)
        .bind(owner)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if held != 1 {
            tx.rollback().await?;
            return Ok(false);
        }
        if let JobOutcome::Version { row: v, objects } = &outcome {
            sqlx::query(
                "INSERT INTO versions (scene_id, version, created_at, photons, emitted, \
                 trace_s, reconstruct_s, mesh_s, cumulative_s, error_estimate, solution_bytes, \
                 hit_bytes, stats, objects) \
                 VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14)",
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
            .bind(*objects)
            .execute(&mut *tx)
            .await?;
            sqlx::query(
                "UPDATE scenes SET version = CASE WHEN version > $1 THEN version ELSE $1 END \
                 WHERE id = $2",
            )
            .bind(v.version)
            .bind(scene)
            .execute(&mut *tx)
            .await?;
        }
        let pending: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM jobs WHERE scene_id = $1 AND state IN ('queued', 'running')",
        )
        .bind(scene)
        .fetch_one(&mut *tx)
        .await?;
        // Later jobs of the scene keep it busy: it is queued, not ready, until they run.
        let status = match (&outcome, pending > 0) {
            (JobOutcome::Failed(_), _) => SceneStatus::Failed,
            (_, true) => SceneStatus::Queued,
            (_, false) => SceneStatus::Ready,
        };
        sqlx::query("UPDATE scenes SET status = $1, reason = $2 WHERE id = $3")
            .bind(status)
            .bind(error)
            .bind(scene)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(true)
    }

    /// The object list (JSON) of a published version, scale-out mode.
    ///
    /// # Errors
    /// Database errors; [`StorageError::Unsupported`] on SQLite.
    pub async fn version_objects(
        &self,
        scene: &str,
        version: i64,
    ) -> Result<Option<String>, StorageError> {
        let Pool::Postgres(p) = &self.pool else {
            return Err(StorageError::Unsupported(
                "object lists are kept by the scale-out mode (PostgreSQL)".into(),
            ));
        };
        Ok(
            sqlx::query_scalar("SELECT objects FROM versions WHERE scene_id = $1 AND version = $2")
                .bind(scene)
                .bind(version)
                .fetch_optional(p)
                .await?,
        )
    }

    /// Marks a job done or failed.
    ///
    /// # Errors
    /// Database errors.
    pub async fn finish_job(&self, id: i64, error: Option<&str>) -> Result<(), StorageError> {
        on_pool!(self, p, _pg => {
            sqlx::query("UPDATE jobs SET state = $1, error = $2, finished_at = $3 WHERE id = $4")
                .bind(if error.is_some() {
                    JobState::Failed
                } else {
                    JobState::Done
                })
                .bind(error)
                .bind(now())
                .bind(id)
                .execute(p)
                .await?;
            Ok(())
        })
    }

    /// Puts jobs that were running when the process stopped back in the queue (they resume
    /// from the hit store's last committed batch); returns how many. The embedded mode
    /// only: in the scale-out mode other workers' jobs are running, and leases say which
    /// are orphaned.
    ///
    /// # Errors
    /// Database errors.
    pub async fn requeue_running(&self) -> Result<u64, StorageError> {
        on_pool!(self, p, _pg => {
            let r = sqlx::query(
                "UPDATE jobs SET state = 'queued', started_at = NULL WHERE state = 'running'",
            )
            .execute(p)
            .await?;
            Ok(r.rows_affected())
        })
    }

    /// Whether a scene still has queued or running jobs.
    ///
    /// # Errors
    /// Database errors.
    pub async fn has_pending(&self, scene: &str) -> Result<bool, StorageError> {
        on_pool!(self, p, _pg => {
            let n: i64 = sqlx::query_scalar(
                "SELECT COUNT(*) FROM jobs WHERE scene_id = $1 AND state IN ('queued', 'running')",
            )
            .bind(scene)
            .fetch_one(p)
            .await?;
            Ok(n > 0)
        })
    }

    /// Records a published version and makes it the scene's current one.
    ///
    /// # Errors
    /// Database errors.
    pub async fn insert_version(&self, v: &VersionRow) -> Result<(), StorageError> {
        on_pool!(self, p, _pg => {
            let mut tx = p.begin().await?;
            sqlx::query(
                "INSERT INTO versions (scene_id, version, created_at, photons, emitted, \
                 trace_s, reconstruct_s, mesh_s, cumulative_s, error_estimate, solution_bytes, \
                 hit_bytes, stats) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13) \
                 ON CONFLICT (scene_id, version) DO UPDATE SET created_at = excluded.created_at, \
                 photons = excluded.photons, emitted = excluded.emitted, \
                 trace_s = excluded.trace_s, reconstruct_s = excluded.reconstruct_s, \
                 mesh_s = excluded.mesh_s, cumulative_s = excluded.cumulative_s, \
                 error_estimate = excluded.error_estimate, \
                 solution_bytes = excluded.solution_bytes, hit_bytes = excluded.hit_bytes, \
                 stats = excluded.stats",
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
            sqlx::query(
                "UPDATE scenes SET version = CASE WHEN version > $1 THEN version ELSE $1 END \
                 WHERE id = $2",
            )
            .bind(v.version)
            .bind(&v.scene_id)
            .execute(&mut *tx)
            .await?;
            Ok(tx.commit().await?)
        })
    }

    /// A scene's versions, oldest first.
    ///
    /// # Errors
    /// Database errors.
    pub async fn versions(&self, scene: &str) -> Result<Vec<VersionRow>, StorageError> {
        on_pool!(self, p, _pg => Ok(sqlx::query_as::<_, VersionRow>(
            "SELECT scene_id, version, created_at, photons, emitted, trace_s, reconstruct_s, \
             mesh_s, cumulative_s, error_estimate, solution_bytes, hit_bytes, stats \
             FROM versions WHERE scene_id = $1 ORDER BY version",
        )
        .bind(scene)
        .fetch_all(p)
        .await?))
    }

    /// Deletes a scene with its versions and jobs; `false` when it did not exist.
    ///
    /// # Errors
    /// Database errors.
    pub async fn delete_scene(&self, id: &str) -> Result<bool, StorageError> {
        on_pool!(self, p, _pg => {
            let mut tx = p.begin().await?;
            sqlx::query("DELETE FROM jobs WHERE scene_id = $1")
                .bind(id)
                .execute(&mut *tx)
                .await?;
            sqlx::query("DELETE FROM versions WHERE scene_id = $1")
                .bind(id)
                .execute(&mut *tx)
                .await?;
            let n = sqlx::query("DELETE FROM scenes WHERE id = $1")
                .bind(id)
                .execute(&mut *tx)
                .await?
                .rows_affected();
            tx.commit().await?;
            Ok(n > 0)
        })
    }

    /// Closes the pool (its connections end).
    pub async fn close(&self) {
        on_pool!(self, p, _pg => p.close().await)
    }

    /// Checks that the database answers.
    ///
    /// # Errors
    /// Database errors.
    pub async fn ping(&self) -> Result<(), StorageError> {
        on_pool!(self, p, _pg => {
            sqlx::query_scalar::<_, i64>("SELECT CAST(1 AS BIGINT)")
                .fetch_one(p)
                .await?;
            Ok(())
        })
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
