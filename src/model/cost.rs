//! The true costs of a closed-loop run (SPEC sec. 6): the evaluation cost
//! `J = alpha t_f + beta E + lambda [D_min < r]` and the BO cost, which replaces the indicator
//! by `sigmoid(-k (D_min - r))` (the paper's smoothing, `k = 100`).
use serde::{Deserialize, Serialize};

use crate::float;

/// Weights of the true cost. Defaults: `alpha = beta = 1`, `lambda = 1e3`, `sharpness = 100`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CostWeights {
    /// Weight of the exit time t_f (per s).
    pub alpha: f64,
    /// Weight of the fuel E (per ml).
    pub beta: f64,
    /// Penalty of an unsafe run.
    pub lambda: f64,
    /// Slope k of the BO cost's sigmoid (per m).
    pub sharpness: f64,
}

impl Default for CostWeights {
    fn default() -> Self {
        CostWeights {
            alpha: 1.0,
            beta: 1.0,
            lambda: 1e3,
            sharpness: 100.0,
        }
    }
}

/// A settings field outside its allowed range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} = {value} is out of range: {allowed}")]
pub struct RangeError {
    pub field: &'static str,
    pub value: f64,
    pub allowed: &'static str,
}

impl RangeError {
    /// Ok if `value` is finite and > 0 (weights, step sizes, tolerances), else the error.
    pub fn check_positive(field: &'static str, value: f64) -> Result<(), RangeError> {
        if value.is_finite() && value > 0.0 {
            Ok(())
        } else {
            Err(RangeError {
                field,
                value,
                allowed: "finite and > 0",
            })
        }
    }
}

impl CostWeights {
    /// All weights must be finite and non-negative.
    pub fn validate(&self) -> Result<(), RangeError> {
        for (field, value) in [
            ("cost.alpha", self.alpha),
            ("cost.beta", self.beta),
            ("cost.lambda", self.lambda),
            ("cost.sharpness", self.sharpness),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(RangeError {
                    field,
                    value,
                    allowed: "finite and >= 0",
                });
            }
        }
        Ok(())
    }

    /// Evaluation cost `alpha t_f + beta E + lambda [D_min < r]`.
    pub fn evaluation(&self, t_f: f64, energy: f64, d_min: f64, r: f64) -> f64 {
        let unsafe_ = if d_min < r { 1.0 } else { 0.0 };
        self.alpha * t_f + self.beta * energy + self.lambda * unsafe_
    }

    /// BO cost `alpha t_f + beta E + lambda sigmoid(-k (D_min - r))`.
    pub fn bo(&self, t_f: f64, energy: f64, d_min: f64, r: f64) -> f64 {
        self.alpha * t_f + self.beta * energy + self.lambda * sigmoid(-self.sharpness * (d_min - r))
    }
}

/// The logistic function, evaluated without overflow for large |x|.
pub fn sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        1.0 / (1.0 + float::exp(-x))
    } else {
        let e = float::exp(x);
        e / (1.0 + e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn costs_follow_the_spec() {
        let w = CostWeights::default();
        assert_eq!(w.evaluation(9.0, 20.0, 12.0, 10.0), 29.0);
        assert_eq!(w.evaluation(9.0, 20.0, 9.99, 10.0), 1029.0);
        // At D_min = r the sigmoid is one half.
        assert!((w.bo(9.0, 20.0, 10.0, 10.0) - 529.0).abs() < 1e-12);
        // 0.1 m inside: sigmoid(10) = 0.9999546
        let inside = w.bo(0.0, 0.0, 9.9, 10.0);
        assert!((inside - 1e3 / (1.0 + float::exp(-10.0f64))).abs() < 1e-9);
        assert!(w.bo(0.0, 0.0, 40.0, 10.0) < 1e-300 + 1e-9);
        assert!(sigmoid(-800.0) >= 0.0 && sigmoid(800.0) == 1.0);
        assert!(w.validate().is_ok());
        let bad = CostWeights { lambda: -1.0, ..w };
        assert_eq!(bad.validate().unwrap_err().field, "cost.lambda");
    }
}
