//! The CAV's game-theoretic MPC (SPEC sec. 2): condensed problem, solvers, status.
//! Pure: no IO.
//!
//! - `problem`: the condensed model (20 accelerations), objective, constraints and their
//!   derivatives in closed form, KKT residuals.
//! - `ipm`: the default dense primal-dual interior-point solver (stack-allocated).
//! - `sqp_clarabel`: SQP with Clarabel QPs (cross-check and fallback).
//! - `elastic`: what "elastic" means and how the status of a solve is decided.
//! - [`Mpc`]: the facade with warm starts along a closed loop.

pub mod elastic;
mod ipm;
mod kernel;
mod lanes;
pub mod problem;
mod riccati;
pub mod settings;
mod sqp_clarabel;
#[cfg(test)]
mod tests;
pub mod types;

pub use lanes::MpcLanes;
pub use problem::{KktResidual, Multipliers, Problem};
pub use settings::{MpcConfigError, MpcSettings};
pub use types::*;

use crate::model::Scenario;
use ipm::{IpmOutcome, IpmResult};
use problem::{H, NC};

/// The MPC of one vehicle pair: settings, warm-start memory, the Clarabel workspace.
/// `Send + Clone`: use one per thread in closed loops (a clone starts with an empty Clarabel
/// workspace and keeps the warm-start memory).
#[derive(Debug, Clone)]
pub struct Mpc {
    scenario: Scenario,
    settings: MpcSettings,
    /// Previous solution (primal, multipliers) for `step`, if it can be trusted.
    previous: Option<([f64; NU], Multipliers)>,
    /// Multipliers of the last solve (scaled problem).
    last_multipliers: Multipliers,
    qp: sqp_clarabel::QpCache,
    /// Rows the model's options change (SPEC's by default).
    constraints: Constraints,
}

impl Mpc {
    /// Settings are used as given; call [`MpcSettings::validate`] on user input first. The
    /// condensed problem has `NU = 20` variables, so `scenario.horizon` must be 10; any other
    /// horizon makes every solve return `numerical_error` (with the braking action).
    pub fn new(scenario: Scenario, settings: MpcSettings) -> Self {
        Mpc {
            scenario,
            settings,
            previous: None,
            last_multipliers: Multipliers::default(),
            qp: sqp_clarabel::QpCache::default(),
            constraints: Constraints::default(),
        }
    }

    /// Solves under other constraint rows from now on (see [`Constraints`]).
    pub fn set_constraints(&mut self, c: Constraints) {
        self.constraints = c;
    }

    pub fn settings(&self) -> &MpcSettings {
        &self.settings
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The condensed problem this MPC solves for a state and weights (for checks and tests).
    pub fn problem(&self, x: &MpcState, w: &MpcWeights) -> Problem {
        Problem::new(&self.scenario, *x, *w).with_constraints(&self.constraints)
    }

    /// Multipliers of the last solve, for [`Problem::kkt_residual`] with
    /// `settings().elastic_penalty`.
    pub fn last_multipliers(&self) -> &Multipliers {
        &self.last_multipliers
    }

    /// Solve from the given primal start (no dual warm start). Used by the CLI and cross-checks.
    pub fn solve_from(&mut self, x: &MpcState, w: &MpcWeights, u0: &[f64; NU]) -> MpcSolution {
        self.solve_internal(x, w, u0, None)
    }

    /// Solve from a primal and dual start (what `step` does with the shifted previous solution).
    pub fn solve_warm(
        &mut self,
        x: &MpcState,
        w: &MpcWeights,
        u0: &[f64; NU],
        duals: &Multipliers,
    ) -> MpcSolution {
        self.solve_internal(x, w, u0, Some(duals))
    }

    /// Closed-loop use: warm start from the previous solution shifted by one step (primal +
    /// dual, last input 0); cold (zeros) on the first call or after reset.
    pub fn step(&mut self, x: &MpcState, w: &MpcWeights) -> MpcSolution {
        let (u0, warm) = self.next_start();
        self.solve_internal(x, w, &u0, warm.as_ref())
    }

    /// Forget the warm-start memory.
    pub fn reset(&mut self) {
        self.previous = None;
    }

    /// The start of the next `step`: the previous solution shifted, or cold.
    pub(crate) fn next_start(&self) -> ([f64; NU], Option<Multipliers>) {
        match self.previous {
            Some((u, m)) => {
                let (u0, m0) = shift(&u, &m);
                (u0, Some(m0))
            }
            None => (ipm::Start::COLD.u0, None),
        }
    }

    /// The safe answer to a problem no solver can take (wrong horizon, non-finite inputs).
    pub(crate) fn unsolvable(&mut self, p: &Problem) -> Option<MpcSolution> {
        if self.scenario.horizon != H || !p.inputs_finite() {
            self.previous = None;
            self.last_multipliers = Multipliers::default();
            return Some(elastic::fallback_solution(p));
        }
        None
    }

    pub(crate) fn solve_internal(
        &mut self,
        x: &MpcState,
        w: &MpcWeights,
        u0: &[f64; NU],
        warm: Option<&Multipliers>,
    ) -> MpcSolution {
        let p = self.problem(x, w);
        if let Some(sol) = self.unsolvable(&p) {
            return sol;
        }
        let start = ipm::Start::new(u0, warm);
        let mut res = match self.settings.solver {
            SolverKind::Dense => ipm::solve(&p, &self.settings, &start),
            SolverKind::ClarabelSqp => {
                sqp_clarabel::solve(&mut self.qp, &p, &self.settings, u0, warm)
            }
        };
        if self.retries_cold(&start, &res) {
            res = after_cold_retry(res, ipm::solve(&p, &self.settings, &ipm::Start::COLD));
        }
        self.conclude(&p, &start, res)
    }

    /// Whether a solve that ended with `res` goes on to the dense solve from a cold start (see
    /// [`after_cold_retry`]): a warm dense solve that did not converge.
    ///
    /// Why the cold retry first: most warm solves that stall (the penalised merit once its
    /// penalty has risen) converge cold, and a cold solve costs a fraction of the Clarabel
    /// fallback (measured in docs/performance.md).
    pub(crate) fn retries_cold(&self, start: &ipm::Start, res: &IpmResult) -> bool {
        res.outcome != IpmOutcome::Converged
            && self.settings.solver == SolverKind::Dense
            && start.warm
    }

    /// The solution from the solver's result (after its cold retry, [`Mpc::retries_cold`]):
    /// if that failed too, the Clarabel fallback; the status, and the warm-start memory for
    /// the next step.
    pub(crate) fn conclude(
        &mut self,
        p: &Problem,
        start: &ipm::Start,
        mut res: IpmResult,
    ) -> MpcSolution {
        let set = &self.settings;
        let dense = set.solver == SolverKind::Dense;
        let (u0, warm) = (&start.u0, start.warm.then_some(&start.mult));
        if res.outcome != IpmOutcome::Converged && set.fallback && dense {
            let first = res.iterations;
            let alt = sqp_clarabel::solve(&mut self.qp, p, set, u0, warm);
            if alt.outcome == IpmOutcome::Converged || res.outcome == IpmOutcome::NumericalError {
                res = alt;
            }
            res.iterations += first;
        }
        let sol = elastic::classify(p, set, &res);
        if sol.status == MpcStatus::NumericalError {
            self.previous = None;
            self.last_multipliers = Multipliers::default();
        } else {
            self.previous = Some((sol.u, res.mult));
            self.last_multipliers = res.mult;
        }
        sol
    }
}

/// The result of a warm solve and of its cold retry ([`Mpc::retries_cold`]): the cold one
/// when it converged, else the warm one, with the iterations of both.
pub(crate) fn after_cold_retry(warm: IpmResult, cold: IpmResult) -> IpmResult {
    let spent = warm.iterations + cold.iterations;
    let mut res = if cold.outcome == IpmOutcome::Converged {
        cold
    } else {
        warm
    };
    res.iterations = spent;
    res
}

/// Warm start for the next step: inputs and multipliers shifted by one step (the new last
/// input is 0, the new last row keeps the old last multiplier; the box multipliers of the new
/// last input are 0, the solver floors them).
pub fn shift(u: &[f64; NU], m: &Multipliers) -> ([f64; NU], Multipliers) {
    let mut u0 = [0.0; NU];
    let mut m0 = Multipliers::default();
    for veh in 0..2 {
        for k in 0..H - 1 {
            u0[veh * H + k] = u[veh * H + k + 1];
            m0.lower[veh * H + k] = m.lower[veh * H + k + 1];
            m0.upper[veh * H + k] = m.upper[veh * H + k + 1];
        }
    }
    for kind in 0..NC / H {
        for k in 0..H - 1 {
            m0.rows[kind * H + k] = m.rows[kind * H + k + 1];
        }
        m0.rows[kind * H + H - 1] = m.rows[kind * H + H - 1];
    }
    (u0, m0)
}
