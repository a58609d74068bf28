//! What the closed loop asks of the CAV's planner: a plan (the MPC's solution) from the
//! measured state under the weights of the step, warm-started from the previous call, and a
//! reset between runs. The game-theoretic MPC implements it; [`CruisePlanner`] is a simple
//! reference planner for tests and for measuring the loop without the MPC.
use crate::float;
use crate::model::Scenario;
use crate::mpc::{MpcSolution, MpcState, MpcStatus, MpcWeights, NU};

/// The plan a closed loop needs next: from the measured state `x` under the weights `w`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanRequest {
    pub x: MpcState,
    pub w: MpcWeights,
}

/// A receding-horizon planner for the CAV.
pub trait Planner {
    /// Plans from `x` under weights `w`; only `u[0]` (the CAV's first input) is applied.
    fn plan(&mut self, x: &MpcState, w: &MpcWeights) -> MpcSolution;
    /// Forgets any warm start, so that the next run does not depend on the previous one.
    fn reset(&mut self);
    /// Takes the model's options that concern the planner (the MPC's constraints); called
    /// at the start of every run. Planners without such options ignore them.
    fn configure(&mut self, _model: &crate::sim::ModelOptions) {}
    /// Planners for [`crate::sim::LANES`] independent loops at once (the lanes of
    /// `simulate_many`): by default clones planning one request at a time; a planner with a
    /// batched solver overrides it. Every lane's plans must equal what `plan` would give on
    /// that lane alone, bit for bit.
    fn lanes(&self) -> Box<dyn LanePlanners + '_>
    where
        Self: Clone + Sized,
    {
        Box::new(OneByOne(vec![self.clone(); crate::sim::LANES]))
    }
}

/// Planners of several closed loops, one per lane, whose plans may take several
/// [`LanePlanners::advance`] calls (so that the lanes' solves run side by side).
pub trait LanePlanners {
    fn lanes(&self) -> usize;
    /// Forgets lane `lane`'s warm start and takes the model of its next run (as
    /// `Planner::reset` and `Planner::configure`).
    fn start_run(&mut self, lane: usize, model: &crate::sim::ModelOptions);
    /// Starts planning `req` for `lane`: the plan at once, or `None` when it will come from
    /// `advance`.
    fn submit(&mut self, lane: usize, req: &PlanRequest) -> Option<MpcSolution>;
    /// Advances the pending plans and pushes the lanes whose plans are ready to `ready`.
    fn advance(&mut self, ready: &mut Vec<(usize, MpcSolution)>);
}

/// Clones of a planner that plan at once.
struct OneByOne<P>(Vec<P>);

impl<P: Planner> LanePlanners for OneByOne<P> {
    fn lanes(&self) -> usize {
        self.0.len()
    }
    fn start_run(&mut self, lane: usize, model: &crate::sim::ModelOptions) {
        self.0[lane].reset();
        self.0[lane].configure(model);
    }
    fn submit(&mut self, lane: usize, req: &PlanRequest) -> Option<MpcSolution> {
        Some(self.0[lane].plan(&req.x, &req.w))
    }
    fn advance(&mut self, _: &mut Vec<(usize, MpcSolution)>) {}
}

impl<P: Planner + ?Sized> Planner for &mut P {
    fn plan(&mut self, x: &MpcState, w: &MpcWeights) -> MpcSolution {
        (**self).plan(x, w)
    }
    fn reset(&mut self) {
        (**self).reset()
    }
    fn configure(&mut self, model: &crate::sim::ModelOptions) {
        (**self).configure(model)
    }
}

/// Not the experiment's controller: a speed tracker (`u = gain (v_ref - v1)`, clamped) that
/// brakes as hard as allowed when a constant-speed prediction of both vehicles comes closer
/// than `r` within `lookahead` steps while the CAV is still before the conflict. Stateless,
/// deterministic, a few ns per call: used to test the loop and to measure its own cost.
#[derive(Debug, Clone)]
pub struct CruisePlanner {
    pub sc: Scenario,
    pub v_ref: f64,
    pub gain: f64,
    pub lookahead: usize,
}

impl CruisePlanner {
    pub fn new(sc: Scenario) -> Self {
        CruisePlanner {
            sc,
            v_ref: sc.v_max,
            gain: 1.0,
            lookahead: 10,
        }
    }
}

impl Planner for CruisePlanner {
    fn plan(&mut self, x: &MpcState, w: &MpcWeights) -> MpcSolution {
        let sc = &self.sc;
        // A low speed weight tracks a lower speed, so the weights matter to the outcome.
        let v_ref = self.v_ref * (w.a_v / (w.a_v + w.a_u)).clamp(0.2, 1.0);
        let mut u1 = (self.gain * (v_ref - x.v1)).clamp(sc.a_min, sc.a_max);
        let conflict_ahead = x.d1 < 0.0;
        let close = (1..=self.lookahead).any(|k| {
            let t = k as f64 * sc.dt;
            float::hypot(x.d1 + t * x.v1, x.d2 + t * x.v2) < sc.r
        });
        if conflict_ahead && close && x.d2 < 0.0 {
            u1 = sc.a_min;
        }
        // Never plan above v_max (the MPC's speed constraint).
        u1 = u1.min((sc.v_max - x.v1) / sc.dt);
        let mut u = [0.0; NU];
        u[0] = u1;
        MpcSolution {
            u,
            status: MpcStatus::Solved,
            max_violation: 0.0,
            iterations: 1,
        }
    }

    fn reset(&mut self) {}
}

/// The game-theoretic MPC (SPEC sec. 2), warm-started along the run by [`crate::mpc::Mpc::step`].
impl Planner for crate::mpc::Mpc {
    fn plan(&mut self, x: &MpcState, w: &MpcWeights) -> MpcSolution {
        self.step(x, w)
    }
    /// The lanes' solves run side by side across SIMD lanes ([`crate::mpc::MpcLanes`]).
    fn lanes(&self) -> Box<dyn LanePlanners + '_> {
        Box::new(crate::mpc::MpcLanes::new(self))
    }
    fn reset(&mut self) {
        crate::mpc::Mpc::reset(self)
    }
    fn configure(&mut self, model: &crate::sim::ModelOptions) {
        self.set_constraints(crate::mpc::Constraints::of(&model.mpc));
    }
}

impl LanePlanners for crate::mpc::MpcLanes {
    fn lanes(&self) -> usize {
        crate::mpc::MpcLanes::lanes(self)
    }
    fn start_run(&mut self, lane: usize, model: &crate::sim::ModelOptions) {
        let mpc = self.mpc(lane);
        Planner::reset(mpc);
        Planner::configure(mpc, model);
    }
    fn submit(&mut self, lane: usize, req: &PlanRequest) -> Option<MpcSolution> {
        crate::mpc::MpcLanes::submit(self, lane, &req.x, &req.w)
    }
    fn advance(&mut self, ready: &mut Vec<(usize, MpcSolution)>) {
        crate::mpc::MpcLanes::advance(self, ready)
    }
}
