//! Emission: where and in which direction a light's photon starts (paper §2.1).
//!
//! * Area lights: a point uniform by area over the surface's triangulation (the same
//!   triangles the rays hit, so the start point lies on the traced geometry), direction
//!   cosine-distributed about the exact normal, on the front, or on a side chosen with
//!   probability 1/2 for a two-sided emitter (whose power counts both faces).
//! * Point lights: uniform over the sphere.
//! * Spot lights: `cos^e` about the axis inside the cutoff cone, sampled exactly.
//!
//! Every sample has weight 1: the photon carries `Phi_i / m_i` (PAPER-NOTES.md formula 1).

use std::f64::consts::TAU;

use glam::{DVec2, DVec3};

use crate::geom::frame::Frame;
use crate::geom::rng::Rng;
use crate::geom::sampling::{square_to_cosine_hemisphere, square_to_uniform_sphere};
use crate::scene::accel::SceneAccel;
use crate::scene::surface::{ChartFrame, Shape};
use crate::scene::{LightKind, Scene};

/// A photon's start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmittedPhoton {
    /// Start point, metres.
    pub origin: DVec3,
    /// Unit direction of flight (within rounding).
    pub dir: DVec3,
    /// For area lights: the emitting triangle's unit normal on the emitting side (for the
    /// self-intersection offset); `None` for point and spot lights.
    pub offset_normal: Option<DVec3>,
}

/// Per-light sampling tables, built once per trace.
#[derive(Debug, Clone)]
pub struct Emitter {
    kind: EmitterKind,
}

#[derive(Debug, Clone)]
#[expect(
    clippy::large_enum_variant,
    reason = "One emitter per light: the size of the flat emitter's prepared frames does not matter"
)]
enum EmitterKind {
    Area {
        surface: usize,
        two_sided: bool,
        /// Triangles (world, f64) and their cumulative areas, normalised to end at 1.
        tris: Vec<[DVec3; 3]>,
        cdf: Vec<f64>,
        frame: ChartFrame,
        /// Per triangle: its unit geometric normal (zero for a degenerate one), made once
        /// (per photon, its cross product and normalisation were a tenth of emission).
        normals: Vec<DVec3>,
        /// For a flat emitter (polygon, ring): the emission frames of its front and back,
        /// `Frame::from_normal(z)` and of `-z`, made once.
        flat_frames: Option<[Frame; 2]>,
    },
    Point {
        position: DVec3,
    },
    Spot {
        position: DVec3,
        frame: Frame,
        cos_cutoff: f64,
        exponent: f64,
    },
}

impl Emitter {
    /// Builds the sampler of light `light` of `scene`, using `accel`'s triangulation.
    pub fn new(scene: &Scene, accel: &SceneAccel, light: usize) -> Emitter {
        let kind = match &scene.lights[light].kind {
            LightKind::Area { surface } => {
                let s = *surface as usize;
                let tris: Vec<[DVec3; 3]> = accel
                    .surface_triangles(s)
                    .map(|i| accel.triangle(i))
                    .collect();
                let mut cdf = Vec::with_capacity(tris.len());
                let mut total = 0.0;
                for t in &tris {
                    total += 0.5 * (t[1] - t[0]).cross(t[2] - t[0]).length();
                    cdf.push(total);
                }
                // Guard: a surface always has positive area, but its f32 triangulation
                // could round to zero; then sampling falls back to the first triangle.
                if total > 0.0 {
                    for c in &mut cdf {
                        *c /= total;
                    }
                }
                let frame = *accel.frame(s);
                let normals = tris
                    .iter()
                    .map(|t| (t[1] - t[0]).cross(t[2] - t[0]).normalize_or_zero())
                    .collect();
                let flat_frames = matches!(
                    scene.surfaces[s].shape,
                    Shape::Polygon(_) | Shape::Ring { .. }
                )
                .then(|| [Frame::from_normal(frame.z), Frame::from_normal(-frame.z)]);
                EmitterKind::Area {
                    surface: s,
                    two_sided: scene.material_of(s).two_sided,
                    tris,
                    cdf,
                    frame,
                    normals,
                    flat_frames,
                }
            }
            LightKind::Point { position, .. } => EmitterKind::Point {
                position: *position,
            },
            LightKind::Spot {
                position,
                direction,
                cutoff_deg,
                exponent,
                ..
            } => EmitterKind::Spot {
                position: *position,
                frame: Frame::from_normal(*direction),
                cos_cutoff: cutoff_deg.to_radians().cos(),
                exponent: exponent.max(0.0),
            },
        };
        Emitter { kind }
    }

    /// Samples a start point and direction from `rng`.
    pub fn sample(&self, scene: &Scene, rng: &mut Rng) -> Option<EmittedPhoton> {
        let u = [
            rng.next_f64(),
            rng.next_f64(),
            rng.next_f64(),
            rng.next_f64(),
            rng.next_f64(),
            rng.next_f64(),
        ];
        self.sample_from(scene, &u)
    }

    /// Samples a start point and direction from six numbers in [0, 1): triangle choice,
    /// position (2), side, direction (2). Point and spot lights use the last two only.
    #[inline(always)]
    pub fn sample_from(&self, scene: &Scene, u: &[f64; 6]) -> Option<EmittedPhoton> {
        match &self.kind {
            EmitterKind::Area {
                surface,
                two_sided,
                tris,
                cdf,
                frame,
                normals,
                flat_frames,
            } => {
                let i = pick(cdf, u[0]);
                let tri = tris.get(i)?;
                let b = DVec2::new(u[1], u[2]);
                // Uniform point on a triangle (square-root warp; guard: b.x in [0,1)).
                let su = b.x.sqrt();
                let (w1, w2) = (su * (1.0 - b.y), su * b.y);
                let p = tri[0] * (1.0 - w1 - w2) + tri[1] * w1 + tri[2] * w2;
                // A plane's normal is its frame's z everywhere (no chart point needed).
                let back = *two_sided && u[3] < 0.5;
                let ng = if back { -normals[i] } else { normals[i] };
                let local = square_to_cosine_hemisphere(DVec2::new(u[4], u[5]));
                let dir = match flat_frames {
                    // A unit sample in an orthonormal frame: unit within rounding, so no
                    // square root and division on the way to the first ray.
                    Some(f) => f[usize::from(back)].to_world(local),
                    None => {
                        let shape = &scene.surfaces[*surface].shape;
                        let n = shape.normal_at_in(frame, shape.uv_of_in(frame, p));
                        Frame::from_normal(if back { -n } else { n })
                            .to_world(local)
                            .normalize()
                    }
                };
                Some(EmittedPhoton {
                    origin: p,
                    dir,
                    offset_normal: Some(if ng.dot(dir) >= 0.0 { ng } else { -ng }),
                })
            }
            EmitterKind::Point { position } => Some(EmittedPhoton {
                origin: *position,
                dir: square_to_uniform_sphere(DVec2::new(u[4], u[5])),
                offset_normal: None,
            }),
            EmitterKind::Spot {
                position,
                frame,
                cos_cutoff,
                exponent,
            } => {
                let d = DVec2::new(u[4], u[5]);
                Some(EmittedPhoton {
                    origin: *position,
                    dir: frame.to_world(sample_spot(d, *cos_cutoff, *exponent)),
                    offset_normal: None,
                })
            }
        }
    }
}

/// Index of the first cdf entry above `u` (binary search; `u` in [0, 1)).
fn pick(cdf: &[f64], u: f64) -> usize {
    cdf.partition_point(|&c| c <= u)
        .min(cdf.len().saturating_sub(1))
}

/// Samples the spot distribution `cos^e theta` for theta inside the cutoff, clamped to the
/// upper hemisphere, in local coordinates (axis +z). Inverse CDF:
/// `cos theta = (1 - u (1 - c^(e+1)))^(1/(e+1))` with `c = max(cos cutoff, 0)`.
pub fn sample_spot(u: DVec2, cos_cutoff: f64, exponent: f64) -> DVec3 {
    let c = cos_cutoff.max(0.0);
    let k = exponent + 1.0;
    // Guard: the base is in [c^k, 1] subset of [0, 1], so powf is finite; k >= 1.
    let cos_t = (1.0 - u.x * (1.0 - c.powf(k))).max(0.0).powf(1.0 / k);
    let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
    let phi = TAU * u.y;
    DVec3::new(sin_t * phi.cos(), sin_t * phi.sin(), cos_t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spot_samples_follow_cos_power_inside_the_cone() {
        let mut rng = Rng::new(3, 0, 0);
        let (c, e) = (30f64.to_radians().cos(), 4.0);
        let n = 200_000;
        let mut mean_cos = 0.0;
        for _ in 0..n {
            let w = sample_spot(rng.next_2d_f64(), c, e);
            assert!(w.z >= c - 1e-12 && (w.length() - 1.0).abs() < 1e-12);
            mean_cos += w.z / n as f64;
        }
        // E[cos] under pdf ∝ cos^e on [c, 1]: (k/(k+1)) (1 - c^(k+1)) / (1 - c^k), k = e + 1.
        let k = e + 1.0;
        let want = k / (k + 1.0) * (1.0 - c.powf(k + 1.0)) / (1.0 - c.powf(k));
        assert!((mean_cos - want).abs() < 1e-3, "{mean_cos} vs {want}");
    }

    #[test]
    fn pick_handles_the_ends() {
        let cdf = [0.25, 0.5, 1.0];
        assert_eq!(pick(&cdf, 0.0), 0);
        assert_eq!(pick(&cdf, 0.25), 1);
        assert_eq!(pick(&cdf, 0.999), 2);
        assert_eq!(pick(&cdf, 1.0), 2);
        assert_eq!(pick(&[], 0.5), 0);
    }
}
