//! Small dense kernels for the GP's triangular algebra on row-major `Vec<f64>` (n <= a few
//! hundred): the explicit inverse of the Cholesky factor turns every later triangular solve
//! into an independent-row matrix-vector product, which is several times faster than
//! forward substitution for the many candidate predictions of an acquisition search.
use nalgebra::DMatrix;

/// Columns of `L^-1` (column `j` at `[j * n..]`, zero above the diagonal) of a
/// lower-triangular `l` with a positive diagonal: forward substitution on the unit vectors,
/// with contiguous column updates (nalgebra stores `l` column-major).
pub(crate) fn lower_inverse_columns(l: &DMatrix<f64>) -> Vec<f64> {
    let n = l.nrows();
    let ls = l.as_slice();
    let mut cols = vec![0.0; n * n];
    for j in 0..n {
        let x = &mut cols[j * n..(j + 1) * n];
        x[j] = 1.0;
        for k in j..n {
            let xk = x[k] / ls[k * n + k];
            x[k] = xk;
            if xk != 0.0 {
                for (xi, lik) in x[k + 1..].iter_mut().zip(&ls[k * n + k + 1..(k + 1) * n]) {
                    *xi -= lik * xk;
                }
            }
        }
    }
    cols
}

/// `L^-1` row-major (zero above the diagonal), for the matrix-vector products below.
pub(crate) fn lower_inverse(l: &DMatrix<f64>) -> Vec<f64> {
    let n = l.nrows();
    let cols = lower_inverse_columns(l);
    let mut rows = vec![0.0; n * n];
    for j in 0..n {
        for i in j..n {
            rows[i * n + j] = cols[j * n + i];
        }
    }
    rows
}

/// `K^-1 = L^-T L^-1` (full, row-major) from the columns of `L^-1`:
/// `(K^-1)_ab = col_a . col_b`.
pub(crate) fn inverse_from_columns(cols: &[f64], n: usize) -> Vec<f64> {
    let mut out = vec![0.0; n * n];
    for a in 0..n {
        for b in 0..=a {
            let s: f64 = cols[a * n + a..(a + 1) * n]
                .iter()
                .zip(&cols[b * n + a..(b + 1) * n])
                .map(|(p, q)| p * q)
                .sum();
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
    use crate::float;

    #[test]
    fn inverses_and_products_match_nalgebra() {
        let n = 7;
        let a = DMatrix::from_fn(n, n, |i, j| {
            1.0 / (1.0 + i as f64 + j as f64) + if i == j { 1.0 } else { 0.0 }
        });
        let chol = nalgebra::Cholesky::new(a.clone()).unwrap();
        let l = chol.l();
        let linv = lower_inverse(&l);
        let kinv = inverse_from_columns(&lower_inverse_columns(&l), n);
        let want = a.try_inverse().unwrap();
        for i in 0..n {
            for j in 0..n {
                assert!((kinv[i * n + j] - want[(i, j)]).abs() < 1e-12, "({i},{j})");
                if j > i {
                    assert_eq!(linv[i * n + j], 0.0);
                }
            }
        }
        let k: Vec<f64> = (0..n).map(|i| float::sin(i as f64)).collect();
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
