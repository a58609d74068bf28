//! GP fit and one BO run: the speed targets of issue 4 (a GP fit of ~1-3 ms per BO step,
//! well under 0.1 s of GP/EI work per 30-evaluation run). Short measurement on purpose.
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use mpcbo::bo::benchmark::{self, TestFunction};
use mpcbo::bo::BoSettings;
use mpcbo::gp::{Gp, GpSettings};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn bench(c: &mut Criterion) {
    let f = TestFunction::Branin;
    let dom = f.domain();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for n in [15usize, 30, 81] {
        let x: Vec<Vec<f64>> = (0..n)
            .map(|_| {
                dom.iter()
                    .map(|(l, h)| l + (h - l) * rng.random::<f64>())
                    .collect()
            })
            .collect();
        let y: Vec<f64> = x.iter().map(|p| f.value(p)).collect();
        c.bench_function(&format!("gp_fit_n{n}"), |b| {
            b.iter(|| {
                Gp::fit(
                    &GpSettings::default(),
                    &dom,
                    &x,
                    &y,
                    &mut ChaCha8Rng::seed_from_u64(2),
                )
                .unwrap()
            })
        });
    }
    c.bench_function("bo_run_branin_5_plus_25", |b| {
        b.iter(|| benchmark::run(f, &BoSettings::default(), 0).unwrap())
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    targets = bench
}
criterion_main!(benches);
