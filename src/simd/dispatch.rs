//! Runs a lane kernel on the widest instruction set the CPU has, decided at run time, so that
//! one binary built for the baseline target uses AVX where it exists. A kernel is a
//! [`Wide`] value whose `run` is `#[inline(always)]` and generic code below it too, so the
//! whole call is compiled inside the function that enables the wider instructions. Results
//! do not depend on the path: the lane code keeps every operation IEEE-exact and contracts
//! nothing into FMAs (`lane` module docs), and tests compare the paths bit for bit.
#![allow(unsafe_code)]

/// A computation to compile once per instruction set. Implementations mark `run`
/// `#[inline(always)]`.
pub(crate) trait Wide {
    type Output;
    fn run(self) -> Self::Output;
}

/// Runs `k` compiled for AVX2 when the CPU has it, else for the baseline target.
#[inline(always)]
pub(crate) fn with_widest<K: Wide>(k: K) -> K::Output {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            return unsafe { avx2(k) };
        }
    }
    k.run()
}

/// Whether eight lanes ([`super::F8`], one AVX-512 register) are the MPC solver's width here:
/// the CPU has AVX-512 (F, DQ, VL) and this build was made without LLVM's loop vectorizer
/// (`-C no-vectorize-loops`, set in `.cargo/config.toml`; `build.rs` tells the crate). With
/// the loop vectorizer, AVX-512 code vectorised the loops over the solver's rows across
/// consecutive rows with gathers and scatters, and ran 30 % slower than four lanes on AVX2
/// (docs/performance.md).
pub(crate) fn eight_lanes() -> bool {
    #[cfg(all(target_arch = "x86_64", mpcbo_no_loop_vectorizer))]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512dq")
            && std::arch::is_x86_feature_detected!("avx512vl")
    }
    #[cfg(not(all(target_arch = "x86_64", mpcbo_no_loop_vectorizer)))]
    {
        false
    }
}

/// Runs `k` compiled for AVX-512 when [`eight_lanes`], else as [`with_widest`] (the same
/// bits either way).
#[inline(always)]
pub(crate) fn with_avx512<K: Wide>(k: K) -> K::Output {
    #[cfg(target_arch = "x86_64")]
    {
        if eight_lanes() {
            // SAFETY: `eight_lanes` checked that the CPU supports these features.
            return unsafe { avx512(k) };
        }
    }
    with_widest(k)
}

/// `k.run()` on the baseline target, whatever the CPU has (for tests of the paths).
#[cfg(test)]
pub(crate) fn baseline<K: Wide>(k: K) -> K::Output {
    k.run()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn avx2<K: Wide>(k: K) -> K::Output {
    k.run()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl")]
unsafe fn avx512<K: Wide>(k: K) -> K::Output {
    k.run()
}
