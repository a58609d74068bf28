//! Several independent computations at once, one per SIMD lane, with the bits of the scalar
//! code: the [`Lane`] number type (`f64` is one computation, [`F4`] four) and the run-time
//! choice of the widest instruction set ([`with_widest`]). The MPC's interior-point method,
//! the human's best responses and the authors' fuel sums are written once over [`Lane`].
pub(crate) mod cbrt;
mod dispatch;
mod lane;
mod ln;

#[cfg(test)]
pub(crate) use dispatch::baseline;
pub(crate) use dispatch::{with_widest, Wide};
pub(crate) use lane::{Fx, Lane, Mask, F4};
pub(crate) use ln::ln;
