//! Test-only helpers for chi-square goodness-of-fit tests of the samplers and the RNG.

/// Upper-tail standard normal quantile: the z with P(Z > z) = p, for 0 < p < 0.5.
///
/// Bisection on `erfc` (Numerical Recipes' Chebyshev fit, relative error < 1.2e-7).
fn normal_upper_quantile(p: f64) -> f64 {
    let erfc = |x: f64| {
        let t = 1.0 / (1.0 + 0.5 * x.abs());
        let y = t
            * (-x * x - 1.265_512_23
                + t * (1.000_023_68
                    + t * (0.374_091_96
                        + t * (0.096_784_18
                            + t * (-0.186_288_06
                                + t * (0.278_868_07
                                    + t * (-1.135_203_98
                                        + t * (1.488_515_87
                                            + t * (-0.822_152_23 + t * 0.170_872_77)))))))))
                .exp();
        if x >= 0.0 { y } else { 2.0 - y }
    };
    let (mut lo, mut hi) = (0.0, 40.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        // P(Z > z) = erfc(z / sqrt 2) / 2 decreases with z.
        if 0.5 * erfc(mid / std::f64::consts::SQRT_2) > p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Critical value of the chi-square distribution with `dof` degrees of freedom at upper-tail
/// probability `p` (Wilson-Hilferty cube-root approximation; relative error well below 1 %
/// for `dof >= 10`, which is all these tests use).
pub(crate) fn chi2_critical(dof: usize, p: f64) -> f64 {
    let k = dof as f64;
    let z = normal_upper_quantile(p);
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + z * a.sqrt()).powi(3)
}

/// Pearson chi-square statistic of observed counts against expected counts, pooling bins
/// whose expectation is below 5 into one (as Mitsuba's `ChiSquareTest` does). Returns
/// `(statistic, degrees of freedom)`. Panics if an observed count lands where the
/// expectation is exactly zero: that is a support violation, not noise.
pub(crate) fn chi2_statistic(observed: &[u64], expected: &[f64]) -> (f64, usize) {
    assert_eq!(observed.len(), expected.len());
    let mut stat = 0.0;
    let mut bins = 0usize;
    let (mut pool_o, mut pool_e) = (0.0, 0.0);
    for (&o, &e) in observed.iter().zip(expected) {
        assert!(
            e > 0.0 || o == 0,
            "{o} samples in a bin of zero probability"
        );
        if e < 5.0 {
            pool_o += o as f64;
            pool_e += e;
        } else {
            stat += (o as f64 - e).powi(2) / e;
            bins += 1;
        }
    }
    if pool_e > 0.0 {
        stat += (pool_o - pool_e).powi(2) / pool_e;
        bins += 1;
    }
    (stat, bins.saturating_sub(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn critical_values_match_tables() {
        // Tabulated: chi2(63, 0.001) = 103.44, chi2(99, 0.001) = 148.23, chi2(10, 0.01) = 23.21.
        assert!((chi2_critical(63, 1e-3) - 103.44).abs() < 0.5);
        assert!((chi2_critical(99, 1e-3) - 148.23).abs() < 0.7);
        assert!((chi2_critical(10, 1e-2) - 23.21).abs() < 0.2);
    }
}
