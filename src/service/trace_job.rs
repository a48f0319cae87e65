//! Tracing a batch of photons into a scene's hit store, committed atomically.

use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use crate::cancel::CancelToken;
use crate::pipeline::params::TraceParams;
use crate::pipeline::trace::{self, Budget, TraceContext, TraceStats, hit::HIT_BYTES};
use crate::scene::accel::SceneAccel;
use crate::scene::{Scene, json};
use crate::storage::StorageError;
use crate::storage::hits::{FNV_OFFSET, HitStore, fnv1a};

/// What one trace batch did.
#[derive(Debug, Clone, Serialize)]
pub struct TraceReport {
    /// Photons added per light in this batch.
    pub added: Vec<u64>,
    /// Photons emitted per light after the batch (the committed m_i).
    pub emitted: Vec<u64>,
    /// Counts of what the photons did.
    pub stats: TraceStats,
    /// `true` when this batch raised one light alone (the paper: this biases the solution,
    /// since that light's share of the photons no longer follows its power).
    pub single_light: bool,
    /// Seconds spent tracing (excluding the BVH build).
    pub trace_s: f64,
    /// Seconds spent building the BVH.
    pub build_s: f64,
    /// Photons per second of this batch.
    pub photons_per_s: f64,
    /// Bytes per stored hit on disk.
    pub bytes_per_hit: usize,
    /// Size of the committed hit files, bytes.
    pub store_bytes: u64,
    /// Surfaces whose hit files received records in this batch (what must be
    /// re-reconstructed).
    pub surfaces_touched: Vec<u32>,
}

/// Why a trace job failed.
#[derive(Debug, thiserror::Error)]
pub enum TraceJobError {
    /// Invalid parameters or budget.
    #[error("{0}")]
    Invalid(String),
    /// The hit store failed.
    #[error(transparent)]
    Store(#[from] StorageError),
    /// Stopped by its caller (the scene was deleted); the batch was discarded.
    #[error("cancelled")]
    Cancelled,
}

impl From<crate::cancel::Cancelled> for TraceJobError {
    fn from(_: crate::cancel::Cancelled) -> Self {
        TraceJobError::Cancelled
    }
}

/// The identity of a scene's hit store: a hash of the scene (as JSON) and of the parameters
/// that change which hits a photon makes (seed, triangulation).
pub fn store_tag(scene: &Scene, params: &TraceParams) -> String {
    let mut h = fnv1a(FNV_OFFSET, json::to_string(scene).as_bytes());
    h = fnv1a(h, &params.seed.to_le_bytes());
    h = fnv1a(h, &params.segments.to_le_bytes());
    h = fnv1a(h, format!("{:?}", params.emission).as_bytes());
    format!("scene-{h:016x}")
}

/// Opens (or creates) the hit store of `scene` in `dir`.
///
/// # Errors
/// [`StorageError`] when the folder holds another scene's hits or is damaged.
pub fn open_store(
    scene: &Scene,
    params: &TraceParams,
    dir: &Path,
) -> Result<HitStore, StorageError> {
    let meta = scene
        .surfaces
        .iter()
        .map(|s| {
            let b = s.shape.chart_bounds();
            [b.min.x, b.min.y, b.max.x, b.max.y]
        })
        .collect();
    HitStore::open(
        dir,
        &store_tag(scene, params),
        meta,
        scene.lights.len(),
        HIT_BYTES,
    )
}

/// Most photons one trace batch may add: 2^32 (hours of tracing on a small machine, and
/// tens of GiB of hits). Larger requests are refused with a message; the photon counters
/// themselves are u64 (per light and in total) and are tested past u32.
pub const MAX_BATCH_PHOTONS: u64 = 1 << 32;

/// Traces `budget` more photons into the store in `dir` and commits them as one batch. An
/// error leaves the store at its previous committed state.
///
/// # Errors
/// [`TraceJobError`] for invalid parameters, an unknown light or a store failure.
pub fn trace_batch(
    scene: &Scene,
    params: &TraceParams,
    dir: &Path,
    budget: Budget,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<TraceReport, TraceJobError> {
    trace_batch_cancellable(scene, params, dir, budget, progress, &CancelToken::never())
}

/// [`trace_batch`] that stops with [`TraceJobError::Cancelled`] soon after `cancel` is
/// cancelled (within a few thousand photons per unit in flight): the batch is aborted like
/// any failed one, so the store keeps its previous committed state.
///
/// # Errors
/// As [`trace_batch`], and [`TraceJobError::Cancelled`].
pub fn trace_batch_cancellable(
    scene: &Scene,
    params: &TraceParams,
    dir: &Path,
    budget: Budget,
    progress: &mut dyn FnMut(u64, u64),
    cancel: &CancelToken,
) -> Result<TraceReport, TraceJobError> {
    check_trace(scene, params, budget)?;
    let mut store = open_store(scene, params, dir)?;
    trace_into(&mut store, scene, params, budget, progress, cancel)
}

/// Checks what a batch asks for before any file is touched: the parameters, the light
/// index, and the lights a hit record can name.
///
/// # Errors
/// [`TraceJobError::Invalid`].
fn check_trace(scene: &Scene, params: &TraceParams, budget: Budget) -> Result<(), TraceJobError> {
    params.validate().map_err(TraceJobError::Invalid)?;
    if let Budget::Light { light, .. } = budget
        && light as usize >= scene.lights.len()
    {
        return Err(TraceJobError::Invalid(format!(
            "light {light} does not exist (the scene has {})",
            scene.lights.len()
        )));
    }
    if scene.lights.len() > trace::hit::MAX_LIGHTS {
        return Err(TraceJobError::Invalid(format!(
            "the scene has {} lights; hit records hold at most {}",
            scene.lights.len(),
            trace::hit::MAX_LIGHTS
        )));
    }
    Ok(())
}

/// Whether `requested` more photons fit one batch after `emitted` in all: the one check of
/// a photon count (the service's per-request and per-scene limits come on top).
///
/// # Errors
/// A message naming the limit.
pub fn check_batch(requested: u64, emitted: u64) -> Result<(), String> {
    if requested > MAX_BATCH_PHOTONS {
        return Err(format!(
            "a batch of {requested} photons exceeds the limit of {MAX_BATCH_PHOTONS} photons per batch (hours of tracing); add them in several refinements"
        ));
    }
    if emitted.checked_add(requested).is_none() {
        return Err(format!(
            "{requested} more photons would overflow the 64-bit photon counter ({emitted} emitted)"
        ));
    }
    Ok(())
}

/// Traces `budget` more photons into the open `store` and commits them as one batch; an
/// error leaves the store at its previous committed state. The solve passes its own store,
/// so that a job opens the hit store once.
///
/// # Errors
/// As [`trace_batch_cancellable`].
pub fn trace_into(
    store: &mut HitStore,
    scene: &Scene,
    params: &TraceParams,
    budget: Budget,
    progress: &mut dyn FnMut(u64, u64),
    cancel: &CancelToken,
) -> Result<TraceReport, TraceJobError> {
    check_trace(scene, params, budget)?;
    let requested = match budget {
        Budget::All { count } | Budget::Light { count, .. } => count,
    };
    let done = store
        .emitted()
        .iter()
        .fold(0u64, |a, &b| a.saturating_add(b));
    check_batch(requested, done).map_err(TraceJobError::Invalid)?;
    let t0 = Instant::now();
    let accel = SceneAccel::build(scene, params.segments);
    let build_s = t0.elapsed().as_secs_f64();
    let ctx = TraceContext::new(scene, &accel, params.clone()).with_cancel(cancel.clone());
    let emitted_before = store.emitted().to_vec();
    let added = trace::allocate(scene, &emitted_before, budget);
    let units = trace::work_units(&emitted_before, &added, params);
    let mut touched = std::collections::BTreeSet::new();
    let t1 = Instant::now();
    let result = trace::run_batch(
        &ctx,
        &units,
        &mut |s, bytes| {
            cancel.check()?;
            touched.insert(s);
            store.append(s, bytes).map_err(TraceJobError::from)
        },
        progress,
    );
    let stats = match result {
        Ok(s) => s,
        Err(e) => {
            store.abort()?;
            return Err(e);
        }
    };
    let trace_s = t1.elapsed().as_secs_f64();
    store.commit(&added)?;
    Ok(TraceReport {
        emitted: store.emitted().to_vec(),
        photons_per_s: stats.photons as f64 / trace_s.max(1e-9),
        added,
        stats,
        single_light: matches!(budget, Budget::Light { .. }),
        trace_s,
        build_s,
        bytes_per_hit: HIT_BYTES,
        store_bytes: store.bytes(),
        surfaces_touched: touched.into_iter().collect(),
    })
}
