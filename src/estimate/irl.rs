//! Moving-horizon inverse reinforcement learning of the human's weights (SPEC sec. 4):
//! `theta = (h_u, h_v, s)`, warm-started step to step; each step up to `max_iter` iterations of
//! `theta <- clamp(theta + eta (mean f_pred - mean f_obs), lower, upper)` over the window,
//! stopping once `max |delta log10 theta| < tol`; then theta is rescaled so that `s` equals the
//! scenario's shared weight (scaling all weights does not change the human's choice).
use serde::{Deserialize, Serialize};

use super::features::{mean_observed, mean_predicted};
use super::Window;
use crate::hdv::HumanWeights;
use crate::model::cost::RangeError;
use crate::model::Scenario;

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
        let pos = |field, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(RangeError {
                    field,
                    value,
                    allowed: "finite and > 0",
                })
            }
        };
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
}

impl Irl {
    /// Starts from `settings.theta0`, rescaled to the scenario's shared weight.
    pub fn new(sc: &Scenario, settings: IrlSettings) -> Self {
        let mut irl = Irl {
            theta: settings.theta0,
            settings,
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
        let k = sc.s / self.theta[2];
        self.theta = [self.theta[0] * k, self.theta[1] * k, sc.s];
    }

    /// One step of moving-horizon IRL over the window; returns the iterations done.
    pub fn update(&mut self, sc: &Scenario, window: &Window) -> u32 {
        if window.is_empty() {
            return 0;
        }
        let st = &self.settings;
        let obs = mean_observed(sc, window.iter());
        let mut iters = 0;
        while iters < st.max_iter {
            iters += 1;
            let w = HumanWeights {
                h_u: self.theta[0],
                h_v: self.theta[1],
                s: self.theta[2],
            };
            let pred = mean_predicted(sc, &w, window.iter());
            let mut change = 0.0f64;
            for i in 0..3 {
                let next = (self.theta[i] + st.eta * (pred[i] - obs[i])).clamp(st.lower, st.upper);
                change = change.max((next.log10() - self.theta[i].log10()).abs());
                self.theta[i] = next;
            }
            if change < st.tol {
                break;
            }
        }
        self.rescale(sc);
        iters
    }
}
