//! The closed loop of SPEC sec. 6: each step update the estimator, pick the weights of the
//! strategy (SPEC sec. 5), plan with the MPC, apply `u_{1,0}` to the CAV and the human's own
//! choice to the HDV, advance both; settle the outcome (exit time, fuel, D_min, true costs)
//! once the CAV has left its zone. Pure and deterministic: no IO, no clocks, no global RNG.
pub mod accounting;
pub mod closed_loop;
pub mod gp_map;
pub(crate) mod human;
pub mod map;
pub mod model;
pub mod outcome;
pub mod planner;
pub mod settings;
pub mod stepping;
pub mod strategy;
pub mod throughput;

/// Version of the closed loop's arithmetic, the kind version of every stage that runs closed
/// loops (`bo_grid`, `evaluate`, `trajectories`). Bump it with any change to the MPC solver,
/// the simulated human, the estimators or the loop that changes a computed bit, even at
/// rounding level (the closed loop amplifies rounding: a 1e-16 change moves a few of 1000
/// `svo` runs by up to 18 % in t_f), so that such stages get new keys and a store never serves
/// an artifact that the running build would not reproduce.
/// 2: four-lane sums and 16-ratio barrier logarithms in the interior-point method.
/// 3: the crate's own logarithm and the `libm` crate's other elementary functions
/// (`crate::float`) instead of the platform's, whose bits depended on the CPU.
/// 4: warm starts under the two-sided HDV speed row clip the plan's human speeds inside it
/// (only `hdv_speed_bound: both` changes; SPEC's and `authors-sim`'s bits are version 3's).
/// 5: a warm interior-point solve that ends without a solution is retried from a cold start
/// before the Clarabel fallback (`Mpc::conclude`).
/// 6: warm starts put the duals of rows that cannot turn active on the central path, and the
/// line search also accepts the filter's steps (`mpc::ipm`).
/// 7: the condensed Newton matrix factored by a Riccati recursion along the horizon
/// (`mpc::riccati`) instead of assembled and factored densely.
pub const CLOSED_LOOP_VERSION: u32 = 7;

pub use accounting::Accounting;
pub use closed_loop::{simulate, simulate_each, simulate_many, Job, Run, SimError, LANES};
pub use gp_map::GpMap;
pub use map::{BilinearTable, MapError, WeightMap};
pub use model::{ModelOptions, Preset};
pub use outcome::{First, Outcome, Trajectory, TrajectoryRow};
pub use planner::{CruisePlanner, PlanRequest, Planner};
pub use settings::{InitialState, SimSettings};
pub use stepping::ClosedLoop;
pub use strategy::{HdvBelief, MapInput, Strategy};
