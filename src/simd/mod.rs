//! Several independent computations at once, one per SIMD lane, with the bits of the scalar
//! code: the [`Lane`] number type (`f64` is one computation, [`F4`] four, [`F8`] eight) and
//! the run-time choice of the widest instruction set ([`with_widest`] for four lanes, AVX2;
//! [`with_avx512`] for the MPC solver's eight, AVX-512). The MPC's interior-point method, the
//! human's best responses and the authors' fuel sums are written once over [`Lane`].
pub(crate) mod cbrt;
mod dispatch;
mod lane;
mod ln;

#[cfg(test)]
pub(crate) use dispatch::baseline;
pub(crate) use dispatch::{eight_lanes, with_avx512, with_widest, Wide};
pub(crate) use lane::{Lane, Mask, F4, F8};
pub(crate) use ln::ln;
