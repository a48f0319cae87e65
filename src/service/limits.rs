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
    /// Most photons one request may add.
    pub max_photons_per_request: u64,
    /// Most photons a scene may accumulate.
    pub max_photons_per_scene: u64,
    /// Most scenes stored.
    pub max_scenes: i64,
    /// Most surfaces an uploaded MGF scene may expand to (the reader's work budget).
    pub max_surfaces: usize,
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
    /// Workers running jobs (each job uses every core through rayon).
    pub workers: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_body_bytes: 16 << 20,
            max_image_pixels: 4096 * 4096,
            max_spp: 1024,
            max_photons_per_request: 100_000_000,
            max_photons_per_scene: 1_000_000_000,
            max_scenes: 1000,
            max_surfaces: 1_000_000,
            render_slots: 5,
            render_queue: 64,
            max_queued_jobs: 256,
            image_cache_bytes: 64 << 20,
            workers: 1,
        }
    }
}
