//! The correctly rounded cube root over lanes, for the human's cubic (`hdv`): the one-problem
//! code and the lanes call this same function, so their bits agree on every machine; its
//! fallback, the `libm` crate's port of CORE-MATH's cube root, is correctly rounded, and so is
//! every result here.
//!
//! Per lane: an estimate from the exponent's bits, two Halley steps, then the exact residual
//! `x - y^3` in double-double arithmetic (Dekker's products, no FMA) gives the correction `e`
//! to far below an ulp; `y + e` rounded is the correctly rounded root unless `y + e` lies
//! within a safety margin of a rounding midpoint, which no argument reached in the tests. Zero,
//! subnormal, infinite and NaN arguments, and those near-midpoint cases, take `libm::cbrt`.
use super::{Lane, Mask};

/// Veltkamp's splitting constant `2^27 + 1`.
const SPLIT: f64 = 134_217_729.0;

/// `a b = p + q` exactly (Dekker), from correctly rounded operations only.
#[inline(always)]
fn two_product<L: Lane>(a: L, b: L) -> (L, L) {
    let p = a * b;
    let split = |v: L| {
        let c = v * SPLIT;
        let hi = c - (c - v);
        (hi, v - hi)
    };
    let ((ah, al), (bh, bl)) = (split(a), split(b));
    (p, ah * bh - p + ah * bl + al * bh + al * bl)
}

/// The cube root of every lane, correctly rounded (see the module docs).
#[inline(always)]
pub(crate) fn cbrt<L: Lane>(x: L) -> L {
    cbrt_counted(x).0
}

/// Arguments outside `(2^-900, 2^900)` in magnitude take `libm::cbrt`: there Halley's cubes,
/// or the double-double residual's low parts, would leave the normal range.
const RANGE: (f64, f64) = (
    f64::from_bits((1023 - 900) << 52),
    f64::from_bits((1023 + 900) << 52),
);

/// [`cbrt`] and the lanes that took `libm::cbrt`. Branch-free but for the start's integer
/// division and the rare fallback: branches per lane made LLVM compile the whole root lane by
/// lane.
#[inline(always)]
fn cbrt_counted<L: Lane>(x: L) -> (L, L::M) {
    let a = x.abs();
    // (NaN is in no range)
    let mut fallback = !(a.gt(L::splat(RANGE.0)) & a.lt(L::splat(RANGE.1)));
    let a = L::select(fallback, L::splat(1.0), a);
    // The exponent divided by three, with a mantissa correction: ~3 % off.
    let mut y = a;
    for i in 0..L::N {
        y.set(
            i,
            f64::from_bits(a.get(i).to_bits() / 3 + 0x2A9F_7893_782D_A1CE),
        );
    }
    let mut y = L::select(fallback, L::splat(1.0), y);
    for _ in 0..2 {
        // Halley: y (y^3 + 2a) / (2 y^3 + a), cubic convergence: 3.2 % -> 2.1e-5 -> 1.8e-14
        // (the worst of 200k arguments); the residual's correction squares that away.
        let y3 = y * y * y;
        // (the ratio first: y times the numerator would leave the normal range)
        y *= (y3 + a * 2.0) / (y3 * 2.0 + a);
    }
    // a - y^3 = (a - r) - s - t up to t's rounding, with y^2 = p + q, y p = r + s,
    // t = y q; `a - r` is exact (Sterbenz: r is within a few ulps of a).
    let (p, q) = two_product(y, y);
    let (r, s) = two_product(y, p);
    let t = y * q;
    let e = (a - r - s - t) / (p * 3.0);
    let z = y + e;
    // The rounding error of `y + e`, exactly (Knuth's two-sum).
    let zb = z - y;
    let err = (y - (z - zb)) + (e - zb);
    // Half the smaller spacing around `z`, less a margin of 2^-30 of it for the error of `e`
    // (under 2^-40 of an ulp: the residual's roundings, and the series' second term,
    // y 1.8e-14^2 / 3). Nearer a midpoint, `libm::cbrt` decides. `z` is a positive normal
    // number here, and `z (1 - 2^-53)` rounds to the float below it, so `below` is exactly
    // the spacing below `z`.
    let below = z - z * (1.0 - f64::EPSILON / 2.0);
    let safe = below * 0.5 * (1.0 - 1.0 / (1u64 << 30) as f64);
    // (false for a NaN error)
    fallback = fallback | !err.abs().lt(safe);
    let mut out = L::select(x.lt(L::splat(0.0)), -z, z);
    if fallback.any() {
        for i in 0..L::N {
            if fallback.test(i) {
                out.set(i, libm::cbrt(x.get(i)));
            }
        }
    }
    (out, fallback)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simd::F4;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// `x` as the lanes see it and as one number: both against the `libm` crate's correctly
    /// rounded cube root (CORE-MATH's).
    fn check(xs: [f64; 4]) {
        let got = cbrt(crate::simd::F4(xs));
        for (i, &x) in xs.iter().enumerate() {
            let want = libm::cbrt(x);
            assert_eq!(got.get(i).to_bits(), want.to_bits(), "cbrt({x:e}) lane");
            assert_eq!(cbrt(x).to_bits(), want.to_bits(), "cbrt({x:e})");
        }
    }

    #[test]
    fn cube_roots_are_those_of_the_correctly_rounded_libm() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        // Every binade, random mantissas and signs.
        for _ in 0..500_000 {
            check(std::array::from_fn(|_| {
                let bits = rng.random_range(1u64..0x7FF0_0000_0000_0000);
                let x = f64::from_bits(bits);
                if rng.random_bool(0.5) {
                    -x
                } else {
                    x
                }
            }));
        }
        // The magnitudes of the human's cubic, cubes and their neighbours (exact roots),
        // and the special values.
        for _ in 0..200_000 {
            check(std::array::from_fn(|_| {
                libm::pow(10f64, rng.random_range(-12.0..=12.0))
            }));
            let c = rng.random_range(1.0..=1e5f64).round();
            let cube = c * c * c;
            check([
                cube,
                f64::from_bits(cube.to_bits() + 1),
                f64::from_bits(cube.to_bits() - 1),
                -cube,
            ]);
        }
        check([0.0, -0.0, f64::INFINITY, f64::NAN]);
        check([f64::MIN_POSITIVE, 5e-324, -1e-310, f64::MAX]);
        check([f64::NEG_INFINITY, 1.0, 8.0, -27.0]);
    }

    #[test]
    fn the_spacing_below_a_positive_normal_number_from_one_product() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        // (from 2^-1021: at 2^-1022 the product is a tie that rounds back to `z`; the roots
        // here are above 2^-300)
        let powers = (2..2046u64).map(|e| f64::from_bits(e << 52));
        let near = powers.clone().map(|x| f64::from_bits(x.to_bits() + 1));
        let random = (0..200_000)
            .map(|_| f64::from_bits(rng.random_range(2u64 << 52..0x7FF0_0000_0000_0000)));
        for z in powers.chain(near).chain(random) {
            let below = z - f64::from_bits(z.to_bits() - 1);
            assert_eq!(z - z * (1.0 - f64::EPSILON / 2.0), below, "{z:e}");
        }
    }

    #[test]
    fn the_fallback_is_only_for_the_extreme_and_special_arguments() {
        let mut rng = ChaCha8Rng::seed_from_u64(29);
        for _ in 0..200_000 {
            let x = libm::pow(10f64, rng.random_range(-270.0..=270.0));
            let (y, fallback) = cbrt_counted(F4::splat(x));
            assert!(!fallback.any(), "cbrt({x:e}) fell back");
            assert_eq!(y.get(0).to_bits(), libm::cbrt(x).to_bits());
        }
        let (_, fallback) = cbrt_counted(crate::simd::F4([0.0, 1e-300, 1e300, f64::NAN]));
        assert!(fallback.all());
    }
}
