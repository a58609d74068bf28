//! The closed loop of SPEC sec. 6 as a resumable state machine.
//!
//! Per step `k` (state `x_k` at `t = k T`): update the estimator once `min_transitions`
//! transitions have been seen (until the CAV has left), pick the strategy's weights, plan,
//! apply the clamped `u_{1,0}` to the CAV and the human's clamped best response (true
//! weights) to the HDV, advance both, record the transition. Fuel is integrated exactly over
//! the step just taken, the exit step up to the interpolated exit time
//! `t_f = (k+1) T - (p1' - length1) / v1'`; D_min runs over the states up to the exit.
//!
//! [`ClosedLoop`] carries everything the loop keeps from one step to the next and stops
//! wherever it needs a plan: [`ClosedLoop::request`] says which, [`ClosedLoop::deliver`]
//! takes the planner's solution and runs on to the next request, so that a driver owns the
//! planner: one loop with one planner ([`super::simulate`]) or several loops on lanes
//! ([`super::simulate_many`]). What a run counts (fuel, D_min, exit time) and when it stops
//! is its accounting (`super::accounting`), SPEC's or the authors' code's; the human's
//! action is `super::human`'s.
use super::accounting::{books, crossing_time, Books, Taken, Tally};
use super::closed_loop::{Run, SimError};
use super::human::Human;
use super::map::WeightMap;
use super::outcome::{First, Outcome, Trajectory, TrajectoryRow};
pub use super::planner::PlanRequest;
use super::settings::{InitialState, SimSettings};
use super::strategy::{self, Estimator, Strategy};
use crate::estimate::{Transition, Window};
use crate::hdv::HumanWeights;
use crate::model::cost::RangeError;
use crate::model::{Pair, Scenario, Vehicle};
use crate::mpc::{MpcSolution, MpcStatus, MpcWeights, WarmUp};

/// Where the loop stands.
#[derive(Debug, Clone, Copy)]
enum Next {
    /// The authors' warm-up solve, before step 0; its solution is discarded.
    WarmUp(PlanRequest),
    /// The plan of step `k`.
    Step { k: usize, req: PlanRequest },
    /// The run is over.
    Over,
}

/// One closed-loop run (SPEC sec. 6) that stops wherever it needs a plan. Drive it with
/// `while let Some(r) = lp.request() { lp.deliver(planner.plan(&r.x, &r.w)) }`, then
/// [`ClosedLoop::finish`], on a planner reset and configured for the run (as
/// [`super::simulate`] does); the run is then the same, bit for bit, however the plans were
/// computed, as long as each equals `plan` on that planner.
pub struct ClosedLoop<'a> {
    sc: &'a Scenario,
    map: Option<&'a dyn WeightMap>,
    strategy: Strategy,
    settings: SimSettings,
    books: &'static dyn Books,
    omega2_true: [f64; 2],
    human: Human,
    pair: Pair,
    window: Window,
    est: Estimator,
    trajectory: Option<Trajectory>,
    tally: Tally,
    /// Time at which each vehicle reached its conflict point.
    reach1: Option<f64>,
    reach2: Option<f64>,
    elastic: u32,
    failed: u32,
    solver_iters: u64,
    est_iters: u64,
    /// The weights of the last solve counted in the outcome.
    last_w: MpcWeights,
    next: Next,
}

impl std::fmt::Debug for ClosedLoop<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClosedLoop")
            .field("strategy", &self.strategy)
            .field("pair", &self.pair)
            .field("tally", &self.tally)
            .field("next", &self.next)
            .finish_non_exhaustive()
    }
}

impl<'a> ClosedLoop<'a> {
    /// Checks the run's inputs (`omega2_true` are the human's true `(h_u, h_v)`, its `s` is
    /// the scenario's; `map` is required by `bayopt` and `map_at`, ignored otherwise) and
    /// sets the run up at its initial state; plans nothing.
    pub fn start(
        sc: &'a Scenario,
        strategy: &Strategy,
        map: Option<&'a dyn WeightMap>,
        x0: &InitialState,
        omega2_true: [f64; 2],
        settings: &SimSettings,
    ) -> Result<Self, SimError> {
        settings.validate()?;
        x0.validate()?;
        strategy.validate()?;
        RangeError::check_positive("omega2[0]", omega2_true[0])?;
        RangeError::check_positive("omega2[1]", omega2_true[1])?;
        if strategy.needs_map() && map.is_none() {
            return Err(SimError::MissingMap(strategy.name()));
        }
        let books = books(settings.model.accounting);
        let truth = HumanWeights {
            h_u: omega2_true[0],
            h_v: omega2_true[1],
            s: sc.s,
        };
        let pair = x0.pair();
        let est = Estimator::for_strategy(sc, strategy, settings);
        let x = pair.relative(sc);
        let mut lp = ClosedLoop {
            sc,
            map,
            strategy: *strategy,
            settings: *settings,
            books,
            omega2_true,
            human: Human::new(settings.model.human, truth, x0, omega2_true),
            pair,
            window: Window::new(settings.window),
            est,
            trajectory: settings.record_trajectory.then(Trajectory::default),
            tally: books.start(sc, &pair),
            reach1: (x.d1 >= 0.0).then_some(0.0),
            reach2: (x.d2 >= 0.0).then_some(0.0),
            elastic: 0,
            failed: 0,
            solver_iters: 0,
            est_iters: 0,
            last_w: strategy::weights(sc, strategy, &est, map, omega2_true, settings),
            next: Next::Over,
        };
        lp.next = if settings.model.mpc.warm_up == WarmUp::TrueWeights {
            let w = strategy::warm_up_weights(sc, strategy, &est, map, omega2_true, settings);
            Next::WarmUp(PlanRequest { x, w })
        } else {
            lp.prepare(0)
        };
        Ok(lp)
    }

    /// The plan needed next (the warm-up solve first when the model asks for it), or `None`
    /// when the run is over.
    pub fn request(&self) -> Option<PlanRequest> {
        match self.next {
            Next::WarmUp(req) | Next::Step { req, .. } => Some(req),
            Next::Over => None,
        }
    }

    /// Takes the planner's solution of the last request and runs the loop on up to the next
    /// request (the estimator update and the weights of the next step included) or to the
    /// end of the run. Panics when the run is over.
    pub fn deliver(&mut self, sol: MpcSolution) {
        self.next = match self.next {
            // The warm-up's solution only warm-starts the planner.
            Next::WarmUp(_) => self.prepare(0),
            Next::Step { k, req } => {
                if self.take_step(k, req, &sol) || k + 1 == self.settings.steps_max {
                    Next::Over
                } else {
                    self.prepare(k + 1)
                }
            }
            Next::Over => panic!("ClosedLoop::deliver: the run is over"),
        };
    }

    /// The run's outcome and, if asked for, its trajectory. Panics unless the run is over
    /// (`request()` is `None`).
    pub fn finish(mut self) -> Run {
        assert!(
            matches!(self.next, Next::Over),
            "ClosedLoop::finish: the run is not over"
        );
        let sc = self.sc;
        let dt = sc.dt;
        if let Some(tr) = self.trajectory.as_mut() {
            let k = tr.rows.len();
            tr.rows.push(row(
                k,
                k as f64 * dt,
                &self.pair,
                f64::NAN,
                f64::NAN,
                sc,
                &self.last_w,
                self.est.phi(),
                None,
                0,
            ));
        }
        self.books.settle(&mut self.tally, sc);
        let Tally {
            d_min,
            energy,
            t_f,
            steps,
            ..
        } = self.tally;
        let exited = t_f.is_some();
        let t_f = t_f.unwrap_or(dt * self.settings.steps_max as f64);
        let first = match (self.reach1, self.reach2) {
            (Some(a), Some(b)) if a <= b => First::Cav,
            (Some(_), Some(_)) => First::Hdv,
            (Some(_), None) => First::Cav,
            (None, Some(_)) => First::Hdv,
            (None, None) => First::None,
        };
        let cost = &self.settings.cost;
        let w = self.last_w;
        let outcome = Outcome {
            t_f,
            energy,
            d_min,
            safe: d_min >= sc.r,
            cost: cost.evaluation(t_f, energy, d_min, sc.r),
            cost_bo: cost.bo(t_f, energy, d_min, sc.r),
            steps,
            exited,
            first,
            elastic_solves: self.elastic,
            failed_solves: self.failed,
            solver_iterations: self.solver_iters,
            estimator_iterations: self.est_iters,
            a_u: w.a_u,
            a_v: w.a_v,
            h_u: w.h_u,
            h_v: w.h_v,
            phi: self.est.phi(),
        };
        Run {
            outcome,
            trajectory: self.trajectory,
        }
    }

    /// The head of step `k`: the estimator update (while the outcome is open, once enough
    /// transitions were seen), the strategy's weights, the state to plan from.
    fn prepare(&mut self, k: usize) -> Next {
        let (sc, settings) = (self.sc, &self.settings);
        if self.tally.t_f.is_none() && self.window.len() >= settings.min_transitions {
            self.est_iters += u64::from(self.est.update(sc, &self.window));
        }
        let w = strategy::weights(
            sc,
            &self.strategy,
            &self.est,
            self.map,
            self.omega2_true,
            settings,
        );
        let x = self.pair.relative(sc);
        Next::Step {
            k,
            req: PlanRequest { x, w },
        }
    }

    /// The rest of step `k` under the plan `sol` of `req`: apply, advance, count. Returns
    /// whether the run is over.
    fn take_step(&mut self, k: usize, req: PlanRequest, sol: &MpcSolution) -> bool {
        let sc = self.sc;
        let dt = sc.dt;
        let PlanRequest { x, w } = req;
        let settled = self.tally.t_f.is_some();
        let pair = self.pair;
        let a1 = pair.cav.clamp_accel(sc, sol.u[0]);
        let a2 = self.human.act(sc, &pair, &x);
        let next = Pair {
            cav: pair.cav.advance(sc, a1),
            hdv: pair.hdv.advance(sc, a2),
        };
        let xn = next.relative(sc);
        let t0 = k as f64 * dt;
        let step = Taken {
            k,
            t0,
            from: pair,
            to: next,
            xn,
            a1,
            exits: next.cav_exited(sc),
        };

        if !settled {
            self.last_w = w;
            match sol.status {
                MpcStatus::Solved => {}
                MpcStatus::Elastic => self.elastic += 1,
                MpcStatus::MaxIterations | MpcStatus::NumericalError => self.failed += 1,
            }
            self.solver_iters += u64::from(sol.iterations);
            // (a strategy without an estimator reads no window)
            if self.est.learns() {
                let sc = self.sc;
                self.window.push(
                    sc,
                    Transition {
                        x,
                        u2: a2,
                        next: xn,
                    },
                );
            }
            if self.reach1.is_none() && xn.d1 >= 0.0 {
                self.reach1 = Some(t0 + crossing_time(dt, x.d1, x.v1, a1, xn.d1, xn.v1, 0.0));
            }
            if self.reach2.is_none() && xn.d2 >= 0.0 {
                self.reach2 = Some(t0 + crossing_time(dt, x.d2, x.v2, a2, xn.d2, xn.v2, 0.0));
            }
            self.books.on_open_step(&mut self.tally, sc, &step);
        }
        self.books.on_step(&mut self.tally, sc, &step);
        if let Some(tr) = self.trajectory.as_mut() {
            tr.rows.push(row(
                k,
                t0,
                &pair,
                a1,
                a2,
                sc,
                &w,
                self.est.phi(),
                Some(sol.status),
                sol.iterations,
            ));
        }
        self.pair = next;
        let hdv_too = self.trajectory.is_some() && self.settings.trajectory_until_hdv_exits;
        self.books.done(&self.tally, sc, &self.pair, hdv_too)
    }
}

#[allow(clippy::too_many_arguments)]
fn row(
    step: usize,
    t: f64,
    pair: &Pair,
    a1: f64,
    a2: f64,
    sc: &Scenario,
    w: &MpcWeights,
    phi: Option<f64>,
    status: Option<MpcStatus>,
    iterations: u32,
) -> TrajectoryRow {
    let Vehicle { p: p1, v: v1 } = pair.cav;
    let Vehicle { p: p2, v: v2 } = pair.hdv;
    TrajectoryRow {
        step,
        t,
        p1,
        v1,
        a1,
        p2,
        v2,
        a2,
        separation: pair.separation(sc),
        a_u: w.a_u,
        a_v: w.a_v,
        h_u: w.h_u,
        h_v: w.h_v,
        phi: phi.unwrap_or(f64::NAN),
        status,
        solver_iterations: iterations,
    }
}
