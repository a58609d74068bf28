//! The condensed Newton matrix factored along the horizon (SPEC sec. 2).
//!
//! `W = R + sum_k G_k^T Q_k G_k`: `R` is diagonal in the 20 inputs, `G_k` maps the inputs to
//! the state after step `k` (the two vehicles' distance and speed, by the double integrator
//! of SPEC sec. 1) and `Q_k` weighs that state (the safety row's 2x2 block of the distances,
//! the speed rows' diagonal). So `W x = b` is the stationarity of a linear-quadratic problem
//! over the horizon, and the Riccati recursion is a block factorisation of `W` with the
//! inputs eliminated backwards in time: `W` is positive definite exactly when every step's
//! 2x2 pivot is. It costs O(H) where the dense factor of `W` cost O(H^3) and its assembly
//! O(H^2), which with their solves were 42 % of the instructions of an interior-point
//! iteration (docs/performance.md, version 7).
#![allow(clippy::needless_range_loop)] // parallel arrays indexed by step read best with indices

use super::problem::H;
use super::types::NU;
use crate::simd::{Lane, Mask};

/// `W` by its parts, per lane.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Stages<L> {
    /// Weights of the state after step `k`: the distances' `(d1, d1)`, `(d1, d2)`, `(d2, d2)`
    /// entries and the speeds' `v1`, `v2`.
    pub a11: [L; H],
    pub a12: [L; H],
    pub a22: [L; H],
    pub b1: [L; H],
    pub b2: [L; H],
    /// The diagonal `R` (inputs in `Problem` order: the CAV's, then the human's).
    pub r: [L; NU],
}

impl<L: Lane> Stages<L> {
    pub(crate) fn zeroed() -> Self {
        let z = L::splat(0.0);
        Stages {
            a11: [z; H],
            a12: [z; H],
            a22: [z; H],
            b1: [z; H],
            b2: [z; H],
            r: [z; NU],
        }
    }

    /// `dx^T W dx` in O(H), with the step `t`: `R` on the inputs and `Q_k` on the states
    /// they lead to.
    #[inline(always)]
    pub(crate) fn quadratic_form(&self, dx: &[L; NU], t: f64) -> L {
        let c = 0.5 * t * t;
        let z = L::splat(0.0);
        let (mut d1, mut v1, mut d2, mut v2) = (z, z, z, z);
        let mut sum = z;
        for k in 0..H {
            d1 += v1 * t + dx[k] * c;
            v1 += dx[k] * t;
            d2 += v2 * t + dx[H + k] * c;
            v2 += dx[H + k] * t;
            sum += self.r[k] * dx[k] * dx[k]
                + self.r[H + k] * dx[H + k] * dx[H + k]
                + (self.a11[k] * d1 * d1 + self.a12[k] * d1 * d2 * 2.0 + self.a22[k] * d2 * d2)
                + (self.b1[k] * v1 * v1 + self.b2[k] * v2 * v2);
        }
        sum
    }

    fn lane(&self, l: usize) -> Stages<f64> {
        let g = |a: &[L; H]| a.map(|v| v.get(l));
        Stages {
            a11: g(&self.a11),
            a12: g(&self.a12),
            a22: g(&self.a22),
            b1: g(&self.b1),
            b2: g(&self.b2),
            r: self.r.map(|v| v.get(l)),
        }
    }
}

impl Stages<f64> {
    /// The diagonal of `W`, entry `i` the curvature along input `i` alone.
    fn diagonal(&self, t: f64) -> [f64; NU] {
        std::array::from_fn(|i| {
            let mut dx = [0.0; NU];
            dx[i] = 1.0;
            self.quadratic_form(&dx, t)
        })
    }

    /// `W` as a dense matrix, by its definition (tests).
    #[cfg(test)]
    pub(crate) fn dense(&self, t: f64) -> [[f64; NU]; NU] {
        // G_k's rows: d1, v1, d2, v2 after step k, by input
        let mut w = [[0.0; NU]; NU];
        for k in 0..H {
            let mut g = [[0.0; NU]; 4];
            for i in 0..=k {
                let arm = (k - i) as f64 * t * t + 0.5 * t * t;
                (g[0][i], g[1][i]) = (arm, t);
                (g[2][H + i], g[3][H + i]) = (arm, t);
            }
            let q = [
                [self.a11[k], 0.0, self.a12[k], 0.0],
                [0.0, self.b1[k], 0.0, 0.0],
                [self.a12[k], 0.0, self.a22[k], 0.0],
                [0.0, 0.0, 0.0, self.b2[k]],
            ];
            for i in 0..NU {
                for j in 0..NU {
                    for a in 0..4 {
                        for b in 0..4 {
                            w[i][j] += g[a][i] * q[a][b] * g[b][j];
                        }
                    }
                }
            }
        }
        for i in 0..NU {
            w[i][i] += self.r[i];
        }
        w
    }
}

/// The factor of `W`: per step, the inverse of the 2x2 pivot `M` (its (1,1), (2,1), (2,2)
/// entries) and the gain `K = M^{-1} B^T S A` over the state before the step
/// (d1, v1, d2, v2), per lane.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Riccati<L> {
    minv: [[L; 3]; H],
    k1: [[L; 4]; H],
    k2: [[L; 4]; H],
    t: f64,
}

/// `d` positive and finite, per lane.
#[inline(always)]
fn positive<L: Lane>(d: L) -> L::M {
    d.is_finite() & d.gt(L::splat(0.0))
}

impl<L: Lane> Riccati<L> {
    pub(crate) fn zeroed() -> Self {
        let z = L::splat(0.0);
        Riccati {
            minv: [[z; 3]; H],
            k1: [[z; 4]; H],
            k2: [[z; 4]; H],
            t: 0.0,
        }
    }

    /// Factors `W` of `st` with the step `t`; per lane, whether `W` is (numerically) positive
    /// definite. A lane that is not keeps a meaningless factor; once no lane is, the factor
    /// stops.
    ///
    /// Backwards from the last step, with `P` the cost-to-go's Hessian of the state before
    /// step `k + 1` (`P_H = 0`): `S = Q_k + P`, the pivot `M = R_k + B^T S B`, `N = B^T S A`,
    /// `K = M^{-1} N`, `P <- A^T S A - N^T K` (`A`, `B` the double integrator of one step
    /// for both vehicles). `M` is inverted by its determinant: one division and no square
    /// root on the recursion's chain of dependencies, which sets its time.
    #[inline(always)]
    pub(crate) fn factor(&mut self, st: &Stages<L>, t: f64) -> L::M {
        let c = 0.5 * t * t;
        self.t = t;
        let z = L::splat(0.0);
        let mut ok = L::M::splat(true);
        // P: its (d1, v1) block (dd, dv, vv), its (d2, v2) block, and the coupling block
        // (rows d1, v1; columns d2, v2: dd, dv, vd, vv)
        let (mut p1, mut p2, mut p12) = ([z; 3], [z; 3], [z; 4]);
        for k in (0..H).rev() {
            let s1 = [p1[0] + st.a11[k], p1[1], p1[2] + st.b1[k]];
            let s2 = [p2[0] + st.a22[k], p2[1], p2[2] + st.b2[k]];
            let s12 = [p12[0] + st.a12[k], p12[1], p12[2], p12[3]];
            // b^T S for b = (c, t): each input's row over the (d, v) columns of a vehicle
            let g11 = [s1[0] * c + s1[1] * t, s1[1] * c + s1[2] * t];
            let g22 = [s2[0] * c + s2[1] * t, s2[1] * c + s2[2] * t];
            let g12 = [s12[0] * c + s12[2] * t, s12[1] * c + s12[3] * t];
            let g21 = [s12[0] * c + s12[1] * t, s12[2] * c + s12[3] * t];
            let m11 = st.r[k] + (g11[0] * c + g11[1] * t);
            let m21 = g21[0] * c + g21[1] * t;
            let m22 = st.r[H + k] + (g22[0] * c + g22[1] * t);
            let det = m11 * m22 - m21 * m21;
            ok = ok & positive(m11) & positive(det);
            if !ok.any() {
                return ok;
            }
            let idet = L::splat(1.0) / det;
            let minv = [m22 * idet, -m21 * idet, m11 * idet];
            self.minv[k] = minv;
            if k == 0 {
                // the state before the first step is given: no gain, no P
                break;
            }
            // N's rows: g A = (g_d, g_d t + g_v) per vehicle
            let n1 = [g11[0], g11[0] * t + g11[1], g12[0], g12[0] * t + g12[1]];
            let n2 = [g21[0], g21[0] * t + g21[1], g22[0], g22[0] * t + g22[1]];
            let k1: [L; 4] = std::array::from_fn(|i| minv[0] * n1[i] + minv[1] * n2[i]);
            let k2: [L; 4] = std::array::from_fn(|i| minv[1] * n1[i] + minv[2] * n2[i]);
            (self.k1[k], self.k2[k]) = (k1, k2);
            // A^T X A of a 2x2 block X = [[dd, dv], [vd, vv]]: (d, v) -> (d + t v, v)
            let asa = |dd: L, dv: L, vd: L, vv: L| {
                let (xdv, xvv) = (dd * t + dv, vd * t + vv);
                [dd, xdv, dd * t + vd, xdv * t + xvv]
            };
            let nk = |i: usize, j: usize| n1[i] * k1[j] + n2[i] * k2[j];
            let a1 = asa(s1[0], s1[1], s1[1], s1[2]);
            let a2 = asa(s2[0], s2[1], s2[1], s2[2]);
            let a12 = asa(s12[0], s12[1], s12[2], s12[3]);
            p1 = [a1[0] - nk(0, 0), a1[1] - nk(0, 1), a1[3] - nk(1, 1)];
            p2 = [a2[0] - nk(2, 2), a2[1] - nk(2, 3), a2[3] - nk(3, 3)];
            p12 = [
                a12[0] - nk(0, 2),
                a12[1] - nk(0, 3),
                a12[2] - nk(1, 2),
                a12[3] - nk(1, 3),
            ];
        }
        ok
    }

    /// Solves `W x = b` for `R` right-hand sides at once, their dependency chains
    /// interleaved: backwards the cost-to-go's gradient `s <- A^T s + K^T e` with
    /// `e = b_k - B^T s` and the feed-forward `M^{-1} e`, forwards `u_k = M^{-1} e_k - K_k x_k`
    /// along the states `x_k` the inputs lead to.
    #[inline(always)]
    fn solve_many<const R: usize>(&self, b: [&[L; NU]; R], x: [&mut [L; NU]; R]) {
        let t = self.t;
        let c = 0.5 * t * t;
        let z = L::splat(0.0);
        let mut ff = [[[z; 2]; H]; R];
        let mut s = [[z; 4]; R];
        for k in (0..H).rev() {
            let m = self.minv[k];
            for r in 0..R {
                let sr = s[r];
                let e1 = b[r][k] - (sr[0] * c + sr[1] * t);
                let e2 = b[r][H + k] - (sr[2] * c + sr[3] * t);
                ff[r][k] = [m[0] * e1 + m[1] * e2, m[1] * e1 + m[2] * e2];
                if k > 0 {
                    let (k1, k2) = (&self.k1[k], &self.k2[k]);
                    s[r] = [
                        sr[0] + (k1[0] * e1 + k2[0] * e2),
                        (sr[0] * t + sr[1]) + (k1[1] * e1 + k2[1] * e2),
                        sr[2] + (k1[2] * e1 + k2[2] * e2),
                        (sr[2] * t + sr[3]) + (k1[3] * e1 + k2[3] * e2),
                    ];
                }
            }
        }
        let mut xs = [[z; 4]; R];
        for k in 0..H {
            for r in 0..R {
                let [mut u1, mut u2] = ff[r][k];
                if k > 0 {
                    let (k1, k2, v) = (&self.k1[k], &self.k2[k], &xs[r]);
                    u1 -= (k1[0] * v[0] + k1[1] * v[1]) + (k1[2] * v[2] + k1[3] * v[3]);
                    u2 -= (k2[0] * v[0] + k2[1] * v[1]) + (k2[2] * v[2] + k2[3] * v[3]);
                }
                let v = &mut xs[r];
                v[0] += v[1] * t + u1 * c;
                v[1] += u1 * t;
                v[2] += v[3] * t + u2 * c;
                v[3] += u2 * t;
                (x[r][k], x[r][H + k]) = (u1, u2);
            }
        }
    }

    /// Solves `W x = b` into `x`.
    #[inline(always)]
    pub(crate) fn solve_into(&self, b: &[L; NU], x: &mut [L; NU]) {
        self.solve_many([b], [x]);
    }

    /// Solves `W x0 = b0` and `W x1 = b1`, bit for bit two [`Riccati::solve_into`] calls.
    #[inline(always)]
    pub(crate) fn solve2_into(
        &self,
        b0: &[L; NU],
        b1: &[L; NU],
        x0: &mut [L; NU],
        x1: &mut [L; NU],
    ) {
        self.solve_many([b0, b1], [x0, x1]);
    }

    fn lane(&self, l: usize) -> Riccati<f64> {
        let g = |a: &[[L; 4]; H]| a.map(|r| r.map(|v| v.get(l)));
        Riccati {
            minv: self.minv.map(|r| r.map(|v| v.get(l))),
            k1: g(&self.k1),
            k2: g(&self.k2),
            t: self.t,
        }
    }

    fn set_lane(&mut self, l: usize, f: &Riccati<f64>) {
        for k in 0..H {
            for i in 0..3 {
                self.minv[k][i].set(l, f.minv[k][i]);
            }
            for i in 0..4 {
                self.k1[k][i].set(l, f.k1[k][i]);
                self.k2[k][i].set(l, f.k2[k][i]);
            }
        }
    }
}

/// Factors `W + delta I` of `st` into `f`, per lane, increasing `delta` until it succeeds
/// (inertia correction: the condensed matrix must be positive definite for a descent
/// direction). Returns per lane whether it succeeded and the `delta` used (0 without
/// correction); on success `st.r` holds `R + delta`. Only the `live` lanes are corrected, one
/// at a time (it is rare), by the one-problem code.
#[inline(always)]
pub(crate) fn factor_corrected<L: Lane>(
    st: &mut Stages<L>,
    f: &mut Riccati<L>,
    t: f64,
    delta_last: L,
    live: L::M,
) -> (L::M, L) {
    let mut ok = f.factor(st, t);
    let mut delta = L::splat(0.0);
    let need = live & !ok;
    if need.any() {
        for l in 0..L::N {
            if !need.test(l) {
                continue;
            }
            let mut sl = st.lane(l);
            let mut fl = f.lane(l);
            if let Some(dl) = inertia_correction(&mut sl, &mut fl, t, delta_last.get(l)) {
                ok = ok.set_lane(l, true);
                delta.set(l, dl);
                f.set_lane(l, &fl);
                for i in 0..NU {
                    st.r[i].set(l, sl.r[i]);
                }
            }
        }
    }
    (ok, delta)
}

/// The correction loop of [`factor_corrected`] for one problem whose `W` failed to factor:
/// `delta` from `1e-6` of the mean diagonal (a third of the last one after a correction),
/// raised 100x (8x) until the factor succeeds.
fn inertia_correction(
    st: &mut Stages<f64>,
    f: &mut Riccati<f64>,
    t: f64,
    delta_last: f64,
) -> Option<f64> {
    let r = st.r;
    let mut trace = 0.0;
    for d in st.diagonal(t) {
        trace += d;
    }
    let scale = (trace.abs() / NU as f64).max(1e-8);
    let mut delta = if delta_last > 0.0 {
        (delta_last / 3.0).max(1e-12 * scale)
    } else {
        1e-6 * scale
    };
    for _ in 0..40 {
        for i in 0..NU {
            st.r[i] = r[i] + delta;
        }
        if f.factor(st, t) {
            return Some(delta);
        }
        delta *= if delta_last > 0.0 { 8.0 } else { 100.0 };
        if !delta.is_finite() {
            return None;
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::float;
    use crate::mpc::problem::{Mat20, Vec20};
    use crate::simd::F4;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Stages like the interior point's: input weights and box terms over decades, safety
    /// blocks that may be indefinite (the barrier's and the multipliers' curvature), speed
    /// weights over decades.
    fn stages(rng: &mut ChaCha8Rng, indefinite: f64) -> Stages<f64> {
        let dec =
            |rng: &mut ChaCha8Rng, lo: f64, hi: f64| float::pow(10f64, rng.random_range(lo..hi));
        let mut st = Stages::zeroed();
        for k in 0..H {
            let (p, q) = (dec(rng, -4.0, 2.0), dec(rng, -4.0, 2.0));
            let rho = rng.random_range(-1.0..1.0) * (p * q).sqrt();
            (st.a11[k], st.a22[k], st.a12[k]) = (p - indefinite * q, q, rho);
            st.b1[k] = dec(rng, -3.0, 2.0);
            st.b2[k] = dec(rng, -3.0, 2.0);
        }
        for r in st.r.iter_mut() {
            *r = dec(rng, -2.0, 3.0);
        }
        st
    }

    /// Against nalgebra's dense Cholesky of `W` built from its definition: the same
    /// solutions, and the same verdict on definiteness (far from the boundary).
    #[test]
    fn solves_like_a_dense_cholesky_and_rejects_indefinite() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let t = 0.2;
        let (mut solved, mut rejected) = (0, 0);
        for case in 0..2_000 {
            let st = stages(&mut rng, if case % 2 == 0 { 0.0 } else { 30.0 });
            let w = Mat20::from_fn(|i, j| st.dense(t)[i][j]);
            let sym = (w - w.transpose()).amax();
            assert!(sym <= 1e-12 * w.amax(), "W is symmetric");
            let eig = w.symmetric_eigenvalues();
            let (lo, hi) = (eig.min(), eig.max());
            let mut f = Riccati::zeroed();
            let ok = f.factor(&st, t);
            if lo > 1e-8 * hi {
                assert!(ok, "positive definite W rejected: {lo} .. {hi}");
                let b: [f64; NU] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
                let b1: [f64; NU] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
                let (mut x, mut x0, mut x1) = ([0.0; NU], [0.0; NU], [0.0; NU]);
                f.solve_into(&b, &mut x);
                f.solve2_into(&b, &b1, &mut x0, &mut x1);
                let mut y1 = [0.0; NU];
                f.solve_into(&b1, &mut y1);
                assert_eq!((x0, x1), (x, y1), "solve2 is two solves");
                let want = w.cholesky().unwrap().solve(&Vec20::from_column_slice(&b));
                let err = (Vec20::from_column_slice(&x) - want).amax();
                let cond = hi / lo;
                assert!(
                    err <= 1e-13 * cond * (1.0 + want.amax()),
                    "{err} cond {cond}"
                );
                solved += 1;
            } else if lo < -1e-8 * hi {
                assert!(!ok, "indefinite W accepted: {lo} .. {hi}");
                rejected += 1;
            }
        }
        assert!(
            solved > 500 && rejected > 500,
            "{solved} solved, {rejected} rejected"
        );
    }

    /// Four problems in the lanes of an `F4` give each problem's bits alone, including
    /// a lane that needs the inertia correction.
    #[test]
    fn lanes_give_the_one_problem_bits() {
        let mut rng = ChaCha8Rng::seed_from_u64(29);
        let t = 0.2;
        for case in 0..500 {
            let one: [Stages<f64>; 4] = std::array::from_fn(|l| {
                stages(&mut rng, if (case + l) % 3 == 0 { 30.0 } else { 0.0 })
            });
            let mut st = Stages::<F4>::zeroed();
            for (l, s) in one.iter().enumerate() {
                for k in 0..H {
                    st.a11[k].set(l, s.a11[k]);
                    st.a12[k].set(l, s.a12[k]);
                    st.a22[k].set(l, s.a22[k]);
                    st.b1[k].set(l, s.b1[k]);
                    st.b2[k].set(l, s.b2[k]);
                }
                for i in 0..NU {
                    st.r[i].set(l, s.r[i]);
                }
            }
            let b: [f64; NU] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let mut f = Riccati::<F4>::zeroed();
            let (ok, delta) =
                factor_corrected(&mut st, &mut f, t, F4::splat(0.0), Mask::splat(true));
            let mut x = [F4::splat(0.0); NU];
            f.solve_into(&b.map(F4::splat), &mut x);
            for (l, s) in one.iter().enumerate() {
                let mut s = *s;
                let mut fl = Riccati::<f64>::zeroed();
                let (okl, dl) = factor_corrected(&mut s, &mut fl, t, 0.0, true);
                assert_eq!((ok.test(l), delta.get(l).to_bits()), (okl, dl.to_bits()));
                if okl {
                    let mut xl = [0.0; NU];
                    fl.solve_into(&b, &mut xl);
                    assert_eq!(x.map(|v| v.get(l).to_bits()), xl.map(f64::to_bits));
                    let q = st.quadratic_form(&x, t).get(l);
                    assert_eq!(q.to_bits(), s.quadratic_form(&xl, t).to_bits());
                }
            }
        }
    }

    /// `dx^T W dx` in O(H) against the dense `W`.
    #[test]
    fn quadratic_form_is_the_dense_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let t = 0.2;
        for _ in 0..200 {
            let st = stages(&mut rng, 1.0);
            let w = Mat20::from_fn(|i, j| st.dense(t)[i][j]);
            let dx: [f64; NU] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let v = Vec20::from_column_slice(&dx);
            let want = v.dot(&(w * v));
            let got = st.quadratic_form(&dx, t);
            assert!(
                (got - want).abs() <= 1e-12 * (w.amax() * 400.0),
                "{got} {want}"
            );
        }
    }
}
