//! Meshing: a dense RGB grid becomes an adaptive triangulation with a value per vertex
//! (PAPER-NOTES.md, "Details the paper gives": Garland and Heckbert's greedy insertion,
//! and the function files).
//!
//! - [`simplify`] (greedy.rs): Garland and Heckbert, "Fast Polygonal Approximation of
//!   Terrains and Height Fields", CMU-CS-95-181, 1995. Scan conversion in scan.rs.
//! - [`IrradianceMesh`] (this file): the stored form. Vertices are lattice points of the
//!   grid, kept as exact u16 indices (i, j); values are linear RGB (W/m^2 per channel for
//!   E); triangles are counter-clockwise u32 index triples that tile the chart rectangle.
//! - [`IrradianceMesh::lookup`] (lookup.rs): a uniform grid of cells over the triangles,
//!   built at construction, then barycentric interpolation. `Send + Sync`.
//! - [`IrradianceMesh::to_bytes`] / [`IrradianceMesh::from_bytes`] (function_file.rs):
//!   the function file, every value relative to its channel's maximum in 2 bytes.
//!
//! Parameters are [`MeshParams`]; their defaults and the reasons are documented there.

mod function_file;
mod greedy;

/// The function files' 16-bit value code, shared with the glossy table's file.
pub(crate) use function_file::{UNIT_ONE, decode_unit, encode_unit};
mod lookup;
mod scan;

#[cfg(test)]
mod tests;

use glam::{DVec2, DVec3};
use thiserror::Error;

use crate::pipeline::grid::Grid;
use crate::scene::surface::ChartBounds;

pub use crate::pipeline::params::MeshParams;
pub use function_file::{FORMAT_VERSION, MAGIC};
pub use greedy::{CANCEL_CHECK_INSERTIONS, simplify, simplify_cancellable};
use lookup::TriangleIndex;

/// Largest lattice side a mesh can index (vertices are stored as u16 indices).
pub const MAX_LATTICE: usize = 1 << 16;

/// What meshing achieved, measured after the fact by looking the finished mesh up at every
/// measured grid point (all points, or with `inside_only_error` the inside points and
/// their 8 neighbours). Errors are relative to the grid's largest channel value over the
/// same points (absolute for an all-zero grid, where they are 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeshStats {
    /// Points of the grid (`nu * nv`).
    pub grid_points: usize,
    /// Vertices of the mesh.
    pub vertices: usize,
    /// Triangles of the mesh.
    pub triangles: usize,
    /// Largest error `max_c |mesh_c - grid_c|` over the measured points, relative.
    pub max_error: f64,
    /// Root mean square of the same per-point error, relative.
    pub rms_error: f64,
    /// The relative threshold the run aimed for (`MeshParams::rel_threshold`); above it
    /// `max_error` means the vertex budget stopped the run.
    pub threshold: f64,
}

/// Why a mesh could not be built or decoded.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MeshError {
    /// Fewer bytes than a header and checksum.
    #[error("function file too short: {0} bytes")]
    TooShort(usize),
    /// The first bytes are not [`MAGIC`].
    #[error("not a mesh function file (bad magic)")]
    BadMagic,
    /// A format version this build does not read.
    #[error("unsupported mesh function file version {0}")]
    UnsupportedVersion(u16),
    /// The length does not match the counts in the header.
    #[error("function file length {actual} does not match its header ({expected} bytes)")]
    Length {
        /// Length the header implies.
        expected: u64,
        /// Length found.
        actual: usize,
    },
    /// The stored CRC-32 does not match the content.
    #[error("function file checksum mismatch (stored {stored:08x}, computed {computed:08x})")]
    Checksum {
        /// CRC-32 in the file.
        stored: u32,
        /// CRC-32 of the content.
        computed: u32,
    },
    /// The content decodes but does not describe a valid mesh.
    #[error("invalid mesh: {0}")]
    Invalid(String),
}

/// An adaptive triangulation of one chart rectangle with an RGB value per vertex: the
/// stored, view-independent representation of one grid (E, or one D slice).
///
/// Invariants (checked by [`IrradianceMesh::new`] and so by `from_bytes`): the lattice is
/// 2..=65536 points a side; vertices are lattice points; values are finite and >= 0;
/// triangles are counter-clockwise, non-degenerate, use every directed edge at most once,
/// and their areas sum to the rectangle's, so they tile it.
#[derive(Debug, Clone)]
pub struct IrradianceMesh {
    bounds: ChartBounds,
    nu: u32,
    nv: u32,
    vertices: Vec<[u16; 2]>,
    values: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    index: TriangleIndex,
}

impl PartialEq for IrradianceMesh {
    /// Equal stored content (the lookup index is derived from it).
    fn eq(&self, o: &Self) -> bool {
        self.bounds == o.bounds
            && self.nu == o.nu
            && self.nv == o.nv
            && self.vertices == o.vertices
            && self.values == o.values
            && self.triangles == o.triangles
    }
}

impl IrradianceMesh {
    /// Builds a mesh from its stored parts over the `nu x nv` lattice of `bounds` (vertex
    /// `[i, j]` sits where grid point (i, j) does) and builds its lookup index.
    ///
    /// # Errors
    /// [`MeshError::Invalid`] naming the first broken invariant (see the type's doc).
    pub fn new(
        bounds: ChartBounds,
        nu: u32,
        nv: u32,
        vertices: Vec<[u16; 2]>,
        values: Vec<[f32; 3]>,
        triangles: Vec<[u32; 3]>,
    ) -> Result<IrradianceMesh, MeshError> {
        validate(bounds, nu, nv, &vertices, &values, &triangles).map_err(MeshError::Invalid)?;
        let index = TriangleIndex::new(bounds, nu, nv, &vertices, &values, &triangles);
        Ok(IrradianceMesh {
            bounds,
            nu,
            nv,
            vertices,
            values,
            triangles,
            index,
        })
    }

    /// The chart rectangle covered, metres.
    pub fn bounds(&self) -> ChartBounds {
        self.bounds
    }

    /// Lattice size (nu, nv) of the grid the mesh was made from.
    pub fn lattice(&self) -> (u32, u32) {
        (self.nu, self.nv)
    }

    /// Vertices as lattice indices `[i, j]`.
    pub fn vertices(&self) -> &[[u16; 2]] {
        &self.vertices
    }

    /// Linear RGB value per vertex.
    pub fn values(&self) -> &[[f32; 3]] {
        &self.values
    }

    /// Counter-clockwise vertex index triples.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// Chart coordinates (metres) of vertex `k`.
    ///
    /// # Panics
    /// If `k` is not a vertex index.
    pub fn vertex_uv(&self, k: usize) -> DVec2 {
        let [i, j] = self.vertices[k];
        lattice_to_uv(self.bounds, self.nu, self.nv, i as f64, j as f64)
    }

    /// The mesh value at chart point `uv` (metres): barycentric interpolation in the
    /// triangle that holds it, located through the per-mesh cell index in O(1). Points
    /// outside the rectangle are clamped onto it; NaN coordinates read as the lower bound.
    /// Never NaN, never panics.
    #[inline]
    pub fn lookup(&self, uv: DVec2) -> DVec3 {
        self.index.lookup(uv)
    }

    /// [`IrradianceMesh::lookup`] that tries the triangle `*hint` first and leaves the one
    /// that held `uv` there (for coherent sequences of lookups, such as neighbouring
    /// pixels; start with `u32::MAX`). The same value up to rounding on shared edges.
    #[inline]
    pub fn lookup_near(&self, uv: DVec2, hint: &mut u32) -> DVec3 {
        self.index.lookup_near(uv, hint)
    }

    /// Lattice coordinates of chart point `uv` (metres), not clamped: an affine function
    /// of `uv`, so that the coordinates of points along a flat triangle may be interpolated
    /// from its corners' (the renderer's flat fast path). Read the value there with
    /// [`IrradianceMesh::lookup_lattice_near`].
    #[inline]
    pub fn lattice_of(&self, uv: DVec2) -> DVec2 {
        self.index.lattice_unclamped(uv)
    }

    /// [`IrradianceMesh::lookup_near`] of the point with lattice coordinates `l` (from
    /// [`IrradianceMesh::lattice_of`], or interpolated between such): the same value as
    /// `lookup_near` of the chart point, up to rounding. Clamped onto the rectangle; never
    /// NaN.
    #[inline]
    pub fn lookup_lattice_near(&self, l: DVec2, hint: &mut u32) -> DVec3 {
        self.index.lookup_lattice_near(l, hint)
    }

    /// [`TriangleIndex::clamped_lattice`].
    #[inline]
    pub fn clamped_lattice(&self, l: DVec2) -> DVec2 {
        self.index.clamped_lattice(l)
    }

    /// [`TriangleIndex::holds_lattice`]: whether the lookup of clamped lattice point `l`
    /// with hint `t` reads triangle `t` (whose interpolation is affine in `l`).
    #[inline]
    pub fn holds_lattice(&self, t: u32, l: DVec2) -> bool {
        self.index.holds_lattice(t, l)
    }

    /// Bytes held by the stored form plus the lookup index (an estimate of resident size).
    pub fn memory_bytes(&self) -> usize {
        self.vertices.len() * 4
            + self.values.len() * 12
            + self.triangles.len() * 12
            + self.index.memory_bytes()
    }
}

/// Chart point of fractional lattice coordinates (x, y).
fn lattice_to_uv(b: ChartBounds, nu: u32, nv: u32, x: f64, y: f64) -> DVec2 {
    let s = (b.max - b.min) / DVec2::new((nu - 1) as f64, (nv - 1) as f64);
    b.min + s * DVec2::new(x, y)
}

/// Checks the invariants of [`IrradianceMesh`].
fn validate(
    b: ChartBounds,
    nu: u32,
    nv: u32,
    vertices: &[[u16; 2]],
    values: &[[f32; 3]],
    triangles: &[[u32; 3]],
) -> Result<(), String> {
    if !(b.min.is_finite() && b.max.is_finite() && b.min.x <= b.max.x && b.min.y <= b.max.y) {
        return Err(format!("bad chart bounds {:?}..{:?}", b.min, b.max));
    }
    let lat = 2..=MAX_LATTICE as u64;
    if !lat.contains(&(nu as u64)) || !lat.contains(&(nv as u64)) {
        return Err(format!("lattice {nu} x {nv} (each side must be 2..=65536)"));
    }
    if vertices.len() != values.len() {
        return Err(format!(
            "{} vertices but {} values",
            vertices.len(),
            values.len()
        ));
    }
    if vertices.len() < 4 || triangles.len() < 2 {
        return Err(format!(
            "{} vertices and {} triangles (at least the 4 corners and 2 triangles)",
            vertices.len(),
            triangles.len()
        ));
    }
    if vertices.len() as u64 > nu as u64 * nv as u64 {
        return Err("more vertices than lattice points".into());
    }
    for (k, &[i, j]) in vertices.iter().enumerate() {
        if i as u32 >= nu || j as u32 >= nv {
            return Err(format!(
                "vertex {k} at ({i}, {j}) is off the {nu} x {nv} lattice"
            ));
        }
    }
    for (k, v) in values.iter().enumerate() {
        if !v.iter().all(|c| c.is_finite() && *c >= 0.0) {
            return Err(format!("value {k} is {v:?} (must be finite and >= 0)"));
        }
    }
    // Tiling: CCW, non-degenerate, each directed edge once, areas summing to the rectangle.
    let mut twice_area: u128 = 0;
    let mut edges: Vec<u64> = Vec::with_capacity(triangles.len() * 3);
    for (k, t) in triangles.iter().enumerate() {
        if t.iter().any(|&i| i as usize >= vertices.len()) {
            return Err(format!(
                "triangle {k} {t:?} indexes past {} vertices",
                vertices.len()
            ));
        }
        let p = t.map(|i| {
            let [x, y] = vertices[i as usize];
            (x as i64, y as i64)
        });
        let cross = (p[1].0 - p[0].0) * (p[2].1 - p[0].1) - (p[1].1 - p[0].1) * (p[2].0 - p[0].0);
        if cross <= 0 {
            return Err(format!("triangle {k} {t:?} is degenerate or clockwise"));
        }
        twice_area += cross as u128;
        for e in 0..3 {
            edges.push(((t[e] as u64) << 32) | t[(e + 1) % 3] as u64);
        }
    }
    let want = 2 * (nu as u128 - 1) * (nv as u128 - 1);
    if twice_area != want {
        return Err(format!(
            "triangles cover {twice_area}/2 lattice cells, not {}",
            want / 2
        ));
    }
    edges.sort_unstable();
    if edges.windows(2).any(|w| w[0] == w[1]) {
        return Err("a directed edge is used twice (overlapping triangles)".into());
    }
    Ok(())
}

/// The points where the error counts: all, or inside points dilated by one lattice step
/// (8-neighbourhood), since a surface point between an inside and an outside lattice point
/// interpolates both.
pub(crate) fn error_mask(grid: &Grid, inside_only: bool) -> Vec<bool> {
    let (nu, nv) = (grid.nu, grid.nv);
    if !inside_only {
        return vec![true; nu * nv];
    }
    let mut mask = vec![false; nu * nv];
    for j in 0..nv {
        for i in 0..nu {
            if grid.inside[j * nu + i] {
                for jj in j.saturating_sub(1)..(j + 2).min(nv) {
                    for ii in i.saturating_sub(1)..(i + 2).min(nu) {
                        mask[jj * nu + ii] = true;
                    }
                }
            }
        }
    }
    mask
}

/// Largest channel value over the masked points (0 when none).
pub(crate) fn masked_max(grid: &Grid, mask: &[bool]) -> f64 {
    grid.values
        .iter()
        .zip(mask)
        .filter(|(_, m)| **m)
        .flat_map(|(v, _)| v.iter().copied())
        .fold(0.0f32, f32::max) as f64
}

/// The honest error of `mesh` against `grid`: a lookup at every measured grid point.
pub(crate) fn measure(
    mesh: &IrradianceMesh,
    grid: &Grid,
    inside_only: bool,
    rel: f64,
) -> MeshStats {
    let mask = error_mask(grid, inside_only);
    let zmax = masked_max(grid, &mask);
    let (mut max_err, mut sum_sq, mut n) = (0.0f64, 0.0f64, 0usize);
    for j in 0..grid.nv {
        for i in 0..grid.nu {
            let k = j * grid.nu + i;
            if !mask[k] {
                continue;
            }
            let e = (mesh.lookup(grid.point(i, j)) - grid.at(i, j))
                .abs()
                .max_element();
            max_err = max_err.max(e);
            sum_sq += e * e;
            n += 1;
        }
    }
    // An all-zero grid has nothing to be relative to: report the absolute error (0 there).
    let scale = if zmax > 0.0 { 1.0 / zmax } else { 1.0 };
    MeshStats {
        grid_points: grid.nu * grid.nv,
        vertices: mesh.vertices.len(),
        triangles: mesh.triangles.len(),
        max_error: max_err * scale,
        rms_error: if n > 0 {
            (sum_sq / n as f64).sqrt() * scale
        } else {
            0.0
        },
        threshold: rel,
    }
}
