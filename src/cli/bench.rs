//! `mpcbo bench <what>`: benchmarks that are commands. `bench bo` runs the BO benchmark
//! (5 + 25 evaluations per run by default) on six standard 2-D functions, seeds in parallel,
//! and prints simple-regret quartiles per function and the wall time per run.
//! `bench closed-loop` times the one-loop and the lane path of the closed loop side by side
//! (`sim::throughput`) and prints loops/s on one core, their ratio and whether the outcomes
//! are identical.
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use super::UserError;
use crate::bo::benchmark::{self, target_regret, TestFunction};
use crate::bo::BoSettings;
use crate::mpc::{MpcLanes, MpcSettings};
use crate::sim::throughput;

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
    /// Closed loops per second on one core: the one-loop path against the lane path (MPC
    /// solves across SIMD lanes), interleaved, on the BO's and the evaluation's loops under
    /// SPEC's and the authors' models; exits 1 if any outcome differs between the paths.
    ClosedLoop(ClosedLoopArgs),
}

#[derive(Debug, clap::Args)]
struct ClosedLoopArgs {
    /// Loops per batch (1..=100000).
    #[arg(long, default_value_t = 300)]
    loops: usize,
    /// Timed repeats of each path (the median is reported; 1..=100).
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    /// Seed of the batches' draws.
    #[arg(long, default_value_t = 1)]
    seed: u64,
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

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    match args.what {
        What::Bo(a) => run_bo(a),
        What::ClosedLoop(a) => run_closed_loop(a),
    }
}

fn run_closed_loop(a: ClosedLoopArgs) -> anyhow::Result<ExitCode> {
    if !(1..=100_000).contains(&a.loops) {
        return Err(UserError(format!("--loops {}: allowed 1..=100000", a.loops)).into());
    }
    if !(1..=100).contains(&a.repeats) {
        return Err(UserError(format!("--repeats {}: allowed 1..=100", a.repeats)).into());
    }
    outln!(
        "closed loops on one core, {} loops per batch, median of {} interleaved repeats (seed {}); \
         the lanes' MPC solves {} at a time",
        a.loops,
        a.repeats,
        a.seed,
        MpcLanes::widest()
    );
    outln!(
        "{:<20} {:>10} {:>10} {:>14} {:>14} {:>7} {:>10}",
        "batch",
        "steps/loop",
        "iters/step",
        "one-loop /s",
        "lanes /s",
        "ratio",
        "outcomes"
    );
    let mut all_same = true;
    for batch in throughput::batches(a.seed, a.loops) {
        let t = throughput::measure(&batch, &MpcSettings::default(), a.repeats);
        let (one, lanes) = (
            throughput::median(&t.one_loop_s),
            throughput::median(&t.lanes_s),
        );
        all_same &= t.identical;
        outln!(
            "{:<20} {:>10.1} {:>10.2} {:>14.1} {:>14.1} {:>7.2} {:>10}",
            t.name,
            t.steps_per_loop,
            t.iterations_per_step,
            t.loops as f64 / one,
            t.loops as f64 / lanes,
            one / lanes,
            if t.identical { "identical" } else { "DIFFER" }
        );
    }
    Ok(if all_same {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn run_bo(a: BoArgs) -> anyhow::Result<ExitCode> {
    if a.seeds == 0 {
        return Err(UserError("--seeds must be at least 1".into()).into());
    }
    let settings = bo_settings(&a)?;
    let chosen = functions(&a)?;
    let results = benchmark::suite(&chosen, &settings, a.first_seed, a.seeds)
        .map_err(|(f, seed, e)| anyhow::anyhow!("{} seed {seed}: {e}", f.name()))?;
    if a.json {
        let json: serde_json::Map<String, serde_json::Value> = results
            .iter()
            .map(|r| {
                let v = serde_json::json!({
                    "median_regret": r.median,
                    "q25": r.q25,
                    "q75": r.q75,
                    "wall_s_median": r.wall_s_median,
                    "returned_median_regret": r.returned_median,
                    "target_median_regret": target_regret(r.function),
                    "seeds": a.seeds,
                    "first_seed": a.first_seed,
                });
                (r.function.name().to_string(), v)
            })
            .collect();
        outln!("{}", serde_json::Value::Object(json));
        return Ok(ExitCode::SUCCESS);
    }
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
    for r in &results {
        let target = target_regret(r.function);
        outln!(
            "{:<20} {:>10.3e} {:>10.3e} {:>10.3e} {:>10.3e} {:>8} {:>14.3e} {:>10.2}",
            r.function.name(),
            r.median,
            r.q25,
            r.q75,
            target,
            if r.median <= target { "ok" } else { "MISS" },
            r.returned_median,
            1e3 * r.wall_s_median
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// `--settings FILE` (validated), or the defaults.
fn bo_settings(a: &BoArgs) -> anyhow::Result<BoSettings> {
    let Some(p) = &a.settings else {
        return Ok(BoSettings::default());
    };
    let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
    let s: BoSettings =
        serde_yaml_ng::from_str(&text).map_err(|e| UserError(format!("{}: {e}", p.display())))?;
    s.validate()
        .map_err(|e| UserError(format!("{}: {e}", p.display())))?;
    Ok(s)
}

/// The `--function` names (all functions if none).
fn functions(a: &BoArgs) -> anyhow::Result<Vec<TestFunction>> {
    if a.functions.is_empty() {
        return Ok(TestFunction::ALL.to_vec());
    }
    a.functions
        .iter()
        .map(|name| {
            TestFunction::ALL
                .iter()
                .find(|f| f.name() == name)
                .copied()
                .ok_or_else(|| {
                    let names: Vec<&str> = TestFunction::ALL.iter().map(|f| f.name()).collect();
                    UserError(format!(
                        "--function {name}: unknown; one of {}",
                        names.join(", ")
                    ))
                    .into()
                })
        })
        .collect()
}
