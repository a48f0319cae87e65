//! Warps from the unit square to disks, triangles and sets of directions, each with its pdf.
//!
//! All directions are in the local frame (normal on +z, see [`crate::geom::frame`]) and
//! unit length. Direction pdfs are per steradian, the disk and triangle pdfs per unit area.
//! Every warp takes `u` in `[0, 1)^2` (as produced by [`crate::geom::rng::Rng::next_2d_f64`]);
//! input outside `[0, 1]^2` is a precondition violation: it never panics or produces NaN,
//! but the result may leave the target domain.

use std::f64::consts::{FRAC_1_PI, FRAC_PI_4, TAU};

use glam::{DVec2, DVec3};

/// Uniform point on the unit disk by Shirley & Chiu's concentric map (1997, "A
/// Low-Distortion Map Between Disk and Square"); area pdf `1 / pi`.
///
/// The wedge angle is `pi/4 * q` with `|q| <= 1` in the first branch and `pi/2` minus
/// such an angle in the second, so both take [`sin_cos_eighth_turn`] (cosine and sine
/// swapped in the second): libm's general `sin_cos` was 4% of a photon trace's time.
pub fn square_to_uniform_disk_concentric(u: DVec2) -> DVec2 {
    let o = 2.0 * u - DVec2::ONE;
    if o.x == 0.0 && o.y == 0.0 {
        return DVec2::ZERO;
    }
    // The two wedges as selections rather than branches: which one a sample falls in is a
    // coin flip, and the mispredicted branch cost more than the arithmetic.
    // Guard: in the first wedge |o.x| > |o.y| >= 0, so o.x != 0; in the second
    // |o.y| >= |o.x| and not both are zero, so o.y != 0. Either quotient is in [-1, 1].
    let second = o.x.abs() <= o.y.abs();
    let pick = |a: f64, b: f64| std::hint::select_unpredictable(second, a, b);
    let (num, r) = (pick(o.x, o.y), pick(o.y, o.x));
    let (s, c) = sin_cos_eighth_turn(FRAC_PI_4 * (num / r));
    // theta = pi/2 - phi in the second wedge: cos theta = sin phi, sin theta = cos phi.
    r * DVec2::new(pick(s, c), pick(c, s))
}

/// `(sin x, cos x)` for `|x| <= pi/4` (an eighth of a turn) by their Taylor series to
/// `x^15` and `x^16`: the next terms are below `5e-17` and `3e-18` there, so the results
/// are within a few ULPs of libm's and a concentric-disk point never leaves the disk by
/// more than rounding (tests `eighth_turn_sin_cos_matches_libm`,
/// `directions_are_unit_and_in_their_region`). Outside the range the error grows
/// quickly: callers reduce their angle first.
#[inline]
pub fn sin_cos_eighth_turn(x: f64) -> (f64, f64) {
    let x2 = x * x;
    // Polynomials in x^2; the coefficients are (-1)^k / (2k + 1)! and (-1)^k / (2k)!.
    const SIN: [f64; 8] = [
        1.0,
        -1.0 / 6.0,
        1.0 / 120.0,
        -1.0 / 5040.0,
        1.0 / 362_880.0,
        -1.0 / 39_916_800.0,
        1.0 / 6_227_020_800.0,
        -1.0 / 1_307_674_368_000.0,
    ];
    const COS: [f64; 9] = [
        1.0,
        -0.5,
        1.0 / 24.0,
        -1.0 / 720.0,
        1.0 / 40_320.0,
        -1.0 / 3_628_800.0,
        1.0 / 479_001_600.0,
        -1.0 / 87_178_291_200.0,
        1.0 / 20_922_789_888_000.0,
    ];
    // Estrin's scheme: pairs, then pairs of pairs, so that the chain of dependent
    // multiply-adds is three deep instead of eight (the sample's direction, and with it
    // the next ray, waits on this chain).
    let x4 = x2 * x2;
    let x8 = x4 * x4;
    let pair = |k: &[f64], i: usize| k[i] + k[i + 1] * x2;
    let s = (pair(&SIN, 0) + pair(&SIN, 2) * x4) + (pair(&SIN, 4) + pair(&SIN, 6) * x4) * x8;
    let c = (pair(&COS, 0) + pair(&COS, 2) * x4)
        + ((pair(&COS, 4) + pair(&COS, 6) * x4) + COS[8] * x8) * x8;
    (x * s, c)
}

/// Area pdf of [`square_to_uniform_disk_concentric`] at `p`: `1 / pi` inside the unit
/// disk (boundary included), 0 outside.
pub fn square_to_uniform_disk_concentric_pdf(p: DVec2) -> f64 {
    if p.length_squared() <= 1.0 {
        FRAC_1_PI
    } else {
        0.0
    }
}

/// Cosine-weighted direction on the +z hemisphere (Malley's method: lift a concentric
/// disk sample); pdf `cos(theta) / pi`.
#[inline]
pub fn square_to_cosine_hemisphere(u: DVec2) -> DVec3 {
    let d = square_to_uniform_disk_concentric(u);
    // Guard: rounding can push |d| a hair above 1; clamp before the square root.
    let z = (1.0 - d.length_squared()).max(0.0).sqrt();
    DVec3::new(d.x, d.y, z)
}

/// Solid-angle pdf of [`square_to_cosine_hemisphere`] at the unit local direction `w`:
/// `max(cos theta, 0) / pi` (0 below the horizon).
pub fn square_to_cosine_hemisphere_pdf(w: DVec3) -> f64 {
    w.z.max(0.0) * FRAC_1_PI
}

/// Uniform direction on the +z hemisphere; pdf `1 / (2 pi)`.
pub fn square_to_uniform_hemisphere(u: DVec2) -> DVec3 {
    let z = u.x;
    // Guard: clamp 1 - z^2 to >= 0 before the square root (z may be 1 within rounding).
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = TAU * u.y;
    DVec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// Solid-angle pdf of [`square_to_uniform_hemisphere`] at the local direction `w`:
/// `1 / (2 pi)` for `w.z >= 0`, else 0.
pub fn square_to_uniform_hemisphere_pdf(w: DVec3) -> f64 {
    if w.z >= 0.0 { 0.5 * FRAC_1_PI } else { 0.0 }
}

/// Uniform direction on the unit sphere; pdf `1 / (4 pi)`.
pub fn square_to_uniform_sphere(u: DVec2) -> DVec3 {
    let z = 1.0 - 2.0 * u.x;
    // Guard: clamp 1 - z^2 to >= 0 before the square root.
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = TAU * u.y;
    DVec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// Solid-angle pdf of [`square_to_uniform_sphere`]: `1 / (4 pi)` everywhere.
pub fn square_to_uniform_sphere_pdf(_w: DVec3) -> f64 {
    0.25 * FRAC_1_PI
}

/// Uniform point on a triangle as barycentric weights `(b1, b2)` of `v1` and `v2` (`v0`
/// gets `1 - b1 - b2`), by Heitz's low-distortion square-to-triangle map (2019, "A
/// Low-Distortion Map Between Triangle and Square"). No square root, no division.
/// The area pdf on a triangle of area `A` is `1 / A` ([`uniform_triangle_pdf`]).
pub fn square_to_uniform_triangle(u: DVec2) -> DVec2 {
    if u.y > u.x {
        let b1 = 0.5 * u.x;
        DVec2::new(b1, u.y - b1)
    } else {
        let b2 = 0.5 * u.y;
        DVec2::new(u.x - b2, b2)
    }
}

/// Area pdf of a uniform point on a triangle of area `area` (m^2): `1 / area`.
/// Guard: returns 0 for a degenerate (`area <= 0`) or non-finite area instead of dividing.
pub fn uniform_triangle_pdf(area: f64) -> f64 {
    if area > 0.0 && area.is_finite() {
        1.0 / area
    } else {
        0.0
    }
}

/// Uniform direction inside the cone of half-angle `acos(cos_max)` around +z; pdf
/// `1 / (2 pi (1 - cos_max))`. `cos_max` is clamped to `[-1, 1]` (-1 is the whole sphere);
/// `cos_max >= 1` (a degenerate cone) returns +z. NaN `cos_max` gives a NaN direction.
pub fn square_to_uniform_cone(u: DVec2, cos_max: f64) -> DVec3 {
    let cos_max = cos_max.clamp(-1.0, 1.0);
    // Work with 1 - cos theta, which keeps its precision for narrow cones.
    let one_minus_cos = u.x * (1.0 - cos_max);
    let z = 1.0 - one_minus_cos;
    // sin^2 = 1 - cos^2 = (1 - cos)(1 + cos); guard: clamp to >= 0 before the square root.
    let r = (one_minus_cos * (2.0 - one_minus_cos)).max(0.0).sqrt();
    let phi = TAU * u.y;
    DVec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// Solid-angle pdf of [`square_to_uniform_cone`] at the local direction `w`:
/// `1 / (2 pi (1 - cos_max))` if `w.z >= cos_max`, else 0. `cos_max < -1` is clamped to -1.
/// Guard: a degenerate cone (`cos_max >= 1`, a delta distribution without a density) and a
/// NaN `cos_max` return 0 rather than dividing by zero, so callers reject the sample; treat
/// such a source as a delta light instead.
pub fn square_to_uniform_cone_pdf(w: DVec3, cos_max: f64) -> f64 {
    if cos_max.is_nan() || cos_max >= 1.0 {
        return 0.0;
    }
    let cos_max = cos_max.max(-1.0);
    if w.z >= cos_max {
        1.0 / (TAU * (1.0 - cos_max))
    } else {
        0.0
    }
}

/// Solid angle of the cone of half-angle `acos(cos_max)` in steradians: `2 pi (1 - cos_max)`,
/// with `cos_max` clamped to `[-1, 1]` (NaN gives NaN).
pub fn cone_solid_angle(cos_max: f64) -> f64 {
    TAU * (1.0 - cos_max.clamp(-1.0, 1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The series agree with libm over the whole eighth turn (its ends included), and the
    /// concentric map's points stay on the unit disk.
    #[test]
    fn eighth_turn_sin_cos_matches_libm() {
        let n = 200_000;
        let mut worst = 0.0f64;
        for i in 0..=n {
            let x = FRAC_PI_4 * (2.0 * i as f64 / n as f64 - 1.0);
            let (s, c) = sin_cos_eighth_turn(x);
            let (ws, wc) = x.sin_cos();
            worst = worst.max((s - ws).abs()).max((c - wc).abs());
            assert!((s * s + c * c - 1.0).abs() < 1e-15, "{x}");
        }
        assert!(worst < 4e-16, "worst {worst:e}");
        for i in 0..=400 {
            for j in [0.0, 1e-300, 0.25, 0.5, 0.75, 1.0] {
                let p = square_to_uniform_disk_concentric(DVec2::new(i as f64 / 400.0, j));
                assert!(p.length() <= 1.0 + 1e-15 && p.is_finite(), "{i} {j}: {p}");
            }
        }
    }
    use std::f64::consts::PI;

    use crate::geom::chi2::{chi2_critical, chi2_statistic};
    use crate::geom::rng::Rng;

    const N: usize = 1_000_000;

    /// Simpson's rule on `[a, b]` with `n` (even) intervals.
    fn simpson(a: f64, b: f64, n: usize, f: impl Fn(f64) -> f64) -> f64 {
        let h = (b - a) / n as f64;
        let mut s = f(a) + f(b);
        for i in 1..n {
            s += f(a + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
        }
        s * h / 3.0
    }

    /// Direction with the given cos(theta) and phi.
    fn dir(c: f64, p: f64) -> DVec3 {
        let s = (1.0 - c * c).max(0.0).sqrt();
        DVec3::new(s * p.cos(), s * p.sin(), c)
    }

    /// Chi-square test of a direction sampler against its own pdf, binned in
    /// (cos theta, phi). The expected count of each bin is `N` times the pdf integrated over
    /// the bin (Simpson in cos theta and phi; solid angle d(omega) = d(cos theta) d(phi)).
    /// `cos_edges` must put every discontinuity of the pdf on a bin edge.
    fn chi2_directions(
        name: &str,
        seed: u64,
        cos_edges: &[f64],
        sample: impl Fn(DVec2) -> DVec3,
        pdf: impl Fn(DVec3) -> f64,
    ) {
        const NPHI: usize = 32;
        let nc = cos_edges.len() - 1;
        let mut observed = vec![0u64; nc * NPHI];
        let mut r = Rng::new(seed, 0, 0);
        for _ in 0..N {
            let w = sample(r.next_2d_f64());
            assert!(
                (w.length() - 1.0).abs() < 1e-12,
                "{name}: |w| = {}",
                w.length()
            );
            let ci = cos_edges.partition_point(|&e| e <= w.z).clamp(1, nc) - 1;
            let pi = ((crate::geom::frame::phi(w) / TAU * NPHI as f64) as usize).min(NPHI - 1);
            observed[ci * NPHI + pi] += 1;
        }
        let mut expected = vec![0.0; nc * NPHI];
        let mut total = 0.0;
        for ci in 0..nc {
            let (c0, c1) = (cos_edges[ci], cos_edges[ci + 1]);
            for pi in 0..NPHI {
                let (p0, p1) = (
                    TAU * pi as f64 / NPHI as f64,
                    TAU * (pi + 1) as f64 / NPHI as f64,
                );
                // Evaluate just inside the bin so that the pdf's value on its own edge
                // (e.g. cos_max) does not leak into the neighbour.
                let (a, b) = (c0 + (c1 - c0) * 1e-9, c1 - (c1 - c0) * 1e-9);
                let m = simpson(a, b, 16, |c| simpson(p0, p1, 8, |p| pdf(dir(c, p))));
                expected[ci * NPHI + pi] = m * N as f64;
                total += m;
            }
        }
        assert!(
            (total - 1.0).abs() < 1e-6,
            "{name}: pdf integrates to {total}"
        );
        let (stat, dof) = chi2_statistic(&observed, &expected);
        let crit = chi2_critical(dof, 1e-3);
        assert!(stat < crit, "{name}: chi2 {stat} >= {crit} with {dof} dof");
    }

    fn uniform_edges(lo: f64, hi: f64, n: usize) -> Vec<f64> {
        (0..=n)
            .map(|i| lo + (hi - lo) * i as f64 / n as f64)
            .collect()
    }

    #[test]
    fn cosine_hemisphere_matches_its_pdf() {
        let edges = uniform_edges(-1.0, 1.0, 20);
        chi2_directions(
            "cosine",
            11,
            &edges,
            square_to_cosine_hemisphere,
            square_to_cosine_hemisphere_pdf,
        );
    }

    #[test]
    fn cone_matches_its_pdf() {
        for (k, cos_max) in [0.95, 0.3, -0.5].into_iter().enumerate() {
            // One bin below the cone (expects nothing), 16 inside.
            let mut edges = vec![-1.0];
            edges.extend(uniform_edges(cos_max, 1.0, 16));
            chi2_directions(
                "cone",
                20 + k as u64,
                &edges,
                |u| square_to_uniform_cone(u, cos_max),
                |w| square_to_uniform_cone_pdf(w, cos_max),
            );
        }
    }

    #[test]
    fn uniform_hemisphere_and_sphere_match_their_pdfs() {
        let edges = uniform_edges(-1.0, 1.0, 16);
        chi2_directions(
            "hemisphere",
            31,
            &edges,
            square_to_uniform_hemisphere,
            square_to_uniform_hemisphere_pdf,
        );
        chi2_directions(
            "sphere",
            32,
            &edges,
            square_to_uniform_sphere,
            square_to_uniform_sphere_pdf,
        );
    }

    #[test]
    fn directions_are_unit_and_in_their_region() {
        let mut r = Rng::new(5, 0, 0);
        let corners = [
            DVec2::ZERO,
            DVec2::new(0.0, 1.0 - 1e-16),
            DVec2::new(1.0 - 1e-16, 0.0),
            DVec2::splat(0.5),
        ];
        let us: Vec<DVec2> = corners
            .into_iter()
            .chain((0..100_000).map(|_| r.next_2d_f64()))
            .collect();
        for &cos_max in &[-1.0, -0.2, 0.0, 0.7, 0.999_999, 1.0 - 1e-15, 1.0] {
            for &u in &us {
                let w = square_to_uniform_cone(u, cos_max);
                assert!(
                    (w.length() - 1.0).abs() < 1e-12 && w.z >= cos_max - 1e-15,
                    "cone {cos_max}: {w}"
                );
                assert!(w.is_finite());
            }
        }
        for &u in &us {
            for (name, w, ok) in [
                (
                    "cosine",
                    square_to_cosine_hemisphere(u),
                    square_to_cosine_hemisphere(u).z >= 0.0,
                ),
                (
                    "hemisphere",
                    square_to_uniform_hemisphere(u),
                    square_to_uniform_hemisphere(u).z >= 0.0,
                ),
                ("sphere", square_to_uniform_sphere(u), true),
            ] {
                assert!(
                    (w.length() - 1.0).abs() < 1e-12 && ok,
                    "{name}: {w} from {u}"
                );
            }
            let d = square_to_uniform_disk_concentric(u);
            assert!(d.length() <= 1.0 + 1e-15, "disk {d}");
            let b = square_to_uniform_triangle(u);
            assert!(b.x >= 0.0 && b.y >= 0.0 && b.x + b.y <= 1.0, "triangle {b}");
        }
    }

    #[test]
    fn disk_is_uniform() {
        // Bins of equal area: 10 rings in r^2 times 16 sectors.
        let (nr, na) = (10, 16);
        let mut observed = vec![0u64; nr * na];
        let mut r = Rng::new(41, 0, 0);
        for _ in 0..N {
            let p = square_to_uniform_disk_concentric(r.next_2d_f64());
            let ri = ((p.length_squared() * nr as f64) as usize).min(nr - 1);
            let a = p.y.atan2(p.x) + PI;
            let ai = ((a / TAU * na as f64) as usize).min(na - 1);
            observed[ri * na + ai] += 1;
        }
        let expected = vec![N as f64 / (nr * na) as f64; nr * na];
        let (stat, dof) = chi2_statistic(&observed, &expected);
        assert!(
            stat < chi2_critical(dof, 1e-3),
            "disk chi2 {stat} ({dof} dof)"
        );
        assert_eq!(
            square_to_uniform_disk_concentric_pdf(DVec2::new(0.3, 0.4)),
            FRAC_1_PI
        );
        assert_eq!(
            square_to_uniform_disk_concentric_pdf(DVec2::new(0.9, 0.9)),
            0.0
        );
    }

    #[test]
    fn triangle_is_uniform() {
        // A 10x10 grid over (b1, b2): cells below the diagonal have area 1/100, cells the
        // diagonal cuts through their corners 1/200, the rest 0; density is 2 per unit area.
        let n = 10;
        let mut observed = vec![0u64; n * n];
        let mut r = Rng::new(51, 0, 0);
        let (mut m1, mut m11, mut m12) = (0.0, 0.0, 0.0);
        for _ in 0..N {
            let b = square_to_uniform_triangle(r.next_2d_f64());
            let (i, j) = (
                ((b.x * n as f64) as usize).min(n - 1),
                ((b.y * n as f64) as usize).min(n - 1),
            );
            observed[i * n + j] += 1;
            m1 += b.x;
            m11 += b.x * b.x;
            m12 += b.x * b.y;
        }
        let expected: Vec<f64> = (0..n * n)
            .map(|k| {
                let s = k / n + k % n;
                let area = if s + 1 < n {
                    0.01
                } else if s + 1 == n {
                    0.005
                } else {
                    0.0
                };
                2.0 * area * N as f64
            })
            .collect();
        let (stat, dof) = chi2_statistic(&observed, &expected);
        assert!(
            stat < chi2_critical(dof, 1e-3),
            "triangle chi2 {stat} ({dof} dof)"
        );
        // Moments of the uniform triangle: E[b1] = 1/3, E[b1^2] = 1/6, E[b1 b2] = 1/12.
        let nf = N as f64;
        assert!((m1 / nf - 1.0 / 3.0).abs() < 2e-3);
        assert!((m11 / nf - 1.0 / 6.0).abs() < 2e-3);
        assert!((m12 / nf - 1.0 / 12.0).abs() < 2e-3);
        assert_eq!(uniform_triangle_pdf(0.5), 2.0);
        assert_eq!(uniform_triangle_pdf(0.0), 0.0);
        assert_eq!(uniform_triangle_pdf(f64::NAN), 0.0);
    }

    #[test]
    fn pdfs_are_guarded() {
        assert_eq!(square_to_uniform_cone_pdf(DVec3::Z, 1.0), 0.0);
        assert_eq!(square_to_uniform_cone_pdf(DVec3::Z, 2.0), 0.0);
        assert_eq!(square_to_uniform_cone_pdf(DVec3::Z, f64::NAN), 0.0);
        assert_eq!(
            square_to_uniform_cone_pdf(-DVec3::Z, -3.0),
            0.25 * FRAC_1_PI
        );
        assert_eq!(square_to_uniform_cone_pdf(DVec3::X, 0.5), 0.0);
        assert_eq!(square_to_uniform_cone(DVec2::splat(0.3), 1.0), DVec3::Z);
        assert_eq!(square_to_cosine_hemisphere_pdf(-DVec3::Z), 0.0);
        assert_eq!(square_to_uniform_hemisphere_pdf(-DVec3::Z), 0.0);
        assert!((cone_solid_angle(-1.0) - 4.0 * PI).abs() < 1e-15);
        assert_eq!(cone_solid_angle(1.0), 0.0);
    }
}
