use mpcbo::model::Scenario;
use mpcbo::mpc::{shift, Mpc, MpcSettings, MpcState, MpcStatus, MpcWeights, Multipliers, NU};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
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
        let mut lw = || 10f64.powf(rng.random_range(-2.0..2.0));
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
fn main() {
    let inst = instances();
    let warm = std::env::args().nth(1).as_deref() == Some("warm");
    let set: MpcSettings =
        serde_json::from_str(&std::env::var("SET").unwrap_or("{}".into())).unwrap();
    let mut mpc = Mpc::new(Scenario::default(), set);
    let mut acc = 0.0;
    let mut its = 0u64;
    let t = std::time::Instant::now();
    let reps = if std::env::var("SET")
        .map(|s| s.contains("clarabel"))
        .unwrap_or(false)
    {
        2
    } else {
        50
    };
    for _ in 0..reps {
        for i in &inst {
            let s = if warm {
                mpc.solve_warm(&i.x, &i.w, &i.u0, &i.m0)
            } else {
                mpc.solve_from(&i.x, &i.w, &[0.0; NU])
            };
            acc += s.u[0];
            its += s.iterations as u64;
        }
    }
    println!(
        "{acc} its {:.2} {:.2} us/solve",
        its as f64 / (reps as f64 * inst.len() as f64),
        t.elapsed().as_secs_f64() * 1e6 / (reps as f64 * inst.len() as f64)
    );
}
