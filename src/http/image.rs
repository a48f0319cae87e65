//! `GET /scenes/{id}/image`: a render of the latest complete version for any camera.

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::{Path, RawQuery, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use glam::DVec3;
use serde_json::json;

use crate::pipeline::render::PinholeCamera;
use crate::pipeline::render::image::ExrCompression;
use crate::scene::Camera;
use crate::service::jobs::scene_dir;
use crate::service::solve::SolveError;
use crate::service::views::{self, View};
use crate::storage::hits::{FNV_OFFSET, StoreError, fnv1a};

use super::AppState;
use super::error::ApiError;
use super::image_cache::{CachedImage, ImageCache, normalized_query};
use super::scenes::{only_known, parse_param, query_pairs, scene_or_404};

const IMAGE_PARAMS: &[&str] = &[
    "eye",
    "look",
    "up",
    "fov",
    "width",
    "height",
    "spp",
    "format",
    "compression",
    "exposure",
    "view",
    "seed",
];

fn vec3(s: &str) -> Option<DVec3> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>().ok())
        .collect::<Option<_>>()?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Some(DVec3::new(*x, *y, *z)),
        _ => None,
    }
}

/// A validated image request.
struct ImageRequest {
    camera: Camera,
    spp: u32,
    seed: u64,
    /// `Some` for an EXR answer, with its compression.
    exr: Option<ExrCompression>,
    exposure: Option<f64>,
    view: View,
}

fn parse(
    q: &std::collections::HashMap<String, String>,
    st: &AppState,
) -> Result<ImageRequest, ApiError> {
    only_known(q, IMAGE_PARAMS)?;
    let three = "three finite numbers x,y,z";
    let eye = parse_param(q, "eye", vec3, three)?
        .ok_or_else(|| ApiError::bad_request("query parameter eye=x,y,z is required"))?;
    let look = parse_param(q, "look", vec3, three)?
        .ok_or_else(|| ApiError::bad_request("query parameter look=x,y,z is required"))?;
    let up = parse_param(q, "up", vec3, three)?.unwrap_or(DVec3::Y);
    let fov = parse_param(
        q,
        "fov",
        |s| s.parse::<f64>().ok().filter(|f| f.is_finite()),
        "degrees in (0, 180)",
    )?
    .unwrap_or(40.0);
    let side = |key: &str| {
        parse_param(
            q,
            key,
            |s| s.parse::<u32>().ok().filter(|&n| n >= 1),
            "a whole number of pixels >= 1",
        )
    };
    let width = side("width")?.unwrap_or(512);
    let height = side("height")?.unwrap_or(512);
    let pixels = u64::from(width) * u64::from(height);
    if pixels > st.limits.max_image_pixels {
        return Err(ApiError::bad_request(format!(
            "image {width}x{height} has {pixels} pixels; the limit is {}",
            st.limits.max_image_pixels
        ))
        .with_details(json!({ "limit": st.limits.max_image_pixels })));
    }
    let spp = parse_param(
        q,
        "spp",
        |s| s.parse::<u32>().ok().filter(|&n| n >= 1),
        "a whole number >= 1",
    )?
    .unwrap_or(4);
    if spp > st.limits.max_spp {
        return Err(ApiError::bad_request(format!(
            "spp = {spp} exceeds the limit of {}",
            st.limits.max_spp
        )));
    }
    let seed = parse_param(q, "seed", |s| s.parse::<u64>().ok(), "a whole number")?.unwrap_or(1);
    let exr = match q.get("format").map(String::as_str) {
        None | Some("png") => None,
        // Uncompressed unless asked: ZIP took 53 ms of a 512x512 answer and saved 10%.
        Some("exr") => Some(match q.get("compression").map(String::as_str) {
            None => ExrCompression::None,
            Some(c) => ExrCompression::from_name(c).ok_or_else(|| {
                ApiError::bad_request(format!(
                    "query parameter compression='{c}': expected none, rle, zip or piz"
                ))
            })?,
        }),
        Some(f) => {
            return Err(ApiError::bad_request(format!(
                "query parameter format='{f}': expected png or exr"
            )));
        }
    };
    if exr.is_none() && q.contains_key("compression") {
        return Err(ApiError::bad_request(
            "query parameter compression applies to format=exr only",
        ));
    }
    let exposure = match q.get("exposure").map(String::as_str) {
        None | Some("auto") => None,
        Some(e) => Some(
            e.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x > 0.0)
                .ok_or_else(|| {
                    ApiError::bad_request(format!(
                        "query parameter exposure='{e}': expected auto or a positive number"
                    ))
                })?,
        ),
    };
    let view = match q.get("view").map(String::as_str) {
        None | Some("beauty") => View::Beauty,
        Some("irradiance") => View::Irradiance,
        Some("hits") => View::Hits,
        Some("mesh") => View::Mesh,
        Some(v) => {
            return Err(ApiError::bad_request(format!(
                "query parameter view='{v}': expected beauty, irradiance, hits or mesh"
            )));
        }
    };
    let camera = Camera {
        eye,
        look,
        up,
        fov_deg: fov,
        width,
        height,
    };
    camera.validate().map_err(ApiError::bad_request)?;
    Ok(ImageRequest {
        camera,
        spp,
        seed,
        exr,
        exposure,
        view,
    })
}

/// A strong ETag: the scene, its version and the normalised request.
fn etag(id: &str, version: u64, raw: &str) -> String {
    let h = fnv1a(FNV_OFFSET, normalized_query(raw).as_bytes());
    format!("\"{id}-v{version}-{h:016x}\"")
}

fn not_modified(headers: &HeaderMap, tag: &str) -> bool {
    headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|t| t.trim() == tag || t.trim() == "*"))
}

/// `GET /scenes/{id}/image`.
pub async fn image(
    State(st): State<AppState>,
    Path(id): Path<String>,
    RawQuery(raw): RawQuery,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let raw = raw.unwrap_or_default();
    let q = query_pairs(Some(&raw))?;
    let req = parse(&q, &st)?;
    let row = scene_or_404(&st, &id).await?;
    if row.version <= 0 {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "no_version",
            format!(
                "scene '{id}' has no complete solution yet (status {}); poll /scenes/{id}",
                row.status
            ),
        ));
    }
    let version = row.version as u64;
    let tag = etag(&id, version, &raw);
    if not_modified(&headers, &tag) {
        return Ok((StatusCode::NOT_MODIFIED, [(header::ETAG, tag)]).into_response());
    }
    if let Some(hit) = st.images.get(&ImageCache::key(&id, version, &raw)) {
        return Ok(image_response(hit, &tag, "hit"));
    }
    // Bounded: renders run `render_slots` at a time in arrival order, at most
    // `render_queue` wait; beyond that, ask the client to come back.
    let pending = PendingRender::enter(&st);
    if pending.count > st.limits.render_slots.max(1) + st.limits.render_queue {
        let mut e = ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "busy",
            format!(
                "{} renders are running and {} waiting; try again shortly",
                st.limits.render_slots, st.limits.render_queue
            ),
        );
        e.retry_after = Some(1);
        return Err(e);
    }
    let permit = st
        .render_slots
        .clone()
        .acquire_owned()
        .await
        .map_err(ApiError::internal)?;
    let loaded = match st.cache.get(&id, version) {
        Some(l) => l,
        None => {
            let dir = scene_dir(&st.svc.data, &id);
            let l = tokio::task::spawn_blocking(move || views::load(&dir))
                .await
                .map_err(ApiError::internal)?
                .map_err(|e| load_error(&id, e))?;
            let l = Arc::new(l);
            st.cache.put(&id, l.clone());
            l
        }
    };
    let version = loaded.version;
    let tag = etag(&id, version, &raw);
    // The answer's type follows the parsed request, as its encoding does.
    let content_type = if req.exr.is_some() {
        "image/x-exr"
    } else {
        "image/png"
    };
    let bytes = tokio::task::spawn_blocking(move || {
        let _permit = permit;
        let _pending = pending;
        let cam = PinholeCamera::new(&req.camera)?;
        let img = views::render(&loaded, &cam, req.spp, req.seed, req.view);
        let out = if let Some(c) = req.exr {
            img.to_exr_with(c)
        } else {
            img.to_png(req.exposure.unwrap_or_else(|| img.auto_exposure()))
        };
        out.map_err(|e| e.to_string())
    })
    .await
    .map_err(ApiError::internal)?
    .map_err(ApiError::internal)?;
    let image = CachedImage {
        body: Bytes::from(bytes),
        content_type,
    };
    st.images
        .put(ImageCache::key(&id, version, &raw), image.clone());
    Ok(image_response(image, &tag, "miss"))
}

/// A request counted in [`AppState::renders_pending`] until it is dropped (also when the
/// client goes away while it waits).
struct PendingRender {
    counter: Arc<std::sync::atomic::AtomicUsize>,
    /// Renders pending including this one, when it entered.
    count: usize,
}

impl PendingRender {
    fn enter(st: &AppState) -> PendingRender {
        let counter = st.renders_pending.clone();
        let count = counter.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
        PendingRender { counter, count }
    }
}

impl Drop for PendingRender {
    fn drop(&mut self) {
        self.counter
            .fetch_sub(1, std::sync::atomic::Ordering::SeqCst);
    }
}

/// The 200 answer with an image: its type, the ETag, `Cache-Control: no-cache` (clients
/// revalidate: a refinement changes the image behind the same URL) and
/// `X-Photonstore-Cache` (`hit` when it came from the server's image cache).
fn image_response(image: CachedImage, tag: &str, cache: &'static str) -> Response {
    let mut res = (StatusCode::OK, image.body).into_response();
    let h = res.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static(image.content_type),
    );
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    h.insert("x-photonstore-cache", HeaderValue::from_static(cache));
    if let Ok(v) = HeaderValue::from_str(tag) {
        h.insert(header::ETAG, v);
    }
    res
}

/// A solution that cannot be loaded: damaged files are reported as such (500, the data on
/// the server is bad), a missing version as 409.
fn load_error(id: &str, e: SolveError) -> ApiError {
    let corrupt = |msg: String| {
        tracing::error!(scene = %id, error = %msg, "stored solution damaged");
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "corrupt_solution",
            format!("the stored solution of scene '{id}' is damaged: {msg}"),
        )
    };
    match e {
        SolveError::Store(s @ (StoreError::Corrupt { .. } | StoreError::Io { .. })) => {
            corrupt(s.to_string())
        }
        SolveError::Invalid(m) if m.contains("no complete version") => ApiError::new(
            StatusCode::CONFLICT,
            "no_version",
            format!("scene '{id}' has no complete solution yet"),
        ),
        other => corrupt(other.to_string()),
    }
}
