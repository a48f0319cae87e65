//! Exact direct light: the irradiance that arrives straight from the lights, evaluated at a
//! grid's points instead of estimated from the hits that carried it.
//!
//! A planar polygon of uniform (Lambertian) radiance L gives, unoccluded, the closed form of
//! Lambert's polygon irradiance `E = L/2 sum_i theta_i (n . gamma_i)` over the edges of the
//! emitter's triangles, each triangle clipped first to the receiver's upper hemisphere (and
//! to the half-space of the triangle the point lies on, where a shading normal tilts it).
//! Shadow rays only estimate the fraction of that irradiance which arrives: the ratio of the
//! visible to the whole unoccluded integrand `cos cos_l / r^2` over the sample set below. The
//! ratio is 1 exactly where nothing occludes and 0 where everything does, so those points
//! get the closed form with no sampling error at all; it is bounded by 1, so the integrand's
//! `1/r^2` seen from the shared edge of two emitting faces (the furnace box) cannot spike,
//! where 32 point samples of `E` itself did. Only partly shadowed points carry a ratio
//! estimate's error (consistent, its bias of order 1/n).
//!
//! Other area lights (spheres, cylinders, discs) are estimated with the sample set itself:
//! `E(x) = int L cos(theta_x) cos(theta_y) / |x - y|^2 V(x, y) dA_y` over `n` points of the
//! light's triangulation (what the photon tracer emits from), a Hammersley set
//! `((j + 1/2) / n, phi_2(j))` whose first coordinate picks the triangle by area (and is then
//! reused inside it), rotated per grid point (Cranley-Patterson) by a shift drawn from the
//! point's own random stream, so that the estimate is deterministic for any thread count and
//! its residual error is uncorrelated noise rather than bands. A point light gives
//! `I cos / r^2`, a spot `I cos^e(axis angle) cos / r^2`, each with one shadow ray.
//!
//! The receiver's cosine is the shading normal's where its polygon has vertex normals (the
//! renderer shades with it), and the light must also lie in front of the triangle.
//!
//! Visibility is what the photons see: a blocker is any face that exists from the side the
//! ray meets it (the back of a one-sided surface is passed, as the tracer passes it). Glass
//! and mirrors block: light through them is not direct (their photons have scattered) and
//! stays in the density estimate.

#![expect(
    clippy::neg_cmp_op_on_partial_ord,
    reason = "NaN-safe guards: `!(x > 0.0)` is also true for NaN, `x <= 0.0` is not"
)]

use glam::{DVec2, DVec3};
use rayon::prelude::*;

use super::{ChartGroup, Reconstruction};
use crate::geom::rng::Rng;
use crate::material::Bsdf;
use crate::scene::Scene;
use crate::scene::accel::SceneAccel;
use crate::scene::light::LightKind;
use crate::scene::surface::Shape;

/// The triangulation of an emitting surface (what the photon tracer emits from), with the
/// cumulative fractions of its triangles' areas for picking a triangle by area. Shared by
/// exact direct light and the reference path tracer's next-event estimation.
pub struct EmitterTriangles {
    /// The emitting surface.
    pub surface: usize,
    /// Its triangles, world coordinates, m.
    pub tris: Vec<[DVec3; 3]>,
    /// Cumulative areas normalised to end at 1.
    pub cdf: Vec<f64>,
    /// Total area of the triangulation, m^2 (> 0).
    pub area: f64,
}

impl EmitterTriangles {
    /// The triangles of `surface` in `accel`; `None` when they have no (finite) area.
    pub fn new(accel: &SceneAccel, surface: usize) -> Option<Self> {
        let tris: Vec<[DVec3; 3]> = accel
            .surface_triangles(surface)
            .map(|t| accel.triangle(t))
            .collect();
        let mut cdf = Vec::with_capacity(tris.len());
        let mut area = 0.0;
        for t in &tris {
            area += 0.5 * (t[1] - t[0]).cross(t[2] - t[0]).length();
            cdf.push(area);
        }
        // Guard: an f32 triangulation of zero area cannot be sampled by area.
        if !(area > 0.0 && area.is_finite()) {
            return None;
        }
        for c in &mut cdf {
            *c /= area;
        }
        Some(EmitterTriangles {
            surface,
            tris,
            cdf,
            area,
        })
    }

    /// The triangle picked by `u` in [0, 1) (by area), and `u` rescaled to a fresh uniform
    /// inside that triangle's span.
    pub fn pick(&self, u: f64) -> (usize, f64) {
        let t = self
            .cdf
            .partition_point(|&c| c <= u)
            .min(self.tris.len() - 1);
        let lo = if t == 0 { 0.0 } else { self.cdf[t - 1] };
        let span = self.cdf[t] - lo;
        // Guard: a zero-area triangle is never picked (its span is empty), but rounding may
        // pick it at its edge: its point is then its corner.
        let ut = if span > 0.0 {
            ((u - lo) / span).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (t, ut)
    }

    /// The point of triangle `t` at uniform coordinates `(u, w)` (area-uniform: the square
    /// root warp).
    pub fn point(&self, t: usize, u: f64, w: f64) -> DVec3 {
        let tri = self.tris[t];
        let su = u.sqrt();
        let (w1, w2) = (su * (1.0 - w), su * w);
        tri[0] * (1.0 - w1 - w2) + tri[1] * w1 + tri[2] * w2
    }

    /// The geometric (unnormalised) normal of triangle `t`.
    pub fn triangle_normal(&self, t: usize) -> DVec3 {
        let tri = self.tris[t];
        (tri[1] - tri[0]).cross(tri[2] - tri[0])
    }
}

/// `true` when nothing that exists from the side the ray meets lies on the segment from
/// `from` to `to` (both already off their surfaces), ignoring `eps` at both ends. `bsdfs`
/// are the scene's materials' (a face exists from a side when its BSDF does there).
pub fn segment_visible(
    scene: &Scene,
    accel: &SceneAccel,
    bsdfs: &[Bsdf],
    from: DVec3,
    to: DVec3,
    eps: f64,
) -> bool {
    let v = to - from;
    let dist = v.length();
    // Guard: coincident points see each other; the direction needs dist > 0.
    if !(dist > 2.0 * eps) {
        return true;
    }
    let d = v / dist;
    if !accel.occluded(from, d, eps, dist - eps) {
        return true;
    }
    // Something is in the way: visible only if every blocker is a non-existent back.
    let mut o = from;
    for _ in 0..64 {
        let rest = (to - o).dot(d) - eps;
        if rest <= eps {
            return true;
        }
        let Some(h) = accel.closest_hit(scene, o, d, eps, rest) else {
            return true;
        };
        let m = scene.surfaces[h.surface as usize].material as usize;
        if bsdfs[m].exists_from(h.front) {
            return false;
        }
        o = accel.offset_from(&h, d);
    }
    false
}

/// Most vertices a triangle clipped by two planes can have.
const MAX_CLIPPED: usize = 5;

/// The part of the polygon `poly[..k]` (points relative to the receiver) with `r . m >= 0`
/// (Sutherland-Hodgman against a plane through the receiver).
fn clip(poly: &[DVec3; MAX_CLIPPED], k: usize, m: DVec3) -> ([DVec3; MAX_CLIPPED], usize) {
    let mut out = [DVec3::ZERO; MAX_CLIPPED];
    let mut n = 0;
    for i in 0..k {
        let (a, b) = (poly[i], poly[(i + 1) % k]);
        let (da, db) = (a.dot(m), b.dot(m));
        if da >= 0.0 && n < MAX_CLIPPED {
            out[n] = a;
            n += 1;
        }
        if (da >= 0.0) != (db >= 0.0) && n < MAX_CLIPPED {
            // Guard: the signs differ, so da - db is not zero.
            let t = da / (da - db);
            out[n] = a + (b - a) * t;
            n += 1;
        }
    }
    (out, n)
}

/// Lambert's formula: the projected solid angle `int cos_n d omega` of the polygon
/// `poly[..k]` (relative to the receiver, in its upper hemisphere of `n`),
/// `1/2 |sum_i theta_i (n . gamma_i)|`, `gamma_i` the unit normal of the plane through the
/// receiver and edge i, `theta_i` the angle the edge subtends.
fn projected_solid_angle(poly: &[DVec3; MAX_CLIPPED], k: usize, n: DVec3) -> f64 {
    let mut sum = 0.0;
    for i in 0..k {
        let (a, b) = (poly[i], poly[(i + 1) % k]);
        let c = a.cross(b);
        let cl = c.length();
        // Guard: a collinear edge (or a vertex at the receiver) subtends no area.
        if !(cl > 0.0) {
            continue;
        }
        sum += cl.atan2(a.dot(b)) * n.dot(c) / cl;
    }
    0.5 * sum.abs()
}

/// One light prepared for shadow rays.
enum LightShape {
    /// An emitting surface's triangles; `plane` is the front normal of a planar polygon
    /// (the closed form applies), `None` for other shapes (sampled).
    Area {
        tris: EmitterTriangles,
        radiance: DVec3,
        two_sided: bool,
        plane: Option<DVec3>,
    },
    Point {
        position: DVec3,
        intensity: DVec3,
    },
    Spot {
        position: DVec3,
        axis: DVec3,
        intensity: DVec3,
        cos_cutoff: f64,
        exponent: f64,
    },
    /// Nothing to sample (no area, no power).
    None,
}

/// A point of a surface side where direct light is evaluated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfacePoint {
    /// On the surface's triangles, metres.
    pub p: DVec3,
    /// The side's unit shading normal (the cosine of the irradiance): the interpolated
    /// vertex normal where the polygon has them, else the surface's normal.
    pub n: DVec3,
    /// The normal of the triangle under `p`, turned to `n`'s side (the ray offsets).
    pub ng: DVec3,
}

/// The scene's lights, prepared for [`DirectLighting::irradiance`].
pub struct DirectLighting<'a> {
    scene: &'a Scene,
    accel: &'a SceneAccel,
    bsdfs: Vec<Bsdf>,
    lights: Vec<LightShape>,
    /// The planes of the polygon lights: front normal, its offset `n . q` and sidedness.
    planes: Vec<(DVec3, f64, bool)>,
    /// Scene-relative length: shadow rays start this far off the surface and stop this far
    /// before the light (1e-6 of the bounding box's diagonal).
    eps: f64,
}

/// Radical inverse in base 2 of `j` (the Hammersley set's second coordinate).
fn radical_inverse_2(j: u32) -> f64 {
    f64::from(j.reverse_bits()) * (1.0 / 4_294_967_296.0)
}

impl<'a> DirectLighting<'a> {
    /// Prepares every light of `scene`.
    pub fn new(scene: &'a Scene, accel: &'a SceneAccel) -> Self {
        let lights: Vec<LightShape> = scene
            .lights
            .iter()
            .map(|l| match &l.kind {
                LightKind::Area { surface } => {
                    let s = *surface as usize;
                    let Some(tris) = EmitterTriangles::new(accel, s) else {
                        return LightShape::None;
                    };
                    let m = scene.material_of(s);
                    let shape = &scene.surfaces[s].shape;
                    let plane = matches!(shape, Shape::Polygon(_)).then(|| {
                        let fr = accel.frame(s);
                        shape.normal_at_in(fr, shape.uv_of_in(fr, tris.tris[0][0]))
                    });
                    LightShape::Area {
                        tris,
                        radiance: m.emission,
                        two_sided: m.two_sided,
                        plane: plane.filter(|n| n.is_finite() && n.length_squared() > 0.5),
                    }
                }
                LightKind::Point {
                    position,
                    intensity,
                } => LightShape::Point {
                    position: *position,
                    intensity: *intensity,
                },
                LightKind::Spot {
                    position,
                    direction,
                    intensity,
                    cutoff_deg,
                    exponent,
                } => LightShape::Spot {
                    position: *position,
                    axis: *direction,
                    intensity: *intensity,
                    cos_cutoff: cutoff_deg.to_radians().cos(),
                    exponent: exponent.max(0.0),
                },
            })
            .collect();
        let planes = lights
            .iter()
            .filter_map(|l| match l {
                LightShape::Area {
                    tris,
                    plane: Some(n),
                    two_sided,
                    ..
                } => Some((*n, n.dot(tris.tris[0][0]), *two_sided)),
                _ => None,
            })
            .collect();
        let diag = scene.bbox().map_or(0.0, |(lo, hi)| (hi - lo).length());
        DirectLighting {
            scene,
            accel,
            bsdfs: scene.materials.iter().map(Bsdf::new).collect(),
            lights,
            planes,
            eps: if diag.is_finite() && diag > 0.0 {
                1e-6 * diag
            } else {
                1e-9
            },
        }
    }

    fn visible(&self, from: DVec3, to: DVec3) -> bool {
        segment_visible(self.scene, self.accel, &self.bsdfs, from, to, self.eps)
    }

    /// The point of `members`' triangulation (what rays and photons meet) nearest along the
    /// normal `n` to the chart's point `p`, within 1% of the scene's size, with its triangle
    /// normal and shading normal turned to `n`'s side: a polygon that is not quite planar
    /// (the Cornell box's walls) has its chart's plane up to a few units behind its
    /// triangles, where shadow rays would start inside the wall. `(p, n)` itself where no
    /// member is met.
    pub fn on_surface(&self, members: &[u32], p: DVec3, n: DVec3) -> SurfacePoint {
        let reach = 1e4 * self.eps;
        let mut o = p - n * reach;
        for _ in 0..16 {
            let rest = reach - (o - p).dot(n);
            if rest <= 0.0 {
                break;
            }
            let Some(h) = self.accel.closest_hit(self.scene, o, n, 0.0, reach + rest) else {
                break;
            };
            if (h.point - p).dot(n) > reach {
                break;
            }
            if members.contains(&h.surface) {
                let side = if h.normal.dot(n) < 0.0 { -1.0 } else { 1.0 };
                let ng = h.triangle_normal;
                let ng = if ng.dot(n) < 0.0 { -ng } else { ng };
                // The shading normal where it stays in front of the triangle (as the
                // accelerator gives it); the side's normal otherwise.
                let ns = side * h.shading_normal;
                return SurfacePoint {
                    p: h.point,
                    n: if ns.dot(ng) > 0.0 { ns } else { n },
                    ng,
                };
            }
            o = self.accel.offset_from(&h, n);
        }
        SurfacePoint { p, n, ng: n }
    }

    /// Unoccluded projected solid angle of a planar emitter's triangles (front normal
    /// `plane`) seen from `at`; 0 from behind a one-sided emitter.
    fn closed_form(
        &self,
        tris: &EmitterTriangles,
        plane: DVec3,
        two_sided: bool,
        at: &SurfacePoint,
    ) -> f64 {
        // A receiver in the plane of a polygon light (the furnace box's shared edges and
        // corners) is moved `eps` to that light's emitting side, for every such plane at
        // once: the formula's limit from inside, where edges through the receiver would
        // otherwise have no plane, and a corner would see each wall from its own side.
        let mut p = at.p;
        for (nl, offset, two) in &self.planes {
            let s = at.p.dot(*nl) - offset;
            if s.abs() < self.eps {
                p += *nl * if *two && s < 0.0 { -self.eps } else { self.eps };
            }
        }
        let s = (p - tris.tris[0][0]).dot(plane);
        if !two_sided && !(s > 0.0) {
            return 0.0;
        }
        let tilted = at.n.dot(at.ng) < 1.0 - 1e-12;
        let mut total = 0.0;
        for tri in &tris.tris {
            let mut poly = [DVec3::ZERO; MAX_CLIPPED];
            for (q, v) in poly.iter_mut().zip(tri) {
                *q = *v - p;
            }
            let (poly, k) = clip(&poly, 3, at.n);
            let (poly, k) = if tilted {
                clip(&poly, k, at.ng)
            } else {
                (poly, k)
            };
            if k >= 3 {
                total += projected_solid_angle(&poly, k, at.n);
            }
        }
        total
    }

    /// Direct irradiance from light `light` (at its stored power) at surface point `at`
    /// (its normal toward the side's half-space), W/m^2 per channel, with `samples` shadow
    /// rays toward an area light. `key` names the point's random stream (seed, stream,
    /// index) for its rotation of the sample set.
    pub fn irradiance(
        &self,
        light: usize,
        at: &SurfacePoint,
        samples: u32,
        key: (u64, u64, u64),
    ) -> DVec3 {
        let (p, n) = (at.p, at.n);
        let toward = |q: DVec3| {
            let v = q - p;
            let d2 = v.length_squared();
            // Guard: a point on the light's position receives nothing defined.
            if !(d2 > 0.0 && d2.is_finite()) {
                return None;
            }
            // Guard: d2 > 0, so the root is positive.
            let d = v / d2.sqrt();
            let cos = d.dot(n);
            // The light must also be in front of the triangle the point lies on.
            (cos > 0.0 && d.dot(at.ng) > 0.0).then_some((d, d2, cos))
        };
        let from = |d: DVec3| self.accel.offset_origin(p, at.ng, d) + at.ng * self.eps;
        match &self.lights[light] {
            LightShape::None => DVec3::ZERO,
            LightShape::Point {
                position,
                intensity,
            } => match toward(*position) {
                Some((d, d2, cos)) if self.visible(from(d), *position) => *intensity * (cos / d2),
                _ => DVec3::ZERO,
            },
            LightShape::Spot {
                position,
                axis,
                intensity,
                cos_cutoff,
                exponent,
            } => match toward(*position) {
                Some((d, d2, cos)) => {
                    let c = (-d).dot(*axis);
                    if c < *cos_cutoff || c <= 0.0 || !self.visible(from(d), *position) {
                        DVec3::ZERO
                    } else {
                        *intensity * (c.powf(*exponent) * cos / d2)
                    }
                }
                None => DVec3::ZERO,
            },
            LightShape::Area {
                tris,
                radiance,
                two_sided,
                plane,
            } => {
                let closed = plane.map(|pl| self.closed_form(tris, pl, *two_sided, at));
                if closed == Some(0.0) {
                    return DVec3::ZERO;
                }
                let mut rng = Rng::new(key.0, key.1, key.2);
                let shift = rng.next_2d_f64();
                let shape = &self.scene.surfaces[tris.surface].shape;
                let fr = self.accel.frame(tris.surface);
                let samples = samples.max(1);
                // Sums of the unoccluded and of the visible integrand.
                let (mut all, mut seen) = (0.0, 0.0);
                for j in 0..samples {
                    let u = ((f64::from(j) + 0.5) / f64::from(samples) + shift.x).fract();
                    let w = (radical_inverse_2(j) + shift.y).fract();
                    let (t, ut) = tris.pick(u);
                    let q = tris.point(t, ut, w);
                    let Some((d, d2, cos)) = toward(q) else {
                        continue;
                    };
                    let nl = plane.unwrap_or_else(|| shape.normal_at_in(fr, shape.uv_of_in(fr, q)));
                    let cos_l = -d.dot(nl);
                    // The face toward p must emit.
                    let cos_l = if *two_sided { cos_l.abs() } else { cos_l };
                    if !(cos_l > 0.0) {
                        continue;
                    }
                    let f = cos * cos_l / d2;
                    all += f;
                    let to = self.accel.offset_origin(q, tris.triangle_normal(t), -d);
                    if self.visible(from(d), to) {
                        seen += f;
                    }
                }
                match closed {
                    // Guard: no sample met the clipped emitter (a sliver below the sample
                    // set's resolution): its visibility is unknown and its irradiance
                    // small; the closed form stands.
                    Some(c) if !(all > 0.0) => *radiance * c,
                    Some(c) => *radiance * (c * (seen / all).clamp(0.0, 1.0)),
                    None => *radiance * (seen * tris.area / f64::from(samples)),
                }
            }
        }
    }

    /// Lights in the scene.
    pub fn len(&self) -> usize {
        self.lights.len()
    }

    /// `true` without lights.
    pub fn is_empty(&self) -> bool {
        self.lights.is_empty()
    }
}

/// The world point and side normal of a group chart point: a one-member group's grid lies
/// in that surface's own chart (as [`super::reconstruct_irradiance`] reconstructs it), a
/// larger group's in the plane frame (its normal negated for the back).
pub fn point_and_normal(
    scene: &Scene,
    group: &ChartGroup,
    uv: DVec2,
    front: bool,
) -> (DVec3, DVec3) {
    let (p, n) = if group.surfaces.len() == 1 {
        let shape = &scene.surfaces[group.surfaces[0] as usize].shape;
        (shape.point_at(uv), shape.normal_at(uv))
    } else {
        (group.point_at(scene, uv), group.frame.z)
    };
    (p, if front { n } else { -n })
}

/// Seed-independent stream of the direct-light rotations (no photon stream reaches it).
const DIRECT_STREAM: u64 = 0xD1EC_7000_0000_0000;

/// What one solve's exact direct light needs beside a side's reconstruction.
pub struct DirectPass<'a> {
    /// The scene's lights, prepared.
    pub lighting: &'a DirectLighting<'a>,
    /// Per light: its scale factor (relighting), 1 where absent.
    pub light_scale: &'a [f64],
    /// The solve's seed (the sample sets' rotations).
    pub seed: u64,
    /// Shadow rays per light and grid point toward an area light.
    pub samples: u32,
}

impl DirectPass<'_> {
    /// Adds exact direct irradiance to side `front` of group `group` (index `g`): at every
    /// grid point inside the surface with [`DirectLighting::irradiance`] (each light at its
    /// power and scale factor), copied from the nearest inside point to the points off it
    /// (which only steer interpolation at the border). Without a grid, `direct_mean` (the
    /// mean of the side's direct hits) stands in, as the density estimate's mean does.
    pub fn add_to(
        &self,
        scene: &Scene,
        group: &ChartGroup,
        g: usize,
        front: bool,
        direct_mean: DVec3,
        rec: &mut Reconstruction,
    ) {
        let Some(grid) = rec.grid.as_mut() else {
            rec.mean_irradiance += direct_mean;
            return;
        };
        let lighting = self.lighting;
        let (nu, nv) = (grid.nu, grid.nv);
        let stream = DIRECT_STREAM + 2 * g as u64 + u64::from(!front);
        let inside = &grid.inside;
        let bounds = grid.bounds;
        let spacing = grid.spacing();
        let values: Vec<DVec3> = (0..nu * nv)
            .into_par_iter()
            .map(|k| {
                if !inside[k] {
                    return DVec3::ZERO;
                }
                let (i, j) = (k % nu, k / nu);
                let uv = bounds.min + DVec2::new(i as f64, j as f64) * spacing;
                let (p, n) = point_and_normal(scene, group, uv, front);
                let at = lighting.on_surface(&group.surfaces, p, n);
                (0..lighting.len())
                    .map(|l| {
                        lighting.irradiance(l, &at, self.samples, (self.seed, stream, k as u64))
                            * self.light_scale.get(l).copied().unwrap_or(1.0)
                    })
                    .sum()
            })
            .collect();
        let values = fill_outside(&values, inside, nu, nv);
        // The split-half error is the density estimate's (the direct part is the same in
        // both halves): relative to E, it shrinks by the density part's share of E.
        let channel_sum = |grid: &crate::pipeline::grid::Grid| -> f64 {
            grid.values
                .iter()
                .zip(&grid.inside)
                .filter(|(_, inside)| **inside)
                .map(|(x, _)| f64::from(x[0]) + f64::from(x[1]) + f64::from(x[2]))
                .sum()
        };
        let density_sum = channel_sum(grid);
        let (mut sum, mut count) = (DVec3::ZERO, 0usize);
        for (k, v) in values.iter().enumerate() {
            if inside[k] {
                sum += *v;
                count += 1;
            }
            let x = &mut grid.values[k];
            for c in 0..3 {
                // Guard: a non-finite direct value never reaches a stored grid.
                let e = if v[c].is_finite() { v[c] } else { 0.0 };
                x[c] = (f64::from(x[c]) + e) as f32;
            }
        }
        let total_sum = channel_sum(grid);
        if let Some(sh) = rec.split_half.as_mut() {
            // Guard: a black total (or a non-finite one) keeps the density's estimate.
            let share = density_sum / total_sum;
            if total_sum > 0.0 && share.is_finite() {
                sh.rel_std_error *= share;
            }
        }
        // The grid's mean over its inside points; the hits' mean where none is inside.
        rec.mean_irradiance += if count > 0 {
            sum / count as f64
        } else {
            direct_mean
        };
    }
}

/// `values` with every point off the surface set to its nearest inside point's (grid
/// steps, breadth first from all inside points in index order: deterministic).
pub fn fill_outside(values: &[DVec3], inside: &[bool], nu: usize, nv: usize) -> Vec<DVec3> {
    let mut out = values.to_vec();
    let mut seen: Vec<bool> = inside.to_vec();
    let mut queue: std::collections::VecDeque<usize> =
        (0..nu * nv).filter(|&k| inside[k]).collect();
    while let Some(k) = queue.pop_front() {
        let (i, j) = (k % nu, k / nu);
        let mut next = |m: usize| {
            if !seen[m] {
                seen[m] = true;
                out[m] = out[k];
                queue.push_back(m);
            }
        };
        if i > 0 {
            next(k - 1);
        }
        if i + 1 < nu {
            next(k + 1);
        }
        if j > 0 {
            next(k - nu);
        }
        if j + 1 < nv {
            next(k + nu);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(z: f64, half: f64) -> [DVec3; MAX_CLIPPED] {
        let mut p = [DVec3::ZERO; MAX_CLIPPED];
        p[..4].copy_from_slice(&[
            DVec3::new(-half, -half, z),
            DVec3::new(half, -half, z),
            DVec3::new(half, half, z),
            DVec3::new(-half, half, z),
        ]);
        p
    }

    #[test]
    fn lambert_formula_gives_a_whole_hemisphere_and_a_unit_square_on_axis() {
        // A huge square above the receiver fills the hemisphere: pi.
        let big = square(1.0, 1e6);
        let e = projected_solid_angle(&big, 4, DVec3::Z);
        assert!((e - std::f64::consts::PI).abs() < 1e-5, "{e}");
        // A square of side 2a at height h on axis: 4 * (a/sqrt(a^2+h^2)) atan(a/sqrt(a^2+h^2))
        // (the closed form of a rectangle, corner at the axis, times four).
        let (a, h) = (0.5, 1.0f64);
        let sq = square(h, a);
        let r = (a * a + h * h).sqrt();
        let want = 4.0 * 0.5 * (2.0 * (a / r) * (a / r).atan());
        let got = projected_solid_angle(&sq, 4, DVec3::Z);
        assert!((got - want).abs() < 1e-12, "{got} {want}");
    }

    #[test]
    fn clipping_to_the_upper_hemisphere_keeps_half_of_a_vertical_wall() {
        // A wall x = 1 from y, z in [-1, 1]: the upper half (z >= 0) is what the receiver's
        // hemisphere keeps, and its projected solid angle is half the whole wall's with
        // normal +x.
        let mut wall = [DVec3::ZERO; MAX_CLIPPED];
        wall[..4].copy_from_slice(&[
            DVec3::new(1.0, -1.0, -1.0),
            DVec3::new(1.0, 1.0, -1.0),
            DVec3::new(1.0, 1.0, 1.0),
            DVec3::new(1.0, -1.0, 1.0),
        ]);
        let (upper, k) = clip(&wall, 4, DVec3::Z);
        assert_eq!(k, 4);
        assert!(upper[..k].iter().all(|v| v.z >= 0.0));
        let tilted = DVec3::new(1.0, 0.0, 1.0).normalize();
        let whole_x = projected_solid_angle(&wall, 4, DVec3::X);
        let half_x = projected_solid_angle(&upper, k, DVec3::X);
        assert!((2.0 * half_x - whole_x).abs() < 1e-12, "{half_x} {whole_x}");
        assert!(projected_solid_angle(&upper, k, tilted) > 0.0);
    }

    #[test]
    fn fill_outside_copies_the_nearest_inside_value() {
        let inside = [false, true, false, false];
        let values = [DVec3::ZERO, DVec3::ONE, DVec3::ZERO, DVec3::ZERO];
        let out = fill_outside(&values, &inside, 2, 2);
        assert!(out.iter().all(|v| *v == DVec3::ONE));
    }
}
