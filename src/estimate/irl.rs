//! Moving-horizon inverse reinforcement learning of the human's weights (SPEC sec. 4):
//! `theta = (h_u, h_v, s)`, warm-started step to step; each step up to `max_iter` iterations of
//! `theta <- clamp(theta + eta (mean f_pred - mean f_obs), lower, upper)` over the window,
//! stopping once `max |delta log10 theta| < tol`; then theta is rescaled so that `s` equals the
//! scenario's shared weight (scaling all weights does not change the human's choice).
use serde::{Deserialize, Serialize};

use super::features::{mean_predicted, Gathered, Prediction, Predictor, Weighting};
use super::Window;
use crate::float;
use crate::hdv::{HumanWeights, Root};
use crate::model::cost::RangeError;
use crate::model::Scenario;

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

/// IRL's model options (`sim.model`'s `irl_*` keys; SPEC sec. 9 (c), (d)). Defaults are
/// SPEC's.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct IrlModel {
    /// (c) How IRL rescales its estimate to the shared weight.
    #[serde(rename = "irl_rescale", skip_serializing_if = "is_default")]
    pub rescale: Rescale,
    /// (d) Whether IRL's features are weighted by the current estimate.
    #[serde(rename = "irl_features", skip_serializing_if = "is_default")]
    pub features: Weighting,
    /// (d) Whether IRL's predicted human action is clamped.
    #[serde(rename = "irl_prediction", skip_serializing_if = "is_default")]
    pub prediction: Prediction,
    /// IRL's stopping rule.
    #[serde(rename = "irl_stop", skip_serializing_if = "is_default")]
    pub stop: StopNorm,
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

/// IRL settings; defaults are SPEC sec. 4's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IrlSettings {
    /// Step size eta (default 0.01).
    pub eta: f64,
    /// Iterations per step (default 20).
    pub max_iter: u32,
    /// Stop when the largest change of log10 theta is below this (default 1e-3).
    pub tol: f64,
    /// Initial estimate (h_u, h_v, s) (default (1, 1, 1e3)).
    pub theta0: [f64; 3],
    /// Clamp range of every component (default [1e-5, 1e5]).
    pub lower: f64,
    pub upper: f64,
}

impl Default for IrlSettings {
    fn default() -> Self {
        IrlSettings {
            eta: 0.01,
            max_iter: 20,
            tol: 1e-3,
            theta0: [1.0, 1.0, 1e3],
            lower: 1e-5,
            upper: 1e5,
        }
    }
}

impl IrlSettings {
    pub fn validate(&self) -> Result<(), RangeError> {
        let pos = RangeError::check_positive;
        pos("irl.eta", self.eta)?;
        pos("irl.tol", self.tol)?;
        pos("irl.lower", self.lower)?;
        pos("irl.upper", self.upper)?;
        if self.lower >= self.upper {
            return Err(RangeError {
                field: "irl.lower",
                value: self.lower,
                allowed: "< irl.upper",
            });
        }
        for (field, v) in [
            ("irl.theta0[0]", self.theta0[0]),
            ("irl.theta0[1]", self.theta0[1]),
            ("irl.theta0[2]", self.theta0[2]),
        ] {
            pos(field, v)?;
        }
        if self.max_iter > 10_000 {
            return Err(RangeError {
                field: "irl.max_iter",
                value: self.max_iter as f64,
                allowed: "0..=10000",
            });
        }
        Ok(())
    }
}

/// The IRL estimator's state: the current estimate (already rescaled to the shared weight).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Irl {
    theta: [f64; 3],
    settings: IrlSettings,
    features: Weighting,
    rescale: Rescale,
    stop: StopNorm,
    #[serde(skip)]
    predictor: Predictor,
}

impl Irl {
    /// SPEC's estimator, from `settings.theta0` rescaled to the scenario's shared weight.
    pub fn new(sc: &Scenario, settings: IrlSettings) -> Self {
        Irl::with_model(sc, settings, &IrlModel::default(), Root::Global)
    }

    /// The estimator under the IRL options `model`, predicting the human with the root `root`
    /// (the human's option).
    pub fn with_model(sc: &Scenario, settings: IrlSettings, model: &IrlModel, root: Root) -> Self {
        let mut irl = Irl {
            theta: settings.theta0,
            settings,
            features: model.features,
            rescale: model.rescale,
            stop: model.stop,
            predictor: Predictor {
                root,
                prediction: model.prediction,
            },
        };
        irl.rescale(sc);
        irl
    }

    /// The current estimate as the human's weights (with `s` = the scenario's shared weight).
    pub fn weights(&self) -> HumanWeights {
        HumanWeights {
            h_u: self.theta[0],
            h_v: self.theta[1],
            s: self.theta[2],
        }
    }

    fn rescale(&mut self, sc: &Scenario) {
        match self.rescale {
            Rescale::Scale => {
                let k = sc.s / self.theta[2];
                self.theta = [self.theta[0] * k, self.theta[1] * k, sc.s];
            }
            // The authors' `W ./ (W[3] / log10 s_0)` on the log10 weights: a power map (SPEC sec.
            // 9). At log10 s = 0 it is undefined; the estimate is then left as it is.
            Rescale::LogPower => {
                let k = float::log10(sc.s) / float::log10(self.theta[2]);
                if k.is_finite() {
                    self.theta = [
                        float::pow(10f64, float::log10(self.theta[0]) * k),
                        float::pow(10f64, float::log10(self.theta[1]) * k),
                        sc.s,
                    ];
                }
            }
        }
    }

    /// One step of moving-horizon IRL over the window; returns the iterations done.
    pub fn update(&mut self, sc: &Scenario, window: &Window) -> u32 {
        if window.is_empty() {
            return 0;
        }
        let st = &self.settings;
        let obs = window.mean_observed();
        let gathered = Gathered::of(window.iter());
        // log10 of the estimate, carried from one iteration to the next
        let mut log_theta = self.theta.map(float::log10);
        let mut iters = 0;
        while iters < st.max_iter {
            iters += 1;
            let w = HumanWeights {
                h_u: self.theta[0],
                h_v: self.theta[1],
                s: self.theta[2],
            };
            let pred = mean_predicted(sc, &w, self.predictor, &gathered);
            let (mut change_max, mut change_sq) = (0.0f64, 0.0f64);
            for i in 0..3 {
                let scale = match self.features {
                    Weighting::Unweighted => 1.0,
                    Weighting::Weighted => self.theta[i],
                };
                let next =
                    (self.theta[i] + st.eta * scale * (pred[i] - obs[i])).clamp(st.lower, st.upper);
                let log_next = float::log10(next);
                let change = log_next - log_theta[i];
                change_max = change_max.max(change.abs());
                change_sq += change * change;
                self.theta[i] = next;
                log_theta[i] = log_next;
            }
            let change = match self.stop {
                StopNorm::Max => change_max,
                StopNorm::Euclidean => change_sq.sqrt(),
            };
            if change < st.tol {
                break;
            }
        }
        self.rescale(sc);
        iters
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::estimate::Transition;
    use crate::hdv;
    use crate::model::{Pair, Vehicle};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Data the human model generates: the HDV answers a CAV that drives at constant speed.
    /// Returns the transitions in order.
    pub(crate) fn human_data(
        sc: &Scenario,
        truth: &HumanWeights,
        x0: Pair,
        steps: usize,
    ) -> Vec<Transition> {
        let mut pair = x0;
        let mut out = Vec::new();
        for _ in 0..steps {
            let x = pair.relative(sc);
            let a2 = hdv::respond(sc, &x, truth);
            let next = Pair {
                cav: pair.cav.advance(sc, 0.0),
                hdv: pair.hdv.advance(sc, a2),
            };
            out.push(Transition {
                x,
                u2: a2,
                next: next.relative(sc),
            });
            pair = next;
        }
        out
    }

    fn random_start(rng: &mut ChaCha8Rng) -> Pair {
        Pair {
            cav: Vehicle {
                p: rng.random_range(0.0..10.0),
                v: rng.random_range(5.0..12.0),
            },
            hdv: Vehicle {
                p: rng.random_range(-10.0..10.0),
                v: rng.random_range(5.0..12.0),
            },
        }
    }

    /// Runs IRL as the closed loop does (from the third step, last `g` transitions).
    fn run_irl(sc: &Scenario, settings: IrlSettings, data: &[Transition], g: usize) -> Irl {
        let mut irl = Irl::new(sc, settings);
        let mut window = Window::new(g);
        for t in data {
            if window.len() >= 2 {
                irl.update(sc, &window);
            }
            window.push(sc, *t);
        }
        irl
    }

    fn log_err(irl: &Irl, truth: &HumanWeights) -> f64 {
        let w = irl.weights();
        (float::log10(w.h_u) - float::log10(truth.h_u))
            .abs()
            .max((float::log10(w.h_v) - float::log10(truth.h_v)).abs())
    }

    #[test]
    fn the_truth_is_a_fixed_point() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for _ in 0..50 {
            let truth = HumanWeights {
                h_u: float::pow(10f64, rng.random_range(-2.0..2.0)),
                h_v: float::pow(10f64, rng.random_range(-2.0..2.0)),
                s: sc.s,
            };
            let data = human_data(&sc, &truth, random_start(&mut rng), 30);
            let mut window = Window::new(20);
            data.iter().for_each(|t| window.push(&sc, *t));
            let mut irl = Irl::new(
                &sc,
                IrlSettings {
                    theta0: [truth.h_u, truth.h_v, truth.s],
                    ..Default::default()
                },
            );
            let iters = irl.update(&sc, &window);
            assert_eq!(
                iters, 1,
                "predicted features equal the observed ones at the truth"
            );
            assert!(log_err(&irl, &truth) < 1e-12);
        }
    }

    #[test]
    fn weighted_features_scale_the_step_by_the_weight() {
        // with every component of theta equal to c, one weighted step is one unweighted step
        // of eta c; the default is unweighted and is not serialised (keys unchanged)
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let truth = HumanWeights {
            h_u: 0.05,
            h_v: 20.0,
            s: sc.s,
        };
        let data = human_data(&sc, &truth, random_start(&mut rng), 15);
        let mut window = Window::new(20);
        data.iter().for_each(|t| window.push(&sc, *t));
        // (Irl::new rescales theta0 to s = sc.s, so c = sc.s keeps it as given)
        let c = sc.s;
        let one_step = |features, eta| {
            let model = IrlModel {
                features,
                ..Default::default()
            };
            let settings = IrlSettings {
                theta0: [c, c, c],
                max_iter: 1,
                eta,
                ..Default::default()
            };
            let mut irl = Irl::with_model(&sc, settings, &model, Root::Global);
            irl.update(&sc, &window);
            irl.weights()
        };
        let (w, u) = (
            one_step(Weighting::Weighted, 0.01),
            one_step(Weighting::Unweighted, 0.01 * c),
        );
        for (a, b) in [(w.h_u, u.h_u), (w.h_v, u.h_v)] {
            assert!((a - b).abs() <= 1e-12 * b.abs(), "{a} vs {b}");
        }
        assert_ne!(one_step(Weighting::Unweighted, 0.01).h_v, w.h_v);
    }

    /// The authors' rescaling, by hand: log10 (h_u, h_v, s) = (1, -0.5, 3.3) after the
    /// iterations becomes (1, -0.5) * 3 / 3.3 with s = 1e3, where SPEC's scaling gives
    /// (1, -0.5) - 0.3 in log10.
    #[test]
    fn log_power_rescaling_by_hand() {
        let sc = Scenario::default();
        let theta = [10.0, float::pow(10f64, -0.5), float::pow(10f64, 3.3)];
        let mut irl = Irl::with_model(
            &sc,
            IrlSettings::default(),
            &IrlModel {
                rescale: Rescale::LogPower,
                ..Default::default()
            },
            Root::Global,
        );
        irl.theta = theta;
        irl.rescale(&sc);
        let w = irl.weights();
        assert!(
            (float::log10(w.h_u) - 3.0 / 3.3).abs() < 1e-12,
            "{}",
            float::log10(w.h_u)
        );
        assert!(
            (float::log10(w.h_v) + 1.5 / 3.3).abs() < 1e-12,
            "{}",
            float::log10(w.h_v)
        );
        assert_eq!(w.s, 1e3);
        let mut spec = Irl::new(&sc, IrlSettings::default());
        spec.theta = theta;
        spec.rescale(&sc);
        assert!((float::log10(spec.weights().h_u) - 0.7).abs() < 1e-12);
        assert!((float::log10(spec.weights().h_v) + 0.8).abs() < 1e-12);
    }

    #[test]
    fn rescaling_keeps_the_shared_weight() {
        let sc = Scenario::default();
        let irl = Irl::new(
            &sc,
            IrlSettings {
                theta0: [2.0, 4.0, 10.0],
                ..Default::default()
            },
        );
        assert_eq!(
            irl.weights(),
            HumanWeights {
                h_u: 200.0,
                h_v: 400.0,
                s: 1e3
            }
        );
    }

    /// Measures how well the SPEC's IRL (eta = 0.01, 20 iterations/step, G = 20) recovers the
    /// human's weights on data the human model generates; prints the figures for the report
    /// and asserts the direction (it moves towards the truth) in most draws.
    #[test]
    fn irl_moves_towards_the_truth_on_model_data() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let draws = 100;
        let start = Irl::new(&sc, IrlSettings::default());
        let mut within_half_0 = 0;
        let (mut closer, mut within_half_25, mut within_half_50, mut within_half_150) =
            (0, 0, 0, 0);
        let mut err_sum = [0.0; 4];
        for _ in 0..draws {
            let truth = HumanWeights {
                h_u: float::pow(10f64, rng.random_range(-2.0..2.0)),
                h_v: float::pow(10f64, rng.random_range(-2.0..2.0)),
                s: sc.s,
            };
            let data = human_data(&sc, &truth, random_start(&mut rng), 150);
            let e0 = log_err(&start, &truth);
            let e25 = log_err(
                &run_irl(&sc, IrlSettings::default(), &data[..25], 20),
                &truth,
            );
            let e50 = log_err(
                &run_irl(&sc, IrlSettings::default(), &data[..50], 20),
                &truth,
            );
            let e150 = log_err(&run_irl(&sc, IrlSettings::default(), &data, 20), &truth);
            closer += usize::from(e150 < e0);
            within_half_0 += usize::from(e0 < 0.5);
            within_half_25 += usize::from(e25 < 0.5);
            within_half_50 += usize::from(e50 < 0.5);
            within_half_150 += usize::from(e150 < 0.5);
            err_sum[0] += e0;
            err_sum[1] += e50;
            err_sum[2] += e150;
            err_sum[3] += e25;
        }
        let n = draws as f64;
        eprintln!(
            "IRL on model data ({draws} draws): closer after 150 steps in {closer}; max|log10 err| < 0.5 at the start in {within_half_0}, after 25 steps in {within_half_25}, 50 in {within_half_50}, 150 in {within_half_150}; mean max|log10 err| start {:.3}, 25 steps {:.3}, 50 steps {:.3}, 150 steps {:.3}",
            err_sum[0] / n,
            err_sum[3] / n,
            err_sum[1] / n,
            err_sum[2] / n
        );
        assert!(
            closer as f64 >= 0.7 * n,
            "IRL moved towards the truth in only {closer} of {draws}"
        );
        assert!(err_sum[2] < err_sum[0]);
    }
}
