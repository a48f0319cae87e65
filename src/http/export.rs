//! `GET /scenes/{id}/export.glb`: the latest complete version as glTF 2.0 binary with the
//! light baked per vertex (the service's [`crate::service::Service::export_glb`]).

use axum::body::Bytes;
use axum::extract::{Path, RawQuery, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};

use super::AppState;
use super::error::ApiError;
use super::query::{only_known, parse_param, query_pairs};

/// `GET /scenes/{id}/export.glb?version=&exposure=`.
pub async fn export_glb(
    State(st): State<AppState>,
    Path(id): Path<String>,
    RawQuery(raw): RawQuery,
) -> Result<Response, ApiError> {
    let q = query_pairs(raw.as_deref())?;
    only_known(&q, &["version", "exposure"])?;
    let version = parse_param(&q, "version", |v| v.parse::<u64>().ok(), "a version number")?;
    let exposure = parse_param(
        &q,
        "exposure",
        |v| v.parse::<f64>().ok().filter(|k| k.is_finite() && *k > 0.0),
        "a positive number",
    )?
    .unwrap_or(1.0);
    let e = st.svc.export_glb(&id, version, exposure).await?;
    let disposition = format!("attachment; filename=\"{id}-v{}.glb\"", e.version);
    Ok((
        StatusCode::OK,
        [
            (header::CONTENT_TYPE, "model/gltf-binary".to_string()),
            (header::CONTENT_DISPOSITION, disposition),
            (header::CACHE_CONTROL, "no-cache".to_string()),
        ],
        Bytes::from(e.glb),
    )
        .into_response())
}
