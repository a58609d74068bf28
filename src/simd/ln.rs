//! The natural logarithm over lanes, with the same bits on every CPU: the one-problem code,
//! the lanes and the rest of the crate call this one function (through [`crate::float`]).
//! The platform's `f64::ln` is glibc's, which picks an FMA variant at run time: with FMA
//! turned off (`GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA`) it returned other bits for 178
//! of 2 million arguments, and closed loops of the SVO and BayOpt strategies changed.
//!
//! Per lane: `x = 2^k m` with `m` in `[sqrt(1/2), sqrt(2))` from the bits, `f = m - 1`
//! (exact), and `ln(1 + f) = 2 atanh(s)` with `s = f / (2 + f)`, written as
//! `f - (f^2/2 - s (f^2/2 + R(s^2)))` so that `f`, which is exact, carries the result and the
//! rounded terms only its correction; `R(z)` is the rest of the atanh series,
//! `sum_{n>=1} 2 z^n / (2n + 1)` with `z = s^2 <= 0.02944`, as a polynomial. `k ln 2` is
//! added in two parts, the first exact for every `k`. Only correctly rounded additions,
//! multiplications and one division: no table, no FMA, so the lanes vectorise it. On 400k
//! arguments (tests) within 1 ulp of glibc's, whose error is under 0.52 ulp, and equal to it
//! for 96.6 %.
use super::{Lane, Mask};

/// `ln 2` to 32 bits (`k LN2_HI` is exact for `|k| < 2^21`), and the rest.
const LN2_HI: f64 = f64::from_bits(0x3FE6_2E42_FF00_0000);
const LN2_LO: f64 = -4.200_915_072_681_084_6e-11;

/// `R(z) / z` for `z = s^2` in `[0, 0.02944]`: the atanh series `sum_n 2 z^n / (2n + 3)`,
/// economised to degree 7 by Chebyshev polynomials (exact rational arithmetic on its first 25
/// terms); the error it adds to `ln` is under 0.005 ulp.
const ATANH: [f64; 8] = [
    0.666_666_666_666_666_6,
    0.400_000_000_000_008_85,
    0.285_714_285_708_007_6,
    0.222_222_223_923_032_62,
    0.181_817_955_821_035_66,
    0.153_862_426_349_323_26,
    0.132_686_996_948_893_55,
    0.130_873_486_686_174,
];

const MANTISSA: u64 = (1 << 52) - 1;
/// The mantissa bits of `sqrt(2)`: from there on `m` is halved and `k` raised by one.
const SQRT2_MANTISSA: u64 = 0x6_A09E_667F_3BCD;

/// `(k, m)` with `x = 2^k m` and `m` in `[sqrt(1/2), sqrt(2))`, for a positive normal `x`:
/// branch-free integer operations, which vectorise over lanes ([`Lane::split_exponent`]).
#[inline(always)]
pub(super) fn split_exponent(x: f64) -> (f64, f64) {
    let b = x.to_bits();
    let mant = b & MANTISSA;
    let half = u64::from(mant >= SQRT2_MANTISSA);
    // the biased exponent plus `half` as a float, exactly: 2^52 + e with e in its low bits
    let e = f64::from_bits(0x4330_0000_0000_0000 | ((b >> 52) + half)) - 4_503_599_627_370_496.0;
    (e - 1023.0, f64::from_bits(mant | ((1023 - half) << 52)))
}

/// `ln x` of every lane (see the module docs): `-inf` at zero, NaN below zero and for NaN.
#[inline(always)]
pub(crate) fn ln<L: Lane>(x: L) -> L {
    let (zero, inf) = (L::splat(0.0), L::splat(f64::INFINITY));
    // `x > 0 & x < inf` in this form: as two compares, LLVM turned it into a class test that
    // it lowered lane by lane in integer code
    let positive = x.gt(zero) & x.is_finite();
    // subnormals scaled by 2^54 (exact) into the normal range; the other non-positive-finite
    // arguments replaced by 1, their results set at the end
    let sub = x.lt(L::splat(f64::MIN_POSITIVE)) & positive;
    let xs = L::select(sub, x * f64::from_bits((1023 + 54) << 52), x);
    let (k, m) = L::select(positive, xs, L::splat(1.0)).split_exponent();
    let k = L::select(sub, k - 54.0, k);
    let f = m - 1.0;
    let s = f / (f + 2.0);
    let z = s * s;
    // Estrin's scheme: three levels of dependent operations instead of Horner's seven
    let (z2, c) = (z * z, &ATANH);
    let z4 = z2 * z2;
    let (p01, p23) = (z * c[1] + c[0], z * c[3] + c[2]);
    let (p45, p67) = (z * c[5] + c[4], z * c[7] + c[6]);
    let r = ((p23 * z2 + p01) + (p67 * z2 + p45) * z4) * z;
    let hfsq = f * f * 0.5;
    let v = k * LN2_HI - ((hfsq - (s * (hfsq + r) + k * LN2_LO)) - f);
    if positive.all() {
        return v;
    }
    let v = L::select(x.ge(inf), inf, v);
    let v = L::select(x.le(zero) & x.ge(zero), L::splat(f64::NEG_INFINITY), v);
    // negative numbers and NaN
    L::select(x.ge(zero), v, L::splat(f64::NAN))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::disallowed_methods)] // glibc's `f64::ln` is the independent reference
    use super::*;
    use crate::simd::F4;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Distance in ulps between two finite numbers of the same sign.
    fn ulps(a: f64, b: f64) -> u64 {
        let key = |v: f64| {
            let b = v.to_bits() as i64;
            if b < 0 {
                i64::MIN - b
            } else {
                b
            }
        };
        key(a).abs_diff(key(b))
    }

    #[test]
    fn special_arguments_give_the_ieee_results() {
        for (x, want) in [
            (0.0, f64::NEG_INFINITY),
            (-0.0, f64::NEG_INFINITY),
            (1.0, 0.0),
            (f64::INFINITY, f64::INFINITY),
        ] {
            assert_eq!(ln(x), want, "ln({x})");
        }
        for x in [-1.0, -1e-310, f64::NEG_INFINITY, f64::NAN, -f64::NAN] {
            assert!(ln(x).is_nan(), "ln({x}) = {}", ln(x));
        }
        assert_eq!(ln(1.0f64).to_bits(), 0, "+0, not -0");
        // 2^k: k ln 2 from the exact part and the rest, to the nearest double
        for k in [-1074i32, -1022, -54, -1, 1, 2, 100, 1023] {
            let x = if k >= -1022 {
                f64::from_bits(((k + 1023) as u64) << 52)
            } else {
                f64::from_bits(1 << (k + 1074))
            };
            let want = k as f64 * std::f64::consts::LN_2;
            assert!(ulps(ln(x), want) <= 1, "ln(2^{k}) = {} vs {want}", ln(x));
        }
    }

    #[test]
    fn within_one_ulp_of_glibc_everywhere() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut exact = 0usize;
        let n = 400_000;
        for i in 0..n {
            let x = match i % 4 {
                // any positive double, subnormals included
                0 => f64::from_bits(rng.random_range(1..0x7FF0_0000_0000_0000u64)),
                // near 1, where the result is small and relative accuracy matters
                1 => 1.0 + rng.random_range(-1.0..1.0) * 10f64.powi(-rng.random_range(1..16)),
                // around the halving threshold sqrt(2) and its half
                2 => {
                    std::f64::consts::SQRT_2
                        * rng.random_range(0.999..1.001)
                        * if rng.random::<bool>() { 1.0 } else { 0.5 }
                }
                // the closed loop's range: ratios and products of magnitude 1e-12 .. 1e12
                _ => 10f64.powf(rng.random_range(-12.0..12.0)),
            };
            let (got, want) = (ln(x), x.ln());
            assert!(ulps(got, want) <= 1, "ln({x:e}) = {got:e}, glibc {want:e}");
            exact += usize::from(got == want);
        }
        // measured: 96.6 % equal (the error is under 1 ulp, not under 0.52 as glibc's); a series
        // cut too short, or a lost low part of ln 2, would fall far below
        assert!(
            exact as f64 > 0.95 * n as f64,
            "{exact} of {n} equal to glibc's"
        );
    }

    #[test]
    fn four_lanes_give_the_one_lane_bits() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let special = [0.0, -0.0, -1.0, f64::NAN, f64::INFINITY, 5e-324, 1.0, 2.0];
        for _ in 0..10_000 {
            let xs: [f64; 4] = std::array::from_fn(|_| {
                if rng.random_range(0..8) == 0 {
                    special[rng.random_range(0..special.len())]
                } else {
                    10f64.powf(rng.random_range(-300.0..300.0))
                }
            });
            let got: F4 = ln(F4(xs));
            for (l, &x) in xs.iter().enumerate() {
                assert_eq!(got.get(l).to_bits(), ln(x).to_bits(), "lane {l}: ln({x:e})");
            }
        }
    }
}
