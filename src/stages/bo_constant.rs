//! `bo_constant`: the best *constant* CAV weights, a baseline the paper lacks
//! (docs/beyond-the-paper.md). The same Bayesian optimisation as a `bo_grid` cell (SPEC sec.
//! 7.2), but every evaluation is the mean BO cost of the `known` strategy over a whole
//! population of human styles and initial states (a `sample_scenarios` table: SPEC sec. 7.1's
//! distribution) instead of one style over the common initial conditions. The evaluation then
//! runs these weights as the `constant` strategy, with the IRL estimate in the MPC as
//! `bayopt` has it, so that BayOpt and the constant weights differ only in the map.
//!
//! Tune on a population of its own (`sample_scenarios` with another `stream`), not on the
//! evaluation's scenarios.
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::bo_grid::{trace_row, Evaluation, SearchBox};
use super::common::validate_science;
use super::evaluate::{read_scenarios, ScenarioRow};
use crate::bo::{Bo, BoSettings};
use crate::float;
use crate::model::Scenario;
use crate::mpc::{Mpc, MpcSettings};
use crate::pipeline::table::{batch_to_rows, rows_to_batch, TableSpec, Tables};
use crate::pipeline::{
    check_finite_range, InputArtifact, Metrics, ParamError, Stage, StageCtx, StageError,
};
use crate::sim::{simulate_many, Job, SimSettings, Strategy};

/// `bo_constant` params.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BoConstant {
    /// Search box of log10 omega_1 = (log10 a_u, log10 a_v). Default [-2, 2].
    pub search: SearchBox,
    /// BO settings. Default 10 + 40 evaluations (the population's spread makes the objective
    /// noisier than a cell's).
    pub bo: BoSettings,
    pub scenario: Scenario,
    pub mpc: MpcSettings,
    /// Closed-loop settings of the `known` loops (L_max = 300, as in `bo_grid`).
    pub sim: SimSettings,
}

impl Default for BoConstant {
    fn default() -> Self {
        BoConstant {
            search: SearchBox::default(),
            bo: BoSettings {
                j_init: 10,
                j_max: 40,
                ..BoSettings::default()
            },
            scenario: Scenario::default(),
            mpc: MpcSettings::default(),
            sim: SimSettings::default(),
        }
    }
}

/// Input role: the training population.
pub const POPULATION: &str = "population";

/// The best constant weights `log10 (a_u, a_v)` of a `bo_constant` artifact.
pub fn best_weights(art: &InputArtifact) -> Result<[f64; 2], StageError> {
    let rows: Vec<BestRow> = art.rows("best")?;
    let [b] = rows.as_slice() else {
        return Err(StageError::msg(format!(
            "`best` of a bo_constant artifact has {} rows, expected 1",
            rows.len()
        )));
    };
    let w = [b.log10_a_u, b.log10_a_v];
    if w.iter().all(|v| v.is_finite() && v.abs() <= 8.0) {
        Ok(w)
    } else {
        Err(StageError::msg(format!(
            "bo_constant weights {w:?} out of range: log10 weights must be finite, in [-8, 8]"
        )))
    }
}

trace_row!(
    /// A row of `bo_constant`'s `trace`: one BO evaluation over the population.
    TraceRow {}
);

/// The row of `best`: the best constant CAV weights, the evaluation that found them and its
/// summary, and the size of the population they were tuned on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BestRow {
    pub log10_a_u: f64,
    pub log10_a_v: f64,
    pub best_iteration: u32,
    pub cost_bo_mean: f64,
    /// The GP's posterior mean at the best weights (null unless the BO returns the best
    /// posterior mean).
    pub posterior_mean: Option<f64>,
    pub cost_mean: f64,
    pub safe_fraction: f64,
    pub population: u32,
}

impl Stage for BoConstant {
    const KIND: &'static str = "bo_constant";
    const VERSION: u32 = crate::sim::CLOSED_LOOP_VERSION;
    const USES_SEED: bool = true;
    const INPUTS: &'static [&'static str] = &[POPULATION];
    const SHARED: &'static [&'static str] = super::common::CLOSED_LOOP_SETTINGS;

    /// Its `known` loops run no estimator and read no map (as `bo_grid`'s).
    fn normalized(mut self) -> Self {
        self.sim = self.sim.for_known_weights();
        self
    }

    fn validate(&self) -> Result<(), ParamError> {
        check_finite_range("search.lo", self.search.lo, -8.0, 8.0)?;
        check_finite_range("search.hi", self.search.hi, -8.0, 8.0)?;
        if self.search.lo >= self.search.hi {
            return Err(ParamError::new("search", "needs lo < hi"));
        }
        self.bo
            .validate()
            .map_err(|e| ParamError::new("bo", e.to_string()))?;
        validate_science(&self.scenario, &self.mpc, &self.sim)
    }

    fn tables(&self) -> Vec<TableSpec> {
        vec![
            TableSpec::new("trace", &["iteration"]),
            TableSpec::new("best", &[]),
        ]
    }

    fn run_unit(
        &self,
        ctx: &StageCtx,
        _: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Tables, StageError> {
        let population: Vec<ScenarioRow> = read_scenarios(ctx.input(POPULATION)?)?;
        if population.is_empty() {
            return Err(StageError::msg("input `population` has no rows"));
        }
        let bounds = vec![(self.search.lo, self.search.hi); 2];
        let mut bo = Bo::new(self.bo.clone(), bounds, rng.random()).map_err(StageError::other)?;
        let planner = Mpc::new(self.scenario, self.mpc.clone());
        let mut evals = Vec::new();
        while !bo.is_done() {
            let x = bo.ask().map_err(StageError::other)?;
            let omega1 = [float::pow(10f64, x[0]), float::pow(10f64, x[1])];
            let jobs: Vec<Job> = population
                .iter()
                .map(|s| Job {
                    strategy: Strategy::Known { omega1 },
                    x0: s.x0(),
                    omega2_true: [
                        float::pow(10f64, s.log10_h_u),
                        float::pow(10f64, s.log10_h_v),
                    ],
                    settings: self.sim,
                })
                .collect();
            let e = Evaluation::of(simulate_many(&self.scenario, &planner, None, &jobs))?;
            bo.tell(x, e.cost_bo_mean).map_err(StageError::other)?;
            evals.push(e);
            ctx.tick(1);
        }
        let best = bo.best().map_err(StageError::other)?;
        let recs = bo.records();
        let trace: Vec<TraceRow> = recs
            .iter()
            .zip(&evals)
            .map(|(r, e)| TraceRow::new(r, e))
            .collect();
        let e = &evals[best.iteration];
        let best = [BestRow {
            log10_a_u: best.x[0],
            log10_a_v: best.x[1],
            best_iteration: best.iteration as u32,
            cost_bo_mean: best.y,
            posterior_mean: best.posterior_mean,
            cost_mean: e.cost_mean,
            safe_fraction: e.safe_fraction,
            population: population.len() as u32,
        }];
        let (trace, best) = (rows_to_batch(&trace)?, rows_to_batch(&best)?);
        Ok(Tables::new().with("trace", trace).with("best", best))
    }

    fn finalize(
        &self,
        _ctx: &StageCtx,
        units: Vec<Tables>,
    ) -> Result<(Tables, Metrics), StageError> {
        let t = super::common::single_unit(Self::KIND, units)?;
        let mut m = Metrics::new();
        if let Some(b) = t.get("best") {
            for b in batch_to_rows::<BestRow>(b)?.iter().take(1) {
                m.insert("log10_a_u".into(), b.log10_a_u);
                m.insert("log10_a_v".into(), b.log10_a_v);
                m.insert("cost_bo_mean".into(), b.cost_bo_mean);
                m.insert("safe_fraction".into(), b.safe_fraction);
            }
        }
        Ok((t, m))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::table::TableBuilder;
    use crate::stages::bo_grid::tests::{old_trace_columns, records};
    use serde_json::json;

    /// `trace` and `best` from rows are the tables the column builders wrote.
    #[test]
    fn bo_constant_rows_write_the_tables_the_column_builders_wrote() {
        let (recs, evals) = records();
        let rows: Vec<TraceRow> = recs
            .iter()
            .zip(&evals)
            .map(|(r, e)| TraceRow::new(r, e))
            .collect();
        let by_columns = old_trace_columns(TableBuilder::new(), &recs, &evals)
            .build()
            .unwrap();
        let by_rows = rows_to_batch(&rows).unwrap();
        assert_eq!(by_rows.schema(), by_columns.schema());
        assert_eq!(by_rows, by_columns);

        let best = vec![BestRow {
            log10_a_u: 0.5,
            log10_a_v: -1.0,
            best_iteration: 1,
            cost_bo_mean: 28.5,
            posterior_mean: Some(28.0),
            cost_mean: 29.0,
            safe_fraction: 0.75,
            population: 500,
        }];
        let by_columns = TableBuilder::new()
            .column("log10_a_u", vec![0.5])
            .column("log10_a_v", vec![-1.0])
            .column("best_iteration", vec![1u32])
            .column("cost_bo_mean", vec![28.5])
            .column("posterior_mean", vec![Some(28.0)])
            .column("cost_mean", vec![29.0])
            .column("safe_fraction", vec![0.75])
            .column("population", vec![500u32])
            .build()
            .unwrap();
        let by_rows = rows_to_batch(&best).unwrap();
        assert_eq!(by_rows.schema(), by_columns.schema());
        assert_eq!(by_rows, by_columns);
        assert_eq!(batch_to_rows::<BestRow>(&by_rows).unwrap(), best);
    }

    #[test]
    fn params_default_to_ten_plus_forty_and_are_checked() {
        let s: BoConstant = serde_json::from_value(json!({})).unwrap();
        assert_eq!((s.bo.j_init, s.bo.j_max), (10, 40));
        assert!(s.validate().is_ok());
        let bad: BoConstant =
            serde_json::from_value(json!({"search": {"lo": 1, "hi": 0}})).unwrap();
        assert!(bad.validate().is_err());
        assert!(serde_json::from_value::<BoConstant>(json!({"grid": {}})).is_err());
    }
}
