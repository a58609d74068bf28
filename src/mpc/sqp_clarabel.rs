//! SQP for the condensed MPC whose QP subproblems are solved by Clarabel: the independent
//! cross-check of the interior-point method, and its fallback.
//!
//! Like the interior-point method it works on the elastic problem (SPEC sec. 2): every QP is
//! the elastic QP (Fletcher's Sl1QP)
//! `min 1/2 dx^T B dx + g^T dx + rho sum e  s.t.  c + J dx + e >= 0, e >= 0, box`
//! (written in the shifted slack `e - max(0, -c)`),
//! so it is always feasible, and the step is globalised by backtracking on the exact L1
//! penalty `f + rho sum max(0, -c)`, which is the elastic objective itself.
//! `B` is the exact Lagrangian Hessian, convexified by eigenvalue clipping when it is not
//! positive definite.
//!
//! Each QP is first tried without slacks (20 variables instead of 60): when that plain QP is
//! feasible and its multipliers stay below `rho`, its solution is the elastic QP's solution
//! (see [`elastic_step`]); only otherwise is the elastic QP solved. Measured on the
//! `mpc_solve` bench's 609 closed-loop instances: warm median 679 -> 378 us, cold 744 -> 412 us.
//!
//! Before Clarabel, the plain QP is tried by guessing its active set from the current
//! multipliers (the warm start's, then the previous QP's) and solving the equality-constrained
//! QP on it exactly ([`active_set_step`]); the guess is kept only when the result satisfies every
//! KKT condition of the plain QP, i.e. when it is the QP's unique solution. Along closed loops
//! the active set rarely changes, so most QPs cost two small Cholesky factorisations instead of
//! about 12 Clarabel iterations: warm median 392 -> 191 us on the same bench (same machine state;
//! 1471 of 2445 QPs from the guess). Both changes together, back to back on a shared machine:
//! warm median 663 -> 187 us (p90 805 -> 280), cold 716 -> 203 us (p90 1011 -> 319).
//! (Clarabel settings measured on the plain QP: `max_step_fraction` 0.999 saves 4 % of its
//! iterations, within timing noise; `tol_*` 1e-9 lost one solved instance; `tol_ktratio` 1e-6
//! changed nothing. All kept as they were.)
//!
//! Two Clarabel `DefaultSolver`s (plain, elastic) are created per `Mpc` on first use and reused
//! through the data-update API (presolve, equilibration and iterative refinement off; fixed
//! sparsity patterns that hold every entry that can become nonzero).
#![allow(clippy::needless_range_loop)] // parallel arrays indexed by row read best with indices

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::{Cholesky, DMatrix, DVector, SVector, SymmetricEigen};

use super::ipm::{IpmOutcome, IpmResult};
use super::problem::{clip, Jacobian, Mat20, Multipliers, Problem, RowKind, Vec20, H, NC};
use super::settings::MpcSettings;
use super::types::NU;

/// The reusable Clarabel solver of one QP form with the fixed sparsity patterns of P and A.
///
/// Elastic form: variables dx (NU) then the elastic slacks e (NC); rows: linearised
/// constraints, e >= 0, upper box, lower box. Plain form: variables dx; rows: linearised
/// constraints, upper box, lower box.
pub(crate) struct ClarabelQp {
    elastic: bool,
    solver: DefaultSolver<f64>,
    /// (row, col) of every stored entry of A, in CSC order.
    a_entries: Vec<(usize, usize)>,
    p_vals: Vec<f64>,
    a_vals: Vec<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
}

/// Lazily built Clarabel solvers (plain and elastic QP). Cloning gives an empty cache (a clone
/// builds its own solvers on first use), so `Mpc` stays `Clone`.
#[derive(Default)]
pub(crate) struct QpCache {
    plain: Option<Box<ClarabelQp>>,
    elastic: Option<Box<ClarabelQp>>,
}

impl Clone for QpCache {
    fn clone(&self) -> Self {
        QpCache::default()
    }
}

impl std::fmt::Debug for QpCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let state = |q: &Option<Box<ClarabelQp>>| if q.is_some() { "ready" } else { "empty" };
        write!(
            f,
            "QpCache(plain {}, elastic {})",
            state(&self.plain),
            state(&self.elastic)
        )
    }
}

impl QpCache {
    /// The solver of the requested form, built on first use.
    fn get(&mut self, elastic: bool) -> Option<&mut ClarabelQp> {
        let slot = if elastic {
            &mut self.elastic
        } else {
            &mut self.plain
        };
        if slot.is_none() {
            *slot = Some(Box::new(ClarabelQp::new(elastic)?));
        }
        slot.as_deref_mut()
    }
}

fn qp_settings() -> DefaultSettings<f64> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .iterative_refinement_enable(false)
        .equilibrate_enable(false)
        .tol_gap_abs(1e-10)
        .tol_gap_rel(1e-10)
        .tol_feas(1e-10)
        .tol_ktratio(1e-8)
        .max_iter(100)
        .build()
        .expect("static Clarabel settings are valid")
}

/// Columns of the constraint Jacobian that row `i` can touch.
fn row_touches(i: usize, col: usize) -> bool {
    let (kind, k) = RowKind::of_row(i);
    let (veh2, j) = (col >= H, col % H);
    if j > k {
        return false;
    }
    match kind {
        RowKind::CavSpeedMin | RowKind::CavSpeedMax => !veh2,
        RowKind::HdvSpeedMin => veh2,
        RowKind::Safety => true,
    }
}

/// Data of one QP subproblem at the current iterate `x`.
struct QpData<'a> {
    bm: &'a Mat20,
    g: &'a Vec20,
    c: &'a [f64; NC],
    jm: &'a Jacobian,
    x: &'a [f64; NU],
    lo: f64,
    hi: f64,
    rho: f64,
}

/// What a QP solve gave.
#[allow(clippy::large_enum_variant)] // returned once per QP and consumed at once, never stored
enum QpAnswer {
    /// Step and multipliers (rows, box).
    Solved(Vec20, Multipliers),
    /// Clarabel certified (or almost certified) the QP primal infeasible.
    Infeasible,
    /// Any other failure.
    Failed,
}

impl ClarabelQp {
    /// Number of variables.
    fn nv(elastic: bool) -> usize {
        if elastic {
            NU + NC
        } else {
            NU
        }
    }

    /// First row of the upper box block (the lower box block follows it).
    fn box_row(elastic: bool) -> usize {
        if elastic {
            2 * NC
        } else {
            NC
        }
    }

    fn new(elastic: bool) -> Option<Self> {
        let (nv, br) = (Self::nv(elastic), Self::box_row(elastic));
        let nr = br + 2 * NU;
        // P: full upper triangle of the dx block
        let mut colptr = vec![0usize];
        let mut rowval = Vec::new();
        for j in 0..nv {
            if j < NU {
                rowval.extend(0..=j);
            }
            colptr.push(rowval.len());
        }
        let p_vals = vec![0.0; rowval.len()];
        let pm = CscMatrix::new(nv, nv, colptr, rowval, p_vals.clone());
        // A
        let mut a_entries = Vec::new();
        let mut colptr = vec![0usize];
        let mut rowval = Vec::new();
        for col in 0..nv {
            if col < NU {
                for i in 0..NC {
                    if row_touches(i, col) {
                        a_entries.push((i, col));
                    }
                }
                a_entries.push((br + col, col));
                a_entries.push((br + NU + col, col));
            } else {
                let i = col - NU;
                a_entries.push((i, col));
                a_entries.push((NC + i, col));
            }
            let start = *colptr.last().unwrap_or(&0);
            let n_col = a_entries.len() - start;
            rowval.extend(a_entries[start..start + n_col].iter().map(|(r, _)| *r));
            colptr.push(a_entries.len());
        }
        let a_vals = vec![0.0; a_entries.len()];
        let am = CscMatrix::new(nr, nv, colptr, rowval, a_vals.clone());
        let q = vec![0.0; nv];
        let b = vec![1.0; nr];
        let cones = [SupportedConeT::NonnegativeConeT(nr)];
        let solver = DefaultSolver::new(&pm, &q, &am, &b, &cones, qp_settings()).ok()?;
        Some(ClarabelQp {
            elastic,
            solver,
            a_entries,
            p_vals,
            a_vals,
            q,
            b,
        })
    }

    /// Solves the QP of this form at `d`.
    fn solve(&mut self, d: &QpData) -> QpAnswer {
        let br = Self::box_row(self.elastic);
        let mut n = 0;
        for j in 0..NU {
            for i in 0..=j {
                self.p_vals[n] = d.bm[(i, j)];
                n += 1;
            }
        }
        for (v, &(r, col)) in self.a_vals.iter_mut().zip(&self.a_entries) {
            *v = if r < NC {
                if col < NU {
                    -d.jm[(r, col)]
                } else {
                    -1.0
                }
            } else if r < br {
                -1.0
            } else if r < br + NU {
                1.0
            } else {
                -1.0
            };
        }
        for i in 0..NU {
            self.q[i] = d.g[i];
            self.b[br + i] = d.hi - d.x[i];
            self.b[br + NU + i] = d.x[i] - d.lo;
        }
        if self.elastic {
            // slacks measured from the current violation e0 = max(0, -c), so the QP objective
            // has no large constant rho sum e0 (Clarabel's relative gap tolerance would see it)
            for i in 0..NC {
                let e0 = (-d.c[i]).max(0.0);
                self.q[NU + i] = d.rho;
                self.b[i] = d.c[i] + e0;
                self.b[NC + i] = e0;
            }
        } else {
            self.b[..NC].copy_from_slice(d.c);
        }
        let updated = self.solver.update_P(&self.p_vals).is_ok()
            && self.solver.update_A(&self.a_vals).is_ok()
            && self.solver.update_q(&self.q).is_ok()
            && self.solver.update_b(&self.b).is_ok();
        if !updated {
            return QpAnswer::Failed;
        }
        self.solver.solve();
        let sol = &self.solver.solution;
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                return QpAnswer::Infeasible
            }
            _ => return QpAnswer::Failed,
        }
        let dx = Vec20::from_column_slice(&sol.x[..NU]);
        let mut m = Multipliers::default();
        m.rows.copy_from_slice(&sol.z[..NC]);
        m.upper.copy_from_slice(&sol.z[br..br + NU]);
        m.lower.copy_from_slice(&sol.z[br + NU..]);
        if dx.iter().any(|v| !v.is_finite()) {
            return QpAnswer::Failed;
        }
        QpAnswer::Solved(dx, m)
    }
}

/// The plain QP's solution found from a guess of its active set (rows and bounds whose
/// multiplier in `guess` exceeds a small threshold), or `None` when the guess is not verified.
///
/// On the guessed set the QP is an equality-constrained QP, solved exactly by the range-space
/// method (`B_FF` and the Schur complement `J_AF B_FF^-1 J_AF^T` by Cholesky). Its solution is
/// accepted only when it satisfies every KKT condition of the plain QP (all linearised rows and
/// bounds, multiplier signs, and `y <= rho`), so it is then the unique solution of the strictly
/// convex QP, the one Clarabel would return, at the cost of two small factorisations.
fn active_set_step(d: &QpData, guess: &Multipliers) -> Option<(Vec20, Multipliers)> {
    const FEAS_EPS: f64 = 1e-10;
    let ymax = guess
        .rows
        .iter()
        .chain(&guess.lower)
        .chain(&guess.upper)
        .fold(1.0f64, |a, &b| a.max(b.abs()));
    let tau = 1e-8 * ymax;
    // bounds held at the guess: -1 lower, +1 upper, 0 free
    let mut fixed = [0i8; NU];
    let mut dx = Vec20::zeros();
    for i in 0..NU {
        if guess.lower[i] > tau && guess.lower[i] >= guess.upper[i] {
            fixed[i] = -1;
            dx[i] = d.lo - d.x[i];
        } else if guess.upper[i] > tau {
            fixed[i] = 1;
            dx[i] = d.hi - d.x[i];
        }
    }
    let free: Vec<usize> = (0..NU).filter(|&i| fixed[i] == 0).collect();
    let act: Vec<usize> = (0..NC).filter(|&i| guess.rows[i] > tau).collect();
    let (nf, na) = (free.len(), act.len());
    // more active rows than free variables cannot be independent (Clarabel takes those); with
    // every variable at a bound the solves below are empty (checked against Clarabel in tests)
    if na > nf {
        return None;
    }
    // right-hand sides with the fixed part of dx moved over
    let r_all = d.bm * dx + d.g;
    let c_all = d.jm * dx;
    let bff = DMatrix::from_fn(nf, nf, |a, b| d.bm[(free[a], free[b])]);
    let jaf = DMatrix::from_fn(na, nf, |a, b| d.jm[(act[a], free[b])]);
    let rf = DVector::from_fn(nf, |a, _| r_all[free[a]]);
    let ca = DVector::from_fn(na, |a, _| d.c[act[a]] + c_all[act[a]]);
    let chol_b = Cholesky::new(bff.clone())?;
    let mjt = chol_b.solve(&jaf.transpose());
    let chol_s = if na > 0 {
        Some(Cholesky::new(&jaf * &mjt)?)
    } else {
        None
    };
    // range-space solve of [B_FF -J_AF^T; J_AF 0] [dx_F; y] = [-r; -c]
    let kkt_solve = |r: &DVector<f64>, c: &DVector<f64>| {
        let w = chol_b.solve(r);
        let y = match &chol_s {
            Some(cs) => cs.solve(&(&jaf * &w - c)),
            None => DVector::zeros(0),
        };
        (&mjt * &y - w, y)
    };
    let (mut dxf, mut y) = kkt_solve(&rf, &ca);
    // one step of iterative refinement: the active rows then hold to rounding, which matters
    // because the L1 penalty weighs their violation by rho
    let res_f = &bff * &dxf + &rf - jaf.transpose() * &y;
    let res_a = &jaf * &dxf + &ca;
    let (ddx, dy) = kkt_solve(&res_f, &res_a);
    dxf += ddx;
    y += dy;
    for (a, &i) in free.iter().enumerate() {
        dx[i] = dxf[a];
    }
    let mut m = Multipliers::default();
    for (a, &i) in act.iter().enumerate() {
        m.rows[i] = y[a];
    }
    // bound multipliers from stationarity B dx + g - J^T y - z_l + z_u = 0
    let yv = SVector::<f64, NC>::from_column_slice(&m.rows);
    let s = d.bm * dx + d.g - d.jm.transpose() * yv;
    let stat_eps = 1e-10 * d.g.amax().max(1.0);
    for i in 0..NU {
        match fixed[i] {
            -1 => m.lower[i] = s[i],
            1 => m.upper[i] = -s[i],
            _ => {
                // the solve's own accuracy: an ill-conditioned active set fails here
                if s[i].abs() > stat_eps {
                    return None;
                }
            }
        }
    }
    // verification of the plain QP's KKT conditions
    let dual_eps = 1e-12
        * m.rows
            .iter()
            .chain(&m.lower)
            .chain(&m.upper)
            .fold(1.0f64, |a, &b| a.max(b.abs()));
    let duals_ok = m
        .rows
        .iter()
        .chain(&m.lower)
        .chain(&m.upper)
        .all(|&v| v.is_finite() && v >= -dual_eps)
        && m.rows.iter().all(|&v| v <= d.rho);
    if !duals_ok || dx.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let lin = d.jm * dx;
    if (0..NC).any(|i| d.c[i] + lin[i] < -FEAS_EPS) {
        return None;
    }
    if (0..NU).any(|i| d.x[i] + dx[i] < d.lo - FEAS_EPS || d.x[i] + dx[i] > d.hi + FEAS_EPS) {
        return None;
    }
    for v in m.rows.iter_mut().chain(&mut m.lower).chain(&mut m.upper) {
        *v = v.max(0.0);
    }
    Some((dx, m))
}

/// A QP step: `dx`, the QP's multipliers, and whether it came from the active-set guess.
struct Step {
    dx: Vec20,
    m: Multipliers,
    from_guess: bool,
}

/// The elastic QP's step and multipliers. The plain QP (no slacks) is tried first: when it is
/// feasible and its row multipliers do not exceed `rho`, its solution with `e = 0` satisfies
/// the KKT conditions of the (convex) elastic QP (the slack multipliers `rho - y >= 0`), so it
/// is the elastic QP's solution, found on a QP of 20 instead of 60 variables. Otherwise
/// (infeasible, failed, or a multiplier above `rho`) the elastic QP is solved. The plain QP is
/// solved first by [`active_set_step`] from `guess` (when given), then by Clarabel. With
/// `try_plain` false the elastic QP is solved directly. The flag returned says whether Clarabel
/// found the plain QP infeasible.
fn elastic_step(
    cache: &mut QpCache,
    d: &QpData,
    guess: Option<&Multipliers>,
    try_plain: bool,
) -> (Option<Step>, bool) {
    let mut plain_infeasible = false;
    if try_plain {
        if let Some(guess) = guess {
            if let Some(step) = active_set_step(d, guess) {
                let (dx, m) = step;
                let from_guess = true;
                return (Some(Step { dx, m, from_guess }), false);
            }
        }
        let Some(qp) = cache.get(false) else {
            return (None, false);
        };
        match qp.solve(d) {
            QpAnswer::Solved(dx, m) if m.rows.iter().all(|&y| y <= d.rho) => {
                let from_guess = false;
                return (Some(Step { dx, m, from_guess }), false);
            }
            QpAnswer::Infeasible => plain_infeasible = true,
            _ => {}
        }
    }
    let step = match cache.get(true).map(|qp| qp.solve(d)) {
        Some(QpAnswer::Solved(dx, m)) => Some(Step {
            dx,
            m,
            from_guess: false,
        }),
        _ => None,
    };
    (step, plain_infeasible)
}

/// Convex model Hessian: the exact Lagrangian Hessian when it is positive definite, otherwise
/// its eigenvalues clipped at `1e-6 |H|_max`. (Measured: adding `gamma J_A^T J_A` over the
/// active set instead, which keeps the reduced Hessian, needed gamma so large that the QP's
/// accuracy, and with it the SQP's, suffered; clipping agreed with the interior point more often.)
fn convexify(hl: &Mat20) -> Mat20 {
    if Cholesky::new(*hl).is_some() {
        return *hl;
    }
    let hs = hl.amax().max(1e-12);
    let eig = SymmetricEigen::new(*hl);
    let floor = 1e-6 * hs;
    let lam = eig.eigenvalues.map(|l| l.max(floor));
    eig.eigenvectors * Mat20::from_diagonal(&lam) * eig.eigenvectors.transpose()
}

/// Exact L1 penalty of the elastic problem (scaled): `f + rho sum max(0, -c)`.
fn penalty(p: &Problem, u: &[f64; NU], rho: f64) -> f64 {
    let v = p.obj_scale * p.objective(u) + rho * p.l1_violation(u);
    if v.is_nan() {
        f64::INFINITY
    } else {
        v
    }
}

/// When the QP can make no more progress, the point counts as converged if its KKT residual
/// is small relative to the multipliers' size (Ipopt's scaling `s_d = max(1, |y|_inf / 100)`):
/// with the large elastic penalty the QP's accuracy limits the stationarity to about
/// `|B| * 1e-10`.
fn stalled_kkt_ok(p: &Problem, u: &[f64; NU], m: &Multipliers, rho: f64) -> bool {
    let kkt = p.kkt_residual(u, m, rho);
    let ymax = m
        .rows
        .iter()
        .chain(&m.lower)
        .chain(&m.upper)
        .fold(1.0f64, |a, b| a.max(b.abs()));
    let sd = (ymax / 100.0).max(1.0);
    kkt.stationarity / sd <= 1e-6
        && kkt.complementarity <= 1e-6
        && kkt.box_violation <= 1e-9
        && kkt.dual_sign <= 1e-6
}

/// SQP from primal start `u0` (clipped into the box) with optional multiplier estimates.
pub(crate) fn solve(
    cache: &mut QpCache,
    p: &Problem,
    set: &MpcSettings,
    u0: &[f64; NU],
    warm: Option<&Multipliers>,
) -> IpmResult {
    let rho = set.elastic_penalty;
    let (lo, hi) = (p.a_min, p.a_max);
    let fail = |iterations| IpmResult {
        u: [lo; NU],
        mult: Multipliers::default(),
        iterations,
        outcome: IpmOutcome::NumericalError,
    };
    if !p.inputs_finite() {
        return fail(0);
    }
    let mut u = [0.0; NU];
    for i in 0..NU {
        u[i] = if u0[i].is_finite() {
            clip(u0[i], lo, hi)
        } else {
            0.0
        };
    }
    let mut m = warm.copied().unwrap_or_default();
    // the QP multipliers are accurate to about 1e-9 relative to the elastic penalty: 1e-7
    // is the tightest KKT tolerance the SQP reaches reliably
    let tol = set.tol.max(1e-7);
    let mut stalls = 0;
    let mut plain_infeasible = false;
    // multipliers guess the QP's active set (see `active_set_step`) until that fails once
    let mut use_guess = true;
    for iter in 0..set.sqp_max_iter {
        let kkt = p.kkt_residual(&u, &m, rho);
        if kkt.max() <= tol {
            return IpmResult {
                u,
                mult: m,
                iterations: iter,
                outcome: IpmOutcome::Converged,
            };
        }
        let g = p.gradient(&u);
        let g = Vec20::from_column_slice(&g) * p.obj_scale;
        let c = p.constraints(&u);
        let jm = p.constraint_jacobian(&u);
        let hl = p.lagrangian_hessian(&u, &m.rows);
        if !g.iter().all(|v| v.is_finite()) || !hl.iter().all(|v| v.is_finite()) {
            return fail(iter);
        }
        let bm = convexify(&hl);
        let d = QpData {
            bm: &bm,
            g: &g,
            c: &c,
            jm: &jm,
            x: &u,
            lo,
            hi,
            rho,
        };
        // at a feasible iterate dx = 0 is feasible for the plain QP; from an infeasible one
        // the plain QP is tried until Clarabel finds it infeasible once (each such attempt
        // costs about 10 Clarabel iterations, and infeasible states stay infeasible)
        let try_plain = !plain_infeasible || c.iter().all(|&v| v >= 0.0);
        let (step, infeasible) = elastic_step(cache, &d, use_guess.then_some(&m), try_plain);
        plain_infeasible |= infeasible;
        let Some(Step {
            dx,
            m: mq,
            from_guess,
        }) = step
        else {
            return fail(iter + 1);
        };
        // the QP multipliers certify the current point when the step is negligible
        if p.kkt_residual(&u, &mq, rho).max() <= tol {
            return IpmResult {
                u,
                mult: mq,
                iterations: iter + 1,
                outcome: IpmOutcome::Converged,
            };
        }
        // predicted decrease of the L1 penalty by the QP model
        let jdx = jm * dx;
        let mut v_now = 0.0;
        let mut v_lin = 0.0;
        for i in 0..NC {
            v_now += (-c[i]).max(0.0);
            v_lin += (-(c[i] + jdx[i])).max(0.0);
        }
        let pred = -(g.dot(&dx) + 0.5 * dx.dot(&(bm * dx))) + rho * (v_now - v_lin);
        let phi0 = penalty(p, &u, rho);
        let noise = 1e-12 * (1.0 + phi0.abs());
        // an exact active-set step can sit on its active rows to within rounding, which the
        // penalty weighs by rho; should that make the predicted decrease negative, or the line
        // search fail below, redo this iteration with Clarabel's (interior) QP solution and
        // Clarabel only for the rest of the solve (measured: never on the bench's instances)
        if from_guess && pred < -noise {
            use_guess = false;
            continue;
        }
        let m_prev = m;
        m = mq;
        // a negligible predicted decrease means a KKT point up to the QP's accuracy: take the
        // (tiny) full step if it does not make things worse beyond rounding, and re-check
        if pred <= noise {
            stalls += 1;
            let mut ut = u;
            for i in 0..NU {
                ut[i] = clip(u[i] + dx[i], lo, hi);
            }
            if penalty(p, &ut, rho) <= phi0 + noise {
                u = ut;
            }
            if stalls <= 3 {
                continue;
            }
            let outcome = if stalled_kkt_ok(p, &u, &m, rho) {
                IpmOutcome::Converged
            } else {
                IpmOutcome::NumericalError
            };
            return IpmResult {
                u,
                mult: m,
                iterations: iter + 1,
                outcome,
            };
        }
        let mut accepted = false;
        let mut alpha = 1.0;
        for _ in 0..30 {
            let mut ut = u;
            for i in 0..NU {
                ut[i] = clip(u[i] + alpha * dx[i], lo, hi);
            }
            let phit = penalty(p, &ut, rho);
            if phit <= phi0 - 1e-4 * alpha * pred {
                u = ut;
                accepted = true;
                break;
            }
            alpha *= 0.5;
        }
        if !accepted && from_guess {
            use_guess = false;
            m = m_prev;
            continue;
        }
        if !accepted {
            let outcome = if stalled_kkt_ok(p, &u, &m, rho) {
                IpmOutcome::Converged
            } else {
                IpmOutcome::NumericalError
            };
            return IpmResult {
                u,
                mult: m,
                iterations: iter + 1,
                outcome,
            };
        }
    }
    IpmResult {
        u,
        mult: m,
        iterations: set.sqp_max_iter,
        outcome: IpmOutcome::MaxIterations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mpc::problem::tests::random_instance;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// The active-set step against Clarabel on the same plain QPs: from Clarabel's own active
    /// set it must reproduce Clarabel's step and multipliers; from any guess it may only accept
    /// the QP's solution (an accepted step agrees with Clarabel; none when Clarabel finds the
    /// QP infeasible).
    #[test]
    fn active_set_step_reproduces_clarabel_and_accepts_only_the_solution() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let mut qp = ClarabelQp::new(false).unwrap();
        let rho = MpcSettings::default().elastic_penalty;
        let (mut solved, mut reproduced, mut infeasible, mut accepted_blind) = (0, 0, 0, 0);
        for n in 0..400 {
            let (p, mut u) = random_instance(&mut rng);
            if n % 2 == 0 {
                // half the points near the braking input, which is feasible more often
                for v in u.iter_mut() {
                    *v = 0.9 * p.a_min + 0.1 * *v;
                }
            }
            let g = Vec20::from_column_slice(&p.gradient(&u)) * p.obj_scale;
            let c = p.constraints(&u);
            let jm = p.constraint_jacobian(&u);
            let bm = convexify(&p.lagrangian_hessian(&u, &[0.0; NC]));
            let d = QpData {
                bm: &bm,
                g: &g,
                c: &c,
                jm: &jm,
                x: &u,
                lo: p.a_min,
                hi: p.a_max,
                rho,
            };
            let blind = [
                Multipliers::default(),
                Multipliers {
                    rows: [1.0; NC],
                    ..Default::default()
                },
            ];
            match qp.solve(&d) {
                QpAnswer::Solved(dx, m) => {
                    solved += 1;
                    let close = |a: &Vec20, b: &Vec20| (a - b).amax() <= 1e-6 * (1.0 + b.amax());
                    if let Some((dxa, ma)) = active_set_step(&d, &m) {
                        reproduced += 1;
                        assert!(close(&dxa, &dx), "step differs: {:e}", (dxa - dx).amax());
                        let ym = m.rows.iter().fold(1.0f64, |a, b| a.max(b.abs()));
                        for i in 0..NC {
                            assert!((ma.rows[i] - m.rows[i]).abs() <= 1e-5 * ym);
                        }
                    }
                    for gs in &blind {
                        if let Some((dxa, _)) = active_set_step(&d, gs) {
                            accepted_blind += 1;
                            assert!(close(&dxa, &dx), "blind step differs");
                        }
                    }
                }
                QpAnswer::Infeasible => {
                    infeasible += 1;
                    for gs in &blind {
                        assert!(active_set_step(&d, gs).is_none());
                    }
                }
                QpAnswer::Failed => {}
            }
        }
        eprintln!(
            "plain QPs: {solved} solved by Clarabel, {reproduced} reproduced from its active set, \
             {accepted_blind} blind guesses accepted; {infeasible} infeasible"
        );
        assert!(
            solved >= 100 && infeasible >= 20,
            "{solved} solved, {infeasible} infeasible"
        );
        // measured 335 of 358: the rest have degenerate or nearly dependent active sets, where
        // the SQP simply keeps Clarabel's step
        assert!(reproduced * 100 >= solved * 90, "{reproduced} of {solved}");
    }
}
