//! What the CAV learns online about the human (SPEC sec. 4): a window of the last observed
//! transitions, their features, and two estimators updated once per step: moving-horizon
//! IRL of the weights (`irl`) and the SVO angle (`svo`, the baseline's). Pure: no IO.
pub mod features;
pub mod irl;
pub mod svo;
pub mod window;

pub use features::Transition;
pub use irl::{Irl, IrlSettings};
pub use svo::{Svo, SvoSettings};
pub use window::Window;
