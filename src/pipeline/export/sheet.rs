//! One side of one surface as a triangle sheet: the common refinement of the surface's
//! domain (a polygon's contours, or a curved shape's ray-casting grid) and the side's
//! Garland-Heckbert mesh, in the surface's chart.
//!
//! Every mesh edge and every domain edge is a constraint of one constrained Delaunay
//! triangulation (spade), split where two cross. Each kept triangle then lies inside one
//! mesh triangle, where the stored E is affine, so linear interpolation of the values at
//! its corners (what a rasteriser does with `COLOR_0`) reproduces the stored function
//! exactly, and vertices sit where the solution put them.

use std::collections::HashSet;

use glam::{DVec2, DVec3};
use spade::{ConstrainedDelaunayTriangulation, Point2, Triangulation};

use crate::pipeline::render::{LookupHint, SideIrradiance};
use crate::scene::surface::{ChartFrame, Shape};

/// The triangles of one sheet, in world space, before they are merged per material.
#[derive(Debug, Default, Clone)]
pub struct Sheet {
    /// World positions, metres (already offset toward the side the sheet faces).
    pub positions: Vec<[f32; 3]>,
    /// Unit normals of the side the sheet faces.
    pub normals: Vec<[f32; 3]>,
    /// Baked outgoing diffuse radiance, linear, W/sr/m^2 (times the exposure).
    pub colours: Vec<[f32; 3]>,
    /// Counter-clockwise seen from the side the sheet faces.
    pub triangles: Vec<[u32; 3]>,
}

/// The irradiance a sheet's colour is made of: `weight * E(side)` summed over the terms
/// (rd/pi E of the side itself, td/pi E of the other side).
pub struct Term<'a> {
    /// The side's irradiance.
    pub side: SideIrradiance<'a>,
    /// rd/pi or td/pi, times the exposure.
    pub weight: DVec3,
}

/// The chart-space polylines that bound or tile the surface's domain: a polygon's contours
/// (closed), or the edges of a curved shape's ray-casting grid (the same grid as
/// [`Shape::tessellate`] with `segments`).
fn domain_edges(shape: &Shape, frame: &ChartFrame, segments: u32) -> Vec<[DVec2; 2]> {
    let mut edges = Vec::new();
    match shape {
        Shape::Polygon(p) => {
            for c in p.contours() {
                let n = c.len();
                for i in 0..n {
                    let a = frame.local(c[i]).truncate();
                    let b = frame.local(c[(i + 1) % n]).truncate();
                    edges.push([a, b]);
                }
            }
        }
        _ => {
            let n = segments.max(3) as usize;
            let (nu, nv) = match shape {
                Shape::Sphere { .. } => (n, n.div_ceil(2)),
                Shape::Torus { .. } => (n, n / 2 + 1),
                _ => (n, 1),
            };
            let b = shape.chart_bounds();
            let at = |i: usize, j: usize| {
                DVec2::new(
                    b.min.x + (b.max.x - b.min.x) * i as f64 / nu as f64,
                    b.min.y + (b.max.y - b.min.y) * j as f64 / nv as f64,
                )
            };
            for j in 0..=nv {
                for i in 0..=nu {
                    if i < nu {
                        edges.push([at(i, j), at(i + 1, j)]);
                    }
                    if j < nv {
                        edges.push([at(i, j), at(i, j + 1)]);
                        if i < nu {
                            // The diagonal of the grid's triangles ([q0, q1, q2], [q0, q2, q3]).
                            edges.push([at(i, j), at(i + 1, j + 1)]);
                        }
                    }
                }
            }
        }
    }
    edges
}

/// The mesh edges of `side`, in the member surface's chart, that come near the domain
/// (`lo..hi`, the domain's chart bounding box).
fn mesh_edges(side: &SideIrradiance<'_>, lo: DVec2, hi: DVec2, out: &mut Vec<[DVec2; 2]>) {
    let SideIrradiance::Mesh { mesh, map, .. } = side else {
        return;
    };
    let uv: Vec<DVec2> = (0..mesh.vertices().len())
        .map(|k| map.to_member(mesh.vertex_uv(k)))
        .collect();
    let pad = (hi - lo).max_element() * 1e-9;
    let mut seen = HashSet::new();
    for t in mesh.triangles() {
        let p = t.map(|k| uv[k as usize]);
        let tlo = p[0].min(p[1]).min(p[2]);
        let thi = p[0].max(p[1]).max(p[2]);
        if tlo.x > hi.x + pad || tlo.y > hi.y + pad || thi.x < lo.x - pad || thi.y < lo.y - pad {
            continue;
        }
        for e in 0..3 {
            let (a, b) = (t[e], t[(e + 1) % 3]);
            if seen.insert((a.min(b), a.max(b))) {
                out.push([uv[a as usize], uv[b as usize]]);
            }
        }
    }
}

/// Builds the sheet of one side of `shape`: triangles of the common refinement of the
/// domain and the terms' meshes, each facing the side `front` names, moved `offset`
/// metres along that side's normal. `None` when spade refuses the input (a NaN) or
/// nothing of the domain is left.
pub fn build(
    shape: &Shape,
    front: bool,
    terms: &[Term<'_>],
    emission_only: bool,
    segments: u32,
    offset: f64,
) -> Option<Sheet> {
    let frame = shape.frame();
    let mut edges = domain_edges(shape, &frame, segments);
    let (mut lo, mut hi) = (DVec2::splat(f64::INFINITY), DVec2::splat(f64::NEG_INFINITY));
    for e in &edges {
        for p in e {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
    }
    if !(lo.is_finite() && hi.is_finite()) {
        return None;
    }
    if !emission_only {
        for t in terms {
            mesh_edges(&t.side, lo, hi, &mut edges);
        }
    }
    let mut cdt: ConstrainedDelaunayTriangulation<Point2<f64>> =
        ConstrainedDelaunayTriangulation::new();
    for [a, b] in &edges {
        let ha = cdt.insert(Point2::new(a.x, a.y)).ok()?;
        let hb = cdt.insert(Point2::new(b.x, b.y)).ok()?;
        if ha != hb {
            cdt.add_constraint_and_split(ha, hb, |p| p);
        }
    }
    let mut sheet = Sheet::default();
    let mut index = vec![u32::MAX; cdt.num_vertices()];
    let mut hints: Vec<LookupHint> = vec![LookupHint::default(); terms.len()];
    let side_sign = if front { 1.0 } else { -1.0 };
    for face in cdt.inner_faces() {
        let v = face.vertices();
        let uv = v.map(|h| {
            let p = h.position();
            DVec2::new(p.x, p.y)
        });
        let centre = (uv[0] + uv[1] + uv[2]) / 3.0;
        if !shape.contains(centre) {
            continue;
        }
        let world = uv.map(|c| shape.point_at_in(&frame, c));
        let g = (world[1] - world[0]).cross(world[2] - world[0]);
        let n_side = shape.normal_at_in(&frame, centre) * side_sign;
        // Collapsed triangles (a pole, an apex, a sliver from two nearly equal points).
        if !g.is_finite() || g.length_squared() <= 0.0 {
            continue;
        }
        let mut tri = [0u32; 3];
        for k in 0..3 {
            let h = v[k].fix().index();
            if index[h] == u32::MAX {
                index[h] = sheet.positions.len() as u32;
                let n = shape.normal_at_in(&frame, uv[k]) * side_sign;
                let p = world[k] + n * offset;
                let mut c = DVec3::ZERO;
                if !emission_only {
                    for (t, hint) in terms.iter().zip(hints.iter_mut()) {
                        c += t.weight * t.side.at(t.side.lattice_of(uv[k]), hint);
                    }
                }
                // Guard: no NaN or Inf reaches the file (the validator rejects them).
                let c = if c.is_finite() {
                    c.max(DVec3::ZERO)
                } else {
                    DVec3::ZERO
                };
                sheet.positions.push(p.as_vec3().to_array());
                sheet.normals.push(n.as_vec3().to_array());
                sheet.colours.push(c.as_vec3().to_array());
            }
            tri[k] = index[h];
        }
        if g.dot(n_side) < 0.0 {
            tri.swap(1, 2);
        }
        sheet.triangles.push(tri);
    }
    (!sheet.triangles.is_empty()).then_some(sheet)
}
