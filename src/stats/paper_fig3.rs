//! The paper's Fig. 3 as data (`data/paper-fig3-histogram.csv`, from `figs/histogram.tex` of
//! its LaTeX source: 100 bins of the per-run improvement of BayOpt over SVO, 4964 runs) and
//! the distances between a sample of per-run improvements and it. The paper's distribution
//! is read as uniform inside each bin.

/// The figure's text, compiled in.
const CSV: &str = include_str!("../../data/paper-fig3-histogram.csv");

/// One bin of the paper's histogram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bin {
    pub lo: f64,
    pub hi: f64,
    pub count: u32,
}

/// The paper's Fig. 3 bins, in order.
pub fn paper_bins() -> Vec<Bin> {
    CSV.lines()
        .filter(|l| !l.starts_with('#') && !l.starts_with("lo,") && !l.trim().is_empty())
        .filter_map(|l| {
            let mut f = l.split(',');
            Some(Bin {
                lo: f.next()?.trim().parse().ok()?,
                hi: f.next()?.trim().parse().ok()?,
                count: f.next()?.trim().parse().ok()?,
            })
        })
        .collect()
}

/// The share of the paper's runs at or above this improvement (%) is one of the figures
/// compared (the upper mode of Fig. 3 starts there).
pub const UPPER_MODE_FROM: f64 = 24.0;

/// The figures of Fig. 3 that are compared, for one distribution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shape {
    pub n: f64,
    pub mean: f64,
    pub median: f64,
    /// Fraction of runs with an improvement >= [`UPPER_MODE_FROM`].
    pub share_upper: f64,
    pub p95: f64,
}

/// A distribution given by histogram bins, uniform inside each.
#[derive(Debug)]
pub struct Binned<'a> {
    bins: &'a [Bin],
    total: f64,
}

impl<'a> Binned<'a> {
    pub fn new(bins: &'a [Bin]) -> Self {
        let total = bins.iter().map(|b| f64::from(b.count)).sum();
        Binned { bins, total }
    }

    /// Its CDF at `x`.
    pub fn cdf(&self, x: f64) -> f64 {
        let mut below = 0.0;
        for b in self.bins {
            let c = f64::from(b.count);
            if x >= b.hi {
                below += c;
            } else if x > b.lo {
                below += c * (x - b.lo) / (b.hi - b.lo);
            }
        }
        below / self.total
    }

    /// Its `q`-quantile (the inverse CDF).
    pub fn quantile(&self, q: f64) -> f64 {
        let target = q.clamp(0.0, 1.0) * self.total;
        let mut acc = 0.0;
        for b in self.bins {
            let c = f64::from(b.count);
            if c > 0.0 && acc + c >= target {
                return b.lo + (b.hi - b.lo) * (target - acc) / c;
            }
            acc += c;
        }
        self.bins.last().map_or(f64::NAN, |b| b.hi)
    }

    /// Its figures.
    pub fn shape(&self) -> Shape {
        let mean = self
            .bins
            .iter()
            .map(|b| f64::from(b.count) * 0.5 * (b.lo + b.hi))
            .sum::<f64>()
            / self.total;
        Shape {
            n: self.total,
            mean,
            median: self.quantile(0.5),
            share_upper: 1.0 - self.cdf(UPPER_MODE_FROM),
            p95: self.quantile(0.95),
        }
    }

    /// The breakpoints of its CDF (the bin edges).
    fn edges(&self) -> impl Iterator<Item = f64> + '_ {
        self.bins.iter().flat_map(|b| [b.lo, b.hi])
    }
}

/// The figures of a sample (NaN-free).
pub fn sample_shape(x: &[f64]) -> Shape {
    let mut s = x.to_vec();
    s.sort_by(f64::total_cmp);
    Shape {
        n: s.len() as f64,
        mean: super::mean(&s),
        median: super::quantile_sorted(&s, 0.5),
        share_upper: s.iter().filter(|&&v| v >= UPPER_MODE_FROM).count() as f64
            / s.len().max(1) as f64,
        p95: super::quantile_sorted(&s, 0.95),
    }
}

/// The 1-Wasserstein distance `int |F_sample - F_binned| dx` (in the sample's units) and the
/// Kolmogorov-Smirnov statistic `sup |F_sample - F_binned|`, computed exactly: between
/// consecutive breakpoints (sample values and bin edges) the sample's CDF is constant and the
/// binned one linear.
pub fn distances(sample: &[f64], binned: &Binned) -> (f64, f64) {
    if sample.is_empty() || binned.total <= 0.0 {
        return (f64::NAN, f64::NAN);
    }
    let mut s = sample.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len() as f64;
    let mut pts: Vec<f64> = s.iter().copied().chain(binned.edges()).collect();
    pts.sort_by(f64::total_cmp);
    pts.dedup();
    let (mut w1, mut ks) = (0.0f64, 0.0f64);
    let mut below = 0usize; // sample values <= the left end of the current interval
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        while below < s.len() && s[below] <= a {
            below += 1;
        }
        let fs = below as f64 / n;
        let (ga, gb) = (fs - binned.cdf(a), fs - binned.cdf(b));
        ks = ks.max(ga.abs()).max(gb.abs());
        // |linear| integrated exactly, splitting at its zero
        w1 += if ga * gb >= 0.0 {
            0.5 * (ga.abs() + gb.abs()) * (b - a)
        } else {
            let z = a + (b - a) * ga.abs() / (ga.abs() + gb.abs());
            0.5 * (ga.abs() * (z - a) + gb.abs() * (b - z))
        };
    }
    // the left limits of the sample's CDF at its jumps
    let mut i = 0;
    while i < s.len() {
        let mut j = i;
        while j < s.len() && s[j] == s[i] {
            j += 1;
        }
        let g = binned.cdf(s[i]);
        ks = ks
            .max((i as f64 / n - g).abs())
            .max((j as f64 / n - g).abs());
        i = j;
    }
    (w1, ks)
}

/// Our sample next to the paper's Fig. 3.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Comparison {
    pub ours: Shape,
    pub paper: Shape,
    pub wasserstein1: f64,
    pub ks: f64,
}

/// Compares per-run improvements (%) with the paper's Fig. 3.
pub fn compare(improvements: &[f64]) -> Comparison {
    let bins = paper_bins();
    let binned = Binned::new(&bins);
    let (wasserstein1, ks) = distances(improvements, &binned);
    Comparison {
        ours: sample_shape(improvements),
        paper: binned.shape(),
        wasserstein1,
        ks,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_paper_histogram_is_the_figure() {
        let bins = paper_bins();
        assert_eq!(bins.len(), 100);
        assert_eq!(bins.iter().map(|b| b.count).sum::<u32>(), 4964);
        assert!((bins[0].lo + 52.5916072909825).abs() < 1e-12);
        assert!((bins[99].hi - 57.3272101647805).abs() < 1e-12);
        assert!(bins.windows(2).all(|w| w[0].hi == w[1].lo));
        let p = Binned::new(&bins).shape();
        // the paper's 20.7 % mean improvement, from the bin midpoints
        assert!((p.mean - 20.7).abs() < 0.05, "{}", p.mean);
        assert!(p.p95 > 45.0 && p.p95 < 47.0, "{}", p.p95);
    }

    /// Brute force on a fine grid: the exact piecewise integration and the supremum.
    #[test]
    fn distances_match_a_fine_grid() {
        let bins = paper_bins();
        let binned = Binned::new(&bins);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for shift in [-30.0, 0.0, 12.0] {
            let x: Vec<f64> = (0..300)
                .map(|_| rng.random_range(-80.0..60.0) + shift * rng.random::<f64>())
                .collect();
            let (w1, ks) = distances(&x, &binned);
            let mut s = x.clone();
            s.sort_by(f64::total_cmp);
            let (lo, hi) = (s[0].min(-60.0), s[s.len() - 1].max(60.0));
            let m = 400_000;
            let h = (hi - lo) / m as f64;
            let (mut w, mut k) = (0.0, 0.0f64);
            for i in 0..m {
                let t = lo + (i as f64 + 0.5) * h;
                let fs = s.partition_point(|&v| v <= t) as f64 / s.len() as f64;
                let d = (fs - binned.cdf(t)).abs();
                w += d * h;
                k = k.max(d);
            }
            assert!((w1 - w).abs() < 1e-3 * (1.0 + w), "{w1} vs {w}");
            assert!(ks >= k - 1e-12 && ks - k < 5e-3, "{ks} vs {k}");
        }
    }

    #[test]
    fn a_sample_drawn_from_the_figure_is_close_to_it() {
        let bins = paper_bins();
        let binned = Binned::new(&bins);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let x: Vec<f64> = (0..20_000)
            .map(|_| binned.quantile(rng.random::<f64>()))
            .collect();
        let c = compare(&x);
        assert!(c.ks < 0.02 && c.wasserstein1 < 0.5, "{c:?}");
        assert!((c.ours.mean - c.paper.mean).abs() < 0.5);
        // shifting the sample by 10 points moves W1 by about 10
        let y: Vec<f64> = x.iter().map(|v| v - 10.0).collect();
        let d = compare(&y);
        assert!((d.wasserstein1 - 10.0).abs() < 0.5, "{d:?}");
    }
}
