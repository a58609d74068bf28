//! `weight_table`: a published weight table (for example the authors' BO result) as a map
//! artifact. Its `cells` table has the columns of `bo_grid`'s, so that `gp_map` can fit a GP
//! to it, and `evaluate` also reads it directly as a bilinear table (the authors' `Sim/main.jl`
//! reading). The file's BLAKE3 digest enters the key, so an edited file is a new artifact.
use std::path::Path;

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::weight_file::{load_weight_table, MapFormat};
use crate::pipeline::table::{col_f64, TableBuilder, TableSpec, Tables};
use crate::pipeline::{ParamError, Stage, StageCtx, StageError};
use crate::sim::map::TABLE_COLUMNS;
use crate::sim::BilinearTable;

/// `weight_table` params.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WeightTable {
    /// The table file, relative to the working directory of `mpcbo run`.
    pub path: String,
    /// Its layout (default `auto`: see `mpcbo simulate --map-format`).
    pub format: MapFormat,
    /// BLAKE3 of the file, filled in when the pipeline is planned (a value given here is
    /// replaced): it keys the artifact by the file's content.
    pub blake3: String,
}

impl Stage for WeightTable {
    const KIND: &'static str = "weight_table";
    const VERSION: u32 = 1;
    const USES_SEED: bool = false;

    fn normalized(mut self) -> Self {
        self.blake3 = crate::stages::weight_file::read_table_file(Path::new(&self.path))
            .map(|b| blake3::hash(&b).to_hex().to_string())
            .unwrap_or_default();
        self
    }

    fn validate(&self) -> Result<(), ParamError> {
        if self.path.is_empty() {
            return Err(ParamError::new("path", "the table file is required"));
        }
        load_weight_table(Path::new(&self.path), self.format)
            .map(|_| ())
            .map_err(|e| ParamError::new("path", e.to_string()))
    }

    fn tables(&self) -> Vec<TableSpec> {
        vec![TableSpec::new("cells", &["cell"])]
    }

    fn run_unit(&self, _: &StageCtx, _: usize, _: &mut ChaCha8Rng) -> Result<Tables, StageError> {
        let bytes = crate::stages::weight_file::read_table_file(Path::new(&self.path))
            .map_err(|e| StageError::msg(e.to_string()))?;
        if blake3::hash(&bytes).to_hex().as_str() != self.blake3 {
            return Err(StageError::msg(format!(
                "{} changed since the pipeline was planned; run again",
                self.path
            )));
        }
        let table = load_weight_table(Path::new(&self.path), self.format)
            .map_err(|e| StageError::msg(e.to_string()))?;
        let rows = table.rows();
        let col = |i: usize| rows.iter().map(|r| r[i]).collect::<Vec<f64>>();
        let cells = TableBuilder::new()
            .column("cell", (0..rows.len() as u32).collect::<Vec<_>>())
            .column(TABLE_COLUMNS[0], col(0))
            .column(TABLE_COLUMNS[1], col(1))
            .column(TABLE_COLUMNS[2], col(2))
            .column(TABLE_COLUMNS[3], col(3))
            .build()?;
        Ok(Tables::new().with("cells", cells))
    }
}

/// The bilinear table of a `weight_table` artifact's `cells`.
pub fn bilinear_from_cells(cells: &arrow_array::RecordBatch) -> Result<BilinearTable, StageError> {
    let cols = TABLE_COLUMNS
        .iter()
        .map(|c| col_f64(cells, c))
        .collect::<Result<Vec<_>, _>>()?;
    let rows: Vec<[f64; 4]> = (0..cells.num_rows())
        .map(|i| [0, 1, 2, 3].map(|c| cols[c].value(i)))
        .collect();
    BilinearTable::from_rows(&rows).map_err(StageError::other)
}
