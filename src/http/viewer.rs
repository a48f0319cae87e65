//! The viewer (plain HTML/JS/CSS from `static/`, embedded in the binary so that it works
//! from any working directory) and the bundled scenes it offers.

use axum::extract::Path;
use axum::http::{StatusCode, header};
use axum::response::{Html, IntoResponse, Response};
use serde_json::json;

use super::error::{ApiError, ErrorBody};

const INDEX: &str = include_str!("../../static/index.html");
const ASSETS: &[(&str, &str, &str)] = &[
    (
        "viewer.js",
        "text/javascript; charset=utf-8",
        include_str!("../../static/viewer.js"),
    ),
    (
        "viewer.css",
        "text/css; charset=utf-8",
        include_str!("../../static/viewer.css"),
    ),
];

/// Scenes shipped with the binary: name, file name, content type, text, a camera.
pub const BUNDLED: &[(&str, &str, &str, &str, &str)] = &[
    (
        "cornell-measured",
        "cornell-measured.mgf",
        "model/vnd.mgf",
        include_str!("../../scenes/cornell-measured.mgf"),
        "eye=278,273,-800&look=278,273,0&fov=39.3077",
    ),
    (
        "furnace",
        "furnace.json",
        "application/json",
        include_str!("../../scenes/furnace.json"),
        "eye=0.5,0.5,0.1&look=0.5,0.5,1&fov=60",
    ),
    (
        "glossy-plane",
        "glossy-plane.json",
        "application/json",
        include_str!("../../scenes/glossy-plane.json"),
        "eye=0,1.2,-3&look=0,0,0&fov=45",
    ),
];

/// `GET /`.
#[utoipa::path(get, path = "/", tag = "viewer", summary = "The web viewer",
    responses((status = 200, description = "HTML", content_type = "text/html")))]
pub async fn index() -> Html<&'static str> {
    Html(INDEX)
}

/// `GET /static/{file}`.
#[utoipa::path(get, path = "/static/{file}", tag = "viewer", summary = "Viewer assets",
    params(("file" = String, Path, description = "File name")),
    responses((status = 200, description = "The file"), (status = 404, body = ErrorBody)))]
pub async fn asset(Path(file): Path<String>) -> Result<Response, ApiError> {
    ASSETS
        .iter()
        .find(|(n, _, _)| *n == file)
        .map(|(_, t, body)| ([(header::CONTENT_TYPE, *t)], *body).into_response())
        .ok_or_else(|| ApiError::not_found(format!("no static file '{file}'")))
}

/// `GET /bundled`: the bundled scenes.
#[utoipa::path(get, path = "/bundled", tag = "viewer", summary = "Scenes shipped with the service",
    responses((status = 200, description = "{scenes: [{name, file, content_type, url, camera}]}",
        body = serde_json::Value)))]
pub async fn bundled_list() -> axum::Json<serde_json::Value> {
    let list: Vec<_> = BUNDLED
        .iter()
        .map(|(name, file, ctype, _, cam)| {
            json!({ "name": name, "file": file, "content_type": ctype,
                    "url": format!("/bundled/{name}"), "camera": cam })
        })
        .collect();
    axum::Json(json!({ "scenes": list }))
}

/// `GET /bundled/{name}`: a bundled scene's file.
#[utoipa::path(get, path = "/bundled/{name}", tag = "viewer", summary = "A bundled scene file",
    params(("name" = String, Path, description = "Bundled scene name")),
    responses((status = 200, description = "MGF or JSON scene"), (status = 404, body = ErrorBody)))]
pub async fn bundled_file(Path(name): Path<String>) -> Result<Response, ApiError> {
    BUNDLED
        .iter()
        .find(|b| b.0 == name)
        .map(|(_, _, t, body, _)| {
            (StatusCode::OK, [(header::CONTENT_TYPE, *t)], *body).into_response()
        })
        .ok_or_else(|| ApiError::not_found(format!("no bundled scene '{name}'")))
}
