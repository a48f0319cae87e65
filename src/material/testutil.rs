//! Test-only helpers of the material module: a small deterministic RNG and the chi-square
//! goodness-of-fit statistic with an exact critical value. (Local on purpose: the module's
//! tests must not depend on test helpers of other rooms.)

use glam::DVec2;

/// SplitMix64 (Steele, Lea & Flood 2014): a tiny, fast, fixed-seed generator for tests.
pub(crate) struct SplitMix(u64);

impl SplitMix {
    /// A generator with the given seed.
    pub(crate) fn new(seed: u64) -> SplitMix {
        SplitMix(seed)
    }

    /// Next 64 random bits.
    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)` with 53 random bits.
    pub(crate) fn next(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[0, 1)^2`.
    pub(crate) fn next_2d(&mut self) -> DVec2 {
        DVec2::new(self.next(), self.next())
    }
}

/// `ln Gamma(a)` for `a` a positive multiple of 1/2 (all chi-square tests need), exactly by
/// the recurrence `Gamma(a + 1) = a Gamma(a)` from `Gamma(1) = 1`, `Gamma(1/2) = sqrt(pi)`.
fn ln_gamma_half_integer(a: f64) -> f64 {
    assert!(a > 0.0 && (2.0 * a).fract() == 0.0, "a = {a}");
    let (mut x, mut s) = if a.fract() == 0.0 {
        (1.0, 0.0)
    } else {
        (0.5, 0.5 * std::f64::consts::PI.ln())
    };
    while x < a {
        s += x.ln();
        x += 1.0;
    }
    s
}

/// Regularised upper incomplete gamma `Q(a, x) = Gamma(a, x) / Gamma(a)`: the power series of
/// `P = 1 - Q` for `x < a + 1`, else the Legendre continued fraction evaluated by the modified
/// Lentz method (both to 1e-15).
fn gamma_q(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    let log_prefix = -x + a * x.ln() - ln_gamma_half_integer(a);
    if x < a + 1.0 {
        let (mut term, mut sum, mut ap) = (1.0 / a, 1.0 / a, a);
        for _ in 0..10_000 {
            ap += 1.0;
            term *= x / ap;
            sum += term;
            if term.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        1.0 - sum * log_prefix.exp()
    } else {
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..10_000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-16 {
                break;
            }
        }
        log_prefix.exp() * h
    }
}

/// Critical value of the chi-square distribution with `dof` degrees of freedom at upper
/// tail probability `p`: the `x` with `Q(dof/2, x/2) = p`, by bisection (exact to ~1e-10).
pub(crate) fn chi2_critical(dof: usize, p: f64) -> f64 {
    assert!(dof > 0 && p > 0.0 && p < 1.0);
    let k = dof as f64;
    let (mut lo, mut hi) = (0.0, k + 100.0 * k.sqrt() + 200.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if gamma_q(0.5 * k, 0.5 * mid) > p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Pearson's chi-square statistic of `observed` counts against `expected` counts. Bins whose
/// expectation is below 5 are merged into one pool; if the pool itself stays below 5 it is
/// merged into the smallest remaining bin. Returns `(statistic, degrees of freedom)` with
/// `dof = bins - 1`.
pub(crate) fn chi2_statistic(observed: &[u64], expected: &[f64]) -> (f64, usize) {
    assert_eq!(observed.len(), expected.len());
    let mut bins: Vec<(f64, f64)> = Vec::new();
    let (mut pool_o, mut pool_e) = (0.0, 0.0);
    for (&o, &e) in observed.iter().zip(expected) {
        if e < 5.0 {
            pool_o += o as f64;
            pool_e += e;
        } else {
            bins.push((o as f64, e));
        }
    }
    if pool_e >= 5.0 || bins.is_empty() {
        bins.push((pool_o, pool_e));
    } else if pool_o > 0.0 || pool_e > 0.0 {
        let k = (0..bins.len())
            .min_by(|&i, &j| bins[i].1.total_cmp(&bins[j].1))
            .unwrap();
        bins[k].0 += pool_o;
        bins[k].1 += pool_e;
    }
    let stat = bins
        .iter()
        .map(|&(o, e)| {
            if e > 0.0 {
                (o - e).powi(2) / e
            } else if o > 0.0 {
                f64::INFINITY
            } else {
                0.0
            }
        })
        .sum();
    (stat, bins.len().saturating_sub(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn critical_values_match_closed_forms_and_tables() {
        // dof 2: Q = exp(-x/2), so x = -2 ln p exactly.
        assert!((chi2_critical(2, 1e-4) - (-2.0 * 1e-4f64.ln())).abs() < 1e-8);
        // dof 1: x = z^2 with P(|Z| > z) = p; z(1e-4) = 3.890592 (two-sided normal table).
        assert!((chi2_critical(1, 1e-4) - 3.890_591_886_f64.powi(2)).abs() < 1e-5);
        // Tables: chi2(10, 0.01) = 23.209, chi2(100, 0.001) = 149.449, chi2(63, 0.001) = 103.442.
        assert!((chi2_critical(10, 1e-2) - 23.209).abs() < 1e-3);
        assert!((chi2_critical(100, 1e-3) - 149.449).abs() < 1e-3);
        assert!((chi2_critical(63, 1e-3) - 103.442).abs() < 2e-3);
    }

    #[test]
    fn small_bins_are_merged() {
        let (s, dof) = chi2_statistic(&[10, 1, 1, 10], &[10.0, 1.0, 1.0, 10.0]);
        // The two small bins pool to e = 2 < 5 and join a bin of 10: 2 bins remain.
        assert_eq!(dof, 1);
        assert!(s.abs() < 1e-12);
    }
}
