//! The `/scenes` resource: upload, list, status, refinement, relighting, deletion.

use std::collections::{BTreeMap, HashMap};

use axum::Json;
use axum::extract::rejection::JsonRejection;
use axum::extract::{FromRequest, Multipart, Path, RawQuery, Request, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::{Value, json};

use crate::scene::mgf::{self, MemorySource, MgfOptions};
use crate::scene::{Scene, json as scene_json};
use crate::service::jobs::{JobPayload, UPLOAD_FILE, scene_dir};
use crate::service::solve::{SolveParams, SolveStats};
use crate::storage::atomic::write_atomic;
use crate::storage::db::{NewScene, SceneRow};
use crate::storage::hits::{FNV_OFFSET, fnv1a};

use super::AppState;
use super::error::ApiError;

/// Parses the query string into key/value pairs, rejecting repeated keys.
pub fn query_pairs(raw: Option<&str>) -> Result<HashMap<String, String>, ApiError> {
    let mut out = HashMap::new();
    let Some(raw) = raw else { return Ok(out) };
    let pairs: Vec<(String, String)> = serde_urlencoded::from_str(raw)
        .map_err(|e| ApiError::bad_request(format!("unreadable query string: {e}")))?;
    for (k, v) in pairs {
        if out.insert(k.clone(), v).is_some() {
            return Err(ApiError::bad_request(format!(
                "query parameter '{k}' given twice"
            )));
        }
    }
    Ok(out)
}

/// Rejects query parameters outside `known`.
pub fn only_known(q: &HashMap<String, String>, known: &[&str]) -> Result<(), ApiError> {
    let mut unknown: Vec<&str> = q
        .keys()
        .map(String::as_str)
        .filter(|k| !known.contains(k))
        .collect();
    unknown.sort_unstable();
    match unknown.first() {
        None => Ok(()),
        Some(k) => Err(ApiError::bad_request(format!(
            "unknown query parameter '{k}' (known: {})",
            known.join(", ")
        ))),
    }
}

/// Parses query parameter `key` with `parse`, naming it in the error.
pub fn parse_param<T>(
    q: &HashMap<String, String>,
    key: &str,
    parse: impl FnOnce(&str) -> Option<T>,
    expected: &str,
) -> Result<Option<T>, ApiError> {
    match q.get(key) {
        None => Ok(None),
        Some(v) => parse(v.trim()).map(Some).ok_or_else(|| {
            ApiError::bad_request(format!("query parameter {key}='{v}': expected {expected}"))
        }),
    }
}

fn finite_positive(s: &str) -> Option<f64> {
    s.parse::<f64>().ok().filter(|x| x.is_finite() && *x > 0.0)
}

/// Checks an uploaded file's path: relative, `/`-separated, no `.` or `..` components, no
/// drive letter or backslash (so MGF includes can only name uploaded files).
fn upload_path(p: &str) -> Result<String, String> {
    let bad = p.is_empty()
        || p.starts_with('/')
        || p.contains('\\')
        || p.contains(':')
        || p.contains('\0')
        || p.len() > 1024
        || p.split('/').any(|c| c.is_empty() || c == "." || c == "..");
    if bad {
        Err(format!(
            "'{p}' is not a relative path inside the upload (no '..', '.', empty, absolute or drive components)"
        ))
    } else {
        Ok(p.to_string())
    }
}

/// Quality presets: photons of the first solve.
fn preset_photons(preset: &str) -> Option<u64> {
    match preset {
        "draft" => Some(200_000),
        "preview" => Some(1_000_000),
        "final" => Some(10_000_000),
        _ => None,
    }
}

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

/// The uploaded files: path -> bytes, and which one is the main file.
struct Upload {
    files: BTreeMap<String, Vec<u8>>,
    main: String,
}

/// `POST /scenes`: stores the scene and queues its first solve; 202 with the status URL.
pub async fn create(
    State(st): State<AppState>,
    RawQuery(raw): RawQuery,
    req: Request,
) -> Result<Response, ApiError> {
    let q = query_pairs(raw.as_deref())?;
    only_known(&q, CREATE_PARAMS)?;
    let lim = st.limits.clone();
    let photons = match parse_param(
        &q,
        "photons",
        |s| s.parse::<u64>().ok(),
        "a whole number >= 1",
    )? {
        Some(n) => n,
        None => match q.get("preset") {
            Some(p) => preset_photons(p).ok_or_else(|| {
                ApiError::bad_request(format!(
                    "query parameter preset='{p}': expected draft, preview or final"
                ))
            })?,
            None => preset_photons("draft").unwrap_or(200_000),
        },
    };
    if let Some(p) = q.get("preset")
        && preset_photons(p).is_none()
    {
        return Err(ApiError::bad_request(format!(
            "query parameter preset='{p}': expected draft, preview or final"
        )));
    }
    check_photons(photons, 0, &lim)?;
    let mut params = SolveParams::default();
    if let Some(seed) = parse_param(&q, "seed", |s| s.parse::<u64>().ok(), "a whole number")? {
        params.trace.seed = seed;
    }
    if let Some(c1) = parse_param(&q, "c1", finite_positive, "a positive number")? {
        params.reconstruct.c1 = c1;
    }
    if let Some(c2) = parse_param(&q, "c2", finite_positive, "a positive number")? {
        params.reconstruct.c2 = c2;
    }
    if let Some(t) = parse_param(&q, "rel_threshold", finite_positive, "a positive number")? {
        params.mesh.rel_threshold = t;
    }
    if let Some(n) = parse_param(
        &q,
        "max_vertices",
        |s| s.parse::<usize>().ok().filter(|&n| n >= 4),
        "a whole number >= 4",
    )? {
        params.mesh.max_vertices = n;
    }
    params
        .trace
        .validate()
        .and_then(|()| params.reconstruct.validate())
        .and_then(|()| params.mesh.validate())
        .map_err(|e| ApiError::invalid(format!("parameters: {e}")))?;

    // The body: one MGF or JSON file, or a multipart set of files.
    let ctype = req
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_ascii_lowercase();
    let main_param = q.get("main").cloned();
    let upload = if ctype.starts_with("multipart/form-data") {
        let mp = Multipart::from_request(req, &st)
            .await
            .map_err(|e| ApiError::bad_request(format!("multipart body: {}", e.body_text())))?;
        read_multipart(mp, main_param).await?
    } else {
        let kind = if ctype.starts_with("application/json") {
            "json"
        } else if ctype.starts_with("model/vnd.mgf")
            || ctype.starts_with("text/plain")
            || ctype.is_empty()
        {
            "mgf"
        } else {
            return Err(ApiError::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "unsupported_media_type",
                format!(
                    "Content-Type '{ctype}': send model/vnd.mgf, text/plain, application/json or multipart/form-data"
                ),
            ));
        };
        let bytes = axum::body::to_bytes(req.into_body(), lim.max_body_bytes)
            .await
            .map_err(|_| {
                ApiError::new(
                    StatusCode::PAYLOAD_TOO_LARGE,
                    "body_too_large",
                    format!("the body exceeds {} bytes", lim.max_body_bytes),
                )
            })?;
        let main = match main_param {
            Some(m) => m,
            None => format!("scene.{kind}"),
        };
        let main =
            upload_path(&main).map_err(|e| ApiError::bad_request(format!("main='{main}': {e}")))?;
        Upload {
            files: BTreeMap::from([(main.clone(), bytes.to_vec())]),
            main,
        }
    };
    if upload
        .files
        .values()
        .all(|b| b.iter().all(u8::is_ascii_whitespace))
    {
        return Err(ApiError::bad_request("the scene is empty"));
    }
    if st.db.count_scenes().await? >= lim.max_scenes {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "too_many_scenes",
            format!(
                "{} scenes are stored, the most allowed; delete some",
                lim.max_scenes
            ),
        ));
    }

    // Parse off the async threads: a large MGF file is real work.
    let content_hash = content_hash(&upload.files, &params);
    let max_surfaces = lim.max_surfaces;
    let loaded = tokio::task::spawn_blocking(move || load_upload(&upload, max_surfaces))
        .await
        .map_err(ApiError::internal)??;
    let scene = loaded.0;
    if scene.lights.is_empty() {
        return Err(ApiError::invalid(
            "the scene has no lights (no emitting material, point or spot light)",
        ));
    }
    let name = q.get("name").cloned().unwrap_or_else(|| loaded.2.clone());
    if name.len() > 200 {
        return Err(ApiError::bad_request("name: at most 200 bytes"));
    }

    // Store the scene file, then the row that refers to it.
    let id = new_id(&content_hash);
    let dir = scene_dir(&st.svc.data, &id);
    std::fs::create_dir_all(&dir).map_err(ApiError::internal)?;
    write_atomic(
        &dir.join(UPLOAD_FILE),
        scene_json::to_string(&scene).as_bytes(),
    )
    .map_err(ApiError::internal)?;
    let lights: Vec<Value> = scene
        .lights
        .iter()
        .enumerate()
        .map(|(i, l)| json!({ "name": l.name, "power": scene.light_power(i).to_array() }))
        .collect();
    let params_json = serde_json::to_string(&params).map_err(ApiError::internal)?;
    let payload = JobPayload {
        count: photons,
        light: None,
        target: photons,
        light_scale: None,
    };
    st.db
        .insert_scene(
            &NewScene {
                id: &id,
                name: &name,
                content_hash: &content_hash,
                params: &params_json,
                lights: &Value::from(lights).to_string(),
                light_scale: &serde_json::to_string(&vec![1.0; scene.lights.len()])
                    .unwrap_or_default(),
                warnings: &serde_json::to_string(&loaded.1).unwrap_or_default(),
            },
            photons,
            &serde_json::to_string(&payload).map_err(ApiError::internal)?,
        )
        .await?;
    st.svc.wake();
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, format!("/scenes/{id}"))],
        Json(json!({ "id": id, "status_url": format!("/scenes/{id}"), "photons": photons })),
    )
        .into_response())
}

/// Reads the multipart parts: each named by its relative path; the main file is the part
/// named `main` (its file name, or `main.mgf`, is its path) or the path `?main=` names.
async fn read_multipart(mut mp: Multipart, main_param: Option<String>) -> Result<Upload, ApiError> {
    let mut files = BTreeMap::new();
    let mut main = None;
    while let Some(field) = mp
        .next_field()
        .await
        .map_err(|e| ApiError::bad_request(format!("multipart body: {}", e.body_text())))?
    {
        let part = field.name().unwrap_or("").to_string();
        let file_name = field.file_name().map(str::to_string);
        let bytes = field.bytes().await.map_err(|e| {
            ApiError::bad_request(format!("multipart part '{part}': {}", e.body_text()))
        })?;
        let path = if part == "main" {
            let p = file_name
                .filter(|f| upload_path(f).is_ok())
                .unwrap_or_else(|| "main.mgf".into());
            main = Some(p.clone());
            p
        } else {
            part.clone()
        };
        let path = upload_path(&path).map_err(|e| {
            ApiError::bad_request(format!(
                "multipart part '{part}': its name must be a relative path inside the upload: {e}"
            ))
        })?;
        if files.insert(path.clone(), bytes.to_vec()).is_some() {
            return Err(ApiError::bad_request(format!(
                "file '{path}' uploaded twice"
            )));
        }
    }
    let main = match (main_param, main) {
        (Some(m), _) => {
            upload_path(&m).map_err(|e| ApiError::bad_request(format!("main='{m}': {e}")))?
        }
        (None, Some(m)) => m,
        (None, None) if files.len() == 1 => files.keys().next().cloned().unwrap_or_default(),
        (None, None) => {
            return Err(ApiError::bad_request(
                "several files uploaded: name the main one with a part named 'main' or ?main=path",
            ));
        }
    };
    if !files.contains_key(&main) {
        return Err(ApiError::bad_request(format!(
            "the main file '{main}' is not among the uploaded parts"
        )));
    }
    Ok(Upload { files, main })
}

/// Reads the uploaded scene: MGF (includes resolve among the uploaded files only) or JSON.
/// Returns the scene, its warnings and a default name.
fn load_upload(u: &Upload, max_surfaces: usize) -> Result<(Scene, Vec<String>, String), ApiError> {
    let stem = u
        .main
        .rsplit('/')
        .next()
        .unwrap_or(&u.main)
        .trim_end_matches(".mgf")
        .trim_end_matches(".json")
        .to_string();
    let loaded = if u.main.to_ascii_lowercase().ends_with(".json") {
        let bytes = u.files.get(&u.main).map(Vec::as_slice).unwrap_or(&[]);
        scene_json::read_bytes(&u.main, bytes).map_err(|e| {
            let details = match &e {
                scene_json::JsonError::Syntax {
                    file, line, column, ..
                } => json!({ "file": file, "line": line, "column": column }),
                scene_json::JsonError::Invalid { file, path, .. } => {
                    json!({ "file": file, "path": path })
                }
                scene_json::JsonError::Io { file, .. } => json!({ "file": file }),
            };
            ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "scene_invalid",
                e.to_string(),
            )
            .with_details(details)
        })?
    } else {
        let src = MemorySource(u.files.clone().into_iter().collect());
        let opts = MgfOptions {
            max_surfaces,
            ..MgfOptions::default()
        };
        mgf::read_source(&u.main, &src, &opts).map_err(|e| {
            ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "scene_invalid",
                e.to_string(),
            )
            .with_details(json!({ "file": e.at.file, "line": e.at.line }))
        })?
    };
    let warnings = loaded.warnings.iter().map(ToString::to_string).collect();
    Ok((loaded.scene, warnings, stem))
}

/// A hash of the uploaded files (by path) and the parameters: two uploads with the same hash
/// make the same solution.
fn content_hash(files: &BTreeMap<String, Vec<u8>>, params: &SolveParams) -> String {
    let mut h = FNV_OFFSET;
    for (path, bytes) in files {
        h = fnv1a(h, path.as_bytes());
        h = fnv1a(h, &(bytes.len() as u64).to_le_bytes());
        h = fnv1a(h, bytes);
    }
    h = fnv1a(
        h,
        serde_json::to_string(params).unwrap_or_default().as_bytes(),
    );
    format!("fnv1a64:{h:016x}")
}

/// An opaque id: unique per process and time, not guessable from the scene alone.
fn new_id(content_hash: &str) -> String {
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let mut h = fnv1a(FNV_OFFSET, &t.to_le_bytes());
    h = fnv1a(h, &n.to_le_bytes());
    h = fnv1a(h, &std::process::id().to_le_bytes());
    h = fnv1a(h, content_hash.as_bytes());
    format!("s{h:016x}")
}

fn check_photons(count: u64, have: u64, lim: &super::Limits) -> Result<(), ApiError> {
    if count == 0 {
        return Err(ApiError::invalid("photons: at least 1"));
    }
    if count > lim.max_photons_per_request {
        return Err(ApiError::invalid(format!(
            "photons = {count} exceeds the limit of {} per request",
            lim.max_photons_per_request
        ))
        .with_details(json!({ "limit": lim.max_photons_per_request })));
    }
    if have.saturating_add(count) > lim.max_photons_per_scene {
        return Err(ApiError::invalid(format!(
            "the scene would reach {} photons; the limit is {} per scene",
            have.saturating_add(count),
            lim.max_photons_per_scene
        ))
        .with_details(json!({ "limit": lim.max_photons_per_scene })));
    }
    Ok(())
}

/// Looks a scene up, 404 when unknown.
pub async fn scene_or_404(st: &AppState, id: &str) -> Result<SceneRow, ApiError> {
    st.db
        .scene(id)
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no scene with id '{id}'")))
}

/// The JSON status of a scene.
async fn describe(st: &AppState, row: &SceneRow) -> Result<Value, ApiError> {
    let versions = st.db.versions(&row.id).await?;
    let latest = versions.last();
    let stats: Option<SolveStats> = latest.and_then(|v| serde_json::from_str(&v.stats).ok());
    let emitted: Vec<u64> = latest
        .and_then(|v| serde_json::from_str(&v.emitted).ok())
        .unwrap_or_default();
    let scale: Vec<f64> = serde_json::from_str(&row.light_scale).unwrap_or_default();
    let lights: Vec<Value> = serde_json::from_str::<Vec<Value>>(&row.lights)
        .unwrap_or_default()
        .into_iter()
        .enumerate()
        .map(|(i, l)| {
            let k = scale.get(i).copied().unwrap_or(1.0);
            let power: Vec<f64> = l["power"]
                .as_array()
                .map(|a| a.iter().filter_map(Value::as_f64).map(|p| p * k).collect())
                .unwrap_or_default();
            json!({
                "name": l["name"],
                "power": power,
                "scale": k,
                "photons_emitted": emitted.get(i).copied().unwrap_or(0),
            })
        })
        .collect();
    let progress = st.svc.progress(&row.id);
    let status = match &progress {
        Some(p) => p.phase.clone(),
        None => row.status.clone(),
    };
    let params: Value = serde_json::from_str(&row.params).unwrap_or(Value::Null);
    let (hit_bytes, solution_bytes) = latest.map_or((0, 0), |v| (v.hit_bytes, v.solution_bytes));
    Ok(json!({
        "id": row.id,
        "name": row.name,
        "status": status,
        "reason": row.reason,
        "version": row.version,
        "progress": progress,
        "photons": latest.map_or(0, |v| v.photons),
        "photons_requested": row.photons_requested,
        "lights": lights,
        "seconds": latest.map(|v| json!({
            "trace": v.trace_s, "reconstruct": v.reconstruct_s, "mesh": v.mesh_s,
            "cumulative": v.cumulative_s,
        })),
        "storage_bytes": { "hits": hit_bytes, "solution": solution_bytes,
                           "total": hit_bytes + solution_bytes },
        "left_out": stats.as_ref().map(|s| &s.left_out),
        "warnings": serde_json::from_str::<Value>(&row.warnings).unwrap_or(Value::Null),
        "content_hash": row.content_hash,
        "params": params,
        "error_estimate": latest.and_then(|v| v.error_estimate),
        "created_at": row.created_at,
        "image_url": format!("/scenes/{}/image", row.id),
    }))
}

/// `GET /scenes`.
pub async fn list(State(st): State<AppState>) -> Result<Json<Value>, ApiError> {
    let mut out = Vec::new();
    for row in st.db.scenes().await? {
        out.push(describe(&st, &row).await?);
    }
    Ok(Json(json!({ "scenes": out })))
}

/// `GET /scenes/{id}`.
pub async fn get_one(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let row = scene_or_404(&st, &id).await?;
    Ok(Json(describe(&st, &row).await?))
}

/// `GET /scenes/{id}/convergence`: per version, photons, cumulative solve seconds and the
/// error estimate (null until the pipeline provides one).
pub async fn convergence(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    scene_or_404(&st, &id).await?;
    let points: Vec<Value> = st
        .db
        .versions(&id)
        .await?
        .iter()
        .map(|v| {
            json!({ "version": v.version, "photons": v.photons, "seconds": v.cumulative_s,
                    "error_estimate": v.error_estimate })
        })
        .collect();
    Ok(Json(json!({ "id": id, "versions": points })))
}

/// `DELETE /scenes/{id}`: rows first (so nothing new starts), then the files; a running job
/// finishes its batch and the worker removes the folder then.
pub async fn delete(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    if !st.db.delete_scene(&id).await? {
        return Err(ApiError::not_found(format!("no scene with id '{id}'")));
    }
    st.svc.cancel(&id);
    st.cache.remove(&id);
    st.images.remove_scene(&id);
    if !st.svc.is_running(&id) {
        let _ = std::fs::remove_dir_all(scene_dir(&st.svc.data, &id));
    }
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

async fn check_queue(st: &AppState) -> Result<(), ApiError> {
    if st.db.pending_jobs().await? >= st.limits.max_queued_jobs {
        let mut e = ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "queue_full",
            format!(
                "{} jobs are waiting; try again later",
                st.limits.max_queued_jobs
            ),
        );
        e.retry_after = Some(5);
        return Err(e);
    }
    Ok(())
}

/// `POST /scenes/{id}/photons`: queues a refinement.
pub async fn add_photons(
    State(st): State<AppState>,
    Path(id): Path<String>,
    body: Result<Json<PhotonsBody>, JsonRejection>,
) -> Result<Response, ApiError> {
    let row = scene_or_404(&st, &id).await?;
    let body = json_body(body)?;
    check_photons(body.count, row.photons_requested.max(0) as u64, &st.limits)?;
    let light = match &body.light {
        None => None,
        Some(name) => Some(light_index(&row, name)?),
    };
    check_queue(&st).await?;
    let (job, total) = st
        .db
        .queue_job(&id, "refine", body.count, None, |target| {
            serde_json::to_string(&JobPayload {
                count: body.count,
                light,
                target: target.max(0) as u64,
                light_scale: None,
            })
            .unwrap_or_default()
        })
        .await?;
    st.svc.wake();
    Ok((
        StatusCode::ACCEPTED,
        Json(json!({ "id": id, "job": job, "photons_requested": total,
                     "status_url": format!("/scenes/{id}"),
                     "biased": light.is_some() })),
    )
        .into_response())
}

fn light_index(row: &SceneRow, name: &str) -> Result<u32, ApiError> {
    let lights: Vec<Value> = serde_json::from_str(&row.lights).unwrap_or_default();
    lights
        .iter()
        .position(|l| l["name"].as_str() == Some(name))
        .map(|i| i as u32)
        .ok_or_else(|| {
            let names: Vec<&str> = lights.iter().filter_map(|l| l["name"].as_str()).collect();
            ApiError::not_found(format!("no light named '{name}'"))
                .with_details(json!({ "lights": names }))
        })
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
    let row = scene_or_404(&st, &id).await?;
    let i = light_index(&row, &name)? as usize;
    let body = json_body(body)?;
    let lights: Vec<Value> = serde_json::from_str(&row.lights).unwrap_or_default();
    let base: f64 = lights[i]["power"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_f64).sum::<f64>() / 3.0)
        .unwrap_or(0.0);
    let k = match (body.scale, body.power) {
        (Some(s), None) => s,
        (None, Some(p)) if base > 0.0 => p / base,
        (None, Some(_)) => return Err(ApiError::invalid("the light has no power to scale")),
        _ => {
            return Err(ApiError::invalid(
                "give exactly one of \"scale\" and \"power\"",
            ));
        }
    };
    if !(k.is_finite() && (0.0..=1e6).contains(&k)) {
        return Err(ApiError::invalid(format!(
            "scale {k}: expected a finite number in [0, 1e6]"
        )));
    }
    let mut scale: Vec<f64> = serde_json::from_str(&row.light_scale).unwrap_or_default();
    scale.resize(lights.len(), 1.0);
    scale[i] = k;
    check_queue(&st).await?;
    let scale_json = serde_json::to_string(&scale).unwrap_or_default();
    let (job, _) = st
        .db
        .queue_job(&id, "relight", 0, Some(&scale_json), |target| {
            serde_json::to_string(&JobPayload {
                count: 0,
                light: None,
                target: target.max(0) as u64,
                light_scale: Some(scale.clone()),
            })
            .unwrap_or_default()
        })
        .await?;
    st.svc.wake();
    Ok((
        StatusCode::ACCEPTED,
        Json(json!({ "id": id, "job": job, "light": name, "scale": k,
                     "status_url": format!("/scenes/{id}") })),
    )
        .into_response())
}
