//! Geometry entities (MGF-NOTES §4 *Geometry*, §6, §7.2): `f`, `fh`, `sph`, `cyl`, `cone`,
//! `ring`, `torus` and `prism`, turned into [`Shape`]s in world coordinates.
//!
//! * Points go through the full transform, normals and axes through its rotation part,
//!   radii and lengths are multiplied by its scale.
//! * Under a transform that [`reverses`](super::transform::Transform::reverses) handedness,
//!   every polygon contour is emitted in reverse order, so fronts stay fronts; the curved
//!   shapes need nothing (their sidedness comes from radius signs and normals).
//! * Polygon vertex normals are kept only when every vertex has one; a face where only some
//!   have one loses them, with one warning per file.
//! * `prism v1 … vN len` becomes the given face (one cap), the face moved by `len` along its
//!   **negative** normal (the other cap, reversed) and N side quads: outward for len > 0,
//!   everything inward for len < 0. Vertex normals are used for the side quads only
//!   (negated for len < 0, to agree with the inward faces).
//!
//! World coordinates, radii and lengths must stay within [`MAX_COORDINATE`] metres.

use glam::DVec3;

use super::MgfError;
use super::context::Vertex;
use super::parse::{exactly, number};
use super::reader::{At, Here, Reader};
use crate::scene::surface::{DEGENERATE_EPS, newell};
use crate::scene::{Polygon, Shape};

pub use crate::scene::MAX_COORDINATE;

type R = Result<(), MgfError>;

/// A contour in world coordinates, in emitting order.
struct Contour {
    points: Vec<DVec3>,
    /// World unit normals (zero where the vertex has none).
    normals: Vec<DVec3>,
    /// How many vertices have a normal.
    with_normals: usize,
}

impl Reader<'_> {
    fn vertex(&self, name: &str, here: &Here) -> Result<Vertex, MgfError> {
        self.vertices.get(name).copied().at(here)
    }

    /// World position of a point, checked against [`MAX_COORDINATE`].
    fn world(&self, p: DVec3, name: &str, here: &Here) -> Result<DVec3, MgfError> {
        let w = self.transform.point(p);
        if w.is_finite() && w.abs().max_element() <= MAX_COORDINATE {
            Ok(w)
        } else {
            Err(here.fail(format!(
                "vertex '{name}' lies at {w} after transforms, beyond the {MAX_COORDINATE:e} m \
                 coordinate limit"
            )))
        }
    }

    /// A world radius or length (sign kept), checked against [`MAX_COORDINATE`].
    fn world_length(&self, l: f64, what: &str, here: &Here) -> Result<f64, MgfError> {
        let w = self.transform.length(l);
        if w.is_finite() && w.abs() <= MAX_COORDINATE {
            Ok(w)
        } else {
            Err(here.fail(format!(
                "{what} {l} becomes {w} after transforms, beyond the {MAX_COORDINATE:e} m limit"
            )))
        }
    }

    /// World unit direction of a (non-zero) vertex normal.
    fn world_normal(&self, n: DVec3) -> DVec3 {
        self.transform.direction(n).normalize_or_zero()
    }

    /// Looks up and transforms the vertices `names`, reversing under a mirror.
    fn contour(&self, names: &[&str], here: &Here) -> Result<Contour, MgfError> {
        let mut points = Vec::with_capacity(names.len());
        let mut normals = Vec::with_capacity(names.len());
        let mut with_normals = 0;
        for name in names {
            let v = self.vertex(name, here)?;
            points.push(self.world(v.p, name, here)?);
            if v.n != DVec3::ZERO {
                with_normals += 1;
                normals.push(self.world_normal(v.n));
            } else {
                normals.push(DVec3::ZERO);
            }
        }
        if self.transform.reverses() {
            points.reverse();
            normals.reverse();
        }
        Ok(Contour {
            points,
            normals,
            with_normals,
        })
    }

    /// Keeps the normals of `contours` when every vertex has one; warns once per file when
    /// only some do.
    fn polygon_normals(&mut self, contours: &[Contour], here: &Here) -> Option<Vec<DVec3>> {
        let total: usize = contours.iter().map(|c| c.points.len()).sum();
        let with: usize = contours.iter().map(|c| c.with_normals).sum();
        if with == total {
            Some(
                contours
                    .iter()
                    .flat_map(|c| c.normals.iter().copied())
                    .collect(),
            )
        } else {
            if with > 0 {
                let key = format!("{}\0partial-normals", here.file);
                self.warn_once(
                    key,
                    here.diag(
                        "some but not all vertices of a face have normals; normals ignored for \
                         such faces (warned once per file)",
                    ),
                );
            }
            None
        }
    }

    /// `f v1 v2 v3 …`.
    pub(super) fn e_f(&mut self, args: &[&str], here: &Here) -> R {
        if args.len() < 3 {
            return Err(here.fail(format!("needs at least 3 vertices, got {}", args.len())));
        }
        let c = self.contour(args, here)?;
        let normals = self.polygon_normals(std::slice::from_ref(&c), here);
        let shape = Shape::Polygon(Polygon {
            vertices: c.points,
            holes: Vec::new(),
            normals,
        });
        self.emit(shape, here)
    }

    /// `fh p1 p2 … - h1 h2 … - …`: outer contour, then holes each after a lone `-`.
    pub(super) fn e_fh(&mut self, args: &[&str], here: &Here) -> R {
        let mut contours = Vec::new();
        for (k, names) in args.split(|a| *a == "-").enumerate() {
            if names.len() < 3 {
                let what = if k == 0 {
                    "the outer contour".to_string()
                } else {
                    format!("hole {k}")
                };
                return Err(here.fail(format!(
                    "{what} has {} vertices, at least 3 are needed",
                    names.len()
                )));
            }
            contours.push(self.contour(names, here)?);
        }
        let normals = self.polygon_normals(&contours, here);
        let mut it = contours.into_iter().map(|c| c.points);
        let vertices = it.next().unwrap_or_default();
        let shape = Shape::Polygon(Polygon {
            vertices,
            holes: it.collect(),
            normals,
        });
        self.emit(shape, here)
    }

    /// `sph vc r`: r < 0 faces inward; r = 0 is an error.
    pub(super) fn e_sph(&mut self, args: &[&str], here: &Here) -> R {
        exactly(args, 2).at(here)?;
        let v = self.vertex(args[0], here)?;
        let r = number(args, 1).at(here)?;
        if r == 0.0 {
            return Err(here.fail("radius must not be 0"));
        }
        let shape = Shape::Sphere {
            center: self.world(v.p, args[0], here)?,
            radius: self.world_length(r.abs(), "radius", here)?,
            inward: r < 0.0,
        };
        self.emit(shape, here)
    }

    /// `cyl v1 r v2`: r < 0 faces inward; r = 0 or coincident ends are errors.
    pub(super) fn e_cyl(&mut self, args: &[&str], here: &Here) -> R {
        exactly(args, 3).at(here)?;
        let v1 = self.vertex(args[0], here)?;
        let r = number(args, 1).at(here)?;
        let v2 = self.vertex(args[2], here)?;
        if r == 0.0 {
            return Err(here.fail("radius must not be 0"));
        }
        if v1.p == v2.p {
            return Err(here.fail(format!(
                "end vertices '{}' and '{}' are at the same position",
                args[0], args[2]
            )));
        }
        let shape = Shape::Cylinder {
            base: self.world(v1.p, args[0], here)?,
            top: self.world(v2.p, args[2], here)?,
            radius: self.world_length(r.abs(), "radius", here)?,
            inward: r < 0.0,
        };
        self.emit(shape, here)
    }

    /// `cone v1 r1 v2 r2`: radii of one sign (both <= 0 faces inward), not both 0.
    pub(super) fn e_cone(&mut self, args: &[&str], here: &Here) -> R {
        exactly(args, 4).at(here)?;
        let v1 = self.vertex(args[0], here)?;
        let r1 = number(args, 1).at(here)?;
        let v2 = self.vertex(args[2], here)?;
        let r2 = number(args, 3).at(here)?;
        if r1 == 0.0 && r2 == 0.0 {
            return Err(here.fail("both radii are 0"));
        }
        if (r1 < 0.0 && r2 > 0.0) || (r1 > 0.0 && r2 < 0.0) {
            return Err(here.fail(format!(
                "radii {r1} and {r2} have different signs (both negative means inward)"
            )));
        }
        if v1.p == v2.p {
            return Err(here.fail(format!(
                "end vertices '{}' and '{}' are at the same position (use ring)",
                args[0], args[2]
            )));
        }
        let shape = Shape::Cone {
            base: self.world(v1.p, args[0], here)?,
            base_radius: self.world_length(r1.abs(), "radius", here)?,
            top: self.world(v2.p, args[2], here)?,
            top_radius: self.world_length(r2.abs(), "radius", here)?,
            inward: r1 < 0.0 || r2 < 0.0,
        };
        self.emit(shape, here)
    }

    /// `ring vc rmin rmax` (0 <= rmin < rmax) and `torus vc rmin rmax` (0 <= rmin < rmax,
    /// or rmin <= 0, rmax < 0 and |rmin| < |rmax| for an inward torus). The centre vertex
    /// must have a normal.
    pub(super) fn e_ring_torus(&mut self, args: &[&str], here: &Here) -> R {
        exactly(args, 3).at(here)?;
        let v = self.vertex(args[0], here)?;
        let rmin = number(args, 1).at(here)?;
        let rmax = number(args, 2).at(here)?;
        if v.n == DVec3::ZERO {
            return Err(here.fail(format!(
                "centre vertex '{}' has no normal (set one with 'n')",
                args[0]
            )));
        }
        let torus = here.keyword == "torus";
        let outward = 0.0 <= rmin && rmin < rmax;
        let inward = torus && rmax < 0.0 && rmin <= 0.0 && rmin.abs() < rmax.abs();
        if !outward && !inward {
            return Err(here.fail(if torus {
                format!(
                    "radii {rmin} and {rmax} must satisfy 0 <= rmin < rmax (or, inward, \
                     rmax < 0, rmin <= 0 and |rmin| < |rmax|)"
                )
            } else {
                format!("radii {rmin} and {rmax} must satisfy 0 <= rmin < rmax")
            }));
        }
        let center = self.world(v.p, args[0], here)?;
        let normal = self.world_normal(v.n);
        let r_inner = self.world_length(rmin.abs(), "radius", here)?;
        let r_outer = self.world_length(rmax.abs(), "radius", here)?;
        let shape = if torus {
            Shape::Torus {
                center,
                normal,
                r_inner,
                r_outer,
                inward,
            }
        } else {
            Shape::Ring {
                center,
                normal,
                r_inner,
                r_outer,
            }
        };
        self.emit(shape, here)
    }

    /// `prism v1 … vN len`: N side quads and two caps.
    pub(super) fn e_prism(&mut self, args: &[&str], here: &Here) -> R {
        if args.len() < 4 {
            return Err(here.fail(format!(
                "needs at least 3 vertices and a length, got {} argument{}",
                args.len(),
                if args.len() == 1 { "" } else { "s" }
            )));
        }
        let last = args.len() - 1;
        let len = number(args, last).at(here)?;
        let face = self.contour(&args[..last], here)?;
        let pts = &face.points;
        // The face normal and the extrusion
        let o = pts[0];
        let extent = pts
            .iter()
            .map(|p| (*p - o).abs().max_element())
            .fold(0.0, f64::max);
        let area2 = newell(pts);
        let has_area = area2.length() > DEGENERATE_EPS * extent * extent;
        if !has_area {
            return Err(here.fail("the base face has zero area, so it has no normal"));
        }
        let n = area2.normalize();
        let l = self.world_length(len, "length", here)?;
        let long_enough = l.abs() > 1e-9 * extent;
        if !long_enough {
            return Err(here.fail(format!("length {len} is (nearly) 0")));
        }
        let moved: Vec<DVec3> = pts.iter().map(|p| *p - n * l).collect();
        for p in &moved {
            if !(p.is_finite() && p.abs().max_element() <= MAX_COORDINATE) {
                return Err(here.fail(format!(
                    "the extruded face leaves the {MAX_COORDINATE:e} m coordinate limit"
                )));
            }
        }
        // Caps: the given face, and the moved face reversed
        let cap = |vertices: Vec<DVec3>| {
            Shape::Polygon(Polygon {
                vertices,
                holes: Vec::new(),
                normals: None,
            })
        };
        self.emit(cap(pts.clone()), here)?;
        self.emit(cap(moved.iter().rev().copied().collect()), here)?;
        // Sides: (v[j], v[i], v'[i], v'[j]) for each edge i -> j
        let sign = if l < 0.0 { -1.0 } else { 1.0 };
        let k = pts.len();
        for i in 0..k {
            let j = (i + 1) % k;
            let has = face.normals[i] != DVec3::ZERO && face.normals[j] != DVec3::ZERO;
            let normals = has.then(|| {
                let (ni, nj) = (face.normals[i] * sign, face.normals[j] * sign);
                vec![nj, ni, ni, nj]
            });
            let side = Shape::Polygon(Polygon {
                vertices: vec![pts[j], pts[i], moved[i], moved[j]],
                holes: Vec::new(),
                normals,
            });
            self.emit(side, here)?;
        }
        Ok(())
    }
}
