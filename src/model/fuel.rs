//! CAV fuel consumption (SPEC sec. 6): the Kamal et al. (2012) polynomial
//! `b0 + b1 v + b2 v^2 + b3 v^3 + max(a, 0) (c0 + c1 v + c2 v^2)` in ml/s, integrated exactly
//! along `v(t) = v_k + a t` over a step or part of one.

use crate::simd::Lane;

/// Speed coefficients b0..b3.
pub const B: [f64; 4] = [0.1569, 2.450e-2, -7.415e-4, 5.975e-5];
/// Acceleration coefficients c0..c2.
pub const C: [f64; 3] = [0.07224, 9.681e-2, 1.075e-3];

/// Instantaneous fuel rate (ml/s) at speed `v` and acceleration `a`.
pub fn rate(v: f64, a: f64) -> f64 {
    rate_lanes(v, a)
}

/// [`rate`] of every lane, in the same operations.
#[inline(always)]
fn rate_lanes<L: Lane>(v: L, a: L) -> L {
    let s = L::splat;
    let speed = s(B[0]) + v * (s(B[1]) + v * (s(B[2]) + v * B[3]));
    speed + a.max(s(0.0)) * (s(C[0]) + v * (s(C[1]) + v * C[2]))
}

/// Fuel (ml) used over `[0, tau]` with constant acceleration `a` from speed `v0`, in closed
/// form. The moments `int_0^tau (v0 + a t)^n dt` are expanded in `t`, so the formula has no
/// `1/a` and stays exact as `a -> 0`.
pub fn integral(v0: f64, a: f64, tau: f64) -> f64 {
    let (t1, t2, t3, t4) = (tau, tau * tau, tau * tau * tau, tau * tau * tau * tau);
    let m0 = t1;
    let m1 = v0 * t1 + a * t2 / 2.0;
    let m2 = v0 * v0 * t1 + v0 * a * t2 + a * a * t3 / 3.0;
    let m3 = v0 * v0 * v0 * t1 + 1.5 * v0 * v0 * a * t2 + v0 * a * a * t3 + a * a * a * t4 / 4.0;
    let speed = B[0] * m0 + B[1] * m1 + B[2] * m2 + B[3] * m3;
    let accel = a.max(0.0) * (C[0] * m0 + C[1] * m1 + C[2] * m2);
    speed + accel
}

/// Points of the authors' Riemann sum.
pub const RIEMANN_POINTS: usize = 1000;

/// The authors' fuel over one step (SPEC sec. 9): a right Riemann sum of the rate at the
/// speeds `v0 + i a dt / n`, `i = 1..=n`, `n = 1000`, each weighted `dt / n`. Its error
/// against [`integral`] is O(1/n).
pub fn right_riemann(v0: f64, a: f64, dt: f64) -> f64 {
    right_riemann_lanes(v0, a, dt)
}

/// [`right_riemann`] of several steps at once, one per lane, with the same bits: the sum is
/// two chains of 1000 dependent additions, so lanes make it nearly free.
#[inline(always)]
pub(crate) fn right_riemann_lanes<L: Lane>(v0: L, a: L, dt: f64) -> L {
    let h = dt / RIEMANN_POINTS as f64;
    let ah = a * h;
    let mut v = v0;
    let mut e = L::splat(0.0);
    for _ in 0..RIEMANN_POINTS {
        v += ah;
        e += rate_lanes(v, a) * h;
    }
    e
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Composite Simpson quadrature of the rate: an independent computation.
    fn simpson(v0: f64, a: f64, tau: f64, n: usize) -> f64 {
        let h = tau / n as f64;
        let f = |t: f64| rate(v0 + a * t, a);
        let mut s = f(0.0) + f(tau);
        for i in 1..n {
            let w = if i % 2 == 1 { 4.0 } else { 2.0 };
            s += w * f(i as f64 * h);
        }
        s * h / 3.0
    }

    #[test]
    fn closed_form_matches_quadrature() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..2000 {
            let v0 = rng.random_range(0.0..14.0);
            let a = rng.random_range(-5.0..3.0_f64);
            let a = a.max(-v0 / 0.2);
            let tau = rng.random_range(0.0..0.2);
            let exact = integral(v0, a, tau);
            let quad = simpson(v0, a, tau, 200);
            assert!(
                (exact - quad).abs() <= 1e-12 + 1e-10 * quad.abs(),
                "{v0} {a} {tau}: {exact} vs {quad}"
            );
        }
    }

    #[test]
    fn constant_speed_is_rate_times_time_and_splits_additively() {
        assert!((integral(10.0, 0.0, 0.2) - 0.2 * rate(10.0, 0.0)).abs() < 1e-15);
        // Integrating [0, 0.2] equals [0, 0.07] + [0.07, 0.2] from the speed reached at 0.07.
        let (v0, a) = (4.0, 2.5);
        let whole = integral(v0, a, 0.2);
        let parts = integral(v0, a, 0.07) + integral(v0 + a * 0.07, a, 0.13);
        assert!((whole - parts).abs() < 1e-14);
        // Braking costs only the speed part.
        let braking = integral(8.0, -3.0, 0.2);
        assert!(braking < integral(8.0, 0.0, 0.2));
        assert!(integral(8.0, 1.0, 0.0) == 0.0);
    }

    /// The authors' 1000-point right Riemann sum against the exact integral, within the
    /// first-order bound `dt h max|f'| / 2` (h = dt / 1000) of a right Riemann sum.
    #[test]
    fn right_riemann_sum_is_within_its_error_bound() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..500 {
            let v0 = rng.random_range(0.0..14.0);
            let a = rng.random_range(-5.0..3.0);
            let dt = 0.2;
            let exact = integral(v0, a, dt);
            let sum = right_riemann(v0, a, dt);
            let df = (0..=1000)
                .map(|i| {
                    let t = dt * i as f64 / 1000.0;
                    let e = 1e-6;
                    ((rate(v0 + a * (t + e), a) - rate(v0 + a * (t - e), a)) / (2.0 * e)).abs()
                })
                .fold(0.0, f64::max);
            let h = dt / RIEMANN_POINTS as f64;
            let bound = dt * h * df / 2.0 * 1.01 + 1e-13;
            assert!(
                (sum - exact).abs() <= bound,
                "{v0} {a}: {sum} vs {exact}, bound {bound}"
            );
        }
        // constant speed: the sum is dt f(v0) up to rounding
        assert!((right_riemann(8.0, 0.0, 0.2) - 0.2 * rate(8.0, 0.0)).abs() < 1e-14);
    }

    #[test]
    fn riemann_sums_across_lanes_have_the_bits_of_one_at_a_time() {
        use crate::simd::{Lane, F4};
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..2_000 {
            let v0: [f64; 4] = std::array::from_fn(|_| rng.random_range(0.0..=20.0));
            let a: [f64; 4] = std::array::from_fn(|_| rng.random_range(-6.0..=3.0));
            let got: F4 = right_riemann_lanes(F4(v0), F4(a), 0.2);
            for i in 0..4 {
                // The sum as written before the lanes, with the rate spelled out.
                let (h, mut v, mut want) = (0.2 / 1000.0, v0[i], 0.0);
                for _ in 0..1000 {
                    v += a[i] * h;
                    let speed = B[0] + v * (B[1] + v * (B[2] + v * B[3]));
                    want += (speed + a[i].max(0.0) * (C[0] + v * (C[1] + v * C[2]))) * h;
                }
                assert_eq!(got.get(i).to_bits(), want.to_bits());
                assert_eq!(right_riemann(v0[i], a[i], 0.2).to_bits(), want.to_bits());
            }
        }
    }
}
