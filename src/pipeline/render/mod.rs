//! Rendering (paper §2.4, §3.4): rays from the eye; the first hit's outgoing radiance comes
//! from the stored solution: emitters show their radiance, diffuse parts show
//! `rho_d / pi * E` (E interpolated in the mesh), mirrors and glass shoot recursive rays
//! (Fresnel-weighted for dielectrics) up to a depth limit. Image stripes render in parallel
//! (rayon); every pixel's samples draw from `Rng::new(seed, pixel, pass)` (one sample per
//! pixel takes its centre and draws none), so the image does not depend on the thread
//! count.
//!
//! Camera samples on a flat, plainly diffuse triangle (most of an MGF scene) take a fast
//! path (`FlatTriangle`): the irradiance mesh's coordinates are interpolated across the
//! triangle from its corners', with no world point, chart point or material test per
//! sample.

pub mod camera;
pub mod eye_bins;
pub mod glossy;
pub mod image;

use glam::{DVec2, DVec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::cancel::{CancelToken, Cancelled};
use crate::geom::rng::Rng;
use crate::material::Bsdf;
use crate::material::dielectric::{fresnel_dielectric, refract};
use crate::pipeline::mesh::IrradianceMesh;
use crate::pipeline::reconstruct::groups::MemberMap;
use crate::scene::Scene;
use crate::scene::accel::{SceneAccel, SurfaceHit};
use eye_bins::{BinsHit, EyeBins, SolidTile, TILE};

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

    /// The glossy table (formula 5 precomputed, [`crate::pipeline::glossy_table`]) of side
    /// `front` of `surface`, if the solution holds one; `None` (the default) makes the
    /// renderer use D, or trace the lobe.
    fn glossy_table(&self, _surface: u32, _front: bool) -> Option<glossy::GlossyRef<'_>> {
        None
    }

    /// The irradiance of side `front` of `surface` as a function of coordinates that are
    /// affine in the surface's chart ([`SideIrradiance`]), if the field can say; `None`
    /// (the default) leaves every lookup to [`IrradianceField::irradiance_near`]. The
    /// renderer's flat fast path interpolates those coordinates across a triangle instead
    /// of finding each pixel's world point and chart point.
    fn side_irradiance(&self, _surface: u32, _front: bool) -> Option<SideIrradiance<'_>> {
        None
    }
}

/// `v` with negative and NaN channels set to 0: `v.max(DVec3::ZERO)` by plain comparisons
/// (one `maxsd` a channel), not `f64::max`'s NaN handling.
#[inline(always)]
fn non_negative(v: DVec3) -> DVec3 {
    let c = |x: f64| if x > 0.0 { x } else { 0.0 };
    DVec3::new(c(v.x), c(v.y), c(v.z))
}

/// The irradiance of one side of one surface ([`IrradianceField::side_irradiance`]): E at
/// chart point `uv` is `at(lattice_of(uv))`, the same value as
/// [`IrradianceField::irradiance_near`] up to rounding. `lattice_of` is affine, so along a
/// flat triangle its value may be interpolated from the corners'.
#[derive(Clone, Copy, Debug)]
pub enum SideIrradiance<'a> {
    /// The same irradiance everywhere (a side without a mesh, or with no stored hits).
    Constant(DVec3),
    /// A mesh over the chart group's chart.
    Mesh {
        /// The mesh.
        mesh: &'a IrradianceMesh,
        /// The map of the surface's chart into the mesh's (group) chart.
        map: MemberMap,
        /// Multiplies mesh values into irradiance (W/m^2).
        scale: DVec3,
        /// The field's name for this side, for [`LookupHint::key`].
        key: u64,
    },
}

impl SideIrradiance<'_> {
    /// Coordinates of chart point `uv` in which [`SideIrradiance::at`] reads the value:
    /// the mesh's lattice coordinates (not clamped), affine in `uv`.
    #[inline]
    pub fn lattice_of(&self, uv: DVec2) -> DVec2 {
        match self {
            SideIrradiance::Constant(_) => DVec2::ZERO,
            SideIrradiance::Mesh { mesh, map, .. } => mesh.lattice_of(map.to_group(uv)),
        }
    }

    /// Coordinates `l` as [`SideIrradiance::at`] reads them (clamped onto the mesh's
    /// rectangle).
    #[inline]
    pub fn clamped(&self, l: DVec2) -> DVec2 {
        match self {
            SideIrradiance::Constant(_) => DVec2::ZERO,
            SideIrradiance::Mesh { mesh, .. } => mesh.clamped_lattice(l),
        }
    }

    /// Whether [`SideIrradiance::at`] of the clamped coordinates `l` is read from the part
    /// of the field that `item` names (a hint's item after a lookup), where the value is
    /// affine in `l`: always for a constant side, else where that mesh triangle holds `l`.
    #[inline]
    pub fn affine_at(&self, l: DVec2, item: u32) -> bool {
        match self {
            SideIrradiance::Constant(_) => true,
            SideIrradiance::Mesh { mesh, .. } => mesh.holds_lattice(item, l),
        }
    }

    /// The irradiance at coordinates `l` ([`SideIrradiance::lattice_of`], or interpolated
    /// between such), never negative; `hint` as for [`IrradianceField::irradiance_near`].
    /// Always inlined: the server's build had left it a call per camera sample.
    #[inline(always)]
    pub fn at(&self, l: DVec2, hint: &mut LookupHint) -> DVec3 {
        match *self {
            SideIrradiance::Constant(e) => e,
            SideIrradiance::Mesh {
                mesh, scale, key, ..
            } => {
                if hint.key != key {
                    *hint = LookupHint {
                        key,
                        item: u32::MAX,
                    };
                }
                non_negative(mesh.lookup_lattice_near(l, &mut hint.item) * scale)
            }
        }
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
    /// Samples per pixel (a shifted Sobol' sequence, see [`sobol_jitter_into`]; one sample: the pixel's
    /// centre), box filter.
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
    /// How a glossy side with a table and D is shaded: `table` (default, a lookup) or
    /// `formula5` (the sum over D, the table's oracle). Either falls back on the other
    /// where the side has only one, and a side with neither traces its lobe.
    pub glossy: GlossyShading,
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
            glossy: GlossyShading::Table,
            eye_bins: true,
        }
    }
}

/// How a glossy side with stored directional information is shaded
/// ([`RenderParams::glossy`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GlossyShading {
    /// From the glossy table: a lookup and an interpolation.
    #[default]
    Table,
    /// From D by formula 5 (the table's oracle).
    Formula5,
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
        self.render_stripes(camera, &CancelToken::never())
    }

    /// [`RenderContext::render`] that stops once `cancel` is cancelled (a client that went
    /// away): checked by every stripe, every row of tiles within a stripe and every row of
    /// the second pass, so a cancelled render returns within one row of tiles' work per
    /// thread.
    ///
    /// # Errors
    /// [`Cancelled`] once `cancel` is cancelled; no partial image is returned.
    pub fn render_cancellable(
        &self,
        camera: &PinholeCamera,
        cancel: &CancelToken,
    ) -> Result<Image, Cancelled> {
        cancel.check()?;
        let img = self.render_stripes(camera, cancel);
        // Sticky: an image with stripes left out is never returned.
        cancel.check()?;
        Ok(img)
    }

    /// The two passes of [`RenderContext::render`]; the image is incomplete once `cancel`
    /// is cancelled.
    fn render_stripes(&self, camera: &PinholeCamera, cancel: &CancelToken) -> Image {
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
        // The first pass writes every pixel's estimate into the image, and beside it the
        // pixel's smallest and largest sample (`bounds`) and what it saw, packed
        // ([`Seen::packed`]), which is all the second pass reads of its neighbours: most
        // pixels see one surface, as do their eight neighbours, and the second pass then
        // leaves them as they are without touching them. And per stripe the sum of the
        // pixels' largest channels, for the image's mean (the edge test's floor; f64,
        // summed stripe by stripe in order, so the same for any thread count). A full
        // estimate per pixel (40 bytes; 10 MB at 512x512) was written, then read back by the
        // second pass for every pixel.
        let mut img = Image::new(camera.width(), camera.height());
        let mut bounds = vec![[0.0f32; 2]; n];
        let mut seen = vec![0u32; n];
        let sums: Vec<f64> = img
            .pixels
            .par_chunks_mut(stripe.max(1))
            .zip(bounds.par_chunks_mut(stripe.max(1)))
            .zip(seen.par_chunks_mut(stripe.max(1)))
            .enumerate()
            .map(|(s, ((rows, bound_rows), seen_rows))| {
                if cancel.is_cancelled() {
                    return 0.0;
                }
                let r0 = s * stripe / w.max(1);
                let mut out = FirstPassStripe {
                    rows,
                    bounds: bound_rows,
                    seen: seen_rows,
                    r0,
                    first_index: s * stripe,
                    w,
                    scratch: StripeScratch::default(),
                    sum: 0.0,
                };
                let r1 = r0 + out.rows.len() / w.max(1);
                // Block by block: the stripe's rows within one row of bins tiles, one tile
                // wide, so that a tile that sees one triangle ([`EyeBins::solid_tile`]) is
                // shaded without asking the bins pixel by pixel; and a tile that does not,
                // by its quarters, which may.
                let mut y0 = r0;
                while y0 < r1 && !cancel.is_cancelled() {
                    let y1 = ((y0 / TILE + 1) * TILE).min(r1);
                    for x0 in (0..w).step_by(TILE) {
                        let x1 = (x0 + TILE).min(w);
                        let Some(b) = bins.filter(|_| spp == 1) else {
                            self.first_pass_block(camera, bins, &mut out, [x0, x1, y0, y1], None);
                            continue;
                        };
                        if let Some(t) = b.solid_block(x0, y0, x1, y1) {
                            let flat = self.flat_first_hit(camera, t, &mut out.scratch);
                            self.first_pass_block(camera, bins, &mut out, [x0, x1, y0, y1], flat);
                            continue;
                        }
                        let (xm, ym) = (
                            (x0 + TILE / 2).min(x1),
                            (y0 / TILE * TILE + TILE / 2).clamp(y0, y1),
                        );
                        for [bx0, bx1, by0, by1] in [
                            [x0, xm, y0, ym],
                            [xm, x1, y0, ym],
                            [x0, xm, ym, y1],
                            [xm, x1, ym, y1],
                        ] {
                            if bx0 >= bx1 || by0 >= by1 {
                                continue;
                            }
                            let flat = b
                                .solid_block(bx0, by0, bx1, by1)
                                .and_then(|t| self.flat_first_hit(camera, t, &mut out.scratch));
                            self.first_pass_block(
                                camera,
                                bins,
                                &mut out,
                                [bx0, bx1, by0, by1],
                                flat,
                            );
                        }
                    }
                    y0 = y1;
                }
                out.sum
            })
            .collect();
        let mean = sums.iter().sum::<f64>() / n.max(1) as f64;
        let h = camera.height() as usize;
        // No second pass without adaptive sampling (nor once cancelled).
        if p.adaptive_factor <= 1 || cancel.is_cancelled() {
            return img;
        }
        img.pixels
            .par_chunks_mut(stripe.max(1))
            .enumerate()
            .for_each(|(s, rows)| {
                let mut scratch = StripeScratch::default();
                let mut mixed = Vec::new();
                let y0 = s * stripe / w.max(1);
                for (r, row) in rows.chunks_mut(w.max(1)).enumerate() {
                    if cancel.is_cancelled() {
                        break;
                    }
                    let y = y0 + r;
                    // Which pixels of the row saw more than one surface around them (or a
                    // mirror or glass): only those may need resampling ([`resampling`]).
                    mixed_around_row(&seen, w, h, y, &mut mixed);
                    for (x, px) in row.iter_mut().enumerate() {
                        if mixed[x] == 0 {
                            continue;
                        }
                        let Some(edge) = resampling_near_edge(&bounds, w, h, x, y, p, mean) else {
                            continue;
                        };
                        let index = y * w + x;
                        let mut rng = PixelRng::new(p.seed, index as u64, 1);
                        // Its corner probes and samples all lie in the pixel: the bins
                        // are asked among the triangles that reach it.
                        scratch.among_candidates = bins.is_some_and(|b| {
                            b.pixel_candidates(x, y, &mut scratch.pixel_candidates)
                        });
                        if self.edge_inside(
                            camera,
                            bins,
                            x,
                            y,
                            bounds[index],
                            edge.contrast,
                            &mut rng,
                            &mut scratch,
                        ) {
                            let resampled = self.resampled_mean(
                                camera,
                                bins,
                                x,
                                y,
                                edge.samples,
                                &mut rng,
                                &mut scratch,
                            );
                            *px = pixel_value(resampled);
                        }
                        scratch.among_candidates = false;
                    }
                }
            });
        img
    }

    /// The box-filtered radiance of pixel (x, y) from `count` samples placed by
    /// multi-jittered sampling (Chiu, Shirley & Wang, "Multi-Jittered Sampling", Graphics
    /// Gems IV, 1994): stratified on an m x n grid and, at the same time, each sample alone
    /// in its row and column of the fine m*n x m*n grid, so that edges in any direction (the
    /// light's, in the Cornell box) are estimated with resolution 1/count along both axes.
    #[expect(
        clippy::too_many_arguments,
        reason = "the first pass's per-pixel inputs, passed as the row loop holds them"
    )]
    fn estimate(
        &self,
        camera: &PinholeCamera,
        bins: Option<&EyeBins>,
        x: usize,
        y: usize,
        count: usize,
        rng: &mut PixelRng,
        scratch: &mut StripeScratch<'a>,
    ) -> PixelEstimate {
        let lobe = self.lobe_samples(count);
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        if count <= 1 {
            // One sample: the pixel's centre (the midpoint rule). Within a surface the
            // irradiance is smooth at the scale of a pixel, and the centre's error is of
            // second order in the pixel's size where a random position's is of first: the
            // Cornell reference view at 1 spp went from relative RMSE 0.0292 to 0.0267.
            // Edges are the second pass's, which resamples them at random positions. And a
            // flat sample then draws no random number at all, so the pixel's generator is
            // never made (6% of a 1 spp render). The loop below for one sample, without
            // its buffer (the same numbers: the sum of one sample is the sample).
            let pos = DVec2::new(x as f64 + 0.5, y as f64 + 0.5);
            let (l, seen) = self.camera_sample(camera, bins, pos, lobe, rng, scratch);
            let v = l.max_element();
            lo = if v < lo { v } else { lo };
            hi = if v > hi { v } else { hi };
            return PixelEstimate {
                mean: l,
                lo: lo as f32,
                hi: hi as f32,
                seen,
            };
        }
        let mut sum = DVec3::ZERO;
        let mut seen = Seen::Nothing;
        // The positions go into the stripe's buffer rather than a new Vec (an allocation)
        // per pixel.
        let mut offsets = std::mem::take(&mut scratch.offsets);
        sobol_jitter_into(count, rng.get(), &mut offsets);
        for &offset in offsets.iter() {
            let pos = DVec2::new(x as f64, y as f64) + offset;
            let (l, first) = self.camera_sample(camera, bins, pos, lobe, rng, scratch);
            seen = seen.and(first);
            // Plain comparisons (a NaN sample leaves both as they were, as f64::min and
            // max would, without their NaN handling).
            let v = l.max_element();
            lo = if v < lo { v } else { lo };
            hi = if v > hi { v } else { hi };
            sum += l;
        }
        scratch.offsets = offsets;
        PixelEstimate {
            mean: sum / count.max(1) as f64,
            lo: lo as f32,
            hi: hi as f32,
            seen,
        }
    }

    /// Lobe samples per camera sample of a traced glossy side for a pixel of `count`
    /// camera samples: glossy_trace_samples at `spp` camera samples, fewer (at least one)
    /// at more, so that a resampled pixel keeps about the same number of lobe rays per
    /// camera sample as the whole pixel had: a pixel resampled at 256 samples with 8 lobe
    /// rays each made the LBL office's second pass four times as costly as the first.
    fn lobe_samples(&self, count: usize) -> u32 {
        let p = &self.params;
        (p.glossy_trace_samples as usize * p.spp.max(1) as usize / count.max(1))
            .clamp(1, p.glossy_trace_samples.max(1) as usize) as u32
    }

    /// The mean radiance of pixel (x, y) from `count` multi-jittered samples, as
    /// [`RenderContext::estimate`] gives it, for the second pass (which needs only the
    /// mean). Samples on one flat triangle whose irradiance is read from one triangle of
    /// its side's mesh are shaded once, at the mean of their coordinates, times their
    /// number: the radiance is affine in the coordinates there, so that is their sum up to
    /// rounding. A resampled pixel is an edge across a few triangles, so its 16 to 256
    /// full lookups become a few, and the rest are a containment test each.
    #[expect(
        clippy::too_many_arguments,
        reason = "the second pass's per-pixel inputs, passed as the row loop holds them"
    )]
    fn resampled_mean(
        &self,
        camera: &PinholeCamera,
        bins: Option<&EyeBins>,
        x: usize,
        y: usize,
        count: usize,
        rng: &mut PixelRng,
        scratch: &mut StripeScratch<'a>,
    ) -> DVec3 {
        let lobe = self.lobe_samples(count);
        let mut sum = DVec3::ZERO;
        let mut groups: [Option<SampleGroup<'a>>; RESAMPLED_GROUPS] = [None; RESAMPLED_GROUPS];
        let mut offsets = std::mem::take(&mut scratch.offsets);
        sobol_jitter_into(count, rng.get(), &mut offsets);
        for &offset in offsets.iter() {
            let pos = DVec2::new(x as f64, y as f64) + offset;
            let (slot, bary) =
                match self.camera_sample_or_flat(camera, bins, pos, lobe, rng, scratch) {
                    CameraSample::Flat { slot, bary } => (slot, bary),
                    CameraSample::Shaded(l, _) => {
                        sum += l;
                        continue;
                    }
                };
            let FirstHit::Flat(f) = &scratch.first_hits[slot] else {
                continue;
            };
            let l = f.lattice(bary);
            let grouped = groups.iter_mut().flatten().any(|g| {
                if g.flat.triangle != f.triangle {
                    return false;
                }
                let (c, affine) = g.flat.clamped_affine(l, g.item);
                if affine {
                    g.at += c;
                    g.samples += 1;
                }
                affine
            });
            if grouped {
                continue;
            }
            // A sample outside every group's mesh triangle: shaded now, and its triangle
            // starts a group (while there is room) for the samples after it.
            sum += f.radiance_at(l, &mut scratch.hint);
            let item = scratch.hint.item;
            if let Some(g) = groups.iter_mut().find(|g| g.is_none()) {
                *g = Some(SampleGroup {
                    flat: *f,
                    item,
                    at: DVec2::ZERO,
                    samples: 0,
                });
            }
        }
        scratch.offsets = offsets;
        for g in groups.iter().flatten().filter(|g| g.samples > 0) {
            // Guard: samples >= 1 here.
            let n = g.samples as f64;
            sum += g.flat.radiance_at(g.at / n, &mut scratch.hint) * n;
        }
        sum / count.max(1) as f64
    }

    /// Whether an edge (`contrast` between the largest and smallest sample) may cross pixel
    /// (x, y): its first-pass samples (smallest and largest, `bounds`) and its four corners, probed now, disagree.
    /// Three in four of the pixels [`resampling`] marks are only next to an edge; four rays
    /// spare them the resampling. A straight edge that crosses the pixel puts at least one
    /// corner on its other side, so only an edge that enters and leaves through the same
    /// side of the pixel (a polygon's corner poking in) is missed when the first-pass
    /// samples missed it too.
    #[expect(
        clippy::too_many_arguments,
        reason = "the second pass's per-pixel inputs, passed as the row loop holds them"
    )]
    fn edge_inside(
        &self,
        camera: &PinholeCamera,
        bins: Option<&EyeBins>,
        x: usize,
        y: usize,
        bounds: [f32; 2],
        contrast: f64,
        rng: &mut PixelRng,
        scratch: &mut StripeScratch<'a>,
    ) -> bool {
        let (mut lo, mut hi) = (f64::from(bounds[0]), f64::from(bounds[1]));
        for (cx, cy) in [
            (0.001, 0.001),
            (0.999, 0.001),
            (0.001, 0.999),
            (0.999, 0.999),
        ] {
            let pos = DVec2::new(x as f64 + cx, y as f64 + cy);
            // One lobe sample: the corner only has to tell the sides of an edge apart.
            let v = self
                .camera_sample(camera, bins, pos, 1, rng, scratch)
                .0
                .max_element();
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

    /// The radiance of the camera sample at pixel position `pos`, and what it saw first.
    /// Its first surface comes from the bins where they answer and the surface exists on
    /// the side seen, else from the BVH (which skips one-sided backs); a flat, plainly
    /// diffuse triangle is shaded by the fast path ([`FlatTriangle`]), anything else by
    /// [`RenderContext::shade`] (`lobe` samples of a traced glossy lobe).
    #[inline]
    fn camera_sample(
        &self,
        camera: &PinholeCamera,
        bins: Option<&EyeBins>,
        pos: DVec2,
        lobe: u32,
        rng: &mut PixelRng,
        scratch: &mut StripeScratch<'a>,
    ) -> (DVec3, Seen) {
        match self.camera_sample_or_flat(camera, bins, pos, lobe, rng, scratch) {
            CameraSample::Flat { slot, bary } => match &scratch.first_hits[slot] {
                FirstHit::Flat(f) => (
                    f.radiance(bary, &mut scratch.hint),
                    Seen::Surface(f.surface),
                ),
                // A flat sample names a flat slot.
                _ => (DVec3::ZERO, Seen::Mixed),
            },
            CameraSample::Shaded(l, seen) => (l, seen),
        }
    }

    /// [`RenderContext::camera_sample`], but a sample on a flat triangle is left to the
    /// caller: the slot of the stripe's cache that holds it, and the weights.
    #[inline(always)]
    fn camera_sample_or_flat(
        &self,
        camera: &PinholeCamera,
        bins: Option<&EyeBins>,
        pos: DVec2,
        lobe: u32,
        rng: &mut PixelRng,
        scratch: &mut StripeScratch<'a>,
    ) -> CameraSample {
        let query = |b: &EyeBins| {
            if scratch.among_candidates {
                b.query_weights_among(&scratch.pixel_candidates, pos)
            } else {
                b.query_weights(pos)
            }
        };
        let from_bins = match bins.map(|b| (b, query(b))) {
            Some((_, BinsHit::Miss)) => {
                return CameraSample::Shaded(DVec3::ZERO, Seen::Surface(u32::MAX));
            }
            Some((
                b,
                BinsHit::Hit {
                    triangle,
                    bary,
                    inv_depth,
                },
            )) => {
                let slot = self.cached_first_hit(camera, triangle, scratch);
                if let FirstHit::Flat(_) = &scratch.first_hits[slot] {
                    return CameraSample::Flat { slot, bary };
                }
                let (o, d) = camera.ray(pos);
                let h = self
                    .accel
                    .hit_on_triangle(
                        self.scene,
                        d,
                        triangle,
                        bary.map(|b| b as f32),
                        b.distance(pos, inv_depth) as f32,
                    )
                    .filter(|h| {
                        let m = self.scene.surfaces[h.surface as usize].material as usize;
                        self.bsdfs[m].exists_from(h.front)
                    });
                Some((h, o, d))
            }
            Some((_, BinsHit::Ask)) | None => None,
        };
        let (h, o, d) = from_bins.unwrap_or_else(|| {
            let (o, d) = camera.ray(pos);
            (None, o, d)
        });
        match h.or_else(|| self.first_visible(o, d, u32::MAX)) {
            Some(h) => {
                let m = self.scene.surfaces[h.surface as usize].material as usize;
                let seen = if self.specular[m] {
                    Seen::Mixed
                } else {
                    Seen::Surface(h.surface)
                };
                CameraSample::Shaded(
                    self.shade(&h, d, 0, lobe, rng.get(), &mut scratch.hint),
                    seen,
                )
            }
            None => CameraSample::Shaded(DVec3::ZERO, Seen::Surface(u32::MAX)),
        }
    }

    /// The first pass over pixels `x0..x1` x `y0..y1` of a stripe: by the flat fast path
    /// at the pixel centres where `flat` gives the block's one triangle (one sample per
    /// pixel), else by [`RenderContext::estimate`].
    #[inline]
    fn first_pass_block(
        &self,
        camera: &PinholeCamera,
        bins: Option<&EyeBins>,
        out: &mut FirstPassStripe<'_, 'a>,
        [x0, x1, y0, y1]: [usize; 4],
        flat: Option<(SolidTile<'_>, FlatTriangle<'a>)>,
    ) {
        for y in y0..y1 {
            for x in x0..x1 {
                self.first_pass_pixel(camera, bins, out, x, y, flat.as_ref());
            }
        }
    }

    /// The first pass at pixel (x, y): the flat fast path at its centre where `flat` gives
    /// the block's one triangle, else [`RenderContext::estimate`].
    #[inline(always)]
    fn first_pass_pixel(
        &self,
        camera: &PinholeCamera,
        bins: Option<&EyeBins>,
        out: &mut FirstPassStripe<'_, 'a>,
        x: usize,
        y: usize,
        flat: Option<&(SolidTile<'_>, FlatTriangle<'a>)>,
    ) {
        let k = (y - out.r0) * out.w + x;
        let fast = flat.and_then(|(tile, f)| {
            let b = tile.weights(DVec2::new(x as f64 + 0.5, y as f64 + 0.5))?;
            Some(PixelEstimate::flat(
                f.radiance(b, &mut out.scratch.hint),
                f.surface,
            ))
        });
        let e = fast.unwrap_or_else(|| {
            let index = (out.first_index + k) as u64;
            let mut rng = PixelRng::new(self.params.seed, index, 0);
            let spp = self.params.spp.max(1) as usize;
            self.estimate(camera, bins, x, y, spp, &mut rng, &mut out.scratch)
        });
        out.write(k, e);
    }

    /// The flat shading of a solid tile's triangle ([`EyeBins::solid_tile`]), from the
    /// stripe's cache of first hits; `None` where the triangle takes the general path.
    #[inline]
    fn flat_first_hit<'b>(
        &self,
        camera: &PinholeCamera,
        tile: SolidTile<'b>,
        scratch: &mut StripeScratch<'a>,
    ) -> Option<(SolidTile<'b>, FlatTriangle<'a>)> {
        let slot = self.cached_first_hit(camera, tile.triangle(), scratch);
        match scratch.first_hits[slot] {
            FirstHit::Flat(f) => Some((tile, f)),
            _ => None,
        }
    }

    /// The slot of the stripe's cache that says how camera samples on `triangle` are
    /// shaded ([`RenderContext::first_hit`]), filled if it held another triangle.
    /// A slot index rather than a reference, so that the caller can borrow the slot and
    /// the lookup hint together; always inlined (a call per camera sample otherwise).
    #[inline(always)]
    fn cached_first_hit(
        &self,
        camera: &PinholeCamera,
        triangle: u32,
        scratch: &mut StripeScratch<'a>,
    ) -> usize {
        let slot = triangle as usize % FIRST_HIT_SLOTS;
        let known = match &scratch.first_hits[slot] {
            FirstHit::General(t) => *t == triangle,
            FirstHit::Flat(f) => f.triangle == triangle,
            FirstHit::Empty => false,
        };
        if !known {
            scratch.first_hits[slot] = self.first_hit(camera.eye(), triangle);
        }
        slot
    }

    /// How camera samples on `triangle` (binned, so traceable) from `eye` are shaded: by
    /// the flat fast path where [`FlatTriangle`]'s conditions hold, else generally.
    fn first_hit(&self, eye: DVec3, triangle: u32) -> FirstHit<'a> {
        let general = FirstHit::General(triangle);
        let field: &'a F = self.field;
        let s = self.accel.bvh().tag(triangle as usize);
        let surface = &self.scene.surfaces[s as usize];
        if !matches!(surface.shape, crate::scene::surface::Shape::Polygon(_)) {
            return general;
        }
        let material = surface.material as usize;
        let m = &self.scene.materials[material];
        if m.rs.max_element() > 0.0 || m.ts.max_element() > 0.0 || m.td.max_element() > 0.0 {
            return general;
        }
        let corners = self.accel.triangle(triangle as usize);
        let frame = self.accel.frame(s as usize);
        let uv = corners.map(|c| surface.shape.uv_of_in(frame, c));
        let normal = surface.shape.normal_at_in(frame, uv[0]);
        // The side every camera ray meets it on: the eye is off the triangle's plane (the
        // bins drop a triangle seen edge-on), so the centroid tells.
        let centroid = (corners[0] + corners[1] + corners[2]) / 3.0;
        let front = (centroid - eye).dot(normal) < 0.0;
        if !self.bsdfs[material].exists_from(front) {
            return general;
        }
        let emission = if m.is_emitter() && (front || m.two_sided) {
            m.emission
        } else {
            DVec3::ZERO
        };
        let diffuse = if m.rd.max_element() > 0.0 {
            match field.side_irradiance(s, front) {
                Some(side) => Some((m.rd / std::f64::consts::PI, side)),
                None => return general,
            }
        } else {
            None
        };
        let l = match &diffuse {
            Some((_, side)) => uv.map(|uv| side.lattice_of(uv)),
            None => [DVec2::ZERO; 3],
        };
        if !l.iter().all(|l| l.is_finite()) {
            return general;
        }
        FirstHit::Flat(FlatTriangle {
            triangle,
            surface: s,
            emission,
            diffuse,
            l0: l[0],
            l1: l[1] - l[0],
            l2: l[2] - l[0],
        })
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
        // The face's normal and the shading normal on the side the ray arrived.
        let side = if h.front { 1.0 } else { -1.0 };
        let (ng, n) = (side * h.normal, side * h.shading_normal);
        let wo = -d;
        // Mirror directions about the shading normal; one that would leave on the wrong
        // side of the face is taken about the face's normal instead (no leak; the path
        // tracer and the photon tracer do the same).
        let reflect = |wo: DVec3| {
            let r = (2.0 * wo.dot(n) * n - wo).normalize();
            if n == ng || r.dot(ng) > 0.0 {
                r
            } else {
                (2.0 * wo.dot(ng) * ng - wo).normalize()
            }
        };
        // Specular reflection: an ideal mirror; the glossy lobe from the stored directional
        // irradiance (formula 5), or traced into the stored solution where there is none.
        if m.rs.max_element() > 0.0 {
            // The lobe, anisotropic where the JSON asks (axes along the chart's tangents).
            let ward = crate::material::Ward::of_material(m);
            if ward.is_none() {
                l += m.rs * self.radiance_leaving(h, reflect(wo), depth + 1, rng);
            } else if let Some(ward) = ward
                && let (table, dref) = (
                    self.field.glossy_table(h.surface, h.front),
                    self.field.directional(h.surface, h.front),
                )
                && (table.is_some() || dref.is_some())
            {
                let [t, b, nf] = self.scene.surfaces[s]
                    .shape
                    .tangent_frame_in(self.accel.frame(s), h.uv);
                let wo_l = DVec3::new(wo.dot(t), wo.dot(b), wo.dot(nf).abs());
                let e = self
                    .field
                    .irradiance_near(h.surface, h.front, h.uv, h.point, hint);
                l += match (table, dref, self.params.glossy) {
                    (Some(t), _, GlossyShading::Table) | (Some(t), None, _) => {
                        glossy::from_table(&t, h.uv, wo_l, e, m.rs)
                    }
                    (_, Some(dref), _) => glossy::from_directional(
                        &dref,
                        h.uv,
                        wo_l,
                        e,
                        &ward,
                        m.rs,
                        self.params.min_lobe_samples,
                    ),
                    (None, None, _) => DVec3::ZERO,
                };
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
                // The refraction's normal: the shading normal unless the view or the
                // refracted ray disagrees with the face about the side (then the face's).
                let refracted = |n: DVec3| {
                    let frame = crate::geom::frame::Frame::from_normal(n);
                    refract(frame.to_local(wo), eta).map(|t| frame.to_world(t).normalize())
                };
                let n = if n == ng
                    || (wo.dot(n) > 0.0 && refracted(n).is_none_or(|t| t.dot(ng) < 0.0))
                {
                    n
                } else {
                    ng
                };
                let cos_i = wo.dot(n).clamp(0.0, 1.0);
                let f = fresnel_dielectric(cos_i, eta);
                let r = (2.0 * wo.dot(n) * n - wo).normalize();
                l += m.ts * f * self.radiance_leaving(h, r, depth + 1, rng);
                if let Some(t) = refracted(n) {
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

/// What the first pass writes for one stripe, and what its pixels share.
struct FirstPassStripe<'o, 'f> {
    /// The stripe's pixels, smallest and largest samples and what they saw (row-major,
    /// `w` wide, from row `r0`; its first pixel is `first_index` of the image).
    rows: &'o mut [[f32; 3]],
    bounds: &'o mut [[f32; 2]],
    seen: &'o mut [u32],
    r0: usize,
    first_index: usize,
    w: usize,
    scratch: StripeScratch<'f>,
    /// Sum of the pixels' largest channels.
    sum: f64,
}

/// A camera sample as [`RenderContext::camera_sample_or_flat`] leaves it.
enum CameraSample {
    /// On the flat triangle in slot `slot` of the stripe's cache, at weights `bary`; not
    /// shaded yet.
    Flat { slot: usize, bary: [f64; 2] },
    /// Shaded: its radiance and what it saw first.
    Shaded(DVec3, Seen),
}

/// Samples of a resampled pixel on one flat triangle whose radiance is affine in the
/// coordinates there ([`RenderContext::resampled_mean`]).
#[derive(Clone, Copy)]
struct SampleGroup<'f> {
    flat: FlatTriangle<'f>,
    /// The part of the side's field (mesh triangle) the group's samples read.
    item: u32,
    /// Sum of the samples' clamped coordinates, and their number.
    at: DVec2,
    samples: u32,
}

/// Groups a resampled pixel keeps ([`SampleGroup`]); samples in none are shaded one by
/// one.
const RESAMPLED_GROUPS: usize = 4;

impl FirstPassStripe<'_, '_> {
    /// Writes pixel `k` of the stripe from its estimate.
    #[inline(always)]
    fn write(&mut self, k: usize, e: PixelEstimate) {
        self.sum += e.mean.max_element();
        self.rows[k] = pixel_value(e.mean);
        self.bounds[k] = [e.lo, e.hi];
        self.seen[k] = e.seen.packed();
    }
}

/// What one stripe's pixels share: the sample positions' buffer (not a new Vec per
/// pixel), the irradiance lookups' hint (neighbouring pixels mostly fall in one mesh
/// triangle), and the triangles camera rays met last ([`FirstHit`]; neighbouring pixels
/// mostly see one).
struct StripeScratch<'f> {
    offsets: Vec<DVec2>,
    /// Whether `pixel_candidates` holds the bins candidates
    /// ([`EyeBins::pixel_candidates`]) of the pixel the second pass probes and resamples;
    /// then its camera samples ask the bins among them, else the whole tile.
    among_candidates: bool,
    pixel_candidates: Vec<u32>,
    hint: LookupHint,
    /// Direct-mapped by triangle index ([`FIRST_HIT_SLOTS`] slots).
    first_hits: [FirstHit<'f>; FIRST_HIT_SLOTS],
}

impl Default for StripeScratch<'_> {
    fn default() -> Self {
        StripeScratch {
            offsets: Vec::new(),
            among_candidates: false,
            pixel_candidates: Vec::new(),
            hint: LookupHint::default(),
            first_hits: [FirstHit::Empty; FIRST_HIT_SLOTS],
        }
    }
}

/// Slots of [`StripeScratch::first_hits`]: a row of a stripe crosses a few surfaces, each
/// of a few triangles.
const FIRST_HIT_SLOTS: usize = 16;

/// What a stripe knows of a triangle that camera rays met (from the bins). Kept inline, not
/// boxed, whatever the variants' sizes: the slots live in a stripe's fixed array and are
/// read for every camera sample.
#[expect(
    clippy::large_enum_variant,
    reason = "the slots live in a stripe's fixed array and are read for every camera sample: unboxed"
)]
#[derive(Clone, Copy, Debug)]
enum FirstHit<'f> {
    /// Nothing cached in this slot.
    Empty,
    /// Shaded by the general path ([`RenderContext::shade`]).
    General(u32),
    /// Flat and plainly diffuse: shaded by [`FlatTriangle::radiance`].
    Flat(FlatTriangle<'f>),
}

/// A triangle whose camera samples take the flat fast path: its surface is a polygon (its
/// chart is affine in the point, so the irradiance's lattice coordinates are affine in
/// the barycentric weights) seen from a side that exists, and its material only emits and
/// reflects diffusely (no specular or glossy part, no transmission). Then a sample's
/// radiance is `emission + rd / pi * E`, E read at coordinates interpolated from the
/// corners': the same value as [`RenderContext::shade`] up to rounding, without the
/// sample's world point, chart point, normal and material tests (the first pass of a
/// 512x512 Cornell render at 1 spp went from 41 to 30 ms on one thread).
#[derive(Clone, Copy, Debug)]
struct FlatTriangle<'f> {
    triangle: u32,
    surface: u32,
    /// The radiance it emits toward the eye (zero unless an emitter seen from an emitting
    /// side).
    emission: DVec3,
    /// `rd / pi` and the irradiance of the side seen (None without a diffuse part).
    diffuse: Option<(DVec3, SideIrradiance<'f>)>,
    /// The side's coordinates at corner 0, and their change toward corners 1 and 2 (zero
    /// without a diffuse part).
    l0: DVec2,
    l1: DVec2,
    l2: DVec2,
}

impl FlatTriangle<'_> {
    /// The radiance toward the eye at barycentric weights `bary` (of corners 1 and 2).
    #[inline]
    fn radiance(&self, bary: [f64; 2], hint: &mut LookupHint) -> DVec3 {
        self.radiance_at(self.lattice(bary), hint)
    }

    /// The side's coordinates at weights `bary` (zero without a diffuse part).
    #[inline(always)]
    fn lattice(&self, bary: [f64; 2]) -> DVec2 {
        self.l0 + self.l1 * bary[0] + self.l2 * bary[1]
    }

    /// The radiance toward the eye where the side's coordinates are `l`.
    #[inline]
    fn radiance_at(&self, l: DVec2, hint: &mut LookupHint) -> DVec3 {
        let mut r = self.emission;
        if let Some((rd_pi, side)) = &self.diffuse {
            r += *rd_pi * side.at(l, hint);
        }
        r
    }

    /// Coordinates `l` clamped as the lookup clamps them, and whether the radiance there
    /// is the affine function of the part `item` names ([`SideIrradiance::affine_at`];
    /// always without a diffuse part, where it is the constant emission).
    #[inline(always)]
    fn clamped_affine(&self, l: DVec2, item: u32) -> (DVec2, bool) {
        match &self.diffuse {
            Some((_, side)) => {
                let c = side.clamped(l);
                (c, side.affine_at(c, item))
            }
            None => (DVec2::ZERO, true),
        }
    }
}

/// A pixel's random numbers: the stream `Rng::new(seed, pixel, pass)`, made when first
/// asked for. A pixel whose samples are all flat ([`FlatTriangle`]) at its centre draws
/// none, and then the generator (five rounds of mixing) is never made. Made later, it is
/// the same stream, so its numbers do not depend on whether or when it was made.
struct PixelRng {
    seed: u64,
    pixel: u64,
    pass: u64,
    rng: Option<Rng>,
}

impl PixelRng {
    fn new(seed: u64, pixel: u64, pass: u64) -> PixelRng {
        PixelRng {
            seed,
            pixel,
            pass,
            rng: None,
        }
    }

    /// The generator, made on first use.
    #[inline]
    fn get(&mut self) -> &mut Rng {
        let (seed, pixel, pass) = (self.seed, self.pixel, self.pass);
        self.rng.get_or_insert_with(|| Rng::new(seed, pixel, pass))
    }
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

impl PixelEstimate {
    /// The estimate of one sample of radiance `l` on `surface` (a flat triangle's): as
    /// [`RenderContext::estimate`] keeps one sample (a NaN leaves both bounds unset).
    #[inline(always)]
    fn flat(l: DVec3, surface: u32) -> PixelEstimate {
        let v = l.max_element();
        PixelEstimate {
            mean: l,
            lo: if v < f64::INFINITY { v } else { f64::INFINITY } as f32,
            hi: if v > 0.0 { v } else { 0.0 } as f32,
            seen: Seen::Surface(surface),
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
/// marks an edge (`bounds`: every pixel's smallest and largest sample, largest channel;
/// `seen`: what it saw, [`Seen::packed`]). Looking at the neighbours, and not only at the
/// pixel's own samples, catches the pixels whose samples all fell on one side of the edge
/// (at 1 sample per pixel, every pixel): the neighbour across the edge disagrees.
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
/// mirror or glass ([`Seen`]; tested first, by [`one_surface_around`]): within one
/// surface the irradiance is interpolated in a mesh and smooth at the scale of a pixel,
/// and contrast there is noise (a glossy lobe traced at a few samples), which made the LBL
/// office's 1 spp render 6 times slower.
///
/// Comparisons are written so that a NaN sample never triggers anything (they are false
/// for NaN); a zero smallest sample is handled by the multiplications (no division).
///
/// The second pass evaluates this row by row: [`mixed_around_row`] for the first test,
/// then [`resampling_near_edge`]; this form is the reference the tests hold them to.
#[expect(
    clippy::too_many_arguments,
    reason = "the reference form of the resampling test, with the row loop's inputs"
)]
#[cfg_attr(
    not(test),
    expect(dead_code, reason = "the tests' reference for the row-by-row form")
)]
#[inline]
fn resampling(
    bounds: &[[f32; 2]],
    seen: &[u32],
    w: usize,
    h: usize,
    x: usize,
    y: usize,
    p: &RenderParams,
    mean: f64,
) -> Option<NearEdge> {
    // One surface seen everywhere, and no mirror or glass: no edge can cross the pixel.
    if p.adaptive_factor <= 1 || one_surface_around(seen, w, h, x, y) {
        return None;
    }
    resampling_near_edge(bounds, w, h, x, y, p, mean)
}

/// [`resampling`] of a pixel whose neighbourhood saw more than one surface.
#[inline(never)]
fn resampling_near_edge(
    bounds: &[[f32; 2]],
    w: usize,
    h: usize,
    x: usize,
    y: usize,
    p: &RenderParams,
    mean: f64,
) -> Option<NearEdge> {
    let spp = p.spp.max(1) as usize;
    let (mut lo, mut hi) = (f32::INFINITY, 0.0f32);
    for yy in y.saturating_sub(1)..(y + 2).min(h) {
        for xx in x.saturating_sub(1)..(x + 2).min(w) {
            let [l, u] = bounds[yy * w + xx];
            lo = lo.min(l);
            hi = hi.max(u);
        }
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

/// A pixel's value from the mean of its samples. No NaN or Inf may reach a pixel: a
/// non-finite sample means a defect upstream; black is the safe value and keeps the
/// image usable. (Checked after the conversion to f32, so that a finite f64 beyond
/// f32's range cannot become an infinite pixel either.)
#[inline]
fn pixel_value(mean: DVec3) -> [f32; 3] {
    let l = mean.as_vec3();
    if l.is_finite() {
        l.max(glam::Vec3::ZERO).to_array()
    } else {
        [0.0; 3]
    }
}

/// Whether pixel (x, y) and its neighbours (`w` x `h` image) all saw one surface first
/// (`seen`: [`Seen::packed`] of each pixel): then [`resampling`] finds no edge there.
/// Called for every pixel by the second pass: an interior pixel is nine loads and an OR
/// of XORs, with no branch per neighbour (the general form below, for the border, took
/// a sixth of a 1 spp render's instructions when it served every pixel).
#[inline(always)]
fn one_surface_around(seen: &[u32], w: usize, h: usize, x: usize, y: usize) -> bool {
    let i = y * w + x;
    let s = seen[i];
    if s == Seen::PACKED_MIXED {
        return false;
    }
    if x > 0 && x + 1 < w && y > 0 && y + 1 < h {
        let row = |k: usize| {
            let r = &seen[k - 1..k + 2];
            (r[0] ^ s) | (r[1] ^ s) | (r[2] ^ s)
        };
        return (row(i - w) | row(i) | row(i + w)) == 0;
    }
    let (x0, x1) = (x.saturating_sub(1), (x + 2).min(w));
    (y.saturating_sub(1)..(y + 2).min(h))
        .all(|yy| seen[yy * w + x0..yy * w + x1].iter().all(|&t| t == s))
}

/// Per pixel of row `y` (`w` x `h` image, `seen` as for [`one_surface_around`]): 1 where
/// the pixel and its neighbours did not all see one surface, 0 where they did (the
/// negation of [`one_surface_around`]), into `mixed`. The interior of the row is one pass
/// of XORs over three rows with no branch per pixel; the second pass's test of every
/// pixel, one at a time, was about 30 instructions a pixel.
fn mixed_around_row(seen: &[u32], w: usize, h: usize, y: usize, mixed: &mut Vec<u8>) {
    mixed.clear();
    mixed.resize(w, 0);
    if w < 3 || y == 0 || y + 1 >= h {
        for (x, m) in mixed.iter_mut().enumerate() {
            *m = u8::from(!one_surface_around(seen, w, h, x, y));
        }
        return;
    }
    let (up, row, down) = (
        &seen[(y - 1) * w..y * w],
        &seen[y * w..(y + 1) * w],
        &seen[(y + 1) * w..(y + 2) * w],
    );
    for ((((m, u), r), d), &s) in mixed[1..w - 1]
        .iter_mut()
        .zip(up.windows(3))
        .zip(row.windows(3))
        .zip(down.windows(3))
        .zip(&row[1..w - 1])
    {
        let d = (u[0] ^ s)
            | (u[1] ^ s)
            | (u[2] ^ s)
            | (r[0] ^ s)
            | (r[2] ^ s)
            | (d[0] ^ s)
            | (d[1] ^ s)
            | (d[2] ^ s);
        *m = u8::from(d != 0 || s == Seen::PACKED_MIXED);
    }
    mixed[0] = u8::from(!one_surface_around(seen, w, h, 0, y));
    mixed[w - 1] = u8::from(!one_surface_around(seen, w, h, w - 1, y));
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

/// `count` sample positions in the unit square for a pixel's box filter: the first
/// `count` points of the Sobol' (0,2)-sequence, digitally shifted (each coordinate's bits
/// XORed with one random 32-bit word per pixel; Owen, "Randomly permuted (t,m,s)-nets and
/// (t,s)-sequences", 1995, and Kollig & Keller, "Efficient multidimensional sampling",
/// 2002). The shift makes every point uniform over the pixel (so the box filter's estimate
/// is unbiased for any count), and leaves the sequence's structure: the first `2^m`
/// points form a (0,m,2)-net, one point in each of the `2^m` elementary intervals of every
/// shape (1/2^m x 1, 1/2 x 1/2^(m-1), ..., 1 x 1/2^m), which holds multi-jittered
/// sampling's two properties (one sample per row and column of the fine grid, one per
/// coarse cell where `2^m` is square) and more. The renderer's counts (the adaptive
/// pass's 16 and 256) are powers of two.
///
/// Why not [`multi_jitter`]: its shuffles drew a random number per sample and coordinate,
/// and at 137 instructions a sample it was 7% of a 512x512 answer's instructions; here a
/// sample is a table read and two XORs.
pub fn sobol_jitter_into(count: usize, rng: &mut Rng, p: &mut Vec<DVec2>) {
    const TWO_M32: f64 = 1.0 / 4_294_967_296.0;
    let count = count.max(1);
    p.clear();
    let shift = rng.next_u64();
    let (sx, sy) = (shift as u32, (shift >> 32) as u32);
    let table = sobol_02_table();
    p.extend((0..count).map(|i| {
        // Beyond the table computed directly (indices wrap at 2^32, far beyond any
        // pixel's sample count).
        let [x, y] = table.get(i).copied().unwrap_or_else(|| sobol_02(i as u32));
        DVec2::new(f64::from(x ^ sx) * TWO_M32, f64::from(y ^ sy) * TWO_M32)
    }));
}

/// Point `i` of the Sobol' (0,2)-sequence as 32-bit fractions: the van der Corput radical
/// inverse in base 2 (the bits of `i` reversed), and Sobol's second dimension, whose
/// direction numbers are `v_1 = 2^31`, `v_j = v_(j-1) XOR (v_(j-1) >> 1)` (the Pascal
/// matrix modulo 2).
fn sobol_02(i: u32) -> [u32; 2] {
    let (mut y, mut v, mut bits) = (0u32, 1u32 << 31, i);
    while bits != 0 {
        if bits & 1 == 1 {
            y ^= v;
        }
        v ^= v >> 1;
        bits >>= 1;
    }
    [i.reverse_bits(), y]
}

/// The first [`SOBOL_TABLE`] points of [`sobol_02`], computed once.
fn sobol_02_table() -> &'static [[u32; 2]] {
    static TABLE: std::sync::OnceLock<Vec<[u32; 2]>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| (0..SOBOL_TABLE as u32).map(sobol_02).collect())
}

/// Points of [`sobol_02_table`]: 4096 (32 kB), past the largest default sample count of a
/// pixel (the bright edges' 256, or 16 times `spp`).
const SOBOL_TABLE: usize = 4096;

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
    // 32 random bits at a time, two from each draw: the offsets within a fine cell need no
    // more than 2^-32 resolution, and an index below `bound` is `r * bound / 2^32`
    // (Lemire's multiply-shift; its bias, below bound / 2^32 per index, 6e-8 at 256
    // samples, is left in). Four full draws and two divisions a sample made this a tenth of
    // a 1 spp render, in its second pass.
    let mut spare: Option<u32> = None;
    let mut bits = |rng: &mut Rng| -> u32 {
        match spare.take() {
            Some(v) => v,
            None => {
                let r = rng.next_u64();
                spare = Some(r as u32);
                (r >> 32) as u32
            }
        }
    };
    const TWO_M32: f64 = 1.0 / 4_294_967_296.0;
    let below = |r: u32, bound: usize| ((r as u64 * bound as u64) >> 32) as usize;
    // Guard: m, n >= 1. Each coordinate stays below 1: (j + u) / n < 1 for u < 1, and the
    // reciprocals' rounding (1e-16) is far below the 2^-32 margin.
    let (inv_m, inv_n) = (1.0 / m as f64, 1.0 / n as f64);
    // Canonical arrangement: cell (i, j) with i < m along x, j < n along y.
    for j in 0..n {
        for i in 0..m {
            let (u, v) = (bits(rng) as f64 * TWO_M32, bits(rng) as f64 * TWO_M32);
            p[j * m + i] = DVec2::new(
                (i as f64 + (j as f64 + u) * inv_n) * inv_m,
                (j as f64 + (i as f64 + v) * inv_m) * inv_n,
            );
        }
    }
    // Shuffle x among the samples of each column i (same coarse x cell), and y among those
    // of each row j.
    for i in 0..m {
        for j in (1..n).rev() {
            let k = below(bits(rng), j + 1);
            let (a, b) = (j * m + i, k * m + i);
            let t = p[a].x;
            p[a].x = p[b].x;
            p[b].x = t;
        }
    }
    for j in 0..n {
        for i in (1..m).rev() {
            let k = below(bits(rng), i + 1);
            let (a, b) = (j * m + i, j * m + k);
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
        let j = below(bits(rng), last + 1);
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

    /// [`resampling`] of an image of estimates (split into what the render keeps).
    fn resampling_of(
        img: &[PixelEstimate],
        w: usize,
        x: usize,
        y: usize,
        p: &RenderParams,
        mean: f64,
    ) -> Option<NearEdge> {
        let bounds: Vec<[f32; 2]> = img.iter().map(|e| [e.lo, e.hi]).collect();
        let seen: Vec<u32> = img.iter().map(|e| e.seen.packed()).collect();
        resampling(&bounds, &seen, w, img.len() / w.max(1), x, y, p, mean)
    }

    #[test]
    fn pixel_values_are_finite_and_not_negative() {
        // The guard of every pixel: NaN, infinities, a finite f64 beyond f32's range and
        // negative values become black (per pixel, or per channel for negatives).
        assert_eq!(pixel_value(DVec3::new(0.5, 2.0, 0.0)), [0.5, 2.0, 0.0]);
        assert_eq!(pixel_value(DVec3::new(-1.0, 2.0, -0.0)), [0.0, 2.0, 0.0]);
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e300] {
            assert_eq!(pixel_value(DVec3::new(1.0, bad, 1.0)), [0.0; 3], "{bad}");
        }
    }

    #[test]
    fn non_negative_sets_negative_and_nan_channels_to_zero() {
        let v = non_negative(DVec3::new(-2.0, f64::NAN, 3.0));
        assert_eq!(v, DVec3::new(0.0, 0.0, 3.0));
        assert_eq!(non_negative(DVec3::splat(-0.0)), DVec3::ZERO);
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
                assert_eq!(resampling_of(&img, w, x, y, &p, 0.5), None);
            }
        }
        // One bright pixel (an emitter's edge): it and its eight neighbours are near the
        // edge, to get 256 samples; a pixel two away is not.
        let mut img = flat(w, h, 0.5);
        img[w + 1] = px(16.0, 1);
        assert_eq!(resampling_of(&img, w, 0, 0, &p, 1.0), bright(256));
        assert_eq!(resampling_of(&img, w, 2, 2, &p, 1.0), bright(256));
        assert_eq!(resampling_of(&img, w, 3, 2, &p, 1.0), None);
        // With spp 32 the bright edge gets spp * factor.
        let p32 = RenderParams {
            spp: 32,
            ..p.clone()
        };
        assert_eq!(resampling_of(&img, w, 1, 1, &p32, 1.0), bright(512));
        // A dim geometric edge (contrast 4, above the floor): 16 samples at 1 spp, none
        // at 16 spp or more; below the floor, nothing.
        let mut img = flat(w, h, 0.1);
        img[2] = px(0.4, 2);
        assert_eq!(resampling_of(&img, w, 1, 1, &p, 0.2), dim);
        assert_eq!(resampling_of(&img, w, 1, 1, &p32, 0.2), None);
        assert_eq!(resampling_of(&img, w, 1, 1, &p, 10.0), None);
        // A zero neighbour (black background) is an infinite contrast, not a division.
        img[3] = px(0.0, u32::MAX);
        assert_eq!(resampling_of(&img, w, 3, 1, &p, 0.2), dim);
        // Contrast within one surface (noise of a traced glossy lobe) is no edge, bright
        // or not; on a mirror it may be one.
        let mut img = flat(w, h, 0.1);
        img[6] = px(16.0, 0);
        img[7] = px(0.4, 0);
        assert_eq!(resampling_of(&img, w, 1, 1, &p, 0.1), None);
        assert_eq!(resampling_of(&img, w, 2, 2, &p, 0.1), None);
        img[12].seen = Seen::Mixed;
        assert_eq!(resampling_of(&img, w, 2, 2, &p, 0.1), bright(256));
        // NaN samples trigger nothing.
        let mut img = flat(w, h, 0.1);
        img[6] = px(0.1, 1);
        img[6].lo = f32::NAN;
        img[6].hi = f32::NAN;
        assert_eq!(resampling_of(&img, w, 1, 1, &p, 0.1), None);
        // adaptive_factor 1 turns it all off.
        let off = RenderParams {
            adaptive_factor: 1,
            ..p.clone()
        };
        let mut img = flat(w, h, 0.5);
        img[0] = px(100.0, 1);
        assert_eq!(resampling_of(&img, w, 1, 1, &off, 0.5), None);
    }

    #[test]
    fn one_surface_around_is_what_the_seen_sets_say() {
        // Random images of a few surfaces, the background and mixed pixels: the quick test
        // on packed values says "one surface around" exactly where the pixel's and its
        // neighbours' sets of surfaces seen combine ([`Seen::and`]) to one surface, and
        // the row form ([`mixed_around_row`]) says the opposite; and it says so often
        // enough to matter, and not always.
        let mut rng = Rng::new(11, 0, 0);
        let (mut one, mut all) = (0, 0);
        for _ in 0..200 {
            let (w, h) = (
                1 + (rng.next_f64() * 9.0) as usize,
                1 + (rng.next_f64() * 9.0) as usize,
            );
            let img: Vec<Seen> = (0..w * h)
                .map(|_| {
                    let r = rng.next_f64();
                    if r < 0.05 {
                        Seen::Mixed
                    } else if r < 0.1 {
                        Seen::Surface(u32::MAX)
                    } else {
                        Seen::Surface((rng.next_f64() * 1.3) as u32)
                    }
                })
                .collect();
            let packed: Vec<u32> = img.iter().map(|e| e.packed()).collect();
            let mut mixed = Vec::new();
            for y in 0..h {
                // The row form says the same of every pixel of the row.
                mixed_around_row(&packed, w, h, y, &mut mixed);
                for (x, &m) in mixed.iter().enumerate() {
                    assert_eq!(
                        m == 1,
                        !one_surface_around(&packed, w, h, x, y),
                        "{x} {y} of {w}x{h}"
                    );
                }
                for x in 0..w {
                    let mut around = Seen::Nothing;
                    for yy in y.saturating_sub(1)..(y + 2).min(h) {
                        for xx in x.saturating_sub(1)..(x + 2).min(w) {
                            around = around.and(img[yy * w + xx]);
                        }
                    }
                    let quick = one_surface_around(&packed, w, h, x, y);
                    assert_eq!(quick, matches!(around, Seen::Surface(_)), "{x} {y}");
                    one += usize::from(quick);
                    all += 1;
                }
            }
        }
        assert!(one > 100 && one < all, "{one} of {all}");
    }

    #[test]
    fn multi_jitter_is_unbiased_when_the_count_is_not_a_product() {
        // Every sample must be uniform over the pixel: the share of samples in the top and
        // right tenths is 0.1 (it was 0.072 for y at 128 samples when the last ones were
        // dropped).
        let mut rng = Rng::new(9, 0, 0);
        for count in [3usize, 12, 128, 200, 512] {
            assert_tenths_hold_a_tenth(count, 4000, || multi_jitter(count, &mut rng));
        }
    }

    #[test]
    fn sobol_jitter_is_uniform_for_any_count() {
        // Every sample uniform over the pixel, whatever the count: the share of samples
        // in the top and right tenths is 0.1.
        let mut rng = Rng::new(9, 0, 0);
        let mut p = Vec::new();
        for count in [3usize, 12, 16, 128, 200, 256, 5000] {
            assert_tenths_hold_a_tenth(count, (400_000 / count).max(50), || {
                sobol_jitter_into(count, &mut rng, &mut p);
                p.clone()
            });
        }
    }

    /// Draws `pixels` pixels' sample positions (`draw`, `count` each, inside the unit
    /// square) and asserts that the top and right tenths of the square hold a tenth of
    /// them, within 0.005.
    fn assert_tenths_hold_a_tenth(
        count: usize,
        pixels: usize,
        mut draw: impl FnMut() -> Vec<DVec2>,
    ) {
        let (mut top, mut right, mut all) = (0usize, 0usize, 0usize);
        for _ in 0..pixels {
            let p = draw();
            assert_eq!(p.len(), count);
            for q in &p {
                assert!(q.x >= 0.0 && q.x < 1.0 && q.y >= 0.0 && q.y < 1.0);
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

    #[test]
    fn sobol_jitter_of_a_power_of_two_is_a_net() {
        // 2^m points: one in every elementary interval of every shape (2^a x 2^(m-a)
        // cells), for every shift; beyond the table too (the direct evaluation).
        let mut rng = Rng::new(5, 0, 0);
        let mut p = Vec::new();
        for m in [0u32, 1, 2, 4, 5, 8, 13] {
            let count = 1usize << m;
            for _ in 0..3 {
                sobol_jitter_into(count, &mut rng, &mut p);
                for a in 0..=m {
                    let (nx, ny) = (1usize << a, 1usize << (m - a));
                    let mut cells = vec![0u8; count];
                    for q in &p {
                        let (i, j) = ((q.x * nx as f64) as usize, (q.y * ny as f64) as usize);
                        cells[j * nx + i] += 1;
                    }
                    assert!(cells.iter().all(|&c| c == 1), "2^{m}, {nx} x {ny}");
                }
            }
        }
        assert_eq!(sobol_02_table()[4095], sobol_02(4095));
        assert_eq!(sobol_02(0), [0, 0]);
        assert_eq!(sobol_02(1), [1 << 31, 1 << 31]);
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
