//! The scenario and its physics (SPEC sec. 1, 6): constants, vehicle dynamics, fuel, true cost.
//! Pure: no IO.
pub mod scenario;

pub use scenario::Scenario;
