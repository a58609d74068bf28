//! The condensed MPC problem of SPEC sec. 2: the 20 accelerations are the only variables,
//! speeds and distances are affine in them, so objective, constraints and all derivatives
//! have closed forms.
//!
//! Predicted states (SPEC sec. 1 dynamics, condensed):
//! `v_{k+1} = v_0 + T sum_{j<=k} u_j`,
//! `d_{k+1} = d_0 + (k+1) T v_0 + T^2 sum_{j<=k} (k - j + 1/2) u_j`.
//!
//! Two views of the same problem live here:
//! - dense, straightforward evaluations (`gradient`, `hessian`, `constraint_jacobian`, ...)
//!   that tests and the Clarabel SQP use;
//! - structured O(H) kernels (`kernel::Kernel`: `eval`, `jt_mul_into`, `j_mul_into`,
//!   `stages_into`, the condensed matrix by its parts along the horizon) that the
//!   interior-point method uses in its hot path, for one problem per lane. Tests check the
//!   second against the first.
//!
//! Scaling (what the solvers see): the objective is multiplied by `obj_scale = 1 / max(weights)`;
//! constraint rows are dimensionless: speed rows divided by `v_max`, safety rows
//! `(d1^2 + d2^2 - r^2) / r^2`. Every row reads `c_i(u) >= 0`.
#![allow(clippy::needless_range_loop)] // parallel arrays indexed by row read best with indices

use nalgebra::{SMatrix, SVector};

use super::types::{Constraints, MpcState, MpcWeights, NU};
use crate::float;
use crate::model::Scenario;

/// `v` limited to `[lo, hi]` without `f64::clamp`'s panics (NaN in, NaN or a bound out):
/// solvers must never panic, whatever the numbers.
#[inline]
pub(crate) fn clip(v: f64, lo: f64, hi: f64) -> f64 {
    v.max(lo).min(hi)
}

/// Horizon H (steps): half of [`NU`].
pub const H: usize = NU / 2;
/// Number of general constraint rows (the acceleration bounds are handled as a box).
pub const NC: usize = 4 * H;

/// 20-vector of decision variables (u1_0..u1_9, u2_0..u2_9).
pub type Vec20 = SVector<f64, NU>;
/// 20x20 matrix.
pub type Mat20 = SMatrix<f64, NU, NU>;
/// Constraint Jacobian (rows x variables).
pub type Jacobian = SMatrix<f64, NC, NU>;

/// Which constraint a row is (rows are grouped by kind, each kind has H rows, k = 0..H-1
/// constrains the state at step k+1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RowKind {
    /// `v1_{k+1} >= 0`
    CavSpeedMin,
    /// `v1_{k+1} <= v_max`
    CavSpeedMax,
    /// `v2_{k+1} >= 0`
    HdvSpeedMin,
    /// `d1_{k+1}^2 + d2_{k+1}^2 >= r^2`
    Safety,
}

impl RowKind {
    /// Kind and step index of constraint row `i`.
    pub fn of_row(i: usize) -> (RowKind, usize) {
        let kind = match i / H {
            0 => RowKind::CavSpeedMin,
            1 => RowKind::CavSpeedMax,
            2 => RowKind::HdvSpeedMin,
            _ => RowKind::Safety,
        };
        (kind, i % H)
    }
}

use super::kernel::{Kernel, SAFE, V1MAX, V1MIN, V2MIN};

/// Lagrange multipliers of the scaled problem: `rows` for `c_i >= 0` (nonnegative, at most the
/// elastic penalty), `lower`/`upper` for the acceleration box.
/// (Of one problem, or of one problem per lane.)
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Multipliers<L = f64> {
    pub rows: [L; NC],
    pub lower: [L; NU],
    pub upper: [L; NU],
}

impl Default for Multipliers {
    fn default() -> Self {
        Multipliers {
            rows: [0.0; NC],
            lower: [0.0; NU],
            upper: [0.0; NU],
        }
    }
}

/// First-order optimality measures of a point and multipliers for the (elastic) scaled problem.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KktResidual {
    /// `|grad f - J^T y - z_l + z_u|_inf` (scaled objective).
    pub stationarity: f64,
    /// Largest violation of the box (m/s^2); rows may be violated in the elastic problem and
    /// are measured through the elastic slack instead.
    pub box_violation: f64,
    /// Largest complementarity product: `y_i (c_i + e_i)`, `(rho - y_i) e_i`, box products,
    /// with the optimal elastic slack `e_i = max(0, -c_i)`.
    pub complementarity: f64,
    /// Largest violation of the multiplier signs (`0 <= y <= rho`, `z >= 0`).
    pub dual_sign: f64,
}

impl KktResidual {
    pub fn max(&self) -> f64 {
        self.stationarity
            .max(self.box_violation)
            .max(self.complementarity)
            .max(self.dual_sign)
    }
}

/// Predicted states at steps 1..=H (of one problem, or of one problem per lane).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trajectory<L = f64> {
    pub v1: [L; H],
    pub d1: [L; H],
    pub v2: [L; H],
    pub d2: [L; H],
}

/// One MPC instance: scenario constants, measured state and weights.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Problem {
    pub state: MpcState,
    pub weights: MpcWeights,
    pub dt: f64,
    pub a_min: f64,
    pub a_max: f64,
    pub v_max: f64,
    pub r: f64,
    pub gamma: f64,
    /// Objective scale used by the solvers: `1 / max(a_u, a_v, h_u, h_v, s)`.
    pub obj_scale: f64,
    /// Lower bound of the HDV's predicted speed (0; see [`Constraints`]).
    pub v2_floor: f64,
    /// Also bound the HDV's predicted speed by `v_max` (the authors' BO code). The HDV rows
    /// then read `(v2 - floor)(v_max - v2) / v_max^2 >= 0`: one concave row per step for the
    /// two-sided bound, so the row count stays `NC`.
    pub v2_two_sided: bool,
    /// Right-hand side of the safety rows, `r^2 + margin` (0 when they are dropped); the rows
    /// stay scaled by `1 / r^2`.
    pub safety_r2: f64,
    /// `sqrt(safety_r2)`: the distance below which a state violates the safety rows.
    pub safety_radius: f64,
}

impl Problem {
    pub fn new(scenario: &Scenario, state: MpcState, weights: MpcWeights) -> Self {
        let wmax = weights
            .a_u
            .max(weights.a_v)
            .max(weights.h_u)
            .max(weights.h_v)
            .max(weights.s);
        let obj_scale = if wmax.is_finite() && wmax > 0.0 {
            1.0 / wmax
        } else {
            1.0
        };
        Problem {
            state,
            weights,
            dt: scenario.dt,
            a_min: scenario.a_min,
            a_max: scenario.a_max,
            v_max: scenario.v_max,
            r: scenario.r,
            gamma: scenario.gamma,
            obj_scale,
            v2_floor: 0.0,
            v2_two_sided: false,
            safety_r2: scenario.r * scenario.r,
            safety_radius: scenario.r,
        }
    }

    /// This problem under other constraint rows (the model options of SPEC sec. 9).
    pub fn with_constraints(mut self, c: &Constraints) -> Self {
        self.v2_floor = c.hdv_speed_floor;
        self.v2_two_sided = c.hdv_speed_ceiling;
        (self.safety_r2, self.safety_radius) = match c.safety_margin {
            // exactly SPEC's numbers at margin 0
            Some(m) if m != 0.0 => {
                let r2 = self.r * self.r + m;
                (r2, r2.sqrt())
            }
            Some(_) => (self.r * self.r, self.r),
            None => (0.0, 0.0),
        };
        self
    }

    /// True when every input number is finite, the weights nonnegative and the scenario
    /// constants usable (positive time step, radius, speed limit, gamma; a_min < a_max).
    pub fn inputs_finite(&self) -> bool {
        let x = &self.state;
        let w = &self.weights;
        [x.d1, x.v1, x.d2, x.v2, w.a_u, w.a_v, w.h_u, w.h_v, w.s]
            .iter()
            .all(|v| v.is_finite())
            && [w.a_u, w.a_v, w.h_u, w.h_v, w.s].iter().all(|v| *v >= 0.0)
            && [
                self.dt, self.a_min, self.a_max, self.v_max, self.r, self.gamma,
            ]
            .iter()
            .all(|v| v.is_finite())
            && self.a_min < self.a_max
            && self.dt > 0.0
            && self.v_max > 0.0
            && self.r > 0.0
            && self.gamma > 0.0
    }

    /// Coefficient of `u_j` in `d_{k+1}`: `T^2 (k - j + 1/2)` for `j <= k`, else 0.
    #[inline]
    pub fn bd(&self, k: usize, j: usize) -> f64 {
        if j <= k {
            self.dt * self.dt * ((k - j) as f64 + 0.5)
        } else {
            0.0
        }
    }

    /// Predicted speeds and distances to the conflict, by the dynamics recursion.
    pub fn trajectory(&self, u: &[f64; NU]) -> Trajectory {
        Kernel::of(self).trajectory(u)
    }

    /// Objective J of SPEC sec. 2 (unscaled).
    pub fn objective(&self, u: &[f64; NU]) -> f64 {
        let tr = self.trajectory(u);
        self.objective_of(u, &tr)
    }

    /// [`Problem::objective`] of `u` with its trajectory `tr`.
    pub(crate) fn objective_of(&self, u: &[f64; NU], tr: &Trajectory) -> f64 {
        let w = &self.weights;
        let vm = self.v_max;
        let mut j = 0.0;
        for k in 0..H {
            let q = tr.d1[k] * tr.d1[k] + tr.d2[k] * tr.d2[k];
            j += w.a_u * u[k] * u[k]
                + w.h_u * u[H + k] * u[H + k]
                + w.a_v * (tr.v1[k] - vm).powi(2)
                + w.h_v * (tr.v2[k] - vm).powi(2)
                - w.s * float::ln(self.gamma * q);
        }
        j
    }

    /// Gradient of J (unscaled), dense evaluation from the condensed maps.
    pub fn gradient(&self, u: &[f64; NU]) -> [f64; NU] {
        let w = &self.weights;
        let tr = self.trajectory(u);
        let mut g = [0.0; NU];
        for j in 0..H {
            g[j] = 2.0 * w.a_u * u[j];
            g[H + j] = 2.0 * w.h_u * u[H + j];
            for k in j..H {
                let q = tr.d1[k].powi(2) + tr.d2[k].powi(2);
                g[j] += 2.0 * w.a_v * (tr.v1[k] - self.v_max) * self.dt
                    - w.s * 2.0 * tr.d1[k] * self.bd(k, j) / q;
                g[H + j] += 2.0 * w.h_v * (tr.v2[k] - self.v_max) * self.dt
                    - w.s * 2.0 * tr.d2[k] * self.bd(k, j) / q;
            }
        }
        g
    }

    /// Hessian of J (unscaled), dense evaluation.
    pub fn hessian(&self, u: &[f64; NU]) -> Mat20 {
        let w = &self.weights;
        let tr = self.trajectory(u);
        let t2 = self.dt * self.dt;
        let mut hm = Mat20::zeros();
        for i in 0..H {
            hm[(i, i)] += 2.0 * w.a_u;
            hm[(H + i, H + i)] += 2.0 * w.h_u;
        }
        for k in 0..H {
            let q = tr.d1[k].powi(2) + tr.d2[k].powi(2);
            let (d1, d2) = (tr.d1[k], tr.d2[k]);
            let c11 = w.s * (-2.0 / q + 4.0 * d1 * d1 / (q * q));
            let c22 = w.s * (-2.0 / q + 4.0 * d2 * d2 / (q * q));
            let c12 = w.s * 4.0 * d1 * d2 / (q * q);
            for i in 0..=k {
                for j in 0..=k {
                    let bb = self.bd(k, i) * self.bd(k, j);
                    hm[(i, j)] += 2.0 * w.a_v * t2 + c11 * bb;
                    hm[(H + i, H + j)] += 2.0 * w.h_v * t2 + c22 * bb;
                    hm[(i, H + j)] += c12 * bb;
                    hm[(H + j, i)] += c12 * bb;
                }
            }
        }
        hm
    }

    /// Scaled constraint rows `c_i(u) >= 0` (see module docs for the order and scaling).
    pub fn constraints(&self, u: &[f64; NU]) -> [f64; NC] {
        let tr = self.trajectory(u);
        self.constraints_of(&tr)
    }

    fn constraints_of(&self, tr: &Trajectory) -> [f64; NC] {
        Kernel::of(self).constraints_of(tr)
    }

    /// `v_max dc/dv2` of HDV speed row `k` at the HDV's predicted speed `v2`: 1 for the
    /// one-sided row, `(floor + v_max - 2 v2) / v_max` for the two-sided one.
    #[inline]
    fn v2_slope(&self, v2: f64) -> f64 {
        if self.v2_two_sided {
            (self.v2_floor + self.v_max - 2.0 * v2) / self.v_max
        } else {
            1.0
        }
    }

    /// Jacobian of the scaled rows, dense.
    pub fn constraint_jacobian(&self, u: &[f64; NU]) -> Jacobian {
        let tr = self.trajectory(u);
        let mut jm = Jacobian::zeros();
        let r2 = self.r * self.r;
        let tv = self.dt / self.v_max;
        for k in 0..H {
            for j in 0..=k {
                jm[(V1MIN + k, j)] = tv;
                jm[(V1MAX + k, j)] = -tv;
                jm[(V2MIN + k, H + j)] = tv * self.v2_slope(tr.v2[k]);
                jm[(SAFE + k, j)] = 2.0 * tr.d1[k] * self.bd(k, j) / r2;
                jm[(SAFE + k, H + j)] = 2.0 * tr.d2[k] * self.bd(k, j) / r2;
            }
        }
        jm
    }

    /// Hessian of scaled safety row k (constant: `2/r^2 B_k B_k^T` in both diagonal blocks).
    pub fn safety_hessian(&self, k: usize) -> Mat20 {
        let r2 = self.r * self.r;
        let mut hm = Mat20::zeros();
        for i in 0..=k {
            for j in 0..=k {
                let v = 2.0 * self.bd(k, i) * self.bd(k, j) / r2;
                hm[(i, j)] = v;
                hm[(H + i, H + j)] = v;
            }
        }
        hm
    }

    /// Hessian of the scaled Lagrangian `obj_scale J - sum_i y_i c_i`, dense.
    pub fn lagrangian_hessian(&self, u: &[f64; NU], y: &[f64; NC]) -> Mat20 {
        let mut hm = self.hessian(u) * self.obj_scale;
        for k in 0..H {
            if y[SAFE + k] != 0.0 {
                hm -= self.safety_hessian(k) * y[SAFE + k];
            }
            if self.v2_two_sided && y[V2MIN + k] != 0.0 {
                // d^2 c / dv2^2 = -2 / v_max^2, dv2/du2_j = T for j <= k
                let h = -2.0 * self.dt * self.dt / (self.v_max * self.v_max);
                for i in 0..=k {
                    for j in 0..=k {
                        hm[(H + i, H + j)] -= y[V2MIN + k] * h;
                    }
                }
            }
        }
        hm
    }

    /// Largest violation of the hard constraints, in physical units: acceleration bounds
    /// (m/s^2), speed bounds (m/s), safety `r - D` (m). 0 when feasible.
    pub fn max_violation(&self, u: &[f64; NU]) -> f64 {
        self.max_violation_of(u, &self.trajectory(u))
    }

    /// [`Problem::max_violation`] of `u` with its trajectory `tr`.
    ///
    /// In five running maxima instead of [`Problem::max_violation_in_order`]'s one chain of
    /// `max` (~4 % of a closed loop), with its bits: NaN is skipped by both, the largest
    /// positive violation is the same in any order, none positive gives +0, and the rare case
    /// of a zero largest violation takes the chain, which decides that zero's sign.
    pub(crate) fn max_violation_of(&self, u: &[f64; NU], tr: &Trajectory) -> f64 {
        let up = |m: f64, v: f64| if v > m { v } else { m };
        let mut m = [f64::NEG_INFINITY; 5];
        for c in u.chunks_exact(4) {
            for k in 0..4 {
                m[k] = up(up(m[k], self.a_min - c[k]), c[k] - self.a_max);
            }
        }
        for k in 0..H {
            m[0] = up(m[0], -tr.v1[k]);
            m[1] = up(m[1], tr.v1[k] - self.v_max);
            m[2] = up(m[2], self.v2_floor - tr.v2[k]);
            if self.v2_two_sided {
                m[3] = up(m[3], tr.v2[k] - self.v_max);
            }
            let dist = (tr.d1[k] * tr.d1[k] + tr.d2[k] * tr.d2[k]).sqrt();
            m[4] = up(m[4], self.safety_radius - dist);
        }
        let top = up(up(up(m[0], m[1]), up(m[2], m[3])), m[4]);
        if top > 0.0 {
            top
        } else if top < 0.0 {
            0.0
        } else {
            self.max_violation_in_order(u, tr)
        }
    }

    /// [`Problem::max_violation_of`] as one chain of `max` in the order of the rows.
    fn max_violation_in_order(&self, u: &[f64; NU], tr: &Trajectory) -> f64 {
        let mut v: f64 = 0.0;
        for &a in u.iter() {
            v = v.max(self.a_min - a).max(a - self.a_max);
        }
        for k in 0..H {
            v = v
                .max(-tr.v1[k])
                .max(tr.v1[k] - self.v_max)
                .max(self.v2_floor - tr.v2[k]);
            if self.v2_two_sided {
                v = v.max(tr.v2[k] - self.v_max);
            }
            let dist = (tr.d1[k] * tr.d1[k] + tr.d2[k] * tr.d2[k]).sqrt();
            v = v.max(self.safety_radius - dist);
        }
        if v.is_nan() {
            f64::INFINITY
        } else {
            v.max(0.0)
        }
    }

    /// Sum of the violations of the scaled rows, `sum_i max(0, -c_i)`: what the elastic
    /// problem penalises.
    pub fn l1_violation(&self, u: &[f64; NU]) -> f64 {
        self.constraints(u).iter().map(|c| (-c).max(0.0)).sum()
    }

    /// KKT residual of the scaled elastic problem
    /// `min obj_scale J + rho sum e  s.t. c(u) + e >= 0, e >= 0, a_min <= u <= a_max`
    /// at `u` with multipliers `m` (the optimal slack `e = max(0, -c)` is implied). For a
    /// feasible `u` with `y < rho` this is the KKT residual of the hard problem.
    pub fn kkt_residual(&self, u: &[f64; NU], m: &Multipliers, rho: f64) -> KktResidual {
        let g = self.gradient(u);
        let c = self.constraints(u);
        let jm = self.constraint_jacobian(u);
        let y = SVector::<f64, NC>::from_column_slice(&m.rows);
        let jty = jm.transpose() * y;
        let mut stat: f64 = 0.0;
        let mut boxv: f64 = 0.0;
        let mut comp: f64 = 0.0;
        let mut sign: f64 = 0.0;
        for i in 0..NU {
            let r = self.obj_scale * g[i] - jty[i] - m.lower[i] + m.upper[i];
            stat = stat.max(r.abs());
            boxv = boxv.max(self.a_min - u[i]).max(u[i] - self.a_max);
            comp = comp.max((m.lower[i] * (u[i] - self.a_min)).abs());
            comp = comp.max((m.upper[i] * (self.a_max - u[i])).abs());
            sign = sign.max(-m.lower[i]).max(-m.upper[i]);
        }
        for i in 0..NC {
            let e = (-c[i]).max(0.0);
            comp = comp.max((m.rows[i] * (c[i] + e)).abs());
            comp = comp.max(((rho - m.rows[i]) * e).abs());
            sign = sign.max(-m.rows[i]).max(m.rows[i] - rho);
        }
        let nan_to_inf = |v: f64| if v.is_nan() { f64::INFINITY } else { v };
        KktResidual {
            stationarity: nan_to_inf(stat),
            box_violation: nan_to_inf(boxv.max(0.0)),
            complementarity: nan_to_inf(comp),
            dual_sign: nan_to_inf(sign.max(0.0)),
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::mpc::riccati::Stages;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Random state, weights (log10 in [-2, 2], s = 1000) and input inside the box.
    pub(crate) fn random_instance(rng: &mut ChaCha8Rng) -> (Problem, [f64; NU]) {
        let sc = Scenario::default();
        let x = MpcState {
            d1: rng.random_range(-50.0..10.0),
            v1: rng.random_range(0.0..12.0),
            d2: rng.random_range(-65.0..10.0),
            v2: rng.random_range(0.0..12.0),
        };
        let w = MpcWeights {
            a_u: float::pow(10f64, rng.random_range(-2.0..2.0)),
            a_v: float::pow(10f64, rng.random_range(-2.0..2.0)),
            h_u: float::pow(10f64, rng.random_range(-2.0..2.0)),
            h_v: float::pow(10f64, rng.random_range(-2.0..2.0)),
            s: 1000.0,
        };
        let mut u = [0.0; NU];
        for v in u.iter_mut() {
            *v = rng.random_range(sc.a_min..sc.a_max);
        }
        (Problem::new(&sc, x, w), u)
    }

    fn rel_err(a: f64, b: f64) -> f64 {
        (a - b).abs() / (1.0 + a.abs().max(b.abs()))
    }

    /// The rows' lower bounds over the box (what decides a warm start's far rows) against
    /// brute force: no plan in the box goes below them, and the plans that attain them do.
    #[test]
    fn row_lower_bounds_hold_over_the_box_and_are_attained() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let variants = [
            Constraints::default(),
            Constraints {
                hdv_speed_floor: 1.0,
                hdv_speed_ceiling: true,
                safety_margin: Some(4.0),
            },
            Constraints {
                hdv_speed_floor: -30.0,
                hdv_speed_ceiling: false,
                safety_margin: None,
            },
        ];
        let mut far = 0;
        for n in 0..300 {
            let (p0, _) = random_instance(&mut rng);
            let p = p0.with_constraints(&variants[n % variants.len()]);
            let k = Kernel::of(&p);
            let bound = k.row_lower_bounds(p.a_min, p.a_max);
            let tol = |b: f64| 1e-12 * (1.0 + b.abs());
            for _ in 0..200 {
                let mut u = [0.0; NU];
                for v in u.iter_mut() {
                    *v = match rng.random_range(0..4) {
                        0 => p.a_min,
                        1 => p.a_max,
                        _ => rng.random_range(p.a_min..p.a_max),
                    };
                }
                let c = k.constraints_of(&k.trajectory(&u));
                for i in 0..NC {
                    assert!(
                        c[i] >= bound[i] - tol(bound[i]),
                        "row {i}: {} < {}",
                        c[i],
                        bound[i]
                    );
                }
            }
            // the speed rows' bounds are the all-a_min or all-a_max plan's rows
            let (lo, hi) = (
                k.constraints_of(&k.trajectory(&[p.a_min; NU])),
                k.constraints_of(&k.trajectory(&[p.a_max; NU])),
            );
            for j in 0..H {
                assert_eq!(bound[V1MIN + j], lo[V1MIN + j]);
                assert_eq!(bound[V1MAX + j], hi[V1MAX + j]);
                assert_eq!(bound[V2MIN + j], lo[V2MIN + j].min(hi[V2MIN + j]));
            }
            far += bound.iter().filter(|b| **b > 1e-3).count();
        }
        // most rows of these states are far: the test covers the start's case
        assert!(far > 300 * NC / 4, "{far}");
    }

    #[test]
    fn trajectory_matches_condensed_affine_maps() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..50 {
            let (p, u) = random_instance(&mut rng);
            let tr = p.trajectory(&u);
            let t = p.dt;
            for k in 0..H {
                let mut v1 = p.state.v1;
                let mut d1 = p.state.d1 + (k as f64 + 1.0) * t * p.state.v1;
                let mut d2 = p.state.d2 + (k as f64 + 1.0) * t * p.state.v2;
                for j in 0..=k {
                    v1 += t * u[j];
                    d1 += p.bd(k, j) * u[j];
                    d2 += p.bd(k, j) * u[H + j];
                }
                assert!(rel_err(tr.v1[k], v1) < 1e-12);
                assert!(rel_err(tr.d1[k], d1) < 1e-12);
                assert!(rel_err(tr.d2[k], d2) < 1e-12);
            }
        }
    }

    #[test]
    fn gradient_and_hessian_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut checked = 0;
        for _ in 0..200 {
            let (p, u) = random_instance(&mut rng);
            let tr = p.trajectory(&u);
            // keep away from D ~ 0 where the log term's derivatives explode
            if (0..H).any(|k| float::hypot(tr.d1[k], tr.d2[k]) < 2.0) {
                continue;
            }
            checked += 1;
            let g = p.gradient(&u);
            let hm = p.hessian(&u);
            let scale = g.iter().fold(1.0f64, |a, b| a.max(b.abs()));
            for i in 0..NU {
                let h = 1e-5;
                let mut up = u;
                let mut um = u;
                up[i] += h;
                um[i] -= h;
                let fd = (p.objective(&up) - p.objective(&um)) / (2.0 * h);
                assert!(
                    (fd - g[i]).abs() < 1e-6 * scale.max(fd.abs()),
                    "grad {i}: {fd} vs {}",
                    g[i]
                );
                let gp = p.gradient(&up);
                let gm = p.gradient(&um);
                let hscale = hm.iter().fold(1.0f64, |a, b| a.max(b.abs()));
                for j in 0..NU {
                    let fdh = (gp[j] - gm[j]) / (2.0 * h);
                    assert!(
                        (fdh - hm[(j, i)]).abs() < 1e-6 * hscale,
                        "hess {j},{i}: {fdh} vs {}",
                        hm[(j, i)]
                    );
                }
            }
        }
        assert!(checked > 100, "only {checked} instances checked");
    }

    /// SPEC's rows and the model options' variants of them (SPEC sec. 9).
    fn constraint_variants() -> [Constraints; 4] {
        let spec = Constraints::default();
        [
            spec,
            Constraints {
                hdv_speed_ceiling: true,
                safety_margin: Some(1e-3),
                ..spec
            },
            Constraints {
                hdv_speed_floor: -24.0,
                safety_margin: None,
                ..spec
            },
            Constraints {
                hdv_speed_ceiling: true,
                safety_margin: None,
                ..spec
            },
        ]
    }

    #[test]
    fn constraint_jacobian_and_hessian_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for n in 0..100 {
            let (p, u) = random_instance(&mut rng);
            let p = p.with_constraints(&constraint_variants()[n % 4]);
            // the two-sided HDV speed row's Hessian: -2 T^2 / v_max^2 on u2_i, u2_j <= k
            let v2_hessian = |k: usize, i: usize, j: usize| {
                let on = p.v2_two_sided && i >= H && j >= H && i - H <= k && j - H <= k;
                if on {
                    -2.0 * p.dt * p.dt / (p.v_max * p.v_max)
                } else {
                    0.0
                }
            };
            let jm = p.constraint_jacobian(&u);
            for i in 0..NU {
                let h = 1e-5;
                let mut up = u;
                let mut um = u;
                up[i] += h;
                um[i] -= h;
                let cp = p.constraints(&up);
                let cm = p.constraints(&um);
                let jp = p.constraint_jacobian(&up);
                let jmm = p.constraint_jacobian(&um);
                for r in 0..NC {
                    let fd = (cp[r] - cm[r]) / (2.0 * h);
                    assert!(
                        (fd - jm[(r, i)]).abs() < 1e-7 * (1.0 + fd.abs()),
                        "jac {r},{i}"
                    );
                }
                for k in 0..H {
                    let hk = p.safety_hessian(k);
                    for j in 0..NU {
                        let fd = (jp[(SAFE + k, j)] - jmm[(SAFE + k, j)]) / (2.0 * h);
                        assert!((fd - hk[(j, i)]).abs() < 1e-7, "safety hessian");
                        let fd = (jp[(V2MIN + k, j)] - jmm[(V2MIN + k, j)]) / (2.0 * h);
                        assert!((fd - v2_hessian(k, j, i)).abs() < 1e-7, "speed row hessian");
                    }
                }
            }
        }
    }

    #[test]
    fn structured_kernels_match_dense_evaluations() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for n in 0..200 {
            let (p, u) = random_instance(&mut rng);
            let p = p.with_constraints(&constraint_variants()[n % 4]);
            let kn = Kernel::of(&p);
            let ev = kn.eval(&u);
            assert!(rel_err(ev.f, p.obj_scale * p.objective(&u)) < 1e-12);
            let g = p.gradient(&u);
            for i in 0..NU {
                assert!(
                    (ev.grad[i] - p.obj_scale * g[i]).abs()
                        < 1e-10 * (1.0 + g[i].abs() * p.obj_scale)
                );
            }
            let jm = p.constraint_jacobian(&u);
            let mut v = [0.0; NC];
            let mut y = [0.0; NC];
            let mut sigma = [0.0; NC];
            for r in 0..NC {
                v[r] = rng.random_range(-1.0..1.0);
                y[r] = rng.random_range(0.0..10.0);
                sigma[r] = float::pow(10f64, rng.random_range(-3.0..3.0));
            }
            let mut sbox = [0.0; NU];
            for s in sbox.iter_mut() {
                *s = rng.random_range(0.0..5.0);
            }
            let mut jtv = [0.0; NU];
            kn.jt_mul_into(&ev.traj, &v, &mut jtv);
            let jtv = Vec20::from_column_slice(&jtv);
            let jtv_dense = jm.transpose() * SVector::<f64, NC>::from_column_slice(&v);
            assert!((jtv - jtv_dense).amax() < 1e-12 * (1.0 + jtv_dense.amax()));
            let dx: [f64; NU] = std::array::from_fn(|i| float::sin(i as f64 * 0.37));
            let mut jdx = [0.0; NC];
            kn.j_mul_into(&ev.traj, &dx, &mut jdx);
            let jdx_dense = jm * Vec20::from_column_slice(&dx);
            for r in 0..NC {
                assert!((jdx[r] - jdx_dense[r]).abs() < 1e-12 * (1.0 + jdx_dense.amax()));
            }
            let mut st = Stages::zeroed();
            kn.stages_into(&ev, &y, &sigma, &sbox, &mut st);
            let wa = st.dense(kn.dt);
            let wm = Mat20::from_fn(|i, j| wa[i][j]);
            let sig = SMatrix::<f64, NC, NC>::from_diagonal(
                &SVector::<f64, NC>::from_column_slice(&sigma),
            );
            let dense = p.lagrangian_hessian(&u, &y)
                + jm.transpose() * sig * jm
                + Mat20::from_diagonal(&Vec20::from_column_slice(&sbox));
            let err = (wm - dense).amax();
            assert!(err < 1e-10 * (1.0 + dense.amax()), "W mismatch {err}");
        }
    }

    const UNIT_WEIGHTS: MpcWeights = MpcWeights {
        a_u: 1.0,
        a_v: 1.0,
        h_u: 1.0,
        h_v: 1.0,
        s: 1000.0,
    };

    /// The five running maxima give the bits of the one chain in the rows' order: plans in
    /// and out of the box and at its bounds, vehicles standing or at the speed limit (zero
    /// and minus-zero violations), both HDV speed rows, NaN in the trajectory.
    #[test]
    fn max_violation_in_five_maxima_has_the_bits_of_the_chain() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (mut positive, mut zero) = (0, 0);
        for n in 0..20_000 {
            let speed = |rng: &mut ChaCha8Rng| match rng.random_range(0..4) {
                0 => 0.0,
                1 => sc.v_max,
                _ => rng.random_range(-1.0..sc.v_max + 1.0),
            };
            let x = MpcState {
                d1: rng.random_range(-50.0..10.0),
                v1: speed(&mut rng),
                d2: rng.random_range(-65.0..10.0),
                v2: speed(&mut rng),
            };
            let mut p = Problem::new(&sc, x, UNIT_WEIGHTS);
            p.v2_two_sided = rng.random_bool(0.5);
            let u: [f64; NU] = std::array::from_fn(|_| match rng.random_range(0..6) {
                0 => p.a_min,
                1 => p.a_max,
                2 => 0.0,
                3 => -0.0,
                _ => rng.random_range(p.a_min - 0.5..p.a_max + 0.5),
            });
            let mut tr = p.trajectory(&u);
            if n % 97 == 0 {
                tr.d1[rng.random_range(0..H)] = f64::NAN;
            }
            let (got, want) = (
                p.max_violation_of(&u, &tr),
                p.max_violation_in_order(&u, &tr),
            );
            assert_eq!(got.to_bits(), want.to_bits(), "{x:?} {u:?}: {got} {want}");
            positive += usize::from(want > 0.0);
            zero += usize::from(want == 0.0);
        }
        assert!(positive > 5000 && zero > 1000, "{positive} {zero}");
    }

    #[test]
    fn max_violation_is_zero_exactly_when_feasible() {
        let sc = Scenario::default();
        let w = UNIT_WEIGHTS;
        // far apart, cruising: feasible
        let p = Problem::new(
            &sc,
            MpcState {
                d1: -40.0,
                v1: 5.0,
                d2: -40.0,
                v2: 5.0,
            },
            w,
        );
        assert_eq!(p.max_violation(&[0.0; NU]), 0.0);
        // both 3 m from the conflict and standing: D = 4.24 < 10 at every step
        let p = Problem::new(
            &sc,
            MpcState {
                d1: -3.0,
                v1: 0.0,
                d2: -3.0,
                v2: 0.0,
            },
            w,
        );
        let v = p.max_violation(&[0.0; NU]);
        assert!((v - (10.0 - 18f64.sqrt())).abs() < 1e-12);
        // out-of-box input is measured in m/s^2
        let mut u = [0.0; NU];
        u[3] = 4.0;
        let p = Problem::new(
            &sc,
            MpcState {
                d1: -40.0,
                v1: 5.0,
                d2: -40.0,
                v2: 5.0,
            },
            w,
        );
        assert!((p.max_violation(&u) - 1.0).abs() < 1e-12);
    }
}
