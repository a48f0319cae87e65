//! A four-wide BVH laid out for single-ray traversal with SSE: every node holds the boxes
//! of its (up to) four children as six `Vec4` (structure of arrays), so one visit tests
//! four boxes with a dozen vector instructions.
//!
//! Built from obvhs' PLOC BVH2 (with its reinsertion and SAH leaf collapse) by pulling the
//! largest grandchildren up into each node until it has four children. It replaced obvhs'
//! compressed wide BVH traversal, whose node decoding dominated the cost of a ray in small
//! scenes (the Cornell box: 2.7 triangle tests, about 37 ns, of 157 ns per random ray).
//!
//! The slab test takes each axis's near and far planes by the sign of the inverse
//! direction (an empty child slot is an inverted box, which therefore never hits) and is
//! conservative because [`super::TriangleBvh`] pads every triangle's box (see there): a ray
//! that hits a triangle at `t` is inside the padded box by at least 1.5 padding widths on
//! every axis there, far more than the rounding of `(plane - o) * inv_d` for origins within
//! a few scene sizes of the world origin. Every input is finite (the inverse direction is
//! capped, coordinates are bounded by [`super::MAX_COORDINATE`]), so no NaN reaches a
//! comparison.

use std::mem::MaybeUninit;

use glam::{BVec4A, Vec3A, Vec4};
use obvhs::{BvhBuildParams, aabb::Aabb, bvh2::builder::build_bvh2};

/// Children per node.
const WIDTH: usize = 4;

/// Coordinate of an empty slot's inverted box: its min is `+EMPTY`, its max `-EMPTY`.
const EMPTY: f32 = 1e30;

/// A node: the boxes of up to four children, then what each child is.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(64))]
struct Node {
    /// `[min_x, min_y, min_z, max_x, max_y, max_z]`, one lane per child.
    planes: [Vec4; 6],
    /// Inner child: its node index. Leaf: its first leaf slot.
    index: [u32; WIDTH],
    /// 0: inner child (or empty slot); otherwise the leaf's number of triangles.
    count: [u32; WIDTH],
}

/// Entries kept on the traversal stack: node index and its entry distance.
type Pending = (u32, f32);

/// Entries held without allocation; a deeper traversal spills into a `Vec`.
const INLINE_STACK: usize = 32;

/// The traversal stack: [`INLINE_STACK`] entries inline, more on the heap (a degenerate
/// tree deeper than that must not drop nodes, as obvhs' fixed 32-entry stack did).
///
/// The inline entries start uninitialised: zeroing them was a `memset` call per ray, 3% of
/// a photon ray's instructions (callgrind, Cornell box).
struct Stack {
    inline: [MaybeUninit<Pending>; INLINE_STACK],
    /// Entries `..len` of `inline` are initialised.
    len: usize,
    spill: Vec<Pending>,
}

impl Stack {
    #[inline(always)]
    fn new() -> Stack {
        Stack {
            inline: [const { MaybeUninit::uninit() }; INLINE_STACK],
            len: 0,
            spill: Vec::new(),
        }
    }

    #[inline(always)]
    fn push(&mut self, e: Pending) {
        if self.len < INLINE_STACK {
            self.inline[self.len].write(e);
            self.len += 1;
        } else {
            self.spill.push(e);
        }
    }

    #[inline(always)]
    fn pop(&mut self) -> Option<Pending> {
        if let Some(e) = self.spill.pop() {
            return Some(e);
        }
        if self.len == 0 {
            return None;
        }
        self.len -= 1;
        // SAFETY: entries below the old `len` were written by `push` (the only place that
        // raises `len`), and `Pending` is `Copy`, so reading one leaves it valid.
        Some(unsafe { self.inline[self.len].assume_init() })
    }
}

/// The traversal's view of a ray: origin, capped inverse direction and parameter range,
/// all in the traversal's units.
#[derive(Clone, Copy, Debug)]
pub struct TraversalRay {
    /// Origin (m).
    pub origin: Vec3A,
    /// Inverse direction, every component finite and non-zero.
    pub inv_direction: Vec3A,
    /// Smallest parameter of interest.
    pub tmin: f32,
    /// Largest parameter of interest.
    pub tmax: f32,
}

/// A ray prepared for the four-lane slab test.
struct Lanes {
    /// Per axis: index into [`Node::planes`] of the near plane (the min plane for a
    /// non-negative inverse direction, else the max plane) and of the far one.
    near: [usize; 3],
    far: [usize; 3],
    o: [Vec4; 3],
    inv: [Vec4; 3],
    tmin: Vec4,
}

impl Lanes {
    #[inline(always)]
    fn new(r: &TraversalRay) -> Lanes {
        let (inv, o) = (r.inv_direction, r.origin);
        // The sign bits of the inverse direction, one per axis (its components are never
        // zero, so this is `inv < 0`).
        let neg = inv.is_negative_bitmask() as usize;
        let (nx, ny, nz) = (neg & 1, (neg >> 1) & 1, (neg >> 2) & 1);
        Lanes {
            near: [3 * nx, 1 + 3 * ny, 2 + 3 * nz],
            far: [3 - 3 * nx, 4 - 3 * ny, 5 - 3 * nz],
            o: [Vec4::splat(o.x), Vec4::splat(o.y), Vec4::splat(o.z)],
            inv: [Vec4::splat(inv.x), Vec4::splat(inv.y), Vec4::splat(inv.z)],
            tmin: Vec4::splat(r.tmin),
        }
    }

    /// Entry distances of the four children and which of them the ray enters within
    /// `[tmin, tmax]`.
    #[inline(always)]
    fn test(&self, n: &Node, tmax: f32) -> (Vec4, BVec4A) {
        let p = &n.planes;
        let tn = |a: usize| (p[self.near[a]] - self.o[a]) * self.inv[a];
        let tf = |a: usize| (p[self.far[a]] - self.o[a]) * self.inv[a];
        let near = tn(0).max(tn(1)).max(tn(2)).max(self.tmin);
        let far = tf(0).min(tf(1)).min(tf(2)).min(Vec4::splat(tmax));
        (near, near.cmple(far))
    }
}

/// The flattened tree.
#[derive(Clone, Debug)]
pub struct Bvh4 {
    /// Node 0 is the root (a tree that is one leaf is a root with one child).
    nodes: Vec<Node>,
    /// Input box index of each leaf slot: leaves address slots `index..index + count`.
    pub primitive_indices: Vec<u32>,
}

impl Bvh4 {
    /// Builds over `boxes` (not empty) with `params`.
    pub fn build(boxes: &[Aabb], params: BvhBuildParams) -> Bvh4 {
        let bvh2 = build_bvh2(boxes, params, &mut std::time::Duration::default());
        let src = &bvh2.nodes;
        let children_of = |i: usize| {
            let f = src[i].first_index as usize;
            [f, f + 1]
        };
        let mut nodes: Vec<Node> = vec![empty_node()];
        // (BVH2 inner node, our node for it), depth first.
        let mut todo = vec![(0usize, 0u32)];
        while let Some((s, ours)) = todo.pop() {
            // Open the largest inner child until there are four (or only leaves). A root
            // that is a leaf becomes the one child of node 0.
            let mut kids: Vec<usize> = if s == 0 && src[0].prim_count > 0 {
                vec![0]
            } else {
                children_of(s).to_vec()
            };
            while kids.len() < WIDTH {
                let Some((k, _)) = kids
                    .iter()
                    .enumerate()
                    .filter(|&(_, &c)| src[c].prim_count == 0)
                    .map(|(k, &c)| (k, src[c].aabb.half_area()))
                    .max_by(|a, b| a.1.total_cmp(&b.1))
                else {
                    break;
                };
                let c = kids.swap_remove(k);
                kids.extend(children_of(c));
            }
            let mut node = empty_node();
            for (k, &c) in kids.iter().enumerate() {
                let b = &src[c].aabb;
                for a in 0..3 {
                    node.planes[a][k] = b.min[a];
                    node.planes[a + 3][k] = b.max[a];
                }
                if src[c].prim_count > 0 {
                    node.index[k] = src[c].first_index;
                    node.count[k] = src[c].prim_count;
                } else {
                    node.index[k] = nodes.len() as u32;
                    todo.push((c, node.index[k]));
                    nodes.push(empty_node());
                }
            }
            nodes[ours as usize] = node;
        }
        Bvh4 {
            nodes,
            primitive_indices: bvh2.primitive_indices,
        }
    }

    /// Visits, nearest box first within each node, every leaf whose box the ray enters
    /// before the current `tmax`, calling `leaf(first_slot, count, &mut tmax)`. The
    /// callback may lower `tmax` (a closer hit) or set it below `tmin` to stop the
    /// traversal (any hit).
    #[inline(always)]
    pub fn traverse(&self, ray: &TraversalRay, mut leaf: impl FnMut(u32, u32, &mut f32)) {
        let mut tmax = ray.tmax;
        let lanes = Lanes::new(ray);
        let mut stack = Stack::new();
        let mut node = 0u32;
        loop {
            let n = &self.nodes[node as usize];
            let (t, hit) = lanes.test(n, tmax);
            let mut mask = hit.bitmask();
            // Hit children nearest first (at most four: a selection by repeated minimum).
            let t = t.to_array();
            let mut inner: [Pending; WIDTH] = [(0, 0.0); WIDTH];
            let mut inner_len = 0;
            while mask != 0 {
                let mut k = mask.trailing_zeros() as usize;
                let mut rest = mask & (mask - 1);
                while rest != 0 {
                    let j = rest.trailing_zeros() as usize;
                    if t[j] < t[k] {
                        k = j;
                    }
                    rest &= rest - 1;
                }
                mask &= !(1 << k);
                if t[k] > tmax {
                    // Entered beyond a hit found at a nearer leaf of this node.
                    break;
                }
                if n.count[k] > 0 {
                    leaf(n.index[k], n.count[k], &mut tmax);
                    if tmax < ray.tmin {
                        return;
                    }
                } else {
                    inner[inner_len] = (n.index[k], t[k]);
                    inner_len += 1;
                }
            }
            // Continue with the nearest inner child; the others wait, farthest deepest.
            if inner_len > 0 {
                for e in inner[1..inner_len].iter().rev() {
                    stack.push(*e);
                }
                node = inner[0].0;
                continue;
            }
            loop {
                match stack.pop() {
                    // Skip subtrees entered beyond a hit found meanwhile.
                    Some((i, t)) if t <= tmax => {
                        node = i;
                        break;
                    }
                    Some(_) => continue,
                    None => return,
                }
            }
        }
    }

    /// Depth of the deepest leaf (the root node's children are at depth 1).
    #[cfg(test)]
    pub fn depth(&self) -> usize {
        let mut deepest = 0;
        let mut todo = vec![(0u32, 1usize)];
        while let Some((i, d)) = todo.pop() {
            deepest = deepest.max(d);
            let n = &self.nodes[i as usize];
            for k in 0..WIDTH {
                if n.count[k] == 0 && n.planes[0][k] != EMPTY {
                    todo.push((n.index[k], d + 1));
                }
            }
        }
        deepest
    }
}

fn empty_node() -> Node {
    let lo = Vec4::splat(EMPTY);
    let hi = Vec4::splat(-EMPTY);
    Node {
        planes: [lo, lo, lo, hi, hi, hi],
        index: [0; WIDTH],
        count: [0; WIDTH],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::rng::Rng;

    #[test]
    fn the_stack_spills_beyond_its_inline_entries_and_stays_last_in_first_out() {
        let mut s = Stack::new();
        for i in 0..(3 * INLINE_STACK as u32) {
            s.push((i, i as f32));
        }
        for i in (0..(3 * INLINE_STACK as u32)).rev() {
            assert_eq!(s.pop(), Some((i, i as f32)));
        }
        assert_eq!(s.pop(), None);
    }

    /// Whether the segment `o + t d`, `t` in `[tmin, tmax]`, meets box `b` shrunk by
    /// `margin` on every side (f64, exact enough for the test).
    fn enters(b: &Aabb, margin: f64, o: Vec3A, d: Vec3A, tmin: f64, tmax: f64) -> bool {
        let (mut lo, mut hi) = (tmin, tmax);
        for a in 0..3 {
            let (bmin, bmax) = (f64::from(b.min[a]) + margin, f64::from(b.max[a]) - margin);
            let (oa, da) = (f64::from(o[a]), f64::from(d[a]));
            if da == 0.0 {
                if oa < bmin || oa > bmax {
                    return false;
                }
                continue;
            }
            let (t0, t1) = ((bmin - oa) / da, (bmax - oa) / da);
            lo = lo.max(t0.min(t1));
            hi = hi.min(t0.max(t1));
        }
        lo <= hi
    }

    #[test]
    fn every_box_the_ray_crosses_is_visited_and_an_empty_slot_never_is() {
        // 300 random boxes (leaves of one box, so that slots are boxes): every box that the
        // ray crosses with a margin of 1e-4 must be among the visited leaves, and nothing
        // outside the input may be (an empty slot would report slot 0 of node 0 again).
        let mut r = Rng::new(3, 0, 0);
        let boxes: Vec<Aabb> = (0..300)
            .map(|_| {
                let c = Vec3A::new(r.next_f32(), r.next_f32(), r.next_f32()) * 10.0;
                let h = Vec3A::new(r.next_f32(), r.next_f32(), r.next_f32()) * 0.5 + 0.01;
                Aabb::new(c - h, c + h)
            })
            .collect();
        let params = BvhBuildParams {
            max_prims_per_leaf: 1,
            ..BvhBuildParams::medium_build()
        };
        let bvh = Bvh4::build(&boxes, params);
        assert!(bvh.depth() >= 3, "a real tree: depth {}", bvh.depth());
        for _ in 0..2000 {
            let o = Vec3A::new(r.next_f32(), r.next_f32(), r.next_f32()) * 12.0 - 1.0;
            let d = Vec3A::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5;
            let ray = TraversalRay {
                origin: o,
                inv_direction: Vec3A::ONE / d,
                tmin: 0.0,
                tmax: 8.0,
            };
            let mut seen = vec![0u32; boxes.len()];
            bvh.traverse(&ray, |first, count, _| {
                for slot in first..first + count {
                    seen[bvh.primitive_indices[slot as usize] as usize] += 1;
                }
            });
            for (i, b) in boxes.iter().enumerate() {
                assert!(seen[i] <= 1, "box {i} visited {} times", seen[i]);
                if enters(b, 1e-4, o, d, 0.0, 8.0) {
                    assert_eq!(seen[i], 1, "box {i} crossed but not visited");
                }
                if seen[i] == 1 {
                    assert!(
                        enters(b, -1e-4, o, d, 0.0, 8.0),
                        "box {i} visited, not crossed"
                    );
                }
            }
        }
    }

    #[test]
    fn a_lowered_tmax_prunes_farther_leaves_and_a_negative_one_stops() {
        // A row of unit boxes along +x; the ray from x = -1 meets them in order.
        let boxes: Vec<Aabb> = (0..40)
            .map(|i| {
                let x = 2.0 * i as f32;
                Aabb::new(Vec3A::new(x, -0.5, -0.5), Vec3A::new(x + 1.0, 0.5, 0.5))
            })
            .collect();
        let params = BvhBuildParams {
            max_prims_per_leaf: 1,
            ..BvhBuildParams::medium_build()
        };
        let bvh = Bvh4::build(&boxes, params);
        let ray = TraversalRay {
            origin: Vec3A::new(-1.0, 0.0, 0.0),
            inv_direction: Vec3A::new(1.0, 1e10, 1e10),
            tmin: 0.0,
            tmax: f32::INFINITY,
        };
        // Closest hit at the front face of box 5 (t = 11): no box behind it is visited.
        let mut visited = Vec::new();
        bvh.traverse(&ray, |first, _, tmax| {
            let i = bvh.primitive_indices[first as usize];
            visited.push(i);
            if i == 5 {
                *tmax = 11.0;
            }
        });
        assert!(visited.contains(&5));
        assert!(visited.iter().all(|&i| i <= 5), "{visited:?}");
        // Any hit: stops at the first leaf.
        let mut calls = 0;
        bvh.traverse(&ray, |_, _, tmax| {
            calls += 1;
            *tmax = f32::NEG_INFINITY;
        });
        assert_eq!(calls, 1);
    }
}
