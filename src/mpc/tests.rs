//! Checks of the solvers against independent computations: KKT residuals from the closed-form
//! derivatives, the second solver, brute-force minimisation of the violation, sampling
//! around returned points.
#![allow(clippy::needless_range_loop)] // parallel arrays indexed by row read best with indices

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::float;

use super::*;

/// The brief's random ranges: d1 in [-50, 10], d2 in [-65, 10], v in [0, 12],
/// log10 weights in [-2, 2], s = 1000.
fn random_case(rng: &mut ChaCha8Rng) -> (MpcState, MpcWeights) {
    let x = MpcState {
        d1: rng.random_range(-50.0..10.0),
        v1: rng.random_range(0.0..12.0),
        d2: rng.random_range(-65.0..10.0),
        v2: rng.random_range(0.0..12.0),
    };
    let mut lw = || float::pow(10f64, rng.random_range(-2.0..2.0));
    let w = MpcWeights {
        a_u: lw(),
        a_v: lw(),
        h_u: lw(),
        h_v: lw(),
        s: 1000.0,
    };
    (x, w)
}

fn rel_diff(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(1.0)
}

/// Elastic penalty `obj_scale J + rho sum max(0, -c)` (the function both solvers minimise).
fn penalty(p: &Problem, u: &[f64; NU], rho: f64) -> f64 {
    p.obj_scale * p.objective(u) + rho * p.l1_violation(u)
}

/// KKT residual with Ipopt's multiplier scaling of the stationarity, `s_d = max(1, |y|/100)`.
fn scaled_kkt(p: &Problem, u: &[f64; NU], m: &Multipliers, rho: f64) -> f64 {
    let k = p.kkt_residual(u, m, rho);
    let ymax = m
        .rows
        .iter()
        .chain(&m.lower)
        .chain(&m.upper)
        .fold(1.0f64, |a, b| a.max(b.abs()));
    let sd = (ymax / 100.0).max(1.0);
    (k.stationarity / sd)
        .max(k.complementarity)
        .max(k.box_violation)
        .max(k.dual_sign)
}

/// Local optimality by sampling: no point of a small box neighbourhood (clipped to the
/// acceleration bounds) has a lower elastic penalty.
fn is_sampled_local_min(p: &Problem, u: &[f64; NU], rho: f64, rng: &mut ChaCha8Rng) -> bool {
    let f0 = penalty(p, u, rho);
    for radius in [1e-4, 1e-3, 1e-2] {
        for _ in 0..200 {
            let mut v = *u;
            for a in v.iter_mut() {
                *a = (*a + rng.random_range(-radius..radius)).clamp(p.a_min, p.a_max);
            }
            if penalty(p, &v, rho) < f0 - 1e-9 * (1.0 + f0.abs()) {
                return false;
            }
        }
    }
    true
}

#[test]
fn dense_solutions_satisfy_kkt_and_agree_with_clarabel_sqp() {
    let sc = Scenario::default();
    let mut dense = Mpc::new(sc, MpcSettings::default());
    let mut sqp = Mpc::new(
        sc,
        MpcSettings {
            solver: SolverKind::ClarabelSqp,
            ..Default::default()
        },
    );
    let rho = dense.settings().elastic_penalty;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut check_rng = ChaCha8Rng::seed_from_u64(12);
    let n = 500;
    let (mut kkt_ok, mut agree, mut differ_both_local) = (0, 0, 0);
    let mut sqp_kkt_ok = 0;
    let mut worst_kkt: f64 = 0.0;
    let mut n_elastic = 0;
    for _ in 0..n {
        let (x, w) = random_case(&mut rng);
        let a = dense.solve_from(&x, &w, &[0.0; NU]);
        let p = dense.problem(&x, &w);
        assert!(a.u.iter().all(|v| v.is_finite()));
        let ka = p.kkt_residual(&a.u, dense.last_multipliers(), rho).max();
        if matches!(a.status, MpcStatus::Solved | MpcStatus::Elastic) && ka <= 1e-6 {
            kkt_ok += 1;
        }
        worst_kkt = worst_kkt.max(ka);
        if a.status == MpcStatus::Elastic {
            n_elastic += 1;
        }
        let b = sqp.solve_from(&x, &w, &[0.0; NU]);
        // the SQP's own answers, checked by the closed-form KKT residual
        if matches!(b.status, MpcStatus::Solved | MpcStatus::Elastic)
            && scaled_kkt(&p, &b.u, sqp.last_multipliers(), rho) <= 1e-6
        {
            sqp_kkt_ok += 1;
        }
        if rel_diff(p.objective(&a.u), p.objective(&b.u)) <= 1e-6 && a.status == b.status {
            agree += 1;
        } else {
            // both must be verified local optima of the elastic problem
            let kb = scaled_kkt(&p, &b.u, sqp.last_multipliers(), rho);
            let local_a = ka <= 1e-6 && is_sampled_local_min(&p, &a.u, rho, &mut check_rng);
            let local_b = kb <= 1e-6 && is_sampled_local_min(&p, &b.u, rho, &mut check_rng);
            if local_a && local_b {
                differ_both_local += 1;
            }
        }
    }
    // the figures the report quotes (visible with --nocapture)
    eprintln!(
        "dense vs clarabel-sqp on {n} random states: KKT <= 1e-6 on {kkt_ok} (worst {worst_kkt:.1e}); \
         same objective (1e-6 rel.) and status on {agree}; differing but both verified local optima \
         {differ_both_local}; elastic {n_elastic}; clarabel-sqp scaled KKT <= 1e-6 on {sqp_kkt_ok}"
    );
    assert!(
        kkt_ok >= n * 99 / 100,
        "KKT <= 1e-6 on only {kkt_ok}/{n} (worst {worst_kkt:e})"
    );
    assert!(agree >= n * 95 / 100, "agreement on only {agree}/{n}");
    assert!(
        sqp_kkt_ok >= n * 99 / 100,
        "clarabel-sqp KKT <= 1e-6 on only {sqp_kkt_ok}/{n}"
    );
    assert!(
        agree + differ_both_local >= n * 98 / 100,
        "agree {agree}, differ but both local optima {differ_both_local}, of {n}"
    );
    // about 9 % of random states are infeasible (NOTES)
    assert!(
        (n / 50..n / 5).contains(&n_elastic),
        "{n_elastic} elastic of {n}"
    );
}

/// Direct minimisation of the L1 violation: a grid over two-piece constant accelerations per
/// vehicle, refined by projected subgradient descent from the best grid points.
fn min_violation_brute_force(p: &Problem) -> f64 {
    let levels: Vec<f64> = (0..9)
        .map(|i| p.a_min + (p.a_max - p.a_min) * i as f64 / 8.0)
        .collect();
    let mut best: Vec<(f64, [f64; NU])> = Vec::new();
    for &a in &levels {
        for &b in &levels {
            for &c in &levels {
                for &d in &levels {
                    let mut u = [0.0; NU];
                    for k in 0..5 {
                        u[k] = a;
                        u[5 + k] = b;
                        u[10 + k] = c;
                        u[15 + k] = d;
                    }
                    best.push((p.l1_violation(&u), u));
                }
            }
        }
    }
    best.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut overall = best[0].0;
    for (_, start) in best.iter().take(5) {
        let mut u = *start;
        let mut step = 0.5;
        for _ in 0..3000 {
            // subgradient of sum max(0, -c_i) is -sum_{violated} grad c_i
            let c = p.constraints(&u);
            let jm = p.constraint_jacobian(&u);
            let mut g = [0.0; NU];
            for i in 0..problem::NC {
                if c[i] < 0.0 {
                    for j in 0..NU {
                        g[j] -= jm[(i, j)];
                    }
                }
            }
            let gn = g.iter().map(|v| v * v).sum::<f64>().sqrt();
            if gn == 0.0 {
                break;
            }
            let mut trial = u;
            for j in 0..NU {
                trial[j] = (u[j] - step * g[j] / gn).clamp(p.a_min, p.a_max);
            }
            if p.l1_violation(&trial) < p.l1_violation(&u) {
                u = trial;
            } else {
                step *= 0.7;
            }
            if step < 1e-10 {
                break;
            }
        }
        overall = overall.min(p.l1_violation(&u));
    }
    overall
}

#[test]
fn elastic_answers_have_the_smallest_attainable_violation() {
    let sc = Scenario::default();
    let mut mpc = Mpc::new(sc, MpcSettings::default());
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let mut checked = 0;
    while checked < 8 {
        let (x, w) = random_case(&mut rng);
        let sol = mpc.solve_from(&x, &w, &[0.0; NU]);
        if sol.status != MpcStatus::Elastic {
            continue;
        }
        checked += 1;
        let p = mpc.problem(&x, &w);
        let ours = p.l1_violation(&sol.u);
        let direct = min_violation_brute_force(&p);
        assert!(
            direct > 0.0,
            "brute force found a feasible point for an `elastic` answer: {x:?}"
        );
        assert!(
            ours <= direct * (1.0 + 1e-4) + 1e-9,
            "elastic violation {ours} > direct minimum {direct} at {x:?} {w:?}"
        );
        assert!(sol.max_violation > mpc.settings().feasibility_tol);
    }
}

#[test]
fn non_finite_inputs_give_numerical_error_and_full_braking() {
    let mut mpc = Mpc::new(Scenario::default(), MpcSettings::default());
    let w = MpcWeights {
        a_u: 1.0,
        a_v: 1.0,
        h_u: 1.0,
        h_v: 1.0,
        s: 1000.0,
    };
    for x in [
        MpcState {
            d1: f64::NAN,
            v1: 5.0,
            d2: -30.0,
            v2: 5.0,
        },
        MpcState {
            d1: -20.0,
            v1: f64::INFINITY,
            d2: -30.0,
            v2: 5.0,
        },
    ] {
        let sol = mpc.step(&x, &w);
        assert_eq!(sol.status, MpcStatus::NumericalError);
        assert!(sol.u.iter().all(|v| v.is_finite()));
        assert_eq!(sol.u[0], Scenario::default().a_min);
    }
    let x = MpcState {
        d1: -20.0,
        v1: 5.0,
        d2: -30.0,
        v2: 5.0,
    };
    let bad_w = MpcWeights { a_v: f64::NAN, ..w };
    let sol = mpc.solve_from(&x, &bad_w, &[0.0; NU]);
    assert_eq!(sol.status, MpcStatus::NumericalError);
    // unusable scenario constants: an answer, no panic
    for sc in [
        Scenario {
            a_min: f64::NAN,
            ..Scenario::default()
        },
        Scenario {
            a_min: 5.0,
            ..Scenario::default()
        },
        Scenario {
            dt: 0.0,
            ..Scenario::default()
        },
        Scenario {
            horizon: 12,
            ..Scenario::default()
        },
    ] {
        for solver in [SolverKind::Dense, SolverKind::ClarabelSqp] {
            let mut m = Mpc::new(
                sc,
                MpcSettings {
                    solver,
                    ..Default::default()
                },
            );
            let sol = m.step(&x, &w);
            assert_eq!(sol.status, MpcStatus::NumericalError);
            assert!(sol.u.iter().all(|v| v.is_finite()));
        }
    }
    // a NaN start is replaced, not propagated
    let sol = mpc.solve_from(&x, &w, &[f64::NAN; NU]);
    assert_eq!(sol.status, MpcStatus::Solved);
}

/// Closed loop of the bench: apply u1_0 and the MPC's own u2_0 to both vehicles.
fn advance(x: &MpcState, u: &[f64; NU], dt: f64) -> MpcState {
    let (a1, a2) = (u[0], u[problem::H]);
    MpcState {
        d1: x.d1 + dt * x.v1 + 0.5 * dt * dt * a1,
        v1: x.v1 + dt * a1,
        d2: x.d2 + dt * x.v2 + 0.5 * dt * dt * a2,
        v2: x.v2 + dt * a2,
    }
}

#[test]
fn warm_started_steps_converge_to_kkt_points_in_fewer_iterations() {
    let sc = Scenario::default();
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let (mut warm_its, mut cold_its, mut n) = (0u32, 0u32, 0u32);
    let mut mpc = Mpc::new(sc, MpcSettings::default());
    let mut cold = Mpc::new(sc, MpcSettings::default());
    for _ in 0..10 {
        let (mut x, w) = random_case(&mut rng);
        mpc.reset();
        for k in 0..20 {
            let sol = mpc.step(&x, &w);
            let p = mpc.problem(&x, &w);
            if k > 0 && sol.status == MpcStatus::Solved {
                let kkt = p.kkt_residual(
                    &sol.u,
                    mpc.last_multipliers(),
                    mpc.settings().elastic_penalty,
                );
                assert!(kkt.max() <= 1e-6, "warm KKT {kkt:?}");
                let c = cold.solve_from(&x, &w, &[0.0; NU]);
                warm_its += sol.iterations;
                cold_its += c.iterations;
                n += 1;
            }
            x = advance(&x, &sol.u, sc.dt);
        }
    }
    assert!(n > 100);
    assert!(
        warm_its < cold_its,
        "warm {warm_its} vs cold {cold_its} iterations over {n} solves"
    );
}

/// A warm solve that fails (here: infinite box multipliers, so the first KKT error is not
/// finite) is retried cold before the Clarabel fallback: the answer is the cold solve's,
/// bit for bit, with its iterations; a failed cold solve is not retried.
#[test]
fn failed_warm_solves_are_retried_cold_before_the_fallback() {
    let sc = Scenario::default();
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    let poisoned = Multipliers {
        lower: [f64::INFINITY; NU],
        ..Default::default()
    };
    let mut solved = 0;
    for _ in 0..30 {
        let (x, w) = random_case(&mut rng);
        let mut a = Mpc::new(sc, MpcSettings::default());
        let mut b = Mpc::new(sc, MpcSettings::default());
        let cold = a.solve_from(&x, &w, &[0.0; NU]);
        let plan: [f64; NU] = std::array::from_fn(|_| rng.random_range(-3.0..3.0));
        let retried = b.solve_warm(&x, &w, &plan, &poisoned);
        assert_eq!(retried.u.map(f64::to_bits), cold.u.map(f64::to_bits));
        assert_eq!(retried.status, cold.status);
        assert_eq!(retried.iterations, cold.iterations);
        solved += usize::from(cold.status == MpcStatus::Solved);
    }
    assert!(solved >= 10, "{solved} of 30 cases solved");
    // a cold solve that fails goes to the fallback at once: its iterations are the 2 of the
    // interior-point method and the fallback's own (a cold retry would add 2 more)
    let set = MpcSettings {
        max_iter: 2,
        ..Default::default()
    };
    let mut fallbacks = 0;
    for _ in 0..10 {
        let (x, w) = random_case(&mut rng);
        let mut c = Mpc::new(sc, set.clone());
        let failed = c.solve_from(&x, &w, &[0.0; NU]);
        let p = c.problem(&x, &w);
        let mut qp = sqp_clarabel::QpCache::default();
        let alt = sqp_clarabel::solve(&mut qp, &p, &set, &[0.0; NU], None);
        if alt.outcome == IpmOutcome::Converged {
            assert_eq!(failed.u.map(f64::to_bits), alt.u.map(f64::to_bits));
            assert_eq!(failed.iterations, 2 + alt.iterations);
            fallbacks += 1;
        }
    }
    assert!(fallbacks >= 5, "{fallbacks} of 10 fallbacks converged");
}

#[test]
fn shift_moves_inputs_and_multipliers_one_step() {
    let mut u = [0.0; NU];
    let mut m = Multipliers::default();
    for i in 0..NU {
        u[i] = i as f64;
        m.lower[i] = i as f64;
    }
    for i in 0..problem::NC {
        m.rows[i] = i as f64;
    }
    let (u0, m0) = shift(&u, &m);
    assert_eq!(u0[0], 1.0);
    assert_eq!(u0[8], 9.0);
    assert_eq!(u0[9], 0.0);
    assert_eq!(u0[10], 11.0);
    assert_eq!(u0[19], 0.0);
    assert_eq!(m0.lower[10], 11.0);
    assert_eq!(m0.rows[0], 1.0);
    assert_eq!(m0.rows[9], 9.0);
    assert_eq!(m0.rows[39], 39.0);
}

#[test]
fn mpc_is_send_and_clone() {
    fn assert_send_clone<T: Send + Clone>() {}
    assert_send_clone::<Mpc>();
    let mut a = Mpc::new(
        Scenario::default(),
        MpcSettings {
            solver: SolverKind::ClarabelSqp,
            ..Default::default()
        },
    );
    let x = MpcState {
        d1: -20.0,
        v1: 5.0,
        d2: -30.0,
        v2: 5.0,
    };
    let w = MpcWeights {
        a_u: 1.0,
        a_v: 1.0,
        h_u: 1.0,
        h_v: 1.0,
        s: 1000.0,
    };
    let s1 = a.solve_from(&x, &w, &[0.0; NU]);
    let mut b = a.clone();
    let s2 = b.solve_from(&x, &w, &[0.0; NU]);
    assert_eq!(s1.u, s2.u);
}

/// The model options' constraint rows (SPEC sec. 9): both solvers reach KKT points of the
/// changed problem (checked by the closed-form residual), which honour the changed rows, and
/// mostly the same point.
#[test]
fn constraint_variants_solve_to_kkt_points_of_their_own_problem() {
    use crate::mpc::{HdvSpeedBound, MpcModel, Safety};
    let sc = Scenario::default();
    let variants = [
        MpcModel {
            hdv_speed_bound: HdvSpeedBound::Both,
            safety_margin: 1e-3,
            ..Default::default()
        },
        MpcModel {
            hdv_speed_bound: HdvSpeedBound::None,
            safety: Safety::None,
            ..Default::default()
        },
    ];
    for model in variants {
        let c = Constraints::of(&model);
        let mut dense = Mpc::new(sc, MpcSettings::default());
        let mut sqp = Mpc::new(
            sc,
            MpcSettings {
                solver: SolverKind::ClarabelSqp,
                ..Default::default()
            },
        );
        dense.set_constraints(c);
        sqp.set_constraints(c);
        let rho = dense.settings().elastic_penalty;
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let (mut solved, mut agree) = (0, 0);
        for _ in 0..200 {
            let (x, w) = random_case(&mut rng);
            let a = dense.solve_from(&x, &w, &[0.0; NU]);
            let p = dense.problem(&x, &w);
            if a.status != MpcStatus::Solved {
                continue;
            }
            solved += 1;
            assert!(p.kkt_residual(&a.u, dense.last_multipliers(), rho).max() <= 1e-6);
            let tr = p.trajectory(&a.u);
            for k in 0..H {
                let d2 = tr.d1[k] * tr.d1[k] + tr.d2[k] * tr.d2[k];
                if model.safety == Safety::Hard {
                    assert!(
                        d2 >= 100.0 + model.safety_margin - 1e-5,
                        "{x:?}: D^2 = {d2}"
                    );
                }
                if model.hdv_speed_bound == HdvSpeedBound::Both {
                    assert!(tr.v2[k] <= 12.0 + 1e-6 && tr.v2[k] >= -1e-6, "{x:?}");
                }
            }
            let b = sqp.solve_from(&x, &w, &[0.0; NU]);
            if b.status == MpcStatus::Solved
                && rel_diff(p.objective(&a.u), p.objective(&b.u)) <= 1e-6
            {
                agree += 1;
            }
        }
        assert!(solved > 100, "{model:?}: {solved} solved");
        assert!(
            agree * 10 >= solved * 9,
            "{model:?}: {agree} of {solved} agree"
        );
    }
}

/// Dropping the safety rows makes the states where SPEC's MPC must go elastic solvable, and
/// the two-sided HDV speed bound makes a speeding human infeasible.
#[test]
fn dropped_safety_and_the_hdv_speed_ceiling_change_feasibility() {
    use crate::mpc::{HdvSpeedBound, MpcModel, Safety};
    let sc = Scenario::default();
    let w = MpcWeights {
        a_u: 1.0,
        a_v: 1.0,
        h_u: 1.0,
        h_v: 1.0,
        s: 1000.0,
    };
    // both 3 m before the conflict at 10 m/s: no braking keeps D >= 10
    let close = MpcState {
        d1: -3.0,
        v1: 10.0,
        d2: -3.0,
        v2: 10.0,
    };
    let status = |model: MpcModel, x: &MpcState| {
        let mut mpc = Mpc::new(sc, MpcSettings::default());
        mpc.set_constraints(Constraints::of(&model));
        mpc.solve_from(x, &w, &[0.0; NU]).status
    };
    let spec = MpcModel::default();
    assert_eq!(status(spec, &close), MpcStatus::Elastic);
    let no_safety = MpcModel {
        safety: Safety::None,
        ..spec
    };
    assert_eq!(status(no_safety, &close), MpcStatus::Solved);
    // a human at 14 m/s far from the CAV: 14 - 5 * 0.2 = 13 > 12 after one step
    let fast = MpcState {
        d1: -50.0,
        v1: 10.0,
        d2: 40.0,
        v2: 14.0,
    };
    assert_eq!(status(spec, &fast), MpcStatus::Solved);
    let ceiling = MpcModel {
        hdv_speed_bound: HdvSpeedBound::Both,
        ..spec
    };
    assert_eq!(status(ceiling, &fast), MpcStatus::Elastic);
}

/// A warm solve that ends without converging is retried cold in its own lane, then falls back
/// to Clarabel (or not): every lane's solutions are `Mpc::step`'s bit for bit at both widths.
/// With three iterations most warm solves between unrelated states end at the cap, so the
/// retry and the fallback both run often, in lanes that other solves keep busy.
#[test]
fn lanes_retry_cold_and_fall_back_as_step_does() {
    const STEPS: usize = 12;
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    for (eight, fallback) in [(false, true), (true, true), (false, false), (true, false)] {
        let proto = Mpc::new(
            Scenario::default(),
            MpcSettings {
                max_iter: 3,
                fallback,
                ..Default::default()
            },
        );
        let mut lanes = MpcLanes::with_lanes(&proto, eight);
        let n = lanes.lanes();
        let cases: Vec<Vec<(MpcState, MpcWeights)>> = (0..n)
            .map(|_| (0..STEPS).map(|_| random_case(&mut rng)).collect())
            .collect();
        let want: Vec<Vec<MpcSolution>> = cases
            .iter()
            .map(|seq| {
                let mut mpc = proto.clone();
                seq.iter().map(|(x, w)| mpc.step(x, w)).collect()
            })
            .collect();
        let mut got: Vec<Vec<MpcSolution>> = vec![Vec::new(); n];
        let mut pending = vec![false; n];
        let mut ready = Vec::new();
        loop {
            for l in 0..n {
                while !pending[l] && got[l].len() < STEPS {
                    let (x, w) = &cases[l][got[l].len()];
                    match lanes.submit(l, x, w) {
                        Some(sol) => got[l].push(sol),
                        None => pending[l] = true,
                    }
                }
            }
            if !pending.contains(&true) {
                break;
            }
            lanes.advance(&mut ready);
            for (l, sol) in ready.drain(..) {
                assert!(pending[l], "lane {l} answered twice");
                pending[l] = false;
                got[l].push(sol);
            }
        }
        let (mut retried, mut fell_back) = (0, 0);
        for (g, w) in got.iter().flatten().zip(want.iter().flatten()) {
            assert_eq!(g.u.map(f64::to_bits), w.u.map(f64::to_bits));
            assert_eq!(
                (g.status, g.iterations, g.max_violation.to_bits()),
                (w.status, w.iterations, w.max_violation.to_bits())
            );
            // the warm solve's 3 iterations and the cold one's; the fallback's SQP iterations
            retried += usize::from(w.iterations > 3);
            fell_back += usize::from(w.iterations > 6);
        }
        assert!(retried >= n * STEPS / 4, "{retried} retried");
        assert_eq!(fell_back >= n, fallback, "{fell_back} fell back");
    }
}
