//! Vehicles on their paths (SPEC sec. 1): clamped double-integrator dynamics and the geometry
//! of the crossing (distances to the conflict point, separation, exits).
use serde::{Deserialize, Serialize};

use crate::float;

use super::Scenario;

/// The state of the pair relative to the conflict point, as the MPC, the human and the
/// estimators see it: distances to the conflict (d = p - c, negative before it) and speeds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MpcState {
    pub d1: f64,
    pub v1: f64,
    pub d2: f64,
    pub v2: f64,
}

/// One vehicle: position from its entry `p` (m) and speed `v` (m/s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Vehicle {
    pub p: f64,
    pub v: f64,
}

impl Vehicle {
    /// Clamps a commanded acceleration as the simulated vehicle does (SPEC sec. 1): into
    /// `[a_min, a_max]` and so that the next speed is not negative. `v_max` is not enforced.
    pub fn clamp_accel(&self, sc: &Scenario, a: f64) -> f64 {
        let a = if a.is_nan() { 0.0 } else { a };
        // v + T a >= 0  <=>  a >= -v / T; never below a_min (a stopped car cannot brake more).
        let lo = sc.a_min.max(-self.v / sc.dt).min(sc.a_max);
        a.clamp(lo, sc.a_max)
    }

    /// The state one sampling period later under the (already clamped) acceleration `a`:
    /// `p' = p + T v + T^2/2 a`, `v' = v + T a` (SPEC sec. 1). `v'` is floored at 0 to absorb
    /// rounding in `v + T (-v/T)`.
    pub fn advance(&self, sc: &Scenario, a: f64) -> Vehicle {
        let t = sc.dt;
        Vehicle {
            p: self.p + t * self.v + 0.5 * t * t * a,
            v: (self.v + t * a).max(0.0),
        }
    }
}

/// Both vehicles: 1 = CAV, 2 = HDV.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pair {
    pub cav: Vehicle,
    pub hdv: Vehicle,
}

impl Pair {
    /// Distances to the conflict point `d_i = p_i - c_i` and speeds: what the MPC plans from.
    pub fn relative(&self, sc: &Scenario) -> MpcState {
        MpcState {
            d1: self.cav.p - sc.conflict1,
            v1: self.cav.v,
            d2: self.hdv.p - sc.conflict2,
            v2: self.hdv.v,
        }
    }

    /// Separation `D = sqrt(d1^2 + d2^2)` (SPEC sec. 1).
    pub fn separation(&self, sc: &Scenario) -> f64 {
        let x = self.relative(sc);
        float::hypot(x.d1, x.d2)
    }

    /// Whether the CAV has left its zone (strict: `p1 > length1`, SPEC sec. 6).
    pub fn cav_exited(&self, sc: &Scenario) -> bool {
        self.cav.p > sc.length1
    }

    /// Whether the HDV has left its zone (strict: `p2 > length2`).
    pub fn hdv_exited(&self, sc: &Scenario) -> bool {
        self.hdv.p > sc.length2
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamp_respects_bounds_and_keeps_speed_nonnegative() {
        let sc = Scenario::default();
        let car = Vehicle { p: 0.0, v: 0.4 };
        // -v/T = -2 is tighter than a_min = -5.
        assert_eq!(car.clamp_accel(&sc, -5.0), -2.0);
        assert_eq!(car.clamp_accel(&sc, 9.0), 3.0);
        assert_eq!(car.clamp_accel(&sc, 1.0), 1.0);
        assert_eq!(car.clamp_accel(&sc, f64::NAN), 0.0);
        let fast = Vehicle { p: 0.0, v: 11.0 };
        assert_eq!(fast.clamp_accel(&sc, -7.0), -5.0);
        let stopped = Vehicle { p: 0.0, v: 0.0 };
        assert_eq!(stopped.clamp_accel(&sc, -1.0), 0.0);
        assert_eq!(stopped.advance(&sc, 0.0).v, 0.0);
        let next = car.advance(&sc, car.clamp_accel(&sc, -5.0));
        assert!(next.v >= 0.0 && next.v < 1e-15);
        // p' = 0 + 0.2*0.4 + 0.02*(-2) = 0.04
        assert!((next.p - 0.04).abs() < 1e-15);
    }

    #[test]
    fn separation_uses_each_vehicles_conflict_point() {
        let sc = Scenario::default();
        let pair = Pair {
            cav: Vehicle { p: 47.0, v: 1.0 },
            hdv: Vehicle { p: 50.8, v: 1.0 },
        };
        // d1 = -3, d2 = -4
        assert!((pair.separation(&sc) - 5.0).abs() < 1e-12);
    }
}
