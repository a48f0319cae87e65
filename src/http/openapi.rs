//! The OpenAPI 3 description of the service, written by hand next to the route table; the
//! tests check that its paths and methods are exactly [`super::route_table`].

use axum::Json;
use serde_json::{Value, json};

fn err() -> Value {
    json!({ "description": "error", "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Error" } } } })
}

fn id_param() -> Value {
    json!({ "name": "id", "in": "path", "required": true, "schema": { "type": "string" } })
}

fn q(name: &str, ty: &str, desc: &str) -> Value {
    json!({ "name": name, "in": "query", "required": false, "schema": { "type": ty }, "description": desc })
}

/// The document.
pub fn document() -> Value {
    let json_ok = |d: &str| json!({ "description": d, "content": { "application/json": { "schema": { "type": "object" } } } });
    json!({
        "openapi": "3.0.3",
        "info": { "title": "photonstore", "version": env!("CARGO_PKG_VERSION"),
                  "description": "Stored global-illumination solutions: upload a scene, refine it with more photons, relight it, render any camera." },
        "paths": {
            "/": { "get": { "summary": "The web viewer", "responses": { "200": { "description": "HTML" } } } },
            "/static/{file}": { "get": { "summary": "Viewer assets",
                "parameters": [ { "name": "file", "in": "path", "required": true, "schema": { "type": "string" } } ],
                "responses": { "200": { "description": "file" }, "404": err() } } },
            "/bundled": { "get": { "summary": "Scenes shipped with the service", "responses": { "200": json_ok("list") } } },
            "/bundled/{name}": { "get": { "summary": "A bundled scene file",
                "parameters": [ { "name": "name", "in": "path", "required": true, "schema": { "type": "string" } } ],
                "responses": { "200": { "description": "MGF or JSON scene" }, "404": err() } } },
            "/healthz": { "get": { "summary": "Liveness (and the database answers): status, loaded_versions, loaded_bytes, jobs_running, renders_pending", "responses": { "200": json_ok("ok") } } },
            "/openapi.json": { "get": { "summary": "This document", "responses": { "200": json_ok("OpenAPI 3") } } },
            "/scenes": {
                "get": { "summary": "All scenes with their status", "responses": { "200": json_ok("{scenes: [...]}") } },
                "post": {
                    "summary": "Upload a scene and queue its first solve",
                    "parameters": [
                        q("photons", "integer", "photons of the first solve (default: the preset's)"),
                        q("preset", "string", "draft (2e5 photons), preview (1e6) or final (1e7)"),
                        q("name", "string", "display name"),
                        q("seed", "integer", "random seed"),
                        q("main", "string", "multipart: path of the main file"),
                        q("c1", "number", "reconstruction constant C1"),
                        q("c2", "number", "reconstruction constant C2"),
                        q("rel_threshold", "number", "meshing threshold, relative"),
                        q("max_vertices", "integer", "meshing vertex budget"),
                    ],
                    "requestBody": { "required": true, "content": {
                        "model/vnd.mgf": { "schema": { "type": "string" } },
                        "text/plain": { "schema": { "type": "string" } },
                        "application/json": { "schema": { "type": "object", "description": "photonstore-scene version 1" } },
                        "multipart/form-data": { "schema": { "type": "object", "description": "parts named by relative path; the main file in part 'main' or ?main=" } } } },
                    "responses": { "202": json_ok("{id, status_url}"), "400": err(), "413": err(), "415": err(), "422": err() }
                }
            },
            "/scenes/{id}": {
                "get": { "summary": "Status: queued|tracing|reconstructing|meshing|ready|failed, version, progress, lights, seconds, storage, left_out, content hash, parameters, error estimate",
                         "parameters": [ id_param() ], "responses": { "200": json_ok("scene"), "404": err() } },
                "delete": { "summary": "Delete the scene, its rows and files (running work is dropped)",
                            "parameters": [ id_param() ], "responses": { "204": { "description": "deleted" }, "404": err() } }
            },
            "/scenes/{id}/image": { "get": {
                "summary": "Render the latest complete version",
                "parameters": [ id_param(),
                    q("eye", "string", "x,y,z (required)"), q("look", "string", "x,y,z (required)"),
                    q("up", "string", "x,y,z (default 0,1,0)"), q("fov", "number", "vertical degrees (40)"),
                    q("width", "integer", "pixels (512)"), q("height", "integer", "pixels (512)"),
                    q("spp", "integer", "samples per pixel (4)"), q("seed", "integer", "pixel seed (1)"),
                    q("format", "string", "png (default) or exr"),
                    q("compression", "string", "EXR only: none (default, fastest), rle, zip or piz (smallest)"),
                    q("exposure", "string", "auto or a factor (PNG)"),
                    q("view", "string", "beauty (default), irradiance, hits or mesh") ],
                "responses": { "200": { "description": "image/png or image/x-exr, with an ETag; X-Photonstore-Cache is hit when a repeated request was answered from the server's image cache" },
                               "304": { "description": "not modified (If-None-Match)" },
                               "400": err(), "404": err(), "409": err(), "500": err(), "503": err(), "414": err() } } },
            "/scenes/{id}/export.glb": { "get": {
                "summary": "The latest complete version as glTF 2.0 binary, light baked per vertex (linear radiance in COLOR_0; see the README)",
                "parameters": [ id_param(),
                    q("version", "integer", "must be the latest complete version (409 otherwise)"),
                    q("exposure", "number", "display scale baked into colours and emission (1)") ],
                "responses": { "200": { "description": "model/gltf-binary" },
                               "400": err(), "404": err(), "409": err(), "500": err() } } },
            "/scenes/{id}/photons": { "post": {
                "summary": "Queue a refinement: {count, light?}",
                "parameters": [ id_param() ],
                "requestBody": { "required": true, "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Photons" } } } },
                "responses": { "202": json_ok("queued"), "400": err(), "404": err(), "413": err(), "415": err(), "422": err(), "503": err() } } },
            "/scenes/{id}/lights/{name}": { "patch": {
                "summary": "Relight without re-tracing: {scale} or {power}",
                "parameters": [ id_param(), { "name": "name", "in": "path", "required": true, "schema": { "type": "string" } } ],
                "requestBody": { "required": true, "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Light" } } } },
                "responses": { "202": json_ok("queued"), "400": err(), "404": err(), "413": err(), "415": err(), "422": err(), "503": err() } } },
            "/scenes/{id}/convergence": { "get": {
                "summary": "Per version: photons, cumulative solve seconds, error estimate",
                "parameters": [ id_param() ], "responses": { "200": json_ok("versions"), "404": err() } } }
        },
        "components": { "schemas": {
            "Error": { "type": "object", "required": ["error"], "properties": { "error": {
                "type": "object", "required": ["code", "message"],
                "properties": { "code": { "type": "string" }, "message": { "type": "string" }, "details": { "type": "object" } } } } },
            "Photons": { "type": "object", "required": ["count"], "additionalProperties": false,
                "properties": { "count": { "type": "integer", "minimum": 1 }, "light": { "type": "string" } } },
            "Light": { "type": "object", "additionalProperties": false,
                "properties": { "scale": { "type": "number", "minimum": 0 }, "power": { "type": "number", "minimum": 0 } } }
        } }
    })
}

/// `GET /openapi.json`.
pub async fn serve() -> Json<Value> {
    Json(document())
}
