//! The chart domain a grid is laid over: its rectangle, periods, metric and the region
//! that is on the surface (a union of polygons with holes, or the whole rectangle).
//!
//! Reconstruction works on a domain rather than on a [`Shape`] so that one surface and a
//! group of coplanar polygons (the union of their outlines in one plane chart) go through
//! the same code.

use std::f64::consts::TAU;

use glam::DVec2;

use crate::scene::surface::{ChartBounds, Shape};

/// How distances are measured on the chart.
#[derive(Debug, Clone)]
pub(crate) enum Metric {
    /// Isometric plane chart: su = sv = 1.
    Flat,
    /// A curved shape's chart: su depends on v only, sv = 1 (see `scene::surface`).
    Curved(Shape),
}

/// The part of the chart rectangle that lies on the surface.
#[derive(Debug, Clone)]
pub(crate) enum Region {
    /// The whole rectangle (curved charts).
    Rect,
    /// A union of polygons, each a list of contours (outer first, then holes) in chart
    /// coordinates; inside one polygon means inside by the even-odd rule.
    Polygons(Vec<Vec<Vec<DVec2>>>),
}

/// A chart domain.
#[derive(Debug, Clone)]
pub(crate) struct Domain {
    /// The chart rectangle the grid covers.
    pub bounds: ChartBounds,
    /// Period of u when the chart wraps in u (then = the rectangle's width).
    pub period_u: Option<f64>,
    /// Period of v when the chart wraps in v (the torus).
    pub period_v: Option<f64>,
    /// The metric.
    pub metric: Metric,
    /// What lies on the surface.
    pub region: Region,
    /// Area on the surface, m^2.
    pub area: f64,
    /// Characteristic size for the kernel-width cap, metres.
    pub size: f64,
}

impl Domain {
    /// The domain of one surface.
    pub fn of_shape(shape: &Shape) -> Domain {
        let bounds = shape.chart_bounds();
        let area = shape.area();
        match shape {
            Shape::Polygon(p) => {
                let f = p.frame();
                let contours: Vec<Vec<DVec2>> = p
                    .contours()
                    .map(|c| c.iter().map(|v| f.local(*v).truncate()).collect())
                    .collect();
                Domain::of_polygons(vec![contours], area, bounds)
            }
            _ => {
                let w = bounds.max.x - bounds.min.x;
                let hgt = bounds.max.y - bounds.min.y;
                let period_v = matches!(shape, Shape::Torus { .. }).then_some(hgt);
                // The u chart runs along the longest circle: its radius is w / 2 pi.
                let size = if period_v.is_some() {
                    (w / TAU).min(hgt / TAU)
                } else {
                    (w / TAU).min(hgt)
                };
                Domain {
                    bounds,
                    period_u: Some(w),
                    period_v,
                    metric: Metric::Curved(shape.clone()),
                    region: Region::Rect,
                    area,
                    size,
                }
            }
        }
    }

    /// The domain of a union of plane polygons given in one chart (`polys`: per polygon its
    /// contours), of total area `area` over rectangle `bounds`. The size is the inradius-like
    /// width 2 A / P of the union (P counts every contour edge not shared by two members).
    pub fn of_polygons(polys: Vec<Vec<Vec<DVec2>>>, area: f64, bounds: ChartBounds) -> Domain {
        let perimeter = outer_perimeter(&polys, &bounds);
        // Guard: a polygon has a positive perimeter; if not, no size cap.
        let size = if perimeter > 0.0 {
            2.0 * area / perimeter
        } else {
            f64::INFINITY
        };
        Domain {
            bounds,
            period_u: None,
            period_v: None,
            metric: Metric::Flat,
            region: Region::Polygons(polys),
            area,
            size,
        }
    }

    /// Scale factor su at chart v (>= 0).
    #[inline]
    pub fn su(&self, v: f64) -> f64 {
        match &self.metric {
            Metric::Flat => 1.0,
            Metric::Curved(s) => s.metric(DVec2::new(self.bounds.min.x, v)).x.max(0.0),
        }
    }

    /// Inside intervals `[x0, x1)` of the region along the line v = `y`, sorted and merged
    /// (even-odd within each polygon, union across polygons). For [`Region::Rect`] the
    /// rectangle's u range when `y` is within its v range.
    pub fn spans(&self, y: f64, out: &mut Vec<(f64, f64)>) {
        out.clear();
        match &self.region {
            Region::Rect => {
                if y >= self.bounds.min.y && y <= self.bounds.max.y {
                    out.push((self.bounds.min.x, self.bounds.max.x));
                }
            }
            Region::Polygons(polys) => {
                let mut xs: Vec<f64> = Vec::new();
                for poly in polys {
                    xs.clear();
                    for c in poly {
                        let n = c.len();
                        for i in 0..n {
                            let (a, b) = (c[i], c[(i + 1) % n]);
                            // Half-open crossing rule: a vertex on the line counts once.
                            if (a.y > y) != (b.y > y) {
                                // Guard: a.y != b.y here, so the division is safe.
                                xs.push(a.x + (y - a.y) * (b.x - a.x) / (b.y - a.y));
                            }
                        }
                    }
                    xs.sort_by(f64::total_cmp);
                    for pair in xs.chunks_exact(2) {
                        if pair[1] > pair[0] {
                            out.push((pair[0], pair[1]));
                        }
                    }
                }
                out.sort_by(|a, b| a.0.total_cmp(&b.0));
                let mut merged: Vec<(f64, f64)> = Vec::with_capacity(out.len());
                for &(a, b) in out.iter() {
                    match merged.last_mut() {
                        Some(last) if a <= last.1 => last.1 = last.1.max(b),
                        _ => merged.push((a, b)),
                    }
                }
                *out = merged;
            }
        }
    }

    /// All polygon edges of the region (empty for [`Region::Rect`]).
    pub fn edges(&self) -> Vec<[DVec2; 2]> {
        let mut e = Vec::new();
        if let Region::Polygons(polys) = &self.region {
            for c in polys.iter().flatten() {
                for i in 0..c.len() {
                    e.push([c[i], c[(i + 1) % c.len()]]);
                }
            }
        }
        e
    }
}

/// Whether `x` lies in one of the sorted, disjoint intervals `spans`.
#[inline]
pub(crate) fn in_spans(spans: &[(f64, f64)], x: f64) -> bool {
    let k = spans.partition_point(|s| s.0 <= x);
    k > 0 && x < spans[k - 1].1
}

/// Length of the region's boundary: every polygon edge not matched (reversed, endpoints
/// within a relative 1e-9 of the rectangle) by an edge of another polygon.
fn outer_perimeter(polys: &[Vec<Vec<DVec2>>], bounds: &ChartBounds) -> f64 {
    let tol = 1e-9 * (bounds.max - bounds.min).length().max(f64::MIN_POSITIVE);
    let mut edges: Vec<(usize, DVec2, DVec2)> = Vec::new();
    for (k, poly) in polys.iter().enumerate() {
        for c in poly {
            for i in 0..c.len() {
                edges.push((k, c[i], c[(i + 1) % c.len()]));
            }
        }
    }
    if polys.len() == 1 {
        return edges.iter().map(|e| (e.2 - e.1).length()).sum();
    }
    // Sort by the midpoint's x so that matching edges are neighbours within tol.
    let mid = |e: &(usize, DVec2, DVec2)| 0.5 * (e.1 + e.2);
    let mut order: Vec<usize> = (0..edges.len()).collect();
    order.sort_by(|&a, &b| mid(&edges[a]).x.total_cmp(&mid(&edges[b]).x));
    let mut shared = vec![false; edges.len()];
    for (pos, &a) in order.iter().enumerate() {
        let ma = mid(&edges[a]);
        for &b in &order[pos + 1..] {
            if mid(&edges[b]).x > ma.x + tol {
                break;
            }
            let (ea, eb) = (&edges[a], &edges[b]);
            if ea.0 != eb.0 && (ea.1 - eb.2).length() <= tol && (ea.2 - eb.1).length() <= tol {
                shared[a] = true;
                shared[b] = true;
            }
        }
    }
    edges
        .iter()
        .zip(&shared)
        .filter(|(_, s)| !**s)
        .map(|(e, _)| (e.2 - e.1).length())
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(x0: f64, y0: f64, s: f64) -> Vec<Vec<DVec2>> {
        vec![vec![
            DVec2::new(x0, y0),
            DVec2::new(x0 + s, y0),
            DVec2::new(x0 + s, y0 + s),
            DVec2::new(x0, y0 + s),
        ]]
    }

    #[test]
    fn spans_union_touching_polygons_and_respect_holes() {
        let b = ChartBounds {
            min: DVec2::ZERO,
            max: DVec2::new(2.0, 1.0),
        };
        let d = Domain::of_polygons(vec![square(0.0, 0.0, 1.0), square(1.0, 0.0, 1.0)], 2.0, b);
        let mut s = Vec::new();
        d.spans(0.5, &mut s);
        assert_eq!(s, vec![(0.0, 2.0)], "touching squares merge");
        assert!(in_spans(&s, 1.0) && in_spans(&s, 0.0) && !in_spans(&s, 2.0));
        // The shared edge is not boundary: perimeter 6, size 2 A / P = 2/3.
        assert!((d.size - 2.0 / 3.0).abs() < 1e-12);
        let mut holed = square(0.0, 0.0, 1.0);
        holed.push(vec![
            DVec2::new(0.25, 0.25),
            DVec2::new(0.25, 0.75),
            DVec2::new(0.75, 0.75),
            DVec2::new(0.75, 0.25),
        ]);
        let d = Domain::of_polygons(vec![holed], 0.75, b);
        d.spans(0.5, &mut s);
        assert_eq!(s, vec![(0.0, 0.25), (0.75, 1.0)]);
        d.spans(1.5, &mut s);
        assert!(s.is_empty());
    }
}
