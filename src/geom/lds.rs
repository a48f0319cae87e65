//! Low-discrepancy points: the Halton sequence with a random shift (Cranley-Patterson
//! rotation), indexed by the photon number, so that photon k of a light is the same point
//! whenever it is traced and refinement continues the sequence.

/// The first primes, one per dimension.
const PRIMES: [u64; 8] = [2, 3, 5, 7, 11, 13, 17, 19];

/// Most dimensions [`halton`] supports.
pub const MAX_DIMENSIONS: usize = PRIMES.len();

/// Radical inverse of `index` in `base` (van der Corput), in [0, 1).
///
/// The first [`MAX_DIMENSIONS`] primes go through digit tables: `index` is split into
/// chunks of `m` base-`b` digits (`b^m <= 1024`), each chunk's radical inverse read from a
/// table and scaled by `b^-(m k)`. The digit loop's integer divisions were 7% of photon
/// tracing. The result equals the digit loop's to within a few ULPs (the sum is formed in
/// another order); it is a pure function of `(base, index)` as before.
pub fn radical_inverse(base: u64, index: u64) -> f64 {
    match PRIMES.iter().position(|&p| p == base) {
        Some(d) => tables()[d].radical_inverse(index),
        None => radical_inverse_dyn(base, index),
    }
}

/// Per prime: the radical inverses of every chunk of `digits` digits.
struct DigitTable {
    /// `base^digits`.
    size: u64,
    /// `base^-digits`.
    inv_size: f64,
    /// `values[r]` = radical inverse of the `digits`-digit number r.
    values: Vec<f64>,
}

impl DigitTable {
    fn new(base: u64) -> DigitTable {
        let mut size = base;
        while size * base <= 1024 {
            size *= base;
        }
        DigitTable {
            size,
            inv_size: 1.0 / size as f64,
            values: (0..size).map(|r| radical_inverse_dyn(base, r)).collect(),
        }
    }

    #[inline]
    fn radical_inverse(&self, index: u64) -> f64 {
        // Guard: rounding can give exactly 1 for huge indices; keep the half-open interval.
        self.unclamped(index, self.size).min(ONE_BELOW)
    }

    /// The radical inverse before the clamp below 1, evaluated from the highest digit group
    /// down: `r(k) = values[k % size] + r(k / size) / size`, `r(0) = 0`. That order lets
    /// [`HaltonRun`] keep `r(k / size)` of consecutive indices and add one group per point,
    /// with the same bits as this full evaluation. `size` is `self.size` (a constant where
    /// the caller knows it, which turns the divisions into multiplications).
    #[inline]
    fn unclamped(&self, index: u64, size: u64) -> f64 {
        // Digit groups, lowest first (at most 64 for size >= 2).
        let mut groups = [0u16; 64];
        let mut n = 0;
        let mut k = index;
        while k > 0 {
            groups[n] = (k % size) as u16;
            k /= size;
            n += 1;
        }
        let mut r = 0.0;
        for &g in groups[..n].iter().rev() {
            r = self.values[g as usize] + r * self.inv_size;
        }
        r
    }

    /// [`DigitTable::radical_inverse`] with the chunk size `SIZE` (= `self.size`) known to
    /// the compiler, which turns its divisions into multiplications: the same integer
    /// arithmetic, so the same result.
    #[inline]
    fn radical_inverse_by<const SIZE: u64>(&self, index: u64) -> f64 {
        debug_assert_eq!(self.size, SIZE);
        self.unclamped(index, SIZE).min(ONE_BELOW)
    }
}

/// The largest f64 below 1, which a radical inverse is clamped to.
const ONE_BELOW: f64 = 1.0 - f64::EPSILON / 2.0;

/// Digit-group size of dimension `d`'s table (the largest power of its base up to 1024).
const GROUP_SIZES: [u64; MAX_DIMENSIONS] = [1024, 729, 625, 343, 121, 169, 289, 361];

/// [`radical_inverse`] of dimension `d` (base `PRIMES[d]`) through its digit table, the
/// chunk size a constant per dimension (`base^digits <= 1024`, as [`DigitTable::new`]
/// picks it).
#[inline]
fn radical_inverse_of_dimension(d: usize, index: u64) -> f64 {
    let t = &tables()[d];
    match d {
        0 => t.radical_inverse_by::<1024>(index),
        1 => t.radical_inverse_by::<729>(index),
        2 => t.radical_inverse_by::<625>(index),
        3 => t.radical_inverse_by::<343>(index),
        4 => t.radical_inverse_by::<121>(index),
        5 => t.radical_inverse_by::<169>(index),
        6 => t.radical_inverse_by::<289>(index),
        7 => t.radical_inverse_by::<361>(index),
        _ => t.radical_inverse(index),
    }
}

fn tables() -> &'static [DigitTable; MAX_DIMENSIONS] {
    static TABLES: std::sync::OnceLock<[DigitTable; MAX_DIMENSIONS]> = std::sync::OnceLock::new();
    TABLES.get_or_init(|| PRIMES.map(DigitTable::new))
}

/// [`radical_inverse`] for any base >= 2 (guard: base 0 or 1 would never terminate or
/// divide by zero; they give 0).
fn radical_inverse_dyn(base: u64, mut index: u64) -> f64 {
    if base < 2 {
        return 0.0;
    }
    let inv = 1.0 / base as f64;
    let mut f = inv;
    let mut r = 0.0;
    while index > 0 {
        r += (index % base) as f64 * f;
        index /= base;
        f *= inv;
    }
    r.min(1.0 - f64::EPSILON / 2.0)
}

/// Points of one shifted Halton sequence at increasing indices: [`halton`]'s values bit for
/// bit, cheaper where consecutive indices share their high digits. Per dimension it keeps
/// `r(k / size)` of the last index (see `DigitTable::unclamped`), so that a point whose
/// high digit groups did not change costs one table lookup and one multiply-add per
/// dimension instead of a division and a lookup per digit group (the full evaluation was
/// 7% of a photon trace's instructions).
#[derive(Debug, Clone)]
pub struct HaltonRun<const N: usize> {
    shift: [f64; N],
    /// Per dimension: `k / size` of the cached high part (`u64::MAX`: none yet; no index
    /// divided by a size >= 2 reaches it).
    high_index: [u64; N],
    /// Per dimension: `r(high_index)`.
    high: [f64; N],
}

impl<const N: usize> HaltonRun<N> {
    /// A run of the sequence with Cranley-Patterson shift `shift` (as [`halton`] takes it).
    pub fn new(shift: [f64; N]) -> HaltonRun<N> {
        HaltonRun {
            shift,
            high_index: [u64::MAX; N],
            high: [0.0; N],
        }
    }

    /// `halton(index, shift)`.
    #[inline(always)]
    pub fn point(&mut self, index: u64) -> [f64; N] {
        let tables = tables();
        let mut out = [0.0; N];
        for (d, o) in out.iter_mut().enumerate() {
            let dim = d % MAX_DIMENSIONS;
            let t = &tables[dim];
            let size = GROUP_SIZES[dim];
            let (hi, lo) = (index / size, index % size);
            if hi != self.high_index[d] {
                self.high_index[d] = hi;
                self.high[d] = t.unclamped(hi, size);
            }
            let r = (t.values[lo as usize] + self.high[d] * t.inv_size).min(ONE_BELOW);
            let x = r + self.shift[d];
            *o = if x >= 1.0 { x - 1.0 } else { x };
        }
        out
    }
}

/// Dimensions `0..N` of Halton point `index`, each shifted by `shift[d]` modulo 1 (the
/// Cranley-Patterson rotation that decorrelates lights and seeds). `N <= MAX_DIMENSIONS`.
pub fn halton<const N: usize>(index: u64, shift: &[f64; N]) -> [f64; N] {
    let mut out = [0.0; N];
    for (d, o) in out.iter_mut().enumerate() {
        let x = radical_inverse_of_dimension(d % MAX_DIMENSIONS, index) + shift[d];
        *o = if x >= 1.0 { x - 1.0 } else { x };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn van_der_corput_values_and_range() {
        assert_eq!(radical_inverse(2, 0), 0.0);
        assert_eq!(radical_inverse(2, 1), 0.5);
        assert_eq!(radical_inverse(2, 2), 0.25);
        assert_eq!(radical_inverse(2, 3), 0.75);
        assert!((radical_inverse(3, 1) - 1.0 / 3.0).abs() < 1e-15);
        assert!(radical_inverse(2, u64::MAX) < 1.0);
        // The table paths agree with the digit loop to a few ULPs.
        for &b in &PRIMES {
            for k in [0u64, 1, 7, 1023, 1024, 12345, 1 << 40, u64::MAX] {
                let (t, d) = (radical_inverse(b, k), radical_inverse_dyn(b, k));
                assert!(
                    (t - d).abs() <= 4.0 * f64::EPSILON,
                    "base {b}, {k}: {t} vs {d}"
                );
                assert!((0.0..1.0).contains(&t));
            }
        }
        // The constant-size path of every dimension is the runtime-size path, to the bit.
        for (d, t) in tables().iter().enumerate() {
            for k in [0u64, 1, 7, 1023, 1024, 12345, 999_999, 1 << 40, u64::MAX] {
                assert_eq!(
                    radical_inverse_of_dimension(d, k).to_bits(),
                    t.radical_inverse(k).to_bits(),
                    "dimension {d}, {k}"
                );
            }
        }
        assert_eq!(radical_inverse(4, 1), 0.25);
        assert_eq!(radical_inverse(1, 5), 0.0);
    }

    /// A run gives `halton`'s bits for increasing, repeated, decreasing and far-apart
    /// indices, and the group sizes are the tables'.
    #[test]
    fn a_run_gives_the_points_bit_for_bit() {
        for (d, t) in tables().iter().enumerate() {
            assert_eq!(GROUP_SIZES[d], t.size);
        }
        let shift = [0.1, 0.9, 0.5, 0.0, 0.77, 0.3, 0.2, 0.6, 0.45];
        let mut run = HaltonRun::new(shift);
        let indices = (0..3000u64)
            .chain([
                3000,
                3000,
                2999,
                0,
                1 << 40,
                (1 << 40) + 1,
                u64::MAX - 1,
                u64::MAX,
                7,
            ])
            .chain(1_000_000..1_002_000);
        for k in indices {
            let (a, b) = (run.point(k), halton(k, &shift));
            assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits), "index {k}");
        }
    }

    #[test]
    fn halton_points_fill_every_stratum_evenly() {
        // The first 2^4 * 3^3 points of (base 2, base 3) put exactly 27 points in each of the
        // 16 strata along x and 16 in each of the 27 along y.
        let n = 16 * 27;
        let mut x = vec![0; 16];
        let mut y = vec![0; 27];
        for k in 0..n {
            let p = halton(k, &[0.0, 0.0]);
            // Points fall exactly on stratum boundaries (1/3 = 9/27); the radical inverse in
            // base 3 is not exact in binary, so bin with a tolerance far below a stratum.
            x[(p[0] * 16.0 + 1e-9) as usize] += 1;
            y[(p[1] * 27.0 + 1e-9) as usize] += 1;
        }
        assert!(x.iter().all(|&c| c == 27), "{x:?}");
        assert!(y.iter().all(|&c| c == 16), "{y:?}");
        let s = halton(5, &[0.9, 0.9]);
        assert!(s.iter().all(|v| (0.0..1.0).contains(v)));
    }
}
