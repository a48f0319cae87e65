//! Property test: the MGF reader never panics. Real scenes (or, without the scene folder,
//! built-in samples) are mutated at random — byte flips, line deletions, duplications and
//! swaps, token swaps, truncation, inserted numbers, NaN, huge values and keywords — and
//! random token soups are generated from the MGF vocabulary; every read must return `Ok` or
//! `Err`.

mod common;

use std::sync::LazyLock;

use photonstore::scene::mgf::{MemorySource, MgfOptions, read_source};
use proptest::prelude::*;

/// A seed scene: main file name and every file of its source.
struct Seed {
    main: String,
    files: Vec<(String, Vec<u8>)>,
}

const BUILT_IN: &str = "c red =\n cxy .6 .3\nm lamp =\n c red\n ed 100\n sides 1\n\
    m wall =\n rd .5\n rs .2 .05\nv a =\n p 0 0 0\n n 0 0 1\nv b =\n p 1 0 0\nv c =\n p 0 1 0\n\
    v d =\n p 1 1 0\no box\nxf -a 3 -t 0 0 1\nf a b d c\nprism a b d c .5\nsph a .2\n\
    cyl a .1 d\ncone a .3 d 0\nring a 0 .5\ntorus a .1 .3\nfh a b d c - a c d\nxf\no\n\
    i inc.mgf -rx 90 -a 2 -t 1 0 0\n";

const INCLUDED: &str = "o inc\nm lamp\nv e =\n p 0 0 2\n n 0 1 0\nf a b e\nring e .1 .2\no\n";

static SEEDS: LazyLock<Vec<Seed>> = LazyLock::new(|| {
    let mut seeds = vec![Seed {
        main: "main.mgf".into(),
        files: vec![
            ("main.mgf".into(), BUILT_IN.as_bytes().to_vec()),
            ("inc.mgf".into(), INCLUDED.as_bytes().to_vec()),
        ],
    }];
    let root = common::shared_root().join("scenes");
    if !root.is_dir() {
        common::skip(&format!(
            "{}: mutating the built-in samples only",
            root.display()
        ));
    }
    let small = [
        "mgflib-examp1/examp1.mgf",
        "radiance-blinds20c/blinds20c.mgf",
        "radiance-testspecmat/testspecmat.mgf",
        "rpk-corridor/corridor.mgf",
        "rpk-floor-gloss/floor_gloss.mgf",
        "rpk-cube/cube.mgf",
        "cornell-box/cornell.mgf",
        "rpk-hospital/hospital/lampi2.mgf",
        "rpk-hospital/hospital/mug.mgf",
    ];
    for rel in small {
        let Ok(bytes) = std::fs::read(root.join(rel)) else {
            continue;
        };
        let name = rel.rsplit('/').next().unwrap_or(rel).to_string();
        let mut files = vec![(name.clone(), bytes)];
        // lampi2.mgf includes ../Materials/dupont.mgf.
        if rel.starts_with("rpk-hospital/")
            && let Ok(d) = std::fs::read(root.join("rpk-hospital/Materials/dupont.mgf"))
        {
            files[0].0 = format!("hospital/{name}");
            files.push(("Materials/dupont.mgf".into(), d));
        }
        seeds.push(Seed {
            main: files[0].0.clone(),
            files,
        });
    }
    seeds
});

/// Tokens worth inserting: numbers at the edges of what is legal, and syntax.
const INSERTS: [&str; 24] = [
    "nan",
    "inf",
    "-inf",
    "1e999",
    "1e300",
    "-1e300",
    "0",
    "-0",
    "-1",
    "1e-320",
    "2",
    "0.5",
    "=",
    "-",
    "xf",
    "xf -a 7 -t 0 1 0",
    "o",
    "o x",
    "m",
    "c",
    "\\\n",
    "\n",
    "\r",
    "i inc.mgf",
];

#[derive(Debug, Clone)]
enum Mutation {
    FlipByte(usize, u8),
    DeleteLine(usize),
    DuplicateLine(usize),
    SwapLines(usize, usize),
    SwapTokens(usize, usize),
    Truncate(usize),
    Insert(usize, usize),
    InsertNumber(usize, f64),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 1u8..=255).prop_map(|(p, x)| Mutation::FlipByte(p, x)),
        any::<usize>().prop_map(Mutation::DeleteLine),
        any::<usize>().prop_map(Mutation::DuplicateLine),
        (any::<usize>(), any::<usize>()).prop_map(|(a, b)| Mutation::SwapLines(a, b)),
        (any::<usize>(), any::<usize>()).prop_map(|(a, b)| Mutation::SwapTokens(a, b)),
        any::<usize>().prop_map(Mutation::Truncate),
        (any::<usize>(), 0..INSERTS.len()).prop_map(|(p, k)| Mutation::Insert(p, k)),
        (any::<usize>(), any::<f64>()).prop_map(|(p, v)| Mutation::InsertNumber(p, v)),
    ]
}

/// Byte ranges of the white-space separated tokens of `b`.
fn tokens(b: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        while i < b.len() && b[i].is_ascii_whitespace() {
            i += 1;
        }
        let s = i;
        while i < b.len() && !b[i].is_ascii_whitespace() {
            i += 1;
        }
        if i > s {
            out.push((s, i));
        }
    }
    out
}

fn apply(mut b: Vec<u8>, m: &Mutation) -> Vec<u8> {
    let lines =
        |b: &[u8]| -> Vec<Vec<u8>> { b.split(|&c| c == b'\n').map(<[u8]>::to_vec).collect() };
    let join = |l: Vec<Vec<u8>>| l.join(&b'\n');
    match *m {
        Mutation::FlipByte(p, x) if !b.is_empty() => {
            let n = b.len();
            b[p % n] ^= x;
            b
        }
        Mutation::DeleteLine(k) => {
            let mut l = lines(&b);
            let n = l.len();
            l.remove(k % n);
            join(l)
        }
        Mutation::DuplicateLine(k) => {
            let mut l = lines(&b);
            let n = l.len();
            let line = l[k % n].clone();
            l.insert(k % n, line);
            join(l)
        }
        Mutation::SwapLines(x, y) => {
            let mut l = lines(&b);
            let n = l.len();
            l.swap(x % n, y % n);
            join(l)
        }
        Mutation::SwapTokens(x, y) => {
            let t = tokens(&b);
            if t.len() < 2 {
                return b;
            }
            let (mut i, mut j) = (x % t.len(), y % t.len());
            if i == j {
                return b;
            }
            if i > j {
                std::mem::swap(&mut i, &mut j);
            }
            let (a, c) = (t[i], t[j]);
            let mut out = b[..a.0].to_vec();
            out.extend_from_slice(&b[c.0..c.1]);
            out.extend_from_slice(&b[a.1..c.0]);
            out.extend_from_slice(&b[a.0..a.1]);
            out.extend_from_slice(&b[c.1..]);
            out
        }
        Mutation::Truncate(p) => {
            let n = b.len().max(1);
            b.truncate(p % n);
            b
        }
        Mutation::Insert(p, k) => {
            let at = p % (b.len() + 1);
            let ins = format!(" {} ", INSERTS[k]);
            b.splice(at..at, ins.bytes());
            b
        }
        Mutation::InsertNumber(p, v) => {
            let at = p % (b.len() + 1);
            let ins = format!(" {v} ");
            b.splice(at..at, ins.bytes());
            b
        }
        _ => b,
    }
}

fn opts() -> MgfOptions {
    MgfOptions {
        max_surfaces: 20_000,
        max_include_depth: 8,
        ..MgfOptions::default()
    }
}

/// Reads a mutated seed; the result may be an error, never a panic.
fn read_mutated(seed: usize, muts: &[Mutation], target_include: bool) {
    let seed = &SEEDS[seed % SEEDS.len()];
    let mut src = MemorySource::new();
    for (k, (p, c)) in seed.files.iter().enumerate() {
        let mutate = if target_include && seed.files.len() > 1 {
            k == 1
        } else {
            k == 0
        };
        let mut bytes = c.clone();
        if mutate {
            for m in muts {
                bytes = apply(bytes, m);
            }
        }
        src = src.with(p, bytes);
    }
    let _ = read_source(&seed.main, &src, &opts());
}

/// Lines drawn from the MGF vocabulary with arguments of every kind.
fn soup_line() -> impl Strategy<Value = String> {
    let kw = prop::sample::select(vec![
        "#", "o", "xf", "i", "ies", "c", "cxy", "cspec", "cct", "cmix", "m", "sides", "rd", "td",
        "ed", "rs", "ts", "ir", "v", "p", "n", "f", "fh", "sph", "cyl", "cone", "ring", "torus",
        "prism", "bogus",
    ]);
    let arg = prop_oneof![
        prop::sample::select(vec![
            "a", "b", "c", "d", "=", "-", "-t", "-rx", "-s", "-mx", "-a", "-i", "x.mgf",
            "../x.mgf", "/abs.mgf", "nan", "1e999",
        ])
        .prop_map(String::from),
        (-3i32..4).prop_map(|i| i.to_string()),
        any::<f64>().prop_map(|v| v.to_string()),
        (0.0f64..1.0).prop_map(|v| format!("{v:.3}")),
    ];
    (kw, prop::collection::vec(arg, 0..8)).prop_map(|(k, a)| format!("{k} {}", a.join(" ")))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 30_000, ..ProptestConfig::default() })]

    #[test]
    fn mutated_scenes_never_panic(
        seed in 0usize..64,
        muts in prop::collection::vec(mutation(), 1..8),
        target_include in any::<bool>(),
    ) {
        read_mutated(seed, &muts, target_include);
    }

    #[test]
    fn token_soup_never_panics(
        lines in prop::collection::vec(soup_line(), 0..40),
        prefix in any::<bool>(),
    ) {
        // Optionally start from defined vertices so that geometry lines get further.
        let head = if prefix {
            "v a =\n p 0 0 0\n n 0 0 1\nv b =\n p 1 0 0\nv c =\n p 0 1 0\nv d =\n p 1 1 1\n"
        } else {
            ""
        };
        let text = format!("{head}{}\n", lines.join("\n"));
        let src = MemorySource::new()
            .with("main.mgf", text.into_bytes())
            .with("x.mgf", b"o y\nf a b c\no\n".to_vec());
        let _ = read_source("main.mgf", &src, &opts());
    }

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..2000)) {
        let src = MemorySource::new().with("main.mgf", bytes);
        let _ = read_source("main.mgf", &src, &opts());
    }
}
