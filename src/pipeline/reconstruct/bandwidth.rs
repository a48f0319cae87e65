//! Kernel width and grid size of one surface (PAPER-NOTES.md formula 6).
//!
//! `h = C1 sqrt(A / n)` (C1 growing as `(n / c1_growth_hits)^(1/3)` beyond
//! [`ReconstructParams::c1_growth_hits`] hits), capped at [`ReconstructParams::max_h_fraction`] of the surface's
//! size (and at a quarter of a periodic chart's period, so that the nearest image of a hit
//! is the only one within reach); `d = h C2 / C1` (formula 6's `C2 sqrt(A / n)` when h is
//! not capped). The grid covers the chart rectangle with `ceil(extent / d) + 1` points per
//! side (at least [`ReconstructParams::min_grid_points`]); when that exceeds
//! [`ReconstructParams::max_grid_points`], d grows until it fits and h is raised to at least
//! 2 d so that every hit still reaches several grid points.

use crate::pipeline::params::ReconstructParams;
use crate::scene::surface::ChartBounds;

/// The kernel width and lattice chosen for one surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridPlan {
    /// Kernel width, metres on the surface.
    pub h: f64,
    /// Target grid spacing, metres of chart (the lattice's actual spacing per axis is
    /// `extent / (n - 1) <= d`).
    pub d: f64,
    /// Points along u.
    pub nu: usize,
    /// Points along v.
    pub nv: usize,
    /// Whether h was reduced to the size cap.
    pub h_capped: bool,
    /// Whether d was enlarged to respect the grid-point cap.
    pub coarsened: bool,
}

/// C1's growth factor beyond [`ReconstructParams::c1_growth_hits`] hits on a side,
/// `(hits / c1_growth_hits)^(1/3)`, at least 1. Guard: 1 (no growth) unless the threshold is
/// positive and finite.
pub fn c1_growth(hits: usize, params: &ReconstructParams) -> f64 {
    if params.c1_growth_hits.is_finite() && params.c1_growth_hits > 0.0 {
        (hits as f64 / params.c1_growth_hits).max(1.0).cbrt()
    } else {
        1.0
    }
}

/// Plans the grid of a chart of area `area` (m^2) with `hits` hits, chart rectangle
/// `bounds`, characteristic size `size` (metres; the h cap is `max_h_fraction * size`) and
/// the chart's periods (u, v) where it wraps.
///
/// # Errors
/// A message when the area, the hit count, the size or the rectangle cannot give a grid
/// (zero or non-finite area, no hits, an empty or non-finite rectangle).
pub fn plan_grid(
    area: f64,
    hits: usize,
    bounds: &ChartBounds,
    size: f64,
    periods: (Option<f64>, Option<f64>),
    params: &ReconstructParams,
) -> Result<GridPlan, String> {
    // Guards: every quantity below divides by or takes the root of these.
    if !(area.is_finite() && area > 0.0) {
        return Err(format!("area {area} m^2 cannot hold a grid"));
    }
    if hits == 0 {
        return Err("no hits".into());
    }
    let extent = bounds.max - bounds.min;
    if !(extent.x.is_finite() && extent.y.is_finite() && extent.x >= 0.0 && extent.y >= 0.0) {
        return Err(format!("chart rectangle {bounds:?} is empty or not finite"));
    }
    let base = (area / hits as f64).sqrt();
    let c1 = params.c1 * c1_growth(hits, params);
    let mut h = c1 * base;
    let mut cap = f64::INFINITY;
    if size.is_finite() && size > 0.0 {
        cap = params.max_h_fraction * size;
    }
    for p in [periods.0, periods.1].into_iter().flatten() {
        cap = cap.min(0.25 * p);
    }
    let h_capped = h > cap;
    h = h.min(cap);
    // Guard: h > 0 because area, hits, c1 and the cap are positive.
    let mut d = h * params.c2 / params.c1;
    let min_pts = params.min_grid_points.max(2);
    let count = |d: f64, e: f64| ((e / d).ceil() as usize).saturating_add(1).max(min_pts);
    let (mut nu, mut nv) = (count(d, extent.x), count(d, extent.y));
    let mut coarsened = false;
    let max_pts = params.max_grid_points.max(min_pts * min_pts);
    while nu.saturating_mul(nv) > max_pts {
        coarsened = true;
        let ratio = (nu as f64 * nv as f64 / max_pts as f64).sqrt();
        d *= ratio.max(1.0) * 1.0001;
        (nu, nv) = (count(d, extent.x), count(d, extent.y));
    }
    if coarsened {
        h = h.max(2.0 * d);
    }
    Ok(GridPlan {
        h,
        d,
        nu,
        nv,
        h_capped,
        coarsened,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec2;

    fn unit() -> ChartBounds {
        ChartBounds {
            min: DVec2::ZERO,
            max: DVec2::ONE,
        }
    }

    #[test]
    fn formula_6_with_the_caps() {
        let p = ReconstructParams {
            c1: 20.0,
            c2: 10.0,
            ..ReconstructParams::default()
        };
        // 1e6 hits on 1 m^2: h = 20 mm, d = 10 mm, 101 points per side.
        let g = plan_grid(1.0, 1_000_000, &unit(), 0.5, (None, None), &p).unwrap();
        assert!((g.h - 0.02).abs() < 1e-12 && (g.d - 0.01).abs() < 1e-12);
        assert_eq!((g.nu, g.nv), (101, 101));
        assert!(!g.h_capped && !g.coarsened);
        // 400 hits: h would be 1 m; capped at 0.5 * 0.5.
        let g = plan_grid(1.0, 400, &unit(), 0.5, (None, None), &p).unwrap();
        assert!(g.h_capped && (g.h - 0.25).abs() < 1e-12);
        assert_eq!(g.nu, 9);
        // A period caps h at a quarter of it.
        let g = plan_grid(1.0, 400, &unit(), 10.0, (Some(0.4), None), &p).unwrap();
        assert!((g.h - 0.1).abs() < 1e-12);
        // The grid cap coarsens d and keeps h >= 2 d.
        let small = ReconstructParams {
            max_grid_points: 100,
            ..p.clone()
        };
        let g = plan_grid(1.0, 1_000_000, &unit(), 0.5, (None, None), &small).unwrap();
        assert!(g.nu * g.nv <= 100 && g.coarsened && g.h >= 2.0 * g.d);
        // At least min_grid_points per side, even for a sliver.
        let sliver = ChartBounds {
            min: DVec2::ZERO,
            max: DVec2::new(1.0, 1e-9),
        };
        let g = plan_grid(1e-9, 1000, &sliver, 1e-9, (None, None), &p).unwrap();
        assert_eq!(g.nv, 3);
    }

    #[test]
    fn c1_grows_as_the_cube_root_beyond_the_threshold() {
        let p = ReconstructParams {
            c1: 20.0,
            c2: 10.0,
            c1_growth_hits: 1e6,
            ..ReconstructParams::default()
        };
        let h = |n: usize, p: &ReconstructParams| {
            plan_grid(1.0, n, &unit(), 1e9, (None, None), p).unwrap().h
        };
        // At and below the threshold, formula 6 exactly.
        assert!((h(1_000_000, &p) - 20.0 * (1e-6f64).sqrt()).abs() < 1e-12);
        assert!((h(10_000, &p) - 20.0 * (1e-4f64).sqrt()).abs() < 1e-12);
        // 8 times the hits: C1 doubles, so h falls by 2 / sqrt(8) (as n^(-1/6) overall).
        let r = h(8_000_000, &p) / h(1_000_000, &p);
        assert!((r - 2.0 / 8f64.sqrt()).abs() < 1e-12, "{r}");
        // The grid spacing keeps its ratio to h.
        let g = plan_grid(1.0, 8_000_000, &unit(), 1e9, (None, None), &p).unwrap();
        assert!(!g.coarsened && (g.d / g.h - 0.5).abs() < 1e-12);
        // A zero, negative or non-finite threshold means no growth, never NaN.
        for t in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let q = ReconstructParams {
                c1_growth_hits: t,
                ..p.clone()
            };
            assert!((h(8_000_000, &q) - 20.0 * (1.0f64 / 8e6).sqrt()).abs() < 1e-12);
        }
    }

    #[test]
    fn degenerate_inputs_are_errors_not_nan() {
        let p = ReconstructParams::default();
        assert!(plan_grid(0.0, 10, &unit(), 1.0, (None, None), &p).is_err());
        assert!(plan_grid(f64::NAN, 10, &unit(), 1.0, (None, None), &p).is_err());
        assert!(plan_grid(1.0, 0, &unit(), 1.0, (None, None), &p).is_err());
        let bad = ChartBounds {
            min: DVec2::ONE,
            max: DVec2::ZERO,
        };
        assert!(plan_grid(1.0, 10, &bad, 1.0, (None, None), &p).is_err());
        // A non-finite size means no size cap, not a NaN width.
        let g = plan_grid(1.0, 100, &unit(), f64::NAN, (None, None), &p).unwrap();
        assert!(g.h.is_finite() && g.h > 0.0);
    }
}
