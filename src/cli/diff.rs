//! `mpcbo diff A B`: compares two runs, two artifacts (stage keys, stage names or paths) or two
//! Parquet tables: config, stage keys, metrics and row-level table differences.
use std::path::PathBuf;
use std::process::ExitCode;

use super::UserError;
use crate::analysis::diff::{self, DiffOptions};
use crate::analysis::locate::{locate, Located};
use crate::pipeline::store::read_parquet_file;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// First run id, stage key, stage name or path.
    pub a: String,
    /// Second run id, stage key, stage name or path.
    pub b: String,
    /// Artifact store directory.
    #[arg(long, default_value = "artifacts")]
    pub store: PathBuf,
    /// Absolute tolerance for float cells.
    #[arg(long, default_value_t = 0.0)]
    pub atol: f64,
    /// Relative tolerance for float cells.
    #[arg(long, default_value_t = 0.0)]
    pub rtol: f64,
    /// Examples listed per difference.
    #[arg(long, default_value_t = 5)]
    pub examples: usize,
    /// Machine-readable output.
    #[arg(long)]
    pub json: bool,
    /// Exit with 1 if anything differs (like `git diff --exit-code`).
    #[arg(long)]
    pub exit_code: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if !(args.atol >= 0.0 && args.rtol >= 0.0) {
        return Err(UserError("--atol and --rtol must be >= 0".into()).into());
    }
    let store = super::show::store_for(&args.store, &[&args.a, &args.b])?;
    let opts = DiffOptions {
        atol: args.atol,
        rtol: args.rtol,
        max_examples: args.examples,
    };
    let a = locate(&store, &args.a).map_err(UserError)?;
    let b = locate(&store, &args.b).map_err(UserError)?;
    let user = |e: crate::pipeline::store::StoreError| UserError(e.to_string());
    let mut unreadable: Vec<String> = Vec::new();
    let (text, json, same) = match (a, b) {
        (Located::Run(x), Located::Run(y)) => {
            let d = diff::diff_runs(&x, &y, &store, &opts);
            unreadable = d.not_compared.clone();
            let same = d.config.is_empty()
                && d.stages.is_empty()
                && d.artifacts.iter().all(|a| a.identical())
                && d.metrics.iter().all(|m| m.a == m.b);
            (diff::render_run(&d), serde_json::to_value(&d)?, same)
        }
        (Located::Entry(x), Located::Entry(y)) => {
            let d = diff::diff_artifacts(&x, &y, &opts).map_err(user)?;
            let mut s = String::new();
            diff::render_artifact(&d, &mut s);
            let same = d.identical();
            (s, serde_json::to_value(&d)?, same)
        }
        (Located::Table(x), Located::Table(y)) => {
            let (ta, kva) = read_parquet_file(&x).map_err(user)?;
            let (tb, _) = read_parquet_file(&y).map_err(user)?;
            let keys: Vec<String> =
                kva.get(&crate::pipeline::identity::current().meta("key_columns")).and_then(|k| serde_json::from_str(k).ok()).unwrap_or_default();
            let name = kva.get(&crate::pipeline::identity::current().meta("table")).cloned().unwrap_or_else(|| x.display().to_string());
            let d = diff::diff_tables(&name, &ta, &tb, &keys, &opts);
            let mut s = String::new();
            diff::render_table(&d, &mut s);
            let same = d.identical;
            (s, serde_json::to_value(&d)?, same)
        }
        _ => {
            return Err(UserError(format!(
                "`{}` and `{}` are of different sorts (compare two runs, two artifacts or two table files)",
                args.a, args.b
            ))
            .into())
        }
    };
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        out!("{text}");
    }
    // An artifact that could not be read (damaged, misplaced, removed) is never passed over
    // silently: its error is printed above and the exit code says so.
    if !unreadable.is_empty() {
        for u in &unreadable {
            errln!("error: not compared: {u}");
        }
        return Ok(ExitCode::from(1));
    }
    Ok(if args.exit_code && !same {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}
