//! Interface types of the MPC shared with the simulator and the CLI.
use serde::{Deserialize, Serialize};

/// Number of decision variables: H accelerations per vehicle, u1_0..u1_{H-1} then u2_0..u2_{H-1}.
pub const NU: usize = 20;

/// The measured state the MPC plans from (model vocabulary, defined in [`crate::model`]).
pub use crate::model::MpcState;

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

/// The MPC's model options (`sim.model`'s constraint and warm-up keys; SPEC sec. 9 (g),
/// (h)). Defaults are SPEC's.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MpcModel {
    /// (g) The bounds on the human's predicted speed.
    #[serde(skip_serializing_if = "is_default")]
    pub hdv_speed_bound: HdvSpeedBound,
    /// (h) The hard safety constraint.
    #[serde(skip_serializing_if = "is_default")]
    pub safety: Safety,
    /// (h) Added to `r^2` in the hard safety constraint (m^2, 0..=10; the authors: 1e-3 in
    /// `BayOpt/`, 1e-4 in `Sim/`).
    #[serde(skip_serializing_if = "is_default")]
    pub safety_margin: f64,
    /// A warm-up solve before each run.
    #[serde(skip_serializing_if = "is_default")]
    pub warm_up: WarmUp,
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

impl MpcModel {
    /// Checks the one numeric option.
    pub fn validate(&self) -> Result<(), crate::model::cost::RangeError> {
        if !(self.safety_margin.is_finite() && (0.0..=10.0).contains(&self.safety_margin)) {
            return Err(crate::model::cost::RangeError {
                field: "model.safety_margin",
                value: self.safety_margin,
                allowed: "[0, 10]",
            });
        }
        Ok(())
    }
}

/// The constraint rows that the model's options change (SPEC sec. 2 and 9).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Constraints {
    /// Lower bound on the HDV's predicted speed (m/s): 0 (SPEC), or out of reach (no bound:
    /// below the speed that full braking can reach within the horizon).
    pub hdv_speed_floor: f64,
    /// Bound the HDV's predicted speed by `v_max` too.
    pub hdv_speed_ceiling: bool,
    /// The safety rows `d1^2 + d2^2 >= r^2 + margin` with this margin (m^2); `None` drops them
    /// (the rows then read `d1^2 + d2^2 >= 0`, which every state meets).
    pub safety_margin: Option<f64>,
}

impl Default for Constraints {
    fn default() -> Self {
        Constraints {
            hdv_speed_floor: 0.0,
            hdv_speed_ceiling: false,
            safety_margin: Some(0.0),
        }
    }
}

impl Constraints {
    /// The constraints of a model; an absent HDV bound sits at `-2 v_max`, which the HDV's
    /// predicted speed (>= v2 - 5 m/s^2 * 2 s with v2 >= 0) never reaches.
    pub fn of(model: &MpcModel) -> Self {
        Constraints {
            hdv_speed_floor: match model.hdv_speed_bound {
                HdvSpeedBound::Lower | HdvSpeedBound::Both => 0.0,
                HdvSpeedBound::None => -24.0,
            },
            hdv_speed_ceiling: model.hdv_speed_bound == HdvSpeedBound::Both,
            safety_margin: match model.safety {
                Safety::Hard => Some(model.safety_margin),
                Safety::None => None,
            },
        }
    }
}

/// Objective weights: CAV (a_u, a_v) = omega_1, HDV as believed (h_u, h_v) = omega_2, shared s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MpcWeights {
    pub a_u: f64,
    pub a_v: f64,
    pub h_u: f64,
    pub h_v: f64,
    pub s: f64,
}

/// How a solve ended. Non-convergence is a status, not an error: every solve returns a
/// finite action.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MpcStatus {
    /// Converged on the hard problem.
    Solved,
    /// The hard problem looked infeasible; the elastic (L1-penalised slack) problem was solved.
    Elastic,
    /// Iteration limit reached; the best iterate is returned.
    MaxIterations,
    /// Numerical trouble; a safe fallback action is returned.
    NumericalError,
}

impl MpcStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            MpcStatus::Solved => "solved",
            MpcStatus::Elastic => "elastic",
            MpcStatus::MaxIterations => "max_iterations",
            MpcStatus::NumericalError => "numerical_error",
        }
    }
}

/// Which solver backs the MPC.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SolverKind {
    /// Dense primal-dual interior point on nalgebra (default).
    #[default]
    Dense,
    /// SQP with Clarabel QP subproblems (cross-check and fallback).
    ClarabelSqp,
}

/// Result of one MPC solve. (Its objective J of SPEC sec. 2 is `Problem::objective(&u)`:
/// closed loops never read it, and it cost 1.7 % of a known loop to compute per solve.)
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcSolution {
    /// u1_0..u1_9 then u2_0..u2_9.
    pub u: [f64; NU],
    pub status: MpcStatus,
    /// Largest violation of the hard constraints at `u` (0 when feasible).
    pub max_violation: f64,
    pub iterations: u32,
}
