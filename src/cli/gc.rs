//! `mpcbo gc`: removes artifacts that no recorded run references (with `--keep-last N`, only
//! the last N runs count and older run records are removed too).
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::ExitCode;

use crate::pipeline::runs::{read_runs, run_path};
use crate::pipeline::store::{remove_tree, Store};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Artifact store directory.
    #[arg(long, default_value = "artifacts")]
    pub store: PathBuf,
    /// Keep only the artifacts of the last N runs (and drop older run records).
    #[arg(long, value_name = "N")]
    pub keep_last: Option<usize>,
    /// Print what would be removed, remove nothing.
    #[arg(long)]
    pub dry_run: bool,
}

fn dir_size(p: &std::path::Path) -> u64 {
    crate::pipeline::executor::entry_files(p)
        .iter()
        .filter_map(|f| f.metadata().ok())
        .map(|m| m.len())
        .sum()
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let store = Store::new(&args.store);
    let (runs, errs) = read_runs(&store);
    if !errs.is_empty() {
        for e in &errs {
            eprintln!("error: unreadable run record: {e}");
        }
        anyhow::bail!("refusing to collect garbage while some run records are unreadable (they may reference artifacts)");
    }
    let keep_from = args.keep_last.map_or(0, |n| runs.len().saturating_sub(n));
    let (old, kept) = runs.split_at(keep_from);
    let live: BTreeSet<(String, String)> = kept
        .iter()
        .flat_map(|r| r.stages.iter().map(|s| (s.name.clone(), s.key.to_string())))
        .collect();
    let verb = if args.dry_run {
        "would remove"
    } else {
        "removed"
    };
    let (mut n, mut bytes, mut kept_n) = (0, 0u64, 0);
    for e in store.list_entries()? {
        if live.contains(&(e.stage.clone(), e.key.to_string())) {
            kept_n += 1;
            continue;
        }
        let size = dir_size(&e.dir);
        println!("{verb} {}/{}", e.stage, e.key.short());
        if !args.dry_run {
            remove_tree(&e.dir)?;
        }
        n += 1;
        bytes += size;
    }
    for r in old {
        println!("{verb} run record {}", r.run_id);
        if !args.dry_run {
            std::fs::remove_file(run_path(&store, &r.run_id))?;
        }
    }
    println!(
        "{verb} {n} artifact(s), {:.1} MB, and {} run record(s); kept {kept_n} artifact(s) referenced by {} run(s)",
        bytes as f64 / 1e6,
        old.len(),
        kept.len()
    );
    Ok(ExitCode::SUCCESS)
}
