//! Counter-based random numbers: every stream is a pure function of a key
//! `(seed, stream, index)`, so results do not depend on thread count or scheduling.
//!
//! The key is turned into a generator state by a bijective 192-bit mix (a two-pass
//! Feistel-like chain of the SplitMix64 finaliser, Steele et al. 2014, "Fast splittable
//! pseudorandom number generators"), so distinct keys always give distinct states. The
//! state then drives xoshiro256++ (Blackman & Vigna 2021, "Scrambled linear pseudorandom
//! number generators"): period 2^256 - 1, so the sequences of two distinct keys start at
//! unrelated points of one huge cycle and do not overlap in practice.
//!
//! Typical keys: `(seed, light, photon)` for particle tracing, `(seed, pixel, pass)` for
//! rendering. A refinement pass that continues with fresh indices continues the same
//! sequence of photons.

use glam::DVec2;

/// A deterministic pseudorandom generator keyed by `(seed, stream, index)`.
///
/// Same key, same sequence, on every platform and in every build. `Clone` copies the
/// position in the sequence. Not cryptographically secure.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rng {
    s: [u64; 4],
}

/// The SplitMix64 finaliser (Stafford's "Mix13"): a bijection of `u64` with full avalanche.
#[inline]
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Domain-separation constants (digits of pi, e and sqrt 2, as in many hash designs).
const K_SEED: u64 = 0x243f_6a88_85a3_08d3;
const K_STREAM: u64 = 0xb7e1_5162_8aed_2a6a;
const K_INDEX: u64 = 0x6a09_e667_f3bc_c908;
const K_FOURTH: u64 = 0x9e37_79b9_7f4a_7c15;

/// The part of [`Rng::new`]'s key schedule that depends on `(seed, stream)` alone, kept
/// by callers that start many generators of one stream (the tracer: one per photon of a
/// light), so that each costs four mixes instead of six.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RngStream {
    a: u64,
    b: u64,
}

impl RngStream {
    /// The first pass of the key schedule over `seed` and `stream`.
    #[inline]
    pub fn new(seed: u64, stream: u64) -> RngStream {
        // First pass: each word is mixed together with the previous one (bijective in the
        // new word).
        let a = mix64(seed ^ K_SEED);
        let b = mix64(stream ^ K_STREAM ^ a);
        RngStream { a, b }
    }

    /// `Rng::new(seed, stream, index)`.
    #[inline]
    pub fn at(&self, index: u64) -> Rng {
        let (a, b) = (self.a, self.b);
        let c = mix64(index ^ K_INDEX ^ b);
        // Second pass: spread the later words back into the earlier ones.
        let a = mix64(a ^ c);
        let b = mix64(b ^ a);
        let d = mix64(a ^ b ^ c ^ K_FOURTH);
        let mut s = [a, b, c, d];
        // xoshiro must not start from the all-zero state (probability 2^-256, but cheap to
        // rule out).
        if s == [0; 4] {
            s[0] = K_FOURTH;
        }
        Rng { s }
    }
}

impl Rng {
    /// Creates the generator for key `(seed, stream, index)`.
    ///
    /// The map from key to the first three state words is a bijection of 192 bits, so two
    /// different keys never share a state. Never fails.
    #[inline]
    pub fn new(seed: u64, stream: u64, index: u64) -> Rng {
        RngStream::new(seed, stream).at(index)
    }

    /// Next 64 uniformly distributed bits (xoshiro256++).
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let out = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        out
    }

    /// Next 32 uniformly distributed bits (the high half of [`Rng::next_u64`]).
    #[inline]
    pub fn next_u32(&mut self) -> u32 {
        (self.next_u64() >> 32) as u32
    }

    /// Next `f32` uniform in `[0, 1)`, on a grid of spacing 2^-24; never returns 1.0.
    #[inline]
    pub fn next_f32(&mut self) -> f32 {
        u32_to_unit_f32(self.next_u32())
    }

    /// Next `f64` uniform in `[0, 1)`, on a grid of spacing 2^-53; never returns 1.0.
    #[inline]
    pub fn next_f64(&mut self) -> f64 {
        u64_to_unit_f64(self.next_u64())
    }

    /// Two consecutive [`Rng::next_f64`] draws as `(x, y)`, each in `[0, 1)`.
    #[inline]
    pub fn next_2d_f64(&mut self) -> DVec2 {
        let x = self.next_f64();
        let y = self.next_f64();
        DVec2::new(x, y)
    }
}

/// Maps 32 random bits to `[0, 1)`: the top 24 bits times 2^-24.
///
/// Exact (24 bits fit the `f32` mantissa), so the largest result is `1 - 2^-24 < 1`.
#[inline]
pub fn u32_to_unit_f32(bits: u32) -> f32 {
    (bits >> 8) as f32 * (1.0 / (1u32 << 24) as f32)
}

/// Maps 64 random bits to `[0, 1)`: the top 53 bits times 2^-53.
///
/// Exact (53 bits fit the `f64` mantissa), so the largest result is `1 - 2^-53 < 1`.
#[inline]
pub fn u64_to_unit_f64(bits: u64) -> f64 {
    (bits >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    // Named, so that it wins over proptest's prelude (which exports rand's `Rng`).
    use super::Rng;
    use crate::geom::chi2::chi2_critical;
    use proptest::prelude::*;

    #[test]
    fn same_key_gives_same_sequence() {
        let mut a = Rng::new(7, 3, 1_000_000);
        let mut b = Rng::new(7, 3, 1_000_000);
        for _ in 0..1000 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
        // The clone continues from the same position.
        let mut c = a.clone();
        assert_eq!(a.next_f64(), c.next_f64());
    }

    #[test]
    fn sequence_is_stable_across_versions() {
        // Golden values: if this fails, stored solutions can no longer be refined
        // consistently. Change only on purpose, together with a format version.
        let mut r = Rng::new(0, 0, 0);
        let got: Vec<u64> = (0..3).map(|_| r.next_u64()).collect();
        assert_eq!(got, GOLDEN_000);
        let mut r = Rng::new(1, 2, 3);
        assert_eq!(r.next_u32(), GOLDEN_123_U32);
    }

    const GOLDEN_000: [u64; 3] = [
        13_314_425_484_325_683_371,
        8_246_038_313_181_525,
        5_570_061_296_312_141_551,
    ];
    const GOLDEN_123_U32: u32 = 1_498_732_343;

    #[test]
    fn different_keys_give_different_sequences() {
        let keys = [
            (0, 0, 0),
            (1, 0, 0),
            (0, 1, 0),
            (0, 0, 1),
            (1, 1, 1),
            (u64::MAX, 0, 0),
        ];
        let firsts: Vec<u64> = keys
            .iter()
            .map(|&(s, t, i)| Rng::new(s, t, i).next_u64())
            .collect();
        for i in 0..firsts.len() {
            for j in 0..i {
                assert_ne!(firsts[i], firsts[j], "keys {:?} and {:?}", keys[i], keys[j]);
            }
        }
    }

    /// Chi-square of `n` draws in 64 equal bins against the uniform distribution.
    fn chi2_uniform(n: usize, mut draw: impl FnMut() -> f64) -> f64 {
        let mut bins = [0u32; 64];
        for _ in 0..n {
            let x = draw();
            assert!((0.0..1.0).contains(&x), "draw {x} outside [0, 1)");
            bins[(x * 64.0) as usize] += 1;
        }
        let e = n as f64 / 64.0;
        bins.iter().map(|&c| (c as f64 - e).powi(2) / e).sum()
    }

    #[test]
    fn f64_and_f32_draws_are_uniform_chi_square_64_bins() {
        // p = 1e-3 upper tail, 63 degrees of freedom; fixed keys, so deterministic.
        let crit = chi2_critical(63, 1e-3);
        let mut r = Rng::new(42, 0, 0);
        let c64 = chi2_uniform(1_000_000, || r.next_f64());
        assert!(c64 < crit, "f64 chi2 {c64} >= {crit}");
        let mut r = Rng::new(42, 1, 0);
        let c32 = chi2_uniform(1_000_000, || r.next_f32() as f64);
        assert!(c32 < crit, "f32 chi2 {c32} >= {crit}");
        // One draw per key over consecutive indices: the key hash itself must be uniform.
        let mut i = 0;
        let ck = chi2_uniform(1_000_000, || {
            i += 1;
            Rng::new(42, 2, i).next_f64()
        });
        assert!(ck < crit, "first-draw-per-index chi2 {ck} >= {crit}");
    }

    /// Mean of x*y over pairs of first draws: 0.25 for independent uniforms, with
    /// standard deviation sqrt(7/144 / n).
    fn assert_pair_mean_ok(name: &str, n: u64, mut pair: impl FnMut(u64) -> (f64, f64)) {
        let mut sum = 0.0;
        for k in 0..n {
            let (x, y) = pair(k);
            sum += x * y;
        }
        let mean = sum / n as f64;
        let sd = (7.0 / 144.0 / n as f64).sqrt();
        assert!(
            (mean - 0.25).abs() < 5.0 * sd,
            "{name}: mean of products {mean}, sd {sd}"
        );
    }

    #[test]
    fn adjacent_keys_are_uncorrelated() {
        let n = 200_000;
        let f = |s, t, i| Rng::new(s, t, i).next_f64();
        assert_pair_mean_ok("index k, k+1", n, |k| (f(5, 9, k), f(5, 9, k + 1)));
        assert_pair_mean_ok("stream k, k+1", n, |k| (f(5, k, 9), f(5, k + 1, 9)));
        assert_pair_mean_ok("seed k, k+1", n, |k| (f(k, 5, 9), f(k + 1, 5, 9)));
        // Index and stream swapped must not coincide either.
        assert_pair_mean_ok("(s, i) vs (i, s)", n, |k| (f(1, k, k + 7), f(1, k + 7, k)));
        // Successive draws of one key.
        let mut r = Rng::new(5, 9, 9);
        assert_pair_mean_ok("successive draws", n, |_| (r.next_f64(), r.next_f64()));
    }

    #[test]
    fn f32_mapping_never_reaches_one() {
        let max = u32_to_unit_f32(u32::MAX);
        assert!(max < 1.0);
        assert_eq!(max, 1.0 - 2f32.powi(-24));
        assert_eq!(u32_to_unit_f32(0), 0.0);
        let max64 = u64_to_unit_f64(u64::MAX);
        assert!(max64 < 1.0);
        assert_eq!(max64, 1.0 - 2f64.powi(-53));
        assert_eq!(u64_to_unit_f64(0), 0.0);
        // The top of every 256-wide bucket below u32::MAX maps strictly below one as well.
        for bits in (u32::MAX - 4096)..=u32::MAX {
            assert!(u32_to_unit_f32(bits) < 1.0);
        }
    }

    #[test]
    fn next_2d_is_two_next_f64() {
        let mut a = Rng::new(3, 4, 5);
        let mut b = a.clone();
        let p = a.next_2d_f64();
        assert_eq!(p, DVec2::new(b.next_f64(), b.next_f64()));
    }

    proptest! {
        #[test]
        fn any_key_is_deterministic_and_in_range(s: u64, t: u64, i: u64) {
            let mut a = Rng::new(s, t, i);
            let mut b = Rng::new(s, t, i);
            for _ in 0..16 {
                let x = a.next_f32();
                prop_assert!((0.0..1.0).contains(&x));
                prop_assert_eq!(x, b.next_f32());
                let y = a.next_f64();
                prop_assert!((0.0..1.0).contains(&y));
                prop_assert_eq!(y, b.next_f64());
            }
        }
    }
}
