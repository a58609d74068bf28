//! Log marginal likelihood of GP regression and its analytic gradient (Rasmussen & Williams,
//! eq. 2.30 and 5.9), in the internal units (inputs in the unit box, standardised outputs).
//!
//! Parameters `theta = (ln l_1, .., ln l_d, ln sf2, ln sn2)`; `K = sf2 C(l) + (sn2 + jitter) I`.
//! `log p(y) = -1/2 r' K^-1 r - 1/2 ln|K| - n/2 ln 2 pi`, `r = y - m`, with
//! `d log p / d theta_j = 1/2 tr((a a' - K^-1) dK/dtheta_j)`, `a = K^-1 r`.
//! With a constant mean, `m` is its generalised-least-squares value
//! `(1' K^-1 y) / (1' K^-1 1)`, which maximises `log p` over `m`; by the envelope theorem the
//! gradient at fixed `m` is then the gradient of the profiled likelihood.
use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

use crate::float;

use super::kernel::scaled_r2;
use super::linalg::{inverse_from_columns, lower_inverse_columns};
use super::prior::log_prior;
use super::{GpError, GpSettings, Kernel, MeanKind};

/// Value, gradient in `theta` and fitted mean constant at one hyperparameter vector.
#[derive(Debug, Clone, PartialEq)]
pub struct LikelihoodValue {
    pub value: f64,
    pub gradient: Vec<f64>,
    /// Prior mean used (GLS constant, or 0 for [`MeanKind::Zero`]).
    pub mean: f64,
}

/// Cholesky factor of `K` with the jitter that made it succeed.
pub(crate) struct Factor {
    pub chol: Cholesky<f64, Dyn>,
    pub jitter: f64,
}

/// Largest jitter tried, relative to `sf2 + sn2`.
const MAX_RELATIVE_JITTER: f64 = 1e-4;

/// Correlation matrix of the points under `kernel` with inverse lengthscales `inv_l`.
pub(crate) fn correlation(kernel: Kernel, xs: &[Vec<f64>], inv_l: &[f64]) -> DMatrix<f64> {
    correlation_and_slopes(kernel, xs, inv_l).0
}

/// Correlation matrix and the kernel's slopes in `r2` (lower triangle filled), reused by
/// the gradient.
fn correlation_and_slopes(
    kernel: Kernel,
    xs: &[Vec<f64>],
    inv_l: &[f64],
) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = xs.len();
    let mut c = DMatrix::zeros(n, n);
    let mut s = DMatrix::zeros(n, n);
    for a in 0..n {
        c[(a, a)] = 1.0;
        for b in 0..a {
            let (k, slope) = kernel.value_and_slope(scaled_r2(&xs[a], &xs[b], inv_l));
            c[(a, b)] = k;
            c[(b, a)] = k;
            s[(a, b)] = slope;
        }
    }
    (c, s)
}

/// Factorises `sf2 C + sn2 I`, adding jitter (1e-10, 1e-9, .. of `sf2 + sn2`) until the
/// Cholesky factorisation succeeds.
pub(crate) fn factorise(corr: &DMatrix<f64>, sf2: f64, sn2: f64) -> Result<Factor, GpError> {
    let n = corr.nrows();
    let scale = sf2 + sn2;
    let mut jitter = 0.0;
    loop {
        let mut k = corr * sf2;
        for i in 0..n {
            k[(i, i)] += sn2 + jitter;
        }
        if let Some(chol) = Cholesky::new(k) {
            return Ok(Factor { chol, jitter });
        }
        jitter = if jitter == 0.0 {
            1e-10 * scale
        } else {
            jitter * 10.0
        };
        if jitter > MAX_RELATIVE_JITTER * scale * 1.0001 || !jitter.is_finite() {
            return Err(GpError::NotPositiveDefinite { jitter });
        }
    }
}

/// GLS mean constant `(1' K^-1 y) / (1' K^-1 1)` (0 for a zero mean).
pub(crate) fn mean_constant(mean: MeanKind, chol: &Cholesky<f64, Dyn>, ys: &DVector<f64>) -> f64 {
    match mean {
        MeanKind::Zero => 0.0,
        MeanKind::Constant => {
            let ones = DVector::from_element(ys.len(), 1.0);
            let kinv1 = chol.solve(&ones);
            kinv1.dot(ys) / kinv1.sum()
        }
    }
}

/// Log marginal likelihood and its gradient at `theta` (layout in the module header), for
/// points `xs` (internal units) and standardised outputs `ys`.
pub fn log_marginal_likelihood(
    kernel: Kernel,
    mean: MeanKind,
    xs: &[Vec<f64>],
    ys: &[f64],
    theta: &[f64],
) -> Result<LikelihoodValue, GpError> {
    let n = xs.len();
    let d = theta
        .len()
        .checked_sub(2)
        .ok_or_else(|| GpError::InvalidData("theta too short".into()))?;
    if ys.len() != n || xs.iter().any(|x| x.len() != d) {
        return Err(GpError::InvalidData(format!(
            "{n} points, {} outputs, theta of length {}",
            ys.len(),
            theta.len()
        )));
    }
    let inv_l: Vec<f64> = theta[..d].iter().map(|t| float::exp(-t)).collect();
    let sf2 = float::exp(theta[d]);
    let sn2 = float::exp(theta[d + 1]);
    let (corr, slopes) = correlation_and_slopes(kernel, xs, &inv_l);
    let f = factorise(&corr, sf2, sn2)?;
    let y = DVector::from_column_slice(ys);
    let m = mean_constant(mean, &f.chol, &y);
    let r = y.add_scalar(-m);
    let alpha = f.chol.solve(&r);
    let log_det: f64 = 2.0
        * f.chol
            .l_dirty()
            .diagonal()
            .iter()
            .map(|&v| float::ln(v))
            .sum::<f64>();
    let value = -0.5 * r.dot(&alpha)
        - 0.5 * log_det
        - 0.5 * n as f64 * float::ln(2.0 * std::f64::consts::PI);
    // W = a a' - K^-1; d log p = 1/2 sum_ab W_ab dK_ab.
    let kinv = inverse_from_columns(&lower_inverse_columns(f.chol.l_dirty()), n);
    let w = |a: usize, b: usize| alpha[a] * alpha[b] - kinv[a * n + b];
    let mut gradient = vec![0.0; d + 2];
    for a in 0..n {
        for b in 0..a {
            // Off-diagonal pairs count twice (W and dK are symmetric).
            let wab = w(a, b);
            let (c, slope) = (corr[(a, b)], slopes[(a, b)]);
            gradient[d] += wab * sf2 * c;
            for i in 0..d {
                let z = (xs[a][i] - xs[b][i]) * inv_l[i];
                gradient[i] += wab * sf2 * slope * (-2.0) * z * z;
            }
        }
    }
    let trace_w: f64 = (0..n).map(|a| w(a, a)).sum();
    // Diagonal terms: dK_aa = sf2 for ln sf2 (C_aa = 1), sn2 for ln sn2, 0 for lengthscales.
    gradient[d] += 0.5 * sf2 * trace_w;
    gradient[d + 1] = 0.5 * sn2 * trace_w;
    if !value.is_finite() || gradient.iter().any(|g| !g.is_finite()) {
        return Err(GpError::NotPositiveDefinite { jitter: f.jitter });
    }
    Ok(LikelihoodValue {
        value,
        gradient,
        mean: m,
    })
}

/// The objective of the hyperparameter fit: log marginal likelihood plus the log density of
/// the priors set in `settings` ([`super::log_prior`]; equal to the likelihood without any),
/// with its gradient in `theta`; `mean` as in [`log_marginal_likelihood`].
pub fn log_posterior(
    settings: &GpSettings,
    xs: &[Vec<f64>],
    ys: &[f64],
    theta: &[f64],
) -> Result<LikelihoodValue, GpError> {
    let mut v = log_marginal_likelihood(settings.kernel, settings.mean, xs, ys, theta)?;
    let (p, g) = log_prior(settings, theta);
    v.value += p;
    for (a, b) in v.gradient.iter_mut().zip(g) {
        *a += b;
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn data(n: usize, d: usize, seed: u64) -> (Vec<Vec<f64>>, Vec<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let xs: Vec<Vec<f64>> = (0..n)
            .map(|_| (0..d).map(|_| rng.random::<f64>()).collect())
            .collect();
        let ys = xs
            .iter()
            .map(|x| float::sin(6.0 * x[0]) + x.iter().sum::<f64>() + 0.1 * rng.random::<f64>())
            .collect();
        (xs, ys)
    }

    /// Direct evaluation from the definition with an explicit inverse and determinant
    /// (no Cholesky), for the value check.
    fn direct_value(kernel: Kernel, xs: &[Vec<f64>], ys: &[f64], theta: &[f64], m: f64) -> f64 {
        let n = xs.len();
        let d = theta.len() - 2;
        let mut k = DMatrix::zeros(n, n);
        for a in 0..n {
            for b in 0..n {
                let r2: f64 = (0..d)
                    .map(|i| ((xs[a][i] - xs[b][i]) / float::exp(theta[i])).powi(2))
                    .sum();
                k[(a, b)] = float::exp(theta[d]) * kernel.value_and_slope(r2).0
                    + if a == b {
                        float::exp(theta[d + 1])
                    } else {
                        0.0
                    };
            }
        }
        let r = DVector::from_iterator(n, ys.iter().map(|y| y - m));
        let kinv = k.clone().try_inverse().unwrap();
        -0.5 * (r.transpose() * kinv * &r)[0]
            - 0.5 * float::ln(k.determinant())
            - 0.5 * n as f64 * float::ln(2.0 * std::f64::consts::PI)
    }

    #[test]
    fn gradient_matches_central_finite_differences() {
        let (xs, ys) = data(12, 2, 1);
        for kernel in [Kernel::Matern52, Kernel::SquaredExponential] {
            for mean in [MeanKind::Zero, MeanKind::Constant] {
                let theta = [
                    float::ln(0.3f64),
                    float::ln(0.7f64),
                    float::ln(1.3f64),
                    float::ln(0.05f64),
                ];
                let v = log_marginal_likelihood(kernel, mean, &xs, &ys, &theta).unwrap();
                for j in 0..theta.len() {
                    let h = 1e-5;
                    let mut tp = theta;
                    tp[j] += h;
                    let mut tm = theta;
                    tm[j] -= h;
                    let fp = log_marginal_likelihood(kernel, mean, &xs, &ys, &tp)
                        .unwrap()
                        .value;
                    let fm = log_marginal_likelihood(kernel, mean, &xs, &ys, &tm)
                        .unwrap()
                        .value;
                    let fd = (fp - fm) / (2.0 * h);
                    assert!(
                        (fd - v.gradient[j]).abs() < 1e-5 * (1.0 + fd.abs()),
                        "{kernel:?} {mean:?} theta_{j}: fd {fd} analytic {}",
                        v.gradient[j]
                    );
                }
            }
        }
    }

    #[test]
    fn posterior_gradient_with_every_prior_matches_central_finite_differences() {
        use crate::gp::LogNormalPrior;
        let (xs, ys) = data(12, 2, 3);
        let prior = |mean: f64, sd: f64| Some(LogNormalPrior { mean, sd });
        for kernel in [Kernel::Matern52, Kernel::SquaredExponential] {
            let settings = GpSettings {
                kernel,
                lengthscale_prior: prior(-1.24, 3f64.sqrt()),
                signal_variance_prior: prior(0.5, 0.7),
                noise_variance_prior: prior(-5.0, 1.0),
                ..GpSettings::default()
            };
            let theta = [
                float::ln(0.2f64),
                float::ln(1.5f64),
                float::ln(0.8f64),
                float::ln(0.02f64),
            ];
            let v = log_posterior(&settings, &xs, &ys, &theta).unwrap();
            let ml = log_marginal_likelihood(kernel, settings.mean, &xs, &ys, &theta).unwrap();
            assert!(
                v.value < ml.value - 1.0,
                "the priors add a log density < 0 here"
            );
            for j in 0..theta.len() {
                let h = 1e-5;
                let (mut tp, mut tm) = (theta, theta);
                tp[j] += h;
                tm[j] -= h;
                let fp = log_posterior(&settings, &xs, &ys, &tp).unwrap().value;
                let fm = log_posterior(&settings, &xs, &ys, &tm).unwrap().value;
                let fd = (fp - fm) / (2.0 * h);
                assert!(
                    (fd - v.gradient[j]).abs() < 1e-5 * (1.0 + fd.abs()),
                    "{kernel:?} theta_{j}: fd {fd} analytic {}",
                    v.gradient[j]
                );
            }
        }
    }

    #[test]
    fn value_matches_the_definition_and_gls_mean_maximises_it() {
        let (xs, ys) = data(8, 2, 2);
        let theta = [
            float::ln(0.4f64),
            float::ln(0.2f64),
            float::ln(2.0f64),
            float::ln(0.01f64),
        ];
        let v = log_marginal_likelihood(Kernel::Matern52, MeanKind::Constant, &xs, &ys, &theta)
            .unwrap();
        let direct = direct_value(Kernel::Matern52, &xs, &ys, &theta, v.mean);
        assert!(
            (v.value - direct).abs() < 1e-9 * direct.abs().max(1.0),
            "{} vs {direct}",
            v.value
        );
        for dm in [-0.1, 0.1] {
            assert!(direct_value(Kernel::Matern52, &xs, &ys, &theta, v.mean + dm) < v.value);
        }
        let z =
            log_marginal_likelihood(Kernel::Matern52, MeanKind::Zero, &xs, &ys, &theta).unwrap();
        assert_eq!(z.mean, 0.0);
        assert!(
            (z.value - direct_value(Kernel::Matern52, &xs, &ys, &theta, 0.0)).abs()
                < 1e-9 * z.value.abs().max(1.0)
        );
    }

    #[test]
    fn duplicate_points_without_noise_need_and_get_jitter() {
        let xs = vec![vec![0.5, 0.5], vec![0.5, 0.5], vec![0.1, 0.9]];
        let f = factorise(&correlation(Kernel::Matern52, &xs, &[1.0, 1.0]), 1.0, 0.0).unwrap();
        assert!(f.jitter > 0.0 && f.jitter <= 1e-4);
    }
}
