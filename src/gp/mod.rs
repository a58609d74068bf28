//! Gaussian-process regression on nalgebra, small and careful: the surrogate model of the
//! BO stage (SPEC sec. 7.2: Matern 5/2, ARD, constant mean, Gaussian noise, hyperparameters
//! refit by marginal likelihood) and the regression of the GP-map stage (SPEC sec. 7.3).
//!
//! Inputs are scaled to the unit box of a caller-given domain and outputs standardised
//! internally; hyperparameters are reported and reloaded in the caller's original units
//! ([`GpHyperparameters`]), so a fitted GP is rebuilt from its training data and
//! hyperparameters alone ([`Gp::from_parts`]), without refitting.
//!
//! Pure: no IO, no global RNG (the caller passes a seeded `ChaCha8Rng`).
mod kernel;
mod likelihood;
mod linalg;
pub mod optimize;
mod prior;
mod regression;
mod settings;

pub use kernel::Kernel;
pub use likelihood::{log_marginal_likelihood, log_posterior, LikelihoodValue};
pub use prior::log_prior;
pub use regression::{
    FitReport, Gp, GpHyperparameters, LooResidual, Prediction, PredictionGradient,
};
pub use settings::{GpSettings, LogNormalPrior, MeanKind};

/// Errors of GP construction and fitting (bad data or settings, numerical failure).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GpError {
    /// A setting is out of its allowed range.
    #[error("GP setting `{field}` = {value}: {allowed}")]
    InvalidSetting {
        field: &'static str,
        value: String,
        allowed: &'static str,
    },
    /// Training data or hyperparameters have the wrong shape or non-finite values.
    #[error("invalid GP data: {0}")]
    InvalidData(String),
    /// The covariance matrix stayed non-positive-definite after the largest jitter.
    #[error("covariance matrix not positive definite even with jitter {jitter:e}")]
    NotPositiveDefinite { jitter: f64 },
}
