//! The standard normal distribution: density, distribution and survival functions with full
//! relative accuracy in the tails (needed for p-values of large paired samples).

/// 1/sqrt(2 pi).
const INV_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

/// Standard normal density.
pub fn pdf(z: f64) -> f64 {
    INV_SQRT_2PI * (-0.5 * z * z).exp()
}

/// Standard normal distribution function Phi(z).
pub fn cdf(z: f64) -> f64 {
    0.5 * erfc(-z / std::f64::consts::SQRT_2)
}

/// Survival function 1 - Phi(z), accurate for large z.
pub fn sf(z: f64) -> f64 {
    0.5 * erfc(z / std::f64::consts::SQRT_2)
}

/// Complementary error function with relative error below ~1.2e-7 everywhere (the Chebyshev
/// fit `erfcc` of Numerical Recipes): ample for p-values, and it never underflows early.
pub fn erfc(x: f64) -> f64 {
    if x.is_nan() {
        return f64::NAN;
    }
    let t = 1.0 / (1.0 + 0.5 * x.abs());
    let poly = -x * x - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let approx = t * poly.exp();
    if x >= 0.0 {
        approx
    } else {
        2.0 - approx
    }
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
            assert!((cdf(z) - p).abs() < 2e-7 * p.max(1e-300), "cdf({z})");
        }
        // deep tail: sf(8) = 6.220960574271785e-16 (relative accuracy matters)
        assert!((sf(8.0) / 6.220_960_574_271_785e-16 - 1.0).abs() < 1e-6);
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
