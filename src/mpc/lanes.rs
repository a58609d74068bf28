//! Four MPCs that plan for four independent closed loops, their interior-point solves side
//! by side across SIMD lanes: a lane whose solve ends gets its loop's next problem while
//! the others go on. Every lane's solution is [`Mpc::step`]'s, bit for bit.
use super::ipm::{Solver, Start};
use super::{Constraints, Mpc, MpcSolution, MpcState, MpcWeights, Problem, SolverKind};
use crate::simd::F4;
use crate::simd::{with_widest, Wide};

/// Lanes of [`MpcLanes`]: one AVX register of `f64`. Eight lanes (two registers) ran
/// slower (docs/performance.md).
const LANES: usize = 4;

/// The MPCs of four closed loops and their shared interior-point solver.
#[derive(Debug)]
pub struct MpcLanes {
    mpcs: Vec<Mpc>,
    solver: Solver<F4>,
    /// The problem and start of each lane's running solve, for its conclusion.
    running: [Option<(Problem, Start)>; LANES],
    /// Requests waiting for the solver to take their constraint rows, with the order in
    /// which they came.
    waiting: [Option<(u64, MpcState, MpcWeights)>; LANES],
    arrivals: u64,
    /// The constraint rows of the running solves (they must share them).
    rows: Option<Constraints>,
}

impl MpcLanes {
    /// Four clones of `proto` (settings, scenario, constraints; no warm start shared).
    pub fn new(proto: &Mpc) -> Self {
        MpcLanes {
            mpcs: vec![proto.clone(); LANES],
            solver: Solver::new(&proto.settings),
            running: [None; LANES],
            waiting: [None; LANES],
            arrivals: 0,
            rows: None,
        }
    }

    /// Number of lanes.
    pub fn lanes(&self) -> usize {
        LANES
    }

    /// The MPC of `lane` (to reset or configure it between runs; not while it plans).
    pub fn mpc(&mut self, lane: usize) -> &mut Mpc {
        &mut self.mpcs[lane]
    }

    /// `Mpc::step` for `lane`: the solution at once when it does not go to the interior-point
    /// method (another solver, or a problem no solver takes), else `None` and the solution
    /// comes from [`MpcLanes::advance`]. A request whose constraint rows differ from the
    /// running solves', or that comes while another one waits, waits until the running
    /// solves have ended (so that lanes of several models take turns instead of one lane
    /// planning alone).
    pub fn submit(&mut self, lane: usize, x: &MpcState, w: &MpcWeights) -> Option<MpcSolution> {
        let mpc = &mut self.mpcs[lane];
        if mpc.settings.solver != SolverKind::Dense {
            let (u0, warm) = mpc.next_start();
            return Some(mpc.solve_internal(x, w, &u0, warm.as_ref()));
        }
        let busy = self.running.iter().any(Option::is_some);
        if busy && (self.rows != Some(mpc.constraints) || self.waiting.iter().any(Option::is_some))
        {
            self.arrivals += 1;
            self.waiting[lane] = Some((self.arrivals, *x, *w));
            return None;
        }
        self.load(lane, x, w)
    }

    /// Starts `lane`'s solve in the solver (its rows become the solver's), or answers at once
    /// a problem no solver takes.
    fn load(&mut self, lane: usize, x: &MpcState, w: &MpcWeights) -> Option<MpcSolution> {
        let mpc = &mut self.mpcs[lane];
        let (u0, warm) = mpc.next_start();
        let p = mpc.problem(x, w);
        if let Some(sol) = mpc.unsolvable(&p) {
            return Some(sol);
        }
        let start = Start {
            u0,
            warm: warm.is_some(),
            mult: warm.unwrap_or_default(),
        };
        self.rows = Some(mpc.constraints);
        let (p, start) = self.running[lane].insert((p, start));
        with_widest(Load(&mut self.solver, lane, p, start));
        None
    }

    /// One interior-point iteration of every running solve; the lanes whose solves ended go
    /// to `ready` with their solutions (Clarabel fallback and status as in `Mpc::step`).
    /// Once no solve runs, the waiting requests with the rows of the one that has waited
    /// longest start (so that every row set gets its turn).
    pub fn advance(&mut self, ready: &mut Vec<(usize, MpcSolution)>) {
        if self.solver.running() {
            with_widest(Iteration(&mut self.solver));
        }
        for (lane, run) in self.running.iter_mut().enumerate() {
            if run.is_none() || self.solver.busy(lane) {
                continue;
            }
            // concluded in place: the problem and start are not copied out first
            if let (Some((p, s)), Some(res)) = (run.as_ref(), self.solver.take(lane)) {
                let warm = s.warm.then_some(&s.mult);
                ready.push((lane, self.mpcs[lane].conclude(p, &s.u0, warm, res)));
            }
            *run = None;
        }
        if self.running.iter().any(Option::is_some) {
            return;
        }
        let oldest = (0..LANES)
            .filter_map(|l| self.waiting[l].map(|(seq, _, _)| (seq, l)))
            .min();
        let Some((_, first)) = oldest else {
            return;
        };
        let rows = self.mpcs[first].constraints;
        for lane in 0..LANES {
            if self.mpcs[lane].constraints != rows {
                continue;
            }
            if let Some((_, x, w)) = self.waiting[lane].take() {
                if let Some(sol) = self.load(lane, &x, &w) {
                    ready.push((lane, sol));
                }
            }
        }
    }
}

/// One iteration of a four-lane solver, compiled per instruction set.
struct Iteration<'a>(&'a mut Solver<F4>);

impl Wide for Iteration<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        self.0.iterate()
    }
}

/// The start of one lane's solve, compiled per instruction set.
struct Load<'a>(&'a mut Solver<F4>, usize, &'a Problem, &'a Start);

impl Wide for Load<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        self.0.load(self.1, self.2, self.3)
    }
}
