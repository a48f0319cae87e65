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
    /// Renders running at once. Each render already uses every core (rayon over tiles), but
    /// an answer's exposure and PNG deflate run on its own thread: with too few slots at
    /// once a core idles while they run, with too many the tail grows. Measured at 512x512
    /// PNG, 1 spp, 8 clients, a new camera each request, 2 cores (tenth session of
    /// 2026-12-14, slots alternated in one sitting; p50 / p99 / images per second, and
    /// the share of CPU time idle): 2 slots 100-102 ms / 77-79 and 14% idle; 3 slots 95-97
    /// ms / 82-83, 9%; 4 slots 90-104 ms / 146-231 ms / 74-85, 7%; 5 slots 87-96 ms /
    /// 177-205 ms / 79-87, 5-6%; 6 slots 82-88 ms / 230-244 ms / 81-88, 5%; 8 slots 80 ms /
    /// 355 ms / 84-85, 5%. Five: the most answers a second and a lower median than four,
    /// for a longer tail. (The third session's figures, a slower renderer: 2 slots 134 /
    /// 215 ms / 58.6 and 433 / 583 ms / 18.1 at 256x256 and 512x512; 4 slots 110 / 204 ms
    /// / 69.1 and 421 / 689 ms / 18.3; 8 slots 105 / 582 ms / 64.3 and 385 ms / 1.55 s /
    /// 17.6 with a client timeout.) Default 5.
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
