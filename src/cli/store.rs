//! `mpcbo store migrate`: brings a store of the older layout (no marker, no checksums) to the
//! current format; and the one way every command opens a store ([`open`], [`open_or_create`]).
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use super::UserError;
use crate::pipeline::protocol::{self, LockMode, StoreLock};
use crate::pipeline::store::Store;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: StoreCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum StoreCommand {
    /// Verify a store of the older layout and give its files checksums and the store a marker:
    /// manifests whose tables verify are signed, the others dropped (recomputed by the next run).
    Migrate {
        /// Artifact store directory.
        #[arg(long, default_value = "artifacts")]
        store: PathBuf,
    },
}

/// The store at `root` for a command that reads or changes it: refused (as the user's error)
/// unless it has the marker of this format.
pub fn open(root: &Path) -> anyhow::Result<Store> {
    protocol::open(root).map_err(|e| UserError(e.to_string()).into())
}

/// The store at `root` for `run`, created in a missing or empty folder, with the shared lock
/// that keeps gc out until the returned guard is dropped.
pub fn open_or_create(root: &Path) -> anyhow::Result<(Store, StoreLock)> {
    let store = protocol::create_or_open(root).map_err(|e| UserError(e.to_string()))?;
    let lock = shared_lock(&store)?;
    Ok((store, lock))
}

/// The shared lock of `run` and `work` (waits for a gc at most `NAME_STORE_LOCK_WAIT_SECS`).
pub fn shared_lock(store: &Store) -> anyhow::Result<StoreLock> {
    let wait = protocol::shared_wait().map_err(|e| UserError(e.to_string()))?;
    Ok(protocol::lock(store, LockMode::Shared, wait)?)
}

/// Most worker threads a command may start (`--jobs`, `--threads`).
pub const MAX_JOBS: usize = 256;

/// Checks a thread count flag: 1 ..= [`MAX_JOBS`].
pub fn check_jobs(flag: &str, n: Option<usize>) -> anyhow::Result<()> {
    match n {
        Some(n) if !(1..=MAX_JOBS).contains(&n) => Err(UserError(format!(
            "{flag} {n}: out of range; allowed: 1 ..= {MAX_JOBS}"
        ))
        .into()),
        _ => Ok(()),
    }
}

/// Checks the environment knobs of commands that use the store (each error names its knob).
pub fn check_knobs() -> anyhow::Result<()> {
    crate::pipeline::claim::stale_after_checked().map_err(UserError)?;
    protocol::shared_wait().map_err(|e| UserError(e.to_string()))?;
    protocol::locks_enabled().map_err(|e| UserError(e.to_string()))?;
    let id = crate::pipeline::identity::current();
    if let Some(v) = id.env("TOY_UNIT_SLEEP_MS") {
        if !v.trim().parse::<u64>().is_ok_and(|ms| ms <= 600_000) {
            return Err(UserError(format!(
                "{}_TOY_UNIT_SLEEP_MS={v:?}: allowed: whole milliseconds, 0 ..= 600000",
                id.name.to_uppercase()
            ))
            .into());
        }
    }
    Ok(())
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    match args.command {
        StoreCommand::Migrate { store } => {
            let m = protocol::migrate(&store).map_err(|e| UserError(e.to_string()))?;
            for p in &m.signed {
                outln!("verified and signed {}", p.display());
            }
            for p in &m.dropped {
                outln!(
                    "dropped {} (failed verification; the next run recomputes it)",
                    p.display()
                );
            }
            outln!(
                "store {}: format {}, {} file(s) signed, {} dropped",
                store.display(),
                protocol::STORE_FORMAT,
                m.signed.len(),
                m.dropped.len()
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}
