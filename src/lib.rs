//! mpcbo: reproduces "Optimal Weight Adaptation of MPC for CAVs in Mixed Traffic with
//! Bayesian Optimization" at full scale, as a cached, resumable pipeline.
//!
//! Layers, with dependencies pointing one way (see STYLE.md):
//! pure numerics (`simd`, `model`, `mpc`, `hdv`, `estimate`, `sim`, `gp`, `bo`, `stats`; no IO)
//! <- generic pipeline engine (`pipeline`; knows nothing of vehicles)
//! <- stage kinds (`stages`) and read-only analysis (`analysis`, `plot`) <- `cli`.
// one audited exception: `simd::dispatch` calls a function compiled for a wider instruction
// set after checking that the CPU has it
#![deny(unsafe_code)]
#![warn(missing_debug_implementations)]

pub mod analysis;
pub mod bo;
pub mod cli;
pub mod estimate;
mod float;
pub mod gp;
pub mod hdv;
pub mod model;
pub mod mpc;
pub mod pipeline;
pub mod plot;
pub mod sim;
mod simd;
pub mod stages;
pub mod stats;

/// This application's name in what the engine writes: the store's metadata keys
/// (`mpcbo.key`, ...), the contexts of unit seeds and input digests, environment variables
/// (`MPCBO_...`) and Slurm job names. [`stages::registry`] and [`cli::main`] install it.
pub const IDENTITY: pipeline::identity::Identity = pipeline::identity::Identity {
    name: "mpcbo",
    version: concat!("mpcbo ", env!("CARGO_PKG_VERSION")),
};
