//! The single integration-test binary: one module per area, each driving the real binary.
mod bo;
