//! The standard 2-D test functions of the BO benchmark (`mpcbo bench bo`) and one benchmark
//! run: minimise with [`Bo`], score by simple regret = min over the evaluated points of the
//! TRUE function minus the known optimum (for the noisy case the observations carry noise,
//! the regret does not). Definitions as in Surjanovic & Bingham's Virtual Library of
//! Simulation Experiments.
use std::f64::consts::PI;

use crate::float;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{Bo, BoError, BoSettings};

/// A benchmark objective.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TestFunction {
    Branin,
    SixHumpCamel,
    GoldsteinPrice,
    LogGoldsteinPrice,
    Rosenbrock,
    /// Branin observed with Gaussian noise of standard deviation 1.
    NoisyBranin,
}

impl TestFunction {
    pub const ALL: [TestFunction; 6] = [
        TestFunction::Branin,
        TestFunction::SixHumpCamel,
        TestFunction::GoldsteinPrice,
        TestFunction::LogGoldsteinPrice,
        TestFunction::Rosenbrock,
        TestFunction::NoisyBranin,
    ];

    pub fn name(self) -> &'static str {
        match self {
            TestFunction::Branin => "branin",
            TestFunction::SixHumpCamel => "six_hump_camel",
            TestFunction::GoldsteinPrice => "goldstein_price",
            TestFunction::LogGoldsteinPrice => "log_goldstein_price",
            TestFunction::Rosenbrock => "rosenbrock",
            TestFunction::NoisyBranin => "noisy_branin",
        }
    }

    /// Search box.
    pub fn domain(self) -> Vec<(f64, f64)> {
        match self {
            TestFunction::Branin | TestFunction::NoisyBranin => vec![(-5.0, 10.0), (0.0, 15.0)],
            TestFunction::SixHumpCamel => vec![(-3.0, 3.0), (-2.0, 2.0)],
            TestFunction::GoldsteinPrice
            | TestFunction::LogGoldsteinPrice
            | TestFunction::Rosenbrock => vec![(-2.0, 2.0); 2],
        }
    }

    /// Known global minimum of the true function.
    pub fn optimum(self) -> f64 {
        match self {
            TestFunction::Branin | TestFunction::NoisyBranin => 0.397_887_357_729_738,
            TestFunction::SixHumpCamel => -1.031_628_453_489_877,
            TestFunction::GoldsteinPrice => 3.0,
            TestFunction::LogGoldsteinPrice => float::ln(3f64),
            TestFunction::Rosenbrock => 0.0,
        }
    }

    /// Standard deviation of the observation noise.
    pub fn noise_sd(self) -> f64 {
        if self == TestFunction::NoisyBranin {
            1.0
        } else {
            0.0
        }
    }

    /// The true (noise-free) function.
    pub fn value(self, x: &[f64]) -> f64 {
        let (a, b) = (x[0], x[1]);
        match self {
            TestFunction::Branin | TestFunction::NoisyBranin => {
                let (bb, c, t) = (5.1 / (4.0 * PI * PI), 5.0 / PI, 1.0 / (8.0 * PI));
                (b - bb * a * a + c * a - 6.0).powi(2) + 10.0 * (1.0 - t) * float::cos(a) + 10.0
            }
            TestFunction::SixHumpCamel => {
                (4.0 - 2.1 * a * a + a.powi(4) / 3.0) * a * a + a * b + (-4.0 + 4.0 * b * b) * b * b
            }
            TestFunction::GoldsteinPrice => goldstein_price(a, b),
            TestFunction::LogGoldsteinPrice => float::ln(goldstein_price(a, b)),
            TestFunction::Rosenbrock => (1.0 - a).powi(2) + 100.0 * (b - a * a).powi(2),
        }
    }
}

fn goldstein_price(x: f64, y: f64) -> f64 {
    let p = 1.0
        + (x + y + 1.0).powi(2)
            * (19.0 - 14.0 * x + 3.0 * x * x - 14.0 * y + 6.0 * x * y + 3.0 * y * y);
    let q = 30.0
        + (2.0 * x - 3.0 * y).powi(2)
            * (18.0 - 32.0 * x + 12.0 * x * x + 48.0 * y - 36.0 * x * y + 27.0 * y * y);
    p * q
}

/// Standard normal draw (Box-Muller).
pub fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * float::ln(u1)).sqrt() * float::cos(2.0 * PI * u2)
}

/// Outcome of one benchmark run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunOutcome {
    /// min over evaluated points of the true f, minus the optimum.
    pub regret: f64,
    /// True f at the point [`Bo::best`] reports, minus the optimum.
    pub returned_regret: f64,
    pub evaluations: usize,
}

/// One BO run of `settings` on `function` with `seed` (noise drawn from its own seeded RNG).
pub fn run(
    function: TestFunction,
    settings: &BoSettings,
    seed: u64,
) -> Result<RunOutcome, BoError> {
    let mut bo = Bo::new(settings.clone(), function.domain(), seed)?;
    let mut noise = ChaCha8Rng::seed_from_u64(seed ^ 0x6e6f_6973_7920_6272);
    let mut best_true = f64::INFINITY;
    while !bo.is_done() {
        let x = bo.ask()?;
        let f = function.value(&x);
        best_true = best_true.min(f);
        let y = f + function.noise_sd() * standard_normal(&mut noise);
        bo.tell(x, y)?;
    }
    let best = bo.best()?;
    Ok(RunOutcome {
        regret: best_true - function.optimum(),
        returned_regret: function.value(&best.x) - function.optimum(),
        evaluations: bo.len(),
    })
}

/// Median regrets of the best of BoTorch and scikit-optimize at 30 evaluations (same
/// protocol): the bar `mpcbo bench bo` compares against.
pub fn target_regret(f: TestFunction) -> f64 {
    match f {
        TestFunction::Branin => 0.0013,
        TestFunction::SixHumpCamel => 0.034,
        TestFunction::GoldsteinPrice => 11.5,
        TestFunction::LogGoldsteinPrice => 0.149,
        TestFunction::Rosenbrock => 0.046,
        TestFunction::NoisyBranin => 0.034,
    }
}

/// One function's runs over the seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// The function.
    pub function: TestFunction,
    /// Median, 25 % and 75 % quantiles of [`RunOutcome::regret`].
    pub median: f64,
    /// 25 % quantile.
    pub q25: f64,
    /// 75 % quantile.
    pub q75: f64,
    /// Median of [`RunOutcome::returned_regret`].
    pub returned_median: f64,
    /// Median wall time of one run, seconds.
    pub wall_s_median: f64,
}

/// Runs `settings` on each function with seeds `first_seed..first_seed + seeds` (in parallel;
/// each run is seeded, so the result does not depend on the thread count). The error names
/// the function and seed.
pub fn suite(
    functions: &[TestFunction],
    settings: &BoSettings,
    first_seed: u64,
    seeds: u64,
) -> Result<Vec<Summary>, (TestFunction, u64, BoError)> {
    use rayon::prelude::*;
    let jobs: Vec<(TestFunction, u64)> = functions
        .iter()
        .flat_map(|&f| (first_seed..first_seed.saturating_add(seeds)).map(move |s| (f, s)))
        .collect();
    let results: Vec<(RunOutcome, f64)> = jobs
        .par_iter()
        .map(|&(f, seed)| {
            let t0 = std::time::Instant::now();
            let r = run(f, settings, seed).map_err(|e| (f, seed, e))?;
            Ok((r, t0.elapsed().as_secs_f64()))
        })
        .collect::<Result<_, _>>()?;
    let n = jobs.len() / functions.len().max(1);
    Ok(functions
        .iter()
        .zip(results.chunks(n.max(1)))
        .map(|(&function, chunk)| {
            let q = crate::stats::quantile;
            let reg: Vec<f64> = chunk.iter().map(|r| r.0.regret).collect();
            let returned: Vec<f64> = chunk.iter().map(|r| r.0.returned_regret).collect();
            let wall: Vec<f64> = chunk.iter().map(|r| r.1).collect();
            Summary {
                function,
                median: q(&reg, 0.5),
                q25: q(&reg, 0.25),
                q75: q(&reg, 0.75),
                returned_median: q(&returned, 0.5),
                wall_s_median: q(&wall, 0.5),
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_minimisers_give_the_known_optima() {
        let at = [
            (TestFunction::Branin, vec![PI, 2.275]),
            (TestFunction::Branin, vec![-PI, 12.275]),
            (TestFunction::Branin, vec![9.42478, 2.475]),
            (TestFunction::SixHumpCamel, vec![0.0898, -0.7126]),
            (TestFunction::GoldsteinPrice, vec![0.0, -1.0]),
            (TestFunction::LogGoldsteinPrice, vec![0.0, -1.0]),
            (TestFunction::Rosenbrock, vec![1.0, 1.0]),
        ];
        for (f, x) in at {
            assert!(
                (f.value(&x) - f.optimum()).abs() < 1e-4,
                "{f:?}: {} vs {}",
                f.value(&x),
                f.optimum()
            );
        }
        // And the optima are minima on a fine grid of the domain.
        for f in TestFunction::ALL {
            let d = f.domain();
            let mut lowest = f64::INFINITY;
            for i in 0..=400 {
                for j in 0..=400 {
                    let x = [
                        d[0].0 + (d[0].1 - d[0].0) * i as f64 / 400.0,
                        d[1].0 + (d[1].1 - d[1].0) * j as f64 / 400.0,
                    ];
                    lowest = lowest.min(f.value(&x));
                }
            }
            assert!(
                lowest >= f.optimum() - 1e-9
                    && lowest < f.optimum() + 0.05 * (1.0 + f.optimum().abs()),
                "{f:?}: grid min {lowest}"
            );
        }
    }
}
