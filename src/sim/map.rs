//! Weight maps of the `bayopt` strategy (SPEC sec. 5): from the estimated HDV weights
//! `log10 omega_2` to the CAV weights `log10 omega_1`. The paper's map is a GP posterior mean
//! (fitted by a later stage, which implements [`WeightMap`]); [`BilinearTable`] interpolates a
//! table on a rectangular grid, as the authors' code did. Pure: loading lives in `stages::weight_file`.
use serde::{Deserialize, Serialize};

/// `log10 omega_2 = (log10 h_u, log10 h_v)` -> `log10 omega_1 = (log10 a_u, log10 a_v)`.
pub trait WeightMap: Send + Sync {
    fn log10_cav_weights(&self, log10_hdv: [f64; 2]) -> [f64; 2];
}

impl<F: Fn([f64; 2]) -> [f64; 2] + Send + Sync> WeightMap for F {
    fn log10_cav_weights(&self, log10_hdv: [f64; 2]) -> [f64; 2] {
        self(log10_hdv)
    }
}

/// Why rows do not make a table.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MapError {
    #[error("row {row}: {column} = {value} is not finite")]
    NotFinite {
        row: usize,
        column: &'static str,
        value: f64,
    },
    #[error("the table needs at least 2 distinct values of {axis}, found {found}")]
    TooFewNodes { axis: &'static str, found: usize },
    #[error("not a full grid: {rows} rows for {nu} x {nv} nodes; node (log10_h_u = {hu}, log10_h_v = {hv}) is {problem}")]
    NotAGrid {
        rows: usize,
        nu: usize,
        nv: usize,
        hu: f64,
        hv: f64,
        problem: &'static str,
    },
}

/// Column names of a table, in the order of [`BilinearTable::from_rows`]'s rows.
pub const TABLE_COLUMNS: [&str; 4] = ["log10_h_u", "log10_h_v", "log10_a_u", "log10_a_v"];

/// Bilinear interpolation of `log10 omega_1` over a rectangular grid of `log10 omega_2`;
/// inputs outside the grid are clamped to it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BilinearTable {
    /// Increasing grid nodes of log10 h_u.
    hu: Vec<f64>,
    /// Increasing grid nodes of log10 h_v.
    hv: Vec<f64>,
    /// Value at node (i, j), at `i * hv.len() + j`.
    values: Vec<[f64; 2]>,
}

/// Two node coordinates closer than this are the same node.
const NODE_TOL: f64 = 1e-9;

fn distinct_sorted(mut xs: Vec<f64>) -> Vec<f64> {
    xs.sort_by(f64::total_cmp);
    xs.dedup_by(|a, b| (*a - *b).abs() <= NODE_TOL);
    xs
}

fn node_index(nodes: &[f64], x: f64) -> usize {
    nodes
        .iter()
        .position(|n| (n - x).abs() <= NODE_TOL)
        .expect("node is one of the distinct values")
}

impl BilinearTable {
    /// Builds the table from rows `[log10_h_u, log10_h_v, log10_a_u, log10_a_v]`, in any
    /// order. Every node of the grid spanned by the distinct coordinates must appear exactly
    /// once.
    pub fn from_rows(rows: &[[f64; 4]]) -> Result<Self, MapError> {
        for (row, r) in rows.iter().enumerate() {
            for (column, &value) in TABLE_COLUMNS.iter().zip(r) {
                if !value.is_finite() {
                    return Err(MapError::NotFinite { row, column, value });
                }
            }
        }
        let hu = distinct_sorted(rows.iter().map(|r| r[0]).collect());
        let hv = distinct_sorted(rows.iter().map(|r| r[1]).collect());
        for (axis, nodes) in [("log10_h_u", &hu), ("log10_h_v", &hv)] {
            if nodes.len() < 2 {
                return Err(MapError::TooFewNodes {
                    axis,
                    found: nodes.len(),
                });
            }
        }
        let (nu, nv) = (hu.len(), hv.len());
        let mut values: Vec<Option<[f64; 2]>> = vec![None; nu * nv];
        for r in rows {
            let k = node_index(&hu, r[0]) * nv + node_index(&hv, r[1]);
            if values[k].is_some() {
                return Err(MapError::NotAGrid {
                    rows: rows.len(),
                    nu,
                    nv,
                    hu: r[0],
                    hv: r[1],
                    problem: "repeated",
                });
            }
            values[k] = Some([r[2], r[3]]);
        }
        if let Some(k) = values.iter().position(Option::is_none) {
            return Err(MapError::NotAGrid {
                rows: rows.len(),
                nu,
                nv,
                hu: hu[k / nv],
                hv: hv[k % nv],
                problem: "missing",
            });
        }
        Ok(BilinearTable {
            hu,
            hv,
            values: values.into_iter().map(Option::unwrap).collect(),
        })
    }

    /// The grid nodes (log10 h_u, log10 h_v).
    pub fn nodes(&self) -> (&[f64], &[f64]) {
        (&self.hu, &self.hv)
    }

    fn at(&self, i: usize, j: usize) -> [f64; 2] {
        self.values[i * self.hv.len() + j]
    }

    /// Its nodes as rows `[log10 h_u, log10 h_v, log10 a_u, log10 a_v]` ([`TABLE_COLUMNS`]),
    /// h_u slowest: what [`BilinearTable::from_rows`] reads back into the same table.
    pub fn rows(&self) -> Vec<[f64; 4]> {
        let mut out = Vec::with_capacity(self.values.len());
        for (i, &hu) in self.hu.iter().enumerate() {
            for (j, &hv) in self.hv.iter().enumerate() {
                let [au, av] = self.at(i, j);
                out.push([hu, hv, au, av]);
            }
        }
        out
    }
}

/// Index of the cell `[nodes[i], nodes[i+1]]` holding `x` (already clamped) and the local
/// coordinate in [0, 1].
fn locate(nodes: &[f64], x: f64) -> (usize, f64) {
    let n = nodes.len();
    let i = nodes[1..n - 1].partition_point(|&node| node <= x);
    let t = (x - nodes[i]) / (nodes[i + 1] - nodes[i]);
    (i, t.clamp(0.0, 1.0))
}

impl WeightMap for BilinearTable {
    fn log10_cav_weights(&self, log10_hdv: [f64; 2]) -> [f64; 2] {
        let x = log10_hdv[0].clamp(self.hu[0], *self.hu.last().unwrap());
        let y = log10_hdv[1].clamp(self.hv[0], *self.hv.last().unwrap());
        let (i, s) = locate(&self.hu, x);
        let (j, t) = locate(&self.hv, y);
        let (f00, f10, f01, f11) = (
            self.at(i, j),
            self.at(i + 1, j),
            self.at(i, j + 1),
            self.at(i + 1, j + 1),
        );
        std::array::from_fn(|c| {
            (1.0 - s) * (1.0 - t) * f00[c]
                + s * (1.0 - t) * f10[c]
                + (1.0 - s) * t * f01[c]
                + s * t * f11[c]
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn linear(x: [f64; 2]) -> [f64; 2] {
        [
            0.3 - 0.7 * x[0] + 1.1 * x[1],
            -1.2 + 0.25 * x[0] - 0.5 * x[1],
        ]
    }

    #[test]
    fn reproduces_a_linear_map_exactly_on_an_uneven_grid() {
        let hu = [-2.0, -1.3, 0.0, 0.4, 2.0];
        let hv = [-2.0, -0.5, 1.0, 2.0];
        let mut rows = Vec::new();
        // Shuffled order must not matter.
        for &v in hv.iter().rev() {
            for &u in &hu {
                let f = linear([u, v]);
                rows.push([u, v, f[0], f[1]]);
            }
        }
        let table = BilinearTable::from_rows(&rows).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..1000 {
            let x = [rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0)];
            let got = table.log10_cav_weights(x);
            let want = linear(x);
            assert!((got[0] - want[0]).abs() < 1e-12 && (got[1] - want[1]).abs() < 1e-12);
        }
        // Nodes exactly, and clamping outside the grid.
        assert_eq!(table.log10_cav_weights([0.4, 1.0]), linear([0.4, 1.0]));
        let out = table.log10_cav_weights([5.0, -9.0]);
        let edge = linear([2.0, -2.0]);
        assert!((out[0] - edge[0]).abs() < 1e-12 && (out[1] - edge[1]).abs() < 1e-12);
    }

    #[test]
    fn bilinear_term_is_interpolated_inside_a_cell() {
        // f = x*y is bilinear, so it is also reproduced exactly.
        let rows: Vec<[f64; 4]> = [0.0, 1.0]
            .iter()
            .flat_map(|&u| [0.0, 2.0].map(|v| [u, v, u * v, 0.0]))
            .collect();
        let t = BilinearTable::from_rows(&rows).unwrap();
        assert!((t.log10_cav_weights([0.5, 1.0])[0] - 0.5).abs() < 1e-15);
    }

    #[test]
    fn rejects_tables_that_are_not_full_grids() {
        let mut rows: Vec<[f64; 4]> = [0.0, 1.0]
            .iter()
            .flat_map(|&u| [0.0, 1.0].map(|v| [u, v, 0.0, 0.0]))
            .collect();
        assert!(BilinearTable::from_rows(&rows).is_ok());
        let missing = &rows[..3];
        assert!(matches!(
            BilinearTable::from_rows(missing),
            Err(MapError::NotAGrid {
                problem: "missing",
                ..
            })
        ));
        rows.push([1.0, 1.0, 3.0, 3.0]);
        assert!(matches!(
            BilinearTable::from_rows(&rows),
            Err(MapError::NotAGrid {
                problem: "repeated",
                ..
            })
        ));
        assert!(matches!(
            BilinearTable::from_rows(&[[0.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]),
            Err(MapError::TooFewNodes {
                axis: "log10_h_u",
                ..
            })
        ));
        assert!(matches!(
            BilinearTable::from_rows(&[[0.0, f64::NAN, 0.0, 0.0]]),
            Err(MapError::NotFinite {
                column: "log10_h_v",
                ..
            })
        ));
    }
}
