//! The simulated human (SPEC sec. 3): each step the HDV minimises its own one-step cost
//! `J2(u) = h_u u^2 + h_v (v2 + T u - v_max)^2 - s ln((d1 + T v1)^2 + (d2 + T v2 + T^2/2 u)^2)`
//! assuming the CAV keeps its speed. `dJ2/du = 0` is a cubic in the HDV's next distance
//! `y = d2 + T v2 + T^2/2 u`; among its real roots the one with the lowest `J2` is the global
//! minimiser (J2 is coercive when `h_u + T^2 h_v > 0`), which the vehicle then clamps
//! (SPEC sec. 1). Used both for the simulated human (true weights) and by the estimators
//! (estimated weights).
pub(crate) mod lanes;

use serde::{Deserialize, Serialize};

use crate::float;
use crate::model::cost::RangeError;
use crate::model::MpcState;
use crate::model::{Scenario, Vehicle};
use crate::simd::cbrt::cbrt;

/// Which conflict point the simulated human measures the CAV's distance from (SPEC sec. 3).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Perception {
    /// The CAV's own conflict point, `d1 = p1 - c1` (SPEC).
    #[default]
    OwnConflict,
    /// The HDV's conflict point, `d1 = p1 - c2` (the authors' code: 4.8 m off). Only the
    /// simulated human's action uses it; the MPC and the estimators keep `p1 - c1`.
    HdvConflict,
}

/// Which real root of the human's cubic `dJ2/du = 0` is its action (SPEC sec. 3).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Root {
    /// The real root with the lowest `J2`: the global minimiser (SPEC).
    #[default]
    Global,
    /// The smallest real root (the authors' code: the first real eigenvalue of the companion
    /// matrix, which Julia sorts by real part), used by the human and by the estimators'
    /// predictions alike.
    Smallest,
}

/// Longest reaction delay of [`HumanModel::reaction_delay`] (steps).
pub const MAX_REACTION_DELAY: usize = 10;

/// The simulated human's options (`sim.model`'s `hdv_*` keys). The defaults are SPEC's
/// human; the action noise and the reaction delay make a human who is not the one the CAV
/// models (off by default).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct HumanModel {
    /// (a) Which conflict point the human measures the CAV from.
    #[serde(rename = "hdv_perception", skip_serializing_if = "is_default")]
    pub perception: Perception,
    /// (b) Which real root of its cubic it takes (also the estimators' predictions).
    #[serde(rename = "hdv_root", skip_serializing_if = "is_default")]
    pub root: Root,
    /// Standard deviation (m/s^2, 0..=10) of Gaussian noise added to the human's action,
    /// which the vehicle then clamps.
    #[serde(rename = "hdv_action_noise", skip_serializing_if = "is_default")]
    pub action_noise: f64,
    /// The human acts on the state of this many steps ago (0..=10; the initial state until
    /// that many steps have passed).
    #[serde(rename = "hdv_reaction_delay", skip_serializing_if = "is_default")]
    pub reaction_delay: usize,
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

impl HumanModel {
    pub fn validate(&self) -> Result<(), RangeError> {
        if !(self.action_noise.is_finite() && (0.0..=10.0).contains(&self.action_noise)) {
            return Err(RangeError {
                field: "model.hdv_action_noise",
                value: self.action_noise,
                allowed: "[0, 10] m/s^2",
            });
        }
        if self.reaction_delay > MAX_REACTION_DELAY {
            return Err(RangeError {
                field: "model.hdv_reaction_delay",
                value: self.reaction_delay as f64,
                allowed: "0..=10 steps",
            });
        }
        Ok(())
    }

    /// Whether the human is the one the CAV models: no noise, no delay.
    pub fn is_modelled(&self) -> bool {
        self.action_noise == 0.0 && self.reaction_delay == 0
    }
}

/// The human's cost weights `(h_u, h_v, s)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HumanWeights {
    pub h_u: f64,
    pub h_v: f64,
    pub s: f64,
}

/// The human's one-step problem at one state, in the variable `y` (next HDV distance to the
/// conflict): `u = (y - b) / c` with `a = d1 + T v1`, `b = d2 + T v2`, `c = T^2/2`.
#[derive(Debug, Clone, Copy)]
struct OneStep {
    a: f64,
    b: f64,
    c: f64,
    t: f64,
    v2: f64,
    v_max: f64,
    w: HumanWeights,
}

impl OneStep {
    fn new(sc: &Scenario, x: &MpcState, w: &HumanWeights) -> Self {
        let t = sc.dt;
        OneStep {
            a: x.d1 + t * x.v1,
            b: x.d2 + t * x.v2,
            c: 0.5 * t * t,
            t,
            v2: x.v2,
            v_max: sc.v_max,
            w: *w,
        }
    }

    /// `J2(u)`; `+inf` where the log's argument vanishes.
    fn j2(&self, u: f64) -> f64 {
        let y = self.b + self.c * u;
        let dv = self.v2 + self.t * u - self.v_max;
        let r2 = self.a * self.a + y * y;
        let barrier = if r2 > 0.0 {
            -self.w.s * float::ln(r2)
        } else {
            f64::INFINITY
        };
        self.w.h_u * u * u + self.w.h_v * dv * dv + barrier
    }

    /// 0 where `J2(u)` is finite, else `+inf` (saves the logarithm when there is one
    /// candidate).
    fn j2_is_finite(&self, u: f64) -> f64 {
        let y = self.b + self.c * u;
        if self.a * self.a + y * y > 0.0 {
            0.0
        } else {
            f64::INFINITY
        }
    }

    /// Coefficients of `(p y + q)(a^2 + y^2) - 2 s c y`, i.e. `dJ2/du * (a^2 + y^2)`, highest
    /// degree first, where `dJ2/du = alpha u + beta - 2 s c y / (a^2 + y^2)`.
    fn cubic(&self) -> [f64; 4] {
        let HumanWeights { h_u, h_v, s } = self.w;
        let alpha = 2.0 * (h_u + h_v * self.t * self.t);
        let beta = 2.0 * h_v * self.t * (self.v2 - self.v_max);
        let p = alpha / self.c;
        let q = beta - alpha * self.b / self.c;
        let a2 = self.a * self.a;
        [p, q, p * a2 - 2.0 * s * self.c, q * a2]
    }
}

/// `J2(u)` of SPEC sec. 3 at state `x` (distances to the conflict and speeds).
pub fn cost(sc: &Scenario, x: &MpcState, w: &HumanWeights, u: f64) -> f64 {
    OneStep::new(sc, x, w).j2(u)
}

/// The global minimiser of `J2` (unclamped), or `None` if `J2` has none: not coercive
/// (`h_u + T^2 h_v <= 0`) or so close to it that the cubic's roots are not finite.
pub fn best_response(sc: &Scenario, x: &MpcState, w: &HumanWeights) -> Option<f64> {
    best_response_with(sc, x, w, Root::Global)
}

/// The root of `dJ2/du = 0` that `root` picks (unclamped): the global minimiser, or the
/// smallest real root (the authors' code; `u` grows with `y`, so it is the smallest `y`).
/// `None` as for [`best_response`].
pub fn best_response_with(
    sc: &Scenario,
    x: &MpcState,
    w: &HumanWeights,
    root: Root,
) -> Option<f64> {
    let prob = OneStep::new(sc, x, w);
    let curvature = w.h_u + sc.dt * sc.dt * w.h_v;
    if curvature.is_nan() || curvature <= 0.0 {
        return None;
    }
    let [c3, c2, c1, c0] = prob.cubic();
    let mut roots = cubic_roots_unpolished(c3, c2, c1, c0);
    if root == Root::Smallest {
        let y = roots.r[..roots.n]
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        let u = (polish(c3, c2, c1, c0, y) - prob.b) / prob.c;
        return (u.is_finite() && prob.j2_is_finite(u).is_finite()).then_some(u);
    }
    // With leading coefficient p > 0, dJ2/du has the sign of the cubic: with three roots
    // y_a < y_b < y_c, J2 falls, rises, falls, rises, so y_b is a local maximum and only the
    // outer roots compete; a single real root is the unique critical point, hence the minimum.
    let candidates: &mut [f64] = match roots.n {
        3 => {
            // Three roots come largest, middle, smallest (see `cubic_roots_unpolished`).
            roots.r[1] = roots.r[2];
            &mut roots.r[..2]
        }
        n => &mut roots.r[..n],
    };
    let single = candidates.len() == 1;
    let mut best: Option<(f64, f64)> = None;
    for y in candidates.iter_mut() {
        *y = polish(c3, c2, c1, c0, *y);
        let u = (*y - prob.b) / prob.c;
        let j = if single {
            prob.j2_is_finite(u)
        } else {
            prob.j2(u)
        };
        if u.is_finite() && j.is_finite() && best.is_none_or(|(_, jb)| j < jb) {
            best = Some((u, j));
        }
    }
    best.map(|(u, _)| u)
}

/// The HDV's applied acceleration: the best response clamped as the vehicle clamps it
/// (SPEC sec. 1, 3). Without a global minimiser (degenerate weights) the human takes the
/// admissible bound with the lower `J2`, the limit of the clamped minimiser as the weights
/// vanish.
pub fn respond(sc: &Scenario, x: &MpcState, w: &HumanWeights) -> f64 {
    respond_with(sc, x, w, Root::Global)
}

/// [`respond`] with the root that `root` picks.
pub fn respond_with(sc: &Scenario, x: &MpcState, w: &HumanWeights, root: Root) -> f64 {
    let car = Vehicle { p: 0.0, v: x.v2 };
    match best_response_with(sc, x, w, root) {
        Some(u) => car.clamp_accel(sc, u),
        None => {
            let lo = car.clamp_accel(sc, sc.a_min);
            let hi = car.clamp_accel(sc, sc.a_max);
            let prob = OneStep::new(sc, x, w);
            if prob.j2(lo) <= prob.j2(hi) {
                lo
            } else {
                hi
            }
        }
    }
}

/// The action an estimator predicts for a human with weights `w` at `x` (SPEC sec. 4):
/// [`respond_with`] when `clamped`, else the unclamped best response, with the clamped answer
/// where there is no minimiser (degenerate weights).
pub fn predicted_action(
    sc: &Scenario,
    x: &MpcState,
    w: &HumanWeights,
    root: Root,
    clamped: bool,
) -> f64 {
    if clamped {
        respond_with(sc, x, w, root)
    } else {
        best_response_with(sc, x, w, root).unwrap_or_else(|| respond_with(sc, x, w, root))
    }
}

/// Up to three real roots of a polynomial of degree <= 3.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Roots {
    r: [f64; 3],
    n: usize,
}

impl Roots {
    pub fn as_slice(&self) -> &[f64] {
        &self.r[..self.n]
    }
    fn push(&mut self, x: f64) {
        if self.n < 3 && x.is_finite() {
            self.r[self.n] = x;
            self.n += 1;
        }
    }
}

/// Real roots of `c3 y^3 + c2 y^2 + c1 y + c0`: Cardano / trigonometric form on the monic
/// cubic, then Newton polishing on the original coefficients (kept only when it lowers the
/// residual), so that badly scaled cubics (tiny leading coefficient) keep full accuracy.
/// Falls back to the quadratic or linear case when `c3` is zero or too small to divide by.
/// A pair of roots that merge numerically (discriminant ~ 0) may be reported as one.
pub fn cubic_real_roots(c3: f64, c2: f64, c1: f64, c0: f64) -> Roots {
    let mut out = cubic_roots_unpolished(c3, c2, c1, c0);
    for i in 0..out.n {
        out.r[i] = polish(c3, c2, c1, c0, out.r[i]);
    }
    out
}

/// As [`cubic_real_roots`] without polishing; three roots are ordered largest, middle, smallest.
fn cubic_roots_unpolished(c3: f64, c2: f64, c1: f64, c0: f64) -> Roots {
    let mut out = Roots { r: [0.0; 3], n: 0 };
    let (b, c, d) = (c2 / c3, c1 / c3, c0 / c3);
    if c3 == 0.0 || !(b.is_finite() && c.is_finite() && d.is_finite()) {
        quadratic_real_roots(c2, c1, c0, &mut out);
    } else {
        let shift = b / 3.0;
        let p = c - b * shift;
        let q = (2.0 * b * b / 27.0 - c / 3.0) * b + d;
        let disc = 0.25 * q * q + p * p * p / 27.0;
        if disc > 0.0 {
            let big = -q.signum() * cbrt(0.5 * q.abs() + disc.sqrt());
            let small = if big != 0.0 { -p / (3.0 * big) } else { 0.0 };
            out.push(big + small - shift);
        } else if p == 0.0 {
            out.push(-shift);
        } else {
            let m = 2.0 * (-p / 3.0).sqrt();
            let arg = (3.0 * q / (p * m)).clamp(-1.0, 1.0);
            // t_k = m cos(theta - 2 pi k / 3), theta in [0, pi/3]: k = 0 is the largest root,
            // k = 1 the middle one, k = 2 the smallest (one sin_cos for all three).
            let (sin, cos) = float::sincos(float::acos(arg) / 3.0);
            let half_sqrt3 = 0.5 * 3f64.sqrt();
            out.push(m * cos - shift);
            out.push(m * (-0.5 * cos + half_sqrt3 * sin) - shift);
            out.push(m * (-0.5 * cos - half_sqrt3 * sin) - shift);
        }
    }
    out
}

fn quadratic_real_roots(a: f64, b: f64, c: f64, out: &mut Roots) {
    if a == 0.0 {
        if b != 0.0 {
            out.push(-c / b);
        }
        return;
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return;
    }
    // Stable form: no cancellation between -b and sqrt(disc).
    let q = -0.5 * (b + b.signum() * disc.sqrt());
    if q != 0.0 {
        out.push(q / a);
        out.push(c / q);
    } else {
        out.push(0.0);
    }
}

fn polish(c3: f64, c2: f64, c1: f64, c0: f64, mut y: f64) -> f64 {
    let f = |y: f64| ((c3 * y + c2) * y + c1) * y + c0;
    let mut fy = f(y);
    for _ in 0..4 {
        let df = (3.0 * c3 * y + 2.0 * c2) * y + c1;
        if df == 0.0 || fy == 0.0 {
            break;
        }
        let next = y - fy / df;
        let fnext = f(next);
        if fnext.is_nan() || fnext.abs() >= fy.abs() {
            break;
        }
        y = next;
        fy = fnext;
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn poly(c: [f64; 4], y: f64) -> f64 {
        ((c[0] * y + c[1]) * y + c[2]) * y + c[3]
    }

    #[test]
    fn cubic_roots_of_known_polynomials() {
        // (y - 1)(y - 2)(y + 3) = y^3 - 7 y + 6
        let mut r = cubic_real_roots(1.0, 0.0, -7.0, 6.0).as_slice().to_vec();
        r.sort_by(f64::total_cmp);
        assert_eq!(r.len(), 3);
        for (got, want) in r.iter().zip([-3.0, 1.0, 2.0]) {
            assert!((got - want).abs() < 1e-12);
        }
        // y^3 + y + 1: one real root near -0.6823278
        let r = cubic_real_roots(1.0, 0.0, 1.0, 1.0);
        assert_eq!(r.as_slice().len(), 1);
        assert!((r.as_slice()[0] + 0.682_327_803_828_019_3).abs() < 1e-14);
        // Triple root (y - 2)^3.
        let r = cubic_real_roots(1.0, -6.0, 12.0, -8.0);
        assert!(r.as_slice().iter().all(|y| (y - 2.0).abs() < 1e-4));
        // Degenerate to a quadratic and to a line.
        let mut r = cubic_real_roots(0.0, 1.0, -3.0, 2.0).as_slice().to_vec();
        r.sort_by(f64::total_cmp);
        assert!((r[0] - 1.0).abs() < 1e-15 && (r[1] - 2.0).abs() < 1e-15);
        assert_eq!(cubic_real_roots(0.0, 0.0, 2.0, -1.0).as_slice(), &[0.5]);
        assert!(cubic_real_roots(0.0, 0.0, 0.0, 1.0).as_slice().is_empty());
        // Tiny leading coefficient: eps y^3 - y = 0 has roots 0 and +-1/sqrt(eps).
        let eps = 1e-12;
        let mut r = cubic_real_roots(eps, 0.0, -1.0, 0.0).as_slice().to_vec();
        r.sort_by(f64::total_cmp);
        assert_eq!(r.len(), 3);
        assert!((r[0] + 1e6).abs() < 1e-6 && r[1].abs() < 1e-9 && (r[2] - 1e6).abs() < 1e-6);
        // Leading coefficient too small to divide by: the quadratic's roots.
        let r = cubic_real_roots(1e-320, 1.0, -3.0, 2.0);
        assert_eq!(r.as_slice().len(), 2);
    }

    #[test]
    fn cubic_roots_are_roots_on_random_cubics() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..5000 {
            let roots: [f64; 3] = std::array::from_fn(|_| rng.random_range(-50.0..50.0));
            let lead = float::pow(10f64, rng.random_range(-6.0..6.0));
            let c = [
                lead,
                -lead * (roots[0] + roots[1] + roots[2]),
                lead * (roots[0] * roots[1] + roots[0] * roots[2] + roots[1] * roots[2]),
                -lead * roots[0] * roots[1] * roots[2],
            ];
            let got = cubic_real_roots(c[0], c[1], c[2], c[3]);
            // Every true root that is well separated from the others must be found.
            for (i, &want) in roots.iter().enumerate() {
                let gap = roots
                    .iter()
                    .enumerate()
                    .filter(|&(j, _)| j != i)
                    .map(|(_, r)| (r - want).abs())
                    .fold(f64::INFINITY, f64::min);
                if gap > 1e-2 {
                    assert!(
                        got.as_slice()
                            .iter()
                            .any(|y| (y - want).abs() < 1e-6 * (1.0 + want.abs())),
                        "{roots:?} -> {got:?}"
                    );
                }
            }
            let scale = lead * 50f64.powi(3);
            for &y in got.as_slice() {
                assert!(poly(c, y).abs() < 1e-9 * scale);
            }
        }
    }

    /// Global minimum of J2 by brute force: a fine grid over a wide interval, then golden
    /// section around the best grid points.
    fn grid_min(sc: &Scenario, x: &MpcState, w: &HumanWeights, half_width: f64) -> f64 {
        let n = 40_000;
        let h = 2.0 * half_width / n as f64;
        let f = |u: f64| cost(sc, x, w, u);
        let mut vals: Vec<(f64, f64)> = (0..=n)
            .map(|i| -half_width + i as f64 * h)
            .map(|u| (f(u), u))
            .collect();
        vals.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut best = f64::INFINITY;
        for &(_, u0) in vals.iter().take(5) {
            let (mut lo, mut hi) = (u0 - h, u0 + h);
            let g = 0.5 * (5f64.sqrt() - 1.0);
            for _ in 0..100 {
                let (m1, m2) = (hi - g * (hi - lo), lo + g * (hi - lo));
                if f(m1) < f(m2) {
                    hi = m2;
                } else {
                    lo = m1;
                }
            }
            best = best.min(f(0.5 * (lo + hi)));
        }
        best
    }

    fn random_case(rng: &mut ChaCha8Rng) -> (MpcState, HumanWeights) {
        let x = MpcState {
            d1: rng.random_range(-60.0..50.0),
            v1: rng.random_range(0.0..12.0),
            d2: rng.random_range(-60.0..50.0),
            v2: rng.random_range(0.0..14.0),
        };
        let w = HumanWeights {
            h_u: float::pow(10f64, rng.random_range(-3.0..3.0)),
            h_v: float::pow(10f64, rng.random_range(-3.0..3.0)),
            s: 1e3,
        };
        (x, w)
    }

    /// Stationary points of J2 by brute force: sign changes of a central-difference dJ2/du on
    /// a fine grid, each refined by bisection.
    fn stationary_points(sc: &Scenario, x: &MpcState, w: &HumanWeights, half: f64) -> Vec<f64> {
        let f = |u: f64| cost(sc, x, w, u);
        let e = 1e-6;
        let g = |u: f64| (f(u + e) - f(u - e)) / (2.0 * e);
        let n = 200_000;
        let h = 2.0 * half / n as f64;
        let mut out = Vec::new();
        let mut prev = (-half, g(-half));
        for i in 1..=n {
            let u = -half + i as f64 * h;
            let gu = g(u);
            if gu.is_finite() && prev.1.is_finite() && (gu > 0.0) != (prev.1 > 0.0) {
                let (mut lo, mut hi) = (prev.0, u);
                for _ in 0..60 {
                    let m = 0.5 * (lo + hi);
                    if (g(m) > 0.0) == (g(lo) > 0.0) {
                        lo = m;
                    } else {
                        hi = m;
                    }
                }
                out.push(0.5 * (lo + hi));
            }
            prev = (u, gu);
        }
        out
    }

    /// The authors' root (SPEC sec. 9): with three stationary points, the smallest one, which
    /// is a local minimum and need not be the global one.
    #[test]
    fn smallest_root_is_the_smallest_stationary_point() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (mut three, mut differs) = (0, 0);
        for _ in 0..4000 {
            let (mut x, w) = random_case(&mut rng);
            // near the conflict, where J2 has two local minima
            x.d1 = rng.random_range(-8.0..8.0);
            x.d2 = rng.random_range(-8.0..8.0);
            // a window that holds every root (the scan itself finds them independently)
            let prob = OneStep::new(&sc, &x, &w);
            let [c3, c2, c1, c0] = prob.cubic();
            let half = cubic_real_roots(c3, c2, c1, c0)
                .as_slice()
                .iter()
                .map(|y| ((y - prob.b) / prob.c).abs())
                .fold(0.0, f64::max)
                * 1.5
                + 50.0;
            let stat = stationary_points(&sc, &x, &w, half);
            if stat.len() != 3 {
                continue;
            }
            three += 1;
            let u = best_response_with(&sc, &x, &w, Root::Smallest).expect("coercive");
            assert!(
                (u - stat[0]).abs() < 1e-4 * (1.0 + u.abs()),
                "{x:?} {w:?}: smallest root {u}, stationary points {stat:?}"
            );
            let global = best_response(&sc, &x, &w).unwrap();
            if (global - u).abs() > 1e-3 {
                differs += 1;
                assert!((global - stat[2]).abs() < 1e-4 * (1.0 + global.abs()));
            }
            if three >= 60 {
                break;
            }
        }
        assert!(three >= 60, "only {three} cubics with three real roots");
        assert!(
            differs > 0,
            "no case where the smallest root is not the global minimiser"
        );
    }

    #[test]
    fn best_response_is_the_global_minimum_of_j2() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for case in 0..300 {
            let (mut x, w) = random_case(&mut rng);
            if case % 10 == 0 {
                // States near the conflict, where the barrier shapes J2 most.
                x.d1 = rng.random_range(-3.0..3.0);
                x.d2 = rng.random_range(-3.0..3.0);
            }
            let u = best_response(&sc, &x, &w).expect("coercive");
            let ours = cost(&sc, &x, &w, u);
            let half = 4.0 * u.abs().max(200.0);
            let brute = grid_min(&sc, &x, &w, half);
            assert!(
                ours <= brute + 1e-9 * brute.abs().max(1.0),
                "case {case}: {x:?} {w:?}: u={u} J2={ours}, grid {brute}"
            );
            // dJ2/du = 0 at the answer (central difference, relative to the curvature scale).
            let e = 1e-5 * u.abs().max(1.0);
            let grad = (cost(&sc, &x, &w, u + e) - cost(&sc, &x, &w, u - e)) / (2.0 * e);
            assert!(
                grad.abs() < 1e-4 * (w.h_u + w.h_v + 1.0) * u.abs().max(1.0),
                "grad {grad}"
            );
            // The applied response is that minimiser, clamped.
            let applied = respond(&sc, &x, &w);
            let car = Vehicle { p: 0.0, v: x.v2 };
            assert_eq!(applied, car.clamp_accel(&sc, u));
        }
    }

    #[test]
    fn degenerate_cases_are_handled() {
        let sc = Scenario::default();
        // Zero separation derivative: the CAV sits on the conflict next step (a = 0), so the
        // cubic has the pole y = 0 as a root; it must not be chosen.
        let x = MpcState {
            d1: -2.0,
            v1: 10.0,
            d2: -10.0,
            v2: 8.0,
        };
        let w = HumanWeights {
            h_u: 1.0,
            h_v: 1.0,
            s: 1e3,
        };
        let u = best_response(&sc, &x, &w).unwrap();
        let y = x.d2 + sc.dt * x.v2 + 0.5 * sc.dt * sc.dt * u;
        assert!(y.abs() > 1e-3, "picked the pole");
        assert!(
            cost(&sc, &x, &w, u) <= grid_min(&sc, &x, &w, 4.0 * u.abs().max(200.0)) + 1e-9 * 1e4
        );
        // Tiny weights: the log pulls the human far away; the answer is a bound after clamping.
        let tiny = HumanWeights {
            h_u: 1e-9,
            h_v: 1e-9,
            s: 1e3,
        };
        let u = best_response(&sc, &x, &tiny).unwrap();
        assert!(u.abs() > 1e3);
        let a = respond(&sc, &x, &tiny);
        assert!(a == sc.a_max || a == sc.a_min || a == -x.v2 / sc.dt);
        // Both weights zero: no minimiser; the human takes the better bound.
        let zero = HumanWeights {
            h_u: 0.0,
            h_v: 0.0,
            s: 1e3,
        };
        assert!(best_response(&sc, &x, &zero).is_none());
        let a = respond(&sc, &x, &zero);
        assert!(a == sc.a_max || a == sc.a_min);
        // The same limit as the tiny weights (which side is taken is decided by J2 either way).
        assert_eq!(a, respond(&sc, &x, &tiny));
        // Huge weights: the human barely deviates from the speed-tracking answer.
        let huge = HumanWeights {
            h_u: 1e-3,
            h_v: 1e9,
            s: 1e3,
        };
        let far = MpcState {
            d1: -50.0,
            v1: 10.0,
            d2: 40.0,
            v2: 11.0,
        };
        let u = best_response(&sc, &far, &huge).unwrap();
        assert!((u - (sc.v_max - far.v2) / sc.dt).abs() < 1e-3);
        // Both vehicles exactly on the conflict next step, zero separation: finite answer.
        let on = MpcState {
            d1: -2.0,
            v1: 10.0,
            d2: -2.0,
            v2: 10.0,
        };
        let u = best_response(&sc, &on, &w).unwrap();
        assert!(u.is_finite() && cost(&sc, &on, &w, u).is_finite());
    }
}
