//! `mpcbo gc`: removes artifacts that no recorded run references (with `--keep-last N`, only
//! the last N runs count and older run records are removed too), and what killed processes
//! left behind: half-written temporaries, trees being deleted, stale claims.
//!
//! A run of an experiment (every sweep point and its aggregate: one `mpcbo run`, one run
//! group) counts as one run for `--keep-last`. An artifact is kept if a kept run names it, or
//! if a kept artifact was computed from it (its inputs, followed through the manifests and
//! stage records), so no kept run ever loses an input.
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use crate::pipeline::claim::Claims;
use crate::pipeline::hash::Key;
use crate::pipeline::runs::{read_runs, run_path, RunRecord, RunStatus};
use crate::pipeline::store::{
    is_stale_temporary, read_json, remove_tree, EntryRef, Manifest, StageRecord, Store,
};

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

fn dir_size(p: &Path) -> u64 {
    crate::pipeline::executor::entry_files(p)
        .iter()
        .filter_map(|f| f.metadata().ok())
        .map(|m| m.len())
        .sum()
}

/// A `running` record whose process is alive on this host (a run in progress: never dropped).
fn in_progress(r: &RunRecord) -> bool {
    r.status == RunStatus::Running
        && (!Path::new("/proc/self").exists() || Path::new(&format!("/proc/{}", r.pid)).exists())
}

/// The runs grouped by invocation (`group`), oldest group first (by its first start).
fn groups(runs: &[RunRecord]) -> Vec<Vec<&RunRecord>> {
    let mut by: BTreeMap<&str, Vec<&RunRecord>> = BTreeMap::new();
    for r in runs {
        let g = if r.group.is_empty() {
            &r.run_id
        } else {
            &r.group
        };
        by.entry(g.as_str()).or_default().push(r);
    }
    let mut v: Vec<Vec<&RunRecord>> = by.into_values().collect();
    v.sort_by(|a, b| {
        let first = |g: &Vec<&RunRecord>| g.iter().map(|r| r.started.clone()).min();
        first(a).cmp(&first(b))
    });
    v
}

/// Keys of what an entry was computed from (its manifest, else its stage record).
fn input_keys(dir: &Path) -> Vec<Key> {
    if let Ok(m) = read_json::<Manifest>(&dir.join("manifest.json")) {
        return m.inputs.into_values().flatten().collect();
    }
    if let Ok(r) = read_json::<StageRecord>(&dir.join("stage.json")) {
        return r.inputs.into_values().flatten().map(|l| l.key).collect();
    }
    Vec::new()
}

/// Every key `live` names, closed under "is an input of".
fn close_over_inputs(entries: &[EntryRef], mut live: BTreeSet<Key>) -> BTreeSet<Key> {
    let mut todo: Vec<Key> = live.iter().cloned().collect();
    while let Some(k) = todo.pop() {
        for e in entries.iter().filter(|e| e.key == k) {
            for i in input_keys(&e.dir) {
                if live.insert(i.clone()) {
                    todo.push(i);
                }
            }
        }
    }
    live
}

/// Stale temporaries and trash anywhere in the store, and stale claims.
fn leftovers(store: &Store) -> (Vec<PathBuf>, Vec<PathBuf>) {
    let (mut temps, mut claims) = (Vec::new(), Vec::new());
    fn scan(d: &Path, depth: usize, temps: &mut Vec<PathBuf>, claims: &mut Vec<PathBuf>) {
        let Ok(rd) = std::fs::read_dir(d) else { return };
        for e in rd.filter_map(Result::ok) {
            let p = e.path();
            let name = e.file_name().to_string_lossy().to_string();
            if is_stale_temporary(&p) {
                temps.push(p);
            } else if name.ends_with(".claim") {
                claims.push(p);
            } else if depth > 0 && !name.starts_with('.') && e.file_type().is_ok_and(|t| t.is_dir())
            {
                scan(&p, depth - 1, temps, claims);
            }
        }
    }
    // root / stage / key / units
    scan(store.root(), 3, &mut temps, &mut claims);
    (temps, claims)
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let store = Store::new(&args.store);
    let (runs, errs) = read_runs(&store);
    if !errs.is_empty() {
        for e in &errs {
            errln!("error: unreadable run record: {e}");
        }
        anyhow::bail!("refusing to collect garbage while some run records are unreadable (they may reference artifacts)");
    }
    let groups = groups(&runs);
    let keep_from = args.keep_last.map_or(0, |n| groups.len().saturating_sub(n));
    let (old, kept): (Vec<&RunRecord>, Vec<&RunRecord>) = {
        let (o, k) = groups.split_at(keep_from);
        let mut old: Vec<&RunRecord> = o.iter().flatten().copied().collect();
        let mut kept: Vec<&RunRecord> = k.iter().flatten().copied().collect();
        // A run in progress keeps its record and artifacts, however old its group.
        kept.extend(old.iter().copied().filter(|r| in_progress(r)));
        old.retain(|r| !in_progress(r));
        (old, kept)
    };
    let entries = store.list_entries()?;
    let live = close_over_inputs(
        &entries,
        kept.iter()
            .flat_map(|r| r.stages.iter().map(|s| s.key.clone()))
            .collect(),
    );
    let verb = if args.dry_run {
        "would remove"
    } else {
        "removed"
    };
    let (mut n, mut bytes, mut kept_n) = (0, 0u64, 0);
    for e in &entries {
        if live.contains(&e.key) {
            kept_n += 1;
            continue;
        }
        let size = dir_size(&e.dir);
        outln!("{verb} {}/{}", e.stage, e.key.short());
        if !args.dry_run {
            remove_tree(&e.dir)?;
        }
        n += 1;
        bytes += size;
    }
    for r in &old {
        outln!("{verb} run record {}", r.run_id);
        if !args.dry_run {
            std::fs::remove_file(run_path(&store, &r.run_id))?;
        }
    }
    let (temps, claim_files) = leftovers(&store);
    let claims = Claims::new();
    let mut n_claims = 0;
    for c in &claim_files {
        if claims.is_stale(c) {
            n_claims += 1;
            outln!("{verb} stale claim {}", c.display());
            if !args.dry_run {
                let _ = claims.reap_if_stale(c);
            }
        }
    }
    for t in &temps {
        outln!("{verb} leftover {}", t.display());
        if !args.dry_run {
            let _ = if t.is_dir() {
                std::fs::remove_dir_all(t)
            } else {
                std::fs::remove_file(t)
            };
        }
    }
    let n_groups = groups.len().saturating_sub(keep_from);
    outln!(
        "{verb} {n} artifact(s), {:.1} MB, {} run record(s), {} leftover temporary file(s) and {n_claims} stale claim(s); kept {kept_n} artifact(s) referenced by {} run(s) of {n_groups} invocation(s)",
        bytes as f64 / 1e6,
        old.len(),
        temps.len(),
        kept.len()
    );
    Ok(ExitCode::SUCCESS)
}
