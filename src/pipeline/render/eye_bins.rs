//! Camera-ray visibility by screen-space bins: the first triangle a primary ray meets,
//! found without walking the BVH.
//!
//! Every primary ray leaves the eye `E` along `d(p) = d0 + p.x dx + p.y dy`, affine in the
//! pixel position `p` ([`RayPlane`]). For a triangle with corners `v_i` let `A_i = v_i - E`,
//! `n_jk = A_j x A_k` and `det = A_0 . n_12`. The ray `E + t d` (t > 0) meets the triangle
//! exactly when `d = a A_0 + b A_1 + c A_2` with `a, b, c >= 0`, and since `d . n_12 = a det`,
//! `d . n_20 = b det` and `d . n_01 = c det`, that is when the three *edge functions*
//! `e_jk(p) = sign(det) d(p) . n_jk` are all `>= 0`. Each is affine in `p`, as in a
//! rasteriser, but no clipping at the eye's plane is needed: the cone test is exact for a
//! triangle that reaches behind the eye (a floor under the camera). The same three numbers
//! give the barycentric weights (`a : b : c`) and the depth: the hit is at
//! `t = |det| / (e_12 + e_20 + e_01)` in units of `d(p)`, which is the depth along the view
//! axis, so the nearest of several triangles has the largest `(sum of e) / |det|`.
//!
//! Watertight: two triangles sharing an edge compute its cross product from the same
//! vertex differences in opposite order, and `a x b = -(b x a)` holds exactly in floating
//! point, as does every product and sum under negation. So the two edge functions are exact
//! negations of each other (after their signs are fixed, the neighbour lies on the other
//! side), and a sample on the edge is inside both (`>= 0`); none falls between.
//!
//! The image is cut into [`TILE`] x [`TILE`] pixel tiles. Each tile lists the triangles
//! whose cone meets it (a conservative test of the edge functions at its corners), nearest
//! first by the triangle's smallest depth, so that a query stops once its best hit is
//! nearer than the next triangle can be. A tile that would list more than [`MAX_TILE_LIST`]
//! triangles is left to the BVH, and so is a scene of more than [`MAX_TRIANGLES`]: the
//! BVH's cost grows with the logarithm of the scene, the bins' with its depth complexity.
//! So is a camera whose eye lies on a triangle (in its plane up to rounding, and within
//! its box): the bins would see it edge-on, as nothing, where the BVH's f32 test reports
//! hits near t = 0. A triangle whose plane merely passes through the eye elsewhere is
//! seen edge-on by both, and left out.
//!
//! Triangles that overlap in one plane (coincident surfaces, common in real MGF files)
//! are a tie that either method may break either way; the LBL office showed 30 such
//! samples in 200,000, the Graz office 424, and no other difference.

use glam::{DVec2, DVec3};
use rayon::prelude::*;

use super::camera::RayPlane;
use crate::scene::accel::SceneAccel;

/// Tile edge, pixels.
pub const TILE: usize = 8;
/// Longest list of a tile answered by the bins; a longer one is left to the BVH.
pub const MAX_TILE_LIST: usize = 24;
/// Largest scene (triangles) binned.
pub const MAX_TRIANGLES: usize = 1 << 18;

/// A triangle prepared for the bins.
#[derive(Clone, Copy, Debug)]
struct BinTriangle {
    /// Edge functions `[a, b, c]` (value `a p.x + b p.y + c`) for the edges opposite
    /// `v0`, `v1` and `v2`, signs fixed so that the inside is `>= 0`.
    edges: [[f64; 3]; 3],
    /// `1 / |det|` (depth `t = 1 / (sum of edge values * inv_det)`).
    inv_det: f64,
    /// Smallest depth along the view axis of the triangle's corners (0 for a triangle that
    /// reaches the eye's plane).
    zmin: f64,
    /// Index into the BVH's triangles.
    triangle: u32,
}

impl BinTriangle {
    /// The three edge values at `p`.
    #[inline]
    fn values(&self, p: DVec2) -> [f64; 3] {
        self.edges.map(|[a, b, c]| a * p.x + b * p.y + c)
    }
}

/// A screen square `x0..x1` x `y0..y1` and the tests of a triangle's edge functions at its
/// four corners, each beyond a rounding margin: affine functions, so what holds at the
/// corners holds over the whole square ([`EyeBins::solid_block`],
/// [`EyeBins::pixel_candidates`]).
struct Square {
    corners: [DVec2; 4],
    /// The far corner, which the margin scales with.
    far: DVec2,
}

impl Square {
    fn new(x0: f64, y0: f64, x1: f64, y1: f64) -> Square {
        Square {
            corners: [
                DVec2::new(x0, y0),
                DVec2::new(x1, y0),
                DVec2::new(x0, y1),
                DVec2::new(x1, y1),
            ],
            far: DVec2::new(x1, y1),
        }
    }

    /// Rounding margin of an edge function over the square: a relative 1e-9 of the size
    /// of its terms, far above the rounding of one evaluation (about 1e-16 of it).
    fn margin(&self, &[a, b, c]: &[f64; 3]) -> f64 {
        1e-9 * (c.abs() + a.abs() * self.far.x + b.abs() * self.far.y)
    }

    /// Every edge function above the margin at every corner: the triangle holds the
    /// square.
    fn holds(&self, tri: &BinTriangle) -> bool {
        tri.edges.iter().all(|edge| {
            let m = self.margin(edge);
            self.corners
                .iter()
                .all(|&p| edge[0] * p.x + edge[1] * p.y + edge[2] > m)
        })
    }

    /// Some edge function below minus the margin at every corner: the triangle misses
    /// the square.
    fn misses(&self, tri: &BinTriangle) -> bool {
        tri.edges.iter().any(|edge| {
            let m = self.margin(edge);
            self.corners
                .iter()
                .all(|&p| edge[0] * p.x + edge[1] * p.y + edge[2] < -m)
        })
    }
}

/// What the bins say about the primary ray through a pixel position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EyeHit {
    /// The bins cannot answer (a crowded tile, or a position outside the image): ask the
    /// BVH.
    Ask,
    /// The ray meets no triangle.
    Miss,
    /// The ray meets `triangle` first, at barycentric weights `bary` of its second and
    /// third corner, at `t` (metres along the unit direction).
    Hit {
        /// Index into the BVH's triangles.
        triangle: u32,
        /// Weights of `v1` and `v2`.
        bary: [f32; 2],
        /// Distance from the eye, metres.
        t: f64,
    },
}

/// The bins of one camera over one scene (see the module documentation).
pub struct EyeBins {
    plane: RayPlane,
    tiles_x: usize,
    tiles_y: usize,
    width: f64,
    height: f64,
    tris: Vec<BinTriangle>,
    /// Tile `k` lists `tris[list[start[k]..start[k + 1]]]`, nearest first (empty for a
    /// crowded tile).
    start: Vec<u32>,
    list: Vec<u32>,
    /// Tiles left to the BVH.
    crowded: Vec<bool>,
}

impl EyeBins {
    /// Bins the triangles of `accel` for the camera `plane` and a `width` x `height` image;
    /// `None` when the scene has more than [`MAX_TRIANGLES`] triangles, the camera is not
    /// finite, or the eye lies on a triangle.
    pub fn new(accel: &SceneAccel, plane: RayPlane, width: u32, height: u32) -> Option<EyeBins> {
        let bvh = accel.bvh();
        let n = bvh.triangle_count();
        if n > MAX_TRIANGLES
            || width == 0
            || height == 0
            || ![plane.eye, plane.forward, plane.d0, plane.dx, plane.dy]
                .iter()
                .all(|v| v.is_finite())
        {
            return None;
        }
        let (w, h) = (width as usize, height as usize);
        let (tiles_x, tiles_y) = (w.div_ceil(TILE), h.div_ceil(TILE));
        // Everything relative to the eye, in the BVH's coordinates (f64 from its f32).
        let eye = plane.eye - accel.origin();
        // In parallel over the triangles (15 ms on one thread for the LBL office's 83,500),
        // in the triangles' order.
        let prepared: Vec<Prepared> = (0..n)
            .into_par_iter()
            .map(|i| {
                if bvh.traceable_normal(i).is_none() {
                    return Prepared::Unseen;
                }
                let a = bvh.triangle(i).map(|v| v.as_dvec3() - eye);
                prepare(&a, &plane, i as u32, w, h)
            })
            .collect();
        let mut tris = Vec::new();
        let mut ranges = Vec::new();
        for p in prepared {
            match p {
                Prepared::Binned(t, r) => {
                    tris.push(t);
                    ranges.push(r);
                }
                Prepared::Unseen => {}
                // The eye lies on a triangle, up to rounding (a camera on a surface, where
                // the BVH reports hits at t ~ 0): the bins would call it invisible, the
                // BVH does not. The BVH renders this camera.
                Prepared::EyeOnTriangle => return None,
            }
        }
        // Nearest first: the lists are filled in this order.
        let mut order: Vec<usize> = (0..tris.len()).collect();
        order.sort_by(|&x, &y| tris[x].zmin.total_cmp(&tris[y].zmin));
        let tris: Vec<BinTriangle> = order.iter().map(|&k| tris[k]).collect();
        let ranges: Vec<TileRange> = order.iter().map(|&k| ranges[k]).collect();
        // Two passes: count per tile, then fill (compressed rows).
        let tiles = tiles_x * tiles_y;
        let mut count = vec![0u32; tiles + 1];
        for_each_tile(&tris, &ranges, tiles_x, |k, _| count[k] += 1);
        let crowded: Vec<bool> = count[..tiles]
            .iter()
            .map(|&c| c as usize > MAX_TILE_LIST)
            .collect();
        let mut start = vec![0u32; tiles + 1];
        for k in 0..tiles {
            let c = if crowded[k] { 0 } else { count[k] };
            start[k + 1] = start[k] + c;
        }
        let mut fill = start.clone();
        let mut list = vec![0u32; start[tiles] as usize];
        for_each_tile(&tris, &ranges, tiles_x, |k, t| {
            if !crowded[k] {
                list[fill[k] as usize] = t as u32;
                fill[k] += 1;
            }
        });
        Some(EyeBins {
            plane,
            tiles_x,
            tiles_y,
            width: width as f64,
            height: height as f64,
            tris,
            start,
            list,
            crowded,
        })
    }

    /// Share of the tiles the bins answer (the rest go to the BVH), for reports and tests.
    pub fn answered_share(&self) -> f64 {
        let c = self.crowded.iter().filter(|&&c| !c).count();
        c as f64 / self.crowded.len().max(1) as f64
    }

    /// The first triangle the primary ray through pixel position `p` meets.
    #[inline]
    pub fn query(&self, p: DVec2) -> EyeHit {
        match self.query_weights(p) {
            BinsHit::Ask => EyeHit::Ask,
            BinsHit::Miss => EyeHit::Miss,
            BinsHit::Hit {
                triangle,
                bary,
                inv_depth,
            } => EyeHit::Hit {
                triangle,
                bary: bary.map(|b| b as f32),
                t: self.distance(p, inv_depth),
            },
        }
    }

    /// [`EyeBins::query`] without the distance (a square root) and with the weights in
    /// f64: what the renderer's flat fast path needs.
    #[inline]
    pub fn query_weights(&self, p: DVec2) -> BinsHit {
        // Also false for NaN.
        if !(p.x >= 0.0 && p.y >= 0.0 && p.x < self.width && p.y < self.height) {
            return BinsHit::Ask;
        }
        // Through u32: the position is in [0, width) x [0, height) here (image sides are
        // u32), and `as u32` is a third of the instructions of `as usize`, whose
        // saturating conversion was 3% of a 512x512 answer's.
        let tx = (p.x as u32 as usize / TILE).min(self.tiles_x - 1);
        let ty = (p.y as u32 as usize / TILE).min(self.tiles_y - 1);
        let k = ty * self.tiles_x + tx;
        if self.crowded[k] {
            return BinsHit::Ask;
        }
        self.query_list(
            &self.list[self.start[k] as usize..self.start[k + 1] as usize],
            p,
        )
    }

    /// The triangles of pixel (x, y)'s tile that may hold a position of the pixel, in the
    /// tile's order (nearest first), into `out`: all but those that miss the pixel's
    /// square (one edge function below minus a rounding margin at its four corners, so
    /// everywhere in it, as [`EyeBins::solid_block`] tests). False, and `out` left as it
    /// is, where the query does not answer from the tile's list (a crowded tile, a pixel
    /// outside the image).
    ///
    /// A pixel that the second pass resamples asks the bins once per sample (16 to 256
    /// of them, all in one pixel): [`EyeBins::query_weights_among`] its candidates gives
    /// the same answers and tests only the two or three triangles that reach the pixel,
    /// where the tile's list holds those of 64 pixels.
    pub fn pixel_candidates(&self, x: usize, y: usize, out: &mut Vec<u32>) -> bool {
        let (tx, ty) = (x / TILE, y / TILE);
        if tx >= self.tiles_x || ty >= self.tiles_y {
            return false;
        }
        let (xf, yf) = (x as f64, y as f64);
        if !(xf + 1.0 <= self.width && yf + 1.0 <= self.height) {
            return false;
        }
        let k = ty * self.tiles_x + tx;
        if self.crowded[k] {
            return false;
        }
        let square = Square::new(xf, yf, xf + 1.0, yf + 1.0);
        out.clear();
        out.extend(
            self.list[self.start[k] as usize..self.start[k + 1] as usize]
                .iter()
                .copied()
                .filter(|&i| !square.misses(&self.tris[i as usize])),
        );
        true
    }

    /// [`EyeBins::query_weights`] at a position `p` of the pixel whose
    /// [`EyeBins::pixel_candidates`] are `candidates`: the same answer (a triangle left out
    /// holds no position of the pixel, so it was never the answer, and the early end of
    /// the list walk only skips triangles that cannot win).
    #[inline]
    pub fn query_weights_among(&self, candidates: &[u32], p: DVec2) -> BinsHit {
        self.query_list(candidates, p)
    }

    /// The nearest of the triangles `list` (indices into `tris`, sorted by smallest
    /// depth) that holds position `p`, with its weights; [`BinsHit::Miss`] for none.
    #[inline(always)]
    fn query_list(&self, list: &[u32], p: DVec2) -> BinsHit {
        // The best hit so far: largest 1 / depth, its triangle and edge values.
        let mut best_w = 0.0f64;
        let mut best: Option<(&BinTriangle, [f64; 3], f64)> = None;
        for &i in list {
            let tri = &self.tris[i as usize];
            // Sorted by smallest depth: once the best hit is nearer than this triangle
            // can be, no later one can beat it.
            if tri.zmin * best_w > 1.0 {
                break;
            }
            let e = tri.values(p);
            if e[0] >= 0.0 && e[1] >= 0.0 && e[2] >= 0.0 {
                let sum = e[0] + e[1] + e[2];
                let w = sum * tri.inv_det;
                // Guard: a zero sum (all three zero) only on a degenerate cone; `w > 0`
                // also rejects NaN.
                if w > best_w {
                    best_w = w;
                    best = Some((tri, e, sum));
                }
            }
        }
        match best {
            None => BinsHit::Miss,
            // sum > 0 and best_w > 0 here (guarded above).
            Some((tri, e, sum)) => BinsHit::Hit {
                triangle: tri.triangle,
                bary: [e[1] / sum, e[2] / sum],
                inv_depth: best_w,
            },
        }
    }

    /// Tiles across and down.
    pub fn tiles(&self) -> (usize, usize) {
        (self.tiles_x, self.tiles_y)
    }

    /// Whether every sample position of tile (`tx`, `ty`) (the square of its pixels, within
    /// the image) sees one triangle first, and which: then [`SolidTile::weights`] answers
    /// [`EyeBins::query_weights`] there without the tile's list. Sufficient, not necessary
    /// (a tile that fails is queried pixel by pixel, as before):
    ///
    /// - a listed triangle T holds the square: its three edge functions exceed a rounding
    ///   margin at the four corners, so (affine) everywhere in it;
    /// - every other listed triangle U either misses the square (one edge function below
    ///   minus the margin at all four corners) or lies behind T there: the 1 / depth of
    ///   U's plane is below T's at the four corners. Both are affine in the position (the
    ///   sum of the edge values times `1 / |det|`), so then over the whole square.
    ///
    /// Then the per-pixel query, which returns the listed triangle of largest 1 / depth
    /// among those that hold the position, returns T at every position of the square.
    pub fn solid_tile(&self, tx: usize, ty: usize) -> Option<SolidTile<'_>> {
        self.solid_block(tx * TILE, ty * TILE, (tx + 1) * TILE, (ty + 1) * TILE)
    }

    /// [`EyeBins::solid_tile`] for the pixels `x0..x1` x `y0..y1` of one tile (clipped to
    /// the image): a part of a tile across an edge may still see one triangle.
    pub fn solid_block(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> Option<SolidTile<'_>> {
        let (tx, ty) = (x0 / TILE, y0 / TILE);
        if tx >= self.tiles_x || ty >= self.tiles_y || x1 <= x0 || y1 <= y0 {
            return None;
        }
        if x1 > (tx + 1) * TILE || y1 > (ty + 1) * TILE {
            return None;
        }
        let k = ty * self.tiles_x + tx;
        if self.crowded[k] {
            return None;
        }
        let (x0, y0) = (x0 as f64, y0 as f64);
        let (x1, y1) = ((x1 as f64).min(self.width), (y1 as f64).min(self.height));
        let square = Square::new(x0, y0, x1, y1);
        let corners = square.corners;
        let list = &self.list[self.start[k] as usize..self.start[k + 1] as usize];
        let holds = |tri: &BinTriangle| square.holds(tri);
        let misses = |tri: &BinTriangle| square.misses(tri);
        // 1 / depth of a triangle's plane at the corners (affine in the position; not
        // positive where the plane lies behind the eye or is parallel to the ray).
        let inv_depth =
            |u: &BinTriangle| corners.map(|p| u.values(p).iter().sum::<f64>() * u.inv_det);
        // U is behind T wherever U could be seen: T's 1 / depth exceeds that of U's plane
        // at the four corners (the difference is affine, so over the whole square).
        let behind = |u: &BinTriangle, w_t: &[f64; 4]| {
            inv_depth(u)
                .iter()
                .zip(w_t)
                .all(|(&wu, &wt)| wt - wu > 1e-9 * (wt.abs() + wu.abs()))
        };
        // Every triangle that holds the square is a candidate (a nearer one may hold it
        // too: the list is sorted by smallest depth, not by depth here).
        list.iter().enumerate().find_map(|(cover, &c)| {
            let t = &self.tris[c as usize];
            if !holds(t) {
                return None;
            }
            let w_t = inv_depth(t);
            // Guard: also false for NaN.
            if !w_t.iter().all(|&w| w > 0.0) {
                return None;
            }
            let alone = list.iter().enumerate().all(|(j, &i)| {
                let u = &self.tris[i as usize];
                j == cover || misses(u) || behind(u, &w_t)
            });
            alone.then_some(SolidTile { tri: t })
        })
    }

    /// Distance from the eye (metres) of the hit at pixel position `p` whose
    /// [`BinsHit::Hit::inv_depth`] is `inv_depth` (> 0).
    #[inline]
    pub fn distance(&self, p: DVec2, inv_depth: f64) -> f64 {
        let d = self.plane.d0 + self.plane.dx * p.x + self.plane.dy * p.y;
        d.length() / inv_depth
    }
}

/// A tile whose sample positions all see one triangle first ([`EyeBins::solid_tile`]).
#[derive(Clone, Copy, Debug)]
pub struct SolidTile<'b> {
    tri: &'b BinTriangle,
}

impl SolidTile<'_> {
    /// The triangle (index into the BVH's triangles).
    pub fn triangle(&self) -> u32 {
        self.tri.triangle
    }

    /// The weights of corners 1 and 2 at position `p` of the tile: what
    /// [`EyeBins::query_weights`] gives there, from the same numbers. `None` only where
    /// the position is not inside (outside the tile, or NaN): ask the bins then.
    #[inline]
    pub fn weights(&self, p: DVec2) -> Option<[f64; 2]> {
        let e = self.tri.values(p);
        if e[0] >= 0.0 && e[1] >= 0.0 && e[2] >= 0.0 {
            let sum = e[0] + e[1] + e[2];
            // Guard: as in the query, a positive 1 / depth (false for NaN) means sum > 0.
            if sum * self.tri.inv_det > 0.0 {
                return Some([e[1] / sum, e[2] / sum]);
            }
        }
        None
    }
}

/// [`EyeBins::query_weights`]: [`EyeHit`] with f64 weights and the depth left implicit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BinsHit {
    /// The bins cannot answer: ask the BVH.
    Ask,
    /// The ray meets no triangle.
    Miss,
    /// The ray meets `triangle` first.
    Hit {
        /// Index into the BVH's triangles.
        triangle: u32,
        /// Weights of `v1` and `v2`.
        bary: [f64; 2],
        /// 1 / depth along the view axis, in units of the ray plane's direction (> 0);
        /// [`EyeBins::distance`] turns it into metres.
        inv_depth: f64,
    },
}

/// The tiles a triangle's screen box covers: `x0..x1`, `y0..y1` (tile indices).
#[derive(Clone, Copy, Debug)]
struct TileRange {
    x0: usize,
    x1: usize,
    y0: usize,
    y1: usize,
}

/// Calls `f(tile, triangle)` for every tile of every triangle's range that its cone may
/// meet: a tile is skipped when one edge function is negative at all four of its corners
/// (by a margin, so that rounding never drops a tile that holds an inside sample).
fn for_each_tile(
    tris: &[BinTriangle],
    ranges: &[TileRange],
    tiles_x: usize,
    mut f: impl FnMut(usize, usize),
) {
    for (t, (tri, r)) in tris.iter().zip(ranges).enumerate() {
        for ty in r.y0..r.y1 {
            let (y0, y1) = ((ty * TILE) as f64, ((ty + 1) * TILE) as f64);
            for tx in r.x0..r.x1 {
                let (x0, x1) = ((tx * TILE) as f64, ((tx + 1) * TILE) as f64);
                let outside = tri.edges.iter().any(|&[a, b, c]| {
                    let hi = c + (a * x0).max(a * x1) + (b * y0).max(b * y1);
                    let scale = c.abs() + a.abs() * x1.max(1.0) + b.abs() * y1.max(1.0);
                    hi < -1e-9 * scale
                });
                if !outside {
                    f(ty * tiles_x + tx, t);
                }
            }
        }
    }
}

/// A triangle prepared for the bins.
enum Prepared {
    /// Binned, with the tiles its screen box covers.
    Binned(BinTriangle, TileRange),
    /// No primary ray can meet it (behind the eye, off the image, or not finite).
    Unseen,
    /// The eye lies on it, up to rounding.
    EyeOnTriangle,
}

/// Prepares triangle `a` (corners relative to the eye) for the bins.
fn prepare(a: &[DVec3; 3], plane: &RayPlane, triangle: u32, w: usize, h: usize) -> Prepared {
    let det = a[0].dot(a[1].cross(a[2]));
    // A non-finite det means a non-finite corner (the BVH never hits such a triangle).
    if !det.is_finite() {
        return Prepared::Unseen;
    }
    // The eye's distance to the triangle's plane is |det| / |ng| (ng = (v1 - v0) x (v2 - v0),
    // twice the area; non-zero for a traceable triangle). Within about 1e-6 of the
    // corners' distance, the f32 corners and the eye's rounding decide the side. On the
    // triangle itself (the eye within its box, with that margin) the BVH then reports hits
    // at t ~ 0 over half the image, which the bins cannot; the camera goes to the BVH.
    // Elsewhere in the plane the triangle is seen edge-on: no area, whichever way the
    // rounding goes (the LBL office's bench camera has its eye 37 nm from the plane of a
    // triangle across the room). Written without the division.
    let ng = (a[1] - a[0]).cross(a[2] - a[0]);
    let extent = a.iter().map(|v| v.length()).fold(0.0f64, f64::max);
    if det.abs() <= 1e-6 * extent * ng.length() {
        let margin = DVec3::splat(1e-6 * extent);
        let lo = a[0].min(a[1]).min(a[2]) - margin;
        let hi = a[0].max(a[1]).max(a[2]) + margin;
        // The eye is the origin here.
        return if lo.cmple(DVec3::ZERO).all() && hi.cmpge(DVec3::ZERO).all() {
            Prepared::EyeOnTriangle
        } else {
            Prepared::Unseen
        };
    }
    let z = a.map(|v| v.dot(plane.forward));
    // Every point with t > 0 has depth > 0: a triangle wholly at or behind the eye's plane
    // is never seen.
    if z.iter().all(|&z| z <= 0.0) {
        return Prepared::Unseen;
    }
    let s = det.signum();
    let edge = |n: DVec3| {
        [
            s * n.dot(plane.dx),
            s * n.dot(plane.dy),
            s * n.dot(plane.d0),
        ]
    };
    let tri = BinTriangle {
        edges: [
            edge(a[1].cross(a[2])),
            edge(a[2].cross(a[0])),
            edge(a[0].cross(a[1])),
        ],
        inv_det: 1.0 / det.abs(),
        zmin: z[0].min(z[1]).min(z[2]).max(0.0),
        triangle,
    };
    // The screen box: the projected corners when all are well in front of the eye, else
    // the whole image (a triangle reaching the eye's plane projects without bound; the
    // corner test of `for_each_tile` trims its tiles).
    let (tiles_x, tiles_y) = (w.div_ceil(TILE), h.div_ceil(TILE));
    let range = if z.iter().all(|&z| z > 1e-6 * extent) {
        let (mut lo, mut hi) = (DVec2::INFINITY, DVec2::NEG_INFINITY);
        let (lx, ly) = (plane.dx.length_squared(), plane.dy.length_squared());
        for (v, z) in a.iter().zip(z) {
            // On the image plane at depth 1: v / z = d0 + px dx + py dy (guard: z > 0).
            let q = *v / z - plane.d0;
            let p = DVec2::new(q.dot(plane.dx) / lx, q.dot(plane.dy) / ly);
            lo = lo.min(p);
            hi = hi.max(p);
        }
        // One pixel of margin against the rounding of the projection.
        let x0 = ((lo.x - 1.0).max(0.0) as usize / TILE).min(tiles_x);
        let y0 = ((lo.y - 1.0).max(0.0) as usize / TILE).min(tiles_y);
        let x1 = (((hi.x + 1.0).min(w as f64).max(0.0) as usize) / TILE + 1).min(tiles_x);
        let y1 = (((hi.y + 1.0).min(h as f64).max(0.0) as usize) / TILE + 1).min(tiles_y);
        if hi.x + 1.0 < 0.0 || hi.y + 1.0 < 0.0 || lo.x - 1.0 >= w as f64 || lo.y - 1.0 >= h as f64
        {
            return Prepared::Unseen;
        }
        TileRange { x0, x1, y0, y1 }
    } else {
        TileRange {
            x0: 0,
            x1: tiles_x,
            y0: 0,
            y1: tiles_y,
        }
    };
    if !tri.edges.iter().flatten().all(|c| c.is_finite()) || !tri.inv_det.is_finite() {
        return Prepared::Unseen;
    }
    Prepared::Binned(tri, range)
}
