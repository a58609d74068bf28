//! Executes planned stages: work units in parallel (rayon), each persisted as soon as it is
//! done, then merged in unit order. Interrupted stages resume with only the missing units.
//!
//! [`compute_units`] ("compute units A..B of a planned stage into the store") is the primitive
//! that a Slurm array task calls through [`work`]; [`run_stage`] adds the cache check, waits for
//! units other processes hold, and finalises.
use std::collections::BTreeMap;
use std::ops::Range;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rayon::prelude::*;

use super::claim::{self as claim_mod, Claim, ClaimHolder, Claims};
use super::hash::{canonical_json, unit_rng, Key, KEY_SCHEMA};
use super::identity::current;
use super::plan::PlannedStage;
use super::stage::{InputArtifact, Metrics, Registry, StageCtx};
use super::status::StageStatus;
use super::store::{
    self, claim_path, inspect_entry, unit_dir, unit_state, EntryState, Manifest, StageRecord,
    Store, StoreError, UnitIdentity, UnitState, STORE_SCHEMA,
};
use super::table::{TableSpec, Tables};
use super::time::now_rfc3339;
use arrow_array::RecordBatch;

/// Execution settings.
#[derive(Clone, Debug)]
pub struct ExecOptions {
    /// Worker threads for units (>= 1).
    pub jobs: usize,
    /// Keep computing the other units after one fails (default: stop starting new ones).
    pub keep_going: bool,
}

impl Default for ExecOptions {
    fn default() -> Self {
        ExecOptions {
            jobs: 1,
            keep_going: false,
        }
    }
}

/// Receives progress events (the CLI draws bars from them; the engine never prints).
pub trait Observer: Send + Sync {
    /// A stage starts computing: `done` of `total` units are already stored.
    fn stage_start(&self, _stage: &str, _total: usize, _done: usize) {}
    /// A unit finished (computed here).
    fn unit_done(&self, _stage: &str, _unit: usize) {}
    /// Sub-unit progress reported by the stage through [`StageCtx::tick`].
    fn tick(&self, _stage: &str, _n: u64) {}
    /// Waiting for `n` units that another process is computing.
    fn waiting(&self, _stage: &str, _n: usize) {}
    /// Who holds the units waited for (called when the wait starts, then every 10 s).
    fn waiting_for(&self, _stage: &str, _holders: &[ClaimHolder]) {}
    /// Something was found wrong and repaired (corrupt entry or unit).
    fn warn(&self, _stage: &str, _message: &str) {}
    /// The stage ended.
    fn stage_end(&self, _stage: &str, _outcome: &StageOutcome) {}
}

/// An observer that ignores everything.
#[derive(Debug, Default)]
pub struct Silent;
impl Observer for Silent {}

/// The result of [`run_stage`].
#[derive(Clone, Debug)]
pub struct StageOutcome {
    /// How it ended.
    pub status: StageStatus,
    /// Total units (0 if unknown).
    pub units_total: usize,
    /// Units computed by this process.
    pub units_computed: usize,
    /// Units found stored (by an earlier run or another process).
    pub units_reused: usize,
    /// Wall time, seconds.
    pub duration_s: f64,
    /// Metrics (from the manifest).
    pub metrics: Metrics,
    /// The error, if failed.
    pub error: Option<String>,
    /// Problems found and repaired (corrupt files).
    pub repaired: Vec<String>,
}

impl StageOutcome {
    /// The outcome before anything ran: failed until the executor says otherwise, so an early
    /// return reports a failure.
    pub(crate) fn not_run() -> Self {
        StageOutcome {
            status: StageStatus::Failed,
            units_total: 0,
            units_computed: 0,
            units_reused: 0,
            duration_s: 0.0,
            metrics: Metrics::new(),
            error: None,
            repaired: Vec::new(),
        }
    }
}

/// What [`compute_units`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct UnitsReport {
    /// Units computed by this call.
    pub computed: usize,
    /// Units already stored.
    pub reused: usize,
    /// Units that failed: (unit, error).
    pub failed: Vec<(usize, String)>,
    /// Units not attempted because another failed first.
    pub skipped: usize,
    /// Corrupt units found (and removed for recomputation).
    pub repaired: Vec<String>,
}

/// Engine errors.
#[derive(Debug, thiserror::Error)]
pub enum ExecError {
    /// Store failure.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The stage failed.
    #[error("stage `{stage}`: {message}")]
    Stage {
        /// Stage name.
        stage: String,
        /// What failed.
        message: String,
    },
    /// `work`: no planned stage with that key.
    #[error("no planned stage with key {key} in the store (`{name} run` plans a stage when it starts it)", key = .0, name = current().name)]
    NotPlanned(String),
}

/// Status of a stage before running (for `--dry-run`).
#[derive(Clone, Debug, PartialEq)]
pub enum PlanStatus {
    /// Complete in the store and verified.
    Cached,
    /// Some units stored.
    Partial {
        /// Units stored.
        done: usize,
        /// Total, if known.
        total: Option<usize>,
    },
    /// Nothing stored.
    ToRun,
    /// Stored but failing its checks (will be recomputed).
    Corrupt(String),
}

/// The store status of a planned stage (verifies checksums of complete entries).
pub fn plan_status(store: &Store, ps: &PlannedStage) -> PlanStatus {
    match inspect_entry(&store.entry_dir(&ps.name, &ps.key), true) {
        EntryState::Missing => PlanStatus::ToRun,
        EntryState::Partial { units_done: 0, .. } => PlanStatus::ToRun,
        EntryState::Partial {
            units_done,
            num_units,
        } => PlanStatus::Partial {
            done: units_done,
            total: num_units,
        },
        EntryState::Complete(_) => PlanStatus::Cached,
        EntryState::Corrupt(r) => PlanStatus::Corrupt(r),
    }
}

/// Provenance written into every Parquet file of an entry.
fn provenance(ps: &PlannedStage) -> BTreeMap<String, String> {
    let m = &ps.material;
    let id = current();
    BTreeMap::from([
        (id.meta("schema"), STORE_SCHEMA.to_string()),
        (id.meta("key"), ps.key.to_string()),
        (id.meta("stage"), ps.name.clone()),
        (id.meta("kind"), m.kind.clone()),
        (id.meta("version"), m.version.to_string()),
        (id.meta("params"), canonical_json(&m.params)),
        (
            id.meta("inputs"),
            serde_json::to_string(&m.inputs).expect("json"),
        ),
        (
            id.meta("seed"),
            m.seed.map_or("null".into(), |s| s.to_string()),
        ),
        (id.meta("tool_version"), id.version.to_string()),
    ])
}

fn stage_err(ps: &PlannedStage, m: impl std::fmt::Display) -> ExecError {
    ExecError::Stage {
        stage: ps.name.clone(),
        message: m.to_string(),
    }
}

/// Builds the context of a stage: its input artifacts must be complete in the store.
pub fn build_ctx(
    store: &Store,
    ps: &PlannedStage,
    obs: &Arc<dyn Observer>,
) -> Result<StageCtx, ExecError> {
    let mut inputs = BTreeMap::new();
    for (role, locs) in &ps.inputs {
        let mut arts = Vec::new();
        for l in locs {
            let dir = store.entry_dir(&l.stage, &l.key);
            match inspect_entry(&dir, true) {
                EntryState::Complete(m) if m.key == l.key => arts.push(InputArtifact::new(
                    l.stage.clone(),
                    dir,
                    *m,
                    l.sweep_point.clone(),
                )),
                EntryState::Corrupt(r) => {
                    return Err(stage_err(
                        ps,
                        format!(
                            "input `{role}` (stage `{}`, key {}) is corrupt: {r}; not computing from it (`{} run` recomputes it)",
                            l.stage,
                            l.key.short(),
                            current().name
                        ),
                    ))
                }
                _ => {
                    return Err(stage_err(
                        ps,
                        format!(
                            "input `{role}` (stage `{}`, key {}) is not complete in the store",
                            l.stage,
                            l.key.short()
                        ),
                    ))
                }
            }
        }
        inputs.insert(role.clone(), arts);
    }
    let (o, name) = (obs.clone(), ps.name.clone());
    Ok(StageCtx {
        name: ps.name.clone(),
        key: ps.key.clone(),
        run_seed: ps.run_seed,
        inputs,
        ticker: Arc::new(move |n| o.tick(&name, n)),
    })
}

/// What every stored unit of `ps` must be (slot aside): its key, its inputs, its tables.
pub fn unit_identity(ps: &PlannedStage, ctx: &StageCtx) -> UnitIdentity {
    UnitIdentity {
        stage: ps.name.clone(),
        key: ps.key.clone(),
        inputs: ps.material.inputs.clone(),
        input_digest: ctx.input_digest(),
        tables: ps
            .stage
            .tables()
            .iter()
            .map(|t| t.name.to_string())
            .collect(),
    }
}

fn panic_message(p: Box<dyn std::any::Any + Send>) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "panic".into())
}

/// The thread pool, this process's claims and the running report of one `compute_units`.
struct Workers {
    pool: rayon::ThreadPool,
    claims: Claims,
    report: Mutex<UnitsReport>,
}

/// Computes the units in `units` of a planned stage into its entry directory, in parallel,
/// skipping units already stored and units another live process has claimed (those are
/// returned as busy). Corrupt units are removed and recomputed.
fn compute_pass(
    dir: &Path,
    ps: &PlannedStage,
    ctx: &StageCtx,
    units: &[usize],
    w: &Workers,
    opts: &ExecOptions,
    obs: &Arc<dyn Observer>,
) -> Vec<usize> {
    let Workers {
        pool,
        claims,
        report,
    } = w;
    let busy = Mutex::new(Vec::new());
    let abort = AtomicBool::new(false);
    let specs = ps.stage.tables();
    let kv = provenance(ps);
    let id = unit_identity(ps, ctx);
    pool.install(|| {
        units.par_iter().with_max_len(1).for_each(|&u| {
            if abort.load(Ordering::Relaxed) {
                report.lock().expect("report").skipped += 1;
                return;
            }
            let cp = claim_path(dir, u);
            match unit_state(dir, u, &id) {
                UnitState::Done(_) => {
                    let _ = claims.reap_if_stale(&cp);
                    report.lock().expect("report").reused += 1;
                    return;
                }
                UnitState::Corrupt(r) => {
                    obs.warn(&ps.name, &format!("{r}; recomputing it"));
                    report.lock().expect("report").repaired.push(r);
                    let _ = store::remove_tree(&unit_dir(dir, u));
                }
                UnitState::Missing => {}
            }
            match claims.try_claim(&cp) {
                Ok(Claim::Acquired) => {}
                Ok(Claim::Busy) => {
                    busy.lock().expect("busy").push(u);
                    return;
                }
                Err(e) => {
                    report
                        .lock()
                        .expect("report")
                        .failed
                        .push((u, format!("claim {}: {e}", cp.display())));
                    return;
                }
            }
            // Someone may have finished it between our check and our claim.
            match unit_state(dir, u, &id) {
                UnitState::Done(_) => {
                    claims.release(&cp);
                    report.lock().expect("report").reused += 1;
                    return;
                }
                UnitState::Corrupt(_) => {
                    let _ = store::remove_tree(&unit_dir(dir, u));
                }
                UnitState::Missing => {}
            }
            let t0 = Instant::now();
            let mut rng = unit_rng(ps.run_seed, &ps.key, u);
            let res = catch_unwind(AssertUnwindSafe(|| ps.stage.run_unit(ctx, u, &mut rng)));
            let res = match res {
                Ok(Ok(t)) => {
                    store::write_unit(dir, u, &id, &t, &specs, &kv, t0.elapsed().as_secs_f64())
                        .map(|_| ())
                        .map_err(|e| e.to_string())
                }
                Ok(Err(e)) => Err(e.to_string()),
                Err(p) => Err(format!("panicked: {}", panic_message(p))),
            };
            claims.release(&cp);
            match res {
                Ok(()) => {
                    report.lock().expect("report").computed += 1;
                    obs.unit_done(&ps.name, u);
                }
                Err(e) => {
                    if !opts.keep_going {
                        abort.store(true, Ordering::Relaxed);
                    }
                    report.lock().expect("report").failed.push((u, e));
                }
            }
        })
    });
    let mut b = busy.into_inner().expect("busy");
    b.sort_unstable();
    b
}

/// Computes `units` (clipped to the stage's unit count) of a planned stage whose context is
/// `ctx`; waits for units other live processes hold (taking them over if they die).
pub fn compute_units(
    store: &Store,
    ps: &PlannedStage,
    ctx: &StageCtx,
    units: Range<usize>,
    opts: &ExecOptions,
    obs: &Arc<dyn Observer>,
) -> Result<UnitsReport, ExecError> {
    let dir = store.entry_dir(&ps.name, &ps.key);
    std::fs::create_dir_all(dir.join("units")).map_err(|source| StoreError::Io {
        path: dir.join("units"),
        source,
    })?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.jobs.max(1))
        .build()
        .map_err(|e| stage_err(ps, format!("thread pool: {e}")))?;
    clean_leftovers(&dir);
    let w = Workers {
        pool,
        claims: Claims::new(),
        report: Mutex::new(UnitsReport::default()),
    };
    let mut pending: Vec<usize> = units.collect();
    let mut told: Option<Instant> = None;
    loop {
        pending = compute_pass(&dir, ps, ctx, &pending, &w, opts, obs);
        let failed = !w.report.lock().expect("report").failed.is_empty();
        if pending.is_empty() || (failed && !opts.keep_going) {
            break;
        }
        obs.waiting(&ps.name, pending.len());
        if told.is_none_or(|t| t.elapsed() >= Duration::from_secs(10)) {
            told = Some(Instant::now());
            let holders: Vec<ClaimHolder> = pending
                .iter()
                .filter_map(|&u| claim_mod::holder(&claim_path(&dir, u)))
                .collect();
            if !holders.is_empty() {
                obs.waiting_for(&ps.name, &holders);
            }
        }
        std::thread::sleep(Duration::from_millis(150));
    }
    Ok(w.report.into_inner().expect("report"))
}

/// Removes what killed processes left in an entry's directory, its `units/` and its stage's
/// directory: half-written files and unit directories, trees being deleted
/// ([`store::is_stale_temporary`]).
fn clean_leftovers(dir: &Path) {
    for d in [dir.join("units"), dir.to_path_buf()] {
        store::remove_stale_temporaries(&d);
    }
    if let Some(stage_dir) = dir.parent() {
        store::remove_stale_temporaries(stage_dir);
    }
}

/// Plans a stage into the store: builds its context (inputs must be complete), counts its
/// units and records `stage.json`, after which [`work`] can compute any range of its units
/// from another process (e.g. Slurm array tasks).
pub fn prepare(
    store: &Store,
    ps: &PlannedStage,
    obs: &Arc<dyn Observer>,
) -> Result<(StageCtx, usize), ExecError> {
    let ctx = build_ctx(store, ps, obs)?;
    let n = ps.stage.num_units(&ctx).map_err(|e| stage_err(ps, e))?;
    let rec_path = store.entry_dir(&ps.name, &ps.key).join("stage.json");
    let rec = StageRecord {
        schema: STORE_SCHEMA,
        stage: ps.name.clone(),
        key: ps.key.clone(),
        material: ps.material.clone(),
        run_seed: ps.run_seed,
        num_units: n,
        inputs: ps.inputs.clone(),
    };
    if store::read_json_checked::<StageRecord>(&rec_path).map_or(true, |r| r != rec) {
        store::write_json_checked(&rec_path, &rec)?;
    }
    Ok((ctx, n))
}

/// The start of every executor's stage: with `force` the entry is removed; a complete entry
/// is reused (`out` says cached, returns true); a corrupt final table is reported, removed and
/// left to be rebuilt from its stored units.
pub fn reuse_complete(
    store: &Store,
    ps: &PlannedStage,
    force: bool,
    obs: &Arc<dyn Observer>,
    out: &mut StageOutcome,
) -> Result<bool, StoreError> {
    let dir = store.entry_dir(&ps.name, &ps.key);
    clean_leftovers(&dir);
    if force {
        store::remove_tree(&dir)?;
    }
    match inspect_entry(&dir, true) {
        EntryState::Complete(m) => {
            out.status = StageStatus::Cached;
            out.units_total = m.num_units;
            out.units_reused = m.num_units;
            out.metrics = m.metrics.clone();
            Ok(true)
        }
        EntryState::Corrupt(r) => {
            obs.warn(
                &ps.name,
                &format!("corrupt entry {}: {r}; recomputing", ps.key.short()),
            );
            out.repaired.push(r);
            store::remove_final(&dir)?;
            Ok(false)
        }
        _ => Ok(false),
    }
}

/// A complete entry's stored units are checked too: one that fails its checks (a flipped
/// byte, a unit copied from elsewhere) is reported and recomputed, so that the store is whole
/// again (the final tables, verified, are kept as they are). Missing units are left alone, and
/// so are units of an older layout (a store of an older version: they are recomputed only if a
/// merge ever needs them) and a stage whose inputs cannot be read.
fn repair_units_of_complete(
    store: &Store,
    ps: &PlannedStage,
    opts: &ExecOptions,
    obs: &Arc<dyn Observer>,
    out: &mut StageOutcome,
) {
    let dir = store.entry_dir(&ps.name, &ps.key);
    let Ok((ctx, n)) = prepare(store, ps, obs) else {
        return;
    };
    let id = unit_identity(ps, &ctx);
    let bad: Vec<usize> = (0..n)
        .filter(|&u| match unit_state(&dir, u, &id) {
            UnitState::Corrupt(r) if !store::unit_is_outdated(&dir, u) => {
                obs.warn(&ps.name, &format!("{r}; recomputing it"));
                out.repaired.push(r);
                let _ = store::remove_tree(&unit_dir(&dir, u));
                true
            }
            _ => false,
        })
        .collect();
    for u in bad {
        if let Ok(r) = compute_units(store, ps, &ctx, u..u + 1, opts, obs) {
            out.units_computed += r.computed;
        }
    }
}

/// Runs one planned stage: cached if complete (corrupt entries are repaired), else computes
/// the missing units and finalises. `force` first deletes the entry.
pub fn run_stage(
    store: &Store,
    ps: &PlannedStage,
    force: bool,
    opts: &ExecOptions,
    obs: &Arc<dyn Observer>,
) -> StageOutcome {
    let t0 = Instant::now();
    let mut out = StageOutcome::not_run();
    if let Err(e) = run_stage_inner(store, ps, force, opts, obs, &mut out) {
        out.status = StageStatus::Failed;
        out.error = Some(e.to_string());
    }
    out.duration_s = t0.elapsed().as_secs_f64();
    obs.stage_end(&ps.name, &out);
    out
}

fn run_stage_inner(
    store: &Store,
    ps: &PlannedStage,
    force: bool,
    opts: &ExecOptions,
    obs: &Arc<dyn Observer>,
    out: &mut StageOutcome,
) -> Result<(), ExecError> {
    let t0 = Instant::now();
    if reuse_complete(store, ps, force, obs, out)? {
        repair_units_of_complete(store, ps, opts, obs, out);
        return Ok(());
    }
    let dir = store.entry_dir(&ps.name, &ps.key);
    let (ctx, n) = prepare(store, ps, obs)?;
    out.units_total = n;
    let done = (0..n)
        .filter(|&u| unit_dir(&dir, u).join("unit.json").exists())
        .count();
    obs.stage_start(&ps.name, n, done);
    // Two passes: the second recomputes anything found missing or corrupt when merging.
    for _pass in 0..2 {
        let r = compute_units(store, ps, &ctx, 0..n, opts, obs)?;
        out.units_computed += r.computed;
        out.repaired.extend(r.repaired);
        if !r.failed.is_empty() {
            let msgs: Vec<String> = r
                .failed
                .iter()
                .map(|(u, e)| format!("unit {u}: {e}"))
                .collect();
            return Err(stage_err(
                ps,
                format!(
                    "{} unit(s) failed ({} finished units kept for the next run): {}",
                    r.failed.len(),
                    r.computed + r.reused,
                    msgs.join("; ")
                ),
            ));
        }
        if let Some(m) = finalize(&dir, ps, &ctx, n, t0, obs, out)? {
            out.units_reused = n - out.units_computed.min(n);
            out.metrics = m.metrics;
            out.status = StageStatus::Computed;
            return Ok(());
        }
    }
    Err(stage_err(
        ps,
        "units kept disappearing or failing their checks while merging",
    ))
}

/// Merges stored units into the stage's tables and writes the manifest. `None` if a unit was
/// missing or corrupt (removed, so that the caller recomputes it).
fn finalize(
    dir: &Path,
    ps: &PlannedStage,
    ctx: &StageCtx,
    n: usize,
    t0: Instant,
    obs: &Arc<dyn Observer>,
    out: &mut StageOutcome,
) -> Result<Option<Manifest>, ExecError> {
    let Some((tables, units_s)) = read_units(dir, ps, ctx, n, obs, out)? else {
        return Ok(None);
    };
    let tf = Instant::now();
    let (result, metrics) = ps
        .stage
        .finalize(ctx, tables)
        .map_err(|e| stage_err(ps, format!("finalize: {e}")))?;
    let specs = ps.stage.tables();
    for name in result.names() {
        if !specs.iter().any(|s| s.name == name) {
            return Err(stage_err(
                ps,
                format!("finalize produced undeclared table `{name}`"),
            ));
        }
    }
    let mut infos = BTreeMap::new();
    let base = provenance(ps);
    for spec in &specs {
        let batch = result.get(spec.name).ok_or_else(|| {
            stage_err(
                ps,
                format!("finalize did not produce table `{}`", spec.name),
            )
        })?;
        let info = write_table(dir, ps, spec, batch, &base)?;
        infos.insert(spec.name.to_string(), info);
    }
    let m = Manifest {
        schema: STORE_SCHEMA,
        key: ps.key.clone(),
        stage: ps.name.clone(),
        kind: ps.material.kind.clone(),
        version: ps.material.version,
        params: ps.material.params.clone(),
        inputs: ps.material.inputs.clone(),
        seed: ps.material.seed,
        tool_version: current().version.into(),
        created: now_rfc3339(),
        num_units: n,
        durations: store::Durations {
            wall_s: t0.elapsed().as_secs_f64(),
            units_s,
            finalize_s: tf.elapsed().as_secs_f64(),
        },
        tables: infos,
        metrics,
    };
    store::write_json_checked(&dir.join("manifest.json"), &m)?;
    Ok(Some(m))
}

/// The tables of every stored unit and their summed compute time, or `None` if a unit is
/// missing or corrupt (a corrupt one is removed, to be recomputed).
fn read_units(
    dir: &Path,
    ps: &PlannedStage,
    ctx: &StageCtx,
    n: usize,
    obs: &Arc<dyn Observer>,
    out: &mut StageOutcome,
) -> Result<Option<(Vec<Tables>, f64)>, ExecError> {
    let mut tables = Vec::with_capacity(n);
    let mut units_s = 0.0;
    let mut bad = false;
    let id = unit_identity(ps, ctx);
    for u in 0..n {
        let state = match unit_state(dir, u, &id) {
            UnitState::Done(rec) => match store::read_unit(dir, &rec) {
                Ok(t) => {
                    units_s += rec.compute_s;
                    tables.push(t);
                    continue;
                }
                Err(e) => UnitState::Corrupt(format!("unit {u}: {e}")),
            },
            other => other,
        };
        match state {
            UnitState::Corrupt(r) => {
                obs.warn(&ps.name, &format!("{r}; recomputing it"));
                out.repaired.push(r);
                store::remove_tree(&unit_dir(dir, u))?;
                bad = true;
            }
            _ => bad = true,
        }
    }
    Ok((!bad).then_some((tables, units_s)))
}

/// Checks one merged table (its key columns exist and identify a row) and writes it with
/// the entry's provenance.
fn write_table(
    dir: &Path,
    ps: &PlannedStage,
    spec: &TableSpec,
    batch: &RecordBatch,
    base: &BTreeMap<String, String>,
) -> Result<store::TableInfo, ExecError> {
    let mut kv = base.clone();
    kv.insert(current().meta("table"), spec.name.into());
    kv.insert(
        current().meta("key_columns"),
        serde_json::to_string(spec.key_columns).expect("json"),
    );
    for c in spec.key_columns {
        if batch.column_by_name(c).is_none() {
            return Err(stage_err(
                ps,
                format!("table `{}` lacks its key column `{c}`", spec.name),
            ));
        }
    }
    if let Some(d) = super::table::first_duplicate_key(batch, spec.key_columns)
        .map_err(|e| stage_err(ps, format!("table `{}`: {e}", spec.name)))?
    {
        return Err(stage_err(
            ps,
            format!(
                "merged table `{}` has rows {} and {} with the same key ({}); its key columns [{}] must identify a row",
                spec.name,
                d.first,
                d.second,
                d.key,
                spec.key_columns.join(", ")
            ),
        ));
    }
    Ok(store::write_parquet(
        &dir.join(format!("{}.parquet", spec.name)),
        batch,
        &kv,
        spec.key_columns,
    )?)
}

/// Computes units `units` of the stage with key `key` that an earlier `run` planned into
/// the store (its `stage.json`), e.g. from a Slurm array task. The stage is rebuilt from the
/// registry and must hash to the same key (else the binary's kind differs from the planner's).
pub fn work(
    store: &Store,
    registry: &Registry,
    key: &Key,
    units: Range<usize>,
    opts: &ExecOptions,
    obs: &Arc<dyn Observer>,
) -> Result<UnitsReport, ExecError> {
    let entry = store
        .find_key(key.as_str())?
        .into_iter()
        .find(|e| e.dir.join("stage.json").exists())
        .ok_or_else(|| ExecError::NotPlanned(key.to_string()))?;
    let rec: StageRecord = store::read_json_checked(&entry.dir.join("stage.json"))?;
    let info = registry
        .get(&rec.material.kind)
        .ok_or_else(|| ExecError::Stage {
            stage: rec.stage.clone(),
            message: format!("unknown kind `{}`", rec.material.kind),
        })?;
    let stage = info
        .build(&rec.material.params)
        .map_err(|e| ExecError::Stage {
            stage: rec.stage.clone(),
            message: e.to_string(),
        })?;
    let mut material = rec.material.clone();
    material.schema = KEY_SCHEMA;
    material.version = stage.version();
    material.params = stage.params();
    if material.key() != *key {
        return Err(ExecError::Stage {
            stage: rec.stage.clone(),
            message: "this binary's stage kind hashes to another key (version or defaults changed)"
                .into(),
        });
    }
    let ps = PlannedStage {
        name: rec.stage.clone(),
        stage,
        material,
        key: key.clone(),
        run_seed: rec.run_seed,
        inputs: rec.inputs.clone(),
    };
    let ctx = build_ctx(store, &ps, obs)?;
    let end = units.end.min(rec.num_units);
    compute_units(store, &ps, &ctx, units.start.min(end)..end, opts, obs)
}

/// Paths of all files of an entry (for tests and `show`).
pub fn entry_files(dir: &Path) -> Vec<PathBuf> {
    fn walk(d: &Path, out: &mut Vec<PathBuf>) {
        if let Ok(rd) = std::fs::read_dir(d) {
            for e in rd.filter_map(Result::ok) {
                let p = e.path();
                if p.is_dir() {
                    walk(&p, out)
                } else {
                    out.push(p)
                }
            }
        }
    }
    let mut v = Vec::new();
    walk(dir, &mut v);
    v.sort();
    v
}

/// A counter observer, handy in tests: counts computed units.
#[derive(Debug, Default)]
pub struct CountingObserver {
    /// Units computed.
    pub units: AtomicUsize,
}
impl Observer for CountingObserver {
    fn unit_done(&self, _stage: &str, _unit: usize) {
        self.units.fetch_add(1, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::plan::plan_pipeline;
    use crate::pipeline::spec::load_target;

    fn setup(dir: &Path) -> (Store, crate::pipeline::plan::Plan, Registry) {
        let f = dir.join("p.yaml");
        std::fs::write(
            &f,
            "seed: 4\nstages:\n  s: {kind: toy_sample, params: {units: 3, rows: 7}}\n  m: {kind: toy_map, inputs: {source: s}, params: {units: 3}}\n",
        )
        .unwrap();
        let t = load_target(&f, &[]).unwrap();
        let mut r = Registry::new();
        crate::pipeline::toy::register(&mut r);
        let plan = plan_pipeline(&t.points[0].pipeline, &r).unwrap();
        (Store::new(dir.join("store")), plan, r)
    }

    #[test]
    fn work_computes_unit_ranges_of_a_prepared_stage_like_a_full_run() {
        let obs: Arc<dyn Observer> = Arc::new(Silent);
        let opts = ExecOptions {
            jobs: 2,
            keep_going: false,
        };
        // Reference: both stages run directly.
        let d1 = tempfile::tempdir().unwrap();
        let (st1, plan1, _) = setup(d1.path());
        for ps in &plan1.stages {
            assert_eq!(
                run_stage(&st1, ps, false, &opts, &obs).status,
                StageStatus::Computed
            );
        }
        // Same, but the units of `m` are computed by `work` in two ranges first.
        let d2 = tempfile::tempdir().unwrap();
        let (st2, plan2, reg) = setup(d2.path());
        run_stage(&st2, &plan2.stages[0], false, &opts, &obs);
        let m = &plan2.stages[1];
        assert!(matches!(
            work(&st2, &reg, &m.key, 0..2, &opts, &obs),
            Err(ExecError::NotPlanned(_))
        ));
        let (_, n) = prepare(&st2, m, &obs).unwrap();
        assert_eq!(n, 3);
        let r = work(&st2, &reg, &m.key, 0..2, &opts, &obs).unwrap();
        assert_eq!((r.computed, r.reused), (2, 0));
        let r = work(&st2, &reg, &m.key, 1..10, &opts, &obs).unwrap();
        assert_eq!((r.computed, r.reused), (1, 1));
        let out = run_stage(&st2, m, false, &opts, &obs);
        assert_eq!(
            (out.status, out.units_computed, out.units_reused),
            (StageStatus::Computed, 0, 3)
        );
        let a = std::fs::read(st1.entry_dir("m", &m.key).join("points.parquet")).unwrap();
        let b = std::fs::read(st2.entry_dir("m", &m.key).join("points.parquet")).unwrap();
        assert_eq!(a, b);
        assert_eq!(
            run_stage(&st2, m, false, &opts, &obs).status,
            StageStatus::Cached
        );
    }

    #[test]
    fn claims_of_dead_processes_are_cleared_whether_their_unit_was_stored_or_not() {
        use crate::pipeline::claim::ClaimInfo;
        use crate::pipeline::store::host_name;
        let obs: Arc<dyn Observer> = Arc::new(Silent);
        let opts = ExecOptions {
            jobs: 1,
            keep_going: false,
        };
        let d = tempfile::tempdir().unwrap();
        let (st, plan, reg) = setup(d.path());
        run_stage(&st, &plan.stages[0], false, &opts, &obs);
        let m = &plan.stages[1];
        prepare(&st, m, &obs).unwrap();
        assert_eq!(
            work(&st, &reg, &m.key, 0..1, &opts, &obs).unwrap().computed,
            1
        );
        // A process killed after storing unit 0 but before releasing its claim, and one
        // killed while computing unit 2.
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = ClaimInfo {
            pid: child.id(),
            host: host_name(),
            since_ms: None,
        };
        child.wait().unwrap();
        let dir = st.entry_dir("m", &m.key);
        for u in [0, 2] {
            std::fs::write(claim_path(&dir, u), serde_json::to_vec(&dead).unwrap()).unwrap();
        }
        let r = work(&st, &reg, &m.key, 0..3, &opts, &obs).unwrap();
        assert_eq!((r.computed, r.reused), (2, 1));
        let left: Vec<_> = entry_files(&dir)
            .into_iter()
            .filter(|p| p.extension().is_some_and(|e| e == "claim"))
            .collect();
        assert!(left.is_empty(), "{left:?}");
    }

    #[test]
    fn a_stage_whose_input_is_missing_fails_without_computing() {
        let obs: Arc<dyn Observer> = Arc::new(Silent);
        let d = tempfile::tempdir().unwrap();
        let (st, plan, _) = setup(d.path());
        let out = run_stage(&st, &plan.stages[1], false, &ExecOptions::default(), &obs);
        assert_eq!(out.status, StageStatus::Failed);
        assert!(out.error.unwrap().contains("input `source` (stage `s`"));
    }

    #[test]
    fn provenance_is_in_every_parquet_file() {
        let obs: Arc<dyn Observer> = Arc::new(Silent);
        let d = tempfile::tempdir().unwrap();
        let (st, plan, _) = setup(d.path());
        let ps = &plan.stages[0];
        run_stage(&st, ps, false, &ExecOptions::default(), &obs);
        let dir = st.entry_dir("s", &ps.key);
        for f in [
            dir.join("points.parquet"),
            dir.join("units/000002/points.parquet"),
        ] {
            let (_, kv) = store::read_parquet(&f).unwrap();
            assert_eq!(kv[&current().meta("key")], ps.key.as_str());
            assert_eq!(kv[&current().meta("kind")], "toy_sample");
            assert_eq!(kv[&current().meta("seed")], "4");
            assert_eq!(kv[&current().meta("key_columns")], "[\"unit\",\"row\"]");
            assert_eq!(
                kv[&current().meta("params")],
                r#"{"fail_unit":null,"rows":7,"units":3}"#
            );
        }
    }
}
