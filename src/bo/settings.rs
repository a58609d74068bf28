//! Settings of a BO run (SPEC sec. 7.2): budget, initial design, acquisition search, and
//! which point the run reports.
use serde::{Deserialize, Serialize};

use super::BoError;
use crate::gp::GpSettings;

/// How the `j_init` initial points are drawn (from the run's seed).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitialDesign {
    /// Independent uniform points.
    Uniform,
    /// A random Latin hypercube (one point per stratum of every coordinate).
    LatinHypercube,
}

/// The value Expected Improvement improves on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Incumbent {
    /// Smallest observed value.
    BestObserved,
    /// Smallest posterior mean among the evaluated points (robust to noise).
    BestPosteriorMean,
}

/// Monotone transform of the observations before the GP fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputWarping {
    /// The GP models the observations as they are.
    None,
    /// Yeo-Johnson power transform fitted at every step ([`super::warp`]).
    YeoJohnson,
    /// HEBO's recipe: Box-Cox of `y / sd(y)` if every observation is positive, else
    /// Yeo-Johnson; power fitted at every step.
    PowerTransform,
    /// At every step, the one of {none, Yeo-Johnson, power transform} under which the GP
    /// gives the observations the highest marginal likelihood (warp Jacobian included).
    Auto,
    /// Shifted logarithm, shift fitted at every step.
    LogShift,
    /// Normal scores of the ranks.
    NormalScores,
}

/// How `auto` warping compares the candidate warps (both in the observations' units, warp
/// Jacobian included).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WarpSelection {
    /// GP marginal likelihood.
    Evidence,
    /// Closed-form leave-one-out log predictive density.
    LeaveOneOut,
}

/// Which evaluated point a run reports as its result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReturnRule {
    /// The point with the smallest observed value.
    BestObserved,
    /// The evaluated point with the smallest posterior mean of a GP fitted to all observations.
    BestPosteriorMean,
}

/// BO settings. Defaults: 5 uniform initial points + 25 EI steps (SPEC sec. 7.2), GP
/// defaults (Matern 5/2 ARD, constant mean), output warping chosen by evidence at every step
/// (`auto`), EI on the best observed value, 1024 scrambled-Halton candidates with the best 5
/// (and the incumbent) refined by quasi-Newton on log-EI, no proposal within 1e-3 (unit box)
/// of an evaluated point, and the best posterior mean among evaluated points reported.
/// Warping and return rule were chosen on `mpcbo bench bo` (50 seeds): without warping the
/// median regret on Goldstein-Price is 19.7 (3.4e-3 with), on Six-Hump Camel 0.022 (2.0e-4);
/// the posterior-mean rule cuts the true regret of the reported point on noisy Branin from
/// 0.17 (best observed) to 0.09 and changes the noise-free functions by < 3e-4.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BoSettings {
    /// Initial (random) evaluations.
    pub j_init: usize,
    /// Evaluations chosen by Expected Improvement after the initial ones.
    pub j_max: usize,
    /// How the initial points are drawn.
    pub initial_design: InitialDesign,
    /// Surrogate model, refit at every EI step.
    pub gp: GpSettings,
    /// Transform of the observations the GP is fitted to.
    pub output_warping: OutputWarping,
    /// Criterion of the `auto` warping (on `mpcbo bench bo`, 30 seeds, leave-one-out did
    /// better on Rosenbrock, median regret 0.069 vs 0.18-0.29, and worse on noisy Branin,
    /// 0.049 vs 0.030-0.033).
    pub warp_selection: WarpSelection,
    /// Quasi-random candidates at which log-EI is evaluated.
    pub candidates: usize,
    /// Best candidates (plus the incumbent point) refined by local optimisation of log-EI.
    pub refine: usize,
    /// Smallest distance (in the unit box of the bounds) of a proposal from every evaluated
    /// point; the best acquisition value that keeps it wins.
    pub min_distance: f64,
    /// Value EI improves on.
    pub incumbent: Incumbent,
    /// Point reported by [`super::Bo::best`].
    pub return_rule: ReturnRule,
}

impl Default for BoSettings {
    fn default() -> Self {
        BoSettings {
            j_init: 5,
            j_max: 25,
            initial_design: InitialDesign::Uniform,
            gp: GpSettings::default(),
            output_warping: OutputWarping::Auto,
            warp_selection: WarpSelection::Evidence,
            candidates: 1024,
            refine: 5,
            min_distance: 1e-3,
            incumbent: Incumbent::BestObserved,
            return_rule: ReturnRule::BestPosteriorMean,
        }
    }
}

impl BoSettings {
    /// Checks every field against its allowed range; the error names the field.
    pub fn validate(&self) -> Result<(), BoError> {
        let bad = |field: &'static str, value: usize, allowed: &'static str| {
            Err(BoError::InvalidSetting {
                field,
                value: value.to_string(),
                allowed,
            })
        };
        if !(1..=1000).contains(&self.j_init) {
            return bad("j_init", self.j_init, "need 1..=1000");
        }
        if self.j_max > 100_000 {
            return bad("j_max", self.j_max, "need 0..=100000");
        }
        if !(1..=1_000_000).contains(&self.candidates) {
            return bad("candidates", self.candidates, "need 1..=1000000");
        }
        if self.refine > self.candidates || self.refine > 1000 {
            return bad("refine", self.refine, "need 0..=min(candidates, 1000)");
        }
        if !(0.0..=0.5).contains(&self.min_distance) {
            return Err(BoError::InvalidSetting {
                field: "min_distance",
                value: self.min_distance.to_string(),
                allowed: "need 0 <= min_distance <= 0.5",
            });
        }
        self.gp.validate().map_err(BoError::Gp)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_fields_are_named() {
        BoSettings::default().validate().unwrap();
        let e = BoSettings {
            j_init: 0,
            ..BoSettings::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("j_init"), "{e}");
        let e = BoSettings {
            refine: 2000,
            candidates: 10,
            ..BoSettings::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("refine"), "{e}");
        let s: BoSettings = serde_json::from_str(r#"{"j_max": 3, "gp": {"restarts": 1}}"#).unwrap();
        assert_eq!((s.j_max, s.j_init, s.gp.restarts), (3, 5, 1));
        assert!(serde_json::from_str::<BoSettings>(r#"{"jmax": 3}"#).is_err());
    }
}
