//! Scenario constants of SPEC sec. 1-3 and 6, as one typed settings struct so a pipeline
//! can override any of them. Defaults are the SPEC's values.
use serde::{Deserialize, Serialize};

/// Geometry, limits and shared weights of the intersection crossing (SPEC sec. 1-3, 6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scenario {
    /// Sampling time T (s).
    pub dt: f64,
    /// MPC horizon H (steps).
    pub horizon: usize,
    /// CAV (vehicle 1) path length inside the control zone (m).
    pub length1: f64,
    /// HDV (vehicle 2) path length inside the control zone (m).
    pub length2: f64,
    /// CAV conflict point, metres from its entry.
    pub conflict1: f64,
    /// HDV conflict point, metres from its entry.
    pub conflict2: f64,
    /// Acceleration bounds (m/s^2).
    pub a_min: f64,
    pub a_max: f64,
    /// Speed limit and reference speed v_max (m/s).
    pub v_max: f64,
    /// Safety radius r (m).
    pub r: f64,
    /// Shared (safety) weight omega_12 = s.
    pub s: f64,
    /// gamma inside the log barrier.
    pub gamma: f64,
}

impl Default for Scenario {
    fn default() -> Self {
        Scenario {
            dt: 0.2,
            horizon: 10,
            length1: 98.6,
            length2: 100.0,
            conflict1: 50.0,
            conflict2: 54.8,
            a_min: -5.0,
            a_max: 3.0,
            v_max: 12.0,
            r: 10.0,
            s: 1e3,
            gamma: 1.0,
        }
    }
}
