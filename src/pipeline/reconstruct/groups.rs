//! Coplanar grouping: adjacent polygons of one plane and one material reconstructed as one
//! chart.
//!
//! Modelled scenes cut one wall into many polygons (the Graz office has 13,780 faces);
//! reconstructing each alone gives few hits per face, so a large h, blotches and seams
//! where neighbours disagree, and border correction along edges that are not borders at
//! all. [`chart_groups`] joins (union-find) every pair of polygon surfaces that
//!
//! * use the same material (so the same sidedness and reflectance),
//! * have normals within [`ReconstructParams::group_angle_tol`] radians (same facing: a
//!   wall's two opposite faces stay apart),
//! * lie in the same plane within [`ReconstructParams::group_distance_tol`] of the scene's
//!   bounding-box diagonal, and
//! * share a piece of edge (collinear within that tolerance, overlapping by more than it:
//!   T-junctions count) or overlap in area.
//!
//! Candidate pairs come from a hash of (material, quantised normal, quantised plane
//! offset) with the neighbouring bins searched too, so the tolerance is honoured exactly
//! and the work stays near-linear. Curved surfaces are groups of one.
//!
//! A group's chart is a plane frame (for a single polygon: the polygon's own frame and chart
//! rectangle, so its grid is the same as [`super::reconstruct_irradiance`]'s). For several
//! members the normal and origin are the largest member's, and the x axis runs along the
//! longest member edge not shared by two members (for a wall cut into triangles: along the
//! wall's side, not a diagonal). [`reconstruct_group`] maps every member's hits into the
//! group chart and corrects borders against the union's boundary: shared interior edges are
//! not borders.

use std::collections::HashMap;

use glam::{DVec2, DVec3};

use super::Reconstruction;
use super::domain::Domain;
use super::irradiance::{Sample, side_samples};
use super::reconstruct_domain;
use crate::cancel::{CancelToken, Cancelled};
use crate::pipeline::params::ReconstructParams;
use crate::pipeline::trace::hit::Hit;
use crate::scene::Scene;
use crate::scene::surface::{ChartBounds, ChartFrame, Polygon, Shape};

/// Surfaces reconstructed on one chart.
#[derive(Debug, Clone, PartialEq)]
pub struct ChartGroup {
    /// Member surface indices, ascending.
    pub surfaces: Vec<u32>,
    /// The chart's frame: for planar groups the plane frame (z the common front normal).
    /// For a curved surface its own [`Shape::frame`].
    pub frame: ChartFrame,
    /// The chart rectangle holding every member, metres.
    pub bounds: ChartBounds,
    /// Total area of the members, m^2.
    pub area: f64,
    /// `true` for a group of polygons (chart = plane frame), `false` for a curved surface.
    pub planar: bool,
}

/// The affine map of one member's chart into its group's chart:
/// `group_uv = origin + x * u + y * v`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MemberMap {
    /// The member surface.
    pub surface: u32,
    /// Image of the member chart's origin.
    pub origin: DVec2,
    /// Image of the member's u axis (unit).
    pub x: DVec2,
    /// Image of the member's v axis (unit).
    pub y: DVec2,
}

impl MemberMap {
    /// Group chart coordinates of member chart point `uv`.
    pub fn to_group(&self, uv: DVec2) -> DVec2 {
        self.origin + self.x * uv.x + self.y * uv.y
    }

    /// Member chart coordinates of group chart point `g` (the inverse of
    /// [`MemberMap::to_group`]; the axes are orthonormal up to the coplanarity tolerance).
    pub fn to_member(&self, g: DVec2) -> DVec2 {
        let d = g - self.origin;
        DVec2::new(d.dot(self.x), d.dot(self.y))
    }
}

impl ChartGroup {
    /// The maps of every member's chart into the group chart, in member order.
    pub fn member_maps(&self, scene: &Scene) -> Vec<MemberMap> {
        self.surfaces
            .iter()
            .map(|&s| {
                let shape = &scene.surfaces[s as usize].shape;
                if !self.planar {
                    return MemberMap {
                        surface: s,
                        origin: DVec2::ZERO,
                        x: DVec2::X,
                        y: DVec2::Y,
                    };
                }
                let f = shape.frame();
                let o = self.frame.local(f.origin).truncate();
                let to = |v: DVec3| DVec2::new(v.dot(self.frame.x), v.dot(self.frame.y));
                MemberMap {
                    surface: s,
                    origin: o,
                    x: to(f.x),
                    y: to(f.y),
                }
            })
            .collect()
    }

    /// Group chart coordinates of point `uv` of member `surface`'s chart (`None` when
    /// `surface` is not a member).
    pub fn to_group_uv(&self, scene: &Scene, surface: u32, uv: DVec2) -> Option<DVec2> {
        self.member_maps(scene)
            .into_iter()
            .find(|m| m.surface == surface)
            .map(|m| m.to_group(uv))
    }

    /// `true` when group chart point `uv` lies on a member. Points on a member's edge (a
    /// shared interior edge too) count as on the group: the point or one of four probes
    /// 1e-9 of the chart's diagonal away on the diagonals must be inside a member.
    pub fn contains(&self, scene: &Scene, uv: DVec2) -> bool {
        let eps = 1e-9 * (self.bounds.max - self.bounds.min).length();
        let maps = self.member_maps(scene);
        let probes = [
            DVec2::ZERO,
            DVec2::new(eps, eps),
            DVec2::new(-eps, eps),
            DVec2::new(eps, -eps),
            DVec2::new(-eps, -eps),
        ];
        probes.iter().any(|o| {
            maps.iter().any(|m| {
                scene.surfaces[m.surface as usize]
                    .shape
                    .contains(m.to_member(uv + *o))
            })
        })
    }

    /// The world point of group chart point `uv` (planar groups: in the plane; curved: the
    /// surface's [`Shape::point_at`]).
    pub fn point_at(&self, scene: &Scene, uv: DVec2) -> DVec3 {
        if self.planar {
            self.frame.world(uv.extend(0.0))
        } else {
            scene.surfaces[self.surfaces[0] as usize].shape.point_at(uv)
        }
    }
}

/// Groups the scene's surfaces with the default tolerances of [`ReconstructParams`].
pub fn chart_groups(scene: &Scene) -> Vec<ChartGroup> {
    chart_groups_with(scene, &ReconstructParams::default())
}

/// Per polygon: what the grouping tests need.
struct PolyInfo {
    surface: usize,
    material: u32,
    n: DVec3,
    origin: DVec3,
    offset: f64,
    bbox: (DVec3, DVec3),
}

/// Groups the scene's surfaces with the tolerances of `params`
/// ([`ReconstructParams::group_angle_tol`], [`ReconstructParams::group_distance_tol`]).
/// Groups are ordered by their smallest member.
pub fn chart_groups_with(scene: &Scene, params: &ReconstructParams) -> Vec<ChartGroup> {
    let n = scene.surfaces.len();
    let scale = scene
        .bbox()
        .map(|(a, b)| (b - a).length())
        .filter(|l| l.is_finite() && *l > 0.0)
        .unwrap_or(1.0);
    let tol_d = params.group_distance_tol * scale;
    let tol_a = params.group_angle_tol;
    // Polygons and their planes.
    let mut info: Vec<PolyInfo> = Vec::new();
    for (i, s) in scene.surfaces.iter().enumerate() {
        if let Shape::Polygon(p) = &s.shape {
            let f = p.frame();
            let c = p.vertices.iter().copied().sum::<DVec3>() / p.vertices.len() as f64;
            info.push(PolyInfo {
                surface: i,
                material: s.material,
                n: f.z,
                origin: f.origin,
                offset: f.z.dot(c),
                bbox: s.shape.bbox(),
            });
        }
    }
    // Bins of the normal's components and of the plane offset, searched with neighbours.
    let bin_n = tol_a.max(1e-12);
    let bin_o = (tol_d + tol_a * scale).max(1e-12 * scale);
    let key = |p: &PolyInfo| {
        let q = |x: f64, b: f64| (x / b).round() as i64;
        (
            p.material,
            q(p.n.x, bin_n),
            q(p.n.y, bin_n),
            q(p.n.z, bin_n),
            q(p.offset, bin_o),
        )
    };
    let mut bins: HashMap<(u32, i64, i64, i64, i64), Vec<usize>> = HashMap::new();
    for (k, p) in info.iter().enumerate() {
        bins.entry(key(p)).or_default().push(k);
    }
    let mut uf = UnionFind::new(n);
    let mut cands = Vec::new();
    for (ka, a) in info.iter().enumerate() {
        let (m, x, y, z, o) = key(a);
        cands.clear();
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    for dof in -1..=1 {
                        if let Some(v) = bins.get(&(m, x + dx, y + dy, z + dz, o + dof)) {
                            cands.extend(v.iter().copied().filter(|&kb| kb > ka));
                        }
                    }
                }
            }
        }
        cands.sort_unstable();
        cands.dedup();
        for &kb in &cands {
            let b = &info[kb];
            if uf.find(a.surface) == uf.find(b.surface) {
                continue;
            }
            if (a.n - b.n).length() > tol_a * (1.0 + 1e-9) + 1e-15 {
                continue;
            }
            if !boxes_touch(a.bbox, b.bbox, tol_d) {
                continue;
            }
            let (Shape::Polygon(pa), Shape::Polygon(pb)) = (
                &scene.surfaces[a.surface].shape,
                &scene.surfaces[b.surface].shape,
            ) else {
                continue;
            };
            // Every vertex of b within tolerance of a's plane (tilt allowed per metre).
            let coplanar = pb.contours().flatten().all(|v| {
                let d = *v - a.origin;
                a.n.dot(d).abs() <= tol_d + tol_a * d.length()
            });
            if coplanar && polygons_adjacent(pa, pb, a.n, tol_d) {
                uf.union(a.surface, b.surface);
            }
        }
    }
    // Components, ordered by their smallest member.
    let mut members: Vec<Vec<u32>> = Vec::new();
    let mut index: HashMap<usize, usize> = HashMap::new();
    for i in 0..n {
        let r = uf.find(i);
        let g = *index.entry(r).or_insert_with(|| {
            members.push(Vec::new());
            members.len() - 1
        });
        members[g].push(i as u32);
    }
    members
        .into_iter()
        .map(|m| make_group(scene, m, tol_d))
        .collect()
}

/// Builds the chart of one group.
fn make_group(scene: &Scene, surfaces: Vec<u32>, tol: f64) -> ChartGroup {
    let area: f64 = surfaces
        .iter()
        .map(|&s| scene.surfaces[s as usize].shape.area())
        .sum();
    let first = &scene.surfaces[surfaces[0] as usize].shape;
    if surfaces.len() == 1 {
        return ChartGroup {
            frame: first.frame(),
            bounds: first.chart_bounds(),
            area,
            planar: matches!(first, Shape::Polygon(_)),
            surfaces,
        };
    }
    let polys: Vec<&Polygon> = surfaces
        .iter()
        .filter_map(|&s| match &scene.surfaces[s as usize].shape {
            Shape::Polygon(p) => Some(p),
            _ => None,
        })
        .collect();
    // Normal and origin of the largest member.
    let largest = surfaces
        .iter()
        .zip(&polys)
        .max_by(|a, b| {
            let (sa, sb) = (
                scene.surfaces[*a.0 as usize].shape.area(),
                scene.surfaces[*b.0 as usize].shape.area(),
            );
            sa.total_cmp(&sb).then(b.0.cmp(a.0))
        })
        .map(|(_, p)| *p)
        .unwrap_or(polys[0]);
    let base = largest.frame();
    let z = base.z;
    // x along the longest unshared edge, projected into the plane.
    let mut edges: Vec<(usize, DVec3, DVec3)> = Vec::new();
    for (k, p) in polys.iter().enumerate() {
        for c in p.contours() {
            for i in 0..c.len() {
                edges.push((k, c[i], c[(i + 1) % c.len()]));
            }
        }
    }
    let shared = shared_edges(&edges, tol);
    let mut best = base.x;
    let mut best_len = -1.0;
    for (e, s) in edges.iter().zip(&shared) {
        let d = e.2 - e.1;
        let d = d - z * d.dot(z);
        if !*s && d.length_squared() > best_len * (1.0 + 1e-9) {
            best_len = d.length_squared();
            best = d;
        }
    }
    let x = best.normalize_or_zero();
    let x = if x == DVec3::ZERO { base.x } else { x };
    let frame = ChartFrame {
        origin: base.origin,
        x,
        y: z.cross(x),
        z,
    };
    let mut min = DVec2::splat(f64::INFINITY);
    let mut max = DVec2::splat(f64::NEG_INFINITY);
    for p in &polys {
        for v in p.contours().flatten() {
            let l = frame.local(*v).truncate();
            min = min.min(l);
            max = max.max(l);
        }
    }
    ChartGroup {
        surfaces,
        frame,
        bounds: ChartBounds { min, max },
        area,
        planar: true,
    }
}

/// Which of `edges` (polygon index, start, end) are matched, reversed within `tol`, by an
/// edge of another polygon.
fn shared_edges(edges: &[(usize, DVec3, DVec3)], tol: f64) -> Vec<bool> {
    let mid = |e: &(usize, DVec3, DVec3)| 0.5 * (e.1 + e.2);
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
    shared
}

fn boxes_touch(a: (DVec3, DVec3), b: (DVec3, DVec3), tol: f64) -> bool {
    (a.0 - b.1).max_element() <= tol && (b.0 - a.1).max_element() <= tol
}

/// Whether two coplanar polygons share a piece of edge or overlap, in the plane of normal
/// `n`, within `tol` metres.
fn polygons_adjacent(a: &Polygon, b: &Polygon, n: DVec3, tol: f64) -> bool {
    let f = ChartFrame::around(a.vertices[0], n);
    let flat = |p: &Polygon| -> Vec<Vec<DVec2>> {
        p.contours()
            .map(|c| c.iter().map(|v| f.local(*v).truncate()).collect())
            .collect()
    };
    let (ca, cb) = (flat(a), flat(b));
    let edges = |c: &Vec<Vec<DVec2>>| -> Vec<(DVec2, DVec2)> {
        c.iter()
            .flat_map(|r| (0..r.len()).map(move |i| (r[i], r[(i + 1) % r.len()])))
            .collect()
    };
    let (ea, eb) = (edges(&ca), edges(&cb));
    // A shared piece of edge: collinear within tol, overlapping by more than tol.
    for &(p0, p1) in &ea {
        let d = p1 - p0;
        let len = d.length();
        if len <= tol {
            continue;
        }
        let t = d / len;
        let nrm = DVec2::new(-t.y, t.x);
        for &(q0, q1) in &eb {
            if (q0 - p0).dot(nrm).abs() > tol || (q1 - p0).dot(nrm).abs() > tol {
                continue;
            }
            let (s0, s1) = ((q0 - p0).dot(t), (q1 - p0).dot(t));
            let overlap = s0.max(s1).min(len) - s0.min(s1).max(0.0);
            if overlap > tol {
                return true;
            }
        }
    }
    // Area overlap: proper edge crossings, or one polygon's vertex inside the other.
    for &(p0, p1) in &ea {
        for &(q0, q1) in &eb {
            if segments_cross(p0, p1, q0, q1, tol) {
                return true;
            }
        }
    }
    let inside = |c: &Vec<Vec<DVec2>>, p: DVec2| {
        let mut inn = false;
        for r in c {
            for i in 0..r.len() {
                let (a, b) = (r[i], r[(i + 1) % r.len()]);
                if (a.y > p.y) != (b.y > p.y) && p.x < a.x + (p.y - a.y) * (b.x - a.x) / (b.y - a.y)
                {
                    inn = !inn;
                }
            }
        }
        inn
    };
    // Vertices strictly inside (the centroid of each edge's interior avoids shared corners).
    let interior_probe = |c: &Vec<Vec<DVec2>>, other: &Vec<Vec<DVec2>>| {
        c[0].iter()
            .any(|&v| inside(other, v) && edge_distance(other, v) > tol)
    };
    interior_probe(&cb, &ca) || interior_probe(&ca, &cb)
}

/// Distance from `p` to the nearest edge of contours `c`.
fn edge_distance(c: &[Vec<DVec2>], p: DVec2) -> f64 {
    let mut best = f64::INFINITY;
    for r in c {
        for i in 0..r.len() {
            let (a, b) = (r[i], r[(i + 1) % r.len()]);
            let d = b - a;
            let l2 = d.length_squared();
            // Guard: a zero-length edge is its endpoint.
            let t = if l2 > 0.0 {
                ((p - a).dot(d) / l2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            best = best.min((a + d * t - p).length());
        }
    }
    best
}

/// Whether segments p0p1 and q0q1 cross properly (each one's endpoints strictly on both
/// sides of the other's line by more than `tol`).
fn segments_cross(p0: DVec2, p1: DVec2, q0: DVec2, q1: DVec2, tol: f64) -> bool {
    let side = |a: DVec2, b: DVec2, c: DVec2| {
        let d = b - a;
        let l = d.length();
        // Guard: a degenerate segment has no sides.
        if l <= 0.0 { 0.0 } else { d.perp_dot(c - a) / l }
    };
    let (a, b) = (side(p0, p1, q0), side(p0, p1, q1));
    let (c, d) = (side(q0, q1, p0), side(q0, q1, p1));
    ((a > tol && b < -tol) || (a < -tol && b > tol))
        && ((c > tol && d < -tol) || (c < -tol && d > tol))
}

struct UnionFind {
    parent: Vec<usize>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        UnionFind {
            parent: (0..n).collect(),
        }
    }
    fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] != x {
            self.parent[x] = self.parent[self.parent[x]];
            x = self.parent[x];
        }
        x
    }
    fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        // The smaller index becomes the root: deterministic.
        if ra != rb {
            let (lo, hi) = (ra.min(rb), ra.max(rb));
            self.parent[hi] = lo;
        }
    }
}

/// Reconstructs E on one side of a group from its members' hits (`(surface, hits)` with
/// hits in that member's chart), on the group chart (see [`super::reconstruct_irradiance`]
/// for `front`, `power_per_photon` and the guarantees). A single surface (polygon or curved)
/// is reconstructed exactly as [`super::reconstruct_irradiance`] does it. Hits of surfaces that are
/// not members are ignored and reported in the note.
pub fn reconstruct_group(
    scene: &Scene,
    group: &ChartGroup,
    hits_per_member: &[(u32, Vec<Hit>)],
    front: bool,
    power_per_photon: &[DVec3],
    params: &ReconstructParams,
) -> Reconstruction {
    let samples = group_samples(
        scene,
        group,
        hits_per_member,
        front,
        false,
        power_per_photon,
    );
    estimate_group(scene, group, &samples, params, &CancelToken::never())
}

/// One side's samples of a group, in the group chart, made from its members' hits by
/// [`group_samples`]: what [`reconstruct_group_samples`] needs, without the hits (a
/// caller may free the 72-byte decoded hits before the estimate; the samples are 48).
pub(crate) struct GroupSamples {
    samples: Vec<Sample>,
    /// Hits of the side dropped (unknown light, non-finite position or power).
    dropped: usize,
    /// Hits of surfaces that are not members.
    foreign: usize,
}

/// The first half of [`reconstruct_group`]: the side's samples (direct hits without power
/// with `indirect_only`, see [`super::irradiance::side_samples`]).
pub(crate) fn group_samples(
    scene: &Scene,
    group: &ChartGroup,
    hits_per_member: &[(u32, Vec<Hit>)],
    front: bool,
    indirect_only: bool,
    power_per_photon: &[DVec3],
) -> GroupSamples {
    let foreign: usize = hits_per_member
        .iter()
        .filter(|(s, _)| !group.surfaces.contains(s))
        .map(|(_, h)| h.len())
        .sum();
    let mut samples = Vec::new();
    let mut dropped = 0;
    if group.surfaces.len() == 1 {
        // The member's lists in order, in its own chart (as reconstruct_irradiance reads
        // them; a copy of the hits was a second 245 MB at Graz's largest surface).
        let s = group.surfaces[0];
        for (_, hits) in hits_per_member.iter().filter(|(m, _)| *m == s) {
            dropped += side_samples(
                hits,
                front,
                indirect_only,
                power_per_photon,
                |uv| uv,
                &mut samples,
            );
        }
    } else {
        let maps = group.member_maps(scene);
        for (s, hits) in hits_per_member {
            if let Some(m) = maps.iter().find(|m| m.surface == *s) {
                dropped += side_samples(
                    hits,
                    front,
                    indirect_only,
                    power_per_photon,
                    |uv| m.to_group(uv),
                    &mut samples,
                );
            }
        }
    }
    GroupSamples {
        samples,
        dropped,
        foreign,
    }
}

/// The chart domain of a group: its one surface's own, or its polygons in the group chart
/// (the estimate of E and of D both use it; `maps` are the group's member maps).
pub(crate) fn group_domain(scene: &Scene, group: &ChartGroup, maps: &[MemberMap]) -> Domain {
    if group.surfaces.len() == 1 {
        return Domain::of_shape(&scene.surfaces[group.surfaces[0] as usize].shape);
    }
    let mut polys = Vec::new();
    for m in maps {
        if let Shape::Polygon(p) = &scene.surfaces[m.surface as usize].shape {
            polys.push(
                p.contours()
                    .map(|c| c.iter().map(|v| group.frame.local(*v).truncate()).collect())
                    .collect(),
            );
        }
    }
    Domain::of_polygons(polys, group.area, group.bounds)
}

/// The second half of [`reconstruct_group`]: the estimate from the side's samples.
/// `cancel` is checked between the estimate's stages and by every row band of its splat.
///
/// # Errors
/// [`Cancelled`] once `cancel` is cancelled; no partial estimate is returned.
pub(crate) fn reconstruct_group_samples(
    scene: &Scene,
    group: &ChartGroup,
    samples: &GroupSamples,
    params: &ReconstructParams,
    cancel: &CancelToken,
) -> Result<Reconstruction, Cancelled> {
    cancel.check()?;
    let r = estimate_group(scene, group, samples, params, cancel);
    // Sticky: an estimate cut short by the token is never returned.
    cancel.check()?;
    Ok(r)
}

/// The estimate of [`reconstruct_group_samples`], meaningless once `cancel` is cancelled.
fn estimate_group(
    scene: &Scene,
    group: &ChartGroup,
    samples: &GroupSamples,
    params: &ReconstructParams,
    cancel: &CancelToken,
) -> Reconstruction {
    let domain = group_domain(scene, group, &group.member_maps(scene));
    let mut r = reconstruct_domain(&domain, &samples.samples, params, cancel);
    if samples.dropped > 0 {
        r.add_note(format!(
            "{} hits dropped (light index without power, or non-finite values)",
            samples.dropped
        ));
    }
    if samples.foreign > 0 {
        r.add_note(format!(
            "{} hits of surfaces outside the group ignored",
            samples.foreign
        ));
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Material, Surface};

    fn tri(a: DVec3, b: DVec3, c: DVec3, material: u32) -> Surface {
        Surface {
            name: "t".into(),
            material,
            shape: Shape::Polygon(Polygon {
                vertices: vec![a, b, c],
                holes: vec![],
                normals: None,
            }),
        }
    }

    fn scene(surfaces: Vec<Surface>) -> Scene {
        let m = |name: &str| Material {
            name: name.into(),
            rd: DVec3::splat(0.5),
            ..Material::default()
        };
        Scene::new(vec![m("a"), m("b")], surfaces, vec![], vec![]).unwrap()
    }

    #[test]
    fn adjacent_coplanar_same_material_polygons_group_and_others_do_not() {
        let (o, x, y) = (DVec3::ZERO, DVec3::X, DVec3::Y);
        let s = scene(vec![
            // Two triangles of one square (share the diagonal).
            tri(o, x, x + y, 0),
            tri(o, x + y, y, 0),
            // Same plane, same material, touching only at a corner: apart.
            tri(x + y, x + y + x, x + y + y, 0),
            // Same plane, other material, sharing an edge with the first: apart.
            tri(o, y, x * -1.0, 1),
            // Back-facing twin of the first: apart.
            tri(o, x + y, x, 0),
            // Parallel plane 1 mm up: apart.
            tri(
                o + DVec3::Z * 1e-3,
                x + DVec3::Z * 1e-3,
                x + y + DVec3::Z * 1e-3,
                0,
            ),
        ]);
        let g = chart_groups(&s);
        let sets: Vec<Vec<u32>> = g.iter().map(|g| g.surfaces.clone()).collect();
        assert_eq!(sets, vec![vec![0, 1], vec![2], vec![3], vec![4], vec![5]]);
        let sq = &g[0];
        assert!((sq.area - 1.0).abs() < 1e-12);
        // The chart axis runs along a side of the square, not the diagonal.
        assert!(
            sq.frame
                .x
                .dot(DVec3::X)
                .abs()
                .max(sq.frame.x.dot(DVec3::Y).abs())
                > 1.0 - 1e-12
        );
        let ext = sq.bounds.max - sq.bounds.min;
        assert!((ext - DVec2::ONE).length() < 1e-12, "{ext}");
        // Member maps agree with the world.
        for m in sq.member_maps(&s) {
            let shape = &s.surfaces[m.surface as usize].shape;
            let uv = DVec2::new(0.3, 0.1);
            let w = shape.point_at(uv);
            assert!((sq.point_at(&s, m.to_group(uv)) - w).length() < 1e-12);
            assert!((m.to_member(m.to_group(uv)) - uv).length() < 1e-12);
        }
        let centre = sq.frame.local(DVec3::new(0.5, 0.5, 0.0)).truncate();
        assert!(sq.contains(&s, centre));
        assert!(!sq.contains(&s, centre + DVec2::splat(2.0)));
    }

    #[test]
    fn t_junctions_and_overlaps_join() {
        let (o, x, y) = (DVec3::ZERO, DVec3::X, DVec3::Y);
        let s = scene(vec![
            tri(o, x * 2.0, y, 0),
            // Shares half of the long bottom edge from below (T-junction).
            tri(x * 0.5, x * 0.5 - y, x * 1.5, 0),
            // Overlaps the first in area.
            tri(
                DVec3::new(0.1, 0.1, 0.0),
                DVec3::new(0.5, 0.1, 0.0),
                DVec3::new(0.1, 2.0, 0.0),
                0,
            ),
        ]);
        let g = chart_groups(&s);
        assert_eq!(
            g.len(),
            1,
            "{:?}",
            g.iter().map(|g| &g.surfaces).collect::<Vec<_>>()
        );
    }
}
