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

/// BO settings (SPEC sec. 7.2). Defaults: 5 uniform initial points + 25 steps on a Matern
/// 5/2 ARD GP; docs/tuning.md records how the other defaults were chosen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BoSettings {
    /// Initial (random) evaluations (>= 1; default 5).
    pub j_init: usize,
    /// Evaluations chosen by the acquisition after the initial ones (default 25).
    pub j_max: usize,
    /// How the initial points are drawn (default `uniform`).
    pub initial_design: InitialDesign,
    /// Surrogate model, refit at every step (default: the GP defaults, no hyperparameter
    /// priors).
    pub gp: GpSettings,
    /// Transform of the observations the GP is fitted to (default `auto`).
    pub output_warping: OutputWarping,
    /// Criterion of the `auto` warping (default `evidence`).
    pub warp_selection: WarpSelection,
    /// Warps `auto` chooses among (default: none, yeo_johnson, power_transform).
    pub auto_warps: Vec<OutputWarping>,
    /// Log-evidence (nats) a warped GP must beat the unwarped one by under `auto` (default 0).
    pub warp_penalty: f64,
    /// Further log-evidence (nats) a Box-Cox warp must beat the other candidates by (default
    /// 20).
    pub box_cox_penalty: f64,
    /// Smallest power of the Yeo-Johnson and Box-Cox warps, searched up to 2 (default 0: a
    /// logarithm at most).
    pub warp_lambda_min: f64,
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
    /// Extra candidates drawn around the best evaluated points (trust-region style, as in
    /// TuRBO / BoTorch's local raw samples).
    pub local_candidates: usize,
    /// Evaluated points (lowest posterior mean first) the local candidates are centred on.
    pub local_centres: usize,
    /// [smallest, largest] standard deviation of the local perturbations (unit box).
    pub local_sd: [f64; 2],
    /// The last `exploit_steps` acquisition steps minimise the lower confidence bound
    /// `mu - exploit_beta * sigma` instead of maximising EI (0: EI throughout; default 3).
    pub exploit_steps: usize,
    /// Exploration weight of those final steps (0: the posterior mean; default 0.5).
    pub exploit_beta: f64,
    /// Half-width (unit box) of the trust region the final exploitation steps search, around
    /// the evaluated point of lowest posterior mean (0: the whole box; default 0).
    pub exploit_radius: f64,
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
            auto_warps: vec![
                OutputWarping::None,
                OutputWarping::YeoJohnson,
                OutputWarping::PowerTransform,
            ],
            warp_penalty: 0.0,
            box_cox_penalty: 20.0,
            warp_lambda_min: 0.0,
            candidates: 1024,
            refine: 5,
            min_distance: 1e-3,
            incumbent: Incumbent::BestObserved,
            return_rule: ReturnRule::BestPosteriorMean,
            local_candidates: 0,
            local_centres: 1,
            local_sd: [1e-3, 0.1],
            exploit_steps: 3,
            exploit_beta: 0.5,
            exploit_radius: 0.0,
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
        if self.auto_warps.is_empty()
            || self.auto_warps.len() > 8
            || self
                .auto_warps
                .iter()
                .any(|w| matches!(w, OutputWarping::Auto | OutputWarping::NormalScores))
        {
            return Err(BoError::InvalidSetting {
                field: "auto_warps",
                value: format!("{:?}", self.auto_warps),
                allowed: "need 1 to 8 of none, yeo_johnson, power_transform, log_shift",
            });
        }
        if !(self.warp_penalty.is_finite() && (-1e3..=1e3).contains(&self.warp_penalty)) {
            return Err(BoError::InvalidSetting {
                field: "warp_penalty",
                value: self.warp_penalty.to_string(),
                allowed: "need -1000 <= warp_penalty <= 1000",
            });
        }
        if !(self.box_cox_penalty.is_finite() && (-1e3..=1e3).contains(&self.box_cox_penalty)) {
            return Err(BoError::InvalidSetting {
                field: "box_cox_penalty",
                value: self.box_cox_penalty.to_string(),
                allowed: "need -1000 <= box_cox_penalty <= 1000",
            });
        }
        if !(self.warp_lambda_min.is_finite() && (-2.0..=1.9).contains(&self.warp_lambda_min)) {
            return Err(BoError::InvalidSetting {
                field: "warp_lambda_min",
                value: self.warp_lambda_min.to_string(),
                allowed: "need -2 <= warp_lambda_min <= 1.9",
            });
        }
        if self.local_candidates > 1_000_000 {
            return bad(
                "local_candidates",
                self.local_candidates,
                "need 0..=1000000",
            );
        }
        if !(1..=1000).contains(&self.local_centres) {
            return bad("local_centres", self.local_centres, "need 1..=1000");
        }
        let [a, b] = self.local_sd;
        if !(a.is_finite() && b.is_finite() && 0.0 < a && a <= b && b <= 1.0) {
            return Err(BoError::InvalidSetting {
                field: "local_sd",
                value: format!("{:?}", self.local_sd),
                allowed: "need 0 < smallest <= largest <= 1",
            });
        }
        if self.exploit_steps > 100_000 {
            return bad("exploit_steps", self.exploit_steps, "need 0..=100000");
        }
        if !(self.exploit_beta.is_finite() && (0.0..=100.0).contains(&self.exploit_beta)) {
            return Err(BoError::InvalidSetting {
                field: "exploit_beta",
                value: self.exploit_beta.to_string(),
                allowed: "need 0 <= exploit_beta <= 100",
            });
        }
        if !(self.exploit_radius.is_finite() && (0.0..=1.0).contains(&self.exploit_radius)) {
            return Err(BoError::InvalidSetting {
                field: "exploit_radius",
                value: self.exploit_radius.to_string(),
                allowed: "need 0 <= exploit_radius <= 1",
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
