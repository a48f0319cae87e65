use glam::{DVec2, DVec3};

use super::*;
use crate::pipeline::mesh::IrradianceMesh;
use crate::pipeline::reconstruct::groups::MemberMap;
use crate::pipeline::render::{LookupHint, SideIrradiance};
use crate::scene::surface::{ChartBounds, Polygon, Shape, Surface};
use crate::scene::{Material, Scene};

/// A field with one mesh per side of surface 0 (E linear in u on the front, 3x that on the
/// back) and a constant elsewhere.
struct TestField {
    front: IrradianceMesh,
    back: IrradianceMesh,
    map: MemberMap,
}

impl TestField {
    /// A 3x3 lattice over `b` with the value `k * (1 + u)` at each vertex (u the lattice
    /// column): E is affine in u, 1 to 3 from left to right (times k).
    fn new(b: ChartBounds) -> TestField {
        let mesh = |k: f32| {
            let mut v = Vec::new();
            let mut val = Vec::new();
            for j in 0..3u16 {
                for i in 0..3u16 {
                    v.push([i, j]);
                    val.push([k * (1.0 + i as f32); 3]);
                }
            }
            let mut t = Vec::new();
            for j in 0..2u32 {
                for i in 0..2u32 {
                    let a = j * 3 + i;
                    t.push([a, a + 1, a + 4]);
                    t.push([a, a + 4, a + 3]);
                }
            }
            IrradianceMesh::new(b, 3, 3, v, val, t).unwrap()
        };
        TestField {
            front: mesh(1.0),
            back: mesh(3.0),
            map: MemberMap {
                surface: 0,
                origin: DVec2::ZERO,
                x: DVec2::X,
                y: DVec2::Y,
            },
        }
    }
}

impl IrradianceField for TestField {
    fn irradiance(&self, surface: u32, front: bool, uv: DVec2, _p: DVec3) -> DVec3 {
        let s = self.side_irradiance(surface, front).unwrap();
        s.at(s.lattice_of(uv), &mut LookupHint::default())
    }
    fn side_irradiance(&self, surface: u32, front: bool) -> Option<SideIrradiance<'_>> {
        if surface != 0 {
            return Some(SideIrradiance::Constant(DVec3::splat(2.0)));
        }
        Some(SideIrradiance::Mesh {
            mesh: if front { &self.front } else { &self.back },
            map: self.map,
            scale: DVec3::ONE,
            key: u64::from(!front),
        })
    }
}

fn square_with_hole() -> Shape {
    Shape::Polygon(Polygon {
        vertices: vec![
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(2.0, 0.0, 0.0),
            DVec3::new(2.0, 2.0, 0.0),
            DVec3::new(0.0, 2.0, 0.0),
        ],
        holes: vec![vec![
            DVec3::new(0.5, 0.5, 0.0),
            DVec3::new(0.5, 1.0, 0.0),
            DVec3::new(1.0, 1.0, 0.0),
            DVec3::new(1.0, 0.5, 0.0),
        ]],
        normals: None,
    })
}

fn scene(two_sided: bool) -> Scene {
    let white = Material {
        name: "white".into(),
        rd: DVec3::splat(0.5),
        two_sided,
        ..Material::default()
    };
    let lamp = Material {
        name: "lamp".into(),
        emission: DVec3::new(20.0, 10.0, 5.0),
        two_sided: false,
        ..Material::default()
    };
    let lamp_shape = Shape::Ring {
        center: DVec3::new(1.0, 1.0, 1.0),
        normal: DVec3::NEG_Z,
        r_inner: 0.0,
        r_outer: 0.2,
    };
    Scene::new(
        vec![white, lamp],
        vec![
            Surface {
                name: "floor".into(),
                material: 0,
                shape: square_with_hole(),
            },
            Surface {
                name: "lamp".into(),
                material: 1,
                shape: lamp_shape,
            },
        ],
        vec![],
        vec![],
    )
    .unwrap()
}

/// The sheets of one material key, read back from the GLB through the `gltf` crate, with
/// colours and emissive strength times the file's `colour_scale` (physical units again);
/// `stored_max` is the largest channel as stored.
struct Read {
    stored_max: f32,
    positions: Vec<[f32; 3]>,
    colours: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    material: String,
    emissive: [f32; 3],
    strength: f32,
}

fn read(glb: &[u8]) -> Vec<Read> {
    let g = gltf::Gltf::from_slice(glb).expect("a valid GLB");
    let bin = g.blob.as_deref().expect("a BIN chunk");
    let extras = g.document.as_json().asset.extras.as_ref().unwrap().get();
    let extras: serde_json::Value = serde_json::from_str(extras).unwrap();
    let scale = extras["colour_scale"].as_f64().expect("colour_scale") as f32;
    assert!(scale >= 1.0, "{scale}");
    let mut out = Vec::new();
    for mesh in g.meshes() {
        for p in mesh.primitives() {
            let r = p.reader(|_| Some(bin));
            let positions: Vec<[f32; 3]> = r.read_positions().unwrap().collect();
            let stored: Vec<[f32; 3]> = r.read_colors(0).unwrap().into_rgb_f32().collect();
            let stored_max = stored.iter().flatten().fold(0.0f32, |m, &c| m.max(c));
            let colours = stored.iter().map(|c| c.map(|x| x * scale)).collect();
            let idx: Vec<u32> = r.read_indices().unwrap().into_u32().collect();
            let m = p.material();
            out.push(Read {
                stored_max,
                positions,
                colours,
                triangles: idx.chunks(3).map(|c| [c[0], c[1], c[2]]).collect(),
                material: m.name().unwrap_or("").to_string(),
                emissive: m.emissive_factor(),
                strength: m.emissive_strength().unwrap_or(1.0) * scale,
            });
        }
    }
    out
}

fn normal_of(r: &Read, t: [u32; 3]) -> DVec3 {
    let p = t.map(|k| DVec3::from(r.positions[k as usize].map(f64::from)));
    (p[1] - p[0]).cross(p[2] - p[0]) * 0.5
}

#[test]
fn a_polygon_with_a_hole_keeps_its_area_and_the_stored_function() {
    let s = scene(false);
    let b = s.surfaces[0].shape.chart_bounds();
    let field = TestField::new(b);
    let e = export_glb(&s, &field, &ExportOptions::default()).unwrap();
    let prims = read(&e.glb);
    let floor = prims.iter().find(|p| p.material == "white").unwrap();
    // One-sided: one sheet, all facing +z, covering 4 - 0.25 m^2.
    let mut area = 0.0;
    for t in &floor.triangles {
        let n = normal_of(floor, *t);
        assert!(n.z > 0.0, "a triangle faces the back: {n}");
        area += n.length();
    }
    assert!((area - 3.75).abs() < 1e-5, "area {area}");
    // The colours are rd/pi E of the mesh (affine in the chart's u, which runs along x or
    // against it depending on the frame), exact at every vertex, including the points where
    // the hole's edges cut mesh edges.
    let frame = s.surfaces[0].shape.frame();
    let side = field.side_irradiance(0, true).unwrap();
    for (p, c) in floor.positions.iter().zip(&floor.colours) {
        let uv = frame.local(DVec3::from(p.map(f64::from))).truncate();
        let want =
            0.5 / std::f64::consts::PI * side.at(side.lattice_of(uv), &mut LookupHint::default()).x;
        assert!(
            (c[0] as f64 - want).abs() < 1e-5 * want.max(1.0),
            "{c:?} vs {want}"
        );
    }
    // Vertices where the mesh has them: the 9 lattice points lie on the floor (not in the
    // hole), so each is a vertex (in the plane: the sheet is offset along the normal).
    for j in 0..3 {
        for i in 0..3 {
            let uv = b.min + (b.max - b.min) * DVec2::new(i as f64, j as f64) / 2.0;
            let w = frame.world(uv.extend(0.0));
            assert!(
                floor
                    .positions
                    .iter()
                    .any(|p| (DVec2::new(p[0].into(), p[1].into()) - w.truncate()).length() < 1e-5),
                "lattice point {w} is not a vertex"
            );
        }
    }
    // The emitter: its radiance as emissive times strength, a disc's area from its grid.
    let lamp = prims.iter().find(|p| p.material == "lamp").unwrap();
    assert_eq!(lamp.strength, 20.0);
    assert_eq!(lamp.emissive, [1.0, 0.5, 0.25]);
    let area: f64 = lamp
        .triangles
        .iter()
        .map(|t| normal_of(lamp, *t).length())
        .sum();
    let disc = std::f64::consts::PI * 0.04;
    assert!((area - disc).abs() < 0.01 * disc, "{area} vs {disc}");
    for t in &lamp.triangles {
        assert!(normal_of(lamp, *t).z < 0.0, "the lamp faces down");
    }
}

#[test]
fn a_two_sided_surface_becomes_two_offset_sheets_with_their_own_light() {
    let s = scene(true);
    let field = TestField::new(s.surfaces[0].shape.chart_bounds());
    let e = export_glb(&s, &field, &ExportOptions::default()).unwrap();
    let prims = read(&e.glb);
    let floor = prims.iter().find(|p| p.material == "white").unwrap();
    // The back's 9 / pi * 0.5 is above 1: stored divided by the file's scale, in 0..1,
    // with the largest channel at 1.
    assert_eq!(floor.stored_max, 1.0);
    let (mut up, mut down) = (0.0, 0.0);
    for t in &floor.triangles {
        let n = normal_of(floor, *t);
        let c = t.map(|k| floor.colours[k as usize][0]);
        let z = t.map(|k| floor.positions[k as usize][2]);
        if n.z > 0.0 {
            up += n.length();
            assert!(
                z.iter().all(|&z| z > 0.0),
                "the front sheet lies above the plane"
            );
            assert!(c.iter().all(|&c| c < 3.1 / std::f32::consts::PI * 0.5));
        } else {
            down += n.length();
            assert!(
                z.iter().all(|&z| z < 0.0),
                "the back sheet lies below the plane"
            );
            assert!(c.iter().all(|&c| c > 2.9 / std::f32::consts::PI * 0.5));
        }
    }
    assert!(
        (up - 3.75).abs() < 1e-5 && (down - 3.75).abs() < 1e-5,
        "{up} {down}"
    );
}

#[test]
fn exposure_scales_colours_and_emission_and_bad_exposure_is_refused() {
    let s = scene(false);
    let field = TestField::new(s.surfaces[0].shape.chart_bounds());
    let one = read(
        &export_glb(&s, &field, &ExportOptions::default())
            .unwrap()
            .glb,
    );
    let opts = ExportOptions {
        exposure: 0.25,
        ..ExportOptions::default()
    };
    let quarter = read(&export_glb(&s, &field, &opts).unwrap().glb);
    for (a, b) in one.iter().zip(&quarter) {
        for (ca, cb) in a.colours.iter().zip(&b.colours) {
            assert!((ca[0] * 0.25 - cb[0]).abs() <= 1e-6 * ca[0].max(1.0));
        }
    }
    let lamp = quarter.iter().find(|p| p.material == "lamp").unwrap();
    assert_eq!(lamp.strength, 5.0);
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let opts = ExportOptions {
            exposure: bad,
            ..ExportOptions::default()
        };
        assert!(matches!(
            export_glb(&s, &field, &opts),
            Err(ExportError::Exposure(_))
        ));
    }
}
