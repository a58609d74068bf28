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
use std::time::Duration;

use super::UserError;
use crate::pipeline::gc::{self, GcError, Item};
use crate::pipeline::protocol::{self, LockMode, MAX_LOCK_WAIT_SECS};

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
    /// Wait up to SECS for runs and workers to release the store (default 0: a busy store is
    /// an error at once).
    #[arg(long, value_name = "SECS", default_value_t = 0.0)]
    pub wait: f64,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if !(0.0..=MAX_LOCK_WAIT_SECS).contains(&args.wait) {
        return Err(UserError(format!(
            "--wait {}: out of range; allowed: 0 ..= {MAX_LOCK_WAIT_SECS} seconds",
            args.wait
        ))
        .into());
    }
    let store = super::store::open(&args.store)?;
    super::store::check_knobs()?;
    // Alone on the store from before the records are read until the last removal (a dry run
    // removes nothing: it only keeps a gc out while it lists).
    let mode = if args.dry_run {
        LockMode::Shared
    } else {
        LockMode::Exclusive
    };
    let _lock = protocol::lock(&store, mode, Duration::from_secs_f64(args.wait))?;
    let garbage = match gc::find(&store, args.keep_last) {
        Err(GcError::UnreadableRecords(errs)) => {
            for e in &errs {
                errln!("error: unreadable run record: {e}");
            }
            anyhow::bail!("refusing to collect garbage while some run records are unreadable (they may reference artifacts)");
        }
        r => r?,
    };
    for w in &garbage.warnings {
        errln!("warning: {w}");
    }
    let verb = if args.dry_run {
        "would remove"
    } else {
        "removed"
    };
    let mut done: Vec<&Item> = Vec::new();
    let mut errors = 0usize;
    for item in &garbage.items {
        if args.dry_run {
            done.push(item);
            outln!("{verb} {item}");
            continue;
        }
        match gc::remove(&store, item) {
            Ok(true) => {
                outln!("{verb} {item}");
                done.push(item);
            }
            Ok(false) => {}
            Err(e) => {
                errors += 1;
                errln!("error: {item} not removed: {e}");
            }
        }
    }
    let count = |of: fn(&Item) -> bool| done.iter().filter(|i| of(i)).count();
    let bytes: u64 = done
        .iter()
        .map(|i| match i {
            Item::Artifact(_, b) => *b,
            _ => 0,
        })
        .sum();
    outln!(
        "{verb} {} artifact(s), {:.1} MB, {} run record(s), {} leftover temporary file(s) and {} stale claim(s); kept {} artifact(s) referenced by {} run(s) of {} invocation(s){}",
        count(|i| matches!(i, Item::Artifact(..))),
        bytes as f64 / 1e6,
        count(|i| matches!(i, Item::Record(_))),
        count(|i| matches!(i, Item::Leftover(_))),
        count(|i| matches!(i, Item::StaleClaim(_))),
        garbage.kept_artifacts,
        garbage.kept_runs,
        garbage.kept_invocations,
        if garbage.kept_claimed > 0 {
            format!(
                ", and {} artifact(s) that a live worker holds a claim on",
                garbage.kept_claimed
            )
        } else {
            String::new()
        }
    );
    if errors > 0 {
        anyhow::bail!(
            "{errors} item(s) could not be removed (listed above); the store is otherwise unchanged by them"
        );
    }
    Ok(ExitCode::SUCCESS)
}
