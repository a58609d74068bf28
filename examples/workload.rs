//! A fixed, seeded closed-loop workload for profiling (callgrind, perf) and for comparing
//! outcomes across solver changes:
//! `workload <known|bayopt|svo> <runs> [tol] [out.jsonl|-] [mu_warm]`.
//! `known` draws the BO stage's distribution (p1, p2, v1, v2 ~ U[0, 10], log10 omega_1 and
//! log10 omega_2 ~ U(-2, 2)^2, L_max = 300); `bayopt`/`svo` the evaluation's (p1 = 0, v1 = 10,
//! p2 ~ U(-10, 10), v2 ~ U(5, 12), L_max = 200, a fixed 9x9 map). Prints the CPU time, the
//! runs per second and the mean steps; writes one outcome per line when given a file.
use std::io::Write;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use mpcbo::model::Scenario;
use mpcbo::mpc::{Mpc, MpcSettings};
use mpcbo::sim::{simulate, BilinearTable, InitialState, SimSettings, Strategy};

fn lw(rng: &mut ChaCha8Rng) -> f64 {
    libm::pow(10f64, rng.random_range(-2.0..2.0))
}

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

fn cpu_seconds() -> f64 {
    // process CPU time from /proc/self/stat (utime + stime, clock ticks of 1/100 s)
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let f: Vec<&str> = s
        .rsplit(')')
        .next()
        .unwrap_or("")
        .split_whitespace()
        .collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let kind = args.get(1).map(String::as_str).unwrap_or("known");
    let n: usize = args.get(2).and_then(|v| v.parse().ok()).unwrap_or(200);
    let mut mset = MpcSettings::default();
    if let Some(t) = args.get(3).and_then(|v| v.parse().ok()) {
        mset.tol = t;
    }
    let out = args.get(4).filter(|p| p.as_str() != "-");
    if let Some(m) = args.get(5).and_then(|v| v.parse().ok()) {
        mset.mu_warm = m;
    }
    let sc = Scenario::default();
    let map = table();
    let mut mpc = Mpc::new(sc, mset);
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    let mut lines = Vec::new();
    let t0 = cpu_seconds();
    let (mut steps, mut iters) = (0usize, 0u64);
    for _ in 0..n {
        let (strategy, x0, steps_max) = if kind == "known" {
            let omega1 = [lw(&mut rng), lw(&mut rng)];
            let x0 = InitialState {
                p1: rng.random_range(0.0..10.0),
                v1: rng.random_range(0.0..10.0),
                p2: rng.random_range(0.0..10.0),
                v2: rng.random_range(0.0..10.0),
            };
            (Strategy::Known { omega1 }, x0, 300)
        } else {
            let x0 = InitialState {
                p1: 0.0,
                v1: 10.0,
                p2: rng.random_range(-10.0..10.0),
                v2: rng.random_range(5.0..12.0),
            };
            let s = if kind == "svo" {
                Strategy::Svo
            } else {
                Strategy::Bayopt
            };
            (s, x0, 200)
        };
        let omega2 = [lw(&mut rng), lw(&mut rng)];
        let settings = SimSettings {
            steps_max,
            ..SimSettings::default()
        };
        let run = simulate(&sc, &mut mpc, &strategy, Some(&map), &x0, omega2, &settings).unwrap();
        steps += run.outcome.steps;
        iters += run.outcome.solver_iterations;
        if out.is_some() {
            lines.push(serde_json::to_string(&run.outcome).unwrap());
        }
    }
    let cpu = cpu_seconds() - t0;
    println!(
        "{kind}: {n} runs, {:.1} steps/run, {:.2} iterations/step, {:.2} s CPU, {:.0} runs/s",
        steps as f64 / n as f64,
        iters as f64 / steps as f64,
        cpu,
        n as f64 / cpu
    );
    if let Some(path) = out {
        let mut f = std::fs::File::create(path).unwrap();
        for l in lines {
            writeln!(f, "{l}").unwrap();
        }
    }
}
