//! `gp_map` (SPEC sec. 7.3): the two GP regressions from the BO grid's results to the CAV
//! weights. Stores what reloading the map needs (training data and hyperparameters), a dense
//! prediction grid for the heat maps of Fig. 2, and leave-one-out residuals.
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::common::{check_axis, Axis};
use super::weight_table::MapCellRow;
use crate::gp::{Gp, GpHyperparameters, GpSettings};
use crate::pipeline::table::{batch_to_rows, rows_to_batch, TableSpec, Tables};
use crate::pipeline::{InputArtifact, Metrics, ParamError, Stage, StageCtx, StageError};
use crate::sim::GpMap;

/// `gp_map` params.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GpMapStage {
    /// GP settings of both regressions (Matern 5/2 ARD, constant mean, noise; lengthscales
    /// at least 0.1 of the domain's width).
    pub gp: GpSettings,
    /// Box of log10 omega_2 the inputs are scaled from. Default [-2, 2]^2.
    pub domain: [f64; 2],
    /// Dense grid on which the map is predicted for the figures. Default 41 x 41 over [-2, 2].
    pub prediction_grid: Axis,
}

impl Default for GpMapStage {
    fn default() -> Self {
        GpMapStage {
            // Lengthscales below the grid spacing (0.5 of a width of 4) cannot be told from
            // noise with one point per cell; without this bound the fit of the noisy a_u
            // results interpolated them in stripes.
            gp: GpSettings {
                lengthscale_bounds: [0.1, 20.0],
                ..GpSettings::default()
            },
            domain: [-2.0, 2.0],
            prediction_grid: Axis {
                lo: -2.0,
                hi: 2.0,
                n: 41,
            },
        }
    }
}

/// Input role: the `bo_grid` artifact.
pub const CELLS: &str = "cells";
/// The two regressions, as the `output` column of `hyperparameters` names them.
const OUTPUTS: [&str; 2] = ["log10_a_u", "log10_a_v"];

impl Stage for GpMapStage {
    const KIND: &'static str = "gp_map";
    /// 2: the GP's logarithms and exponentials from `crate::float`.
    const VERSION: u32 = 2;
    const USES_SEED: bool = true;
    const INPUTS: &'static [&'static str] = &[CELLS];

    fn validate(&self) -> Result<(), ParamError> {
        self.gp
            .validate()
            .map_err(|e| ParamError::new("gp", e.to_string()))?;
        if !(self.domain[0].is_finite()
            && self.domain[1].is_finite()
            && self.domain[0] < self.domain[1])
        {
            return Err(ParamError::new("domain", "needs finite lo < hi"));
        }
        check_axis("prediction_grid", &self.prediction_grid)
    }

    fn tables(&self) -> Vec<TableSpec> {
        vec![
            TableSpec::new("training", &["cell"]),
            TableSpec::new("hyperparameters", &["output"]),
            TableSpec::new("prediction", &["log10_h_u", "log10_h_v"]),
            TableSpec::new("loo", &["cell"]),
        ]
    }

    fn run_unit(
        &self,
        ctx: &StageCtx,
        _unit: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Tables, StageError> {
        self.fit(&ctx.input(CELLS)?.rows("cells")?, rng)
    }

    fn finalize(
        &self,
        _ctx: &StageCtx,
        units: Vec<Tables>,
    ) -> Result<(Tables, Metrics), StageError> {
        let t = super::common::single_unit(Self::KIND, units)?;
        let loo = t
            .get("loo")
            .ok_or_else(|| StageError::msg("missing loo table"))?;
        let loo = batch_to_rows::<LooRow>(loo)?;
        let rmse = |r: &dyn Fn(&LooRow) -> f64| {
            (loo.iter().map(|l| r(l) * r(l)).sum::<f64>() / loo.len().max(1) as f64).sqrt()
        };
        let mut m = Metrics::new();
        m.insert("loo_rmse_a_u".into(), rmse(&|l| l.residual_a_u));
        m.insert("loo_rmse_a_v".into(), rmse(&|l| l.residual_a_v));
        Ok((t, m))
    }
}

impl GpMapStage {
    /// The stage's tables: the two GPs fitted to the map's `cells`.
    fn fit(&self, cells: &[MapCellRow], rng: &mut ChaCha8Rng) -> Result<Tables, StageError> {
        let x: Vec<Vec<f64>> = cells
            .iter()
            .map(|c| vec![c.log10_h_u, c.log10_h_v])
            .collect();
        let domain = vec![(self.domain[0], self.domain[1]); 2];
        let mut gps = Vec::new();
        for y in [
            cells.iter().map(|c| c.log10_a_u).collect::<Vec<f64>>(),
            cells.iter().map(|c| c.log10_a_v).collect(),
        ] {
            gps.push(Gp::fit(&self.gp, &domain, &x, &y, rng).map_err(StageError::other)?);
        }
        let (ya, yv) = (gps[0].y(), gps[1].y());
        let training: Vec<TrainingRow> = (0..x.len())
            .map(|i| TrainingRow {
                cell: i as u32,
                log10_h_u: x[i][0],
                log10_h_v: x[i][1],
                log10_a_u: ya[i],
                log10_a_v: yv[i],
            })
            .collect();
        let hyperparameters: Vec<HyperparametersRow> = OUTPUTS
            .iter()
            .zip(&gps)
            .map(|(out, gp)| {
                let h = gp.hyperparameters();
                HyperparametersRow {
                    output: out.to_string(),
                    lengthscale_h_u: h.lengthscales[0],
                    lengthscale_h_v: h.lengthscales[1],
                    signal_variance: h.signal_variance,
                    noise_variance: h.noise_variance,
                    mean: h.mean,
                    log_marginal_likelihood: gp.log_marginal_likelihood(),
                }
            })
            .collect();

        let g = &self.prediction_grid;
        let sd = |v: f64| v.max(0.0).sqrt();
        let prediction: Vec<PredictionRow> = (0..g.n)
            .flat_map(|iy| (0..g.n).map(move |ix| [g.value(ix), g.value(iy)]))
            .map(|p| {
                let (a, v) = (gps[0].predict(&p), gps[1].predict(&p));
                PredictionRow {
                    log10_h_u: p[0],
                    log10_h_v: p[1],
                    log10_a_u: a.mean,
                    log10_a_v: v.mean,
                    sd_a_u: sd(a.variance),
                    sd_a_v: sd(v.variance),
                }
            })
            .collect();

        let (lu, lv) = (gps[0].loo_residuals(), gps[1].loo_residuals());
        let loo: Vec<LooRow> = (0..x.len())
            .map(|i| LooRow {
                cell: i as u32,
                log10_h_u: x[i][0],
                log10_h_v: x[i][1],
                residual_a_u: lu[i].residual,
                residual_a_v: lv[i].residual,
                sd_a_u: sd(lu[i].variance),
                sd_a_v: sd(lv[i].variance),
            })
            .collect();
        Ok(Tables::new()
            .with("training", rows_to_batch(&training)?)
            .with("hyperparameters", rows_to_batch(&hyperparameters)?)
            .with("prediction", rows_to_batch(&prediction)?)
            .with("loo", rows_to_batch(&loo)?))
    }
}

/// Rebuilds the map from a `gp_map` artifact (training data + hyperparameters), without
/// refitting: predictions equal those of the fitted GPs.
pub fn load_map(art: &InputArtifact) -> Result<GpMap, StageError> {
    let params: GpMapStage =
        serde_json::from_value(art.params().clone()).map_err(StageError::other)?;
    map_from_rows(
        &params,
        &art.rows("training")?,
        &art.rows("hyperparameters")?,
    )
}

/// [`load_map`] from the rows of the two tables.
pub fn map_from_rows(
    params: &GpMapStage,
    training: &[TrainingRow],
    hyper: &[HyperparametersRow],
) -> Result<GpMap, StageError> {
    let x: Vec<Vec<f64>> = training
        .iter()
        .map(|r| vec![r.log10_h_u, r.log10_h_v])
        .collect();
    let mut gps = Vec::new();
    for (out, y) in OUTPUTS.into_iter().zip([
        training.iter().map(|r| r.log10_a_u).collect::<Vec<f64>>(),
        training.iter().map(|r| r.log10_a_v).collect(),
    ]) {
        let h = hyper.iter().find(|h| h.output == out).ok_or_else(|| {
            StageError::msg(format!("gp_map artifact has no hyperparameters for {out}"))
        })?;
        let h = GpHyperparameters {
            lengthscales: vec![h.lengthscale_h_u, h.lengthscale_h_v],
            signal_variance: h.signal_variance,
            noise_variance: h.noise_variance,
            mean: h.mean,
        };
        gps.push(Gp::from_parts(&params.gp, &x, &y, &h).map_err(StageError::other)?);
    }
    let a_v = gps.pop().expect("two outputs");
    let a_u = gps.pop().expect("two outputs");
    Ok(GpMap { a_u, a_v })
}

/// A row of `training`: the map's data, a cell's human style and its BO weights (as the GP
/// holds them).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingRow {
    pub cell: u32,
    pub log10_h_u: f64,
    pub log10_h_v: f64,
    pub log10_a_u: f64,
    pub log10_a_v: f64,
}

/// A row of `hyperparameters`: the fitted GP of one output (`log10_a_u` or `log10_a_v`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HyperparametersRow {
    pub output: String,
    pub lengthscale_h_u: f64,
    pub lengthscale_h_v: f64,
    pub signal_variance: f64,
    pub noise_variance: f64,
    pub mean: f64,
    pub log_marginal_likelihood: f64,
}

/// A row of `prediction`: the map's posterior mean and sd at a point of the dense grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PredictionRow {
    pub log10_h_u: f64,
    pub log10_h_v: f64,
    pub log10_a_u: f64,
    pub log10_a_v: f64,
    pub sd_a_u: f64,
    pub sd_a_v: f64,
}

/// A row of `loo`: a cell's leave-one-out residual (data minus prediction) and predictive sd.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LooRow {
    pub cell: u32,
    pub log10_h_u: f64,
    pub log10_h_v: f64,
    pub residual_a_u: f64,
    pub residual_a_v: f64,
    pub sd_a_u: f64,
    pub sd_a_v: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::float;
    use crate::pipeline::table::{col_f64, TableBuilder};
    use crate::sim::WeightMap;
    use rand::SeedableRng;

    /// A smooth known map on a 5x5 grid, standing in for the BO results.
    fn f(u: f64, v: f64) -> [f64; 2] {
        [0.5 * u - 0.2 * v * v, float::sin(u * v)]
    }

    fn cells() -> Vec<MapCellRow> {
        (0..25)
            .map(|k| {
                let (u, v) = (-2.0 + (k % 5) as f64, -2.0 + (k / 5) as f64);
                MapCellRow {
                    cell: k,
                    log10_h_u: u,
                    log10_h_v: v,
                    log10_a_u: f(u, v)[0],
                    log10_a_v: f(u, v)[1],
                }
            })
            .collect()
    }

    #[test]
    fn the_map_reloaded_from_its_tables_predicts_as_the_fitted_gps() {
        let stage = GpMapStage::default();
        let x: Vec<Vec<f64>> = cells()
            .iter()
            .map(|c| vec![c.log10_h_u, c.log10_h_v])
            .collect();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let t = stage.fit(&cells(), &mut rng).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let dom = vec![(-2.0, 2.0); 2];
        let y = |i: usize| {
            cells()
                .iter()
                .map(|c| f(c.log10_h_u, c.log10_h_v)[i])
                .collect::<Vec<_>>()
        };
        let gu = Gp::fit(&stage.gp, &dom, &x, &y(0), &mut rng).unwrap();
        let gv = Gp::fit(&stage.gp, &dom, &x, &y(1), &mut rng).unwrap();
        let rows = |name: &str| t.get(name).unwrap();
        let map = map_from_rows(
            &stage,
            &batch_to_rows::<TrainingRow>(rows("training")).unwrap(),
            &batch_to_rows::<HyperparametersRow>(rows("hyperparameters")).unwrap(),
        )
        .unwrap();
        let mut worst_fit = 0.0f64;
        for k in 0..50 {
            let p = [
                -2.0 + 4.0 * ((k * 7) % 50) as f64 / 49.0,
                -2.0 + 4.0 * k as f64 / 49.0,
            ];
            let got = map.log10_cav_weights(p);
            let want = [gu.predict(&p).mean, gv.predict(&p).mean];
            assert!(
                (got[0] - want[0]).abs() < 1e-6 && (got[1] - want[1]).abs() < 1e-6,
                "{p:?}"
            );
            worst_fit = worst_fit.max((got[0] - f(p[0], p[1])[0]).abs());
        }
        // The regression also interpolates the smooth first output well between nodes.
        assert!(
            worst_fit < 0.2,
            "worst error of the a_u map against the true function {worst_fit}"
        );
    }

    /// The four tables from rows are those the column builders wrote from the same fit.
    #[test]
    fn gp_map_rows_write_the_tables_the_column_builders_wrote() {
        let stage = GpMapStage {
            prediction_grid: Axis {
                lo: -2.0,
                hi: 2.0,
                n: 4,
            },
            ..GpMapStage::default()
        };
        let by_rows = stage
            .fit(&cells(), &mut ChaCha8Rng::seed_from_u64(9))
            .unwrap();
        // The column builders, from a batch of the cells.
        let rng = &mut ChaCha8Rng::seed_from_u64(9);
        let cells = rows_to_batch(&cells()).unwrap();
        let hu = col_f64(&cells, "log10_h_u").unwrap();
        let hv = col_f64(&cells, "log10_h_v").unwrap();
        let x: Vec<Vec<f64>> = (0..cells.num_rows())
            .map(|i| vec![hu.value(i), hv.value(i)])
            .collect();
        let domain = vec![(stage.domain[0], stage.domain[1]); 2];
        let mut gps = Vec::new();
        for out in OUTPUTS {
            let y: Vec<f64> = col_f64(&cells, out).unwrap().values().to_vec();
            gps.push(Gp::fit(&stage.gp, &domain, &x, &y, rng).unwrap());
        }
        let n = x.len();
        let mut training = TableBuilder::new()
            .column("cell", (0..n as u32).collect::<Vec<_>>())
            .column("log10_h_u", x.iter().map(|p| p[0]).collect::<Vec<_>>())
            .column("log10_h_v", x.iter().map(|p| p[1]).collect::<Vec<_>>());
        for (out, gp) in OUTPUTS.iter().zip(&gps) {
            training = training.column(out, gp.y().to_vec());
        }
        let hyper: Vec<GpHyperparameters> = gps.iter().map(Gp::hyperparameters).collect();
        let hyperparameters = TableBuilder::new()
            .column("output", OUTPUTS.to_vec())
            .column(
                "lengthscale_h_u",
                hyper.iter().map(|h| h.lengthscales[0]).collect::<Vec<_>>(),
            )
            .column(
                "lengthscale_h_v",
                hyper.iter().map(|h| h.lengthscales[1]).collect::<Vec<_>>(),
            )
            .column(
                "signal_variance",
                hyper.iter().map(|h| h.signal_variance).collect::<Vec<_>>(),
            )
            .column(
                "noise_variance",
                hyper.iter().map(|h| h.noise_variance).collect::<Vec<_>>(),
            )
            .column("mean", hyper.iter().map(|h| h.mean).collect::<Vec<_>>())
            .column(
                "log_marginal_likelihood",
                gps.iter()
                    .map(Gp::log_marginal_likelihood)
                    .collect::<Vec<_>>(),
            );
        let g = &stage.prediction_grid;
        let pts: Vec<[f64; 2]> = (0..g.n)
            .flat_map(|iy| (0..g.n).map(move |ix| [g.value(ix), g.value(iy)]))
            .collect();
        let preds: Vec<[crate::gp::Prediction; 2]> = pts
            .iter()
            .map(|p| [gps[0].predict(p), gps[1].predict(p)])
            .collect();
        let sd = |v: f64| v.max(0.0).sqrt();
        let prediction = TableBuilder::new()
            .column("log10_h_u", pts.iter().map(|p| p[0]).collect::<Vec<_>>())
            .column("log10_h_v", pts.iter().map(|p| p[1]).collect::<Vec<_>>())
            .column(
                "log10_a_u",
                preds.iter().map(|p| p[0].mean).collect::<Vec<_>>(),
            )
            .column(
                "log10_a_v",
                preds.iter().map(|p| p[1].mean).collect::<Vec<_>>(),
            )
            .column(
                "sd_a_u",
                preds.iter().map(|p| sd(p[0].variance)).collect::<Vec<_>>(),
            )
            .column(
                "sd_a_v",
                preds.iter().map(|p| sd(p[1].variance)).collect::<Vec<_>>(),
            );
        let loo: Vec<Vec<crate::gp::LooResidual>> = gps.iter().map(Gp::loo_residuals).collect();
        let loo = TableBuilder::new()
            .column("cell", (0..n as u32).collect::<Vec<_>>())
            .column("log10_h_u", x.iter().map(|p| p[0]).collect::<Vec<_>>())
            .column("log10_h_v", x.iter().map(|p| p[1]).collect::<Vec<_>>())
            .column(
                "residual_a_u",
                loo[0].iter().map(|r| r.residual).collect::<Vec<_>>(),
            )
            .column(
                "residual_a_v",
                loo[1].iter().map(|r| r.residual).collect::<Vec<_>>(),
            )
            .column(
                "sd_a_u",
                loo[0].iter().map(|r| sd(r.variance)).collect::<Vec<_>>(),
            )
            .column(
                "sd_a_v",
                loo[1].iter().map(|r| sd(r.variance)).collect::<Vec<_>>(),
            );
        for (name, by_columns) in [
            ("training", training),
            ("hyperparameters", hyperparameters),
            ("prediction", prediction),
            ("loo", loo),
        ] {
            let (a, b) = (by_rows.get(name).unwrap(), by_columns.build().unwrap());
            assert_eq!(a.schema(), b.schema(), "{name}");
            assert_eq!(a, &b, "{name}");
        }
    }
}
