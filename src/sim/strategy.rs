//! Weight strategies (SPEC sec. 5): which CAV weights omega_1 and which HDV weights the MPC
//! uses at each step, and which estimator runs for them.
use serde::{Deserialize, Serialize};

use super::map::WeightMap;
use super::settings::SimSettings;
use crate::estimate::{Irl, Svo, Window};
use crate::float;
use crate::hdv::HumanWeights;
use crate::model::cost::RangeError;
use crate::model::Scenario;
use crate::mpc::MpcWeights;

/// Which HDV weights a `fixed` strategy gives the MPC.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HdvBelief {
    /// The moving-horizon IRL estimate.
    Irl,
    /// The true weights.
    True,
}

/// Where an ablation of `bayopt` reads the map for one CAV weight.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MapInput {
    /// At the IRL estimate, as `bayopt` does.
    Estimate,
    /// At the human's true weights, as the oracle does.
    Truth,
}

/// A weight strategy. Weights are linear (not log10), `(u, v)` pairs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Strategy {
    /// BO stage: the candidate omega_1, the true omega_2.
    Known { omega1: [f64; 2] },
    /// The paper's: omega_1 = 10^map(clamp(log10 omega_2_hat)), re-read every step; the IRL
    /// estimate as omega_2.
    Bayopt,
    /// Baseline: omega_1 = 0.7 (tan phi, tan phi), omega_2 = (cot phi, cot phi).
    Svo,
    /// A constant omega_1 with the IRL estimate or the true omega_2.
    Fixed { omega1: [f64; 2], hdv: HdvBelief },
    /// Ablation of `bayopt`: the IRL estimate as omega_2, each CAV weight read off the map,
    /// re-read every step, at the estimate or at the truth. `(Estimate, Estimate)` is
    /// `bayopt`; `(Truth, Truth)` is the oracle's map reading with the online human model.
    MapAt { a_u: MapInput, a_v: MapInput },
}

impl Strategy {
    pub fn name(&self) -> &'static str {
        match self {
            Strategy::Known { .. } => "known",
            Strategy::Bayopt => "bayopt",
            Strategy::Svo => "svo",
            Strategy::Fixed { .. } => "fixed",
            Strategy::MapAt { .. } => "map_at",
        }
    }

    pub fn needs_map(&self) -> bool {
        matches!(self, Strategy::Bayopt | Strategy::MapAt { .. })
    }

    /// Constant weights must be finite and > 0.
    pub fn validate(&self) -> Result<(), RangeError> {
        if let Strategy::Known { omega1 } | Strategy::Fixed { omega1, .. } = self {
            RangeError::check_positive("omega1[0]", omega1[0])?;
            RangeError::check_positive("omega1[1]", omega1[1])?;
        }
        Ok(())
    }
}

/// The estimator a strategy runs.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Estimator {
    None,
    Irl(Irl),
    Svo(Svo),
}

impl Estimator {
    pub(crate) fn for_strategy(sc: &Scenario, strategy: &Strategy, settings: &SimSettings) -> Self {
        match strategy {
            Strategy::Known { .. }
            | Strategy::Fixed {
                hdv: HdvBelief::True,
                ..
            } => Estimator::None,
            Strategy::Bayopt
            | Strategy::MapAt { .. }
            | Strategy::Fixed {
                hdv: HdvBelief::Irl,
                ..
            } => Estimator::Irl(Irl::with_model(
                sc,
                settings.irl,
                &settings.model.irl,
                settings.model.human.root,
            )),
            Strategy::Svo => Estimator::Svo(Svo::with_model(
                settings.svo,
                &settings.model.svo,
                settings.model.human.root,
            )),
        }
    }

    /// Whether it learns from the window of transitions.
    pub(crate) fn learns(&self) -> bool {
        !matches!(self, Estimator::None)
    }

    /// One update over the window; returns the estimator's iterations.
    pub(crate) fn update(&mut self, sc: &Scenario, window: &Window) -> u32 {
        match self {
            Estimator::None => 0,
            Estimator::Irl(irl) => irl.update(sc, window),
            Estimator::Svo(svo) => svo.update(sc, window),
        }
    }

    /// The estimate of the human's weights `(h_u, h_v)`, or `truth` without an estimator.
    pub(crate) fn human(&self, sc: &Scenario, truth: [f64; 2]) -> [f64; 2] {
        match self {
            Estimator::None => truth,
            Estimator::Irl(irl) => {
                let HumanWeights { h_u, h_v, .. } = irl.weights();
                [h_u, h_v]
            }
            Estimator::Svo(svo) => {
                let w = svo.human_weights(sc);
                [w.h_u, w.h_v]
            }
        }
    }

    pub(crate) fn phi(&self) -> Option<f64> {
        match self {
            Estimator::Svo(svo) => Some(svo.phi()),
            _ => None,
        }
    }
}

/// The MPC's weights at this step (SPEC sec. 5).
pub(crate) fn weights(
    sc: &Scenario,
    strategy: &Strategy,
    est: &Estimator,
    map: Option<&dyn WeightMap>,
    truth: [f64; 2],
    settings: &SimSettings,
) -> MpcWeights {
    let [h_u, h_v] = est.human(sc, truth);
    let [a_u, a_v] = match (strategy, est) {
        (Strategy::Known { omega1 } | Strategy::Fixed { omega1, .. }, _) => *omega1,
        (Strategy::Svo, Estimator::Svo(svo)) => svo.cav_weights(),
        (Strategy::Bayopt, _) => read_map(map, [h_u, h_v], settings),
        (Strategy::MapAt { a_u, a_v }, _) => {
            let at = |input: &MapInput| match input {
                MapInput::Estimate => [h_u, h_v],
                MapInput::Truth => truth,
            };
            [
                read_map(map, at(a_u), settings)[0],
                read_map(map, at(a_v), settings)[1],
            ]
        }
        (Strategy::Svo, _) => unreachable!("svo runs the SVO estimator"),
    };
    MpcWeights {
        a_u,
        a_v,
        h_u,
        h_v,
        s: sc.s,
    }
}

/// The authors' warm-up weights: the strategy's CAV weights read at the human's true weights
/// (the SVO angle at its start), with the true human weights in the MPC.
pub(crate) fn warm_up_weights(
    sc: &Scenario,
    strategy: &Strategy,
    est: &Estimator,
    map: Option<&dyn WeightMap>,
    truth: [f64; 2],
    settings: &SimSettings,
) -> MpcWeights {
    let w = weights(sc, strategy, est, map, truth, settings);
    let [a_u, a_v] = match strategy {
        Strategy::Bayopt | Strategy::MapAt { .. } => read_map(map, truth, settings),
        _ => [w.a_u, w.a_v],
    };
    MpcWeights {
        a_u,
        a_v,
        h_u: truth[0],
        h_v: truth[1],
        ..w
    }
}

/// `10^map(clamp(log10 omega_2))`: the CAV weights the map gives for human weights `omega2`.
fn read_map(map: Option<&dyn WeightMap>, omega2: [f64; 2], settings: &SimSettings) -> [f64; 2] {
    let [lo, hi] = settings.map_input_range;
    let x = omega2.map(|w| float::log10(w).clamp(lo, hi));
    let map = map.expect("simulate checks that map strategies have a map");
    map.log10_cav_weights(x).map(|l| float::pow(10f64, l))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::IrlSettings;

    #[test]
    fn bayopt_reads_the_map_at_the_clamped_log_estimate() {
        let sc = Scenario::default();
        let map = |x: [f64; 2]| [x[0] + 0.5, -x[1]];
        let s = SimSettings::default();
        let est = Estimator::for_strategy(&sc, &Strategy::Bayopt, &s);
        let w = weights(&sc, &Strategy::Bayopt, &est, Some(&map), [7.0, 7.0], &s);
        // Start estimate (1, 1): map(0, 0) = (0.5, 0).
        assert!((w.a_u - 10f64.sqrt()).abs() < 1e-12 && (w.a_v - 1.0).abs() < 1e-12);
        assert_eq!((w.h_u, w.h_v, w.s), (1.0, 1.0, sc.s));
        // An estimate of (1e-4, 1e4) is clamped to log10 (-2, 2) before reading the map.
        let s2 = SimSettings {
            irl: IrlSettings {
                theta0: [1e-4, 1e4, 1e3],
                ..Default::default()
            },
            ..s
        };
        let est = Estimator::for_strategy(&sc, &Strategy::Bayopt, &s2);
        let w = weights(&sc, &Strategy::Bayopt, &est, Some(&map), [7.0, 7.0], &s2);
        assert!(
            (float::log10(w.a_u) + 1.5).abs() < 1e-12 && (float::log10(w.a_v) + 2.0).abs() < 1e-12
        );
        assert!((w.h_u - 1e-4).abs() < 1e-16 && (w.h_v - 1e4).abs() < 1e-9);
    }

    #[test]
    fn other_strategies_pick_their_weights() {
        let sc = Scenario::default();
        let s = SimSettings::default();
        let truth = [0.3, 40.0];
        let known = Strategy::Known { omega1: [2.0, 5.0] };
        let w = weights(
            &sc,
            &known,
            &Estimator::for_strategy(&sc, &known, &s),
            None,
            truth,
            &s,
        );
        assert_eq!([w.a_u, w.a_v, w.h_u, w.h_v], [2.0, 5.0, 0.3, 40.0]);
        let fixed = Strategy::Fixed {
            omega1: [2.0, 5.0],
            hdv: HdvBelief::Irl,
        };
        let w = weights(
            &sc,
            &fixed,
            &Estimator::for_strategy(&sc, &fixed, &s),
            None,
            truth,
            &s,
        );
        assert_eq!([w.a_u, w.a_v, w.h_u, w.h_v], [2.0, 5.0, 1.0, 1.0]);
        let w = weights(
            &sc,
            &Strategy::Svo,
            &Estimator::for_strategy(&sc, &Strategy::Svo, &s),
            None,
            truth,
            &s,
        );
        assert!((w.a_u - 0.7).abs() < 1e-12 && (w.h_v - 1.0).abs() < 1e-12);
        let json = serde_json::to_string(&fixed).unwrap();
        assert_eq!(json, r#"{"kind":"fixed","omega1":[2.0,5.0],"hdv":"irl"}"#);
        assert_eq!(
            serde_json::from_str::<Strategy>(r#"{"kind":"bayopt"}"#).unwrap(),
            Strategy::Bayopt
        );
    }
}
