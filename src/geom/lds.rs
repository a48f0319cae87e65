//! Low-discrepancy points: the Halton sequence with a random shift (Cranley-Patterson
//! rotation), indexed by the photon number, so that photon k of a light is the same point
//! whenever it is traced and refinement continues the sequence.

/// The first primes, one per dimension.
const PRIMES: [u64; 8] = [2, 3, 5, 7, 11, 13, 17, 19];

/// Most dimensions [`halton`] supports.
pub const MAX_DIMENSIONS: usize = PRIMES.len();

/// Radical inverse of `index` in `base` (van der Corput), in [0, 1).
pub fn radical_inverse(base: u64, index: u64) -> f64 {
    // The constant bases let the compiler turn `%` and `/` into multiplications (the
    // divisions dominated emission); the arithmetic, and so every bit, is the same.
    match base {
        2 => radical_inverse_in::<2>(index),
        3 => radical_inverse_in::<3>(index),
        5 => radical_inverse_in::<5>(index),
        7 => radical_inverse_in::<7>(index),
        11 => radical_inverse_in::<11>(index),
        13 => radical_inverse_in::<13>(index),
        17 => radical_inverse_in::<17>(index),
        19 => radical_inverse_in::<19>(index),
        _ => radical_inverse_dyn(base, index),
    }
}

/// [`radical_inverse`] with the base known at compile time.
#[inline]
fn radical_inverse_in<const B: u64>(mut index: u64) -> f64 {
    let inv = 1.0 / B as f64;
    let mut f = inv;
    let mut r = 0.0;
    while index > 0 {
        r += (index % B) as f64 * f;
        index /= B;
        f *= inv;
    }
    // Guard: rounding can give exactly 1 for huge indices; keep the half-open interval.
    r.min(1.0 - f64::EPSILON / 2.0)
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

/// Dimensions `0..N` of Halton point `index`, each shifted by `shift[d]` modulo 1 (the
/// Cranley-Patterson rotation that decorrelates lights and seeds). `N <= MAX_DIMENSIONS`.
pub fn halton<const N: usize>(index: u64, shift: &[f64; N]) -> [f64; N] {
    let mut out = [0.0; N];
    for (d, o) in out.iter_mut().enumerate() {
        let x = radical_inverse(PRIMES[d % MAX_DIMENSIONS], index) + shift[d];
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
        // The constant-base paths agree bit for bit with the general one.
        for &b in &PRIMES {
            for k in [0u64, 1, 7, 12345, 1 << 40, u64::MAX] {
                assert_eq!(
                    radical_inverse(b, k),
                    radical_inverse_dyn(b, k),
                    "base {b}, {k}"
                );
            }
        }
        assert_eq!(radical_inverse(4, 1), 0.25);
        assert_eq!(radical_inverse(1, 5), 0.0);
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
