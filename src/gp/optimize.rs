//! Bound-constrained quasi-Newton minimisation (projected BFGS) for the small smooth problems
//! of this crate: GP hyperparameters in log space (d + 2 variables) and the refinement of
//! acquisition maxima inside the BO box (d variables).
//!
//! Each iteration fixes the variables at a bound whose gradient points outwards, takes the
//! BFGS direction in the free variables (inverse-Hessian approximation, reset when it stops
//! being a descent direction) and backtracks along the projected path `P(x + t p)` until the
//! Armijo condition holds. Non-finite objective values are treated as failed steps.

/// Why a minimisation stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Termination {
    /// Projected gradient below tolerance.
    Converged,
    /// Relative change of the objective below tolerance.
    Stalled,
    /// No step along the projected direction decreased the objective.
    LineSearchFailed,
    /// Iteration limit reached.
    MaxIterations,
}

/// Result of [`minimize_box`].
#[derive(Debug, Clone, PartialEq)]
pub struct Minimum {
    pub x: Vec<f64>,
    pub value: f64,
    pub iterations: usize,
    pub evaluations: usize,
    pub termination: Termination,
}

/// Tolerances of [`minimize_box`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxOptions {
    pub max_iterations: usize,
    /// Stop when the infinity norm of the projected gradient is below this.
    pub gradient_tolerance: f64,
    /// Stop when `|f_k - f_{k+1}| <= tol * (1 + |f_k|)`.
    pub value_tolerance: f64,
}

impl Default for BoxOptions {
    fn default() -> Self {
        BoxOptions {
            max_iterations: 200,
            gradient_tolerance: 1e-6,
            value_tolerance: 1e-10,
        }
    }
}

/// Minimises `f` over the box `[lower, upper]` from `x0` (clamped into the box). `f` writes
/// the gradient into its second argument and returns the value; it may return a non-finite
/// value where undefined (such points are never accepted).
pub fn minimize_box<F>(
    mut f: F,
    x0: &[f64],
    lower: &[f64],
    upper: &[f64],
    opts: &BoxOptions,
) -> Minimum
where
    F: FnMut(&[f64], &mut [f64]) -> f64,
{
    let n = x0.len();
    assert!(
        lower.len() == n && upper.len() == n,
        "bounds and start differ in length"
    );
    let project = |x: &mut [f64]| {
        for i in 0..n {
            x[i] = x[i].clamp(lower[i], upper[i]);
        }
    };
    let mut x = x0.to_vec();
    project(&mut x);
    let mut g = vec![0.0; n];
    let mut fx = f(&x, &mut g);
    let mut evaluations = 1;
    if !fx.is_finite() {
        return Minimum {
            x,
            value: fx,
            iterations: 0,
            evaluations,
            termination: Termination::LineSearchFailed,
        };
    }
    let mut h = identity(n);
    let mut termination = Termination::MaxIterations;
    let mut iterations = 0;
    let mut g_new = vec![0.0; n];
    while iterations < opts.max_iterations {
        // Free variables: not at a bound with the gradient pushing outwards.
        let free: Vec<bool> = (0..n)
            .map(|i| !((x[i] <= lower[i] && g[i] > 0.0) || (x[i] >= upper[i] && g[i] < 0.0)))
            .collect();
        let pg = (0..n)
            .filter(|&i| free[i])
            .map(|i| g[i].abs())
            .fold(0.0, f64::max);
        if pg <= opts.gradient_tolerance {
            termination = Termination::Converged;
            break;
        }
        iterations += 1;
        let mut p = vec![0.0; n];
        for i in (0..n).filter(|&i| free[i]) {
            p[i] = -(0..n)
                .filter(|&j| free[j])
                .map(|j| h[i][j] * g[j])
                .sum::<f64>();
        }
        let slope: f64 = (0..n).map(|i| p[i] * g[i]).sum();
        if slope >= 0.0 || !slope.is_finite() {
            h = identity(n);
            for i in 0..n {
                p[i] = if free[i] { -g[i] } else { 0.0 };
            }
        }
        // First step of steepest descent: scale to a unit-length move.
        let pn = p.iter().map(|v| v * v).sum::<f64>().sqrt();
        let mut t = if iterations == 1 || h_is_identity(&h) {
            (1.0 / pn).min(1.0)
        } else {
            1.0
        };
        let mut accepted = None;
        for _ in 0..40 {
            let mut xt: Vec<f64> = (0..n).map(|i| x[i] + t * p[i]).collect();
            project(&mut xt);
            let decrease: f64 = (0..n).map(|i| g[i] * (xt[i] - x[i])).sum();
            if decrease < 0.0 {
                let ft = f(&xt, &mut g_new);
                evaluations += 1;
                if ft.is_finite() && ft <= fx + 1e-4 * decrease {
                    accepted = Some((xt, ft));
                    break;
                }
            } else if xt == x {
                break;
            }
            t *= 0.5;
        }
        let Some((xt, ft)) = accepted else {
            termination = Termination::LineSearchFailed;
            break;
        };
        let s: Vec<f64> = (0..n).map(|i| xt[i] - x[i]).collect();
        let y: Vec<f64> = (0..n).map(|i| g_new[i] - g[i]).collect();
        let sy: f64 = s.iter().zip(&y).map(|(a, b)| a * b).sum();
        let ss: f64 = s.iter().map(|a| a * a).sum();
        let yy: f64 = y.iter().map(|a| a * a).sum();
        if sy > 1e-12 * (ss * yy).sqrt() && sy > 0.0 {
            if h_is_identity(&h) {
                // Shanno-Phua scaling of the initial inverse Hessian.
                let gamma = sy / yy;
                for (i, row) in h.iter_mut().enumerate() {
                    row[i] = gamma;
                }
            }
            bfgs_update(&mut h, &s, &y, sy);
        }
        let old = fx;
        x = xt;
        fx = ft;
        g.copy_from_slice(&g_new);
        if (old - fx).abs() <= opts.value_tolerance * (1.0 + old.abs()) {
            termination = Termination::Stalled;
            break;
        }
    }
    Minimum {
        x,
        value: fx,
        iterations,
        evaluations,
        termination,
    }
}

fn identity(n: usize) -> Vec<Vec<f64>> {
    (0..n)
        .map(|i| (0..n).map(|j| if i == j { 1.0 } else { 0.0 }).collect())
        .collect()
}

fn h_is_identity(h: &[Vec<f64>]) -> bool {
    h.iter().enumerate().all(|(i, r)| {
        r.iter()
            .enumerate()
            .all(|(j, &v)| v == if i == j { 1.0 } else { 0.0 })
    })
}

/// `H <- (I - rho s y') H (I - rho y s') + rho s s'`, `rho = 1 / s'y`.
fn bfgs_update(h: &mut [Vec<f64>], s: &[f64], y: &[f64], sy: f64) {
    let n = s.len();
    let rho = 1.0 / sy;
    let hy: Vec<f64> = (0..n)
        .map(|i| (0..n).map(|j| h[i][j] * y[j]).sum())
        .collect();
    let yhy: f64 = (0..n).map(|i| y[i] * hy[i]).sum();
    for i in 0..n {
        for j in 0..n {
            h[i][j] += -rho * (hy[i] * s[j] + s[i] * hy[j]) + (rho * rho * yhy + rho) * s[i] * s[j];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rosenbrock(x: &[f64], g: &mut [f64]) -> f64 {
        g[0] = -2.0 * (1.0 - x[0]) - 400.0 * x[0] * (x[1] - x[0] * x[0]);
        g[1] = 200.0 * (x[1] - x[0] * x[0]);
        (1.0 - x[0]).powi(2) + 100.0 * (x[1] - x[0] * x[0]).powi(2)
    }

    #[test]
    fn finds_the_unconstrained_rosenbrock_minimum() {
        let m = minimize_box(
            rosenbrock,
            &[-1.2, 1.0],
            &[-5.0, -5.0],
            &[5.0, 5.0],
            &BoxOptions::default(),
        );
        assert!(
            (m.x[0] - 1.0).abs() < 1e-4 && (m.x[1] - 1.0).abs() < 1e-4,
            "{m:?}"
        );
    }

    #[test]
    fn stops_on_an_active_bound_with_the_kkt_point_of_a_quadratic() {
        // min (x - 2)^2 + (y + 1)^2 + x y over [0, 1] x [0, 3]: x = 1 (bound), y = 0 (bound,
        // gradient 2 (y + 1) + x = 3 > 0 pushes out).
        let f = |x: &[f64], g: &mut [f64]| {
            g[0] = 2.0 * (x[0] - 2.0) + x[1];
            g[1] = 2.0 * (x[1] + 1.0) + x[0];
            (x[0] - 2.0).powi(2) + (x[1] + 1.0).powi(2) + x[0] * x[1]
        };
        let m = minimize_box(
            f,
            &[0.5, 2.0],
            &[0.0, 0.0],
            &[1.0, 3.0],
            &BoxOptions::default(),
        );
        assert_eq!(m.x, vec![1.0, 0.0], "{m:?}");
        // Interior case: over [-10, 10]^2 the minimum solves 2x + y = 4, x + 2y = -2.
        let m = minimize_box(
            f,
            &[0.0, 0.0],
            &[-10.0, -10.0],
            &[10.0, 10.0],
            &BoxOptions::default(),
        );
        assert!(
            (m.x[0] - 10.0 / 3.0).abs() < 1e-6 && (m.x[1] + 8.0 / 3.0).abs() < 1e-6,
            "{m:?}"
        );
    }

    #[test]
    fn never_accepts_non_finite_values() {
        // ln is undefined left of 0.5; start at 2, minimise (x - 0)^2 with a wall at 0.5.
        let f = |x: &[f64], g: &mut [f64]| {
            if x[0] < 0.5 {
                return f64::NAN;
            }
            g[0] = 2.0 * x[0];
            x[0] * x[0]
        };
        let m = minimize_box(f, &[2.0], &[-1.0], &[3.0], &BoxOptions::default());
        assert!(
            m.value.is_finite() && m.x[0] >= 0.5 && m.x[0] < 0.6,
            "{m:?}"
        );
    }
}
