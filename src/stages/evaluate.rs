//! `evaluate` (SPEC sec. 7.4): every scenario run with every strategy. Work units are shards
//! of scenarios; one row per (scenario, strategy) with the full outcome, solver statistics and
//! the final estimate. A run that cannot be simulated is recorded with its error, not fatal.
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::common::validate_science;
use super::gp_map::load_map;
use crate::float;
use crate::model::Scenario;
use crate::mpc::{Mpc, MpcSettings};
use crate::pipeline::table::{rows_to_batch, TableSpec, Tables};
use crate::pipeline::InputArtifact;
use crate::pipeline::{
    check_finite_range, check_range, Metrics, ParamError, Stage, StageCtx, StageError,
};
use crate::sim::{
    simulate_many, HdvBelief, Job, MapInput, Outcome, Run, SimError, SimSettings, Strategy,
    WeightMap,
};

/// A strategy as the evaluation names it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum EvalStrategy {
    /// The paper's: map of the IRL estimate (SPEC sec. 5).
    Bayopt,
    /// The SVO baseline (SPEC sec. 5).
    Svo,
    /// Oracle upper bound: the true human weights in the MPC and the map read at them.
    Oracle,
    /// Floor: constant CAV weights `10^log10_omega1` with the IRL estimate.
    Fixed { log10_omega1: [f64; 2] },
    /// The best constant CAV weights of the `constant` input (a `bo_constant` artifact) with
    /// the IRL estimate: `bayopt` without the map.
    Constant,
    /// Ablation of `bayopt` (the IRL estimate in the MPC): each CAV weight read off the map at
    /// the estimate or at the human's true weights; it tells which weight's map reading the
    /// online estimate costs.
    MapAt { a_u: MapInput, a_v: MapInput },
}

impl EvalStrategy {
    pub fn name(&self) -> &'static str {
        match self {
            EvalStrategy::Bayopt => "bayopt",
            EvalStrategy::Svo => "svo",
            EvalStrategy::Oracle => "oracle",
            EvalStrategy::Fixed { .. } => "fixed",
            EvalStrategy::Constant => "constant",
            EvalStrategy::MapAt { a_u, a_v } => match (a_u, a_v) {
                (MapInput::Estimate, MapInput::Estimate) => "map_at_estimate",
                (MapInput::Truth, MapInput::Truth) => "map_at_truth",
                (MapInput::Estimate, MapInput::Truth) => "map_a_u_at_estimate",
                (MapInput::Truth, MapInput::Estimate) => "map_a_v_at_estimate",
            },
        }
    }

    /// The simulator's strategy for a scenario with true `log10 omega_2`; `constant` is the
    /// `constant` input's weights (checked present by [`Shards::run`]).
    pub(crate) fn to_sim(
        self,
        map: &dyn WeightMap,
        constant: Option<[f64; 2]>,
        log10_h: [f64; 2],
        range: [f64; 2],
    ) -> Strategy {
        let exp = |l: [f64; 2]| [float::pow(10f64, l[0]), float::pow(10f64, l[1])];
        match self {
            EvalStrategy::Bayopt => Strategy::Bayopt,
            EvalStrategy::Svo => Strategy::Svo,
            EvalStrategy::Oracle => {
                let clamped = log10_h.map(|v| v.clamp(range[0], range[1]));
                Strategy::Fixed {
                    omega1: exp(map.log10_cav_weights(clamped)),
                    hdv: HdvBelief::True,
                }
            }
            EvalStrategy::Fixed { log10_omega1 } => Strategy::Fixed {
                omega1: exp(log10_omega1),
                hdv: HdvBelief::Irl,
            },
            EvalStrategy::Constant => Strategy::Fixed {
                omega1: exp(constant.unwrap_or([f64::NAN; 2])),
                hdv: HdvBelief::Irl,
            },
            EvalStrategy::MapAt { a_u, a_v } => Strategy::MapAt { a_u, a_v },
        }
    }
}

/// `evaluate` params.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Evaluate {
    /// Strategies run on every scenario. Default [bayopt, svo].
    pub strategies: Vec<EvalStrategy>,
    /// Scenarios per work unit (1..=100000). Default 250.
    pub shard_size: usize,
    pub scenario: Scenario,
    pub mpc: MpcSettings,
    /// Closed-loop settings; L_max = 200 in evaluation.
    pub sim: SimSettings,
}

impl Default for Evaluate {
    fn default() -> Self {
        Evaluate {
            strategies: vec![EvalStrategy::Bayopt, EvalStrategy::Svo],
            shard_size: 250,
            scenario: Scenario::default(),
            mpc: MpcSettings::default(),
            sim: SimSettings {
                steps_max: 200,
                ..SimSettings::default()
            },
        }
    }
}

/// Checks a `strategies` list: 1 to 16 entries, finite fixed weights, no name twice.
pub(crate) fn validate_strategies(strategies: &[EvalStrategy]) -> Result<(), ParamError> {
    check_range("strategies (length)", strategies.len(), 1, 16)?;
    for (i, s) in strategies.iter().enumerate() {
        if let EvalStrategy::Fixed { log10_omega1 } = s {
            for (j, v) in log10_omega1.iter().enumerate() {
                check_finite_range(
                    &format!("strategies[{i}].fixed.log10_omega1[{j}]"),
                    *v,
                    -8.0,
                    8.0,
                )?;
            }
        }
        if strategies[..i].iter().any(|t| t.name() == s.name()) {
            return Err(ParamError::new(
                format!("strategies[{i}]"),
                format!("`{}` is listed twice", s.name()),
            ));
        }
    }
    Ok(())
}

/// Input roles.
pub const SCENARIOS: &str = "scenarios";
pub const MAP: &str = "map";
/// Optional: the `bo_constant` artifact of the `constant` strategy.
pub const CONSTANT: &str = "constant";

pub(crate) use super::sample::ScenarioRow;

/// The rows of a `sample_scenarios` artifact.
pub(crate) fn read_scenarios(art: &InputArtifact) -> Result<Vec<ScenarioRow>, StageError> {
    art.rows("scenarios")
}

/// What `evaluate` and `trajectories` simulate: every strategy on shards of `shard_size`
/// scenarios, among the first `limit` of the input.
pub(crate) struct Shards<'a> {
    pub strategies: &'a [EvalStrategy],
    pub shard_size: usize,
    pub limit: usize,
    pub scenario: &'a Scenario,
    pub mpc: &'a MpcSettings,
    pub sim: SimSettings,
}

/// One shard's scenarios and runs, scenario-major (run `i` is scenario `i / strategies`).
pub(crate) struct ShardRuns {
    pub scenarios: Vec<ScenarioRow>,
    pub runs: Vec<Result<Run, SimError>>,
}

impl Shards<'_> {
    /// Simulates shard `unit`.
    pub(crate) fn run(&self, ctx: &StageCtx, unit: usize) -> Result<ShardRuns, StageError> {
        let mut all = read_scenarios(ctx.input(SCENARIOS)?)?;
        let lo = unit * self.shard_size;
        all.truncate((lo + self.shard_size).min(self.limit));
        let shard = all.split_off(lo.min(all.len()));
        let runs = self.simulate(ctx, &shard)?;
        ctx.tick(shard.len() as u64);
        Ok(ShardRuns {
            scenarios: shard,
            runs,
        })
    }

    /// Runs every strategy on `scenarios` with the stage's map (and constant weights),
    /// scenario-major.
    pub(crate) fn simulate(
        &self,
        ctx: &StageCtx,
        scenarios: &[ScenarioRow],
    ) -> Result<Vec<Result<Run, SimError>>, StageError> {
        let map = read_map(ctx.input(MAP)?)?;
        let map = map.as_ref();
        let constant = match ctx.optional_input(CONSTANT)? {
            Some(art) => Some(super::bo_constant::best_weights(art)?),
            None if self.strategies.contains(&EvalStrategy::Constant) => {
                return Err(StageError::msg(
                    "strategy `constant` needs the input `constant` (a bo_constant stage)",
                ))
            }
            None => None,
        };
        let sim = self.sim;
        let jobs: Vec<Job> = scenarios
            .iter()
            .flat_map(|s| {
                self.strategies.iter().map(|st| Job {
                    strategy: st.to_sim(map, constant, s.log10_h(), sim.map_input_range),
                    x0: s.x0(),
                    omega2_true: [
                        float::pow(10f64, s.log10_h_u),
                        float::pow(10f64, s.log10_h_v),
                    ],
                    settings: sim,
                })
            })
            .collect();
        let planner = Mpc::new(*self.scenario, self.mpc.clone());
        Ok(simulate_many(self.scenario, &planner, Some(map), &jobs))
    }
}

/// The weight map of a `map` input: a `gp_map` artifact (the GP posterior mean), or a
/// `weight_table` artifact read by bilinear interpolation.
pub fn read_map(art: &InputArtifact) -> Result<Box<dyn WeightMap>, StageError> {
    if art.kind() == super::weight_table::WeightTable::KIND {
        let cells = art.rows("cells")?;
        Ok(Box::new(super::weight_table::bilinear_from_cells(&cells)?))
    } else {
        Ok(Box::new(load_map(art)?))
    }
}

impl Stage for Evaluate {
    const KIND: &'static str = "evaluate";
    const VERSION: u32 = crate::sim::CLOSED_LOOP_VERSION;
    const USES_SEED: bool = false;
    const INPUTS: &'static [&'static str] = &[SCENARIOS, MAP];
    const OPTIONAL_INPUTS: &'static [&'static str] = &[CONSTANT];
    const SHARED: &'static [&'static str] = super::common::CLOSED_LOOP_SETTINGS;

    fn validate(&self) -> Result<(), ParamError> {
        validate_strategies(&self.strategies)?;
        check_range("shard_size", self.shard_size, 1, 100_000)?;
        validate_science(&self.scenario, &self.mpc, &self.sim)
    }

    fn tables(&self) -> Vec<TableSpec> {
        vec![TableSpec::new("runs", &["scenario", "strategy"])]
    }

    fn num_units(&self, ctx: &StageCtx) -> Result<usize, StageError> {
        let n = ctx.input(SCENARIOS)?.table("scenarios")?.num_rows();
        Ok(n.div_ceil(self.shard_size))
    }

    fn run_unit(
        &self,
        ctx: &StageCtx,
        unit: usize,
        _rng: &mut ChaCha8Rng,
    ) -> Result<Tables, StageError> {
        let ShardRuns { scenarios, runs } = Shards {
            strategies: &self.strategies,
            shard_size: self.shard_size,
            limit: usize::MAX,
            scenario: &self.scenario,
            mpc: &self.mpc,
            sim: self.sim,
        }
        .run(ctx, unit)?;
        let k = self.strategies.len();
        let rows: Vec<RunRow> = runs
            .into_iter()
            .enumerate()
            .map(|(i, run)| {
                let outcome = run.map(|r| r.outcome).map_err(|e| e.to_string());
                RunRow::new(&scenarios[i / k], self.strategies[i % k].name(), outcome)
            })
            .collect();
        Ok(Tables::new().with("runs", rows_to_batch(&rows)?))
    }

    fn finalize(
        &self,
        _ctx: &StageCtx,
        units: Vec<Tables>,
    ) -> Result<(Tables, Metrics), StageError> {
        let t = Tables::concat_units(&self.tables(), &units)?;
        let runs = t
            .get("runs")
            .ok_or_else(|| StageError::msg("missing runs table"))?;
        let mut m = Metrics::new();
        m.insert("runs".into(), runs.num_rows() as f64);
        let errors = runs
            .column_by_name("error")
            .map_or(0, |c| c.len() - c.null_count());
        m.insert("errored_runs".into(), errors as f64);
        Ok((t, m))
    }
}

/// A row of `runs`: one scenario (its columns as in `scenarios`) under one strategy. The
/// outcome columns are null where the run errored (`error` says why, null otherwise);
/// `final_*` is the estimate at the end, `final_phi` null unless the strategy estimates it
/// (`svo`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunRow {
    pub scenario: u32,
    pub strategy: String,
    pub p1: f64,
    pub v1: f64,
    pub p2: f64,
    pub v2: f64,
    pub log10_h_u: f64,
    pub log10_h_v: f64,
    /// CAV exit time (s), fuel in the zone (ml), smallest separation (m).
    pub t_f: Option<f64>,
    pub energy: Option<f64>,
    pub d_min: Option<f64>,
    pub safe: Option<bool>,
    /// Evaluation cost J, and the BO's (sigmoid instead of the safety indicator).
    pub cost: Option<f64>,
    pub cost_bo: Option<f64>,
    pub steps: Option<u32>,
    pub exited: Option<bool>,
    /// Which vehicle crossed the conflict point first.
    pub first: Option<String>,
    pub elastic_solves: Option<u32>,
    pub failed_solves: Option<u32>,
    pub solver_iterations: Option<u64>,
    pub estimator_iterations: Option<u64>,
    pub final_a_u: Option<f64>,
    pub final_a_v: Option<f64>,
    pub final_h_u: Option<f64>,
    pub final_h_v: Option<f64>,
    pub final_phi: Option<f64>,
    pub error: Option<String>,
}

impl RunRow {
    /// The row of scenario `s` under `strategy`, which ended in `r`.
    fn new(s: &ScenarioRow, strategy: &str, r: Result<Outcome, String>) -> Self {
        let o = r.as_ref().ok();
        RunRow {
            scenario: s.id,
            strategy: strategy.to_string(),
            p1: s.p1,
            v1: s.v1,
            p2: s.p2,
            v2: s.v2,
            log10_h_u: s.log10_h_u,
            log10_h_v: s.log10_h_v,
            t_f: o.map(|o| o.t_f),
            energy: o.map(|o| o.energy),
            d_min: o.map(|o| o.d_min),
            safe: o.map(|o| o.safe),
            cost: o.map(|o| o.cost),
            cost_bo: o.map(|o| o.cost_bo),
            steps: o.map(|o| o.steps as u32),
            exited: o.map(|o| o.exited),
            first: o.map(|o| o.first.as_str().to_string()),
            elastic_solves: o.map(|o| o.elastic_solves),
            failed_solves: o.map(|o| o.failed_solves),
            solver_iterations: o.map(|o| o.solver_iterations),
            estimator_iterations: o.map(|o| o.estimator_iterations),
            final_a_u: o.map(|o| o.a_u),
            final_a_v: o.map(|o| o.a_v),
            final_h_u: o.map(|o| o.h_u),
            final_h_v: o.map(|o| o.h_v),
            final_phi: o.and_then(|o| o.phi),
            error: r.err(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::table::{batch_to_rows, TableBuilder};
    use crate::sim::First;

    fn scenario(id: u32) -> ScenarioRow {
        ScenarioRow {
            id,
            p1: 0.0,
            v1: 10.0,
            p2: -3.5,
            v2: 7.25,
            log10_h_u: -1.5,
            log10_h_v: 0.5,
        }
    }

    fn outcome(phi: Option<f64>) -> Outcome {
        Outcome {
            t_f: 4.5,
            energy: 12.0,
            d_min: 3.0,
            safe: true,
            cost: 21.0,
            cost_bo: 20.5,
            steps: 46,
            exited: true,
            first: First::Cav,
            elastic_solves: 1,
            failed_solves: 0,
            solver_iterations: 900,
            estimator_iterations: 4000,
            a_u: 0.5,
            a_v: 2.0,
            h_u: 0.1,
            h_v: 3.0,
            phi,
        }
    }

    /// `runs` from rows is the table the column builder wrote: an errored run has nulls in
    /// every outcome column and its error; `final_phi` is null unless the strategy has one.
    #[test]
    fn run_rows_write_the_table_the_column_builder_wrote() {
        let rows = vec![
            RunRow::new(&scenario(3), "bayopt", Ok(outcome(None))),
            RunRow::new(&scenario(3), "svo", Ok(outcome(Some(0.25)))),
            RunRow::new(&scenario(4), "oracle", Err("MPC failed".into())),
        ];
        let ok = |v: f64| vec![Some(v), Some(v), None];
        let by_columns = TableBuilder::new()
            .column("scenario", vec![3u32, 3, 4])
            .column("strategy", vec!["bayopt", "svo", "oracle"])
            .column("p1", vec![0.0; 3])
            .column("v1", vec![10.0; 3])
            .column("p2", vec![-3.5; 3])
            .column("v2", vec![7.25; 3])
            .column("log10_h_u", vec![-1.5; 3])
            .column("log10_h_v", vec![0.5; 3])
            .column("t_f", ok(4.5))
            .column("energy", ok(12.0))
            .column("d_min", ok(3.0))
            .column("safe", vec![Some(true), Some(true), None])
            .column("cost", ok(21.0))
            .column("cost_bo", ok(20.5))
            .column("steps", vec![Some(46u32), Some(46), None])
            .column("exited", vec![Some(true), Some(true), None])
            .column("first", vec![Some("cav"), Some("cav"), None])
            .column("elastic_solves", vec![Some(1u32), Some(1), None])
            .column("failed_solves", vec![Some(0u32), Some(0), None])
            .column("solver_iterations", vec![Some(900u64), Some(900), None])
            .column(
                "estimator_iterations",
                vec![Some(4000u64), Some(4000), None],
            )
            .column("final_a_u", ok(0.5))
            .column("final_a_v", ok(2.0))
            .column("final_h_u", ok(0.1))
            .column("final_h_v", ok(3.0))
            .column("final_phi", vec![None, Some(0.25), None])
            .column("error", vec![None, None, Some("MPC failed".to_string())])
            .build()
            .unwrap();
        let by_rows = rows_to_batch(&rows).unwrap();
        assert_eq!(by_rows.schema(), by_columns.schema());
        assert_eq!(by_rows, by_columns);
        assert_eq!(batch_to_rows::<RunRow>(&by_rows).unwrap(), rows);
        assert_eq!(
            rows_to_batch::<RunRow>(&[]).unwrap().schema(),
            by_columns.schema()
        );
    }

    /// A `runs` table without a column, or with one of another type, is an error naming it.
    #[test]
    fn runs_without_a_column_are_an_error_naming_it() {
        let rows = vec![RunRow::new(&scenario(1), "svo", Ok(outcome(Some(0.1))))];
        let full = rows_to_batch(&rows).unwrap();
        let i = full.schema().index_of("cost").unwrap();
        let mut without = full.clone();
        without.remove_column(i);
        let e = batch_to_rows::<RunRow>(&without).unwrap_err().to_string();
        assert!(e.contains("no column `cost`"), "{e}");
        let mut cols = full.columns().to_vec();
        let mut fields: Vec<arrow_schema::Field> = full
            .schema()
            .fields()
            .iter()
            .map(|f| f.as_ref().clone())
            .collect();
        cols[i] = std::sync::Arc::new(arrow_array::StringArray::from(vec![Some("x")]));
        fields[i] = arrow_schema::Field::new("cost", arrow_schema::DataType::Utf8, true);
        let wrong = arrow_array::RecordBatch::try_new(
            std::sync::Arc::new(arrow_schema::Schema::new(fields)),
            cols,
        )
        .unwrap();
        let e = batch_to_rows::<RunRow>(&wrong).unwrap_err().to_string();
        assert!(e.contains("`cost` has type Utf8, not Float64"), "{e}");
    }
}
