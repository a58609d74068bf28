//! `bo_grid` (SPEC sec. 7.2): one Bayesian optimisation of the CAV weights per cell of a grid
//! of human styles. A cell is one work unit; inside it every BO evaluation is the mean BO cost
//! of the `known` strategy over the common initial conditions, run in parallel.
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::common::{check_axis, validate_science, Axis};
use super::sample::InitialConditionRow;
use crate::bo::{Bo, BoSettings};
use crate::float;
use crate::model::Scenario;
use crate::mpc::{Mpc, MpcSettings};
use crate::pipeline::table::{rows_to_batch, TableSpec, Tables};
use crate::pipeline::{check_finite_range, ParamError, Stage, StageCtx, StageError};
use crate::sim::{simulate_many, InitialState, Job, SimSettings, Strategy};

/// `bo_grid` params.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BoGrid {
    /// Grid of log10 omega_2 = (log10 h_u, log10 h_v), the same axis for both. Default
    /// 9 points over [-2, 2] (step 0.5).
    pub grid: Axis,
    /// Search box of log10 omega_1 = (log10 a_u, log10 a_v), the same for both. Default [-2, 2].
    pub search: SearchBox,
    /// BO settings (j_init = 5, j_max = 25, Matern 5/2 ARD GP, ...).
    pub bo: BoSettings,
    /// Scenario constants (SPEC sec. 1-3).
    pub scenario: Scenario,
    /// MPC solver settings.
    pub mpc: MpcSettings,
    /// Closed-loop settings (L_max = 300 in the BO stage).
    pub sim: SimSettings,
}

/// A box `[lo, hi]^2` in log10 weights.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SearchBox {
    pub lo: f64,
    pub hi: f64,
}

impl Default for SearchBox {
    fn default() -> Self {
        SearchBox { lo: -2.0, hi: 2.0 }
    }
}

/// Columns of the input table read by this stage.
pub const INITIAL_CONDITIONS: &str = "initial_conditions";

/// Reads the common initial conditions.
pub fn initial_conditions(ctx: &StageCtx) -> Result<Vec<InitialState>, StageError> {
    let rows: Vec<InitialConditionRow> = ctx.input(INITIAL_CONDITIONS)?.rows(INITIAL_CONDITIONS)?;
    Ok(rows.iter().map(InitialConditionRow::x0).collect())
}

/// Mean and spread of one BO evaluation (SPEC sec. 7.2: f = mean BO cost over the n_s runs).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Evaluation {
    pub(super) cost_bo_mean: f64,
    pub(super) cost_bo_sd: f64,
    pub(super) cost_mean: f64,
    pub(super) safe_fraction: f64,
    pub(super) exited_fraction: f64,
    pub(super) t_f_mean: f64,
    pub(super) energy_mean: f64,
    pub(super) elastic_solves: u64,
    pub(super) failed_solves: u64,
    pub(super) solver_iterations: u64,
}

impl Evaluation {
    /// The summary of one evaluation's runs (an error if any run failed).
    pub(super) fn of(
        runs: Vec<Result<crate::sim::Run, crate::sim::SimError>>,
    ) -> Result<Self, StageError> {
        let mut e = Evaluation::default();
        let n = runs.len() as f64;
        let mut costs = Vec::with_capacity(runs.len());
        for r in runs {
            let o = r.map_err(StageError::other)?.outcome;
            costs.push(o.cost_bo);
            e.cost_mean += o.cost / n;
            e.safe_fraction += f64::from(u8::from(o.safe)) / n;
            e.exited_fraction += f64::from(u8::from(o.exited)) / n;
            e.t_f_mean += o.t_f / n;
            e.energy_mean += o.energy / n;
            e.elastic_solves += u64::from(o.elastic_solves);
            e.failed_solves += u64::from(o.failed_solves);
            e.solver_iterations += o.solver_iterations;
        }
        e.cost_bo_mean = costs.iter().sum::<f64>() / n;
        e.cost_bo_sd = (costs
            .iter()
            .map(|c| (c - e.cost_bo_mean).powi(2))
            .sum::<f64>()
            / (n - 1.0).max(1.0))
        .sqrt();
        Ok(e)
    }
}

/// Declares the row type of a BO trace: the given key fields, then per evaluation the BO's
/// record of it and the summary of its runs ([`Evaluation`]), with a constructor taking the
/// keys, the record and the summary (`bo_grid`'s per cell, `bo_constant`'s for its one
/// optimisation: the two tables differ only in their keys).
macro_rules! trace_row {
    ($(#[$doc:meta])* $name:ident { $($key:ident: $t:ty),* $(,)? }) => {
        $(#[$doc])*
        #[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
        pub struct $name {
            $(pub $key: $t,)*
            pub iteration: u32,
            /// `initial`, `ei` or `external`.
            pub phase: String,
            /// The evaluated CAV weights.
            pub log10_a_u: f64,
            pub log10_a_v: f64,
            pub cost_bo_mean: f64,
            pub cost_bo_sd: f64,
            pub cost_mean: f64,
            pub safe_fraction: f64,
            pub exited_fraction: f64,
            pub t_f_mean: f64,
            pub energy_mean: f64,
            pub elastic_solves: u64,
            pub failed_solves: u64,
            pub solver_iterations: u64,
            /// The hyperparameters of the GP that proposed the weights (EI steps only).
            pub gp_lengthscale_u: Option<f64>,
            pub gp_lengthscale_v: Option<f64>,
            pub gp_signal_variance: Option<f64>,
            pub gp_noise_variance: Option<f64>,
            pub gp_mean: Option<f64>,
            /// `ln EI` at the weights (EI steps only).
            pub log_ei: Option<f64>,
        }

        impl $name {
            pub(super) fn new(
                $($key: $t,)*
                r: &$crate::bo::IterationRecord,
                e: &$crate::stages::bo_grid::Evaluation,
            ) -> Self {
                let h = r.hyperparameters.as_ref();
                $name {
                    $($key,)*
                    iteration: r.iteration as u32,
                    phase: match r.phase {
                        $crate::bo::Phase::Initial => "initial",
                        $crate::bo::Phase::ExpectedImprovement => "ei",
                        $crate::bo::Phase::External => "external",
                    }
                    .to_string(),
                    log10_a_u: r.x[0],
                    log10_a_v: r.x[1],
                    cost_bo_mean: e.cost_bo_mean,
                    cost_bo_sd: e.cost_bo_sd,
                    cost_mean: e.cost_mean,
                    safe_fraction: e.safe_fraction,
                    exited_fraction: e.exited_fraction,
                    t_f_mean: e.t_f_mean,
                    energy_mean: e.energy_mean,
                    elastic_solves: e.elastic_solves,
                    failed_solves: e.failed_solves,
                    solver_iterations: e.solver_iterations,
                    gp_lengthscale_u: h.map(|h| h.lengthscales[0]),
                    gp_lengthscale_v: h.map(|h| h.lengthscales[1]),
                    gp_signal_variance: h.map(|h| h.signal_variance),
                    gp_noise_variance: h.map(|h| h.noise_variance),
                    gp_mean: h.map(|h| h.mean),
                    log_ei: r.log_ei,
                }
            }
        }
    };
}
pub(super) use trace_row;

trace_row!(
    /// A row of `bo_grid`'s `trace`: one BO evaluation in cell `cell`, whose human has
    /// `log10 (h_u, h_v)`.
    TraceRow {
        cell: u32,
        log10_h_u: f64,
        log10_h_v: f64,
    }
);

/// A row of `cells`: the BO result of one cell of human styles `log10 (h_u, h_v)`: the best
/// CAV weights, the evaluation that found them and its summary, and the least BO cost seen.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellRow {
    pub cell: u32,
    pub log10_h_u: f64,
    pub log10_h_v: f64,
    pub log10_a_u: f64,
    pub log10_a_v: f64,
    pub best_iteration: u32,
    pub cost_bo_mean: f64,
    /// The GP's posterior mean at the best weights (null unless the BO returns the best
    /// posterior mean).
    pub posterior_mean: Option<f64>,
    pub cost_mean: f64,
    pub safe_fraction: f64,
    pub t_f_mean: f64,
    pub energy_mean: f64,
    pub min_observed_cost_bo: f64,
}

impl Stage for BoGrid {
    const KIND: &'static str = "bo_grid";
    const VERSION: u32 = crate::sim::CLOSED_LOOP_VERSION;
    const USES_SEED: bool = true;
    const INPUTS: &'static [&'static str] = &[INITIAL_CONDITIONS];
    const SHARED: &'static [&'static str] = super::common::CLOSED_LOOP_SETTINGS;

    /// Its `known` loops run no estimator, read no map and record no trajectory: those
    /// settings (e.g. from `shared.sim`) are reset so that they cannot change the BO's key.
    fn normalized(mut self) -> Self {
        self.sim = self.sim.for_known_weights();
        self
    }

    fn validate(&self) -> Result<(), ParamError> {
        check_axis("grid", &self.grid)?;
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
            TableSpec::new("trace", &["cell", "iteration"]),
            TableSpec::new("cells", &["cell"]),
        ]
    }

    fn num_units(&self, _ctx: &StageCtx) -> Result<usize, StageError> {
        Ok(self.grid.n * self.grid.n)
    }

    fn run_unit(
        &self,
        ctx: &StageCtx,
        cell: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Tables, StageError> {
        let ics = initial_conditions(ctx)?;
        if ics.is_empty() {
            return Err(StageError::msg("input `initial_conditions` has no rows"));
        }
        // Cell (ix, iy): log10 h_u varies fastest.
        let (ix, iy) = (cell % self.grid.n, cell / self.grid.n);
        let log10_h = [self.grid.value(ix), self.grid.value(iy)];
        let omega2 = [float::pow(10f64, log10_h[0]), float::pow(10f64, log10_h[1])];
        let bounds = vec![(self.search.lo, self.search.hi); 2];
        let mut bo = Bo::new(self.bo.clone(), bounds, rng.random()).map_err(StageError::other)?;
        let planner = Mpc::new(self.scenario, self.mpc.clone());
        let settings = self.sim;
        let mut evals = Vec::new();
        while !bo.is_done() {
            let x = bo.ask().map_err(StageError::other)?;
            let omega1 = [float::pow(10f64, x[0]), float::pow(10f64, x[1])];
            let jobs: Vec<Job> = ics
                .iter()
                .map(|x0| Job {
                    strategy: Strategy::Known { omega1 },
                    x0: *x0,
                    omega2_true: omega2,
                    settings,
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
            .map(|(r, e)| TraceRow::new(cell as u32, log10_h[0], log10_h[1], r, e))
            .collect();
        let e = &evals[best.iteration];
        let cells = [CellRow {
            cell: cell as u32,
            log10_h_u: log10_h[0],
            log10_h_v: log10_h[1],
            log10_a_u: best.x[0],
            log10_a_v: best.x[1],
            best_iteration: best.iteration as u32,
            cost_bo_mean: best.y,
            posterior_mean: best.posterior_mean,
            cost_mean: e.cost_mean,
            safe_fraction: e.safe_fraction,
            t_f_mean: e.t_f_mean,
            energy_mean: e.energy_mean,
            min_observed_cost_bo: recs.iter().map(|r| r.y).fold(f64::INFINITY, f64::min),
        }];
        let (trace, cells) = (rows_to_batch(&trace)?, rows_to_batch(&cells)?);
        Ok(Tables::new().with("trace", trace).with("cells", cells))
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::bo::{IterationRecord, Phase};
    use crate::gp::GpHyperparameters;
    use crate::pipeline::table::{batch_to_rows, TableBuilder};

    /// Two BO records (an initial one and an EI one) and their evaluations.
    pub(in crate::stages) fn records() -> (Vec<IterationRecord>, Vec<Evaluation>) {
        let recs = vec![
            IterationRecord {
                iteration: 0,
                phase: Phase::Initial,
                x: vec![-0.5, 1.25],
                y: 30.0,
                hyperparameters: None,
                warp: None,
                incumbent: None,
                log_ei: None,
            },
            IterationRecord {
                iteration: 1,
                phase: Phase::ExpectedImprovement,
                x: vec![0.5, -1.0],
                y: 28.5,
                hyperparameters: Some(GpHyperparameters {
                    lengthscales: vec![0.7, 1.1],
                    signal_variance: 2.0,
                    noise_variance: 0.01,
                    mean: 29.0,
                }),
                warp: None,
                incumbent: Some(30.0),
                log_ei: Some(-3.5),
            },
        ];
        let eval = |c: f64| Evaluation {
            cost_bo_mean: c,
            cost_bo_sd: 1.5,
            cost_mean: c + 0.5,
            safe_fraction: 0.75,
            exited_fraction: 1.0,
            t_f_mean: 5.0,
            energy_mean: 11.0,
            elastic_solves: 2,
            failed_solves: 1,
            solver_iterations: 300,
        };
        (recs, vec![eval(30.0), eval(28.5)])
    }

    /// The column builder of a BO trace's columns after its keys, before the row types.
    pub(in crate::stages) fn old_trace_columns(
        t: TableBuilder,
        recs: &[IterationRecord],
        evals: &[Evaluation],
    ) -> TableBuilder {
        let hyper = |f: &dyn Fn(&GpHyperparameters) -> f64| -> Vec<Option<f64>> {
            recs.iter()
                .map(|r| r.hyperparameters.as_ref().map(f))
                .collect()
        };
        let ev = |f: &dyn Fn(&Evaluation) -> f64| evals.iter().map(f).collect::<Vec<f64>>();
        let count = |f: &dyn Fn(&Evaluation) -> u64| evals.iter().map(f).collect::<Vec<u64>>();
        t.column(
            "iteration",
            recs.iter().map(|r| r.iteration as u32).collect::<Vec<_>>(),
        )
        .column(
            "phase",
            recs.iter()
                .map(|r| match r.phase {
                    Phase::Initial => "initial",
                    Phase::ExpectedImprovement => "ei",
                    Phase::External => "external",
                })
                .collect::<Vec<_>>(),
        )
        .column("log10_a_u", recs.iter().map(|r| r.x[0]).collect::<Vec<_>>())
        .column("log10_a_v", recs.iter().map(|r| r.x[1]).collect::<Vec<_>>())
        .column("cost_bo_mean", ev(&|e| e.cost_bo_mean))
        .column("cost_bo_sd", ev(&|e| e.cost_bo_sd))
        .column("cost_mean", ev(&|e| e.cost_mean))
        .column("safe_fraction", ev(&|e| e.safe_fraction))
        .column("exited_fraction", ev(&|e| e.exited_fraction))
        .column("t_f_mean", ev(&|e| e.t_f_mean))
        .column("energy_mean", ev(&|e| e.energy_mean))
        .column("elastic_solves", count(&|e| e.elastic_solves))
        .column("failed_solves", count(&|e| e.failed_solves))
        .column("solver_iterations", count(&|e| e.solver_iterations))
        .column("gp_lengthscale_u", hyper(&|h| h.lengthscales[0]))
        .column("gp_lengthscale_v", hyper(&|h| h.lengthscales[1]))
        .column("gp_signal_variance", hyper(&|h| h.signal_variance))
        .column("gp_noise_variance", hyper(&|h| h.noise_variance))
        .column("gp_mean", hyper(&|h| h.mean))
        .column("log_ei", recs.iter().map(|r| r.log_ei).collect::<Vec<_>>())
    }

    /// `trace` and `cells` from rows are the tables the column builders wrote.
    #[test]
    fn bo_grid_rows_write_the_tables_the_column_builders_wrote() {
        let (recs, evals) = records();
        let rows: Vec<TraceRow> = recs
            .iter()
            .zip(&evals)
            .map(|(r, e)| TraceRow::new(7, -1.5, 0.5, r, e))
            .collect();
        let by_columns = old_trace_columns(
            TableBuilder::new()
                .column("cell", vec![7u32; 2])
                .column("log10_h_u", vec![-1.5; 2])
                .column("log10_h_v", vec![0.5; 2]),
            &recs,
            &evals,
        )
        .build()
        .unwrap();
        let by_rows = rows_to_batch(&rows).unwrap();
        assert_eq!(by_rows.schema(), by_columns.schema());
        assert_eq!(by_rows, by_columns);
        assert_eq!(batch_to_rows::<TraceRow>(&by_rows).unwrap(), rows);

        let cells = vec![CellRow {
            cell: 7,
            log10_h_u: -1.5,
            log10_h_v: 0.5,
            log10_a_u: 0.5,
            log10_a_v: -1.0,
            best_iteration: 1,
            cost_bo_mean: 28.5,
            posterior_mean: None,
            cost_mean: 29.0,
            safe_fraction: 0.75,
            t_f_mean: 5.0,
            energy_mean: 11.0,
            min_observed_cost_bo: 28.5,
        }];
        let by_columns = TableBuilder::new()
            .column("cell", vec![7u32])
            .column("log10_h_u", vec![-1.5])
            .column("log10_h_v", vec![0.5])
            .column("log10_a_u", vec![0.5])
            .column("log10_a_v", vec![-1.0])
            .column("best_iteration", vec![1u32])
            .column("cost_bo_mean", vec![28.5])
            .column("posterior_mean", vec![None::<f64>])
            .column("cost_mean", vec![29.0])
            .column("safe_fraction", vec![0.75])
            .column("t_f_mean", vec![5.0])
            .column("energy_mean", vec![11.0])
            .column("min_observed_cost_bo", vec![28.5])
            .build()
            .unwrap();
        let by_rows = rows_to_batch(&cells).unwrap();
        assert_eq!(by_rows.schema(), by_columns.schema());
        assert_eq!(by_rows, by_columns);
        assert_eq!(batch_to_rows::<CellRow>(&by_rows).unwrap(), cells);
    }
}
