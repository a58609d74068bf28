//! Settings of a GP fit: kernel, prior mean, and the bounds of the marginal-likelihood search.
//! Bounds are in the internal units: lengthscales relative to the unit box of the domain,
//! variances relative to the variance of the standardised outputs.
use serde::{Deserialize, Serialize};

use super::{GpError, Kernel};

/// Prior mean of the GP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MeanKind {
    /// Zero on the standardised scale, i.e. the sample mean of the training outputs.
    Zero,
    /// A constant, estimated by generalised least squares at each hyperparameter value
    /// (the marginal likelihood is maximised over it in closed form).
    Constant,
}

/// Normal prior on the logarithm of a positive hyperparameter `v`: `ln v ~ N(mean, sd^2)`
/// (a log-normal prior on `v`). Its log density in `ln v`, added to the log marginal
/// likelihood, makes the fit a maximum a posteriori one ([`super::log_prior`]).
///
/// GPyTorch evaluates a log-normal density in `v` itself (the `-ln v` Jacobian included)
/// while optimising over an unconstrained transform of `v`; at the mode this is the same as
/// this prior with `mean` lowered by `sd^2`. BoTorch's default lengthscale prior
/// `LogNormal(sqrt2 + ln(d) / 2, sqrt3)` is therefore `mean = sqrt2 + ln(d) / 2 - 3`,
/// `sd = sqrt3` here.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogNormalPrior {
    /// Mean of `ln v` (internal units: unit box for lengthscales, standardised outputs for
    /// variances).
    pub mean: f64,
    /// Standard deviation of `ln v`.
    pub sd: f64,
}

/// GP regression settings. Defaults: Matern 5/2 ARD, constant mean, lengthscales in
/// [0.01, 20] (unit box), signal variance in [0.05, 20], noise variance in [1e-6, 1]
/// (standardised outputs), no hyperparameter priors (maximum marginal likelihood), 1 random
/// restart besides one fixed start, 30 quasi-Newton iterations per start (chosen by the BO
/// benchmark: more changed nothing measurable).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GpSettings {
    /// Covariance function (ARD: one lengthscale per input).
    pub kernel: Kernel,
    /// Prior mean.
    pub mean: MeanKind,
    /// [lower, upper] of every lengthscale, in units of the domain's width (unit box).
    pub lengthscale_bounds: [f64; 2],
    /// [lower, upper] of the signal variance, in units of the output variance.
    pub signal_variance_bounds: [f64; 2],
    /// [lower, upper] of the noise variance, in units of the output variance.
    pub noise_variance_bounds: [f64; 2],
    /// Prior on every lengthscale (unit box); `None`: flat within the bounds.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lengthscale_prior: Option<LogNormalPrior>,
    /// Prior on the signal variance (standardised outputs); `None`: flat within the bounds.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub signal_variance_prior: Option<LogNormalPrior>,
    /// Prior on the noise variance (standardised outputs); `None`: flat within the bounds.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub noise_variance_prior: Option<LogNormalPrior>,
    /// Random starts of the marginal-likelihood search, besides the fixed start.
    pub restarts: usize,
    /// Iteration limit of each quasi-Newton search.
    pub max_iterations: usize,
}

impl Default for GpSettings {
    fn default() -> Self {
        GpSettings {
            kernel: Kernel::Matern52,
            mean: MeanKind::Constant,
            lengthscale_bounds: [0.01, 20.0],
            signal_variance_bounds: [0.05, 20.0],
            noise_variance_bounds: [1e-6, 1.0],
            lengthscale_prior: None,
            signal_variance_prior: None,
            noise_variance_prior: None,
            restarts: 1,
            max_iterations: 30,
        }
    }
}

fn check_bounds(
    field: &'static str,
    b: [f64; 2],
    min: f64,
    max: f64,
    allowed: &'static str,
) -> Result<(), GpError> {
    if !(b[0].is_finite() && b[1].is_finite() && b[0] >= min && b[1] <= max && b[0] <= b[1]) {
        return Err(GpError::InvalidSetting {
            field,
            value: format!("{b:?}"),
            allowed,
        });
    }
    Ok(())
}

fn check_prior(field: &'static str, p: Option<LogNormalPrior>) -> Result<(), GpError> {
    match p {
        Some(LogNormalPrior { mean, sd })
            if !(mean.is_finite()
                && (-50.0..=50.0).contains(&mean)
                && sd.is_finite()
                && sd > 0.0
                && sd <= 100.0) =>
        {
            Err(GpError::InvalidSetting {
                field,
                value: format!("{p:?}"),
                allowed: "need -50 <= mean <= 50 and 0 < sd <= 100",
            })
        }
        _ => Ok(()),
    }
}

impl GpSettings {
    /// Checks every field against its allowed range; the error names the field.
    pub fn validate(&self) -> Result<(), GpError> {
        check_bounds(
            "lengthscale_bounds",
            self.lengthscale_bounds,
            1e-6,
            1e6,
            "need 1e-6 <= lower <= upper <= 1e6",
        )?;
        check_bounds(
            "signal_variance_bounds",
            self.signal_variance_bounds,
            1e-8,
            1e8,
            "need 1e-8 <= lower <= upper <= 1e8",
        )?;
        check_bounds(
            "noise_variance_bounds",
            self.noise_variance_bounds,
            1e-12,
            1e4,
            "need 1e-12 <= lower <= upper <= 1e4",
        )?;
        check_prior("lengthscale_prior", self.lengthscale_prior)?;
        check_prior("signal_variance_prior", self.signal_variance_prior)?;
        check_prior("noise_variance_prior", self.noise_variance_prior)?;
        if self.restarts > 1000 {
            return Err(GpError::InvalidSetting {
                field: "restarts",
                value: self.restarts.to_string(),
                allowed: "need 0..=1000",
            });
        }
        if self.max_iterations == 0 || self.max_iterations > 100_000 {
            return Err(GpError::InvalidSetting {
                field: "max_iterations",
                value: self.max_iterations.to_string(),
                allowed: "need 1..=100000",
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_fields_are_named() {
        GpSettings::default().validate().unwrap();
        let s = GpSettings {
            noise_variance_bounds: [1.0, 0.1],
            ..GpSettings::default()
        };
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("noise_variance_bounds"), "{e}");
        let s = GpSettings {
            max_iterations: 0,
            ..GpSettings::default()
        };
        assert!(s
            .validate()
            .unwrap_err()
            .to_string()
            .contains("max_iterations"));
        for sd in [0.0, f64::NAN, 1e3] {
            let s = GpSettings {
                noise_variance_prior: Some(LogNormalPrior { mean: -4.0, sd }),
                ..GpSettings::default()
            };
            let e = s.validate().unwrap_err().to_string();
            assert!(
                e.contains("noise_variance_prior") && e.contains("sd"),
                "{e}"
            );
        }
        let s = GpSettings {
            lengthscale_prior: Some(LogNormalPrior {
                mean: f64::INFINITY,
                sd: 1.0,
            }),
            ..GpSettings::default()
        };
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("lengthscale_prior"), "{e}");
    }

    #[test]
    fn unknown_keys_are_rejected_and_defaults_fill_in() {
        let s: GpSettings = serde_json::from_str(r#"{"kernel":"squared_exponential"}"#).unwrap();
        assert_eq!(s.kernel, Kernel::SquaredExponential);
        assert_eq!(s.restarts, GpSettings::default().restarts);
        assert!(serde_json::from_str::<GpSettings>(r#"{"kernal":"matern52"}"#).is_err());
        // Unset priors are not serialised (settings hashes of older configurations stay).
        assert!(!serde_json::to_string(&GpSettings::default())
            .unwrap()
            .contains("prior"));
        let s: GpSettings =
            serde_json::from_str(r#"{"lengthscale_prior":{"mean":-1.2,"sd":1.7}}"#).unwrap();
        assert_eq!(
            s.lengthscale_prior,
            Some(LogNormalPrior {
                mean: -1.2,
                sd: 1.7
            })
        );
        assert!(serde_json::from_str::<GpSettings>(
            r#"{"noise_variance_prior":{"mean":-4,"sd":1,"scale":2}}"#
        )
        .is_err());
    }
}
