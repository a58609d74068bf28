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
    for (field, value) in [("omega2[0]", omega2_true[0]), ("omega2[1]", omega2_true[1])] {
        if !(value.is_finite() && value > 0.0) {
            return Err(RangeError {
                field,
                value,
                allowed: "finite and > 0",
            }
            .into());
        }
    }
    if strategy.needs_map() && map.is_none() {
        return Err(SimError::MissingMap(strategy.name()));
    }
    planner.reset();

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

    let mut d_min = pair.separation(sc);
    let mut energy = 0.0;
    let mut t_f = None;
    let mut steps = 0;
    let (mut elastic, mut failed, mut solver_iters, mut est_iters) = (0u32, 0u32, 0u64, 0u64);
    // Time at which each vehicle reached its conflict point.
    let x = pair.relative(sc);
    let mut reach1 = (x.d1 >= 0.0).then_some(0.0);
    let mut reach2 = (x.d2 >= 0.0).then_some(0.0);
    let mut last_w = strategy::weights(sc, strategy, &est, map, omega2_true, settings);

    for k in 0..settings.steps_max {
        let settled = t_f.is_some();
        if !settled && window.len() >= settings.min_transitions {
            est_iters += u64::from(est.update(sc, &window));
        }
        let w = strategy::weights(sc, strategy, &est, map, omega2_true, settings);
        let x = pair.relative(sc);
        let sol = planner.plan(&x, &w);
        let a1 = pair.cav.clamp_accel(sc, sol.u[0]);
        let a2 = hdv::respond(sc, &x, &truth);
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
            d_min = d_min.min(xn.d1.hypot(xn.d2));
            if reach1.is_none() && xn.d1 >= 0.0 {
                reach1 = Some(t0 + crossing_time(dt, x.d1, x.v1, a1, xn.d1, xn.v1, 0.0));
            }
            if reach2.is_none() && xn.d2 >= 0.0 {
                reach2 = Some(t0 + crossing_time(dt, x.d2, x.v2, a2, xn.d2, xn.v2, 0.0));
            }
            steps = k + 1;
            if next.cav_exited(sc) {
                let c = pair.cav;
                let tau = crossing_time(dt, c.p, c.v, a1, next.cav.p, next.cav.v, sc.length1);
                energy += fuel::integral(c.v, a1, tau);
                t_f = Some(t0 + tau);
            } else {
                energy += fuel::integral(pair.cav.v, a1, dt);
            }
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
        if t_f.is_some()
            && (trajectory.is_none() || !settings.trajectory_until_hdv_exits || pair.hdv_exited(sc))
        {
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
