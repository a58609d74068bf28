//! What one closed-loop run yields (SPEC sec. 6): the outcome the experiment measures and,
//! on request, the trajectory.
use serde::{Deserialize, Serialize};

use crate::mpc::MpcStatus;

/// Which vehicle reached the conflict point first (`d_i >= 0`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum First {
    Cav,
    Hdv,
    /// Neither reached it before the run stopped.
    None,
}

impl First {
    pub fn as_str(self) -> &'static str {
        match self {
            First::Cav => "cav",
            First::Hdv => "hdv",
            First::None => "none",
        }
    }
}

/// The outcome of one run, settled when the CAV leaves its zone (or after `steps_max`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// CAV exit time (s), interpolated inside the exit step; `T steps_max` if it never left.
    pub t_f: f64,
    /// CAV fuel inside the zone (ml).
    pub energy: f64,
    /// Smallest separation over the simulated states, the initial one included (m).
    pub d_min: f64,
    /// `d_min >= r`.
    pub safe: bool,
    /// Evaluation cost `alpha t_f + beta E + lambda [D_min < r]`.
    pub cost: f64,
    /// BO cost (sigmoid instead of the indicator).
    pub cost_bo: f64,
    /// Steps simulated until the outcome was settled.
    pub steps: usize,
    /// Whether the CAV left its zone within `steps_max`.
    pub exited: bool,
    pub first: First,
    /// MPC solves that went elastic (hard problem infeasible).
    pub elastic_solves: u32,
    /// MPC solves that hit the iteration limit or numerical trouble.
    pub failed_solves: u32,
    /// MPC iterations, summed over the run.
    pub solver_iterations: u64,
    /// Estimator iterations, summed over the run.
    pub estimator_iterations: u64,
    /// The weights of the last MPC solve (CAV a_u, a_v; HDV as believed h_u, h_v).
    pub a_u: f64,
    pub a_v: f64,
    pub h_u: f64,
    pub h_v: f64,
    /// Final SVO angle (rad), for `svo` only.
    pub phi: Option<f64>,
}

/// One step of a trajectory: the state at `t`, the inputs applied from it (NaN on the last
/// row), the weights of that step's MPC solve and the estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryRow {
    pub step: usize,
    pub t: f64,
    pub p1: f64,
    pub v1: f64,
    pub a1: f64,
    pub p2: f64,
    pub v2: f64,
    pub a2: f64,
    pub separation: f64,
    pub a_u: f64,
    pub a_v: f64,
    pub h_u: f64,
    pub h_v: f64,
    /// SVO angle (NaN unless `svo`).
    pub phi: f64,
    /// `None` on the last row (no solve from the final state).
    pub status: Option<MpcStatus>,
    pub solver_iterations: u32,
}

/// Per-step record of a run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    pub rows: Vec<TrajectoryRow>,
}
