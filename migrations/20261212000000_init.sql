-- The service's index of scenes, their published versions and their queued work.
-- Blobs (hit files, function files, manifests) live in files under the data folder; a row
-- refers to them only after they are complete on disk.

-- One row per uploaded scene. `dir` is the scene's folder under the data folder.
CREATE TABLE scenes (
    id              TEXT PRIMARY KEY,
    name            TEXT NOT NULL,
    created_at      REAL NOT NULL,
    content_hash    TEXT NOT NULL,
    params          TEXT NOT NULL,           -- SolveParams as JSON
    lights          TEXT NOT NULL,           -- [{"name", "power": [r,g,b]}] of the scene as uploaded
    light_scale     TEXT NOT NULL,           -- [f64] per light, the latest requested
    status          TEXT NOT NULL,           -- queued|tracing|reconstructing|meshing|ready|failed
    reason          TEXT,                    -- why it failed
    version         INTEGER NOT NULL DEFAULT 0,
    photons_requested INTEGER NOT NULL DEFAULT 0,
    warnings        TEXT NOT NULL DEFAULT '[]'
);

-- One row per published solution version (the solution's manifest is the source of truth;
-- this row is written after the manifest is in place).
CREATE TABLE versions (
    scene_id        TEXT NOT NULL REFERENCES scenes(id) ON DELETE CASCADE,
    version         INTEGER NOT NULL,
    created_at      REAL NOT NULL,
    photons         INTEGER NOT NULL,
    emitted         TEXT NOT NULL,           -- [u64] per light
    trace_s         REAL NOT NULL,
    reconstruct_s   REAL NOT NULL,
    mesh_s          REAL NOT NULL,
    cumulative_s    REAL NOT NULL,           -- solve seconds of all versions up to this one
    error_estimate  REAL,                    -- filled in when the error estimate exists
    solution_bytes  INTEGER NOT NULL,
    hit_bytes       INTEGER NOT NULL,
    stats           TEXT NOT NULL,           -- SolveStats as JSON
    PRIMARY KEY (scene_id, version)
);

-- Queued and finished work, run in id order per scene.
CREATE TABLE jobs (
    id              INTEGER PRIMARY KEY AUTOINCREMENT,
    scene_id        TEXT NOT NULL REFERENCES scenes(id) ON DELETE CASCADE,
    kind            TEXT NOT NULL,           -- solve|refine|relight
    payload         TEXT NOT NULL,           -- JSON, per kind
    state           TEXT NOT NULL,           -- queued|running|done|failed
    created_at      REAL NOT NULL,
    started_at      REAL,
    finished_at     REAL,
    error           TEXT
);
CREATE INDEX jobs_by_state ON jobs(state, id);
