//! `gp_map` (SPEC sec. 7.3): the two GP regressions from the BO grid's results to the CAV
//! weights. Stores what reloading the map needs (training data and hyperparameters), a dense
//! prediction grid for the heat maps of Fig. 2, and leave-one-out residuals.
use arrow_array::RecordBatch;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::common::{check_axis, Axis};
use crate::gp::{Gp, GpHyperparameters, GpSettings};
use crate::pipeline::table::{col_f64, col_str, TableBuilder, TableSpec, Tables};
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
const OUTPUTS: [&str; 2] = ["log10_a_u", "log10_a_v"];

impl Stage for GpMapStage {
    const KIND: &'static str = "gp_map";
    const VERSION: u32 = 1;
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
        let cells = ctx.input(CELLS)?.table("cells")?;
        let hu = col_f64(&cells, "log10_h_u")?;
        let hv = col_f64(&cells, "log10_h_v")?;
        let x: Vec<Vec<f64>> = (0..cells.num_rows())
            .map(|i| vec![hu.value(i), hv.value(i)])
            .collect();
        let domain = vec![(self.domain[0], self.domain[1]); 2];
        let mut gps = Vec::new();
        for out in OUTPUTS {
            let col = col_f64(&cells, out)?;
            let y: Vec<f64> = col.values().to_vec();
            gps.push(Gp::fit(&self.gp, &domain, &x, &y, rng).map_err(StageError::other)?);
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
            )
            .build()?;

        let g = &self.prediction_grid;
        let pts: Vec<[f64; 2]> = (0..g.n)
            .flat_map(|iy| (0..g.n).map(move |ix| [g.value(ix), g.value(iy)]))
            .collect();
        let preds: Vec<[crate::gp::Prediction; 2]> = pts
            .iter()
            .map(|p| [gps[0].predict(p), gps[1].predict(p)])
            .collect();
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
                preds
                    .iter()
                    .map(|p| p[0].variance.max(0.0).sqrt())
                    .collect::<Vec<_>>(),
            )
            .column(
                "sd_a_v",
                preds
                    .iter()
                    .map(|p| p[1].variance.max(0.0).sqrt())
                    .collect::<Vec<_>>(),
            )
            .build()?;

        let loo: Vec<Vec<crate::gp::LooResidual>> = gps.iter().map(Gp::loo_residuals).collect();
        let loo_table = TableBuilder::new()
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
                loo[0]
                    .iter()
                    .map(|r| r.variance.max(0.0).sqrt())
                    .collect::<Vec<_>>(),
            )
            .column(
                "sd_a_v",
                loo[1]
                    .iter()
                    .map(|r| r.variance.max(0.0).sqrt())
                    .collect::<Vec<_>>(),
            )
            .build()?;
        Ok(Tables::new()
            .with("training", training.build()?)
            .with("hyperparameters", hyperparameters)
            .with("prediction", prediction)
            .with("loo", loo_table))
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
        let mut m = Metrics::new();
        for (out, col) in [("a_u", "residual_a_u"), ("a_v", "residual_a_v")] {
            let r = col_f64(loo, col)?;
            let rmse =
                (r.values().iter().map(|v| v * v).sum::<f64>() / r.len().max(1) as f64).sqrt();
            m.insert(format!("loo_rmse_{out}"), rmse);
        }
        Ok((t, m))
    }
}

/// Rebuilds the map from a `gp_map` artifact (training data + hyperparameters), without
/// refitting: predictions equal those of the fitted GPs.
pub fn load_map(art: &InputArtifact) -> Result<GpMap, StageError> {
    let params: GpMapStage =
        serde_json::from_value(art.params().clone()).map_err(StageError::other)?;
    map_from_tables(
        &params,
        &art.table("training")?,
        &art.table("hyperparameters")?,
    )
}

/// [`load_map`] from the two tables.
pub fn map_from_tables(
    params: &GpMapStage,
    training: &RecordBatch,
    hyper: &RecordBatch,
) -> Result<GpMap, StageError> {
    let hu = col_f64(training, "log10_h_u")?;
    let hv = col_f64(training, "log10_h_v")?;
    let x: Vec<Vec<f64>> = (0..training.num_rows())
        .map(|i| vec![hu.value(i), hv.value(i)])
        .collect();
    let names = col_str(hyper, "output")?;
    let mut gps = Vec::new();
    for out in OUTPUTS {
        let row = (0..hyper.num_rows())
            .find(|&i| names.value(i) == out)
            .ok_or_else(|| {
                StageError::msg(format!("gp_map artifact has no hyperparameters for {out}"))
            })?;
        let h = GpHyperparameters {
            lengthscales: vec![
                col_f64(hyper, "lengthscale_h_u")?.value(row),
                col_f64(hyper, "lengthscale_h_v")?.value(row),
            ],
            signal_variance: col_f64(hyper, "signal_variance")?.value(row),
            noise_variance: col_f64(hyper, "noise_variance")?.value(row),
            mean: col_f64(hyper, "mean")?.value(row),
        };
        let y = col_f64(training, out)?.values().to_vec();
        gps.push(Gp::from_parts(&params.gp, &x, &y, &h).map_err(StageError::other)?);
    }
    let a_v = gps.pop().expect("two outputs");
    let a_u = gps.pop().expect("two outputs");
    Ok(GpMap { a_u, a_v })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::table::TableBuilder;
    use crate::sim::WeightMap;
    use rand::SeedableRng;

    #[test]
    fn the_map_reloaded_from_its_tables_predicts_as_the_fitted_gps() {
        // A smooth known map on a 5x5 grid stands in for the BO results.
        let f = |u: f64, v: f64| [0.5 * u - 0.2 * v * v, (u * v).sin()];
        let (mut hu, mut hv, mut au, mut av) = (vec![], vec![], vec![], vec![]);
        for j in 0..5 {
            for i in 0..5 {
                let (u, v) = (-2.0 + i as f64, -2.0 + j as f64);
                hu.push(u);
                hv.push(v);
                au.push(f(u, v)[0]);
                av.push(f(u, v)[1]);
            }
        }
        let x: Vec<Vec<f64>> = hu.iter().zip(&hv).map(|(a, b)| vec![*a, *b]).collect();
        let stage = GpMapStage::default();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let dom = vec![(-2.0, 2.0); 2];
        let gu = Gp::fit(&stage.gp, &dom, &x, &au, &mut rng).unwrap();
        let gv = Gp::fit(&stage.gp, &dom, &x, &av, &mut rng).unwrap();
        let training = TableBuilder::new()
            .column("log10_h_u", hu)
            .column("log10_h_v", hv)
            .column("log10_a_u", au)
            .column("log10_a_v", av)
            .build()
            .unwrap();
        let h = [gu.hyperparameters(), gv.hyperparameters()];
        let hyper = TableBuilder::new()
            .column("output", OUTPUTS.to_vec())
            .column(
                "lengthscale_h_u",
                h.iter().map(|h| h.lengthscales[0]).collect::<Vec<_>>(),
            )
            .column(
                "lengthscale_h_v",
                h.iter().map(|h| h.lengthscales[1]).collect::<Vec<_>>(),
            )
            .column(
                "signal_variance",
                h.iter().map(|h| h.signal_variance).collect::<Vec<_>>(),
            )
            .column(
                "noise_variance",
                h.iter().map(|h| h.noise_variance).collect::<Vec<_>>(),
            )
            .column("mean", h.iter().map(|h| h.mean).collect::<Vec<_>>())
            .build()
            .unwrap();
        let map = map_from_tables(&stage, &training, &hyper).unwrap();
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
}
