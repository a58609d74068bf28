//! MPCs that plan for independent closed loops, their interior-point solves side by side
//! across SIMD lanes: a lane whose solve ends gets its loop's next problem while the others
//! go on. Every lane's solution is [`Mpc::step`]'s, bit for bit, at either width.
use super::ipm::{IpmResult, Solver, Start};
use super::SolverKind;
use super::{after_cold_retry, Constraints, Mpc, MpcSolution, MpcState, MpcWeights, Problem};
use crate::simd::{eight_lanes, with_avx512, with_widest, Lane, Wide, F4, F8};

/// Most lanes of [`MpcLanes`].
const MAX_LANES: usize = 8;

/// The shared solver at one of its widths: four lanes (one AVX register of `f64`), or eight
/// (one AVX-512 register) where [`eight_lanes`] says so. Eight lanes in two AVX registers ran
/// slower than four (docs/performance.md).
#[derive(Debug)]
enum Lanes {
    Four(Box<Solver<F4>>),
    Eight(Box<Solver<F8>>),
}

impl Lanes {
    fn running(&self) -> bool {
        match self {
            Lanes::Four(s) => s.running(),
            Lanes::Eight(s) => s.running(),
        }
    }

    fn busy(&self, lane: usize) -> bool {
        match self {
            Lanes::Four(s) => s.busy(lane),
            Lanes::Eight(s) => s.busy(lane),
        }
    }

    fn take(&mut self, lane: usize) -> Option<IpmResult> {
        match self {
            Lanes::Four(s) => s.take(lane),
            Lanes::Eight(s) => s.take(lane),
        }
    }

    /// Starts solving `p` from `start` in the free `lane`.
    fn load(&mut self, lane: usize, p: &Problem, start: &Start) {
        match self {
            Lanes::Four(s) => with_widest(Load(s, lane, p, start)),
            Lanes::Eight(s) => with_avx512(Load(s, lane, p, start)),
        }
    }
}

/// The MPCs of several closed loops and their shared interior-point solver.
#[derive(Debug)]
pub struct MpcLanes {
    mpcs: Vec<Mpc>,
    solver: Lanes,
    /// The problem and start of each lane's running solve, for its conclusion.
    running: [Option<(Problem, Start)>; MAX_LANES],
    /// The result of each lane's warm solve while its cold retry runs.
    warm_ended: [Option<IpmResult>; MAX_LANES],
    /// Requests waiting for the solver to take their constraint rows, with the order in
    /// which they came.
    waiting: [Option<(u64, MpcState, MpcWeights)>; MAX_LANES],
    arrivals: u64,
    /// The constraint rows of the running solves (they must share them).
    rows: Option<Constraints>,
}

impl MpcLanes {
    /// Clones of `proto` (settings, scenario, constraints; no warm start shared), one per lane
    /// of the widest solver this CPU and build run well (8 with AVX-512, else 4).
    pub fn new(proto: &Mpc) -> Self {
        Self::with_lanes(proto, eight_lanes())
    }

    /// The lanes [`MpcLanes::new`] gives on this CPU with this build: 8 or 4.
    pub fn widest() -> usize {
        if eight_lanes() {
            8
        } else {
            4
        }
    }

    /// [`MpcLanes::new`] with eight lanes or with four, whatever the CPU (eight run in two AVX
    /// registers where AVX-512 is missing): for the tests of both widths.
    pub(crate) fn with_lanes(proto: &Mpc, eight: bool) -> Self {
        let (solver, n) = if eight {
            (Lanes::Eight(Box::new(Solver::new(&proto.settings))), 8)
        } else {
            (Lanes::Four(Box::new(Solver::new(&proto.settings))), 4)
        };
        MpcLanes {
            mpcs: vec![proto.clone(); n],
            solver,
            running: [None; MAX_LANES],
            warm_ended: [None; MAX_LANES],
            waiting: [None; MAX_LANES],
            arrivals: 0,
            rows: None,
        }
    }

    /// Number of lanes.
    pub fn lanes(&self) -> usize {
        self.mpcs.len()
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
        self.rows = Some(mpc.constraints);
        let (p, start) = self.running[lane].insert((p, Start::new(&u0, warm.as_ref())));
        self.solver.load(lane, p, start);
        None
    }

    /// One interior-point iteration of every running solve; the lanes whose solves ended go
    /// to `ready` with their solutions (Clarabel fallback and status as in `Mpc::step`).
    /// Once no solve runs, the waiting requests with the rows of the one that has waited
    /// longest start (so that every row set gets its turn).
    pub fn advance(&mut self, ready: &mut Vec<(usize, MpcSolution)>) {
        if self.solver.running() {
            match &mut self.solver {
                Lanes::Four(s) => with_widest(Iteration(s)),
                Lanes::Eight(s) => with_avx512(Iteration(s)),
            }
        }
        let n = self.mpcs.len();
        for (lane, run) in self.running[..n].iter_mut().enumerate() {
            if run.is_none() || self.solver.busy(lane) {
                continue;
            }
            // concluded in place: the problem and start are not copied out first
            if let (Some((p, s)), Some(res)) = (run.as_ref(), self.solver.take(lane)) {
                let mpc = &mut self.mpcs[lane];
                let res = match self.warm_ended[lane].take() {
                    Some(warm) => after_cold_retry(warm, res),
                    None if mpc.retries_cold(s, &res) => {
                        // the cold retry in the same lane, as `Mpc::step` runs it alone
                        self.warm_ended[lane] = Some(res);
                        self.solver.load(lane, p, &Start::COLD);
                        continue;
                    }
                    None => res,
                };
                ready.push((lane, mpc.conclude(p, s, res)));
            }
            *run = None;
        }
        if self.running.iter().any(Option::is_some) {
            return;
        }
        let oldest = (0..self.lanes())
            .filter_map(|l| self.waiting[l].map(|(seq, _, _)| (seq, l)))
            .min();
        let Some((_, first)) = oldest else {
            return;
        };
        let rows = self.mpcs[first].constraints;
        for lane in 0..self.lanes() {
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

/// One iteration of the solver, compiled per instruction set.
struct Iteration<'a, L: Lane>(&'a mut Solver<L>);

impl<L: Lane> Wide for Iteration<'_, L> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        self.0.iterate()
    }
}

/// The start of one lane's solve, compiled per instruction set.
struct Load<'a, L: Lane>(&'a mut Solver<L>, usize, &'a Problem, &'a Start);

impl<L: Lane> Wide for Load<'_, L> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        self.0.load(self.1, self.2, self.3)
    }
}
