//! The structured O(H) kernels of the condensed problem (SPEC sec. 2) that the
//! interior-point method evaluates in its hot path, for one problem per lane ([`Lane`]).
//! `problem` holds the dense, straightforward evaluations that tests check these against.
//!
//! Every expression keeps the operation order of the one-problem code it replaced
//! (constants on the left of a product are moved to the right, which is exact as products
//! commute): a lane's bits are those of its problem solved alone.
#![allow(clippy::needless_range_loop)] // parallel arrays indexed by row read best with indices

use super::problem::{Problem, Trajectory, H, NC};
use super::riccati::Stages;
use super::types::NU;
use crate::float;
use crate::simd::Lane;

pub(crate) const V1MIN: usize = 0;
pub(crate) const V1MAX: usize = H;
pub(crate) const V2MIN: usize = 2 * H;
pub(crate) const SAFE: usize = 3 * H;

/// `L::N` problems side by side: what differs between them (state, weights, objective
/// scale) per lane, what they share (scenario constants and constraint rows) once.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Kernel<L> {
    pub d1: L,
    pub v1: L,
    pub d2: L,
    pub v2: L,
    pub a_u: L,
    pub a_v: L,
    pub h_u: L,
    pub h_v: L,
    pub s: L,
    pub obj_scale: L,
    pub dt: f64,
    pub a_min: f64,
    pub a_max: f64,
    pub v_max: f64,
    pub r: f64,
    pub gamma: f64,
    pub v2_floor: f64,
    pub v2_two_sided: bool,
    pub safety_r2: f64,
}

/// Everything the interior-point method needs at one point, computed in O(H).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Eval<L> {
    pub traj: Trajectory<L>,
    /// `d1^2 + d2^2` at steps 1..=H.
    pub q: [L; H],
    /// Scaled objective.
    pub f: L,
    /// Gradient of the scaled objective.
    pub grad: [L; NU],
    /// Scaled constraint rows.
    pub c: [L; NC],
}

impl<L: Lane> Eval<L> {
    pub fn zeroed() -> Self {
        let z = L::splat(0.0);
        Eval {
            traj: Trajectory {
                v1: [z; H],
                d1: [z; H],
                v2: [z; H],
                d2: [z; H],
            },
            q: [z; H],
            f: z,
            grad: [z; NU],
            c: [z; NC],
        }
    }

    /// Objective and gradient finite (per lane).
    #[inline(always)]
    pub fn finite(&self) -> L::M {
        let mut ok = self.f.is_finite();
        for g in &self.grad {
            ok = ok & g.is_finite();
        }
        ok
    }
}

impl Kernel<f64> {
    /// The smallest value each scaled row takes over the box `[lo, hi]^NU`, up to rounding.
    /// Speeds and distances increase with every input (SPEC sec. 1 dynamics, condensed),
    /// so the all-`lo` and all-`hi` plans bound each of them; a speed row is monotone or
    /// (two-sided) concave in its speed, and a safety row's smallest value is at the point
    /// of the distances' box nearest the conflict.
    #[inline(always)]
    pub fn row_lower_bounds(&self, lo: f64, hi: f64) -> [f64; NC] {
        let (a, b) = (self.trajectory(&[lo; NU]), self.trajectory(&[hi; NU]));
        let (ca, cb) = (self.constraints_of(&a), self.constraints_of(&b));
        let mut m: [f64; NC] = std::array::from_fn(|i| ca[i].min(cb[i]));
        // distance of the interval [l, h] from 0
        let gap = |l: f64, h: f64| (l.max(0.0)).max(-h);
        for k in 0..H {
            let (g1, g2) = (gap(a.d1[k], b.d1[k]), gap(a.d2[k], b.d2[k]));
            m[SAFE + k] = (g1 * g1 + g2 * g2 - self.safety_r2) / (self.r * self.r);
        }
        m
    }

    /// The kernel of one problem.
    pub fn of(p: &Problem) -> Self {
        Kernel {
            d1: p.state.d1,
            v1: p.state.v1,
            d2: p.state.d2,
            v2: p.state.v2,
            a_u: p.weights.a_u,
            a_v: p.weights.a_v,
            h_u: p.weights.h_u,
            h_v: p.weights.h_v,
            s: p.weights.s,
            obj_scale: p.obj_scale,
            dt: p.dt,
            a_min: p.a_min,
            a_max: p.a_max,
            v_max: p.v_max,
            r: p.r,
            gamma: p.gamma,
            v2_floor: p.v2_floor,
            v2_two_sided: p.v2_two_sided,
            safety_r2: p.safety_r2,
        }
    }
}

impl<L: Lane> Kernel<L> {
    /// Every lane zero (a solver's kernel before any problem is loaded).
    pub fn zeroed() -> Self {
        let z = L::splat(0.0);
        Kernel {
            d1: z,
            v1: z,
            d2: z,
            v2: z,
            a_u: z,
            a_v: z,
            h_u: z,
            h_v: z,
            s: z,
            obj_scale: z,
            dt: 0.0,
            a_min: 0.0,
            a_max: 0.0,
            v_max: 0.0,
            r: 0.0,
            gamma: 0.0,
            v2_floor: 0.0,
            v2_two_sided: false,
            safety_r2: 0.0,
        }
    }

    /// Lane `l` set to the problem of `k`; the shared constants become `k`'s (the caller
    /// loads only problems that share them).
    pub fn set_lane(&mut self, l: usize, k: &Kernel<f64>) {
        let lanes = [
            (&mut self.d1, k.d1),
            (&mut self.v1, k.v1),
            (&mut self.d2, k.d2),
            (&mut self.v2, k.v2),
            (&mut self.a_u, k.a_u),
            (&mut self.a_v, k.a_v),
            (&mut self.h_u, k.h_u),
            (&mut self.h_v, k.h_v),
            (&mut self.s, k.s),
            (&mut self.obj_scale, k.obj_scale),
        ];
        for (dst, v) in lanes {
            dst.set(l, v);
        }
        (self.dt, self.a_min, self.a_max, self.v_max) = (k.dt, k.a_min, k.a_max, k.v_max);
        (self.r, self.gamma, self.v2_floor) = (k.r, k.gamma, k.v2_floor);
        (self.v2_two_sided, self.safety_r2) = (k.v2_two_sided, k.safety_r2);
    }

    /// Predicted speeds and distances to the conflict, by the dynamics recursion.
    #[inline(always)]
    pub fn trajectory(&self, u: &[L; NU]) -> Trajectory<L> {
        let z = L::splat(0.0);
        let mut tr = Trajectory {
            v1: [z; H],
            d1: [z; H],
            v2: [z; H],
            d2: [z; H],
        };
        self.trajectory_into(u, &mut tr);
        tr
    }

    /// [`Kernel::trajectory`] into `tr` (every entry is overwritten).
    #[inline(always)]
    pub fn trajectory_into(&self, u: &[L; NU], tr: &mut Trajectory<L>) {
        let t = self.dt;
        let (mut d1, mut v1, mut d2, mut v2) = (self.d1, self.v1, self.d2, self.v2);
        for k in 0..H {
            d1 += v1 * t + u[k] * (0.5 * t * t);
            v1 += u[k] * t;
            d2 += v2 * t + u[H + k] * (0.5 * t * t);
            v2 += u[H + k] * t;
            tr.v1[k] = v1;
            tr.d1[k] = d1;
            tr.v2[k] = v2;
            tr.d2[k] = d2;
        }
    }

    /// Scaled constraint rows `c_i(u) >= 0` (order and scaling: `problem` module docs).
    #[inline(always)]
    pub fn constraints_of(&self, tr: &Trajectory<L>) -> [L; NC] {
        let mut c = [L::splat(0.0); NC];
        self.constraints_into(tr, &mut c);
        c
    }

    /// [`Kernel::constraints_of`] into `c` (every entry is overwritten).
    #[inline(always)]
    fn constraints_into(&self, tr: &Trajectory<L>, c: &mut [L; NC]) {
        let r2 = self.r * self.r;
        let vm = L::splat(self.v_max);
        for k in 0..H {
            c[V1MIN + k] = tr.v1[k] / self.v_max;
            c[V1MAX + k] = (vm - tr.v1[k]) / self.v_max;
            c[V2MIN + k] = if self.v2_two_sided {
                (tr.v2[k] - self.v2_floor) * (vm - tr.v2[k]) / (self.v_max * self.v_max)
            } else {
                (tr.v2[k] - self.v2_floor) / self.v_max
            };
            c[SAFE + k] = (tr.d1[k] * tr.d1[k] + tr.d2[k] * tr.d2[k] - self.safety_r2) / r2;
        }
    }

    /// `v_max dc/dv2` of HDV speed row `k` at the HDV's predicted speed `v2`: 1 for the
    /// one-sided row, `(floor + v_max - 2 v2) / v_max` for the two-sided one.
    #[inline(always)]
    fn v2_slope(&self, v2: L) -> L {
        if self.v2_two_sided {
            (L::splat(self.v2_floor + self.v_max) - v2 * 2.0) / self.v_max
        } else {
            L::splat(1.0)
        }
    }

    /// Scaled objective, its gradient and the scaled rows at `u`, in O(H).
    #[cfg(test)]
    pub fn eval(&self, u: &[L; NU]) -> Eval<L> {
        let mut ev = Eval::zeroed();
        self.eval_into(u, &mut ev);
        ev
    }

    /// [`Kernel::eval`] into `out` (every entry is overwritten).
    #[inline(always)]
    pub fn eval_into(&self, u: &[L; NU], out: &mut Eval<L>) {
        self.eval_value_into(u, out);
        self.gradient_into(u, &out.traj, &out.q, &mut out.grad);
    }

    /// Like [`Kernel::eval`] without the gradient (line searches), into `out` (its `grad` is
    /// left as it was). The log terms are summed as one logarithm of the product (the
    /// product of 10 values of `gamma q` stays well inside the floating-point range).
    #[inline(always)]
    pub fn eval_value_into(&self, u: &[L; NU], out: &mut Eval<L>) {
        self.trajectory_into(u, &mut out.traj);
        let (traj, q) = (&out.traj, &mut out.q);
        let mut f = L::splat(0.0);
        let mut prod = L::splat(1.0);
        for k in 0..H {
            q[k] = traj.d1[k] * traj.d1[k] + traj.d2[k] * traj.d2[k];
            let (e1, e2) = (traj.v1[k] - self.v_max, traj.v2[k] - self.v_max);
            f += self.a_u * u[k] * u[k]
                + self.h_u * u[H + k] * u[H + k]
                + self.a_v * (e1 * e1)
                + self.h_v * (e2 * e2);
            prod *= q[k] * self.gamma;
        }
        f -= self.s * float::ln(prod);
        self.constraints_into(&out.traj, &mut out.c);
        out.f = self.obj_scale * f;
    }

    /// Gradient of the scaled objective by suffix sums:
    /// `sum_{k>=j} g_k (k - j + 1/2) = S1_j - (j - 1/2) S0_j`, into `grad` (every entry is
    /// overwritten).
    #[inline(always)]
    pub fn gradient_into(&self, u: &[L; NU], traj: &Trajectory<L>, q: &[L; H], grad: &mut [L; NU]) {
        let sc = self.obj_scale;
        let t = self.dt;
        let t2 = t * t;
        let z = L::splat(0.0);
        let (mut sv1, mut sv2) = (z, z);
        let (mut s01, mut s11, mut s02, mut s12) = (z, z, z, z);
        for j in (0..H).rev() {
            sv1 += traj.v1[j] - self.v_max;
            sv2 += traj.v2[j] - self.v_max;
            let iq = L::splat(1.0) / q[j];
            let g1 = self.s * -2.0 * traj.d1[j] * iq;
            let g2 = self.s * -2.0 * traj.d2[j] * iq;
            let kj = j as f64;
            s01 += g1;
            s11 += g1 * kj;
            s02 += g2;
            s12 += g2 * kj;
            let off = kj - 0.5;
            grad[j] =
                sc * (self.a_u * 2.0 * u[j] + self.a_v * 2.0 * t * sv1 + (s11 - s01 * off) * t2);
            grad[H + j] = sc
                * (self.h_u * 2.0 * u[H + j] + self.h_v * 2.0 * t * sv2 + (s12 - s02 * off) * t2);
        }
    }

    /// `J^T v` for the scaled rows, in O(H), into `out`.
    #[inline(always)]
    pub fn jt_mul_into(&self, tr: &Trajectory<L>, v: &[L; NC], out: &mut [L; NU]) {
        let t = self.dt;
        let tv = t / self.v_max;
        let ks = 2.0 * t * t / (self.r * self.r);
        let z = L::splat(0.0);
        let (mut a1, mut a2) = (z, z);
        let (mut s01, mut s11, mut s02, mut s12) = (z, z, z, z);
        for j in (0..H).rev() {
            a1 += v[V1MIN + j] - v[V1MAX + j];
            a2 += if self.v2_two_sided {
                v[V2MIN + j] * self.v2_slope(tr.v2[j])
            } else {
                v[V2MIN + j]
            };
            let g1 = v[SAFE + j] * tr.d1[j];
            let g2 = v[SAFE + j] * tr.d2[j];
            let kj = j as f64;
            s01 += g1;
            s11 += g1 * kj;
            s02 += g2;
            s12 += g2 * kj;
            let off = kj - 0.5;
            out[j] = a1 * tv + (s11 - s01 * off) * ks;
            out[H + j] = a2 * tv + (s12 - s02 * off) * ks;
        }
    }

    /// `J dx` for the scaled rows, in O(H), into `out` (every entry is overwritten).
    #[inline(always)]
    pub fn j_mul_into(&self, tr: &Trajectory<L>, dx: &[L; NU], out: &mut [L; NC]) {
        let t = self.dt;
        let r2 = self.r * self.r;
        let z = L::splat(0.0);
        let (mut dv1, mut dd1, mut dv2, mut dd2) = (z, z, z, z);
        for k in 0..H {
            dd1 += dv1 * t + dx[k] * (0.5 * t * t);
            dv1 += dx[k] * t;
            dd2 += dv2 * t + dx[H + k] * (0.5 * t * t);
            dv2 += dx[H + k] * t;
            out[V1MIN + k] = dv1 / self.v_max;
            out[V1MAX + k] = -dv1 / self.v_max;
            out[V2MIN + k] = if self.v2_two_sided {
                dv2 / self.v_max * self.v2_slope(tr.v2[k])
            } else {
                dv2 / self.v_max
            };
            out[SAFE + k] = (tr.d1[k] * dd1 + tr.d2[k] * dd2) * 2.0 / r2;
        }
    }

    /// The condensed Newton matrix `W = Hess_L(u, y) + J^T diag(sigma) J + diag(sigma_box)`
    /// by its parts along the horizon ([`Stages`]), in O(H), into `st` (every entry is
    /// overwritten): the state after step `k` is weighed by the objective's and the rows'
    /// curvature and `sigma` of its rows, the inputs by the objective and `sigma_box`.
    #[inline(always)]
    pub fn stages_into(
        &self,
        ev: &Eval<L>,
        y: &[L; NC],
        sigma: &[L; NC],
        sigma_box: &[L; NU],
        st: &mut Stages<L>,
    ) {
        let sc = self.obj_scale;
        let r2 = self.r * self.r;
        let vm2 = self.v_max * self.v_max;
        let scs = sc * self.s;
        for k in 0..H {
            let (d1, d2, q) = (ev.traj.d1[k], ev.traj.d2[k], ev.q[k]);
            let iq = L::splat(1.0) / q;
            let iq2 = iq * iq;
            let ys = y[SAFE + k] * 2.0 / r2;
            let sg = sigma[SAFE + k] * 4.0 / (r2 * r2);
            st.a11[k] = scs * (iq * -2.0 + d1 * 4.0 * d1 * iq2) - ys + sg * d1 * d1;
            st.a22[k] = scs * (iq * -2.0 + d2 * 4.0 * d2 * iq2) - ys + sg * d2 * d2;
            st.a12[k] = scs * 4.0 * d1 * d2 * iq2 + sg * d1 * d2;
            st.b1[k] = sc * 2.0 * self.a_v + (sigma[V1MIN + k] + sigma[V1MAX + k]) / vm2;
            st.b2[k] = if self.v2_two_sided {
                let g = self.v2_slope(ev.traj.v2[k]);
                sc * 2.0 * self.h_v + sigma[V2MIN + k] * g * g / vm2 + y[V2MIN + k] * 2.0 / vm2
            } else {
                sc * 2.0 * self.h_v + sigma[V2MIN + k] / vm2
            };
        }
        for i in 0..H {
            st.r[i] = sc * 2.0 * self.a_u + sigma_box[i];
            st.r[H + i] = sc * 2.0 * self.h_u + sigma_box[H + i];
        }
    }
}
