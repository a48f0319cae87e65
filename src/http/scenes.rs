//! The `/scenes` resource: upload, list, status, refinement, relighting, deletion. Each
//! handler parses the request, calls the [`Service`](crate::service::Service) and formats
//! its answer.

use axum::Json;
use axum::extract::rejection::JsonRejection;
use axum::extract::{FromRequest, Multipart, Path, RawQuery, Request, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::service::scenes::{CreateRequest, LightChange};
use crate::service::upload::{Preset, SceneFormat, Upload, UploadPart};

use super::AppState;
use super::error::ApiError;
use super::query::{finite_positive, only_known, parse_param, query_pairs};

const CREATE_PARAMS: &[&str] = &[
    "photons",
    "name",
    "seed",
    "preset",
    "main",
    "c1",
    "c2",
    "rel_threshold",
    "max_vertices",
];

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
    only_known(q, CREATE_PARAMS)?;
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
        Json(
            json!({ "id": id, "status_url": format!("/scenes/{id}"), "photons": created.photons }),
        ),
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
pub async fn list(State(st): State<AppState>) -> Result<Json<Value>, ApiError> {
    let scenes = st.svc.list().await?;
    Ok(Json(json!({ "scenes": to_json(&scenes)?.0 })))
}

/// `GET /scenes/{id}`.
pub async fn get_one(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    to_json(&st.svc.status(&id).await?)
}

/// `GET /scenes/{id}/convergence`: per version, photons, cumulative solve seconds and the
/// error estimate (null until the pipeline provides one).
pub async fn convergence(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    to_json(&st.svc.convergence(&id).await?)
}

/// `DELETE /scenes/{id}`: the scene, its rows and files; a running job is dropped.
pub async fn delete(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    st.svc.delete(&id).await?;
    st.images.remove_scene(&id);
    Ok(StatusCode::NO_CONTENT)
}

/// Body of `POST /scenes/{id}/photons`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhotonsBody {
    /// Photons to add.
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
        Json(
            json!({ "id": q.id, "job": q.job, "photons_requested": q.photons_requested,
                     "status_url": format!("/scenes/{id}"),
                     "biased": q.biased }),
        ),
    )
        .into_response())
}

/// Body of `PATCH /scenes/{id}/lights/{name}`: exactly one of the two.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightBody {
    /// Factor on the light's power as uploaded.
    pub scale: Option<f64>,
    /// New power, watts (mean over the RGB channels).
    pub power: Option<f64>,
}

/// `PATCH /scenes/{id}/lights/{name}`: queues a relighting (reconstruction and meshing
/// only; the hits keep their light's number).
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
        Json(
            json!({ "id": r.id, "job": r.job, "light": r.light, "scale": r.scale,
                     "status_url": format!("/scenes/{id}") }),
        ),
    )
        .into_response())
}
