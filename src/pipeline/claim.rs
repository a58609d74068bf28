//! Claims on work units, so that two processes on one store do not compute the same unit.
//!
//! A claim is a file created with `O_EXCL` (`create_new`) holding the owner's pid and host; its
//! mtime is the heartbeat, refreshed every [`HEARTBEAT`] while the unit runs. A claim whose
//! owner is a dead process on this host, whose heartbeat is older than [`stale_after`], or
//! whose heartbeat lies more than [`stale_after`] in the future (clock skew between the hosts
//! of a shared file system, or a bad clock), is stale and may be taken over. Claims only save duplicated work: correctness never depends on
//! them, because a unit's result is deterministic and is renamed into place atomically.
use std::collections::BTreeSet;
use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime};

use serde::{Deserialize, Serialize};

/// Interval between heartbeats.
pub const HEARTBEAT: Duration = Duration::from_secs(2);

/// A claim is stale after this long without heartbeat (default 30 s; env
/// `NAME_CLAIM_STALE_SECS` overrides, for tests).
/// A value the knob refuses ([`stale_after_checked`]) falls back to the default here, so that nothing
/// panics; commands check the knob first and refuse it with an error that names it.
pub fn stale_after() -> Duration {
    stale_after_checked().unwrap_or(Duration::from_secs(30))
}

/// Largest `NAME_CLAIM_STALE_SECS` (a day).
pub const MAX_STALE_SECS: f64 = 86_400.0;

/// `NAME_CLAIM_STALE_SECS`, checked: a number of seconds in 0.1 ..= [`MAX_STALE_SECS`].
pub fn stale_after_checked() -> Result<Duration, String> {
    let id = super::identity::current();
    let Some(v) = id.env("CLAIM_STALE_SECS") else {
        return Ok(Duration::from_secs(30));
    };
    match v.trim().parse::<f64>() {
        Ok(x) if (0.1..=MAX_STALE_SECS).contains(&x) => Ok(Duration::from_secs_f64(x)),
        _ => Err(format!(
            "{}_CLAIM_STALE_SECS={v:?}: allowed: a number of seconds, 0.1 ..= {MAX_STALE_SECS}",
            id.name.to_uppercase()
        )),
    }
}

/// Contents of a claim file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClaimInfo {
    /// Owner process id.
    pub pid: u32,
    /// Owner host name.
    pub host: String,
    /// When the claim was taken, milliseconds since the Unix epoch (owner's clock).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub since_ms: Option<u64>,
}

/// Who holds a claim, for messages.
#[derive(Clone, Debug, PartialEq)]
pub struct ClaimHolder {
    /// The claim file.
    pub path: PathBuf,
    /// Its contents, if readable.
    pub info: Option<ClaimInfo>,
    /// Time since the claim was taken (from `since_ms`), if known.
    pub held_for: Option<Duration>,
    /// Time since the last heartbeat (negative ages, i.e. a heartbeat in the future, are 0).
    pub heartbeat_age: Option<Duration>,
}

impl std::fmt::Display for ClaimHolder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.info {
            Some(i) => write!(f, "pid {} on host {}", i.pid, i.host)?,
            None => write!(f, "an unknown process")?,
        }
        if let Some(d) = self.held_for {
            write!(f, ", held for {:.1} s", d.as_secs_f64())?;
        }
        if let Some(d) = self.heartbeat_age {
            write!(f, ", last heartbeat {:.1} s ago", d.as_secs_f64())?;
        }
        Ok(())
    }
}

fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// Reads who holds the claim at `path` (`None` if there is no claim there).
pub fn holder(path: &Path) -> Option<ClaimHolder> {
    let meta = fs::metadata(path).ok()?;
    let info: Option<ClaimInfo> = fs::read(path)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    let held_for = info
        .as_ref()
        .and_then(|i| i.since_ms)
        .map(|s| Duration::from_millis(now_ms().saturating_sub(s)));
    let heartbeat_age = meta
        .modified()
        .ok()
        .map(|m| m.elapsed().unwrap_or_default());
    Some(ClaimHolder {
        path: path.to_path_buf(),
        info,
        held_for,
        heartbeat_age,
    })
}

/// Whether process `pid` on this host is alive; `None` if it cannot be told (no /proc).
fn pid_alive(pid: u32) -> Option<bool> {
    if !Path::new("/proc/self").exists() {
        return None;
    }
    Some(Path::new(&format!("/proc/{pid}")).exists())
}

/// Result of trying to claim a unit.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Claim {
    /// We hold it now.
    Acquired,
    /// Another live process holds it.
    Busy,
}

/// The claims this process holds, with a heartbeat thread that refreshes them.
#[derive(Debug)]
pub struct Claims {
    held: Arc<Mutex<BTreeSet<PathBuf>>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    me: ClaimInfo,
}

impl Default for Claims {
    fn default() -> Self {
        Self::new()
    }
}

impl Claims {
    /// Starts the heartbeat thread.
    pub fn new() -> Self {
        let held: Arc<Mutex<BTreeSet<PathBuf>>> = Arc::default();
        let stop = Arc::new(AtomicBool::new(false));
        let (h, s) = (held.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let mut last = SystemTime::now();
            while !s.load(Ordering::Relaxed) {
                std::thread::park_timeout(Duration::from_millis(250));
                if last.elapsed().unwrap_or_default() >= HEARTBEAT {
                    last = SystemTime::now();
                    for p in h.lock().expect("claims lock").iter() {
                        touch(p);
                    }
                }
            }
        });
        Claims {
            held,
            stop,
            thread: Some(thread),
            me: ClaimInfo {
                pid: std::process::id(),
                host: crate::pipeline::store::host_name(),
                since_ms: None,
            },
        }
    }

    /// Tries to claim `path` (taking over a stale claim).
    pub fn try_claim(&self, path: &Path) -> io::Result<Claim> {
        for _ in 0..3 {
            match OpenOptions::new().write(true).create_new(true).open(path) {
                Ok(mut f) => {
                    let me = ClaimInfo {
                        since_ms: Some(now_ms()),
                        ..self.me.clone()
                    };
                    let body = serde_json::to_vec(&me).expect("json");
                    f.write_all(&body)?;
                    f.sync_all()?;
                    self.held
                        .lock()
                        .expect("claims lock")
                        .insert(path.to_path_buf());
                    return Ok(Claim::Acquired);
                }
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {
                    if !self.reap_if_stale(path)? {
                        return Ok(Claim::Busy);
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::NotFound => {
                    fs::create_dir_all(path.parent().unwrap_or(Path::new(".")))?;
                }
                Err(e) => return Err(e),
            }
        }
        Ok(Claim::Busy)
    }

    /// Releases a claim we hold.
    pub fn release(&self, path: &Path) {
        if self.held.lock().expect("claims lock").remove(path) {
            let _ = fs::remove_file(path);
        }
    }

    /// Whether the claim at `path` is stale (owner dead, heartbeat too old, or heartbeat too
    /// far in the future).
    pub fn is_stale(&self, path: &Path) -> bool {
        let Ok(meta) = fs::metadata(path) else {
            return false;
        };
        if let Ok(m) = meta.modified() {
            let off = match m.elapsed() {
                Ok(age) => age,
                Err(e) => e.duration(), // in the future by this much
            };
            if off > stale_after() {
                return true;
            }
        }
        let Ok(body) = fs::read(path) else {
            return false;
        };
        match serde_json::from_slice::<ClaimInfo>(&body) {
            Ok(info) if info.host == self.me.host => {
                if info.pid == self.me.pid {
                    // Ours only if we hold it; otherwise a leftover of an earlier process.
                    !self.held.lock().expect("claims lock").contains(path)
                } else {
                    pid_alive(info.pid) == Some(false)
                }
            }
            // Another host's claim: only the heartbeat tells. An empty or partial file is a
            // claim being written right now.
            _ => false,
        }
    }

    /// Removes `path` if stale; true if it was removed (then the caller may claim again).
    /// Also for claims left beside a finished unit: a process killed after storing a unit but
    /// before releasing its claim leaves one that no later claim attempt would reap.
    pub fn reap_if_stale(&self, path: &Path) -> io::Result<bool> {
        if !self.is_stale(path) {
            return Ok(false);
        }
        let before = fs::read(path).unwrap_or_default();
        // Rename first so that a fresh claim created in between is not deleted by mistake.
        let grave = super::store::tmp_name(path);
        match fs::rename(path, &grave) {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(true),
            Err(e) => return Err(e),
        }
        let after = fs::read(&grave).unwrap_or_default();
        if after != before {
            // Someone replaced it meanwhile: put theirs back if the name is still free.
            let _ = fs::hard_link(&grave, path);
        }
        let _ = fs::remove_file(&grave);
        Ok(after == before)
    }
}

impl Drop for Claims {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
        let held: Vec<PathBuf> = self
            .held
            .lock()
            .map(|h| h.iter().cloned().collect())
            .unwrap_or_default();
        for p in held {
            let _ = fs::remove_file(p);
        }
    }
}

fn touch(path: &Path) {
    if let Ok(f) = File::options().write(true).open(path) {
        let _ = f.set_modified(SystemTime::now());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_claim_is_exclusive_until_released() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("units").join("000001.claim");
        let a = Claims::new();
        assert_eq!(a.try_claim(&p).unwrap(), Claim::Acquired);
        assert_eq!(a.try_claim(&p).unwrap(), Claim::Busy);
        assert!(!a.is_stale(&p));
        a.release(&p);
        let b = Claims::new();
        assert!(!p.exists());
        assert_eq!(b.try_claim(&p).unwrap(), Claim::Acquired);
    }

    #[test]
    fn claims_of_dead_processes_are_taken_over() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("000002.claim");
        // A child that has exited: its pid is dead.
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        child.wait().unwrap();
        let info = ClaimInfo {
            pid,
            host: crate::pipeline::store::host_name(),
            since_ms: None,
        };
        fs::write(&p, serde_json::to_vec(&info).unwrap()).unwrap();
        let c = Claims::new();
        assert!(c.is_stale(&p));
        assert_eq!(c.try_claim(&p).unwrap(), Claim::Acquired);
        let now: ClaimInfo = serde_json::from_slice(&fs::read(&p).unwrap()).unwrap();
        assert_eq!(now.pid, std::process::id());
    }

    #[test]
    fn live_claims_of_other_processes_are_busy() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("000003.claim");
        let mut child = std::process::Command::new("sleep")
            .arg("5")
            .spawn()
            .unwrap();
        let info = ClaimInfo {
            pid: child.id(),
            host: crate::pipeline::store::host_name(),
            since_ms: None,
        };
        fs::write(&p, serde_json::to_vec(&info).unwrap()).unwrap();
        let c = Claims::new();
        assert_eq!(c.try_claim(&p).unwrap(), Claim::Busy);
        child.kill().unwrap();
        child.wait().unwrap();
        assert_eq!(c.try_claim(&p).unwrap(), Claim::Acquired);
    }

    #[test]
    fn foreign_claims_from_the_future_or_without_heartbeat_are_stale() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("000004.claim");
        let info = ClaimInfo {
            pid: 1,
            host: "another-host".into(),
            since_ms: Some(now_ms()),
        };
        fs::write(&p, serde_json::to_vec(&info).unwrap()).unwrap();
        let c = Claims::new();
        assert!(!c.is_stale(&p), "a fresh foreign claim is live");
        let h = holder(&p).unwrap();
        assert!(
            h.to_string()
                .starts_with("pid 1 on host another-host, held for"),
            "{h}"
        );
        let f = File::options().write(true).open(&p).unwrap();
        f.set_modified(SystemTime::now() + Duration::from_secs(3600))
            .unwrap();
        assert!(c.is_stale(&p), "a heartbeat an hour in the future");
        f.set_modified(SystemTime::now() - Duration::from_secs(3600))
            .unwrap();
        assert!(c.is_stale(&p), "no heartbeat for an hour");
    }
}
