//! Dense primal-dual interior-point method for the condensed MPC (SPEC sec. 2), written for
//! this size: 20 variables in a box, 40 general rows (speed and safety), all on the stack,
//! for one problem or for one problem per SIMD lane ([`Lane`]).
//!
//! It always solves the *elastic* problem
//! `min f(u) + rho sum e  s.t.  c(u) + e - s = 0,  s, e >= 0,  a_min <= u <= a_max`,
//! whose solution is the hard problem's when that is feasible (exact L1 penalty, `rho` above
//! every multiplier) and otherwise the least-violating compromise: infeasibility costs no
//! extra iterations and no detection heuristic.
//!
//! Per iteration: the Newton system is condensed to 20x20,
//! `W = Hess_L + J^T Sigma J + Sigma_box` with `Sigma_i = 1 / (s_i / y_i + e_i / w_i)`
//! (`w` is the multiplier of `e >= 0`, `y + w = rho`; by its parts along the horizon,
//! `Kernel::stages_into`), factored by a Riccati recursion (`riccati`) with inertia
//! correction `W + delta I` (the Lagrangian is nonconvex). The barrier parameter follows Mehrotra's
//! probing rule (`sigma = (mu_aff / mu)^3`); the direction is affine in `mu`, so the affine,
//! centred and second-order-corrected directions come from three back-solves of one
//! factorisation; the corrector is kept only when it does not shorten the step.
//! Globalisation: backtracking on an L1 merit function of the barrier problem;
//! fraction-to-boundary on primal and dual steps (tending to 1 with the KKT error).
//! Warm start: previous primal and dual solution shifted by one step (see `Mpc::step`), small
//! barrier parameter, duals floored; under the two-sided HDV speed row, the shifted plan's
//! human speeds are clipped inside it ([`hdv_speeds_inside`]).
//!
//! Lanes ([`Solver`]): every lane runs its own solve, one iteration at a time in step with
//! the others; a lane whose solve ended is loaded with the next problem while the others go
//! on. A call steps, then checks the new iterates, so that a lane that converged is free
//! before the next call. Where the scalar method branches, a lane takes its branch through masks; a lane that
//! has finished keeps its result and is no longer read; starts and the rare inertia
//! correction run lane by lane on the one-problem code. A lane's result is therefore bit for
//! bit the one-problem result.
//!
//! Speed (it is ~95 % of a closed loop): no allocation and no array copies in the loop
//! (workspaces, swapped iterate and evaluation buffers), reciprocals once per iteration,
//! reductions over the rows in 4 partial sums. Changing the arithmetic here changes
//! closed-loop outcomes at rounding level: bump `sim::CLOSED_LOOP_VERSION`.
#![allow(clippy::needless_range_loop)] // parallel arrays indexed by row read best with indices

use super::kernel::{Eval, Kernel};
use super::problem::{clip, Multipliers, Problem, H, NC};
use super::riccati::{factor_corrected, Riccati, Stages};
use super::settings::MpcSettings;
use super::types::NU;
use crate::simd::{Lane, Mask, F4};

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

impl IpmResult {
    fn failed(lo: f64, iterations: u32) -> Self {
        IpmResult {
            u: [lo; NU],
            mult: Multipliers::default(),
            iterations,
            outcome: IpmOutcome::NumericalError,
        }
    }
}

const KAPPA_SIGMA: f64 = 1e10;
const ARMIJO: f64 = 1e-4;
/// Margin of the filter's acceptance (Wächter & Biegler 2006, eq. 18: `gamma_theta`,
/// `gamma_phi`).
const FILTER_GAMMA: f64 = 1e-5;
/// Largest infeasibility `sum |c + e - s|` the filter accepts.
const FILTER_THETA_MAX: f64 = 0.1;
/// A row whose smallest value over the box exceeds this can never turn active.
const FAR_ROW: f64 = 1e-3;

/// The box the barrier works on: relaxed by a relative 1e-12 (as Ipopt's
/// bound_relax_factor): near a bound `x - a_min` would otherwise fall below the rounding of
/// `x` and the barrier terms would divide by zero; the answer is clipped to the true box.
fn relaxed_box(a_min: f64, a_max: f64) -> (f64, f64) {
    let relax = 1e-12 * a_min.abs().max(a_max.abs()).max(1.0);
    (a_min - relax, a_max + relax)
}

/// Solves one elastic problem from primal start `u0` (projected into the box interior) and,
/// when given, a dual warm start.
pub(crate) fn solve(p: &Problem, set: &MpcSettings, start: &Start) -> IpmResult {
    let mut solver = Solver::<f64>::new(set);
    solver.load(0, p, start);
    while solver.running() {
        solver.iterate();
    }
    let (lo, _) = relaxed_box(p.a_min, p.a_max);
    solver.take(0).unwrap_or(IpmResult::failed(lo, 0))
}

/// The start of one solve: primal point and, when `warm`, the multipliers.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Start {
    pub u0: [f64; NU],
    pub warm: bool,
    pub mult: Multipliers,
}

impl Start {
    /// No acceleration, no multipliers: the start of a solve without a warm start.
    pub(crate) const COLD: Start = Start {
        u0: [0.0; NU],
        warm: false,
        mult: Multipliers {
            rows: [0.0; NC],
            lower: [0.0; NU],
            upper: [0.0; NU],
        },
    };

    /// From the primal start `u0` and, when given, the multipliers of a warm start.
    pub(crate) fn new(u0: &[f64; NU], warm: Option<&Multipliers>) -> Self {
        Start {
            u0: *u0,
            warm: warm.is_some(),
            mult: warm.copied().unwrap_or_default(),
        }
    }
}

/// Most lanes a [`Solver`] has.
const MAX_LANES: usize = 8;

/// Interior-point solves, one per lane, that advance together one iteration at a time. A
/// lane is loaded with a problem, iterates until its solve ends, and is then free for the
/// next problem while the other lanes go on: lanes stay busy however many iterations each
/// solve takes. The problems of the live lanes must share scenario constants and
/// constraint rows (what `Kernel` holds once); the settings are the solver's.
pub(crate) struct Solver<L: Lane> {
    set: MpcSettings,
    k: Kernel<L>,
    lo: f64,
    hi: f64,
    /// The iterate and the next one (the line search's trial point, then the new duals), and
    /// the current point's evaluation and the trial one: buffers whose roles swap (`cur_*`)
    /// instead of copying them.
    its: [Iterate<L>; 2],
    evs: [Eval<L>; 2],
    cur_it: usize,
    cur_ev: usize,
    /// Merit penalty on the slack equations, last inertia correction, consecutive failed
    /// line searches, iterations so far (counts as floats, exact).
    nu: L,
    delta_last: L,
    ls_fail: L,
    iter: L,
    /// The current iterate's KKT error and complementarity sum, from [`Solver::check`].
    err: L,
    comp_sum: L,
    /// Lanes loaded since the last check.
    fresh: L::M,
    ended: Ended<L>,
    ws: Workspace<L>,
    /// The start of the lane being loaded, before it goes into its lane.
    start: (Iterate<f64>, Eval<f64>),
}

impl<L: Lane> std::fmt::Debug for Solver<L> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Solver")
            .field("lanes", &L::N)
            .field("busy", &(0..L::N).map(|l| self.busy(l)).collect::<Vec<_>>())
            .finish_non_exhaustive()
    }
}

/// Per lane: whether a solve is running, and the result of one that ended.
struct Ended<L: Lane> {
    live: L::M,
    out: [Option<IpmResult>; MAX_LANES],
    a_min: f64,
    a_max: f64,
    lo: f64,
}

impl<L: Lane> Ended<L> {
    /// Ends the live lanes of `when` with the point `x` and multipliers, after `iter + extra`
    /// iterations.
    #[inline(always)]
    fn finish(
        &mut self,
        when: L::M,
        x: &[L; NU],
        duals: (&[L; NC], &[L; NU], &[L; NU]),
        (iter, extra): (L, u32),
        outcome: IpmOutcome,
    ) {
        let m = when & self.live;
        if !m.any() {
            return;
        }
        let (y, zl, zu) = duals;
        for l in 0..L::N {
            if m.test(l) {
                self.out[l] = Some(IpmResult {
                    u: std::array::from_fn(|i| clip(x[i].get(l), self.a_min, self.a_max)),
                    mult: Multipliers {
                        rows: std::array::from_fn(|i| y[i].get(l)),
                        lower: std::array::from_fn(|i| zl[i].get(l)),
                        upper: std::array::from_fn(|i| zu[i].get(l)),
                    },
                    iterations: iter.get(l) as u32 + extra,
                    outcome,
                });
            }
        }
        self.live = self.live & !m;
    }

    /// Ends the live lanes of `when` with a numerical error after `iter` iterations.
    #[inline(always)]
    fn fail(&mut self, when: L::M, iter: L) {
        let m = when & self.live;
        if !m.any() {
            return;
        }
        for l in 0..L::N {
            if m.test(l) {
                self.out[l] = Some(IpmResult::failed(self.lo, iter.get(l) as u32));
            }
        }
        self.live = self.live & !m;
    }
}

/// Scratch of one iteration: every entry is rewritten before it is read.
struct Workspace<L> {
    stages: Stages<L>,
    ric: Riccati<L>,
    nw: Newton<L>,
    /// The affine-scaling direction, the corrected one, the plain one and their mix (eight
    /// lanes blend the plain one into the corrected one instead).
    dirs: [Direction<L>; 4],
    corr: Corrector<L>,
    /// Per-row terms of the sums and maxima over the rows (added by `sum4`, `max4`).
    row_err: [L; NC + NU],
    row_sum: [L; NC + NU],
    rp: [L; NC],
    v0: [L; NC],
    v1: [L; NC],
    v2: [L; NC],
    rd: [L; NU],
    jty: [L; NU],
    rhs0: [L; NU],
    rhs1: [L; NU],
    rhs2: [L; NU],
    sbox: [L; NU],
}

/// The plan `x` with its human accelerations clipped (within `[lo, hi]`) so that the
/// predicted human speeds stay inside the two-sided HDV speed row, by a margin of
/// `1e-3 v_max`; `None` when the box does not allow all of them inside.
///
/// Why: a shifted plan that predicts the human outside the row starts that row's elastic
/// pair at `e w ~ rho |c|`, far from the central path, and such solves took more than twice
/// the iterations though they end feasible. A plan the box cannot bring inside (an elastic
/// solve) keeps its start: clipping those too stalled more of them (docs/performance.md).
fn hdv_speeds_inside(k: &Kernel<f64>, x: &[f64; NU], (lo, hi): (f64, f64)) -> Option<[f64; NU]> {
    let m = 1e-3 * k.v_max;
    let (floor, ceiling) = (k.v2_floor + m, k.v_max - m);
    let mut y = *x;
    let mut v2 = k.v2;
    for j in H..NU {
        y[j] = clip(
            clip(y[j], (floor - v2) / k.dt, (ceiling - v2) / k.dt),
            lo,
            hi,
        );
        v2 += y[j] * k.dt;
        if !(v2 > k.v2_floor && v2 < k.v_max) {
            return None;
        }
    }
    Some(y)
}

/// The start of a solve (scaled problem) into `it` and `ev` (every entry is overwritten:
/// no copies of either per solve); false when no finite start exists.
#[inline(always)]
fn initial_point(
    k: &Kernel<f64>,
    set: &MpcSettings,
    (lo, hi): (f64, f64),
    start: &Start,
    (it, ev): (&mut Iterate<f64>, &mut Eval<f64>),
) -> bool {
    let rho = set.elastic_penalty;
    let push = set.bound_push * (hi - lo);
    let warm = start.warm.then_some(&start.mult);
    let mu0 = if warm.is_some() {
        set.mu_warm
    } else {
        set.mu_init
    };
    for (x, v) in it.x.iter_mut().zip(&start.u0) {
        *x = clip(if v.is_finite() { *v } else { 0.0 }, lo + push, hi - push);
    }
    if warm.is_some() && k.v2_two_sided {
        if let Some(x) = hdv_speeds_inside(k, &it.x, (lo + push, hi - push)) {
            it.x = x;
        }
    }
    k.eval_into(&it.x, ev);
    if !ev.finite() {
        // D = 0 somewhere along the start: braking changes the timing of both vehicles
        it.x = [lo + push; NU];
        k.eval_into(&it.x, ev);
        if !ev.finite() {
            return false;
        }
    }
    let s_floor = mu0.sqrt().min(1e-1);
    // one loop per case: a branch per row kept the loop scalar
    match warm {
        Some(m) => {
            let lowest = k.row_lower_bounds(lo, hi);
            // Four rows at a time in the lanes of an `F4`, each row with its own operations
            // (so the scalar loop's bits; as that loop, with its branch, it stayed scalar).
            let (floor, splat) = (set.warm_dual_floor, F4::splat);
            for r in (0..NC).step_by(4) {
                let four = |v: &[f64; NC]| F4(std::array::from_fn(|l| v[r + l]));
                let (c, rows) = (four(&ev.c), four(&m.rows));
                // the central-path slack of the previous multiplier
                let s = c.max((splat(mu0) / rows.max(splat(floor))).min(splat(s_floor)));
                let e = (-c).max(splat(0.0)) + mu0 / rho;
                // A row that no plan in the box brings near its bound starts on the central
                // path of the final barrier parameter: at the floor, its `s y` (slack up to
                // ~1e3) was the largest term of the error at every check of the commonest
                // warm solve, and falling 100x per step it set the solve's length
                // (docs/performance.md).
                let y = F4::select(
                    four(&lowest).gt(splat(FAR_ROW)),
                    (splat(set.tol / 10.0) / s).min(splat(floor)),
                    rows.max(splat(floor)),
                )
                .min(splat(0.5 * rho));
                let w = splat(rho) - y;
                for l in 0..4 {
                    (it.s[r + l], it.e[r + l]) = (s.0[l], e.0[l]);
                    (it.y[r + l], it.w[r + l]) = (y.0[l], w.0[l]);
                }
            }
        }
        None => {
            for i in 0..NC {
                let c = ev.c[i];
                it.s[i] = c.max(s_floor);
                it.e[i] = (-c).max(0.0) + mu0 / rho;
                it.y[i] = (mu0 / it.s[i]).min(0.5 * rho);
                it.w[i] = rho - it.y[i];
            }
        }
    }
    match warm {
        Some(m) => {
            for i in 0..NU {
                it.zl[i] = m.lower[i].max(set.warm_dual_floor);
                it.zu[i] = m.upper[i].max(set.warm_dual_floor);
            }
        }
        None => {
            for i in 0..NU {
                it.zl[i] = mu0 / (it.x[i] - lo);
                it.zu[i] = mu0 / (hi - it.x[i]);
            }
        }
    }
    true
}

/// Lane `l` of `dst` set to the values of `src`.
#[inline(always)]
fn set_lane<L: Lane, const N: usize>(dst: &mut [L; N], l: usize, src: &[f64; N]) {
    for (d, s) in dst.iter_mut().zip(src) {
        d.set(l, *s);
    }
}

impl<L: Lane> Solver<L> {
    pub(crate) fn new(set: &MpcSettings) -> Self {
        let z = L::splat(0.0);
        let it = Iterate::zeroed();
        let ev = Eval::zeroed();
        Solver {
            set: set.clone(),
            k: Kernel::zeroed(),
            lo: 0.0,
            hi: 0.0,
            its: [it, it],
            evs: [ev, ev],
            cur_it: 0,
            cur_ev: 0,
            nu: z,
            delta_last: z,
            ls_fail: z,
            iter: z,
            err: z,
            comp_sum: z,
            fresh: L::M::splat(false),
            ended: Ended {
                live: L::M::splat(false),
                out: [None; MAX_LANES],
                a_min: 0.0,
                a_max: 0.0,
                lo: 0.0,
            },
            ws: Workspace {
                stages: Stages::zeroed(),
                ric: Riccati::zeroed(),
                nw: Newton::zeroed(),
                dirs: [Direction::zeroed(); 4],
                corr: Corrector {
                    cs: [z; NC],
                    ce: [z; NC],
                    cl: [z; NU],
                    cu: [z; NU],
                    dx: [z; NU],
                    jdx: [z; NC],
                },
                row_err: [z; NC + NU],
                row_sum: [z; NC + NU],
                rp: [z; NC],
                v0: [z; NC],
                v1: [z; NC],
                v2: [z; NC],
                rd: [z; NU],
                jty: [z; NU],
                rhs0: [z; NU],
                rhs1: [z; NU],
                rhs2: [z; NU],
                sbox: [z; NU],
            },
            start: (Iterate::zeroed(), Eval::zeroed()),
        }
    }

    /// Whether any lane is solving.
    pub(crate) fn running(&self) -> bool {
        self.ended.live.any()
    }

    /// Whether lane `l` is solving.
    pub(crate) fn busy(&self, l: usize) -> bool {
        self.ended.live.test(l)
    }

    /// The result of lane `l`'s solve once it has ended (then the lane is free).
    pub(crate) fn take(&mut self, l: usize) -> Option<IpmResult> {
        self.ended.out[l].take()
    }

    /// Starts solving `p` from `start` in the free lane `l`. `p` must share the scenario
    /// constants and constraint rows of the other live lanes' problems. A problem without a
    /// usable box, with non-finite inputs or without a finite start ends at once with a
    /// numerical error; with `max_iter = 0`, at the start.
    #[inline(always)]
    pub(crate) fn load(&mut self, l: usize, p: &Problem, start: &Start) {
        debug_assert!(!self.busy(l) && l < L::N);
        let (lo, hi) = relaxed_box(p.a_min, p.a_max);
        (self.lo, self.hi) = (lo, hi);
        (self.ended.a_min, self.ended.a_max, self.ended.lo) = (p.a_min, p.a_max, lo);
        if !(hi - lo).is_finite() || hi - lo <= 0.0 || !p.inputs_finite() {
            self.ended.out[l] = Some(IpmResult::failed(lo, 0));
            return;
        }
        let k = Kernel::of(p);
        let (it, ev) = (&mut self.start.0, &mut self.start.1);
        if !initial_point(&k, &self.set, (lo, hi), start, (it, ev)) {
            self.ended.out[l] = Some(IpmResult::failed(lo, 0));
            return;
        }
        self.k.set_lane(l, &k);
        let dst = &mut self.its[self.cur_it];
        set_lane(&mut dst.x, l, &it.x);
        set_lane(&mut dst.s, l, &it.s);
        set_lane(&mut dst.e, l, &it.e);
        set_lane(&mut dst.y, l, &it.y);
        set_lane(&mut dst.w, l, &it.w);
        set_lane(&mut dst.zl, l, &it.zl);
        set_lane(&mut dst.zu, l, &it.zu);
        let dst = &mut self.evs[self.cur_ev];
        set_lane(&mut dst.traj.v1, l, &ev.traj.v1);
        set_lane(&mut dst.traj.d1, l, &ev.traj.d1);
        set_lane(&mut dst.traj.v2, l, &ev.traj.v2);
        set_lane(&mut dst.traj.d2, l, &ev.traj.d2);
        set_lane(&mut dst.q, l, &ev.q);
        dst.f.set(l, ev.f);
        set_lane(&mut dst.grad, l, &ev.grad);
        set_lane(&mut dst.c, l, &ev.c);
        self.nu.set(l, 1.0);
        self.delta_last.set(l, 0.0);
        self.ls_fail.set(l, 0.0);
        self.iter.set(l, 0.0);
        self.ended.live = self.ended.live.set_lane(l, true);
        self.fresh = self.fresh.set_lane(l, true);
        if self.set.max_iter == 0 {
            self.ended.finish(
                L::M::splat(false).set_lane(l, true),
                &self.its[self.cur_it].x,
                {
                    let it = &self.its[self.cur_it];
                    (&it.y, &it.zl, &it.zu)
                },
                (self.iter, 0),
                IpmOutcome::MaxIterations,
            );
        }
    }
}

/// `v[0] op v[1] op ...` reduced in 4 independent partial results (a running reduction is a
/// serial dependency chain): they start at `identity` (0 for `+` and for `max` over
/// non-negative values, 1 for `*`) and are combined as `(l0 op l1) op (l2 op l3)`, then the
/// remainder in order.
#[inline(always)]
fn reduce4<L: Lane>(v: &[L], identity: L, op: impl Fn(L, L) -> L) -> L {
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

/// Sum in 4 partial sums.
#[inline(always)]
fn sum4<L: Lane>(v: &[L]) -> L {
    reduce4(v, L::splat(0.0), |a, b| a + b)
}

/// The largest of `t` and +0 by [`Lane::fmax`]'s rule from +0, which never takes a NaN, nor
/// a -0 over a +0: so any order gives the same bits, and it is taken as a tree of elementwise
/// maxima, in `t`, whose entries must already be `+0.fmax(v_i)`: the caller's scratch, since
/// a copy of the check's 60 rows was a `memcpy` per check.
#[inline(always)]
fn max_in_place<L: Lane, const N: usize>(t: &mut [L; N]) -> L {
    let zero = L::splat(0.0);
    let mut n = N;
    while n > 1 {
        let (h, m) = (n / 2, n - n / 2);
        for i in 0..h {
            t[i] = t[i].fmax(t[i + m]);
        }
        n = m;
    }
    if N == 0 {
        zero
    } else {
        t[0]
    }
}

/// `max(0, max_i(-dv_i / v_i))` from the reciprocals `inv_v = 1 / v` (with `NEG`, of `+dv_i`:
/// the upper box distance moves by `-dx`). Multiplications only (the reciprocals are computed
/// once per iteration) and branch-free over 4 partial maxima. Without `NEG` it takes the
/// smallest `dv_i / v_i` from -0 by the mirrored rule and negates it: the same bits as the
/// largest `-dv_i / v_i` from +0 (negation is exact and mirrors every comparison, signed
/// zeros and NaN included), without negating every product.
/// ([`RatioMax`] gives the same bits because every slice it gets is a multiple of 4 long,
/// with no remainder after the partial maxima.)
#[inline(always)]
fn max_ratio<const NEG: bool, L: Lane>(inv_v: &[L], dv: &[L]) -> L {
    let better = RatioMax::<NEG, L>::better;
    let mut acc = [L::splat(if NEG { 0.0 } else { -0.0 }); 4];
    let mut vc = inv_v.chunks_exact(4);
    let mut dc = dv.chunks_exact(4);
    for (x, d) in (&mut vc).zip(&mut dc) {
        for k in 0..4 {
            acc[k] = better(acc[k], d[k] * x[k]);
        }
    }
    let mut m = better(better(acc[0], acc[1]), better(acc[2], acc[3]));
    for (x, d) in vc.remainder().iter().zip(dc.remainder()) {
        m = better(m, *d * *x);
    }
    if NEG {
        m
    } else {
        -m
    }
}

/// The running maxima of [`max_ratio`] (4 partial ones, entry `i` into partial `i % 4`), so
/// that a pass that computes the ratios without storing them gets its bits. Callers loop over
/// blocks of 4 with a constant partial index, so that the partials stay in registers.
/// (`max_ratio` keeps its own loop: written with this type, the four-lane path executed 14 %
/// more instructions.)
#[derive(Clone, Copy)]
struct RatioMax<const NEG: bool, L> {
    acc: [L; 4],
}

impl<const NEG: bool, L: Lane> RatioMax<NEG, L> {
    #[inline(always)]
    fn new() -> Self {
        RatioMax {
            acc: [L::splat(if NEG { 0.0 } else { -0.0 }); 4],
        }
    }

    #[inline(always)]
    fn better(acc: L, p: L) -> L {
        if NEG {
            acc.fmax(p)
        } else {
            acc.fmin(p)
        }
    }

    /// The ratio `dv_i / v_i` (as `dv_i * inv_v_i`) of an entry `i` with `i % 4 == k`.
    #[inline(always)]
    fn push(&mut self, k: usize, p: L) {
        self.acc[k] = Self::better(self.acc[k], p);
    }

    #[inline(always)]
    fn finish(self) -> L {
        let a = &self.acc;
        let m = Self::better(Self::better(a[0], a[1]), Self::better(a[2], a[3]));
        if NEG {
            m
        } else {
            -m
        }
    }
}

/// Largest step in (0, 1] keeping every component at least `(1 - tau)` of its value, from the
/// largest ratio `m` of [`max_ratio`]. One division for all the variables of a kind:
/// `tau / max_i m_i = min_i tau / m_i` exactly, as correctly rounded division is monotone.
#[inline(always)]
fn step_from_ratio<L: Lane>(m: L, tau: L) -> L {
    L::splat(1.0).min(tau / m)
}

/// `max_i |v_i|`, as nalgebra's `amax` computes it (`if m >= a { m } else { a }` in order,
/// so a NaN entry is kept unless it is the first).
#[inline(always)]
fn amax<L: Lane>(v: &[L; NU]) -> L {
    let mut m = v[0].abs();
    for x in &v[1..] {
        let a = x.abs();
        m = L::select(m.ge(a), m, a);
    }
    m
}

/// `a . b` in nalgebra's order for a 20-vector (8 partial sums over the first 16 entries,
/// combined pairwise, then the last 4 in order), so that the one-problem bits are those of
/// the code that used nalgebra.
#[inline(always)]
fn dot<L: Lane>(a: &[L; NU], b: &[L; NU]) -> L {
    let z = L::splat(0.0);
    let mut acc = [z; 8];
    for blk in 0..2 {
        for k in 0..8 {
            acc[k] += a[8 * blk + k] * b[8 * blk + k];
        }
    }
    let mut res = z;
    res += acc[0] + acc[4];
    res += acc[1] + acc[5];
    res += acc[2] + acc[6];
    res += acc[3] + acc[7];
    for k in 16..NU {
        res += a[k] * b[k];
    }
    res
}

/// Primal-dual iterate (scaled problem).
#[derive(Debug, Clone, Copy)]
struct Iterate<L> {
    x: [L; NU],
    s: [L; NC],
    e: [L; NC],
    y: [L; NC],
    /// Multiplier of `e >= 0`, `w = rho - y` up to the residual `r_w = rho - y - w`. Kept as
    /// its own variable: when a row is violated, `y -> rho` and `rho - y` would lose all digits.
    w: [L; NC],
    zl: [L; NU],
    zu: [L; NU],
}

impl<L: Lane> Iterate<L> {
    fn zeroed() -> Self {
        let z = L::splat(0.0);
        Iterate {
            x: [z; NU],
            s: [z; NC],
            e: [z; NC],
            y: [z; NC],
            w: [z; NC],
            zl: [z; NU],
            zu: [z; NU],
        }
    }
}

/// `a` in the lanes of `m`, else `b`, for every entry.
#[inline(always)]
fn select_all<L: Lane, const N: usize>(m: L::M, a: &[L; N], b: &[L; N]) -> [L; N] {
    std::array::from_fn(|i| L::select(m, a[i], b[i]))
}

impl<L: Lane> Solver<L> {
    /// One interior-point iteration of every live lane: the check of the lanes loaded since
    /// the last one, the step, and the check of the new iterates. A lane whose solve ends
    /// keeps its result for [`Solver::take`] and is thus free before the next call, instead
    /// of riding along one more step (the check first, as the one-problem method does, cost
    /// every solve a lane's whole iteration).
    #[inline(always)]
    pub(crate) fn iterate(&mut self) {
        if (self.fresh & self.ended.live).any() {
            self.check();
        }
        self.fresh = L::M::splat(false);
        if !self.ended.live.any() {
            return;
        }
        self.step();
        if self.ended.live.any() {
            self.check();
        }
    }

    /// Residuals and convergence of every lane's current iterate (a lane checked already
    /// gets the same bits again): ends the lanes that converged or whose residuals are not
    /// finite, and keeps what the step reads (`rp`, `r_w`, the box distances, the error and
    /// the complementarity).
    #[inline(always)]
    fn check(&mut self) {
        let Solver {
            set,
            k: p,
            lo,
            hi,
            its,
            evs,
            cur_it,
            cur_ev,
            iter,
            err: err_out,
            comp_sum: comp_out,
            ended: res,
            ws,
            ..
        } = self;
        let (set, p, lo, hi) = (&*set, &*p, *lo, *hi);
        let (it, ev) = (&its[*cur_it], &evs[*cur_ev]);
        let Workspace {
            nw,
            row_err,
            row_sum,
            rp,
            rd,
            jty,
            ..
        } = ws;
        let rho = set.elastic_penalty;
        let (it_at, z) = (*iter, L::splat(0.0));
        // ---- residuals and convergence ----
        p.jt_mul_into(&ev.traj, &it.y, jty);
        for i in 0..NU {
            rd[i] = ev.grad[i] - jty[i] - it.zl[i] + it.zu[i];
        }
        // the KKT error and the complementarity are reduced over per-row values in 4 partial
        // results: one running max and one running sum over the rows were serial dependency
        // chains (the running max alone cost ~5 % of a closed loop)
        let rw = &mut nw.rw;
        for i in 0..NC {
            rp[i] = ev.c[i] + it.e[i] - it.s[i];
            rw[i] = L::splat(rho) - it.y[i] - it.w[i];
            let (c1, c2) = (it.s[i] * it.y[i], it.e[i] * it.w[i]);
            row_sum[i] = c1 + c2;
            row_err[i] = z.fmax(rp[i].abs().fmax(rw[i].abs()).fmax(c1.fmax(c2)));
        }
        let (dl, du) = (&mut nw.dl, &mut nw.du);
        for i in 0..NU {
            dl[i] = it.x[i] - lo;
            du[i] = L::splat(hi) - it.x[i];
            let (c1, c2) = (dl[i] * it.zl[i], du[i] * it.zu[i]);
            row_sum[NC + i] = c1 + c2;
            row_err[NC + i] = z.fmax(c1.fmax(c2));
        }
        let err = amax(rd).fmax(max_in_place(row_err));
        let comp_sum = sum4(&row_sum[..]);
        res.fail(!(err.is_finite() & comp_sum.is_finite()), it_at);
        res.finish(
            err.le(L::splat(set.tol)),
            &it.x,
            (&it.y, &it.zl, &it.zu),
            (it_at, 0),
            IpmOutcome::Converged,
        );
        (*err_out, *comp_out) = (err, comp_sum);
    }

    /// The step from the checked iterates: Newton directions, line search, duals.
    #[inline(always)]
    fn step(&mut self) {
        let Solver {
            set,
            k: p,
            lo,
            hi,
            its,
            evs,
            cur_it,
            cur_ev,
            nu,
            delta_last,
            ls_fail,
            iter,
            err,
            comp_sum,
            ended: res,
            ws,
            ..
        } = self;
        let (err, comp_sum) = (*err, *comp_sum);
        let (set, p, lo, hi) = (&*set, &*p, *lo, *hi);
        let Workspace {
            stages,
            ric,
            nw,
            dirs,
            corr,
            row_sum,
            rp,
            v0,
            v1,
            v2,
            jty,
            rhs0,
            rhs1,
            rhs2,
            sbox,
            ..
        } = ws;
        let rho = set.elastic_penalty;
        let n_comp = (2 * NC + 2 * NU) as f64;
        let mu_min = set.tol / 10.0;
        let z = L::splat(0.0);
        let (it0, it1) = its.split_at_mut(1);
        let (mut it, mut nxt) = if *cur_it == 0 {
            (&mut it0[0], &mut it1[0])
        } else {
            (&mut it1[0], &mut it0[0])
        };
        let (ev0, ev1) = evs.split_at_mut(1);
        let (mut ev, mut evt) = if *cur_ev == 0 {
            (&mut ev0[0], &mut ev1[0])
        } else {
            (&mut ev1[0], &mut ev0[0])
        };
        let iter = &mut *iter;
        let it_at = *iter;
        let mu_avg = comp_sum / n_comp;

        // ---- condensed Newton matrix with inertia correction ----
        for i in 0..NC {
            nw.inv_s[i] = L::splat(1.0) / it.s[i];
            nw.inv_e[i] = L::splat(1.0) / it.e[i];
            nw.inv_y[i] = L::splat(1.0) / it.y[i];
            nw.inv_w[i] = L::splat(1.0) / it.w[i];
            nw.s_y[i] = it.s[i] * nw.inv_y[i];
            nw.e_w[i] = it.e[i] * nw.inv_w[i];
            nw.erw_w[i] = it.e[i] * nw.rw[i] * nw.inv_w[i];
            nw.sigma[i] = L::splat(1.0) / (nw.s_y[i] + nw.e_w[i]);
        }
        for i in 0..NU {
            nw.inv_dl[i] = L::splat(1.0) / nw.dl[i];
            nw.inv_du[i] = L::splat(1.0) / nw.du[i];
            nw.inv_zl[i] = L::splat(1.0) / it.zl[i];
            nw.inv_zu[i] = L::splat(1.0) / it.zu[i];
            nw.zl_dl[i] = it.zl[i] * nw.inv_dl[i];
            nw.zu_du[i] = it.zu[i] * nw.inv_du[i];
            sbox[i] = nw.zl_dl[i] + nw.zu_du[i];
        }
        p.stages_into(ev, &it.y, &nw.sigma, sbox, stages);
        let (ok, delta) = factor_corrected(stages, ric, p.dt, *delta_last, res.live);
        res.fail(!ok, it_at);
        if !res.live.any() {
            return;
        }
        *delta_last = L::select(delta.gt(z), delta, *delta_last);

        // ---- directions, affine in mu: dx = dx0 + mu dx1 ----
        let sigma = &nw.sigma;
        for i in 0..NC {
            v0[i] = it.y[i] + sigma[i] * (nw.erw_w[i] - ev.c[i]);
            v1[i] = sigma[i] * (nw.inv_y[i] - nw.inv_w[i]);
        }
        p.jt_mul_into(&ev.traj, v0, jty);
        for i in 0..NU {
            rhs0[i] = -ev.grad[i] + jty[i];
        }
        p.jt_mul_into(&ev.traj, v1, rhs1);
        for i in 0..NU {
            rhs1[i] += nw.inv_dl[i] - nw.inv_du[i];
        }
        ric.solve2_into(rhs0, rhs1, &mut nw.dx0, &mut nw.dx1);
        p.j_mul_into(&ev.traj, &nw.dx0, &mut nw.jdx0);
        p.j_mul_into(&ev.traj, &nw.dx1, &mut nw.jdx1);
        let nw = &*nw;
        let sigma = &nw.sigma;
        let (dl, du) = (&nw.dl, &nw.du);

        // probing: affine-scaling step (mu = 0) and the complementarity it would reach
        let [aff, dc, dplain, dmix] = dirs;
        direction(aff, it, ev, nw, z, None);
        let (ap, ad) = step_lengths(nw, aff, L::splat(1.0));
        for i in 0..NC {
            row_sum[i] = (it.s[i] + ap * aff.ds[i]) * (it.y[i] + ad * aff.dy[i])
                + (it.e[i] + ap * aff.de[i]) * (it.w[i] + ad * aff.dw[i]);
        }
        for i in 0..NU {
            row_sum[NC + i] = (dl[i] + ap * aff.dx[i]) * (it.zl[i] + ad * aff.dzl[i])
                + (du[i] - ap * aff.dx[i]) * (it.zu[i] + ad * aff.dzu[i]);
        }
        let comp_aff = sum4(&row_sum[..]);
        let mu_aff = (comp_aff / n_comp).max(z);
        let ratio = mu_aff / mu_avg;
        // `powi(3)` as the compiler expands it: x (x x)
        let sigma_c = (ratio * (ratio * ratio)).min(L::splat(10.0));
        let mu = (sigma_c * mu_avg).max(L::splat(mu_min)).min(L::splat(1e3));

        // Mehrotra corrector: targets mu - (affine products); its part of dx is one more solve
        for i in 0..NC {
            corr.cs[i] = aff.ds[i] * aff.dy[i];
            corr.ce[i] = aff.de[i] * aff.dw[i];
            v2[i] = sigma[i] * (-corr.cs[i] * nw.inv_y[i] + corr.ce[i] * nw.inv_w[i]);
        }
        p.jt_mul_into(&ev.traj, v2, rhs2);
        for i in 0..NU {
            corr.cl[i] = aff.dx[i] * aff.dzl[i];
            corr.cu[i] = -aff.dx[i] * aff.dzu[i];
            rhs2[i] += -corr.cl[i] * nw.inv_dl[i] + corr.cu[i] * nw.inv_du[i];
        }
        ric.solve_into(rhs2, &mut corr.dx);
        p.j_mul_into(&ev.traj, &corr.dx, &mut corr.jdx);
        // fraction to the boundary: tends to 1 only as the iterate converges (with the
        // barrier parameter alone, a tiny probed mu far from the solution drives box distances
        // below rounding)
        let tau = (L::splat(1.0) - mu.max(err)).max(L::splat(0.99));
        // keep the corrected direction only when it does not shorten the step (safeguard for
        // the nonconvex case); the plain step is never longer than 1, so a corrected step of
        // at least 0.9 passes that test without computing the plain direction
        let (d, ap_max, ad_max) = if set.mehrotra_corrector {
            direction(dc, it, ev, nw, mu, Some(&*corr));
            let (apc, adc) = step_lengths(nw, dc, tau);
            let mut keep = apc.min(adc).ge(L::splat(0.9));
            if (keep | !res.live).all() {
                (&*dc, apc, adc)
            } else {
                // The plain direction's step lengths. Eight lanes compute them without storing
                // the direction, and its values only where some lane takes it (in most
                // iterations none does); with four lanes that ran slower than storing it.
                let (ap_plain, ad_plain) = if L::N >= 8 {
                    plain_step_lengths(it, ev, nw, mu, tau)
                } else {
                    direction(dplain, it, ev, nw, mu, None);
                    step_lengths(nw, dplain, tau)
                };
                keep = keep | apc.min(adc).ge(ap_plain.min(ad_plain) * 0.9);
                if (keep | !res.live).all() {
                    (&*dc, apc, adc)
                } else if !(keep & res.live).any() {
                    if L::N >= 8 {
                        direction(dplain, it, ev, nw, mu, None);
                    }
                    (&*dplain, ap_plain, ad_plain)
                } else {
                    let d = if L::N >= 8 {
                        blend_plain(dc, keep, it, ev, nw, mu);
                        &*dc
                    } else {
                        dmix.select_from(keep, dc, dplain);
                        &*dmix
                    };
                    let ap = L::select(keep, apc, ap_plain);
                    (d, ap, L::select(keep, adc, ad_plain))
                }
            }
        } else {
            direction(dc, it, ev, nw, mu, None);
            let (ap, ad) = step_lengths(nw, dc, tau);
            (&*dc, ap, ad)
        };

        // ---- merit line search on (x, s, e) ----
        for i in 0..NC {
            row_sum[i] = rp[i].abs();
        }
        let rp1 = sum4(&row_sum[..NC]);
        for i in 0..NC {
            row_sum[i] = d.de[i] * rho - mu * (d.ds[i] * nw.inv_s[i] + d.de[i] * nw.inv_e[i]);
        }
        for i in 0..NU {
            row_sum[NC + i] = -mu * (d.dx[i] * nw.inv_dl[i] - d.dx[i] * nw.inv_du[i]);
        }
        let dphi_b = dot(&ev.grad, &d.dx) + sum4(&row_sum[..]);
        // raise the penalty only while the slack equations are violated by more than rounding
        // noise: with rp1 ~ 1e-9 the rule asked for nu ~ 1e6-1e7, after which the curvature
        // of the safety rows times nu allowed only steps ~1e-5 and the solve stalled until
        // max_iter (then went to the Clarabel fallback)
        let raise = rp1.gt(L::splat(1e-6)) & res.live;
        if raise.any() {
            let curv = stages.quadratic_form(&d.dx, p.dt).max(z) * 0.5;
            let need = (dphi_b + curv) / (rp1 * 0.9);
            *nu = L::select(raise & nu.lt(need), need + 1.0, *nu);
        }
        let dphi = dphi_b - *nu * rp1;
        // merit change phi(alpha) - phi(0), with the barrier logs as logs of products of
        // ratios. A lane that accepted its step keeps its alpha: its later trials recompute
        // the same point, bit for bit.
        let mut accepted = L::M::splat(false);
        let mut searching = res.live;
        let mut alpha = ap_max;
        let mut de_sum = z;
        for v in d.de.iter() {
            de_sum += *v;
        }
        let dphi_neg = dphi.min(z);
        let dphi_nonneg = dphi.ge(z);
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
                alpha * rho * de_sum + *nu * (rpt1 - rp1) - mu * barrier_log_change(nw, d, alpha);
            // Armijo on the penalised merit, or the filter of the current iterate alone: less
            // infeasibility, or a lower barrier objective by a margin of it (Wächter &
            // Biegler 2006, eq. 18). Why the second: near a far row's central start, the
            // safety rows' curvature raised the penalised infeasibility of full steps
            // twentyfold while the objective fell, and the merit cut them to 1/16 for tens
            // of iterations (the Maratos effect, docs/performance.md).
            let phi_t = dphi_t - *nu * (rpt1 - rp1);
            let filter = rpt1.le(L::splat(FILTER_THETA_MAX))
                & (rpt1.le(rp1 * (1.0 - FILTER_GAMMA)) | phi_t.le(-(rp1 * FILTER_GAMMA)));
            let ok = dphi_t.is_finite()
                & (dphi_t.le(alpha * ARMIJO * dphi_neg) | (dphi_nonneg & dphi_t.le(z)) | filter);
            accepted = accepted | (searching & ok);
            searching = searching & !ok;
            if !searching.any() {
                break;
            }
            alpha = L::select(searching, alpha * 0.5, alpha);
        }
        // no sufficient decrease: take a short step anyway to escape, give up if it repeats
        let missed = res.live & !accepted;
        *ls_fail = L::select(accepted, z, *ls_fail + 1.0);
        res.finish(
            missed & ls_fail.gt(L::splat(3.0)),
            &it.x,
            (&it.y, &it.zl, &it.zu),
            (it_at, 1),
            IpmOutcome::NumericalError,
        );
        let retry = missed & res.live;
        if retry.any() {
            alpha = L::select(retry, ap_max.min(L::splat(1e-2)), alpha);
            nxt.step_primal(it, d, alpha);
            p.eval_value_into(&nxt.x, evt);
            res.finish(
                retry & !evt.f.is_finite(),
                &it.x,
                (&it.y, &it.zl, &it.zu),
                (it_at, 1),
                IpmOutcome::NumericalError,
            );
        }
        if !res.live.any() {
            return;
        }
        std::mem::swap(&mut ev, &mut evt);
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
        // a non-finite gradient: the accepted primal point with the duals it was reached with
        res.finish(
            !ev.finite(),
            &it.x,
            (&nxt.y, &nxt.zl, &nxt.zu),
            (it_at, 1),
            IpmOutcome::NumericalError,
        );
        if !res.live.any() {
            return;
        }
        // keep the duals within a factor KAPPA_SIGMA of the primal-dual central values
        // (products first: the divisions are only needed when a bound is active, which is rare)
        let (klo, khi) = (mu / KAPPA_SIGMA, mu * KAPPA_SIGMA);
        let outside = |v: L| !(v.ge(klo) & v.le(khi));
        for i in 0..NC {
            let (s, e, y, w) = (it.s[i], it.e[i], it.y[i], it.w[i]);
            let m = outside(y * s);
            if m.any() {
                it.y[i] = L::select(m, y.clip(klo / s, khi / s), y);
            }
            let m = outside(w * e);
            if m.any() {
                it.w[i] = L::select(m, w.clip(klo / e, khi / e), w);
            }
        }
        for i in 0..NU {
            let (a, b) = (it.x[i] - lo, L::splat(hi) - it.x[i]);
            let m = outside(it.zl[i] * a);
            if m.any() {
                it.zl[i] = L::select(m, it.zl[i].clip(klo / a, khi / a), it.zl[i]);
            }
            let m = outside(it.zu[i] * b);
            if m.any() {
                it.zu[i] = L::select(m, it.zu[i].clip(klo / b, khi / b), it.zu[i]);
            }
        }
        *cur_it ^= 1;
        *cur_ev ^= 1;
        *iter = L::select(res.live, *iter + 1.0, *iter);
        res.finish(
            res.live & iter.ge(L::splat(set.max_iter as f64)),
            &it.x,
            (&it.y, &it.zl, &it.zu),
            (*iter, 0),
            IpmOutcome::MaxIterations,
        );
    }
}

/// Mehrotra's second-order correction: the products of the affine-scaling step's components
/// (`ds dy`, `de dw`, `dx dz_l`, `-dx dz_u`) and the part of the direction they induce.
#[derive(Debug, Clone, Copy)]
struct Corrector<L> {
    cs: [L; NC],
    ce: [L; NC],
    cl: [L; NU],
    cu: [L; NU],
    dx: [L; NU],
    jdx: [L; NC],
}

/// Full primal-dual direction for barrier parameter `mu`.
#[derive(Debug, Clone, Copy)]
struct Direction<L> {
    dx: [L; NU],
    ds: [L; NC],
    de: [L; NC],
    dy: [L; NC],
    dw: [L; NC],
    dzl: [L; NU],
    dzu: [L; NU],
}

impl<L: Lane> Direction<L> {
    fn zeroed() -> Self {
        let z = L::splat(0.0);
        Direction {
            dx: [z; NU],
            ds: [z; NC],
            de: [z; NC],
            dy: [z; NC],
            dw: [z; NC],
            dzl: [z; NU],
            dzu: [z; NU],
        }
    }

    /// `a` in the lanes of `m`, else `b`.
    #[inline(always)]
    fn select_from(&mut self, m: L::M, a: &Self, b: &Self) {
        self.dx = select_all(m, &a.dx, &b.dx);
        self.ds = select_all(m, &a.ds, &b.ds);
        self.de = select_all(m, &a.de, &b.de);
        self.dy = select_all(m, &a.dy, &b.dy);
        self.dw = select_all(m, &a.dw, &b.dw);
        self.dzl = select_all(m, &a.dzl, &b.dzl);
        self.dzu = select_all(m, &a.dzu, &b.dzu);
    }
}

impl<L: Lane> Iterate<L> {
    /// Sets the primal part to the line search's trial point `(x, s, e) + alpha d` of `it`.
    #[inline(always)]
    fn step_primal(&mut self, it: &Iterate<L>, d: &Direction<L>, alpha: L) {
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
struct Newton<L> {
    sigma: [L; NC],
    /// `s / y`, `e / w`, `e r_w / w`.
    s_y: [L; NC],
    e_w: [L; NC],
    erw_w: [L; NC],
    /// Reciprocals of the iterate's positive variables: every other division of the
    /// iteration (directions, step lengths, merit) becomes a multiplication.
    inv_s: [L; NC],
    inv_e: [L; NC],
    inv_y: [L; NC],
    inv_w: [L; NC],
    inv_dl: [L; NU],
    inv_du: [L; NU],
    inv_zl: [L; NU],
    inv_zu: [L; NU],
    /// `z_l / (x - lo)`, `z_u / (hi - x)`.
    zl_dl: [L; NU],
    zu_du: [L; NU],
    dl: [L; NU],
    du: [L; NU],
    rw: [L; NC],
    dx0: [L; NU],
    dx1: [L; NU],
    jdx0: [L; NC],
    jdx1: [L; NC],
}

impl<L: Lane> Newton<L> {
    fn zeroed() -> Self {
        let (c, u) = ([L::splat(0.0); NC], [L::splat(0.0); NU]);
        Newton {
            sigma: c,
            s_y: c,
            e_w: c,
            erw_w: c,
            inv_s: c,
            inv_e: c,
            inv_y: c,
            inv_w: c,
            inv_dl: u,
            inv_du: u,
            inv_zl: u,
            inv_zu: u,
            zl_dl: u,
            zu_du: u,
            dl: u,
            du: u,
            rw: c,
            dx0: u,
            dx1: u,
            jdx0: c,
            jdx1: c,
        }
    }
}

/// Full primal-dual direction for barrier parameter `mu`, written into `d`.
#[inline(always)]
fn direction<L: Lane>(
    d: &mut Direction<L>,
    it: &Iterate<L>,
    ev: &Eval<L>,
    nw: &Newton<L>,
    mu: L,
    corr: Option<&Corrector<L>>,
) {
    for i in 0..NC {
        [d.dy[i], d.dw[i], d.ds[i], d.de[i]] = row_step(i, it, ev, nw, mu, corr);
    }
    for i in 0..NU {
        [d.dx[i], d.dzl[i], d.dzu[i]] = input_step(i, it, nw, mu, corr);
    }
}

/// Row `i` of the direction for `mu`: `[dy, dw, ds, de]`.
#[inline(always)]
fn row_step<L: Lane>(
    i: usize,
    it: &Iterate<L>,
    ev: &Eval<L>,
    nw: &Newton<L>,
    mu: L,
    corr: Option<&Corrector<L>>,
) -> [L; 4] {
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
    [
        dy,
        nw.rw[i] - dy,
        ts_y - s - nw.s_y[i] * dy,
        te_w - e - nw.erw_w[i] + nw.e_w[i] * dy,
    ]
}

/// Input `i` of the direction for `mu`: `[dx, dzl, dzu]`.
#[inline(always)]
fn input_step<L: Lane>(
    i: usize,
    it: &Iterate<L>,
    nw: &Newton<L>,
    mu: L,
    corr: Option<&Corrector<L>>,
) -> [L; 3] {
    let mut dx = nw.dx0[i] + nw.dx1[i] * mu;
    let (tl, tu) = match corr {
        Some(c) => {
            dx += c.dx[i];
            (mu - c.cl[i], mu - c.cu[i])
        }
        None => (mu, mu),
    };
    [
        dx,
        tl / nw.dl[i] - it.zl[i] - nw.zl_dl[i] * dx,
        tu / nw.du[i] - it.zu[i] + nw.zu_du[i] * dx,
    ]
}

/// [`step_lengths`] of the plain direction for `mu` ([`direction`] without a corrector),
/// computed without storing the direction: most iterations only compare its step with the
/// corrected one's and then keep the corrected direction.
#[inline(always)]
fn plain_step_lengths<L: Lane>(
    it: &Iterate<L>,
    ev: &Eval<L>,
    nw: &Newton<L>,
    mu: L,
    tau: L,
) -> (L, L) {
    let (mut rs, mut re) = (RatioMax::<false, L>::new(), RatioMax::<false, L>::new());
    let (mut ry, mut rw) = (RatioMax::<false, L>::new(), RatioMax::<false, L>::new());
    for b in (0..NC).step_by(4) {
        for k in 0..4 {
            let i = b + k;
            let [dy, dw, ds, de] = row_step(i, it, ev, nw, mu, None);
            rs.push(k, ds * nw.inv_s[i]);
            re.push(k, de * nw.inv_e[i]);
            ry.push(k, dy * nw.inv_y[i]);
            rw.push(k, dw * nw.inv_w[i]);
        }
    }
    let (mut rl, mut ru) = (RatioMax::<false, L>::new(), RatioMax::<true, L>::new());
    let (mut rzl, mut rzu) = (RatioMax::<false, L>::new(), RatioMax::<false, L>::new());
    for b in (0..NU).step_by(4) {
        for k in 0..4 {
            let i = b + k;
            let [dx, dzl, dzu] = input_step(i, it, nw, mu, None);
            rl.push(k, dx * nw.inv_dl[i]);
            ru.push(k, dx * nw.inv_du[i]);
            rzl.push(k, dzl * nw.inv_zl[i]);
            rzu.push(k, dzu * nw.inv_zu[i]);
        }
    }
    let mp = rs
        .finish()
        .fmax(re.finish())
        .fmax(rl.finish().fmax(ru.finish()));
    let md = ry
        .finish()
        .fmax(rw.finish())
        .fmax(rzl.finish().fmax(rzu.finish()));
    (step_from_ratio(mp, tau), step_from_ratio(md, tau))
}

/// The plain direction for `mu` written over `d` in the lanes outside `keep`.
#[inline(always)]
fn blend_plain<L: Lane>(
    d: &mut Direction<L>,
    keep: L::M,
    it: &Iterate<L>,
    ev: &Eval<L>,
    nw: &Newton<L>,
    mu: L,
) {
    for i in 0..NC {
        let p = row_step(i, it, ev, nw, mu, None);
        d.dy[i] = L::select(keep, d.dy[i], p[0]);
        d.dw[i] = L::select(keep, d.dw[i], p[1]);
        d.ds[i] = L::select(keep, d.ds[i], p[2]);
        d.de[i] = L::select(keep, d.de[i], p[3]);
    }
    for i in 0..NU {
        let p = input_step(i, it, nw, mu, None);
        d.dx[i] = L::select(keep, d.dx[i], p[0]);
        d.dzl[i] = L::select(keep, d.dzl[i], p[1]);
        d.dzu[i] = L::select(keep, d.dzu[i], p[2]);
    }
}

/// Fraction-to-boundary step lengths (primal: s, e, box distances; dual: y, w, z).
#[inline(always)]
fn step_lengths<L: Lane>(nw: &Newton<L>, d: &Direction<L>, tau: L) -> (L, L) {
    let dxs: &[L] = &d.dx;
    let mp = max_ratio::<false, L>(&nw.inv_s, &d.ds)
        .fmax(max_ratio::<false, L>(&nw.inv_e, &d.de))
        .fmax(max_ratio::<false, L>(&nw.inv_dl, dxs).fmax(max_ratio::<true, L>(&nw.inv_du, dxs)));
    let md = max_ratio::<false, L>(&nw.inv_y, &d.dy)
        .fmax(max_ratio::<false, L>(&nw.inv_w, &d.dw))
        .fmax(
            max_ratio::<false, L>(&nw.inv_zl, &d.dzl)
                .fmax(max_ratio::<false, L>(&nw.inv_zu, &d.dzu)),
        );
    (step_from_ratio(mp, tau), step_from_ratio(md, tau))
}

/// `sum ln(1 + alpha d_i / v_i)` over all barrier terms (slacks s, e and box distances), as
/// 8 logarithms of products of 16 ratios, each product taken in 4 partial products (the
/// order of [`reduce4`]). Each ratio is at least `1 - tau >= ~1e-9` after the fraction-to-boundary
/// rule, so a product stays above 1e-144; one that overflowed (16 ratios above 1e19) would
/// make the merit change non-finite and the line search would halve the step, which is the
/// right answer to such a step.
const _: () = assert!(NC.is_multiple_of(8) && NU.is_multiple_of(4));

#[inline(always)]
fn barrier_log_change<L: Lane>(nw: &Newton<L>, d: &Direction<L>, alpha: L) -> L {
    let one = L::splat(1.0);
    let s = |i: usize| one + alpha * d.ds[i] * nw.inv_s[i];
    let e = |i: usize| one + alpha * d.de[i] * nw.inv_e[i];
    let l = |i: usize| one + alpha * d.dx[i] * nw.inv_dl[i];
    let u = |i: usize| one - alpha * d.dx[i] * nw.inv_du[i];
    // the ratios in the order (s_0, e_0, s_1, e_1, ...), then (l_0, u_0, l_1, u_1, ...),
    // padded with ones to 8 x 16: product k of a group of 16 takes its entries k, k + 4, ...
    // Computed where they are multiplied (an array of the 128 ratios was built with shuffles).
    let group = |acc: [L; 4]| (acc[0] * acc[1]) * (acc[2] * acc[3]);
    let mut total = L::splat(0.0);
    for c in 0..NC / 8 {
        let mut acc = [one; 4];
        for m in 0..4 {
            let i = 8 * c + 2 * m;
            acc[0] *= s(i);
            acc[1] *= e(i);
            acc[2] *= s(i + 1);
            acc[3] *= e(i + 1);
        }
        total += group(acc).ln();
    }
    for c in 0..NU.div_ceil(8) {
        let mut acc = [one; 4];
        for m in 0..4 {
            let i = 8 * c + 2 * m;
            if i >= NU {
                break; // the padding: a product with 1 is exact
            }
            acc[0] *= l(i);
            acc[1] *= u(i);
            acc[2] *= l(i + 1);
            acc[3] *= u(i + 1);
        }
        total += group(acc).ln();
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::float;
    use crate::mpc::problem::Vec20;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn clipped_plans_keep_the_two_sided_hdv_row_or_are_refused() {
        use crate::mpc::{problem::RowKind, Constraints};
        let both = Constraints {
            hdv_speed_ceiling: true,
            ..Constraints::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(18);
        let (mut clipped, mut refused, mut unchanged) = (0, 0, 0);
        for _ in 0..2000 {
            let (p, mut u) = crate::mpc::problem::tests::random_instance(&mut rng);
            let mut p = p.with_constraints(&both);
            // half: humans up to beyond the limit, so that some plans cannot be brought
            // inside; half: gentle plans, most of them inside already
            let wild = rng.random_bool(0.5);
            if wild {
                p.state.v2 = rng.random_range(-2.0..p.v_max + 4.0);
            }
            for v in u[H..].iter_mut() {
                *v *= if wild { 3.0 } else { 0.1 };
            }
            let (lo, hi) = relaxed_box(p.a_min, p.a_max);
            let k = Kernel::of(&p);
            let hdv_rows = |u: &[f64; NU]| {
                let c = p.constraints(u);
                (0..NC)
                    .filter(|&i| RowKind::of_row(i).0 == RowKind::HdvSpeedMin)
                    .map(|i| c[i])
                    .fold(f64::INFINITY, f64::min)
            };
            match hdv_speeds_inside(&k, &u, (lo, hi)) {
                Some(y) => {
                    // the problem's own rows (not the clip's recursion) are met
                    assert!(hdv_rows(&y) > 0.0, "{:?} -> {:?}", u, y);
                    assert!(y.iter().all(|&a| (lo..=hi).contains(&a)));
                    assert_eq!(y[..H], u[..H], "the CAV's plan is kept");
                    if y == u {
                        unchanged += 1;
                    } else {
                        clipped += 1;
                    }
                }
                None => {
                    // refused only when no acceleration in the box brings the first
                    // predicted speed inside (from there on, the clip always can)
                    let (mut brake, mut full) = (u, u);
                    brake[H..].fill(lo);
                    full[H..].fill(hi);
                    assert!(
                        p.trajectory(&brake).v2[0] >= p.v_max
                            || p.trajectory(&full).v2[0] <= p.v2_floor,
                        "refused a plan the box can bring inside: v2 = {}",
                        p.state.v2
                    );
                    refused += 1;
                }
            }
        }
        assert!(
            clipped > 100 && refused > 100 && unchanged > 10,
            "{clipped} {refused} {unchanged}"
        );
    }

    #[test]
    fn step_from_ratio_matches_dividing_every_component() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for case in 0..20_000 {
            let n = 1 + case % 41;
            let tau = [0.99, 0.995, 1.0 - 1e-9, 1.0][case % 4];
            let a = [1.0, 0.7, 1e-3][case % 3];
            let v: Vec<f64> = (0..n)
                .map(|_| float::pow(10f64, rng.random_range(-12.0..2.0)))
                .collect();
            let dv: Vec<f64> = (0..n)
                .map(|i| match rng.random_range(0..4) {
                    0 => rng.random_range(0.0..1.0),
                    // ratio at the threshold a / tau
                    1 => -v[i] / (a / tau),
                    _ => {
                        -rng.random_range(0.0..3.0)
                            * v[i]
                            * float::pow(10f64, rng.random_range(-3.0..3.0))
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
            let got = a.min(step_from_ratio(max_ratio::<false, f64>(&inv, &dv), tau));
            // the negated form is the same ratio of -dv
            let ndv: Vec<f64> = dv.iter().map(|d| -d).collect();
            assert_eq!(
                max_ratio::<true, f64>(&inv, &ndv).to_bits(),
                max_ratio::<false, f64>(&inv, &dv).to_bits()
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
        let mut nw = Newton::<f64>::zeroed();
        let mut d = Direction::<f64>::zeroed();
        for case in 0..2000 {
            let pos = |rng: &mut ChaCha8Rng| float::pow(10f64, rng.random_range(-12.0..2.0));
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
                want += float::log1p(alpha * d.ds[i] * nw.inv_s[i]);
                want += float::log1p(alpha * d.de[i] * nw.inv_e[i]);
            }
            for i in 0..NU {
                want += float::log1p(alpha * d.dx[i] * nw.inv_dl[i]);
                want += float::log1p(-alpha * d.dx[i] * nw.inv_du[i]);
            }
            let got = barrier_log_change(&nw, &d, 1.0 * alpha);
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
            let mut s = 0.0;
            for x in &v {
                s += x;
            }
            assert!((sum4(&v) - s).abs() <= 1e-13 * (1.0 + s), "n {n}");
        }
    }

    /// The tree of maxima against the four partial maxima that it replaced, on values
    /// with NaN, signed zeros and ties, every bit.
    #[test]
    fn the_tree_of_maxima_is_the_four_partial_maxima() {
        fn check<const N: usize>(rng: &mut ChaCha8Rng) {
            let special = [0.0, -0.0, f64::NAN, 1.0, 1.0, 3.5, 1e-300, f64::INFINITY];
            for _ in 0..2000 {
                let v: [f64; N] = std::array::from_fn(|_| {
                    if rng.random_bool(0.3) {
                        special[rng.random_range(0..special.len())]
                    } else {
                        rng.random_range(0.0..10.0)
                    }
                });
                let four = reduce4(&v, 0.0, <f64 as Lane>::fmax);
                let mut t = v.map(|x| 0f64.fmax(x));
                assert_eq!(max_in_place(&mut t).to_bits(), four.to_bits(), "{v:?}");
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        check::<0>(&mut rng);
        check::<1>(&mut rng);
        check::<5>(&mut rng);
        check::<7>(&mut rng);
        check::<60>(&mut rng);
    }

    #[test]
    fn nalgebra_reductions_are_reproduced_bit_for_bit() {
        // the one-problem code used nalgebra's dot and amax: their replacements must give
        // the same bits, NaN and signed zeros included
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        for case in 0..20_000 {
            let val = |rng: &mut ChaCha8Rng| match rng.random_range(0..40) {
                0 => f64::NAN,
                1 => -0.0,
                2 => 0.0,
                _ => rng.random_range(-1.0..1.0) * float::pow(10f64, rng.random_range(-8.0..8.0)),
            };
            let a: [f64; NU] = std::array::from_fn(|_| val(&mut rng));
            let b: [f64; NU] = std::array::from_fn(|_| val(&mut rng));
            let (va, vb) = (Vec20::from_column_slice(&a), Vec20::from_column_slice(&b));
            assert_eq!(
                dot(&a, &b).to_bits(),
                va.dot(&vb).to_bits(),
                "dot, case {case}"
            );
            assert_eq!(amax(&a).to_bits(), va.amax().to_bits(), "amax, case {case}");
        }
    }

    /// Random problems of every constraint variant, with cold and warm starts.
    fn random_starts(rng: &mut ChaCha8Rng, n: usize) -> Vec<(Problem, Start)> {
        use crate::mpc::problem::tests::random_instance;
        let variants = [
            crate::mpc::Constraints::default(),
            crate::mpc::Constraints {
                hdv_speed_ceiling: true,
                safety_margin: Some(1e-3),
                ..Default::default()
            },
        ];
        (0..n)
            .map(|i| {
                let (p, u) = random_instance(rng);
                let p = p.with_constraints(&variants[(i / 4) % 2]);
                let warm = rng.random_range(0..2) == 0;
                let mult = Multipliers {
                    rows: std::array::from_fn(|_| float::pow(10f64, rng.random_range(-6.0..1.0))),
                    lower: std::array::from_fn(|_| float::pow(10f64, rng.random_range(-6.0..0.0))),
                    upper: std::array::from_fn(|_| float::pow(10f64, rng.random_range(-6.0..0.0))),
                };
                (p, Start { u0: u, warm, mult })
            })
            .collect()
    }

    fn same_result(a: &IpmResult, b: &IpmResult) -> bool {
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        a.outcome == b.outcome
            && a.iterations == b.iterations
            && bits(&a.u) == bits(&b.u)
            && bits(&a.mult.rows) == bits(&b.mult.rows)
            && bits(&a.mult.lower) == bits(&b.mult.lower)
            && bits(&a.mult.upper) == bits(&b.mult.upper)
    }

    /// Solves `problems` on a solver of `L`'s lanes, each of which takes the next problem as
    /// soon as its solve ends, one iteration at a time through `step`.
    fn solve_staggered<L: Lane>(
        problems: &[(Problem, Start)],
        set: &MpcSettings,
        step: impl Fn(&mut Solver<L>),
    ) -> Vec<IpmResult> {
        let mut solver = Solver::new(set);
        let mut out: Vec<Option<IpmResult>> = vec![None; problems.len()];
        let mut lane_job = vec![None; L::N];
        let mut next = 0;
        loop {
            for l in 0..L::N {
                if solver.busy(l) {
                    continue;
                }
                if let Some(j) = lane_job[l].take() {
                    out[j] = solver.take(l);
                }
                if next < problems.len() {
                    let (p, st) = &problems[next];
                    solver.load(l, p, st);
                    lane_job[l] = Some(next);
                    next += 1;
                }
            }
            if !solver.running() && lane_job.iter().all(Option::is_none) {
                break;
            }
            if solver.running() {
                step(&mut solver);
            }
        }
        out.into_iter()
            .map(|r| r.expect("every problem solved"))
            .collect()
    }

    struct Step<'a, L: Lane>(&'a mut Solver<L>);
    impl<L: Lane> crate::simd::Wide for Step<'_, L> {
        type Output = ();
        #[inline(always)]
        fn run(self) {
            self.0.iterate()
        }
    }

    #[test]
    fn four_and_eight_lanes_give_the_one_problem_bits_on_every_path() {
        use crate::simd::{baseline, with_avx512, with_widest, F8};
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let spec = MpcSettings::default();
        let plain = MpcSettings {
            mehrotra_corrector: false,
            max_iter: 7,
            ..MpcSettings::default()
        };
        let all = random_starts(&mut rng, 2400);
        let mut outcomes = std::collections::HashMap::new();
        for set in [&spec, &plain] {
            // lanes must share their rows: one run per constraint variant
            for variant in [false, true] {
                let probs: Vec<(Problem, Start)> = all
                    .iter()
                    .filter(|(p, _)| p.v2_two_sided == variant)
                    .copied()
                    .collect();
                let want: Vec<IpmResult> = probs.iter().map(|(p, s)| solve(p, set, s)).collect();
                // four lanes on the widest path the CPU has and on the baseline one; eight on
                // AVX-512 where the CPU has it (else as the widest path) and on the baseline
                let paths: [(&str, Vec<IpmResult>); 4] = [
                    (
                        "4, dispatched",
                        solve_staggered::<F4>(&probs, set, |s| with_widest(Step(s))),
                    ),
                    (
                        "4, baseline",
                        solve_staggered::<F4>(&probs, set, |s| baseline(Step(s))),
                    ),
                    (
                        "8, dispatched",
                        solve_staggered::<F8>(&probs, set, |s| with_avx512(Step(s))),
                    ),
                    (
                        "8, baseline",
                        solve_staggered::<F8>(&probs, set, |s| baseline(Step(s))),
                    ),
                ];
                for (j, w) in want.iter().enumerate() {
                    for (path, got) in &paths {
                        assert!(same_result(&got[j], w), "problem {j} ({path})");
                    }
                    *outcomes.entry(format!("{:?}", w.outcome)).or_insert(0) += 1;
                }
            }
        }
        // the problems cover the converged and the iteration-limit exits
        assert!(outcomes.len() >= 2, "{outcomes:?}");
    }
}
