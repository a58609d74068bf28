//! Numbers of several independent MPC problems at once, one problem per lane.
//!
//! The interior-point method and its kernels are written once, generic over [`Lane`]: `f64`
//! is one problem (the one-loop path), [`F4`] is four problems side by side, whose
//! element-wise operations the compiler turns into SIMD instructions (two SSE2 or one AVX
//! instruction per operation). Every operation of a lane is the scalar operation on that
//! lane's number, in the same order, so a lane's bits equal the one-loop path's on every
//! instruction set: additions, multiplications, divisions and square roots are correctly
//! rounded in both, nothing is contracted into FMAs (Rust never contracts), and `ln` is the
//! crate's own, written over lanes ([`super::ln`]). Control flow that differs between lanes
//! is written with masks: a lane whose branch is not taken keeps its value
//! ([`Lane::select`]).
use std::ops::{Add, AddAssign, BitAnd, BitOr, Div, Mul, MulAssign, Neg, Not, Sub, SubAssign};

/// Lane masks: one truth value per lane.
pub(crate) trait Mask:
    Copy + BitAnd<Output = Self> + BitOr<Output = Self> + Not<Output = Self>
{
    fn splat(b: bool) -> Self;
    fn any(self) -> bool;
    fn all(self) -> bool;
    fn test(self, lane: usize) -> bool;
    /// This mask with lane `lane` set to `b`.
    fn set_lane(self, lane: usize, b: bool) -> Self;
}

/// A number per lane.
pub(crate) trait Lane:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f64, Output = Self>
    + Sub<f64, Output = Self>
    + Mul<f64, Output = Self>
    + Div<f64, Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + MulAssign<f64>
{
    type M: Mask;
    /// Number of lanes.
    const N: usize;
    fn splat(v: f64) -> Self;
    fn get(self, lane: usize) -> f64;
    fn set(&mut self, lane: usize, v: f64);
    fn sqrt(self) -> Self;
    fn abs(self) -> Self;
    fn signum(self) -> Self;
    /// The crate's own logarithm of every lane ([`super::ln`]), the one-loop path's too.
    fn ln(self) -> Self;
    /// `(k, m)` with `self = 2^k m`, `m` in `[sqrt(1/2), sqrt(2))`, of every lane holding a
    /// positive normal number (the logarithm's reduction).
    fn split_exponent(self) -> (Self, Self);
    /// `f64::max` / `f64::min` of every lane (a NaN operand yields the other one).
    fn max(self, o: Self) -> Self;
    fn min(self, o: Self) -> Self;
    /// `if o > self { o } else { self }` per lane (the interior point's NaN-blind max).
    fn fmax(self, o: Self) -> Self;
    /// `if o < self { o } else { self }` per lane: [`Lane::fmax`] mirrored.
    fn fmin(self, o: Self) -> Self;
    fn gt(self, o: Self) -> Self::M;
    fn ge(self, o: Self) -> Self::M;
    fn lt(self, o: Self) -> Self::M;
    fn le(self, o: Self) -> Self::M;
    fn is_finite(self) -> Self::M;
    /// `a` where `m`, else `b`, per lane.
    fn select(m: Self::M, a: Self, b: Self) -> Self;
    /// `v` limited to `[lo, hi]` (see `problem::clip`).
    #[inline(always)]
    fn clip(self, lo: Self, hi: Self) -> Self {
        self.max(lo).min(hi)
    }
}

impl Mask for bool {
    #[inline(always)]
    fn splat(b: bool) -> Self {
        b
    }
    #[inline(always)]
    fn any(self) -> bool {
        self
    }
    #[inline(always)]
    fn all(self) -> bool {
        self
    }
    #[inline(always)]
    fn test(self, _: usize) -> bool {
        self
    }
    #[inline(always)]
    fn set_lane(self, _: usize, b: bool) -> Self {
        b
    }
}

impl Lane for f64 {
    type M = bool;
    const N: usize = 1;
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn get(self, _: usize) -> f64 {
        self
    }
    #[inline(always)]
    fn set(&mut self, _: usize, v: f64) {
        *self = v;
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline(always)]
    fn signum(self) -> Self {
        f64::signum(self)
    }
    #[inline(always)]
    fn ln(self) -> Self {
        super::ln(self)
    }
    #[inline(always)]
    fn split_exponent(self) -> (Self, Self) {
        super::ln::split_exponent(self)
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        f64::max(self, o)
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        f64::min(self, o)
    }
    #[inline(always)]
    fn fmax(self, o: Self) -> Self {
        if o > self {
            o
        } else {
            self
        }
    }
    #[inline(always)]
    fn fmin(self, o: Self) -> Self {
        if o < self {
            o
        } else {
            self
        }
    }
    #[inline(always)]
    fn gt(self, o: Self) -> bool {
        self > o
    }
    #[inline(always)]
    fn ge(self, o: Self) -> bool {
        self >= o
    }
    #[inline(always)]
    fn lt(self, o: Self) -> bool {
        self < o
    }
    #[inline(always)]
    fn le(self, o: Self) -> bool {
        self <= o
    }
    #[inline(always)]
    fn is_finite(self) -> bool {
        f64::is_finite(self)
    }
    #[inline(always)]
    fn select(m: bool, a: Self, b: Self) -> Self {
        if m {
            a
        } else {
            b
        }
    }
}

/// Lane types of one width: the numbers `$F` (`$n` lanes of `f64`, aligned as one register of
/// that width, so that a vector load never straddles two cache lines) and their masks `$M`,
/// all ones or all zeros per lane (what SIMD comparisons produce, so that selects are bitwise
/// blends).
macro_rules! lanes {
    ($F:ident, $M:ident, $n:literal, $align:literal) => {
        #[derive(Debug, Clone, Copy, PartialEq)]
        #[repr(C, align($align))]
        pub(crate) struct $F(pub [f64; $n]);

        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        #[repr(C, align($align))]
        pub(crate) struct $M(pub [u64; $n]);

        impl BitAnd for $M {
            type Output = Self;
            #[inline(always)]
            fn bitand(self, o: Self) -> Self {
                $M(std::array::from_fn(|i| self.0[i] & o.0[i]))
            }
        }
        impl BitOr for $M {
            type Output = Self;
            #[inline(always)]
            fn bitor(self, o: Self) -> Self {
                $M(std::array::from_fn(|i| self.0[i] | o.0[i]))
            }
        }
        impl Not for $M {
            type Output = Self;
            #[inline(always)]
            fn not(self) -> Self {
                $M(std::array::from_fn(|i| !self.0[i]))
            }
        }

        impl Mask for $M {
            #[inline(always)]
            fn splat(b: bool) -> Self {
                $M([ones(b); $n])
            }
            #[inline(always)]
            fn any(self) -> bool {
                self.0.iter().fold(0, |a, &m| a | m) != 0
            }
            #[inline(always)]
            fn all(self) -> bool {
                self.0.iter().fold(u64::MAX, |a, &m| a & m) != 0
            }
            #[inline(always)]
            fn test(self, lane: usize) -> bool {
                self.0[lane] != 0
            }
            #[inline(always)]
            fn set_lane(mut self, lane: usize, b: bool) -> Self {
                self.0[lane] = ones(b);
                self
            }
        }

        lane_binop!($F, Add, add, +, AddAssign, add_assign);
        lane_binop!($F, Sub, sub, -, SubAssign, sub_assign);
        lane_binop!($F, Mul, mul, *, MulAssign, mul_assign);

        impl Div for $F {
            type Output = Self;
            #[inline(always)]
            fn div(self, o: Self) -> Self {
                $F(std::array::from_fn(|i| self.0[i] / o.0[i]))
            }
        }
        impl Div<f64> for $F {
            type Output = Self;
            #[inline(always)]
            fn div(self, o: f64) -> Self {
                $F(std::array::from_fn(|i| self.0[i] / o))
            }
        }
        impl MulAssign<f64> for $F {
            #[inline(always)]
            fn mul_assign(&mut self, o: f64) {
                *self = *self * o;
            }
        }
        impl Neg for $F {
            type Output = Self;
            #[inline(always)]
            fn neg(self) -> Self {
                $F(std::array::from_fn(|i| -self.0[i]))
            }
        }

        impl $F {
            #[inline(always)]
            fn map(self, f: impl Fn(f64) -> f64) -> Self {
                $F(std::array::from_fn(|i| f(self.0[i])))
            }
            #[inline(always)]
            fn zip(self, o: Self, f: impl Fn(f64, f64) -> f64) -> Self {
                $F(std::array::from_fn(|i| f(self.0[i], o.0[i])))
            }
            #[inline(always)]
            fn cmp(self, o: Self, f: impl Fn(f64, f64) -> bool) -> $M {
                $M(std::array::from_fn(|i| ones(f(self.0[i], o.0[i]))))
            }
        }

        impl Lane for $F {
            type M = $M;
            const N: usize = $n;
            #[inline(always)]
            fn splat(v: f64) -> Self {
                $F([v; $n])
            }
            #[inline(always)]
            fn get(self, lane: usize) -> f64 {
                self.0[lane]
            }
            #[inline(always)]
            fn set(&mut self, lane: usize, v: f64) {
                self.0[lane] = v;
            }
            #[inline(always)]
            fn sqrt(self) -> Self {
                self.map(f64::sqrt)
            }
            #[inline(always)]
            fn abs(self) -> Self {
                self.map(f64::abs)
            }
            #[inline(always)]
            fn signum(self) -> Self {
                self.map(f64::signum)
            }
            #[inline(always)]
            fn ln(self) -> Self {
                super::ln(self)
            }
            #[inline(always)]
            fn split_exponent(self) -> (Self, Self) {
                let km = self.0.map(super::ln::split_exponent);
                ($F(km.map(|(k, _)| k)), $F(km.map(|(_, m)| m)))
            }
            #[inline(always)]
            fn max(self, o: Self) -> Self {
                self.zip(o, f64::max)
            }
            #[inline(always)]
            fn min(self, o: Self) -> Self {
                self.zip(o, f64::min)
            }
            #[inline(always)]
            fn fmax(self, o: Self) -> Self {
                self.zip(o, <f64 as Lane>::fmax)
            }
            #[inline(always)]
            fn fmin(self, o: Self) -> Self {
                self.zip(o, <f64 as Lane>::fmin)
            }
            #[inline(always)]
            fn gt(self, o: Self) -> $M {
                self.cmp(o, |a, b| a > b)
            }
            #[inline(always)]
            fn ge(self, o: Self) -> $M {
                self.cmp(o, |a, b| a >= b)
            }
            #[inline(always)]
            fn lt(self, o: Self) -> $M {
                self.cmp(o, |a, b| a < b)
            }
            #[inline(always)]
            fn le(self, o: Self) -> $M {
                self.cmp(o, |a, b| a <= b)
            }
            #[inline(always)]
            fn is_finite(self) -> $M {
                // `x - x` is +0 for a finite `x` and NaN for NaN and both infinities. (`|x| <
                // inf` gave the same mask, but LLVM turned it into a class test that it
                // lowered lane by lane in integer code, with its `and`s and `or`s.)
                #[allow(clippy::eq_op)] // `x - x` is the test, not a zero
                let d = self - self;
                d.cmp($F::splat(0.0), |a, b| a <= b)
            }
            #[inline(always)]
            fn select(m: $M, a: Self, b: Self) -> Self {
                $F(std::array::from_fn(|i| {
                    f64::from_bits((a.0[i].to_bits() & m.0[i]) | (b.0[i].to_bits() & !m.0[i]))
                }))
            }
        }
    };
}

macro_rules! lane_binop {
    ($F:ident, $tr:ident, $f:ident, $op:tt, $atr:ident, $af:ident) => {
        impl $tr for $F {
            type Output = Self;
            #[inline(always)]
            fn $f(self, o: Self) -> Self {
                $F(std::array::from_fn(|i| self.0[i] $op o.0[i]))
            }
        }
        impl $tr<f64> for $F {
            type Output = Self;
            #[inline(always)]
            fn $f(self, o: f64) -> Self {
                $F(std::array::from_fn(|i| self.0[i] $op o))
            }
        }
        impl $atr for $F {
            #[inline(always)]
            fn $af(&mut self, o: Self) {
                *self = *self $op o;
            }
        }
    };
}

#[inline(always)]
fn ones(b: bool) -> u64 {
    if b {
        u64::MAX
    } else {
        0
    }
}

// Four lanes: one AVX register (two SSE2 or NEON registers).
lanes!(F4, M4, 4, 32);
// Eight lanes: one AVX-512 register (only the MPC's solver uses them, on AVX-512 machines).
lanes!(F8, M8, 8, 64);

#[cfg(test)]
mod tests {
    use super::*;

    /// Values that exercise every special case: signed zeros, subnormals, infinities, NaN.
    const SPECIAL: [f64; 12] = [
        0.0,
        -0.0,
        1.0,
        -2.5,
        5e-324,
        -1e-310,
        1e308,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NAN,
        0.1,
        3.0,
    ];

    /// Every operation of the `$n`-lane type, lane by lane, against the `f64` one.
    macro_rules! per_lane_test {
        ($name:ident, $F:ident, $M:ident, $n:literal) => {
            #[test]
            fn $name() {
                let n = SPECIAL.len();
                for i in 0..n {
                    for j in 0..n {
                        // different pairs per vector, so lanes cannot be confused
                        let a = $F(std::array::from_fn(|k| SPECIAL[(i + k) % n]));
                        let b = $F(std::array::from_fn(|k| SPECIAL[(j + 3 * k) % n]));
                        let bits = |v: $F| v.0.map(f64::to_bits);
                        for k in 0..$n {
                            let (x, y) = (a.0[k], b.0[k]);
                            let same = |v: $F, s: f64| assert_eq!(v.0[k].to_bits(), s.to_bits());
                            same(a + b, x + y);
                            same(a - b, x - y);
                            same(a * b, x * y);
                            same(a / b, x / y);
                            same(-a, -x);
                            same(a * 0.7, x * 0.7);
                            same(a.sqrt(), x.sqrt());
                            same(a.abs(), x.abs());
                            same(a.signum(), x.signum());
                            same(a.ln(), Lane::ln(x));
                            same(a.max(b), x.max(y));
                            same(a.min(b), x.min(y));
                            same(a.fmax(b), Lane::fmax(x, y));
                            same(a.fmin(b), Lane::fmin(x, y));
                            same(a.clip(b, $F::splat(2.0)), Lane::clip(x, y, 2.0));
                            assert_eq!(a.gt(b).test(k), x > y);
                            assert_eq!(a.ge(b).test(k), x >= y);
                            assert_eq!(a.lt(b).test(k), x < y);
                            assert_eq!(a.le(b).test(k), x <= y);
                            assert_eq!(a.is_finite().test(k), x.is_finite());
                            let m = a.gt(b);
                            same($F::select(m, a, b), if x > y { x } else { y });
                        }
                        assert_eq!(bits(a), bits($F::select($M::splat(true), a, b)));
                    }
                }
            }
        };
    }
    per_lane_test!(every_f4_operation_is_the_scalar_one_per_lane, F4, M4, 4);
    per_lane_test!(every_f8_operation_is_the_scalar_one_per_lane, F8, M8, 8);

    #[test]
    fn wide_lanes_are_aligned_as_their_registers() {
        assert_eq!(std::mem::align_of::<F4>(), 32);
        assert_eq!(std::mem::align_of::<F8>(), 64);
        assert_eq!(std::mem::size_of::<[F8; 3]>(), 3 * 64);
    }

    #[test]
    fn masks_reduce_over_lanes() {
        let m = F4([1.0, 2.0, 3.0, 4.0]).gt(F4::splat(2.5));
        assert!(m.any() && !m.all());
        assert!(!(m & !m).any() && (m | !m).all());
        assert_eq!(
            (0..4).map(|k| m.test(k)).collect::<Vec<_>>(),
            [false, false, true, true]
        );
    }
}
