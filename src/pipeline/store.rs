//! The content-addressed artifact store on disk.
//!
//! ```text
//! <root>/<stage>/<key>/manifest.json      complete marker, written last (key, kind, params, ...)
//! <root>/<stage>/<key>/<table>.parquet    the stage's tables (provenance in key-value metadata)
//! <root>/<stage>/<key>/stage.json         the planned stage (what `work` needs to compute units)
//! <root>/<stage>/<key>/units/000003/      one finished unit: <table>.parquet + unit.json
//! <root>/<stage>/<key>/units/000003.claim a unit being computed (pid, host; mtime = heartbeat)
//! <root>/runs/<run id>.parquet            one file per recorded run
//! ```
//! Every file is written under a temporary name, fsynced and renamed; directories of units are
//! renamed into place whole. Checksums (BLAKE3) and sizes of every Parquet file are recorded;
//! an entry that fails them is reported and recomputed, never trusted.
use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_schema::Schema;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{WriterProperties, WriterVersion};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::hash::{Key, KeyMaterial};
use super::stage::Metrics;
use super::table::{self, TableSpec, Tables};

/// Layout version written into manifests and stage records.
pub const STORE_SCHEMA: u32 = 1;
/// Tool version recorded in manifests and Parquet metadata.
pub const TOOL_VERSION: &str = concat!("mpcbo ", env!("CARGO_PKG_VERSION"));

/// Errors of the store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// File system error.
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: io::Error },
    /// Parquet could not be written or read.
    #[error("{path}: parquet: {source}")]
    Parquet {
        path: PathBuf,
        source: parquet::errors::ParquetError,
    },
    /// A JSON file is invalid.
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    /// Data failed a check.
    #[error("{path}: {reason}")]
    Corrupt { path: PathBuf, reason: String },
    /// Tables could not be assembled.
    #[error(transparent)]
    Table(#[from] table::TableError),
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// One table file of an artifact or a unit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TableInfo {
    /// File name relative to the entry (or unit) directory.
    pub file: String,
    /// Row count.
    pub rows: u64,
    /// File size in bytes.
    pub bytes: u64,
    /// BLAKE3 of the file, hex.
    pub blake3: String,
    /// Columns that identify a row.
    pub key_columns: Vec<String>,
}

/// Timings of a stage, seconds.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Durations {
    /// Wall time of the whole stage in the process that finalised it.
    pub wall_s: f64,
    /// Sum of the compute times of all units (from their unit records).
    pub units_s: f64,
    /// Time spent in finalize and writing tables.
    pub finalize_s: f64,
}

/// `manifest.json` of a complete artifact.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`STORE_SCHEMA`].
    pub schema: u32,
    /// The stage key.
    pub key: Key,
    /// Stage name in the pipeline that produced it.
    pub stage: String,
    /// Stage kind.
    pub kind: String,
    /// Kind version.
    pub version: u32,
    /// Resolved params.
    pub params: Value,
    /// Input role -> input keys.
    pub inputs: BTreeMap<String, Vec<Key>>,
    /// Run seed if the kind uses randomness.
    pub seed: Option<u64>,
    /// [`TOOL_VERSION`] of the writer.
    pub tool_version: String,
    /// RFC 3339 UTC time of finalisation.
    pub created: String,
    /// Number of work units.
    pub num_units: usize,
    /// Timings.
    pub durations: Durations,
    /// Table name -> file info.
    pub tables: BTreeMap<String, TableInfo>,
    /// Headline metrics.
    #[serde(with = "metrics_json")]
    pub metrics: Metrics,
}

/// Metrics as JSON, with non-finite values spelled "NaN", "inf", "-inf" (JSON has no NaN).
pub mod metrics_json {
    use super::*;
    use serde::{Deserializer, Serializer};

    /// Serialises a metrics map.
    pub fn serialize<S: Serializer>(m: &Metrics, s: S) -> Result<S::Ok, S::Error> {
        let v: BTreeMap<&String, Value> = m.iter().map(|(k, x)| (k, to_json(*x))).collect();
        v.serialize(s)
    }
    /// Deserialises a metrics map.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Metrics, D::Error> {
        let v: BTreeMap<String, Value> = BTreeMap::deserialize(d)?;
        v.into_iter()
            .map(|(k, x)| {
                from_json(&x)
                    .map(|f| (k, f))
                    .ok_or_else(|| serde::de::Error::custom("bad metric"))
            })
            .collect()
    }
    /// One metric value as JSON.
    pub fn to_json(x: f64) -> Value {
        if x.is_finite() {
            serde_json::json!(x)
        } else if x.is_nan() {
            Value::String("NaN".into())
        } else if x > 0.0 {
            Value::String("inf".into())
        } else {
            Value::String("-inf".into())
        }
    }
    /// One metric value from JSON.
    pub fn from_json(v: &Value) -> Option<f64> {
        match v {
            Value::Number(n) => n.as_f64(),
            Value::String(s) if s == "NaN" => Some(f64::NAN),
            Value::String(s) if s == "inf" => Some(f64::INFINITY),
            Value::String(s) if s == "-inf" => Some(f64::NEG_INFINITY),
            _ => None,
        }
    }
}

/// Where an input artifact lives, as recorded in `stage.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InputLoc {
    /// Producing stage name.
    pub stage: String,
    /// Its key.
    pub key: Key,
    /// Sweep point labels (aggregate inputs only).
    #[serde(default)]
    pub sweep_point: BTreeMap<String, Value>,
}

/// `stage.json`: a planned stage, enough to compute its units from the store alone.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageRecord {
    /// [`STORE_SCHEMA`].
    pub schema: u32,
    /// Stage name.
    pub stage: String,
    /// The stage key.
    pub key: Key,
    /// What the key hashes.
    pub material: KeyMaterial,
    /// The run seed the units use (0 for kinds without randomness).
    pub run_seed: u64,
    /// Number of units.
    pub num_units: usize,
    /// Input role -> artifacts.
    pub inputs: BTreeMap<String, Vec<InputLoc>>,
}

/// `units/NNNNNN/unit.json`: a finished unit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UnitRecord {
    /// Unit id.
    pub unit: usize,
    /// Table name -> file info (relative to the unit directory).
    pub tables: BTreeMap<String, TableInfo>,
    /// Seconds spent computing it.
    pub compute_s: f64,
}

/// The store rooted at a directory.
#[derive(Clone, Debug)]
pub struct Store {
    root: PathBuf,
}

/// A stored entry found by listing.
#[derive(Clone, Debug, PartialEq)]
pub struct EntryRef {
    /// Stage name (directory).
    pub stage: String,
    /// Key (directory).
    pub key: Key,
    /// Its directory.
    pub dir: PathBuf,
}

impl Store {
    /// The store at `root` (nothing is created until something is written).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Store { root: root.into() }
    }
    /// Its root directory.
    pub fn root(&self) -> &Path {
        &self.root
    }
    /// Directory of the entry `stage`/`key`.
    pub fn entry_dir(&self, stage: &str, key: &Key) -> PathBuf {
        self.root.join(stage).join(key.as_str())
    }
    /// Directory of run records.
    pub fn runs_dir(&self) -> PathBuf {
        self.root.join("runs")
    }
    /// All entries `<stage>/<key>/` (sorted by stage, then key).
    pub fn list_entries(&self) -> Result<Vec<EntryRef>, StoreError> {
        let mut out = Vec::new();
        let rd = match fs::read_dir(&self.root) {
            Ok(rd) => rd,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(out),
            Err(e) => {
                return Err(StoreError::Io {
                    path: self.root.clone(),
                    source: e,
                })
            }
        };
        for stage in rd {
            let stage = stage.map_err(io_err(&self.root))?;
            let name = stage.file_name().to_string_lossy().to_string();
            if name == "runs" || name.starts_with('.') || !stage.path().is_dir() {
                continue;
            }
            for k in fs::read_dir(stage.path()).map_err(io_err(&stage.path()))? {
                let k = k.map_err(io_err(&stage.path()))?;
                if let Some(key) = Key::parse(&k.file_name().to_string_lossy()) {
                    out.push(EntryRef {
                        stage: name.clone(),
                        key,
                        dir: k.path(),
                    });
                }
            }
        }
        out.sort_by(|a, b| (&a.stage, &a.key).cmp(&(&b.stage, &b.key)));
        Ok(out)
    }
    /// Entries whose key starts with `prefix`.
    pub fn find_key(&self, prefix: &str) -> Result<Vec<EntryRef>, StoreError> {
        Ok(self
            .list_entries()?
            .into_iter()
            .filter(|e| e.key.as_str().starts_with(prefix))
            .collect())
    }
}

static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// A fresh temporary name next to `path` (hidden, unique in this process and across processes).
pub fn tmp_name(path: &Path) -> PathBuf {
    let n = TMP_COUNTER.fetch_add(1, Ordering::Relaxed);
    let name = path
        .file_name()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp-{}-{n}", std::process::id()))
}

/// Fsyncs a directory (so a rename inside it is durable).
pub fn sync_dir(dir: &Path) {
    if let Ok(f) = File::open(dir) {
        let _ = f.sync_all();
    }
}

/// Writes `bytes` to `path` atomically: temporary file, fsync, rename, fsync directory.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let dir = path.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(dir).map_err(io_err(dir))?;
    let tmp = tmp_name(path);
    let res = (|| {
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    if let Err(e) = res {
        let _ = fs::remove_file(&tmp);
        return Err(StoreError::Io {
            path: path.to_path_buf(),
            source: e,
        });
    }
    sync_dir(dir);
    Ok(())
}

/// Writes `value` as pretty JSON, atomically.
pub fn write_json(path: &Path, value: &impl Serialize) -> Result<(), StoreError> {
    let mut bytes = serde_json::to_vec_pretty(value).map_err(|source| StoreError::Json {
        path: path.into(),
        source,
    })?;
    bytes.push(b'\n');
    write_atomic(path, &bytes)
}

/// Reads a JSON file.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, StoreError> {
    let bytes = fs::read(path).map_err(io_err(path))?;
    serde_json::from_slice(&bytes).map_err(|source| StoreError::Json {
        path: path.into(),
        source,
    })
}

/// The fixed writer properties: snappy, no timestamps, fixed `created_by`.
fn writer_props(kv: &BTreeMap<String, String>) -> WriterProperties {
    WriterProperties::builder()
        .set_writer_version(WriterVersion::PARQUET_1_0)
        .set_compression(Compression::SNAPPY)
        .set_created_by(TOOL_VERSION.to_string())
        .set_key_value_metadata(Some(
            kv.iter()
                .map(|(k, v)| KeyValue::new(k.clone(), v.clone()))
                .collect(),
        ))
        .build()
}

/// The batch without schema-level metadata (field metadata is kept).
pub fn strip_schema_metadata(batch: &RecordBatch) -> RecordBatch {
    let schema = Schema::new(batch.schema().fields().clone());
    batch
        .clone()
        .with_schema(Arc::new(schema))
        .expect("same fields")
}

/// Serialises `batch` to Parquet bytes with the given key-value metadata. Deterministic: the
/// same batch and metadata always give the same bytes.
pub fn parquet_bytes(
    batch: &RecordBatch,
    kv: &BTreeMap<String, String>,
) -> Result<Vec<u8>, parquet::errors::ParquetError> {
    let batch = strip_schema_metadata(batch);
    let mut buf = Vec::new();
    let mut w = ArrowWriter::try_new(&mut buf, batch.schema(), Some(writer_props(kv)))?;
    w.write(&batch)?;
    w.close()?;
    Ok(buf)
}

/// Writes `batch` to `path` as Parquet, atomically; returns its size and checksum.
pub fn write_parquet(
    path: &Path,
    batch: &RecordBatch,
    kv: &BTreeMap<String, String>,
    key_columns: &[&str],
) -> Result<TableInfo, StoreError> {
    let bytes = parquet_bytes(batch, kv).map_err(|source| StoreError::Parquet {
        path: path.into(),
        source,
    })?;
    write_atomic(path, &bytes)?;
    Ok(TableInfo {
        file: path
            .file_name()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default(),
        rows: batch.num_rows() as u64,
        bytes: bytes.len() as u64,
        blake3: blake3::hash(&bytes).to_hex().to_string(),
        key_columns: key_columns.iter().map(|s| s.to_string()).collect(),
    })
}

/// Reads a Parquet file into one batch (schema metadata stripped) and its key-value metadata.
pub fn read_parquet(path: &Path) -> Result<(RecordBatch, BTreeMap<String, String>), StoreError> {
    let perr = |source| StoreError::Parquet {
        path: path.into(),
        source,
    };
    let f = File::open(path).map_err(io_err(path))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(f).map_err(perr)?;
    let kv = parquet_kv(builder.metadata().file_metadata().key_value_metadata());
    let schema = Arc::new(Schema::new(builder.schema().fields().clone()));
    let reader = builder.build().map_err(perr)?;
    let mut batches = Vec::new();
    for b in reader {
        let b = b.map_err(|e| StoreError::Corrupt {
            path: path.into(),
            reason: e.to_string(),
        })?;
        batches.push(strip_schema_metadata(&b));
    }
    let batch = if batches.is_empty() {
        RecordBatch::new_empty(schema)
    } else {
        table::concat(&path.display().to_string(), &batches)?
    };
    Ok((batch, kv))
}

fn parquet_kv(kv: Option<&Vec<KeyValue>>) -> BTreeMap<String, String> {
    kv.map(|v| {
        v.iter()
            .filter(|k| k.key.starts_with("mpcbo."))
            .map(|k| (k.key.clone(), k.value.clone().unwrap_or_default()))
            .collect()
    })
    .unwrap_or_default()
}

/// Checks a file's size and checksum against `info`; `Err` says what is wrong.
pub fn verify_file(dir: &Path, info: &TableInfo) -> Result<(), String> {
    let path = dir.join(&info.file);
    let bytes = fs::read(&path).map_err(|e| format!("{}: {e}", info.file))?;
    if bytes.len() as u64 != info.bytes {
        return Err(format!(
            "{}: {} bytes, manifest says {} (truncated?)",
            info.file,
            bytes.len(),
            info.bytes
        ));
    }
    let h = blake3::hash(&bytes).to_hex().to_string();
    if h != info.blake3 {
        return Err(format!(
            "{}: checksum {} differs from the recorded {}",
            info.file,
            &h[..12],
            &info.blake3[..12.min(info.blake3.len())]
        ));
    }
    Ok(())
}

/// What an entry directory holds.
#[derive(Clone, Debug, PartialEq)]
pub enum EntryState {
    /// Nothing.
    Missing,
    /// Some units finished, not finalised.
    Partial {
        /// Units with a unit record.
        units_done: usize,
        /// Total, if the stage was planned (stage.json).
        num_units: Option<usize>,
    },
    /// Finalised and verified.
    Complete(Box<Manifest>),
    /// A manifest exists but the entry fails its checks.
    Corrupt(String),
}

/// Inspects an entry; with `verify`, checks every table's size and checksum.
pub fn inspect_entry(dir: &Path, verify: bool) -> EntryState {
    if !dir.is_dir() {
        return EntryState::Missing;
    }
    let mpath = dir.join("manifest.json");
    if mpath.exists() {
        let m: Manifest = match read_json(&mpath) {
            Ok(m) => m,
            Err(e) => return EntryState::Corrupt(format!("manifest.json unreadable: {e}")),
        };
        if verify {
            for info in m.tables.values() {
                if let Err(e) = verify_file(dir, info) {
                    return EntryState::Corrupt(e);
                }
            }
        }
        return EntryState::Complete(Box::new(m));
    }
    let num_units = read_json::<StageRecord>(&dir.join("stage.json"))
        .ok()
        .map(|r| r.num_units);
    let units_done = count_done_units(dir);
    EntryState::Partial {
        units_done,
        num_units,
    }
}

/// Removes the finalised part of an entry (manifest first, then table files); units stay.
pub fn remove_final(dir: &Path) -> Result<(), StoreError> {
    let mpath = dir.join("manifest.json");
    let old: Option<Manifest> = read_json(&mpath).ok();
    match fs::remove_file(&mpath) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => {
            return Err(StoreError::Io {
                path: mpath,
                source: e,
            })
        }
    }
    if let Some(m) = old {
        for t in m.tables.values() {
            let _ = fs::remove_file(dir.join(&t.file));
        }
    }
    sync_dir(dir);
    Ok(())
}

/// Removes a directory tree by first renaming it to a hidden name (so no reader sees half of it).
pub fn remove_tree(dir: &Path) -> Result<(), StoreError> {
    if !dir.exists() {
        return Ok(());
    }
    let trash = tmp_name(&dir.with_file_name(format!(
        "trash-{}",
        dir.file_name().map(|s| s.to_string_lossy().to_string()).unwrap_or_default()
    )));
    fs::rename(dir, &trash).map_err(io_err(dir))?;
    fs::remove_dir_all(&trash).map_err(io_err(&trash))
}

/// Directory of unit `unit`.
pub fn unit_dir(entry: &Path, unit: usize) -> PathBuf {
    entry.join("units").join(format!("{unit:06}"))
}

/// Claim file of unit `unit`.
pub fn claim_path(entry: &Path, unit: usize) -> PathBuf {
    entry.join("units").join(format!("{unit:06}.claim"))
}

fn count_done_units(entry: &Path) -> usize {
    let Ok(rd) = fs::read_dir(entry.join("units")) else {
        return 0;
    };
    rd.filter_map(Result::ok)
        .filter(|e| {
            let n = e.file_name().to_string_lossy().to_string();
            n.len() == 6
                && n.bytes().all(|b| b.is_ascii_digit())
                && e.path().join("unit.json").exists()
        })
        .count()
}

/// State of one unit.
#[derive(Clone, Debug, PartialEq)]
pub enum UnitState {
    /// Not computed.
    Missing,
    /// Computed and verified.
    Done(UnitRecord),
    /// Present but failing its checks (the reason).
    Corrupt(String),
}

/// Inspects unit `unit` of the entry at `entry`, verifying checksums.
pub fn unit_state(entry: &Path, unit: usize) -> UnitState {
    let dir = unit_dir(entry, unit);
    if !dir.exists() {
        return UnitState::Missing;
    }
    let rec: UnitRecord = match read_json(&dir.join("unit.json")) {
        Ok(r) => r,
        Err(e) => return UnitState::Corrupt(format!("unit {unit}: {e}")),
    };
    for info in rec.tables.values() {
        if let Err(e) = verify_file(&dir, info) {
            return UnitState::Corrupt(format!("unit {unit}: {e}"));
        }
    }
    UnitState::Done(rec)
}

/// Writes a finished unit atomically (a temporary directory renamed into place). Returns false
/// if another process had already stored the same unit (its copy is kept).
pub fn write_unit(
    entry: &Path,
    unit: usize,
    tables: &Tables,
    specs: &[TableSpec],
    kv: &BTreeMap<String, String>,
    compute_s: f64,
) -> Result<bool, StoreError> {
    let final_dir = unit_dir(entry, unit);
    let tmp = tmp_name(&final_dir);
    fs::create_dir_all(&tmp).map_err(io_err(&tmp))?;
    let mut infos = BTreeMap::new();
    let mut kv = kv.clone();
    kv.insert("mpcbo.unit".into(), unit.to_string());
    for spec in specs {
        let batch = tables.get(spec.name).ok_or_else(|| StoreError::Corrupt {
            path: final_dir.clone(),
            reason: format!("unit {unit} did not produce table `{}`", spec.name),
        })?;
        kv.insert("mpcbo.table".into(), spec.name.into());
        kv.insert(
            "mpcbo.key_columns".into(),
            serde_json::to_string(spec.key_columns).expect("json"),
        );
        let info = write_parquet(
            &tmp.join(format!("{}.parquet", spec.name)),
            batch,
            &kv,
            spec.key_columns,
        )?;
        infos.insert(spec.name.to_string(), info);
    }
    for name in tables.names() {
        if !specs.iter().any(|s| s.name == name) {
            let _ = fs::remove_dir_all(&tmp);
            return Err(StoreError::Corrupt {
                path: final_dir,
                reason: format!("unit {unit} produced undeclared table `{name}`"),
            });
        }
    }
    write_json(
        &tmp.join("unit.json"),
        &UnitRecord {
            unit,
            tables: infos,
            compute_s,
        },
    )?;
    sync_dir(&tmp);
    match fs::rename(&tmp, &final_dir) {
        Ok(()) => {
            sync_dir(final_dir.parent().unwrap_or(entry));
            Ok(true)
        }
        Err(_) if final_dir.join("unit.json").exists() => {
            let _ = fs::remove_dir_all(&tmp);
            Ok(false)
        }
        Err(e) => {
            let _ = fs::remove_dir_all(&tmp);
            Err(StoreError::Io {
                path: final_dir,
                source: e,
            })
        }
    }
}

/// Reads a verified unit's tables.
pub fn read_unit(entry: &Path, rec: &UnitRecord) -> Result<Tables, StoreError> {
    let dir = unit_dir(entry, rec.unit);
    let mut t = Tables::new();
    for (name, info) in &rec.tables {
        t.insert(name, read_parquet(&dir.join(&info.file))?.0);
    }
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::table::TableBuilder;

    fn batch() -> RecordBatch {
        TableBuilder::new()
            .column("id", vec![1u32, 2, 3])
            .column("x", vec![0.5, f64::NAN, -1.0])
            .column("s", vec!["a", "b", "c"])
            .build()
            .unwrap()
    }

    #[test]
    fn parquet_bytes_are_deterministic_and_round_trip_with_metadata() {
        let kv = BTreeMap::from([("mpcbo.key".to_string(), "abc".to_string())]);
        let a = parquet_bytes(&batch(), &kv).unwrap();
        let b = parquet_bytes(&batch(), &kv).unwrap();
        assert_eq!(a, b);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.parquet");
        let info = write_parquet(&p, &batch(), &kv, &["id"]).unwrap();
        assert_eq!(info.rows, 3);
        assert_eq!(fs::read(&p).unwrap(), a);
        let (back, kv2) = read_parquet(&p).unwrap();
        assert_eq!(back, batch());
        assert_eq!(kv2.get("mpcbo.key").map(String::as_str), Some("abc"));
        assert!(verify_file(dir.path(), &info).is_ok());
    }

    #[test]
    fn verify_detects_truncation_and_flipped_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.parquet");
        let info = write_parquet(&p, &batch(), &BTreeMap::new(), &[]).unwrap();
        let mut bytes = fs::read(&p).unwrap();
        bytes[10] ^= 1;
        fs::write(&p, &bytes).unwrap();
        assert!(verify_file(dir.path(), &info)
            .unwrap_err()
            .contains("checksum"));
        bytes.truncate(20);
        fs::write(&p, &bytes).unwrap();
        assert!(verify_file(dir.path(), &info)
            .unwrap_err()
            .contains("truncated"));
    }

    #[test]
    fn units_are_written_once_and_verified() {
        let dir = tempfile::tempdir().unwrap();
        let specs = [TableSpec::new("t", &["id"])];
        let t = Tables::new().with("t", batch());
        assert_eq!(unit_state(dir.path(), 2), UnitState::Missing);
        assert!(write_unit(dir.path(), 2, &t, &specs, &BTreeMap::new(), 0.1).unwrap());
        assert!(!write_unit(dir.path(), 2, &t, &specs, &BTreeMap::new(), 0.1).unwrap());
        let UnitState::Done(rec) = unit_state(dir.path(), 2) else {
            panic!("unit not done")
        };
        assert_eq!(read_unit(dir.path(), &rec).unwrap(), t);
        let f = unit_dir(dir.path(), 2).join("t.parquet");
        let mut bytes = fs::read(&f).unwrap();
        let n = bytes.len();
        bytes.truncate(n - 3);
        fs::write(&f, bytes).unwrap();
        assert!(matches!(unit_state(dir.path(), 2), UnitState::Corrupt(_)));
        // no temporary directories left behind
        let left: Vec<_> = fs::read_dir(dir.path().join("units"))
            .unwrap()
            .filter_map(Result::ok)
            .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
            .collect();
        assert!(left.is_empty());
    }

    #[test]
    fn metrics_json_keeps_non_finite_values() {
        for x in [1.5, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(metrics_json::from_json(&metrics_json::to_json(x)), Some(x));
        }
        assert!(metrics_json::from_json(&metrics_json::to_json(f64::NAN))
            .unwrap()
            .is_nan());
    }
}
