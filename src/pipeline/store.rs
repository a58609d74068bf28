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
//!
//! There is one way to read a table of the store, [`read_table`]: the file is read once into
//! memory, its size and checksum are checked against the record that lists it (manifest or unit
//! record), and only then is it decoded, from those very bytes. Decoding never panics through
//! to the caller: a panic inside the Parquet decoder is caught and reported as a corrupt file
//! ([`read_parquet`], also used for files named by path). `manifest.json`, `stage.json` and
//! `unit.json` carry a checksum of their own content (`checksum`); a unit record also names
//! its slot, its stage key and its inputs ([`UnitIdentity`]), and is checked against them
//! before its tables are merged.
use std::cell::Cell;
use std::collections::BTreeMap;
use std::collections::BTreeSet;
use std::fs::{self, File};
use std::io::{self, Write};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use arrow_array::RecordBatch;
use arrow_schema::Schema;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{WriterProperties, WriterVersion};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::hash::{canonical_json, InputLoc, Key, KeyMaterial};
use super::identity::current;
use super::table::{self, TableSpec, Tables};

/// Layout version written into manifests and stage records.
pub const STORE_SCHEMA: u32 = 1;
/// Tool version recorded in manifests and Parquet metadata.
/// Headline numbers a stage reports (recorded in the manifest and in the run).
pub type Metrics = BTreeMap<String, f64>;

/// Layout version of `unit.json` (2: the unit's slot, stage key, inputs and a checksum).
/// Unit records of an older layout are not trusted: their units are recomputed.
pub const UNIT_SCHEMA: u32 = 2;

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
    /// The writer's [`Identity::version`](super::identity::Identity::version).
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

/// `units/NNNNNN/unit.json`: a finished unit (written with a `checksum` of its own content).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UnitRecord {
    /// [`UNIT_SCHEMA`].
    pub schema: u32,
    /// Unit id: the slot it belongs in.
    pub unit: usize,
    /// Name of the stage that computed it.
    pub stage: String,
    /// The stage key it belongs to.
    pub key: Key,
    /// Input role -> input keys it was computed from.
    pub inputs: BTreeMap<String, Vec<Key>>,
    /// BLAKE3 over the input artifacts' keys and table checksums ([`input_digest`]).
    pub input_digest: String,
    /// Table name -> file info (relative to the unit directory).
    pub tables: BTreeMap<String, TableInfo>,
    /// Seconds spent computing it.
    pub compute_s: f64,
}

/// What a unit of a stage must be to belong to it: checked on every stored unit before it is
/// reused or merged.
#[derive(Clone, Debug, PartialEq)]
pub struct UnitIdentity {
    /// Stage name (recorded, not checked: the key says what was computed).
    pub stage: String,
    /// The stage key.
    pub key: Key,
    /// Input role -> input keys.
    pub inputs: BTreeMap<String, Vec<Key>>,
    /// [`input_digest`] of the inputs.
    pub input_digest: String,
    /// The tables a unit produces.
    pub tables: BTreeSet<String>,
}

/// Digest of the exact input artifacts a stage reads: each role's artifacts in order, each
/// with its key and the name and BLAKE3 of every table.
pub fn input_digest<'a>(inputs: impl IntoIterator<Item = (&'a str, &'a [&'a Manifest])>) -> String {
    let mut h = blake3::Hasher::new_derive_key(&current().context("2026 unit inputs v1"));
    for (role, arts) in inputs {
        h.update(role.as_bytes());
        h.update(&[0]);
        for m in arts {
            h.update(m.key.as_str().as_bytes());
            for (name, t) in &m.tables {
                h.update(name.as_bytes());
                h.update(&[0]);
                h.update(t.blake3.as_bytes());
            }
            h.update(&[1]);
        }
        h.update(&[2]);
    }
    h.finalize().to_hex().to_string()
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
            // Never through a symbolic link: a store's folders are real directories.
            let real_dir = stage.file_type().is_ok_and(|t| t.is_dir());
            if name == "runs" || name.starts_with('.') || !real_dir {
                continue;
            }
            for k in fs::read_dir(stage.path()).map_err(io_err(&stage.path()))? {
                let k = k.map_err(io_err(&stage.path()))?;
                if !k.file_type().is_ok_and(|t| t.is_dir()) {
                    continue;
                }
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

/// Eight hex digits of a hash of this host's name (in temporary names, so that a leftover can
/// be told to be this host's).
fn host_tag() -> &'static str {
    static TAG: OnceLock<String> = OnceLock::new();
    TAG.get_or_init(|| blake3::hash(host_name().as_bytes()).to_hex()[..8].to_string())
}

/// This machine's host name (best effort).
pub fn host_name() -> String {
    fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| fs::read_to_string("/etc/hostname"))
        .map(|s| s.trim().to_string())
        .or_else(|_| std::env::var("HOSTNAME"))
        .unwrap_or_else(|_| "unknown".into())
}

/// A fresh temporary name next to `path` (hidden, unique in this process and across processes):
/// `.<name>.tmp-<pid>-<host tag>-<n>`.
pub fn tmp_name(path: &Path) -> PathBuf {
    let n = TMP_COUNTER.fetch_add(1, Ordering::Relaxed);
    let name = path
        .file_name()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    path.with_file_name(format!(
        ".{name}.tmp-{}-{}-{n}",
        std::process::id(),
        host_tag()
    ))
}

/// Whether a hidden temporary file or directory (a [`tmp_name`], e.g. a half-written table or
/// unit, or a `.trash-*` tree being deleted) was left by a process that is gone: its writer was
/// a dead process of this host, or it is older than an hour (no live writer keeps one that
/// long; this is what decides for other hosts' leftovers on a shared file system).
pub fn is_stale_temporary(path: &Path) -> bool {
    let Some(name) = path.file_name().map(|s| s.to_string_lossy().to_string()) else {
        return false;
    };
    let Some(at) = name.rfind(".tmp-").filter(|_| name.starts_with('.')) else {
        return false;
    };
    let age = fs::symlink_metadata(path)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|m| m.elapsed().ok());
    if age.is_some_and(|a| a > Duration::from_secs(3600)) {
        return true;
    }
    let parts: Vec<&str> = name[at + 5..].split('-').collect();
    let pid: Option<u32> = parts.first().and_then(|p| p.parse().ok());
    let dead_here =
        |pid: u32| Path::new("/proc/self").exists() && !Path::new(&format!("/proc/{pid}")).exists();
    match (pid, parts.as_slice()) {
        // This host's: stale as soon as its writer is dead.
        (Some(pid), [_, host, _]) if *host == host_tag() => dead_here(pid),
        // Another host's: only age tells (above).
        (Some(_), [_, _, _]) => false,
        // The older layout without a host tag: a dead pid and a minute of quiet.
        (Some(pid), [_, _]) => dead_here(pid) && age.is_some_and(|a| a > Duration::from_secs(60)),
        _ => false,
    }
}

/// Removes the stale temporaries ([`is_stale_temporary`]) directly inside `dir`; returns what
/// it removed.
pub fn remove_stale_temporaries(dir: &Path) -> Vec<PathBuf> {
    let mut removed = Vec::new();
    let Ok(rd) = fs::read_dir(dir) else {
        return removed;
    };
    for e in rd.filter_map(Result::ok) {
        let p = e.path();
        if !is_stale_temporary(&p) {
            continue;
        }
        let ok = if e.file_type().is_ok_and(|t| t.is_dir()) {
            fs::remove_dir_all(&p)
        } else {
            fs::remove_file(&p)
        };
        if ok.is_ok() {
            removed.push(p);
        }
    }
    removed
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
    let bytes = read_capped(path, MAX_JSON_BYTES)?;
    serde_json::from_slice(&bytes).map_err(|source| StoreError::Json {
        path: path.into(),
        source,
    })
}

/// Name of the field that holds a store JSON file's own checksum.
const CHECKSUM_FIELD: &str = "checksum";

/// BLAKE3 of the canonical JSON of `v` (an object without its checksum field).
fn json_checksum(v: &Value) -> String {
    blake3::hash(canonical_json(v).as_bytes())
        .to_hex()
        .to_string()
}

/// Writes `value` (a struct, serialised as a JSON object) with a `checksum` of its content:
/// BLAKE3 of the canonical JSON of every other field.
pub fn write_json_checked(path: &Path, value: &impl Serialize) -> Result<(), StoreError> {
    let mut v = serde_json::to_value(value).map_err(|source| StoreError::Json {
        path: path.into(),
        source,
    })?;
    if let Value::Object(m) = &mut v {
        m.remove(CHECKSUM_FIELD);
        let c = json_checksum(&Value::Object(m.clone()));
        m.insert(CHECKSUM_FIELD.into(), Value::String(c));
    }
    write_json(path, &v)
}

/// Largest JSON file of the store that is read back (manifests, stage and unit records,
/// the marker, claims).
pub const MAX_JSON_BYTES: u64 = 16 << 20;
/// Largest Parquet file read by path (run records, a table file named on the command line).
pub const MAX_PARQUET_BYTES: u64 = 4 << 30;

/// Reads at most `cap` bytes of `path`; a larger file (or an endless one, like `/dev/zero`) is
/// an error naming the file and the cap, found without reading more than `cap + 1` bytes.
pub fn read_capped(path: &Path, cap: u64) -> Result<Vec<u8>, StoreError> {
    use std::io::Read;
    let too_big = || StoreError::Corrupt {
        path: path.into(),
        reason: format!("larger than the {} allowed for this file", human_bytes(cap)),
    };
    let f = File::open(path).map_err(io_err(path))?;
    let meta = f.metadata().map_err(io_err(path))?;
    if meta.is_dir() {
        return Err(StoreError::Corrupt {
            path: path.into(),
            reason: "is a directory, not a file".into(),
        });
    }
    if meta.is_file() && meta.len() > cap {
        return Err(too_big());
    }
    let mut bytes = Vec::with_capacity(if meta.is_file() {
        meta.len() as usize
    } else {
        0
    });
    f.take(cap + 1)
        .read_to_end(&mut bytes)
        .map_err(io_err(path))?;
    if bytes.len() as u64 > cap {
        return Err(too_big());
    }
    Ok(bytes)
}

/// `1 MiB`, `16 KiB`, `4 GiB`, `12 bytes`.
pub fn human_bytes(n: u64) -> String {
    match n {
        n if n >= 1 << 30 && n % (1 << 30) == 0 => format!("{} GiB", n >> 30),
        n if n >= 1 << 20 && n % (1 << 20) == 0 => format!("{} MiB", n >> 20),
        n if n >= 1 << 10 && n % (1 << 10) == 0 => format!("{} KiB", n >> 10),
        n => format!("{n} bytes"),
    }
}

/// Reads a JSON file written by [`write_json_checked`] and verifies its checksum. A file
/// without one is refused: the store's older layout is migrated explicitly
/// (`store migrate`), never trusted silently.
pub fn read_json_checked<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, StoreError> {
    let bytes = read_capped(path, MAX_JSON_BYTES)?;
    let corrupt = |reason: String| StoreError::Corrupt {
        path: path.into(),
        reason,
    };
    let mut v: Value = serde_json::from_slice(&bytes).map_err(|source| StoreError::Json {
        path: path.into(),
        source,
    })?;
    match v.as_object_mut().map(|m| m.remove(CHECKSUM_FIELD)) {
        None => return Err(corrupt("not a JSON object".into())),
        Some(Some(Value::String(c))) => {
            let h = json_checksum(&v);
            if h != c {
                return Err(corrupt(format!(
                    "checksum {} of the content differs from the recorded {} (edited or corrupt)",
                    &h[..12],
                    c.get(..12).unwrap_or(&c)
                )));
            }
        }
        Some(Some(_)) => return Err(corrupt("`checksum` is not a string".into())),
        Some(None) => {
            return Err(corrupt(
                "no `checksum` (edited, or written by an older version: not trusted)".into(),
            ))
        }
    }
    serde_json::from_value(v).map_err(|source| StoreError::Json {
        path: path.into(),
        source,
    })
}

/// Whether the JSON object at `path` has a checksum field (else: the older layout).
fn has_checksum(path: &Path) -> bool {
    read_capped(path, MAX_JSON_BYTES)
        .ok()
        .and_then(|b| serde_json::from_slice::<Value>(&b).ok())
        .is_some_and(|v| v.get(CHECKSUM_FIELD).is_some())
}

/// For `store migrate`: gives every manifest and stage record of the older layout (no
/// checksum) one, after verifying what can be verified (the key against its directory, each
/// listed table's size, BLAKE3 and provenance); an artifact that fails is dropped (manifest and
/// tables; its units stay) and a stage record that fails is removed (the next run plans the
/// stage again). Returns (signed, dropped).
pub fn migrate_entries(store: &Store) -> Result<(Vec<PathBuf>, Vec<PathBuf>), StoreError> {
    let (mut signed, mut dropped) = (Vec::new(), Vec::new());
    for e in store.list_entries()? {
        let mp = e.dir.join("manifest.json");
        if mp.exists() && !has_checksum(&mp) {
            let ok = read_json::<Manifest>(&mp).ok().filter(|m| {
                m.key == e.key
                    && !m.tables.is_empty()
                    && m.tables.values().all(|info| {
                        read_table(&e.dir, info).is_ok_and(|(_, kv)| {
                            kv.get(&current().meta("key")).map(String::as_str)
                                == Some(m.key.as_str())
                        })
                    })
            });
            match ok {
                Some(m) => {
                    write_json_checked(&mp, &m)?;
                    signed.push(mp);
                }
                None => {
                    remove_final(&e.dir)?;
                    dropped.push(mp);
                }
            }
        }
        let sp = e.dir.join("stage.json");
        if sp.exists() && !has_checksum(&sp) {
            match read_json::<StageRecord>(&sp)
                .ok()
                .filter(|r| r.key == e.key && r.material.key() == r.key)
            {
                Some(r) => {
                    write_json_checked(&sp, &r)?;
                    signed.push(sp);
                }
                None => {
                    fs::remove_file(&sp).map_err(io_err(&sp))?;
                    dropped.push(sp);
                }
            }
        }
    }
    Ok((signed, dropped))
}

/// The fixed writer properties: snappy, no timestamps, fixed `created_by`.
fn writer_props(kv: &BTreeMap<String, String>) -> WriterProperties {
    WriterProperties::builder()
        .set_writer_version(WriterVersion::PARQUET_1_0)
        .set_compression(Compression::SNAPPY)
        .set_created_by(current().version.to_string())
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

thread_local! {
    static DECODING: Cell<bool> = const { Cell::new(false) };
}

/// True while this thread is inside the Parquet decoder. A panic there is caught and turned
/// into [`StoreError::Corrupt`]; the CLI's panic hook uses this to stay quiet about it.
pub fn decoding_parquet() -> bool {
    DECODING.with(Cell::get)
}

fn panic_text(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "panic".into())
}

/// Decodes Parquet bytes into one batch and its key-value metadata (without Arrow's schema). Every failure,
/// a panic of the decoder included, is [`StoreError::Corrupt`] naming `path`.
pub fn decode_parquet(
    path: &Path,
    bytes: bytes::Bytes,
) -> Result<(RecordBatch, BTreeMap<String, String>), StoreError> {
    let corrupt = |reason: String| StoreError::Corrupt {
        path: path.into(),
        reason: format!("corrupt Parquet: {reason}"),
    };
    let was = DECODING.with(|d| d.replace(true));
    let res = catch_unwind(AssertUnwindSafe(|| {
        let builder = ParquetRecordBatchReaderBuilder::try_new(bytes).map_err(|e| e.to_string())?;
        let kv = parquet_kv(builder.metadata().file_metadata().key_value_metadata());
        let schema = Arc::new(Schema::new(builder.schema().fields().clone()));
        let reader = builder.build().map_err(|e| e.to_string())?;
        let mut batches = Vec::new();
        for b in reader {
            batches.push(strip_schema_metadata(&b.map_err(|e| e.to_string())?));
        }
        let batch = if batches.is_empty() {
            RecordBatch::new_empty(schema)
        } else {
            table::concat(&path.display().to_string(), &batches).map_err(|e| e.to_string())?
        };
        Ok::<_, String>((batch, kv))
    }));
    DECODING.with(|d| d.set(was));
    match res {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(corrupt(e)),
        Err(p) => Err(corrupt(format!("the decoder failed ({})", panic_text(&*p)))),
    }
}

/// Reads a Parquet file named by path (a file the user names, a run record) into one batch
/// (schema metadata stripped) and its key-value metadata. Nothing to verify it against: use
/// [`read_table`] for the tables of the store.
pub fn read_parquet(path: &Path) -> Result<(RecordBatch, BTreeMap<String, String>), StoreError> {
    let bytes = read_capped(path, MAX_PARQUET_BYTES)?;
    decode_parquet(path, bytes.into())
}

/// Reads a Parquet file named by path: verified ([`read_table`]) if it is a table of an
/// artifact or a unit of the store (its directory's `manifest.json` or `unit.json` lists it),
/// else only decoded ([`read_parquet`]).
pub fn read_parquet_file(
    path: &Path,
) -> Result<(RecordBatch, BTreeMap<String, String>), StoreError> {
    let (Some(dir), Some(name)) = (path.parent(), path.file_name()) else {
        return read_parquet(path);
    };
    let name = name.to_string_lossy();
    for rec in ["manifest.json", "unit.json"] {
        let rp = dir.join(rec);
        if !rp.exists() {
            continue;
        }
        let v: Value = read_json_checked(&rp)?;
        let listed = v.get("tables").and_then(Value::as_object).and_then(|t| {
            t.values()
                .find(|i| i.get("file").and_then(Value::as_str) == Some(&name))
        });
        if let Some(info) = listed {
            let info: TableInfo =
                serde_json::from_value(info.clone()).map_err(|source| StoreError::Json {
                    path: rp.clone(),
                    source,
                })?;
            return read_table(dir, &info);
        }
    }
    read_parquet(path)
}

/// Reads the table `info` of the entry or unit directory `dir`, verified: the file is read
/// once, its size and BLAKE3 must be those recorded, and its row count too. The one way the
/// store's tables are read.
pub fn read_table(
    dir: &Path,
    info: &TableInfo,
) -> Result<(RecordBatch, BTreeMap<String, String>), StoreError> {
    let path = dir.join(&info.file);
    let bytes = read_verified(dir, info)?;
    let (batch, kv) = decode_parquet(&path, bytes.into())?;
    if batch.num_rows() as u64 != info.rows {
        return Err(StoreError::Corrupt {
            path,
            reason: format!("{} rows, the record says {}", batch.num_rows(), info.rows),
        });
    }
    Ok((batch, kv))
}

/// A table's file name must be a plain name inside its directory.
fn plain_file_name(name: &str) -> bool {
    !name.is_empty()
        && !name.starts_with('.')
        && !name.contains('/')
        && !name.contains('\\')
        && !name.contains('\0')
}

/// The bytes of table `info` in `dir` after checking their size and checksum.
fn read_verified(dir: &Path, info: &TableInfo) -> Result<Vec<u8>, StoreError> {
    let path = dir.join(&info.file);
    let corrupt = |reason: String| StoreError::Corrupt {
        path: path.clone(),
        reason,
    };
    if !plain_file_name(&info.file) {
        return Err(corrupt(format!(
            "table file name {:?} is not a plain file name",
            info.file
        )));
    }
    let bytes = read_capped(&path, info.bytes).map_err(|_| {
        corrupt(format!(
            "{}: unreadable or larger than the recorded {} bytes",
            info.file, info.bytes
        ))
    })?;
    check_bytes(&info.file, &bytes, info).map_err(corrupt)?;
    Ok(bytes)
}

fn check_bytes(file: &str, bytes: &[u8], info: &TableInfo) -> Result<(), String> {
    if bytes.len() as u64 != info.bytes {
        return Err(format!(
            "{file}: {} bytes, the record says {} (truncated?)",
            bytes.len(),
            info.bytes
        ));
    }
    let h = blake3::hash(bytes).to_hex().to_string();
    if h != info.blake3 {
        return Err(format!(
            "{file}: checksum {} differs from the recorded {}",
            &h[..12],
            info.blake3.get(..12).unwrap_or(&info.blake3)
        ));
    }
    Ok(())
}

/// A complete artifact, opened for reading: its manifest (checksum verified) and, through
/// [`Artifact::table`], its tables (each verified on read). What every command reads.
#[derive(Clone, Debug)]
pub struct Artifact {
    /// Its directory.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
}

impl Artifact {
    /// Opens the artifact in `dir`; with `verify_all`, every table's size and checksum is
    /// checked now (else each when read).
    pub fn open(dir: &Path, verify_all: bool) -> Result<Artifact, StoreError> {
        match inspect_entry(dir, verify_all) {
            EntryState::Complete(m) => Ok(Artifact {
                dir: dir.to_path_buf(),
                manifest: *m,
            }),
            EntryState::Corrupt(reason) => Err(StoreError::Corrupt {
                path: dir.into(),
                reason,
            }),
            _ => Err(StoreError::Corrupt {
                path: dir.into(),
                reason: "not a complete artifact (no manifest.json)".into(),
            }),
        }
    }
    /// The table `name`, verified.
    pub fn table(&self, name: &str) -> Result<RecordBatch, StoreError> {
        let info = self
            .manifest
            .tables
            .get(name)
            .ok_or_else(|| StoreError::Corrupt {
                path: self.dir.clone(),
                reason: format!(
                    "no table `{name}` (tables: {})",
                    self.manifest
                        .tables
                        .keys()
                        .cloned()
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            })?;
        read_artifact_table(&self.dir, info, &self.manifest.key)
    }
}

/// Reads table `info` of the artifact `key` in `dir`, verified ([`read_table`]), and checks
/// that its Parquet provenance names that key (a table copied from another artifact, with its
/// record, is refused).
pub fn read_artifact_table(
    dir: &Path,
    info: &TableInfo,
    key: &Key,
) -> Result<RecordBatch, StoreError> {
    let (batch, kv) = read_table(dir, info)?;
    let meta = current().meta("key");
    if kv.get(&meta).map(String::as_str) != Some(key.as_str()) {
        return Err(StoreError::Corrupt {
            path: dir.join(&info.file),
            reason: format!(
                "its metadata `{meta}` names {:?}, not the artifact's key {} (copied from another artifact?)",
                kv.get(&meta).map(|k| k.get(..12).unwrap_or(k)),
                key.short()
            ),
        });
    }
    Ok(batch)
}

fn parquet_kv(kv: Option<&Vec<KeyValue>>) -> BTreeMap<String, String> {
    kv.map(|v| {
        v.iter()
            .filter(|k| !k.key.starts_with("ARROW:"))
            .map(|k| (k.key.clone(), k.value.clone().unwrap_or_default()))
            .collect()
    })
    .unwrap_or_default()
}

/// Checks a file's size and checksum against `info`; `Err` says what is wrong.
pub fn verify_file(dir: &Path, info: &TableInfo) -> Result<(), String> {
    if !plain_file_name(&info.file) {
        return Err(format!(
            "table file name {:?} is not a plain file name",
            info.file
        ));
    }
    let bytes = read_capped(&dir.join(&info.file), info.bytes).map_err(|e| match e {
        StoreError::Io { source, .. } => format!("{}: {source}", info.file),
        _ => format!(
            "{}: larger than the recorded {} bytes",
            info.file, info.bytes
        ),
    })?;
    check_bytes(&info.file, &bytes, info)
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
        let m: Manifest = match read_json_checked(&mpath) {
            Ok(m) => m,
            Err(e) => return EntryState::Corrupt(format!("manifest.json unreadable: {e}")),
        };
        if m.tables.is_empty() {
            return EntryState::Corrupt("manifest.json lists no tables".into());
        }
        let dir_key = dir
            .file_name()
            .and_then(|n| Key::parse(&n.to_string_lossy()));
        if dir_key.is_some_and(|k| k != m.key) {
            return EntryState::Corrupt(format!(
                "manifest.json is of key {}, not of this directory's",
                m.key.short()
            ));
        }
        if verify {
            for info in m.tables.values() {
                if let Err(e) = verify_file(dir, info) {
                    return EntryState::Corrupt(e);
                }
            }
        }
        return EntryState::Complete(Box::new(m));
    }
    let num_units = read_json_checked::<StageRecord>(&dir.join("stage.json"))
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
        for t in m.tables.values().filter(|t| plain_file_name(&t.file)) {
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

/// Inspects unit `unit` of the entry at `entry`: its record must be intact (own checksum), of
/// this slot, this stage key and these inputs, list exactly the stage's tables, and every
/// table must have its recorded size and checksum.
pub fn unit_state(entry: &Path, unit: usize, id: &UnitIdentity) -> UnitState {
    let dir = unit_dir(entry, unit);
    if !dir.exists() {
        return UnitState::Missing;
    }
    let bad = |r: String| UnitState::Corrupt(format!("unit {unit}: {r}"));
    let rec: UnitRecord = match read_json_checked(&dir.join("unit.json")) {
        Ok(r) => r,
        Err(StoreError::Json { source, .. }) => {
            return bad(format!("unit.json: {source} (an older layout?)"))
        }
        Err(e) => return bad(format!("unit.json: {}", strip_path(&e))),
    };
    if rec.schema != UNIT_SCHEMA {
        return bad(format!(
            "unit.json has layout {}, this version writes {UNIT_SCHEMA}",
            rec.schema
        ));
    }
    if rec.unit != unit {
        return bad(format!(
            "unit.json is of unit {} (copied into the wrong slot?)",
            rec.unit
        ));
    }
    if rec.key != id.key {
        return bad(format!(
            "unit.json is of stage key {}, not {} (copied from another artifact?)",
            rec.key.short(),
            id.key.short()
        ));
    }
    if rec.inputs != id.inputs || rec.input_digest != id.input_digest {
        return bad("computed from other inputs than the stage's current ones".into());
    }
    let names: BTreeSet<String> = rec.tables.keys().cloned().collect();
    if names != id.tables {
        return bad(format!(
            "has tables [{}], the stage makes [{}]",
            names.into_iter().collect::<Vec<_>>().join(", "),
            id.tables.iter().cloned().collect::<Vec<_>>().join(", ")
        ));
    }
    for info in rec.tables.values() {
        if let Err(e) = verify_file(&dir, info) {
            return bad(e);
        }
    }
    UnitState::Done(rec)
}

/// Whether unit `unit`'s record is of an older layout (no checksum, or another
/// [`UNIT_SCHEMA`]), as in a store written by an older version: not trusted for a merge, but no
/// reason to recompute the unit of an entry whose verified final tables are complete.
pub fn unit_is_outdated(entry: &Path, unit: usize) -> bool {
    let Ok(v) = read_json::<Value>(&unit_dir(entry, unit).join("unit.json")) else {
        return false;
    };
    v.get(CHECKSUM_FIELD).is_none()
        || v.get("schema").and_then(Value::as_u64) != Some(UNIT_SCHEMA as u64)
}

/// The reason of a store error without its leading path (for messages that name it already).
fn strip_path(e: &StoreError) -> String {
    match e {
        StoreError::Corrupt { reason, .. } => reason.clone(),
        StoreError::Json { source, .. } => source.to_string(),
        StoreError::Io { source, .. } => source.to_string(),
        other => other.to_string(),
    }
}

/// Writes a finished unit atomically (a temporary directory renamed into place). Returns false
/// if another process had already stored the same unit (its copy is kept).
pub fn write_unit(
    entry: &Path,
    unit: usize,
    id: &UnitIdentity,
    tables: &Tables,
    specs: &[TableSpec],
    kv: &BTreeMap<String, String>,
    compute_s: f64,
) -> Result<bool, StoreError> {
    let final_dir = unit_dir(entry, unit);
    let tmp = tmp_name(&final_dir);
    fs::create_dir_all(&tmp).map_err(io_err(&tmp))?;
    let res = write_unit_files(&tmp, &final_dir, unit, id, tables, specs, kv, compute_s);
    if let Err(e) = res {
        let _ = fs::remove_dir_all(&tmp);
        return Err(e);
    }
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

#[allow(clippy::too_many_arguments)]
fn write_unit_files(
    tmp: &Path,
    final_dir: &Path,
    unit: usize,
    id: &UnitIdentity,
    tables: &Tables,
    specs: &[TableSpec],
    kv: &BTreeMap<String, String>,
    compute_s: f64,
) -> Result<(), StoreError> {
    let mut infos = BTreeMap::new();
    let mut kv = kv.clone();
    kv.insert(current().meta("unit"), unit.to_string());
    for name in tables.names() {
        if !specs.iter().any(|s| s.name == name) {
            return Err(StoreError::Corrupt {
                path: final_dir.into(),
                reason: format!("unit {unit} produced undeclared table `{name}`"),
            });
        }
    }
    for spec in specs {
        let batch = tables.get(spec.name).ok_or_else(|| StoreError::Corrupt {
            path: final_dir.into(),
            reason: format!("unit {unit} did not produce table `{}`", spec.name),
        })?;
        kv.insert(current().meta("table"), spec.name.into());
        kv.insert(
            current().meta("key_columns"),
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
    write_json_checked(
        &tmp.join("unit.json"),
        &UnitRecord {
            schema: UNIT_SCHEMA,
            unit,
            stage: id.stage.clone(),
            key: id.key.clone(),
            inputs: id.inputs.clone(),
            input_digest: id.input_digest.clone(),
            tables: infos,
            compute_s,
        },
    )
}

/// Reads a unit's tables (each verified on read); their Parquet provenance must name the
/// same stage key and unit.
pub fn read_unit(entry: &Path, rec: &UnitRecord) -> Result<Tables, StoreError> {
    let dir = unit_dir(entry, rec.unit);
    let mut t = Tables::new();
    for (name, info) in &rec.tables {
        let (batch, kv) = read_table(&dir, info)?;
        let unit = rec.unit.to_string();
        let (key, unit_key) = (current().meta("key"), current().meta("unit"));
        if kv.get(&key).map(String::as_str) != Some(rec.key.as_str())
            || kv.get(&unit_key) != Some(&unit)
        {
            return Err(StoreError::Corrupt {
                path: dir.join(&info.file),
                reason: format!(
                    "its metadata names key {:?}, unit {:?}; the unit is {unit} of key {}",
                    kv.get(&key).map(|k| k.get(..12).unwrap_or(k)),
                    kv.get(&unit_key),
                    rec.key.short()
                ),
            });
        }
        t.insert(name, batch);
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
        let key = current().meta("key");
        let kv = BTreeMap::from([(key.clone(), "abc".to_string())]);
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
        assert_eq!(kv2.get(&key).map(String::as_str), Some("abc"));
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

    fn identity(key: char) -> UnitIdentity {
        UnitIdentity {
            stage: "s".into(),
            key: Key::parse(&key.to_string().repeat(64)).unwrap(),
            inputs: BTreeMap::new(),
            input_digest: "d".into(),
            tables: BTreeSet::from(["t".to_string()]),
        }
    }

    fn unit_kv(id: &UnitIdentity) -> BTreeMap<String, String> {
        BTreeMap::from([(current().meta("key"), id.key.to_string())])
    }

    #[test]
    fn units_are_written_once_and_verified() {
        let dir = tempfile::tempdir().unwrap();
        let specs = [TableSpec::new("t", &["id"])];
        let t = Tables::new().with("t", batch());
        let id = identity('a');
        let kv = unit_kv(&id);
        assert_eq!(unit_state(dir.path(), 2, &id), UnitState::Missing);
        assert!(write_unit(dir.path(), 2, &id, &t, &specs, &kv, 0.1).unwrap());
        assert!(!write_unit(dir.path(), 2, &id, &t, &specs, &kv, 0.1).unwrap());
        let UnitState::Done(rec) = unit_state(dir.path(), 2, &id) else {
            panic!("unit not done")
        };
        assert_eq!(read_unit(dir.path(), &rec).unwrap(), t);
        let f = unit_dir(dir.path(), 2).join("t.parquet");
        let mut bytes = fs::read(&f).unwrap();
        let n = bytes.len();
        bytes.truncate(n - 3);
        fs::write(&f, bytes).unwrap();
        assert!(matches!(
            unit_state(dir.path(), 2, &id),
            UnitState::Corrupt(_)
        ));
        // no temporary directories left behind
        let left: Vec<_> = fs::read_dir(dir.path().join("units"))
            .unwrap()
            .filter_map(Result::ok)
            .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
            .collect();
        assert!(left.is_empty());
    }

    #[test]
    fn a_unit_is_tied_to_its_slot_its_key_its_inputs_and_its_record() {
        let dir = tempfile::tempdir().unwrap();
        let specs = [TableSpec::new("t", &["id"])];
        let t = Tables::new().with("t", batch());
        let id = identity('a');
        write_unit(dir.path(), 3, &id, &t, &specs, &unit_kv(&id), 0.1).unwrap();
        let corrupt = |u: usize, id: &UnitIdentity| match unit_state(dir.path(), u, id) {
            UnitState::Corrupt(r) => r,
            other => panic!("{other:?}"),
        };
        // Copied into another slot.
        copy_dir(&unit_dir(dir.path(), 3), &unit_dir(dir.path(), 4));
        assert!(corrupt(4, &id).contains("is of unit 3"));
        // Another stage key, other inputs.
        assert!(corrupt(3, &identity('b')).contains("of stage key aaaaaaaaaaaa, not bbbbbbbbbbbb"));
        let other = UnitIdentity {
            input_digest: "e".into(),
            ..identity('a')
        };
        assert!(corrupt(3, &other).contains("other inputs"));
        // A record edited (its own checksum) or of the old layout (no checksum).
        let rec = unit_dir(dir.path(), 3).join("unit.json");
        let text = fs::read_to_string(&rec).unwrap();
        fs::write(
            &rec,
            text.replace("\"compute_s\": 0.1", "\"compute_s\": 0.2"),
        )
        .unwrap();
        assert!(corrupt(3, &id).contains("checksum"), "{}", corrupt(3, &id));
        let mut v: Value = serde_json::from_str(&text).unwrap();
        v.as_object_mut().unwrap().remove("checksum");
        fs::write(&rec, v.to_string()).unwrap();
        assert!(corrupt(3, &id).contains("older version"));
    }

    fn copy_dir(a: &Path, b: &Path) {
        fs::create_dir_all(b).unwrap();
        for e in fs::read_dir(a).unwrap() {
            let e = e.unwrap();
            fs::copy(e.path(), b.join(e.file_name())).unwrap();
        }
    }

    #[test]
    fn corrupt_parquet_is_an_error_never_a_panic() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.parquet");
        let info = write_parquet(&p, &batch(), &BTreeMap::new(), &[]).unwrap();
        let good = fs::read(&p).unwrap();
        for i in 0..good.len() {
            for bit in [0x01u8, 0x10, 0x80] {
                let mut b = good.clone();
                b[i] ^= bit;
                let _ = decode_parquet(&p, b.into());
            }
        }
        let mut b = good.clone();
        b[good.len() / 2] ^= 0x40;
        fs::write(&p, &b).unwrap();
        let e = read_table(dir.path(), &info).unwrap_err().to_string();
        assert!(e.contains("checksum"), "{e}");
        fs::write(&p, &good[..good.len() - 9]).unwrap();
        let e = read_parquet(&p).unwrap_err().to_string();
        assert!(e.contains("corrupt Parquet"), "{e}");
    }

    #[test]
    fn checked_json_detects_edits_and_refuses_files_without_a_checksum() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.json");
        write_json_checked(&p, &serde_json::json!({"a": 1.5, "b": [1, 2]})).unwrap();
        let v: Value = read_json_checked(&p).unwrap();
        assert_eq!(v, serde_json::json!({"a": 1.5, "b": [1, 2]}));
        let t = fs::read_to_string(&p).unwrap().replace("1.5", "2.5");
        fs::write(&p, t).unwrap();
        assert!(read_json_checked::<Value>(&p).is_err());
        fs::write(&p, r#"{"a": 1}"#).unwrap();
        let e = read_json_checked::<Value>(&p).unwrap_err().to_string();
        assert!(e.contains("no `checksum`"), "{e}");
        // Bounded: an endless file is refused after the cap.
        let e = read_json_checked::<Value>(Path::new("/dev/zero"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("larger than the 16 MiB allowed"), "{e}");
    }

    #[test]
    fn stale_temporaries_are_told_by_their_writer() {
        let dir = tempfile::tempdir().unwrap();
        let mine = tmp_name(&dir.path().join("t.parquet"));
        fs::write(&mine, b"x").unwrap();
        assert!(!is_stale_temporary(&mine), "this live process's");
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let theirs = dir
            .path()
            .join(format!(".t.parquet.tmp-{dead}-{}-0", host_tag()));
        fs::write(&theirs, b"x").unwrap();
        assert!(is_stale_temporary(&theirs), "a dead process's of this host");
        let foreign = dir.path().join(format!(".t.parquet.tmp-{dead}-00000000-0"));
        fs::write(&foreign, b"x").unwrap();
        assert!(!is_stale_temporary(&foreign), "another host's, young");
        let f = File::options().write(true).open(&foreign).unwrap();
        f.set_modified(std::time::SystemTime::now() - Duration::from_secs(7200))
            .unwrap();
        assert!(
            is_stale_temporary(&foreign),
            "another host's, two hours old"
        );
        assert!(!is_stale_temporary(&dir.path().join("t.parquet")));
        let removed = remove_stale_temporaries(dir.path());
        assert_eq!(removed.len(), 2);
        assert!(mine.exists());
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
