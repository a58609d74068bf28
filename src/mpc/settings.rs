//! Settings of the MPC solvers: one typed struct with documented defaults and `validate()`.
use serde::{Deserialize, Serialize};

use super::types::SolverKind;

/// Settings of the MPC solve (SPEC sec. 2). Tolerances refer to the scaled problem (objective
/// times `1 / max(weights)`, dimensionless constraint rows; see `problem`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct MpcSettings {
    /// Which solver backs the MPC. Default: `dense` (interior point).
    pub solver: SolverKind,
    /// Scaled KKT tolerance (stationarity, feasibility, complementarity). Default 1e-9 (why:
    /// docs/tuning.md).
    pub tol: f64,
    /// Largest hard-constraint violation (physical units: m, m/s, m/s^2) still reported as
    /// `solved`; above it the answer is `elastic`. Default 1e-6.
    pub feasibility_tol: f64,
    /// Iteration limit of the interior-point method. Default 100.
    pub max_iter: u32,
    /// Iteration limit of the Clarabel SQP. Default 60.
    pub sqp_max_iter: u32,
    /// Exact L1 penalty on the elastic slacks of the speed and safety rows (scaled units;
    /// must exceed the largest multiplier of a feasible problem). Default 1e4.
    pub elastic_penalty: f64,
    /// Barrier parameter at a cold start. Default 0.01.
    pub mu_init: f64,
    /// Barrier parameter at a warm start. Default 1e-5.
    pub mu_warm: f64,
    /// Smallest multiplier kept from a warm start, except for rows that no plan in the box
    /// brings near their bound (those start central). Default 1e-3.
    pub warm_dual_floor: f64,
    /// Relative push of a start into the interior of the acceleration box (fraction of its
    /// width). Default 1e-3.
    pub bound_push: f64,
    /// When the default solver ends without a solution (max_iterations or numerical_error),
    /// and its cold retry of a warm start did too, retry with Clarabel SQP from the same
    /// start. Default true.
    pub fallback: bool,
    /// Use Mehrotra's second-order corrector in the interior-point direction. Default true.
    pub mehrotra_corrector: bool,
}

impl Default for MpcSettings {
    fn default() -> Self {
        MpcSettings {
            solver: SolverKind::Dense,
            tol: 1e-9,
            feasibility_tol: 1e-6,
            max_iter: 100,
            sqp_max_iter: 60,
            elastic_penalty: 1e4,
            mu_init: 0.01,
            mu_warm: 1e-5,
            warm_dual_floor: 1e-3,
            bound_push: 1e-3,
            fallback: true,
            mehrotra_corrector: true,
        }
    }
}

/// A setting outside its allowed range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("mpc setting `{field}` = {value} is out of range: allowed {allowed}")]
pub struct MpcConfigError {
    pub field: &'static str,
    pub value: f64,
    pub allowed: &'static str,
}

impl MpcSettings {
    /// Checks every field against its allowed range; the error names the field and the range.
    pub fn validate(&self) -> Result<(), MpcConfigError> {
        let check = |field: &'static str, value: f64, ok: bool, allowed: &'static str| {
            if ok && value.is_finite() {
                Ok(())
            } else {
                Err(MpcConfigError {
                    field,
                    value,
                    allowed,
                })
            }
        };
        check(
            "tol",
            self.tol,
            self.tol >= 1e-14 && self.tol <= 1e-3,
            "[1e-14, 1e-3]",
        )?;
        check(
            "feasibility_tol",
            self.feasibility_tol,
            self.feasibility_tol >= 1e-12 && self.feasibility_tol <= 1e-1,
            "[1e-12, 0.1]",
        )?;
        check(
            "max_iter",
            self.max_iter as f64,
            (1..=10_000).contains(&self.max_iter),
            "1..=10000",
        )?;
        check(
            "sqp_max_iter",
            self.sqp_max_iter as f64,
            (1..=10_000).contains(&self.sqp_max_iter),
            "1..=10000",
        )?;
        check(
            "elastic_penalty",
            self.elastic_penalty,
            self.elastic_penalty >= 1.0 && self.elastic_penalty <= 1e10,
            "[1, 1e10]",
        )?;
        check(
            "mu_init",
            self.mu_init,
            self.mu_init >= 1e-10 && self.mu_init <= 1e3,
            "[1e-10, 1e3]",
        )?;
        check(
            "mu_warm",
            self.mu_warm,
            self.mu_warm >= 1e-12 && self.mu_warm <= 1e3,
            "[1e-12, 1e3]",
        )?;
        check(
            "warm_dual_floor",
            self.warm_dual_floor,
            self.warm_dual_floor >= 0.0 && self.warm_dual_floor <= 1.0,
            "[0, 1]",
        )?;
        check(
            "bound_push",
            self.bound_push,
            self.bound_push > 0.0 && self.bound_push <= 0.25,
            "(0, 0.25]",
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_name_the_field() {
        MpcSettings::default().validate().unwrap();
        let s = MpcSettings {
            tol: 0.5,
            ..Default::default()
        };
        let e = s.validate().unwrap_err();
        assert_eq!(e.field, "tol");
        assert!(e.to_string().contains("tol") && e.to_string().contains("[1e-14, 1e-3]"));
        let s = MpcSettings {
            elastic_penalty: f64::NAN,
            ..Default::default()
        };
        assert_eq!(s.validate().unwrap_err().field, "elastic_penalty");
        let s = MpcSettings {
            max_iter: 0,
            ..Default::default()
        };
        assert_eq!(s.validate().unwrap_err().field, "max_iter");
    }

    #[test]
    fn serde_defaults_and_unknown_fields() {
        let s: MpcSettings = serde_json::from_str(r#"{"solver": "clarabel-sqp"}"#).unwrap();
        assert_eq!(s.solver, SolverKind::ClarabelSqp);
        assert_eq!(s.tol, MpcSettings::default().tol);
        assert!(serde_json::from_str::<MpcSettings>(r#"{"tolerance": 1}"#).is_err());
    }
}
