//! Garbage collection of a store: finds the artifacts that no recorded run references (with `--keep-last N`, only
//! the last N runs count and older run records are removed too), and what killed processes
//! left behind: half-written temporaries, trees being deleted, stale claims.
//!
//! A run of an experiment (every sweep point and its aggregate: one invocation, one run
//! group) counts as one run for `--keep-last`. An artifact is kept if a kept run names it, or
//! if a kept artifact was computed from it (its inputs, followed through the manifests and
//! stage records), so no kept run ever loses an input.
use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};

use super::claim::Claims;
use super::hash::Key;
use super::runs::{read_runs, run_path, RunRecord};
use super::status::RunStatus;
use super::store::{
    is_stale_temporary, read_json, remove_tree, EntryRef, Manifest, StageRecord, Store, StoreError,
};

/// Why garbage cannot be collected.
#[derive(Debug, thiserror::Error)]
pub enum GcError {
    /// Some run records are unreadable: they may reference artifacts, so nothing is removed.
    #[error("refusing to collect garbage while {} run record(s) are unreadable (they may reference artifacts): {}", .0.len(), .0.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("; "))]
    UnreadableRecords(Vec<StoreError>),
    /// Listing or removing failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Removing a file failed.
    #[error("removing {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

/// One thing to remove.
#[derive(Clone, Debug, PartialEq)]
pub enum Item {
    /// An artifact (entry directory) that no kept run needs, with its size in bytes.
    Artifact(EntryRef, u64),
    /// The record of a run older than `--keep-last`.
    Record(String),
    /// A claim whose holder is gone.
    StaleClaim(PathBuf),
    /// A half-written temporary or a tree being deleted, left by a dead process.
    Leftover(PathBuf),
}

impl fmt::Display for Item {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Item::Artifact(e, _) => write!(f, "{}/{}", e.stage, e.key.short()),
            Item::Record(id) => write!(f, "run record {id}"),
            Item::StaleClaim(p) => write!(f, "stale claim {}", p.display()),
            Item::Leftover(p) => write!(f, "leftover {}", p.display()),
        }
    }
}

/// What [`find`] found.
#[derive(Clone, Debug, Default)]
pub struct Garbage {
    /// What to remove, artifacts first.
    pub items: Vec<Item>,
    /// Artifacts kept (referenced by a kept run, or an input of one that is).
    pub kept_artifacts: usize,
    /// Run records kept.
    pub kept_runs: usize,
    /// Invocations (run groups) kept.
    pub kept_invocations: usize,
}

impl Garbage {
    /// Bytes of the artifacts to remove.
    pub fn artifact_bytes(&self) -> u64 {
        self.items
            .iter()
            .map(|i| match i {
                Item::Artifact(_, b) => *b,
                _ => 0,
            })
            .sum()
    }
    /// How many items of the kind `of` picks.
    pub fn count(&self, of: fn(&Item) -> bool) -> usize {
        self.items.iter().filter(|i| of(i)).count()
    }
}

/// Finds what to remove: with `keep_last = Some(n)`, only the last `n` invocations' runs
/// (and runs in progress) keep their artifacts and records.
pub fn find(store: &Store, keep_last: Option<usize>) -> Result<Garbage, GcError> {
    let (runs, errs) = read_runs(store);
    if !errs.is_empty() {
        return Err(GcError::UnreadableRecords(errs));
    }
    let groups = groups(&runs);
    let keep_from = keep_last.map_or(0, |n| groups.len().saturating_sub(n));
    let (o, k) = groups.split_at(keep_from);
    let mut old: Vec<&RunRecord> = o.iter().flatten().copied().collect();
    let mut kept: Vec<&RunRecord> = k.iter().flatten().copied().collect();
    // A run in progress keeps its record and artifacts, however old its group.
    kept.extend(old.iter().copied().filter(|r| in_progress(r)));
    old.retain(|r| !in_progress(r));
    let entries = store.list_entries()?;
    let named = kept
        .iter()
        .flat_map(|r| r.stages.iter().map(|s| s.key.clone()))
        .collect();
    let live = close_over_inputs(&entries, named);
    let mut g = Garbage {
        kept_runs: kept.len(),
        kept_invocations: groups.len() - keep_from,
        ..Garbage::default()
    };
    for e in entries {
        if live.contains(&e.key) {
            g.kept_artifacts += 1;
        } else {
            let size = dir_size(&e.dir);
            g.items.push(Item::Artifact(e, size));
        }
    }
    g.items
        .extend(old.iter().map(|r| Item::Record(r.run_id.clone())));
    let (temps, claim_files) = leftovers(store);
    let claims = Claims::new();
    g.items.extend(
        claim_files
            .into_iter()
            .filter(|c| claims.is_stale(c))
            .map(Item::StaleClaim),
    );
    g.items.extend(temps.into_iter().map(Item::Leftover));
    Ok(g)
}

/// Removes one item. A claim is removed only if it is still stale; a leftover that is gone
/// already is not an error.
pub fn remove(store: &Store, item: &Item) -> Result<(), GcError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| GcError::Io { path, source }
    };
    match item {
        Item::Artifact(e, _) => Ok(remove_tree(&e.dir)?),
        Item::Record(id) => {
            let p = run_path(store, id);
            std::fs::remove_file(&p).map_err(io(&p))
        }
        Item::StaleClaim(c) => {
            let _ = Claims::new().reap_if_stale(c);
            Ok(())
        }
        Item::Leftover(t) => {
            let _ = if t.is_dir() {
                std::fs::remove_dir_all(t)
            } else {
                std::fs::remove_file(t)
            };
            Ok(())
        }
    }
}

fn dir_size(p: &Path) -> u64 {
    super::executor::entry_files(p)
        .iter()
        .filter_map(|f| f.metadata().ok())
        .map(|m| m.len())
        .sum()
}

/// A `running` record whose process is alive on this host (a run in progress: never dropped).
fn in_progress(r: &RunRecord) -> bool {
    r.status == RunStatus::Running && r.runner_alive() != Some(false)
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
