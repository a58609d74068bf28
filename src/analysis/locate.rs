//! Finds what a user names on the command line: a run id (or unique prefix), a stage key (or
//! unique prefix of any length, unless a stage has that name), a stage name (its artifact in
//! the latest run that has it), or a path to an artifact directory, a table file or a run file.
use std::path::{Path, PathBuf};

use crate::pipeline::runs::{read_run, read_runs, RunRecord};
use crate::pipeline::store::{inspect_entry, EntryState, Store};

/// What a name refers to.
#[derive(Clone, Debug)]
pub enum Located {
    /// A recorded run.
    Run(Box<RunRecord>),
    /// An artifact directory.
    Entry(PathBuf),
    /// A single Parquet table file.
    Table(PathBuf),
}

/// Resolves `what` in `store`; `Err` is a message for the user.
pub fn locate(store: &Store, what: &str) -> Result<Located, String> {
    let p = Path::new(what);
    if p.is_dir() {
        if p.join("manifest.json").exists() {
            return Ok(Located::Entry(p.to_path_buf()));
        }
        return Err(format!(
            "{what}: a directory without manifest.json (not a complete artifact)"
        ));
    }
    if p.is_file() {
        return match read_run(p) {
            Ok(r) => Ok(Located::Run(Box::new(r))),
            Err(_) => Ok(Located::Table(p.to_path_buf())),
        };
    }
    let (runs, _) = read_runs(store);
    let hits: Vec<&RunRecord> = runs.iter().filter(|r| r.run_id.starts_with(what)).collect();
    if let Some(r) = runs.iter().find(|r| r.run_id == what) {
        return Ok(Located::Run(Box::new(r.clone())));
    }
    match hits.as_slice() {
        [one] => return Ok(Located::Run(Box::new((*one).clone()))),
        [] => {}
        many => {
            return Err(format!(
                "`{what}` matches {} runs ({}...); give more of the id",
                many.len(),
                many.iter()
                    .take(3)
                    .map(|r| r.run_id.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        }
    }
    let entries = store.list_entries().map_err(|e| e.to_string())?;
    let is_stage = store.root().join(what).is_dir();
    if !what.is_empty() && !is_stage && what.bytes().all(|b| b.is_ascii_hexdigit()) {
        let hits: Vec<_> = entries
            .iter()
            .filter(|e| e.key.as_str().starts_with(what))
            .collect();
        match hits.as_slice() {
            [one] => return Ok(Located::Entry(one.dir.clone())),
            [] => {}
            many => {
                return Err(format!(
                    "key prefix `{what}` is ambiguous: {}",
                    many.iter()
                        .map(|e| format!("{}/{}", e.stage, e.key.short()))
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            }
        }
    }
    // A stage name: the latest run's artifact of that stage, else the newest complete entry.
    if let Some(s) = runs.iter().rev().find_map(|r| r.stage(what)) {
        let dir = store.entry_dir(what, &s.key);
        match inspect_entry(&dir, false) {
            EntryState::Complete(_) => return Ok(Located::Entry(dir)),
            // Never another artifact in its place: the one the run names is damaged.
            EntryState::Corrupt(r) => {
                return Err(format!(
                    "`{what}`: the latest run's artifact {}: {r}",
                    dir.display()
                ))
            }
            _ => {}
        }
    }
    let mut newest: Option<(String, PathBuf)> = None;
    for e in entries.iter().filter(|e| e.stage == what) {
        if let EntryState::Complete(m) = inspect_entry(&e.dir, false) {
            if newest.as_ref().is_none_or(|(c, _)| m.created > *c) {
                newest = Some((m.created.clone(), e.dir.clone()));
            }
        }
    }
    if let Some((_, d)) = newest {
        return Ok(Located::Entry(d));
    }
    Err(format!(
        "`{what}` is not a run id, a stage key, a stage name with a complete artifact, or a path (store {})",
        store.root().display()
    ))
}
