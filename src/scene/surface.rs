//! Surfaces: planar polygons (with holes) and curved primitives, each with an area and a
//! chart (u,v) in metres over which the reconstruction phase lays its grid.
//!
//! Every chart is orthogonal: a step (du, dv) on the chart covers the distance
//! `sqrt((su du)^2 + (sv dv)^2)` on the surface, with the scale factors `(su, sv)` of
//! [`Shape::metric`]. Polygons are isometric (su = sv = 1). Curved charts measure u along
//! their longest circle, so su <= 1 everywhere; a kernel measured in metres on the surface
//! therefore spans `h / su` chart units in u and `h / sv` in v.
//!
//! | shape | u | v | su | sv |
//! |---|---|---|---|---|
//! | polygon | x in the plane frame | y in the plane frame | 1 | 1 |
//! | sphere | R phi | R theta (polar angle from the axis) | sin theta | 1 |
//! | cylinder | R phi | height along the axis | 1 | 1 |
//! | cone | r_max phi | slant distance from the base | r(v) / r_max | 1 |
//! | ring | r_outer phi | r - r_inner | r / r_outer | 1 |
//! | torus | (Rc + rt) phi | rt theta (around the tube) | (Rc + rt cos theta) / (Rc + rt) | 1 |

use std::f64::consts::{PI, TAU};

use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

use super::triangulate::{MAX_POLYGON_VERTICES, PolygonError, triangulate};

/// Relative size below which a length, area or normal counts as degenerate.
pub const DEGENERATE_EPS: f64 = 1e-12;

/// Default number of segments per full circle when curved primitives are triangulated for
/// ray casting (chord error 0.5% of the radius). The reference MGF parser uses 20.
pub const DEFAULT_SEGMENTS: u32 = 32;

/// One surface of the scene: a shape, a material and a name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Surface {
    /// Name for reports: the MGF object path (`o` names joined by `/`), or the JSON name.
    pub name: String,
    /// Index into the scene's material list.
    pub material: u32,
    /// Geometry in world coordinates, metres.
    pub shape: Shape,
}

/// A planar polygon: an outer contour, counter-clockwise seen from the front, and holes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Polygon {
    /// Outer contour, metres, counter-clockwise seen from the front (right-hand rule).
    pub vertices: Vec<DVec3>,
    /// Holes, each a contour listed clockwise seen from the front.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub holes: Vec<Vec<DVec3>>,
    /// Shading normals, one per vertex (outer contour, then holes in order), unit length.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normals: Option<Vec<DVec3>>,
}

/// The geometry of a surface, in world coordinates (metres).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Shape {
    /// A planar polygon, possibly non-convex, possibly with holes.
    Polygon(Polygon),
    /// A sphere; `inward` flips its normals (MGF negative radius).
    Sphere {
        /// Centre, metres.
        center: DVec3,
        /// Radius, metres, > 0.
        radius: f64,
        /// Normals point inward.
        #[serde(default)]
        inward: bool,
    },
    /// An open right circular cylinder from `base` to `top`.
    Cylinder {
        /// Centre of the base circle, metres.
        base: DVec3,
        /// Centre of the top circle, metres.
        top: DVec3,
        /// Radius, metres, > 0.
        radius: f64,
        /// Normals point inward.
        #[serde(default)]
        inward: bool,
    },
    /// An open truncated right circular cone; one radius may be 0 (an apex).
    Cone {
        /// Centre of the base circle, metres.
        base: DVec3,
        /// Radius at the base, metres, >= 0.
        base_radius: f64,
        /// Centre of the top circle, metres.
        top: DVec3,
        /// Radius at the top, metres, >= 0.
        top_radius: f64,
        /// Normals point inward.
        #[serde(default)]
        inward: bool,
    },
    /// A flat annulus (a disc when `r_inner` is 0) facing along `normal`.
    Ring {
        /// Centre, metres.
        center: DVec3,
        /// Unit normal: the front side.
        normal: DVec3,
        /// Inner radius, metres, >= 0.
        r_inner: f64,
        /// Outer radius, metres, > r_inner.
        r_outer: f64,
    },
    /// A torus in the plane perpendicular to `normal`; tube radius (r_outer - r_inner)/2,
    /// centre-line radius (r_outer + r_inner)/2.
    Torus {
        /// Centre, metres.
        center: DVec3,
        /// Unit axis of revolution.
        normal: DVec3,
        /// Inner radius of the ring, metres, >= 0.
        r_inner: f64,
        /// Outer radius of the ring, metres, > r_inner.
        r_outer: f64,
        /// Normals point inward.
        #[serde(default)]
        inward: bool,
    },
}

/// Why a shape cannot be a surface.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShapeError {
    /// A coordinate or radius is NaN or infinite.
    #[error("{0} is not finite")]
    NotFinite(&'static str),
    /// Too few vertices in a contour.
    #[error("polygon contour has {0} vertices, at least 3 are needed")]
    TooFewVertices(usize),
    /// The shape has (numerically) zero area: collinear or coincident vertices, zero radius.
    #[error("degenerate {0}: zero area")]
    Degenerate(&'static str),
    /// A radius or length has an invalid value.
    #[error("{0}")]
    Invalid(String),
    /// A coordinate or radius is finite but beyond the readers' range.
    #[error(
        "{what} coordinate or radius {value:e} overflows: coordinates and radii must lie \
         within +-{max:e} m",
        max = super::MAX_COORDINATE
    )]
    Overflow {
        /// The shape's kind.
        what: &'static str,
        /// The largest magnitude found.
        value: f64,
    },
    /// Shading normals do not match the vertices.
    #[error("polygon has {normals} normals for {vertices} vertices")]
    NormalCount {
        /// Normals given.
        normals: usize,
        /// Vertices of the polygon.
        vertices: usize,
    },
    /// The polygon cannot be triangulated: too large, self-crossing or self-overlapping.
    #[error(transparent)]
    Polygon(#[from] PolygonError),
}

impl ShapeError {
    /// Whether a reader skips the surface with a warning (zero area, too few vertices)
    /// rather than refusing the scene.
    pub fn is_degenerate(&self) -> bool {
        matches!(
            self,
            ShapeError::Degenerate(_) | ShapeError::TooFewVertices(_)
        )
    }
}

/// The rectangle of the (u,v) chart that contains the surface, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChartBounds {
    /// Lower corner (u0, v0).
    pub min: DVec2,
    /// Upper corner (u1, v1).
    pub max: DVec2,
}

/// The orthonormal frame a chart is laid in: `z` is the polygon normal or the axis of
/// revolution, `x` the direction of phi = 0 (or of the u axis for polygons).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChartFrame {
    /// Origin, metres.
    pub origin: DVec3,
    /// First tangent axis.
    pub x: DVec3,
    /// Second tangent axis, z x x.
    pub y: DVec3,
    /// Normal or axis.
    pub z: DVec3,
}

impl ChartFrame {
    /// A frame around unit `z` (Duff et al. 2017, branchless): any orthonormal x, y.
    pub fn around(origin: DVec3, z: DVec3) -> ChartFrame {
        let sign = 1f64.copysign(z.z);
        let a = -1.0 / (sign + z.z);
        let b = z.x * z.y * a;
        let x = DVec3::new(1.0 + sign * z.x * z.x * a, sign * b, -sign * z.x);
        let y = DVec3::new(b, sign + z.y * z.y * a, -z.y);
        ChartFrame { origin, x, y, z }
    }
    /// Coordinates of world point `p` in the frame.
    pub fn local(&self, p: DVec3) -> DVec3 {
        let d = p - self.origin;
        DVec3::new(d.dot(self.x), d.dot(self.y), d.dot(self.z))
    }
    /// World point of local coordinates `l`.
    pub fn world(&self, l: DVec3) -> DVec3 {
        self.origin + self.x * l.x + self.y * l.y + self.z * l.z
    }
}

/// Newell's normal of a closed contour: twice the vector area (robust for non-convex and
/// slightly non-planar contours).
pub fn newell(points: &[DVec3]) -> DVec3 {
    let mut n = DVec3::ZERO;
    // Relative to the first point, to keep precision far from the origin.
    let o = points.first().copied().unwrap_or(DVec3::ZERO);
    for i in 0..points.len() {
        let a = points[i] - o;
        let b = points[(i + 1) % points.len()] - o;
        n += a.cross(b);
    }
    n
}

/// Wraps an angle from atan2 into [0, 2 pi).
fn wrap_angle(a: f64) -> f64 {
    if a < 0.0 { a + TAU } else { a }
}

impl Polygon {
    /// All contours, outer first.
    pub fn contours(&self) -> impl Iterator<Item = &Vec<DVec3>> {
        std::iter::once(&self.vertices).chain(self.holes.iter())
    }

    /// The plane frame: origin at the first vertex, z the unit Newell normal of the outer
    /// contour (the front side), x along the longest edge.
    pub fn frame(&self) -> ChartFrame {
        let n = newell(&self.vertices).normalize_or_zero();
        let o = self.vertices[0];
        let mut best = DVec3::X;
        let mut best_len = -1.0;
        for i in 0..self.vertices.len() {
            let e = self.vertices[(i + 1) % self.vertices.len()] - self.vertices[i];
            let e = e - n * e.dot(n);
            if e.length_squared() > best_len {
                best_len = e.length_squared();
                best = e;
            }
        }
        let x = best.normalize_or_zero();
        ChartFrame {
            origin: o,
            x,
            y: n.cross(x),
            z: n,
        }
    }
}

impl Shape {
    /// The largest magnitude among the shape's coordinates and radii (normals excluded);
    /// NaN is skipped (`f64::max`), infinity kept.
    pub fn magnitude(&self) -> f64 {
        let v = |p: &DVec3| p.abs().max_element();
        match self {
            Shape::Polygon(p) => p.contours().flatten().map(v).fold(0.0, f64::max),
            Shape::Sphere { center, radius, .. } => v(center).max(radius.abs()),
            Shape::Cylinder {
                base, top, radius, ..
            } => v(base).max(v(top)).max(radius.abs()),
            Shape::Cone {
                base,
                base_radius,
                top,
                top_radius,
                ..
            } => v(base)
                .max(v(top))
                .max(base_radius.abs())
                .max(top_radius.abs()),
            Shape::Ring {
                center,
                r_inner,
                r_outer,
                ..
            }
            | Shape::Torus {
                center,
                r_inner,
                r_outer,
                ..
            } => v(center).max(r_inner.abs()).max(r_outer.abs()),
        }
    }

    /// Short kind name used in reports: `polygon`, `sphere`, `cylinder`, `cone`, `ring`,
    /// `torus`.
    pub fn kind(&self) -> &'static str {
        match self {
            Shape::Polygon(_) => "polygon",
            Shape::Sphere { .. } => "sphere",
            Shape::Cylinder { .. } => "cylinder",
            Shape::Cone { .. } => "cone",
            Shape::Ring { .. } => "ring",
            Shape::Torus { .. } => "torus",
        }
    }

    /// Checks that the shape is finite and has positive area.
    ///
    /// # Errors
    /// [`ShapeError`] naming the problem; readers turn it into a warning and skip the surface.
    pub fn validate(&self) -> Result<(), ShapeError> {
        // The range first (NaN and infinity are the checks' below): MGF refuses the same.
        let m = self.magnitude();
        if m.is_finite() && m > super::MAX_COORDINATE {
            return Err(ShapeError::Overflow {
                what: self.kind(),
                value: m,
            });
        }
        match self {
            Shape::Polygon(p) => {
                let total: usize = p.contours().map(Vec::len).sum();
                for c in p.contours() {
                    if c.len() < 3 {
                        return Err(ShapeError::TooFewVertices(c.len()));
                    }
                    if c.iter().any(|v| !v.is_finite()) {
                        return Err(ShapeError::NotFinite("polygon vertex"));
                    }
                }
                if let Some(n) = &p.normals {
                    if n.len() != total {
                        return Err(ShapeError::NormalCount {
                            normals: n.len(),
                            vertices: total,
                        });
                    }
                    if n.iter().any(|v| !v.is_finite()) {
                        return Err(ShapeError::NotFinite("polygon normal"));
                    }
                }
                let scale = contour_scale(&p.vertices);
                let outer = newell(&p.vertices).length();
                let area = self.area();
                // NaN compares false, so test for it explicitly.
                if outer.is_nan()
                    || outer <= DEGENERATE_EPS * scale * scale
                    || area.is_nan()
                    || area <= 0.0
                {
                    return Err(ShapeError::Degenerate("polygon"));
                }
                triangulate(p, MAX_POLYGON_VERTICES)?;
                Ok(())
            }
            Shape::Sphere { center, radius, .. } => {
                finite3("sphere centre", *center)?;
                positive("sphere radius", *radius)
            }
            Shape::Cylinder {
                base, top, radius, ..
            } => {
                finite3("cylinder end", *base)?;
                finite3("cylinder end", *top)?;
                positive("cylinder radius", *radius)?;
                axis_length("cylinder", *base, *top).map(|_| ())
            }
            Shape::Cone {
                base,
                base_radius,
                top,
                top_radius,
                ..
            } => {
                finite3("cone end", *base)?;
                finite3("cone end", *top)?;
                for r in [*base_radius, *top_radius] {
                    if !r.is_finite() {
                        return Err(ShapeError::NotFinite("cone radius"));
                    }
                    if r < 0.0 {
                        return Err(ShapeError::Invalid(format!("cone radius {r} is negative")));
                    }
                }
                if base_radius.max(*top_radius) <= 0.0 {
                    return Err(ShapeError::Degenerate("cone"));
                }
                axis_length("cone", *base, *top).map(|_| ())
            }
            Shape::Ring {
                center,
                normal,
                r_inner,
                r_outer,
            }
            | Shape::Torus {
                center,
                normal,
                r_inner,
                r_outer,
                ..
            } => {
                let what = self.kind();
                finite3("centre", *center)?;
                finite3("normal", *normal)?;
                if !r_inner.is_finite() || !r_outer.is_finite() {
                    return Err(ShapeError::NotFinite("radius"));
                }
                if (normal.length() - 1.0).abs() > 1e-6 {
                    return Err(ShapeError::Invalid(format!(
                        "{what} normal must be unit length"
                    )));
                }
                if *r_inner < 0.0 || r_outer <= r_inner {
                    return Err(ShapeError::Invalid(format!(
                        "{what} radii must satisfy 0 <= r_inner < r_outer, got {r_inner} and {r_outer}"
                    )));
                }
                Ok(())
            }
        }
    }

    /// Area, m^2, in closed form (Newell's formula for polygons, minus the holes).
    pub fn area(&self) -> f64 {
        match self {
            Shape::Polygon(p) => {
                let n = newell(&p.vertices);
                let unit = n.normalize_or_zero();
                let holes: f64 = p.holes.iter().map(|h| newell(h).dot(unit).abs()).sum();
                0.5 * (n.length() - holes)
            }
            Shape::Sphere { radius, .. } => 4.0 * PI * radius * radius,
            Shape::Cylinder {
                base, top, radius, ..
            } => TAU * radius * (*top - *base).length(),
            Shape::Cone {
                base,
                base_radius,
                top,
                top_radius,
                ..
            } => {
                let slant = cone_slant(*base, *base_radius, *top, *top_radius);
                PI * (base_radius + top_radius) * slant
            }
            Shape::Ring {
                r_inner, r_outer, ..
            } => PI * (r_outer * r_outer - r_inner * r_inner),
            Shape::Torus {
                r_inner, r_outer, ..
            } => {
                let rc = 0.5 * (r_inner + r_outer);
                let rt = 0.5 * (r_outer - r_inner);
                4.0 * PI * PI * rc * rt
            }
        }
    }

    /// The frame the chart is laid in. Precondition: [`Shape::validate`] passed.
    pub fn frame(&self) -> ChartFrame {
        match self {
            Shape::Polygon(p) => p.frame(),
            Shape::Sphere { center, .. } => ChartFrame {
                origin: *center,
                x: DVec3::X,
                y: DVec3::Y,
                z: DVec3::Z,
            },
            Shape::Cylinder { base, top, .. } | Shape::Cone { base, top, .. } => {
                ChartFrame::around(*base, (*top - *base).normalize())
            }
            Shape::Ring { center, normal, .. } | Shape::Torus { center, normal, .. } => {
                ChartFrame::around(*center, *normal)
            }
        }
    }

    /// The chart rectangle, metres. For polygons it is the bounding box of the vertices in
    /// the plane frame; for curved shapes the full parameter range.
    pub fn chart_bounds(&self) -> ChartBounds {
        match self {
            Shape::Polygon(p) => {
                let f = p.frame();
                let mut min = DVec2::splat(f64::INFINITY);
                let mut max = DVec2::splat(f64::NEG_INFINITY);
                for v in p.contours().flatten() {
                    let l = f.local(*v);
                    min = min.min(l.truncate());
                    max = max.max(l.truncate());
                }
                ChartBounds { min, max }
            }
            Shape::Sphere { radius, .. } => ChartBounds {
                min: DVec2::ZERO,
                max: DVec2::new(TAU * radius, PI * radius),
            },
            Shape::Cylinder {
                base, top, radius, ..
            } => ChartBounds {
                min: DVec2::ZERO,
                max: DVec2::new(TAU * radius, (*top - *base).length()),
            },
            Shape::Cone {
                base,
                base_radius,
                top,
                top_radius,
                ..
            } => ChartBounds {
                min: DVec2::ZERO,
                max: DVec2::new(
                    TAU * base_radius.max(*top_radius),
                    cone_slant(*base, *base_radius, *top, *top_radius),
                ),
            },
            Shape::Ring {
                r_inner, r_outer, ..
            } => ChartBounds {
                min: DVec2::ZERO,
                max: DVec2::new(TAU * r_outer, r_outer - r_inner),
            },
            Shape::Torus {
                r_inner, r_outer, ..
            } => {
                let rt = 0.5 * (r_outer - r_inner);
                ChartBounds {
                    min: DVec2::ZERO,
                    max: DVec2::new(TAU * r_outer, TAU * rt),
                }
            }
        }
    }

    /// Scale factors (su, sv) of the chart at (u, v): the metric is
    /// ds^2 = (su du)^2 + (sv dv)^2. Both are in [0, 1].
    pub fn metric(&self, uv: DVec2) -> DVec2 {
        match self {
            Shape::Polygon(_) | Shape::Cylinder { .. } => DVec2::ONE,
            Shape::Sphere { radius, .. } => DVec2::new((uv.y / radius).sin().abs(), 1.0),
            Shape::Cone {
                base,
                base_radius,
                top,
                top_radius,
                ..
            } => {
                let slant = cone_slant(*base, *base_radius, *top, *top_radius);
                let t = (uv.y / slant).clamp(0.0, 1.0);
                let r = base_radius + (top_radius - base_radius) * t;
                DVec2::new(r / base_radius.max(*top_radius), 1.0)
            }
            Shape::Ring {
                r_inner, r_outer, ..
            } => DVec2::new((r_inner + uv.y) / r_outer, 1.0),
            Shape::Torus {
                r_inner, r_outer, ..
            } => {
                let rc = 0.5 * (r_inner + r_outer);
                let rt = 0.5 * (r_outer - r_inner);
                let theta = uv.y / rt;
                DVec2::new((rc + rt * theta.cos()) / r_outer, 1.0)
            }
        }
    }

    /// The world point at chart coordinates (u, v).
    pub fn point_at(&self, uv: DVec2) -> DVec3 {
        self.point_at_in(&self.frame(), uv)
    }

    /// [`Shape::point_at`] with the shape's [`Shape::frame`] computed once by the caller
    /// (hot loops cache it per surface).
    pub fn point_at_in(&self, f: &ChartFrame, uv: DVec2) -> DVec3 {
        match self {
            Shape::Polygon(_) => f.world(uv.extend(0.0)),
            Shape::Sphere { radius, .. } => {
                let (phi, theta) = (uv.x / radius, uv.y / radius);
                f.world(
                    DVec3::new(
                        theta.sin() * phi.cos(),
                        theta.sin() * phi.sin(),
                        theta.cos(),
                    ) * *radius,
                )
            }
            Shape::Cylinder { radius, .. } => {
                let phi = uv.x / radius;
                f.world(DVec3::new(radius * phi.cos(), radius * phi.sin(), uv.y))
            }
            Shape::Cone {
                base,
                base_radius,
                top,
                top_radius,
                ..
            } => {
                let len = (*top - *base).length();
                let slant = cone_slant(*base, *base_radius, *top, *top_radius);
                let t = uv.y / slant;
                let r = base_radius + (top_radius - base_radius) * t;
                let phi = uv.x / base_radius.max(*top_radius);
                f.world(DVec3::new(r * phi.cos(), r * phi.sin(), t * len))
            }
            Shape::Ring {
                r_inner, r_outer, ..
            } => {
                let phi = uv.x / r_outer;
                let r = r_inner + uv.y;
                f.world(DVec3::new(r * phi.cos(), r * phi.sin(), 0.0))
            }
            Shape::Torus {
                r_inner, r_outer, ..
            } => {
                let rc = 0.5 * (r_inner + r_outer);
                let rt = 0.5 * (r_outer - r_inner);
                let phi = uv.x / r_outer;
                let theta = uv.y / rt;
                let rr = rc + rt * theta.cos();
                f.world(DVec3::new(rr * phi.cos(), rr * phi.sin(), rt * theta.sin()))
            }
        }
    }

    /// Chart coordinates of the surface point nearest to `p` (an exact inverse of
    /// [`Shape::point_at`] for points on the surface; points off it are projected).
    pub fn uv_of(&self, p: DVec3) -> DVec2 {
        self.uv_of_in(&self.frame(), p)
    }

    /// [`Shape::uv_of`] with the shape's [`Shape::frame`] computed once by the caller
    /// (hot loops cache it per surface).
    pub fn uv_of_in(&self, f: &ChartFrame, p: DVec3) -> DVec2 {
        let l = f.local(p);
        match self {
            Shape::Polygon(_) => l.truncate(),
            Shape::Sphere { radius, .. } => {
                let r = l.length();
                // Guard: the centre itself has no direction; map it to the pole.
                let cos_theta = if r > 0.0 {
                    (l.z / r).clamp(-1.0, 1.0)
                } else {
                    1.0
                };
                DVec2::new(
                    radius * wrap_angle(l.y.atan2(l.x)),
                    radius * cos_theta.acos(),
                )
            }
            Shape::Cylinder {
                base, top, radius, ..
            } => {
                let len = (*top - *base).length();
                DVec2::new(radius * wrap_angle(l.y.atan2(l.x)), l.z.clamp(0.0, len))
            }
            Shape::Cone {
                base,
                base_radius,
                top,
                top_radius,
                ..
            } => {
                let len = (*top - *base).length();
                let slant = cone_slant(*base, *base_radius, *top, *top_radius);
                let t = (l.z / len).clamp(0.0, 1.0);
                DVec2::new(
                    base_radius.max(*top_radius) * wrap_angle(l.y.atan2(l.x)),
                    t * slant,
                )
            }
            Shape::Ring {
                r_inner, r_outer, ..
            } => {
                let r = l.truncate().length();
                DVec2::new(
                    r_outer * wrap_angle(l.y.atan2(l.x)),
                    (r - r_inner).clamp(0.0, r_outer - r_inner),
                )
            }
            Shape::Torus {
                r_inner, r_outer, ..
            } => {
                let rc = 0.5 * (r_inner + r_outer);
                let rt = 0.5 * (r_outer - r_inner);
                let rho = l.truncate().length();
                let theta = wrap_angle(l.z.atan2(rho - rc));
                DVec2::new(r_outer * wrap_angle(l.y.atan2(l.x)), rt * theta)
            }
        }
    }

    /// The unit geometric normal on the front side at chart coordinates (u, v).
    pub fn normal_at(&self, uv: DVec2) -> DVec3 {
        self.normal_at_in(&self.frame(), uv)
    }

    /// [`Shape::normal_at`] with the shape's [`Shape::frame`] computed once by the caller
    /// (hot loops cache it per surface).
    pub fn normal_at_in(&self, f: &ChartFrame, uv: DVec2) -> DVec3 {
        match self {
            Shape::Polygon(_) | Shape::Ring { .. } => f.z,
            Shape::Sphere { radius, inward, .. } => {
                let (phi, theta) = (uv.x / radius, uv.y / radius);
                let n = f.x * theta.sin() * phi.cos()
                    + f.y * theta.sin() * phi.sin()
                    + f.z * theta.cos();
                if *inward { -n } else { n }
            }
            Shape::Cylinder { radius, inward, .. } => {
                let phi = uv.x / radius;
                let n = f.x * phi.cos() + f.y * phi.sin();
                if *inward { -n } else { n }
            }
            Shape::Cone {
                base,
                base_radius,
                top,
                top_radius,
                inward,
            } => {
                let len = (*top - *base).length();
                let phi = uv.x / base_radius.max(*top_radius);
                let radial = f.x * phi.cos() + f.y * phi.sin();
                // The surface rises by (r0 - r1) over the axis length: tilt the radial
                // direction toward the narrower end.
                let n = (radial * len + f.z * (base_radius - top_radius)).normalize();
                if *inward { -n } else { n }
            }
            Shape::Torus {
                r_inner,
                r_outer,
                inward,
                ..
            } => {
                let rt = 0.5 * (r_outer - r_inner);
                let (phi, theta) = (uv.x / r_outer, uv.y / rt);
                let radial = f.x * phi.cos() + f.y * phi.sin();
                let n = radial * theta.cos() + f.z * theta.sin();
                if *inward { -n } else { n }
            }
        }
    }

    /// The local shading frame at (u, v): `[t, b, n]` with n the front normal of
    /// [`Shape::normal_at`], t the unit direction of increasing u (the plane frame's x axis
    /// for polygons; the azimuthal direction around the axis for curved shapes, defined at
    /// the poles too), b = n x t. Directions stored with hits and the hemisphere grids of
    /// directional irradiance are measured in this frame, so it is the same for every hit at
    /// the same (u, v).
    pub fn tangent_frame(&self, uv: DVec2) -> [DVec3; 3] {
        self.tangent_frame_in(&self.frame(), uv)
    }

    /// [`Shape::tangent_frame`] with the shape's [`Shape::frame`] computed once by the caller
    /// (hot loops cache it per surface).
    #[inline]
    pub fn tangent_frame_in(&self, f: &ChartFrame, uv: DVec2) -> [DVec3; 3] {
        // A polygon's frame is its chart's, inline (the tracer asks at every hit); a
        // curved shape's is computed out of line.
        if let Shape::Polygon(_) = self {
            return [f.x, f.y, f.z];
        }
        self.curved_tangent_frame_in(f, uv)
    }

    /// [`Shape::tangent_frame_in`] of a curved shape.
    #[inline(never)]
    fn curved_tangent_frame_in(&self, f: &ChartFrame, uv: DVec2) -> [DVec3; 3] {
        let n = self.normal_at_in(f, uv);
        let phi_scale = match self {
            Shape::Polygon(_) => return [f.x, f.y, f.z],
            Shape::Sphere { radius, .. } | Shape::Cylinder { radius, .. } => *radius,
            Shape::Cone {
                base_radius,
                top_radius,
                ..
            } => base_radius.max(*top_radius),
            Shape::Ring { r_outer, .. } | Shape::Torus { r_outer, .. } => *r_outer,
        };
        let phi = uv.x / phi_scale;
        let t = f.y * phi.cos() - f.x * phi.sin();
        // t is orthogonal to every normal of a surface of revolution about f.z, so n x t is
        // unit length; re-orthogonalise anyway against rounding.
        let t = (t - n * n.dot(t)).normalize();
        [t, n.cross(t), n]
    }

    /// `true` when chart point (u, v) lies on the surface (inside the polygon and outside
    /// its holes; inside the parameter rectangle for curved shapes).
    pub fn contains(&self, uv: DVec2) -> bool {
        match self {
            Shape::Polygon(p) => {
                let f = p.frame();
                let mut inside = false;
                for c in p.contours() {
                    let n = c.len();
                    for i in 0..n {
                        let a = f.local(c[i]).truncate();
                        let b = f.local(c[(i + 1) % n]).truncate();
                        // Even-odd crossing rule (holes toggle back to outside).
                        if (a.y > uv.y) != (b.y > uv.y) {
                            let x = a.x + (uv.y - a.y) * (b.x - a.x) / (b.y - a.y);
                            if uv.x < x {
                                inside = !inside;
                            }
                        }
                    }
                }
                inside
            }
            _ => {
                let b = self.chart_bounds();
                uv.x >= b.min.x && uv.x <= b.max.x && uv.y >= b.min.y && uv.y <= b.max.y
            }
        }
    }

    /// Axis-aligned bounding box (min, max) of the exact shape, metres.
    pub fn bbox(&self) -> (DVec3, DVec3) {
        let mut min = DVec3::splat(f64::INFINITY);
        let mut max = DVec3::splat(f64::NEG_INFINITY);
        let mut add = |p: DVec3, r: DVec3| {
            min = min.min(p - r);
            max = max.max(p + r);
        };
        // Extent of a circle of radius r around axis a: r * sqrt(1 - a_i^2) per axis.
        let disc = |a: DVec3, r: f64| {
            DVec3::new(
                (1.0 - a.x * a.x).max(0.0).sqrt(),
                (1.0 - a.y * a.y).max(0.0).sqrt(),
                (1.0 - a.z * a.z).max(0.0).sqrt(),
            ) * r
        };
        match self {
            Shape::Polygon(p) => {
                for v in p.contours().flatten() {
                    add(*v, DVec3::ZERO);
                }
            }
            Shape::Sphere { center, radius, .. } => add(*center, DVec3::splat(*radius)),
            Shape::Cylinder {
                base, top, radius, ..
            } => {
                let a = (*top - *base).normalize();
                add(*base, disc(a, *radius));
                add(*top, disc(a, *radius));
            }
            Shape::Cone {
                base,
                base_radius,
                top,
                top_radius,
                ..
            } => {
                let a = (*top - *base).normalize();
                add(*base, disc(a, *base_radius));
                add(*top, disc(a, *top_radius));
            }
            Shape::Ring {
                center,
                normal,
                r_outer,
                ..
            } => add(*center, disc(*normal, *r_outer)),
            Shape::Torus {
                center,
                normal,
                r_inner,
                r_outer,
                ..
            } => {
                let rt = 0.5 * (r_outer - r_inner);
                add(*center, disc(*normal, *r_outer) + DVec3::splat(rt));
            }
        }
        (min, max)
    }

    /// Triangulates the shape for ray casting, `segments` per full circle (at least 3).
    /// Every triangle is wound counter-clockwise seen from the front, so that
    /// (v1 - v0) x (v2 - v0) points to the front side. Vertices lie on the exact surface.
    pub fn tessellate(&self, segments: u32) -> Vec<[DVec3; 3]> {
        let n = segments.max(3) as usize;
        let mut out = Vec::new();
        match self {
            Shape::Polygon(p) => triangulate_polygon(p, &mut out),
            Shape::Ring { .. } => {
                let b = self.chart_bounds();
                self.grid_triangles(n, 1, b, &mut out);
            }
            Shape::Sphere { .. } => {
                let b = self.chart_bounds();
                self.grid_triangles(n, n.div_ceil(2), b, &mut out);
            }
            Shape::Cylinder { .. } | Shape::Cone { .. } => {
                let b = self.chart_bounds();
                self.grid_triangles(n, 1, b, &mut out);
            }
            Shape::Torus { .. } => {
                let b = self.chart_bounds();
                self.grid_triangles(n, n / 2 + 1, b, &mut out);
            }
        }
        out
    }

    /// Triangulates a curved shape by a regular grid over its chart, dropping triangles that
    /// collapse (poles, apexes, a disc's centre) and orienting each by the exact normal.
    fn grid_triangles(&self, nu: usize, nv: usize, b: ChartBounds, out: &mut Vec<[DVec3; 3]>) {
        let at = |i: usize, j: usize| {
            let u = b.min.x + (b.max.x - b.min.x) * (i % nu) as f64 / nu as f64;
            let v = b.min.y + (b.max.y - b.min.y) * j as f64 / nv as f64;
            DVec2::new(u, v)
        };
        for j in 0..nv {
            for i in 0..nu {
                let q = [at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)];
                let centre = (q[0] + q[2]) * 0.5;
                // The u seam wraps: the cell's centre in u is half a cell past q[0].
                let centre = DVec2::new(
                    b.min.x + (b.max.x - b.min.x) * (i as f64 + 0.5) / nu as f64,
                    centre.y,
                );
                let n = self.normal_at(centre);
                let p = q.map(|c| self.point_at(c));
                for tri in [[p[0], p[1], p[2]], [p[0], p[2], p[3]]] {
                    let g = (tri[1] - tri[0]).cross(tri[2] - tri[0]);
                    let scale = (tri[1] - tri[0])
                        .length_squared()
                        .max((tri[2] - tri[0]).length_squared());
                    if g.length_squared() <= 1e-20 * scale * scale {
                        continue;
                    }
                    if g.dot(n) >= 0.0 {
                        out.push(tri);
                    } else {
                        out.push([tri[0], tri[2], tri[1]]);
                    }
                }
            }
        }
    }
}

/// Triangulates a planar polygon with holes ([`super::triangulate`]), then orients every
/// triangle to face the polygon's front. A polygon that cannot be triangulated (which
/// [`Shape::validate`] refuses) gives no triangles.
fn triangulate_polygon(p: &Polygon, out: &mut Vec<[DVec3; 3]>) {
    let Ok(t) = triangulate(p, MAX_POLYGON_VERTICES) else {
        return;
    };
    let f = p.frame();
    let pts: Vec<DVec3> = p.contours().flatten().copied().collect();
    for t in &t.triangles {
        let tri = t.map(|i| pts[i as usize]);
        let g = (tri[1] - tri[0]).cross(tri[2] - tri[0]);
        if g.length_squared() == 0.0 {
            continue;
        }
        if g.dot(f.z) >= 0.0 {
            out.push(tri);
        } else {
            out.push([tri[0], tri[2], tri[1]]);
        }
    }
}

/// Largest coordinate extent of a contour (for relative degeneracy tests).
fn contour_scale(c: &[DVec3]) -> f64 {
    let mut min = DVec3::splat(f64::INFINITY);
    let mut max = DVec3::splat(f64::NEG_INFINITY);
    for v in c {
        min = min.min(*v);
        max = max.max(*v);
    }
    (max - min).max_element().max(f64::MIN_POSITIVE)
}

fn cone_slant(base: DVec3, r0: f64, top: DVec3, r1: f64) -> f64 {
    let len = (top - base).length();
    (len * len + (r1 - r0) * (r1 - r0)).sqrt()
}

fn finite3(what: &'static str, v: DVec3) -> Result<(), ShapeError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(ShapeError::NotFinite(what))
    }
}

fn positive(what: &'static str, r: f64) -> Result<(), ShapeError> {
    if !r.is_finite() {
        Err(ShapeError::NotFinite(what))
    } else if r <= 0.0 {
        Err(ShapeError::Invalid(format!("{what} {r} must be positive")))
    } else {
        Ok(())
    }
}

fn axis_length(what: &'static str, a: DVec3, b: DVec3) -> Result<f64, ShapeError> {
    let len = (b - a).length();
    if len <= DEGENERATE_EPS * a.abs().max(b.abs()).max_element().max(1.0) {
        Err(ShapeError::Degenerate(what))
    } else {
        Ok(len)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curved() -> Vec<Shape> {
        let axis = DVec3::new(0.3, -0.5, 0.8).normalize();
        vec![
            Shape::Sphere {
                center: DVec3::new(1.0, 2.0, 3.0),
                radius: 0.7,
                inward: false,
            },
            Shape::Cylinder {
                base: DVec3::new(0.0, 0.0, 0.0),
                top: DVec3::new(0.2, 1.0, 0.5),
                radius: 0.3,
                inward: false,
            },
            Shape::Cone {
                base: DVec3::new(0.0, 1.0, 0.0),
                base_radius: 0.5,
                top: DVec3::new(0.0, 2.0, 1.0),
                top_radius: 0.1,
                inward: true,
            },
            Shape::Cone {
                base: DVec3::ZERO,
                base_radius: 0.0,
                top: DVec3::Z,
                top_radius: 0.4,
                inward: false,
            },
            Shape::Ring {
                center: DVec3::new(5.0, 0.0, 0.0),
                normal: axis,
                r_inner: 0.2,
                r_outer: 0.9,
            },
            Shape::Torus {
                center: DVec3::new(0.0, 0.0, 4.0),
                normal: axis,
                r_inner: 0.5,
                r_outer: 1.1,
                inward: false,
            },
        ]
    }

    /// Area by integrating the chart's area element su*sv over its rectangle (midpoint rule).
    fn chart_area(s: &Shape) -> f64 {
        let b = s.chart_bounds();
        let n = 2000;
        let (du, dv) = (
            (b.max.x - b.min.x) / n as f64,
            (b.max.y - b.min.y) / n as f64,
        );
        let mut a = 0.0;
        for j in 0..n {
            let v = b.min.y + (j as f64 + 0.5) * dv;
            let m = s.metric(DVec2::new(b.min.x, v));
            a += m.x * m.y * du * dv * n as f64;
        }
        a
    }

    #[test]
    fn curved_areas_match_closed_forms_and_charts() {
        let closed = [
            4.0 * PI * 0.49,
            TAU * 0.3 * DVec3::new(0.2, 1.0, 0.5).length(),
            PI * 0.6 * (2.0f64 + 0.16).sqrt(),
            PI * 0.4 * (1.0f64 + 0.16).sqrt(),
            PI * (0.81 - 0.04),
            4.0 * PI * PI * 0.8 * 0.3,
        ];
        for (s, want) in curved().iter().zip(closed) {
            s.validate().unwrap();
            let a = s.area();
            assert!(
                (a - want).abs() <= 1e-12 * want,
                "{}: {a} vs {want}",
                s.kind()
            );
            let c = chart_area(s);
            assert!(
                (c - want).abs() <= 1e-6 * want,
                "{} chart: {c} vs {want}",
                s.kind()
            );
        }
    }

    #[test]
    fn chart_round_trips_and_normals_are_unit_and_orthogonal() {
        for s in curved() {
            let b = s.chart_bounds();
            for i in 1..20 {
                for j in 1..20 {
                    let uv = b.min + (b.max - b.min) * DVec2::new(i as f64 / 20.0, j as f64 / 20.0);
                    let p = s.point_at(uv);
                    let back = s.uv_of(p);
                    assert!((back - uv).length() < 1e-9, "{} {uv} -> {back}", s.kind());
                    let n = s.normal_at(uv);
                    assert!((n.length() - 1.0).abs() < 1e-12);
                    // The normal is orthogonal to both chart tangents.
                    let h = 1e-6;
                    let tu =
                        s.point_at(uv + DVec2::new(h, 0.0)) - s.point_at(uv - DVec2::new(h, 0.0));
                    let tv =
                        s.point_at(uv + DVec2::new(0.0, h)) - s.point_at(uv - DVec2::new(0.0, h));
                    assert!(n.dot(tu.normalize()).abs() < 1e-6, "{}", s.kind());
                    assert!(n.dot(tv.normalize()).abs() < 1e-6, "{}", s.kind());
                    // The metric's scale factors are the tangents' lengths per chart unit.
                    let m = s.metric(uv);
                    assert!(
                        (tu.length() / (2.0 * h) - m.x).abs() < 1e-5,
                        "{} su",
                        s.kind()
                    );
                    assert!(
                        (tv.length() / (2.0 * h) - m.y).abs() < 1e-5,
                        "{} sv",
                        s.kind()
                    );
                }
            }
        }
    }

    #[test]
    fn tangent_frames_are_orthonormal_and_follow_u() {
        for s in curved() {
            let b = s.chart_bounds();
            for i in 1..10 {
                let uv = b.min + (b.max - b.min) * DVec2::new(i as f64 / 10.0, 0.37);
                let [t, bt, n] = s.tangent_frame(uv);
                assert!((t.length() - 1.0).abs() < 1e-12 && (bt.length() - 1.0).abs() < 1e-12);
                assert!(
                    t.dot(n).abs() < 1e-12 && bt.dot(n).abs() < 1e-12 && t.dot(bt).abs() < 1e-12
                );
                assert!((t.cross(bt) - n).length() < 1e-12, "right-handed");
                let du = s.point_at(uv + DVec2::new(1e-6, 0.0)) - s.point_at(uv);
                assert!(du.normalize().dot(t) > 0.999, "{}", s.kind());
            }
        }
    }

    #[test]
    fn tessellation_faces_the_front_and_converges_to_the_area() {
        for s in curved() {
            let tris = s.tessellate(256);
            let mut area = 0.0;
            for t in &tris {
                let g = (t[1] - t[0]).cross(t[2] - t[0]);
                area += 0.5 * g.length();
                let c = (t[0] + t[1] + t[2]) / 3.0;
                let n = s.normal_at(s.uv_of(c));
                assert!(g.dot(n) > 0.0, "{} triangle faces backwards", s.kind());
            }
            let rel = (area - s.area()).abs() / s.area();
            assert!(rel < 1e-3, "{}: tessellated area off by {rel}", s.kind());
        }
    }

    fn square_with_hole() -> Polygon {
        Polygon {
            vertices: vec![
                DVec3::new(0.0, 0.0, 0.0),
                DVec3::new(4.0, 0.0, 0.0),
                DVec3::new(4.0, 4.0, 0.0),
                DVec3::new(0.0, 4.0, 0.0),
            ],
            holes: vec![vec![
                DVec3::new(1.0, 1.0, 0.0),
                DVec3::new(1.0, 2.0, 0.0),
                DVec3::new(2.0, 2.0, 0.0),
                DVec3::new(2.0, 1.0, 0.0),
            ]],
            normals: None,
        }
    }

    #[test]
    fn polygon_with_hole_has_the_right_area_triangles_and_containment() {
        let s = Shape::Polygon(square_with_hole());
        s.validate().unwrap();
        assert!((s.area() - 15.0).abs() < 1e-12);
        let tris = s.tessellate(DEFAULT_SEGMENTS);
        let area: f64 = tris
            .iter()
            .map(|t| {
                let g = (t[1] - t[0]).cross(t[2] - t[0]);
                assert!(g.z > 0.0, "triangle faces away from +z");
                0.5 * g.length()
            })
            .sum();
        assert!((area - 15.0).abs() < 1e-9, "{area}");
        let f = s.frame();
        let uv = |x: f64, y: f64| f.local(DVec3::new(x, y, 0.0)).truncate();
        assert!(s.contains(uv(3.0, 3.0)));
        assert!(!s.contains(uv(1.5, 1.5)));
        assert!(!s.contains(uv(5.0, 1.5)));
        assert_eq!(s.normal_at(DVec2::ZERO), DVec3::Z);
    }

    #[test]
    fn non_convex_polygon_triangulates_to_its_area() {
        // An L shape of area 3.
        let s = Shape::Polygon(Polygon {
            vertices: [(0., 0.), (2., 0.), (2., 1.), (1., 1.), (1., 2.), (0., 2.)]
                .iter()
                .map(|&(x, y)| DVec3::new(x, 0.0, y))
                .collect(),
            holes: vec![],
            normals: None,
        });
        assert!((s.area() - 3.0).abs() < 1e-12);
        let area: f64 = s
            .tessellate(8)
            .iter()
            .map(|t| 0.5 * (t[1] - t[0]).cross(t[2] - t[0]).length())
            .sum();
        assert!((area - 3.0).abs() < 1e-12);
        // Counter-clockwise in (x, z) seen from... the right-hand rule gives -y.
        assert!((s.frame().z - DVec3::NEG_Y).length() < 1e-12);
    }

    #[test]
    fn degenerate_shapes_are_rejected() {
        let collinear = Shape::Polygon(Polygon {
            vertices: vec![DVec3::ZERO, DVec3::X, DVec3::X * 2.0],
            holes: vec![],
            normals: None,
        });
        assert_eq!(collinear.validate(), Err(ShapeError::Degenerate("polygon")));
        let two = Shape::Polygon(Polygon {
            vertices: vec![DVec3::ZERO, DVec3::X],
            holes: vec![],
            normals: None,
        });
        assert_eq!(two.validate(), Err(ShapeError::TooFewVertices(2)));
        let zero = Shape::Sphere {
            center: DVec3::ZERO,
            radius: 0.0,
            inward: false,
        };
        assert!(
            zero.validate()
                .unwrap_err()
                .to_string()
                .contains("positive")
        );
        let cyl = Shape::Cylinder {
            base: DVec3::ONE,
            top: DVec3::ONE,
            radius: 1.0,
            inward: false,
        };
        assert_eq!(cyl.validate(), Err(ShapeError::Degenerate("cylinder")));
        let nan = Shape::Sphere {
            center: DVec3::new(f64::NAN, 0.0, 0.0),
            radius: 1.0,
            inward: false,
        };
        assert!(matches!(nan.validate(), Err(ShapeError::NotFinite(_))));
    }

    #[test]
    fn far_from_origin_polygon_keeps_its_area() {
        let o = DVec3::splat(1e5);
        let s = Shape::Polygon(Polygon {
            vertices: vec![o, o + DVec3::X, o + DVec3::X + DVec3::Y, o + DVec3::Y],
            holes: vec![],
            normals: None,
        });
        assert!((s.area() - 1.0).abs() < 1e-9);
    }
}
