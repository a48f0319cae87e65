//! What one request, one scene and the whole service may ask for. Every figure has a default
//! and a `serve` flag; beyond a limit the answer is a 4xx naming the limit, never a crash.

/// The service's limits.
#[derive(Debug, Clone)]
pub struct Limits {
    /// Largest request body, bytes (the whole upload of a scene).
    pub max_body_bytes: usize,
    /// Largest image, pixels (width x height).
    pub max_image_pixels: u64,
    /// Largest samples per pixel.
    pub max_spp: u32,
    /// Most first-pass samples one render may take (width x height x spp), so that one
    /// request's work is bounded as a whole, not only by its pixels and spp apart. The
    /// second pass resamples edge pixels only, at most as many samples again.
    pub max_render_samples: u64,
    /// Wall seconds a render may run before it is stopped (the client gets 503).
    pub render_timeout_s: f64,
    /// Most photons one request may add.
    pub max_photons_per_request: u64,
    /// Most photons a scene may accumulate.
    pub max_photons_per_scene: u64,
    /// Most scenes stored.
    pub max_scenes: i64,
    /// Most surfaces an uploaded MGF scene may expand to (the reader's work budget).
    pub max_surfaces: usize,
    /// Most bytes the expanded scene (native JSON, stored once) may take: a small MGF file
    /// with arrays (`xf -a`) can expand a thousandfold.
    pub max_scene_bytes: u64,
    /// Bytes of loaded solutions kept in memory (least recently used go first).
    pub version_cache_bytes: u64,
    /// Renders running at once. Each render uses every core, but an answer's exposure and
    /// PNG deflate run on its own thread, so a few more slots than cores keep the cores
    /// busy; five gave the most answers a second at 512x512 on 2 cores (`docs/tuning.md`).
    pub render_slots: usize,
    /// Renders waiting, in arrival order, for a slot; beyond these, 503 with Retry-After.
    pub render_queue: usize,
    /// Queued and running jobs in all; more get 503 with Retry-After.
    pub max_queued_jobs: i64,
    /// Bytes of encoded images kept for repeated requests (0: no image cache).
    pub image_cache_bytes: usize,
    /// Connections open at once; more wait in the listen backlog until one closes, so the
    /// process never runs out of file descriptors and `/healthz` is answered once the
    /// header timeout has closed idle or half-sent connections.
    pub max_connections: usize,
    /// Seconds a client may take to send a request's headers (slow or half-sent requests
    /// are closed) and idle seconds before a kept-alive connection is closed.
    pub header_timeout_s: f64,
    /// Seconds a client may take to send a request's body.
    pub body_timeout_s: f64,
    /// Longest request line (method, path and query), bytes; longer gets a JSON 414.
    pub max_uri_bytes: usize,
    /// Workers running jobs (each job uses every core through rayon). A scene's jobs run
    /// one at a time, so with two workers one scene's long job never holds back every
    /// other scene's (the fairness policy, README "Limits").
    pub workers: usize,
}

/// A limit given in seconds as a duration, clamped to [1 ms, 1e6 s] so that zero, negative,
/// NaN or huge flags never make `Duration::from_secs_f64` panic or a timeout fire at once.
pub fn seconds(s: f64) -> std::time::Duration {
    std::time::Duration::from_secs_f64(if s.is_nan() { 1e6 } else { s.clamp(0.001, 1e6) })
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_body_bytes: 16 << 20,
            max_image_pixels: 4096 * 4096,
            max_spp: 1024,
            // 16 Mi samples: a 1024x1024 image at 16 spp, or 4096x4096 at 1; a few seconds of
            // work on 2 cores for the Cornell box.
            max_render_samples: 1 << 24,
            render_timeout_s: 60.0,
            max_photons_per_request: 100_000_000,
            max_photons_per_scene: 1_000_000_000,
            max_scenes: 1000,
            max_surfaces: 1_000_000,
            max_scene_bytes: 256 << 20,
            version_cache_bytes: 1 << 30,
            render_slots: 5,
            render_queue: 64,
            max_queued_jobs: 256,
            image_cache_bytes: 64 << 20,
            workers: 2,
            max_connections: 256,
            header_timeout_s: 10.0,
            body_timeout_s: 60.0,
            max_uri_bytes: 16 << 10,
        }
    }
}
