//! The social value orientation estimator of the baseline (SPEC sec. 4, the authors' CDC 2022
//! paper): the human is modelled with weights `(cot phi, cot phi, s)`,
//! `phi = pi/2 sigmoid(psi)`. Each step, up to `max_iter` iterations of
//! `psi <- clamp(psi + eta e . (-sin phi, cos phi) pi/2 sigmoid'(psi), -5, 5)`, where `e` is the
//! mismatch of the two features `[f_u + f_v, f_d]`; stop when phi moves less than `tol`.
use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;

use super::features::{mean_predicted, Gathered, Predictor};
use super::features::{Prediction, Weighting};
use super::Window;
use crate::float;
use crate::hdv::{HumanWeights, Root};
use crate::model::cost::{sigmoid, RangeError};
use crate::model::Scenario;

/// SVO's model options (`sim.model`'s `svo_*` keys). Defaults are SPEC's.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct SvoModel {
    /// SVO features multiplied by `[cot phi, s]` (the authors' code; not in SPEC sec. 9).
    #[serde(rename = "svo_features", skip_serializing_if = "is_default")]
    pub features: Weighting,
    /// Whether SVO's predicted human action is clamped.
    #[serde(rename = "svo_prediction", skip_serializing_if = "is_default")]
    pub prediction: Prediction,
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

/// SVO settings; defaults are SPEC sec. 4-5's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SvoSettings {
    /// Step size eta (default 1).
    pub eta: f64,
    /// Iterations per step (default 20).
    pub max_iter: u32,
    /// Stop when phi moves less than this (rad, default 1e-3).
    pub tol: f64,
    /// Initial psi (default 0, i.e. phi = pi/4).
    pub psi0: f64,
    /// psi is clamped to [-psi_bound, psi_bound] (default 5).
    pub psi_bound: f64,
    /// The CAV's weights are `cav_factor * (tan phi, tan phi)` (default 0.7).
    pub cav_factor: f64,
}

impl Default for SvoSettings {
    fn default() -> Self {
        SvoSettings {
            eta: 1.0,
            max_iter: 20,
            tol: 1e-3,
            psi0: 0.0,
            psi_bound: 5.0,
            cav_factor: 0.7,
        }
    }
}

impl SvoSettings {
    pub fn validate(&self) -> Result<(), RangeError> {
        let pos = RangeError::check_positive;
        pos("svo.eta", self.eta)?;
        pos("svo.tol", self.tol)?;
        pos("svo.psi_bound", self.psi_bound)?;
        pos("svo.cav_factor", self.cav_factor)?;
        if !(self.psi0.is_finite() && self.psi0.abs() <= self.psi_bound) {
            return Err(RangeError {
                field: "svo.psi0",
                value: self.psi0,
                allowed: "within [-psi_bound, psi_bound]",
            });
        }
        if self.max_iter > 10_000 {
            return Err(RangeError {
                field: "svo.max_iter",
                value: self.max_iter as f64,
                allowed: "0..=10000",
            });
        }
        Ok(())
    }
}

/// The SVO estimator's state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Svo {
    psi: f64,
    settings: SvoSettings,
    features: Weighting,
    #[serde(skip)]
    predictor: Predictor,
}

impl Svo {
    /// SPEC's estimator.
    pub fn new(settings: SvoSettings) -> Self {
        Svo::with_model(settings, &SvoModel::default(), Root::Global)
    }

    /// The estimator under the SVO options `model`, predicting the human with the root `root`
    /// (the human's option).
    pub fn with_model(settings: SvoSettings, model: &SvoModel, root: Root) -> Self {
        Svo {
            psi: settings.psi0,
            settings,
            features: model.features,
            predictor: Predictor {
                root,
                prediction: model.prediction,
            },
        }
    }

    /// The SVO angle `phi = pi/2 sigmoid(psi)` in (0, pi/2).
    pub fn phi(&self) -> f64 {
        FRAC_PI_2 * sigmoid(self.psi)
    }

    /// The human's weights under the current angle: `(cot phi, cot phi, s)`.
    pub fn human_weights(&self, sc: &Scenario) -> HumanWeights {
        let cot = 1.0 / float::tan(self.phi());
        HumanWeights {
            h_u: cot,
            h_v: cot,
            s: sc.s,
        }
    }

    /// The CAV's weights under the current angle: `cav_factor (tan phi, tan phi)`.
    pub fn cav_weights(&self) -> [f64; 2] {
        let t = self.settings.cav_factor * float::tan(self.phi());
        [t, t]
    }

    /// One step over the window; returns the iterations done.
    pub fn update(&mut self, sc: &Scenario, window: &Window) -> u32 {
        if window.is_empty() {
            return 0;
        }
        let st = self.settings;
        let obs = window.mean_observed();
        let gathered = Gathered::of(window.iter());
        let obs = [obs[0] + obs[1], obs[2]];
        let mut iters = 0;
        while iters < st.max_iter {
            iters += 1;
            let phi = self.phi();
            let w = self.human_weights(sc);
            let pred = mean_predicted(sc, &w, self.predictor, &gathered);
            let mut e = [pred[0] + pred[1] - obs[0], pred[2] - obs[1]];
            if self.features == Weighting::Weighted {
                // The authors' features `[cot phi (f_u + f_v), s f_d]`.
                e = [w.h_u * e[0], w.s * e[1]];
            }
            let sig = sigmoid(self.psi);
            let grad =
                (-float::sin(phi) * e[0] + float::cos(phi) * e[1]) * FRAC_PI_2 * sig * (1.0 - sig);
            self.psi = (self.psi + st.eta * grad).clamp(-st.psi_bound, st.psi_bound);
            if (self.phi() - phi).abs() < st.tol {
                break;
            }
        }
        iters
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::irl::tests::human_data;
    use crate::model::{Pair, Vehicle};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn data(sc: &Scenario, truth: &HumanWeights, rng: &mut ChaCha8Rng, steps: usize) -> Window {
        let pair = Pair {
            cav: Vehicle { p: 0.0, v: 10.0 },
            hdv: Vehicle {
                p: rng.random_range(-10.0..10.0),
                v: rng.random_range(5.0..12.0),
            },
        };
        let mut w = Window::new(20);
        for t in human_data(sc, truth, pair, steps) {
            w.push(sc, t);
        }
        w
    }

    fn psi_of(phi: f64) -> f64 {
        let s = phi / FRAC_PI_2;
        float::ln(s / (1.0 - s))
    }

    #[test]
    fn weights_follow_the_angle() {
        let sc = Scenario::default();
        let svo = Svo::new(SvoSettings::default());
        assert!((svo.phi() - std::f64::consts::FRAC_PI_4).abs() < 1e-15);
        let w = svo.human_weights(&sc);
        assert!((w.h_u - 1.0).abs() < 1e-12 && w.h_u == w.h_v && w.s == sc.s);
        assert!((svo.cav_weights()[0] - 0.7).abs() < 1e-12);
        let steep = Svo::new(SvoSettings {
            psi0: psi_of(1.2),
            ..Default::default()
        });
        assert!((steep.phi() - 1.2).abs() < 1e-12);
        assert!((steep.cav_weights()[1] - 0.7 * float::tan(1.2f64)).abs() < 1e-9);
    }

    #[test]
    fn the_true_angle_is_a_fixed_point_and_the_estimate_moves_towards_it() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let (mut towards, mut moved, n) = (0, 0, 60);
        for _ in 0..n {
            let phi_true: f64 = rng.random_range(0.3..1.3);
            let truth = HumanWeights {
                h_u: 1.0 / float::tan(phi_true),
                h_v: 1.0 / float::tan(phi_true),
                s: sc.s,
            };
            let w = data(&sc, &truth, &mut rng, 20);
            let mut at_truth = Svo::new(SvoSettings {
                psi0: psi_of(phi_true),
                ..Default::default()
            });
            assert_eq!(at_truth.update(&sc, &w), 1);
            assert!((at_truth.phi() - phi_true).abs() < 1e-12);
            let mut svo = Svo::new(SvoSettings::default());
            let before = (svo.phi() - phi_true).abs();
            for _ in 0..30 {
                svo.update(&sc, &w);
            }
            let after = (svo.phi() - phi_true).abs();
            moved += usize::from(after != before);
            towards += usize::from(after < before);
        }
        assert!(moved > n / 2, "moved in {moved} of {n}");
        assert!(
            towards as f64 >= 0.7 * moved as f64,
            "towards the truth in {towards} of {moved}"
        );
    }
}
