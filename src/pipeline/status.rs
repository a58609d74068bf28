//! The statuses of runs and of their stages, as recorded in run records (lowercase names) and
//! reported by the executors: one vocabulary end to end.
use serde::{Deserialize, Serialize};

/// Status of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunStatus {
    /// Started, not finished (or the process died).
    Running,
    /// Every stage succeeded.
    Ok,
    /// A stage failed.
    Failed,
}

impl RunStatus {
    /// Lowercase name.
    pub fn as_str(self) -> &'static str {
        match self {
            RunStatus::Running => "running",
            RunStatus::Ok => "ok",
            RunStatus::Failed => "failed",
        }
    }
}

/// Status of a stage within a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StageStatus {
    /// Recorded before the run started; not reached yet (or the process died).
    Pending,
    /// Found complete in the store.
    Cached,
    /// Computed (wholly or in part) and finalised now.
    Computed,
    /// A unit or the finalisation failed; finished units are kept.
    Failed,
    /// Not run because an earlier stage or sweep point failed.
    Skipped,
}

impl StageStatus {
    /// Lowercase name (as serialised).
    pub fn as_str(self) -> &'static str {
        match self {
            StageStatus::Pending => "pending",
            StageStatus::Cached => "cached",
            StageStatus::Computed => "computed",
            StageStatus::Failed => "failed",
            StageStatus::Skipped => "skipped",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serialised_names_are_the_lowercase_names() {
        for s in [
            StageStatus::Pending,
            StageStatus::Cached,
            StageStatus::Computed,
            StageStatus::Failed,
            StageStatus::Skipped,
        ] {
            assert_eq!(serde_json::to_value(s).unwrap(), s.as_str());
            assert_eq!(
                serde_json::from_value::<StageStatus>(s.as_str().into()).unwrap(),
                s
            );
        }
        for s in [RunStatus::Running, RunStatus::Ok, RunStatus::Failed] {
            assert_eq!(serde_json::to_value(s).unwrap(), s.as_str());
        }
        assert!(serde_json::from_value::<StageStatus>("done".into()).is_err());
    }
}
