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
/// defaults (Matern 5/2 ARD, constant mean, no hyperparameter priors), output warping chosen
/// by evidence at every step (`auto`) with Box-Cox handicapped by 20 nats, EI on the best
/// observed value, 1024 scrambled-Halton candidates with the best 5 (and the incumbent)
/// refined by quasi-Newton on log-EI, no proposal within 1e-3 (unit box) of an evaluated
/// point, and the best posterior mean among evaluated points reported.
/// The last 3 of the 25 steps minimise the lower confidence bound `mu - 0.5 sigma` and the
/// warp powers are searched in [0, 2] (no warp stronger than a logarithm); on `mpcbo bench
/// bo`, 50 seeds, this moved the median regret from (Branin, Six-Hump, Goldstein-Price, log
/// GP, Rosenbrock, noisy Branin) = (3.7e-4, 2.0e-4, 3.4e-3, 1.4e-3, 0.29, 0.033) to
/// (1.0e-4, 4.3e-4, 5.5e-3, 7.3e-4, 0.17, 0.025), the upper quartile of Goldstein-Price
/// from 0.62 to 0.033; `box_cox_penalty` 20 then brought Rosenbrock to 0.043 (target
/// 0.046; seeds 100..150: 0.19 -> 0.031) with every other function within its target (see
/// the fields' docs); over seeds 0..100 the old defaults missed Rosenbrock (0.20) and noisy
/// Branin (0.036), these meet all six: (2.1e-4, 7.6e-4, 0.010, 9.3e-4, 0.042, 0.030).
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
    /// How the initial points are drawn. (Latin hypercube, 20 seeds, with
    /// `box_cox_penalty` 20: Rosenbrock 0.078, a miss; uniform 0.033.)
    pub initial_design: InitialDesign,
    /// Surrogate model, refit at every EI step. Default: the GP defaults, no hyperparameter
    /// priors. Measured (20 seeds, before `box_cox_penalty`) and not kept: BoTorch's
    /// lengthscale prior (`mean -1.24, sd 1.73` here) left Rosenbrock at 0.22 and moved log
    /// Goldstein-Price from 8.0e-4 to 3.8e-3; the same on `ln l` itself (`mean 1.76`) gave
    /// Rosenbrock 0.20 and noisy Branin 0.036 (miss); BoTorch's noise prior (`mean -5,
    /// sd 1`) raised every noise-free regret (Branin 5.1e-4, Rosenbrock 0.073) and failed
    /// noisy Branin (0.045); both together: Rosenbrock 0.31. Noise priors pulling the noise
    /// down (`mean` -8 to -14, `sd` 2-4) left Rosenbrock at 0.16-0.33. With
    /// `box_cox_penalty` 20 (20 seeds): the lengthscale prior gave Rosenbrock 0.047 (miss;
    /// without 0.033), the noise prior 0.23. The squared-exponential kernel (20 seeds, with
    /// `box_cox_penalty` 20) gave Rosenbrock 0.010 but Goldstein-Price 0.18 (upper quartile
    /// 5.1) and noisy Branin upper quartile 0.14; not used, SPEC sec. 7.2 fixes Matern 5/2.
    pub gp: GpSettings,
    /// Transform of the observations the GP is fitted to.
    pub output_warping: OutputWarping,
    /// Criterion of the `auto` warping (on `mpcbo bench bo`, 30 seeds, leave-one-out did
    /// better on Rosenbrock, median regret 0.069 vs 0.18-0.29, and worse on noisy Branin,
    /// 0.049 vs 0.030-0.033).
    pub warp_selection: WarpSelection,
    /// Warps `auto` chooses among (each of `none`, `yeo_johnson`, `power_transform`,
    /// `log_shift`). Default all but `log_shift`; (20 seeds) without `power_transform`
    /// noisy Branin fails (0.072), adding `log_shift` makes it 0.041.
    pub auto_warps: Vec<OutputWarping>,
    /// Log-evidence (nats) a warped GP must beat the unwarped one by to be chosen by `auto`:
    /// a prior preferring no warp. Default 0: (20 seeds) 50 fixes Rosenbrock (0.040) but
    /// noisy Branin fails (0.055) and Goldstein-Price nears its target (3.9); 2-20 kept
    /// Rosenbrock at 0.05-0.17 and put noisy Branin at 0.042-0.055.
    pub warp_penalty: f64,
    /// Further log-evidence (nats) a Box-Cox warp must beat the other candidates by (on top
    /// of `warp_penalty`): a prior preferring Yeo-Johnson, whose built-in shift (`y / sd(y)`
    /// plus 1 under the logarithm) keeps a function whose minimum is 0 from becoming a
    /// funnel. Box-Cox near a logarithm turns Rosenbrock's valley (minimum 0) into a funnel
    /// the GP half explains as noise; on Goldstein-Price (minimum 3, values up to 1e6) it is
    /// what resolves the minimum. Measured evidence gap Box-Cox minus Yeo-Johnson (default
    /// run, seeds 0-9, after 10/20/30 evaluations): Rosenbrock -5 to +11 nats, Branin -6 to
    /// +7, Goldstein-Price 6-22/12-46/30-78. Default 20, between the two; bench, 20 seeds:
    /// 5/10/15/20/30 gave Rosenbrock 0.13/0.057/0.031/0.033/0.033 and Goldstein-Price
    /// 4.9e-3/2.6e-3/5.5e-3/0.019/0.23 (upper quartile 8.6 at 30). At 50 seeds 20 gives
    /// Rosenbrock 0.043 (15: 0.048, a miss), on seeds 100..150 0.031 (default 0: 0.19); the
    /// price is Goldstein-Price's upper quartile (seeds 100..150: 0.18 -> 3.8) and Branin's
    /// median (1.0e-4 -> 2.1e-4, 50 seeds).
    pub box_cox_penalty: f64,
    /// Smallest power of the Yeo-Johnson and Box-Cox warps (searched up to 2): 0 allows a
    /// logarithm, larger values milder compressions. Default 0: negative powers turn the
    /// smallest observations (the region BO cares about) into a funnel steeper than a log;
    /// on Rosenbrock (minimum 0) the GP then explained the funnel as noise (fitted noise
    /// variance ~ the signal's). Bench, 50 seeds, with the default exploitation: Rosenbrock
    /// median 0.29 -> 0.17, Goldstein-Price upper quartile 0.38 -> 0.033; 0.25 and 0.5 were
    /// worse (20 seeds: Rosenbrock 0.17, 0.12; Goldstein-Price 0.011, 0.26).
    pub warp_lambda_min: f64,
    /// Quasi-random candidates at which log-EI is evaluated.
    pub candidates: usize,
    /// Best candidates (plus the incumbent point) refined by local optimisation of log-EI.
    pub refine: usize,
    /// Smallest distance (in the unit box of the bounds) of a proposal from every evaluated
    /// point; the best acquisition value that keeps it wins.
    pub min_distance: f64,
    /// Value EI improves on. (`best_posterior_mean`, with `box_cox_penalty` 20: 20 seeds all
    /// within target, Rosenbrock 0.038; 50 seeds Rosenbrock 0.047, a miss, noisy Branin
    /// 0.034; kept `best_observed`.)
    pub incumbent: Incumbent,
    /// Point reported by [`super::Bo::best`].
    pub return_rule: ReturnRule,
    /// Extra candidates drawn around the best evaluated points (trust-region style, as in
    /// TuRBO / BoTorch's local raw samples): Gaussian perturbations in the unit box with a
    /// standard deviation log-uniform in `local_sd`, scored by the acquisition like the
    /// quasi-random ones. Default 0: 256-512 of them (1 or 3 centres) left Rosenbrock at
    /// 0.19-0.20 and moved the others little (20 seeds).
    pub local_candidates: usize,
    /// Evaluated points (lowest posterior mean first) the local candidates are centred on.
    pub local_centres: usize,
    /// [smallest, largest] standard deviation of the local perturbations (unit box).
    pub local_sd: [f64; 2],
    /// The last `exploit_steps` acquisition steps minimise the lower confidence bound
    /// `mu - exploit_beta * sigma` instead of maximising EI (0: EI throughout). Default 3
    /// (beta 0.5): spending the end of the budget where the model is confident improves the
    /// best evaluated point; with the old warp range, 50 seeds, noisy Branin 0.033 -> 0.024,
    /// Branin 3.7e-4 -> 1.1e-4, Six-Hump 2.0e-4 -> 8.3e-5. (20 seeds: 2 steps at beta 0,
    /// 5 at 0, 8 at 0.5, 10 at 1 gave Rosenbrock 0.15-0.23, no better. With the [0, 2] warp
    /// range, 50 seeds, 4/5/6/8 steps at beta 0.5 gave Rosenbrock 0.17/0.21/0.18/0.20 and
    /// noisy Branin 0.026/0.025/0.025/0.027: 3 is as good and keeps more of the budget for EI.
    /// With `box_cox_penalty` 20, 20 seeds: 2 steps Rosenbrock 0.052 (miss), 5 steps noisy
    /// Branin 0.035 (miss); 3 gives 0.033 and 0.021.)
    pub exploit_steps: usize,
    /// Exploration weight of those final steps (0: the posterior mean).
    pub exploit_beta: f64,
    /// Half-width (unit box) of the trust region the final exploitation steps search, around
    /// the evaluated point of lowest posterior mean (0: the whole box). Default 0: 0.05/0.1/
    /// 0.2 gave (20 seeds) Rosenbrock 0.040/0.031/0.034 (0 gives 0.033) and halved Branin and
    /// Six-Hump; 0.1 with 5 exploitation steps: Rosenbrock 0.061. At 50 seeds 0.1 gave
    /// Rosenbrock 0.052, a miss (0: 0.043), seeds 100..150 0.031 (0: 0.031), Goldstein-Price
    /// upper quartile 11.6 there (0: 3.8): the 20-seed gain was luck.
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
