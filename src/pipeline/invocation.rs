//! One invocation of a target: a pipeline, or an experiment's sweep points and aggregates.
//! Its parts are planned and checked before the store is touched; every run is recorded
//! before anything runs (so that a concurrent `gc` keeps every artifact the invocation will
//! use); stages run in order on an [`Executor`]; after a failure the later stages and sweep
//! points are recorded as skipped. The engine never prints: [`RunEvents`] receives what
//! happened.
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use serde_json::{json, Value};

use super::executor::{self, ExecOptions, Observer, PlanStatus, StageOutcome};
use super::hash::Key;
use super::identity::current;
use super::plan::{self, explain, Plan, PlannedStage};
use super::runs::{self, last_material, RunRecord, StageRun, RUN_SCHEMA};
use super::spec::{SpecError, Target};
use super::stage::Registry;
use super::status::{RunStatus, StageStatus};
use super::store::{Store, StoreError};
use super::time::now_rfc3339;

/// Where a stage's units are computed.
pub trait Executor {
    /// Runs one planned stage to its end: cached, computed, or failed (with its error in the
    /// outcome). `label` names the sweep point (empty without a sweep), for the executor's
    /// own events. `force` deletes the stored entry first.
    fn run_stage(&self, store: &Store, ps: &PlannedStage, force: bool, label: &str)
        -> StageOutcome;
}

/// Units as threads of this process ([`executor::run_stage`]).
pub struct LocalExecutor {
    /// Threads and failure policy.
    pub options: ExecOptions,
    /// Progress events.
    pub observer: Arc<dyn Observer>,
}

impl std::fmt::Debug for LocalExecutor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LocalExecutor")
            .field("options", &self.options)
            .finish_non_exhaustive()
    }
}

impl Executor for LocalExecutor {
    fn run_stage(&self, store: &Store, ps: &PlannedStage, force: bool, _: &str) -> StageOutcome {
        executor::run_stage(store, ps, force, &self.options, &self.observer)
    }
}

/// What an invocation reports as it goes (the CLI prints it).
pub trait RunEvents {
    /// A stage of `part` is about to run.
    fn stage_starting(&self, _part: &Part, _ps: &PlannedStage) {}
    /// A stage of `part` ended.
    fn stage_ended(&self, _part: &Part, _ps: &PlannedStage, _outcome: &StageOutcome) {}
    /// A part's run ended (ok or failed) and its record was written to `file`.
    fn run_ended(&self, _part: &Part, _record: &RunRecord, _file: &Path) {}
}

/// One part of an invocation: a sweep point's plan, or the aggregates.
#[derive(Clone, Debug)]
pub struct Part {
    /// `[p3 seed=1 ...] ` for a sweep point, `[aggregate] ` for the aggregates, empty for a
    /// single pipeline.
    pub label: String,
    /// The sweep point's labels (`aggregate: true` for the aggregates).
    pub labels: BTreeMap<String, Value>,
    /// Its stages.
    pub plan: Plan,
    /// Its run seed.
    pub seed: u64,
    /// The resolved document recorded in its run.
    pub config: Value,
    /// Whether this is the aggregate part.
    pub aggregate: bool,
}

/// Why an invocation cannot be planned.
#[derive(Debug, thiserror::Error)]
pub enum InvocationError {
    /// Planning failed (bad params, unknown kind, cycle, ...).
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// `--until` or `--force` names no stage.
    #[error("{flag} {stage}: no such stage (stages: {})", known.join(", "))]
    NoStage {
        /// The flag.
        flag: &'static str,
        /// The name given.
        stage: String,
        /// The target's stage names.
        known: Vec<String>,
    },
}

/// A planned invocation.
#[derive(Clone, Debug)]
pub struct Invocation {
    /// What was loaded.
    pub target: Target,
    /// Sweep points in order, then the aggregates (if any).
    pub parts: Vec<Part>,
}

/// One line of a dry run: a stage of a part and what running would do.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanLine {
    /// The part's label.
    pub label: String,
    /// Stage name.
    pub stage: String,
    /// Its kind.
    pub kind: String,
    /// Its key.
    pub key: Key,
    /// `cached`, `partial (3 of 9 units): why`, `to run: why`, ...
    pub status: String,
}

/// How an invocation ended.
#[derive(Clone, Debug)]
pub struct InvocationOutcome {
    /// Whether a stage failed.
    pub failed: bool,
    /// The final records, one per part.
    pub records: Vec<RunRecord>,
}

impl Invocation {
    /// Plans every sweep point and the aggregates.
    pub fn plan(target: Target, registry: &Registry) -> Result<Self, InvocationError> {
        let n = target.points.len();
        let mut parts = Vec::with_capacity(n + 1);
        for (i, p) in target.points.iter().enumerate() {
            let label = if n == 1 {
                String::new()
            } else {
                let l: Vec<String> = p.labels.iter().map(|(k, v)| format!("{k}={v}")).collect();
                format!("[p{i} {}] ", l.join(" "))
            };
            parts.push(Part {
                label,
                labels: p.labels.clone(),
                plan: plan::plan_pipeline(&p.pipeline, registry)?,
                seed: p.pipeline.seed,
                config: p.pipeline.doc.clone(),
                aggregate: false,
            });
        }
        let points: Vec<(BTreeMap<String, Value>, Plan)> = parts
            .iter()
            .map(|p| (p.labels.clone(), p.plan.clone()))
            .collect();
        let agg = plan::plan_aggregates(&target.aggregates, &points, target.base_seed, registry)?;
        if !agg.stages.is_empty() {
            let config: BTreeMap<&str, Value> = target
                .aggregates
                .iter()
                .map(|a| {
                    let v = json!({"kind": a.kind, "params": a.params, "inputs": a.inputs});
                    (a.name.as_str(), v)
                })
                .collect();
            parts.push(Part {
                label: "[aggregate] ".into(),
                labels: BTreeMap::from([("aggregate".to_string(), Value::Bool(true))]),
                plan: agg,
                seed: target.base_seed,
                config: json!({ "aggregate": config }),
                aggregate: true,
            });
        }
        Ok(Invocation { target, parts })
    }

    /// Every stage name: the pipeline's, then the aggregates'.
    pub fn stage_names(&self) -> Vec<String> {
        let first = self.parts.iter().find(|p| !p.aggregate);
        let agg = self.parts.iter().find(|p| p.aggregate);
        first
            .into_iter()
            .chain(agg)
            .flat_map(|p| p.plan.stages.iter().map(|s| s.name.clone()))
            .collect()
    }

    /// Keeps only `stage` and what it depends on: a pipeline stage in every sweep point (and
    /// no aggregates), or an aggregate stage alone (its inputs must be stored).
    pub fn until(&mut self, stage: &str) -> Result<(), InvocationError> {
        let in_points = self
            .parts
            .iter()
            .any(|p| !p.aggregate && p.plan.get(stage).is_some());
        if in_points {
            self.parts.retain(|p| !p.aggregate);
            for p in &mut self.parts {
                if let Some(plan) = p.plan.until(stage) {
                    p.plan = plan;
                }
            }
            return Ok(());
        }
        let agg = self
            .parts
            .iter_mut()
            .find(|p| p.aggregate && p.plan.get(stage).is_some());
        match agg {
            Some(a) => {
                a.plan.stages.retain(|s| s.name == stage);
                Ok(())
            }
            None => Err(self.no_stage("--until", stage)),
        }
    }

    /// Every name in `names` is a stage of the target (`flag` names the option in the error).
    pub fn check_stages(
        &self,
        flag: &'static str,
        names: &[String],
    ) -> Result<(), InvocationError> {
        let known = self.stage_names();
        match names.iter().find(|n| !known.contains(n)) {
            Some(n) => Err(self.no_stage(flag, n)),
            None => Ok(()),
        }
    }

    fn no_stage(&self, flag: &'static str, stage: &str) -> InvocationError {
        InvocationError::NoStage {
            flag,
            stage: stage.to_string(),
            known: self.stage_names(),
        }
    }

    /// What running would do to each stage, and why (against the last recorded runs).
    pub fn dry_run(&self, store: &Store, prev: &[RunRecord], force: &[String]) -> Vec<PlanLine> {
        let mut lines = Vec::new();
        for part in &self.parts {
            for ps in &part.plan.stages {
                let why = |partial: bool| {
                    let r = explain(last_material(prev, &ps.name), &ps.material);
                    if !r.is_empty() {
                        r.join("; ")
                    } else if partial {
                        "resumes an interrupted run (same config as the last recorded run)".into()
                    } else {
                        "not in the store (same config as the last recorded run; removed?)".into()
                    }
                };
                let status = if force.contains(&ps.name) {
                    "to run: forced".to_string()
                } else {
                    match executor::plan_status(store, ps) {
                        PlanStatus::Cached => "cached".into(),
                        PlanStatus::Partial { done, total } => format!(
                            "partial ({done} of {} units): {}",
                            total.map_or("?".into(), |t| t.to_string()),
                            why(true)
                        ),
                        PlanStatus::ToRun => format!("to run: {}", why(false)),
                        PlanStatus::Corrupt(r) => format!("corrupt, will recompute: {r}"),
                    }
                };
                lines.push(PlanLine {
                    label: part.label.clone(),
                    stage: ps.name.clone(),
                    kind: ps.material.kind.clone(),
                    key: ps.key.clone(),
                    status,
                });
            }
        }
        lines
    }

    /// Records every part's run as running (stages pending), so that a concurrent `gc`
    /// keeps everything this invocation will use. Run ids: the group id for a single part,
    /// else `<group>-p<i>` per sweep point and `<group>-agg` for the aggregates.
    fn record_all(&self, store: &Store) -> Result<Vec<RunRecord>, StoreError> {
        let group = runs::new_run_id();
        let single = self.parts.len() == 1;
        let mut recs = Vec::with_capacity(self.parts.len());
        for (i, part) in self.parts.iter().enumerate() {
            let run_id = match (single, part.aggregate) {
                (true, _) => group.clone(),
                (false, true) => format!("{group}-agg"),
                (false, false) => format!("{group}-p{i}"),
            };
            let rec = RunRecord {
                schema: RUN_SCHEMA,
                run_id,
                group: group.clone(),
                started: now_rfc3339(),
                finished: None,
                status: RunStatus::Running,
                pipeline: self.target.pipeline_file.display().to_string(),
                experiment: self
                    .target
                    .experiment_file
                    .as_ref()
                    .map(|p| p.display().to_string()),
                overrides: self.target.overrides.clone(),
                sweep_point: part.labels.clone(),
                seed: part.seed,
                config: part.config.clone(),
                duration_s: 0.0,
                stages: part.plan.stages.iter().map(pending).collect(),
                error: None,
                tool_version: current().version.into(),
                pid: std::process::id(),
            };
            runs::write_run(store, &rec)?;
            recs.push(rec);
        }
        Ok(recs)
    }

    /// Runs every part in order on `exec`. A failed stage ends its run (later stages are
    /// skipped) and the invocation (later parts are recorded as skipped). `force` names the
    /// stages recomputed from scratch. Errors are failures to write a run record.
    pub fn execute(
        &self,
        store: &Store,
        exec: &dyn Executor,
        force: &[String],
        events: &dyn RunEvents,
    ) -> Result<InvocationOutcome, StoreError> {
        let recs = self.record_all(store)?;
        let mut failed = false;
        let mut records = Vec::with_capacity(recs.len());
        for (part, mut rec) in self.parts.iter().zip(recs) {
            if failed {
                rec.status = RunStatus::Failed;
                rec.finished = Some(now_rfc3339());
                rec.error = Some("not run: an earlier sweep point failed".into());
                for s in &mut rec.stages {
                    s.status = StageStatus::Skipped;
                }
                runs::write_run(store, &rec)?;
                records.push(rec);
                continue;
            }
            failed = run_part(store, part, &mut rec, exec, force, events);
            let file = runs::write_run(store, &rec)?;
            events.run_ended(part, &rec, &file);
            records.push(rec);
        }
        Ok(InvocationOutcome { failed, records })
    }
}

/// Runs one part's stages into `rec`; true if a stage failed (the rest are then skipped).
fn run_part(
    store: &Store,
    part: &Part,
    rec: &mut RunRecord,
    exec: &dyn Executor,
    force: &[String],
    events: &dyn RunEvents,
) -> bool {
    rec.started = now_rfc3339();
    let t0 = Instant::now();
    let mut failed = false;
    for (ps, sr) in part.plan.stages.iter().zip(&mut rec.stages) {
        if failed {
            sr.status = StageStatus::Skipped;
            continue;
        }
        events.stage_starting(part, ps);
        let out = exec.run_stage(store, ps, force.contains(&ps.name), &part.label);
        sr.status = out.status;
        sr.duration_s = out.duration_s;
        sr.units_total = out.units_total as u64;
        sr.units_computed = out.units_computed as u64;
        sr.metrics = out.metrics.clone();
        if out.status == StageStatus::Failed {
            failed = true;
            rec.error = Some(out.error.clone().unwrap_or_else(|| "failed".into()));
        }
        events.stage_ended(part, ps, &out);
    }
    rec.duration_s = t0.elapsed().as_secs_f64();
    rec.finished = Some(now_rfc3339());
    rec.status = if failed {
        RunStatus::Failed
    } else {
        RunStatus::Ok
    };
    failed
}

fn pending(s: &PlannedStage) -> StageRun {
    StageRun {
        name: s.name.clone(),
        kind: s.material.kind.clone(),
        key: s.key.clone(),
        material: s.material.clone(),
        status: StageStatus::Pending,
        duration_s: 0.0,
        units_total: 0,
        units_computed: 0,
        metrics: Default::default(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::spec::load_target;
    use crate::pipeline::toy;
    use std::sync::Mutex;

    fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    const PIPE: &str = "seed: 1\nstages:\n  a:\n    kind: toy_sample\n    params: {rows: 3, units: 2}\n  b:\n    kind: toy_map\n    params: {units: 1}\n    inputs: {source: a}\n";

    fn registry() -> Registry {
        let mut r = Registry::new();
        toy::register(&mut r);
        r
    }

    /// Records the events in order.
    #[derive(Default)]
    struct Log(Mutex<Vec<String>>);
    impl RunEvents for Log {
        fn stage_starting(&self, part: &Part, ps: &PlannedStage) {
            self.0
                .lock()
                .unwrap()
                .push(format!("{}start {}", part.label, ps.name));
        }
        fn stage_ended(&self, part: &Part, ps: &PlannedStage, out: &StageOutcome) {
            let s = format!("{}{} {}", part.label, ps.name, out.status.as_str());
            self.0.lock().unwrap().push(s);
        }
        fn run_ended(&self, part: &Part, rec: &RunRecord, _: &Path) {
            let s = format!("{}run {}", part.label, rec.status.as_str());
            self.0.lock().unwrap().push(s);
        }
    }

    fn local() -> LocalExecutor {
        LocalExecutor {
            options: ExecOptions::default(),
            observer: Arc::new(executor::Silent),
        }
    }

    #[test]
    fn a_failed_sweep_point_skips_the_later_points_and_the_aggregates() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "p.yaml", PIPE);
        let exp = write(
            dir.path(),
            "e.yaml",
            "pipeline: p.yaml\nsweep:\n  stages.a.params.fail_unit: [99, 1, 99]\naggregate:\n  all:\n    kind: toy_aggregate\n    inputs: {each: a}\n",
        );
        let target = load_target(&exp, &[]).unwrap();
        let inv = Invocation::plan(target, &registry()).unwrap();
        assert_eq!(inv.parts.len(), 4);
        assert_eq!(inv.stage_names(), ["a", "b", "all"]);
        let store = Store::new(dir.path().join("store"));
        let log = Log::default();
        let out = inv.execute(&store, &local(), &[], &log).unwrap();
        assert!(out.failed);
        let st =
            |r: &RunRecord| -> Vec<StageStatus> { r.stages.iter().map(|s| s.status).collect() };
        use StageStatus::*;
        assert_eq!(st(&out.records[0]), [Computed, Computed]);
        assert_eq!(st(&out.records[1]), [Failed, Skipped]);
        assert_eq!(st(&out.records[2]), [Skipped, Skipped]);
        assert_eq!(st(&out.records[3]), [Skipped]);
        let status: Vec<RunStatus> = out.records.iter().map(|r| r.status).collect();
        assert_eq!(
            status,
            [
                RunStatus::Ok,
                RunStatus::Failed,
                RunStatus::Failed,
                RunStatus::Failed
            ]
        );
        let group = &out.records[0].group;
        let ids: Vec<&str> = out.records.iter().map(|r| r.run_id.as_str()).collect();
        assert_eq!(
            ids,
            [
                format!("{group}-p0"),
                format!("{group}-p1"),
                format!("{group}-p2"),
                format!("{group}-agg")
            ]
        );
        // What is on disk is what was returned.
        for r in &out.records {
            assert_eq!(
                &runs::read_run(&runs::run_path(&store, &r.run_id)).unwrap(),
                r
            );
        }
        let events = log.0.lock().unwrap().clone();
        assert_eq!(events.len(), 2 * 2 + 1 + 2 + 1, "{events:?}");
        assert!(events[6].ends_with("a failed"), "{events:?}");
        assert!(events[7].ends_with("run failed"), "{events:?}");
    }

    #[test]
    fn a_rerun_is_cached_and_until_and_force_are_checked_against_the_stages() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), "p.yaml", PIPE);
        let store = Store::new(dir.path().join("store"));
        let plan = || Invocation::plan(load_target(&p, &[]).unwrap(), &registry()).unwrap();
        let first = plan()
            .execute(&store, &local(), &[], &Log::default())
            .unwrap();
        assert!(!first.failed);
        let (prev, _) = runs::read_runs(&store);
        let lines = plan().dry_run(&store, &prev, &["b".into()]);
        let s: Vec<&str> = lines.iter().map(|l| l.status.as_str()).collect();
        assert_eq!(s, ["cached", "to run: forced"]);
        let again = plan()
            .execute(&store, &local(), &[], &Log::default())
            .unwrap();
        let st: Vec<StageStatus> = again.records[0].stages.iter().map(|s| s.status).collect();
        assert_eq!(st, [StageStatus::Cached, StageStatus::Cached]);
        let mut inv = plan();
        inv.until("a").unwrap();
        assert_eq!(inv.parts[0].plan.stages.len(), 1);
        let e = plan().until("nope").unwrap_err().to_string();
        assert_eq!(e, "--until nope: no such stage (stages: a, b)");
        assert!(plan()
            .check_stages("--force", &["a".into(), "c".into()])
            .is_err());
        assert!(plan().check_stages("--force", &["b".into()]).is_ok());
    }
}
