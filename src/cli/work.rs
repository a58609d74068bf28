//! `mpcbo work --store DIR --stage-key KEY --units A..B`: computes units of a stage that an
//! earlier `mpcbo run` planned into a shared store, then exits. It is what a Slurm array task
//! (or any other engine) runs: safe to run many at once and to re-run (stored units are
//! skipped, claims are atomic, stale claims of dead workers expire).
use std::ops::Range;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use super::UserError;
use crate::pipeline::executor::{self, ExecError, ExecOptions, Observer, UnitsReport};
use crate::pipeline::hash::Key;
use crate::pipeline::slurm::{format_ranges, parse_ranges};
use crate::pipeline::store::{self, StageRecord, Store};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Artifact store directory (shared by every worker).
    #[arg(long, default_value = "artifacts")]
    pub store: PathBuf,
    /// Key of the planned stage: the full key or a unique prefix (see `mpcbo run --dry-run`).
    #[arg(long = "stage-key", value_name = "KEY")]
    pub stage_key: String,
    /// Units to compute: A..B (B excluded), A..=B or N, comma-separated, e.g. 0..4,9
    /// (default: every unit of the stage).
    #[arg(long, value_name = "RANGES")]
    pub units: Option<String>,
    /// Worker threads (default: all cores).
    #[arg(long, short = 'j')]
    pub jobs: Option<usize>,
    /// Keep computing the other units after one fails.
    #[arg(long)]
    pub keep_going: bool,
    /// Print only errors.
    #[arg(long, short = 'q')]
    pub quiet: bool,
}

fn user(e: impl std::fmt::Display) -> anyhow::Error {
    UserError(e.to_string()).into()
}

/// Log lines for batch logs (stderr): one per unit and per warning.
struct Log {
    quiet: bool,
}
impl Observer for Log {
    fn unit_done(&self, _stage: &str, unit: usize) {
        if !self.quiet {
            errln!("unit {unit} done");
        }
    }
    fn warn(&self, stage: &str, message: &str) {
        errln!("warning: {stage}: {message}");
    }
    fn waiting_for(&self, stage: &str, holders: &[crate::pipeline::claim::ClaimHolder]) {
        if !self.quiet {
            errln!("{}", super::run::waiting_line(stage, holders));
        }
    }
}

/// The planned stage whose key is `prefix` (or starts with it).
fn find_planned(store: &Store, prefix: &str) -> anyhow::Result<(Key, StageRecord)> {
    let p = prefix.trim();
    if p.is_empty()
        || !p
            .bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
    {
        return Err(user(format!(
            "--stage-key {prefix:?}: a key is 64 lowercase hex digits (or a unique prefix of one)"
        )));
    }
    if !store.root().is_dir() {
        return Err(user(format!(
            "--store {}: no such directory",
            store.root().display()
        )));
    }
    let found: Vec<_> = store
        .find_key(p)?
        .into_iter()
        .filter(|e| e.dir.join("stage.json").exists())
        .collect();
    match found.as_slice() {
        [] => Err(user(format!(
            "--stage-key {p}: {} in store {}",
            ExecError::NotPlanned(p.to_string()),
            store.root().display()
        ))),
        [one] => {
            let rec: StageRecord = store::read_json_checked(&one.dir.join("stage.json"))?;
            Ok((one.key.clone(), rec))
        }
        many => Err(user(format!(
            "--stage-key {p}: ambiguous, matches {} planned stages ({}); give more digits",
            many.len(),
            many.iter()
                .map(|e| format!("{} {}", e.stage, e.key.short()))
                .collect::<Vec<_>>()
                .join(", ")
        ))),
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    super::store::check_jobs("--jobs", args.jobs)?;
    super::store::check_knobs()?;
    let store = super::store::open(&args.store)?;
    // Held until every unit is stored: gc waits for it (docs/pipelines.md, the store protocol).
    let _lock = super::store::shared_lock(&store)?;
    let (key, rec) = find_planned(&store, &args.stage_key)?;
    let n = rec.num_units;
    let ranges: Vec<Range<usize>> = match &args.units {
        None => std::iter::once(0..n).collect(),
        Some(s) => parse_ranges(s).map_err(|e| user(format!("--units {s}: {e}")))?,
    };
    for r in &ranges {
        if r.end > n {
            return Err(user(format!(
                "--units {}: stage `{}` (key {}) has {n} units; allowed: A..B with 0 <= A < B <= {n}",
                format_ranges(std::slice::from_ref(r)),
                rec.stage,
                key.short()
            )));
        }
    }
    let opts = ExecOptions {
        jobs: args
            .jobs
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
        keep_going: args.keep_going,
    };
    let registry = crate::stages::registry();
    let obs: Arc<dyn Observer> = Arc::new(Log { quiet: args.quiet });
    let mut total = UnitsReport::default();
    for r in &ranges {
        let rep = match executor::work(&store, &registry, &key, r.clone(), &opts, &obs) {
            Ok(rep) => rep,
            Err(e @ ExecError::NotPlanned(_)) => return Err(user(e)),
            Err(e) => return Err(anyhow::Error::new(e).context(format!("work {}", rec.stage))),
        };
        total.computed += rep.computed;
        total.reused += rep.reused;
        total.skipped += rep.skipped;
        total.failed.extend(rep.failed);
        total.repaired.extend(rep.repaired);
        if !total.failed.is_empty() && !args.keep_going {
            break;
        }
    }
    if !args.quiet {
        outln!(
            "work {} ({} {}) units {}: {} computed, {} already stored, {} failed",
            rec.stage,
            rec.material.kind,
            key.short(),
            format_ranges(&ranges),
            total.computed,
            total.reused,
            total.failed.len()
        );
    }
    if total.failed.is_empty() {
        // Never a success for units that are not in the store at the end (removed meanwhile,
        // e.g. by a gc on a file system without working locks).
        let entry = store.entry_dir(&rec.stage, &key);
        let missing: Vec<usize> = ranges
            .iter()
            .flat_map(|r| r.clone())
            .filter(|&u| !store::unit_dir(&entry, u).join("unit.json").exists())
            .collect();
        let plan_gone = !entry.join("stage.json").exists();
        if (missing.is_empty() || entry.join("manifest.json").exists()) && !plan_gone {
            return Ok(ExitCode::SUCCESS);
        }
        errln!(
            "error: {} ({} {}): {}{} vanished from the store while this worker ran (was a gc run without working locks?); run the work again",
            rec.stage,
            rec.material.kind,
            key.short(),
            if plan_gone { "the stage's plan (stage.json) and " } else { "" },
            format!("{} of its units", missing.len())
        );
        return Ok(ExitCode::from(1));
    }
    for (u, e) in &total.failed {
        errln!("error: {} unit {u}: {e}", rec.stage);
    }
    errln!(
        "error: {} of the units failed; the {} stored units are kept",
        total.failed.len(),
        total.computed + total.reused
    );
    Ok(ExitCode::from(1))
}
