//! The single integration-test binary: one module per area, each driving the real `mpcbo`.
mod mpc;
mod sim;
