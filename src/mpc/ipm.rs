//! Dense primal-dual interior-point method for the condensed MPC (SPEC sec. 2), written for
//! this size: 20 variables in a box, 40 general rows (speed and safety), all on the stack.
//!
//! It always solves the *elastic* problem
//! `min f(u) + rho sum e  s.t.  c(u) + e - s = 0,  s, e >= 0,  a_min <= u <= a_max`,
//! whose solution is the hard problem's when that is feasible (exact L1 penalty, `rho` above
//! every multiplier) and otherwise the least-violating compromise: infeasibility costs no
//! extra iterations and no detection heuristic.
//!
//! Per iteration: the Newton system is condensed to 20x20,
//! `W = Hess_L + J^T Sigma J + Sigma_box` with `Sigma_i = 1 / (s_i / y_i + e_i / w_i)`
//! (`w` is the multiplier of `e >= 0`, `y + w = rho`; structured O(H^2) assembly in
//! `Problem::condensed_matrix`), factored by a row-major Cholesky with inertia correction
//! `W + delta I` (the Lagrangian is nonconvex). The barrier parameter follows Mehrotra's
//! probing rule (`sigma = (mu_aff / mu)^3`); the direction is affine in `mu`, so the affine,
//! centred and second-order-corrected directions come from three back-solves of one
//! factorisation; the corrector is kept only when it does not shorten the step.
//! Globalisation: backtracking on an L1 merit function of the barrier problem;
//! fraction-to-boundary on primal and dual steps (tending to 1 with the KKT error).
//! Warm start: previous primal and dual solution shifted by one step (see `Mpc::step`), small
//! barrier parameter, duals floored.
//!
//! Speed (it is ~95 % of a closed loop): no allocation and no array copies in the loop
//! (workspaces, swapped iterate and evaluation buffers), reciprocals once per iteration,
//! reductions over the rows in 4 lanes. Changing the arithmetic here changes closed-loop
//! outcomes at rounding level: bump `sim::CLOSED_LOOP_VERSION`.
#![allow(clippy::needless_range_loop)] // parallel arrays indexed by row read best with indices

use super::problem::{clip, Eval, Mat20, Multipliers, Problem, Vec20, NC};
use super::settings::MpcSettings;
use super::types::NU;

/// How the interior-point iteration ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum IpmOutcome {
    Converged,
    MaxIterations,
    NumericalError,
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct IpmResult {
    pub u: [f64; NU],
    pub mult: Multipliers,
    pub iterations: u32,
    pub outcome: IpmOutcome,
}

const KAPPA_SIGMA: f64 = 1e10;
const ARMIJO: f64 = 1e-4;

/// `max` without NaN handling (NaN is caught by the finiteness checks of the sums).
#[inline(always)]
fn fmax(a: f64, b: f64) -> f64 {
    if b > a {
        b
    } else {
        a
    }
}

/// `v[0] op v[1] op ...` reduced in 4 independent lanes (a running reduction is a serial
/// dependency chain): lanes start at `identity` (0 for `+` and for `max` over non-negative
/// values, 1 for `*`) and are combined as `(l0 op l1) op (l2 op l3)`, then the remainder in
/// order.
#[inline(always)]
fn reduce4(v: &[f64], identity: f64, op: impl Fn(f64, f64) -> f64) -> f64 {
    let mut acc = [identity; 4];
    let mut c = v.chunks_exact(4);
    for x in &mut c {
        for k in 0..4 {
            acc[k] = op(acc[k], x[k]);
        }
    }
    let mut m = op(op(acc[0], acc[1]), op(acc[2], acc[3]));
    for &x in c.remainder() {
        m = op(m, x);
    }
    m
}

/// Sum in 4 lanes.
#[inline]
fn sum4(v: &[f64]) -> f64 {
    reduce4(v, 0.0, |a, b| a + b)
}

/// Maximum of non-negative values (0 for none), in 4 lanes.
#[inline]
fn max4(v: &[f64]) -> f64 {
    reduce4(v, 0.0, fmax)
}

/// `max(0, max_i(-dv_i / v_i))` from the reciprocals `inv_v = 1 / v` (with `NEG`, of `+dv_i`:
/// the upper box distance moves by `-dx`). Multiplications only (the reciprocals are computed
/// once per iteration) and branch-free over 4 lanes so that it vectorises.
#[inline]
fn max_ratio<const NEG: bool>(inv_v: &[f64], dv: &[f64]) -> f64 {
    let ratio = |d: f64, x: f64| if NEG { d * x } else { -d * x };
    let mut acc = [0.0f64; 4];
    let mut vc = inv_v.chunks_exact(4);
    let mut dc = dv.chunks_exact(4);
    for (x, d) in (&mut vc).zip(&mut dc) {
        for k in 0..4 {
            acc[k] = fmax(acc[k], ratio(d[k], x[k]));
        }
    }
    let mut m = fmax(fmax(acc[0], acc[1]), fmax(acc[2], acc[3]));
    for (x, d) in vc.remainder().iter().zip(dc.remainder()) {
        m = fmax(m, ratio(*d, *x));
    }
    m
}

/// Largest step in (0, 1] keeping every component at least `(1 - tau)` of its value, from the
/// largest ratio `m` of [`max_ratio`]. One division for all the variables of a kind:
/// `tau / max_i m_i = min_i tau / m_i` exactly, as correctly rounded division is monotone.
#[inline]
fn step_from_ratio(m: f64, tau: f64) -> f64 {
    1.0f64.min(tau / m)
}

/// Primal-dual iterate (scaled problem).
#[derive(Debug, Clone, Copy)]
struct Iterate {
    x: Vec20,
    s: [f64; NC],
    e: [f64; NC],
    y: [f64; NC],
    /// Multiplier of `e >= 0`, `w = rho - y` up to the residual `r_w = rho - y - w`. Kept as
    /// its own variable: when a row is violated, `y -> rho` and `rho - y` would lose all digits.
    w: [f64; NC],
    zl: [f64; NU],
    zu: [f64; NU],
}

/// Solves the elastic problem from primal start `u0` (projected into the box interior) and,
/// when given, a dual warm start.
pub(crate) fn solve(
    p: &Problem,
    set: &MpcSettings,
    u0: &[f64; NU],
    warm: Option<&Multipliers>,
) -> IpmResult {
    let rho = set.elastic_penalty;
    // the barrier works on the box relaxed by a relative 1e-12 (as Ipopt's bound_relax_factor):
    // near a bound `x - a_min` would otherwise fall below the rounding of `x` and the barrier
    // terms would divide by zero; the answer is clipped to the true box at the end
    let (lo, hi) = (p.a_min, p.a_max);
    let relax = 1e-12 * lo.abs().max(hi.abs()).max(1.0);
    let (lo, hi) = (lo - relax, hi + relax);
    let push = set.bound_push * (hi - lo);
    let mu0 = if warm.is_some() {
        set.mu_warm
    } else {
        set.mu_init
    };
    let fail = |iterations| IpmResult {
        u: [lo; NU],
        mult: Multipliers::default(),
        iterations,
        outcome: IpmOutcome::NumericalError,
    };
    if !(hi - lo).is_finite() || hi - lo <= 0.0 || !p.inputs_finite() {
        return fail(0);
    }

    // ---- initial point ----
    let mut x = Vec20::from_fn(|i, _| {
        let v = if u0[i].is_finite() { u0[i] } else { 0.0 };
        clip(v, lo + push, hi - push)
    });
    let mut ev = p.eval(&x);
    if !eval_finite(&ev) {
        // D = 0 somewhere along the start: braking changes the timing of both vehicles
        x = Vec20::from_element(lo + push);
        ev = p.eval(&x);
        if !eval_finite(&ev) {
            return fail(0);
        }
    }
    // the current point's evaluation and the line search's trial one: two buffers whose
    // references are swapped when a trial is accepted
    let mut ev_bufs = [ev, ev];
    let [ev_cur, ev_trial] = &mut ev_bufs;
    let (mut ev, mut evt) = (ev_cur, ev_trial);
    let mut it = Iterate {
        x,
        s: [0.0; NC],
        e: [0.0; NC],
        y: [0.0; NC],
        w: [0.0; NC],
        zl: [0.0; NU],
        zu: [0.0; NU],
    };
    let s_floor = mu0.sqrt().min(1e-1);
    for i in 0..NC {
        let c = ev.c[i];
        // warm: the central-path slack of the previous multiplier; cold: a fixed floor
        let floor = match warm {
            Some(m) => (mu0 / m.rows[i].max(set.warm_dual_floor)).min(s_floor),
            None => s_floor,
        };
        it.s[i] = c.max(floor);
        it.e[i] = (-c).max(0.0) + mu0 / rho;
        let y = match warm {
            Some(m) => m.rows[i].max(set.warm_dual_floor),
            None => mu0 / it.s[i],
        };
        it.y[i] = y.min(0.5 * rho);
        it.w[i] = rho - it.y[i];
    }
    for i in 0..NU {
        let (dl, du) = (x[i] - lo, hi - x[i]);
        match warm {
            Some(m) => {
                it.zl[i] = m.lower[i].max(set.warm_dual_floor);
                it.zu[i] = m.upper[i].max(set.warm_dual_floor);
            }
            None => {
                it.zl[i] = mu0 / dl;
                it.zu[i] = mu0 / du;
            }
        }
    }

    let n_comp = (2 * NC + 2 * NU) as f64;
    let mu_min = set.tol / 10.0;
    let mut nu: f64 = 1.0; // merit penalty on the slack equations
    let mut delta_last: f64 = 0.0;
    let mut ls_fail = 0;
    // workspaces of the condensed matrix and its factor, reused by every iteration (no
    // zeroing or copying of 20x20 arrays in the loop)
    let mut wmat = Mat20::zeros();
    let mut chol = Chol20::zeroed();
    let mut nw = Newton::zeroed();
    let mut dirs = [Direction::zeroed(); 3];
    let mut corr = Corrector {
        cs: [0.0; NC],
        ce: [0.0; NC],
        cl: [0.0; NU],
        cu: [0.0; NU],
        dx: Vec20::zeros(),
        jdx: [0.0; NC],
    };
    // per-row scratch, every entry rewritten before use (`row_sum` holds the terms of each
    // sum over the rows, added in 4 lanes by `sum4`)
    let mut row_err = [0.0; NC + NU];
    let mut row_sum = [0.0; NC + NU];
    let (mut rp, mut v0, mut v1, mut v2) = ([0.0; NC], [0.0; NC], [0.0; NC], [0.0; NC]);
    // the iterate and the next one (the line search's trial point, then the new duals): two
    // buffers whose references are swapped on every step instead of copying ~1.7 KB
    let mut it_bufs = [it, it];
    let [it_cur, it_next] = &mut it_bufs;
    let (mut it, mut nxt) = (it_cur, it_next);

    for iter in 0..set.max_iter {
        // ---- residuals and convergence ----
        let jty = p.jt_mul(&ev.traj, &it.y);
        let rd =
            ev.grad - jty - Vec20::from_column_slice(&it.zl) + Vec20::from_column_slice(&it.zu);
        // the KKT error and the complementarity are reduced over per-row values in 4 lanes:
        // one running max and one running sum over the rows were serial dependency chains
        // (the running max alone cost ~5 % of a closed loop)
        let rw = &mut nw.rw;
        for i in 0..NC {
            rp[i] = ev.c[i] + it.e[i] - it.s[i];
            rw[i] = rho - it.y[i] - it.w[i];
            let (c1, c2) = (it.s[i] * it.y[i], it.e[i] * it.w[i]);
            row_sum[i] = c1 + c2;
            row_err[i] = fmax(fmax(rp[i].abs(), rw[i].abs()), fmax(c1, c2));
        }
        let (dl, du) = (&mut nw.dl, &mut nw.du);
        for i in 0..NU {
            dl[i] = it.x[i] - lo;
            du[i] = hi - it.x[i];
            let (c1, c2) = (dl[i] * it.zl[i], du[i] * it.zu[i]);
            row_sum[NC + i] = c1 + c2;
            row_err[NC + i] = fmax(c1, c2);
        }
        let err = fmax(rd.amax(), max4(&row_err));
        let comp_sum = sum4(&row_sum);
        let (dl, du) = (&nw.dl, &nw.du);
        if !err.is_finite() || !comp_sum.is_finite() {
            return fail(iter);
        }
        if err <= set.tol {
            return finish(p, it, iter, IpmOutcome::Converged);
        }
        let mu_avg = comp_sum / n_comp;

        // ---- condensed Newton matrix with inertia correction ----
        for i in 0..NC {
            nw.inv_s[i] = 1.0 / it.s[i];
            nw.inv_e[i] = 1.0 / it.e[i];
            nw.inv_y[i] = 1.0 / it.y[i];
            nw.inv_w[i] = 1.0 / it.w[i];
            nw.s_y[i] = it.s[i] * nw.inv_y[i];
            nw.e_w[i] = it.e[i] * nw.inv_w[i];
            nw.erw_w[i] = it.e[i] * nw.rw[i] * nw.inv_w[i];
            nw.sigma[i] = 1.0 / (nw.s_y[i] + nw.e_w[i]);
        }
        let mut sbox = [0.0; NU];
        for i in 0..NU {
            nw.inv_dl[i] = 1.0 / dl[i];
            nw.inv_du[i] = 1.0 / du[i];
            nw.inv_zl[i] = 1.0 / it.zl[i];
            nw.inv_zu[i] = 1.0 / it.zu[i];
            nw.zl_dl[i] = it.zl[i] * nw.inv_dl[i];
            nw.zu_du[i] = it.zu[i] * nw.inv_du[i];
            sbox[i] = nw.zl_dl[i] + nw.zu_du[i];
        }
        let sigma = &nw.sigma;
        p.condensed_matrix_into(ev, &it.y, sigma, &sbox, &mut wmat);
        let Some(delta) = factor(&mut wmat, &mut chol, delta_last) else {
            return fail(iter);
        };
        if delta > 0.0 {
            delta_last = delta;
        }

        // ---- directions, affine in mu: dx = dx0 + mu dx1 ----
        for i in 0..NC {
            v0[i] = it.y[i] + sigma[i] * (nw.erw_w[i] - ev.c[i]);
            v1[i] = sigma[i] * (nw.inv_y[i] - nw.inv_w[i]);
        }
        let rhs0 = -ev.grad + p.jt_mul(&ev.traj, &v0);
        let mut rhs1 = p.jt_mul(&ev.traj, &v1);
        for i in 0..NU {
            rhs1[i] += nw.inv_dl[i] - nw.inv_du[i];
        }
        chol.solve2_into(&rhs0, &rhs1, &mut nw.dx0, &mut nw.dx1);
        p.j_mul_into(&ev.traj, &nw.dx0, &mut nw.jdx0);
        p.j_mul_into(&ev.traj, &nw.dx1, &mut nw.jdx1);
        let nw = &nw;
        let sigma = &nw.sigma;

        // probing: affine-scaling step (mu = 0) and the complementarity it would reach
        let [aff, dc, dplain] = &mut dirs;
        direction(aff, it, ev, nw, 0.0, None);
        let (ap, ad) = step_lengths(nw, aff, 1.0);
        for i in 0..NC {
            row_sum[i] = (it.s[i] + ap * aff.ds[i]) * (it.y[i] + ad * aff.dy[i])
                + (it.e[i] + ap * aff.de[i]) * (it.w[i] + ad * aff.dw[i]);
        }
        for i in 0..NU {
            row_sum[NC + i] = (dl[i] + ap * aff.dx[i]) * (it.zl[i] + ad * aff.dzl[i])
                + (du[i] - ap * aff.dx[i]) * (it.zu[i] + ad * aff.dzu[i]);
        }
        let comp_aff = sum4(&row_sum);
        let mu_aff = (comp_aff / n_comp).max(0.0);
        let sigma_c = (mu_aff / mu_avg).powi(3).min(10.0);
        let mu = (sigma_c * mu_avg).max(mu_min).min(1e3);

        // Mehrotra corrector: targets mu - (affine products); its part of dx is one more solve
        for i in 0..NC {
            corr.cs[i] = aff.ds[i] * aff.dy[i];
            corr.ce[i] = aff.de[i] * aff.dw[i];
            v2[i] = sigma[i] * (-corr.cs[i] * nw.inv_y[i] + corr.ce[i] * nw.inv_w[i]);
        }
        let mut rhs2 = p.jt_mul(&ev.traj, &v2);
        for i in 0..NU {
            corr.cl[i] = aff.dx[i] * aff.dzl[i];
            corr.cu[i] = -aff.dx[i] * aff.dzu[i];
            rhs2[i] += -corr.cl[i] * nw.inv_dl[i] + corr.cu[i] * nw.inv_du[i];
        }
        chol.solve_into(&rhs2, &mut corr.dx);
        p.j_mul_into(&ev.traj, &corr.dx, &mut corr.jdx);
        // fraction to the boundary: tends to 1 only as the iterate converges (with the
        // barrier parameter alone, a tiny probed mu far from the solution drives box distances
        // below rounding)
        let tau = (1.0 - mu.max(err)).max(0.99);
        let plain_dir = |plain: &mut Direction| {
            direction(plain, it, ev, nw, mu, None);
            step_lengths(nw, plain, tau)
        };
        // keep the corrected direction only when it does not shorten the step (safeguard for
        // the nonconvex case); the plain step is never longer than 1, so a corrected step of
        // at least 0.9 passes that test without computing the plain direction
        let (d, ap_max, ad_max) = if set.mehrotra_corrector {
            direction(dc, it, ev, nw, mu, Some(&corr));
            let (apc, adc) = step_lengths(nw, dc, tau);
            if apc.min(adc) >= 0.9 {
                (&*dc, apc, adc)
            } else {
                let (ap_plain, ad_plain) = plain_dir(dplain);
                if apc.min(adc) >= 0.9 * ap_plain.min(ad_plain) {
                    (&*dc, apc, adc)
                } else {
                    (&*dplain, ap_plain, ad_plain)
                }
            }
        } else {
            let (ap, ad) = plain_dir(dplain);
            (&*dplain, ap, ad)
        };

        // ---- merit line search on (x, s, e) ----
        for i in 0..NC {
            row_sum[i] = rp[i].abs();
        }
        let rp1 = sum4(&row_sum[..NC]);
        for i in 0..NC {
            row_sum[i] = rho * d.de[i] - mu * (d.ds[i] * nw.inv_s[i] + d.de[i] * nw.inv_e[i]);
        }
        for i in 0..NU {
            row_sum[NC + i] = -mu * (d.dx[i] * nw.inv_dl[i] - d.dx[i] * nw.inv_du[i]);
        }
        let dphi_b = ev.grad.dot(&d.dx) + sum4(&row_sum);
        // raise the penalty only while the slack equations are violated by more than rounding
        // noise: with rp1 ~ 1e-9 the rule asked for nu ~ 1e6-1e7, after which the curvature
        // of the safety rows times nu allowed only steps ~1e-5 and the solve stalled until
        // max_iter (then went to the Clarabel fallback)
        if rp1 > 1e-6 {
            let curv = 0.5 * d.dx.dot(&(wmat * d.dx)).max(0.0);
            let need = (dphi_b + curv) / (0.9 * rp1);
            if nu < need {
                nu = need + 1.0;
            }
        }
        let dphi = dphi_b - nu * rp1;
        // merit change phi(alpha) - phi(0), with the barrier logs as logs of products of ratios
        let mut accepted = false;
        let mut alpha = ap_max;
        let mut de_sum = 0.0;
        for v in d.de.iter() {
            de_sum += v;
        }
        for _ in 0..40 {
            nxt.step_primal(it, d, alpha);
            let (st, et) = (&nxt.s, &nxt.e);
            p.eval_value_into(&nxt.x, evt);
            let mut dphi_t = evt.f - ev.f;
            for i in 0..NC {
                row_sum[i] = (evt.c[i] + et[i] - st[i]).abs();
            }
            let rpt1 = sum4(&row_sum[..NC]);
            dphi_t +=
                rho * alpha * de_sum + nu * (rpt1 - rp1) - mu * barrier_log_change(nw, d, alpha);
            if dphi_t.is_finite()
                && (dphi_t <= ARMIJO * alpha * dphi.min(0.0) || dphi >= 0.0 && dphi_t <= 0.0)
            {
                accepted = true;
                std::mem::swap(&mut ev, &mut evt);
                break;
            }
            alpha *= 0.5;
        }
        if accepted {
            ls_fail = 0;
        } else {
            // no sufficient decrease: take a short step anyway to escape, give up if it repeats
            ls_fail += 1;
            if ls_fail > 3 {
                return finish(p, it, iter + 1, IpmOutcome::NumericalError);
            }
            alpha = ap_max.min(1e-2);
            nxt.step_primal(it, d, alpha);
            p.eval_value_into(&nxt.x, evt);
            if !evt.f.is_finite() {
                return finish(p, it, iter + 1, IpmOutcome::NumericalError);
            }
            std::mem::swap(&mut ev, &mut evt);
        }
        // the new iterate: the accepted primal point (already in `nxt`) and the dual step
        for i in 0..NC {
            nxt.y[i] = it.y[i] + ad_max * d.dy[i];
            nxt.w[i] = it.w[i] + ad_max * d.dw[i];
        }
        for i in 0..NU {
            nxt.zl[i] = it.zl[i] + ad_max * d.dzl[i];
            nxt.zu[i] = it.zu[i] + ad_max * d.dzu[i];
        }
        std::mem::swap(&mut it, &mut nxt);
        p.gradient_into(&it.x, &ev.traj, &ev.q, &mut ev.grad);
        if !eval_finite(ev) {
            // the accepted primal point with the duals it was reached with
            (it.y, it.w, it.zl, it.zu) = (nxt.y, nxt.w, nxt.zl, nxt.zu);
            return finish(p, it, iter + 1, IpmOutcome::NumericalError);
        }
        // keep the duals within a factor KAPPA_SIGMA of the primal-dual central values
        // (products first: the divisions are only needed when a bound is active, which is rare)
        let (klo, khi) = (mu / KAPPA_SIGMA, mu * KAPPA_SIGMA);
        for i in 0..NC {
            let (s, e, y, w) = (it.s[i], it.e[i], it.y[i], it.w[i]);
            if !(y * s >= klo && y * s <= khi) {
                it.y[i] = clip(y, klo / s, khi / s);
            }
            if !(w * e >= klo && w * e <= khi) {
                it.w[i] = clip(w, klo / e, khi / e);
            }
        }
        for i in 0..NU {
            let (a, b) = (it.x[i] - lo, hi - it.x[i]);
            let (pl, pu) = (it.zl[i] * a, it.zu[i] * b);
            if !(pl >= klo && pl <= khi) {
                it.zl[i] = clip(it.zl[i], klo / a, khi / a);
            }
            if !(pu >= klo && pu <= khi) {
                it.zu[i] = clip(it.zu[i], klo / b, khi / b);
            }
        }
    }
    finish(p, it, set.max_iter, IpmOutcome::MaxIterations)
}

fn finish(p: &Problem, it: &Iterate, iterations: u32, outcome: IpmOutcome) -> IpmResult {
    let mut u = [0.0; NU];
    for (ui, xi) in u.iter_mut().zip(it.x.iter()) {
        *ui = clip(*xi, p.a_min, p.a_max);
    }
    IpmResult {
        u,
        mult: Multipliers {
            rows: it.y,
            lower: it.zl,
            upper: it.zu,
        },
        iterations,
        outcome,
    }
}

fn eval_finite(ev: &Eval) -> bool {
    ev.f.is_finite() && ev.grad.iter().all(|g| g.is_finite())
}

/// Cholesky factor `L L^T` of a 20x20 symmetric matrix, row-major lower triangle, with the
/// reciprocal diagonal. (A column-oriented variant whose updates vectorise was measured
/// ~10 % slower per closed loop on SSE2 code: the loads and stores of the updated column cost
/// more than the sequential inner products.)
#[derive(Debug, Clone, Copy)]
pub(crate) struct Chol20 {
    l: [[f64; NU]; NU],
    inv_diag: [f64; NU],
}

impl Chol20 {
    pub(crate) fn zeroed() -> Self {
        Chol20 {
            l: [[0.0; NU]; NU],
            inv_diag: [0.0; NU],
        }
    }

    /// `None` unless the matrix is (numerically) positive definite.
    #[cfg(test)]
    pub(crate) fn new(a: &Mat20) -> Option<Self> {
        let mut c = Self::zeroed();
        c.factor(a).then_some(c)
    }

    /// Factors `a` in place of the previous factor (only the lower triangle is written and
    /// read); `false` unless `a` is (numerically) positive definite.
    pub(crate) fn factor(&mut self, a: &Mat20) -> bool {
        let Chol20 { l, inv_diag } = self;
        for j in 0..NU {
            let mut d = a[(j, j)];
            for k in 0..j {
                d -= l[j][k] * l[j][k];
            }
            if !d.is_finite() || d <= 0.0 {
                return false;
            }
            let ljj = d.sqrt();
            l[j][j] = ljj;
            let inv = 1.0 / ljj;
            inv_diag[j] = inv;
            let (top, bottom) = l.split_at_mut(j + 1);
            let rj = &top[j];
            // two rows at a time: independent dependency chains that share the loads of row j
            let mut pairs = bottom.chunks_exact_mut(2);
            let mut i = j + 1;
            for pair in &mut pairs {
                let (ra, rb) = pair.split_at_mut(1);
                let (ra, rb) = (&mut ra[0], &mut rb[0]);
                let (mut va, mut vb) = (a[(i, j)], a[(i + 1, j)]);
                for k in 0..j {
                    va -= ra[k] * rj[k];
                    vb -= rb[k] * rj[k];
                }
                ra[j] = va * inv;
                rb[j] = vb * inv;
                i += 2;
            }
            for ri in pairs.into_remainder() {
                let mut v = a[(i, j)];
                for k in 0..j {
                    v -= ri[k] * rj[k];
                }
                ri[j] = v * inv;
            }
        }
        true
    }

    /// Solves `L L^T x = b` for two right-hand sides at once into `x0`, `x1`: the same
    /// operations as two `solve_into` calls (bit-identical), interleaved so that their
    /// dependency chains overlap.
    pub(crate) fn solve2_into(&self, b0: &Vec20, b1: &Vec20, x0: &mut Vec20, x1: &mut Vec20) {
        let mut y0 = [0.0; NU];
        let mut y1 = [0.0; NU];
        for i in 0..NU {
            let (mut v0, mut v1) = (b0[i], b1[i]);
            let ri = &self.l[i];
            for k in 0..i {
                v0 -= ri[k] * y0[k];
                v1 -= ri[k] * y1[k];
            }
            y0[i] = v0 * self.inv_diag[i];
            y1[i] = v1 * self.inv_diag[i];
        }
        for i in (0..NU).rev() {
            let (xi0, xi1) = (y0[i] * self.inv_diag[i], y1[i] * self.inv_diag[i]);
            x0[i] = xi0;
            x1[i] = xi1;
            let ri = &self.l[i];
            for k in 0..i {
                y0[k] -= ri[k] * xi0;
                y1[k] -= ri[k] * xi1;
            }
        }
    }

    /// Solves `L L^T x = b`.
    #[cfg(test)]
    pub(crate) fn solve(&self, b: &Vec20) -> Vec20 {
        let mut x = Vec20::zeros();
        self.solve_into(b, &mut x);
        x
    }

    /// Solves `L L^T x = b` into `x`.
    pub(crate) fn solve_into(&self, b: &Vec20, x: &mut Vec20) {
        let mut y = [0.0; NU];
        for i in 0..NU {
            let mut v = b[i];
            let ri = &self.l[i];
            for k in 0..i {
                v -= ri[k] * y[k];
            }
            y[i] = v * self.inv_diag[i];
        }
        for i in (0..NU).rev() {
            let xi = y[i] * self.inv_diag[i];
            x[i] = xi;
            let ri = &self.l[i];
            for k in 0..i {
                y[k] -= ri[k] * xi;
            }
        }
    }
}

/// Cholesky of `W + delta I` into `chol`, increasing `delta` until it succeeds (inertia
/// correction: the condensed matrix must be positive definite for a descent direction).
/// On success `w` holds `W + delta I` and `delta` is returned.
fn factor(w: &mut Mat20, chol: &mut Chol20, delta_last: f64) -> Option<f64> {
    if chol.factor(w) {
        return Some(0.0);
    }
    let diag: [f64; NU] = std::array::from_fn(|i| w[(i, i)]);
    let scale = (w.trace().abs() / NU as f64).max(1e-8);
    let mut delta = if delta_last > 0.0 {
        (delta_last / 3.0).max(1e-12 * scale)
    } else {
        1e-6 * scale
    };
    for _ in 0..40 {
        for i in 0..NU {
            w[(i, i)] = diag[i] + delta;
        }
        if chol.factor(w) {
            return Some(delta);
        }
        delta *= if delta_last > 0.0 { 8.0 } else { 100.0 };
        if !delta.is_finite() {
            return None;
        }
    }
    None
}

/// Mehrotra's second-order correction: the products of the affine-scaling step's components
/// (`ds dy`, `de dw`, `dx dz_l`, `-dx dz_u`) and the part of the direction they induce.
#[derive(Debug, Clone, Copy)]
struct Corrector {
    cs: [f64; NC],
    ce: [f64; NC],
    cl: [f64; NU],
    cu: [f64; NU],
    dx: Vec20,
    jdx: [f64; NC],
}

/// Full primal-dual direction for barrier parameter `mu`.
#[derive(Debug, Clone, Copy)]
struct Direction {
    dx: Vec20,
    ds: [f64; NC],
    de: [f64; NC],
    dy: [f64; NC],
    dw: [f64; NC],
    dzl: [f64; NU],
    dzu: [f64; NU],
}

impl Direction {
    fn zeroed() -> Self {
        Direction {
            dx: Vec20::zeros(),
            ds: [0.0; NC],
            de: [0.0; NC],
            dy: [0.0; NC],
            dw: [0.0; NC],
            dzl: [0.0; NU],
            dzu: [0.0; NU],
        }
    }
}

impl Iterate {
    /// Sets the primal part to the line search's trial point `(x, s, e) + alpha d` of `it`.
    fn step_primal(&mut self, it: &Iterate, d: &Direction, alpha: f64) {
        for i in 0..NU {
            self.x[i] = it.x[i] + d.dx[i] * alpha;
        }
        for i in 0..NC {
            self.s[i] = it.s[i] + alpha * d.ds[i];
            self.e[i] = it.e[i] + alpha * d.de[i];
        }
    }
}

/// What the directions of one iteration share: the condensed scalings, the ratios that the
/// Newton elimination uses (computed once, not per direction), and the two solves of the
/// direction affine in `mu` (`dx = dx0 + mu dx1`, `J dx0`, `J dx1`).
struct Newton {
    sigma: [f64; NC],
    /// `s / y`, `e / w`, `e r_w / w`.
    s_y: [f64; NC],
    e_w: [f64; NC],
    erw_w: [f64; NC],
    /// Reciprocals of the iterate's positive variables: every other division of the
    /// iteration (directions, step lengths, merit) becomes a multiplication.
    inv_s: [f64; NC],
    inv_e: [f64; NC],
    inv_y: [f64; NC],
    inv_w: [f64; NC],
    inv_dl: [f64; NU],
    inv_du: [f64; NU],
    inv_zl: [f64; NU],
    inv_zu: [f64; NU],
    /// `z_l / (x - lo)`, `z_u / (hi - x)`.
    zl_dl: [f64; NU],
    zu_du: [f64; NU],
    dl: [f64; NU],
    du: [f64; NU],
    rw: [f64; NC],
    dx0: Vec20,
    dx1: Vec20,
    jdx0: [f64; NC],
    jdx1: [f64; NC],
}

impl Newton {
    fn zeroed() -> Self {
        Newton {
            sigma: [0.0; NC],
            s_y: [0.0; NC],
            e_w: [0.0; NC],
            erw_w: [0.0; NC],
            inv_s: [0.0; NC],
            inv_e: [0.0; NC],
            inv_y: [0.0; NC],
            inv_w: [0.0; NC],
            inv_dl: [0.0; NU],
            inv_du: [0.0; NU],
            inv_zl: [0.0; NU],
            inv_zu: [0.0; NU],
            zl_dl: [0.0; NU],
            zu_du: [0.0; NU],
            dl: [0.0; NU],
            du: [0.0; NU],
            rw: [0.0; NC],
            dx0: Vec20::zeros(),
            dx1: Vec20::zeros(),
            jdx0: [0.0; NC],
            jdx1: [0.0; NC],
        }
    }
}

/// Full primal-dual direction for barrier parameter `mu`, written into `d`.
fn direction(
    d: &mut Direction,
    it: &Iterate,
    ev: &Eval,
    nw: &Newton,
    mu: f64,
    corr: Option<&Corrector>,
) {
    d.dx = nw.dx0 + nw.dx1 * mu;
    if let Some(c) = corr {
        d.dx += c.dx;
    }
    let dx = &d.dx;
    for i in 0..NC {
        let (s, e) = (it.s[i], it.e[i]);
        // complementarity targets: mu, minus Mehrotra's second-order term when correcting
        let (ts, te, jdx) = match corr {
            Some(c) => (
                mu - c.cs[i],
                mu - c.ce[i],
                nw.jdx0[i] + mu * nw.jdx1[i] + c.jdx[i],
            ),
            None => (mu, mu, nw.jdx0[i] + mu * nw.jdx1[i]),
        };
        // with dw = r_w - dy from the dual equation rho - y - w = 0
        let (ts_y, te_w) = (ts * nw.inv_y[i], te * nw.inv_w[i]);
        let r = ts_y - te_w - ev.c[i] + nw.erw_w[i];
        let dy = nw.sigma[i] * (r - jdx);
        d.dy[i] = dy;
        d.dw[i] = nw.rw[i] - dy;
        d.ds[i] = ts_y - s - nw.s_y[i] * dy;
        d.de[i] = te_w - e - nw.erw_w[i] + nw.e_w[i] * dy;
    }
    for i in 0..NU {
        let (tl, tu) = match corr {
            Some(c) => (mu - c.cl[i], mu - c.cu[i]),
            None => (mu, mu),
        };
        d.dzl[i] = tl / nw.dl[i] - it.zl[i] - nw.zl_dl[i] * dx[i];
        d.dzu[i] = tu / nw.du[i] - it.zu[i] + nw.zu_du[i] * dx[i];
    }
}

/// Fraction-to-boundary step lengths (primal: s, e, box distances; dual: y, w, z).
fn step_lengths(nw: &Newton, d: &Direction, tau: f64) -> (f64, f64) {
    let dxs: &[f64] = d.dx.as_slice();
    let mp = fmax(
        fmax(
            max_ratio::<false>(&nw.inv_s, &d.ds),
            max_ratio::<false>(&nw.inv_e, &d.de),
        ),
        fmax(
            max_ratio::<false>(&nw.inv_dl, dxs),
            max_ratio::<true>(&nw.inv_du, dxs),
        ),
    );
    let md = fmax(
        fmax(
            max_ratio::<false>(&nw.inv_y, &d.dy),
            max_ratio::<false>(&nw.inv_w, &d.dw),
        ),
        fmax(
            max_ratio::<false>(&nw.inv_zl, &d.dzl),
            max_ratio::<false>(&nw.inv_zu, &d.dzu),
        ),
    );
    (step_from_ratio(mp, tau), step_from_ratio(md, tau))
}

/// `sum ln(1 + alpha d_i / v_i)` over all barrier terms (slacks s, e and box distances), as
/// 8 logarithms of products of 16 ratios, each product taken in 4 lanes ([`reduce4`]). Each
/// ratio is at least `1 - tau >= ~1e-9` after the fraction-to-boundary rule, so a product
/// stays above 1e-144; one that overflowed (16 ratios above 1e19) would make the merit change non-finite
/// and the line search would halve the step, which is the right answer to such a step.
fn barrier_log_change(nw: &Newton, d: &Direction, alpha: f64) -> f64 {
    let mut r = [1.0; 2 * NC + 2 * NU + 8];
    for i in 0..NC {
        r[2 * i] = 1.0 + alpha * d.ds[i] * nw.inv_s[i];
        r[2 * i + 1] = 1.0 + alpha * d.de[i] * nw.inv_e[i];
    }
    for i in 0..NU {
        r[2 * NC + 2 * i] = 1.0 + alpha * d.dx[i] * nw.inv_dl[i];
        r[2 * NC + 2 * i + 1] = 1.0 - alpha * d.dx[i] * nw.inv_du[i];
    }
    let mut total = 0.0;
    for c in r.chunks_exact(16) {
        total += reduce4(c, 1.0, |a, b| a * b).ln();
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn step_from_ratio_matches_dividing_every_component() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for case in 0..20_000 {
            let n = 1 + case % 41;
            let tau = [0.99, 0.995, 1.0 - 1e-9, 1.0][case % 4];
            let a = [1.0, 0.7, 1e-3][case % 3];
            let v: Vec<f64> = (0..n)
                .map(|_| 10f64.powf(rng.random_range(-12.0..2.0)))
                .collect();
            let dv: Vec<f64> = (0..n)
                .map(|i| match rng.random_range(0..4) {
                    0 => rng.random_range(0.0..1.0),
                    // ratio at the threshold a / tau
                    1 => -v[i] / (a / tau),
                    _ => {
                        -rng.random_range(0.0..3.0) * v[i] * 10f64.powf(rng.random_range(-3.0..3.0))
                    }
                })
                .collect();
            let mut m = f64::INFINITY;
            for (x, d) in v.iter().zip(&dv) {
                if *d < 0.0 {
                    m = m.min(-x / d);
                }
            }
            let want = a.min(tau * m);
            let inv: Vec<f64> = v.iter().map(|x| 1.0 / x).collect();
            let got = a.min(step_from_ratio(max_ratio::<false>(&inv, &dv), tau));
            // the negated form is the same ratio of -dv
            let ndv: Vec<f64> = dv.iter().map(|d| -d).collect();
            assert_eq!(
                max_ratio::<true>(&inv, &ndv).to_bits(),
                max_ratio::<false>(&inv, &dv).to_bits()
            );
            assert!(
                (got - want).abs() <= 4.0 * f64::EPSILON * want,
                "case {case}: {got} vs {want}"
            );
            // the step keeps every component at least (1 - tau) of its value, up to rounding
            for (x, d) in v.iter().zip(&dv) {
                assert!(
                    x + got * d >= (1.0 - tau) * x - 4.0 * f64::EPSILON * x,
                    "case {case}"
                );
            }
        }
    }

    #[test]
    fn barrier_log_change_is_the_sum_of_the_logs() {
        // against one ln per ratio, on directions whose ratios span 1 - tau (~1e-9) to 1e6
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut nw = Newton::zeroed();
        let mut d = Direction::zeroed();
        for case in 0..2000 {
            let pos = |rng: &mut ChaCha8Rng| 10f64.powf(rng.random_range(-12.0..2.0));
            for i in 0..NC {
                nw.inv_s[i] = 1.0 / pos(&mut rng);
                nw.inv_e[i] = 1.0 / pos(&mut rng);
            }
            for i in 0..NU {
                nw.inv_dl[i] = 1.0 / pos(&mut rng);
                nw.inv_du[i] = 1.0 / pos(&mut rng);
            }
            let ratio = |inv: f64, rng: &mut ChaCha8Rng| match rng.random_range(0..3) {
                0 => -(1.0 - 1e-9) / inv,
                1 => rng.random_range(-0.99..0.99) / inv,
                _ => rng.random_range(0.0..1e6) / inv,
            };
            for i in 0..NC {
                d.ds[i] = ratio(nw.inv_s[i], &mut rng);
                d.de[i] = ratio(nw.inv_e[i], &mut rng);
            }
            // dx enters both box distances with opposite signs: keep both ratios above -1
            for i in 0..NU {
                let lim = 0.99 / nw.inv_dl[i].max(nw.inv_du[i]);
                d.dx[i] = rng.random_range(-lim..lim);
            }
            let alpha = [1.0, 0.5, 1e-3][case % 3];
            let mut want = 0.0;
            for i in 0..NC {
                want += (alpha * d.ds[i] * nw.inv_s[i]).ln_1p();
                want += (alpha * d.de[i] * nw.inv_e[i]).ln_1p();
            }
            for i in 0..NU {
                want += (alpha * d.dx[i] * nw.inv_dl[i]).ln_1p();
                want += (-alpha * d.dx[i] * nw.inv_du[i]).ln_1p();
            }
            let got = barrier_log_change(&nw, &d, alpha);
            // each ratio 1 + r carries one rounding of its own, relative to the ratio
            assert!(
                (got - want).abs() <= 1e-12 * (1.0 + want.abs()),
                "case {case}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn four_lane_reductions_match_sequential_ones() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        for n in 0..70 {
            let v: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..10.0)).collect();
            let (mut s, mut m) = (0.0, 0.0f64);
            for x in &v {
                s += x;
                m = m.max(*x);
            }
            assert!((sum4(&v) - s).abs() <= 1e-13 * (1.0 + s), "n {n}");
            assert_eq!(max4(&v), m, "n {n}");
        }
    }

    #[test]
    fn chol20_solves_like_nalgebra_and_rejects_indefinite() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..50 {
            let m = Mat20::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let a = m * m.transpose() + Mat20::identity() * 0.1;
            let b = Vec20::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let c = Chol20::new(&a).unwrap();
            let x = c.solve(&b);
            let b1 = b * 2.0 - Vec20::from_element(0.3);
            let (mut x0, mut x1) = (Vec20::zeros(), Vec20::zeros());
            c.solve2_into(&b, &b1, &mut x0, &mut x1);
            assert_eq!((x0, x1), (x, c.solve(&b1)), "solve2 is two solves");
            let xr = a.cholesky().unwrap().solve(&b);
            assert!((x - xr).amax() < 1e-9 * (1.0 + xr.amax()));
            assert!((a * x - b).amax() < 1e-9);
            let mut ind = a;
            ind[(7, 7)] = -1.0;
            assert!(Chol20::new(&(ind - Mat20::identity() * 50.0)).is_none());
        }
    }
}
