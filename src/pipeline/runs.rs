//! Run records: one Parquet file per run (per sweep point of an invocation) under `<store>/runs/`, so
//! `pl.scan_parquet("artifacts/runs/*.parquet")` lists them. Every file has the same schema;
//! the full record is also kept as JSON in the key-value metadata `NAME.run`, which is what
//! the Rust side reads back.
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use arrow_array::{
    Array, ArrayRef, Float64Array, ListArray, RecordBatch, StringArray, StructArray, UInt64Array,
};
use arrow_buffer::{OffsetBuffer, ScalarBuffer};
use arrow_schema::{DataType, Field, Fields, Schema};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::hash::{Key, KeyMaterial};
use super::identity::current;
use super::status::{RunStatus, StageStatus};
use super::store::Metrics;
use super::store::{self, metrics_json, Store, StoreError};

/// Layout version of run records.
pub const RUN_SCHEMA: u32 = 1;

/// One stage within a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageRun {
    /// Stage name.
    pub name: String,
    /// Kind.
    pub kind: String,
    /// Key.
    pub key: Key,
    /// What the key hashes (for `--dry-run` reasons and `diff`).
    pub material: KeyMaterial,
    /// How the stage ended in this run (`pending` until it runs).
    pub status: StageStatus,
    /// Seconds.
    pub duration_s: f64,
    /// Units of the stage.
    pub units_total: u64,
    /// Units computed in this run.
    pub units_computed: u64,
    /// Headline metrics.
    #[serde(with = "metrics_json")]
    pub metrics: Metrics,
}

/// A recorded run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    /// [`RUN_SCHEMA`].
    pub schema: u32,
    /// Unique id (sortable by start time).
    pub run_id: String,
    /// Id shared by the runs of one invocation (sweep points and aggregates).
    pub group: String,
    /// RFC 3339 start time.
    pub started: String,
    /// RFC 3339 end time.
    pub finished: Option<String>,
    /// Status.
    pub status: RunStatus,
    /// Pipeline file as given.
    pub pipeline: String,
    /// Experiment file, if any.
    pub experiment: Option<String>,
    /// Overrides applied (`path=value`).
    pub overrides: Vec<String>,
    /// Sweep point labels (`aggregate` for the aggregate run of a sweep).
    pub sweep_point: BTreeMap<String, Value>,
    /// Run seed.
    pub seed: u64,
    /// Resolved pipeline document.
    pub config: Value,
    /// Wall time, seconds.
    pub duration_s: f64,
    /// Stages in execution order.
    pub stages: Vec<StageRun>,
    /// Error message of a failed run.
    pub error: Option<String>,
    /// Tool version.
    pub tool_version: String,
    /// Process id of the runner.
    pub pid: u32,
}

impl RunRecord {
    /// Whether the process that wrote this record is alive (pid on this host; `None` where
    /// that cannot be told: no /proc). Meaningful for `running` records.
    pub fn runner_alive(&self) -> Option<bool> {
        std::path::Path::new("/proc/self")
            .exists()
            .then(|| std::path::Path::new(&format!("/proc/{}", self.pid)).exists())
    }
    /// The stage `name`.
    pub fn stage(&self, name: &str) -> Option<&StageRun> {
        self.stages.iter().find(|s| s.name == name)
    }
}

/// A fresh run id: `YYYYMMDDTHHMMSS-xxxxxx` (UTC time + 6 hex digits of a hash of time and pid).
pub fn new_run_id() -> String {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    let t = super::time::rfc3339(now.as_secs() as i64, 0);
    let compact: String = t[..19].chars().filter(|c| *c != '-' && *c != ':').collect();
    let mut h = blake3::Hasher::new();
    h.update(&now.as_nanos().to_le_bytes());
    h.update(&std::process::id().to_le_bytes());
    format!("{compact}-{}", &h.finalize().to_hex()[..6])
}

fn stage_fields() -> Fields {
    Fields::from(vec![
        Field::new("name", DataType::Utf8, false),
        Field::new("kind", DataType::Utf8, false),
        Field::new("key", DataType::Utf8, false),
        Field::new("status", DataType::Utf8, false),
        Field::new("duration_s", DataType::Float64, false),
        Field::new("units_total", DataType::UInt64, false),
        Field::new("units_computed", DataType::UInt64, false),
    ])
}

fn metric_fields() -> Fields {
    Fields::from(vec![
        Field::new("stage", DataType::Utf8, false),
        Field::new("name", DataType::Utf8, false),
        Field::new("value", DataType::Float64, false),
    ])
}

fn list_of(
    fields: Fields,
    cols: Vec<ArrayRef>,
    n: usize,
) -> Result<ListArray, arrow_schema::ArrowError> {
    let s = StructArray::try_new(fields.clone(), cols, None)?;
    let item = Arc::new(Field::new("item", DataType::Struct(fields), false));
    ListArray::try_new(
        item,
        OffsetBuffer::new(ScalarBuffer::from(vec![0i32, n as i32])),
        Arc::new(s),
        None,
    )
}

/// The one-row table of a run.
pub fn run_batch(r: &RunRecord) -> Result<RecordBatch, arrow_schema::ArrowError> {
    let s = &r.stages;
    let stages = list_of(
        stage_fields(),
        vec![
            Arc::new(StringArray::from_iter_values(
                s.iter().map(|x| x.name.as_str()),
            )),
            Arc::new(StringArray::from_iter_values(
                s.iter().map(|x| x.kind.as_str()),
            )),
            Arc::new(StringArray::from_iter_values(
                s.iter().map(|x| x.key.as_str()),
            )),
            Arc::new(StringArray::from_iter_values(
                s.iter().map(|x| x.status.as_str()),
            )),
            Arc::new(Float64Array::from_iter_values(
                s.iter().map(|x| x.duration_s),
            )),
            Arc::new(UInt64Array::from_iter_values(
                s.iter().map(|x| x.units_total),
            )),
            Arc::new(UInt64Array::from_iter_values(
                s.iter().map(|x| x.units_computed),
            )),
        ],
        s.len(),
    )?;
    let ms: Vec<(&str, &str, f64)> = s
        .iter()
        .flat_map(|x| {
            x.metrics
                .iter()
                .map(move |(k, v)| (x.name.as_str(), k.as_str(), *v))
        })
        .collect();
    let metrics = list_of(
        metric_fields(),
        vec![
            Arc::new(StringArray::from_iter_values(ms.iter().map(|m| m.0))),
            Arc::new(StringArray::from_iter_values(ms.iter().map(|m| m.1))),
            Arc::new(Float64Array::from_iter_values(ms.iter().map(|m| m.2))),
        ],
        ms.len(),
    )?;
    let one = |v: &str| -> ArrayRef { Arc::new(StringArray::from(vec![v])) };
    let opt = |v: &Option<String>| -> ArrayRef { Arc::new(StringArray::from(vec![v.clone()])) };
    let schema = Schema::new(vec![
        Field::new("run_id", DataType::Utf8, false),
        Field::new("group", DataType::Utf8, false),
        Field::new("started", DataType::Utf8, false),
        Field::new("finished", DataType::Utf8, true),
        Field::new("status", DataType::Utf8, false),
        Field::new("pipeline", DataType::Utf8, false),
        Field::new("experiment", DataType::Utf8, true),
        Field::new("overrides", DataType::Utf8, false),
        Field::new("sweep_point", DataType::Utf8, false),
        Field::new("seed", DataType::UInt64, false),
        Field::new("duration_s", DataType::Float64, false),
        Field::new("error", DataType::Utf8, true),
        Field::new("tool_version", DataType::Utf8, false),
        Field::new("stages", stages.data_type().clone(), false),
        Field::new("metrics", metrics.data_type().clone(), false),
    ]);
    RecordBatch::try_new(
        Arc::new(schema),
        vec![
            one(&r.run_id),
            one(&r.group),
            one(&r.started),
            opt(&r.finished),
            one(r.status.as_str()),
            one(&r.pipeline),
            opt(&r.experiment),
            one(&json(&r.overrides)),
            one(&json(&r.sweep_point)),
            Arc::new(UInt64Array::from(vec![r.seed])),
            Arc::new(Float64Array::from(vec![r.duration_s])),
            opt(&r.error),
            one(&r.tool_version),
            Arc::new(stages),
            Arc::new(metrics),
        ],
    )
}

fn json<T: Serialize>(v: &T) -> String {
    serde_json::to_string(v).expect("json")
}

/// Path of a run's file.
pub fn run_path(store: &Store, run_id: &str) -> PathBuf {
    store.runs_dir().join(format!("{run_id}.parquet"))
}

/// Writes (or rewrites) a run record atomically.
pub fn write_run(store: &Store, r: &RunRecord) -> Result<PathBuf, StoreError> {
    let path = run_path(store, &r.run_id);
    let batch = run_batch(r).map_err(|e| StoreError::Corrupt {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    let j = serde_json::to_string(r).expect("json");
    let kv = BTreeMap::from([
        (
            current().meta("run.blake3"),
            blake3::hash(j.as_bytes()).to_hex().to_string(),
        ),
        (current().meta("run"), j),
        (
            current().meta("tool_version"),
            current().version.to_string(),
        ),
    ]);
    store::write_parquet(&path, &batch, &kv, &["run_id"])?;
    Ok(path)
}

/// Reads one run file; the record's checksum (`NAME.run.blake3`) must be there and match.
pub fn read_run(path: &std::path::Path) -> Result<RunRecord, StoreError> {
    let (_, kv) = store::read_parquet(path)?;
    let j = kv
        .get(&current().meta("run"))
        .ok_or_else(|| StoreError::Corrupt {
            path: path.into(),
            reason: format!("no `{}` metadata (not a run record)", current().meta("run")),
        })?;
    let sum = current().meta("run.blake3");
    match kv.get(&sum) {
        Some(c) if blake3::hash(j.as_bytes()).to_hex().as_str() == c => {}
        Some(_) => {
            return Err(StoreError::Corrupt {
                path: path.into(),
                reason: format!("the run record fails its checksum (`{sum}`)"),
            })
        }
        None => {
            return Err(StoreError::Corrupt {
                path: path.into(),
                reason: format!(
                    "no `{sum}` metadata (edited, or written by an older version: not trusted)"
                ),
            })
        }
    }
    serde_json::from_str(j).map_err(|source| StoreError::Json {
        path: path.into(),
        source,
    })
}

/// For `store migrate`: gives every run record of the older layout (no checksum) one;
/// returns the files rewritten. A record that does not parse is left as it is (and reported by
/// every reader).
pub fn migrate_runs(store: &Store) -> Result<Vec<PathBuf>, StoreError> {
    let mut out = Vec::new();
    let Ok(rd) = std::fs::read_dir(store.runs_dir()) else {
        return Ok(out);
    };
    for e in rd.filter_map(Result::ok) {
        let p = e.path();
        if p.extension().is_none_or(|x| x != "parquet")
            || e.file_name().to_string_lossy().starts_with('.')
            || !e.file_type().is_ok_and(|t| t.is_file())
        {
            continue;
        }
        let Ok((_, kv)) = store::read_parquet(&p) else {
            continue;
        };
        if kv.contains_key(&current().meta("run.blake3")) {
            continue;
        }
        let Some(rec) = kv
            .get(&current().meta("run"))
            .and_then(|j| serde_json::from_str::<RunRecord>(j).ok())
        else {
            continue;
        };
        if run_path(store, &rec.run_id) == p {
            write_run(store, &rec)?;
            out.push(p);
        }
    }
    Ok(out)
}

/// All readable runs, oldest first, and the errors of unreadable files.
pub fn read_runs(store: &Store) -> (Vec<RunRecord>, Vec<StoreError>) {
    let mut runs = Vec::new();
    let mut errs = Vec::new();
    let Ok(rd) = std::fs::read_dir(store.runs_dir()) else {
        return (runs, errs);
    };
    for e in rd.filter_map(Result::ok) {
        let p = e.path();
        if p.extension().is_some_and(|x| x == "parquet")
            && !e.file_name().to_string_lossy().starts_with('.')
        {
            match read_run(&p) {
                Ok(r) => runs.push(r),
                Err(err) => errs.push(err),
            }
        }
    }
    runs.sort_by(|a, b| (&a.started, &a.run_id).cmp(&(&b.started, &b.run_id)));
    (runs, errs)
}

/// The material recorded for stage `name` by the latest run that has it.
pub fn last_material<'a>(runs: &'a [RunRecord], name: &str) -> Option<&'a KeyMaterial> {
    runs.iter()
        .rev()
        .find_map(|r| r.stage(name).map(|s| &s.material))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::hash::KEY_SCHEMA;

    fn record(id: &str) -> RunRecord {
        let material = KeyMaterial {
            schema: KEY_SCHEMA,
            kind: "toy".into(),
            version: 1,
            params: serde_json::json!({}),
            inputs: BTreeMap::new(),
            seed: None,
        };
        RunRecord {
            schema: RUN_SCHEMA,
            run_id: id.into(),
            group: id.into(),
            started: "2026-01-01T00:00:00.000Z".into(),
            finished: None,
            status: RunStatus::Ok,
            pipeline: "p.yaml".into(),
            experiment: None,
            overrides: vec!["seed=1".into()],
            sweep_point: BTreeMap::new(),
            seed: 1,
            config: serde_json::json!({"seed": 1}),
            duration_s: 0.5,
            stages: vec![StageRun {
                name: "a".into(),
                kind: "toy".into(),
                key: material.key(),
                material,
                status: crate::pipeline::status::StageStatus::Computed,
                duration_s: 0.1,
                units_total: 2,
                units_computed: 2,
                metrics: Metrics::from([("m".to_string(), f64::NAN), ("n".to_string(), 2.0)]),
            }],
            error: None,
            tool_version: current().version.into(),
            pid: 1,
        }
    }

    #[test]
    fn runs_round_trip_through_parquet_and_list_in_order() {
        let d = tempfile::tempdir().unwrap();
        let s = Store::new(d.path());
        let mut b = record("b");
        b.started = "2026-01-02T00:00:00.000Z".into();
        write_run(&s, &b).unwrap();
        write_run(&s, &record("a")).unwrap();
        let (runs, errs) = read_runs(&s);
        assert!(errs.is_empty());
        assert_eq!(
            runs.iter().map(|r| r.run_id.as_str()).collect::<Vec<_>>(),
            ["a", "b"]
        );
        assert_eq!(runs[1].stages[0].metrics["n"], 2.0);
        assert!(runs[1].stages[0].metrics["m"].is_nan());
        let (batch, _) = store::read_parquet(&run_path(&s, "a")).unwrap();
        assert_eq!(batch.num_rows(), 1);
        assert_eq!(batch.schema(), run_batch(&b).unwrap().schema());
    }

    #[test]
    fn run_ids_are_unique_and_sortable() {
        let a = new_run_id();
        std::thread::sleep(std::time::Duration::from_millis(2));
        let b = new_run_id();
        assert_ne!(a, b);
        assert_eq!(a.len(), 22);
        assert!(a[..8].bytes().all(|c| c.is_ascii_digit()));
    }
}
