//! The OpenAPI 3.1 description of the service, derived from the handlers' annotations and
//! the request and answer types (utoipa), so that parameters and shapes cannot drift from
//! the code; the tests hold its paths and methods to [`super::route_table`].

use axum::Json;
use serde_json::Value;
use utoipa::OpenApi;

/// The document's source: every route's handler.
#[derive(OpenApi)]
#[openapi(
    info(
        title = "photonstore",
        description = "Stored global-illumination solutions: upload a scene, refine it with \
                       more photons, relight it, render any camera."
    ),
    paths(
        super::viewer::index,
        super::viewer::asset,
        super::viewer::bundled_list,
        super::viewer::bundled_file,
        super::healthz,
        serve,
        super::scenes::list,
        super::scenes::create,
        super::scenes::get_one,
        super::scenes::delete,
        super::image::image,
        super::export::export_glb,
        super::scenes::add_photons,
        super::scenes::relight,
        super::scenes::convergence,
    )
)]
pub struct ApiDoc;

/// The document as JSON.
pub fn document() -> Value {
    serde_json::to_value(ApiDoc::openapi()).unwrap_or(Value::Null)
}

/// `GET /openapi.json`.
#[utoipa::path(get, path = "/openapi.json", tag = "service", summary = "This document",
    responses((status = 200, description = "OpenAPI 3.1", body = Value)))]
pub async fn serve() -> Json<Value> {
    Json(document())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_operation_has_a_summary_and_a_success_answer() {
        let doc = document();
        let paths = doc["paths"].as_object().unwrap();
        assert!(paths.len() >= 12, "{}", paths.len());
        for (path, item) in paths {
            for (method, op) in item.as_object().unwrap() {
                assert!(op["summary"].is_string(), "{method} {path}");
                let codes: Vec<&String> = op["responses"].as_object().unwrap().keys().collect();
                assert!(
                    codes.iter().any(|c| c.starts_with('2')),
                    "{method} {path}: {codes:?}"
                );
            }
        }
    }
}
