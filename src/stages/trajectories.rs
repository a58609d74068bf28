//! `trajectories`: the per-step record of the first `n` evaluation scenarios under chosen
//! strategies (states, inputs, the weights of every MPC solve and the estimate), so that how a
//! run unfolded can be read from an artifact rather than re-simulated one run at a time. The
//! runs are those of `evaluate` with the same settings: same scenarios, map and strategies.
//! `human_trajectories`: the closed loops of named human styles under an evaluation's
//! recorded settings and map (the report's trajectory figure).
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::common::validate_science;
use super::evaluate::{
    read_map, read_scenarios, validate_strategies, EvalStrategy, Evaluate, ScenarioRow, ShardRuns,
    Shards, CONSTANT, MAP, SCENARIOS,
};
use super::statistics::{read_runs, EVALUATION};
use crate::float;
use crate::model::Scenario;
use crate::mpc::{Mpc, MpcSettings};
use crate::pipeline::table::{rows_to_batch, TableSpec, Tables};
use crate::pipeline::{
    check_finite_range, check_range, InputArtifact, Metrics, ParamError, Stage, StageCtx,
    StageError,
};
use crate::sim::{simulate, InitialState, Run, SimSettings, TrajectoryRow};

/// `trajectories` params.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Trajectories {
    /// Strategies, as in `evaluate`. Default [bayopt, svo].
    pub strategies: Vec<EvalStrategy>,
    /// The first `n` scenarios of the input (1..=100000; fewer if the input has fewer).
    /// Default 100.
    pub n: usize,
    /// Scenarios per work unit (1..=100000). Default 100.
    pub shard_size: usize,
    pub scenario: Scenario,
    pub mpc: MpcSettings,
    /// Closed-loop settings as in `evaluate` (L_max = 200); the trajectory is always recorded.
    pub sim: SimSettings,
}

impl Default for Trajectories {
    /// `evaluate`'s defaults, 100 scenarios in one unit.
    fn default() -> Self {
        let e = Evaluate::default();
        Trajectories {
            strategies: e.strategies,
            n: 100,
            shard_size: 100,
            scenario: e.scenario,
            mpc: e.mpc,
            sim: e.sim,
        }
    }
}

impl Trajectories {
    fn scenarios_used(&self, ctx: &StageCtx) -> Result<usize, StageError> {
        let rows = ctx.input(SCENARIOS)?.table("scenarios")?.num_rows();
        Ok(rows.min(self.n))
    }
}

impl Stage for Trajectories {
    const KIND: &'static str = "trajectories";
    const VERSION: u32 = crate::sim::CLOSED_LOOP_VERSION;
    const USES_SEED: bool = false;
    const INPUTS: &'static [&'static str] = &[SCENARIOS, MAP];
    const OPTIONAL_INPUTS: &'static [&'static str] = &[CONSTANT];
    const SHARED: &'static [&'static str] = super::common::CLOSED_LOOP_SETTINGS;

    fn validate(&self) -> Result<(), ParamError> {
        validate_strategies(&self.strategies)?;
        check_range("n", self.n, 1, 100_000)?;
        check_range("shard_size", self.shard_size, 1, 100_000)?;
        validate_science(&self.scenario, &self.mpc, &self.sim)
    }

    fn tables(&self) -> Vec<TableSpec> {
        vec![TableSpec::new("steps", &["scenario", "strategy", "step"])]
    }

    fn num_units(&self, ctx: &StageCtx) -> Result<usize, StageError> {
        Ok(self.scenarios_used(ctx)?.div_ceil(self.shard_size))
    }

    fn run_unit(
        &self,
        ctx: &StageCtx,
        unit: usize,
        _rng: &mut ChaCha8Rng,
    ) -> Result<Tables, StageError> {
        let settings = SimSettings {
            record_trajectory: true,
            ..self.sim
        };
        let ShardRuns { scenarios, runs } = Shards {
            strategies: &self.strategies,
            shard_size: self.shard_size,
            limit: self.n,
            scenario: &self.scenario,
            mpc: &self.mpc,
            sim: settings,
        }
        .run(ctx, unit)?;

        let k = self.strategies.len();
        let mut steps = Vec::new();
        for (i, run) in runs.into_iter().enumerate() {
            let (id, strategy) = (scenarios[i / k].id, self.strategies[i % k].name());
            let run =
                run.map_err(|e| StageError::msg(format!("scenario {id} under {strategy}: {e}")))?;
            steps.extend(StepRow::of_run(id, strategy, &run));
        }
        Ok(Tables::new().with("steps", rows_to_batch(&steps)?))
    }
}

/// The `steps` table of trajectories given as (scenario, strategy, rows): the one schema of
/// trajectories, also written by `mpcbo simulate --trajectory`.
pub fn steps_table<'a>(
    runs: impl IntoIterator<Item = (u32, &'a str, &'a [TrajectoryRow])>,
) -> Result<arrow_array::RecordBatch, crate::pipeline::table::TableError> {
    let rows: Vec<StepRow> = runs
        .into_iter()
        .flat_map(|(id, strategy, rows)| rows.iter().map(move |r| StepRow::new(id, strategy, r)))
        .collect();
    rows_to_batch(&rows)
}

/// A row of the `steps` table of the trajectories kinds: one simulated step
/// ([`TrajectoryRow`]). The inputs a1, a2 are NaN on a run's last row; `phi` is null unless
/// the strategy is `svo`; `status` is the MPC solve's, null on the last row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRow {
    pub scenario: u32,
    pub strategy: String,
    pub step: u32,
    pub t: f64,
    pub p1: f64,
    pub v1: f64,
    pub a1: f64,
    pub p2: f64,
    pub v2: f64,
    pub a2: f64,
    pub separation: f64,
    pub a_u: f64,
    pub a_v: f64,
    pub h_u: f64,
    pub h_v: f64,
    pub phi: Option<f64>,
    pub status: Option<String>,
    pub solver_iterations: u32,
}

impl StepRow {
    fn new(scenario: u32, strategy: &str, r: &TrajectoryRow) -> StepRow {
        StepRow {
            scenario,
            strategy: strategy.to_string(),
            step: r.step as u32,
            t: r.t,
            p1: r.p1,
            v1: r.v1,
            a1: r.a1,
            p2: r.p2,
            v2: r.v2,
            a2: r.a2,
            separation: r.separation,
            a_u: r.a_u,
            a_v: r.a_v,
            h_u: r.h_u,
            h_v: r.h_v,
            phi: (!r.phi.is_nan()).then_some(r.phi),
            status: r.status.map(|s| s.as_str().to_string()),
            solver_iterations: r.solver_iterations,
        }
    }

    /// The rows of a run recorded with its trajectory.
    fn of_run<'a>(
        scenario: u32,
        strategy: &'a str,
        run: &'a Run,
    ) -> impl Iterator<Item = StepRow> + 'a {
        run.trajectory
            .iter()
            .flat_map(|t| &t.rows)
            .map(move |r| StepRow::new(scenario, strategy, r))
    }
}

/// A human driving style of [`HumanTrajectories`]: its label and log10 (h_u, h_v).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NamedHuman {
    /// How figures name it (1 to 200 characters).
    pub label: String,
    /// log10 of the human's weights (h_u, h_v), each in -6 ..= 6.
    pub log10_h: [f64; 2],
}

/// `human_trajectories`: closed loops of named human styles from one start, run with the
/// settings the `evaluation` input recorded (its scenario, MPC and closed-loop settings,
/// model included) on its map, so that a run evaluated under another model is drawn under
/// that model. The report's trajectory figure reads it; the `steps` table has the schema of
/// `trajectories` (`scenario` is the human's index in `humans`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HumanTrajectories {
    /// The humans (1 to 16). Default: an altruistic one, log10 h = (-1.5, -1.5), and an
    /// egoistic one, (1.5, 1.5): as in the SVO parametrisation (own weights cot phi), the
    /// altruist puts little weight on its own effort and speed against the shared safety
    /// term, the egoist much.
    pub humans: Vec<NamedHuman>,
    /// Strategies, as in `evaluate`. Default `[bayopt]`.
    pub strategies: Vec<EvalStrategy>,
    /// Start (p1, v1, p2, v2): positions -60 ..= 50 m, speeds 0 ..= 30 m/s. Default
    /// (0, 10, 0, 10), the HDV level with the CAV.
    pub start: [f64; 4],
}

impl Default for HumanTrajectories {
    fn default() -> Self {
        HumanTrajectories {
            humans: vec![
                NamedHuman {
                    label: "altruistic human (log10 h_u = log10 h_v = -1.5)".into(),
                    log10_h: [-1.5, -1.5],
                },
                NamedHuman {
                    label: "egoistic human (log10 h_u = log10 h_v = 1.5)".into(),
                    log10_h: [1.5, 1.5],
                },
            ],
            strategies: vec![EvalStrategy::Bayopt],
            start: [0.0, 10.0, 0.0, 10.0],
        }
    }
}

impl Stage for HumanTrajectories {
    const KIND: &'static str = "human_trajectories";
    const VERSION: u32 = crate::sim::CLOSED_LOOP_VERSION;
    const USES_SEED: bool = false;
    const INPUTS: &'static [&'static str] = &[EVALUATION, MAP];

    fn validate(&self) -> Result<(), ParamError> {
        check_range("humans (length)", self.humans.len(), 1, 16)?;
        for (i, h) in self.humans.iter().enumerate() {
            check_range(
                &format!("humans[{i}].label (length)"),
                h.label.chars().count(),
                1,
                200,
            )?;
            for (j, v) in h.log10_h.iter().enumerate() {
                check_finite_range(&format!("humans[{i}].log10_h[{j}]"), *v, -6.0, 6.0)?;
            }
        }
        validate_strategies(&self.strategies)?;
        if self.strategies.contains(&EvalStrategy::Constant) {
            return Err(ParamError::new(
                "strategies",
                "`constant` needs a bo_constant input, which human_trajectories does not take",
            ));
        }
        for (j, (name, lo, hi)) in [
            ("p1", -60.0, 50.0),
            ("v1", 0.0, 30.0),
            ("p2", -60.0, 50.0),
            ("v2", 0.0, 30.0),
        ]
        .into_iter()
        .enumerate()
        {
            check_finite_range(&format!("start[{j}] ({name})"), self.start[j], lo, hi)?;
        }
        Ok(())
    }

    fn tables(&self) -> Vec<TableSpec> {
        vec![
            TableSpec::new("steps", &["scenario", "strategy", "step"]),
            TableSpec::new("humans", &["human"]),
        ]
    }

    fn run_unit(&self, ctx: &StageCtx, _: usize, _: &mut ChaCha8Rng) -> Result<Tables, StageError> {
        let eval_art = ctx.input(EVALUATION)?;
        let eval = recorded_evaluation(eval_art)?;
        check_wired(ctx, eval_art, MAP)?;
        let map = read_map(ctx.input(MAP)?)?;
        let map = map.as_ref();
        let settings = SimSettings {
            record_trajectory: true,
            ..eval.sim
        };
        let mut mpc = Mpc::new(eval.scenario, eval.mpc.clone());
        let [p1, v1, p2, v2] = self.start;
        let x0 = InitialState { p1, v1, p2, v2 };
        let mut steps = Vec::new();
        for (i, h) in self.humans.iter().enumerate() {
            for st in &self.strategies {
                let strategy = st.to_sim(map, None, h.log10_h, settings.map_input_range);
                let omega2 = [
                    float::pow(10f64, h.log10_h[0]),
                    float::pow(10f64, h.log10_h[1]),
                ];
                let run = simulate(
                    &eval.scenario,
                    &mut mpc,
                    &strategy,
                    Some(map),
                    &x0,
                    omega2,
                    &settings,
                )
                .map_err(|e| StageError::msg(format!("{} under {}: {e}", h.label, st.name())))?;
                steps.extend(StepRow::of_run(i as u32, st.name(), &run));
            }
        }
        let humans: Vec<HumanRow> = self
            .humans
            .iter()
            .enumerate()
            .map(|(i, h)| HumanRow {
                human: i as u32,
                label: h.label.clone(),
                log10_h_u: h.log10_h[0],
                log10_h_v: h.log10_h[1],
            })
            .collect();
        Ok(Tables::new()
            .with("steps", rows_to_batch(&steps)?)
            .with("humans", rows_to_batch(&humans)?))
    }
}

/// A row of `human_trajectories`' `humans` table: a human's index (the `scenario` of its
/// steps), label and log10 weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HumanRow {
    pub human: u32,
    pub label: String,
    pub log10_h_u: f64,
    pub log10_h_v: f64,
}

/// The `evaluate` params an evaluation artifact recorded.
fn recorded_evaluation(eval: &InputArtifact) -> Result<Evaluate, StageError> {
    serde_json::from_value(eval.params().clone()).map_err(|e| {
        StageError::msg(format!(
            "the params the evaluation {} recorded: {e}",
            eval.key().short()
        ))
    })
}

/// Checks that this stage's input `role` is the artifact the evaluation ran on (both absent
/// is fine: an optional role neither binds).
fn check_wired(ctx: &StageCtx, eval: &InputArtifact, role: &str) -> Result<(), StageError> {
    let recorded = eval.manifest().inputs.get(role).and_then(|k| k.first());
    let ours = ctx.optional_input(role)?.map(|a| a.key());
    if recorded == ours {
        return Ok(());
    }
    fn name(k: Option<&crate::pipeline::Key>) -> &str {
        k.map_or("none", |k| k.short())
    }
    Err(StageError::msg(format!(
        "input `{role}` is {}, the evaluation's is {}: wire the evaluation's `{role}`",
        name(ours),
        name(recorded)
    )))
}

/// `failure_trajectories`: the closed loops of the first `n` scenarios (by id) on which the
/// `evaluation` input's `unsafe_under` run was unsafe, re-run under every strategy of that
/// evaluation with its recorded settings (model included: a noisy or late human stays so),
/// scenarios, map and constant weights. Each re-run must reproduce the evaluation's outcome
/// bit for bit, else the stage fails: what is drawn is what was counted. No unsafe run
/// gives empty tables.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FailureTrajectories {
    /// The strategy whose unsafe runs are drawn: one of the evaluation's. Default `bayopt`.
    pub unsafe_under: String,
    /// How many unsafe scenarios (1..=16). Default 1.
    pub n: usize,
}

impl Default for FailureTrajectories {
    fn default() -> Self {
        FailureTrajectories {
            unsafe_under: "bayopt".into(),
            n: 1,
        }
    }
}

/// A row of `failure_trajectories`' `outcomes` table: one re-run (scenario, strategy), with
/// the scenario's true human weights and the outcome the evaluation recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailureRow {
    pub scenario: u32,
    pub strategy: String,
    pub log10_h_u: f64,
    pub log10_h_v: f64,
    pub safe: bool,
    pub d_min: f64,
    pub t_f: f64,
    pub cost: f64,
}

impl Stage for FailureTrajectories {
    const KIND: &'static str = "failure_trajectories";
    const VERSION: u32 = crate::sim::CLOSED_LOOP_VERSION;
    const USES_SEED: bool = false;
    const INPUTS: &'static [&'static str] = &[EVALUATION, SCENARIOS, MAP];
    const OPTIONAL_INPUTS: &'static [&'static str] = &[CONSTANT];

    fn validate(&self) -> Result<(), ParamError> {
        check_range("n", self.n, 1, 16)?;
        check_range(
            "unsafe_under (length)",
            self.unsafe_under.chars().count(),
            1,
            64,
        )
    }

    fn tables(&self) -> Vec<TableSpec> {
        vec![
            TableSpec::new("steps", &["scenario", "strategy", "step"]),
            TableSpec::new("outcomes", &["scenario", "strategy"]),
        ]
    }

    fn run_unit(&self, ctx: &StageCtx, _: usize, _: &mut ChaCha8Rng) -> Result<Tables, StageError> {
        let eval_art = ctx.input(EVALUATION)?;
        let eval = recorded_evaluation(eval_art)?;
        for role in [SCENARIOS, MAP, CONSTANT] {
            check_wired(ctx, eval_art, role)?;
        }
        let recorded = read_runs(ctx)?;
        let under = recorded.get(&self.unsafe_under).ok_or_else(|| {
            StageError::msg(format!(
                "unsafe_under: the evaluation has no strategy `{}` (it has: {})",
                self.unsafe_under,
                recorded.keys().cloned().collect::<Vec<_>>().join(", ")
            ))
        })?;
        // the first n unsafe scenarios by id (the map is ordered by id)
        let drawn: Vec<u32> = under
            .iter()
            .filter(|(_, v)| matches!(v, Some((false, _))))
            .map(|(id, _)| *id)
            .take(self.n)
            .collect();
        let chosen: Vec<ScenarioRow> = read_scenarios(ctx.input(SCENARIOS)?)?
            .into_iter()
            .filter(|s| drawn.contains(&s.id))
            .collect();
        let shards = Shards {
            strategies: &eval.strategies,
            shard_size: chosen.len().max(1),
            limit: chosen.len(),
            scenario: &eval.scenario,
            mpc: &eval.mpc,
            sim: SimSettings {
                record_trajectory: true,
                ..eval.sim
            },
        };
        let runs = shards.simulate(ctx, &chosen)?;
        let k = eval.strategies.len();
        let (mut steps, mut outcomes) = (Vec::new(), Vec::new());
        for (i, run) in runs.into_iter().enumerate() {
            let (s, strategy) = (&chosen[i / k], eval.strategies[i % k].name());
            let run = run
                .map_err(|e| StageError::msg(format!("scenario {} under {strategy}: {e}", s.id)))?;
            let o = &run.outcome;
            let was = recorded
                .get(strategy)
                .and_then(|c| c.get(&s.id))
                .copied()
                .flatten();
            if was.map(|(safe, cost)| (safe, cost.to_bits())) != Some((o.safe, o.cost.to_bits())) {
                return Err(StageError::msg(format!(
                    "scenario {} under {strategy}: the re-run is safe = {}, cost = {}, the evaluation recorded {was:?}: the evaluation does not reproduce from its recorded settings",
                    s.id, o.safe, o.cost
                )));
            }
            outcomes.push(FailureRow {
                scenario: s.id,
                strategy: strategy.to_string(),
                log10_h_u: s.log10_h_u,
                log10_h_v: s.log10_h_v,
                safe: o.safe,
                d_min: o.d_min,
                t_f: o.t_f,
                cost: o.cost,
            });
            steps.extend(StepRow::of_run(s.id, strategy, &run));
        }
        ctx.tick(chosen.len() as u64);
        Ok(Tables::new()
            .with("steps", rows_to_batch(&steps)?)
            .with("outcomes", rows_to_batch(&outcomes)?))
    }

    fn finalize(
        &self,
        ctx: &StageCtx,
        units: Vec<Tables>,
    ) -> Result<(Tables, Metrics), StageError> {
        let t = Tables::concat_units(&self.tables(), &units)?;
        let under = read_runs(ctx)?
            .remove(&self.unsafe_under)
            .unwrap_or_default();
        let mut m = Metrics::new();
        let unsafe_runs = under
            .values()
            .filter(|v| matches!(v, Some((false, _))))
            .count();
        m.insert("unsafe_runs".into(), unsafe_runs as f64);
        m.insert("drawn".into(), unsafe_runs.min(self.n) as f64);
        Ok((t, m))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mpc::MpcStatus;
    use crate::pipeline::table::TableBuilder;

    /// `steps` from [`StepRow`]s has the schema and values the column builders wrote before
    /// the row type (a last row with NaN inputs and no status, a non-svo null `phi`).
    #[test]
    fn steps_rows_write_the_column_builders_table() {
        let row = |step: usize, phi: f64, status: Option<MpcStatus>| TrajectoryRow {
            step,
            t: 0.2 * step as f64,
            p1: 1.0,
            v1: 2.0,
            a1: if status.is_some() { 0.5 } else { f64::NAN },
            p2: -3.0,
            v2: 4.0,
            a2: -0.25,
            separation: 12.5,
            a_u: 0.1,
            a_v: 3.0,
            h_u: 0.7,
            h_v: 1.5,
            phi,
            status,
            solver_iterations: 6,
        };
        let rows = [row(0, 0.3, Some(MpcStatus::Solved)), row(1, f64::NAN, None)];
        let by_rows = steps_table([(7, "svo", &rows[..])]).unwrap();
        let f = |g: fn(&TrajectoryRow) -> f64| rows.iter().map(g).collect::<Vec<f64>>();
        let by_columns = TableBuilder::new()
            .column("scenario", vec![7u32, 7])
            .column("strategy", vec!["svo", "svo"])
            .column("step", vec![0u32, 1])
            .column("t", f(|r| r.t))
            .column("p1", f(|r| r.p1))
            .column("v1", f(|r| r.v1))
            .column("a1", f(|r| r.a1))
            .column("p2", f(|r| r.p2))
            .column("v2", f(|r| r.v2))
            .column("a2", f(|r| r.a2))
            .column("separation", f(|r| r.separation))
            .column("a_u", f(|r| r.a_u))
            .column("a_v", f(|r| r.a_v))
            .column("h_u", f(|r| r.h_u))
            .column("h_v", f(|r| r.h_v))
            .column("phi", vec![Some(0.3), None])
            .column("status", vec![Some(MpcStatus::Solved.as_str()), None])
            .column("solver_iterations", vec![6u32, 6])
            .build()
            .unwrap();
        assert_eq!(by_rows.schema(), by_columns.schema());
        // NaN != NaN: compare the bits of a1 and the rest as values
        let a1 = |b: &arrow_array::RecordBatch| {
            crate::pipeline::table::col_f64(b, "a1")
                .unwrap()
                .values()
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(a1(&by_rows), a1(&by_columns));
        let drop_a1 = |b: &arrow_array::RecordBatch| {
            let i = b.schema().index_of("a1").unwrap();
            let mut b = b.clone();
            b.remove_column(i);
            b
        };
        assert_eq!(drop_a1(&by_rows), drop_a1(&by_columns));
        let back: Vec<StepRow> = crate::pipeline::table::batch_to_rows(&by_rows).unwrap();
        assert_eq!(back[0], StepRow::new(7, "svo", &rows[0]));
    }
}
