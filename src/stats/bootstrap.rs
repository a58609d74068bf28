//! Percentile bootstrap confidence interval of a mean (used for the mean improvement of
//! BayOpt over SVO, paper Fig. 3). Resampling uses the caller's seeded RNG, so the interval is
//! reproducible bit for bit.
use rand::Rng;

/// A mean with its bootstrap confidence interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeanCi {
    pub mean: f64,
    pub lo: f64,
    pub hi: f64,
    /// Confidence level, e.g. 0.95.
    pub level: f64,
}

/// Percentile bootstrap CI of the mean of `x` from `resamples` resamples with replacement.
/// Returns NaNs for an empty sample.
pub fn bootstrap_mean_ci<R: Rng>(x: &[f64], resamples: usize, level: f64, rng: &mut R) -> MeanCi {
    let n = x.len();
    let mean = super::mean(x);
    if n == 0 || resamples == 0 {
        return MeanCi {
            mean,
            lo: f64::NAN,
            hi: f64::NAN,
            level,
        };
    }
    let mut means: Vec<f64> = (0..resamples)
        .map(|_| (0..n).map(|_| x[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    let a = (1.0 - level) / 2.0;
    MeanCi {
        mean,
        lo: super::quantile_sorted(&means, a),
        hi: super::quantile_sorted(&means, 1.0 - a),
        level,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn agrees_with_the_normal_theory_interval_for_a_large_sample() {
        // For n = 2000 draws the bootstrap CI of the mean must match mean +- 1.96 s / sqrt(n)
        // (central limit theorem) to within a few percent of its half-width.
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let x: Vec<f64> = (0..2000)
            .map(|_| rng.random::<f64>().powi(3) * 10.0)
            .collect();
        let n = x.len() as f64;
        let m = x.iter().sum::<f64>() / n;
        let sd = (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let half = 1.959_964 * sd / n.sqrt();
        let ci = bootstrap_mean_ci(&x, 4000, 0.95, &mut ChaCha8Rng::seed_from_u64(1));
        assert!((ci.mean - m).abs() < 1e-12);
        assert!(
            ((ci.hi - ci.lo) / 2.0 / half - 1.0).abs() < 0.08,
            "{ci:?} vs +-{half}"
        );
        assert!(((ci.hi + ci.lo) / 2.0 - m).abs() < 0.1 * half);
    }

    #[test]
    fn same_seed_same_interval_and_empty_input() {
        let x = [1.0, 4.0, 2.0, 8.0];
        let a = bootstrap_mean_ci(&x, 500, 0.9, &mut ChaCha8Rng::seed_from_u64(3));
        let b = bootstrap_mean_ci(&x, 500, 0.9, &mut ChaCha8Rng::seed_from_u64(3));
        assert_eq!(a, b);
        assert!(a.lo >= 1.0 && a.hi <= 8.0 && a.lo < a.hi);
        assert!(
            bootstrap_mean_ci(&[], 10, 0.95, &mut ChaCha8Rng::seed_from_u64(3))
                .lo
                .is_nan()
        );
    }
}
