//! The store protocol: what makes a folder a store, and who may change it when.
//!
//! - **Marker.** A store's root holds `.NAME-store` (JSON `{format, created, tool_version,
//!   checksum}`; `NAME` is the application's [`Identity`](super::identity::Identity) name).
//!   [`create_or_open`] (what `run` uses) writes it into a new or empty folder; [`open`] (every
//!   other command) refuses a folder without one. A folder with stage folders or run records
//!   but no marker is a store of the previous layout: refused with the advice to migrate it
//!   ([`migrate`]).
//! - **Locks.** An advisory lock on `.NAME-store.lock` at the root: shared for `run` and
//!   `work` (held for their whole duration), exclusive for `gc`. A second file,
//!   `.NAME-store.gate`, is a turnstile: the exclusive locker holds it while it waits, and
//!   shared lockers pass it on the way in, so a stream of overlapping runs cannot starve gc.
//!   On a file system whose locks do not work (some NFS mounts), `NAME_STORE_LOCK=off` skips
//!   locking; then gc must only run while no run or worker is active (docs/pipelines.md).
use std::fs::{self, File, OpenOptions, TryLockError};
use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use super::identity::current;
use super::store::{read_json_checked, write_json_checked, Store, StoreError};

/// Format of the store layout this version writes and reads (1: the layout before the marker).
pub const STORE_FORMAT: u32 = 2;

/// Longest wait for a lock that any caller may ask for (seconds).
pub const MAX_LOCK_WAIT_SECS: f64 = 86_400.0;

/// The marker file's content.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Marker {
    /// [`STORE_FORMAT`] of the layout.
    pub format: u32,
    /// RFC 3339 UTC time the store was created.
    pub created: String,
    /// The creator's tool version.
    pub tool_version: String,
}

/// Why a folder cannot be used as a store, or a lock not taken.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    /// No marker, and nothing of a store in the folder.
    #[error(
        "{root}: not a store (no {marker}); only `run` creates a store, in a new or empty folder"
    )]
    NotAStore {
        /// The folder.
        root: PathBuf,
        /// The marker's file name.
        marker: String,
    },
    /// Stage folders or run records, but no marker: the previous layout.
    #[error("{root}: a store of an older layout (it has {what} but no {marker}); its files carry no checksums and are not trusted: run `{app} store migrate --store {root}` first")]
    OldLayout {
        /// The folder.
        root: PathBuf,
        /// What was found.
        what: String,
        /// The marker's file name.
        marker: String,
        /// The application's name.
        app: String,
    },
    /// A marker of another format.
    #[error("{path}: store format {found}; this version reads format {STORE_FORMAT}")]
    Format {
        /// The marker.
        path: PathBuf,
        /// Its format.
        found: u32,
    },
    /// The marker is unreadable.
    #[error("store marker unreadable: {0}")]
    Marker(StoreError),
    /// Another process holds the lock.
    #[error("store {root} is busy: {holder} holds its lock ({lock}) and did not release it within {waited:.0} s; gc needs the store alone (run it when no `run` or `work` is active, or give it --wait SECS)")]
    Busy {
        /// The store.
        root: PathBuf,
        /// The lock file.
        lock: PathBuf,
        /// Who holds it, as far as known.
        holder: &'static str,
        /// Seconds waited.
        waited: f64,
    },
    /// Locking failed (not busy: the file system refused).
    #[error("locking {path}: {source}; on a file system without working locks set {knob}=off (then run gc only while no run or worker is active)")]
    Lock {
        /// The lock file.
        path: PathBuf,
        /// The error.
        source: io::Error,
        /// The environment knob.
        knob: String,
    },
    /// A bad environment knob.
    #[error("{knob}={value:?}: {allowed}")]
    Knob {
        /// The variable.
        knob: String,
        /// Its value.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// A file-system error.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The error.
        source: io::Error,
    },
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> ProtocolError + '_ {
    move |source| ProtocolError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The marker's file name: `.NAME-store`.
pub fn marker_name() -> String {
    format!(".{}-store", current().name)
}

/// The marker of the store at `root`.
pub fn marker_path(root: &Path) -> PathBuf {
    root.join(marker_name())
}

fn lock_path(root: &Path) -> PathBuf {
    root.join(format!(".{}-store.lock", current().name))
}

fn gate_path(root: &Path) -> PathBuf {
    root.join(format!(".{}-store.gate", current().name))
}

/// What a folder is.
#[derive(Debug)]
enum Found {
    /// It has a valid marker.
    Store,
    /// It does not exist or is empty.
    Empty,
}

/// Whether `root` has a marker, checked: of this format and intact.
fn marker_present(root: &Path) -> Result<bool, ProtocolError> {
    let marker = marker_path(root);
    match fs::symlink_metadata(&marker) {
        Ok(_) => {
            let m: Marker = read_json_checked(&marker).map_err(ProtocolError::Marker)?;
            if m.format != STORE_FORMAT {
                return Err(ProtocolError::Format {
                    path: marker,
                    found: m.format,
                });
            }
            Ok(true)
        }
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(io_err(&marker)(e)),
    }
}

/// Looks at `root`: a store, an empty (or missing) folder, or an error saying what it is.
fn examine(root: &Path) -> Result<Found, ProtocolError> {
    if marker_present(root)? {
        return Ok(Found::Store);
    }
    let rd = match fs::read_dir(root) {
        Ok(rd) => rd,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Found::Empty),
        Err(e) => return Err(io_err(root)(e)),
    };
    // The marker being written by a concurrent creator (its temporary) does not count.
    let mut names = Vec::new();
    for e in rd {
        let n = e.map_err(io_err(root))?.file_name();
        if !n
            .to_string_lossy()
            .starts_with(&format!(".{}", marker_name()))
        {
            names.push(n);
        }
    }
    if names.is_empty() {
        return Ok(Found::Empty);
    }
    // A concurrent `run` may have created the store (its marker, written atomically, then its
    // lock files) since the marker was looked for: then the folder is that store.
    if marker_present(root)? {
        return Ok(Found::Store);
    }
    let old = |what: String| ProtocolError::OldLayout {
        root: root.to_path_buf(),
        what,
        marker: marker_name(),
        app: current().name.to_string(),
    };
    if root.join("runs").is_dir() {
        return Err(old("run records (runs/)".into()));
    }
    let entries = Store::new(root).list_entries().unwrap_or_default();
    if let Some(e) = entries.first() {
        return Err(old(format!(
            "stage folders ({}/{})",
            e.stage,
            e.key.short()
        )));
    }
    Err(ProtocolError::NotAStore {
        root: root.to_path_buf(),
        marker: marker_name(),
    })
}

/// Opens the store at `root`: refused unless it has a marker of this format.
pub fn open(root: &Path) -> Result<Store, ProtocolError> {
    match examine(root)? {
        Found::Store => Ok(Store::new(root)),
        Found::Empty => Err(ProtocolError::NotAStore {
            root: root.to_path_buf(),
            marker: marker_name(),
        }),
    }
}

/// Whether `root` is a store, or a folder that [`create_or_open`] would make one (missing or
/// empty); an error says why not. Touches nothing (for `run --dry-run`).
pub fn check_usable(root: &Path) -> Result<(), ProtocolError> {
    examine(root).map(|_| ())
}

/// Opens the store at `root`, creating it (folder, marker and lock files) if the folder is
/// missing or empty. A non-empty folder without a marker is refused.
pub fn create_or_open(root: &Path) -> Result<Store, ProtocolError> {
    if let Found::Empty = examine(root)? {
        fs::create_dir_all(root).map_err(io_err(root))?;
        let m = Marker {
            format: STORE_FORMAT,
            created: super::time::now_rfc3339(),
            tool_version: current().version.to_string(),
        };
        write_json_checked(&marker_path(root), &m).map_err(ProtocolError::Marker)?;
    }
    Ok(Store::new(root))
}

/// Writes the marker of a store (used by [`migrate`]).
fn write_marker(root: &Path) -> Result<(), ProtocolError> {
    let m = Marker {
        format: STORE_FORMAT,
        created: super::time::now_rfc3339(),
        tool_version: current().version.to_string(),
    };
    write_json_checked(&marker_path(root), &m).map_err(ProtocolError::Marker)
}

/// How a lock is held.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LockMode {
    /// `run` and `work`: many at once.
    Shared,
    /// `gc`: alone.
    Exclusive,
}

/// A held store lock (released on drop).
#[derive(Debug)]
pub struct StoreLock {
    _lock: Option<File>,
}

/// Whether locking is switched off (`NAME_STORE_LOCK=off`); any value but `on` or `off` is
/// an error naming the knob.
pub fn locks_enabled() -> Result<bool, ProtocolError> {
    let knob = format!("{}_STORE_LOCK", current().name.to_uppercase());
    match current().env("STORE_LOCK").as_deref() {
        None | Some("on") => Ok(true),
        Some("off") => Ok(false),
        Some(v) => Err(ProtocolError::Knob {
            knob,
            value: v.to_string(),
            allowed: "allowed: on or off".into(),
        }),
    }
}

fn open_lock_file(path: &Path) -> Result<File, ProtocolError> {
    match OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
    {
        Ok(f) => Ok(f),
        // A read-only store: a lock on a read-only descriptor works as well.
        Err(e) if path.exists() => File::open(path).map_err(|_| io_err(path)(e)),
        Err(e) => Err(io_err(path)(e)),
    }
}

/// Takes `mode` on `file`, waiting at most `wait`: `Ok(false)` if still held by another.
/// Polls (every few milliseconds), so that nothing is left waiting once it gives up; the gate
/// (see [`lock`]) keeps new shared lockers out while an exclusive one waits.
fn lock_within(file: &File, mode: LockMode, wait: Duration) -> io::Result<bool> {
    let start = std::time::Instant::now();
    loop {
        let tried = match mode {
            LockMode::Shared => file.try_lock_shared(),
            LockMode::Exclusive => file.try_lock(),
        };
        match tried {
            Ok(()) => return Ok(true),
            Err(TryLockError::Error(e)) => return Err(e),
            Err(TryLockError::WouldBlock) if start.elapsed() >= wait => return Ok(false),
            Err(TryLockError::WouldBlock) => std::thread::sleep(Duration::from_millis(3)),
        }
    }
}

/// Takes the store's lock in `mode`, waiting at most `wait` for a holder of the other mode.
pub fn lock(store: &Store, mode: LockMode, wait: Duration) -> Result<StoreLock, ProtocolError> {
    if !locks_enabled()? {
        return Ok(StoreLock { _lock: None });
    }
    let knob = format!("{}_STORE_LOCK", current().name.to_uppercase());
    let (lp, gp) = (lock_path(store.root()), gate_path(store.root()));
    let (lock, gate) = (open_lock_file(&lp)?, open_lock_file(&gp)?);
    let failed = |path: &Path| {
        let path = path.to_path_buf();
        let knob = knob.clone();
        move |source| ProtocolError::Lock { path, source, knob }
    };
    let busy = |holder| ProtocolError::Busy {
        root: store.root().to_path_buf(),
        lock: lp.clone(),
        holder,
        waited: wait.as_secs_f64(),
    };
    let start = std::time::Instant::now();
    let left = || wait.saturating_sub(start.elapsed());
    match mode {
        LockMode::Shared => {
            // Pass the gate (held by a gc waiting for the store), then take the lock.
            if !lock_within(&gate, LockMode::Shared, left()).map_err(failed(&gp))? {
                return Err(busy("a gc"));
            }
            let got = lock_within(&lock, LockMode::Shared, left()).map_err(failed(&lp))?;
            drop(gate);
            if !got {
                return Err(busy("a gc"));
            }
        }
        LockMode::Exclusive => {
            if !lock_within(&gate, LockMode::Exclusive, left()).map_err(failed(&gp))? {
                return Err(busy("another gc"));
            }
            if !lock_within(&lock, LockMode::Exclusive, left()).map_err(failed(&lp))? {
                return Err(busy("a `run` or `work`"));
            }
            drop(gate);
        }
    }
    Ok(StoreLock { _lock: Some(lock) })
}

/// How long `run` and `work` wait for a gc to release the store: `NAME_STORE_LOCK_WAIT_SECS`
/// (default 600 s, allowed 0 ..= [`MAX_LOCK_WAIT_SECS`]).
pub fn shared_wait() -> Result<Duration, ProtocolError> {
    let knob = format!("{}_STORE_LOCK_WAIT_SECS", current().name.to_uppercase());
    match current().env("STORE_LOCK_WAIT_SECS") {
        None => Ok(Duration::from_secs(600)),
        Some(v) => seconds_knob(&knob, &v, MAX_LOCK_WAIT_SECS),
    }
}

/// A duration in seconds from a knob's value: finite, `0 ..= max`.
pub fn seconds_knob(knob: &str, value: &str, max: f64) -> Result<Duration, ProtocolError> {
    match value.trim().parse::<f64>() {
        Ok(x) if (0.0..=max).contains(&x) => Ok(Duration::from_secs_f64(x)),
        _ => Err(ProtocolError::Knob {
            knob: knob.to_string(),
            value: value.to_string(),
            allowed: format!("allowed: a number of seconds, 0 ..= {max}"),
        }),
    }
}

/// What [`migrate`] did.
#[derive(Clone, Debug, Default)]
pub struct Migration {
    /// Files given a checksum after their content was verified.
    pub signed: Vec<PathBuf>,
    /// Finalised artifacts that failed verification: their manifest and tables were removed
    /// (their units stay; the next run recomputes what is missing).
    pub dropped: Vec<PathBuf>,
}

/// Migrates a store of the previous layout (no marker) to [`STORE_FORMAT`]: every manifest
/// and stage record without a checksum is verified (each listed table's size and BLAKE3, its
/// key against its directory) and given one, or dropped if it fails; run records without a
/// checksum are given one; then the marker is written. Unit records of the older layout are
/// left as they are (never trusted for a merge: recomputed when needed).
pub fn migrate(root: &Path) -> Result<Migration, ProtocolError> {
    match examine(root) {
        Ok(Found::Store) => return Ok(Migration::default()),
        Ok(Found::Empty) | Err(ProtocolError::NotAStore { .. }) => {
            return Err(ProtocolError::NotAStore {
                root: root.to_path_buf(),
                marker: marker_name(),
            })
        }
        Err(ProtocolError::OldLayout { .. }) => {}
        Err(e) => return Err(e),
    }
    let store = Store::new(root);
    let mut out = Migration::default();
    let sign = super::store::migrate_entries(&store).map_err(ProtocolError::Marker)?;
    out.signed.extend(sign.0);
    out.dropped.extend(sign.1);
    out.signed
        .extend(super::runs::migrate_runs(&store).map_err(ProtocolError::Marker)?);
    write_marker(root)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_store_is_made_only_in_an_empty_folder_and_opened_only_with_its_marker() {
        let d = tempfile::tempdir().unwrap();
        let root = d.path().join("s");
        assert!(matches!(open(&root), Err(ProtocolError::NotAStore { .. })));
        check_usable(&root).unwrap();
        assert!(!root.exists(), "check_usable touched the folder");
        create_or_open(&root).unwrap();
        open(&root).unwrap();
        let other = d.path().join("o");
        fs::create_dir_all(&other).unwrap();
        fs::write(other.join("notes.txt"), "x").unwrap();
        let e = create_or_open(&other).unwrap_err().to_string();
        assert!(e.contains("not a store"), "{e}");
        fs::create_dir_all(other.join("runs")).unwrap();
        let e = open(&other).unwrap_err().to_string();
        assert!(e.contains("store migrate"), "{e}");
        // Another format.
        let m = Marker {
            format: 7,
            created: "x".into(),
            tool_version: "t".into(),
        };
        write_json_checked(&marker_path(&root), &m).unwrap();
        let e = open(&root).unwrap_err().to_string();
        assert!(e.contains("store format 7"), "{e}");
    }

    #[test]
    fn an_exclusive_lock_excludes_shared_ones_and_waits_for_them() {
        let d = tempfile::tempdir().unwrap();
        let store = create_or_open(d.path()).unwrap();
        let a = lock(&store, LockMode::Shared, Duration::ZERO).unwrap();
        let b = lock(&store, LockMode::Shared, Duration::ZERO).unwrap();
        let e = lock(&store, LockMode::Exclusive, Duration::from_millis(50)).unwrap_err();
        assert!(e.to_string().contains("is busy"), "{e}");
        drop((a, b));
        let x = lock(&store, LockMode::Exclusive, Duration::ZERO).unwrap();
        assert!(lock(&store, LockMode::Shared, Duration::from_millis(20)).is_err());
        let t = std::thread::spawn({
            let store = store.clone();
            move || lock(&store, LockMode::Shared, Duration::from_secs(5)).map(|_| ())
        });
        std::thread::sleep(Duration::from_millis(50));
        drop(x);
        t.join().unwrap().unwrap();
    }

    #[test]
    fn knobs_are_checked() {
        for v in ["nan", "-5", "1e300", "", "x"] {
            let e = seconds_knob("K", v, 10.0).unwrap_err().to_string();
            assert!(e.starts_with("K="), "{e}");
        }
        assert_eq!(
            seconds_knob("K", "2.5", 10.0).unwrap(),
            Duration::from_millis(2500)
        );
    }
}
