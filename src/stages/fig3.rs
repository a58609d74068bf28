//! `fig3_comparison`: the per-run improvement of the candidate over the baseline (SPEC sec.
//! 7.5) next to the paper's Fig. 3 (`crate::stats::paper_fig3`): mean, median, the share at
//! or above +24 %, the 95th percentile, the 1-Wasserstein distance and the Kolmogorov-Smirnov
//! statistic to the paper's histogram, and our histogram on the paper's bins.
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::statistics::{paired, read_runs, EVALUATION};
use crate::pipeline::table::{col_f64, col_str, TableBuilder, TableSpec, Tables};
use crate::pipeline::{Metrics, ParamError, Stage, StageCtx, StageError};
use crate::stats::paper_fig3::{compare, paper_bins};

/// `fig3_comparison` params.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Fig3Comparison {
    /// The strategy of the paper. Default `bayopt`.
    pub candidate: String,
    /// The strategy it is compared with. Default `svo`.
    pub baseline: String,
}

impl Default for Fig3Comparison {
    fn default() -> Self {
        Fig3Comparison {
            candidate: "bayopt".into(),
            baseline: "svo".into(),
        }
    }
}

impl Stage for Fig3Comparison {
    const KIND: &'static str = "fig3_comparison";
    const VERSION: u32 = 1;
    const USES_SEED: bool = false;
    const INPUTS: &'static [&'static str] = &[EVALUATION];

    fn validate(&self) -> Result<(), ParamError> {
        if self.candidate == self.baseline {
            return Err(ParamError::new("candidate", "must differ from baseline"));
        }
        Ok(())
    }

    fn tables(&self) -> Vec<TableSpec> {
        vec![
            TableSpec::new("comparison", &["metric"]),
            TableSpec::new("histogram", &["bin"]),
        ]
    }

    fn run_unit(&self, ctx: &StageCtx, _: usize, _: &mut ChaCha8Rng) -> Result<Tables, StageError> {
        let by = read_runs(ctx)?;
        let get = |name: &str| {
            by.get(name).ok_or_else(|| {
                StageError::msg(format!(
                    "strategy `{name}` not in the evaluation (strategies: {:?})",
                    by.keys()
                ))
            })
        };
        let (cand, base) = (get(&self.candidate)?, get(&self.baseline)?);
        let p = paired(cand, base);
        let c = compare(&p.improvement);
        let safe = |col: &super::statistics::Column| {
            col.values()
                .filter(|v| matches!(v, Some((true, _))))
                .count() as f64
        };
        let lower_pct = 100.0 * p.s_lower as f64 / p.both_safe.max(1) as f64;
        let rows: [(&str, f64, Option<f64>); 10] = [
            ("runs_both_safe", c.ours.n, Some(c.paper.n)),
            ("mean_improvement_pct", c.ours.mean, Some(c.paper.mean)),
            (
                "median_improvement_pct",
                c.ours.median,
                Some(c.paper.median),
            ),
            (
                "share_at_or_above_24_pct",
                100.0 * c.ours.share_upper,
                Some(100.0 * c.paper.share_upper),
            ),
            ("p95_improvement_pct", c.ours.p95, Some(c.paper.p95)),
            ("wasserstein1_to_paper", c.wasserstein1, None),
            ("ks_to_paper", c.ks, None),
            ("lower_cost_pct", lower_pct, Some(79.0)),
            ("safe_candidate", safe(cand), Some(4983.0)),
            ("safe_baseline", safe(base), Some(4981.0)),
        ];
        let comparison = TableBuilder::new()
            .column(
                "metric",
                rows.iter().map(|r| r.0.to_string()).collect::<Vec<_>>(),
            )
            .column("ours", rows.iter().map(|r| r.1).collect::<Vec<_>>())
            .column("paper", rows.iter().map(|r| r.2).collect::<Vec<_>>())
            .build()?;
        let bins = paper_bins();
        let mut ours = vec![0u32; bins.len()];
        let (mut below, mut above) = (0u32, 0u32);
        for &x in &p.improvement {
            match bins.iter().position(|b| x >= b.lo && x < b.hi) {
                Some(i) => ours[i] += 1,
                None if x < bins[0].lo => below += 1,
                None => above += 1,
            }
        }
        let histogram = TableBuilder::new()
            .column("bin", (0..bins.len() as u32).collect::<Vec<_>>())
            .column("lo", bins.iter().map(|b| b.lo).collect::<Vec<_>>())
            .column("hi", bins.iter().map(|b| b.hi).collect::<Vec<_>>())
            .column("paper", bins.iter().map(|b| b.count).collect::<Vec<_>>())
            .column("ours", ours)
            .column("ours_below_range", vec![below; bins.len()])
            .column("ours_above_range", vec![above; bins.len()])
            .build()?;
        Ok(Tables::new()
            .with("comparison", comparison)
            .with("histogram", histogram))
    }

    fn finalize(&self, _: &StageCtx, units: Vec<Tables>) -> Result<(Tables, Metrics), StageError> {
        let t = super::common::single_unit(Self::KIND, units)?;
        let mut m = Metrics::new();
        let c = t
            .get("comparison")
            .ok_or_else(|| StageError::msg("missing comparison"))?;
        let (names, ours) = (col_str(c, "metric")?, col_f64(c, "ours")?);
        for i in 0..c.num_rows() {
            m.insert(names.value(i).to_string(), ours.value(i));
        }
        Ok((t, m))
    }
}
