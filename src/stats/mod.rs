//! Statistics of the evaluation (SPEC sec. 7.5, paper Table I and Fig. 3): paired comparisons,
//! bootstrap confidence intervals, the Wilcoxon signed-rank test and histograms. Pure: no IO;
//! randomness only from a caller-supplied seeded RNG.
pub mod bootstrap;
pub mod histogram;
pub mod normal;
pub mod paper_fig3;
pub mod wilcoxon;

pub use bootstrap::{bootstrap_mean_ci, MeanCi};
pub use histogram::Histogram;
pub use wilcoxon::{wilcoxon_signed_rank, Wilcoxon};

/// Arithmetic mean (NaN for an empty slice).
pub fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// Median by sorting a copy (NaN for an empty slice). Values must not be NaN.
pub fn median(x: &[f64]) -> f64 {
    quantile(x, 0.5)
}

/// Quantile with linear interpolation between order statistics (numpy's default, "type 7").
pub fn quantile(x: &[f64], q: f64) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    let mut s = x.to_vec();
    s.sort_by(f64::total_cmp);
    quantile_sorted(&s, q)
}

/// [`quantile`] on an already sorted slice.
pub fn quantile_sorted(s: &[f64], q: f64) -> f64 {
    if s.is_empty() {
        return f64::NAN;
    }
    let h = (s.len() - 1) as f64 * q.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(s.len() - 1);
    s[lo] + (h - lo as f64) * (s[hi] - s[lo])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_numpy_type7() {
        // numpy.quantile([3, 1, 4, 1, 5], [0, .25, .5, .9, 1]) = [1, 1, 3, 4.6, 5]
        let x = [3.0, 1.0, 4.0, 1.0, 5.0];
        let want = [(0.0, 1.0), (0.25, 1.0), (0.5, 3.0), (0.9, 4.6), (1.0, 5.0)];
        for (q, v) in want {
            assert!((quantile(&x, q) - v).abs() < 1e-12, "q={q}");
        }
        assert!((mean(&x) - 2.8).abs() < 1e-15);
        assert!(median(&[]).is_nan());
    }
}
