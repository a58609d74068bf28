//! Differences between two runs, two artifacts or two tables, on Arrow arrays.
//!
//! Tables are joined on their key columns (declared by the stage kind, recorded in the
//! manifest and the Parquet metadata; rows are joined by position when there are none).
//! Float cells are equal when `|a - b| <= atol + rtol * |b|` (NaN equals NaN); other cells
//! compare exactly. Reported: schema changes, rows only in A or B, differing cells per column
//! with max absolute and relative differences, and a few examples.
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

use arrow_array::{Array, Float64Array, RecordBatch};
use arrow_schema::DataType;
use serde::Serialize;

use super::format::cell;
use crate::pipeline::plan::json_diff;
use crate::pipeline::runs::RunRecord;
use crate::pipeline::store::{self, Artifact, Manifest, StoreError};

/// Tolerances and output size.
#[derive(Clone, Debug)]
pub struct DiffOptions {
    /// Absolute tolerance on floats.
    pub atol: f64,
    /// Relative tolerance on floats.
    pub rtol: f64,
    /// Examples listed per kind of difference.
    pub max_examples: usize,
}

impl Default for DiffOptions {
    fn default() -> Self {
        DiffOptions {
            atol: 0.0,
            rtol: 0.0,
            max_examples: 5,
        }
    }
}

/// Schema differences.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SchemaDiff {
    /// Columns only in A.
    pub only_a: Vec<String>,
    /// Columns only in B.
    pub only_b: Vec<String>,
    /// (column, type in A, type in B).
    pub type_changed: Vec<(String, String, String)>,
}

/// One differing cell.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CellDiff {
    /// Row key.
    pub key: String,
    /// Value in A.
    pub a: String,
    /// Value in B.
    pub b: String,
}

/// Differences in one column over the matched rows.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ColumnDiff {
    /// Column name.
    pub column: String,
    /// Matched rows compared.
    pub compared: usize,
    /// Cells beyond tolerance.
    pub differing: usize,
    /// Max |a - b| over matched finite float cells.
    pub max_abs: Option<f64>,
    /// Max |a - b| / max(|a|, |b|) over matched finite float cells.
    pub max_rel: Option<f64>,
    /// First differing cells.
    pub examples: Vec<CellDiff>,
}

/// Differences between two versions of a table.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TableDiff {
    /// Table name.
    pub table: String,
    /// Join columns used (empty: by position).
    pub key_columns: Vec<String>,
    /// Rows in A.
    pub rows_a: usize,
    /// Rows in B.
    pub rows_b: usize,
    /// Schema differences.
    pub schema: SchemaDiff,
    /// Number of rows only in A.
    pub only_in_a: usize,
    /// Number of rows only in B.
    pub only_in_b: usize,
    /// First keys only in A.
    pub examples_only_a: Vec<String>,
    /// First keys only in B.
    pub examples_only_b: Vec<String>,
    /// Rows whose key repeats (joined on first occurrence).
    pub duplicate_keys: usize,
    /// Per common non-key column.
    pub columns: Vec<ColumnDiff>,
    /// True if nothing differs beyond tolerance.
    pub identical: bool,
}

fn is_float(t: &DataType) -> bool {
    matches!(t, DataType::Float16 | DataType::Float32 | DataType::Float64)
}

fn row_keys(b: &RecordBatch, cols: &[String]) -> Vec<String> {
    if cols.is_empty() {
        return (0..b.num_rows()).map(|i| format!("#{i}")).collect();
    }
    let arrays: Vec<&dyn Array> = cols
        .iter()
        .map(|c| b.column_by_name(c).expect("checked").as_ref())
        .collect();
    (0..b.num_rows())
        .map(|r| {
            cols.iter()
                .zip(&arrays)
                .map(|(c, a)| format!("{c}={}", cell(*a, r)))
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

fn index(keys: &[String]) -> (HashMap<&str, usize>, usize) {
    let mut m = HashMap::new();
    let mut dups = 0;
    for (i, k) in keys.iter().enumerate() {
        if m.insert(k.as_str(), i).is_some() {
            dups += 1;
        }
    }
    // keep first occurrence
    for (i, k) in keys.iter().enumerate().rev() {
        m.insert(k.as_str(), i);
    }
    (m, dups)
}

/// Diffs two versions of table `name`, joined on `key_columns` (those present in both).
pub fn diff_tables(
    name: &str,
    a: &RecordBatch,
    b: &RecordBatch,
    key_columns: &[String],
    opts: &DiffOptions,
) -> TableDiff {
    let (sa, sb) = (a.schema(), b.schema());
    let mut schema = SchemaDiff::default();
    let names_b: BTreeSet<&str> = sb.fields().iter().map(|f| f.name().as_str()).collect();
    let names_a: BTreeSet<&str> = sa.fields().iter().map(|f| f.name().as_str()).collect();
    for f in sa.fields() {
        match sb.field_with_name(f.name()) {
            Err(_) => schema.only_a.push(f.name().clone()),
            Ok(g) if g.data_type() != f.data_type() => schema.type_changed.push((
                f.name().clone(),
                f.data_type().to_string(),
                g.data_type().to_string(),
            )),
            Ok(_) => {}
        }
    }
    schema.only_b = names_b
        .difference(&names_a)
        .map(|s| s.to_string())
        .collect();
    let keys: Vec<String> = key_columns
        .iter()
        .filter(|k| names_a.contains(k.as_str()) && names_b.contains(k.as_str()))
        .cloned()
        .collect();
    let (ka, kb) = (row_keys(a, &keys), row_keys(b, &keys));
    let (ia, da) = index(&ka);
    let (ib, db) = index(&kb);
    let mut pairs = Vec::new();
    let (mut only_a, mut only_b) = (Vec::new(), Vec::new());
    let mut seen = BTreeSet::new();
    for (i, k) in ka.iter().enumerate() {
        if ia[k.as_str()] != i || !seen.insert(k.as_str()) {
            continue;
        }
        match ib.get(k.as_str()) {
            Some(&j) => pairs.push((i, j, k.as_str())),
            None => only_a.push(k.clone()),
        }
    }
    for (j, k) in kb.iter().enumerate() {
        if ib[k.as_str()] == j && !ia.contains_key(k.as_str()) {
            only_b.push(k.clone());
        }
    }
    let mut columns = Vec::new();
    for f in sa.fields() {
        let c = f.name();
        if keys.contains(c) {
            continue;
        }
        let (Some(x), Some(y)) = (a.column_by_name(c), b.column_by_name(c)) else {
            continue;
        };
        let mut cd = ColumnDiff {
            column: c.clone(),
            compared: pairs.len(),
            differing: 0,
            max_abs: None,
            max_rel: None,
            examples: vec![],
        };
        let float = is_float(x.data_type()) || is_float(y.data_type());
        let cast = |arr: &dyn Array| -> Option<Float64Array> {
            arrow_cast::cast(arr, &DataType::Float64)
                .ok()
                .and_then(|a| a.as_any().downcast_ref::<Float64Array>().cloned())
        };
        let (fx, fy) = if float {
            (cast(x.as_ref()), cast(y.as_ref()))
        } else {
            (None, None)
        };
        for &(i, j, k) in &pairs {
            let differs = match (&fx, &fy) {
                (Some(fx), Some(fy)) => match (fx.is_null(i), fy.is_null(j)) {
                    (true, true) => false,
                    (false, false) => {
                        let (u, v) = (fx.value(i), fy.value(j));
                        if u.is_nan() && v.is_nan() {
                            false
                        } else {
                            if u.is_finite() && v.is_finite() {
                                let d = (u - v).abs();
                                let scale = u.abs().max(v.abs());
                                let r = if scale > 0.0 { d / scale } else { 0.0 };
                                cd.max_abs = Some(cd.max_abs.map_or(d, |m: f64| m.max(d)));
                                cd.max_rel = Some(cd.max_rel.map_or(r, |m: f64| m.max(r)));
                                d > opts.atol + opts.rtol * v.abs()
                            } else {
                                u != v
                            }
                        }
                    }
                    _ => true,
                },
                _ => cell(x.as_ref(), i) != cell(y.as_ref(), j),
            };
            if differs {
                cd.differing += 1;
                if cd.examples.len() < opts.max_examples {
                    cd.examples.push(CellDiff {
                        key: k.to_string(),
                        a: cell(x.as_ref(), i),
                        b: cell(y.as_ref(), j),
                    });
                }
            }
        }
        columns.push(cd);
    }
    let identical = schema == SchemaDiff::default()
        && only_a.is_empty()
        && only_b.is_empty()
        && columns.iter().all(|c| c.differing == 0);
    TableDiff {
        table: name.to_string(),
        key_columns: keys,
        rows_a: a.num_rows(),
        rows_b: b.num_rows(),
        schema,
        only_in_a: only_a.len(),
        only_in_b: only_b.len(),
        examples_only_a: only_a.into_iter().take(opts.max_examples).collect(),
        examples_only_b: only_b.into_iter().take(opts.max_examples).collect(),
        duplicate_keys: da + db,
        columns,
        identical,
    }
}

/// A metric in A and B.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MetricDelta {
    /// `stage.metric` (or `metric` for artifacts).
    pub name: String,
    /// Value in A (None if absent).
    pub a: Option<f64>,
    /// Value in B.
    pub b: Option<f64>,
    /// b - a.
    pub delta: Option<f64>,
}

fn metric_deltas(
    prefix: &str,
    a: &BTreeMap<String, f64>,
    b: &BTreeMap<String, f64>,
) -> Vec<MetricDelta> {
    let names: BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    names
        .into_iter()
        .map(|n| {
            let (x, y) = (a.get(n).copied(), b.get(n).copied());
            MetricDelta {
                name: format!("{prefix}{n}"),
                a: x,
                b: y,
                delta: x.zip(y).map(|(x, y)| y - x),
            }
        })
        .collect()
}

/// Differences between two artifacts (entries).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ArtifactDiff {
    /// `stage/key` of A.
    pub a: String,
    /// `stage/key` of B.
    pub b: String,
    /// Same key (then the tables are equal by construction, unless corrupt).
    pub same_key: bool,
    /// Differences of what the keys hash (kind, version, params, inputs, seed).
    pub config: Vec<String>,
    /// Metric deltas.
    pub metrics: Vec<MetricDelta>,
    /// Per table present in both.
    pub tables: Vec<TableDiff>,
    /// Tables only in A.
    pub tables_only_a: Vec<String>,
    /// Tables only in B.
    pub tables_only_b: Vec<String>,
}

impl ArtifactDiff {
    /// True if config, metrics and tables are all equal within tolerance.
    pub fn identical(&self) -> bool {
        self.config.is_empty()
            && self.tables_only_a.is_empty()
            && self.tables_only_b.is_empty()
            && self.tables.iter().all(|t| t.identical)
            && self.metrics.iter().all(|m| {
                m.a == m.b || (m.a.is_some_and(f64::is_nan) && m.b.is_some_and(f64::is_nan))
            })
    }
}

/// Reads a complete, verified entry's manifest.
pub fn read_entry(dir: &Path) -> Result<Manifest, StoreError> {
    Ok(Artifact::open(dir, true)?.manifest)
}

fn material_json(m: &Manifest) -> serde_json::Value {
    serde_json::json!({"kind": m.kind, "version": m.version, "params": m.params, "inputs": m.inputs, "seed": m.seed})
}

/// Diffs two complete entries.
pub fn diff_artifacts(
    dir_a: &Path,
    dir_b: &Path,
    opts: &DiffOptions,
) -> Result<ArtifactDiff, StoreError> {
    let (aa, ab) = (Artifact::open(dir_a, true)?, Artifact::open(dir_b, true)?);
    let (ma, mb) = (&aa.manifest, &ab.manifest);
    let mut config = Vec::new();
    json_diff("", &material_json(ma), &material_json(mb), &mut config);
    let config = config
        .into_iter()
        .map(|s| s.trim_start_matches('.').to_string())
        .collect();
    let mut tables = Vec::new();
    for (name, ia) in &ma.tables {
        if mb.tables.contains_key(name) {
            let (ta, tb) = (aa.table(name)?, ab.table(name)?);
            tables.push(diff_tables(name, &ta, &tb, &ia.key_columns, opts));
        }
    }
    Ok(ArtifactDiff {
        a: format!("{}/{}", ma.stage, ma.key.short()),
        b: format!("{}/{}", mb.stage, mb.key.short()),
        same_key: ma.key == mb.key,
        config,
        metrics: metric_deltas("", &ma.metrics, &mb.metrics),
        tables_only_a: ma
            .tables
            .keys()
            .filter(|k| !mb.tables.contains_key(*k))
            .cloned()
            .collect(),
        tables_only_b: mb
            .tables
            .keys()
            .filter(|k| !ma.tables.contains_key(*k))
            .cloned()
            .collect(),
        tables,
    })
}

/// One stage's keys in two runs.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StageKeys {
    /// Stage name.
    pub stage: String,
    /// Key in A (None: stage absent).
    pub key_a: Option<String>,
    /// Key in B.
    pub key_b: Option<String>,
}

/// Differences between two runs.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunDiff {
    /// Run id A.
    pub a: String,
    /// Run id B.
    pub b: String,
    /// Differing config keys (resolved pipeline, seed, overrides, sweep point).
    pub config: Vec<String>,
    /// Stages whose keys differ.
    pub stages: Vec<StageKeys>,
    /// Stages with equal keys.
    pub same_stages: Vec<String>,
    /// Metric deltas (`stage.metric`).
    pub metrics: Vec<MetricDelta>,
    /// Artifact diffs of stages whose keys differ (when both are in the store).
    pub artifacts: Vec<ArtifactDiff>,
    /// Stages whose artifacts could not be compared, and why.
    pub not_compared: Vec<String>,
}

/// Diffs two runs; artifacts are read from the store at `root`.
pub fn diff_runs(
    a: &RunRecord,
    b: &RunRecord,
    store: &store::Store,
    opts: &DiffOptions,
) -> RunDiff {
    let cfg = |r: &RunRecord| serde_json::json!({"config": r.config, "overrides": r.overrides, "sweep_point": r.sweep_point, "seed": r.seed, "pipeline": r.pipeline, "experiment": r.experiment});
    let mut config = Vec::new();
    json_diff("", &cfg(a), &cfg(b), &mut config);
    let config = config
        .into_iter()
        .map(|s| s.trim_start_matches('.').to_string())
        .collect();
    let names: Vec<&String> = {
        let mut v: Vec<&String> = a.stages.iter().map(|s| &s.name).collect();
        v.extend(
            b.stages
                .iter()
                .map(|s| &s.name)
                .filter(|n| a.stage(n).is_none()),
        );
        v
    };
    let (mut stages, mut same, mut metrics, mut artifacts, mut not_compared) =
        (vec![], vec![], vec![], vec![], vec![]);
    for n in names {
        let (sa, sb) = (a.stage(n), b.stage(n));
        let empty = BTreeMap::new();
        metrics.extend(metric_deltas(
            &format!("{n}."),
            sa.map_or(&empty, |s| &s.metrics),
            sb.map_or(&empty, |s| &s.metrics),
        ));
        match (sa, sb) {
            (Some(x), Some(y)) if x.key == y.key => same.push(n.clone()),
            (Some(x), Some(y)) => {
                stages.push(StageKeys {
                    stage: n.clone(),
                    key_a: Some(x.key.to_string()),
                    key_b: Some(y.key.to_string()),
                });
                match diff_artifacts(
                    &store.entry_dir(n, &x.key),
                    &store.entry_dir(n, &y.key),
                    opts,
                ) {
                    Ok(d) => artifacts.push(d),
                    Err(e) => not_compared.push(format!("{n}: {e}")),
                }
            }
            _ => stages.push(StageKeys {
                stage: n.clone(),
                key_a: sa.map(|s| s.key.to_string()),
                key_b: sb.map(|s| s.key.to_string()),
            }),
        }
    }
    RunDiff {
        a: a.run_id.clone(),
        b: b.run_id.clone(),
        config,
        stages,
        same_stages: same,
        metrics,
        artifacts,
        not_compared,
    }
}

fn fnum(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| {
        if v == 0.0 || (1e-3..1e6).contains(&v.abs()) {
            let s = format!("{v:.6}");
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            format!("{v:.6e}")
        }
    })
}

/// Human-readable text of a table diff.
pub fn render_table(t: &TableDiff, out: &mut String) {
    let keys = if t.key_columns.is_empty() {
        "row position".to_string()
    } else {
        t.key_columns.join(", ")
    };
    out.push_str(&format!(
        "  table {}: {} rows in A, {} in B (joined on {keys}){}\n",
        t.table,
        t.rows_a,
        t.rows_b,
        if t.identical { ": identical" } else { "" }
    ));
    for c in &t.schema.only_a {
        out.push_str(&format!("    column {c}: only in A\n"));
    }
    for c in &t.schema.only_b {
        out.push_str(&format!("    column {c}: only in B\n"));
    }
    for (c, x, y) in &t.schema.type_changed {
        out.push_str(&format!("    column {c}: type {x} -> {y}\n"));
    }
    if t.only_in_a > 0 {
        out.push_str(&format!(
            "    {} rows only in A, e.g. {}\n",
            t.only_in_a,
            t.examples_only_a.join("; ")
        ));
    }
    if t.only_in_b > 0 {
        out.push_str(&format!(
            "    {} rows only in B, e.g. {}\n",
            t.only_in_b,
            t.examples_only_b.join("; ")
        ));
    }
    if t.duplicate_keys > 0 {
        out.push_str(&format!(
            "    {} rows with a repeated key (first occurrence used)\n",
            t.duplicate_keys
        ));
    }
    for c in &t.columns {
        if c.differing > 0 || c.max_abs.is_some_and(|m| m > 0.0) {
            out.push_str(&format!(
                "    {}: {} of {} cells differ beyond tolerance; max abs diff {}, max rel diff {}\n",
                c.column,
                c.differing,
                c.compared,
                fnum(c.max_abs),
                fnum(c.max_rel)
            ));
            for e in &c.examples {
                out.push_str(&format!("      [{}] {} -> {}\n", e.key, e.a, e.b));
            }
        }
    }
}

fn render_metrics(ms: &[MetricDelta], out: &mut String) {
    let changed: Vec<&MetricDelta> = ms
        .iter()
        .filter(|m| m.a != m.b && !(m.a.is_some_and(f64::is_nan) && m.b.is_some_and(f64::is_nan)))
        .collect();
    if changed.is_empty() {
        if !ms.is_empty() {
            out.push_str("metrics: equal\n");
        }
        return;
    }
    out.push_str("metrics (A -> B, delta):\n");
    for m in changed {
        out.push_str(&format!(
            "  {}: {} -> {} ({})\n",
            m.name,
            fnum(m.a),
            fnum(m.b),
            fnum(m.delta)
        ));
    }
}

/// Human-readable text of an artifact diff.
pub fn render_artifact(d: &ArtifactDiff, out: &mut String) {
    out.push_str(&format!(
        "artifact {} vs {}{}\n",
        d.a,
        d.b,
        if d.identical() { ": identical" } else { "" }
    ));
    for c in &d.config {
        out.push_str(&format!("  config {c}\n"));
    }
    render_metrics(&d.metrics, out);
    for t in &d.tables_only_a {
        out.push_str(&format!("  table {t}: only in A\n"));
    }
    for t in &d.tables_only_b {
        out.push_str(&format!("  table {t}: only in B\n"));
    }
    for t in &d.tables {
        render_table(t, out);
    }
}

/// Human-readable text of a run diff.
pub fn render_run(d: &RunDiff) -> String {
    let mut out = format!("run {} vs {}\n", d.a, d.b);
    if d.config.is_empty() {
        out.push_str("config: equal\n");
    } else {
        out.push_str("config:\n");
        for c in &d.config {
            out.push_str(&format!("  {c}\n"));
        }
    }
    if !d.same_stages.is_empty() {
        out.push_str(&format!("same keys: {}\n", d.same_stages.join(", ")));
    }
    for s in &d.stages {
        let k = |x: &Option<String>| {
            x.as_deref()
                .map_or("(absent)".to_string(), |k| k[..12.min(k.len())].to_string())
        };
        out.push_str(&format!(
            "stage {}: key {} -> {}\n",
            s.stage,
            k(&s.key_a),
            k(&s.key_b)
        ));
    }
    render_metrics(&d.metrics, &mut out);
    for a in &d.artifacts {
        render_artifact(a, &mut out);
    }
    for n in &d.not_compared {
        out.push_str(&format!("not compared: {n}\n"));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::TableBuilder;

    fn t(ids: Vec<u32>, xs: Vec<f64>, s: Vec<&str>) -> RecordBatch {
        TableBuilder::new()
            .column("id", ids)
            .column("x", xs)
            .column("s", s)
            .build()
            .unwrap()
    }

    #[test]
    fn identical_tables_in_another_row_order_are_identical_when_joined_on_keys() {
        let a = t(vec![1, 2, 3], vec![0.1, 0.2, f64::NAN], vec!["a", "b", "c"]);
        let b = t(vec![3, 1, 2], vec![f64::NAN, 0.1, 0.2], vec!["c", "a", "b"]);
        let d = diff_tables("t", &a, &b, &["id".into()], &DiffOptions::default());
        assert!(d.identical, "{d:?}");
        // Without keys, rows are joined by position and differ.
        let d = diff_tables("t", &a, &b, &[], &DiffOptions::default());
        assert!(!d.identical);
        assert_eq!(
            d.columns
                .iter()
                .find(|c| c.column == "s")
                .unwrap()
                .differing,
            3
        );
    }

    #[test]
    fn reports_rows_only_on_one_side_cells_beyond_tolerance_and_schema_changes() {
        let a = t(vec![1, 2, 3], vec![1.0, 2.0, 3.0], vec!["a", "b", "c"]);
        let b = TableBuilder::new()
            .column("id", vec![2u32, 3, 4])
            .column("x", vec![2.0 + 1e-9, 3.5, 4.0])
            .column("s", vec![1i64, 2, 3])
            .column("extra", vec![true, false, true])
            .build()
            .unwrap();
        let opts = DiffOptions {
            atol: 1e-6,
            rtol: 0.0,
            max_examples: 5,
        };
        let d = diff_tables("t", &a, &b, &["id".into()], &opts);
        assert_eq!((d.only_in_a, d.only_in_b), (1, 1));
        assert_eq!(d.examples_only_a, vec!["id=1"]);
        assert_eq!(d.examples_only_b, vec!["id=4"]);
        assert_eq!(d.schema.only_b, vec!["extra"]);
        assert_eq!(
            d.schema.type_changed,
            vec![("s".into(), "Utf8".into(), "Int64".into())]
        );
        let x = d.columns.iter().find(|c| c.column == "x").unwrap();
        assert_eq!(x.compared, 2);
        assert_eq!(x.differing, 1, "1e-9 is within atol, 0.5 is not");
        assert_eq!(x.max_abs, Some(0.5));
        assert!((x.max_rel.unwrap() - 0.5 / 3.5).abs() < 1e-15);
        assert_eq!(
            x.examples[0],
            CellDiff {
                key: "id=3".into(),
                a: "3.0".into(),
                b: "3.5".into()
            }
        );
        // A relative tolerance of 20 % accepts 3.0 vs 3.5.
        let d = diff_tables(
            "t",
            &a,
            &b,
            &["id".into()],
            &DiffOptions {
                atol: 0.0,
                rtol: 0.2,
                max_examples: 5,
            },
        );
        assert_eq!(
            d.columns
                .iter()
                .find(|c| c.column == "x")
                .unwrap()
                .differing,
            0
        );
        let mut s = String::new();
        render_table(&d, &mut s);
        assert!(
            s.contains("column extra: only in B") && s.contains("1 rows only in A"),
            "{s}"
        );
    }

    #[test]
    fn nulls_and_nan_compare_as_values() {
        let a = TableBuilder::new()
            .column("x", vec![Some(1.0), None, Some(f64::NAN)])
            .build()
            .unwrap();
        let b = TableBuilder::new()
            .column("x", vec![None, None, Some(f64::NAN)])
            .build()
            .unwrap();
        let d = diff_tables("t", &a, &b, &[], &DiffOptions::default());
        assert_eq!(d.columns[0].differing, 1);
        assert_eq!(d.columns[0].examples[0].b, "null");
    }
}
