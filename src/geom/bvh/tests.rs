use super::*;
use crate::geom::ray::offset_ray_origin;
use crate::geom::rng::Rng;
use crate::geom::sampling::square_to_uniform_sphere;
use glam::DVec3;

fn rand_dir(r: &mut Rng) -> Vec3 {
    square_to_uniform_sphere(r.next_2d_f64()).as_vec3()
}

fn rand_in_box(r: &mut Rng, half: f32) -> Vec3 {
    Vec3::new(r.next_f32() - 0.5, r.next_f32() - 0.5, r.next_f32() - 0.5) * (2.0 * half)
}

fn icosphere(n: u32) -> Vec<[Vec3; 3]> {
    obvhs::test_util::geometry::icosphere(n)
        .iter()
        .map(|t| [t.v0.into(), t.v1.into(), t.v2.into()])
        .collect()
}

/// Random triangles of edge ~1 in a 10 m cube.
fn soup(n: usize, seed: u64) -> Vec<[Vec3; 3]> {
    let mut r = Rng::new(seed, 0, 0);
    (0..n)
        .map(|_| {
            let c = rand_in_box(&mut r, 5.0);
            [
                c + rand_in_box(&mut r, 1.0),
                c + rand_in_box(&mut r, 1.0),
                c + rand_in_box(&mut r, 1.0),
            ]
        })
        .collect()
}

/// The BVH and the brute-force scan agree: same triangle, or the same t within 1e-5
/// relative when two triangles tie.
fn assert_agrees(bvh: &TriangleBvh, o: Vec3, d: Vec3, tmin: f32, tmax: f32) -> bool {
    let a = bvh.closest_hit(o, d, tmin, tmax);
    let b = bvh.closest_hit_brute_force(o, d, tmin, tmax);
    match (a, b) {
        (None, None) => {}
        (Some(a), Some(b)) if a.triangle == b.triangle => assert_eq!(a, b),
        (Some(a), Some(b)) => {
            assert!(
                (a.t - b.t).abs() <= 1e-5 * b.t.abs(),
                "tie? {a:?} vs {b:?} for {o} {d}"
            )
        }
        _ => panic!("bvh {a:?} vs brute force {b:?} for o = {o}, d = {d}, [{tmin}, {tmax})"),
    }
    let any = bvh.any_hit(o, d, tmin, tmax);
    assert_eq!(
        any,
        bvh.any_hit_brute_force(o, d, tmin, tmax),
        "any_hit for {o} {d}"
    );
    assert_eq!(any, b.is_some());
    b.is_some()
}

#[test]
fn empty_input_misses_everything() {
    let bvh = TriangleBvh::new(&[], &[]);
    assert_eq!(bvh.triangle_count(), 0);
    for d in [Vec3::X, -Vec3::Z, Vec3::ONE] {
        assert!(bvh.closest_hit(Vec3::ZERO, d, 0.0, f32::INFINITY).is_none());
        assert!(!bvh.any_hit(Vec3::ZERO, d, 0.0, f32::INFINITY));
        assert!(
            bvh.closest_hit_brute_force(Vec3::ZERO, d, 0.0, f32::INFINITY)
                .is_none()
        );
        assert!(!bvh.any_hit_brute_force(Vec3::ZERO, d, 0.0, f32::INFINITY));
    }
    // Only untraceable triangles: the same.
    let bad = [
        [Vec3::ZERO, Vec3::X, Vec3::X * 2.0],
        [Vec3::NAN, Vec3::X, Vec3::Y],
        [Vec3::ONE; 3],
    ];
    let bvh = TriangleBvh::new(&bad, &[1, 2, 3]);
    assert_eq!(bvh.triangle_count(), 3);
    assert!(bvh.triangle(1)[0].is_nan());
    let mut r = Rng::new(1, 0, 0);
    for _ in 0..1000 {
        let (o, d) = (rand_in_box(&mut r, 2.0), rand_dir(&mut r));
        assert!(bvh.closest_hit(o, d, 0.0, f32::INFINITY).is_none());
        assert!(
            bvh.closest_hit_brute_force(o, d, 0.0, f32::INFINITY)
                .is_none()
        );
    }
}

#[test]
fn reports_caller_index_tag_normal_and_side() {
    // Three parallel squares at z = 1, 2, 3 with triangle order shuffled by the build.
    let mut tris = Vec::new();
    let mut tags = Vec::new();
    for (k, z) in [3.0f32, 1.0, 2.0].into_iter().enumerate() {
        let q = [
            Vec3::new(-1.0, -1.0, z),
            Vec3::new(1.0, -1.0, z),
            Vec3::new(1.0, 1.0, z),
            Vec3::new(-1.0, 1.0, z),
        ];
        tris.push([q[0], q[1], q[2]]);
        tris.push([q[0], q[2], q[3]]);
        tags.extend([10 + k as u32; 2]);
    }
    let bvh = TriangleBvh::new(&tris, &tags);
    assert_eq!(bvh.triangle_count(), 6);
    for (i, t) in tris.iter().enumerate() {
        assert_eq!(bvh.triangle(i), *t);
        assert_eq!(bvh.tag(i), tags[i]);
    }
    // From below: hits z = 1 (caller triangles 2, 3, tag 11) on its back (normal is +z).
    let h = bvh
        .closest_hit(Vec3::new(0.5, -0.25, 0.0), Vec3::Z, 0.0, f32::INFINITY)
        .unwrap();
    assert_eq!(
        (h.triangle, h.tag, h.t, h.ng, h.front),
        (2, 11, 1.0, Vec3::Z, false)
    );
    assert_eq!(bvh.hit_point(&h), Vec3::new(0.5, -0.25, 1.0));
    // From above with a non-unit direction: z = 3 (tag 10), front side, t in units of |d|.
    let h = bvh
        .closest_hit(
            Vec3::new(-0.5, 0.5, 5.0),
            -4.0 * Vec3::Z,
            0.0,
            f32::INFINITY,
        )
        .unwrap();
    assert_eq!((h.triangle, h.tag, h.t, h.front), (1, 10, 0.5, true));
    assert_eq!(bvh.hit_point(&h), Vec3::new(-0.5, 0.5, 3.0));
    // tmin skips the first layer, tmax stops before the second.
    let h = bvh
        .closest_hit(Vec3::new(0.5, -0.25, 0.0), Vec3::Z, 1.5, f32::INFINITY)
        .unwrap();
    assert_eq!(h.tag, 12);
    assert!(
        bvh.closest_hit(Vec3::new(0.5, -0.25, 0.0), Vec3::Z, 1.5, 2.0)
            .is_none()
    );
    assert!(bvh.any_hit(Vec3::new(0.5, -0.25, 0.0), Vec3::Z, 1.5, 2.000_001));
    // A negative tmin does not reach behind the origin.
    assert_eq!(
        bvh.closest_hit(Vec3::new(0.5, 0.5, 2.5), Vec3::Z, -10.0, f32::INFINITY)
            .unwrap()
            .tag,
        10
    );
}

#[test]
fn invalid_rays_miss_without_panicking() {
    let tris = soup(50, 3);
    let bvh = TriangleBvh::new(&tris, &vec![0; tris.len()]);
    let (o, d) = (Vec3::ZERO, Vec3::X);
    let cases = [
        (Vec3::NAN, d, 0.0, f32::INFINITY),
        (Vec3::new(f32::INFINITY, 0.0, 0.0), d, 0.0, f32::INFINITY),
        (o, Vec3::NAN, 0.0, f32::INFINITY),
        (
            o,
            Vec3::new(0.0, f32::NEG_INFINITY, 0.0),
            0.0,
            f32::INFINITY,
        ),
        (o, Vec3::ZERO, 0.0, f32::INFINITY),
        (o, Vec3::splat(1e-30), 0.0, f32::INFINITY),
        (o, Vec3::splat(1e30), 0.0, f32::INFINITY),
        (o, d, f32::NAN, f32::INFINITY),
        (o, d, 0.0, f32::NAN),
        (o, d, f32::INFINITY, f32::INFINITY),
        (o, d, 5.0, 1.0),
    ];
    for (o, d, tmin, tmax) in cases {
        assert!(bvh.closest_hit(o, d, tmin, tmax).is_none());
        assert!(!bvh.any_hit(o, d, tmin, tmax));
        assert!(bvh.closest_hit_brute_force(o, d, tmin, tmax).is_none());
        assert!(!bvh.any_hit_brute_force(o, d, tmin, tmax));
    }
}

#[test]
fn closest_and_any_hit_match_brute_force_on_a_random_soup() {
    let tris = soup(1000, 7);
    let tags: Vec<u32> = (0..tris.len() as u32).map(|i| i * 3).collect();
    let bvh = TriangleBvh::new(&tris, &tags);
    let mut r = Rng::new(8, 0, 0);
    let mut hits = 0;
    for k in 0..100_000 {
        let o = rand_in_box(&mut r, 8.0);
        let d = rand_dir(&mut r)
            * if k % 7 == 0 {
                1e-3 + 100.0 * r.next_f32()
            } else {
                1.0
            };
        let tmin = if k % 5 == 0 { 4.0 * r.next_f32() } else { 0.0 };
        let tmax = if k % 2 == 0 {
            f32::INFINITY
        } else {
            tmin + 20.0 * r.next_f32()
        };
        hits += assert_agrees(&bvh, o, d, tmin, tmax) as u32;
    }
    assert!(hits > 20_000, "only {hits} hits: test geometry too sparse");
}

#[test]
fn closest_hit_matches_brute_force_inside_an_icosphere_and_never_escapes() {
    let tris = icosphere(3);
    let bvh = TriangleBvh::new(&tris, &vec![7; tris.len()]);
    let mut r = Rng::new(9, 0, 0);
    for _ in 0..100_000 {
        // Uniform in a ball of radius 0.9 (the mesh's inradius is about 0.99).
        let o = loop {
            let p = rand_in_box(&mut r, 0.9);
            if p.length() < 0.9 {
                break p;
            }
        };
        let d = rand_dir(&mut r);
        assert!(
            assert_agrees(&bvh, o, d, 0.0, f32::INFINITY),
            "ray {o} {d} escaped the closed mesh"
        );
        let h = bvh.closest_hit(o, d, 0.0, f32::INFINITY).unwrap();
        // From inside, the outward-wound icosphere is seen from the back.
        assert!(!h.front && (h.ng.length() - 1.0).abs() < 1e-6);
    }
}

#[test]
fn rays_at_vertices_and_edges_never_escape_a_closed_mesh() {
    // Measured while writing this (3M vertex-aimed rays into icosphere(4)): obvhs' own build
    // and ray lost 373 of them in node culling; the padded boxes here lose none.
    let tris = icosphere(4);
    let bvh = TriangleBvh::new(&tris, &vec![0; tris.len()]);
    let mut r = Rng::new(10, 0, 0);
    let mut rays = 0;
    for t in &tris {
        // Targets: the vertices and points exactly on the edges (as f32 lerps).
        let targets = [
            t[0],
            t[1],
            t[2],
            t[0].lerp(t[1], 0.5),
            t[1].lerp(t[2], 0.25),
            t[2].lerp(t[0], 0.125),
        ];
        for p in targets {
            for _ in 0..3 {
                let o = rand_in_box(&mut r, 0.5);
                let d = p - o;
                assert!(
                    bvh.any_hit(o, d, 0.0, f32::INFINITY),
                    "{o} -> {p} escaped (any_hit)"
                );
                assert!(
                    bvh.closest_hit(o, d, 0.0, f32::INFINITY).is_some(),
                    "{o} -> {p} escaped"
                );
                rays += 1;
            }
        }
    }
    assert_eq!(rays, 5120 * 18);
}

#[test]
fn axis_aligned_and_negative_zero_directions_hit() {
    // A unit cube's faces, seen from inside along the axes: d = -Vec3::Z has -0.0 x and y
    // components, which obvhs::ray::Ray::new turned into an empty slab interval (the
    // traversal this crate used before its own).
    let c = |x: f32, y: f32, z: f32| Vec3::new(x, y, z);
    let mut tris = Vec::new();
    for axis in 0..3 {
        for s in [-1.0f32, 1.0] {
            let p = |u: f32, v: f32| {
                let mut a = [0.0; 3];
                a[axis] = s;
                a[(axis + 1) % 3] = u;
                a[(axis + 2) % 3] = v;
                c(a[0], a[1], a[2])
            };
            tris.push([p(-1.0, -1.0), p(1.0, -1.0), p(1.0, 1.0)]);
            tris.push([p(-1.0, -1.0), p(1.0, 1.0), p(-1.0, 1.0)]);
        }
    }
    let bvh = TriangleBvh::new(&tris, &vec![0; tris.len()]);
    let mut r = Rng::new(11, 0, 0);
    for _ in 0..2000 {
        let o = rand_in_box(&mut r, 0.99);
        for d in [
            Vec3::X,
            Vec3::Y,
            Vec3::Z,
            -Vec3::X,
            -Vec3::Y,
            -Vec3::Z,
            c(-0.0, 0.0, 1.0),
            c(1e-30, -1e-30, -1.0),
        ] {
            let h = bvh
                .closest_hit(o, d, 0.0, f32::INFINITY)
                .expect("axis ray escaped the cube");
            assert!(
                (h.t - (1.0 - o.dot(d.normalize()))).abs() < 1e-6,
                "{h:?} from {o} along {d}"
            );
            assert!(bvh.any_hit(o, d, 0.0, f32::INFINITY));
        }
    }
}

#[test]
fn hits_very_close_to_the_origin_are_found() {
    // obvhs' traversal skipped nodes that the ray leaves before t = 1e-4; an axis-aligned
    // triangle has a flat box, so a hit at t = 1e-6 was lost without a parameter scaling.
    let tri = [
        Vec3::new(-1.0, -1.0, 0.0),
        Vec3::new(1.0, -1.0, 0.0),
        Vec3::new(0.0, 1.0, 0.0),
    ];
    let bvh = TriangleBvh::new(&[tri], &[5]);
    for (dist, scale) in [
        (1e-6f32, 1.0f32),
        (1e-8, 1.0),
        (3e-5, 1.0),
        (1e-6, 8.0),
        (1e-6, 1.0 / 64.0),
    ] {
        let o = Vec3::new(0.1, 0.2, dist);
        let h = bvh
            .closest_hit(o, -Vec3::Z * scale, 0.0, f32::INFINITY)
            .expect("near hit lost");
        assert_eq!(h.t, dist / scale);
        assert!(bvh.any_hit(o, -Vec3::Z * scale, 0.0, f32::INFINITY));
    }
}

#[test]
fn coincident_copies_neither_break_the_build_nor_hide_other_geometry() {
    // 20k copies of one triangle plus a soup: exact ties in PLOC's merge cost used to build a
    // chain 20k/7 deep, which overflowed the thread stack during the build and obvhs'
    // 32-entry traversal stack (silently dropping unrelated nodes). Depth is counted in
    // four-wide nodes.
    let tri = [
        Vec3::new(0.0, 0.0, 1.0),
        Vec3::new(1.0, 0.0, 1.0),
        Vec3::new(0.0, 1.0, 1.0),
    ];
    let mut tris = vec![tri; 20_000];
    tris.extend(soup(300, 12));
    let tags: Vec<u32> = (0..tris.len() as u32).collect();
    let bvh = TriangleBvh::new(&tris, &tags);
    let depth = bvh.bvh.as_ref().unwrap().depth();
    // About 7 for a balanced tree of 10k two-triangle leaves (16 measured); a chain of
    // copies would be thousands deep.
    assert!(depth < 32, "depth {depth}");
    let h = bvh
        .closest_hit(Vec3::new(0.2, 0.2, 0.0), Vec3::Z, 0.0, f32::INFINITY)
        .unwrap();
    assert_eq!(h.t, 1.0);
    let mut r = Rng::new(13, 0, 0);
    for _ in 0..1000 {
        assert_agrees(
            &bvh,
            rand_in_box(&mut r, 6.0),
            rand_dir(&mut r),
            0.0,
            f32::INFINITY,
        );
    }
}

/// A parallelogram quad `o + a e1 + b e2` as two triangles (exactly coplanar: integer data).
fn quad(o: Vec3, e1: Vec3, e2: Vec3) -> [[Vec3; 3]; 2] {
    [[o, o + e1, o + e1 + e2], [o, o + e1 + e2, o + e2]]
}

/// Quads 1e5 m from the origin with integer (exact) vertices: a tilted one (all coordinates
/// large) and one nearly perpendicular to y while x is 1e5 (the hard case of per-component
/// ULP offsets: the large x error projects onto the normal through its small x component).
const FAR_QUADS: [(Vec3, Vec3, Vec3); 2] = [
    (
        Vec3::new(80000.0, -48000.0, 36000.0),
        Vec3::new(36.0, 48.0, 20.0),
        Vec3::new(-25.0, 30.0, -28.0),
    ),
    (
        Vec3::new(100000.0, 1.0, -30.0),
        Vec3::new(64.0, -0.640625, 0.0),
        Vec3::new(0.0, 0.0, 64.0),
    ),
];

/// A direction at cos(theta) = `c` to `n` on the side `side` (+-1), uniform in azimuth.
fn dir_at(r: &mut Rng, n: Vec3, c: f64, side: f64) -> Vec3 {
    let f = crate::geom::frame::Frame::from_normal(n.as_dvec3().normalize());
    let phi = std::f64::consts::TAU * r.next_f64();
    let s = (1.0 - c * c).max(0.0).sqrt();
    f.to_world(DVec3::new(s * phi.cos(), s * phi.sin(), c * side))
        .as_vec3()
}

/// cos(theta) for ray k: along the normal, random, grazing, extremely grazing.
fn cos_for(r: &mut Rng, k: usize) -> f64 {
    match k % 4 {
        0 => 1.0,
        1 => r.next_f64(),
        2 => 1e-3 * r.next_f64(),
        _ => 1e-6,
    }
}

#[test]
fn offset_origins_do_not_rehit_their_quad_1e5_m_from_the_origin() {
    for (q, &(v0, e1, e2)) in FAR_QUADS.iter().enumerate() {
        let tris = quad(v0, e1, e2);
        let bvh = TriangleBvh::new(&tris, &[1, 1]);
        let mut r = Rng::new(14, q as u64, 0);
        let mut rays = 0;
        for k in 0..5_000 {
            // Arrive from 10 m away or from near the world origin (t ~ 1e5), on either side.
            let b = crate::geom::sampling::square_to_uniform_triangle(r.next_2d_f64());
            let t = tris[k % 2];
            let target =
                (t[0].as_dvec3() + (t[1] - t[0]).as_dvec3() * b.x + (t[2] - t[0]).as_dvec3() * b.y)
                    .as_vec3();
            let o_in = if k % 3 == 0 {
                rand_in_box(&mut r, 10.0)
            } else {
                target + rand_dir(&mut r) * 10.0
            };
            let d_in = target - o_in;
            let Some(h) = bvh.closest_hit(o_in, d_in, 0.0, f32::INFINITY) else {
                continue;
            };
            // Leave from the interpolated hit point (as documented), and for the tilted quad
            // also from the naive o + t d.
            let mut starts = vec![bvh.hit_point(&h)];
            if q == 0 {
                starts.push(o_in + d_in * h.t);
            }
            for p in starts {
                let side = if r.next_f32() < 0.5 { 1.0 } else { -1.0 };
                let c = cos_for(&mut r, k);
                let d = dir_at(&mut r, h.ng, c, side);
                let o = offset_ray_origin(p, h.ng, d);
                assert!(
                    bvh.closest_hit(o, d, 0.0, f32::INFINITY).is_none(),
                    "quad {q}: self-hit from {p} along {d}"
                );
                assert!(!bvh.any_hit(o, d, 0.0, f32::INFINITY));
                rays += 1;
            }
        }
        assert!(rays >= 5_000, "{rays}");
    }
}

/// Distance (m) that `offset_ray_origin` moves a point of the tilted far quad along its
/// normal. The same for every point of it: its coordinates lie in fixed binades.
fn far_quad_offset() -> f64 {
    let (v0, e1, e2) = FAR_QUADS[0];
    let n = e1.cross(e2).normalize();
    let p = v0 + 0.5 * (e1 + e2);
    (offset_ray_origin(p, n, n) - p)
        .as_dvec3()
        .dot(n.as_dvec3())
}

/// Rays from the central part of the tilted far quad towards parallel quads at +-`gap` m:
/// returns (steep rays, steep rays that hit the right neighbour, rays of any angle that came
/// back to the start quad).
fn second_surface_rays(gap: f64, rays: usize) -> (usize, usize, usize) {
    let (v0, e1, e2) = FAR_QUADS[0];
    let n = e1.cross(e2).as_dvec3().normalize();
    let shifted = |s: f64| {
        let o = v0.as_dvec3() - e1.as_dvec3() - e2.as_dvec3() + n * s;
        quad(o.as_vec3(), 3.0 * e1, 3.0 * e2)
    };
    let mut tris = quad(v0, e1, e2).to_vec();
    tris.extend(shifted(gap));
    tris.extend(shifted(-gap));
    let bvh = TriangleBvh::new(&tris, &[1, 1, 2, 2, 3, 3]);
    let ng = bvh
        .closest_hit(v0 + 0.5 * (e1 + e2) + n.as_vec3(), -n.as_vec3(), 0.0, 1.5)
        .unwrap()
        .ng;
    let mut r = Rng::new(15, 0, 0);
    let (mut steep, mut good, mut back) = (0, 0, 0);
    for k in 0..rays {
        // A point of the middle half of the quad, interpolated in f64 and rounded once.
        let (a, b) = (0.25 + 0.5 * r.next_f64(), 0.25 + 0.5 * r.next_f64());
        let p = (v0.as_dvec3() + e1.as_dvec3() * a + e2.as_dvec3() * b).as_vec3();
        let side = if k % 2 == 0 { 1.0 } else { -1.0 };
        // Steep enough to land inside the neighbour (lateral travel <= 5 gap), or grazing.
        let grazing = k % 5 == 4;
        let c = if grazing {
            1e-3 * r.next_f64()
        } else {
            0.2 + 0.8 * r.next_f64()
        };
        let d = dir_at(&mut r, ng, c, side);
        let o = offset_ray_origin(p, ng, d);
        let h = bvh.closest_hit(o, d, 0.0, f32::INFINITY);
        let want = if ng.dot(d) > 0.0 { 2 } else { 3 };
        steep += !grazing as usize;
        match h.map(|h| h.tag) {
            Some(1) => back += 1,
            Some(t) if t == want && !grazing => good += 1,
            _ => {}
        }
    }
    (steep, good, back)
}

#[test]
fn offset_origins_still_find_a_surface_just_beyond_the_offset() {
    let off = far_quad_offset();
    // Bound for any orientation: 256 ULPs of the largest coordinate (2^-7 m in [65536, 131072) m).
    let bound = 256.0 * 2f64.powi(-7);
    assert!(off > 0.0 && off <= bound, "offset {off} m");
    // Just beyond this quad's offset (8 ULPs of margin for the rounded neighbour vertices) and
    // at 1.05 x the orientation-independent bound: every steep ray finds its neighbour.
    for gap in [off + 8.0 * 2f64.powi(-7), 1.05 * bound] {
        let (steep, good, back) = second_surface_rays(gap, 10_000);
        assert_eq!(back, 0, "gap {gap}: self-hits");
        assert_eq!(
            good, steep,
            "gap {gap} m: {good} of {steep} steep rays found the neighbour"
        );
    }
    // Closer than the offset, the neighbour is skipped: the limit is real, not test slack.
    let (_, good, back) = second_surface_rays(off - 8.0 * 2f64.powi(-7), 2_000);
    assert_eq!((good, back), (0, 0));
}

#[test]
fn extreme_coordinates_never_panic() {
    // Beyond the documented range results may be wrong, but nothing panics or aborts.
    for scale in [1e-30f32, 1e-8, 1e12, 1e30, 3e38] {
        let tris: Vec<[Vec3; 3]> = soup(64, 16)
            .iter()
            .map(|t| t.map(|p| p * (scale / 5.0)))
            .collect();
        let bvh = TriangleBvh::new(&tris, &vec![0; tris.len()]);
        let mut r = Rng::new(17, 0, 0);
        for _ in 0..200 {
            let o = rand_in_box(&mut r, scale.min(f32::MAX / 2.0));
            let d = rand_dir(&mut r);
            let h = bvh.closest_hit(o, d, 0.0, f32::INFINITY);
            let _ = bvh.any_hit(o, d, 0.0, f32::INFINITY);
            if let Some(h) = h {
                assert!(h.t.is_finite() && h.ng.is_finite());
            }
            if scale <= 1e12 {
                assert_agrees(&bvh, o, d, 0.0, f32::INFINITY);
            }
        }
    }
}

#[test]
fn a_ray_leaving_a_triangle_finds_what_the_full_test_finds_without_testing_it() {
    // Paths of 20 bounces inside a closed icosphere and through a random soup: every ray
    // leaves its last hit from the offset origin, and skipping the triangle it leaves
    // changes nothing, the same hit to the bit, whatever the angle (grazing included).
    for (tris, seed, least) in [(icosphere(3), 21u64, 10_000), (soup(300, 5), 22, 2_000)] {
        let bvh = TriangleBvh::new(&tris, &vec![0; tris.len()]);
        let mut r = Rng::new(seed, 0, 0);
        let (mut compared, mut hits) = (0, 0);
        for k in 0..4_000 {
            let mut o = rand_in_box(&mut r, 0.5);
            let mut d = rand_dir(&mut r);
            let mut from = u32::MAX;
            for _ in 0..20 {
                let full = bvh.closest_hit(o, d, 0.0, f32::INFINITY);
                let leaving = bvh.closest_hit_leaving(o, d, 0.0, f32::INFINITY, from);
                assert_eq!(full, leaving, "ray {o} {d} leaving {from}");
                compared += 1;
                let Some(h) = full else { break };
                hits += 1;
                // Back to the side it came from (reflection) three times in four, else
                // through (transmission).
                let back = if h.front { 1.0 } else { -1.0 };
                let side = if r.next_f32() < 0.75 { back } else { -back };
                let c = cos_for(&mut r, k);
                d = dir_at(&mut r, h.ng, c, side);
                o = offset_ray_origin(bvh.hit_point(&h), h.ng, d);
                from = h.triangle;
            }
        }
        assert!(
            hits > least && compared > hits,
            "{hits} hits of {compared} rays"
        );
    }
    // The skip is real: from a point in front of a triangle, aimed at it, the ray that
    // "leaves" it sees the triangle behind instead.
    let near = [
        Vec3::new(-1.0, -1.0, 0.0),
        Vec3::new(1.0, -1.0, 0.0),
        Vec3::new(0.0, 1.0, 0.0),
    ];
    let far = near.map(|v| v + Vec3::Z);
    let bvh = TriangleBvh::new(&[near, far], &[0, 1]);
    let (o, d) = (Vec3::new(0.0, 0.0, -1.0), Vec3::Z);
    assert_eq!(
        bvh.closest_hit(o, d, 0.0, f32::INFINITY).unwrap().triangle,
        0
    );
    let h = bvh
        .closest_hit_leaving(o, d, 0.0, f32::INFINITY, 0)
        .unwrap();
    assert_eq!((h.triangle, h.t), (1, 2.0));
}
