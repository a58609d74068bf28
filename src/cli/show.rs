//! `mpcbo show STAGE|KEY|PATH`: an artifact's manifest, the schema and first rows of its tables.
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use super::UserError;
use crate::analysis::format::{head_text, schema_text};
use crate::analysis::locate::{locate, Located};
use crate::pipeline::runs::RunRecord;
use crate::pipeline::store::{read_parquet_file, Artifact, Store};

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
    let store = store_for(&args.store, &[&args.what])?;
    match locate(&store, &args.what).map_err(UserError)? {
        Located::Run(r) => show_run(&args, &r)?,
        Located::Entry(dir) => show_artifact(&args, &dir)?,
        Located::Table(path) => show_table_file(&args, &path)?,
    }
    Ok(ExitCode::SUCCESS)
}

/// The store for names on the command line: refused without its marker, unless every name
/// is a path to an existing file or directory (read on its own, verified by its records).
pub(crate) fn store_for(root: &Path, names: &[&str]) -> anyhow::Result<Store> {
    if names.iter().all(|n| Path::new(n).exists()) {
        return Ok(Store::new(root));
    }
    super::store::open(root)
}

/// A run record: its stages, metrics and error.
fn show_run(args: &Args, r: &RunRecord) -> anyhow::Result<()> {
    if let Some(t) = &args.table {
        return Err(UserError(format!(
            "--table {t}: `{}` is a run; --table selects a table of an artifact",
            args.what
        ))
        .into());
    }
    outln!(
        "run {} ({}), started {}, {:.2} s",
        r.run_id,
        r.status.as_str(),
        r.started,
        r.duration_s
    );
    outln!(
        "pipeline {}{}",
        r.pipeline,
        r.experiment
            .as_ref()
            .map_or(String::new(), |e| format!(", experiment {e}"))
    );
    if !r.overrides.is_empty() {
        outln!("overrides: {}", r.overrides.join(" "));
    }
    outln!("seed {}", r.seed);
    for s in &r.stages {
        outln!(
            "  {} ({} {}): {}, {} of {} units computed, {:.2} s",
            s.name,
            s.kind,
            s.key.short(),
            s.status.as_str(),
            s.units_computed,
            s.units_total,
            s.duration_s
        );
        for (k, v) in &s.metrics {
            outln!("      {k} = {v}");
        }
    }
    if let Some(e) = &r.error {
        outln!("error: {e}");
    }
    Ok(())
}

/// An artifact: its manifest, then each table's schema and first rows.
fn show_artifact(args: &Args, dir: &Path) -> anyhow::Result<()> {
    let art = Artifact::open(dir, true).map_err(|e| UserError(e.to_string()))?;
    let m = &art.manifest;
    if let Some(t) = args.table.as_ref().filter(|t| !m.tables.contains_key(*t)) {
        return Err(UserError(format!(
            "--table {t}: artifact {}/{} has no such table (tables: {})",
            m.stage,
            m.key.short(),
            m.tables.keys().cloned().collect::<Vec<_>>().join(", ")
        ))
        .into());
    }
    outln!("artifact {}", dir.display());
    outln!(
        "  stage {}  kind {} v{}  key {}",
        m.stage,
        m.kind,
        m.version,
        m.key
    );
    outln!("  params {}", serde_json::to_string(&m.params)?);
    for (role, keys) in &m.inputs {
        let ks: Vec<&str> = keys.iter().map(|k| k.short()).collect();
        outln!("  input {role}: {}", ks.join(", "));
    }
    outln!(
        "  seed {}",
        m.seed.map_or("(not used)".to_string(), |s| s.to_string())
    );
    outln!(
        "  created {} by {}, {} units",
        m.created,
        m.tool_version,
        m.num_units
    );
    outln!(
        "  durations: wall {:.3} s, units {:.3} s, finalize {:.3} s",
        m.durations.wall_s,
        m.durations.units_s,
        m.durations.finalize_s
    );
    for (k, v) in &m.metrics {
        outln!("  metric {k} = {v}");
    }
    for (name, info) in &m.tables {
        if args.table.as_ref().is_some_and(|t| t != name) {
            continue;
        }
        let batch = art.table(name)?;
        outln!(
            "table {name} ({}, {} rows, {} bytes, key columns [{}])",
            info.file,
            info.rows,
            info.bytes,
            info.key_columns.join(", ")
        );
        out!("{}", schema_text(&batch, "  "));
        out!("{}", head_text(&batch, args.rows, "  "));
    }
    Ok(())
}

/// One Parquet file: its key-value metadata, schema and first rows.
fn show_table_file(args: &Args, path: &Path) -> anyhow::Result<()> {
    let (batch, kv) = read_parquet_file(path).map_err(|e| UserError(e.to_string()))?;
    if let Some(t) = &args.table {
        let name = kv.get(&crate::pipeline::identity::current().meta("table"));
        if name != Some(t) {
            return Err(UserError(format!(
                "--table {t}: {} is table {}",
                path.display(),
                name.map_or("(unnamed)".to_string(), |n| format!("`{n}`"))
            ))
            .into());
        }
    }
    outln!("table file {} ({} rows)", path.display(), batch.num_rows());
    for (k, v) in &kv {
        outln!("  {k} = {v}");
    }
    out!("{}", schema_text(&batch, "  "));
    out!("{}", head_text(&batch, args.rows, "  "));
    Ok(())
}
