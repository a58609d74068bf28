//! The generic pipeline engine: YAML pipelines of typed stages, content-addressed Parquet
//! artifacts, work units with exact resume, run records. It knows nothing of vehicles: it runs
//! [`Stage`] implementations registered in a [`Registry`].
//!
//! - [`spec`]: pipelines and experiments in YAML (overrides, sweeps, aggregate stages);
//! - [`limits`]: bounds on YAML input, stage names, sweeps and input kinds;
//! - [`plan`]: the pure planner (validation, keys, dependency order, change reasons);
//! - [`hash`]: canonical JSON, keys, per-unit seeds;
//! - [`identity`]: the application's name in metadata, seeds and job names;
//! - [`stage`]: the [`Stage`] trait, its context and the registry;
//! - [`reference`](mod@reference): each param's default and what its validation allows, probed;
//! - [`table`]: named Arrow tables and builders;
//! - [`store`]: the on-disk store (atomic writes, checksums, manifests, units);
//! - [`protocol`]: the store marker, its format, locks between runs, workers and gc, migration;
//! - [`claim`]: unit claims between processes;
//! - [`executor`]: parallel execution, resume, finalisation, the `work` primitive;
//! - [`status`]: run and stage statuses;
//! - [`runs`]: run records;
//! - [`invocation`]: a target's sweep points and aggregates run in order on an executor
//!   (local threads or Slurm), recorded, skip-after-failure;
//! - [`gc`]: garbage collection (what no kept run needs, leftovers of dead processes);
//! - [`slurm`]: a stage's work units as a Slurm job array;
//! - [`toy`]: toy stage kinds for tests.
pub mod claim;
pub mod executor;
pub mod gc;
pub mod hash;
pub mod identity;
pub mod invocation;
pub mod limits;
pub mod plan;
pub mod protocol;
pub mod reference;
pub mod runs;
pub mod slurm;
pub mod spec;
pub mod stage;
pub mod status;
pub mod store;
pub mod table;
pub mod time;
pub mod toy;

pub use hash::{unit_rng, unit_seed, Key};
pub use stage::{
    check_finite_range, check_range, InputArtifact, Metrics, ParamError, Registry, Stage, StageCtx,
    StageError,
};
pub use table::{TableBuilder, TableSpec, Tables};
