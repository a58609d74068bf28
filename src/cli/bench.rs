//! `mpcbo bench <what>`: benchmarks that are commands. `bench bo` runs the BO benchmark
//! (5 + 25 evaluations per run by default) on six standard 2-D functions, seeds in parallel,
//! and prints simple-regret quartiles per function and the wall time per run.
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use rayon::prelude::*;

use super::UserError;
use crate::bo::benchmark::{self, TestFunction};
use crate::bo::BoSettings;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(Debug, clap::Subcommand)]
enum What {
    /// Bayesian optimisation on Branin, Six-Hump Camel, Goldstein-Price, its log, Rosenbrock
    /// and noisy Branin: simple regret (min over evaluated points of the true f minus the
    /// optimum) per function, over seeds 0..N.
    Bo(BoArgs),
}

#[derive(Debug, clap::Args)]
struct BoArgs {
    /// Independent runs (seeds 0..N) per function.
    #[arg(long, default_value_t = 20)]
    seeds: u64,
    /// First seed (runs seeds first_seed..first_seed + N): other seeds than the default
    /// 0..N check that a setting chosen on those was not chosen for their luck.
    #[arg(long, default_value_t = 0)]
    first_seed: u64,
    /// Print one JSON object keyed by function name instead of a table.
    #[arg(long)]
    json: bool,
    /// BO settings file (YAML or JSON, keys of `BoSettings`); defaults otherwise.
    #[arg(long)]
    settings: Option<PathBuf>,
    /// Run only these functions (repeatable; e.g. `--function rosenbrock`); all by default.
    #[arg(long = "function", value_name = "NAME")]
    functions: Vec<String>,
}

/// Median regrets of the best of BoTorch and scikit-optimize at 30 evaluations (same protocol).
fn target(f: TestFunction) -> f64 {
    match f {
        TestFunction::Branin => 0.0013,
        TestFunction::SixHumpCamel => 0.034,
        TestFunction::GoldsteinPrice => 11.5,
        TestFunction::LogGoldsteinPrice => 0.149,
        TestFunction::Rosenbrock => 0.046,
        TestFunction::NoisyBranin => 0.034,
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    match args.what {
        What::Bo(a) => run_bo(a),
    }
}

/// Linear-interpolation quantile of sorted data.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (i, frac) = (pos.floor() as usize, pos - pos.floor());
    if i + 1 < sorted.len() {
        sorted[i] + frac * (sorted[i + 1] - sorted[i])
    } else {
        sorted[i]
    }
}

fn run_bo(a: BoArgs) -> anyhow::Result<ExitCode> {
    if a.seeds == 0 {
        return Err(UserError("--seeds must be at least 1".into()).into());
    }
    let settings: BoSettings = match &a.settings {
        None => BoSettings::default(),
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            let s: BoSettings = serde_yaml_ng::from_str(&text)
                .map_err(|e| UserError(format!("{}: {e}", p.display())))?;
            s.validate()
                .map_err(|e| UserError(format!("{}: {e}", p.display())))?;
            s
        }
    };
    let mut chosen: Vec<TestFunction> = Vec::new();
    for name in &a.functions {
        match TestFunction::ALL.iter().find(|f| f.name() == name) {
            Some(f) => chosen.push(*f),
            None => {
                let names: Vec<&str> = TestFunction::ALL.iter().map(|f| f.name()).collect();
                return Err(UserError(format!(
                    "--function {name}: unknown; one of {}",
                    names.join(", ")
                ))
                .into());
            }
        }
    }
    if chosen.is_empty() {
        chosen = TestFunction::ALL.to_vec();
    }
    let jobs: Vec<(TestFunction, u64)> = chosen
        .iter()
        .flat_map(|&f| (a.first_seed..a.first_seed.saturating_add(a.seeds)).map(move |s| (f, s)))
        .collect();
    let results: Vec<(benchmark::RunOutcome, f64)> = jobs
        .par_iter()
        .map(|&(f, seed)| {
            let t0 = Instant::now();
            let r = benchmark::run(f, &settings, seed)
                .with_context(|| format!("{} seed {seed}", f.name()))?;
            Ok((r, t0.elapsed().as_secs_f64()))
        })
        .collect::<anyhow::Result<_>>()?;
    let mut json = serde_json::Map::new();
    if !a.json {
        outln!(
            "BO benchmark: {} + {} evaluations, seeds {}..{} per function; regret = min over evaluated points of true f - optimum",
            settings.j_init, settings.j_max, a.first_seed, a.first_seed.saturating_add(a.seeds)
        );
        outln!(
            "{:<20} {:>10} {:>10} {:>10} {:>10} {:>8} {:>14} {:>10}",
            "function",
            "median",
            "q25",
            "q75",
            "target",
            "status",
            "returned_med",
            "wall_ms"
        );
    }
    for (k, f) in chosen.iter().enumerate() {
        let chunk = &results[k * a.seeds as usize..(k + 1) * a.seeds as usize];
        let sorted = |v: Vec<f64>| {
            let mut v = v;
            v.sort_by(f64::total_cmp);
            v
        };
        let reg = sorted(chunk.iter().map(|r| r.0.regret).collect());
        let ret = sorted(chunk.iter().map(|r| r.0.returned_regret).collect());
        let wall = sorted(chunk.iter().map(|r| r.1).collect());
        let (med, q25, q75) = (
            quantile(&reg, 0.5),
            quantile(&reg, 0.25),
            quantile(&reg, 0.75),
        );
        if a.json {
            json.insert(
                f.name().to_string(),
                serde_json::json!({
                    "median_regret": med,
                    "q25": q25,
                    "q75": q75,
                    "wall_s_median": quantile(&wall, 0.5),
                    "returned_median_regret": quantile(&ret, 0.5),
                    "target_median_regret": target(*f),
                    "seeds": a.seeds,
                    "first_seed": a.first_seed,
                }),
            );
        } else {
            outln!(
                "{:<20} {:>10.3e} {:>10.3e} {:>10.3e} {:>10.3e} {:>8} {:>14.3e} {:>10.2}",
                f.name(),
                med,
                q25,
                q75,
                target(*f),
                if med <= target(*f) { "ok" } else { "MISS" },
                quantile(&ret, 0.5),
                1e3 * quantile(&wall, 0.5)
            );
        }
    }
    if a.json {
        outln!("{}", serde_json::Value::Object(json));
    }
    Ok(ExitCode::SUCCESS)
}
