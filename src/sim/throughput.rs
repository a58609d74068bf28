//! The closed-loop throughput benchmark behind `mpcbo bench closed-loop`: the one-loop path
//! ([`simulate_each`], one loop after the other with one planner) and the lane path
//! ([`simulate_many`], whose MPC solves run across SIMD lanes) side by side, in one process
//! and on one thread, on four batches that stand for the experiment's work:
//! - `known/spec`, `known/authors-bo`: the BO stage's loops (starts p, v ~ U[0, 10] as the
//!   `sample_initial_conditions` stage draws them, log10 CAV weights ~ U[-2, 2]^2, human
//!   weights on the 9x9 grid, L_max = 300), under SPEC's model and the authors' BO model;
//! - `svo/authors-sim`, `bayopt/authors-sim`: the evaluation's loops (SPEC sec. 7.1: p1 = 0,
//!   v1 = 10, p2 ~ U[-10, 10], v2 ~ U[5, 12], log10 human weights ~ U[-2, 2]^2), under the
//!   authors' evaluation model, BayOpt reading a 9x9 table shaped like the authors'.
//!
//! It measures wall time, which is the only impure thing here: a result of the benchmark is
//! the medians of interleaved repeats, and whether both paths gave the same bits.
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{
    simulate_each, simulate_many, BilinearTable, InitialState, Job, SimSettings, Strategy,
};
use crate::float;
use crate::model::Scenario;
use crate::mpc::{Mpc, MpcSettings};
use crate::sim::Preset;

/// One batch of the benchmark.
#[derive(Debug, Clone)]
pub struct Batch {
    pub name: &'static str,
    pub jobs: Vec<Job>,
}

/// The four batches of `n` loops each, drawn from `seed`.
pub fn batches(seed: u64, n: usize) -> Vec<Batch> {
    let lw = |rng: &mut ChaCha8Rng| float::pow(10f64, rng.random_range(-2.0..=2.0));
    let grid = |rng: &mut ChaCha8Rng| float::pow(10f64, -2.0 + 0.5 * rng.random_range(0..9) as f64);
    let settings = |preset: Preset| SimSettings {
        model: preset.options(),
        ..SimSettings::default()
    };
    let known = |preset: Preset, seed: u64| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| Job {
                strategy: Strategy::Known {
                    omega1: [lw(&mut rng), lw(&mut rng)],
                },
                x0: InitialState {
                    p1: rng.random_range(0.0..=10.0),
                    v1: rng.random_range(0.0..=10.0),
                    p2: rng.random_range(0.0..=10.0),
                    v2: rng.random_range(0.0..=10.0),
                },
                omega2_true: [grid(&mut rng), grid(&mut rng)],
                settings: settings(preset),
            })
            .collect()
    };
    let evaluation = |strategy: Strategy, seed: u64| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| Job {
                strategy,
                x0: InitialState {
                    p1: 0.0,
                    v1: 10.0,
                    p2: rng.random_range(-10.0..=10.0),
                    v2: rng.random_range(5.0..=12.0),
                },
                omega2_true: [lw(&mut rng), lw(&mut rng)],
                settings: SimSettings {
                    steps_max: 200,
                    ..settings(Preset::AuthorsSim)
                },
            })
            .collect()
    };
    vec![
        Batch {
            name: "known/spec",
            jobs: known(Preset::Spec, seed),
        },
        Batch {
            name: "known/authors-bo",
            jobs: known(Preset::AuthorsBo, seed),
        },
        Batch {
            name: "svo/authors-sim",
            jobs: evaluation(Strategy::Svo, seed + 1),
        },
        Batch {
            name: "bayopt/authors-sim",
            jobs: evaluation(Strategy::Bayopt, seed + 1),
        },
    ]
}

/// A 9x9 table over [-2, 2]^2 shaped like the authors' (a_u, a_v rising with the human's
/// speed weight), for BayOpt.
pub fn table() -> BilinearTable {
    let mut rows = Vec::new();
    for i in 0..9 {
        for j in 0..9 {
            let (u, v) = (-2.0 + 0.5 * i as f64, -2.0 + 0.5 * j as f64);
            rows.push([u, v, 0.5 + 0.3 * u, 1.5 + 0.25 * v]);
        }
    }
    // nine distinct nodes per axis and finite values: the table is valid by construction
    BilinearTable::from_rows(&rows).unwrap_or_else(|e| unreachable!("benchmark table: {e}"))
}

/// What one batch measured.
#[derive(Debug, Clone)]
pub struct Timing {
    pub name: &'static str,
    pub loops: usize,
    /// Mean closed-loop steps per loop and MPC iterations per step.
    pub steps_per_loop: f64,
    pub iterations_per_step: f64,
    /// Wall seconds per repeat, one-loop path and lane path.
    pub one_loop_s: Vec<f64>,
    pub lanes_s: Vec<f64>,
    /// Both paths gave every outcome bit for bit.
    pub identical: bool,
}

/// The median of `v` (the mean of the middle two for an even length).
pub fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => s[n / 2],
        _ => 0.5 * (s[n / 2 - 1] + s[n / 2]),
    }
}

/// Runs `batch` `repeats` times on each path, alternating them, on the calling thread (the
/// lane path in a one-thread pool).
pub fn measure(batch: &Batch, settings: &MpcSettings, repeats: usize) -> Timing {
    let sc = Scenario::default();
    let map = table();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build();
    let mut timing = Timing {
        name: batch.name,
        loops: batch.jobs.len(),
        steps_per_loop: 0.0,
        iterations_per_step: 0.0,
        one_loop_s: Vec::new(),
        lanes_s: Vec::new(),
        identical: true,
    };
    for _ in 0..repeats {
        let mut mpc = Mpc::new(sc, settings.clone());
        let t0 = Instant::now();
        let one = simulate_each(&sc, &mut mpc, Some(&map), &batch.jobs);
        timing.one_loop_s.push(t0.elapsed().as_secs_f64());
        let proto = Mpc::new(sc, settings.clone());
        let t0 = Instant::now();
        let lanes = match &pool {
            Ok(pool) => pool.install(|| simulate_many(&sc, &proto, Some(&map), &batch.jobs)),
            Err(_) => simulate_many(&sc, &proto, Some(&map), &batch.jobs),
        };
        timing.lanes_s.push(t0.elapsed().as_secs_f64());
        // Debug prints every f64 in its shortest round-trip form: equal text, equal bits
        timing.identical &= format!("{one:?}") == format!("{lanes:?}");
        let (mut steps, mut iters) = (0usize, 0u64);
        for r in one.iter().flatten() {
            steps += r.outcome.steps;
            iters += r.outcome.solver_iterations;
        }
        timing.steps_per_loop = steps as f64 / batch.jobs.len().max(1) as f64;
        timing.iterations_per_step = iters as f64 / steps.max(1) as f64;
    }
    timing
}
