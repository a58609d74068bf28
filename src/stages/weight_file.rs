//! Reading a weight-table file (CSV with a header, the authors' headerless CSV, or Parquet)
//! into a [`BilinearTable`], for the `weight_table` stage and `mpcbo simulate --map-table`;
//! kept out of the pure `sim` layer, which only interpolates.
use std::path::{Path, PathBuf};

use arrow_array::{Array, Float64Array};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde::{Deserialize, Serialize};

use crate::sim::map::{BilinearTable, MapError, TABLE_COLUMNS};

/// How a weight table file is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MapFormat {
    /// By extension and header: `.parquet` is Parquet; a CSV whose first line is numbers with
    /// 5 fields is the authors' table; otherwise a CSV with a header.
    #[default]
    Auto,
    /// CSV with a header naming `log10_h_u, log10_h_v, log10_a_u, log10_a_v` (other columns
    /// are ignored).
    Csv,
    /// The authors' headerless CSV: `log10 a_u, log10 a_v, log10 h_u, log10 h_v, log10 s`.
    Authors,
    /// Parquet with Float64 columns `log10_h_u, log10_h_v, log10_a_u, log10_a_v`.
    Parquet,
}

/// A weight table that cannot be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}, line {line}: {message}")]
    Line {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: {message}")]
    File { path: PathBuf, message: String },
    #[error("{path}: {source}")]
    Map { path: PathBuf, source: MapError },
}

fn line_err(path: &Path, line: usize, message: impl Into<String>) -> LoadError {
    LoadError::Line {
        path: path.to_path_buf(),
        line,
        message: message.into(),
    }
}

fn file_err(path: &Path, message: impl Into<String>) -> LoadError {
    LoadError::File {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Largest weight table file read (CSV or Parquet); a larger or endless file (`/dev/zero`) is
/// refused after reading at most this much.
pub const MAX_TABLE_BYTES: u64 = 64 << 20;

/// The bytes of a weight table file, at most [`MAX_TABLE_BYTES`].
pub fn read_table_file(path: &Path) -> Result<Vec<u8>, LoadError> {
    crate::pipeline::store::read_capped(path, MAX_TABLE_BYTES).map_err(|e| match e {
        crate::pipeline::store::StoreError::Io { source, .. } => LoadError::Io {
            path: path.to_path_buf(),
            source,
        },
        _ => file_err(
            path,
            format!(
                "larger than {} MiB; allowed: a weight table of at most {} MiB",
                MAX_TABLE_BYTES >> 20,
                MAX_TABLE_BYTES >> 20
            ),
        ),
    })
}

/// Loads a bilinear weight table. The grid must be full (see [`BilinearTable::from_rows`]).
pub fn load_weight_table(path: &Path, format: MapFormat) -> Result<BilinearTable, LoadError> {
    let is_parquet = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("parquet"));
    let rows = match format {
        MapFormat::Parquet => parquet_rows(path)?,
        MapFormat::Auto if is_parquet => parquet_rows(path)?,
        MapFormat::Auto | MapFormat::Csv | MapFormat::Authors => {
            let bytes = read_table_file(path)?;
            let text = String::from_utf8(bytes)
                .map_err(|_| file_err(path, "not UTF-8 text (a CSV table is expected)"))?;
            let authors = match format {
                MapFormat::Authors => true,
                MapFormat::Csv => false,
                _ => {
                    let first = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
                    let fields: Vec<&str> = first.split(',').collect();
                    fields.len() == 5 && fields.iter().all(|f| f.trim().parse::<f64>().is_ok())
                }
            };
            if authors {
                authors_rows(path, &text)?
            } else {
                csv_rows(path, &text)?
            }
        }
    };
    if rows.is_empty() {
        return Err(file_err(path, "no rows"));
    }
    BilinearTable::from_rows(&rows).map_err(|source| LoadError::Map {
        path: path.to_path_buf(),
        source,
    })
}

fn parse_field(path: &Path, line: usize, name: &str, s: &str) -> Result<f64, LoadError> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| line_err(path, line, format!("{name} = {s:?} is not a number")))?;
    if !v.is_finite() {
        return Err(line_err(
            path,
            line,
            format!("{name} = {s:?} is not finite"),
        ));
    }
    Ok(v)
}

fn authors_rows(path: &Path, text: &str) -> Result<Vec<[f64; 4]>, LoadError> {
    const NAMES: [&str; 5] = [
        "log10 a_u",
        "log10 a_v",
        "log10 h_u",
        "log10 h_v",
        "log10 s",
    ];
    let mut rows = Vec::new();
    for (i, l) in text.lines().enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = l.split(',').collect();
        if fields.len() != 5 {
            return Err(line_err(
                path,
                i + 1,
                format!(
                    "expected 5 fields ({}), found {}",
                    NAMES.join(", "),
                    fields.len()
                ),
            ));
        }
        let mut v = [0.0; 5];
        for (k, f) in fields.iter().enumerate() {
            v[k] = parse_field(path, i + 1, NAMES[k], f)?;
        }
        rows.push([v[2], v[3], v[0], v[1]]);
    }
    Ok(rows)
}

fn csv_rows(path: &Path, text: &str) -> Result<Vec<[f64; 4]>, LoadError> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let Some((_, header)) = lines.next() else {
        return Err(file_err(path, "empty file"));
    };
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let mut idx = [0usize; 4];
    for (k, col) in TABLE_COLUMNS.iter().enumerate() {
        idx[k] = names.iter().position(|n| n == col).ok_or_else(|| {
            line_err(
                path,
                1,
                format!(
                    "header lacks column `{col}` (needs {})",
                    TABLE_COLUMNS.join(", ")
                ),
            )
        })?;
    }
    let mut rows = Vec::new();
    for (i, l) in lines {
        let fields: Vec<&str> = l.split(',').collect();
        if fields.len() != names.len() {
            return Err(line_err(
                path,
                i + 1,
                format!("expected {} fields, found {}", names.len(), fields.len()),
            ));
        }
        let mut r = [0.0; 4];
        for k in 0..4 {
            r[k] = parse_field(path, i + 1, TABLE_COLUMNS[k], fields[idx[k]])?;
        }
        rows.push(r);
    }
    Ok(rows)
}

fn parquet_rows(path: &Path) -> Result<Vec<[f64; 4]>, LoadError> {
    let file = bytes::Bytes::from(read_table_file(path)?);
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .and_then(|b| b.build())
        .map_err(|e| file_err(path, format!("not a readable Parquet file: {e}")))?;
    let mut rows = Vec::new();
    for batch in reader {
        let batch = batch.map_err(|e| file_err(path, format!("reading Parquet: {e}")))?;
        let mut cols = Vec::with_capacity(4);
        for col in TABLE_COLUMNS {
            let c = batch.column_by_name(col).ok_or_else(|| {
                file_err(
                    path,
                    format!("no column `{col}` (needs {})", TABLE_COLUMNS.join(", ")),
                )
            })?;
            let c = c
                .as_any()
                .downcast_ref::<Float64Array>()
                .ok_or_else(|| {
                    file_err(
                        path,
                        format!("column `{col}` is {}, expected Float64", c.data_type()),
                    )
                })?
                .clone();
            if c.null_count() > 0 {
                return Err(file_err(path, format!("column `{col}` has nulls")));
            }
            cols.push(c);
        }
        for i in 0..batch.num_rows() {
            rows.push([
                cols[0].value(i),
                cols[1].value(i),
                cols[2].value(i),
                cols[3].value(i),
            ]);
        }
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow_array::{ArrayRef, RecordBatch};
    use arrow_schema::{DataType, Field, Schema};
    use parquet::arrow::ArrowWriter;
    use std::sync::Arc;

    /// Writes a weight table as Parquet (the format [`load_weight_table`] reads; tests only).
    fn write_weight_table_parquet(path: &Path, rows: &[[f64; 4]]) -> Result<(), LoadError> {
        let fields: Vec<Field> = TABLE_COLUMNS
            .iter()
            .map(|c| Field::new(*c, DataType::Float64, false))
            .collect();
        let cols: Vec<ArrayRef> = (0..4)
            .map(|k| {
                Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r[k]))) as ArrayRef
            })
            .collect();
        write_batch(path, Schema::new(fields), cols)
    }

    fn write_batch(path: &Path, schema: Schema, cols: Vec<ArrayRef>) -> Result<(), LoadError> {
        let schema = Arc::new(schema);
        let batch = RecordBatch::try_new(schema.clone(), cols)
            .map_err(|e| file_err(path, format!("building the batch: {e}")))?;
        let file = std::fs::File::create(path).map_err(|source| LoadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut w =
            ArrowWriter::try_new(file, schema, None).map_err(|e| file_err(path, format!("{e}")))?;
        w.write(&batch)
            .map_err(|e| file_err(path, format!("{e}")))?;
        w.close().map_err(|e| file_err(path, format!("{e}")))?;
        Ok(())
    }
    use crate::sim::WeightMap;

    fn grid_rows() -> Vec<[f64; 4]> {
        let mut rows = Vec::new();
        for i in 0..3 {
            for j in 0..3 {
                let (u, v) = (i as f64 - 1.0, j as f64 - 1.0);
                rows.push([u, v, 0.5 * u + v, u - 2.0 * v]);
            }
        }
        rows
    }

    #[test]
    fn the_three_formats_load_the_same_table() {
        let dir = tempfile::tempdir().unwrap();
        let rows = grid_rows();
        let csv = dir.path().join("t.csv");
        let mut text = String::from("log10_a_v,log10_h_u,extra,log10_h_v,log10_a_u\n");
        for r in &rows {
            text += &format!("{},{},7,{},{}\n", r[3], r[0], r[1], r[2]);
        }
        std::fs::write(&csv, text).unwrap();
        let authors = dir.path().join("a.csv");
        let text: String = rows
            .iter()
            .map(|r| format!("{},{},{},{},3.0\n", r[2], r[3], r[0], r[1]))
            .collect();
        std::fs::write(&authors, text).unwrap();
        let pq = dir.path().join("t.parquet");
        write_weight_table_parquet(&pq, &rows).unwrap();
        let want = BilinearTable::from_rows(&rows).unwrap();
        for (p, f) in [
            (&csv, MapFormat::Auto),
            (&csv, MapFormat::Csv),
            (&authors, MapFormat::Auto),
            (&authors, MapFormat::Authors),
            (&pq, MapFormat::Auto),
        ] {
            let got = load_weight_table(p, f).unwrap();
            assert_eq!(got, want, "{p:?} {f:?}");
        }
        assert_eq!(want.log10_cav_weights([0.5, 0.5]), [0.75, -0.5]);
    }

    #[test]
    fn bad_tables_name_the_line_and_field() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.csv");
        std::fs::write(
            &p,
            "log10_h_u,log10_h_v,log10_a_u,log10_a_v\n0,0,1,1\n0,1,x,1\n",
        )
        .unwrap();
        let e = load_weight_table(&p, MapFormat::Auto)
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3") && e.contains("log10_a_u"), "{e}");
        std::fs::write(&p, "log10_h_u,log10_h_v,log10_a_u\n0,0,1\n").unwrap();
        let e = load_weight_table(&p, MapFormat::Auto)
            .unwrap_err()
            .to_string();
        assert!(e.contains("log10_a_v"), "{e}");
        std::fs::write(
            &p,
            "log10_h_u,log10_h_v,log10_a_u,log10_a_v\n0,0,1,1\n0,1,1,1\n1,0,1,1\n",
        )
        .unwrap();
        let e = load_weight_table(&p, MapFormat::Auto)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("not a full grid") && e.contains("missing"),
            "{e}"
        );
    }
}
