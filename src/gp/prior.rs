//! Log-normal priors on the GP hyperparameters, for maximum a posteriori fits: with
//! `theta = (ln l_1, .., ln l_d, ln sf2, ln sn2)` (layout of [`super::likelihood`]) each set
//! prior adds the normal log density `-1/2 ((theta_j - m) / s)^2 - ln s - 1/2 ln 2 pi` and
//! its gradient `-(theta_j - m) / s^2` to the log marginal likelihood.
use super::{GpSettings, LogNormalPrior};

use crate::float;

const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;

/// Log density of the priors set in `settings` at `theta`, and its gradient in `theta`
/// (0 and zeros when none is set).
pub fn log_prior(settings: &GpSettings, theta: &[f64]) -> (f64, Vec<f64>) {
    let d = theta.len().saturating_sub(2);
    let mut value = 0.0;
    let mut gradient = vec![0.0; theta.len()];
    let mut add = |j: usize, p: Option<LogNormalPrior>| {
        if let Some(p) = p {
            let z = (theta[j] - p.mean) / p.sd;
            value += -0.5 * z * z - float::ln(p.sd) - LN_SQRT_2PI;
            gradient[j] -= z / p.sd;
        }
    };
    for j in 0..d {
        add(j, settings.lengthscale_prior);
    }
    if theta.len() >= 2 {
        add(d, settings.signal_variance_prior);
        add(d + 1, settings.noise_variance_prior);
    }
    (value, gradient)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all_set() -> GpSettings {
        GpSettings {
            lengthscale_prior: Some(LogNormalPrior {
                mean: -1.2,
                sd: 1.7,
            }),
            signal_variance_prior: Some(LogNormalPrior { mean: 0.5, sd: 0.8 }),
            noise_variance_prior: Some(LogNormalPrior {
                mean: -4.0,
                sd: 1.0,
            }),
            ..GpSettings::default()
        }
    }

    #[test]
    fn each_prior_alone_is_a_normalised_density_peaking_at_its_mean() {
        // One prior set at a time, theta = (ln l, ln sf2, ln sn2) (d = 1): exp(log prior)
        // integrates to 1 over the coordinate it acts on (trapezoidal rule) and its gradient
        // vanishes at the mean and nowhere else it is checked.
        let p = LogNormalPrior {
            mean: -1.2,
            sd: 1.7,
        };
        let settings = [
            GpSettings {
                lengthscale_prior: Some(p),
                ..GpSettings::default()
            },
            GpSettings {
                signal_variance_prior: Some(p),
                ..GpSettings::default()
            },
            GpSettings {
                noise_variance_prior: Some(p),
                ..GpSettings::default()
            },
        ];
        for (j, s) in settings.iter().enumerate() {
            let (a, b, n) = (p.mean - 20.0, p.mean + 20.0, 40_000);
            let h = (b - a) / n as f64;
            let mut integral = 0.0;
            for i in 0..=n {
                let mut t = [0.3, 0.7, -2.0];
                t[j] = a + h * i as f64;
                let w = if i == 0 || i == n { 0.5 } else { 1.0 };
                integral += w * h * float::exp(log_prior(s, &t).0);
                let g = log_prior(s, &t).1;
                assert!(g.iter().enumerate().all(|(k, v)| k == j || *v == 0.0));
                assert_eq!(g[j] > 0.0, t[j] < p.mean, "slope at {}", t[j]);
            }
            assert!((integral - 1.0).abs() < 1e-9, "coordinate {j}: {integral}");
        }
        assert_eq!(
            log_prior(&GpSettings::default(), &[0.1, -0.3, 0.0, -5.0]),
            (0.0, vec![0.0; 4])
        );
    }

    #[test]
    fn gradient_matches_central_finite_differences() {
        let s = all_set();
        let theta = [0.3, -2.0, 1.1, -7.5];
        let (_, g) = log_prior(&s, &theta);
        for j in 0..4 {
            let h = 1e-6;
            let (mut tp, mut tm) = (theta, theta);
            tp[j] += h;
            tm[j] -= h;
            let fd = (log_prior(&s, &tp).0 - log_prior(&s, &tm).0) / (2.0 * h);
            assert!(
                (fd - g[j]).abs() < 1e-7 * (1.0 + fd.abs()),
                "{j}: {fd} {}",
                g[j]
            );
        }
    }
}
