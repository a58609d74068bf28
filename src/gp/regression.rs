//! The fitted GP: hyperparameters by maximum marginal likelihood, or maximum a posteriori
//! when [`GpSettings`] sets priors (multi-start projected BFGS in log space,
//! [`super::optimize`]), posterior mean and variance with their input gradients
//! (Rasmussen & Williams, eq. 2.25-2.26), and closed-form leave-one-out residuals
//! (ibid., eq. 5.12). Internally inputs live in the unit box of the domain and outputs are
//! standardised; everything public is in the caller's units.
use nalgebra::{Cholesky, DVector, Dyn};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::float;

use super::kernel::scaled_r2;
use super::likelihood::{correlation, factorise, log_posterior, mean_constant};
use super::linalg::{lower_inverse, lower_matvec, lower_tr_matvec};
use super::optimize::{minimize_box, BoxOptions, Termination};
use super::{GpError, GpSettings};

/// Hyperparameters in the caller's units: enough, with the training data and the settings,
/// to rebuild the GP exactly ([`Gp::from_parts`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GpHyperparameters {
    /// One lengthscale per input, in input units.
    pub lengthscales: Vec<f64>,
    /// Signal variance of the latent function, in squared output units.
    pub signal_variance: f64,
    /// Gaussian observation-noise variance, in squared output units (jitter excluded).
    pub noise_variance: f64,
    /// Constant prior mean, in output units.
    pub mean: f64,
}

/// How the marginal-likelihood search went.
#[derive(Debug, Clone, PartialEq)]
pub struct FitReport {
    /// Log marginal likelihood of the training outputs at the chosen hyperparameters, in the
    /// caller's output units.
    pub log_marginal_likelihood: f64,
    /// Starts tried (fixed start + random restarts) and how many ended with a finite value.
    pub starts: usize,
    pub successful_starts: usize,
    /// Objective evaluations over all starts.
    pub evaluations: usize,
    /// How the winning start stopped.
    pub termination: Termination,
}

/// Posterior of the latent function at one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    pub mean: f64,
    /// Variance of the latent function (add [`Gp::noise_variance`] for a new observation).
    pub variance: f64,
}

/// Posterior and its gradients in the input.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictionGradient {
    pub mean: f64,
    pub variance: f64,
    pub d_mean: Vec<f64>,
    pub d_variance: Vec<f64>,
}

/// Leave-one-out prediction of one training output at fixed hyperparameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LooResidual {
    /// `y_i - mu_{-i}(x_i)`.
    pub residual: f64,
    /// Predictive variance of `y_i` (noise included) from the other points.
    pub variance: f64,
}

/// Affine maps between the caller's units and the internal ones.
#[derive(Debug, Clone, PartialEq)]
struct Scaling {
    lo: Vec<f64>,
    span: Vec<f64>,
    y_mean: f64,
    y_sd: f64,
}

impl Scaling {
    fn new(lo: Vec<f64>, span: Vec<f64>, y: &[f64]) -> Self {
        let n = y.len() as f64;
        let y_mean = y.iter().sum::<f64>() / n;
        let var = y.iter().map(|v| (v - y_mean).powi(2)).sum::<f64>() / n;
        let y_sd = if var > 0.0 && var.is_finite() {
            var.sqrt()
        } else {
            1.0
        };
        Scaling {
            lo,
            span,
            y_mean,
            y_sd,
        }
    }
    fn x(&self, x: &[f64]) -> Vec<f64> {
        x.iter()
            .zip(&self.lo)
            .zip(&self.span)
            .map(|((v, l), s)| (v - l) / s)
            .collect()
    }
}

/// A fitted (or reloaded) GP regression model.
#[derive(Debug, Clone)]
pub struct Gp {
    settings: GpSettings,
    x: Vec<Vec<f64>>,
    y: Vec<f64>,
    scaling: Scaling,
    xs: Vec<Vec<f64>>,
    inv_l: Vec<f64>,
    sf2: f64,
    sn2: f64,
    mean_s: f64,
    chol: Cholesky<f64, Dyn>,
    /// `L^-1`, row-major (see [`super::linalg`]).
    l_inv: Vec<f64>,
    alpha: DVector<f64>,
    jitter: f64,
    log_ml_s: f64,
    report: Option<FitReport>,
}

fn check_data(x: &[Vec<f64>], y: &[f64], d: usize) -> Result<(), GpError> {
    if x.is_empty() || x.len() != y.len() {
        return Err(GpError::InvalidData(format!(
            "{} input points and {} outputs (need equal, >= 1)",
            x.len(),
            y.len()
        )));
    }
    if let Some(i) = x
        .iter()
        .position(|p| p.len() != d || p.iter().any(|v| !v.is_finite()))
    {
        return Err(GpError::InvalidData(format!(
            "input point {i} is not {d} finite numbers: {:?}",
            x[i]
        )));
    }
    if let Some(i) = y.iter().position(|v| !v.is_finite()) {
        return Err(GpError::InvalidData(format!(
            "output {i} is not finite: {}",
            y[i]
        )));
    }
    Ok(())
}

impl Gp {
    /// Fits a GP to points `x` (each of `domain.len()` coordinates) and outputs `y` by
    /// maximising the marginal likelihood (times the priors set in `settings`) from one
    /// fixed start and `settings.restarts` random starts drawn from `rng`. `domain` gives the box mapped to the unit box (its
    /// widths set the units of `settings.lengthscale_bounds`).
    pub fn fit(
        settings: &GpSettings,
        domain: &[(f64, f64)],
        x: &[Vec<f64>],
        y: &[f64],
        rng: &mut ChaCha8Rng,
    ) -> Result<Gp, GpError> {
        settings.validate()?;
        let d = domain.len();
        if d == 0
            || domain
                .iter()
                .any(|(l, h)| !(l.is_finite() && h.is_finite() && l < h))
        {
            return Err(GpError::InvalidData(format!(
                "domain {domain:?} needs finite lower < upper in >= 1 dimension"
            )));
        }
        check_data(x, y, d)?;
        let scaling = Scaling::new(
            domain.iter().map(|b| b.0).collect(),
            domain.iter().map(|b| b.1 - b.0).collect(),
            y,
        );
        let xs: Vec<Vec<f64>> = x.iter().map(|p| scaling.x(p)).collect();
        let ys: Vec<f64> = y
            .iter()
            .map(|v| (v - scaling.y_mean) / scaling.y_sd)
            .collect();

        let ln = |b: [f64; 2]| [float::ln(b[0]), float::ln(b[1])];
        let (lb_l, lb_f, lb_n) = (
            ln(settings.lengthscale_bounds),
            ln(settings.signal_variance_bounds),
            ln(settings.noise_variance_bounds),
        );
        let mut lower = vec![lb_l[0]; d];
        let mut upper = vec![lb_l[1]; d];
        lower.extend([lb_f[0], lb_n[0]]);
        upper.extend([lb_f[1], lb_n[1]]);
        // Fixed start, then random starts in the typical part of the box.
        let mut starts = vec![{
            let mut t = vec![float::ln(0.3f64); d];
            t.extend([0.0, float::ln(1e-3f64)]);
            t
        }];
        let narrow =
            |lo: f64, hi: f64, b: [f64; 2]| (lo.max(b[0]).min(b[1]), hi.min(b[1]).max(b[0]));
        let rl = narrow(float::ln(0.05f64), float::ln(2.0f64), lb_l);
        let rf = narrow(float::ln(0.2f64), float::ln(5.0f64), lb_f);
        let rn = narrow(lb_n[0], float::ln(0.1f64), lb_n);
        for _ in 0..settings.restarts {
            let mut t: Vec<f64> = (0..d)
                .map(|_| rl.0 + (rl.1 - rl.0) * rng.random::<f64>())
                .collect();
            t.push(rf.0 + (rf.1 - rf.0) * rng.random::<f64>());
            t.push(rn.0 + (rn.1 - rn.0) * rng.random::<f64>());
            starts.push(t);
        }
        let opts = BoxOptions {
            max_iterations: settings.max_iterations,
            gradient_tolerance: 1e-4,
            value_tolerance: 1e-8,
        };
        let mut best: Option<(Vec<f64>, f64, Termination)> = None;
        let (mut evaluations, mut successful) = (0, 0);
        for s in &starts {
            let objective = |t: &[f64], g: &mut [f64]| match log_posterior(settings, &xs, &ys, t) {
                Ok(v) => {
                    for (gi, vi) in g.iter_mut().zip(&v.gradient) {
                        *gi = -vi;
                    }
                    -v.value
                }
                Err(_) => f64::INFINITY,
            };
            let m = minimize_box(objective, s, &lower, &upper, &opts);
            evaluations += m.evaluations;
            if m.value.is_finite() {
                successful += 1;
                if best.as_ref().is_none_or(|b| m.value < b.1) {
                    best = Some((m.x, m.value, m.termination));
                }
            }
        }
        let (theta, _, termination) =
            best.ok_or(GpError::NotPositiveDefinite { jitter: f64::NAN })?;
        let mut gp = Gp::build(
            settings.clone(),
            x.to_vec(),
            y.to_vec(),
            scaling,
            xs,
            &theta,
            None,
        )?;
        gp.report = Some(FitReport {
            log_marginal_likelihood: gp.log_marginal_likelihood(),
            starts: starts.len(),
            successful_starts: successful,
            evaluations,
            termination,
        });
        Ok(gp)
    }

    /// Rebuilds a GP from its training data and hyperparameters, without fitting. Predictions
    /// equal those of the GP the hyperparameters came from (up to rounding).
    pub fn from_parts(
        settings: &GpSettings,
        x: &[Vec<f64>],
        y: &[f64],
        hyper: &GpHyperparameters,
    ) -> Result<Gp, GpError> {
        settings.validate()?;
        let d = hyper.lengthscales.len();
        check_data(x, y, d)?;
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if d == 0
            || hyper.lengthscales.iter().any(|&l| !positive(l))
            || !positive(hyper.signal_variance)
            || !(hyper.noise_variance.is_finite() && hyper.noise_variance >= 0.0)
            || !hyper.mean.is_finite()
        {
            return Err(GpError::InvalidData(format!(
                "hyperparameters need positive lengthscales and variances: {hyper:?}"
            )));
        }
        let mut lo = vec![f64::INFINITY; d];
        let mut hi = vec![f64::NEG_INFINITY; d];
        for p in x {
            for i in 0..d {
                lo[i] = lo[i].min(p[i]);
                hi[i] = hi[i].max(p[i]);
            }
        }
        let span: Vec<f64> = lo
            .iter()
            .zip(&hi)
            .map(|(l, h)| if h > l { h - l } else { 1.0 })
            .collect();
        let scaling = Scaling::new(lo, span, y);
        let xs: Vec<Vec<f64>> = x.iter().map(|p| scaling.x(p)).collect();
        let y2 = scaling.y_sd * scaling.y_sd;
        let mut theta: Vec<f64> = hyper
            .lengthscales
            .iter()
            .zip(&scaling.span)
            .map(|(l, s)| float::ln(l / s))
            .collect();
        theta.push(float::ln(hyper.signal_variance / y2));
        theta.push(float::ln(hyper.noise_variance / y2));
        let mean_s = (hyper.mean - scaling.y_mean) / scaling.y_sd;
        Gp::build(
            settings.clone(),
            x.to_vec(),
            y.to_vec(),
            scaling,
            xs,
            &theta,
            Some(mean_s),
        )
    }

    /// Factorises at `theta` (internal units); the mean is `mean_s`, or its GLS value.
    fn build(
        settings: GpSettings,
        x: Vec<Vec<f64>>,
        y: Vec<f64>,
        scaling: Scaling,
        xs: Vec<Vec<f64>>,
        theta: &[f64],
        mean_s: Option<f64>,
    ) -> Result<Gp, GpError> {
        let d = theta.len() - 2;
        let inv_l: Vec<f64> = theta[..d].iter().map(|t| float::exp(-t)).collect();
        let (sf2, sn2) = (float::exp(theta[d]), float::exp(theta[d + 1]));
        let f = factorise(&correlation(settings.kernel, &xs, &inv_l), sf2, sn2)?;
        let ys = DVector::from_iterator(
            y.len(),
            y.iter().map(|v| (v - scaling.y_mean) / scaling.y_sd),
        );
        let mean_s = mean_s.unwrap_or_else(|| mean_constant(settings.mean, &f.chol, &ys));
        let r = ys.add_scalar(-mean_s);
        let alpha = f.chol.solve(&r);
        let n = y.len() as f64;
        let log_det: f64 = 2.0
            * f.chol
                .l_dirty()
                .diagonal()
                .iter()
                .map(|&v| float::ln(v))
                .sum::<f64>();
        let log_ml_s =
            -0.5 * r.dot(&alpha) - 0.5 * log_det - 0.5 * n * float::ln(2.0 * std::f64::consts::PI);
        Ok(Gp {
            settings,
            x,
            y,
            scaling,
            xs,
            inv_l,
            sf2,
            sn2,
            mean_s,
            l_inv: lower_inverse(f.chol.l_dirty()),
            chol: f.chol,
            alpha,
            jitter: f.jitter,
            log_ml_s,
            report: None,
        })
    }

    /// Hyperparameters in the caller's units (see [`GpHyperparameters`]).
    pub fn hyperparameters(&self) -> GpHyperparameters {
        let s = &self.scaling;
        GpHyperparameters {
            lengthscales: self
                .inv_l
                .iter()
                .zip(&s.span)
                .map(|(il, sp)| sp / il)
                .collect(),
            signal_variance: self.sf2 * s.y_sd * s.y_sd,
            noise_variance: self.sn2 * s.y_sd * s.y_sd,
            mean: s.y_mean + s.y_sd * self.mean_s,
        }
    }

    /// Settings the GP was built with.
    pub fn settings(&self) -> &GpSettings {
        &self.settings
    }
    /// Training inputs.
    pub fn x(&self) -> &[Vec<f64>] {
        &self.x
    }
    /// Training outputs.
    pub fn y(&self) -> &[f64] {
        &self.y
    }
    /// Number of input dimensions.
    pub fn dim(&self) -> usize {
        self.inv_l.len()
    }
    /// Observation-noise variance in squared output units.
    pub fn noise_variance(&self) -> f64 {
        self.sn2 * self.scaling.y_sd * self.scaling.y_sd
    }
    /// Jitter added to the diagonal (internal units) to make the Cholesky factor exist.
    pub fn jitter(&self) -> f64 {
        self.jitter
    }
    /// Log marginal likelihood of the training outputs, in the caller's output units.
    pub fn log_marginal_likelihood(&self) -> f64 {
        self.log_ml_s - self.y.len() as f64 * float::ln(self.scaling.y_sd)
    }
    /// The fit's report (`None` for a GP rebuilt by [`Gp::from_parts`]).
    pub fn fit_report(&self) -> Option<&FitReport> {
        self.report.as_ref()
    }

    /// Cross-covariances (internal units) with the training points, and their slopes in r2.
    fn cross(&self, xs: &[f64]) -> (DVector<f64>, Vec<f64>) {
        let n = self.xs.len();
        let mut k = DVector::zeros(n);
        let mut slope = vec![0.0; n];
        for a in 0..n {
            let (c, s) =
                self.settings
                    .kernel
                    .value_and_slope(scaled_r2(xs, &self.xs[a], &self.inv_l));
            k[a] = self.sf2 * c;
            slope[a] = self.sf2 * s;
        }
        (k, slope)
    }

    /// Posterior mean and latent variance at `x` (must have [`Gp::dim`] coordinates).
    pub fn predict(&self, x: &[f64]) -> Prediction {
        assert_eq!(x.len(), self.dim(), "point of the wrong dimension");
        let xs = self.scaling.x(x);
        let (k, _) = self.cross(&xs);
        let mean_s = self.mean_s + k.dot(&self.alpha);
        let n = self.xs.len();
        let v = lower_matvec(&self.l_inv, n, k.as_slice());
        let var_s = (self.sf2 - v.iter().map(|a| a * a).sum::<f64>()).max(0.0);
        let s = &self.scaling;
        Prediction {
            mean: s.y_mean + s.y_sd * mean_s,
            variance: var_s * s.y_sd * s.y_sd,
        }
    }

    /// Posterior mean and latent variance at `x` with their gradients in `x`.
    pub fn predict_gradient(&self, x: &[f64]) -> PredictionGradient {
        assert_eq!(x.len(), self.dim(), "point of the wrong dimension");
        let xs = self.scaling.x(x);
        let (k, slope) = self.cross(&xs);
        let d = xs.len();
        let n = self.xs.len();
        let v = lower_matvec(&self.l_inv, n, k.as_slice());
        let w = lower_tr_matvec(&self.l_inv, n, &v);
        let var_raw = self.sf2 - v.iter().map(|a| a * a).sum::<f64>();
        let mut d_mean = vec![0.0; d];
        let mut d_var = vec![0.0; d];
        for (a, p) in self.xs.iter().enumerate() {
            for i in 0..d {
                // dk_a/dx_i (internal units) = slope * 2 (x_i - x_ai) / l_i^2.
                let dk = slope[a] * 2.0 * (xs[i] - p[i]) * self.inv_l[i] * self.inv_l[i];
                d_mean[i] += dk * self.alpha[a];
                d_var[i] -= 2.0 * dk * w[a];
            }
        }
        let s = &self.scaling;
        let y2 = s.y_sd * s.y_sd;
        let clipped = var_raw <= 0.0;
        for i in 0..d {
            d_mean[i] *= s.y_sd / s.span[i];
            d_var[i] = if clipped {
                0.0
            } else {
                d_var[i] * y2 / s.span[i]
            };
        }
        PredictionGradient {
            mean: s.y_mean + s.y_sd * (self.mean_s + k.dot(&self.alpha)),
            variance: var_raw.max(0.0) * y2,
            d_mean,
            d_variance: d_var,
        }
    }

    /// Closed-form leave-one-out residuals at the current hyperparameters (mean included):
    /// `y_i - mu_{-i} = [K^-1 r]_i / [K^-1]_ii`, variance `1 / [K^-1]_ii`.
    pub fn loo_residuals(&self) -> Vec<LooResidual> {
        let kinv = self.chol.inverse();
        let s = &self.scaling;
        (0..self.y.len())
            .map(|i| {
                let kii = kinv[(i, i)];
                LooResidual {
                    residual: self.alpha[i] / kii * s.y_sd,
                    variance: s.y_sd * s.y_sd / kii,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::{Kernel, MeanKind};
    use nalgebra::DMatrix;
    use rand::SeedableRng;

    fn normal(rng: &mut ChaCha8Rng) -> f64 {
        let u1: f64 = 1.0 - rng.random::<f64>();
        let u2: f64 = rng.random::<f64>();
        (-2.0 * float::ln(u1)).sqrt() * float::cos(2.0 * std::f64::consts::PI * u2)
    }

    fn points(n: usize, domain: &[(f64, f64)], rng: &mut ChaCha8Rng) -> Vec<Vec<f64>> {
        (0..n)
            .map(|_| {
                domain
                    .iter()
                    .map(|(l, h)| l + (h - l) * rng.random::<f64>())
                    .collect()
            })
            .collect()
    }

    fn branin(x: &[f64]) -> f64 {
        let pi = std::f64::consts::PI;
        let (b, c, t) = (5.1 / (4.0 * pi * pi), 5.0 / pi, 1.0 / (8.0 * pi));
        (x[1] - b * x[0] * x[0] + c * x[0] - 6.0).powi(2)
            + 10.0 * (1.0 - t) * float::cos(x[0])
            + 10.0
    }

    const BRANIN_BOX: [(f64, f64); 2] = [(-5.0, 10.0), (0.0, 15.0)];

    #[test]
    fn noise_free_gp_interpolates_its_training_targets() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let x = points(15, &BRANIN_BOX, &mut rng);
        let y: Vec<f64> = x.iter().map(|p| branin(p)).collect();
        for kernel in [Kernel::Matern52, Kernel::SquaredExponential] {
            let settings = GpSettings {
                kernel,
                ..GpSettings::default()
            };
            let hyper = GpHyperparameters {
                lengthscales: vec![4.0, 6.0],
                signal_variance: 5000.0,
                noise_variance: 0.0,
                mean: 50.0,
            };
            let gp = Gp::from_parts(&settings, &x, &y, &hyper).unwrap();
            for (p, &v) in x.iter().zip(&y) {
                let pr = gp.predict(p);
                assert!(
                    (pr.mean - v).abs() < 1e-5 * (1.0 + v.abs()),
                    "{kernel:?}: {} vs {v}",
                    pr.mean
                );
                assert!(
                    pr.variance < 1e-5 * hyper.signal_variance,
                    "{kernel:?}: variance {}",
                    pr.variance
                );
            }
        }
    }

    #[test]
    fn one_dimensional_two_point_posterior_matches_the_hand_computation() {
        // SE kernel, l = 1, sf2 = 1, sn2 = 0.1, mean 0.5; data (0, 1), (1, -1); x* = 0.25.
        let x = vec![vec![0.0], vec![1.0]];
        let y = [1.0, -1.0];
        let hyper = GpHyperparameters {
            lengthscales: vec![1.0],
            signal_variance: 1.0,
            noise_variance: 0.1,
            mean: 0.5,
        };
        let settings = GpSettings {
            kernel: Kernel::SquaredExponential,
            ..GpSettings::default()
        };
        let gp = Gp::from_parts(&settings, &x, &y, &hyper).unwrap();
        let (k11, k12) = (1.1, float::exp(-0.5f64));
        let det = k11 * k11 - k12 * k12;
        let (ka, kb) = (
            float::exp(-0.25f64 * 0.25 / 2.0),
            float::exp(-0.75f64 * 0.75 / 2.0),
        );
        let (ra, rb) = (1.0 - 0.5, -1.0 - 0.5);
        // K^-1 = [[k11, -k12], [-k12, k11]] / det.
        let (aa, ab) = ((k11 * ra - k12 * rb) / det, (-k12 * ra + k11 * rb) / det);
        let mean = 0.5 + ka * aa + kb * ab;
        let var = 1.0 - (ka * (k11 * ka - k12 * kb) + kb * (-k12 * ka + k11 * kb)) / det;
        let p = gp.predict(&[0.25]);
        assert!((p.mean - mean).abs() < 1e-12, "{} vs {mean}", p.mean);
        assert!((p.variance - var).abs() < 1e-12, "{} vs {var}", p.variance);
    }

    #[test]
    fn posterior_gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let x = points(12, &BRANIN_BOX, &mut rng);
        let y: Vec<f64> = x.iter().map(|p| branin(p)).collect();
        for kernel in [Kernel::Matern52, Kernel::SquaredExponential] {
            let settings = GpSettings {
                kernel,
                ..GpSettings::default()
            };
            let gp = Gp::fit(&settings, &BRANIN_BOX, &x, &y, &mut rng).unwrap();
            for p in points(5, &BRANIN_BOX, &mut rng) {
                let g = gp.predict_gradient(&p);
                let pr = gp.predict(&p);
                assert!((g.mean - pr.mean).abs() < 1e-9 * (1.0 + pr.mean.abs()));
                assert!((g.variance - pr.variance).abs() < 1e-9 * (1.0 + pr.variance));
                for i in 0..2 {
                    let h = 1e-5;
                    let (mut a, mut b) = (p.clone(), p.clone());
                    a[i] += h;
                    b[i] -= h;
                    let (pa, pb) = (gp.predict(&a), gp.predict(&b));
                    let fm = (pa.mean - pb.mean) / (2.0 * h);
                    let fv = (pa.variance - pb.variance) / (2.0 * h);
                    assert!(
                        (fm - g.d_mean[i]).abs() < 1e-4 * (1.0 + fm.abs()),
                        "{kernel:?} dmean {fm} vs {}",
                        g.d_mean[i]
                    );
                    assert!(
                        (fv - g.d_variance[i]).abs() < 1e-4 * (1.0 + fv.abs()),
                        "{kernel:?} dvar {fv} vs {}",
                        g.d_variance[i]
                    );
                }
            }
        }
    }

    #[test]
    fn loo_residuals_equal_explicit_refits_without_each_point() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let x = points(10, &BRANIN_BOX, &mut rng);
        let y: Vec<f64> = x.iter().map(|p| branin(p) + normal(&mut rng)).collect();
        let gp = Gp::fit(&GpSettings::default(), &BRANIN_BOX, &x, &y, &mut rng).unwrap();
        let hyper = gp.hyperparameters();
        let loo = gp.loo_residuals();
        for i in 0..x.len() {
            let (xi, yi): (Vec<_>, Vec<_>) = x
                .iter()
                .cloned()
                .zip(y.iter().copied())
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, p)| p)
                .unzip();
            let refit = Gp::from_parts(&GpSettings::default(), &xi, &yi, &hyper).unwrap();
            let p = refit.predict(&x[i]);
            let (res, var) = (y[i] - p.mean, p.variance + hyper.noise_variance);
            assert!(
                (loo[i].residual - res).abs() < 1e-6 * (1.0 + res.abs()),
                "point {i}: {} vs {res}",
                loo[i].residual
            );
            assert!(
                (loo[i].variance - var).abs() < 1e-6 * var,
                "point {i}: {} vs {var}",
                loo[i].variance
            );
        }
    }

    #[test]
    fn reloading_from_parts_reproduces_the_fitted_posterior() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let x = points(20, &BRANIN_BOX, &mut rng);
        let y: Vec<f64> = x.iter().map(|p| branin(p)).collect();
        let gp = Gp::fit(&GpSettings::default(), &BRANIN_BOX, &x, &y, &mut rng).unwrap();
        let json = serde_json::to_string(&gp.hyperparameters()).unwrap();
        let hyper: GpHyperparameters = serde_json::from_str(&json).unwrap();
        let re = Gp::from_parts(&GpSettings::default(), &x, &y, &hyper).unwrap();
        assert!(
            (re.log_marginal_likelihood() - gp.log_marginal_likelihood()).abs()
                < 1e-8 * gp.log_marginal_likelihood().abs()
        );
        for p in points(10, &BRANIN_BOX, &mut rng) {
            let (a, b) = (gp.predict(&p), re.predict(&p));
            assert!(
                (a.mean - b.mean).abs() < 1e-8 * (1.0 + a.mean.abs()),
                "{a:?} {b:?}"
            );
            assert!(
                (a.variance - b.variance).abs() < 1e-6 * (1e-6 + a.variance),
                "{a:?} {b:?}"
            );
        }
    }

    #[test]
    fn recovers_the_hyperparameters_of_samples_from_a_known_gp() {
        let domain = [(0.0, 2.0), (-1.0, 1.0)];
        let truth = GpHyperparameters {
            lengthscales: vec![0.3, 0.8],
            signal_variance: 4.0,
            noise_variance: 0.01,
            mean: 3.0,
        };
        let n = 150;
        let mut fits = Vec::new();
        for seed in 0..3 {
            let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
            let x = points(n, &domain, &mut rng);
            let mut k = DMatrix::zeros(n, n);
            for a in 0..n {
                for b in 0..n {
                    let r2: f64 = (0..2)
                        .map(|i| ((x[a][i] - x[b][i]) / truth.lengthscales[i]).powi(2))
                        .sum();
                    k[(a, b)] = truth.signal_variance * Kernel::Matern52.value_and_slope(r2).0;
                }
                k[(a, a)] += truth.noise_variance;
            }
            let l = Cholesky::new(k).unwrap().unpack();
            let z = DVector::from_iterator(n, (0..n).map(|_| normal(&mut rng)));
            let y: Vec<f64> = (l * z).iter().map(|v| v + truth.mean).collect();
            let settings = GpSettings {
                mean: MeanKind::Constant,
                restarts: 2,
                ..GpSettings::default()
            };
            fits.push(
                Gp::fit(&settings, &domain, &x, &y, &mut rng)
                    .unwrap()
                    .hyperparameters(),
            );
        }
        let within = |est: f64, t: f64, factor: f64| est / t < factor && t / est < factor;
        for h in &fits {
            assert!(
                within(h.lengthscales[0], 0.3, 1.5) && within(h.lengthscales[1], 0.8, 1.5),
                "{h:?}"
            );
            assert!(within(h.signal_variance, 4.0, 3.0), "{h:?}");
            assert!(within(h.noise_variance, 0.01, 2.0), "{h:?}");
        }
    }

    #[test]
    fn priors_pull_the_fit_towards_their_means_and_none_leaves_it_alone() {
        use crate::gp::LogNormalPrior;
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let x = points(15, &BRANIN_BOX, &mut rng);
        let y: Vec<f64> = x.iter().map(|p| branin(p) + normal(&mut rng)).collect();
        let fit = |s: &GpSettings| {
            Gp::fit(s, &BRANIN_BOX, &x, &y, &mut ChaCha8Rng::seed_from_u64(9))
                .unwrap()
                .hyperparameters()
        };
        let free = fit(&GpSettings::default());
        // A tight prior (sd 0.01 in ln) at lengthscale 0.5 of the box (7.5 input units) and
        // noise 1e-2 of the output variance holds them there, whatever the data say.
        let tight = fit(&GpSettings {
            lengthscale_prior: Some(LogNormalPrior {
                mean: float::ln(0.5f64),
                sd: 0.01,
            }),
            noise_variance_prior: Some(LogNormalPrior {
                mean: float::ln(1e-2f64),
                sd: 0.01,
            }),
            ..GpSettings::default()
        });
        let y_var = {
            let m = y.iter().sum::<f64>() / y.len() as f64;
            y.iter().map(|v| (v - m).powi(2)).sum::<f64>() / y.len() as f64
        };
        for l in &tight.lengthscales {
            assert!((l / 7.5 - 1.0).abs() < 0.05, "{tight:?} vs free {free:?}");
        }
        assert!(
            (tight.noise_variance / (1e-2 * y_var) - 1.0).abs() < 0.05,
            "{tight:?}"
        );
        assert!(free
            .lengthscales
            .iter()
            .all(|l| (l / 7.5 - 1.0).abs() > 0.1));
    }

    #[test]
    fn bad_inputs_are_errors_not_panics() {
        let s = GpSettings::default();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert!(Gp::fit(&s, &[(0.0, 1.0)], &[], &[], &mut rng).is_err());
        assert!(Gp::fit(&s, &[(0.0, 1.0)], &[vec![0.5]], &[f64::NAN], &mut rng).is_err());
        assert!(Gp::fit(&s, &[(1.0, 0.0)], &[vec![0.5]], &[1.0], &mut rng).is_err());
        assert!(Gp::fit(&s, &[(0.0, 1.0)], &[vec![0.5, 0.1]], &[1.0], &mut rng).is_err());
        let h = GpHyperparameters {
            lengthscales: vec![-1.0],
            signal_variance: 1.0,
            noise_variance: 0.1,
            mean: 0.0,
        };
        assert!(Gp::from_parts(&s, &[vec![0.5]], &[1.0], &h).is_err());
        // A single point is a valid (if uninformative) data set.
        let gp = Gp::fit(&s, &[(0.0, 1.0)], &[vec![0.5]], &[2.0], &mut rng).unwrap();
        assert!((gp.predict(&[0.5]).mean - 2.0).abs() < 1e-3);
    }
}
