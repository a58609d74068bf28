//! The CAV's game-theoretic MPC (SPEC sec. 2): condensed problem, solvers, status.
//! Pure: no IO. (Interface types are fixed in `types`; the solvers are being written.)
pub mod types;

pub use types::*;
