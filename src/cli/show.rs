//! `mpcbo show STAGE|KEY|PATH`: an artifact's manifest, the schema and first rows of its tables.
use std::path::PathBuf;
use std::process::ExitCode;

use super::UserError;
use crate::analysis::diff::read_entry;
use crate::analysis::format::{head_text, schema_text};
use crate::analysis::locate::{locate, Located};
use crate::pipeline::store::{read_parquet, Store};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A stage name, a stage key (prefix), a run id or a path to an artifact or a Parquet file.
    pub what: String,
    /// Artifact store directory.
    #[arg(long, default_value = "artifacts")]
    pub store: PathBuf,
    /// Rows to print per table.
    #[arg(long, default_value_t = 10)]
    pub rows: usize,
    /// Only this table.
    #[arg(long)]
    pub table: Option<String>,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let store = Store::new(&args.store);
    match locate(&store, &args.what).map_err(UserError)? {
        Located::Run(r) => {
            println!(
                "run {} ({}), started {}, {:.2} s",
                r.run_id,
                r.status.as_str(),
                r.started,
                r.duration_s
            );
            println!(
                "pipeline {}{}",
                r.pipeline,
                r.experiment
                    .as_ref()
                    .map_or(String::new(), |e| format!(", experiment {e}"))
            );
            if !r.overrides.is_empty() {
                println!("overrides: {}", r.overrides.join(" "));
            }
            println!("seed {}", r.seed);
            for s in &r.stages {
                println!(
                    "  {} ({} {}): {}, {} of {} units computed, {:.2} s",
                    s.name,
                    s.kind,
                    s.key.short(),
                    s.status,
                    s.units_computed,
                    s.units_total,
                    s.duration_s
                );
                for (k, v) in &s.metrics {
                    println!("      {k} = {v}");
                }
            }
            if let Some(e) = &r.error {
                println!("error: {e}");
            }
        }
        Located::Entry(dir) => {
            let m = read_entry(&dir).map_err(|e| UserError(e.to_string()))?;
            println!("artifact {}", dir.display());
            println!(
                "  stage {}  kind {} v{}  key {}",
                m.stage, m.kind, m.version, m.key
            );
            println!("  params {}", serde_json::to_string(&m.params)?);
            for (role, keys) in &m.inputs {
                let ks: Vec<&str> = keys.iter().map(|k| k.short()).collect();
                println!("  input {role}: {}", ks.join(", "));
            }
            println!(
                "  seed {}",
                m.seed.map_or("(not used)".to_string(), |s| s.to_string())
            );
            println!(
                "  created {} by {}, {} units",
                m.created, m.tool_version, m.num_units
            );
            println!(
                "  durations: wall {:.3} s, units {:.3} s, finalize {:.3} s",
                m.durations.wall_s, m.durations.units_s, m.durations.finalize_s
            );
            for (k, v) in &m.metrics {
                println!("  metric {k} = {v}");
            }
            for (name, info) in &m.tables {
                if args.table.as_ref().is_some_and(|t| t != name) {
                    continue;
                }
                let (batch, _) = read_parquet(&dir.join(&info.file))?;
                println!(
                    "table {name} ({}, {} rows, {} bytes, key columns [{}])",
                    info.file,
                    info.rows,
                    info.bytes,
                    info.key_columns.join(", ")
                );
                print!("{}", schema_text(&batch, "  "));
                print!("{}", head_text(&batch, args.rows, "  "));
            }
        }
        Located::Table(path) => {
            let (batch, kv) = read_parquet(&path).map_err(|e| UserError(e.to_string()))?;
            println!("table file {} ({} rows)", path.display(), batch.num_rows());
            for (k, v) in &kv {
                println!("  {k} = {v}");
            }
            print!("{}", schema_text(&batch, "  "));
            print!("{}", head_text(&batch, args.rows, "  "));
        }
    }
    Ok(ExitCode::SUCCESS)
}
