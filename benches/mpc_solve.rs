//! `cargo bench --bench mpc_solve`: time per MPC solve (SPEC sec. 2), cold (zero start) and
//! warm (start from the previous solution shifted by one step), both solvers, on the same
//! feasible instances taken along closed-loop trajectories (u1_0 and the MPC's own u2_0
//! applied to both vehicles from random initial states).
//!
//! Besides criterion's means it prints the per-solve distribution (median, p90 over the
//! instances) of each instance's median time over 5 passes, after one warm-up pass (a single
//! cold pass read ~40 % high: page faults, branch predictors, clock ramp-up).
use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion};
use mpcbo::model::Scenario;
use mpcbo::mpc::{
    shift, Mpc, MpcSettings, MpcState, MpcStatus, MpcWeights, Multipliers, SolverKind, NU,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One feasible closed-loop instance with its warm start.
struct Instance {
    x: MpcState,
    w: MpcWeights,
    u0: [f64; NU],
    m0: Multipliers,
}

fn instances() -> Vec<Instance> {
    let sc = Scenario::default();
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let mut mpc = Mpc::new(sc, MpcSettings::default());
    let mut out = Vec::new();
    while out.len() < 600 {
        let mut x = MpcState {
            d1: rng.random_range(-50.0..-20.0),
            v1: rng.random_range(0.0..12.0),
            d2: rng.random_range(-65.0..-20.0),
            v2: rng.random_range(0.0..12.0),
        };
        let mut lw = || libm::pow(10f64, rng.random_range(-2.0..2.0));
        let w = MpcWeights {
            a_u: lw(),
            a_v: lw(),
            h_u: lw(),
            h_v: lw(),
            s: 1000.0,
        };
        mpc.reset();
        let mut prev: Option<([f64; NU], Multipliers)> = None;
        for _ in 0..30 {
            let sol = mpc.step(&x, &w);
            if sol.status != MpcStatus::Solved {
                break;
            }
            if let Some((u, m)) = prev {
                let (u0, m0) = shift(&u, &m);
                out.push(Instance { x, w, u0, m0 });
            }
            prev = Some((sol.u, *mpc.last_multipliers()));
            let (a1, a2, t) = (sol.u[0], sol.u[NU / 2], sc.dt);
            x = MpcState {
                d1: x.d1 + t * x.v1 + 0.5 * t * t * a1,
                v1: x.v1 + t * a1,
                d2: x.d2 + t * x.v2 + 0.5 * t * t * a2,
                v2: x.v2 + t * a2,
            };
        }
    }
    out
}

fn percentiles(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    let at = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    (at(0.5), at(0.9))
}

fn distribution(name: &str, inst: &[Instance], solver: SolverKind, warm: bool) {
    let mut mpc = Mpc::new(
        Scenario::default(),
        MpcSettings {
            solver,
            ..Default::default()
        },
    );
    // one warm-up pass (page faults, branch predictors, clock ramp-up), then PASSES timed
    // passes; each instance's time is its median over the passes
    const PASSES: usize = 5;
    let mut per_pass: Vec<Vec<f64>> = (0..=PASSES)
        .map(|_| Vec::with_capacity(inst.len()))
        .collect();
    let mut iters = Vec::with_capacity(inst.len());
    let mut solved = 0;
    for (pass, times) in per_pass.iter_mut().enumerate() {
        for i in inst {
            let t = Instant::now();
            let sol = if warm {
                mpc.solve_warm(&i.x, &i.w, &i.u0, &i.m0)
            } else {
                mpc.solve_from(&i.x, &i.w, &[0.0; NU])
            };
            times.push(t.elapsed().as_secs_f64() * 1e6);
            if pass == 0 {
                iters.push(sol.iterations as f64);
                solved += (sol.status == MpcStatus::Solved) as usize;
            }
        }
    }
    let times: Vec<f64> = (0..inst.len())
        .map(|k| percentiles(per_pass[1..].iter().map(|t| t[k]).collect()).0)
        .collect();
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    let max = times.iter().cloned().fold(0.0, f64::max);
    let (m, p90) = percentiles(times);
    let (im, ip90) = percentiles(iters);
    println!(
        "mpc_solve {name}: {} instances, median {m:.1} us, p90 {p90:.1} us, mean {mean:.1} us, max {max:.0} us; iterations median {im}, p90 {ip90}; solved {solved}",
        inst.len()
    );
}

fn bench(c: &mut Criterion) {
    let inst = instances();
    for (name, solver, warm) in [
        ("dense/cold", SolverKind::Dense, false),
        ("dense/warm", SolverKind::Dense, true),
        ("clarabel-sqp/cold", SolverKind::ClarabelSqp, false),
        ("clarabel-sqp/warm", SolverKind::ClarabelSqp, true),
    ] {
        distribution(name, &inst, solver, warm);
    }
    let mut g = c.benchmark_group("mpc_solve");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    for (name, solver, warm) in [
        ("dense/cold", SolverKind::Dense, false),
        ("dense/warm", SolverKind::Dense, true),
        ("clarabel-sqp/cold", SolverKind::ClarabelSqp, false),
        ("clarabel-sqp/warm", SolverKind::ClarabelSqp, true),
    ] {
        let mut mpc = Mpc::new(
            Scenario::default(),
            MpcSettings {
                solver,
                ..Default::default()
            },
        );
        let mut k = 0usize;
        g.bench_function(name, |b| {
            b.iter(|| {
                let i = &inst[k % inst.len()];
                k += 1;
                let sol = if warm {
                    mpc.solve_warm(&i.x, &i.w, &i.u0, &i.m0)
                } else {
                    mpc.solve_from(&i.x, &i.w, &[0.0; NU])
                };
                black_box(sol)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
