//! Closed-loop throughput (SPEC sec. 6), single-threaded, in runs per second:
//! - `known/mpc`: the BO stage's unit of work (p1, p2, v1, v2 ~ U[0, 10], log10 omega_1 and
//!   log10 omega_2 ~ U(-2, 2)^2, L_max = 300); target >= 400 runs/s per core;
//! - `bayopt/mpc`, `svo/mpc`: evaluation scenarios (p1 = 0, v1 = 10, p2 ~ U(-10, 10),
//!   v2 ~ U(5, 12), L_max = 200); target >= 200 runs/s per core;
//! - the same loops with the trivial `CruisePlanner` (`*/cruise`): the cost of everything but
//!   the MPC (simulated human, estimator, bookkeeping);
//! - one estimator update on a full window (`estimator/*`) and one human response.
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::time::Duration;

use mpcbo::estimate::{Irl, IrlSettings, Svo, SvoSettings, Transition, Window};
use mpcbo::hdv::{self, HumanWeights};
use mpcbo::model::Scenario;
use mpcbo::mpc::{Mpc, MpcSettings};
use mpcbo::sim::{
    simulate, BilinearTable, CruisePlanner, InitialState, Planner, SimSettings, Strategy, WeightMap,
};

/// Runs per measured batch. Run lengths vary from ~20 to 300 steps, so a batch must be large
/// for its mean to be the distribution's: with 40 runs the known/mpc figure depended on the
/// draw by ~10 %.
const RUNS: usize = 200;

struct Case {
    strategy: Strategy,
    x0: InitialState,
    omega2: [f64; 2],
}

fn lw(rng: &mut ChaCha8Rng) -> f64 {
    libm::pow(10f64, rng.random_range(-2.0..2.0))
}

fn bo_cases(seed: u64) -> Vec<Case> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..RUNS)
        .map(|_| {
            let omega1 = [lw(&mut rng), lw(&mut rng)];
            let x0 = InitialState {
                p1: rng.random_range(0.0..10.0),
                v1: rng.random_range(0.0..10.0),
                p2: rng.random_range(0.0..10.0),
                v2: rng.random_range(0.0..10.0),
            };
            Case {
                strategy: Strategy::Known { omega1 },
                x0,
                omega2: [lw(&mut rng), lw(&mut rng)],
            }
        })
        .collect()
}

fn eval_cases(seed: u64, strategy: Strategy) -> Vec<Case> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..RUNS)
        .map(|_| {
            let x0 = InitialState {
                p1: 0.0,
                v1: 10.0,
                p2: rng.random_range(-10.0..10.0),
                v2: rng.random_range(5.0..12.0),
            };
            Case {
                strategy,
                x0,
                omega2: [lw(&mut rng), lw(&mut rng)],
            }
        })
        .collect()
}

/// A 9x9 table over [-2, 2]^2 shaped like the authors' (a_u, a_v rising with the HDV's speed weight).
fn table() -> BilinearTable {
    let mut rows = Vec::new();
    for i in 0..9 {
        for j in 0..9 {
            let (u, v) = (-2.0 + 0.5 * i as f64, -2.0 + 0.5 * j as f64);
            rows.push([u, v, 0.5 + 0.3 * u, 1.5 + 0.25 * v]);
        }
    }
    BilinearTable::from_rows(&rows).unwrap()
}

fn run_all<P: Planner>(
    sc: &Scenario,
    p: &mut P,
    cases: &[Case],
    map: &dyn WeightMap,
    steps_max: usize,
) -> f64 {
    let settings = SimSettings {
        steps_max,
        ..SimSettings::default()
    };
    let mut acc = 0.0;
    for c in cases {
        let run = simulate(sc, p, &c.strategy, Some(map), &c.x0, c.omega2, &settings).unwrap();
        acc += run.outcome.cost;
    }
    acc
}

fn loops(c: &mut Criterion) {
    let sc = Scenario::default();
    let map = table();
    let mut g = c.benchmark_group("closed_loop");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(8))
        .warm_up_time(Duration::from_secs(1));
    g.throughput(Throughput::Elements(RUNS as u64));
    let sets: [(&str, Vec<Case>, usize); 3] = [
        ("known", bo_cases(1), 300),
        ("bayopt", eval_cases(2, Strategy::Bayopt), 200),
        ("svo", eval_cases(2, Strategy::Svo), 200),
    ];
    for (name, cases, steps_max) in &sets {
        let mut mpc = Mpc::new(sc, MpcSettings::default());
        g.bench_function(BenchmarkId::new(*name, "mpc"), |b| {
            b.iter(|| black_box(run_all(&sc, &mut mpc, cases, &map, *steps_max)))
        });
        let mut cruise = CruisePlanner::new(sc);
        g.bench_function(BenchmarkId::new(*name, "cruise"), |b| {
            b.iter(|| black_box(run_all(&sc, &mut cruise, cases, &map, *steps_max)))
        });
    }
    g.finish();
}

fn parts(c: &mut Criterion) {
    let sc = Scenario::default();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let truth = HumanWeights {
        h_u: 0.3,
        h_v: 5.0,
        s: sc.s,
    };
    // A full window of the human's transitions against a CAV at constant speed.
    let mut window = Window::new(20);
    let (mut d1, v1, mut d2, mut v2) = (-40.0, 10.0, -45.0, 9.0);
    for _ in 0..20 {
        let x = mpcbo::mpc::MpcState { d1, v1, d2, v2 };
        let u = hdv::respond(&sc, &x, &truth);
        d1 += sc.dt * v1;
        d2 += sc.dt * v2 + 0.5 * sc.dt * sc.dt * u;
        v2 += sc.dt * u;
        let next = mpcbo::mpc::MpcState { d1, v1, d2, v2 };
        window.push(&sc, Transition { x, u2: u, next });
    }
    let mut g = c.benchmark_group("parts");
    g.sample_size(20)
        .measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500));
    g.bench_function("estimator/irl_update", |b| {
        b.iter(|| {
            let mut irl = Irl::new(&sc, IrlSettings::default());
            black_box(irl.update(&sc, &window))
        })
    });
    g.bench_function("estimator/svo_update", |b| {
        b.iter(|| {
            let mut svo = Svo::new(SvoSettings::default());
            black_box(svo.update(&sc, &window))
        })
    });
    let states: Vec<_> = (0..64)
        .map(|_| mpcbo::mpc::MpcState {
            d1: rng.random_range(-50.0..10.0),
            v1: rng.random_range(0.0..12.0),
            d2: rng.random_range(-50.0..10.0),
            v2: rng.random_range(0.0..12.0),
        })
        .collect();
    g.throughput(Throughput::Elements(states.len() as u64));
    g.bench_function("hdv/respond", |b| {
        b.iter(|| {
            states
                .iter()
                .map(|x| hdv::respond(&sc, x, &truth))
                .sum::<f64>()
        })
    });
    g.finish();
}

criterion_group!(benches, loops, parts);
criterion_main!(benches);
