//! Stationary ARD covariance functions of the squared scaled distance
//! `r2 = sum_i ((x_i - x'_i) / l_i)^2`, with unit signal variance:
//! squared exponential `exp(-r2 / 2)` and Matern 5/2 `(1 + sqrt5 r + 5 r^2 / 3) exp(-sqrt5 r)`
//! (Rasmussen & Williams, eq. 4.9 and 4.17). Both are written with their derivative in `r2`,
//! which gives the gradients in log-lengthscales and in inputs without a 1/r singularity.
use serde::{Deserialize, Serialize};

use crate::float;

/// Covariance function.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Kernel {
    /// Matern with smoothness 5/2 (twice differentiable sample paths).
    Matern52,
    /// Squared exponential (infinitely differentiable sample paths).
    SquaredExponential,
}

const SQRT5: f64 = 2.236_067_977_499_79;

impl Kernel {
    /// Unit-variance correlation at squared scaled distance `r2`, and its derivative in `r2`.
    #[inline]
    pub fn value_and_slope(self, r2: f64) -> (f64, f64) {
        match self {
            Kernel::SquaredExponential => {
                let k = float::exp(-0.5 * r2);
                (k, -0.5 * k)
            }
            Kernel::Matern52 => {
                let r = r2.sqrt();
                let e = float::exp(-SQRT5 * r);
                let k = (1.0 + SQRT5 * r + 5.0 / 3.0 * r2) * e;
                // dk/dr = -(5/3) r (1 + sqrt5 r) e, and dr/d(r2) = 1 / (2 r).
                (k, -5.0 / 6.0 * (1.0 + SQRT5 * r) * e)
            }
        }
    }
}

/// Squared scaled distance between two points of the same length.
#[inline]
pub(crate) fn scaled_r2(a: &[f64], b: &[f64], inv_l: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .zip(inv_l)
        .map(|((x, y), il)| ((x - y) * il).powi(2))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slope_matches_finite_difference_and_values_are_known() {
        for k in [Kernel::Matern52, Kernel::SquaredExponential] {
            assert_eq!(k.value_and_slope(0.0).0, 1.0);
            for r2 in [0.01, 0.3, 1.0, 4.0] {
                let h = 1e-6;
                let fd = (k.value_and_slope(r2 + h).0 - k.value_and_slope(r2 - h).0) / (2.0 * h);
                let (_, s) = k.value_and_slope(r2);
                assert!((fd - s).abs() < 1e-7, "{k:?} r2={r2}: fd {fd} vs {s}");
            }
        }
        // Matern 5/2 at r = 1: (1 + sqrt5 + 5/3) exp(-sqrt5).
        let want = (1.0 + 5f64.sqrt() + 5.0 / 3.0) * float::exp(-(5f64.sqrt()));
        assert!((Kernel::Matern52.value_and_slope(1.0).0 - want).abs() < 1e-15);
        assert!(
            (Kernel::SquaredExponential.value_and_slope(2.0).0 - float::exp(-1f64)).abs() < 1e-15
        );
    }
}
