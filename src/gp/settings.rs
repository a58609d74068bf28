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

/// GP regression settings. Defaults: Matern 5/2 ARD, constant mean, lengthscales in
/// [0.01, 20] (unit box), signal variance in [0.05, 20], noise variance in [1e-6, 1]
/// (standardised outputs), 1 random restart besides one fixed start, 30 quasi-Newton
/// iterations per start (chosen by the BO benchmark: more changed nothing measurable).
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
    }

    #[test]
    fn unknown_keys_are_rejected_and_defaults_fill_in() {
        let s: GpSettings = serde_json::from_str(r#"{"kernel":"squared_exponential"}"#).unwrap();
        assert_eq!(s.kernel, Kernel::SquaredExponential);
        assert_eq!(s.restarts, GpSettings::default().restarts);
        assert!(serde_json::from_str::<GpSettings>(r#"{"kernal":"matern52"}"#).is_err());
    }
}
