//! The elastic problem and the status of a solve (SPEC sec. 2: "never without an answer").
//!
//! Both solvers minimise the elastic objective `obj_scale J + rho sum_i max(0, -c_i)` over the
//! acceleration box, with slacks on every speed and safety row and an exact L1 penalty `rho`
//! (`MpcSettings::elastic_penalty`). When the hard problem is feasible and `rho` exceeds its
//! multipliers, the elastic solution is the hard solution; otherwise it keeps positive slack
//! and the solve reports `elastic`. So infeasibility is detected at no extra cost: it is
//! whatever the converged point's violation says.
use super::ipm::{IpmOutcome, IpmResult};
use super::problem::Problem;
use super::settings::MpcSettings;
use super::types::{MpcSolution, MpcStatus, NU};

/// Turns a solver result into the reported solution: `solved` when converged with hard
/// violation at most `feasibility_tol`, `elastic` when converged with more; the iterate as it
/// is on `max_iterations`; full braking on `numerical_error`.
pub(crate) fn classify(p: &Problem, set: &MpcSettings, res: &IpmResult) -> MpcSolution {
    let finite = res.u.iter().all(|v| v.is_finite());
    if res.outcome == IpmOutcome::NumericalError || !finite {
        let mut sol = fallback_solution(p);
        sol.iterations = res.iterations;
        return sol;
    }
    let tr = p.trajectory(&res.u);
    let max_violation = p.max_violation_of(&res.u, &tr);
    let status = match res.outcome {
        IpmOutcome::Converged if max_violation <= set.feasibility_tol => MpcStatus::Solved,
        IpmOutcome::Converged => MpcStatus::Elastic,
        _ => MpcStatus::MaxIterations,
    };
    MpcSolution {
        u: res.u,
        status,
        max_violation,
        iterations: res.iterations,
    }
}

/// The safe answer when no solve can be trusted (non-finite input, numerical failure): full
/// braking for the CAV, the HDV predicted to keep its speed.
pub(crate) fn fallback_solution(p: &Problem) -> MpcSolution {
    let mut u = [0.0; NU];
    let a_min = if p.a_min.is_finite() { p.a_min } else { 0.0 };
    for v in u.iter_mut().take(NU / 2) {
        *v = a_min;
    }
    MpcSolution {
        u,
        status: MpcStatus::NumericalError,
        max_violation: p.max_violation(&u),
        iterations: 0,
    }
}
