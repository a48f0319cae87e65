//! `serve`: the HTTP service, on the embedded default (SQLite and blob files in a folder) or
//! scaled out (`--database postgres://... --store s3://...`, the data folder then being this
//! process's cache); `worker`: jobs of the scaled-out mode, without HTTP.

use std::path::PathBuf;

use anyhow::Context;

use crate::service::{Limits, ScaleOutConfig, Service};

/// Where the scale-out mode keeps its state (both or neither).
#[derive(Debug, Clone, clap::Args)]
pub struct ScaleArgs {
    /// PostgreSQL database of the scale-out mode (`postgres://user:pw@host:port/db`);
    /// without it, SQLite in the data folder (the embedded default).
    #[arg(long, requires = "store")]
    pub database: Option<String>,
    /// Object store of the scale-out mode: `s3://bucket/prefix` (endpoint and credentials
    /// from AWS_ENDPOINT_URL, AWS_REGION, AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY;
    /// AWS_ALLOW_HTTP=true for a local server) or `file:///folder`.
    #[arg(long, requires = "database")]
    pub store: Option<String>,
    /// Seconds a claimed job's lease lasts unrenewed (its worker renews it every quarter of
    /// that; a dead worker's job is claimed again after it).
    #[arg(long, default_value_t = 30.0)]
    pub lease_s: f64,
}

impl ScaleArgs {
    fn config(&self, data: &std::path::Path) -> Option<ScaleOutConfig> {
        Some(ScaleOutConfig {
            database: self.database.clone()?,
            store: self.store.clone()?,
            cache: data.to_path_buf(),
            lease_s: self.lease_s,
        })
    }
}

/// `photonstore worker`.
#[derive(Debug, clap::Args)]
pub struct WorkerArgs {
    /// This process's cache folder (versions fetched from the store, work folders).
    #[arg(long, default_value = "./worker-cache")]
    pub data: PathBuf,
    /// Jobs run at once by this process (each on every core).
    #[arg(long, default_value_t = 1)]
    pub workers: usize,
    /// The scale-out mode's database and object store (both, or neither).
    #[command(flatten)]
    pub scale: ScaleArgs,
}

/// `photonstore serve`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub addr: String,
    /// Data folder (SQLite database and blob files); with --database and --store, this
    /// process's cache folder.
    #[arg(long, default_value = "./data")]
    pub data: PathBuf,
    /// The scale-out mode's database and object store (both, or neither).
    #[command(flatten)]
    pub scale: ScaleArgs,
    /// Largest request body, bytes.
    #[arg(long, default_value_t = Limits::default().max_body_bytes)]
    pub max_body_bytes: usize,
    /// Largest image, pixels.
    #[arg(long, default_value_t = Limits::default().max_image_pixels)]
    pub max_image_pixels: u64,
    /// Largest samples per pixel.
    #[arg(long, default_value_t = Limits::default().max_spp)]
    pub max_spp: u32,
    /// Most photons per request.
    #[arg(long, default_value_t = Limits::default().max_photons_per_request)]
    pub max_photons_per_request: u64,
    /// Most photons per scene.
    #[arg(long, default_value_t = Limits::default().max_photons_per_scene)]
    pub max_photons_per_scene: u64,
    /// Most scenes stored.
    #[arg(long, default_value_t = Limits::default().max_scenes)]
    pub max_scenes: i64,
    /// Most surfaces an uploaded MGF scene may expand to.
    #[arg(long, default_value_t = Limits::default().max_surfaces)]
    pub max_surfaces: usize,
    /// Most bytes an uploaded scene may expand to (stored as native JSON).
    #[arg(long, default_value_t = Limits::default().max_scene_bytes)]
    pub max_scene_bytes: u64,
    /// Bytes of loaded solutions kept in memory.
    #[arg(long, default_value_t = Limits::default().version_cache_bytes)]
    pub version_cache_bytes: u64,
    /// Renders at once (each uses every core).
    #[arg(long, default_value_t = Limits::default().render_slots)]
    pub render_slots: usize,
    /// Renders waiting for a slot, in arrival order (more get 503 with Retry-After).
    #[arg(long, default_value_t = Limits::default().render_queue)]
    pub render_queue: usize,
    /// Most first-pass samples of one render (width x height x spp).
    #[arg(long, default_value_t = Limits::default().max_render_samples)]
    pub max_render_samples: u64,
    /// Seconds a render may run before it is stopped.
    #[arg(long, default_value_t = Limits::default().render_timeout_s)]
    pub render_timeout_s: f64,
    /// Workers running jobs (a scene's jobs run one at a time).
    #[arg(long, default_value_t = Limits::default().workers)]
    pub workers: usize,
    /// Connections open at once (more wait in the listen backlog).
    #[arg(long, default_value_t = Limits::default().max_connections)]
    pub max_connections: usize,
    /// Seconds to send a request's headers (and idle seconds of a kept-alive connection).
    #[arg(long, default_value_t = Limits::default().header_timeout_s)]
    pub header_timeout_s: f64,
    /// Seconds to send a request's body.
    #[arg(long, default_value_t = Limits::default().body_timeout_s)]
    pub body_timeout_s: f64,
    /// Queued jobs in all (more get 503).
    #[arg(long, default_value_t = Limits::default().max_queued_jobs)]
    pub max_queued_jobs: i64,
    /// Bytes of encoded images kept for repeated requests (0 turns the cache off).
    #[arg(long, default_value_t = Limits::default().image_cache_bytes)]
    pub image_cache_bytes: usize,
}

impl Args {
    /// The limits these flags ask for.
    pub fn limits(&self) -> Limits {
        Limits {
            max_body_bytes: self.max_body_bytes,
            max_image_pixels: self.max_image_pixels,
            max_spp: self.max_spp,
            max_photons_per_request: self.max_photons_per_request,
            max_photons_per_scene: self.max_photons_per_scene,
            max_scenes: self.max_scenes,
            max_surfaces: self.max_surfaces,
            render_slots: self.render_slots,
            render_queue: self.render_queue,
            max_queued_jobs: self.max_queued_jobs,
            max_render_samples: self.max_render_samples,
            render_timeout_s: self.render_timeout_s,
            workers: self.workers,
            max_connections: self.max_connections,
            header_timeout_s: self.header_timeout_s,
            body_timeout_s: self.body_timeout_s,
            max_scene_bytes: self.max_scene_bytes,
            version_cache_bytes: self.version_cache_bytes,
            image_cache_bytes: self.image_cache_bytes,
            ..Limits::default()
        }
    }
}

/// Serves until SIGINT or SIGTERM; the first line on standard output is the bound address.
///
/// # Errors
/// Binding, start-up or I/O errors.
pub fn run(a: Args) -> anyhow::Result<()> {
    let limits = a.limits();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let rt = tokio::runtime::Runtime::new()?;
    let result = rt.block_on(async {
        let st = match a.scale.config(&a.data) {
            Some(cfg) => crate::http::state_for(Service::open_scaled(cfg, limits).await?),
            None => crate::http::state(a.data, limits).await?,
        };
        let listener = tokio::net::TcpListener::bind(&a.addr)
            .await
            .with_context(|| format!("binding {}", a.addr))?;
        // Tests and scripts read the bound address (port 0 picks a free one).
        println!("listening on http://{}", listener.local_addr()?);
        crate::http::serve(listener, st).await
    });
    // A blocking task that missed its cancellation must not keep the process alive: the
    // store is consistent at any point (batches commit atomically, versions publish last).
    rt.shutdown_timeout(crate::http::SHUTDOWN_GRACE);
    result
}

/// Runs leased jobs until SIGINT or SIGTERM; a job stopped by the signal is left to its
/// lease (another worker claims it once the lease expires, or at once if this process
/// comes back first).
///
/// # Errors
/// Start-up errors (the database, the store, the cache folder).
pub fn worker(a: WorkerArgs) -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let Some(cfg) = a.scale.config(&a.data) else {
        anyhow::bail!("photonstore worker needs --database postgres://... and --store URL");
    };
    let limits = Limits {
        workers: a.workers.max(1),
        ..Limits::default()
    };
    let rt = tokio::runtime::Runtime::new()?;
    let result: anyhow::Result<()> = rt.block_on(async {
        let svc = Service::open_scaled(cfg, limits).await?;
        println!("worker {} running", svc.worker_id().unwrap_or("?"));
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
        svc.shutdown(crate::http::SHUTDOWN_GRACE).await;
        Ok(())
    });
    rt.shutdown_timeout(crate::http::SHUTDOWN_GRACE);
    result
}
