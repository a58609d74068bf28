//! The closed loop of SPEC sec. 6 over a strategy and a planner: [`simulate`] drives one
//! [`ClosedLoop`] with one planner (the reference path), [`simulate_many`] drives a batch
//! on lanes, one loop in flight per lane, so that a planner with a batched solver plans
//! several loops at once.
//!
//! Per step `k` (state `x_k` at `t = k T`): update the estimator once `min_transitions`
//! transitions have been seen (until the CAV has left), pick the strategy's weights, plan,
//! apply the clamped `u_{1,0}` to the CAV and the human's clamped best response (true
//! weights) to the HDV, advance both, record the transition. Fuel is integrated exactly over
//! the step just taken, the exit step up to the interpolated exit time
//! `t_f = (k+1) T - (p1' - length1) / v1'`; D_min runs over the states up to the exit.
//! The stepping itself is [`super::stepping`].
use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;

use super::map::WeightMap;
use super::outcome::Outcome;
use super::planner::{LanePlanners, Planner};
use super::settings::{InitialState, SimSettings};
pub use super::stepping::ClosedLoop;
use super::strategy::Strategy;
use crate::model::cost::RangeError;
use crate::model::Scenario;

/// A run that cannot start.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("invalid input: {0}")]
    Invalid(#[from] RangeError),
    #[error("strategy `{0}` needs a weight map")]
    MissingMap(&'static str),
}

/// The outcome of a run and, if asked for, its trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    pub outcome: Outcome,
    pub trajectory: Option<super::outcome::Trajectory>,
}

/// Runs one closed loop (SPEC sec. 6). `omega2_true` are the human's true `(h_u, h_v)` (its
/// `s` is the scenario's). `map` is required by `bayopt` and ignored otherwise. The planner
/// is reset first, so a run depends only on its arguments.
pub fn simulate<P: Planner + ?Sized>(
    sc: &Scenario,
    planner: &mut P,
    strategy: &Strategy,
    map: Option<&dyn WeightMap>,
    x0: &InitialState,
    omega2_true: [f64; 2],
    settings: &SimSettings,
) -> Result<Run, SimError> {
    let mut lp = ClosedLoop::start(sc, strategy, map, x0, omega2_true, settings)?;
    planner.reset();
    planner.configure(&settings.model);
    while let Some(r) = lp.request() {
        let sol = planner.plan(&r.x, &r.w);
        lp.deliver(sol);
    }
    Ok(lp.finish())
}

/// A batch on the one-loop path: [`simulate`] job after job with one planner, on the
/// calling thread (the reference that [`simulate_many`] equals, bit for bit).
pub fn simulate_each<P: Planner + ?Sized>(
    sc: &Scenario,
    planner: &mut P,
    map: Option<&dyn WeightMap>,
    jobs: &[Job],
) -> Vec<Result<Run, SimError>> {
    jobs.iter()
        .map(|j| {
            simulate(
                sc,
                planner,
                &j.strategy,
                map,
                &j.x0,
                j.omega2_true,
                &j.settings,
            )
        })
        .collect()
}

/// One run of a batch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Job {
    pub strategy: Strategy,
    pub x0: InitialState,
    pub omega2_true: [f64; 2],
    pub settings: SimSettings,
}

/// Lanes of a driver of [`simulate_many`] for planners without lanes of their own (the
/// default [`Planner::lanes`]): loops in flight per thread.
pub const LANES: usize = 4;

/// Runs a batch in parallel on the current rayon pool: one lane driver per thread, each with
/// its own [`Planner::lanes`] (one loop in flight per lane), takes jobs from one shared queue
/// (so that lanes stay full until the batch runs out). The result order is the input order and,
/// as every run resets its planner, no result depends on the thread count or on which lane
/// ran it: each equals [`simulate`]'s.
pub fn simulate_many<P: Planner + Clone + Send + Sync>(
    sc: &Scenario,
    planner: &P,
    map: Option<&dyn WeightMap>,
    jobs: &[Job],
) -> Vec<Result<Run, SimError>> {
    let queue = AtomicUsize::new(0);
    let drivers = rayon::current_num_threads()
        .min(jobs.len().div_ceil(LANES))
        .max(1);
    let parts: Vec<Vec<(usize, Result<Run, SimError>)>> = (0..drivers)
        .into_par_iter()
        .map(|_| run_lanes(sc, planner, map, jobs, &queue))
        .collect();
    let mut results: Vec<Option<Result<Run, SimError>>> = vec![None; jobs.len()];
    for (i, r) in parts.into_iter().flatten() {
        results[i] = Some(r);
    }
    results
        .into_iter()
        .map(|r| r.expect("the queue hands out every job once"))
        .collect()
}

/// Runs jobs from `queue` on the lanes of `proto`'s [`Planner::lanes`], one live loop per
/// lane, until the queue is empty. A lane submits its loop's request; a plan that is not
/// ready at once comes from a later `advance`, which advances every lane's pending plan
/// together. A lane whose loop ended stores its run and takes the next job.
fn run_lanes<P: Planner + Clone>(
    sc: &Scenario,
    proto: &P,
    map: Option<&dyn WeightMap>,
    jobs: &[Job],
    queue: &AtomicUsize,
) -> Vec<(usize, Result<Run, SimError>)> {
    let mut planners = proto.lanes();
    let mut results = Vec::new();
    if planners.lanes() == 0 {
        // a lane set without lanes: the jobs one after the other on a clone
        let mut p = proto.clone();
        loop {
            let i = queue.fetch_add(1, Ordering::Relaxed);
            let Some(j) = jobs.get(i) else {
                return results;
            };
            let run = simulate_each(sc, &mut p, map, std::slice::from_ref(j));
            results.extend(run.into_iter().map(|r| (i, r)));
        }
    }
    let mut lanes: Vec<Option<(usize, ClosedLoop<'_>)>> =
        (0..planners.lanes()).map(|_| None).collect();
    let mut ready = Vec::with_capacity(lanes.len());
    for l in 0..lanes.len() {
        lanes[l] = admit(sc, map, jobs, queue, &mut results, planners.as_mut(), l);
        drive(
            sc,
            map,
            jobs,
            queue,
            &mut results,
            planners.as_mut(),
            &mut lanes,
            l,
        );
    }
    while lanes.iter().any(Option::is_some) {
        ready.clear();
        planners.advance(&mut ready);
        for &(l, sol) in &ready {
            if let Some((_, lp)) = lanes[l].as_mut() {
                lp.deliver(sol);
            }
            drive(
                sc,
                map,
                jobs,
                queue,
                &mut results,
                planners.as_mut(),
                &mut lanes,
                l,
            );
        }
    }
    results
}

/// Moves lane `l` on until its plan is pending: submits its loop's request and delivers
/// plans that are ready at once; a loop that ended stores its run and the lane takes the
/// next job (the lane is empty once the queue is).
#[allow(clippy::too_many_arguments)]
fn drive<'a>(
    sc: &'a Scenario,
    map: Option<&'a dyn WeightMap>,
    jobs: &[Job],
    queue: &AtomicUsize,
    results: &mut Vec<(usize, Result<Run, SimError>)>,
    planners: &mut dyn LanePlanners,
    lanes: &mut [Option<(usize, ClosedLoop<'a>)>],
    l: usize,
) {
    while let Some((i, lp)) = lanes[l].as_mut() {
        match lp.request() {
            Some(req) => match planners.submit(l, &req) {
                Some(sol) => lp.deliver(sol),
                None => return,
            },
            None => {
                let i = *i;
                if let Some((_, lp)) = lanes[l].take() {
                    results.push((i, Ok(lp.finish())));
                }
                lanes[l] = admit(sc, map, jobs, queue, results, planners, l);
            }
        }
    }
}

/// Starts the next job from `queue` on lane `l`, with its planner reset and configured for
/// it, as [`simulate`] does; jobs that cannot start store their error.
fn admit<'a>(
    sc: &'a Scenario,
    map: Option<&'a dyn WeightMap>,
    jobs: &[Job],
    queue: &AtomicUsize,
    results: &mut Vec<(usize, Result<Run, SimError>)>,
    planners: &mut dyn LanePlanners,
    l: usize,
) -> Option<(usize, ClosedLoop<'a>)> {
    loop {
        let i = queue.fetch_add(1, Ordering::Relaxed);
        let job = jobs.get(i)?;
        match ClosedLoop::start(
            sc,
            &job.strategy,
            map,
            &job.x0,
            job.omega2_true,
            &job.settings,
        ) {
            Err(e) => results.push((i, Err(e))),
            Ok(lp) => {
                planners.start_run(l, &job.settings.model);
                return Some((i, lp));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::float;
    use crate::hdv::{self, HumanWeights};
    use crate::mpc::{MpcSolution, MpcState, MpcStatus, MpcWeights, NU};
    use crate::sim::outcome::First;
    use crate::sim::planner::CruisePlanner;
    use crate::sim::PlanRequest;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// `simulate_many` on a pool of `threads` threads.
    fn many_on<P: Planner + Clone + Send + Sync>(
        threads: usize,
        sc: &Scenario,
        planner: &P,
        map: &dyn WeightMap,
        jobs: &[Job],
    ) -> Vec<Result<Run, SimError>> {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| simulate_many(sc, planner, Some(map), jobs))
    }

    fn linear_map(x: [f64; 2]) -> [f64; 2] {
        [0.2 * x[0] - 0.1 * x[1], 0.5 + 0.1 * x[1]]
    }

    fn random_job(rng: &mut ChaCha8Rng, i: usize) -> Job {
        let lw = |rng: &mut ChaCha8Rng| float::pow(10f64, rng.random_range(-2.0..2.0));
        let strategy = match i % 4 {
            0 => Strategy::Known {
                omega1: [lw(rng), lw(rng)],
            },
            1 => Strategy::Bayopt,
            2 => Strategy::Svo,
            _ => Strategy::Fixed {
                omega1: [lw(rng), lw(rng)],
                hdv: crate::sim::HdvBelief::Irl,
            },
        };
        let x0 = if i.is_multiple_of(2) {
            InitialState {
                p1: rng.random_range(0.0..10.0),
                v1: rng.random_range(0.0..10.0),
                p2: rng.random_range(0.0..10.0),
                v2: rng.random_range(0.0..10.0),
            }
        } else {
            InitialState {
                p1: 0.0,
                v1: 10.0,
                p2: rng.random_range(-10.0..10.0),
                v2: rng.random_range(5.0..12.0),
            }
        };
        let settings = SimSettings {
            steps_max: if i.is_multiple_of(3) { 40 } else { 300 },
            ..SimSettings::default()
        };
        Job {
            strategy,
            x0,
            omega2_true: [lw(rng), lw(rng)],
            settings,
        }
    }

    /// Checks one run against its own trajectory, recomputing everything independently:
    /// dynamics, bounds, D_min, exit time, fuel by quadrature.
    fn check_invariants(sc: &Scenario, job: &Job, run: &Run) {
        let o = &run.outcome;
        let tr = run.trajectory.as_ref().unwrap();
        let rows = &tr.rows;
        let dt = sc.dt;
        assert!(o.steps >= 1 && o.steps <= job.settings.steps_max);
        assert!(
            rows.len() > o.steps,
            "rows for every step plus the final state"
        );
        for w in rows.windows(2) {
            let (r, n) = (&w[0], &w[1]);
            assert!(
                r.a1 >= sc.a_min - 1e-12 && r.a1 <= sc.a_max + 1e-12,
                "a1 {}",
                r.a1
            );
            assert!(
                r.a2 >= sc.a_min - 1e-12 && r.a2 <= sc.a_max + 1e-12,
                "a2 {}",
                r.a2
            );
            assert!(n.v1 >= 0.0 && n.v2 >= 0.0);
            assert!((n.p1 - (r.p1 + dt * r.v1 + 0.5 * dt * dt * r.a1)).abs() < 1e-9);
            assert!((n.v2 - (r.v2 + dt * r.a2)).abs() < 1e-9);
            assert!((n.t - r.t - dt).abs() < 1e-9);
        }
        // D_min over the states up to the settling step.
        let d_min = rows[..=o.steps]
            .iter()
            .map(|r| r.separation)
            .fold(f64::INFINITY, f64::min);
        assert!((d_min - o.d_min).abs() < 1e-12);
        assert_eq!(o.safe, o.d_min >= sc.r);
        // Exit: strictly past the end at the settling step and not before.
        let exit_row = &rows[o.steps];
        assert_eq!(o.exited, exit_row.p1 > sc.length1);
        assert!(rows[..o.steps].iter().all(|r| r.p1 <= sc.length1));
        let mut fuel = 0.0;
        let n_quad = 400;
        for r in &rows[..o.steps] {
            let until = if o.exited && r.step + 1 == o.steps {
                o.t_f - r.t
            } else {
                dt
            };
            let h = until / n_quad as f64;
            let f = |t: f64| crate::model::fuel::rate(r.v1 + r.a1 * t, r.a1);
            let mut s = f(0.0) + f(until);
            for i in 1..n_quad {
                s += if i % 2 == 1 { 4.0 } else { 2.0 } * f(i as f64 * h);
            }
            fuel += s * h / 3.0;
        }
        assert!(
            (fuel - o.energy).abs() < 1e-9 * (1.0 + fuel),
            "fuel {fuel} vs {}",
            o.energy
        );
        if o.exited {
            let last = &rows[o.steps - 1];
            let tau = o.t_f - last.t;
            assert!(
                (-1e-12..=dt + 1e-12).contains(&tau),
                "t_f inside the exit step"
            );
            // The exact position at t_f is at the zone's end, up to the interpolation error.
            let p_at = last.p1 + last.v1 * tau + 0.5 * last.a1 * tau * tau;
            assert!(
                (p_at - sc.length1).abs() <= 0.5 * last.a1.abs() * dt * dt + 1e-9,
                "p(t_f) = {p_at}"
            );
        } else {
            assert_eq!(o.t_f, dt * job.settings.steps_max as f64);
            assert_eq!(o.steps, job.settings.steps_max);
        }
        let w = job.settings.cost;
        assert_eq!(
            o.cost,
            o.t_f + o.energy + if o.safe { 0.0 } else { w.lambda }
        );
        // Estimators start at the third step: the first two steps use the initial estimate.
        if matches!(job.strategy, Strategy::Bayopt | Strategy::Fixed { .. }) {
            assert_eq!((rows[0].h_u, rows[0].h_v), (1.0, 1.0));
            assert_eq!((rows[1].h_u, rows[1].h_v), (1.0, 1.0));
        }
        if let Strategy::Known { omega1 } = job.strategy {
            assert!(rows
                .iter()
                .all(|r| [r.a_u, r.a_v] == omega1 && [r.h_u, r.h_v] == job.omega2_true));
        }
        if job.strategy == Strategy::Svo {
            assert!(rows
                .iter()
                .all(|r| (r.h_u * r.a_u - 0.7).abs() < 1e-9 && r.h_u == r.h_v));
        }
    }

    #[test]
    fn closed_loop_invariants_on_random_runs() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let map = linear_map;
        let mut planner = CruisePlanner::new(sc);
        let (mut exited, mut unsafe_runs, mut firsts) = (0, 0, [0; 3]);
        for i in 0..400 {
            let mut job = random_job(&mut rng, i);
            job.settings.record_trajectory = true;
            let run = simulate(
                &sc,
                &mut planner,
                &job.strategy,
                Some(&map),
                &job.x0,
                job.omega2_true,
                &job.settings,
            )
            .unwrap();
            check_invariants(&sc, &job, &run);
            // Recording (and simulating on until the HDV leaves) changes no outcome.
            let plain = SimSettings {
                record_trajectory: false,
                ..job.settings
            };
            let again = simulate(
                &sc,
                &mut planner,
                &job.strategy,
                Some(&map),
                &job.x0,
                job.omega2_true,
                &plain,
            )
            .unwrap();
            assert_eq!(again.outcome, run.outcome);
            assert!(again.trajectory.is_none());
            exited += usize::from(run.outcome.exited);
            unsafe_runs += usize::from(!run.outcome.safe);
            firsts[run.outcome.first as usize] += 1;
        }
        // The sample exercises both exits and timeouts, both crossing orders.
        assert!(exited > 100 && exited < 400, "{exited}");
        assert!(firsts[0] > 0 && firsts[1] > 0, "{firsts:?} {unsafe_runs}");
    }

    /// A planner whose lane set has no lane.
    #[derive(Clone)]
    struct Laneless(CruisePlanner);

    struct NoLanes;

    impl LanePlanners for NoLanes {
        fn lanes(&self) -> usize {
            0
        }
        fn start_run(&mut self, _: usize, _: &crate::sim::ModelOptions) {
            unreachable!("no lane to start")
        }
        fn submit(&mut self, _: usize, _: &PlanRequest) -> Option<MpcSolution> {
            unreachable!("no lane to plan")
        }
        fn advance(&mut self, _: &mut Vec<(usize, MpcSolution)>) {
            unreachable!("no lane to advance")
        }
    }

    impl Planner for Laneless {
        fn plan(&mut self, x: &MpcState, w: &MpcWeights) -> MpcSolution {
            self.0.plan(x, w)
        }
        fn reset(&mut self) {
            self.0.reset()
        }
        fn lanes(&self) -> Box<dyn LanePlanners + '_> {
            Box::new(NoLanes)
        }
    }

    #[test]
    fn a_lane_set_without_lanes_runs_the_jobs_one_by_one() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let jobs: Vec<Job> = (0..24).map(|i| random_job(&mut rng, i)).collect();
        let map = linear_map;
        let planner = Laneless(CruisePlanner::new(sc));
        let many = many_on(2, &sc, &planner, &map, &jobs);
        assert_eq!(
            many,
            simulate_each(&sc, &mut planner.0.clone(), Some(&map), &jobs)
        );
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let jobs: Vec<Job> = (0..64).map(|i| random_job(&mut rng, i)).collect();
        let map = linear_map;
        let planner = CruisePlanner::new(sc);
        let run_in = |threads| many_on(threads, &sc, &planner, &map, &jobs);
        let one = run_in(1);
        let two = run_in(2);
        assert_eq!(one, two);
        // And the batch equals the runs one by one.
        let mut p = planner.clone();
        for (job, r) in jobs.iter().zip(&one) {
            let single = simulate(
                &sc,
                &mut p,
                &job.strategy,
                Some(&map),
                &job.x0,
                job.omega2_true,
                &job.settings,
            );
            assert_eq!(&single, r);
        }
    }

    #[test]
    fn closed_loop_invariants_with_the_mpc() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let map = linear_map;
        let mut mpc = crate::mpc::Mpc::new(sc, crate::mpc::MpcSettings::default());
        let mut exited = 0;
        for i in 0..24 {
            let mut job = random_job(&mut rng, i);
            job.settings.record_trajectory = true;
            let run = simulate(
                &sc,
                &mut mpc,
                &job.strategy,
                Some(&map),
                &job.x0,
                job.omega2_true,
                &job.settings,
            )
            .unwrap();
            check_invariants(&sc, &job, &run);
            // The MPC keeps the CAV's next speed within v_max whenever it solved the hard problem.
            for w in run.trajectory.as_ref().unwrap().rows.windows(2) {
                if w[0].status == Some(MpcStatus::Solved) {
                    assert!(w[1].v1 <= sc.v_max + 1e-6, "v1 = {}", w[1].v1);
                }
            }
            exited += usize::from(run.outcome.exited);
            let plain = SimSettings {
                record_trajectory: false,
                ..job.settings
            };
            let again = simulate(
                &sc,
                &mut mpc,
                &job.strategy,
                Some(&map),
                &job.x0,
                job.omega2_true,
                &plain,
            )
            .unwrap();
            assert_eq!(
                again.outcome, run.outcome,
                "a run does not depend on the previous one"
            );
        }
        assert!(exited > 0);
        // Thread count: a pool of 1 and of 2 give the same results with the MPC too.
        let jobs: Vec<Job> = (0..12).map(|i| random_job(&mut rng, i)).collect();
        let proto = crate::mpc::Mpc::new(sc, crate::mpc::MpcSettings::default());
        let run_in = |threads| many_on(threads, &sc, &proto, &map, &jobs);
        assert_eq!(run_in(1), run_in(2));
    }

    /// A planner with memory: its answer drifts with the number of calls since `reset`.
    #[derive(Clone)]
    struct Drifting(u32);
    impl Planner for Drifting {
        fn plan(&mut self, _x: &MpcState, _w: &MpcWeights) -> MpcSolution {
            self.0 += 1;
            let mut u = [0.0; NU];
            u[0] = (self.0 as f64 * 0.01).min(2.0);
            let status = if self.0.is_multiple_of(7) {
                MpcStatus::Elastic
            } else if self.0.is_multiple_of(11) {
                MpcStatus::MaxIterations
            } else {
                MpcStatus::Solved
            };
            MpcSolution {
                u,
                status,
                max_violation: 0.0,
                iterations: 2,
            }
        }
        fn reset(&mut self) {
            self.0 = 0;
        }
    }

    #[test]
    fn map_ablations_read_each_weight_at_the_estimate_or_at_the_truth() {
        use crate::sim::{HdvBelief, MapInput::*};
        let sc = Scenario::default();
        let map = linear_map;
        // linear_map by hand, with the map's input clamp to [-2, 2].
        let by_hand = |w: [f64; 2]| {
            let l = w.map(|x| float::log10(x).clamp(-2.0, 2.0));
            [
                float::pow(10f64, 0.2 * l[0] - 0.1 * l[1]),
                float::pow(10f64, 0.5 + 0.1 * l[1]),
            ]
        };
        let mut mpc = crate::mpc::Mpc::new(sc, crate::mpc::MpcSettings::default());
        let settings = SimSettings {
            steps_max: 200,
            record_trajectory: true,
            ..SimSettings::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let mut estimate_differs = 0;
        for _ in 0..6 {
            let x0 = InitialState {
                p1: 0.0,
                v1: 10.0,
                p2: rng.random_range(-10.0..10.0),
                v2: rng.random_range(5.0..12.0),
            };
            // Some true weights lie outside the map's input box, so that the clamp matters.
            let truth = [(); 2].map(|_| float::pow(10f64, rng.random_range(-3.0..3.0)));
            let mut run = |st: Strategy| {
                simulate(&sc, &mut mpc, &st, Some(&map), &x0, truth, &settings).unwrap()
            };
            let rows = |r: &Run| r.trajectory.clone().unwrap().rows;
            // Runs compared whole; Debug text because trajectories hold NaN (phi, last inputs).
            let same = |a: Run, b: Run| assert_eq!(format!("{a:?}"), format!("{b:?}"));
            let map_at = |a_u, a_v| Strategy::MapAt { a_u, a_v };
            same(run(map_at(Estimate, Estimate)), run(Strategy::Bayopt));
            let at_truth = by_hand(truth);
            same(
                run(map_at(Truth, Truth)),
                run(Strategy::Fixed {
                    omega1: at_truth,
                    hdv: HdvBelief::Irl,
                }),
            );
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b;
            for r in rows(&run(map_at(Truth, Estimate))) {
                let at_est = by_hand([r.h_u, r.h_v]);
                assert!(r.a_u == at_truth[0] && close(r.a_v, at_est[1]), "{r:?}");
                estimate_differs += usize::from(!close(at_est[1], at_truth[1]));
            }
            for r in rows(&run(map_at(Estimate, Truth))) {
                let at_est = by_hand([r.h_u, r.h_v]);
                assert!(close(r.a_u, at_est[0]) && r.a_v == at_truth[1], "{r:?}");
            }
        }
        // The two inputs differ in most steps, so the checks above tell them apart.
        assert!(estimate_differs > 100, "{estimate_differs}");
    }

    #[test]
    fn runs_reset_the_planner_and_count_solver_statuses() {
        let sc = Scenario::default();
        let x0 = InitialState {
            p1: 0.0,
            v1: 10.0,
            p2: -40.0,
            v2: 5.0,
        };
        let s = SimSettings::default();
        let strategy = Strategy::Known { omega1: [1.0, 1.0] };
        let mut p = Drifting(0);
        let a = simulate(&sc, &mut p, &strategy, None, &x0, [1.0, 1.0], &s).unwrap();
        let b = simulate(&sc, &mut p, &strategy, None, &x0, [1.0, 1.0], &s).unwrap();
        assert_eq!(a, b);
        let o = a.outcome;
        assert!(o.exited);
        assert_eq!(o.elastic_solves as usize, o.steps / 7);
        assert_eq!(
            o.failed_solves as usize,
            (1..=o.steps)
                .filter(|k| k.is_multiple_of(11) && !k.is_multiple_of(7))
                .count()
        );
        assert_eq!(o.solver_iterations, 2 * o.steps as u64);
        assert_eq!(o.first, First::Cav);
    }

    #[test]
    fn a_known_crossing_by_hand() {
        // CAV at 10 m/s never brakes (stopped HDV far away): exits at (98.6 - 0)/10 = 9.86 s
        // at constant speed, fuel = 9.86 s * rate(10, 0).
        let sc = Scenario::default();
        let x0 = InitialState {
            p1: 0.0,
            v1: 10.0,
            p2: -500.0,
            v2: 0.0,
        };
        struct Coast;
        impl Planner for Coast {
            fn plan(&mut self, _: &MpcState, _: &MpcWeights) -> MpcSolution {
                MpcSolution {
                    u: [0.0; NU],
                    status: MpcStatus::Solved,
                    max_violation: 0.0,
                    iterations: 1,
                }
            }
            fn reset(&mut self) {}
        }
        // A human that prefers standing still (huge u weight, no speed weight): stays at 0.
        let run = simulate(
            &sc,
            &mut Coast,
            &Strategy::Known { omega1: [1.0, 1.0] },
            None,
            &x0,
            [1e6, 1e-6],
            &SimSettings::default(),
        )
        .unwrap();
        let o = run.outcome;
        assert!((o.t_f - 9.86).abs() < 1e-9, "{}", o.t_f);
        assert_eq!(o.steps, 50);
        assert!((o.energy - 9.86 * crate::model::fuel::rate(10.0, 0.0)).abs() < 1e-9);
        assert_eq!(o.first, First::Cav);
        let d0 = float::hypot(50.0f64, 554.8);
        assert!(o.d_min < d0 && o.d_min > 500.0);
    }

    /// The authors' HDV perception by hand: with the CAV at its entry (d1 = -50 m) the human
    /// answers as if the CAV were at -54.8 m, and the MPC and the transitions keep -50 m.
    #[test]
    fn the_human_measures_the_cav_from_its_own_conflict_point_under_the_authors_model() {
        use crate::hdv::Perception;
        let sc = Scenario::default();
        let x0 = InitialState {
            p1: 0.0,
            v1: 10.0,
            p2: 5.0,
            v2: 9.0,
        };
        let truth = HumanWeights {
            h_u: 0.3,
            h_v: 0.05,
            s: sc.s,
        };
        let mut settings = SimSettings {
            record_trajectory: true,
            ..SimSettings::default()
        };
        settings.model.human.perception = Perception::HdvConflict;
        let mut planner = CruisePlanner::new(sc);
        let strategy = Strategy::Known { omega1: [1.0, 1.0] };
        let run = simulate(
            &sc,
            &mut planner,
            &strategy,
            None,
            &x0,
            [0.3, 0.05],
            &settings,
        )
        .unwrap();
        let row = run.trajectory.unwrap().rows[0];
        let true_x = MpcState {
            d1: -50.0,
            v1: 10.0,
            d2: 5.0 - 54.8,
            v2: 9.0,
        };
        let seen = MpcState {
            d1: -54.8,
            ..true_x
        };
        assert_eq!(row.a2, hdv::respond(&sc, &seen, &truth));
        assert_ne!(row.a2, hdv::respond(&sc, &true_x, &truth));
    }

    /// The authors' accounting, recomputed from the trajectory: fuel = one step at u = 0 from
    /// v0, then a right Riemann sum from each post-step speed; the run goes on until both
    /// vehicles left; D_min over the post-step states; t_f interpolated as in SPEC.
    #[test]
    fn authors_accounting_recomputed_from_the_trajectory() {
        use crate::model::fuel;
        use crate::sim::Accounting;
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut planner = CruisePlanner::new(sc);
        let mut longer = 0;
        for i in 0..40 {
            let job = random_job(&mut rng, i);
            let mut settings = SimSettings {
                record_trajectory: true,
                ..job.settings
            };
            settings.model.accounting = Accounting::Authors;
            let run = simulate(
                &sc,
                &mut planner,
                &job.strategy,
                Some(&linear_map),
                &job.x0,
                job.omega2_true,
                &settings,
            )
            .unwrap();
            let rows = run.trajectory.unwrap().rows;
            let o = run.outcome;
            let n = rows.len() - 1; // steps taken
            assert_eq!(o.steps, n);
            let last = rows[n];
            let both_left = last.p1 > sc.length1 && last.p2 > sc.length2;
            assert!(
                both_left || n == settings.steps_max,
                "run {i} stopped early"
            );
            let before = rows[n.saturating_sub(1)];
            assert!(n == 0 || !(before.p1 > sc.length1 && before.p2 > sc.length2));
            let mut energy = fuel::right_riemann(rows[0].v1, 0.0, sc.dt);
            let mut d_min = f64::INFINITY;
            for k in 0..n {
                energy += fuel::right_riemann(rows[k + 1].v1, rows[k].a1, sc.dt);
                d_min = d_min.min(rows[k + 1].separation);
            }
            assert!((o.energy - energy).abs() <= 1e-12 * energy, "run {i}");
            assert_eq!(o.d_min, d_min, "run {i}");
            if let Some(k) = rows.iter().position(|r| r.p1 > sc.length1) {
                let r = rows[k];
                let t_f = k as f64 * sc.dt - (r.p1 - sc.length1) / r.v1;
                assert!((o.t_f - t_f).abs() < 1e-12, "run {i}: {} vs {t_f}", o.t_f);
                if k < n {
                    longer += 1;
                }
            }
        }
        assert!(
            longer > 10,
            "only {longer} runs went on after the CAV's exit"
        );
    }

    #[test]
    fn bad_input_is_an_error() {
        let sc = Scenario::default();
        let mut p = CruisePlanner::new(sc);
        let x0 = InitialState {
            p1: 0.0,
            v1: 10.0,
            p2: 0.0,
            v2: 5.0,
        };
        let s = SimSettings::default();
        assert_eq!(
            simulate(&sc, &mut p, &Strategy::Bayopt, None, &x0, [1.0, 1.0], &s).unwrap_err(),
            SimError::MissingMap("bayopt")
        );
        let neg = InitialState { v2: -1.0, ..x0 };
        let e = simulate(&sc, &mut p, &Strategy::Svo, None, &neg, [1.0, 1.0], &s).unwrap_err();
        assert!(e.to_string().contains("v2"), "{e}");
        let e = simulate(
            &sc,
            &mut p,
            &Strategy::Known { omega1: [0.0, 1.0] },
            None,
            &x0,
            [1.0, 1.0],
            &s,
        )
        .unwrap_err();
        assert!(e.to_string().contains("omega1[0]"), "{e}");
        let e = simulate(
            &sc,
            &mut p,
            &Strategy::Svo,
            None,
            &x0,
            [1.0, 1.0],
            &SimSettings { window: 0, ..s },
        )
        .unwrap_err();
        assert!(e.to_string().contains("window"), "{e}");
    }

    /// `random_job` over every strategy, both accountings (alone or in the authors' presets,
    /// with and without the warm-up solve), lengths from 1 to 300 steps, trajectories or not,
    /// and now and then a job that cannot start.
    fn random_job_any(rng: &mut ChaCha8Rng, i: usize) -> Job {
        use crate::mpc::WarmUp;
        use crate::sim::Accounting;
        use crate::sim::Preset;
        use crate::sim::{HdvBelief, MapInput};
        let mut job = random_job(rng, i);
        let lw = |rng: &mut ChaCha8Rng| float::pow(10f64, rng.random_range(-2.0..2.0));
        let input = |b: bool| {
            if b {
                MapInput::Truth
            } else {
                MapInput::Estimate
            }
        };
        match i % 8 {
            4 => {
                job.strategy = Strategy::Fixed {
                    omega1: [lw(rng), lw(rng)],
                    hdv: HdvBelief::True,
                }
            }
            5..=7 => {
                job.strategy = Strategy::MapAt {
                    a_u: input(i % 8 != 6),
                    a_v: input(i % 8 != 5),
                }
            }
            _ => {}
        }
        let s = &mut job.settings;
        s.model = match rng.random_range(0..4) {
            0 => Preset::AuthorsBo.options(),
            1 => Preset::AuthorsSim.options(),
            _ => Default::default(),
        };
        if rng.random_bool(0.3) {
            s.model.accounting = Accounting::Authors;
        }
        if rng.random_bool(0.3) {
            s.model.mpc.warm_up = WarmUp::TrueWeights;
        }
        // a human who is not the modelled one
        if rng.random_bool(0.15) {
            s.model.human.action_noise = 0.3;
        }
        if rng.random_bool(0.15) {
            s.model.human.reaction_delay = rng.random_range(1..=3);
        }
        s.steps_max = [1, 2, 7, 40, 120, 300][rng.random_range(0..6)];
        s.record_trajectory = rng.random_bool(0.3);
        s.trajectory_until_hdv_exits = rng.random_bool(0.5);
        match i % 41 {
            40 => job.omega2_true[1] = -1.0,
            20 => s.window = 0,
            _ => {}
        }
        job
    }

    /// Every bit of a run: each f64 of its outcome and trajectory by `to_bits`.
    fn run_bits(r: &Run) -> Vec<u64> {
        let o = &r.outcome;
        let mut b = vec![
            o.t_f.to_bits(),
            o.energy.to_bits(),
            o.d_min.to_bits(),
            o.cost.to_bits(),
            o.cost_bo.to_bits(),
            o.a_u.to_bits(),
            o.a_v.to_bits(),
            o.h_u.to_bits(),
            o.h_v.to_bits(),
            o.phi.map_or(u64::MAX, f64::to_bits),
            u64::from(o.phi.is_some()),
            o.steps as u64,
            u64::from(o.safe),
            u64::from(o.exited),
            o.first as u64,
            u64::from(o.elastic_solves),
            u64::from(o.failed_solves),
            o.solver_iterations,
            o.estimator_iterations,
        ];
        for row in r.trajectory.iter().flat_map(|t| &t.rows) {
            b.extend(
                [
                    row.t,
                    row.p1,
                    row.v1,
                    row.a1,
                    row.p2,
                    row.v2,
                    row.a2,
                    row.separation,
                    row.a_u,
                    row.a_v,
                    row.h_u,
                    row.h_v,
                    row.phi,
                ]
                .map(f64::to_bits),
            );
            b.extend([
                row.step as u64,
                row.status.map_or(u64::MAX, |s| s as u64),
                u64::from(row.solver_iterations),
            ]);
        }
        b
    }

    /// The two results are the same, bit for bit.
    fn assert_same(a: &Result<Run, SimError>, b: &Result<Run, SimError>, i: usize) {
        match (a, b) {
            (Ok(a), Ok(b)) => {
                assert_eq!(run_bits(a), run_bits(b), "job {i}");
                assert_eq!(a.outcome, b.outcome, "job {i}");
                // Debug text, as trajectories hold NaN (last inputs, phi).
                assert_eq!(format!("{a:?}"), format!("{b:?}"), "job {i}");
            }
            _ => assert_eq!(a, b, "job {i}"),
        }
    }

    fn one_by_one<P: Planner>(
        sc: &Scenario,
        p: &mut P,
        map: Option<&dyn WeightMap>,
        jobs: &[Job],
    ) -> Vec<Result<Run, SimError>> {
        jobs.iter()
            .map(|j| simulate(sc, p, &j.strategy, map, &j.x0, j.omega2_true, &j.settings))
            .collect()
    }

    /// A human without noise and delay, spelled out, is the default human to the bit; noise
    /// or a delay change runs.
    #[test]
    fn the_human_options_at_zero_are_the_default_human() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(24);
        let jobs: Vec<Job> = (0..60).map(|i| random_job(&mut rng, i)).collect();
        let zero: crate::sim::ModelOptions = serde_json::from_value(serde_json::json!(
            {"hdv_action_noise": 0.0, "hdv_reaction_delay": 0}
        ))
        .unwrap();
        assert!(zero.is_spec());
        let with = |f: &dyn Fn(&mut crate::sim::ModelOptions)| -> Vec<Job> {
            jobs.iter()
                .map(|j| {
                    let mut j = *j;
                    f(&mut j.settings.model);
                    j
                })
                .collect()
        };
        let map = linear_map;
        let planner = CruisePlanner::new(sc);
        let run = |js: &[Job]| one_by_one(&sc, &mut planner.clone(), Some(&map), js);
        let base = run(&jobs);
        let explicit = run(&with(&|m| m.human = zero.human));
        for (i, (a, b)) in base.iter().zip(&explicit).enumerate() {
            assert_same(a, b, i);
        }
        // the closest approach depends on where the human went (the cruise planner's CAV
        // does not react to it)
        let d_min = |rs: &[Result<Run, SimError>]| -> Vec<u64> {
            rs.iter()
                .map(|r| r.as_ref().map_or(0, |r| r.outcome.d_min.to_bits()))
                .collect()
        };
        let moved = |rs: &[Result<Run, SimError>]| {
            d_min(rs)
                .iter()
                .zip(d_min(&base))
                .filter(|(a, b)| *a != b)
                .count()
        };
        let noisy = run(&with(&|m| m.human.action_noise = 0.5));
        let late = run(&with(&|m| m.human.reaction_delay = 2));
        assert!(moved(&noisy) > 40, "noise moved {} of 60", moved(&noisy));
        assert!(moved(&late) > 20, "delay moved {} of 60", moved(&late));
        // and the noise is the run's own: again, the same bits
        let again = run(&with(&|m| m.human.action_noise = 0.5));
        for (i, (a, b)) in noisy.iter().zip(&again).enumerate() {
            assert_same(a, b, i);
        }
    }

    #[test]
    fn lanes_equal_one_loop_runs_bit_for_bit() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let jobs: Vec<Job> = (0..320).map(|i| random_job_any(&mut rng, i)).collect();
        let map = linear_map;
        let planner = CruisePlanner::new(sc);
        let single = one_by_one(&sc, &mut planner.clone(), Some(&map), &jobs);
        for threads in [1, 2, 3] {
            let many = many_on(threads, &sc, &planner, &map, &jobs);
            assert_eq!(many.len(), jobs.len());
            for (i, (a, b)) in many.iter().zip(&single).enumerate() {
                assert_same(a, b, i);
            }
        }
        // The sample covers what it should: errors, both accountings and run lengths.
        let ok: Vec<&Run> = single.iter().filter_map(|r| r.as_ref().ok()).collect();
        assert!(ok.len() < jobs.len() && ok.len() > 300);
        let authors = jobs
            .iter()
            .filter(|j| j.settings.model.accounting == crate::sim::Accounting::Authors);
        assert!(authors.count() > 80);
        assert!(ok.iter().any(|r| r.outcome.steps == 1));
        assert!(ok.iter().any(|r| r.outcome.exited));
        assert!(ok.iter().any(|r| r.outcome.steps > 100));
    }

    /// The same with the MPC through its SIMD lanes ([`crate::mpc::MpcLanes`]): solves that
    /// end after different numbers of iterations, the three models' constraint rows mixed in
    /// one batch (a lane whose rows differ from the running solves' plans at once), every
    /// strategy, warm-up solves and warm starts along each run.
    #[test]
    fn lanes_equal_one_loop_runs_with_the_mpc() {
        use crate::mpc::WarmUp;
        use crate::sim::Preset;
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        // The models come in blocks, in turn, of 1 to 4 jobs and of 8 to 40: lanes mostly
        // share their rows and meet other rows at the blocks' ends; each model has blocks
        // long enough for every strategy.
        let mut block = (0usize, 0);
        let jobs: Vec<(Preset, Job)> = (0..MPC_JOBS)
            .map(|i| {
                let mut j = random_job_any(&mut rng, i);
                if block.1 == 0 {
                    block.0 += 1;
                    block.1 = if block.0.is_multiple_of(2) {
                        rng.random_range(1..=4)
                    } else {
                        rng.random_range(8..=40)
                    };
                }
                block.1 -= 1;
                let preset = Preset::ALL[block.0 % 3];
                // the preset's model, with the random job's noisy or late human
                let human = j.settings.model.human;
                j.settings.model = preset.options();
                j.settings.model.human.action_noise = human.action_noise;
                j.settings.model.human.reaction_delay = human.reaction_delay;
                if rng.random_bool(0.3) {
                    j.settings.model.mpc.warm_up = WarmUp::TrueWeights;
                }
                j.settings.steps_max = j.settings.steps_max.min(MPC_STEPS);
                (preset, j)
            })
            .collect();
        // Every strategy (and map input) meets every model.
        let kinds: std::collections::BTreeSet<String> = jobs
            .iter()
            .map(|(p, j)| format!("{:?} {}", p, strategy_kind(&j.strategy)))
            .collect();
        assert_eq!(kinds.len(), 3 * 8, "{kinds:?}");
        // The three models have three sets of constraint rows, which change along the queue.
        let rows: Vec<_> = jobs
            .iter()
            .map(|(_, j)| crate::mpc::Constraints::of(&j.settings.model.mpc))
            .collect();
        for p in Preset::ALL {
            for q in Preset::ALL {
                let (a, b) = (p.options(), q.options());
                assert_eq!(
                    p == q,
                    crate::mpc::Constraints::of(&a.mpc) == crate::mpc::Constraints::of(&b.mpc)
                );
            }
        }
        assert!(rows.windows(2).filter(|w| w[0] != w[1]).count() >= 4);
        let jobs: Vec<Job> = jobs.into_iter().map(|(_, j)| j).collect();
        let map = linear_map;
        let fresh = || crate::mpc::Mpc::new(sc, crate::mpc::MpcSettings::default());
        // one MPC for all jobs: `simulate` resets it before each run
        let single = simulate_each(&sc, &mut fresh(), Some(&map), &jobs);
        // both widths of the solver on every CPU (eight in two AVX registers without AVX-512)
        for (threads, width) in [(2, 8), (1, 4), (3, 8), (2, 4)] {
            let mpc = CountedMpc {
                mpc: fresh(),
                width,
                log: Default::default(),
            };
            let many = many_on(threads, &sc, &mpc, &map, &jobs);
            assert_eq!(many.len(), jobs.len());
            for (i, (a, b)) in many.iter().zip(&single).enumerate() {
                assert_same(a, b, i);
            }
            // The lanes ran side by side: thousands of plans deferred, finishing after
            // different numbers of iterations and overtaking each other; a lane whose rows
            // differed from a pending lane's waited for its turn (deferred beside other
            // rows) instead of planning at once.
            let log = mpc.log.lock().unwrap();
            let (st, waits) = (&log.stats, &log.waits);
            println!(
                "{threads} threads, {width} lanes: {st:?}, waits {waits:?}, at once beside other rows {}",
                log.other_rows_at_once
            );
            assert_eq!(st.idle_advances, 0, "{st:?}");
            assert!(log.mixed_rows > 50, "{st:?}");
            assert!(st.deferred > 8000 && st.immediate < 100, "{st:?}");
            assert_eq!(log.other_rows_at_once, 0, "{st:?}");
            // no lane starves: a request waits for the running solves of other rows and its
            // own solve (each at most `max_iter` = 100 iterations), not for other lanes' runs
            assert!(st.max_wait <= 300, "{st:?}");
            assert!(
                waits.len() >= 8 && st.overtakes > 500 && st.batches > 100,
                "{st:?}"
            );
        }
        // The sample: errors, elastic or failed solves now and then, runs to the step limit.
        let ok: Vec<&Run> = single.iter().filter_map(|r| r.as_ref().ok()).collect();
        assert!(ok.len() < jobs.len() && ok.len() > MPC_JOBS * 9 / 10);
        assert!(ok.iter().any(|r| r.outcome.steps == 1));
        assert!(ok.iter().any(|r| r.outcome.exited));
        assert!(ok.iter().any(|r| r.outcome.steps >= MPC_STEPS));
        let iterations: u64 = ok.iter().map(|r| r.outcome.solver_iterations).sum();
        let steps: usize = ok.iter().map(|r| r.outcome.steps).sum();
        let not_solved: u32 = ok
            .iter()
            .map(|r| r.outcome.elastic_solves + r.outcome.failed_solves)
            .sum();
        println!("{steps} steps, {iterations} iterations, {not_solved} elastic or failed");
        assert!(steps > 5000 && iterations > 20000 && not_solved > 0);
    }

    /// The same on thousands of loops (issue 18), with the MPC: the three models and their
    /// variants (accounting, warm-up, a noisy or late human), every strategy and map input,
    /// runs from one step to the step limit. The lanes on two threads against one loop at a
    /// time.
    #[test]
    fn lanes_equal_one_loop_runs_on_thousands_of_loops() {
        use crate::sim::{Accounting, Preset};
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let jobs: Vec<Job> = (0..2400).map(|i| random_job_any(&mut rng, i)).collect();
        let mpc = crate::mpc::Mpc::new(sc, crate::mpc::MpcSettings::default());
        let single = simulate_each(&sc, &mut mpc.clone(), Some(&linear_map), &jobs);
        let many = many_on(2, &sc, &mpc, &linear_map, &jobs);
        assert_eq!(many.len(), jobs.len());
        for (i, (a, b)) in many.iter().zip(&single).enumerate() {
            assert_same(a, b, i);
        }
        // What the sample covers: every strategy under each model's MPC rows, both
        // accountings, failed runs, and runs that end at every stage.
        let mut kinds = std::collections::BTreeMap::<String, usize>::new();
        for j in &jobs {
            let rows = crate::mpc::Constraints::of(&j.settings.model.mpc);
            let preset = Preset::ALL
                .into_iter()
                .find(|p| crate::mpc::Constraints::of(&p.options().mpc) == rows);
            let key = format!("{preset:?} {}", strategy_kind(&j.strategy));
            *kinds.entry(key).or_default() += 1;
        }
        assert_eq!(kinds.len(), 3 * 8, "{kinds:?}");
        assert!(kinds.values().all(|&n| n >= 40), "{kinds:?}");
        let authors = jobs
            .iter()
            .filter(|j| j.settings.model.accounting == Accounting::Authors)
            .count();
        assert!(authors > 600 && authors < 1800, "{authors}");
        let ok: Vec<&Run> = single.iter().filter_map(|r| r.as_ref().ok()).collect();
        assert!(ok.len() < jobs.len() && ok.len() > 2200, "{}", ok.len());
        assert!(ok.iter().any(|r| r.outcome.steps == 1));
        assert!(ok.iter().filter(|r| r.outcome.exited).count() > 300);
        assert!(ok.iter().any(|r| r.outcome.steps == 300));
        let steps: usize = ok.iter().map(|r| r.outcome.steps).sum();
        assert!(steps > 80_000, "{steps} steps");
    }

    /// Jobs of the MPC test and their longest run (steps).
    const MPC_JOBS: usize = 200;
    const MPC_STEPS: usize = 300;

    /// The MPC, its lanes ([`crate::mpc::MpcLanes`]) watched by [`CountedLanes`].
    #[derive(Clone)]
    struct CountedMpc {
        mpc: crate::mpc::Mpc,
        /// Lanes of the solver ([`crate::mpc::MpcLanes::with_lanes`]).
        width: usize,
        log: std::sync::Arc<std::sync::Mutex<CountLog>>,
    }

    #[derive(Default)]
    struct CountLog {
        stats: LaneStats,
        /// The numbers of `advance` calls that deferred plans took.
        waits: std::collections::BTreeSet<usize>,
        /// Plans given at once while a lane with other constraint rows had a plan pending.
        other_rows_at_once: usize,
        /// Plans deferred while a lane with other constraint rows had a plan pending.
        mixed_rows: usize,
    }

    impl Planner for CountedMpc {
        fn plan(&mut self, x: &MpcState, w: &MpcWeights) -> MpcSolution {
            Planner::plan(&mut self.mpc, x, w)
        }
        fn reset(&mut self) {
            Planner::reset(&mut self.mpc)
        }
        fn configure(&mut self, model: &crate::sim::ModelOptions) {
            Planner::configure(&mut self.mpc, model)
        }
        fn lanes(&self) -> Box<dyn LanePlanners + '_> {
            let inner: Box<dyn LanePlanners> =
                Box::new(crate::mpc::MpcLanes::with_lanes(&self.mpc, self.width == 8));
            let n = inner.lanes();
            assert_eq!(n, self.width);
            Box::new(CountedLanes {
                inner,
                rows: vec![None; n],
                since: vec![None; n],
                submitted: 0,
                log: CountLog::default(),
                out: self.log.clone(),
            })
        }
    }

    /// Lane planners passed through, counting what they do.
    struct CountedLanes<'a> {
        inner: Box<dyn LanePlanners + 'a>,
        /// Each lane's constraint rows (of its run's model).
        rows: Vec<Option<crate::mpc::Constraints>>,
        /// A pending plan's submission number and the `advance` count at submission.
        since: Vec<Option<(usize, usize)>>,
        submitted: usize,
        log: CountLog,
        out: std::sync::Arc<std::sync::Mutex<CountLog>>,
    }

    impl LanePlanners for CountedLanes<'_> {
        fn lanes(&self) -> usize {
            self.inner.lanes()
        }
        fn start_run(&mut self, lane: usize, model: &crate::sim::ModelOptions) {
            assert!(self.since[lane].is_none(), "start_run with a plan pending");
            self.rows[lane] = Some(crate::mpc::Constraints::of(&model.mpc));
            self.inner.start_run(lane, model)
        }
        fn submit(&mut self, lane: usize, req: &PlanRequest) -> Option<MpcSolution> {
            assert!(self.since[lane].is_none(), "two pending requests");
            let other_rows = (0..self.since.len())
                .any(|l| self.since[l].is_some() && self.rows[l] != self.rows[lane]);
            let sol = self.inner.submit(lane, req);
            if sol.is_some() {
                self.log.stats.immediate += 1;
                self.log.other_rows_at_once += usize::from(other_rows);
            } else {
                self.log.stats.deferred += 1;
                self.log.mixed_rows += usize::from(other_rows);
                self.submitted += 1;
                self.since[lane] = Some((self.submitted, self.log.stats.advances));
            }
            sol
        }
        fn advance(&mut self, ready: &mut Vec<(usize, MpcSolution)>) {
            let st = &mut self.log.stats;
            st.advances += 1;
            st.idle_advances += usize::from(self.since.iter().all(Option::is_none));
            let before = ready.len();
            self.inner.advance(ready);
            st.batches += usize::from(ready.len() > before + 1);
            let mut taken = Vec::new();
            for &(l, _) in &ready[before..] {
                let (seq, at) = self.since[l].take().expect("a plan no lane waited for");
                self.log.waits.insert(st.advances - at);
                st.max_wait = st.max_wait.max(st.advances - at);
                taken.push(seq);
            }
            if let Some(oldest) = self.since.iter().flatten().map(|s| s.0).min() {
                st.overtakes += taken.iter().filter(|&&s| s > oldest).count();
            }
        }
    }

    impl Drop for CountedLanes<'_> {
        fn drop(&mut self) {
            if std::thread::panicking() {
                return;
            }
            assert!(self.since.iter().all(Option::is_none), "plans pending");
            let mut out = self.out.lock().unwrap();
            let (s, t) = (&mut out.stats, self.log.stats);
            s.immediate += t.immediate;
            s.deferred += t.deferred;
            s.advances += t.advances;
            s.idle_advances += t.idle_advances;
            s.max_wait = s.max_wait.max(t.max_wait);
            s.overtakes += t.overtakes;
            s.batches += t.batches;
            out.waits.extend(&self.log.waits);
            out.other_rows_at_once += self.log.other_rows_at_once;
            out.mixed_rows += self.log.mixed_rows;
        }
    }

    /// The strategy with its map inputs or belief, without its weights.
    fn strategy_kind(s: &Strategy) -> String {
        match s {
            Strategy::Known { .. } => "known".into(),
            Strategy::Fixed { hdv, .. } => format!("fixed {hdv:?}"),
            Strategy::MapAt { a_u, a_v } => format!("map_at {a_u:?} {a_v:?}"),
            s => s.name().into(),
        }
    }

    /// The plan of the `n`-th request (from 1) of a run: the cruise planner's, drifting with
    /// `n` (input, iterations, status), so that a plan depends on its own run's history as a
    /// warm-started MPC's does, and a lane not restarted for its job, or plans delivered to
    /// the wrong lane, change outcomes.
    fn recorded_plan(inner: &CruisePlanner, n: u32, r: &PlanRequest) -> MpcSolution {
        let mut sol = inner.clone().plan(&r.x, &r.w);
        sol.u[0] += 0.05 * f64::from(n % 5) - 0.1;
        sol.iterations = n;
        if n.is_multiple_of(13) {
            sol.status = MpcStatus::Elastic;
        }
        sol
    }

    /// What the lane planners of [`Recorder`] saw and did.
    #[derive(Default)]
    struct Log {
        /// The requests of each run of the one-loop path (`plan` between resets).
        solo: Vec<Vec<PlanRequest>>,
        /// Lane sets made by `Planner::lanes`.
        lane_sets: usize,
        /// Per lane set (by id): its runs in the order of its `start_run` calls, each with
        /// its lane and requests.
        lane_runs: Vec<(usize, Vec<LaneRun>)>,
        stats: LaneStats,
    }

    /// A run on a lane: the lane and the requests of the run.
    type LaneRun = (usize, Vec<PlanRequest>);

    #[derive(Default, Debug, Clone, Copy)]
    struct LaneStats {
        /// Plans given at once by `submit`, and deferred to `advance`.
        immediate: usize,
        deferred: usize,
        advances: usize,
        /// `advance` calls while no plan was pending (a driver that advances idle lanes).
        idle_advances: usize,
        /// Most `advance` calls a plan waited for.
        max_wait: usize,
        /// Plans that became ready while an earlier-submitted plan was still pending, and
        /// `advance` calls that pushed more than one plan.
        overtakes: usize,
        batches: usize,
    }

    /// A cruise planner ([`recorded_plan`]) that records what it is asked, on the one-loop
    /// path and on the lanes ([`RecLanes`]).
    #[derive(Clone)]
    struct Recorder {
        inner: CruisePlanner,
        /// Plans since the last reset; `None` before the first.
        n: Option<u32>,
        log: std::sync::Arc<std::sync::Mutex<Log>>,
    }

    impl Recorder {
        fn new(sc: Scenario) -> Self {
            Recorder {
                inner: CruisePlanner::new(sc),
                n: None,
                log: Default::default(),
            }
        }
    }

    impl Planner for Recorder {
        fn plan(&mut self, x: &MpcState, w: &MpcWeights) -> MpcSolution {
            let n = self.n.as_mut().expect("planned before a reset");
            *n += 1;
            let r = PlanRequest { x: *x, w: *w };
            self.log.lock().unwrap().solo.last_mut().unwrap().push(r);
            recorded_plan(&self.inner, *n, &r)
        }
        fn reset(&mut self) {
            self.n = Some(0);
            self.log.lock().unwrap().solo.push(Vec::new());
        }
        fn lanes(&self) -> Box<dyn LanePlanners + '_> {
            let id = {
                let mut log = self.log.lock().unwrap();
                log.lane_sets += 1;
                log.lane_sets - 1
            };
            // 4, 5 or 3 lanes: the driver takes the count from the lane set.
            let lanes = [4, 5, 3][id % 3];
            Box::new(RecLanes {
                id,
                inner: self.inner.clone(),
                rng: ChaCha8Rng::seed_from_u64(1000 + id as u64),
                n: vec![None; lanes],
                pending: vec![None; lanes],
                current: vec![None; lanes],
                runs: Vec::new(),
                submitted: 0,
                stats: LaneStats::default(),
                log: self.log.clone(),
            })
        }
    }

    /// A deferred request: its plan number in the run, the request, its submission number
    /// and the `advance` count at submission.
    type Pending = (u32, PlanRequest, usize, usize);

    /// Lane planners whose plans mostly come from `advance`, a seeded pseudo-random subset
    /// of the pending lanes per call, pushed in a shuffled order: plans come back out of
    /// order across lanes and after different numbers of calls. Checks the driver's side of
    /// the protocol and records each run's requests.
    struct RecLanes {
        id: usize,
        inner: CruisePlanner,
        rng: ChaCha8Rng,
        /// Plans of the lane's run so far; `None` before its first `start_run`.
        n: Vec<Option<u32>>,
        pending: Vec<Option<Pending>>,
        /// The lane's run in `runs`.
        current: Vec<Option<usize>>,
        runs: Vec<LaneRun>,
        submitted: usize,
        stats: LaneStats,
        log: std::sync::Arc<std::sync::Mutex<Log>>,
    }

    impl LanePlanners for RecLanes {
        fn lanes(&self) -> usize {
            self.n.len()
        }
        fn start_run(&mut self, lane: usize, _model: &crate::sim::ModelOptions) {
            assert!(
                self.pending[lane].is_none(),
                "lane set {} lane {lane}: start_run with a plan pending",
                self.id
            );
            self.n[lane] = Some(0);
            self.current[lane] = Some(self.runs.len());
            self.runs.push((lane, Vec::new()));
        }
        fn submit(&mut self, lane: usize, req: &PlanRequest) -> Option<MpcSolution> {
            assert!(
                self.pending[lane].is_none(),
                "lane set {} lane {lane}: two pending requests",
                self.id
            );
            let n = self.n[lane].as_mut().expect("submit before start_run");
            *n += 1;
            let n = *n;
            self.runs[self.current[lane].unwrap()].1.push(*req);
            if self.rng.random_bool(0.2) {
                self.stats.immediate += 1;
                return Some(recorded_plan(&self.inner, n, req));
            }
            self.stats.deferred += 1;
            self.submitted += 1;
            self.pending[lane] = Some((n, *req, self.submitted, self.stats.advances));
            None
        }
        fn advance(&mut self, ready: &mut Vec<(usize, MpcSolution)>) {
            use rand::seq::SliceRandom;
            self.stats.advances += 1;
            let pending: Vec<usize> = (0..self.lanes())
                .filter(|&l| self.pending[l].is_some())
                .collect();
            self.stats.idle_advances += usize::from(pending.is_empty());
            let mut now: Vec<usize> = pending
                .iter()
                .copied()
                .filter(|_| self.rng.random_bool(0.35))
                .collect();
            now.shuffle(&mut self.rng);
            self.stats.batches += usize::from(now.len() > 1);
            let mut taken = Vec::new();
            for &l in &now {
                let (n, r, seq, at) = self.pending[l].take().unwrap();
                self.stats.max_wait = self.stats.max_wait.max(self.stats.advances - at);
                taken.push(seq);
                ready.push((l, recorded_plan(&self.inner, n, &r)));
            }
            if let Some(oldest) = self.pending.iter().flatten().map(|p| p.2).min() {
                self.stats.overtakes += taken.iter().filter(|&&s| s > oldest).count();
            }
        }
    }

    impl Drop for RecLanes {
        /// Hands the lane set's runs and counts to the log (the driver drops it when the
        /// queue is empty and its lanes are done).
        fn drop(&mut self) {
            if std::thread::panicking() {
                return;
            }
            assert!(
                self.pending.iter().all(Option::is_none),
                "lane set {} dropped with plans pending",
                self.id
            );
            let mut log = self.log.lock().unwrap();
            log.lane_runs
                .push((self.id, std::mem::take(&mut self.runs)));
            let (s, t) = (&mut log.stats, self.stats);
            s.immediate += t.immediate;
            s.deferred += t.deferred;
            s.advances += t.advances;
            s.idle_advances += t.idle_advances;
            s.max_wait = s.max_wait.max(t.max_wait);
            s.overtakes += t.overtakes;
            s.batches += t.batches;
        }
    }

    fn request_bits(r: &PlanRequest) -> [u64; 9] {
        let (x, w) = (r.x, r.w);
        [x.d1, x.v1, x.d2, x.v2, w.a_u, w.a_v, w.h_u, w.h_v, w.s].map(f64::to_bits)
    }

    /// Plans that come back later, out of order across lanes, after different numbers of
    /// `advance` calls, and now and then at once: each job runs on one lane from a
    /// `start_run` on, asks for exactly the plans of the one-loop path (count and requests,
    /// bit for bit), and ends with the one-loop outcome, whatever the thread count.
    #[test]
    fn deferred_lane_plans_out_of_order_equal_one_loop_runs() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let jobs: Vec<Job> = (0..150).map(|i| random_job_any(&mut rng, i)).collect();
        let map = linear_map;
        let solo = Recorder::new(sc);
        let single = one_by_one(&sc, &mut solo.clone(), Some(&map), &jobs);
        let solo_runs = std::mem::take(&mut solo.log.lock().unwrap().solo);
        let started: Vec<usize> = (0..jobs.len()).filter(|&i| single[i].is_ok()).collect();
        assert_eq!(solo_runs.len(), started.len());
        assert!(started.len() < jobs.len());
        // Plans per job of the one-loop path: one per step, plus the warm-up solve.
        for (plans, &i) in solo_runs.iter().zip(&started) {
            let (job, run) = (&jobs[i], single[i].as_ref().unwrap());
            let warm = job.settings.model.mpc.warm_up == crate::mpc::WarmUp::TrueWeights;
            let taken = run
                .trajectory
                .as_ref()
                .map_or(run.outcome.steps, |t| t.rows.len() - 1);
            assert_eq!(plans.len(), taken + usize::from(warm), "job {i}");
        }
        // A job by its requests (every job asks for its own).
        let key = |rs: &[PlanRequest]| rs.iter().map(request_bits).collect::<Vec<_>>();
        let job_of: std::collections::HashMap<Vec<[u64; 9]>, usize> = solo_runs
            .iter()
            .zip(&started)
            .map(|(r, &i)| (key(r), i))
            .collect();
        assert_eq!(job_of.len(), started.len());

        let mut first = None;
        for threads in [1, 2, 3] {
            let proto = Recorder::new(sc);
            let many = many_on(threads, &sc, &proto, &map, &jobs);
            assert_eq!(many.len(), jobs.len());
            for (i, (a, b)) in many.iter().zip(&single).enumerate() {
                assert_same(a, b, i);
            }
            let log = proto.log.lock().unwrap();
            assert!(
                log.solo.is_empty(),
                "the lanes path plans through its lanes only"
            );
            // One lane set per driver; each starts its jobs in queue order, each job once,
            // with exactly the one-loop path's requests.
            assert_eq!(log.lane_sets, threads);
            assert_eq!(log.lane_runs.len(), threads);
            let mut ran = vec![0; jobs.len()];
            for (id, runs) in &log.lane_runs {
                let mut last = None;
                for (lane, reqs) in runs {
                    let i = *job_of.get(&key(reqs)).unwrap_or_else(|| {
                        panic!("lane set {id} lane {lane}: requests of no job's run")
                    });
                    ran[i] += 1;
                    assert!(last < Some(i), "lane set {id}: job {i} after job {last:?}");
                    last = Some(i);
                }
            }
            for &i in &started {
                assert_eq!(ran[i], 1, "job {i}");
            }
            assert_eq!(ran.iter().sum::<usize>(), started.len());
            if threads == 1 {
                let order: Vec<usize> = log.lane_runs[0]
                    .1
                    .iter()
                    .map(|(_, r)| job_of[&key(r)])
                    .collect();
                assert_eq!(order, started);
                // Every lane ran jobs.
                let lanes: std::collections::BTreeSet<usize> =
                    log.lane_runs[0].1.iter().map(|r| r.0).collect();
                assert_eq!(lanes.len(), 4);
            }
            // The protocol was exercised: plans at once and deferred, waits of several
            // `advance` calls, plans overtaking earlier ones, several plans per call.
            let st = log.stats;
            let plans: usize = solo_runs.iter().map(Vec::len).sum();
            assert_eq!(st.immediate + st.deferred, plans, "{st:?}");
            assert_eq!(st.idle_advances, 0, "{st:?}");
            assert!(
                st.immediate * 2 < st.deferred && st.immediate > 100,
                "{st:?}"
            );
            assert!(
                st.max_wait >= 8 && st.overtakes > 1000 && st.batches > 100,
                "{st:?}"
            );
            println!("{threads} threads: {st:?}, {plans} plans");
            drop(log);
            let results: Vec<_> = many
                .iter()
                .map(|r| r.as_ref().map(run_bits).map_err(Clone::clone))
                .collect();
            match &first {
                None => first = Some(results),
                Some(f) => assert!(*f == results),
            }
        }
    }
}
