//! Triangulation of planar polygons (with holes and MGF seams) for ray casting, in time
//! O(n log n) in the polygon's vertex references n, with an explicit work bound.
//!
//! * A strictly convex polygon without holes is cut as a fan from its first vertex: O(n),
//!   and what ear clipping gave for every such polygon of the shared scenes.
//! * Any other polygon goes through a constrained Delaunay triangulation (spade, exact
//!   predicates): its distinct vertex positions are bulk-loaded (O(n log n)), every contour
//!   edge becomes a constraint, and each triangle's winding number is found by a flood fill
//!   that steps across an edge by the edge's net multiplicity (contour traversals one way
//!   minus the other). Triangles of winding 1 are the polygon; winding 0 is outside (or a
//!   hole, or between the two sides of an MGF seam, which is traversed once each way).
//!
//! What this refuses, with a [`PolygonError`]:
//! * more than [`MAX_POLYGON_VERTICES`] references (or the caller's lower limit);
//! * contour edges that cross (a bow tie, a hole cutting its outer contour);
//! * a region covered more than once, or covered negatively (a contour that winds around
//!   twice, such as `f a b c a b c`, a hole outside its polygon, overlapping holes): the
//!   polygon's Newell area then disagrees with any set of triangles that covers it;
//! * a constraint insertion that would walk more than [`WALK_STEPS_PER_VERTEX`] triangle
//!   edges per reference in all (spade's insertion crosses O(n^2) edges on adversarial
//!   input; real and generated polygons take under 3 per reference).
//!
//! Work: the bulk load is O(m log m) for m distinct positions; constraint insertion is
//! counted in line-walk steps ([`Triangulation::work`]) and bounded by
//! `WALK_STEPS_PER_VERTEX * n + WALK_STEPS_BASE`; the flood fill visits each triangle once.

use std::collections::HashMap;

use glam::DVec2;
use spade::handles::FixedVertexHandle;
use spade::{
    ConstrainedDelaunayTriangulation, Intersection, LineIntersectionIterator, Point2,
    Triangulation as _,
};

use super::surface::Polygon;

/// Largest number of vertex references one polygon may have (outer contour and holes
/// together). A 100,000-reference polygon triangulates in about 0.1 s; none of the shared
/// scenes has one of more than 40.
pub const MAX_POLYGON_VERTICES: usize = 100_000;

/// Line-walk steps the constraint insertion may take per vertex reference.
pub const WALK_STEPS_PER_VERTEX: u64 = 64;

/// Line-walk steps allowed to any polygon whatever its size.
pub const WALK_STEPS_BASE: u64 = 4096;

/// Why a polygon cannot be triangulated.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PolygonError {
    /// Too many vertex references.
    #[error(
        "polygon has {count} vertex references, more than the limit of {limit} per polygon \
         (max_polygon_vertices)"
    )]
    TooManyVertices {
        /// References in all contours.
        count: usize,
        /// The limit applied.
        limit: usize,
    },
    /// Two contour edges cross.
    #[error(
        "polygon contour edges cross each other (edge {edge} of {edges}, counting the outer \
         contour's first edge as 0): the contour is not simple"
    )]
    Crossing {
        /// Index of the edge whose insertion met a crossing, over all contours.
        edge: usize,
        /// Edges in all.
        edges: usize,
    },
    /// A region is covered `winding` times (not 0 or 1).
    #[error(
        "polygon covers part of its plane {winding} times (winding number {winding}): a \
         contour winds around more than once, or a hole lies outside its polygon or overlaps \
         another; only simple contours (with seams or holes) are accepted"
    )]
    Overlapping {
        /// The first winding number found outside {0, 1}.
        winding: i64,
    },
    /// The constraint insertion would take more line-walk steps than the bound.
    #[error(
        "polygon of {count} vertex references needs more than {limit} steps to triangulate \
         (the work bound, {WALK_STEPS_PER_VERTEX} per reference + {WALK_STEPS_BASE})"
    )]
    WorkBound {
        /// References in all contours.
        count: usize,
        /// The bound that was reached.
        limit: u64,
    },
}

/// A polygon's triangles.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Triangulation {
    /// Indices into the polygon's vertex references (outer contour, then the holes in
    /// order), each triangle counter-clockwise seen from the polygon's front.
    pub triangles: Vec<[u32; 3]>,
    /// Line-walk steps the constraint insertion took (0 on the convex path): the work that
    /// is not O(n log n) by construction.
    pub work: u64,
}

/// The work bound for a polygon of `n` references, in line-walk steps.
pub fn work_bound(n: usize) -> u64 {
    WALK_STEPS_PER_VERTEX
        .saturating_mul(n as u64)
        .saturating_add(WALK_STEPS_BASE)
}

/// Triangulates `p` (see the module documentation), refusing polygons of more than
/// `max_vertices` references. Precondition: the contours are finite, each has at least 3
/// references (as [`super::Shape::validate`] checks first). A polygon whose triangles all
/// collapse (collinear vertices) gives an empty list.
///
/// # Errors
/// [`PolygonError`] as the module documentation lists.
pub fn triangulate(p: &Polygon, max_vertices: usize) -> Result<Triangulation, PolygonError> {
    let count: usize = p.contours().map(Vec::len).sum();
    let limit = max_vertices.min(MAX_POLYGON_VERTICES);
    if count > limit {
        return Err(PolygonError::TooManyVertices { count, limit });
    }
    let flat = plane_coordinates(p);
    if p.holes.is_empty()
        && let Some(t) = convex_fan(&flat)
    {
        return Ok(t);
    }
    constrained(p, &flat)
}

/// The references' coordinates in the polygon's plane frame, scaled to the contour's size
/// (so that spade's coordinate range holds whatever the units), tiny values flushed to 0.
fn plane_coordinates(p: &Polygon) -> Vec<DVec2> {
    let f = p.frame();
    let local: Vec<DVec2> = p
        .contours()
        .flatten()
        .map(|v| f.local(*v).truncate())
        .collect();
    let scale = local
        .iter()
        .fold(0.0f64, |m, l| m.max(l.abs().max_element()))
        .max(f64::MIN_POSITIVE);
    // Guard: scale > 0 above; flushing below 2^-100 keeps spade's lower bound (2^-142).
    local
        .iter()
        .map(|l| {
            let s = *l / scale;
            DVec2::new(flush(s.x), flush(s.y))
        })
        .collect()
}

fn flush(x: f64) -> f64 {
    if x.abs() < 1e-30 { 0.0 } else { x }
}

/// The fan from vertex 0 when the contour is strictly convex and turns once (every turn
/// left, every fan triangle counter-clockwise, exterior angles summing to one turn).
fn convex_fan(q: &[DVec2]) -> Option<Triangulation> {
    let n = q.len();
    let mut turning = 0.0;
    for i in 0..n {
        let (a, b, c) = (q[i], q[(i + 1) % n], q[(i + 2) % n]);
        let (e0, e1) = (b - a, c - b);
        let cross = e0.perp_dot(e1);
        if cross <= 0.0 {
            return None;
        }
        turning += cross.atan2(e0.dot(e1));
    }
    // Exactly 2 pi for a convex contour; 4 pi or more for one that winds around again.
    if turning > 3.0 * std::f64::consts::PI {
        return None;
    }
    let mut triangles = Vec::with_capacity(n - 2);
    for i in 1..n - 1 {
        if (q[i] - q[0]).perp_dot(q[i + 1] - q[0]) <= 0.0 {
            return None;
        }
        triangles.push([0, i as u32, i as u32 + 1]);
    }
    Some(Triangulation { triangles, work: 0 })
}

/// The constrained Delaunay path.
fn constrained(p: &Polygon, q: &[DVec2]) -> Result<Triangulation, PolygonError> {
    let n = q.len();
    // Distinct positions (exactly equal coordinates are one vertex: MGF seams and repeated
    // references), each with the first reference that has it.
    let mut order: Vec<u32> = (0..n as u32).collect();
    order.sort_unstable_by(|&a, &b| {
        let (pa, pb) = (q[a as usize], q[b as usize]);
        pa.x.total_cmp(&pb.x)
            .then(pa.y.total_cmp(&pb.y))
            .then(a.cmp(&b))
    });
    let mut unique_of = vec![0u32; n];
    let mut first_ref: Vec<u32> = Vec::new();
    let mut points: Vec<Point2<f64>> = Vec::new();
    for (k, &r) in order.iter().enumerate() {
        let same = k > 0 && q[order[k - 1] as usize] == q[r as usize];
        if !same {
            first_ref.push(r);
            points.push(Point2::new(q[r as usize].x, q[r as usize].y));
        }
        unique_of[r as usize] = (first_ref.len() - 1) as u32;
    }
    if points.len() < 3 {
        return Ok(Triangulation::default());
    }
    // The bulk load keeps the input order for distinct positions, so handle i is point i.
    let Ok(mut cdt) =
        ConstrainedDelaunayTriangulation::<Point2<f64>>::bulk_load_cdt(points, Vec::new())
    else {
        // Only out-of-range coordinates fail, which the scaling above rules out.
        return Ok(Triangulation::default());
    };
    // Contour edges as (from, to) distinct vertices, with their net multiplicity per
    // undirected edge (key: (lo, hi), value: traversals lo -> hi minus hi -> lo).
    let mut net: HashMap<(u32, u32), i64> = HashMap::new();
    let bound = work_bound(n);
    let mut work = 0u64;
    let mut edge = 0usize;
    let mut start = 0usize;
    for c in p.contours() {
        for i in 0..c.len() {
            let (a, b) = (start + i, start + (i + 1) % c.len());
            let (u, v) = (unique_of[a], unique_of[b]);
            let here = edge;
            edge += 1;
            if u == v {
                continue;
            }
            let (fu, fv) = (
                FixedVertexHandle::from_index(u as usize),
                FixedVertexHandle::from_index(v as usize),
            );
            // Count the walk first, so that the bound holds before spade does the work.
            let left = bound.saturating_sub(work);
            let steps = LineIntersectionIterator::new_from_handles(&cdt, fu, fv)
                .filter(|i| !matches!(i, Intersection::VertexIntersection(_)))
                .take(left as usize + 1)
                .count() as u64;
            if steps > left {
                return Err(PolygonError::WorkBound {
                    count: n,
                    limit: bound,
                });
            }
            work += steps.max(1);
            let sub = cdt.try_add_constraint(fu, fv);
            if sub.is_empty() {
                return Err(PolygonError::Crossing {
                    edge: here,
                    edges: n,
                });
            }
            for e in sub {
                let e = cdt.directed_edge(e);
                let (x, y) = (e.from().fix().index() as u32, e.to().fix().index() as u32);
                if x < y {
                    *net.entry((x, y)).or_insert(0) += 1;
                } else {
                    *net.entry((y, x)).or_insert(0) -= 1;
                }
            }
        }
        start += c.len();
    }
    // Net multiplicity of the directed edge x -> y.
    let net_of = |x: u32, y: u32| -> i64 {
        if x < y {
            net.get(&(x, y)).copied().unwrap_or(0)
        } else {
            -net.get(&(y, x)).copied().unwrap_or(0)
        }
    };
    // Flood fill of winding numbers over the inner faces. A directed edge's face is on its
    // left: crossing x -> y from right to left adds net(x -> y). Seeds: faces on the hull.
    let directed = |e: &spade::handles::DirectedEdgeHandle<'_, Point2<f64>, (), _, ()>| {
        net_of(e.from().fix().index() as u32, e.to().fix().index() as u32)
    };
    let mut winding: Vec<Option<i64>> = vec![None; cdt.num_all_faces()];
    let mut stack = Vec::new();
    for f in cdt.inner_faces() {
        if let Some(e) = f
            .adjacent_edges()
            .into_iter()
            .find(|e| e.rev().face().is_outer())
        {
            stack.push((f.fix(), directed(&e)));
        }
    }
    let mut triangles = Vec::new();
    while let Some((fh, w)) = stack.pop() {
        if winding[fh.index()].is_some() {
            continue;
        }
        winding[fh.index()] = Some(w);
        if w != 0 && w != 1 {
            return Err(PolygonError::Overlapping { winding: w });
        }
        let face = cdt.face(fh);
        if w == 1 {
            triangles.push(face.vertices().map(|v| first_ref[v.fix().index()]));
        }
        for e in face.adjacent_edges() {
            if let Some(g) = e.rev().face().as_inner()
                && winding[g.fix().index()].is_none()
            {
                stack.push((g.fix(), w - directed(&e)));
            }
        }
    }
    Ok(Triangulation { triangles, work })
}
