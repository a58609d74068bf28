//! The model of the closed loop, switch by switch: every place where SPEC departs from the
//! authors' Julia code (SPEC sec. 9) is one typed option whose default is SPEC's. The presets
//! `authors-bo` (their `BayOpt/` code, the BO stage's known-weight loops) and `authors-sim`
//! (their `Sim/` code as published on 2022-12-24, the evaluation) set every option as that
//! code does; single options can then be flipped back for an ablation.
//!
//! In params, `sim.model` is a preset name (`model: authors-sim`) or a mapping of options
//! with an optional `preset` they are applied over (`model: {preset: authors-sim, safety:
//! none}`). Only options that differ from SPEC are serialised, so every configuration that
//! leaves them at their defaults keeps its key, and a preset has the same key as its options
//! spelled out.
use serde::{Deserialize, Deserializer, Serialize};

/// Which conflict point the simulated human measures the CAV's distance from (SPEC sec. 3).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Perception {
    /// The CAV's own conflict point, `d1 = p1 - c1` (SPEC).
    #[default]
    OwnConflict,
    /// The HDV's conflict point, `d1 = p1 - c2` (the authors' code: 4.8 m off). Only the
    /// simulated human's action uses it; the MPC and the estimators keep `p1 - c1`.
    HdvConflict,
}

/// Which real root of the human's cubic `dJ2/du = 0` is its action (SPEC sec. 3).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Root {
    /// The real root with the lowest `J2`: the global minimiser (SPEC).
    #[default]
    Global,
    /// The smallest real root (the authors' code: the first real eigenvalue of the companion
    /// matrix, which Julia sorts by real part), used by the human and by the estimators'
    /// predictions alike.
    Smallest,
}

/// How IRL brings the estimate back to `s = 1e3` after each step's iterations (SPEC sec. 4).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Rescale {
    /// `theta <- theta * s_0 / s` (SPEC: scaling all weights leaves the human's choice alone).
    #[default]
    Scale,
    /// `log10 theta <- log10 theta * log10(s_0) / log10(s)` (the authors' code divides the
    /// log-weights by `log10(s) / 3`): a power map, which changes the modelled human.
    LogPower,
}

/// How an estimator's features enter its step (SPEC sec. 4).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Features {
    /// Unweighted features (paper eq. 7-9, SPEC).
    #[default]
    Unweighted,
    /// Features multiplied by the current weights (the authors' code). For IRL that is
    /// `theta_i <- theta_i + eta theta_i (f_pred_i - f_obs_i)`; for SVO the features are
    /// `[cot phi (f_u + f_v), s f_d]`.
    Weighted,
}

/// Whether the estimators' predicted human action is clamped as the vehicle clamps it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Prediction {
    /// Clamped to the acceleration bounds and `v' >= 0` (SPEC).
    #[default]
    Clamped,
    /// The unclamped best response (the authors' code).
    Unclamped,
}

/// The IRL iterations' stopping rule on the change of `log10 theta` (SPEC sec. 4).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopNorm {
    /// Largest component below `irl.tol`.
    #[default]
    Max,
    /// Euclidean norm below `irl.tol` (the authors' code).
    Euclidean,
}

/// How a run's fuel, end and closest approach are counted (SPEC sec. 6).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Accounting {
    /// Fuel integrated exactly over each step taken, inside the zone only (the exit step up to
    /// the exit time); the run stops when the CAV has left; `D_min` includes the initial state.
    #[default]
    Spec,
    /// The authors' code: fuel starts with one step at `u = 0` from the initial speed, then each
    /// step adds a 1000-point right Riemann sum of the rate from the post-step speed forward
    /// under the applied input; the run (and the CAV's MPC and fuel) goes on until both
    /// vehicles have left or `L_max` steps; `D_min` over the post-step states only.
    Authors,
}

/// Which bounds the MPC puts on the human's predicted speed (SPEC sec. 2).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HdvSpeedBound {
    /// `v2 >= 0` (SPEC).
    #[default]
    Lower,
    /// `0 <= v2 <= v_max` (the authors' `BayOpt/` code: infeasible whenever the human drives
    /// faster than `v_max + 5 T`).
    Both,
    /// None (the authors' `Sim/` code bounds only the CAV's speed).
    None,
}

/// The MPC's hard safety constraint `d1^2 + d2^2 >= r^2 + margin` (SPEC sec. 2).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Safety {
    /// Kept (SPEC; the authors' code up to 2022-12-24 in both folders).
    #[default]
    Hard,
    /// Dropped: only the log term keeps the vehicles apart (the authors' `Sim/` code from
    /// 2023-04-17 on).
    None,
}

/// Every option of `sim.model`: name, allowed values (SPEC's first), what it switches (for
/// `mpcbo kinds` and the parameter reference).
pub const OPTIONS: [(&str, &str, &str); 13] = [
    (
        "hdv_perception",
        "own_conflict | hdv_conflict",
        "(a) the conflict point the human measures the CAV from (the authors': its own, 4.8 m off)",
    ),
    (
        "hdv_root",
        "global | smallest",
        "(b) the real root of the human's cubic it takes (the authors': the smallest)",
    ),
    (
        "irl_rescale",
        "scale | log_power",
        "(c) IRL's rescaling to s = 1e3 (the authors': log-weights times 3 / log10 s)",
    ),
    (
        "irl_features",
        "unweighted | weighted",
        "(d) IRL features multiplied by the current weights",
    ),
    (
        "irl_prediction",
        "clamped | unclamped",
        "(d) IRL's predicted human action clamped as the vehicle clamps it",
    ),
    (
        "irl_stop",
        "max | euclidean",
        "IRL's stopping rule on the change of log10 theta",
    ),
    (
        "svo_features",
        "unweighted | weighted",
        "SVO features multiplied by [cot phi, s] (the authors' code; not in SPEC sec. 9)",
    ),
    (
        "svo_prediction",
        "clamped | unclamped",
        "SVO's predicted human action clamped",
    ),
    (
        "accounting",
        "spec | authors",
        "(f) fuel, end of run and D_min as SPEC or as the authors' code count them",
    ),
    (
        "hdv_speed_bound",
        "lower | both | none",
        "(g) the MPC's bound on the human's predicted speed: >= 0, [0, v_max], none",
    ),
    (
        "safety",
        "hard | none",
        "(h) the MPC's hard safety constraint kept or dropped",
    ),
    (
        "safety_margin",
        "number in [0, 10], default 0",
        "(h) added to r^2 in the hard safety constraint (m^2)",
    ),
    (
        "warm_up",
        "none | true_weights",
        "a warm-up solve before the run, with the true human weights (the authors' code; not in the presets, see docs/authors-model.md)",
    ),
];

/// Whether each run starts with a warm-up solve (SPEC sec. 2: a cold first solve).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WarmUp {
    /// The first solve starts cold (SPEC).
    #[default]
    None,
    /// The authors' code: one solve from the initial state before the loop, with the
    /// strategy's CAV weights read at the human's true weights and the true human weights in
    /// the MPC; the first step warm-starts from its shifted solution.
    TrueWeights,
}

/// A named set of options.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// Every option at SPEC's default.
    Spec,
    /// The authors' `BayOpt/` code (known-weight loops of their BO stage).
    AuthorsBo,
    /// The authors' `Sim/` code as published on 2022-12-24 (their evaluation).
    AuthorsSim,
}

impl Preset {
    pub const ALL: [Preset; 3] = [Preset::Spec, Preset::AuthorsBo, Preset::AuthorsSim];

    pub fn name(self) -> &'static str {
        match self {
            Preset::Spec => "spec",
            Preset::AuthorsBo => "authors-bo",
            Preset::AuthorsSim => "authors-sim",
        }
    }

    pub fn parse(s: &str) -> Option<Preset> {
        Preset::ALL.into_iter().find(|p| p.name() == s)
    }

    /// The options of this preset.
    pub fn options(self) -> ModelOptions {
        let authors = ModelOptions {
            hdv_perception: Perception::HdvConflict,
            hdv_root: Root::Smallest,
            irl_rescale: Rescale::LogPower,
            irl_features: Features::Weighted,
            irl_prediction: Prediction::Unclamped,
            irl_stop: StopNorm::Euclidean,
            svo_features: Features::Weighted,
            svo_prediction: Prediction::Unclamped,
            accounting: Accounting::Authors,
            hdv_speed_bound: HdvSpeedBound::Lower,
            safety: Safety::Hard,
            safety_margin: 0.0,
            warm_up: WarmUp::None,
        };
        match self {
            Preset::Spec => ModelOptions::default(),
            // BayOpt/controller.jl: `r^2 + 1e-3 <= D^2`; both vehicles' speeds in [0, 12].
            Preset::AuthorsBo => ModelOptions {
                safety_margin: 1e-3,
                hdv_speed_bound: HdvSpeedBound::Both,
                ..authors
            },
            // Sim/controller.jl at 782506f: `r^2 + 1e-4 <= D^2`; only the CAV's speed bounded.
            Preset::AuthorsSim => ModelOptions {
                safety_margin: 1e-4,
                hdv_speed_bound: HdvSpeedBound::None,
                ..authors
            },
        }
    }
}

/// Every modelling choice where SPEC departs from the authors' code; defaults are SPEC's.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ModelOptions {
    /// (a) Which conflict point the human measures the CAV from.
    #[serde(skip_serializing_if = "is_default")]
    pub hdv_perception: Perception,
    /// (b) Which real root of the human's cubic it takes.
    #[serde(skip_serializing_if = "is_default")]
    pub hdv_root: Root,
    /// (c) How IRL rescales its estimate to the shared weight.
    #[serde(skip_serializing_if = "is_default")]
    pub irl_rescale: Rescale,
    /// (d) Whether IRL's features are weighted by the current estimate.
    #[serde(skip_serializing_if = "is_default")]
    pub irl_features: Features,
    /// (d) Whether IRL's predicted human action is clamped.
    #[serde(skip_serializing_if = "is_default")]
    pub irl_prediction: Prediction,
    /// IRL's stopping rule.
    #[serde(skip_serializing_if = "is_default")]
    pub irl_stop: StopNorm,
    /// SVO's features weighted by the current estimate (not in SPEC sec. 9).
    #[serde(skip_serializing_if = "is_default")]
    pub svo_features: Features,
    /// Whether SVO's predicted human action is clamped.
    #[serde(skip_serializing_if = "is_default")]
    pub svo_prediction: Prediction,
    /// (f) Fuel, the end of a run and `D_min`.
    #[serde(skip_serializing_if = "is_default")]
    pub accounting: Accounting,
    /// (g) The MPC's bounds on the human's predicted speed.
    #[serde(skip_serializing_if = "is_default")]
    pub hdv_speed_bound: HdvSpeedBound,
    /// (h) The MPC's hard safety constraint.
    #[serde(skip_serializing_if = "is_default")]
    pub safety: Safety,
    /// (h) Added to `r^2` in the hard safety constraint (m^2, 0..=10; the authors: 1e-3 in
    /// `BayOpt/`, 1e-4 in `Sim/`).
    #[serde(skip_serializing_if = "is_zero")]
    pub safety_margin: f64,
    /// The MPC's warm-up solve before a run.
    #[serde(skip_serializing_if = "is_default")]
    pub warm_up: WarmUp,
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

/// The mapping form of `sim.model`: an optional preset and options over it.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct OptionsSpec {
    preset: Option<String>,
    hdv_perception: Option<Perception>,
    hdv_root: Option<Root>,
    irl_rescale: Option<Rescale>,
    irl_features: Option<Features>,
    irl_prediction: Option<Prediction>,
    irl_stop: Option<StopNorm>,
    svo_features: Option<Features>,
    svo_prediction: Option<Prediction>,
    accounting: Option<Accounting>,
    hdv_speed_bound: Option<HdvSpeedBound>,
    safety: Option<Safety>,
    safety_margin: Option<f64>,
    warm_up: Option<WarmUp>,
}

fn preset_named(name: &str) -> Result<Preset, String> {
    Preset::parse(name).ok_or_else(|| {
        let names: Vec<&str> = Preset::ALL.iter().map(|p| p.name()).collect();
        format!(
            "unknown model preset `{name}`; presets: {}",
            names.join(", ")
        )
    })
}

impl ModelOptions {
    /// All options at SPEC's defaults.
    pub fn is_spec(&self) -> bool {
        *self == ModelOptions::default()
    }

    /// These options with the estimators' ones at SPEC's defaults: what a `known` run (true
    /// weights, no estimator) depends on.
    pub fn for_known_weights(self) -> Self {
        let d = ModelOptions::default();
        ModelOptions {
            irl_rescale: d.irl_rescale,
            irl_features: d.irl_features,
            irl_prediction: d.irl_prediction,
            irl_stop: d.irl_stop,
            svo_features: d.svo_features,
            svo_prediction: d.svo_prediction,
            ..self
        }
    }

    /// Checks the one numeric option.
    pub fn validate(&self) -> Result<(), super::cost::RangeError> {
        if !(self.safety_margin.is_finite() && (0.0..=10.0).contains(&self.safety_margin)) {
            return Err(super::cost::RangeError {
                field: "model.safety_margin",
                value: self.safety_margin,
                allowed: "[0, 10]",
            });
        }
        Ok(())
    }

    /// The preset these options equal, if any.
    pub fn preset(&self) -> Option<Preset> {
        Preset::ALL.into_iter().find(|p| p.options() == *self)
    }

    /// The options that differ from `base`, as `name: value` strings (for reports and tables).
    pub fn differences(&self, base: &ModelOptions) -> Vec<String> {
        let a = serde_json::to_value(self).unwrap_or_default();
        let b = serde_json::to_value(base).unwrap_or_default();
        let (Some(a), Some(b)) = (a.as_object(), b.as_object()) else {
            return Vec::new();
        };
        let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
        keys.sort();
        keys.dedup();
        let default = serde_json::Value::String("spec default".into());
        keys.into_iter()
            .filter(|k| a.get(*k) != b.get(*k))
            .map(|k| {
                let v = a.get(k).unwrap_or(&default);
                format!("{k}: {}", v.as_str().map_or(v.to_string(), str::to_string))
            })
            .collect()
    }
}

impl<'de> Deserialize<'de> for ModelOptions {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let v = serde_json::Value::deserialize(d)?;
        if let Some(name) = v.as_str() {
            return preset_named(name)
                .map(Preset::options)
                .map_err(D::Error::custom);
        }
        let s: OptionsSpec = serde_json::from_value(v).map_err(|e| {
            D::Error::custom(format!(
                "{e} (a preset name, or a mapping of options with an optional `preset`)"
            ))
        })?;
        let base = match &s.preset {
            Some(n) => preset_named(n).map_err(D::Error::custom)?.options(),
            None => ModelOptions::default(),
        };
        Ok(ModelOptions {
            hdv_perception: s.hdv_perception.unwrap_or(base.hdv_perception),
            hdv_root: s.hdv_root.unwrap_or(base.hdv_root),
            irl_rescale: s.irl_rescale.unwrap_or(base.irl_rescale),
            irl_features: s.irl_features.unwrap_or(base.irl_features),
            irl_prediction: s.irl_prediction.unwrap_or(base.irl_prediction),
            irl_stop: s.irl_stop.unwrap_or(base.irl_stop),
            svo_features: s.svo_features.unwrap_or(base.svo_features),
            svo_prediction: s.svo_prediction.unwrap_or(base.svo_prediction),
            accounting: s.accounting.unwrap_or(base.accounting),
            hdv_speed_bound: s.hdv_speed_bound.unwrap_or(base.hdv_speed_bound),
            safety: s.safety.unwrap_or(base.safety),
            safety_margin: s.safety_margin.unwrap_or(base.safety_margin),
            warm_up: s.warm_up.unwrap_or(base.warm_up),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn defaults_serialise_to_nothing_and_presets_to_their_options() {
        assert_eq!(
            serde_json::to_value(ModelOptions::default()).unwrap(),
            json!({})
        );
        let p: ModelOptions = serde_json::from_value(json!("authors-sim")).unwrap();
        assert_eq!(p, Preset::AuthorsSim.options());
        let spelled = serde_json::to_value(p).unwrap();
        let back: ModelOptions = serde_json::from_value(spelled.clone()).unwrap();
        assert_eq!(
            back, p,
            "a preset and its options spelled out are the same model"
        );
        assert_eq!(spelled["safety_margin"], json!(1e-4));
        assert_eq!(spelled["hdv_speed_bound"], json!("none"));
        assert_eq!(p.preset(), Some(Preset::AuthorsSim));
    }

    #[test]
    fn options_apply_over_a_preset() {
        let o: ModelOptions =
            serde_json::from_value(json!({"preset": "authors-sim", "safety": "none"})).unwrap();
        assert_eq!(o.safety, Safety::None);
        assert_eq!(o.hdv_root, Root::Smallest);
        assert_eq!(o.preset(), None);
        assert_eq!(
            o.differences(&Preset::AuthorsSim.options()),
            ["safety: none"]
        );
        let back: ModelOptions =
            serde_json::from_value(json!({"irl_rescale": "log_power"})).unwrap();
        assert_eq!(
            back.differences(&ModelOptions::default()),
            ["irl_rescale: log_power"]
        );
    }

    #[test]
    fn bad_names_are_errors_that_list_what_is_allowed() {
        let e = serde_json::from_value::<ModelOptions>(json!("authors")).unwrap_err();
        assert!(
            e.to_string().contains("spec, authors-bo, authors-sim"),
            "{e}"
        );
        let e = serde_json::from_value::<ModelOptions>(json!({"hdv_roots": "global"})).unwrap_err();
        assert!(e.to_string().contains("hdv_roots"), "{e}");
        let bad = ModelOptions {
            safety_margin: -1.0,
            ..Default::default()
        };
        assert!(bad.validate().is_err());
    }
}
