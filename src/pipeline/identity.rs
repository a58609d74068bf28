//! The application's name in what the engine writes and reads, so that the engine itself
//! names no application: the prefix of the Parquet key-value metadata (`NAME.key`), of the
//! BLAKE3 key-derivation contexts of unit seeds and input digests, of environment variables
//! (`NAME_...`) and Slurm job names, and the version stamped in manifests and Parquet files.
//!
//! The application installs its identity once at start-up, before anything is planned or
//! read ([`install`]); changing it changes every seed, so a store can only be read by the
//! identity that wrote it.
use std::sync::OnceLock;

/// Who writes the store.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Identity {
    /// Short lowercase name (`[a-z0-9_-]`).
    pub name: &'static str,
    /// `name version`, stamped in manifests, run records and Parquet `created_by`.
    pub version: &'static str,
}

/// The identity in force when none is installed (the engine's own tests).
pub const NEUTRAL: Identity = Identity {
    name: "pipeline",
    version: "pipeline 0",
};

static INSTALLED: OnceLock<Identity> = OnceLock::new();

/// Installs the application's identity. Installing the same one again is a no-op; a
/// different one is refused (and returned), since it would change seeds mid-process.
pub fn install(id: Identity) -> Result<(), Identity> {
    let now = INSTALLED.get_or_init(|| id);
    if *now == id {
        Ok(())
    } else {
        Err(*now)
    }
}

/// The installed identity, or [`NEUTRAL`].
pub fn current() -> &'static Identity {
    INSTALLED.get().unwrap_or(&NEUTRAL)
}

impl Identity {
    /// The key-value metadata key of `field`: `name.field`.
    pub fn meta(&self, field: &str) -> String {
        format!("{}.{field}", self.name)
    }
    /// A BLAKE3 key-derivation context: `name purpose`.
    pub fn context(&self, purpose: &str) -> String {
        format!("{} {purpose}", self.name)
    }
    /// The environment variable `NAME_VAR`, if set.
    pub fn env(&self, var: &str) -> Option<String> {
        std::env::var(format!("{}_{var}", self.name.to_uppercase())).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_built_from_the_name() {
        let id = Identity {
            name: "tool",
            version: "tool 1",
        };
        assert_eq!(id.meta("key"), "tool.key");
        assert_eq!(id.context("2026 x v1"), "tool 2026 x v1");
    }
}
