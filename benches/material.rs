//! Benchmarks of the material module: Ward sampling and evaluation, and one photon event of
//! typical MGF materials.
//!
//! Needs in Cargo.toml:
//! ```toml
//! [[bench]]
//! name = "material"
//! harness = false
//! ```
//! Run with `cargo bench --bench material`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use glam::{DVec2, DVec3};
use photonstore::material::{Bsdf, Ward};
use photonstore::scene::Material;

/// A fixed cycle of 1024 pseudo-random points of the unit square (SplitMix64), so every
/// benchmark sees the same inputs.
fn points() -> Vec<DVec2> {
    let mut s = 0x1234_5678_u64;
    let mut next = || {
        s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = s;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..1024).map(|_| DVec2::new(next(), next())).collect()
}

fn ward(c: &mut Criterion) {
    let us = points();
    let ward = Ward::isotropic(0.1).unwrap();
    let wo = DVec3::new(0.5, 0.1, 0.86).normalize();
    let mut i = 0;
    c.bench_function("ward_sample", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            black_box(ward.sample(black_box(wo), us[i]))
        })
    });
    let wi = DVec3::new(-0.4, -0.2, 0.89).normalize();
    c.bench_function("ward_eval_pdf", |b| {
        b.iter(|| {
            let (wi, wo) = (black_box(wi), black_box(wo));
            black_box(ward.eval(wi, wo) + ward.pdf(wi, wo))
        })
    });
}

fn photon_events(c: &mut Criterion) {
    let us = points();
    let g = DVec3::splat;
    let plastic = Material {
        name: "plastic".into(),
        rd: DVec3::new(0.6, 0.4, 0.2),
        rs: g(0.05),
        alpha_r: 0.1,
        ..Material::default()
    };
    let glass = Material {
        name: "glass".into(),
        rs: g(0.05),
        ts: g(0.9),
        ior: 1.5,
        two_sided: false,
        ..Material::default()
    };
    let wall = Material {
        name: "wall".into(),
        rd: g(0.7),
        ..Material::default()
    };
    let wo = DVec3::new(0.3, -0.2, 0.93).normalize();
    for (name, m) in [
        ("photon_diffuse", wall),
        ("photon_plastic", plastic),
        ("photon_glass", glass),
    ] {
        let bsdf = Bsdf::new(&m);
        let mut i = 0;
        c.bench_function(name, |b| {
            b.iter(|| {
                i = (i + 1) & 1023;
                let u = us[i];
                black_box(bsdf.sample_photon(black_box(wo), true, u.x, DVec2::new(u.y, u.x)))
            })
        });
    }
}

criterion_group!(benches, ward, photon_events);
criterion_main!(benches);
