//! The HTTP service: one router over the scene service, the viewer and the API description.
//! Handlers parse the request, call [`Service`] (the one door: nothing here names storage
//! or pipeline types, which `.ci/run` checks) and format its answer.
//!
//! The route table ([`routes`]) is the single list the router is built from, and the test
//! suite holds the OpenAPI document ([`openapi::document`]) to it, so neither can drift.

pub mod error;
pub mod export;
pub mod image;
pub mod image_cache;
pub mod listen;
pub mod openapi;
pub mod query;
pub mod scenes;
pub mod viewer;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::StatusCode;
use axum::routing::{MethodRouter, delete, get, patch, post};
use tower_http::limit::RequestBodyLimitLayer;

pub use error::ApiError;

use crate::service::{Limits, Service};

/// What every handler sees.
#[derive(Clone)]
pub struct AppState {
    /// The scene service.
    pub svc: Arc<Service>,
    /// Encoded images of recent requests.
    pub images: Arc<image_cache::ImageCache>,
}

/// Every route: method, path (axum syntax), handler.
pub fn routes() -> Vec<(&'static str, &'static str, MethodRouter<AppState>)> {
    vec![
        ("get", "/", get(viewer::index)),
        ("get", "/static/{file}", get(viewer::asset)),
        ("get", "/bundled", get(viewer::bundled_list)),
        ("get", "/bundled/{name}", get(viewer::bundled_file)),
        ("get", "/healthz", get(healthz)),
        ("get", "/openapi.json", get(openapi::serve)),
        ("get", "/scenes", get(scenes::list)),
        ("post", "/scenes", post(scenes::create)),
        ("get", "/scenes/{id}", get(scenes::get_one)),
        ("delete", "/scenes/{id}", delete(scenes::delete)),
        ("get", "/scenes/{id}/image", get(image::image)),
        ("get", "/scenes/{id}/export.glb", get(export::export_glb)),
        ("post", "/scenes/{id}/photons", post(scenes::add_photons)),
        (
            "patch",
            "/scenes/{id}/lights/{name}",
            patch(scenes::relight),
        ),
        ("get", "/scenes/{id}/convergence", get(scenes::convergence)),
    ]
}

/// The (method, path) pairs of [`routes`].
pub fn route_table() -> Vec<(String, String)> {
    routes()
        .into_iter()
        .map(|(m, p, _)| (m.to_string(), p.to_string()))
        .collect()
}

/// The whole service as a router.
pub fn app(state: AppState) -> Router {
    let limit = state.svc.limits().max_body_bytes;
    let mut r: Router<AppState> = Router::new();
    for (_, path, mr) in routes() {
        r = r.route(path, mr);
    }
    // The JSON error mapping wraps the body limit, so that its 413 has the JSON shape too.
    let body_timeout = crate::service::limits::seconds(state.svc.limits().body_timeout_s);
    let max_uri = state.svc.limits().max_uri_bytes;
    r.fallback(no_route)
        .layer(DefaultBodyLimit::max(limit))
        .layer(RequestBodyLimitLayer::new(limit))
        .layer(tower_http::timeout::RequestBodyTimeoutLayer::new(
            body_timeout,
        ))
        .layer(axum::middleware::map_response(error::json_errors))
        .layer(axum::middleware::from_fn(move |req, next| {
            listen::reject_long_uri(max_uri, req, next)
        }))
        .layer(tower_http::trace::TraceLayer::new_for_http())
        .with_state(state)
}

async fn no_route() -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "no_route",
        "no such route; see /openapi.json",
    )
}

/// The answer of `GET /healthz`.
#[derive(Debug, serde::Serialize, utoipa::ToSchema)]
pub struct HealthBody {
    /// Jobs running now.
    pub jobs_running: usize,
    /// Estimated bytes of the loaded solutions (bounded by `serve --version-cache-bytes`).
    pub loaded_bytes: u64,
    /// Solutions loaded in memory (the cache of loaded versions).
    pub loaded_versions: usize,
    /// Renders running or waiting for a slot.
    pub renders_pending: usize,
    /// `ok`.
    pub status: &'static str,
    /// Loads of a version from storage so far (concurrent requests for one version share
    /// one load).
    pub version_loads: u64,
}

/// `GET /healthz`: the service answers and its database too.
#[utoipa::path(get, path = "/healthz", tag = "service",
    summary = "Liveness (and the database answers), with what is loaded and running",
    responses((status = 200, body = HealthBody), (status = 500, body = error::ErrorBody)))]
async fn healthz(
    axum::extract::State(st): axum::extract::State<AppState>,
) -> Result<axum::Json<HealthBody>, ApiError> {
    let h = st.svc.health().await?;
    Ok(axum::Json(HealthBody {
        jobs_running: h.jobs_running,
        loaded_bytes: h.loaded_bytes,
        loaded_versions: h.loaded_versions,
        renders_pending: h.renders_pending,
        status: "ok",
        version_loads: h.version_loads,
    }))
}

/// Opens the service on the data folder (database, migrations, workers) and returns the
/// state.
///
/// # Errors
/// Storage errors.
pub async fn state(data: PathBuf, limits: Limits) -> anyhow::Result<AppState> {
    let images = Arc::new(image_cache::ImageCache::new(limits.image_cache_bytes));
    let svc = Service::open(data, limits).await?;
    Ok(AppState { svc, images })
}

/// The state over a service opened by the caller (the scale-out mode's
/// `Service::open_scaled`).
pub fn state_for(svc: Arc<Service>) -> AppState {
    let images = Arc::new(image_cache::ImageCache::new(svc.limits().image_cache_bytes));
    AppState { svc, images }
}

/// Seconds the shutdown gives running jobs and renders, then open connections, to stop.
pub const SHUTDOWN_GRACE: std::time::Duration = std::time::Duration::from_secs(3);

/// Serves `st` (from [`state`]: opened first, so that a locked data folder is reported
/// before anything listens) on `listener` until SIGINT or SIGTERM, then drains: accepts
/// nothing more, cancels running jobs (they resume at the next start) and renders, and
/// closes the connections within [`SHUTDOWN_GRACE`] each.
///
/// # Errors
/// I/O errors.
pub async fn serve(listener: tokio::net::TcpListener, st: AppState) -> anyhow::Result<()> {
    let secs = crate::service::limits::seconds;
    let limits = st.svc.limits();
    let bounds = listen::ListenLimits {
        max_connections: limits.max_connections,
        header_timeout: secs(limits.header_timeout_s),
        max_uri_bytes: limits.max_uri_bytes,
    };
    let svc = st.svc.clone();
    let addr: SocketAddr = listener.local_addr()?;
    tracing::info!(%addr, "photonstore listening");
    let drain = async move {
        tracing::info!("stopping: cancelling running jobs and renders");
        svc.shutdown(SHUTDOWN_GRACE).await;
    };
    listen::serve(
        listener,
        app(st),
        bounds,
        shutdown_signal(),
        drain,
        SHUTDOWN_GRACE,
    )
    .await?;
    Ok(())
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! { _ = ctrl_c => {}, _ = term => {} }
}
