//! Pieces shared by the science stages: grid axes and the validation of the scenario, MPC and
//! closed-loop settings that several stages embed.
use serde::{Deserialize, Serialize};

use crate::model::Scenario;
use crate::mpc::MpcSettings;
use crate::pipeline::{check_finite_range, check_range, ParamError};
use crate::sim::SimSettings;

/// `n` equally spaced points from `lo` to `hi` (both included).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Axis {
    pub lo: f64,
    pub hi: f64,
    pub n: usize,
}

impl Default for Axis {
    /// The paper's grid of log10 omega_2: -2, -1.5, ..., 2.
    fn default() -> Self {
        Axis {
            lo: -2.0,
            hi: 2.0,
            n: 9,
        }
    }
}

impl Axis {
    /// The `i`-th point.
    pub fn value(&self, i: usize) -> f64 {
        if self.n == 1 {
            return self.lo;
        }
        self.lo + (self.hi - self.lo) * i as f64 / (self.n - 1) as f64
    }
}

/// Checks an axis named `path`: 1..=101 points, finite bounds in [-8, 8], lo <= hi.
pub fn check_axis(path: &str, a: &Axis) -> Result<(), ParamError> {
    check_range(&format!("{path}.n"), a.n, 1, 101)?;
    check_finite_range(&format!("{path}.lo"), a.lo, -8.0, 8.0)?;
    check_finite_range(&format!("{path}.hi"), a.hi, -8.0, 8.0)?;
    if a.lo > a.hi || (a.n > 1 && a.lo == a.hi) {
        return Err(ParamError::new(
            path,
            format!("needs lo < hi, got lo = {}, hi = {}", a.lo, a.hi),
        ));
    }
    Ok(())
}

/// The params that every closed-loop kind (`bo_grid`, `evaluate`, `trajectories`) also reads
/// from a pipeline's `shared:` block: one source for the science settings of its stages.
pub const CLOSED_LOOP_SETTINGS: &[&str] = &["scenario", "mpc", "sim"];

/// Validates the embedded scenario, MPC and closed-loop settings, naming the offending field.
pub fn validate_science(
    sc: &Scenario,
    mpc: &MpcSettings,
    sim: &SimSettings,
) -> Result<(), ParamError> {
    check_finite_range("scenario.dt", sc.dt, 1e-3, 10.0)?;
    check_range("scenario.horizon", sc.horizon, 10, 10)?;
    check_finite_range("scenario.r", sc.r, 0.0, 1e3)?;
    check_finite_range("scenario.s", sc.s, 1e-6, 1e9)?;
    check_finite_range("scenario.v_max", sc.v_max, 0.1, 100.0)?;
    check_finite_range("scenario.a_min", sc.a_min, -100.0, -1e-3)?;
    check_finite_range("scenario.a_max", sc.a_max, 1e-3, 100.0)?;
    check_finite_range("scenario.length1", sc.length1, 1.0, 1e4)?;
    check_finite_range("scenario.length2", sc.length2, 1.0, 1e4)?;
    check_finite_range("scenario.conflict1", sc.conflict1, 0.0, sc.length1)?;
    check_finite_range("scenario.conflict2", sc.conflict2, 0.0, sc.length2)?;
    check_finite_range("scenario.gamma", sc.gamma, 1e-6, 1e6)?;
    mpc.validate()
        .map_err(|e| ParamError::new("mpc", e.to_string()))?;
    sim.validate()
        .map_err(|e| ParamError::new(format!("sim.{}", e.field), e.to_string()))
}

/// The tables of a stage that has exactly one unit (its `finalize` adds metrics only).
pub fn single_unit(
    kind: &str,
    mut units: Vec<crate::pipeline::Tables>,
) -> Result<crate::pipeline::Tables, crate::pipeline::StageError> {
    match (units.pop(), units.is_empty()) {
        (Some(t), true) => Ok(t),
        _ => Err(crate::pipeline::StageError::msg(format!(
            "{kind} expects exactly one unit"
        ))),
    }
}
