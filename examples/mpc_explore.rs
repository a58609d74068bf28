//! Prints solve statistics of both MPC solvers on random states (exploration aid).
use mpcbo::model::Scenario;
use mpcbo::mpc::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

fn main() {
    if std::env::args().nth(1).as_deref() == Some("one") {
        let x = MpcState {
            d1: -6.342006540993516,
            v1: 11.484962075952712,
            d2: -6.109690128628465,
            v2: 7.014660855594885,
        };
        let w = MpcWeights {
            a_u: 0.32538031179706256,
            a_v: 0.4464029616384913,
            h_u: 0.24458867340153953,
            h_v: 1.0500408585411027,
            s: 1000.0,
        };
        let mut sqp = Mpc::new(
            Scenario::default(),
            MpcSettings {
                solver: SolverKind::ClarabelSqp,
                ..Default::default()
            },
        );
        let b = sqp.solve_from(&x, &w, &[0.0; NU]);
        println!("{b:?}");
        let mut d = Mpc::new(
            Scenario::default(),
            MpcSettings {
                fallback: false,
                ..Default::default()
            },
        );
        let a = d.solve_from(&x, &w, &[0.0; NU]);
        let pr = d.problem(&x, &w);
        println!(
            "dense {a:?} penalty {:.12e}",
            pr.obj_scale * a.objective + 1e4 * pr.l1_violation(&a.u)
        );
        return;
    }
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(200);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let sc = Scenario::default();
    let mut dense = Mpc::new(
        sc,
        MpcSettings {
            fallback: false,
            ..Default::default()
        },
    );
    let mut sqp = Mpc::new(
        sc,
        MpcSettings {
            solver: SolverKind::ClarabelSqp,
            ..Default::default()
        },
    );
    let mut times = vec![];
    let mut its = vec![];
    let mut agree = 0;
    let mut st = std::collections::BTreeMap::new();
    let mut st2 = std::collections::BTreeMap::new();
    let mut sqp_times = vec![];
    for _ in 0..n {
        let x = MpcState {
            d1: rng.random_range(-50.0..10.0),
            v1: rng.random_range(0.0..12.0),
            d2: rng.random_range(-65.0..10.0),
            v2: rng.random_range(0.0..12.0),
        };
        let w = MpcWeights {
            a_u: 10f64.powf(rng.random_range(-2.0..2.0)),
            a_v: 10f64.powf(rng.random_range(-2.0..2.0)),
            h_u: 10f64.powf(rng.random_range(-2.0..2.0)),
            h_v: 10f64.powf(rng.random_range(-2.0..2.0)),
            s: 1000.0,
        };
        let t = Instant::now();
        let a = dense.solve_from(&x, &w, &[0.0; NU]);
        times.push(t.elapsed().as_secs_f64() * 1e6);
        let kkt = dense
            .problem(&x, &w)
            .kkt_residual(
                &a.u,
                dense.last_multipliers(),
                dense.settings().elastic_penalty,
            )
            .max();
        its.push(a.iterations);
        *st.entry(a.status.as_str()).or_insert(0) += 1;
        let t = Instant::now();
        let b = sqp.solve_from(&x, &w, &[0.0; NU]);
        sqp_times.push(t.elapsed().as_secs_f64() * 1e6);
        let kkt2 = sqp
            .problem(&x, &w)
            .kkt_residual(&b.u, sqp.last_multipliers(), sqp.settings().elastic_penalty)
            .max();
        *st2.entry(b.status.as_str()).or_insert(0) += 1;
        let rel = (a.objective - b.objective).abs() / a.objective.abs().max(1.0);
        if rel < 1e-6 {
            agree += 1;
        } else {
            println!("differ: {x:?} {w:?} dense {} {:?} it {} kkt {kkt:.1e} | sqp {} {:?} it {} kkt {kkt2:.1e}", a.objective, a.status, a.iterations, b.objective, b.status, b.iterations);
        }
        if kkt > 1e-6 {
            println!(
                "dense kkt {kkt:.2e} status {:?} it {}",
                a.status, a.iterations
            );
        }
    }
    let q = |v: &mut Vec<f64>, p: f64| {
        v.sort_by(|a, b| a.partial_cmp(b).unwrap());
        v[((v.len() - 1) as f64 * p) as usize]
    };
    println!("dense statuses {st:?}; sqp {st2:?}; agree {agree}/{n}");
    println!(
        "dense time median {:.1} p90 {:.1} max {:.1}",
        q(&mut times, 0.5),
        q(&mut times, 0.9),
        q(&mut times, 1.0)
    );
    let mut itf: Vec<f64> = its.iter().map(|&i| i as f64).collect();
    println!(
        "dense iters median {} p90 {} max {}",
        q(&mut itf, 0.5),
        q(&mut itf, 0.9),
        q(&mut itf, 1.0)
    );
    println!(
        "sqp time median {:.1} p90 {:.1}",
        q(&mut sqp_times, 0.5),
        q(&mut sqp_times, 0.9)
    );
}
#[allow(dead_code)]
fn one() {}
