//! Scan conversion of one lattice triangle: the candidate search of Garland and Heckbert's
//! greedy insertion (CMU-CS-95-181, 1995, section 4.2).
//!
//! The triangle's vertices are lattice points, so membership is decided exactly in integer
//! arithmetic: for each lattice row the span of the closed triangle is the intersection of
//! its three edge half-planes, each a bound `x <= floor(c / k)` or `x >= ceil(c / k)`. Along
//! a span the interpolating plane of each channel is stepped incrementally (`z += a`), as
//! the paper does, so a point costs three subtractions and a comparison.

/// A triangle corner for scanning: lattice coordinates and its RGB value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ScanVertex {
    /// Lattice column i.
    pub x: i64,
    /// Lattice row j.
    pub y: i64,
    /// RGB value at the corner.
    pub z: [f64; 3],
}

/// The plane of each channel through a triangle's three corner values, in lattice
/// coordinates: `z_c(x, y) = z0_c + a_c (x - x0) + b_c (y - y0)`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Planes {
    x0: i64,
    y0: i64,
    z0: [f64; 3],
    a: [f64; 3],
    b: [f64; 3],
}

impl Planes {
    /// The planes through `t`, or `None` for a degenerate (zero-area) triangle.
    pub fn new(t: &[ScanVertex; 3]) -> Option<Planes> {
        let (e1x, e1y) = (t[1].x - t[0].x, t[1].y - t[0].y);
        let (e2x, e2y) = (t[2].x - t[0].x, t[2].y - t[0].y);
        let d = e1x * e2y - e1y * e2x;
        if d == 0 {
            return None;
        }
        let d = d as f64;
        let (mut a, mut b) = ([0.0; 3], [0.0; 3]);
        for c in 0..3 {
            let dz1 = t[1].z[c] - t[0].z[c];
            let dz2 = t[2].z[c] - t[0].z[c];
            a[c] = (dz1 * e2y as f64 - dz2 * e1y as f64) / d;
            b[c] = (dz2 * e1x as f64 - dz1 * e2x as f64) / d;
        }
        Some(Planes {
            x0: t[0].x,
            y0: t[0].y,
            z0: t[0].z,
            a,
            b,
        })
    }

    /// The plane values at lattice point (x, y).
    pub fn at(&self, x: i64, y: i64) -> [f64; 3] {
        let (dx, dy) = ((x - self.x0) as f64, (y - self.y0) as f64);
        [0, 1, 2].map(|c| self.z0[c] + self.a[c] * dx + self.b[c] * dy)
    }
}

/// `floor(n / k)` for `k > 0`.
fn floor_div(n: i64, k: i64) -> i64 {
    n.div_euclid(k)
}

/// `ceil(n / k)` for `k > 0`.
fn ceil_div(n: i64, k: i64) -> i64 {
    -(-n).div_euclid(k)
}

/// Calls `row(y, x_lo, x_hi)` for every lattice row that meets the closed triangle `t`, with
/// the inclusive span of lattice columns inside it (exact: integer arithmetic only).
/// Degenerate triangles visit nothing.
pub(crate) fn for_each_span(t: &[ScanVertex; 3], mut row: impl FnMut(i64, i64, i64)) {
    // Orient counter-clockwise, so that inside means left of every edge.
    let cross = (t[1].x - t[0].x) * (t[2].y - t[0].y) - (t[1].y - t[0].y) * (t[2].x - t[0].x);
    let p = match cross.signum() {
        1 => [t[0], t[1], t[2]],
        -1 => [t[0], t[2], t[1]],
        _ => return,
    };
    let y_lo = p.iter().map(|v| v.y).min().unwrap_or(0);
    let y_hi = p.iter().map(|v| v.y).max().unwrap_or(-1);
    let x_min = p.iter().map(|v| v.x).min().unwrap_or(0);
    let x_max = p.iter().map(|v| v.x).max().unwrap_or(-1);
    'rows: for y in y_lo..=y_hi {
        let (mut lo, mut hi) = (x_min, x_max);
        for k in 0..3 {
            let (a, b) = (p[k], p[(k + 1) % 3]);
            let (ex, ey) = (b.x - a.x, b.y - a.y);
            // Left of edge a->b: ex (y - ay) - ey (x - ax) >= 0, i.e. c - ey x >= 0.
            let c = ex * (y - a.y) + ey * a.x;
            if ey == 0 {
                if c < 0 {
                    continue 'rows;
                }
            } else if ey > 0 {
                hi = hi.min(floor_div(c, ey));
            } else {
                lo = lo.max(ceil_div(-c, -ey));
            }
        }
        if lo <= hi {
            row(y, lo, hi);
        }
    }
}

/// The eligible lattice point of largest error inside the closed triangle `t`: the
/// candidate of Garland and Heckbert. The error of a point is `max_c |value_c - plane_c|`.
/// `values` and `eligible` are the grid's row-major arrays (`nu` points a row); points the
/// triangle covers must lie on the grid. Returns `(error, j * nu + i)`, `None` when the
/// triangle holds no eligible point or is degenerate. Ties go to the first point in row
/// order, so the result is deterministic.
pub(crate) fn max_error(
    values: &[[f32; 3]],
    eligible: &[bool],
    nu: usize,
    t: &[ScanVertex; 3],
) -> Option<(f64, u32)> {
    let planes = Planes::new(t)?;
    let mut best: Option<(f64, u32)> = None;
    let mut best_err = f64::NEG_INFINITY;
    for_each_span(t, |y, lo, hi| {
        let row = y as usize * nu;
        // Start the row exactly, then step the planes along it.
        let mut z = planes.at(lo, y);
        let a = planes.a;
        for x in lo..=hi {
            let idx = row + x as usize;
            if eligible[idx] {
                let g = values[idx];
                let err = (g[0] as f64 - z[0])
                    .abs()
                    .max((g[1] as f64 - z[1]).abs())
                    .max((g[2] as f64 - z[2]).abs());
                if err > best_err {
                    best_err = err;
                    best = Some((err, idx as u32));
                }
            }
            z[0] += a[0];
            z[1] += a[1];
            z[2] += a[2];
        }
    });
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn v(x: i64, y: i64) -> ScanVertex {
        ScanVertex { x, y, z: [0.0; 3] }
    }

    /// Brute force: lattice points of the closed triangle by three orientation tests.
    fn brute(t: &[ScanVertex; 3], n: i64) -> Vec<(i64, i64)> {
        let o = |a: ScanVertex, b: ScanVertex, x: i64, y: i64| {
            (b.x - a.x) * (y - a.y) - (b.y - a.y) * (x - a.x)
        };
        let mut out = vec![];
        for y in 0..n {
            for x in 0..n {
                let s = [
                    o(t[0], t[1], x, y),
                    o(t[1], t[2], x, y),
                    o(t[2], t[0], x, y),
                ];
                if s.iter().all(|&s| s >= 0) || s.iter().all(|&s| s <= 0) {
                    out.push((x, y));
                }
            }
        }
        out
    }

    proptest! {
        #[test]
        fn spans_cover_exactly_the_closed_triangle(
            a in (0i64..12, 0i64..12), b in (0i64..12, 0i64..12), c in (0i64..12, 0i64..12)
        ) {
            let t = [v(a.0, a.1), v(b.0, b.1), v(c.0, c.1)];
            let mut got = vec![];
            for_each_span(&t, |y, lo, hi| got.extend((lo..=hi).map(|x| (x, y))));
            got.sort_by_key(|&(x, y)| (y, x));
            let degenerate = Planes::new(&t).is_none();
            let want = if degenerate { vec![] } else { brute(&t, 12) };
            prop_assert_eq!(got, want);
        }
    }

    #[test]
    fn plane_passes_through_the_corners_and_finds_the_peak() {
        let nu = 8;
        let mut values = vec![[1.0f32, 2.0, 3.0]; nu * nu];
        values[3 * nu + 2] = [1.0, 2.5, 3.0];
        let eligible = vec![true; nu * nu];
        let z = [1.0, 2.0, 3.0];
        let t = [
            ScanVertex { x: 0, y: 0, z },
            ScanVertex { x: 7, y: 0, z },
            ScanVertex { x: 0, y: 7, z },
        ];
        let p = Planes::new(&t).unwrap();
        assert_eq!(p.at(7, 0), z);
        let (err, idx) = max_error(&values, &eligible, nu, &t).unwrap();
        assert_eq!(idx as usize, 3 * nu + 2);
        assert!((err - 0.5).abs() < 1e-12);
    }
}
