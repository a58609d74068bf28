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
    is_stale_temporary, read_json_checked, remove_tree, EntryRef, Manifest, StageRecord, Store,
    StoreError,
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
    /// Artifacts no kept run references but kept because a live process holds a claim on one
    /// of their units (a worker computing it: its lease).
    pub kept_claimed: usize,
    /// Run records kept.
    pub kept_runs: usize,
    /// Invocations (run groups) kept.
    pub kept_invocations: usize,
    /// What was skipped and why (symbolic links in the store: never entered or deleted).
    pub warnings: Vec<String>,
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
    let mut named: BTreeSet<Key> = kept
        .iter()
        .flat_map(|r| r.stages.iter().map(|s| s.key.clone()))
        .collect();
    // A unit a live process has claimed is its lease: the entry and its inputs stay.
    let claims = Claims::new();
    let claimed: BTreeSet<Key> = entries
        .iter()
        .filter(|e| !named.contains(&e.key) && has_live_claim(&claims, &e.dir))
        .map(|e| e.key.clone())
        .collect();
    named.extend(claimed.iter().cloned());
    let live = close_over_inputs(&entries, named);
    let mut g = Garbage {
        kept_runs: kept.len(),
        kept_invocations: groups.len() - keep_from,
        ..Garbage::default()
    };
    g.warnings = symlinks(store);
    for e in entries {
        if claimed.contains(&e.key) {
            g.kept_claimed += 1;
        } else if live.contains(&e.key) {
            g.kept_artifacts += 1;
        } else {
            let size = dir_size(&e.dir);
            g.items.push(Item::Artifact(e, size));
        }
    }
    g.items
        .extend(old.iter().map(|r| Item::Record(r.run_id.clone())));
    let (temps, claim_files) = leftovers(store);
    g.items.extend(
        claim_files
            .into_iter()
            .filter(|c| claims.is_stale(c))
            .map(Item::StaleClaim),
    );
    g.items.extend(temps.into_iter().map(Item::Leftover));
    Ok(g)
}

/// Whether `path` is a real directory (not a symbolic link to one), as the layout requires.
fn real_dir(path: &Path) -> bool {
    std::fs::symlink_metadata(path).is_ok_and(|m| m.is_dir())
}

/// Whether every folder from the store's root down to `path` is a real directory: what gc
/// removes must be inside the store, reached without following a link.
fn inside(store: &Store, path: &Path) -> bool {
    let Ok(rel) = path.strip_prefix(store.root()) else {
        return false;
    };
    let mut at = store.root().to_path_buf();
    let parts: Vec<_> = rel.components().collect();
    for c in &parts[..parts.len().saturating_sub(1)] {
        match c {
            std::path::Component::Normal(n) => at.push(n),
            _ => return false,
        }
        if !real_dir(&at) {
            return false;
        }
    }
    !parts.is_empty()
}

/// Removes one item (only paths of the store's own layout, reached without following a
/// symbolic link). A claim is removed only if it is still stale; a leftover that is gone
/// already is not an error. `Ok(true)` if something was removed.
pub fn remove(store: &Store, item: &Item) -> Result<bool, GcError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| GcError::Io { path, source }
    };
    let refuse = |path: &Path, why: &str| GcError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::other(format!("not removed: {why}")),
    };
    let path = match item {
        Item::Artifact(e, _) => e.dir.clone(),
        Item::Record(id) => run_path(store, id),
        Item::StaleClaim(p) | Item::Leftover(p) => p.clone(),
    };
    if !inside(store, &path) {
        return Err(refuse(&path, "outside the store or behind a symbolic link"));
    }
    match item {
        Item::Artifact(e, _) => {
            if !real_dir(&e.dir) {
                return Err(refuse(&e.dir, "not a directory of the store's layout"));
            }
            remove_tree(&e.dir)?;
            Ok(true)
        }
        Item::Record(_) => std::fs::remove_file(&path)
            .map(|()| true)
            .map_err(io(&path)),
        Item::StaleClaim(c) => Claims::new().reap_if_stale(c).map_err(io(c)),
        Item::Leftover(t) => {
            let r = match std::fs::symlink_metadata(t) {
                Ok(m) if m.is_dir() => std::fs::remove_dir_all(t),
                Ok(_) => std::fs::remove_file(t),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
                Err(e) => Err(e),
            };
            match r {
                Ok(()) => Ok(true),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
                Err(e) => Err(io(t)(e)),
            }
        }
    }
}

/// Whether a live process holds a claim on a unit of the entry at `dir`.
fn has_live_claim(claims: &Claims, dir: &Path) -> bool {
    let Ok(rd) = std::fs::read_dir(dir.join("units")) else {
        return false;
    };
    rd.filter_map(Result::ok).any(|e| {
        e.file_name().to_string_lossy().ends_with(".claim")
            && e.file_type().is_ok_and(|t| t.is_file())
            && !claims.is_stale(&e.path())
    })
}

/// Symbolic links where the layout has folders (the root's stage folders, a stage's entries):
/// skipped, each with a warning.
fn symlinks(store: &Store) -> Vec<String> {
    let mut out = Vec::new();
    let link = |p: &Path| std::fs::symlink_metadata(p).is_ok_and(|m| m.file_type().is_symlink());
    let Ok(rd) = std::fs::read_dir(store.root()) else {
        return out;
    };
    for e in rd.filter_map(Result::ok) {
        let p = e.path();
        if link(&p) {
            out.push(format!(
                "{}: a symbolic link, not entered or removed",
                p.display()
            ));
        } else if real_dir(&p) && !e.file_name().to_string_lossy().starts_with('.') {
            for k in std::fs::read_dir(&p)
                .into_iter()
                .flatten()
                .filter_map(Result::ok)
            {
                if link(&k.path()) {
                    out.push(format!(
                        "{}: a symbolic link, not entered or removed",
                        k.path().display()
                    ));
                }
            }
        }
    }
    out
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
    if let Ok(m) = read_json_checked::<Manifest>(&dir.join("manifest.json")) {
        return m.inputs.into_values().flatten().collect();
    }
    if let Ok(r) = read_json_checked::<StageRecord>(&dir.join("stage.json")) {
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

/// Stale temporaries and trash in the folders of the store's layout (root, `runs/`, stage
/// folders, entries, their `units/`), and claims in `units/`; never behind a symbolic link.
fn leftovers(store: &Store) -> (Vec<PathBuf>, Vec<PathBuf>) {
    let (mut temps, mut claims) = (Vec::new(), Vec::new());
    let list = |d: &Path| -> Vec<(PathBuf, String)> {
        if !real_dir(d) {
            return Vec::new();
        }
        std::fs::read_dir(d)
            .into_iter()
            .flatten()
            .filter_map(Result::ok)
            .map(|e| (e.path(), e.file_name().to_string_lossy().to_string()))
            .collect()
    };
    let root = store.root();
    let mut temp_dirs = vec![root.to_path_buf(), store.runs_dir()];
    for (stage, name) in list(root) {
        if name.starts_with('.') || name == "runs" || !real_dir(&stage) {
            continue;
        }
        temp_dirs.push(stage.clone());
        for (entry, key) in list(&stage) {
            if Key::parse(&key).is_none() || !real_dir(&entry) {
                continue;
            }
            temp_dirs.push(entry.clone());
            let units = entry.join("units");
            temp_dirs.push(units.clone());
            claims.extend(
                list(&units)
                    .into_iter()
                    .filter(|(p, n)| {
                        n.len() == 12
                            && n.ends_with(".claim")
                            && n[..6].bytes().all(|b| b.is_ascii_digit())
                            && std::fs::symlink_metadata(p).is_ok_and(|m| m.is_file())
                    })
                    .map(|(p, _)| p),
            );
        }
    }
    for d in temp_dirs {
        temps.extend(
            list(&d)
                .into_iter()
                .map(|(p, _)| p)
                .filter(|p| is_stale_temporary(p)),
        );
    }
    (temps, claims)
}
