//! Wilcoxon signed-rank test for paired samples (two-sided), as `scipy.stats.wilcoxon` with its
//! defaults: zero differences dropped, tied |d| given average ranks; the exact null
//! distribution when n <= 50 and there are no ties, otherwise the normal approximation with
//! the tie correction of the variance and no continuity correction.

/// Result of the test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wilcoxon {
    /// min(W+, W-), the statistic scipy reports for the two-sided test.
    pub statistic: f64,
    /// Sum of the ranks of positive differences.
    pub w_plus: f64,
    /// Number of non-zero differences used.
    pub n: usize,
    /// Standardised W+ (NaN when the exact distribution was used).
    pub z: f64,
    /// Two-sided p-value.
    pub p_value: f64,
}

/// Tests whether the differences `d` are symmetric about zero. NaN differences are ignored.
/// Returns `None` when no non-zero difference remains.
pub fn wilcoxon_signed_rank(d: &[f64]) -> Option<Wilcoxon> {
    let mut nz: Vec<f64> = d
        .iter()
        .copied()
        .filter(|x| *x != 0.0 && !x.is_nan())
        .collect();
    let n = nz.len();
    if n == 0 {
        return None;
    }
    nz.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    // Average ranks over runs of equal |d|; collect the tie term sum(t^3 - t).
    let mut w_plus = 0.0;
    let mut tie_term = 0.0;
    let mut i = 0;
    while i < n {
        let mut j = i + 1;
        while j < n && nz[j].abs() == nz[i].abs() {
            j += 1;
        }
        let rank = (i + 1 + j) as f64 / 2.0; // mean of ranks i+1..=j
        let t = (j - i) as f64;
        tie_term += t * t * t - t;
        w_plus += rank * nz[i..j].iter().filter(|x| **x > 0.0).count() as f64;
        i = j;
    }
    let total = n as f64 * (n as f64 + 1.0) / 2.0;
    let statistic = w_plus.min(total - w_plus);
    if n <= 50 && tie_term == 0.0 {
        let p = exact_two_sided(n, statistic);
        return Some(Wilcoxon {
            statistic,
            w_plus,
            n,
            z: f64::NAN,
            p_value: p,
        });
    }
    let nf = n as f64;
    let mean = total / 2.0;
    let var = nf * (nf + 1.0) * (2.0 * nf + 1.0) / 24.0 - tie_term / 48.0;
    let z = (w_plus - mean) / var.sqrt();
    let p = (2.0 * super::normal::sf(z.abs())).min(1.0);
    Some(Wilcoxon {
        statistic,
        w_plus,
        n,
        z,
        p_value: p,
    })
}

/// Two-sided exact p-value: 2 P(W <= w) under the null, where W+ counts subsets of 1..=n.
fn exact_two_sided(n: usize, w: f64) -> f64 {
    let max = n * (n + 1) / 2;
    // counts[s] = number of subsets of {1..n} with rank sum s (fits in f64 exactly for n <= 50
    // up to 2^50; beyond that the relative rounding is harmless).
    let mut counts = vec![0.0_f64; max + 1];
    counts[0] = 1.0;
    for k in 1..=n {
        for s in (k..=max).rev() {
            counts[s] += counts[s - k];
        }
    }
    let total = 2f64.powi(n as i32);
    let w = w.floor() as usize;
    let lower: f64 = counts[..=w.min(max)].iter().sum();
    (2.0 * lower / total).min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_distribution_matches_brute_force() {
        // Enumerate all 2^n sign patterns for n = 10 and count rank sums <= w.
        let n = 10usize;
        for w in [0usize, 5, 8, 20, 27] {
            let mut le = 0u32;
            for mask in 0u32..(1 << n) {
                let s: usize = (0..n).filter(|i| mask >> i & 1 == 1).map(|i| i + 1).sum();
                if s <= w {
                    le += 1;
                }
            }
            let want = (2.0 * le as f64 / 1024.0).min(1.0);
            assert!((exact_two_sided(n, w as f64) - want).abs() < 1e-15, "w={w}");
        }
    }

    #[test]
    fn matches_scipy_small_exact() {
        // scipy.stats.wilcoxon([1.83, -0.5, 2.1, 0.4, -1.2, 3.3, 0.9, -0.05]):
        // statistic=9.0, pvalue=0.25
        let r = wilcoxon_signed_rank(&[1.83, -0.5, 2.1, 0.4, -1.2, 3.3, 0.9, -0.05]).unwrap();
        assert_eq!(r.statistic, 9.0);
        assert!((r.p_value - 0.25).abs() < 1e-12);
    }

    #[test]
    fn matches_scipy_normal_approximation_with_ties_and_zeros() {
        // d = [(i * 7919) % 23 - 9 for i in range(120)] has zeros and many ties.
        // scipy.stats.wilcoxon(d) (zero_method='wilcox', correction=False, method='auto'
        // -> 'approx' because of ties): statistic=2279.5, pvalue=0.0031960305252774885
        let d: Vec<f64> = (0..120).map(|i| ((i * 7919) % 23) as f64 - 9.0).collect();
        let r = wilcoxon_signed_rank(&d).unwrap();
        assert_eq!(r.statistic, 2279.5);
        assert!(
            (r.p_value / 0.003_196_030_525_277_488_5 - 1.0).abs() < 1e-5,
            "{r:?}"
        );
    }

    #[test]
    fn degenerate_inputs() {
        assert!(wilcoxon_signed_rank(&[0.0, 0.0]).is_none());
        assert!(wilcoxon_signed_rank(&[]).is_none());
        let all_pos: Vec<f64> = (1..=60).map(|i| i as f64).collect();
        let r = wilcoxon_signed_rank(&all_pos).unwrap();
        // scipy: statistic=0.0, pvalue=1.6295557943119345e-11 (normal approximation, n > 50)
        assert_eq!(r.statistic, 0.0);
        assert!(
            (r.p_value / 1.629_555_794_311_934_5e-11 - 1.0).abs() < 1e-5,
            "{r:?}"
        );
    }
}
