//! `mpcbo runs`: lists recorded runs (newest last).
use std::path::PathBuf;
use std::process::ExitCode;

use crate::pipeline::runs::{read_runs, RunRecord, RunStatus};
use crate::pipeline::store::Store;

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
}

/// `running` records whose process is gone (on this host) are shown as `interrupted`.
fn status(r: &RunRecord) -> &'static str {
    if r.status == RunStatus::Running
        && std::path::Path::new("/proc/self").exists()
        && !std::path::Path::new(&format!("/proc/{}", r.pid)).exists()
    {
        "interrupted"
    } else {
        r.status.as_str()
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let store = Store::new(&args.store);
    let (mut runs, errs) = read_runs(&store);
    for e in errs {
        errln!("warning: unreadable run record: {e}");
    }
    if let Some(n) = args.last {
        runs.drain(..runs.len().saturating_sub(n));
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
        let computed = r.stages.iter().filter(|s| s.status == "computed").count();
        let cached = r.stages.iter().filter(|s| s.status == "cached").count();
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
