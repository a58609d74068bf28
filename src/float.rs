//! The elementary functions of every computed result, with the same bits on every CPU.
//!
//! `f64::ln`, `exp`, `powf` and the rest call the platform's libm, and glibc's picks FMA
//! variants at run time: on this project's machine, with FMA turned off
//! (`GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA`), its `log` returned other bits for 178 of
//! 2 million arguments, and closed loops of the SVO and BayOpt strategies ended differently
//! (docs/performance.md). Here the logarithm is the crate's own, written over SIMD lanes
//! ([`crate::simd::ln`]); the others are the `libm` crate's, plain Rust compiled into the
//! binary (as are the human's noise draws, `sim::human`). `clippy.toml` refuses the `f64`
//! methods, so no call goes around the two.
pub(crate) use crate::simd::ln;
pub(crate) use libm::{acos, cos, exp, expm1, hypot, log10, log1p, log2, pow, sin, sincos, tan};
