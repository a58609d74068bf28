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
