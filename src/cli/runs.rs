//! `mpcbo runs`: lists recorded runs (newest last).
use std::path::PathBuf;
use std::process::ExitCode;

use super::UserError;
use crate::pipeline::runs::{read_runs, RunRecord};
use crate::pipeline::status::{RunStatus, StageStatus};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Artifact store directory.
    #[arg(long, default_value = "artifacts")]
    pub store: PathBuf,
    /// Only the last N runs.
    #[arg(long, value_name = "N")]
    pub last: Option<usize>,
    /// Print the records as JSON (one array).
    #[arg(long)]
    pub json: bool,
    /// Only the runs of this invocation (its group id, e.g. 20261217T021352-bc23bf) or this
    /// run id. Repeatable.
    #[arg(long, value_name = "GROUP")]
    pub group: Vec<String>,
    /// Print a Markdown table of these metrics, one row per run (STAGE.METRIC, e.g.
    /// statistics.mean_improvement_pct; repeatable): what the docs quote, with its run ids.
    #[arg(long = "metric", value_name = "STAGE.METRIC")]
    pub metrics: Vec<String>,
}

/// `running` records whose process is gone (on this host) are shown as `interrupted`.
fn status(r: &RunRecord) -> &'static str {
    if r.status == RunStatus::Running && r.runner_alive() == Some(false) {
        "interrupted"
    } else {
        r.status.as_str()
    }
}

/// A Markdown table: run id, sweep point, then each `STAGE.METRIC` (`-` where a run lacks it).
fn metrics_table(runs: &[RunRecord], metrics: &[String]) -> anyhow::Result<String> {
    let mut cols = Vec::new();
    for m in metrics {
        let (stage, name) = m.split_once('.').ok_or_else(|| {
            UserError(format!(
                "--metric {m}: expected STAGE.METRIC, e.g. statistics.mean_improvement_pct"
            ))
        })?;
        cols.push((stage, name));
    }
    let mut out = format!("| run | sweep point | {} |\n|---|---|", metrics.join(" | "));
    out += &"---|".repeat(metrics.len());
    for r in runs {
        let point: Vec<String> = r
            .sweep_point
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect();
        let cells: Vec<String> = cols
            .iter()
            .map(|(stage, name)| {
                r.stage(stage)
                    .and_then(|s| s.metrics.get(*name))
                    .map_or("-".into(), |v| format_metric(*v))
            })
            .collect();
        out += &format!(
            "\n| `{}` | {} | {} |",
            r.run_id,
            point.join(" "),
            cells.join(" | ")
        );
    }
    Ok(out)
}

/// Whole numbers as integers, others to 3 significant decimals.
fn format_metric(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{v:.0}")
    } else {
        format!("{v:.3}")
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let store = super::store::open(&args.store)?;
    let (mut runs, errs) = read_runs(&store);
    for e in errs {
        errln!("warning: unreadable run record: {e}");
    }
    if !args.group.is_empty() {
        runs.retain(|r| args.group.iter().any(|g| g == &r.group || g == &r.run_id));
    }
    if let Some(n) = args.last {
        runs.drain(..runs.len().saturating_sub(n));
    }
    if !args.metrics.is_empty() {
        outln!("{}", metrics_table(&runs, &args.metrics)?);
        return Ok(ExitCode::SUCCESS);
    }
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&runs)?);
        return Ok(ExitCode::SUCCESS);
    }
    if runs.is_empty() {
        outln!("no runs recorded in {}", store.root().display());
        return Ok(ExitCode::SUCCESS);
    }
    outln!(
        "{:<29} {:<11} {:<24} {:>8}  {:<9}  target",
        "run",
        "status",
        "started",
        "seconds",
        "stages"
    );
    for r in &runs {
        let computed = r
            .stages
            .iter()
            .filter(|s| s.status == StageStatus::Computed)
            .count();
        let cached = r
            .stages
            .iter()
            .filter(|s| s.status == StageStatus::Cached)
            .count();
        let target = r.experiment.clone().unwrap_or_else(|| r.pipeline.clone());
        let point: Vec<String> = r
            .sweep_point
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect();
        outln!(
            "{:<29} {:<11} {:<24} {:>8.2}  {:<9}  {target}{}{}",
            r.run_id,
            status(r),
            r.started,
            r.duration_s,
            format!("{computed}c/{cached}k/{}", r.stages.len()),
            if point.is_empty() {
                String::new()
            } else {
                format!(" [{}]", point.join(" "))
            },
            if r.overrides.is_empty() {
                String::new()
            } else {
                format!(" --set {}", r.overrides.join(" "))
            },
        );
        for s in &r.stages {
            for (k, v) in &s.metrics {
                outln!("    {}.{k} = {v}", s.name);
            }
        }
    }
    outln!("(stages: c = computed, k = cached, of total)");
    Ok(ExitCode::SUCCESS)
}
