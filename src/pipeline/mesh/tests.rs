//! Tests of the meshing phase: the threshold holds at every measured grid point on smooth,
//! sharp, noisy and realistic grids; the degenerate grids; the fast lookup against a brute
//! force search; the function file round trip and its refusal of garbage.

use glam::{DVec2, DVec3};
use proptest::prelude::*;

use super::*;
use crate::geom::rng::Rng;

/// A `nu x nv` grid over the rectangle `min..min + size` filled by `f(uv)`.
pub(super) fn grid_of(
    nu: usize,
    nv: usize,
    min: DVec2,
    size: DVec2,
    mut f: impl FnMut(DVec2) -> [f32; 3],
) -> Grid {
    let bounds = ChartBounds {
        min,
        max: min + size,
    };
    let mut g = Grid::zeros(bounds, nu, nv);
    for j in 0..nv {
        for i in 0..nu {
            g.values[j * nu + i] = f(g.point(i, j));
        }
    }
    g
}

/// A realistic irradiance grid: a point light 0.6 m above a 1.0 x 1.2 m L-shaped floor,
/// cos^3/r^2 falloff, a soft shadow edge, tinted RGB and `noise` (relative amplitude) of
/// white multiplicative noise, harsher than the correlated noise density estimation
/// leaves. Outside points (the missing quadrant) hold the nearest inside value, as
/// reconstruction extrapolates.
pub(super) fn falloff_noisy(nu: usize, nv: usize, seed: u64, noise: f64) -> Grid {
    let mut rng = Rng::new(seed, 0, 0);
    let light = DVec2::new(0.3, 0.4);
    let is_inside = |p: DVec2| !(p.x > 0.6 && p.y > 0.8);
    let mut g = grid_of(nu, nv, DVec2::ZERO, DVec2::new(1.0, 1.2), |p| {
        let q = if is_inside(p) {
            p
        } else if p.x - 0.6 < p.y - 0.8 {
            DVec2::new(0.6, p.y)
        } else {
            DVec2::new(p.x, 0.8)
        };
        let h = 0.6;
        let r2 = (q - light).length_squared() + h * h;
        let e = 50.0 * h / (r2 * r2.sqrt());
        // Penumbra of an occluder: a smooth step across the line x + 0.5 y = 0.75.
        let s = ((q.x + 0.5 * q.y - 0.75) / 0.04).clamp(-1.0, 1.0);
        let shadow = 1.0 - 0.8 * (0.5 + 0.5 * s);
        let v = e * shadow * (1.0 + noise * (2.0 * rng.next_f64() - 1.0));
        [v as f32, (0.8 * v) as f32, (0.6 * v + 0.05) as f32]
    });
    for j in 0..nv {
        for i in 0..nu {
            g.inside[j * nu + i] = is_inside(g.point(i, j));
        }
    }
    g
}

/// [`falloff_noisy`] with 1% noise.
pub(super) fn falloff(nu: usize, nv: usize, seed: u64) -> Grid {
    falloff_noisy(nu, nv, seed, 0.01)
}

/// Asserts that the mesh interpolates every measured grid point within the threshold, that
/// the stats agree with that, and that the mesh is no larger than the grid.
fn assert_within(grid: &Grid, params: &MeshParams) -> (IrradianceMesh, MeshStats) {
    let (mesh, stats) = simplify(grid, params);
    let mask = error_mask(grid, params.inside_only_error);
    let zmax = masked_max(grid, &mask);
    let tol = params.rel_threshold * zmax * (1.0 + 1e-9) + 1e-9 * zmax;
    let mut worst = 0.0f64;
    for j in 0..grid.nv {
        for i in 0..grid.nu {
            if mask[j * grid.nu + i] {
                let e = (mesh.lookup(grid.point(i, j)) - grid.at(i, j))
                    .abs()
                    .max_element();
                assert!(e <= tol, "point ({i}, {j}): error {e} > {tol}");
                worst = worst.max(e);
            }
        }
    }
    assert!(stats.max_error <= params.rel_threshold + 1e-9, "{stats:?}");
    assert!(stats.rms_error <= stats.max_error + 1e-15);
    if zmax > 0.0 {
        assert!((stats.max_error - worst / zmax).abs() < 1e-12);
    }
    assert!(stats.vertices <= stats.grid_points);
    assert_eq!(stats.vertices, mesh.vertices().len());
    assert_eq!(stats.triangles, mesh.triangles().len());
    assert!(stats.vertices >= 4 && stats.triangles >= 2);
    (mesh, stats)
}

fn params(rel: f64) -> MeshParams {
    MeshParams {
        rel_threshold: rel,
        ..MeshParams::default()
    }
}

#[test]
fn smooth_bumps_stay_within_the_threshold() {
    let g = grid_of(97, 81, DVec2::new(-1.0, 2.0), DVec2::new(2.0, 1.5), |p| {
        let b = |c: DVec2, s: f64| (-(p - c).length_squared() / (s * s)).exp();
        let v = 3.0 * b(DVec2::new(-0.4, 2.5), 0.3) + b(DVec2::new(0.5, 3.1), 0.15) + 0.2;
        [v as f32, (0.5 * v) as f32, (2.0 - v).abs() as f32]
    });
    for rel in [0.002, 0.01, 0.05] {
        let (_, s) = assert_within(&g, &params(rel));
        assert!(s.vertices < s.grid_points / 4, "{s:?}");
    }
}

#[test]
fn a_sharp_step_edge_stays_within_the_threshold() {
    let g = grid_of(101, 77, DVec2::ZERO, DVec2::new(1.0, 0.7), |p| {
        if p.x + 0.37 * p.y < 0.61 {
            [1.0, 0.9, 0.3]
        } else {
            [0.05, 0.04, 0.2]
        }
    });
    let (_, s) = assert_within(&g, &params(0.01));
    // A step is a line of vertices on each side of the edge, not an area.
    assert!(s.vertices < 800, "{s:?}");
}

#[test]
fn noise_stays_within_the_threshold_given_the_budget() {
    let mut rng = Rng::new(7, 0, 0);
    let g = grid_of(64, 48, DVec2::ZERO, DVec2::new(2.0, 1.5), |_| {
        [rng.next_f32(), rng.next_f32(), rng.next_f32()]
    });
    let p = MeshParams {
        rel_threshold: 0.05,
        max_vertex_fraction: 1.0,
        ..MeshParams::default()
    };
    assert_within(&g, &p);
}

#[test]
fn the_budget_stops_the_run_and_the_stats_say_so() {
    let mut rng = Rng::new(8, 0, 0);
    let g = grid_of(40, 40, DVec2::ZERO, DVec2::ONE, |_| {
        [rng.next_f32(), rng.next_f32(), rng.next_f32()]
    });
    let p = MeshParams::default();
    let (mesh, stats) = simplify(&g, &p);
    assert_eq!(mesh.vertices().len(), p.vertex_budget(1600));
    assert_eq!(p.vertex_budget(1600), 400);
    assert!(stats.max_error > stats.threshold, "{stats:?}");
}

#[test]
fn a_realistic_falloff_stays_within_the_threshold() {
    let g = falloff(129, 155, 3);
    for rel in [0.005, 0.01, 0.02] {
        assert_within(&g, &params(rel));
    }
    let all = MeshParams {
        inside_only_error: false,
        ..params(0.01)
    };
    assert_within(&g, &all);
}

#[test]
fn outside_points_cost_no_vertices_when_only_inside_counts() {
    // Inside: a smooth ramp on the left half; outside: wild noise nothing reads.
    let mut rng = Rng::new(9, 0, 0);
    let mut g = grid_of(60, 40, DVec2::ZERO, DVec2::new(1.5, 1.0), |p| {
        if p.x < 0.5 {
            [p.x as f32, 1.0, 0.5]
        } else {
            [rng.next_f32(), rng.next_f32(), 1.0]
        }
    });
    for j in 0..g.nv {
        for i in 0..g.nu {
            g.inside[j * g.nu + i] = g.point(i, j).x < 0.45;
        }
    }
    let (inside_mesh, _) = assert_within(&g, &params(0.01));
    let (all_mesh, _) = assert_within(
        &g,
        &MeshParams {
            inside_only_error: false,
            max_vertex_fraction: 1.0,
            ..params(0.01)
        },
    );
    assert!(inside_mesh.vertices().len() * 4 < all_mesh.vertices().len());
}

#[test]
fn a_constant_grid_gives_two_triangles() {
    let g = grid_of(33, 17, DVec2::ZERO, DVec2::ONE, |_| [0.5, 0.2, 0.1]);
    let (mesh, stats) = assert_within(&g, &params(0.0));
    assert_eq!((stats.vertices, stats.triangles), (4, 2));
    assert_eq!(stats.max_error, 0.0);
    let want = DVec3::new(0.5f32 as f64, 0.2f32 as f64, 0.1f32 as f64);
    assert!(
        (mesh.lookup(DVec2::new(0.3, 0.6)) - want)
            .abs()
            .max_element()
            < 1e-12
    );
}

#[test]
fn a_linear_ramp_gives_two_triangles() {
    let g = grid_of(50, 70, DVec2::new(1.0, -1.0), DVec2::new(3.0, 2.0), |p| {
        let v = 2.0 + 0.5 * p.x - 0.7 * p.y;
        [v as f32, (3.0 * v) as f32, 0.25]
    });
    let (_, stats) = assert_within(&g, &params(1e-4));
    assert_eq!((stats.vertices, stats.triangles), (4, 2));
}

#[test]
fn a_two_by_two_grid_works() {
    let mut g = grid_of(2, 2, DVec2::ZERO, DVec2::new(1.0, 2.0), |_| [0.0; 3]);
    g.values = vec![
        [1.0, 0.0, 0.0],
        [0.0, 2.0, 0.0],
        [0.0, 0.0, 3.0],
        [4.0, 4.0, 4.0],
    ];
    let (mesh, stats) = assert_within(&g, &params(0.0));
    assert_eq!((stats.vertices, stats.triangles), (4, 2));
    for (k, &v) in g.values.iter().enumerate() {
        let p = g.point(k % 2, k / 2);
        assert_eq!(mesh.lookup(p).as_vec3().to_array(), v);
    }
}

#[test]
fn an_all_zero_grid_works() {
    let g = Grid::zeros(
        ChartBounds {
            min: DVec2::ZERO,
            max: DVec2::new(2.0, 1.0),
        },
        20,
        30,
    );
    let (mesh, stats) = assert_within(&g, &MeshParams::default());
    assert_eq!((stats.vertices, stats.triangles), (4, 2));
    assert_eq!((stats.max_error, stats.rms_error), (0.0, 0.0));
    let back = IrradianceMesh::from_bytes(&mesh.to_bytes()).unwrap();
    assert_eq!(back, mesh);
}

#[test]
fn a_grid_without_inside_points_gives_two_triangles() {
    let mut g = falloff(20, 20, 1);
    g.inside.iter_mut().for_each(|b| *b = false);
    let (_, stats) = assert_within(&g, &MeshParams::default());
    assert_eq!((stats.vertices, stats.triangles), (4, 2));
}

#[test]
fn a_zero_width_chart_does_not_break_lookup() {
    let g = grid_of(5, 9, DVec2::new(1.0, 1.0), DVec2::new(0.0, 1.0), |p| {
        [p.y as f32, 0.0, 0.0]
    });
    let (mesh, _) = simplify(&g, &params(0.001));
    let v = mesh.lookup(DVec2::new(7.0, 1.5));
    assert!((v.x - 1.5).abs() < 1e-6, "{v}");
}

#[test]
fn meshing_is_deterministic() {
    let g = falloff(64, 64, 5);
    let (a, sa) = simplify(&g, &params(0.01));
    let (b, sb) = simplify(&g, &params(0.01));
    assert_eq!(a.to_bytes(), b.to_bytes());
    assert_eq!(sa, sb);
}

#[test]
fn the_default_keeps_a_small_fraction_of_a_smooth_grid() {
    let g = falloff_noisy(200, 240, 11, 0.0);
    let (_, s) = simplify(&g, &MeshParams::default());
    let frac = s.vertices as f64 / s.grid_points as f64;
    assert!(frac < 0.01, "{s:?}");
    assert!(s.max_error <= s.threshold + 1e-9, "{s:?}");
}

/// The reference lookup: clamp, then try every triangle with barycentrics from chart
/// coordinates; `None` if no triangle holds the point.
fn brute_lookup(mesh: &IrradianceMesh, uv: DVec2) -> Option<DVec3> {
    let b = mesh.bounds();
    let p = uv.clamp(b.min, b.max);
    for t in mesh.triangles() {
        let [a, b, c] = t.map(|k| mesh.vertex_uv(k as usize));
        let d = (b - a).perp_dot(c - a);
        let l1 = (p - a).perp_dot(c - a) / d;
        let l2 = (b - a).perp_dot(p - a) / d;
        let l0 = 1.0 - l1 - l2;
        if l0.min(l1).min(l2) >= -1e-9 {
            let z = |k: u32| {
                let v = mesh.values()[k as usize];
                DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64)
            };
            return Some(z(t[0]) * l0 + z(t[1]) * l1 + z(t[2]) * l2);
        }
    }
    None
}

#[test]
fn lookup_equals_a_brute_force_search() {
    let g = falloff(97, 113, 2);
    let (mesh, _) = simplify(&g, &params(0.005));
    assert!(mesh.triangles().len() > 200);
    assert!(
        mesh.index.mean_list_len() < 6.0,
        "{}",
        mesh.index.mean_list_len()
    );
    let b = mesh.bounds();
    let size = b.max - b.min;
    let mut rng = Rng::new(4, 0, 0);
    let zmax = g.max_value() as f64;
    // Random points (some outside the rectangle), vertices, edge midpoints.
    let mut pts: Vec<DVec2> = (0..20_000)
        .map(|_| b.min - 0.05 * size + rng.next_2d_f64() * size * 1.1)
        .collect();
    for t in mesh.triangles().iter().take(500) {
        let [p, q, r] = t.map(|k| mesh.vertex_uv(k as usize));
        pts.extend([p, q, r, (p + q) / 2.0, (q + r) / 2.0, (p + q + r) / 3.0]);
    }
    for p in pts {
        let want = brute_lookup(&mesh, p).expect("the triangles tile the rectangle");
        let got = mesh.lookup(p);
        assert!(
            (got - want).abs().max_element() <= 1e-9 * zmax,
            "{p}: {got} vs {want}"
        );
    }
    // Never NaN.
    for p in [
        DVec2::NAN,
        DVec2::new(f64::INFINITY, -1.0),
        DVec2::new(-1e300, f64::NAN),
    ] {
        assert!(mesh.lookup(p).is_finite());
    }
}

#[test]
fn lookup_near_equals_lookup_along_walks_and_jumps() {
    // A coherent walk (pixels along a row: small steps), jumps, points outside the
    // rectangle, vertices and edge midpoints, and a stale or absurd hint: the hinted
    // lookup gives the same value, and it reuses its hint on most of the walk.
    let g = falloff(97, 113, 3);
    let (mesh, _) = simplify(&g, &params(0.005));
    let b = mesh.bounds();
    let size = b.max - b.min;
    let zmax = g.max_value() as f64;
    let mut rng = Rng::new(8, 0, 0);
    let mut pts = Vec::new();
    for _ in 0..40 {
        let mut p = b.min + rng.next_2d_f64() * size;
        let step = size * 0.002 * (rng.next_2d_f64() - 0.5);
        for _ in 0..200 {
            pts.push(p);
            p += step;
        }
        pts.push(b.min - 0.05 * size + rng.next_2d_f64() * size * 1.1);
    }
    for t in mesh.triangles().iter().take(300) {
        let [p, q, r] = t.map(|k| mesh.vertex_uv(k as usize));
        pts.extend([p, (p + q) / 2.0, (q + r) / 2.0]);
    }
    pts.extend([DVec2::NAN, DVec2::new(f64::INFINITY, -1.0)]);
    let mut hint = 12_345_678u32;
    let mut kept = 0;
    for p in pts.iter().copied() {
        let before = hint;
        let got = mesh.lookup_near(p, &mut hint);
        kept += usize::from(hint == before);
        let want = mesh.lookup(p);
        assert!(got.is_finite(), "{p}");
        assert!(
            (got - want).abs().max_element() <= 1e-9 * zmax,
            "{p}: {got} vs {want}"
        );
    }
    assert!(kept * 2 > pts.len(), "hint kept {kept} of {}", pts.len());
}

#[test]
fn lattice_coordinates_interpolate_to_the_lookup_of_the_interpolated_point() {
    // The renderer's flat fast path interpolates lattice coordinates (`lattice_of`)
    // between a triangle's corners: the value read there is the value at the interpolated
    // chart point, inside the rectangle and outside it (clamped), and never NaN, also for
    // NaN coordinates.
    let g = falloff(97, 113, 3);
    let (mesh, _) = simplify(&g, &params(0.005));
    let b = mesh.bounds();
    let size = b.max - b.min;
    let zmax = g.max_value() as f64;
    let mut rng = Rng::new(21, 0, 0);
    let mut hint = u32::MAX;
    for _ in 0..20_000 {
        let a = b.min - 0.1 * size + rng.next_2d_f64() * size * 1.2;
        let c = b.min - 0.1 * size + rng.next_2d_f64() * size * 1.2;
        let t = rng.next_f64();
        let la = mesh.lattice_of(a);
        let lc = mesh.lattice_of(c);
        let got = mesh.lookup_lattice_near(la + (lc - la) * t, &mut hint);
        let want = mesh.lookup(a + (c - a) * t);
        assert!(
            (got - want).abs().max_element() <= 1e-9 * zmax,
            "{a} {c} {t}: {got} vs {want}"
        );
    }
    for l in [DVec2::NAN, DVec2::new(f64::NEG_INFINITY, f64::INFINITY)] {
        assert!(mesh.lookup_lattice_near(l, &mut hint).is_finite(), "{l}");
    }
}

#[test]
fn neighbours_share_the_edge_opposite_each_corner() {
    // The hinted lookup walks across edges: every triangle's neighbour across the edge
    // opposite corner k holds that edge's two corners and names the triangle back; an edge
    // without a neighbour lies on the rectangle's border.
    let g = falloff(97, 113, 3);
    let (mesh, _) = simplify(&g, &params(0.005));
    let tris = mesh.triangles();
    let (nu, nv) = mesh.lattice();
    // The index numbers the triangles in its own order: `order` maps them to the mesh's.
    let order = mesh.index.order();
    let tris: Vec<[u32; 3]> = order.iter().map(|&t| tris[t as usize]).collect();
    let adjacent = mesh.index.adjacent();
    let mut inner = 0;
    for (t, tri) in tris.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (tri[(k + 1) % 3], tri[(k + 2) % 3]);
            match adjacent[t][k] {
                u32::MAX => {
                    let [pa, pb] = [a, b].map(|v| mesh.vertices()[v as usize]);
                    let on =
                        |i: u16, j: u16| (pa[0] == i && pb[0] == i) || (pa[1] == j && pb[1] == j);
                    assert!(
                        on(0, 0) || on((nu - 1) as u16, (nv - 1) as u16),
                        "{t}/{k}: {pa:?}-{pb:?} is not on the border"
                    );
                }
                n => {
                    let other = tris[n as usize];
                    assert!(other.contains(&a) && other.contains(&b), "{t}/{k} -> {n}");
                    let back = (0..3).find(|&j| !other[j..=j].iter().any(|v| *v == a || *v == b));
                    assert_eq!(adjacent[n as usize][back.unwrap()], t as u32, "{t}/{k}");
                    inner += 1;
                }
            }
        }
    }
    assert!(
        inner > tris.len(),
        "{inner} inner edges of {} triangles",
        tris.len()
    );
}

#[test]
fn a_mesh_is_send_and_sync() {
    fn check<T: Send + Sync>() {}
    check::<IrradianceMesh>();
}

#[test]
fn function_file_round_trips_within_the_quantisation() {
    let g = falloff(90, 70, 6);
    let (mesh, _) = simplify(&g, &params(0.005));
    let bytes = mesh.to_bytes();
    assert_eq!(&bytes[..4], &MAGIC);
    let back = IrradianceMesh::from_bytes(&bytes).unwrap();
    assert_eq!(back.vertices(), mesh.vertices());
    assert_eq!(back.triangles(), mesh.triangles());
    assert_eq!(back.bounds(), mesh.bounds());
    assert_eq!(back.lattice(), mesh.lattice());
    for (a, b) in mesh.values().iter().zip(back.values()) {
        for c in 0..3 {
            assert!((a[c] - b[c]).abs() <= 2.45e-4 * a[c], "{a:?} vs {b:?}");
        }
    }
    // Re-encoding the decoded mesh changes nothing.
    assert_eq!(back.to_bytes(), bytes);
    // Size: header + 10 bytes a vertex + 12 a triangle + checksum.
    assert_eq!(
        bytes.len(),
        68 + 10 * mesh.vertices().len() + 12 * mesh.triangles().len() + 4
    );
}

/// A valid small file to corrupt.
fn small_file() -> Vec<u8> {
    let g = falloff(12, 10, 1);
    simplify(&g, &params(0.01)).0.to_bytes()
}

/// Overwrites `at` with `new` and fixes the checksum, so that only the content is wrong.
fn patched(mut b: Vec<u8>, at: usize, new: &[u8]) -> Vec<u8> {
    b[at..at + new.len()].copy_from_slice(new);
    let body = b.len() - 4;
    let crc = function_file::crc32(&b[..body]);
    b[body..].copy_from_slice(&crc.to_le_bytes());
    b
}

#[test]
fn corrupt_files_give_the_matching_error() {
    let ok = small_file();
    let n = u32::from_le_bytes(ok[48..52].try_into().unwrap()) as usize;
    let tri_at = 68 + 10 * n;
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (ok[..40].to_vec(), "short"),
        (patched(ok.clone(), 0, b"XXXX"), "magic"),
        (patched(ok.clone(), 4, &2u16.to_le_bytes()), "version"),
        (ok[..ok.len() - 1].to_vec(), "length"),
        ([ok.clone(), vec![0]].concat(), "length"),
        (
            {
                let mut b = ok.clone();
                b[70] ^= 1;
                b
            },
            "checksum",
        ),
        (patched(ok.clone(), 6, &1u16.to_le_bytes()), "flags"),
        (patched(ok.clone(), 16, &f64::NAN.to_le_bytes()), "bounds"),
        (patched(ok.clone(), 8, &1u32.to_le_bytes()), "lattice"),
        (patched(ok.clone(), 56, &(-1.0f32).to_le_bytes()), "maxima"),
        (
            patched(ok.clone(), 68, &500u16.to_le_bytes()),
            "vertex off lattice",
        ),
        (
            patched(ok.clone(), 68 + 4 * n, &u16::MAX.to_le_bytes()),
            "code",
        ),
        (
            patched(ok.clone(), tri_at, &(n as u32).to_le_bytes()),
            "triangle index",
        ),
        (
            {
                // Swap two corners of a triangle: clockwise.
                let t = ok[tri_at..tri_at + 8].to_vec();
                patched(ok.clone(), tri_at, &[&t[4..8], &t[0..4]].concat())
            },
            "clockwise",
        ),
    ];
    for (bytes, what) in cases {
        let e = IrradianceMesh::from_bytes(&bytes).expect_err(what);
        let ok_kind = match what {
            "short" => matches!(e, MeshError::TooShort(_)),
            "magic" => e == MeshError::BadMagic,
            "version" => e == MeshError::UnsupportedVersion(2),
            "length" => matches!(e, MeshError::Length { .. }),
            "checksum" => matches!(e, MeshError::Checksum { .. }),
            _ => matches!(e, MeshError::Invalid(_)),
        };
        assert!(ok_kind, "{what}: {e}");
    }
    assert!(IrradianceMesh::from_bytes(&ok).is_ok());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn garbage_bytes_give_errors_not_panics(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        prop_assert!(IrradianceMesh::from_bytes(&bytes).is_err());
        // The same garbage behind a valid magic and version.
        let mut b = MAGIC.to_vec();
        b.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        b.extend_from_slice(&bytes);
        prop_assert!(IrradianceMesh::from_bytes(&b).is_err());
    }

    #[test]
    fn corrupted_and_re_checksummed_files_never_panic(
        at in 0usize..10_000, val in any::<u8>(), cut in 0usize..10_000
    ) {
        let ok = small_file();
        let at = at % (ok.len() - 4);
        let b = patched(ok.clone(), at, &[val]);
        let _ = IrradianceMesh::from_bytes(&b);
        let mut flipped = ok.clone();
        flipped[at] ^= val | 1;
        prop_assert!(IrradianceMesh::from_bytes(&flipped).is_err());
        prop_assert!(IrradianceMesh::from_bytes(&ok[..cut % ok.len()]).is_err());
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn random_small_grids_stay_within_the_threshold(
        nu in 2usize..14, nv in 2usize..14, seed in any::<u64>(), rel in 0.0f64..0.3,
        inside_only in any::<bool>()
    ) {
        let mut rng = Rng::new(seed, 0, 0);
        let mut g = grid_of(nu, nv, DVec2::new(-0.5, 0.25), DVec2::new(1.3, 0.7), |_| {
            [rng.next_f32(), rng.next_f32() * 1e-3, 0.0]
        });
        g.inside.iter_mut().for_each(|b| *b = rng.next_f32() < 0.5);
        let p = MeshParams {
            rel_threshold: rel,
            max_vertex_fraction: 1.0,
            inside_only_error: inside_only,
            ..MeshParams::default()
        };
        let (mesh, _) = assert_within(&g, &p);
        let back = IrradianceMesh::from_bytes(&mesh.to_bytes()).unwrap();
        prop_assert_eq!(back.triangles(), mesh.triangles());
    }
}
