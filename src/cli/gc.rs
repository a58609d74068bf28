//! `mpcbo gc`: removes artifacts that no recorded run references (with `--keep-last N`, only
//! the last N runs count and older run records are removed too), and what killed processes
//! left behind: half-written temporaries, trees being deleted, stale claims.
//!
//! A run of an experiment (every sweep point and its aggregate: one `mpcbo run`, one run
//! group) counts as one run for `--keep-last`. An artifact is kept if a kept run names it, or
//! if a kept artifact was computed from it (its inputs, followed through the manifests and
//! stage records), so no kept run ever loses an input.
use std::path::PathBuf;
use std::process::ExitCode;

use crate::pipeline::gc::{self, GcError, Item};
use crate::pipeline::store::Store;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Artifact store directory.
    #[arg(long, default_value = "artifacts")]
    pub store: PathBuf,
    /// Keep only the artifacts of the last N runs (a sweep with its aggregate is one run) and
    /// drop older run records.
    #[arg(long, value_name = "N")]
    pub keep_last: Option<usize>,
    /// Print what would be removed, remove nothing.
    #[arg(long)]
    pub dry_run: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let store = Store::new(&args.store);
    let garbage = match gc::find(&store, args.keep_last) {
        Err(GcError::UnreadableRecords(errs)) => {
            for e in &errs {
                errln!("error: unreadable run record: {e}");
            }
            anyhow::bail!("refusing to collect garbage while some run records are unreadable (they may reference artifacts)");
        }
        r => r?,
    };
    let verb = if args.dry_run {
        "would remove"
    } else {
        "removed"
    };
    for item in &garbage.items {
        outln!("{verb} {item}");
        if !args.dry_run {
            gc::remove(&store, item)?;
        }
    }
    outln!(
        "{verb} {} artifact(s), {:.1} MB, {} run record(s), {} leftover temporary file(s) and {} stale claim(s); kept {} artifact(s) referenced by {} run(s) of {} invocation(s)",
        garbage.count(|i| matches!(i, Item::Artifact(..))),
        garbage.artifact_bytes() as f64 / 1e6,
        garbage.count(|i| matches!(i, Item::Record(_))),
        garbage.count(|i| matches!(i, Item::Leftover(_))),
        garbage.count(|i| matches!(i, Item::StaleClaim(_))),
        garbage.kept_artifacts,
        garbage.kept_runs,
        garbage.kept_invocations
    );
    Ok(ExitCode::SUCCESS)
}
