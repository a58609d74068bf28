//! `statistics` (SPEC sec. 7.5, paper Table I and Fig. 3): safe runs per strategy; among the
//! scenarios safe under both a strategy and the baseline, how often each costs less; the
//! per-run improvement `100 (J_base - J) / J_base` with mean, median, bootstrap CI and the
//! paired Wilcoxon signed-rank test; the histogram of the candidate's improvement.
//! `seed_summary` aggregates the headline metrics of several runs (a seed sweep).
use std::collections::BTreeMap;

use arrow_array::Array;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::pipeline::table::{
    col_bool, col_f64, col_str, col_u32, TableBuilder, TableSpec, Tables,
};
use crate::pipeline::{
    check_finite_range, check_range, Metrics, ParamError, Stage, StageCtx, StageError,
};
use crate::stats::{bootstrap_mean_ci, median, wilcoxon_signed_rank, Histogram};

/// `statistics` params.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Statistics {
    /// The strategy of the paper (its improvement is histogrammed). Default `bayopt`.
    pub candidate: String,
    /// The strategy every other one is compared with. Default `svo`.
    pub baseline: String,
    /// Bootstrap resamples for the CI of the mean improvement (100..=1000000). Default 10000.
    pub bootstrap_resamples: usize,
    /// Confidence level of the CI (0.5..=0.999). Default 0.95.
    pub level: f64,
    /// Histogram of the candidate's improvement (%): range and bins. Default [-60, 60], 48.
    pub histogram_range: [f64; 2],
    pub histogram_bins: usize,
}

impl Default for Statistics {
    fn default() -> Self {
        Statistics {
            candidate: "bayopt".into(),
            baseline: "svo".into(),
            bootstrap_resamples: 10_000,
            level: 0.95,
            histogram_range: [-60.0, 60.0],
            histogram_bins: 48,
        }
    }
}

/// Input role: the `evaluate` artifact.
pub const EVALUATION: &str = "evaluation";

/// Per scenario: (safe, cost) of one strategy; `None` where the run errored.
pub(crate) type Column = BTreeMap<u32, Option<(bool, f64)>>;

pub(crate) fn read_runs(ctx: &StageCtx) -> Result<BTreeMap<String, Column>, StageError> {
    let t = ctx.input(EVALUATION)?.table("runs")?;
    let (sc, st, safe, cost) = (
        col_u32(&t, "scenario")?,
        col_str(&t, "strategy")?,
        col_bool(&t, "safe")?,
        col_f64(&t, "cost")?,
    );
    let mut by: BTreeMap<String, Column> = BTreeMap::new();
    for i in 0..t.num_rows() {
        let v = (!safe.is_null(i) && !cost.is_null(i)).then(|| (safe.value(i), cost.value(i)));
        by.entry(st.value(i).to_string())
            .or_default()
            .insert(sc.value(i), v);
    }
    Ok(by)
}

/// Paired comparison of `s` against the baseline `b` on the scenarios safe under both.
pub(crate) struct Paired {
    pub both_safe: usize,
    pub s_lower: usize,
    pub b_lower: usize,
    pub improvement: Vec<f64>,
}

pub(crate) fn paired(s: &Column, b: &Column) -> Paired {
    let mut p = Paired {
        both_safe: 0,
        s_lower: 0,
        b_lower: 0,
        improvement: Vec::new(),
    };
    for (id, v) in s {
        if let (Some((true, js)), Some(Some((true, jb)))) = (v, b.get(id)) {
            p.both_safe += 1;
            p.s_lower += usize::from(js < jb);
            p.b_lower += usize::from(jb < js);
            p.improvement.push(100.0 * (jb - js) / jb);
        }
    }
    p
}

impl Stage for Statistics {
    const KIND: &'static str = "statistics";
    const VERSION: u32 = 1;
    const USES_SEED: bool = true;
    const INPUTS: &'static [&'static str] = &[EVALUATION];

    fn validate(&self) -> Result<(), ParamError> {
        if self.candidate == self.baseline {
            return Err(ParamError::new("candidate", "must differ from baseline"));
        }
        check_range(
            "bootstrap_resamples",
            self.bootstrap_resamples,
            100,
            1_000_000,
        )?;
        check_finite_range("level", self.level, 0.5, 0.999)?;
        check_finite_range("histogram_range[0]", self.histogram_range[0], -1e4, 1e4)?;
        check_finite_range("histogram_range[1]", self.histogram_range[1], -1e4, 1e4)?;
        if self.histogram_range[0] >= self.histogram_range[1] {
            return Err(ParamError::new("histogram_range", "needs lower < upper"));
        }
        check_range("histogram_bins", self.histogram_bins, 1, 10_000)
    }

    fn tables(&self) -> Vec<TableSpec> {
        vec![
            TableSpec::new("table1", &["strategy"]),
            TableSpec::new("improvement", &["strategy"]),
            TableSpec::new("histogram", &["bin"]),
        ]
    }

    fn run_unit(
        &self,
        ctx: &StageCtx,
        _unit: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Tables, StageError> {
        let by = read_runs(ctx)?;
        let base = by.get(&self.baseline).ok_or_else(|| {
            StageError::msg(format!(
                "baseline `{}` not in the evaluation (strategies: {:?})",
                self.baseline,
                by.keys()
            ))
        })?;
        if !by.contains_key(&self.candidate) {
            return Err(StageError::msg(format!(
                "candidate `{}` not in the evaluation (strategies: {:?})",
                self.candidate,
                by.keys()
            )));
        }
        // Table I: safe runs per strategy; wins against the baseline among both-safe.
        let mut t1 = T1::default();
        let mut imp = Imp::default();
        let mut hist = None;
        for (name, col) in &by {
            let runs = col.len();
            let errored = col.values().filter(|v| v.is_none()).count();
            let safe = col
                .values()
                .filter(|v| matches!(v, Some((true, _))))
                .count();
            let safe_costs: Vec<f64> = col
                .values()
                .filter_map(|v| v.filter(|v| v.0).map(|v| v.1))
                .collect();
            t1.strategy.push(name.clone());
            t1.runs.push(runs as u32);
            t1.errored.push(errored as u32);
            t1.safe.push(safe as u32);
            t1.safe_pct.push(100.0 * safe as f64 / runs.max(1) as f64);
            t1.mean_cost_safe.push(crate::stats::mean(&safe_costs));
            if name == &self.baseline {
                t1.both_safe.push(None);
                t1.lower_cost.push(None);
                t1.baseline_lower_cost.push(None);
                continue;
            }
            let p = paired(col, base);
            t1.both_safe.push(Some(p.both_safe as u32));
            t1.lower_cost.push(Some(p.s_lower as u32));
            t1.baseline_lower_cost.push(Some(p.b_lower as u32));
            let ci = bootstrap_mean_ci(&p.improvement, self.bootstrap_resamples, self.level, rng);
            let w = wilcoxon_signed_rank(&p.improvement);
            imp.strategy.push(name.clone());
            imp.n.push(p.improvement.len() as u32);
            imp.mean.push(ci.mean);
            imp.median.push(median(&p.improvement));
            imp.ci_lo.push(ci.lo);
            imp.ci_hi.push(ci.hi);
            imp.wilcoxon_statistic.push(w.map(|w| w.statistic));
            imp.wilcoxon_z.push(w.map(|w| w.z));
            imp.wilcoxon_p.push(w.map(|w| w.p_value));
            if name == &self.candidate {
                let [lo, hi] = self.histogram_range;
                hist = Some(Histogram::new(&p.improvement, lo, hi, self.histogram_bins));
            }
        }
        let h = hist.expect("candidate present");
        let histogram = TableBuilder::new()
            .column("bin", (0..h.counts.len() as u32).collect::<Vec<_>>())
            .column(
                "lo",
                (0..h.counts.len()).map(|i| h.edge(i)).collect::<Vec<_>>(),
            )
            .column(
                "hi",
                (0..h.counts.len())
                    .map(|i| h.edge(i + 1))
                    .collect::<Vec<_>>(),
            )
            .column("count", h.counts.clone())
            .column("below_range", vec![h.below; h.counts.len()])
            .column("above_range", vec![h.above; h.counts.len()])
            .build()?;
        Ok(Tables::new()
            .with("table1", t1.build()?)
            .with("improvement", imp.build()?)
            .with("histogram", histogram))
    }

    fn finalize(
        &self,
        _ctx: &StageCtx,
        units: Vec<Tables>,
    ) -> Result<(Tables, Metrics), StageError> {
        let t = super::common::single_unit(Self::KIND, units)?;
        let mut m = Metrics::new();
        let t1 = t
            .get("table1")
            .ok_or_else(|| StageError::msg("missing table1"))?;
        let names = col_str(t1, "strategy")?;
        let safe = col_u32(t1, "safe")?;
        let lower = col_u32(t1, "lower_cost")?;
        let base_lower = col_u32(t1, "baseline_lower_cost")?;
        for i in 0..t1.num_rows() {
            let n = names.value(i);
            m.insert(format!("safe_{n}"), f64::from(safe.value(i)));
            if n == self.candidate {
                m.insert(format!("lower_cost_{n}"), f64::from(lower.value(i)));
                m.insert(
                    format!("lower_cost_{}", self.baseline),
                    f64::from(base_lower.value(i)),
                );
            }
        }
        let imp = t
            .get("improvement")
            .ok_or_else(|| StageError::msg("missing improvement"))?;
        let (names, mean, med) = (
            col_str(imp, "strategy")?,
            col_f64(imp, "mean")?,
            col_f64(imp, "median")?,
        );
        for i in 0..imp.num_rows() {
            if names.value(i) == self.candidate {
                m.insert("mean_improvement_pct".into(), mean.value(i));
                m.insert("median_improvement_pct".into(), med.value(i));
            }
        }
        Ok((t, m))
    }
}

#[derive(Default)]
struct T1 {
    strategy: Vec<String>,
    runs: Vec<u32>,
    errored: Vec<u32>,
    safe: Vec<u32>,
    safe_pct: Vec<f64>,
    mean_cost_safe: Vec<f64>,
    both_safe: Vec<Option<u32>>,
    lower_cost: Vec<Option<u32>>,
    baseline_lower_cost: Vec<Option<u32>>,
}

impl T1 {
    fn build(self) -> Result<arrow_array::RecordBatch, crate::pipeline::table::TableError> {
        let pct = |a: &[Option<u32>]| -> Vec<Option<f64>> {
            a.iter()
                .zip(&self.both_safe)
                .map(|(x, n)| match (x, n) {
                    (Some(x), Some(n)) if *n > 0 => Some(100.0 * f64::from(*x) / f64::from(*n)),
                    _ => None,
                })
                .collect()
        };
        let lower_pct = pct(&self.lower_cost);
        let base_pct = pct(&self.baseline_lower_cost);
        TableBuilder::new()
            .column("strategy", self.strategy)
            .column("runs", self.runs)
            .column("errored", self.errored)
            .column("safe", self.safe)
            .column("safe_pct", self.safe_pct)
            .column("mean_cost_safe", self.mean_cost_safe)
            .column("both_safe", self.both_safe)
            .column("lower_cost", self.lower_cost)
            .column("lower_cost_pct", lower_pct)
            .column("baseline_lower_cost", self.baseline_lower_cost)
            .column("baseline_lower_cost_pct", base_pct)
            .build()
    }
}

#[derive(Default)]
struct Imp {
    strategy: Vec<String>,
    n: Vec<u32>,
    mean: Vec<f64>,
    median: Vec<f64>,
    ci_lo: Vec<f64>,
    ci_hi: Vec<f64>,
    wilcoxon_statistic: Vec<Option<f64>>,
    wilcoxon_z: Vec<Option<f64>>,
    wilcoxon_p: Vec<Option<f64>>,
}

impl Imp {
    fn build(self) -> Result<arrow_array::RecordBatch, crate::pipeline::table::TableError> {
        TableBuilder::new()
            .column("strategy", self.strategy)
            .column("n", self.n)
            .column("mean", self.mean)
            .column("median", self.median)
            .column("ci_lo", self.ci_lo)
            .column("ci_hi", self.ci_hi)
            .column("wilcoxon_statistic", self.wilcoxon_statistic)
            .column("wilcoxon_z", self.wilcoxon_z)
            .column("wilcoxon_p", self.wilcoxon_p)
            .build()
    }
}

/// `seed_summary`: the headline metrics of every `statistics` artifact of a sweep, one row per
/// sweep point (table `per_run`), and their mean, sd, min and max (table `summary`).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SeedSummary {}

/// Input role: the same stage at every sweep point.
pub const EACH: &str = "each";

impl Stage for SeedSummary {
    const KIND: &'static str = "seed_summary";
    const VERSION: u32 = 1;
    const USES_SEED: bool = false;
    const INPUTS: &'static [&'static str] = &[EACH];

    fn tables(&self) -> Vec<TableSpec> {
        vec![
            TableSpec::new("per_run", &["point", "metric"]),
            TableSpec::new("summary", &["metric"]),
        ]
    }
    fn run_unit(
        &self,
        ctx: &StageCtx,
        _unit: usize,
        _rng: &mut ChaCha8Rng,
    ) -> Result<Tables, StageError> {
        let arts = ctx.inputs(EACH)?;
        let (mut point, mut label, mut metric, mut value) = (vec![], vec![], vec![], vec![]);
        let mut by: BTreeMap<String, Vec<f64>> = BTreeMap::new();
        for (i, a) in arts.iter().enumerate() {
            let l = serde_json::to_string(a.sweep_point()).unwrap_or_default();
            for (k, v) in a.metrics() {
                point.push(i as u32);
                label.push(l.clone());
                metric.push(k.clone());
                value.push(*v);
                by.entry(k.clone()).or_default().push(*v);
            }
        }
        let per_run = TableBuilder::new()
            .column("point", point)
            .column("sweep_point", label)
            .column("metric", metric)
            .column("value", value)
            .build()?;
        let summary = summarize(TableBuilder::new(), &by)?;
        Ok(Tables::new()
            .with("per_run", per_run)
            .with("summary", summary))
    }
}

/// Columns `metric, n, mean, sd, min, max` of each metric's values (sd with n - 1).
fn summarize(
    t: TableBuilder,
    by: &BTreeMap<String, Vec<f64>>,
) -> Result<arrow_array::RecordBatch, crate::pipeline::table::TableError> {
    let stat = |f: &dyn Fn(&[f64]) -> f64| by.values().map(|v| f(v)).collect::<Vec<f64>>();
    let sd = |v: &[f64]| {
        let m = crate::stats::mean(v);
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() as f64 - 1.0).max(1.0)).sqrt()
    };
    t.column("metric", by.keys().cloned().collect::<Vec<_>>())
        .column("n", by.values().map(|v| v.len() as u32).collect::<Vec<_>>())
        .column("mean", stat(&|v| crate::stats::mean(v)))
        .column("sd", stat(&sd))
        .column(
            "min",
            stat(&|v| v.iter().copied().fold(f64::INFINITY, f64::min)),
        )
        .column(
            "max",
            stat(&|v| v.iter().copied().fold(f64::NEG_INFINITY, f64::max)),
        )
        .build()
}

/// `ablation_summary`: the headline metrics of a sweep whose points differ in a seed and in
/// one or more other settings (the ablation's variants): per variant (the sweep point without
/// `seed`), each metric's mean, sd, min and max across the seeds (table `summary`, one row per
/// variant and metric, variants in sweep order).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AblationSummary {}

impl Stage for AblationSummary {
    const KIND: &'static str = "ablation_summary";
    const VERSION: u32 = 1;
    const USES_SEED: bool = false;
    const INPUTS: &'static [&'static str] = &[EACH];

    fn tables(&self) -> Vec<TableSpec> {
        vec![TableSpec::new("summary", &["variant_index", "metric"])]
    }

    fn run_unit(&self, ctx: &StageCtx, _: usize, _: &mut ChaCha8Rng) -> Result<Tables, StageError> {
        let mut order: Vec<String> = Vec::new();
        let mut by: BTreeMap<String, BTreeMap<String, Vec<f64>>> = BTreeMap::new();
        for a in ctx.inputs(EACH)? {
            let mut point = a.sweep_point().clone();
            point.remove("seed");
            let variant = match point.len() {
                0 => "(none)".to_string(),
                1 => point.values().next().map(variant_label).unwrap_or_default(),
                _ => serde_json::to_string(&point).unwrap_or_default(),
            };
            if !order.contains(&variant) {
                order.push(variant.clone());
            }
            let m = by.entry(variant).or_default();
            for (k, v) in a.metrics() {
                m.entry(k.clone()).or_default().push(*v);
            }
        }
        let mut parts = Vec::new();
        for (i, variant) in order.iter().enumerate() {
            let metrics = &by[variant];
            let t = TableBuilder::new()
                .column("variant_index", vec![i as u32; metrics.len()])
                .column("variant", vec![variant.clone(); metrics.len()]);
            parts.push(summarize(t, metrics)?);
        }
        let summary = match parts.first() {
            Some(first) => arrow_select::concat::concat_batches(&first.schema(), &parts)
                .map_err(StageError::other)?,
            None => return Err(StageError::msg("ablation_summary has no inputs")),
        };
        Ok(Tables::new().with("summary", summary))
    }
}

/// A variant's value as a short label: a string as it is, anything else as compact JSON.
fn variant_label(v: &serde_json::Value) -> String {
    v.as_str().map_or_else(
        || serde_json::to_string(v).unwrap_or_default(),
        str::to_string,
    )
}
