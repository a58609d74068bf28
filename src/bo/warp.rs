//! Output warping for the surrogate: the Yeo-Johnson power transform (Yeo & Johnson 2000),
//! applied to the observations divided by their standard deviation, with the power chosen by
//! maximum likelihood of a normal model (the recipe of HEBO, Cowen-Rivers et al. 2022).
//! It is monotone, so the ranking of observations (and the best point) is unchanged, while
//! heavy upper tails (e.g. Goldstein-Price, Rosenbrock) stop dominating the GP fit.
use serde::{Deserialize, Serialize};

use crate::float;

use super::acquisition::normal_quantile;
use super::OutputWarping;

/// A fitted warp `w(y) = YJ_lambda(y / scale)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct YeoJohnson {
    pub lambda: f64,
    pub scale: f64,
}

/// Default range searched for the power.
pub const LAMBDA_RANGE: (f64, f64) = (-2.0, 2.0);

/// The Yeo-Johnson transform of `v` with power `lambda`.
pub fn yeo_johnson(v: f64, lambda: f64) -> f64 {
    if v >= 0.0 {
        if lambda.abs() < 1e-12 {
            float::log1p(v)
        } else {
            float::expm1(lambda * float::log1p(v)) / lambda
        }
    } else if (lambda - 2.0).abs() < 1e-12 {
        -float::log1p(-v)
    } else {
        -float::expm1((2.0 - lambda) * float::log1p(-v)) / (2.0 - lambda)
    }
}

/// Profile log-likelihood of `lambda` under a normal model of the transformed data.
fn profile_log_likelihood(v: &[f64], lambda: f64) -> f64 {
    let n = v.len() as f64;
    let t: Vec<f64> = v.iter().map(|&x| yeo_johnson(x, lambda)).collect();
    let m = t.iter().sum::<f64>() / n;
    let var = t.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    let jac: f64 = v.iter().map(|&x| x.signum() * float::log1p(x.abs())).sum();
    if var <= 0.0 || !var.is_finite() {
        return f64::NEG_INFINITY;
    }
    -0.5 * n * float::ln(var) + (lambda - 1.0) * jac
}

impl YeoJohnson {
    /// Fits scale (standard deviation of `y`) and power (grid of 41 values on [-2, 2], then
    /// golden-section refinement around the best).
    pub fn fit(y: &[f64]) -> YeoJohnson {
        Self::fit_in(y, LAMBDA_RANGE)
    }

    /// [`YeoJohnson::fit`] with the power searched in `range`.
    pub fn fit_in(y: &[f64], range: (f64, f64)) -> YeoJohnson {
        let n = y.len() as f64;
        let m = y.iter().sum::<f64>() / n;
        let sd = (y.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n).sqrt();
        let scale = if sd > 0.0 && sd.is_finite() { sd } else { 1.0 };
        let v: Vec<f64> = y.iter().map(|x| x / scale).collect();
        YeoJohnson {
            lambda: maximise_on_lambda(|l| profile_log_likelihood(&v, l), range),
            scale,
        }
    }

    /// The warped value.
    pub fn apply(&self, y: f64) -> f64 {
        yeo_johnson(y / self.scale, self.lambda)
    }
}

/// Box-Cox transform of `v > 0`.
pub fn box_cox(v: f64, lambda: f64) -> f64 {
    if lambda.abs() < 1e-12 {
        float::ln(v)
    } else {
        float::expm1(lambda * float::ln(v)) / lambda
    }
}

/// Profile log-likelihood of the Box-Cox power for positive `v`.
fn box_cox_log_likelihood(v: &[f64], lambda: f64) -> f64 {
    let n = v.len() as f64;
    let t: Vec<f64> = v.iter().map(|&x| box_cox(x, lambda)).collect();
    let m = t.iter().sum::<f64>() / n;
    let var = t.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    if var <= 0.0 || !var.is_finite() {
        return f64::NEG_INFINITY;
    }
    -0.5 * n * float::ln(var) + (lambda - 1.0) * v.iter().map(|&x| float::ln(x)).sum::<f64>()
}

/// Maximiser of `ll` over [-2, 2]: grid of 41 values, then golden-section refinement around
/// the best.
fn maximise_on_lambda(ll: impl Fn(f64) -> f64, range: (f64, f64)) -> f64 {
    {
        let steps = 40;
        let h = (range.1 - range.0) / steps as f64;
        let grid = |i: usize| range.0 + h * i as f64;
        let vals: Vec<f64> = (0..=steps).map(|i| ll(grid(i))).collect();
        let best = (0..=steps).fold(0, |b, i| if vals[i] > vals[b] { i } else { b });
        let (mut a, mut b) = ((grid(best) - h).max(range.0), (grid(best) + h).min(range.1));
        let g = 0.5 * (5f64.sqrt() - 1.0);
        for _ in 0..30 {
            let (c, d) = (b - g * (b - a), a + g * (b - a));
            if ll(c) >= ll(d) {
                b = d;
            } else {
                a = c;
            }
        }
        0.5 * (a + b)
    }
}

/// A fitted output warp, recorded in the trace.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Warp {
    /// `YJ_lambda(y / scale)`.
    YeoJohnson(YeoJohnson),
    /// Box-Cox `((y / scale)^lambda - 1) / lambda` (positive observations only).
    BoxCox { lambda: f64, scale: f64 },
    /// `ln(y - min y + offset)`, offset by maximum likelihood (see [`fit_log_shift`]).
    LogShift { min: f64, offset: f64 },
    /// Normal scores of the ranks, `Phi^-1((rank - 1/2) / n)` (ties share their mean rank).
    NormalScores,
}

impl Warp {
    /// Fits the warp of kind `kind` to the observations (`None` for no warping).
    pub fn fit(kind: OutputWarping, y: &[f64]) -> Option<Warp> {
        Self::fit_in(kind, y, LAMBDA_RANGE)
    }

    /// [`Warp::fit`] with the power of Yeo-Johnson and Box-Cox searched in `range`.
    pub fn fit_in(kind: OutputWarping, y: &[f64], range: (f64, f64)) -> Option<Warp> {
        match kind {
            OutputWarping::None => None,
            OutputWarping::YeoJohnson => Some(Warp::YeoJohnson(YeoJohnson::fit_in(y, range))),
            OutputWarping::LogShift => Some(fit_log_shift(y)),
            OutputWarping::PowerTransform => {
                let w = YeoJohnson::fit_in(y, range);
                if y.iter().all(|&v| v > 0.0) {
                    let v: Vec<f64> = y.iter().map(|x| x / w.scale).collect();
                    let lambda = maximise_on_lambda(|l| box_cox_log_likelihood(&v, l), range);
                    Some(Warp::BoxCox {
                        lambda,
                        scale: w.scale,
                    })
                } else {
                    Some(Warp::YeoJohnson(w))
                }
            }
            OutputWarping::NormalScores => Some(Warp::NormalScores),
            // The choice among fitted warps is the BO state machine's; alone, it is no warp.
            OutputWarping::Auto => None,
        }
    }

    /// `sum_i ln w'(y_i)`: the log-Jacobian that turns a likelihood of warped values into one
    /// of the observations (for choosing between warps).
    pub fn log_jacobian(&self, y: &[f64]) -> f64 {
        match *self {
            Warp::YeoJohnson(w) => y
                .iter()
                .map(|&x| {
                    let v = x / w.scale;
                    let p = if v >= 0.0 {
                        w.lambda - 1.0
                    } else {
                        1.0 - w.lambda
                    };
                    p * float::log1p(v.abs()) - float::ln(w.scale)
                })
                .sum(),
            Warp::BoxCox { lambda, scale } => y
                .iter()
                .map(|&x| (lambda - 1.0) * float::ln(x / scale) - float::ln(scale))
                .sum(),
            Warp::LogShift { min, offset } => y.iter().map(|&x| -float::ln(x - min + offset)).sum(),
            Warp::NormalScores => f64::NAN,
        }
    }

    /// The warped observations (monotone: order is preserved).
    pub fn apply_all(&self, y: &[f64]) -> Vec<f64> {
        match *self {
            Warp::YeoJohnson(w) => y.iter().map(|&v| w.apply(v)).collect(),
            Warp::BoxCox { lambda, scale } => {
                y.iter().map(|&v| box_cox(v / scale, lambda)).collect()
            }
            Warp::LogShift { min, offset } => {
                y.iter().map(|&v| float::ln(v - min + offset)).collect()
            }
            Warp::NormalScores => {
                let n = y.len();
                y.iter()
                    .map(|&v| {
                        let below = y.iter().filter(|&&u| u < v).count() as f64;
                        let equal = y.iter().filter(|&&u| u == v).count() as f64;
                        let rank = below + 0.5 * (equal + 1.0);
                        normal_quantile((rank - 0.5) / n as f64)
                    })
                    .collect()
            }
        }
    }
}

/// `ln(y - min + c)` with `c / range` on a log grid from 1e-4 to 1e2, chosen by the profile
/// likelihood of a normal model of the warped data (Jacobian included).
pub fn fit_log_shift(y: &[f64]) -> Warp {
    let n = y.len() as f64;
    let min = y.iter().copied().fold(f64::INFINITY, f64::min);
    let max = y.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let range = if max > min { max - min } else { 1.0 };
    let mut best = (f64::NEG_INFINITY, range);
    for i in 0..=36 {
        let c = range * float::pow(10f64, -4.0 + i as f64 / 6.0);
        let t: Vec<f64> = y.iter().map(|v| float::ln(v - min + c)).collect();
        let m = t.iter().sum::<f64>() / n;
        let var = t.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
        if var <= 0.0 {
            continue;
        }
        let ll = -0.5 * n * float::ln(var) - t.iter().sum::<f64>();
        if ll > best.0 {
            best = (ll, c);
        }
    }
    Warp::LogShift {
        min,
        offset: best.1,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transform_is_monotone_continuous_and_matches_its_special_cases() {
        for lambda in [-2.0, -0.7, 0.0, 0.5, 1.0, 2.0, 2.5] {
            let mut prev = f64::NEG_INFINITY;
            for i in 0..=200 {
                let v = -5.0 + i as f64 * 0.05;
                let t = yeo_johnson(v, lambda);
                assert!(t > prev, "lambda {lambda} not increasing at {v}");
                prev = t;
            }
            assert_eq!(yeo_johnson(0.0, lambda), 0.0);
        }
        // lambda = 1 is the identity; lambda = 0 is ln(1 + v) for v >= 0.
        assert!(
            (yeo_johnson(3.0, 1.0) - 3.0).abs() < 1e-12
                && (yeo_johnson(-3.0, 1.0) + 3.0).abs() < 1e-12
        );
        assert!((yeo_johnson(3.0, 0.0) - float::ln(4f64)).abs() < 1e-12);
        assert!((yeo_johnson(3.0, 1e-9) - float::ln(4f64)).abs() < 1e-8);
    }

    #[test]
    fn log_jacobian_matches_finite_differences_of_the_warp() {
        let y = [0.3, 1.0, 2.5, 7.0, 40.0, 0.05];
        let mixed = [-3.0, -0.2, 0.4, 5.0, 12.0];
        for (kind, data) in [
            (OutputWarping::YeoJohnson, &y[..]),
            (OutputWarping::YeoJohnson, &mixed[..]),
            (OutputWarping::PowerTransform, &y[..]),
            (OutputWarping::LogShift, &y[..]),
        ] {
            let w = Warp::fit(kind, data).unwrap();
            let h = 1e-6;
            let fd: f64 = data
                .iter()
                .map(|&v| {
                    let (a, b) = (w.apply_all(&[v + h]), w.apply_all(&[v - h]));
                    float::ln((a[0] - b[0]) / (2.0 * h))
                })
                .sum();
            let lj = w.log_jacobian(data);
            assert!(
                (fd - lj).abs() < 1e-5 * (1.0 + lj.abs()),
                "{w:?}: fd {fd} vs {lj}"
            );
        }
    }

    #[test]
    fn fitted_power_undoes_an_exponential_and_keeps_normal_data_nearly_linear() {
        // Normal scores, then exp: the fitted warp should be close to a log (lambda near 0
        // after the scale; checked by the warped data being near-symmetric).
        let z: Vec<f64> = (1..100)
            .map(|i| normal_quantile(i as f64 / 100.0))
            .collect();
        let skewed: Vec<f64> = z.iter().map(|v| float::exp(1.5 * v)).collect();
        let w = YeoJohnson::fit(&skewed);
        let t: Vec<f64> = skewed.iter().map(|&y| w.apply(y)).collect();
        let skew = |x: &[f64]| {
            let n = x.len() as f64;
            let m = x.iter().sum::<f64>() / n;
            let s = (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n).sqrt();
            x.iter().map(|v| ((v - m) / s).powi(3)).sum::<f64>() / n
        };
        assert!(
            skew(&skewed) > 3.0 && skew(&t).abs() < 0.7,
            "skew before {} after {}",
            skew(&skewed),
            skew(&t)
        );
        assert!(w.lambda < 0.5, "{w:?}");
        // Box-Cox (positive data) finds the exact log: lambda = 0, and the skew vanishes.
        match Warp::fit(OutputWarping::PowerTransform, &skewed) {
            Some(Warp::BoxCox { lambda, .. }) => assert!(lambda.abs() < 0.05, "lambda {lambda}"),
            other => panic!("positive data should get Box-Cox: {other:?}"),
        }
        let t = Warp::fit(OutputWarping::PowerTransform, &skewed)
            .unwrap()
            .apply_all(&skewed);
        assert!(skew(&t).abs() < 0.05, "skew after Box-Cox {}", skew(&t));
        let shifted: Vec<f64> = z.iter().map(|v| 10.0 + v).collect();
        let w = YeoJohnson::fit(&shifted);
        assert!((w.lambda - 1.0).abs() < 0.5, "{w:?}");
    }
}
