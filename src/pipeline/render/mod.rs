//! Rendering (paper §2.4, §3.4): rays from the eye; the first hit's outgoing radiance comes
//! from the stored solution: emitters show their radiance, diffuse parts show
//! `rho_d / pi * E` (E interpolated in the mesh), mirrors and glass shoot recursive rays
//! (Fresnel-weighted for dielectrics) up to a depth limit. Image stripes render in parallel
//! (rayon); every pixel's samples draw from `Rng::new(seed, pixel, 0)`, so the image does not
//! depend on the thread count.

pub mod camera;
pub mod eye_bins;
pub mod glossy;
pub mod image;

use glam::{DVec2, DVec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::geom::rng::Rng;
use crate::material::Bsdf;
use crate::material::dielectric::{fresnel_dielectric, refract};
use crate::scene::Scene;
use crate::scene::accel::{SceneAccel, SurfaceHit};
use eye_bins::{EyeBins, EyeHit};

pub use camera::PinholeCamera;
pub use image::Image;

/// The stored irradiance the renderer reads: E (W/m^2 per channel) arriving at chart point
/// `uv` of `surface` on side `front`, and the same quantity for every surface a ray can hit.
pub trait IrradianceField: Sync {
    /// Irradiance on side `front` of `surface` at chart point `uv` (world point `p`).
    fn irradiance(&self, surface: u32, front: bool, uv: DVec2, p: DVec3) -> DVec3;

    /// [`IrradianceField::irradiance`] for one of a coherent sequence of lookups (the
    /// pixels of a stripe): `hint` is the field's own state from the previous lookup of the
    /// same thread (where it found the last point), which it may use to find this one
    /// faster. The same value up to rounding; the default ignores the hint.
    fn irradiance_near(
        &self,
        surface: u32,
        front: bool,
        uv: DVec2,
        p: DVec3,
        _hint: &mut LookupHint,
    ) -> DVec3 {
        self.irradiance(surface, front, uv, p)
    }

    /// The stored directional irradiance D (formula 3) of side `front` of `surface`, if the
    /// solution holds one; `None` (the default) makes the renderer trace the glossy lobe.
    fn directional(&self, _surface: u32, _front: bool) -> Option<glossy::DirectionalRef<'_>> {
        None
    }
}

/// What an [`IrradianceField`] keeps between the lookups of one thread
/// ([`IrradianceField::irradiance_near`]): which of its parts the last point fell in
/// (`key`) and where in it (`item`). Starts empty ([`LookupHint::default`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LookupHint {
    /// The field's name for the part last looked up (`u64::MAX`: none).
    pub key: u64,
    /// The field's position within that part (`u32::MAX`: none).
    pub item: u32,
}

impl Default for LookupHint {
    fn default() -> Self {
        LookupHint {
            key: u64::MAX,
            item: u32::MAX,
        }
    }
}

/// Rendering parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderParams {
    /// Samples per pixel (stratified jittered on a sqrt(spp) x sqrt(spp) grid when spp is a
    /// square, jittered otherwise), box filter.
    pub spp: u32,
    /// Seed of the pixel jitter and of glossy sampling.
    pub seed: u64,
    /// Largest number of specular bounces (mirror, glass) along a path. Default 12: a glass
    /// slab's internal reflections fall below 1e-7 after a few.
    pub max_depth: u32,
    /// Rows per parallel stripe.
    pub stripe_rows: u32,
    /// Sample multiplier for pixels at the edge of something bright (1 turns all adaptive
    /// sampling off). Default 16.
    pub adaptive_factor: u32,
    /// Fewest samples of a pixel at the edge of something bright. Default 256: at 1 sample
    /// per pixel, 16 left the Cornell image at relative RMSE 0.067, 256 at 0.056.
    pub adaptive_min_samples: u32,
    /// Contrast (largest / smallest sample over a pixel and its neighbours) that marks the
    /// edge of something bright. Default 8.
    pub adaptive_contrast: f64,
    /// Radiance the largest sample must exceed to mark the edge of something bright,
    /// W/sr/m^2. Default 1 (only emitters and their reflections are that bright in MGF
    /// scenes).
    pub adaptive_min_radiance: f64,
    /// Samples of a pixel on any other edge (contrast `adaptive_edge_contrast`, brighter
    /// than `adaptive_edge_floor` times the image's mean); only where more than `spp`.
    /// Default 16 (0 turns it off).
    pub adaptive_edge_samples: u32,
    /// Contrast that marks an edge. Default 2.
    pub adaptive_edge_contrast: f64,
    /// Fraction of the image's mean (largest channel) the brighter side of an edge must
    /// exceed. Default 0.2.
    pub adaptive_edge_floor: f64,
    /// Lobe samples traced at the first hit of a glossy side without directional
    /// irradiance (one at deeper hits). Default 8.
    pub glossy_trace_samples: u32,
    /// Fewest hemisphere samples inside a glossy lobe when shading from D: the grid is
    /// densified by interpolation below it (PAPER-NOTES.md item 8). Default 100.
    pub min_lobe_samples: u32,
    /// Find the first surface of camera rays with screen-space bins ([`eye_bins`]) rather
    /// than the BVH, where the first pass takes at least two samples per triangle (below
    /// that, building them costs more than they save). Default true; the same surfaces up
    /// to rounding at edges.
    pub eye_bins: bool,
}

impl Default for RenderParams {
    fn default() -> Self {
        RenderParams {
            spp: 4,
            seed: 1,
            max_depth: 12,
            stripe_rows: 8,
            adaptive_factor: 16,
            adaptive_min_samples: 256,
            adaptive_contrast: 8.0,
            adaptive_min_radiance: 1.0,
            adaptive_edge_samples: 16,
            adaptive_edge_contrast: 2.0,
            adaptive_edge_floor: 0.2,
            glossy_trace_samples: 8,
            min_lobe_samples: 100,
            eye_bins: true,
        }
    }
}

/// What the renderer needs of the scene, prepared once.
pub struct RenderContext<'a, F: IrradianceField> {
    /// The scene.
    pub scene: &'a Scene,
    /// Its ray-casting structure.
    pub accel: &'a SceneAccel,
    /// The stored solution.
    pub field: &'a F,
    /// Per material: its scattering model (for glossy sampling and the one-sided test).
    pub bsdfs: Vec<Bsdf>,
    /// Per material: whether it shows other surfaces sharply (an ideal mirror, or specular
    /// transmission), so that an edge may run across it.
    pub specular: Vec<bool>,
    /// Parameters.
    pub params: RenderParams,
}

impl<'a, F: IrradianceField> RenderContext<'a, F> {
    /// Prepares a render of `scene` from `field`.
    pub fn new(
        scene: &'a Scene,
        accel: &'a SceneAccel,
        field: &'a F,
        params: RenderParams,
    ) -> Self {
        RenderContext {
            scene,
            accel,
            field,
            bsdfs: scene.materials.iter().map(Bsdf::new).collect(),
            specular: scene
                .materials
                .iter()
                .map(|m| {
                    m.ts.max_element() > 0.0
                        || (m.rs.max_element() > 0.0
                            && crate::material::Ward::of_material(m).is_none())
                })
                .collect(),
            params,
        }
    }

    /// Renders the image seen by `camera`, in two passes. The first estimates every pixel
    /// from `spp` samples and keeps its largest and smallest sample. The second resamples
    /// every pixel near an edge, the more where the edge is that of something bright (see
    /// [`resampling`]).
    pub fn render(&self, camera: &PinholeCamera) -> Image {
        let w = camera.width() as usize;
        let p = &self.params;
        let spp = p.spp.max(1) as usize;
        let stripe = p.stripe_rows.max(1) as usize * w;
        // The bins cost about 180 ns a triangle to build (15 ms for the LBL office's 83,500)
        // and save some 50-100 ns a camera sample: worth it while the first pass alone has
        // at least two samples per triangle.
        let samples = w * camera.height() as usize * spp;
        let bins = if p.eye_bins && self.accel.triangle_count() <= samples / 2 {
            EyeBins::new(
                self.accel,
                camera.ray_plane(),
                camera.width(),
                camera.height(),
            )
        } else {
            None
        };
        let bins = bins.as_ref();
        let n = w * camera.height() as usize;
        let mut first = vec![PixelEstimate::default(); n];
        // Beside each estimate, what its pixel saw, packed ([`Seen::packed`]), for the quick test of the second pass: most pixels see one surface, as
        // do their eight neighbours, and then [`resampling`] has nothing to do. And per
        // stripe the sum of the pixels' largest channels, for the image's mean (the edge
        // test's floor; f64, summed stripe by stripe in order, so the same for any thread
        // count). Both were serial passes over the estimates after this one (5% of a
        // one-thread render, and more of a two-thread one).
        let mut seen = vec![0u32; n];
        let sums: Vec<f64> = first
            .par_chunks_mut(stripe.max(1))
            .zip(seen.par_chunks_mut(stripe.max(1)))
            .enumerate()
            .map(|(s, (rows, seen_rows))| {
                let mut scratch = StripeScratch::default();
                let mut sum = 0.0f64;
                for (k, (px, packed)) in rows.iter_mut().zip(seen_rows.iter_mut()).enumerate() {
                    let index = s * stripe + k;
                    let mut rng = Rng::new(p.seed, index as u64, 0);
                    *px = self.estimate(
                        camera,
                        bins,
                        index % w,
                        index / w,
                        spp,
                        &mut rng,
                        &mut scratch,
                    );
                    sum += px.mean.max_element();
                    *packed = px.seen.packed();
                }
                sum
            })
            .collect();
        let mean = sums.iter().sum::<f64>() / n.max(1) as f64;
        let h = camera.height() as usize;
        let mut img = Image::new(camera.width(), camera.height());
        img.pixels
            .par_chunks_mut(stripe.max(1))
            .enumerate()
            .for_each(|(s, rows)| {
                let mut scratch = StripeScratch::default();
                for (k, px) in rows.iter_mut().enumerate() {
                    let index = s * stripe + k;
                    let (x, y) = (index % w, index / w);
                    let mut l = first[index].mean;
                    if !one_surface_around(&seen, w, h, x, y)
                        && let Some(edge) = resampling(&first, w, x, y, p, mean)
                    {
                        let mut rng = Rng::new(p.seed, index as u64, 1);
                        if self.edge_inside(
                            camera,
                            bins,
                            x,
                            y,
                            &first[index],
                            edge.contrast,
                            &mut rng,
                            &mut scratch.hint,
                        ) {
                            l = self
                                .estimate(camera, bins, x, y, edge.samples, &mut rng, &mut scratch)
                                .mean;
                        }
                    }
                    // No NaN or Inf may reach a pixel: a non-finite sample means a defect
                    // upstream; black is the safe value and keeps the image usable.
                    let l = if l.is_finite() {
                        l.max(DVec3::ZERO)
                    } else {
                        DVec3::ZERO
                    };
                    *px = l.to_array().map(|c| c as f32);
                }
            });
        img
    }

    /// The box-filtered radiance of pixel (x, y) from `count` samples placed by
    /// multi-jittered sampling (Chiu, Shirley & Wang, "Multi-Jittered Sampling", Graphics
    /// Gems IV, 1994): stratified on an m x n grid and, at the same time, each sample alone
    /// in its row and column of the fine m*n x m*n grid, so that edges in any direction (the
    /// light's, in the Cornell box) are estimated with resolution 1/count along both axes.
    #[allow(clippy::too_many_arguments)]
    fn estimate(
        &self,
        camera: &PinholeCamera,
        bins: Option<&EyeBins>,
        x: usize,
        y: usize,
        count: usize,
        rng: &mut Rng,
        scratch: &mut StripeScratch,
    ) -> PixelEstimate {
        // Lobe samples per camera sample of a traced glossy side: glossy_trace_samples at
        // `spp` camera samples, fewer (at least one) at more, so that a resampled pixel keeps
        // about the same number of lobe rays per camera sample as the whole pixel had: a
        // pixel resampled at 256 samples with 8 lobe rays each made the LBL office's
        // second pass four times as costly as the first.
        let p = &self.params;
        let lobe = (p.glossy_trace_samples as usize * p.spp.max(1) as usize / count.max(1))
            .clamp(1, p.glossy_trace_samples.max(1) as usize) as u32;
        let mut sum = DVec3::ZERO;
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        let mut seen = Seen::Nothing;
        // The positions go into the stripe's buffer rather than a new Vec (an allocation)
        // per pixel.
        let StripeScratch { offsets, hint } = scratch;
        multi_jitter_into(count, rng, offsets);
        for &offset in offsets.iter() {
            let pos = DVec2::new(x as f64, y as f64) + offset;
            let (o, d) = camera.ray(pos);
            let (l, first) = match self.camera_visible(bins, pos, o, d) {
                Some(h) => {
                    let m = self.scene.surfaces[h.surface as usize].material as usize;
                    let seen = if self.specular[m] {
                        Seen::Mixed
                    } else {
                        Seen::Surface(h.surface)
                    };
                    (self.shade(&h, d, 0, lobe, rng, hint), seen)
                }
                None => (DVec3::ZERO, Seen::Surface(u32::MAX)),
            };
            seen = seen.and(first);
            let v = l.max_element();
            lo = lo.min(v);
            hi = hi.max(v);
            sum += l;
        }
        PixelEstimate {
            mean: sum / count.max(1) as f64,
            lo: lo as f32,
            hi: hi as f32,
            seen,
        }
    }

    /// Whether an edge (`contrast` between the largest and smallest sample) may cross pixel
    /// (x, y): its first-pass samples `first` and its four corners, probed now, disagree.
    /// Three in four of the pixels [`resampling`] marks are only next to an edge; four rays
    /// spare them the resampling. A straight edge that crosses the pixel puts at least one
    /// corner on its other side, so only an edge that enters and leaves through the same
    /// side of the pixel (a polygon's corner poking in) is missed when the first-pass
    /// samples missed it too.
    #[allow(clippy::too_many_arguments)]
    fn edge_inside(
        &self,
        camera: &PinholeCamera,
        bins: Option<&EyeBins>,
        x: usize,
        y: usize,
        first: &PixelEstimate,
        contrast: f64,
        rng: &mut Rng,
        hint: &mut LookupHint,
    ) -> bool {
        let (mut lo, mut hi) = (f64::from(first.lo), f64::from(first.hi));
        for (cx, cy) in [
            (0.001, 0.001),
            (0.999, 0.001),
            (0.001, 0.999),
            (0.999, 0.999),
        ] {
            let pos = DVec2::new(x as f64 + cx, y as f64 + cy);
            let (o, d) = camera.ray(pos);
            // One lobe sample: the corner only has to tell the sides of an edge apart.
            let v = match self.camera_visible(bins, pos, o, d) {
                Some(h) => self.shade(&h, d, 0, 1, rng, hint).max_element(),
                None => 0.0,
            };
            lo = lo.min(v);
            hi = hi.max(v);
        }
        // False for NaN: a NaN corner resamples nothing.
        hi > contrast * lo
    }

    /// Radiance arriving at `o` from direction `-d` (the ray `o + t d`).
    pub fn radiance(&self, o: DVec3, d: DVec3, depth: u32, rng: &mut Rng) -> DVec3 {
        self.radiance_from(o, d, u32::MAX, depth, rng)
    }

    /// Radiance arriving at hit `h` from direction `-d`: the ray leaves `h` (offset off its
    /// triangle, which is not tested again; see [`SceneAccel::closest_hit_leaving`]).
    pub fn radiance_leaving(&self, h: &SurfaceHit, d: DVec3, depth: u32, rng: &mut Rng) -> DVec3 {
        self.radiance_from(self.accel.offset_from(h, d), d, h.triangle, depth, rng)
    }

    fn radiance_from(&self, o: DVec3, d: DVec3, from: u32, depth: u32, rng: &mut Rng) -> DVec3 {
        match self.first_visible(o, d, from) {
            Some(h) => self.shade(
                &h,
                d,
                depth,
                self.params.glossy_trace_samples,
                rng,
                &mut LookupHint::default(),
            ),
            None => DVec3::ZERO,
        }
    }

    /// The first surface the camera ray `(o, d)` through pixel position `pos` sees: from
    /// the bins where they answer and the surface exists on the side seen (else the BVH,
    /// which skips one-sided backs).
    fn camera_visible(
        &self,
        bins: Option<&EyeBins>,
        pos: DVec2,
        o: DVec3,
        d: DVec3,
    ) -> Option<SurfaceHit> {
        match bins.map(|b| b.query(pos)) {
            Some(EyeHit::Miss) => return None,
            Some(EyeHit::Hit { triangle, bary, t }) => {
                if let Some(h) = self
                    .accel
                    .hit_on_triangle(self.scene, d, triangle, bary, t as f32)
                {
                    let m = self.scene.surfaces[h.surface as usize].material as usize;
                    if self.bsdfs[m].exists_from(h.front) {
                        return Some(h);
                    }
                }
            }
            Some(EyeHit::Ask) | None => {}
        }
        self.first_visible(o, d, u32::MAX)
    }

    /// The first surface the ray `o + t d` sees, leaving triangle `from` (`u32::MAX`: none):
    /// the closest hit, one-sided backs skipped (bounded, against loops in coincident
    /// geometry).
    fn first_visible(&self, o: DVec3, d: DVec3, from: u32) -> Option<SurfaceHit> {
        let (mut o, mut from) = (o, from);
        for _ in 0..64 {
            let h = self.accel.closest_hit_leaving(self.scene, o, d, from)?;
            let m = self.scene.surfaces[h.surface as usize].material as usize;
            if self.bsdfs[m].exists_from(h.front) {
                return Some(h);
            }
            o = self.accel.offset_from(&h, d);
            from = h.triangle;
        }
        None
    }

    /// Outgoing radiance toward `-d` at hit `h`; a glossy side without directional
    /// irradiance traces `lobe` samples of its lobe at depth 0 (one deeper).
    ///
    /// `hint` carries the irradiance lookups' state between coherent calls (the pixels of a
    /// stripe; see [`IrradianceField::irradiance_near`]).
    fn shade(
        &self,
        h: &SurfaceHit,
        d: DVec3,
        depth: u32,
        lobe: u32,
        rng: &mut Rng,
        hint: &mut LookupHint,
    ) -> DVec3 {
        let s = h.surface as usize;
        let m = &self.scene.materials[self.scene.surfaces[s].material as usize];
        let mut l = DVec3::ZERO;
        // Emission: Lambertian, from the front (both faces for a two-sided emitter).
        if m.is_emitter() && (h.front || m.two_sided) {
            l += m.emission;
        }
        // Diffuse reflection and transmission from the stored irradiance.
        if m.rd.max_element() > 0.0 {
            l += m.rd / std::f64::consts::PI
                * self
                    .field
                    .irradiance_near(h.surface, h.front, h.uv, h.point, hint);
        }
        if m.td.max_element() > 0.0 {
            l += m.td / std::f64::consts::PI
                * self
                    .field
                    .irradiance_near(h.surface, !h.front, h.uv, h.point, hint);
        }
        if depth >= self.params.max_depth {
            return l;
        }
        let n = if h.front { h.normal } else { -h.normal };
        let wo = -d;
        // Specular reflection: an ideal mirror; the glossy lobe from the stored directional
        // irradiance (formula 5), or traced into the stored solution where there is none.
        if m.rs.max_element() > 0.0 {
            // The lobe, anisotropic where the JSON asks (axes along the chart's tangents).
            let ward = crate::material::Ward::of_material(m);
            if ward.is_none() {
                let r = (2.0 * wo.dot(n) * n - wo).normalize();
                l += m.rs * self.radiance_leaving(h, r, depth + 1, rng);
            } else if let (Some(dref), Some(ward)) =
                (self.field.directional(h.surface, h.front), ward)
            {
                let [t, b, nf] = self.scene.surfaces[s]
                    .shape
                    .tangent_frame_in(self.accel.frame(s), h.uv);
                let wo_l = DVec3::new(wo.dot(t), wo.dot(b), wo.dot(nf).abs());
                let e = self
                    .field
                    .irradiance_near(h.surface, h.front, h.uv, h.point, hint);
                l += glossy::from_directional(
                    &dref,
                    h.uv,
                    wo_l,
                    e,
                    &ward,
                    m.rs,
                    self.params.min_lobe_samples,
                );
            } else {
                l += glossy::traced(self, h, m, wo, depth, lobe, rng);
            }
        }
        // Specular transmission.
        if m.ts.max_element() > 0.0 {
            let bsdf = &self.bsdfs[self.scene.surfaces[s].material as usize];
            if bsdf.is_solid_dielectric() {
                // Fresnel split: both branches traced (deterministic), eta by side.
                let eta = if h.front { m.ior } else { 1.0 / m.ior };
                let cos_i = wo.dot(n).clamp(0.0, 1.0);
                let f = fresnel_dielectric(cos_i, eta);
                let r = (2.0 * wo.dot(n) * n - wo).normalize();
                l += m.ts * f * self.radiance_leaving(h, r, depth + 1, rng);
                let frame = crate::geom::frame::Frame::from_normal(n);
                if let Some(t_local) = refract(frame.to_local(wo), eta) {
                    let t = frame.to_world(t_local).normalize();
                    l += m.ts * (1.0 - f) * self.radiance_leaving(h, t, depth + 1, rng);
                }
            } else {
                // Thin pane: straight through.
                l += m.ts * self.radiance_leaving(h, d, depth + 1, rng);
            }
        }
        l
    }
}

/// What one stripe's pixels share: the sample positions' buffer (not a new Vec per
/// pixel) and the irradiance lookups' hint (neighbouring pixels mostly fall in one mesh
/// triangle).
#[derive(Default)]
struct StripeScratch {
    offsets: Vec<DVec2>,
    hint: LookupHint,
}

/// A pixel's first-pass estimate: the mean of its samples, and the smallest and largest
/// sample (largest channel) for the resampling test.
#[derive(Clone, Copy, Debug)]
struct PixelEstimate {
    mean: DVec3,
    lo: f32,
    hi: f32,
    /// What the pixel's samples saw first.
    seen: Seen,
}

impl Default for PixelEstimate {
    fn default() -> Self {
        PixelEstimate {
            mean: DVec3::ZERO,
            lo: f32::INFINITY,
            hi: 0.0,
            seen: Seen::Nothing,
        }
    }
}

/// What a pixel's samples saw first, for the edge test: an edge can only cross a pixel
/// where the first surface changes, or where a mirror or glass shows other surfaces.
/// Noise within one surface (a glossy lobe traced at a few samples) is no edge, and more
/// samples there would cost much and change little.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Seen {
    /// No sample yet.
    Nothing,
    /// Every sample saw this surface first (`u32::MAX`: the background).
    Surface(u32),
    /// Samples saw different surfaces, or a mirror or glass (which may show several).
    Mixed,
}

impl Seen {
    /// [`Seen::packed`] of [`Seen::Nothing`] and [`Seen::Mixed`].
    const PACKED_MIXED: u32 = u32::MAX - 1;

    /// The surface seen (`u32::MAX`: the background), or [`Seen::PACKED_MIXED`] for
    /// nothing or mixed, in four bytes for [`one_surface_around`]. A surface numbered
    /// `u32::MAX - 1` (none is) would read as mixed: resampled by the full test, never
    /// skipped.
    fn packed(self) -> u32 {
        match self {
            Seen::Surface(s) => s,
            Seen::Nothing | Seen::Mixed => Seen::PACKED_MIXED,
        }
    }

    /// What two sets of samples saw together.
    fn and(self, other: Seen) -> Seen {
        match (self, other) {
            (Seen::Nothing, o) | (o, Seen::Nothing) => o,
            (Seen::Surface(a), Seen::Surface(b)) if a == b => Seen::Surface(a),
            _ => Seen::Mixed,
        }
    }
}

/// An edge near a pixel: how many samples the pixel takes if the edge crosses it, and the
/// contrast that marks it.
#[derive(Clone, Copy, Debug, PartialEq)]
struct NearEdge {
    samples: usize,
    contrast: f64,
}

/// Whether pixel (x, y) lies near an edge after the first pass, and which: over the pixel
/// and its eight neighbours the largest sample exceeds the smallest by a contrast that
/// marks an edge. Looking at the neighbours, and not only at the pixel's own samples,
/// catches the pixels whose samples all fell on one side of the edge (at 1 sample per
/// pixel, every pixel): the neighbour across the edge disagrees.
///
/// - The edge of something bright (the largest sample above `adaptive_min_radiance` and
///   `adaptive_contrast` times the smallest): max(`spp * adaptive_factor`,
///   `adaptive_min_samples`) samples. The Cornell light is 100 times brighter than the
///   walls; a pixel its edge crosses keeps +-1/n of that contrast as noise from n samples.
///   Without this, the Cornell image at 1 sample per pixel had relative RMSE 1.1.
/// - Any other edge (contrast `adaptive_edge_contrast`, brighter side above
///   `adaptive_edge_floor` times the image's mean `mean`): `adaptive_edge_samples`, where
///   that is more than `spp`. This takes the aliasing of geometric edges out: the Cornell
///   box at 1 sample per pixel went from 0.056 to 0.032.
///
/// Both need the pixel and its neighbours to have seen more than one surface first, or a
/// mirror or glass ([`Seen`]): within one surface the irradiance is interpolated in a
/// mesh and smooth at the scale of a pixel, and contrast there is noise (a glossy lobe
/// traced at a few samples), which made the LBL office's 1 spp render 6 times slower.
///
/// Comparisons are written so that a NaN sample never triggers anything (they are false
/// for NaN); a zero smallest sample is handled by the multiplications (no division).
fn resampling(
    first: &[PixelEstimate],
    w: usize,
    x: usize,
    y: usize,
    p: &RenderParams,
    mean: f64,
) -> Option<NearEdge> {
    let spp = p.spp.max(1) as usize;
    if p.adaptive_factor <= 1 {
        return None;
    }
    let h = first.len() / w.max(1);
    let (mut lo, mut hi) = (f32::INFINITY, 0.0f32);
    let mut seen = Seen::Nothing;
    for yy in y.saturating_sub(1)..(y + 2).min(h) {
        for xx in x.saturating_sub(1)..(x + 2).min(w) {
            let e = &first[yy * w + xx];
            lo = lo.min(e.lo);
            hi = hi.max(e.hi);
            seen = seen.and(e.seen);
        }
    }
    // One surface seen everywhere, and no mirror or glass: no edge can cross the pixel.
    if matches!(seen, Seen::Surface(_)) {
        return None;
    }
    let (lo, hi) = (f64::from(lo), f64::from(hi));
    if hi > p.adaptive_min_radiance && hi > p.adaptive_contrast * lo {
        Some(NearEdge {
            samples: (spp * p.adaptive_factor as usize).max(p.adaptive_min_samples as usize),
            contrast: p.adaptive_contrast,
        })
    } else if hi > p.adaptive_edge_floor * mean
        && hi > p.adaptive_edge_contrast * lo
        && p.adaptive_edge_samples as usize > spp
    {
        Some(NearEdge {
            samples: p.adaptive_edge_samples as usize,
            contrast: p.adaptive_edge_contrast,
        })
    } else {
        None
    }
}

/// Whether pixel (x, y) and its neighbours (`w` x `h` image) all saw one surface first
/// (`seen`: [`Seen::packed`] of each pixel): then [`resampling`] finds no edge there.
#[inline]
fn one_surface_around(seen: &[u32], w: usize, h: usize, x: usize, y: usize) -> bool {
    let s = seen[y * w + x];
    if s == Seen::PACKED_MIXED {
        return false;
    }
    let (x0, x1) = (x.saturating_sub(1), (x + 2).min(w));
    (y.saturating_sub(1)..(y + 2).min(h))
        .all(|yy| seen[yy * w + x0..yy * w + x1].iter().all(|&t| t == s))
}

/// `count` multi-jittered sample positions in the unit square. With m = floor(sqrt(count))
/// and n = ceil(count / m), the canonical arrangement puts sample (i, j) of the m x n grid
/// at sub-cell (j, i) of its cell; random swaps of the fine columns within each coarse
/// column and of the fine rows within each coarse row keep both stratifications. When
/// `count` < m*n, a random m*n - `count` of them are dropped (then both stratifications
/// hold up to the dropped samples' cells).
pub fn multi_jitter(count: usize, rng: &mut Rng) -> Vec<DVec2> {
    let mut p = Vec::new();
    multi_jitter_into(count, rng, &mut p);
    p
}

/// [`multi_jitter`] into `p` (cleared first), for callers that reuse one buffer.
pub fn multi_jitter_into(count: usize, rng: &mut Rng, p: &mut Vec<DVec2>) {
    let count = count.max(1);
    p.clear();
    if count == 1 {
        // The general arrangement below for one sample (m = n = 1): exactly these two
        // draws, without its shuffles (5.9% of a 1 spp render).
        p.push(DVec2::new(rng.next_f64(), rng.next_f64()));
        return;
    }
    let m = ((count as f64).sqrt().floor() as usize).max(1);
    let n = count.div_ceil(m);
    p.resize(m * n, DVec2::ZERO);
    // Canonical arrangement: cell (i, j) with i < m along x, j < n along y.
    for j in 0..n {
        for i in 0..m {
            p[j * m + i] = DVec2::new(
                (i as f64 + (j as f64 + rng.next_f64()) / n as f64) / m as f64,
                (j as f64 + (i as f64 + rng.next_f64()) / m as f64) / n as f64,
            );
        }
    }
    // Shuffle x among the samples of each column i (same coarse x cell), and y among those
    // of each row j.
    for i in 0..m {
        for j in (1..n).rev() {
            let k = (rng.next_f64() * (j + 1) as f64) as usize;
            let (a, b) = (j * m + i, k.min(j) * m + i);
            let t = p[a].x;
            p[a].x = p[b].x;
            p[b].x = t;
        }
    }
    for j in 0..n {
        for i in (1..m).rev() {
            let k = (rng.next_f64() * (i + 1) as f64) as usize;
            let (a, b) = (j * m + i, j * m + k.min(i));
            let t = p[a].y;
            p[a].y = p[b].y;
            p[b].y = t;
        }
    }
    // Keep a random `count` of the m*n samples (a partial Fisher-Yates shuffle): every kept
    // sample stays uniform over the pixel. Dropping the last ones instead left the top of
    // the pixel (the last coarse row) short of samples, a bias wherever an edge runs along
    // a pixel row: with 128 samples the pixels along the Cornell light's edges were 20%
    // off and the image's relative RMSE 0.098 (0.032 now).
    for k in 0..(m * n - count) {
        let last = m * n - 1 - k;
        let j = ((rng.next_f64() * (last + 1) as f64) as usize).min(last);
        p.swap(j, last);
    }
    p.truncate(count);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn px(v: f64, surface: u32) -> PixelEstimate {
        PixelEstimate {
            mean: DVec3::splat(v),
            lo: v as f32,
            hi: v as f32,
            seen: Seen::Surface(surface),
        }
    }

    fn flat(w: usize, h: usize, v: f64) -> Vec<PixelEstimate> {
        vec![px(v, 0); w * h]
    }

    #[test]
    fn seen_combines_to_one_surface_or_mixed() {
        let a = Seen::Surface(3);
        assert_eq!(Seen::Nothing.and(a), a);
        assert_eq!(a.and(Seen::Nothing), a);
        assert_eq!(a.and(a), a);
        assert_eq!(a.and(Seen::Surface(4)), Seen::Mixed);
        assert_eq!(Seen::Mixed.and(a), Seen::Mixed);
        assert_eq!(a.and(Seen::Mixed), Seen::Mixed);
    }

    #[test]
    fn resampling_follows_edges_and_ignores_nan() {
        let p = RenderParams {
            spp: 1,
            ..RenderParams::default()
        };
        let bright = |samples| {
            Some(NearEdge {
                samples,
                contrast: 8.0,
            })
        };
        let dim = Some(NearEdge {
            samples: 16,
            contrast: 2.0,
        });
        let (w, h) = (5, 4);
        // A flat image: nothing resampled, corners and borders included.
        let img = flat(w, h, 0.5);
        for y in 0..h {
            for x in 0..w {
                assert_eq!(resampling(&img, w, x, y, &p, 0.5), None);
            }
        }
        // One bright pixel (an emitter's edge): it and its eight neighbours are near the
        // edge, to get 256 samples; a pixel two away is not.
        let mut img = flat(w, h, 0.5);
        img[w + 1] = px(16.0, 1);
        assert_eq!(resampling(&img, w, 0, 0, &p, 1.0), bright(256));
        assert_eq!(resampling(&img, w, 2, 2, &p, 1.0), bright(256));
        assert_eq!(resampling(&img, w, 3, 2, &p, 1.0), None);
        // With spp 32 the bright edge gets spp * factor.
        let p32 = RenderParams {
            spp: 32,
            ..p.clone()
        };
        assert_eq!(resampling(&img, w, 1, 1, &p32, 1.0), bright(512));
        // A dim geometric edge (contrast 4, above the floor): 16 samples at 1 spp, none
        // at 16 spp or more; below the floor, nothing.
        let mut img = flat(w, h, 0.1);
        img[2] = px(0.4, 2);
        assert_eq!(resampling(&img, w, 1, 1, &p, 0.2), dim);
        assert_eq!(resampling(&img, w, 1, 1, &p32, 0.2), None);
        assert_eq!(resampling(&img, w, 1, 1, &p, 10.0), None);
        // A zero neighbour (black background) is an infinite contrast, not a division.
        img[3] = px(0.0, u32::MAX);
        assert_eq!(resampling(&img, w, 3, 1, &p, 0.2), dim);
        // Contrast within one surface (noise of a traced glossy lobe) is no edge, bright
        // or not; on a mirror it may be one.
        let mut img = flat(w, h, 0.1);
        img[6] = px(16.0, 0);
        img[7] = px(0.4, 0);
        assert_eq!(resampling(&img, w, 1, 1, &p, 0.1), None);
        assert_eq!(resampling(&img, w, 2, 2, &p, 0.1), None);
        img[12].seen = Seen::Mixed;
        assert_eq!(resampling(&img, w, 2, 2, &p, 0.1), bright(256));
        // NaN samples trigger nothing.
        let mut img = flat(w, h, 0.1);
        img[6] = px(0.1, 1);
        img[6].lo = f32::NAN;
        img[6].hi = f32::NAN;
        assert_eq!(resampling(&img, w, 1, 1, &p, 0.1), None);
        // adaptive_factor 1 turns it all off.
        let off = RenderParams {
            adaptive_factor: 1,
            ..p.clone()
        };
        let mut img = flat(w, h, 0.5);
        img[0] = px(100.0, 1);
        assert_eq!(resampling(&img, w, 1, 1, &off, 0.5), None);
    }

    #[test]
    fn one_surface_around_implies_no_resampling() {
        // Random images of a few surfaces, the background, mixed pixels and bright
        // values: wherever the quick test says "one surface around", the full test finds
        // no edge; and it says so often enough to matter.
        let p = RenderParams {
            spp: 1,
            ..RenderParams::default()
        };
        let mut rng = Rng::new(11, 0, 0);
        let mut skipped = 0;
        for _ in 0..200 {
            let (w, h) = (
                1 + (rng.next_f64() * 9.0) as usize,
                1 + (rng.next_f64() * 9.0) as usize,
            );
            let img: Vec<PixelEstimate> = (0..w * h)
                .map(|_| {
                    let mut e = px(rng.next_f64() * 50.0, (rng.next_f64() * 1.3) as u32);
                    let r = rng.next_f64();
                    if r < 0.05 {
                        e.seen = Seen::Mixed;
                    } else if r < 0.1 {
                        e.seen = Seen::Surface(u32::MAX);
                    }
                    e
                })
                .collect();
            let seen: Vec<u32> = img.iter().map(|e| e.seen.packed()).collect();
            for y in 0..h {
                for x in 0..w {
                    if one_surface_around(&seen, w, h, x, y) {
                        skipped += 1;
                        assert_eq!(resampling(&img, w, x, y, &p, 1.0), None);
                    }
                }
            }
        }
        assert!(skipped > 100, "{skipped}");
    }

    #[test]
    fn multi_jitter_is_unbiased_when_the_count_is_not_a_product() {
        // Every sample must be uniform over the pixel: the share of samples in the top and
        // right tenths is 0.1 (it was 0.072 for y at 128 samples when the last ones were
        // dropped).
        let mut rng = Rng::new(9, 0, 0);
        for count in [3usize, 12, 128, 200, 512] {
            let (mut top, mut right, mut all) = (0usize, 0usize, 0usize);
            for _ in 0..4000 {
                for q in multi_jitter(count, &mut rng) {
                    top += usize::from(q.y > 0.9);
                    right += usize::from(q.x > 0.9);
                    all += 1;
                }
            }
            let (t, r) = (top as f64 / all as f64, right as f64 / all as f64);
            assert!(
                (t - 0.1).abs() < 0.005 && (r - 0.1).abs() < 0.005,
                "{count}: top {t} right {r}"
            );
        }
    }

    #[test]
    fn multi_jitter_is_stratified_on_both_grids() {
        let mut rng = Rng::new(5, 0, 0);
        for count in [1usize, 4, 16, 9, 64] {
            let p = multi_jitter(count, &mut rng);
            assert_eq!(p.len(), count);
            let m = (count as f64).sqrt() as usize;
            let fine = count;
            let mut rows = vec![0; fine];
            let mut cols = vec![0; fine];
            let mut cells = vec![0; count];
            for q in &p {
                assert!(q.x >= 0.0 && q.x < 1.0 && q.y >= 0.0 && q.y < 1.0);
                cols[(q.x * fine as f64) as usize] += 1;
                rows[(q.y * fine as f64) as usize] += 1;
                cells[(q.y * m as f64) as usize * m + (q.x * m as f64) as usize] += 1;
            }
            assert!(rows.iter().all(|&c| c == 1), "{count}: rows {rows:?}");
            assert!(cols.iter().all(|&c| c == 1), "{count}: cols {cols:?}");
            assert!(cells.iter().all(|&c| c == 1), "{count}: cells {cells:?}");
        }
    }
}
