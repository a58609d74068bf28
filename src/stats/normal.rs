//! The standard normal distribution: density, distribution and survival functions with full
//! relative accuracy in the tails (p-values of large paired samples, Expected Improvement).
use crate::float;

/// 1/sqrt(2 pi).
const INV_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

/// Standard normal density.
pub fn pdf(z: f64) -> f64 {
    INV_SQRT_2PI * float::exp(-0.5 * z * z)
}

/// Standard normal distribution function Phi(z).
pub fn cdf(z: f64) -> f64 {
    0.5 * erfc(-z / std::f64::consts::SQRT_2)
}

/// Survival function 1 - Phi(z), accurate for large z.
pub fn sf(z: f64) -> f64 {
    0.5 * erfc(z / std::f64::consts::SQRT_2)
}

/// Complementary error function (libm's, accurate to a few ulp and in the far tail).
pub fn erfc(x: f64) -> f64 {
    libm::erfc(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_reference_values() {
        // scipy.stats.norm.cdf / sf
        let cases = [
            (0.0, 0.5),
            (1.0, 0.841_344_746_068_542_9),
            (-1.959_963_984_540_054, 0.025),
            (3.0, 0.998_650_101_968_369_9),
        ];
        for (z, p) in cases {
            assert!((cdf(z) - p).abs() < 1e-14, "cdf({z})");
        }
        // deep tail: sf(8) = 6.220960574271785e-16 (relative accuracy matters)
        assert!((sf(8.0) / 6.220_960_574_271_785e-16 - 1.0).abs() < 1e-12);
        assert!((pdf(0.0) - INV_SQRT_2PI).abs() < 1e-16);
    }

    #[test]
    fn cdf_is_the_integral_of_pdf() {
        // Simpson's rule from -10 to z, independent of erfc.
        for &z in &[-2.5, -0.3, 0.7, 1.9] {
            let n = 4000;
            let (a, h) = (-10.0, (z + 10.0) / n as f64);
            let mut s = pdf(a) + pdf(z);
            for i in 1..n {
                s += pdf(a + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
            }
            assert!((s * h / 3.0 - cdf(z)).abs() < 3e-7, "z={z}");
        }
    }
}
