//! The one way to render a stored solution, for the HTTP service, the command line and the
//! tools alike: a loaded version (its solution, the scene with relit emitters, the BVH),
//! a [`RenderRequest`] (camera, samples, seed, view) and the encoding of the answer. The
//! service keeps loaded versions in memory, so that a request pays for the render, not for
//! reading the solution and building a BVH.

use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

use glam::{DVec2, DVec3};
use rayon::prelude::*;

use crate::cancel::{CancelToken, Cancelled};
pub use crate::pipeline::render::Image;
pub use crate::pipeline::render::image::ExrCompression;
use crate::pipeline::render::{
    GlossyShading, IrradianceField, PinholeCamera, RenderContext, RenderParams,
};
use crate::scene::accel::SceneAccel;
use crate::scene::{Camera, LightKind, Scene};
use crate::service::solution::Solution;
use crate::service::solve::SolveError;

/// A complete solution version ready to render.
pub struct LoadedVersion {
    /// The version (from its manifest).
    pub version: u64,
    /// The solution (irradiance field).
    pub solution: Solution,
    /// The scene with every light's emission scaled by its relighting factor.
    pub scene: Scene,
    /// Ray casting structure of `scene`.
    pub accel: SceneAccel,
    /// Estimated bytes in memory (what the cache of loaded versions counts).
    pub bytes: u64,
    /// How glossy sides are shaded (the stored table by default; formula 5 is its oracle).
    pub glossy: GlossyShading,
}

/// The scene as rendered after relighting: emitters show `scale_i` times their radiance
/// (each scaled area light gets a copy of its material, so lights that shared a material stay
/// independent) and point and spot lights `scale_i` times their intensity. Only renders see
/// this scene; the stored scene, and so the hit store's identity, never change.
pub fn relit_scene(scene: &Scene, scale: &[f64]) -> Scene {
    let mut out = scene.clone();
    for (i, light) in scene.lights.iter().enumerate() {
        let k = scale.get(i).copied().unwrap_or(1.0);
        if k == 1.0 {
            continue;
        }
        match &light.kind {
            LightKind::Area { surface } => {
                let s = *surface as usize;
                let mut m = out.materials[out.surfaces[s].material as usize].clone();
                m.emission *= k;
                m.name = format!("{}#relit-{i}", m.name);
                out.surfaces[s].material = out.materials.len() as u32;
                out.materials.push(m);
            }
            LightKind::Point { .. } | LightKind::Spot { .. } => {
                if let Some(
                    LightKind::Point { intensity, .. } | LightKind::Spot { intensity, .. },
                ) = out.lights.get_mut(i).map(|l| &mut l.kind)
                {
                    *intensity *= k;
                }
            }
        }
    }
    out
}

impl LoadedVersion {
    /// Loads the current complete version in `dir` (function files are checked on load: a
    /// damaged one is an error, never garbage pixels).
    ///
    /// # Errors
    /// [`SolveError`] before the first version or for damaged files.
    pub fn open(dir: &Path) -> Result<LoadedVersion, SolveError> {
        LoadedVersion::open_with(dir, GlossyShading::Table)
    }

    /// [`LoadedVersion::open`] with a choice of glossy shading; formula 5 also loads every
    /// glossy side's D.
    ///
    /// # Errors
    /// As [`LoadedVersion::open`].
    pub fn open_with(dir: &Path, glossy: GlossyShading) -> Result<LoadedVersion, SolveError> {
        let solution = Solution::open_with(dir, glossy == GlossyShading::Formula5)?;
        let scene = relit_scene(&solution.scene, &solution.manifest.light_scale);
        let accel = SceneAccel::new(&scene);
        let bytes = loaded_bytes(&solution, &accel);
        Ok(LoadedVersion {
            version: solution.manifest.version,
            solution,
            scene,
            accel,
            bytes,
            glossy,
        })
    }

    /// Renders `req`; call it on a blocking thread (rayon inside).
    ///
    /// # Errors
    /// A message when the camera is unusable (coincident eye and target, `up` along the
    /// view, a field of view outside (0, 180)).
    pub fn render(&self, req: &RenderRequest) -> Result<Image, String> {
        self.render_cancellable(req, &CancelToken::never())
            .map_err(|e| e.to_string())
    }

    /// [`LoadedVersion::render`] that stops soon after `cancel` is cancelled (a client that
    /// went away, a render past its time limit, a shutdown): every view checks the token at
    /// least once a row of pixels.
    ///
    /// # Errors
    /// [`RenderError::Camera`] for an unusable camera, [`RenderError::Cancelled`].
    pub fn render_cancellable(
        &self,
        req: &RenderRequest,
        cancel: &CancelToken,
    ) -> Result<Image, RenderError> {
        let camera = PinholeCamera::new(&req.camera).map_err(RenderError::Camera)?;
        Ok(render_view(self, &camera, req, cancel)?)
    }
}

/// Estimated memory of a loaded version: its function files as stored (meshes decode to
/// about their stored size), and per triangle of the scene its BVH node, triangle and
/// chart records.
fn loaded_bytes(solution: &Solution, accel: &SceneAccel) -> u64 {
    let sides: u64 = solution
        .manifest
        .groups
        .iter()
        .flat_map(|g| [&g.front, &g.back])
        .flatten()
        .map(|e| e.bytes + e.directional.as_ref().map_or(0, |d| d.bytes))
        .sum();
    sides + 256 * accel.triangle_count() as u64 + 4096
}

/// Why a render gave no image.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The camera is unusable (the message says why).
    #[error("{0}")]
    Camera(String),
    /// Stopped by its token; no partial image is returned.
    #[error(transparent)]
    Cancelled(#[from] Cancelled),
}

/// One image of a loaded version: the camera, samples per pixel, the pixel seed and what
/// the image shows.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderRequest {
    /// The camera (its size is the image's).
    pub camera: Camera,
    /// Samples per pixel of the first pass.
    pub spp: u32,
    /// Pixel seed (the same request always gives the same image).
    pub seed: u64,
    /// What the image shows.
    pub view: View,
}

/// How an image is encoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Encoding {
    /// sRGB PNG with an exposure factor (`None`: the 99th percentile of luminance maps to
    /// white).
    Png {
        /// The exposure factor.
        exposure: Option<f64>,
    },
    /// Linear radiance as OpenEXR.
    Exr {
        /// Its compression.
        compression: ExrCompression,
    },
}

impl Encoding {
    /// The content type of the encoded image.
    pub fn content_type(self) -> &'static str {
        match self {
            Encoding::Png { .. } => "image/png",
            Encoding::Exr { .. } => "image/x-exr",
        }
    }

    /// Encodes `img`.
    ///
    /// # Errors
    /// The encoder's message.
    pub fn encode(self, img: &Image) -> Result<Vec<u8>, String> {
        match self {
            Encoding::Png { exposure } => img
                .to_png(exposure.unwrap_or_else(|| img.auto_exposure()))
                .map_err(|e| e.to_string()),
            Encoding::Exr { compression } => {
                img.to_exr_with(compression).map_err(|e| e.to_string())
            }
        }
    }
}

/// One load of a version, shared by the requests waiting for it.
type LoadCell = tokio::sync::OnceCell<Arc<LoadedVersion>>;

/// Loaded versions by scene id, the newest complete one each, bounded by their estimated
/// bytes (least recently used first out).
pub struct VersionCache {
    state: Mutex<CacheState>,
    capacity: u64,
    /// Loads in flight, one per (scene, version), shared by every request that waits on it.
    loading: Mutex<HashMap<(String, u64), Arc<LoadCell>>>,
    /// Loads started since the cache was made (its misses).
    loads: std::sync::atomic::AtomicU64,
}

#[derive(Default)]
struct CacheState {
    map: HashMap<String, (Arc<LoadedVersion>, u64)>,
    /// Use counter: larger is more recent.
    clock: u64,
    bytes: u64,
}

impl VersionCache {
    /// An empty cache holding at most about `capacity` bytes of loaded versions (one
    /// version larger than that is still kept alone, so its scene can render at all).
    pub fn new(capacity: u64) -> VersionCache {
        VersionCache {
            state: Mutex::new(CacheState::default()),
            capacity,
            loading: Mutex::new(HashMap::new()),
            loads: std::sync::atomic::AtomicU64::new(0),
        }
    }

    /// The cached version of `id` when it is at least `version`, or else the result of one
    /// `load` shared by every concurrent caller asking for that version: after a version is
    /// published, every client's next render needs it at once, and each reading the files
    /// on its own multiplied the wait by the number of clients. A caller whose future is
    /// dropped mid-load hands the load to the next waiter (tokio's `OnceCell`); a failed
    /// load is tried again by the next waiter. `load` is expected to [`VersionCache::put`]
    /// what it loaded.
    ///
    /// # Errors
    /// `load`'s.
    pub async fn get_or_load<E, Fut>(
        &self,
        id: &str,
        version: u64,
        load: impl FnOnce() -> Fut,
    ) -> Result<Arc<LoadedVersion>, E>
    where
        Fut: std::future::Future<Output = Result<Arc<LoadedVersion>, E>>,
    {
        if let Some(l) = self.get(id, version) {
            return Ok(l);
        }
        let key = (id.to_string(), version);
        let cell = self
            .loading
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .entry(key.clone())
            .or_default()
            .clone();
        let loaded = cell
            .get_or_try_init(|| {
                self.loads
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                load()
            })
            .await
            .cloned();
        // The first caller to finish forgets the load; callers still waiting hold the cell.
        let mut loading = self.loading.lock().unwrap_or_else(|p| p.into_inner());
        if loading.get(&key).is_some_and(|c| Arc::ptr_eq(c, &cell)) {
            loading.remove(&key);
        }
        loaded
    }

    /// The cached version of `id` when it is at least `version` (marks it used).
    pub fn get(&self, id: &str, version: u64) -> Option<Arc<LoadedVersion>> {
        let mut st = self.state.lock().unwrap_or_else(|p| p.into_inner());
        st.clock += 1;
        let now = st.clock;
        let (l, used) = st.map.get_mut(id).filter(|(l, _)| l.version >= version)?;
        *used = now;
        Some(l.clone())
    }

    /// Stores `l` unless a newer version is cached already, then drops the least recently
    /// used versions until the cache fits its capacity.
    pub fn put(&self, id: &str, l: Arc<LoadedVersion>) {
        let mut st = self.state.lock().unwrap_or_else(|p| p.into_inner());
        if st
            .map
            .get(id)
            .is_some_and(|(old, _)| old.version > l.version)
        {
            return;
        }
        st.clock += 1;
        let now = st.clock;
        st.bytes += l.bytes;
        if let Some((old, _)) = st.map.insert(id.to_string(), (l, now)) {
            st.bytes -= old.bytes;
        }
        while st.bytes > self.capacity && st.map.len() > 1 {
            let Some(oldest) = st
                .map
                .iter()
                .min_by_key(|(_, (_, used))| *used)
                .map(|(k, _)| k.clone())
            else {
                break;
            };
            if let Some((old, _)) = st.map.remove(&oldest) {
                st.bytes -= old.bytes;
            }
        }
    }

    /// Forgets `id`.
    pub fn remove(&self, id: &str) {
        let mut st = self.state.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((old, _)) = st.map.remove(id) {
            st.bytes -= old.bytes;
        }
    }

    /// Loads started so far (the cache's misses; concurrent requests for one version
    /// count once).
    pub fn loads(&self) -> u64 {
        self.loads.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Versions cached and their estimated bytes.
    pub fn usage(&self) -> (usize, u64) {
        let st = self.state.lock().unwrap_or_else(|p| p.into_inner());
        (st.map.len(), st.bytes)
    }
}

/// What an image shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// The rendered radiance.
    Beauty,
    /// Irradiance E at the first hit, W/m^2 (no reflectance, no emission).
    Irradiance,
    /// Stored hits per square metre of the surface seen (hits/m^2 as a grey level of the
    /// image's maximum).
    Hits,
    /// The rendered radiance with the Garland-Heckbert meshes' edges drawn over it.
    Mesh,
}

/// Renders `view` of `l` through `camera`.
fn render_view(
    l: &LoadedVersion,
    camera: &PinholeCamera,
    req: &RenderRequest,
    cancel: &CancelToken,
) -> Result<Image, Cancelled> {
    let params = RenderParams {
        spp: req.spp,
        seed: req.seed,
        glossy: l.glossy,
        ..RenderParams::default()
    };
    let img = match req.view {
        View::Beauty => RenderContext::new(&l.scene, &l.accel, &l.solution, params)
            .render_cancellable(camera, cancel)?,
        View::Irradiance => first_hit_image(l, camera, cancel, |h| {
            l.solution.irradiance(h.surface, h.front, h.uv, h.point)
        }),
        View::Hits => {
            let density: Vec<f64> = l
                .scene
                .surfaces
                .iter()
                .enumerate()
                .map(|(s, surf)| {
                    let n = l
                        .solution
                        .manifest
                        .surface_hits
                        .get(s)
                        .copied()
                        .unwrap_or(0);
                    n as f64 / surf.shape.area().max(1e-300)
                })
                .collect();
            let max = density.iter().copied().fold(0.0, f64::max).max(1e-300);
            first_hit_image(l, camera, cancel, |h| {
                DVec3::splat(density[h.surface as usize] / max)
            })
        }
        View::Mesh => {
            let mut img = RenderContext::new(&l.scene, &l.accel, &l.solution, params)
                .render_cancellable(camera, cancel)?;
            let edges = first_hit_image(l, camera, cancel, |h| {
                DVec3::splat(f64::from(near_mesh_edge(
                    &l.solution,
                    h.surface,
                    h.front,
                    h.uv,
                )))
            });
            let peak = img
                .pixels
                .iter()
                .map(|p| p[0].max(p[1]).max(p[2]))
                .fold(0.0f32, f32::max)
                .max(1e-6);
            for (p, e) in img.pixels.iter_mut().zip(&edges.pixels) {
                if e[0] > 0.5 {
                    *p = [0.0, peak, 0.0];
                }
            }
            img
        }
    };
    // Sticky: a first-hit view whose rows stopped early is never returned.
    cancel.check()?;
    Ok(img)
}

/// Whether chart point `uv` of a side lies within 0.4% of its mesh's chart diagonal of a
/// mesh edge (brute force over the triangles: a debug view, not a hot path).
fn near_mesh_edge(sol: &Solution, surface: u32, front: bool, uv: DVec2) -> bool {
    let Some((mesh, map)) = sol.mesh_at(surface, front) else {
        return false;
    };
    let p = map.to_group(uv);
    let b = mesh.bounds();
    let width = 0.004 * (b.max - b.min).length();
    for t in mesh.triangles() {
        let [a, b, c] = t.map(|k| mesh.vertex_uv(k as usize));
        let cross = |o: DVec2, u: DVec2, v: DVec2| (u - o).perp_dot(v - o);
        let area2 = cross(a, b, c);
        if area2.abs() <= 1e-300 {
            continue;
        }
        // Signed distances to the three edges (positive inside a counter-clockwise triangle).
        let d = [
            cross(a, b, p) / (b - a).length().max(1e-300),
            cross(b, c, p) / (c - b).length().max(1e-300),
            cross(c, a, p) / (a - c).length().max(1e-300),
        ]
        .map(|x| x * area2.signum());
        if d.iter().all(|&x| x >= -1e-12) {
            return d.iter().any(|&x| x < width);
        }
    }
    false
}

/// One sample at each pixel centre: `f` of the first surface hit, black on a miss.
fn first_hit_image(
    l: &LoadedVersion,
    camera: &PinholeCamera,
    cancel: &CancelToken,
    f: impl Fn(&crate::scene::accel::SurfaceHit) -> DVec3 + Sync,
) -> Image {
    let w = camera.width() as usize;
    let mut img = Image::new(camera.width(), camera.height());
    img.pixels
        .par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            if cancel.is_cancelled() {
                return;
            }
            for (x, px) in row.iter_mut().enumerate() {
                let (o, d) = camera.ray(DVec2::new(x as f64 + 0.5, y as f64 + 0.5));
                let v = l
                    .accel
                    .closest_hit(&l.scene, o, d, 0.0, f64::INFINITY)
                    .map_or(DVec3::ZERO, |h| f(&h));
                let v = if v.is_finite() {
                    v.max(DVec3::ZERO)
                } else {
                    DVec3::ZERO
                };
                *px = v.to_array().map(|c| c as f32);
            }
        });
    img
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Material, Polygon, Rgb, Shape, Surface};

    #[test]
    fn relighting_scales_only_the_named_light_even_when_lights_share_a_material() {
        let lamp = Material {
            name: "lamp".into(),
            emission: Rgb::ONE,
            two_sided: false,
            ..Material::default()
        };
        let sq = |y: f64| Surface {
            name: "sq".into(),
            material: 0,
            shape: Shape::Polygon(Polygon {
                vertices: vec![
                    DVec3::new(0.0, y, 0.0),
                    DVec3::new(1.0, y, 0.0),
                    DVec3::new(1.0, y, 1.0),
                    DVec3::new(0.0, y, 1.0),
                ],
                holes: vec![],
                normals: None,
            }),
        };
        let s = Scene::new(vec![lamp], vec![sq(0.0), sq(1.0)], vec![], vec![]).unwrap();
        let r = relit_scene(&s, &[1.0, 3.0]);
        assert_eq!(r.material_of(0).emission, Rgb::ONE);
        assert_eq!(r.material_of(1).emission, Rgb::splat(3.0));
        assert_eq!(
            s.material_of(1).emission,
            Rgb::ONE,
            "the stored scene is untouched"
        );
    }
}
