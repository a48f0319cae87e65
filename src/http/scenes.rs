//! The `/scenes` resource: upload, list, status, refinement, relighting, deletion. Each
//! handler parses the request, calls the [`Service`](crate::service::Service) and formats
//! its answer.

use axum::Json;
use axum::extract::rejection::JsonRejection;
use axum::extract::{FromRequest, Multipart, Path, RawQuery, Request, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use utoipa::{IntoParams, ToSchema};

use crate::service::scenes::{Convergence, CreateRequest, LightChange, SceneView};
use crate::service::upload::{Preset, SceneFormat, Upload, UploadPart};

use super::AppState;
use super::error::{ApiError, ErrorBody};
use super::query::{finite_positive, known_names, only_known, parse_param, query_pairs};

/// The query of `POST /scenes`, as the OpenAPI document describes it; the parser accepts
/// exactly these names.
#[derive(IntoParams)]
#[into_params(parameter_in = Query)]
#[expect(
    dead_code,
    reason = "describes the query for the OpenAPI document; create_request parses the pairs \
              so that each bad value gets an error naming it"
)]
pub struct CreateQuery {
    /// Photons of the first solve (default: the preset's).
    photons: Option<u64>,
    /// Quality preset: draft (2e5 photons), preview (1e6) or final (1e7).
    preset: Option<String>,
    /// Display name.
    name: Option<String>,
    /// Random seed.
    seed: Option<u64>,
    /// Multipart uploads: the path of the main file.
    main: Option<String>,
    /// Reconstruction constant C1.
    c1: Option<f64>,
    /// Reconstruction constant C2.
    c2: Option<f64>,
    /// Meshing threshold, relative.
    rel_threshold: Option<f64>,
    /// Meshing vertex budget (>= 4).
    max_vertices: Option<u32>,
}

/// The answer of `POST /scenes`.
#[derive(Debug, Serialize, ToSchema)]
pub struct CreatedBody {
    /// The new scene's id.
    pub id: String,
    /// Where its status is.
    pub status_url: String,
    /// Photons of its first solve.
    pub photons: u64,
}

/// The answer of `GET /scenes`.
#[derive(Debug, Serialize, ToSchema)]
pub struct SceneList {
    /// Every scene, with its status.
    pub scenes: Vec<SceneView>,
}

/// The answer of `POST /scenes/{id}/photons`.
#[derive(Debug, Serialize, ToSchema)]
pub struct QueuedBody {
    /// The scene's id.
    pub id: String,
    /// The job's id.
    pub job: i64,
    /// Photons asked for in all, this job included.
    pub photons_requested: i64,
    /// Where the scene's status is.
    pub status_url: String,
    /// Whether one light is raised alone (biases the solution).
    pub biased: bool,
}

/// The answer of `PATCH /scenes/{id}/lights/{name}`.
#[derive(Debug, Serialize, ToSchema)]
pub struct RelitBody {
    /// The scene's id.
    pub id: String,
    /// The job's id.
    pub job: i64,
    /// The light.
    pub light: String,
    /// Its new scale factor.
    pub scale: f64,
    /// Where the scene's status is.
    pub status_url: String,
}

/// A service answer as JSON (through a `Value`, so that keys come out in the same order as
/// every other answer's).
fn to_json<T: Serialize>(v: &T) -> Result<Json<Value>, ApiError> {
    serde_json::to_value(v)
        .map(Json)
        .map_err(ApiError::internal)
}

/// The creation request of `POST /scenes`'s query string.
fn create_request(
    q: &std::collections::HashMap<String, String>,
) -> Result<CreateRequest, ApiError> {
    only_known(q, &known_names(CreateQuery::into_params(|| None)))?;
    let photons = parse_param(
        q,
        "photons",
        |s| s.parse::<u64>().ok(),
        "a whole number >= 1",
    )?;
    let preset = parse_param(q, "preset", Preset::from_name, "draft, preview or final")?;
    Ok(CreateRequest {
        photons,
        preset,
        name: q.get("name").cloned(),
        seed: parse_param(q, "seed", |s| s.parse::<u64>().ok(), "a whole number")?,
        c1: parse_param(q, "c1", finite_positive, "a positive number")?,
        c2: parse_param(q, "c2", finite_positive, "a positive number")?,
        rel_threshold: parse_param(q, "rel_threshold", finite_positive, "a positive number")?,
        max_vertices: parse_param(
            q,
            "max_vertices",
            |s| s.parse::<usize>().ok().filter(|&n| n >= 4),
            "a whole number >= 4",
        )?,
    })
}

/// `POST /scenes`: stores the scene and queues its first solve; 202 with the status URL.
#[utoipa::path(post, path = "/scenes", tag = "scenes",
    summary = "Upload a scene and queue its first solve",
    params(CreateQuery),
    request_body(description = "One MGF file (model/vnd.mgf or text/plain), a photonstore-scene \
        JSON (application/json), or multipart/form-data with parts named by relative path and the \
        main file in part 'main' or ?main=", content(
        (String = "model/vnd.mgf"), (String = "text/plain"), (Value = "application/json"),
        (Value = "multipart/form-data"))),
    responses(
        (status = 202, description = "Queued; Location names the scene", body = CreatedBody),
        (status = 400, body = ErrorBody), (status = 409, body = ErrorBody),
        (status = 413, body = ErrorBody), (status = 415, body = ErrorBody),
        (status = 422, body = ErrorBody), (status = 503, body = ErrorBody)))]
pub async fn create(
    State(st): State<AppState>,
    RawQuery(raw): RawQuery,
    req: Request,
) -> Result<Response, ApiError> {
    let q = query_pairs(raw.as_deref())?;
    let plan = st.svc.plan_create(create_request(&q)?)?;
    let upload = read_upload(&st, req, q.get("main").map(String::as_str)).await?;
    let created = st.svc.create_scene(plan, upload).await?;
    let id = created.id;
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, format!("/scenes/{id}"))],
        to_json(&CreatedBody {
            status_url: format!("/scenes/{id}"),
            id,
            photons: created.photons,
        })?,
    )
        .into_response())
}

/// The body of `POST /scenes`: one MGF or JSON file, or a multipart set of files.
async fn read_upload(st: &AppState, req: Request, main: Option<&str>) -> Result<Upload, ApiError> {
    let ctype = req
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_ascii_lowercase();
    if ctype.starts_with("multipart/form-data") {
        let mp = Multipart::from_request(req, st)
            .await
            .map_err(|e| ApiError::bad_request(format!("multipart body: {}", e.body_text())))?;
        return Ok(Upload::from_parts(read_parts(mp).await?, main)?);
    }
    let format = if ctype.starts_with("application/json") {
        SceneFormat::Json
    } else if ctype.starts_with("model/vnd.mgf")
        || ctype.starts_with("text/plain")
        || ctype.is_empty()
    {
        SceneFormat::Mgf
    } else {
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            format!(
                "Content-Type '{ctype}': send model/vnd.mgf, text/plain, application/json or multipart/form-data"
            ),
        ));
    };
    let max = st.svc.limits().max_body_bytes;
    let bytes = axum::body::to_bytes(req.into_body(), max)
        .await
        .map_err(|_| {
            ApiError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                "body_too_large",
                format!("the body exceeds {max} bytes"),
            )
        })?;
    Ok(Upload::single(format, main, bytes.to_vec())?)
}

/// The multipart parts, each with its name and file name.
async fn read_parts(mut mp: Multipart) -> Result<Vec<UploadPart>, ApiError> {
    let mut parts = Vec::new();
    while let Some(field) = mp
        .next_field()
        .await
        .map_err(|e| ApiError::bad_request(format!("multipart body: {}", e.body_text())))?
    {
        let name = field.name().unwrap_or("").to_string();
        let file_name = field.file_name().map(str::to_string);
        let bytes = field.bytes().await.map_err(|e| {
            ApiError::bad_request(format!("multipart part '{name}': {}", e.body_text()))
        })?;
        parts.push(UploadPart {
            name,
            file_name,
            bytes: bytes.to_vec(),
        });
    }
    Ok(parts)
}

/// `GET /scenes`.
#[utoipa::path(get, path = "/scenes", tag = "scenes", summary = "All scenes with their status",
    responses((status = 200, body = SceneList)))]
pub async fn list(State(st): State<AppState>) -> Result<Json<Value>, ApiError> {
    let scenes = st.svc.list().await?;
    to_json(&SceneList { scenes })
}

/// `GET /scenes/{id}`.
#[utoipa::path(get, path = "/scenes/{id}", tag = "scenes",
    summary = "Status: where it stands, version, progress, lights, seconds, storage, left_out, \
               content hash, parameters, error estimate",
    params(("id" = String, Path, description = "The scene's id")),
    responses((status = 200, body = SceneView), (status = 404, body = ErrorBody)))]
pub async fn get_one(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    to_json(&st.svc.status(&id).await?)
}

/// `GET /scenes/{id}/convergence`: per version, photons, cumulative solve seconds and the
/// error estimate (null until the pipeline provides one).
#[utoipa::path(get, path = "/scenes/{id}/convergence", tag = "scenes",
    summary = "Per version: photons, cumulative solve seconds, error estimate",
    params(("id" = String, Path, description = "The scene's id")),
    responses((status = 200, body = Convergence), (status = 404, body = ErrorBody)))]
pub async fn convergence(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    to_json(&st.svc.convergence(&id).await?)
}

/// `DELETE /scenes/{id}`: the scene, its rows and files; a running job is dropped.
#[utoipa::path(delete, path = "/scenes/{id}", tag = "scenes",
    summary = "Delete the scene, its rows and files (running work is dropped)",
    params(("id" = String, Path, description = "The scene's id")),
    responses((status = 204, description = "Deleted"), (status = 404, body = ErrorBody)))]
pub async fn delete(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    st.svc.delete(&id).await?;
    st.images.remove_scene(&id);
    Ok(StatusCode::NO_CONTENT)
}

/// Body of `POST /scenes/{id}/photons`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PhotonsBody {
    /// Photons to add.
    #[schema(minimum = 1)]
    pub count: u64,
    /// Raise this light alone (biases the solution).
    pub light: Option<String>,
}

fn json_body<T>(body: Result<Json<T>, JsonRejection>) -> Result<T, ApiError> {
    body.map(|Json(b)| b).map_err(|e| {
        ApiError::new(
            e.status(),
            "bad_body",
            format!("request body: {}", e.body_text()),
        )
    })
}

/// `POST /scenes/{id}/photons`: queues a refinement.
#[utoipa::path(post, path = "/scenes/{id}/photons", tag = "scenes",
    summary = "Queue a refinement with more photons",
    params(("id" = String, Path, description = "The scene's id")),
    request_body = PhotonsBody,
    responses((status = 202, body = QueuedBody),
        (status = 400, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 413, body = ErrorBody), (status = 415, body = ErrorBody),
        (status = 422, body = ErrorBody), (status = 503, body = ErrorBody)))]
pub async fn add_photons(
    State(st): State<AppState>,
    Path(id): Path<String>,
    body: Result<Json<PhotonsBody>, JsonRejection>,
) -> Result<Response, ApiError> {
    let body = json_body(body)?;
    let q = st
        .svc
        .refine(&id, body.count, body.light.as_deref())
        .await?;
    Ok((
        StatusCode::ACCEPTED,
        to_json(&QueuedBody {
            id: q.id,
            job: q.job,
            photons_requested: q.photons_requested,
            status_url: format!("/scenes/{id}"),
            biased: q.biased,
        })?,
    )
        .into_response())
}

/// Body of `PATCH /scenes/{id}/lights/{name}`: exactly one of the two.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LightBody {
    /// Factor on the light's power as uploaded.
    #[schema(minimum = 0)]
    pub scale: Option<f64>,
    /// New power, watts (mean over the RGB channels).
    #[schema(minimum = 0)]
    pub power: Option<f64>,
}

/// `PATCH /scenes/{id}/lights/{name}`: queues a relighting (reconstruction and meshing
/// only; the hits keep their light's number).
#[utoipa::path(patch, path = "/scenes/{id}/lights/{name}", tag = "scenes",
    summary = "Relight without re-tracing: {scale} or {power}",
    params(("id" = String, Path, description = "The scene's id"),
           ("name" = String, Path, description = "The light's name")),
    request_body = LightBody,
    responses((status = 202, body = RelitBody),
        (status = 400, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 413, body = ErrorBody), (status = 415, body = ErrorBody),
        (status = 422, body = ErrorBody), (status = 503, body = ErrorBody)))]
pub async fn relight(
    State(st): State<AppState>,
    Path((id, name)): Path<(String, String)>,
    body: Result<Json<LightBody>, JsonRejection>,
) -> Result<Response, ApiError> {
    let body = json_body(body)?;
    let change = LightChange {
        scale: body.scale,
        power: body.power,
    };
    let r = st.svc.relight(&id, &name, change).await?;
    Ok((
        StatusCode::ACCEPTED,
        to_json(&RelitBody {
            id: r.id,
            job: r.job,
            light: r.light,
            scale: r.scale,
            status_url: format!("/scenes/{id}"),
        })?,
    )
        .into_response())
}
