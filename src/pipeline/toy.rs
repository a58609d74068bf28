//! Toy stage kinds, for tests of the engine only (compiled in so that the real binary can be
//! driven by integration tests and CI; they know nothing of the science).
//!
//! - `toy_sample`: `units` units of `rows` random rows each (table `points`: unit, row, x, y).
//!   `fail_unit: N` makes unit N fail. Env `NAME_TOY_UNIT_SLEEP_MS` (NAME: the installed
//!   [`identity`](super::identity)) sleeps in every unit so a
//!   test can kill the process mid-stage (the env var is not part of the key).
//! - `toy_map`: table `points` of its `source` input with `x <- scale * x^2 + offset + y`, no
//!   randomness, split into `units` chunks of rows (its output is a valid `source` again).
//! - `toy_aggregate`: mean and count of `column` of table `table` of every artifact bound to
//!   `each` (one row per sweep point, table `summary`).
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::stage::{
    check_finite_range, check_range, Metrics, ParamError, Registry, Stage, StageCtx, StageError,
};
use super::table::{col_f64, col_u32, TableBuilder, TableSpec, Tables};

/// Registers the toy kinds.
pub fn register(r: &mut Registry) {
    r.register::<ToySample>()
        .register::<ToyMap>()
        .register::<ToyAggregate>()
        .accept_inputs("toy_map", "source", &["toy_sample", "toy_map"]);
}

fn sleep_from_env() {
    if let Some(ms) = super::identity::current()
        .env("TOY_UNIT_SLEEP_MS")
        .and_then(|s| s.parse::<u64>().ok())
    {
        std::thread::sleep(std::time::Duration::from_millis(ms));
    }
}

/// `toy_sample` params.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ToySample {
    /// Number of units (default 4; 1..=100000).
    pub units: usize,
    /// Rows per unit (default 50; 0..=1000000).
    pub rows: usize,
    /// A unit that fails on purpose (default none).
    pub fail_unit: Option<usize>,
}

impl Default for ToySample {
    fn default() -> Self {
        ToySample {
            units: 4,
            rows: 50,
            fail_unit: None,
        }
    }
}

impl Stage for ToySample {
    const KIND: &'static str = "toy_sample";
    const VERSION: u32 = 1;
    const USES_SEED: bool = true;

    fn validate(&self) -> Result<(), ParamError> {
        check_range("units", self.units, 1, 100_000)?;
        check_range("rows", self.rows, 0, 1_000_000)
    }
    fn tables(&self) -> Vec<TableSpec> {
        vec![TableSpec::new("points", &["unit", "row"])]
    }
    fn num_units(&self, _ctx: &StageCtx) -> Result<usize, StageError> {
        Ok(self.units)
    }
    fn run_unit(
        &self,
        ctx: &StageCtx,
        unit: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Tables, StageError> {
        sleep_from_env();
        if self.fail_unit == Some(unit) {
            return Err(StageError::msg(format!(
                "unit {unit} failed on purpose (fail_unit)"
            )));
        }
        let mut x = Vec::with_capacity(self.rows);
        let mut y = Vec::with_capacity(self.rows);
        for _ in 0..self.rows {
            x.push(rng.random::<f64>());
            // Irwin-Hall approximation of a standard normal.
            y.push((0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0);
            ctx.tick(1);
        }
        let b = TableBuilder::new()
            .column("unit", vec![unit as u32; self.rows])
            .column("row", (0..self.rows as u32).collect::<Vec<_>>())
            .column("x", x)
            .column("y", y)
            .build()?;
        Ok(Tables::new().with("points", b))
    }
    fn finalize(
        &self,
        _ctx: &StageCtx,
        units: Vec<Tables>,
    ) -> Result<(Tables, Metrics), StageError> {
        let t = Tables::concat_units(&self.tables(), &units)?;
        let x = col_f64(t.get("points").expect("declared"), "x")?;
        let mean = x.values().iter().sum::<f64>() / x.len().max(1) as f64;
        Ok((t, Metrics::from([("mean_x".to_string(), mean)])))
    }
}

/// `toy_map` params.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ToyMap {
    /// Factor on x^2 (default 1.0; -1e6..=1e6).
    pub scale: f64,
    /// Added to every row (default 0.0; -1e6..=1e6).
    pub offset: f64,
    /// Number of units the rows are split into (default 2; 1..=10000).
    pub units: usize,
}

impl Default for ToyMap {
    fn default() -> Self {
        ToyMap {
            scale: 1.0,
            offset: 0.0,
            units: 2,
        }
    }
}

impl Stage for ToyMap {
    const KIND: &'static str = "toy_map";
    const VERSION: u32 = 1;
    const USES_SEED: bool = false;
    const INPUTS: &'static [&'static str] = &["source"];

    fn validate(&self) -> Result<(), ParamError> {
        check_finite_range("scale", self.scale, -1e6, 1e6)?;
        check_finite_range("offset", self.offset, -1e6, 1e6)?;
        check_range("units", self.units, 1, 10_000)
    }
    fn tables(&self) -> Vec<TableSpec> {
        vec![TableSpec::new("points", &["unit", "row"])]
    }
    fn num_units(&self, _ctx: &StageCtx) -> Result<usize, StageError> {
        Ok(self.units)
    }
    fn run_unit(
        &self,
        ctx: &StageCtx,
        unit: usize,
        _rng: &mut ChaCha8Rng,
    ) -> Result<Tables, StageError> {
        sleep_from_env();
        let src = ctx.input("source")?.table("points")?;
        let n = src.num_rows();
        let (lo, hi) = (n * unit / self.units, n * (unit + 1) / self.units);
        let (u, r) = (col_u32(&src, "unit")?, col_u32(&src, "row")?);
        let (x, y) = (col_f64(&src, "x")?, col_f64(&src, "y")?);
        let z: Vec<f64> = (lo..hi)
            .map(|i| self.scale * x.value(i) * x.value(i) + self.offset + y.value(i))
            .collect();
        let b = TableBuilder::new()
            .column("unit", u.values()[lo..hi].to_vec())
            .column("row", r.values()[lo..hi].to_vec())
            .column("x", z)
            .column("y", y.values()[lo..hi].to_vec())
            .build()?;
        Ok(Tables::new().with("points", b))
    }
    fn finalize(
        &self,
        _ctx: &StageCtx,
        units: Vec<Tables>,
    ) -> Result<(Tables, Metrics), StageError> {
        let t = Tables::concat_units(&self.tables(), &units)?;
        let x = col_f64(t.get("points").expect("declared"), "x")?;
        let mean = x.values().iter().sum::<f64>() / x.len().max(1) as f64;
        Ok((t, Metrics::from([("mean_x".to_string(), mean)])))
    }
}

/// `toy_aggregate` params.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ToyAggregate {
    /// Table to read from each input (default `points`).
    pub table: String,
    /// Float column to average (default `x`).
    pub column: String,
}

impl Default for ToyAggregate {
    fn default() -> Self {
        ToyAggregate {
            table: "points".into(),
            column: "x".into(),
        }
    }
}

impl Stage for ToyAggregate {
    const KIND: &'static str = "toy_aggregate";
    const VERSION: u32 = 1;
    const USES_SEED: bool = false;
    const INPUTS: &'static [&'static str] = &["each"];

    fn tables(&self) -> Vec<TableSpec> {
        vec![TableSpec::new("summary", &["point"])]
    }
    fn run_unit(
        &self,
        ctx: &StageCtx,
        _unit: usize,
        _rng: &mut ChaCha8Rng,
    ) -> Result<Tables, StageError> {
        let (mut point, mut label, mut mean, mut n) = (vec![], vec![], vec![], vec![]);
        for (i, a) in ctx.inputs("each")?.iter().enumerate() {
            let t = a.table(&self.table)?;
            let c = col_f64(&t, &self.column)?;
            point.push(i as u32);
            label.push(serde_json::to_string(a.sweep_point()).expect("json"));
            mean.push(c.values().iter().sum::<f64>() / c.len().max(1) as f64);
            n.push(c.len() as u64);
        }
        let b = TableBuilder::new()
            .column("point", point)
            .column("sweep_point", label)
            .column("mean", mean)
            .column("n", n)
            .build()?;
        Ok(Tables::new().with("summary", b))
    }
    fn finalize(
        &self,
        _ctx: &StageCtx,
        units: Vec<Tables>,
    ) -> Result<(Tables, Metrics), StageError> {
        let t = Tables::concat_units(&self.tables(), &units)?;
        let m = col_f64(t.get("summary").expect("declared"), "mean")?
            .values()
            .to_vec();
        let k = m.len().max(1) as f64;
        let mu = m.iter().sum::<f64>() / k;
        let sd = (m.iter().map(|x| (x - mu).powi(2)).sum::<f64>() / (k - 1.0).max(1.0)).sqrt();
        Ok((
            t,
            Metrics::from([
                ("mean_of_means".to_string(), mu),
                ("sd_of_means".to_string(), sd),
            ]),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::hash::{unit_rng, Key};

    #[test]
    fn toy_sample_units_are_reproducible_from_their_seed() {
        let s = ToySample {
            units: 2,
            rows: 5,
            fail_unit: Some(1),
        };
        let key = Key::parse(&"ab".repeat(32)).unwrap();
        let ctx = StageCtx::for_test("s", key.clone(), 3);
        let a = s.run_unit(&ctx, 0, &mut unit_rng(3, &key, 0)).unwrap();
        let b = s.run_unit(&ctx, 0, &mut unit_rng(3, &key, 0)).unwrap();
        let c = s.run_unit(&ctx, 0, &mut unit_rng(4, &key, 0)).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        let x = col_f64(a.get("points").unwrap(), "x").unwrap();
        assert!(x.values().iter().all(|v| (0.0..1.0).contains(v)));
        assert!(s.run_unit(&ctx, 1, &mut unit_rng(3, &key, 1)).is_err());
    }
}
