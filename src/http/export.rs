//! `GET /scenes/{id}/export.glb`: the latest complete version as glTF 2.0 binary with the
//! light baked per vertex (the service's [`crate::service::Service::export_glb`]).

use axum::body::Bytes;
use axum::extract::{Path, RawQuery, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};

use utoipa::IntoParams;

use super::AppState;
use super::error::{ApiError, ErrorBody};
use super::query::{known_names, only_known, parse_param, query_pairs};

/// The query of `GET /scenes/{id}/export.glb`, as the OpenAPI document describes it; the
/// parser accepts exactly these names.
#[derive(IntoParams)]
#[into_params(parameter_in = Query)]
#[expect(
    dead_code,
    reason = "describes the query for the OpenAPI document; export_glb parses the pairs so \
              that each bad value gets an error naming it"
)]
pub struct ExportQuery {
    /// Must be the latest complete version (409 otherwise).
    version: Option<u64>,
    /// Display scale baked into colours and emission (default 1).
    exposure: Option<f64>,
}

/// `GET /scenes/{id}/export.glb?version=&exposure=`.
#[utoipa::path(get, path = "/scenes/{id}/export.glb", tag = "scenes",
    summary = "The latest complete version as glTF 2.0 binary, light baked per vertex \
               (linear radiance in COLOR_0 times extras.colour_scale; see the README)",
    params(("id" = String, Path, description = "The scene's id"), ExportQuery),
    responses(
        (status = 200, description = "The GLB", content_type = "model/gltf-binary"),
        (status = 400, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 409, body = ErrorBody), (status = 500, body = ErrorBody),
        (status = 503, body = ErrorBody)))]
pub async fn export_glb(
    State(st): State<AppState>,
    Path(id): Path<String>,
    RawQuery(raw): RawQuery,
) -> Result<Response, ApiError> {
    let q = query_pairs(raw.as_deref())?;
    only_known(&q, &known_names(ExportQuery::into_params(|| None)))?;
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
