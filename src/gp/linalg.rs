//! Small dense kernels for the GP's triangular algebra on row-major `Vec<f64>` (n <= a few
//! hundred): the explicit inverse of the Cholesky factor turns every later triangular solve
//! into an independent-row matrix-vector product, which is several times faster than
//! forward substitution for the many candidate predictions of an acquisition search.
use nalgebra::DMatrix;

/// `L^-1` (row-major, zero above the diagonal) of a lower-triangular `l` with a positive
/// diagonal, by forward substitution on the unit vectors.
pub(crate) fn lower_inverse(l: &DMatrix<f64>) -> Vec<f64> {
    let n = l.nrows();
    let mut inv = vec![0.0; n * n];
    for j in 0..n {
        inv[j * n + j] = 1.0 / l[(j, j)];
        for i in j + 1..n {
            let mut s = 0.0;
            for k in j..i {
                s += l[(i, k)] * inv[k * n + j];
            }
            inv[i * n + j] = -s / l[(i, i)];
        }
    }
    inv
}

/// `K^-1 = L^-T L^-1` (full, row-major) from `L^-1`.
pub(crate) fn inverse_from_lower_inverse(linv: &[f64], n: usize) -> Vec<f64> {
    let mut out = vec![0.0; n * n];
    for a in 0..n {
        for b in 0..=a {
            let mut s = 0.0;
            for i in a..n {
                s += linv[i * n + a] * linv[i * n + b];
            }
            out[a * n + b] = s;
            out[b * n + a] = s;
        }
    }
    out
}

/// `L^-1 k`.
pub(crate) fn lower_matvec(linv: &[f64], n: usize, k: &[f64]) -> Vec<f64> {
    (0..n)
        .map(|i| {
            linv[i * n..i * n + i + 1]
                .iter()
                .zip(k)
                .map(|(a, b)| a * b)
                .sum()
        })
        .collect()
}

/// `L^-T v`.
pub(crate) fn lower_tr_matvec(linv: &[f64], n: usize, v: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; n];
    for i in 0..n {
        let vi = v[i];
        for (o, a) in out[..=i].iter_mut().zip(&linv[i * n..i * n + i + 1]) {
            *o += a * vi;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverses_and_products_match_nalgebra() {
        let n = 7;
        let a = DMatrix::from_fn(n, n, |i, j| {
            1.0 / (1.0 + i as f64 + j as f64) + if i == j { 1.0 } else { 0.0 }
        });
        let chol = nalgebra::Cholesky::new(a.clone()).unwrap();
        let l = chol.l();
        let linv = lower_inverse(&l);
        let kinv = inverse_from_lower_inverse(&linv, n);
        let want = a.try_inverse().unwrap();
        for i in 0..n {
            for j in 0..n {
                assert!((kinv[i * n + j] - want[(i, j)]).abs() < 1e-12, "({i},{j})");
                if j > i {
                    assert_eq!(linv[i * n + j], 0.0);
                }
            }
        }
        let k: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
        let v = lower_matvec(&linv, n, &k);
        let want_v = l
            .solve_lower_triangular(&nalgebra::DVector::from_vec(k.clone()))
            .unwrap();
        let w = lower_tr_matvec(&linv, n, &v);
        let want_w = l.tr_solve_lower_triangular(&want_v).unwrap();
        for i in 0..n {
            assert!((v[i] - want_v[i]).abs() < 1e-12 && (w[i] - want_w[i]).abs() < 1e-12);
        }
    }
}
