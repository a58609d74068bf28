//! Fixed-width histograms (paper Fig. 3), with the values outside the range counted apart so
//! no run silently disappears from a figure.

/// Counts of values in `bins` equal-width bins over `[lo, hi)`; the last bin includes `hi`.
#[derive(Debug, Clone, PartialEq)]
pub struct Histogram {
    pub lo: f64,
    pub hi: f64,
    pub counts: Vec<u64>,
    /// Values below `lo` and above `hi`.
    pub below: u64,
    pub above: u64,
}

impl Histogram {
    /// Bins `values` (NaNs are skipped). `bins` must be >= 1 and `lo < hi`.
    pub fn new(values: &[f64], lo: f64, hi: f64, bins: usize) -> Histogram {
        assert!(
            bins >= 1 && lo < hi,
            "histogram needs bins >= 1 and lo < hi"
        );
        let mut h = Histogram {
            lo,
            hi,
            counts: vec![0; bins],
            below: 0,
            above: 0,
        };
        let w = (hi - lo) / bins as f64;
        for &v in values.iter().filter(|v| !v.is_nan()) {
            if v < lo {
                h.below += 1;
            } else if v > hi {
                h.above += 1;
            } else {
                let i = (((v - lo) / w) as usize).min(bins - 1);
                h.counts[i] += 1;
            }
        }
        h
    }

    /// Left edge of bin `i` (i = counts.len() gives `hi`).
    pub fn edge(&self, i: usize) -> f64 {
        self.lo + (self.hi - self.lo) * i as f64 / self.counts.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_every_value_once() {
        let v = [-1.0, 0.0, 0.1, 0.5, 0.99, 1.0, 2.5, f64::NAN];
        let h = Histogram::new(&v, 0.0, 1.0, 2);
        assert_eq!(h.counts, vec![2, 3]); // [0, .5): 0, .1   [.5, 1]: .5, .99, 1
        assert_eq!((h.below, h.above), (1, 1));
        assert_eq!(h.edge(1), 0.5);
        assert_eq!(h.counts.iter().sum::<u64>() + h.below + h.above, 7);
    }
}
