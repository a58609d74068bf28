//! The closed loop of SPEC sec. 6 over a strategy and a planner.
//!
//! Per step `k` (state `x_k` at `t = k T`): update the estimator once `min_transitions`
//! transitions have been seen (until the CAV has left), pick the strategy's weights, plan,
//! apply the clamped `u_{1,0}` to the CAV and the human's clamped best response (true
//! weights) to the HDV, advance both, record the transition. Fuel is integrated exactly over
//! the step just taken, the exit step up to the interpolated exit time
//! `t_f = (k+1) T - (p1' - length1) / v1'`; D_min runs over the states up to the exit.
use rayon::prelude::*;

use super::map::WeightMap;
use super::outcome::{First, Outcome, Trajectory, TrajectoryRow};
use super::planner::Planner;
use super::settings::{InitialState, SimSettings};
use super::strategy::{self, Estimator, Strategy};
use crate::estimate::{Transition, Window};
use crate::hdv::{self, HumanWeights};
use crate::model::cost::RangeError;
use crate::model::options::{Accounting, Perception, WarmUp};
use crate::model::{fuel, Scenario, Vehicle};
use crate::mpc::MpcStatus;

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
    pub trajectory: Option<Trajectory>,
}

/// Time inside a step of length `dt` at which a coordinate that moves from `z0 < z*` to
/// `z1 >= z*` with end speed `v1` reaches `z*`: the backward interpolation `dt - (z1 - z*)/v1`
/// of SPEC sec. 6, or, where that leaves the step (end speed ~ 0), the exact root of
/// `z0 + v0 t + a t^2/2 = z*`.
fn crossing_time(dt: f64, z0: f64, v0: f64, a: f64, z1: f64, v1: f64, target: f64) -> f64 {
    let tau = dt - (z1 - target) / v1;
    if tau.is_finite() && (0.0..=dt).contains(&tau) {
        return tau;
    }
    // Exact: smallest root in [0, dt] of a/2 t^2 + v0 t + (z0 - target) = 0.
    let c = z0 - target;
    let tau = if a.abs() < 1e-12 {
        -c / v0
    } else {
        let disc = (v0 * v0 - 2.0 * a * c).max(0.0);
        (-v0 + disc.sqrt()) / a
    };
    if tau.is_finite() {
        tau.clamp(0.0, dt)
    } else {
        dt
    }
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
    settings.validate()?;
    x0.validate()?;
    strategy.validate()?;
    RangeError::check_positive("omega2[0]", omega2_true[0])?;
    RangeError::check_positive("omega2[1]", omega2_true[1])?;
    if strategy.needs_map() && map.is_none() {
        return Err(SimError::MissingMap(strategy.name()));
    }
    planner.reset();
    planner.configure(&settings.model);
    let model = &settings.model;
    let authors = model.accounting == Accounting::Authors;

    let truth = HumanWeights {
        h_u: omega2_true[0],
        h_v: omega2_true[1],
        s: sc.s,
    };
    let dt = sc.dt;
    let mut pair = x0.pair();
    let mut window = Window::new(settings.window);
    let mut est = Estimator::for_strategy(sc, strategy, settings);
    let mut trajectory = settings.record_trajectory.then(Trajectory::default);

    // The authors' accounting: D_min over the post-step states only; fuel starts with one
    // step at u = 0 from the initial speed.
    let mut d_min = if authors {
        f64::INFINITY
    } else {
        pair.separation(sc)
    };
    let mut energy = if authors {
        fuel::right_riemann(pair.cav.v, 0.0, dt)
    } else {
        0.0
    };
    let mut t_f = None;
    let mut steps = 0;
    let (mut elastic, mut failed, mut solver_iters, mut est_iters) = (0u32, 0u32, 0u64, 0u64);
    // Time at which each vehicle reached its conflict point.
    let x = pair.relative(sc);
    let mut reach1 = (x.d1 >= 0.0).then_some(0.0);
    let mut reach2 = (x.d2 >= 0.0).then_some(0.0);
    let mut last_w = strategy::weights(sc, strategy, &est, map, omega2_true, settings);
    if model.warm_up == WarmUp::TrueWeights {
        let w = strategy::warm_up_weights(sc, strategy, &est, map, omega2_true, settings);
        let _ = planner.plan(&pair.relative(sc), &w);
    }

    for k in 0..settings.steps_max {
        let settled = t_f.is_some();
        if !settled && window.len() >= settings.min_transitions {
            est_iters += u64::from(est.update(sc, &window));
        }
        let w = strategy::weights(sc, strategy, &est, map, omega2_true, settings);
        let x = pair.relative(sc);
        let sol = planner.plan(&x, &w);
        let a1 = pair.cav.clamp_accel(sc, sol.u[0]);
        let seen = match model.hdv_perception {
            Perception::OwnConflict => x,
            // The CAV's distance from the HDV's conflict point (the authors' code).
            Perception::HdvConflict => crate::mpc::MpcState {
                d1: pair.cav.p - sc.conflict2,
                ..x
            },
        };
        let a2 = hdv::respond_with(sc, &seen, &truth, model.hdv_root);
        let next = crate::model::Pair {
            cav: pair.cav.advance(sc, a1),
            hdv: pair.hdv.advance(sc, a2),
        };
        let xn = next.relative(sc);
        let t0 = k as f64 * dt;

        if !settled {
            last_w = w;
            match sol.status {
                MpcStatus::Solved => {}
                MpcStatus::Elastic => elastic += 1,
                MpcStatus::MaxIterations | MpcStatus::NumericalError => failed += 1,
            }
            solver_iters += u64::from(sol.iterations);
            window.push(Transition {
                x,
                u2: a2,
                next: xn,
            });
            if !authors {
                d_min = d_min.min(xn.d1.hypot(xn.d2));
            }
            if reach1.is_none() && xn.d1 >= 0.0 {
                reach1 = Some(t0 + crossing_time(dt, x.d1, x.v1, a1, xn.d1, xn.v1, 0.0));
            }
            if reach2.is_none() && xn.d2 >= 0.0 {
                reach2 = Some(t0 + crossing_time(dt, x.d2, x.v2, a2, xn.d2, xn.v2, 0.0));
            }
            steps = k + 1;
            if next.cav_exited(sc) {
                let c = pair.cav;
                if authors {
                    t_f = Some(t0 + dt - (next.cav.p - sc.length1) / next.cav.v);
                } else {
                    let tau = crossing_time(dt, c.p, c.v, a1, next.cav.p, next.cav.v, sc.length1);
                    energy += fuel::integral(c.v, a1, tau);
                    t_f = Some(t0 + tau);
                }
            } else if !authors {
                energy += fuel::integral(pair.cav.v, a1, dt);
            }
        }
        if authors {
            // Fuel from the post-step speed forward, D_min and the run go on until both left.
            energy += fuel::right_riemann(next.cav.v, a1, dt);
            d_min = d_min.min(xn.d1.hypot(xn.d2));
            steps = k + 1;
        }
        if let Some(tr) = trajectory.as_mut() {
            tr.rows.push(row(
                k,
                t0,
                &pair,
                a1,
                a2,
                sc,
                &w,
                est.phi(),
                Some(sol.status),
                sol.iterations,
            ));
        }
        pair = next;
        let done = if authors {
            pair.cav_exited(sc) && pair.hdv_exited(sc)
        } else {
            t_f.is_some()
                && (trajectory.is_none()
                    || !settings.trajectory_until_hdv_exits
                    || pair.hdv_exited(sc))
        };
        if done {
            break;
        }
    }
    if let Some(tr) = trajectory.as_mut() {
        let k = tr.rows.len();
        tr.rows.push(row(
            k,
            k as f64 * dt,
            &pair,
            f64::NAN,
            f64::NAN,
            sc,
            &last_w,
            est.phi(),
            None,
            0,
        ));
    }

    let exited = t_f.is_some();
    let t_f = t_f.unwrap_or(dt * settings.steps_max as f64);
    let first = match (reach1, reach2) {
        (Some(a), Some(b)) if a <= b => First::Cav,
        (Some(_), Some(_)) => First::Hdv,
        (Some(_), None) => First::Cav,
        (None, Some(_)) => First::Hdv,
        (None, None) => First::None,
    };
    let outcome = Outcome {
        t_f,
        energy,
        d_min,
        safe: d_min >= sc.r,
        cost: settings.cost.evaluation(t_f, energy, d_min, sc.r),
        cost_bo: settings.cost.bo(t_f, energy, d_min, sc.r),
        steps,
        exited,
        first,
        elastic_solves: elastic,
        failed_solves: failed,
        solver_iterations: solver_iters,
        estimator_iterations: est_iters,
        a_u: last_w.a_u,
        a_v: last_w.a_v,
        h_u: last_w.h_u,
        h_v: last_w.h_v,
        phi: est.phi(),
    };
    Ok(Run {
        outcome,
        trajectory,
    })
}

#[allow(clippy::too_many_arguments)]
fn row(
    step: usize,
    t: f64,
    pair: &crate::model::Pair,
    a1: f64,
    a2: f64,
    sc: &Scenario,
    w: &crate::mpc::MpcWeights,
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

/// One run of a batch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Job {
    pub strategy: Strategy,
    pub x0: InitialState,
    pub omega2_true: [f64; 2],
    pub settings: SimSettings,
}

/// Runs a batch in parallel on the current rayon pool, one planner clone per worker; the
/// result order is the input order and, as every run resets its planner, no result depends
/// on the thread count or on which worker ran it.
pub fn simulate_many<P: Planner + Clone + Send + Sync>(
    sc: &Scenario,
    planner: &P,
    map: Option<&dyn WeightMap>,
    jobs: &[Job],
) -> Vec<Result<Run, SimError>> {
    jobs.par_iter()
        .map_init(
            || planner.clone(),
            |p, job| {
                simulate(
                    sc,
                    p,
                    &job.strategy,
                    map,
                    &job.x0,
                    job.omega2_true,
                    &job.settings,
                )
            },
        )
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mpc::{MpcSolution, MpcState, MpcWeights, NU};
    use crate::sim::planner::CruisePlanner;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn linear_map(x: [f64; 2]) -> [f64; 2] {
        [0.2 * x[0] - 0.1 * x[1], 0.5 + 0.1 * x[1]]
    }

    fn random_job(rng: &mut ChaCha8Rng, i: usize) -> Job {
        let lw = |rng: &mut ChaCha8Rng| 10f64.powf(rng.random_range(-2.0..2.0));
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
        let x0 = if i % 2 == 0 {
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
            steps_max: if i % 3 == 0 { 40 } else { 300 },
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

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let sc = Scenario::default();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let jobs: Vec<Job> = (0..64).map(|i| random_job(&mut rng, i)).collect();
        let map = linear_map;
        let planner = CruisePlanner::new(sc);
        let run_in = |threads| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| simulate_many(&sc, &planner, Some(&map), &jobs))
        };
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
        let run_in = |threads| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| simulate_many(&sc, &proto, Some(&map), &jobs))
        };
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
            let status = if self.0 % 7 == 0 {
                MpcStatus::Elastic
            } else if self.0 % 11 == 0 {
                MpcStatus::MaxIterations
            } else {
                MpcStatus::Solved
            };
            MpcSolution {
                u,
                objective: 0.0,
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
            let l = w.map(|x| x.log10().clamp(-2.0, 2.0));
            [
                10f64.powf(0.2 * l[0] - 0.1 * l[1]),
                10f64.powf(0.5 + 0.1 * l[1]),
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
            let truth = [(); 2].map(|_| 10f64.powf(rng.random_range(-3.0..3.0)));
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
            (1..=o.steps).filter(|k| k % 11 == 0 && k % 7 != 0).count()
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
                    objective: 0.0,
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
        let d0 = (50.0f64).hypot(554.8);
        assert!(o.d_min < d0 && o.d_min > 500.0);
    }

    /// The authors' HDV perception by hand: with the CAV at its entry (d1 = -50 m) the human
    /// answers as if the CAV were at -54.8 m, and the MPC and the transitions keep -50 m.
    #[test]
    fn the_human_measures_the_cav_from_its_own_conflict_point_under_the_authors_model() {
        use crate::model::options::Perception;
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
        settings.model.hdv_perception = Perception::HdvConflict;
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
        use crate::model::options::Accounting;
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
}
