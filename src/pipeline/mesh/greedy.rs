//! Greedy insertion: Garland and Heckbert, "Fast Polygonal Approximation of Terrains and
//! Height Fields", CMU-CS-95-181, 1995 (their algorithm III, Delaunay triangulation).
//!
//! 1. Start from the four chart corners (two triangles).
//! 2. Each triangle keeps one candidate: its unused grid point of largest error, found by
//!    scan conversion ([`super::scan`]).
//! 3. A max-heap of candidates gives the next point to insert; entries whose triangle has
//!    changed since are dropped when they surface (lazy deletion by a per-face stamp).
//! 4. The point goes in by incremental Delaunay insertion (spade, located from a corner of
//!    the candidate's own triangle), and only the triangles around the new vertex are
//!    rescanned: every triangle an insertion creates or flips is incident to it.
//! 5. Stop when the largest error is at most the threshold or the vertex budget is spent.
//!
//! Spade reuses face slots on edge flips and keeps their old face data, so nothing is kept
//! in spade's face data: the stamps live here, indexed by face slot, and every face around
//! a new vertex gets a new stamp and a fresh scan.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use spade::handles::{FixedFaceHandle, InnerTag};
use spade::{DelaunayTriangulation, HasPosition, Point2, Triangulation};

use super::scan::{self, ScanVertex};
use super::{IrradianceMesh, MeshStats, error_mask};
use crate::cancel::{CancelToken, Cancelled};
use crate::pipeline::grid::Grid;
use crate::pipeline::params::MeshParams;

/// A TIN vertex: a lattice point (exact in f64, so spade's exact predicates see the true
/// lattice geometry) and its row-major grid index.
#[derive(Debug, Clone, Copy)]
struct LatticeVertex {
    p: Point2<f64>,
    idx: u32,
}

impl HasPosition for LatticeVertex {
    type Scalar = f64;
    fn position(&self) -> Point2<f64> {
        self.p
    }
}

type Tin = DelaunayTriangulation<LatticeVertex>;

/// A heap entry: the candidate of face slot `face` as of stamp `stamp`.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    err: f64,
    idx: u32,
    face: FixedFaceHandle<InnerTag>,
    stamp: u32,
}

impl Ord for Candidate {
    /// Largest error first; among equal errors the smaller grid index (deterministic).
    fn cmp(&self, o: &Self) -> Ordering {
        self.err.total_cmp(&o.err).then(o.idx.cmp(&self.idx))
    }
}
impl PartialOrd for Candidate {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl PartialEq for Candidate {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}
impl Eq for Candidate {}

/// The state of one greedy run.
struct Greedy<'a> {
    grid: &'a Grid,
    tin: Tin,
    /// Points that may still become vertices: in the error mask and not yet inserted.
    eligible: Vec<bool>,
    /// Current stamp of each face slot; a heap entry with another stamp is stale.
    stamps: Vec<u32>,
    heap: BinaryHeap<Candidate>,
}

impl Greedy<'_> {
    /// Inserts grid point `idx` (hinted by a nearby vertex) and marks it used.
    fn insert(&mut self, idx: u32, hint: Option<spade::handles::FixedVertexHandle>) {
        let nu = self.grid.nu;
        let (i, j) = (idx as usize % nu, idx as usize / nu);
        let v = LatticeVertex {
            p: Point2::new(i as f64, j as f64),
            idx,
        };
        let h = match hint {
            Some(h) => self.tin.insert_with_hint(v, h),
            None => self.tin.insert(v),
        };
        let h = h.expect("lattice coordinates are finite and small");
        self.eligible[idx as usize] = false;
        // Rescan only the faces around the new vertex (all that the insertion changed).
        let ring: Vec<_> = self
            .tin
            .vertex(h)
            .out_edges()
            .filter_map(|e| e.face().as_inner())
            .map(|f| f.fix())
            .collect();
        for f in ring {
            self.rescan(f);
        }
    }

    /// Gives face slot `f` a new stamp and pushes its fresh candidate, if it has one.
    fn rescan(&mut self, f: FixedFaceHandle<InnerTag>) {
        let slot = f.index();
        if self.stamps.len() <= slot {
            self.stamps.resize(slot + 1, 0);
        }
        self.stamps[slot] = self.stamps[slot].wrapping_add(1);
        let g = self.grid;
        let corners = self.tin.face(f).vertices().map(|v| {
            let d = v.data();
            let k = d.idx as usize;
            let z = g.values[k];
            ScanVertex {
                x: d.p.x as i64,
                y: d.p.y as i64,
                z: [z[0] as f64, z[1] as f64, z[2] as f64],
            }
        });
        if let Some((err, idx)) = scan::max_error(&g.values, &self.eligible, g.nu, &corners) {
            self.heap.push(Candidate {
                err,
                idx,
                face: f,
                stamp: self.stamps[slot],
            });
        }
    }
}

/// Simplifies `grid` into an adaptive triangulation by Garland and Heckbert's greedy
/// insertion (CMU-CS-95-181, 1995), stopping when the largest error is at most
/// `params.rel_threshold` times the grid's largest value, or at the vertex budget
/// ([`MeshParams::vertex_budget`]).
///
/// The error of a point is `max_c |value_c - plane_c|` over the three channels; with
/// `params.inside_only_error` it is measured only at inside points and their 8 neighbours
/// (and the grid maximum is taken over those points too). An all-zero grid (or one with no
/// measured point) gives the two corner triangles. The returned [`MeshStats`] are measured
/// afterwards by looking up the finished mesh at every measured grid point, not read from
/// the heap. Deterministic: the same grid and parameters give the same mesh.
///
/// # Panics
/// If the grid is malformed: `nu` or `nv` under 2 or above 65,536 (vertices are stored as
/// u16 lattice indices), or `values`/`inside` not of length `nu * nv`.
pub fn simplify(grid: &Grid, params: &MeshParams) -> (IrradianceMesh, MeshStats) {
    greedy(grid, params, &CancelToken::never())
        .unwrap_or_else(|| unreachable!("only a cancelled token stops the greedy insertion early"))
}

/// Insertions between two looks at the cancellation token (each is a point location, a
/// Delaunay insertion and the rescans of a few faces: microseconds).
pub const CANCEL_CHECK_INSERTIONS: usize = 256;

/// [`simplify`] that stops once `cancel` is cancelled: checked before the base mesh's scan,
/// every [`CANCEL_CHECK_INSERTIONS`] insertions and before the error is measured.
///
/// # Errors
/// [`Cancelled`] once `cancel` is cancelled; no partial mesh is returned.
///
/// # Panics
/// As [`simplify`].
pub fn simplify_cancellable(
    grid: &Grid,
    params: &MeshParams,
    cancel: &CancelToken,
) -> Result<(IrradianceMesh, MeshStats), Cancelled> {
    cancel.check()?;
    let out = greedy(grid, params, cancel);
    cancel.check()?;
    out.ok_or(Cancelled::Requested)
}

/// The greedy insertion of [`simplify`]; `None` when `cancel` stopped it.
fn greedy(
    grid: &Grid,
    params: &MeshParams,
    cancel: &CancelToken,
) -> Option<(IrradianceMesh, MeshStats)> {
    let (nu, nv) = (grid.nu, grid.nv);
    assert!(
        (2..=super::MAX_LATTICE).contains(&nu) && (2..=super::MAX_LATTICE).contains(&nv),
        "grid of {nu} x {nv} points: each side must be 2..=65536"
    );
    assert_eq!(grid.values.len(), nu * nv, "grid values");
    assert_eq!(grid.inside.len(), nu * nv, "grid inside mask");

    // Error mask, its maximum, and the absolute threshold (guarded against an all-zero grid).
    let mask = error_mask(grid, params.inside_only_error);
    let zmax = super::masked_max(grid, &mask);
    let rel = if params.rel_threshold >= 0.0 {
        params.rel_threshold
    } else {
        0.0
    };
    let threshold = rel * zmax;
    let budget = params.vertex_budget(nu * nv);

    let mut s = Greedy {
        grid,
        tin: Tin::new(),
        eligible: mask,
        stamps: Vec::new(),
        heap: BinaryHeap::new(),
    };

    // Base mesh: the four corners. No candidates before all four are in.
    let corners = [0, nu - 1, (nv - 1) * nu, nv * nu - 1];
    for &c in &corners {
        let nu = grid.nu;
        let v = LatticeVertex {
            p: Point2::new((c % nu) as f64, (c / nu) as f64),
            idx: c as u32,
        };
        s.tin.insert(v).expect("corner coordinates are finite");
        s.eligible[c] = false;
    }
    for f in s.tin.fixed_inner_faces().collect::<Vec<_>>() {
        s.rescan(f);
    }

    // Greedy loop: insert the worst point until it is good enough or the budget is spent.
    if zmax > 0.0 {
        let mut inserted = 0usize;
        while let Some(c) = s.heap.pop() {
            if c.err <= threshold || s.tin.num_vertices() >= budget {
                break;
            }
            inserted += 1;
            if inserted.is_multiple_of(CANCEL_CHECK_INSERTIONS) && cancel.is_cancelled() {
                return None;
            }
            if s.stamps[c.face.index()] != c.stamp {
                continue; // stale: the face has changed since this entry was pushed
            }
            let hint = s.tin.face(c.face).vertices()[0].fix();
            s.insert(c.idx, Some(hint));
        }
    }

    // Export: spade's dense vertex indices are the mesh's index buffer.
    let vertices: Vec<[u16; 2]> = s
        .tin
        .vertices()
        .map(|v| {
            let k = v.data().idx as usize;
            [(k % nu) as u16, (k / nu) as u16]
        })
        .collect();
    let values: Vec<[f32; 3]> = s
        .tin
        .vertices()
        .map(|v| grid.values[v.data().idx as usize])
        .collect();
    let triangles: Vec<[u32; 3]> = s
        .tin
        .inner_faces()
        .map(|f| f.vertices().map(|v| v.fix().index() as u32))
        .collect();
    let mesh = IrradianceMesh::new(
        grid.bounds,
        nu as u32,
        nv as u32,
        vertices,
        values,
        triangles,
    )
    .expect("a Delaunay triangulation of lattice points with the corners tiles the chart");

    if cancel.is_cancelled() {
        return None;
    }
    let stats = super::measure(&mesh, grid, params.inside_only_error, rel);
    Some((mesh, stats))
}
