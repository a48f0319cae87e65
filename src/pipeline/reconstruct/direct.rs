//! Exact direct light: the irradiance that arrives straight from the lights, evaluated with
//! shadow rays at a grid's points instead of estimated from the hits that carried it.
//!
//! For an area light of radiance L (the triangulation the photon tracer emits from),
//! `E(x) = int L cos(theta_x) cos(theta_y) / |x - y|^2 V(x, y) dA_y`, estimated with a set of
//! `n` points over the light's area: a Hammersley set `((j + 1/2) / n, phi_2(j))` whose first
//! coordinate picks the triangle by area (and is then reused inside it), rotated per grid
//! point (Cranley-Patterson) by a shift drawn from the point's own random stream, so that the
//! estimate is deterministic for any thread count and its residual error is uncorrelated
//! noise of a few tenths of a percent rather than bands. A point light gives `I cos / r^2`,
//! a spot `I cos^e(axis angle) cos / r^2`, each with one shadow ray.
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

use crate::geom::rng::Rng;
use crate::material::Bsdf;
use crate::scene::Scene;
use crate::scene::accel::SceneAccel;
use crate::scene::light::LightKind;

/// One light prepared for shadow rays.
enum LightShape {
    /// Triangles of an emitting surface with the cumulative fractions of their areas.
    Area {
        surface: usize,
        tris: Vec<[DVec3; 3]>,
        cdf: Vec<f64>,
        area: f64,
        radiance: DVec3,
        two_sided: bool,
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
    /// The side's unit normal (the cosine of the irradiance).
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
        let lights = scene
            .lights
            .iter()
            .map(|l| match &l.kind {
                LightKind::Area { surface } => {
                    let s = *surface as usize;
                    let tris: Vec<[DVec3; 3]> = accel
                        .surface_triangles(s)
                        .map(|t| accel.triangle(t))
                        .collect();
                    let mut cdf = Vec::with_capacity(tris.len());
                    let mut area = 0.0;
                    for t in &tris {
                        area += 0.5 * (t[1] - t[0]).cross(t[2] - t[0]).length();
                        cdf.push(area);
                    }
                    // Guard: a triangulation without area cannot be sampled.
                    if !(area > 0.0 && area.is_finite()) {
                        return LightShape::None;
                    }
                    for c in &mut cdf {
                        *c /= area;
                    }
                    let m = scene.material_of(s);
                    LightShape::Area {
                        surface: s,
                        tris,
                        cdf,
                        area,
                        radiance: m.emission,
                        two_sided: m.two_sided,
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
        let diag = scene.bbox().map_or(0.0, |(lo, hi)| (hi - lo).length());
        DirectLighting {
            scene,
            accel,
            bsdfs: scene.materials.iter().map(Bsdf::new).collect(),
            lights,
            eps: if diag.is_finite() && diag > 0.0 {
                1e-6 * diag
            } else {
                1e-9
            },
        }
    }

    /// `true` when nothing that exists from the side the ray meets lies on the segment
    /// from `from` to `to` (both already off their surfaces).
    fn visible(&self, from: DVec3, to: DVec3) -> bool {
        let v = to - from;
        let dist = v.length();
        // Guard: coincident points see each other; the direction needs dist > 0.
        if !(dist > 2.0 * self.eps) {
            return true;
        }
        let d = v / dist;
        if !self.accel.occluded(from, d, self.eps, dist - self.eps) {
            return true;
        }
        let mut o = from;
        for _ in 0..64 {
            let rest = (to - o).dot(d) - self.eps;
            if rest <= self.eps {
                return true;
            }
            let Some(h) = self.accel.closest_hit(self.scene, o, d, self.eps, rest) else {
                return true;
            };
            let m = self.scene.surfaces[h.surface as usize].material as usize;
            if self.bsdfs[m].exists_from(h.front) {
                return false;
            }
            o = self.accel.offset_from(&h, d);
        }
        false
    }

    /// The point of `members`' triangulation (what rays and photons meet) nearest along the
    /// normal `n` to the chart's point `p`, within 1% of the scene's size, with its triangle
    /// normal turned to `n`'s side: a polygon that is not quite planar (the Cornell box's
    /// walls) has its chart's plane up to a few units behind its triangles, where shadow
    /// rays would start inside the wall. `(p, n)` itself where no member is met.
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
                let ng = h.triangle_normal;
                return SurfacePoint {
                    p: h.point,
                    n,
                    ng: if ng.dot(n) < 0.0 { -ng } else { ng },
                };
            }
            o = self.accel.offset_from(&h, n);
        }
        SurfacePoint { p, n, ng: n }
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
                surface,
                tris,
                cdf,
                area,
                radiance,
                two_sided,
            } => {
                let mut rng = Rng::new(key.0, key.1, key.2);
                let shift = rng.next_2d_f64();
                let shape = &self.scene.surfaces[*surface].shape;
                let fr = self.accel.frame(*surface);
                let samples = samples.max(1);
                let mut sum = 0.0;
                for j in 0..samples {
                    let u = ((f64::from(j) + 0.5) / f64::from(samples) + shift.x).fract();
                    let w = (radical_inverse_2(j) + shift.y).fract();
                    // The triangle by area, and u rescaled to a fresh uniform inside it.
                    let t = cdf.partition_point(|&c| c <= u).min(tris.len() - 1);
                    let lo = if t == 0 { 0.0 } else { cdf[t - 1] };
                    let span = cdf[t] - lo;
                    // Guard: a zero-area triangle is never picked (its span is empty), but
                    // rounding may pick it at its edge: its point is then its corner.
                    let ut = if span > 0.0 {
                        ((u - lo) / span).clamp(0.0, 1.0)
                    } else {
                        0.0
                    };
                    let tri = tris[t];
                    let su = ut.sqrt();
                    let (w1, w2) = (su * (1.0 - w), su * w);
                    let q = tri[0] * (1.0 - w1 - w2) + tri[1] * w1 + tri[2] * w2;
                    let Some((d, d2, cos)) = toward(q) else {
                        continue;
                    };
                    let nl = shape.normal_at_in(fr, shape.uv_of_in(fr, q));
                    let cos_l = -d.dot(nl);
                    // The face toward p must emit.
                    let cos_l = if *two_sided { cos_l.abs() } else { cos_l };
                    if !(cos_l > 0.0) {
                        continue;
                    }
                    let ng = (tri[1] - tri[0]).cross(tri[2] - tri[0]);
                    let to = self.accel.offset_origin(q, ng, -d);
                    if self.visible(from(d), to) {
                        sum += cos * cos_l / d2;
                    }
                }
                *radiance * (sum * area / f64::from(samples))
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
    group: &super::ChartGroup,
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
