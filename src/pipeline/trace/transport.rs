//! Transport: one photon from its light until absorption, escape or the bounce cap, its hits
//! on diffuse and glossy surfaces recorded (paper §2.1; PAPER-NOTES.md "Photon path").

use glam::{DVec2, DVec3};

use super::emit::Emitter;
use super::hit::{self, ChartQuantiser, HIT_BYTES};
use crate::cancel::CancelToken;
use crate::geom::lds::HaltonRun;
use crate::geom::rng::{Rng, RngStream};
use crate::material::{Bsdf, ScatterEvent};
use crate::pipeline::params::{EmissionSampling, TraceParams};
use crate::scene::Scene;
use crate::scene::accel::SceneAccel;
use crate::scene::surface::Shape;

/// Counts of what happened to the photons of a trace.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TraceStats {
    /// Photons emitted.
    pub photons: u64,
    /// Rays cast (closest-hit queries).
    pub rays: u64,
    /// Hits stored.
    pub hits: u64,
    /// Surface interactions on surfaces whose hits are not stored (mirrors, glass, black).
    pub unstored: u64,
    /// Photons that left the scene.
    pub escaped: u64,
    /// Photons absorbed.
    pub absorbed: u64,
    /// Photons stopped by the bounce cap ([`TraceParams::max_bounces`]).
    pub capped: u64,
    /// Passes through the backs of one-sided surfaces.
    pub pass_through: u64,
}

impl TraceStats {
    /// Adds `o`'s counts to these.
    #[inline]
    pub fn add(&mut self, o: &TraceStats) {
        self.photons += o.photons;
        self.rays += o.rays;
        self.hits += o.hits;
        self.unstored += o.unstored;
        self.escaped += o.escaped;
        self.absorbed += o.absorbed;
        self.capped += o.capped;
        self.pass_through += o.pass_through;
    }
}

/// What the tracer reads of one surface at a hit, gathered in one record: one lookup
/// instead of five (the scene's surface for its material, the material's BSDF side and
/// hit flag, the chart, the frame).
#[derive(Debug, Clone, PartialEq)]
pub struct TraceSurface {
    /// Index of its material's scattering model in [`TraceContext::bsdfs`].
    pub bsdf: u32,
    /// Whether hits on it are stored (its material has a diffuse or glossy part).
    pub stores_hits: bool,
    /// Whether it exists seen from the back ([`Bsdf::exists_from`]; every surface exists
    /// from the front).
    pub has_back: bool,
    /// Its tangent frame (t, b, n) where that is one frame for every point (a polygon:
    /// its chart's frame); `None` for a curved shape, whose frame is computed per hit.
    pub flat_frame: Option<[DVec3; 3]>,
    /// The chart rectangle its records are quantised against, prepared.
    pub chart: ChartQuantiser,
    /// Whether its triangles carry vertex normals for shading
    /// ([`SceneAccel::shading_normal_uv`]): hits on it take [`shaded_hit`].
    pub shading_normals: bool,
}

/// What the tracer needs of the scene, prepared once.
pub struct TraceContext<'a> {
    /// The scene.
    pub scene: &'a Scene,
    /// Its ray-casting structure.
    pub accel: &'a SceneAccel,
    /// Per material: its photon scattering model.
    pub bsdfs: Vec<Bsdf>,
    /// Per surface: what the tracer reads of it at a hit.
    pub surfaces: Vec<TraceSurface>,
    /// Per light: its emission sampler.
    pub emitters: Vec<Emitter>,
    /// Per light: the Cranley-Patterson shift of its Halton sequence, drawn once from the
    /// stream (seed, light, u64::MAX), which no photon index reaches.
    pub halton_shift: Vec<[f64; 6]>,
    /// Per light: the random stream (seed, light) its photons' generators start from
    /// (photon `k`'s is `Rng::new(seed, light, k)`).
    pub photon_streams: Vec<RngStream>,
    /// Parameters.
    pub params: TraceParams,
    /// Stops the batch: checked every [`CANCEL_CHECK_PHOTONS`] photons of a unit and before
    /// every wave is handed on (never cancelled unless [`TraceContext::with_cancel`] set it).
    pub cancel: CancelToken,
}

/// Photons a work unit traces between two looks at the cancellation token (about a
/// millisecond of one core's tracing).
pub const CANCEL_CHECK_PHOTONS: u64 = 1024;

impl<'a> TraceContext<'a> {
    /// The context with a cancellation token: a cancelled batch stops within
    /// [`CANCEL_CHECK_PHOTONS`] photons per unit in flight and returns
    /// [`Cancelled`](crate::cancel::Cancelled) from [`super::run_batch`].
    pub fn with_cancel(mut self, cancel: CancelToken) -> Self {
        self.cancel = cancel;
        self
    }

    /// The Halton sequence light `light`'s emission draws from (its shifted points, see
    /// [`TraceContext::halton_shift`]).
    pub fn halton_run(&self, light: u32) -> HaltonRun<6> {
        HaltonRun::new(self.halton_shift[light as usize])
    }

    /// Prepares materials, charts and emitters.
    pub fn new(scene: &'a Scene, accel: &'a SceneAccel, params: TraceParams) -> Self {
        let bsdfs: Vec<Bsdf> = scene.materials.iter().map(Bsdf::new).collect();
        TraceContext {
            scene,
            accel,
            surfaces: scene
                .surfaces
                .iter()
                .enumerate()
                .map(|(i, s)| {
                    let m = &scene.materials[s.material as usize];
                    let f = accel.frame(i);
                    TraceSurface {
                        bsdf: s.material,
                        stores_hits: m.has_diffuse() || m.has_glossy(),
                        has_back: bsdfs[s.material as usize].exists_from(false),
                        // A polygon's frame does not depend on the point: ask for it once.
                        flat_frame: matches!(s.shape, Shape::Polygon(_))
                            .then(|| s.shape.tangent_frame_in(f, DVec2::ZERO)),
                        chart: ChartQuantiser::new(&s.shape.chart_bounds()),
                        shading_normals: accel.surface_has_shading_normals(i),
                    }
                })
                .collect(),
            bsdfs,
            emitters: (0..scene.lights.len())
                .map(|i| Emitter::new(scene, accel, i))
                .collect(),
            halton_shift: (0..scene.lights.len() as u64)
                .map(|i| {
                    let mut s = Rng::new(params.seed, i, u64::MAX);
                    [0; 6].map(|_| s.next_f64())
                })
                .collect(),
            photon_streams: (0..scene.lights.len() as u64)
                .map(|i| RngStream::new(params.seed, i))
                .collect(),
            params,
            cancel: CancelToken::never(),
        }
    }
}

/// One encoded hit with its surface.
pub type SurfaceRecord = (u32, [u8; HIT_BYTES]);

/// Traces photon `k` of light `light`, appending its encoded hits to `out`.
pub fn trace_photon(
    ctx: &TraceContext,
    light: u32,
    k: u64,
    out: &mut Vec<SurfaceRecord>,
    stats: &mut TraceStats,
) {
    let mut run = ctx.halton_run(light);
    trace_photon_in_run(ctx, light, k, &mut run, out, stats);
}

/// [`trace_photon`] with the light's Halton run (from [`TraceContext::halton_run`]) kept
/// across the photons of a unit: the same photon, its emission numbers cheaper. Inlined
/// into [`super::trace_unit`]'s loop, with the emission, the hit resolution and the
/// scattering it calls (only the BVH query stays out of line).
#[inline(always)]
pub fn trace_photon_in_run(
    ctx: &TraceContext,
    light: u32,
    k: u64,
    halton: &mut HaltonRun<6>,
    out: &mut Vec<SurfaceRecord>,
    stats: &mut TraceStats,
) {
    // The counts of this photon in a local the compiler keeps in registers (through
    // `stats` every count was a load and a store, as `out`'s pushes may alias it).
    let mut counts = TraceStats::default();
    trace_path(ctx, light, k, halton, out, &mut counts);
    stats.add(&counts);
}

/// The body of [`trace_photon_in_run`], counting into `stats`.
#[inline(always)]
fn trace_path(
    ctx: &TraceContext,
    light: u32,
    k: u64,
    halton: &mut HaltonRun<6>,
    out: &mut Vec<SurfaceRecord>,
    stats: &mut TraceStats,
) {
    let mut rng = ctx.photon_streams[light as usize].at(k);
    stats.photons += 1;
    let emitter = &ctx.emitters[light as usize];
    let start = match ctx.params.emission {
        EmissionSampling::Random => emitter.sample(ctx.scene, &mut rng),
        EmissionSampling::Halton => emitter.sample_from(ctx.scene, &halton.point(k)),
    };
    let Some(start) = start else {
        stats.absorbed += 1;
        return;
    };
    let mut d = start.dir;
    // The ray origin in the BVH's local coordinates: the tracer never needs it in world
    // coordinates again.
    let emitted_at = ctx.accel.to_local(start.origin);
    let mut o = match start.offset_normal {
        Some(n) => ctx.accel.offset_local(emitted_at, n.as_vec3(), d),
        None => emitted_at,
    };
    let mut rho = DVec3::ONE;
    let mut bounces = 0u32;
    let mut passes = 0u32;
    // No scattering event yet: the hits of this stretch are direct light.
    let mut direct = true;
    // The triangle the ray leaves (none for the emitted ray: an emitter's sample is not
    // tied to one triangle of the scene).
    let mut leaving = u32::MAX;
    loop {
        stats.rays += 1;
        let Some(h) = ctx.accel.trace_hit_leaving(ctx.scene, o, d, leaving) else {
            stats.escaped += 1;
            return;
        };
        leaving = h.triangle;
        let surface = h.surface as usize;
        let ts = &ctx.surfaces[surface];
        // The back of a one-sided surface does not exist: continue unchanged.
        if !(h.front || ts.has_back) {
            stats.pass_through += 1;
            passes += 1;
            if passes > ctx.params.max_pass_through {
                stats.capped += 1;
                return;
            }
            o = ctx.accel.offset_local(h.local_point, h.triangle_normal, d);
            continue;
        }
        let [t, b, n] = match &ts.flat_frame {
            Some(frame) => *frame,
            None => ctx.scene.surfaces[surface]
                .shape
                .tangent_frame_in(ctx.accel.frame(surface), h.uv),
        };
        let wo = DVec3::new(-d.dot(t), -d.dot(b), -d.dot(n));
        if ts.shading_normals
            && let Some(ns) = ctx.accel.shading_normal_uv(h.triangle, h.uv)
        {
            match shaded_hit(
                ctx,
                &h,
                [t, b, n],
                ns,
                wo,
                d,
                light,
                &mut direct,
                &mut rho,
                &mut rng,
                out,
                stats,
            ) {
                Some(next) => {
                    bounces += 1;
                    if bounces >= ctx.params.max_bounces {
                        stats.capped += 1;
                        return;
                    }
                    d = next;
                    o = ctx.accel.offset_local(h.local_point, h.triangle_normal, d);
                    continue;
                }
                None => return,
            }
        }
        // Record the incident photon where the surface has a diffuse or glossy part.
        if ts.stores_hits {
            // wo is unit within rounding; the encoding does not need it unit anyway.
            let record = hit::encode_parts(h.uv, wo, light, direct, rho, &ts.chart);
            out.push((h.surface, record));
            stats.hits += 1;
        } else {
            stats.unstored += 1;
        }
        bounces += 1;
        if bounces >= ctx.params.max_bounces {
            stats.capped += 1;
            return;
        }
        let u_event = rng.next_f64();
        let u_dir = rng.next_2d_f64();
        match ctx.bsdfs[ts.bsdf as usize].sample_photon(wo, h.front, u_event, u_dir) {
            ScatterEvent::Absorbed => {
                stats.absorbed += 1;
                return;
            }
            ScatterEvent::PassThrough => {
                stats.pass_through += 1;
                o = ctx.accel.offset_local(h.local_point, h.triangle_normal, d);
            }
            ScatterEvent::Scattered {
                wi_local, weight, ..
            } => {
                direct = false;
                rho *= weight;
                // Guard: a weight can only shrink rho to zero (never NaN, bounded); a dead
                // photon carries nothing further.
                if rho.max_element() <= 0.0 || !rho.is_finite() {
                    stats.absorbed += 1;
                    return;
                }
                // Unit within rounding (a unit wi in an orthonormal frame), and the error
                // does not accumulate: each d is made from a fresh wi. Nothing downstream
                // needs it exactly unit (the BVH measures t in |d|, the encoding and the
                // scattering normalise what they read), so no square root and division
                // sit on the path to the next ray.
                d = t * wi_local.x + b * wi_local.y + n * wi_local.z;
                o = ctx.accel.offset_local(h.local_point, h.triangle_normal, d);
            }
        }
    }
}

/// Largest factor the shading-normal correction applies at one hit (each of the arrival
/// and departure factors of [`shaded_hit`]). Unclamped, the arrival factor
/// `|a.ns| / |a.ng|` grows without bound toward the face's horizon and the estimate's
/// variance diverges, though only logarithmically in the clamp. In a uniform field, a
/// clamp `M` drops about `sin^2(theta) / (2 (1 + cos theta) M)` of the irradiance about a
/// normal tilted by `theta` from the face: under 1% up to 60 degrees at `M = 32` (RPK files
/// carry normals tilted by 40-60 degrees at box corners, where a clamp of 4 lost 3-6%).
pub const SHADING_FACTOR_MAX: f64 = 32.0;

/// The largest attenuation a hit record holds ([`hit::encode_rho`]: a shared exponent of
/// at most 2^3); [`shaded_hit`] splits larger deposits into parts.
const RECORD_RHO_MAX: f64 = 8.0;

/// Most parts one deposit is split into: a deposit of up to `SHADING_FACTOR_MAX` times an
/// attenuation of 1 fits exactly.
const RECORD_PARTS_MAX: f64 = SHADING_FACTOR_MAX / RECORD_RHO_MAX;

/// A hit on a face with shading normals `ns` (Veach 1997, section 5.3, the adjoint BSDF).
/// The radiance side ([`crate::reference`], the renderer) shades with
/// `f(wi, wo) |wi.ns|` about `ns`; the photon tracer carries the adjoint: light leaving
/// along `b` after arriving from `a` carries `f(a, b) |a.ns| |b.ng| / (|a.ng| pdf(b))`,
/// so that what the photons deposit and carry on is what a radiance tracer with the same
/// shading normals computes (energy is neither made nor lost relative to it).
///
/// * Deposit: attenuation times `|a.ns| / |a.ng|`, so that the density estimate is the
///   irradiance about the shading normal, which the renderer multiplies by `rd / pi`.
/// * Lambertian lobes (the choice [`Bsdf::diffuse_event`] reads off `u_event`, as
///   [`Bsdf::sample_photon`] will make it) scatter about the face's own normal, weight times
///   `|a.ns| / |a.ng|` and nothing on departure: their radiance `rd / pi E_s` is the same in
///   every direction of the side, which a cosine lobe about `ng` carries exactly.
/// * Other lobes scatter about `ns`, weight times `|a.ns| |b.ng| / (|a.ng| |b.ns|)`; a
///   delta lobe (mirror, refraction) whose direction about `ns` would leave on the wrong
///   side of the face is taken about the face's normal instead, uncorrected (the renderer
///   and the path tracer do the same).
/// * Sides, the rule against leaks: an arrival on different sides of the face and of the
///   shading plane deposits nothing and ends the photon (its light does not reach the
///   shading hemisphere); so does a non-Lambertian departure that disagrees.
///
/// Returns the next direction (world, not unit) with `rho` updated, or `None` when the
/// photon ends (counted).
#[expect(
    clippy::too_many_arguments,
    reason = "one photon's state at a hit, passed as it is used in the hot loop rather than bundled per call"
)]
#[inline(never)]
fn shaded_hit(
    ctx: &TraceContext,
    h: &crate::scene::accel::TraceHit,
    [t, b, n]: [DVec3; 3],
    ns: DVec3,
    wo: DVec3,
    d: DVec3,
    light: u32,
    direct: &mut bool,
    rho: &mut DVec3,
    rng: &mut Rng,
    out: &mut Vec<SurfaceRecord>,
    stats: &mut TraceStats,
) -> Option<DVec3> {
    let ts = &ctx.surfaces[h.surface as usize];
    let a = -d;
    let (cos_g, cos_s) = (a.dot(n), a.dot(ns));
    // Guard: agreement of the signs also makes cos_g non-zero, so the ratio is defined
    // (NaN agrees with nothing).
    let agree = cos_g * cos_s > 0.0;
    if !agree {
        stats.absorbed += 1;
        return None;
    }
    let arrive = (cos_s / cos_g).min(SHADING_FACTOR_MAX);
    if ts.stores_hits {
        // A record holds attenuations up to RECORD_RHO_MAX: a larger deposit is written as
        // equal parts at the same point (at most RECORD_PARTS_MAX; beyond, it saturates).
        let deposit = *rho * arrive;
        let parts = (deposit.max_element() / RECORD_RHO_MAX)
            .ceil()
            .clamp(1.0, RECORD_PARTS_MAX);
        let record = hit::encode_parts(h.uv, wo, light, *direct, deposit / parts, &ts.chart);
        for _ in 0..parts as u32 {
            out.push((h.surface, record));
        }
        stats.hits += parts as u64;
    } else {
        stats.unstored += 1;
    }
    let bsdf = &ctx.bsdfs[ts.bsdf as usize];
    let u_event = rng.next_f64();
    let u_dir = rng.next_2d_f64();
    let geometric = |event: ScatterEvent| match event {
        ScatterEvent::Scattered {
            wi_local, weight, ..
        } => Some((t * wi_local.x + b * wi_local.y + n * wi_local.z, weight)),
        _ => None,
    };
    let (next, factor, weight) = if bsdf.diffuse_event(u_event) {
        let event = bsdf.sample_photon(wo, h.front, u_event, u_dir);
        let Some((next, weight)) = geometric(event) else {
            stats.absorbed += 1;
            return None;
        };
        (next, arrive, weight)
    } else {
        let f = crate::geom::frame::Frame::from_normal(ns);
        match bsdf.sample_photon(f.to_local(a), h.front, u_event, u_dir) {
            ScatterEvent::Scattered {
                wi_local,
                weight,
                kind,
            } => {
                let next = f.to_world(wi_local);
                let (bg, bs) = (next.dot(n), next.dot(ns));
                if bg * bs > 0.0 {
                    // Guard: bs != 0 by the agreement just tested.
                    let depart = (bg / bs).min(SHADING_FACTOR_MAX);
                    (next, arrive * depart, weight)
                } else if kind.is_delta() {
                    let event = bsdf.sample_photon(wo, h.front, u_event, u_dir);
                    let Some((next, weight)) = geometric(event) else {
                        stats.absorbed += 1;
                        return None;
                    };
                    (next, 1.0, weight)
                } else {
                    stats.absorbed += 1;
                    return None;
                }
            }
            ScatterEvent::PassThrough => {
                stats.pass_through += 1;
                return Some(d);
            }
            ScatterEvent::Absorbed => {
                stats.absorbed += 1;
                return None;
            }
        }
    };
    // A scattering event: later hits of this photon are indirect light.
    *direct = false;
    *rho *= weight * factor;
    // Guard: as the plain path, a dead or non-finite photon carries nothing further.
    if rho.max_element() <= 0.0 || !rho.is_finite() {
        stats.absorbed += 1;
        return None;
    }
    Some(next)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// [`RECORD_RHO_MAX`] is what the record encoding holds, and no more.
    #[test]
    fn record_rho_max_is_the_encodings_largest() {
        let round = |x: f64| hit::decode_rho(hit::encode_rho(DVec3::splat(x))).x;
        assert_eq!(round(RECORD_RHO_MAX), RECORD_RHO_MAX);
        assert_eq!(round(2.0 * RECORD_RHO_MAX), RECORD_RHO_MAX);
    }
}
