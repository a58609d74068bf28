//! Bayesian optimisation of an expensive, noisy function over a box (SPEC sec. 7.2):
//! `j_init` seeded random points, then `j_max` points each maximising Expected Improvement
//! (paper eq. 13) under a GP refit at every step.
//!
//! [`Bo`] is an ask/tell state machine over serialisable state; every random draw comes from
//! a `ChaCha8Rng` keyed by (seed, iteration), so a run rebuilt from its recorded (x, y)
//! pairs proposes exactly what the uninterrupted run would have. Pure: no IO, no clock.
pub mod acquisition;
pub mod benchmark;
mod halton;
mod settings;
mod state;
pub mod warp;

pub use halton::ScrambledHalton;
pub use settings::{
    BoSettings, Incumbent, InitialDesign, OutputWarping, ReturnRule, WarpSelection,
};
pub use state::{BestPoint, Bo, IterationRecord, Observation, Phase};

use crate::gp::GpError;

/// Errors of a BO run: bad settings or calls, or a GP that could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BoError {
    /// A setting is out of its allowed range.
    #[error("BO setting `{field}` = {value}: {allowed}")]
    InvalidSetting {
        field: &'static str,
        value: String,
        allowed: &'static str,
    },
    /// The search box is empty, non-finite or of an unsupported dimension.
    #[error("invalid BO bounds {0}")]
    InvalidBounds(String),
    /// `tell` got a point outside the box, of the wrong length, or a non-finite value.
    #[error("invalid observation: {0}")]
    InvalidObservation(String),
    /// `ask` after the budget of `j_init + j_max` evaluations was used.
    #[error("the BO run is done ({0} evaluations)")]
    Done(usize),
    /// `best` before any observation.
    #[error("no observations yet")]
    NoObservations,
    /// The surrogate GP could not be fitted.
    #[error("GP surrogate: {0}")]
    Gp(#[from] GpError),
}
