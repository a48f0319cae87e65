//! `GET /scenes/{id}/image`: a render of the latest complete version for any camera.

use std::collections::HashMap;
use std::hash::Hasher;

use axum::body::Bytes;
use axum::extract::{Path, RawQuery, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use glam::DVec3;

use crate::scene::Camera;
use crate::service::render::{Encoding, ExrCompression, RenderRequest, View};

use super::AppState;
use utoipa::IntoParams;

use super::error::{ApiError, ErrorBody};
use super::image_cache::{CachedImage, ImageCache, normalized_query};
use super::query::{known_names, only_known, parse_param, query_pairs, vec3};

/// The query of `GET /scenes/{id}/image`, as the OpenAPI document describes it; the parser
/// accepts exactly these names.
#[derive(IntoParams)]
#[into_params(parameter_in = Query)]
#[expect(
    dead_code,
    reason = "describes the query for the OpenAPI document; parse() reads the pairs so that \
              each bad value gets an error naming it"
)]
pub struct ImageQuery {
    /// The eye, `x,y,z` in scene units.
    #[param(example = "278,273,-800")]
    eye: String,
    /// The point looked at, `x,y,z`.
    #[param(example = "278,273,0")]
    look: String,
    /// Up, `x,y,z` (default 0,1,0).
    up: Option<String>,
    /// Vertical field of view, degrees in (0, 180) (default 40).
    fov: Option<f64>,
    /// Pixels (default 512).
    width: Option<u32>,
    /// Pixels (default 512).
    height: Option<u32>,
    /// Samples per pixel (default 4).
    spp: Option<u32>,
    /// png (default) or exr.
    format: Option<String>,
    /// EXR only: none (default, fastest), rle, zip or piz (smallest).
    compression: Option<String>,
    /// PNG only: auto (default) or a positive factor.
    exposure: Option<String>,
    /// beauty (default), irradiance, hits or mesh.
    view: Option<String>,
    /// Pixel sampling seed (default 1).
    seed: Option<u64>,
}

/// The render request and encoding of an image query (defaults as the CLI's `render`).
fn parse(q: &HashMap<String, String>) -> Result<(RenderRequest, Encoding), ApiError> {
    only_known(q, &known_names(ImageQuery::into_params(|| None)))?;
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
    let spp = parse_param(
        q,
        "spp",
        |s| s.parse::<u32>().ok().filter(|&n| n >= 1),
        "a whole number >= 1",
    )?
    .unwrap_or(4);
    let seed = parse_param(q, "seed", |s| s.parse::<u64>().ok(), "a whole number")?.unwrap_or(1);
    let encoding = encoding(q)?;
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
    Ok((
        RenderRequest {
            camera,
            spp,
            seed,
            view,
        },
        encoding,
    ))
}

/// `format`, `compression` and `exposure`.
fn encoding(q: &HashMap<String, String>) -> Result<Encoding, ApiError> {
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
    match q.get("format").map(String::as_str) {
        None | Some("png") if q.contains_key("compression") => Err(ApiError::bad_request(
            "query parameter compression applies to format=exr only",
        )),
        None | Some("png") => Ok(Encoding::Png { exposure }),
        // Uncompressed unless asked: compression costs more time than it saves bytes on a
        // loopback or LAN answer.
        Some("exr") => Ok(Encoding::Exr {
            compression: match q.get("compression").map(String::as_str) {
                None => ExrCompression::None,
                Some(c) => ExrCompression::from_name(c).ok_or_else(|| {
                    ApiError::bad_request(format!(
                        "query parameter compression='{c}': expected none, rle, zip or piz"
                    ))
                })?,
            },
        }),
        Some(f) => Err(ApiError::bad_request(format!(
            "query parameter format='{f}': expected png or exr"
        ))),
    }
}

/// A strong ETag: the scene, its version and the normalised request (FNV-1a of the query).
fn etag(id: &str, version: u64, raw: &str) -> String {
    let mut h = fnv::FnvHasher::default();
    h.write(normalized_query(raw).as_bytes());
    format!("\"{id}-v{version}-{:016x}\"", h.finish())
}

fn not_modified(headers: &HeaderMap, tag: &str) -> bool {
    headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|t| t.trim() == tag || t.trim() == "*"))
}

/// `GET /scenes/{id}/image`.
#[utoipa::path(get, path = "/scenes/{id}/image", tag = "scenes",
    summary = "Render the latest complete version for any camera",
    params(("id" = String, Path, description = "The scene's id"), ImageQuery),
    responses(
        (status = 200, description = "The image, with an ETag; X-Photonstore-Cache is hit when \
            a repeated request was answered from the server's image cache",
            content((Vec<u8> = "image/png"), (Vec<u8> = "image/x-exr"))),
        (status = 304, description = "Not modified (If-None-Match)"),
        (status = 400, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 409, body = ErrorBody), (status = 414, body = ErrorBody),
        (status = 500, body = ErrorBody), (status = 503, body = ErrorBody)))]
pub async fn image(
    State(st): State<AppState>,
    Path(id): Path<String>,
    RawQuery(raw): RawQuery,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let raw = raw.unwrap_or_default();
    let q = query_pairs(Some(&raw))?;
    let (req, encoding) = parse(&q)?;
    st.svc.check_image(&req)?;
    let version = st.svc.current_version(&id).await?;
    let tag = etag(&id, version, &raw);
    if not_modified(&headers, &tag) {
        return Ok((StatusCode::NOT_MODIFIED, [(header::ETAG, tag)]).into_response());
    }
    if let Some(hit) = st.images.get(&ImageCache::key(&id, version, &raw)) {
        return Ok(image_response(hit, &tag, "hit"));
    }
    let rendered = st.svc.render_image(&id, req, encoding).await?;
    let version = rendered.version;
    let image = CachedImage {
        body: Bytes::from(rendered.bytes),
        content_type: rendered.content_type,
    };
    st.images
        .put(ImageCache::key(&id, version, &raw), image.clone());
    Ok(image_response(image, &etag(&id, version, &raw), "miss"))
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
