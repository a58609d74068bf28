//! Expected Improvement for minimisation (paper eq. 13):
//! `EI(x) = E[max(f* - Y, 0)] = sigma h(z)`, `z = (f* - mu) / sigma`, `h(z) = z Phi(z) + phi(z)`,
//! and its logarithm computed without underflow (the idea of Ament et al., "Unexpected
//! improvements to expected improvement", 2023): for `z <= -1`,
//! `h(z) = phi(z) (1 - u R(u))`, `u = -z`, with the Mills ratio `R(u) = Phi(-u) / phi(u)
//! = sqrt(pi/2) erfcx(u / sqrt2)`; `1 - u R(u)` comes from `erfc` for `u < 10` and from its
//! asymptotic series `sum_k (-1)^(k+1) (2k-1)!! / u^(2k)` beyond.
use crate::float;
use crate::gp::PredictionGradient;

const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;
const SQRT_HALF_PI: f64 = 1.253_314_137_315_500_3;

/// Standard normal density.
pub fn normal_pdf(z: f64) -> f64 {
    float::exp(-0.5 * z * z - LN_SQRT_2PI)
}

/// Standard normal distribution function, accurate in both tails.
pub fn normal_cdf(z: f64) -> f64 {
    0.5 * libm::erfc(-z * std::f64::consts::FRAC_1_SQRT_2)
}

/// `(1 - u R(u), R(u))` for `u >= 1` (see the module header).
fn tail_terms(u: f64) -> (f64, f64) {
    if u < 10.0 {
        let r = SQRT_HALF_PI
            * float::exp(0.5 * u * u)
            * libm::erfc(u * std::f64::consts::FRAC_1_SQRT_2);
        (1.0 - u * r, r)
    } else {
        // 1 - u R(u) = 1/u^2 - 3/u^4 + 15/u^6 - ... ; terms shrink while 2k - 1 < u^2.
        let inv2 = 1.0 / (u * u);
        let (mut term, mut sum) = (inv2, 0.0);
        for k in 1..=20 {
            sum += term;
            term *= -((2 * k + 1) as f64) * inv2;
        }
        (sum, (1.0 - sum) / u)
    }
}

/// `ln h(z)` and `d ln h / dz = Phi(z) / h(z)`.
pub fn log_h(z: f64) -> (f64, f64) {
    if z > -1.0 {
        let cdf = normal_cdf(z);
        let h = z * cdf + normal_pdf(z);
        (float::ln(h), cdf / h)
    } else {
        let u = -z;
        let (q, r) = tail_terms(u);
        (-0.5 * z * z - LN_SQRT_2PI + float::ln(q), r / q)
    }
}

/// Expected Improvement below `best` of a normal `N(mean, sd^2)` (plain form; underflows to
/// 0 far from `best`: use [`log_expected_improvement`] to compare such points).
pub fn expected_improvement(mean: f64, sd: f64, best: f64) -> f64 {
    if sd <= 0.0 {
        return (best - mean).max(0.0);
    }
    let z = (best - mean) / sd;
    sd * (z * normal_cdf(z) + normal_pdf(z))
}

/// `ln EI`, finite wherever `sd > 0` (down to `z` of about `-1e150`).
pub fn log_expected_improvement(mean: f64, sd: f64, best: f64) -> f64 {
    if sd <= 0.0 {
        return float::ln((best - mean).max(0.0));
    }
    float::ln(sd) + log_h((best - mean) / sd).0
}

/// `ln EI` at a GP prediction and its gradient in the input.
pub fn log_expected_improvement_gradient(p: &PredictionGradient, best: f64) -> (f64, Vec<f64>) {
    let d = p.d_mean.len();
    if p.variance <= 0.0 {
        let imp = best - p.mean;
        return if imp > 0.0 {
            (float::ln(imp), p.d_mean.iter().map(|g| -g / imp).collect())
        } else {
            (f64::NEG_INFINITY, vec![0.0; d])
        };
    }
    let sd = p.variance.sqrt();
    let z = (best - p.mean) / sd;
    let (lh, dlh) = log_h(z);
    let grad = (0..d)
        .map(|i| {
            let dsd = p.d_variance[i] / (2.0 * sd);
            let dz = -(p.d_mean[i] + z * dsd) / sd;
            dsd / sd + dlh * dz
        })
        .collect();
    (float::ln(sd) + lh, grad)
}

/// Standard normal quantile, by bisection of [`normal_cdf`] (100 halvings of [-40, 40] reach
/// adjacent floats; plenty fast for the tens of points of a BO trace).
pub(crate) fn normal_quantile(p: f64) -> f64 {
    let (mut a, mut b) = (-40.0, 40.0);
    for _ in 0..100 {
        let m = 0.5 * (a + b);
        if normal_cdf(m) < p {
            a = m;
        } else {
            b = m;
        }
    }
    0.5 * (a + b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn ei_matches_monte_carlo() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n = 400_000;
        for (mean, sd, best) in [
            (0.0, 1.0, 0.0),
            (1.0, 0.5, 0.2),
            (-2.0, 3.0, 1.0),
            (5.0, 2.0, 1.0),
        ] {
            let mut sum = 0.0;
            let mut sum2 = 0.0;
            for _ in 0..n / 2 {
                // Box-Muller, both outputs.
                let (u1, u2): (f64, f64) = (1.0 - rng.random::<f64>(), rng.random::<f64>());
                let r = (-2.0 * float::ln(u1)).sqrt();
                for z in [
                    r * float::cos(std::f64::consts::TAU * u2),
                    r * float::sin(std::f64::consts::TAU * u2),
                ] {
                    let imp = (best - (mean + sd * z)).max(0.0);
                    sum += imp;
                    sum2 += imp * imp;
                }
            }
            let mc = sum / n as f64;
            let se = ((sum2 / n as f64 - mc * mc) / n as f64).sqrt();
            let ei = expected_improvement(mean, sd, best);
            assert!(
                (ei - mc).abs() < 4.0 * se + 1e-12,
                "({mean},{sd},{best}): EI {ei} vs MC {mc} +- {se}"
            );
        }
    }

    #[test]
    fn log_ei_agrees_with_log_of_ei_where_both_are_finite() {
        for i in 0..=400 {
            let z = -35.0 + i as f64 * 0.1;
            let (mean, sd, best) = (-z * 2.0, 2.0, 0.0);
            let ei = expected_improvement(mean, sd, best);
            let l = log_expected_improvement(mean, sd, best);
            if ei > 1e-300 {
                // Plain EI loses relative accuracy in the far tail (cancellation), so allow
                // more there; log-EI itself is checked against the series below.
                let tol = if z > -5.0 { 1e-12 } else { 1e-6 };
                assert!(
                    (l - float::ln(ei)).abs() < tol * l.abs().max(1.0),
                    "z = {z}: {l} vs {}",
                    float::ln(ei)
                );
            }
            assert!(l.is_finite(), "z = {z}");
        }
        // Far tail: h(z) ~ phi(z) / z^2 (1 - 3 / z^2); at z = -1e4 the relative correction is
        // 3e-8, well under the checked 1e-6.
        let z: f64 = -1e4;
        let want = -0.5 * z * z - LN_SQRT_2PI - 2.0 * float::ln(z.abs());
        assert!((log_h(z).0 - want).abs() < 1e-6, "{} vs {want}", log_h(z).0);
        // Continuity at the branch points.
        for zb in [-1.0, -10.0] {
            let (a, b) = (log_h(zb - 1e-9).0, log_h(zb + 1e-9).0);
            assert!((a - b).abs() < 1e-7, "jump at {zb}: {a} vs {b}");
        }
    }

    #[test]
    fn log_h_slope_matches_finite_differences_on_every_branch() {
        for z in [3.0f64, 0.5, -0.5, -0.999, -1.001, -3.0, -9.9, -10.1, -40.0] {
            let h = 1e-6 * (1.0f64).max(z.abs());
            let fd = (log_h(z + h).0 - log_h(z - h).0) / (2.0 * h);
            let (_, s) = log_h(z);
            assert!(
                (fd - s).abs() < 1e-6 * (1.0 + s.abs()),
                "z = {z}: fd {fd} vs {s}"
            );
        }
    }

    #[test]
    fn log_ei_gradient_matches_finite_differences_through_a_gp() {
        use crate::gp::{Gp, GpSettings};
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let domain = [(0.0, 1.0), (0.0, 1.0)];
        let x: Vec<Vec<f64>> = (0..10)
            .map(|_| vec![rng.random::<f64>(), rng.random::<f64>()])
            .collect();
        let y: Vec<f64> = x
            .iter()
            .map(|p| float::sin(5.0 * p[0]) + float::cos(3.0 * p[1]))
            .collect();
        let gp = Gp::fit(&GpSettings::default(), &domain, &x, &y, &mut rng).unwrap();
        let best = y.iter().cloned().fold(f64::INFINITY, f64::min);
        for _ in 0..10 {
            let p = vec![rng.random::<f64>(), rng.random::<f64>()];
            let (l, g) = log_expected_improvement_gradient(&gp.predict_gradient(&p), best);
            let at = |q: &[f64]| {
                let pr = gp.predict(q);
                log_expected_improvement(pr.mean, pr.variance.sqrt(), best)
            };
            assert!((l - at(&p)).abs() < 1e-9 * (1.0 + l.abs()));
            for i in 0..2 {
                let h = 1e-6;
                let (mut a, mut b) = (p.clone(), p.clone());
                a[i] += h;
                b[i] -= h;
                let fd = (at(&a) - at(&b)) / (2.0 * h);
                assert!(
                    (fd - g[i]).abs() < 1e-4 * (1.0 + fd.abs()),
                    "at {p:?}: fd {fd} vs {}",
                    g[i]
                );
            }
        }
    }
}
