//! Point location and interpolation in a mesh: a uniform grid of cells over the chart
//! rectangle, each listing the triangles that overlap it, built once per mesh (at
//! construction or load). A lookup clamps the point onto the rectangle, finds its cell in
//! O(1), tests the few triangles listed there with precomputed barycentric planes and
//! interpolates the three vertex values. No walk, no locks: the index is plain data, so a
//! mesh is `Send + Sync` and many render threads share it.
//!
//! The cell count is [`CELLS_PER_TRIANGLE`] times the triangle count, laid out with the
//! rectangle's lattice aspect ratio; a triangle is listed in every cell its closed region
//! meets (bounding box, then a separating-edge test), so the cells cover the rectangle and
//! every cell lists at least one triangle.

use glam::{DVec2, DVec3};

use crate::scene::surface::ChartBounds;

/// Cells per triangle. Adaptive meshes crowd small triangles together, so the cells are
/// made finer than one per triangle; 2 keeps the mean list at about 3 entries.
pub const CELLS_PER_TRIANGLE: f64 = 2.0;

/// Most cells of one index (keeps cell numbers in u32 for any mesh that validates).
const MAX_CELLS: f64 = (1u64 << 26) as f64;

/// Barycentric slack: a point this far outside a triangle (in barycentric units) still
/// counts as inside it (the error it makes is of the same order, ~1e-9 of a value).
const INSIDE_EPS: f64 = 1e-9;

/// `x` clamped onto `[0, hi]`, NaN to 0: plain comparisons (one `maxsd` and one `minsd`),
/// not `f64::max`'s NaN handling.
#[inline(always)]
fn clamp_lattice(x: f64, hi: f64) -> f64 {
    let x = if x > 0.0 { x } else { 0.0 };
    if x < hi { x } else { hi }
}

/// A triangle ready for lookups: barycentric weights of corners 1 and 2 as planes over
/// lattice coordinates, `l_k = a_k (x - ox) + b_k (y - oy)`, and the corner values.
#[derive(Debug, Clone, Copy)]
struct FastTri {
    o: [f64; 2],
    w1: [f64; 2],
    w2: [f64; 2],
    z: [[f32; 3]; 3],
}

impl FastTri {
    /// Barycentric weights (l0, l1, l2) of lattice point (x, y).
    #[inline(always)]
    fn weights(&self, x: f64, y: f64) -> (f64, f64, f64) {
        let (dx, dy) = (x - self.o[0], y - self.o[1]);
        let l1 = self.w1[0] * dx + self.w1[1] * dy;
        let l2 = self.w2[0] * dx + self.w2[1] * dy;
        (1.0 - l1 - l2, l1, l2)
    }

    /// The value at weights (l0, l1, l2).
    #[inline(always)]
    fn interpolate(&self, l0: f64, l1: f64, l2: f64) -> DVec3 {
        let z = |k: usize| {
            DVec3::new(
                self.z[k][0] as f64,
                self.z[k][1] as f64,
                self.z[k][2] as f64,
            )
        };
        z(0) * l0 + z(1) * l1 + z(2) * l2
    }
}

/// The per-mesh cell index (see the module doc).
#[derive(Debug, Clone)]
pub(crate) struct TriangleIndex {
    /// Chart lower corner, metres.
    min: DVec2,
    /// Lattice units per metre (0 along a zero-width side).
    to_lattice: DVec2,
    /// Upper lattice coordinates (nu - 1, nv - 1).
    hi: DVec2,
    /// Cells per lattice unit.
    to_cell: DVec2,
    gx: u32,
    gy: u32,
    /// Cell c lists `cell_tris[cell_start[c]..cell_start[c + 1]]`.
    cell_start: Vec<u32>,
    cell_tris: Vec<u32>,
    tris: Vec<FastTri>,
    /// Per triangle, the neighbour across the edge opposite each corner (`u32::MAX` on the
    /// rectangle's border), for the hinted lookup's walk.
    adjacent: Vec<[u32; 3]>,
    /// Per triangle of the index, its number in the mesh (the index keeps them in another
    /// order, see [`TriangleIndex::new`]; for tests).
    #[cfg(test)]
    order: Vec<u32>,
}

/// Bits of `v` (below 2^32) spread to the even bit positions of a u64.
fn interleave(v: u32) -> u64 {
    let mut x = v as u64;
    x = (x | (x << 16)) & 0x0000_ffff_0000_ffff;
    x = (x | (x << 8)) & 0x00ff_00ff_00ff_00ff;
    x = (x | (x << 4)) & 0x0f0f_0f0f_0f0f_0f0f;
    x = (x | (x << 2)) & 0x3333_3333_3333_3333;
    (x | (x << 1)) & 0x5555_5555_5555_5555
}

/// Steps a hinted lookup walks toward its point before it asks the cell index.
const WALK_STEPS: usize = 3;

impl TriangleIndex {
    /// Builds the index of a mesh that satisfies the [`super::IrradianceMesh`] invariants.
    pub fn new(
        b: ChartBounds,
        nu: u32,
        nv: u32,
        vertices: &[[u16; 2]],
        values: &[[f32; 3]],
        triangles: &[[u32; 3]],
    ) -> TriangleIndex {
        // The triangles in the Morton order of their centroids: a renderer's lookups walk
        // from each triangle to its neighbours, which are then mostly near it in memory
        // too (the mesh's own order is its simplification's). Everything below numbers
        // the triangles in this order; `order` maps back.
        let mut order: Vec<u32> = (0..triangles.len() as u32).collect();
        let morton = |t: &[u32; 3]| {
            let c = t.iter().fold([0u32; 2], |a, &k| {
                let [i, j] = vertices[k as usize];
                [a[0] + i as u32, a[1] + j as u32]
            });
            // Sums of three u16 coordinates fit 18 bits; interleaved, 36.
            interleave(c[0]) | (interleave(c[1]) << 1)
        };
        order.sort_by_key(|&t| morton(&triangles[t as usize]));
        let sorted: Vec<[u32; 3]> = order.iter().map(|&t| triangles[t as usize]).collect();
        let triangles = &sorted[..];
        let hi = DVec2::new((nu - 1) as f64, (nv - 1) as f64);
        let ext = b.max - b.min;
        let to_lattice = DVec2::new(
            if ext.x > 0.0 { hi.x / ext.x } else { 0.0 },
            if ext.y > 0.0 { hi.y / ext.y } else { 0.0 },
        );

        // Precompute barycentric planes (CCW, non-degenerate: checked by validate).
        let tris: Vec<FastTri> = triangles
            .iter()
            .map(|t| {
                let p = t.map(|k| {
                    let [i, j] = vertices[k as usize];
                    [i as f64, j as f64]
                });
                let (e1, e2) = (
                    [p[1][0] - p[0][0], p[1][1] - p[0][1]],
                    [p[2][0] - p[0][0], p[2][1] - p[0][1]],
                );
                let d = e1[0] * e2[1] - e1[1] * e2[0];
                FastTri {
                    o: p[0],
                    // l1 = cross(q, e2) / d, l2 = cross(e1, q) / d with q = p - p0.
                    w1: [e2[1] / d, -e2[0] / d],
                    w2: [-e1[1] / d, e1[0] / d],
                    z: t.map(|k| values[k as usize]),
                }
            })
            .collect();

        // Cell layout: about CELLS_PER_TRIANGLE cells a triangle, square in lattice units,
        // never finer than the lattice.
        let target = (triangles.len() as f64 * CELLS_PER_TRIANGLE).clamp(1.0, MAX_CELLS);
        let gx = (target * hi.x / hi.y).sqrt().round().clamp(1.0, hi.x) as u32;
        let gy = (target / gx as f64).round().clamp(1.0, hi.y) as u32;
        let to_cell = DVec2::new(gx as f64 / hi.x, gy as f64 / hi.y);
        let cell_size = DVec2::new(hi.x / gx as f64, hi.y / gy as f64);

        // Two passes over (triangle, overlapped cell): count, then fill (CSR layout).
        let ncell = gx as usize * gy as usize;
        let mut cell_start = vec![0u32; ncell + 1];
        let mut cell_tris = Vec::new();
        for pass in 0..2 {
            let mut fill = cell_start.clone();
            if pass == 1 {
                cell_tris = vec![0u32; cell_start[ncell] as usize];
            }
            for (t, tri) in triangles.iter().enumerate() {
                let p = tri.map(|k| {
                    let [i, j] = vertices[k as usize];
                    DVec2::new(i as f64, j as f64)
                });
                let lo = p[0].min(p[1]).min(p[2]);
                let up = p[0].max(p[1]).max(p[2]);
                let c0 = cell_of(lo * to_cell - 1e-9, gx, gy);
                let c1 = cell_of(up * to_cell + 1e-9, gx, gy);
                for cj in c0.1..=c1.1 {
                    for ci in c0.0..=c1.0 {
                        let r0 = DVec2::new(ci as f64, cj as f64) * cell_size;
                        if !overlaps(&p, r0, r0 + cell_size) {
                            continue;
                        }
                        let c = (cj * gx + ci) as usize;
                        if pass == 0 {
                            cell_start[c + 1] += 1;
                        } else {
                            cell_tris[fill[c] as usize] = t as u32;
                            fill[c] += 1;
                        }
                    }
                }
            }
            if pass == 0 {
                for c in 0..ncell {
                    cell_start[c + 1] += cell_start[c];
                }
            }
        }

        // Neighbours: each edge's two triangles, found by sorting the edges by their
        // corners (an edge on the border has one).
        let mut adjacent = vec![[u32::MAX; 3]; triangles.len()];
        let mut edges: Vec<(u32, u32, u32, u8)> = Vec::with_capacity(3 * triangles.len());
        for (t, tri) in triangles.iter().enumerate() {
            for k in 0..3 {
                let (a, b) = (tri[(k + 1) % 3], tri[(k + 2) % 3]);
                edges.push((a.min(b), a.max(b), t as u32, k as u8));
            }
        }
        edges.sort_unstable();
        for pair in edges.windows(2) {
            let ((a0, b0, t0, k0), (a1, b1, t1, k1)) = (pair[0], pair[1]);
            if (a0, b0) == (a1, b1) {
                adjacent[t0 as usize][k0 as usize] = t1;
                adjacent[t1 as usize][k1 as usize] = t0;
            }
        }

        TriangleIndex {
            min: b.min,
            to_lattice,
            hi,
            to_cell,
            gx,
            gy,
            cell_start,
            cell_tris,
            tris,
            adjacent,
            #[cfg(test)]
            order,
        }
    }

    /// The value at chart point `uv` (see [`super::IrradianceMesh::lookup`]).
    #[inline]
    pub fn lookup(&self, uv: DVec2) -> DVec3 {
        let (x, y) = self.lattice(uv);
        self.locate(x, y).0
    }

    /// [`TriangleIndex::lookup`] that first tries triangle `*hint`, and leaves in `*hint`
    /// the triangle that held the point (`u32::MAX`, or any out-of-range index: no hint).
    /// Neighbouring pixels mostly fall in one mesh triangle, and one barycentric test then
    /// replaces the cell's list. The value is the same up to rounding: where the hinted
    /// triangle and the cell's first holder differ, the point is on their shared edge
    /// (within `INSIDE_EPS`), where the interpolation is continuous.
    #[inline]
    pub fn lookup_near(&self, uv: DVec2, hint: &mut u32) -> DVec3 {
        self.lookup_lattice_near(self.lattice_unclamped(uv), hint)
    }

    /// Lattice coordinates of chart point `uv`, not clamped onto the rectangle: an affine
    /// map, so that a caller may interpolate them (see
    /// [`super::IrradianceMesh::lattice_of`]).
    #[inline(always)]
    pub fn lattice_unclamped(&self, uv: DVec2) -> DVec2 {
        (uv - self.min) * self.to_lattice
    }

    /// [`TriangleIndex::lookup_near`] of the point with lattice coordinates `l` (from
    /// [`TriangleIndex::lattice_unclamped`]), clamped onto the rectangle first (`max`
    /// first: it maps NaN to 0).
    #[inline]
    pub fn lookup_lattice_near(&self, l: DVec2, hint: &mut u32) -> DVec3 {
        let (x, y) = (clamp_lattice(l.x, self.hi.x), clamp_lattice(l.y, self.hi.y));
        // The hinted triangle, then a few steps toward the point, each across the edge
        // opposite the most negative weight: a fifth of a 1 spp render's lookups missed
        // their hint, and each asked the cell index (a cell's list, cold in cache), where
        // the point is mostly in a neighbour.
        let mut t = *hint as usize;
        for _ in 0..=WALK_STEPS {
            let Some(tri) = self.tris.get(t) else { break };
            let (l0, l1, l2) = tri.weights(x, y);
            // Three comparisons rather than f64::min's NaN handling (an eighth of a 1 spp
            // render went to such minima); false for NaN, which goes to the full search.
            if l0 >= -INSIDE_EPS && l1 >= -INSIDE_EPS && l2 >= -INSIDE_EPS {
                *hint = t as u32;
                return tri.interpolate(l0, l1, l2);
            }
            let k = if l0 <= l1 && l0 <= l2 {
                0
            } else if l1 <= l2 {
                1
            } else {
                2
            };
            t = self.adjacent[t][k] as usize;
        }
        let (v, t) = self.locate(x, y);
        *hint = t;
        v
    }

    /// Lattice point `l` clamped onto the rectangle, as [`TriangleIndex::lookup_lattice_near`]
    /// clamps it.
    #[inline(always)]
    pub fn clamped_lattice(&self, l: DVec2) -> DVec2 {
        DVec2::new(clamp_lattice(l.x, self.hi.x), clamp_lattice(l.y, self.hi.y))
    }

    /// Whether triangle `t` holds the clamped lattice point `l` as the hinted lookup tests
    /// it first: then the lookup with hint `t` reads `t`'s interpolation at `l`, which is
    /// affine in `l`. False for a `t` that names no triangle and for NaN.
    #[inline(always)]
    pub fn holds_lattice(&self, t: u32, l: DVec2) -> bool {
        self.tris.get(t as usize).is_some_and(|tri| {
            let (l0, l1, l2) = tri.weights(l.x, l.y);
            l0 >= -INSIDE_EPS && l1 >= -INSIDE_EPS && l2 >= -INSIDE_EPS
        })
    }

    /// `uv` in lattice units, clamped onto the rectangle (`max` first: it maps NaN to 0).
    #[inline(always)]
    fn lattice(&self, uv: DVec2) -> (f64, f64) {
        let l = self.lattice_unclamped(uv);
        (clamp_lattice(l.x, self.hi.x), clamp_lattice(l.y, self.hi.y))
    }

    /// The value at lattice point (x, y) and the triangle that gave it.
    #[inline(always)]
    fn locate(&self, x: f64, y: f64) -> (DVec3, u32) {
        let ci = ((x * self.to_cell.x) as u32).min(self.gx - 1);
        let cj = ((y * self.to_cell.y) as u32).min(self.gy - 1);
        let c = (cj * self.gx + ci) as usize;
        let list = &self.cell_tris[self.cell_start[c] as usize..self.cell_start[c + 1] as usize];

        // First triangle that holds the point; else the least-outside one, clamped.
        let mut best = (f64::NEG_INFINITY, 0usize);
        for &t in list {
            let tri = &self.tris[t as usize];
            let (l0, l1, l2) = tri.weights(x, y);
            let m = l0.min(l1).min(l2);
            if m >= -INSIDE_EPS {
                return (tri.interpolate(l0, l1, l2), t);
            }
            if m > best.0 {
                best = (m, t as usize);
            }
        }
        // A clamped value is not a hint: the next point may be inside another triangle.
        (self.clamped(best.1, x, y), u32::MAX)
    }

    /// Interpolation in triangle `t` with its weights clamped to >= 0 and renormalised
    /// (for rounding cases on edges; their sum is 1 before clamping, so at least one is
    /// positive).
    #[cold]
    fn clamped(&self, t: usize, x: f64, y: f64) -> DVec3 {
        let Some(tri) = self.tris.get(t) else {
            return DVec3::ZERO;
        };
        let (l0, l1, l2) = tri.weights(x, y);
        let (l0, l1, l2) = (l0.max(0.0), l1.max(0.0), l2.max(0.0));
        let s = l0 + l1 + l2;
        if s.is_nan() || s <= 0.0 {
            return tri.interpolate(1.0, 0.0, 0.0);
        }
        tri.interpolate(l0 / s, l1 / s, l2 / s)
    }

    /// Bytes held.
    pub fn memory_bytes(&self) -> usize {
        self.cell_start.len() * 4
            + self.cell_tris.len() * 4
            + self.tris.len() * (size_of::<FastTri>() + size_of::<[u32; 3]>())
    }

    /// Per triangle, the neighbour across the edge opposite each corner (tests).
    #[cfg(test)]
    pub fn adjacent(&self) -> &[[u32; 3]] {
        &self.adjacent
    }

    /// Per triangle of the index, its number in the mesh (tests).
    #[cfg(test)]
    pub fn order(&self) -> &[u32] {
        &self.order
    }

    /// Mean triangles listed per cell (for tuning and the bench report).
    #[cfg(test)]
    pub fn mean_list_len(&self) -> f64 {
        self.cell_tris.len() as f64 / (self.gx as f64 * self.gy as f64)
    }
}

/// Cell (i, j) of a point in cell units, clamped onto the cell grid.
fn cell_of(p: DVec2, gx: u32, gy: u32) -> (u32, u32) {
    (
        (p.x.max(0.0) as u32).min(gx - 1),
        (p.y.max(0.0) as u32).min(gy - 1),
    )
}

/// Whether the closed CCW triangle `p` meets the rectangle `[r0, r1]` (with a small slack,
/// so that touching counts). The boxes are known to overlap; this tests the edge lines.
fn overlaps(p: &[DVec2; 3], r0: DVec2, r1: DVec2) -> bool {
    let corners = [r0, DVec2::new(r1.x, r0.y), r1, DVec2::new(r0.x, r1.y)];
    (0..3).all(|k| {
        let (a, b) = (p[k], p[(k + 1) % 3]);
        let e = b - a;
        let tol = 1e-7 * (e.x.abs() + e.y.abs());
        corners.iter().any(|&c| e.perp_dot(c - a) >= -tol)
    })
}
