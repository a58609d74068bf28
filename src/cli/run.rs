//! `mpcbo run FILE`: plans a pipeline or experiment, runs its stages in dependency order
//! (units in parallel), records each run under `<store>/runs/`, prints progress and results.
//! With `--executor slurm` each stage's units run as a Slurm job array instead of threads of
//! this process.
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde_json::Value;

use super::UserError;
use crate::pipeline::executor::{
    self, ExecOptions, Observer, PlanStatus, StageOutcome, StageStatus,
};
use crate::pipeline::plan::{self, explain, Plan};
use crate::pipeline::runs::{self, last_material, RunRecord, RunStatus, StageRun, RUN_SCHEMA};
use crate::pipeline::slurm::{self, SlurmObserver, SlurmOptions, Submission, TaskEnd};
use crate::pipeline::spec::{self, resolve_target_path};
use crate::pipeline::store::{Store, TOOL_VERSION};
use crate::pipeline::time::now_rfc3339;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Pipeline or experiment YAML (or NAME for pipelines/NAME.yaml or experiments/NAME.yaml).
    pub target: String,
    /// Override a value: PATH=VALUE, e.g. stages.bo.params.bo.j_init=5 (VALUE is YAML). Repeatable.
    #[arg(long = "set", value_name = "PATH=VALUE")]
    pub set: Vec<String>,
    /// Artifact store directory.
    #[arg(long, default_value = "artifacts")]
    pub store: PathBuf,
    /// Worker threads for units (default: all cores).
    #[arg(long, short = 'j')]
    pub jobs: Option<usize>,
    /// Print the plan (cached / partial / to run, and why) and exit.
    #[arg(long)]
    pub dry_run: bool,
    /// Run only this stage and the stages it depends on.
    #[arg(long, value_name = "STAGE")]
    pub until: Option<String>,
    /// Recompute this stage from scratch even if cached. Repeatable.
    #[arg(long, value_name = "STAGE")]
    pub force: Vec<String>,
    /// Keep computing a stage's other units after one fails.
    #[arg(long)]
    pub keep_going: bool,
    /// Do not write report.md and figures after a run that has a `statistics` stage.
    #[arg(long)]
    pub no_report: bool,
    /// No progress bars and no per-stage lines (errors and warnings still go to stderr).
    #[arg(long, short = 'q')]
    pub quiet: bool,
    /// Where units run: `local` (threads of this process) or `slurm` (one job array per stage;
    /// the store must be on a file system every node sees at the same path).
    #[arg(long, value_enum, default_value_t = Executor::Local)]
    pub executor: Executor,
    /// Slurm partition (default: the cluster's default).
    #[arg(long, value_name = "P")]
    pub slurm_partition: Option<String>,
    /// At most N array tasks of a stage run at once (`--array=0-M%N`; default: no limit).
    #[arg(long, value_name = "N")]
    pub slurm_max_tasks: Option<usize>,
    /// Units per array task (default 1, or more to keep an array within 1000 tasks).
    #[arg(long, value_name = "K")]
    pub slurm_units_per_task: Option<usize>,
    /// An extra sbatch argument, verbatim, e.g. --slurm-arg=--time=02:00:00 or
    /// --slurm-arg=--cpus-per-task=4 (tasks then use 4 threads). Repeatable.
    #[arg(long = "slurm-arg", value_name = "ARG", allow_hyphen_values = true)]
    pub slurm_arg: Vec<String>,
    /// Resubmissions of units still missing after a job ended (failed or cancelled tasks).
    #[arg(long, value_name = "R", default_value_t = 2)]
    pub slurm_retries: u32,
    /// Seconds between progress checks (store scan and squeue).
    #[arg(long, value_name = "SECS", default_value_t = 2.0)]
    pub slurm_poll: f64,
}

/// Where a stage's units are computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Executor {
    /// Threads of this process.
    Local,
    /// A Slurm job array per stage.
    Slurm,
}

/// Whether `program` is an executable file in a directory of PATH.
fn on_path(program: &str) -> bool {
    use std::os::unix::fs::PermissionsExt;
    std::env::var_os("PATH").is_some_and(|p| {
        std::env::split_paths(&p).any(|d| {
            std::fs::metadata(d.join(program))
                .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
        })
    })
}

/// The Slurm settings from the flags (`None` for the local executor); checks them.
fn slurm_options(args: &Args) -> anyhow::Result<Option<SlurmOptions>> {
    if args.executor == Executor::Local {
        let given = [
            ("--slurm-partition", args.slurm_partition.is_some()),
            ("--slurm-max-tasks", args.slurm_max_tasks.is_some()),
            (
                "--slurm-units-per-task",
                args.slurm_units_per_task.is_some(),
            ),
            ("--slurm-arg", !args.slurm_arg.is_empty()),
        ];
        if let Some((flag, _)) = given.iter().find(|(_, g)| *g) {
            return Err(user(format!("{flag}: only with --executor slurm")));
        }
        return Ok(None);
    }
    if args.slurm_max_tasks == Some(0) {
        return Err(user("--slurm-max-tasks: must be at least 1"));
    }
    if args.slurm_units_per_task == Some(0) {
        return Err(user("--slurm-units-per-task: must be at least 1"));
    }
    if args.slurm_retries > 100 {
        return Err(user(format!(
            "--slurm-retries {}: out of range; allowed: 0 ..= 100",
            args.slurm_retries
        )));
    }
    if !(0.05..=600.0).contains(&args.slurm_poll) {
        return Err(user(format!(
            "--slurm-poll {}: out of range; allowed: 0.05 ..= 600 seconds",
            args.slurm_poll
        )));
    }
    let exe = std::env::current_exe()
        .and_then(std::fs::canonicalize)
        .context("--executor slurm: finding this binary's path")?;
    let mut o = SlurmOptions::new(exe);
    o.partition = args.slurm_partition.clone();
    o.max_tasks = args.slurm_max_tasks;
    o.units_per_task = args.slurm_units_per_task;
    o.extra_args = args.slurm_arg.clone();
    o.retries = args.slurm_retries;
    o.poll = Duration::from_secs_f64(args.slurm_poll);
    Ok(Some(o))
}

/// Prints the Slurm executor's events (stdout; periodic progress on stderr when no bar shows).
struct SlurmLog {
    quiet: bool,
    label: String,
    last_progress: Mutex<Option<Instant>>,
}

impl SlurmObserver for SlurmLog {
    fn submitted(&self, stage: &str, s: &Submission) {
        if !self.quiet {
            outln!(
                "{}{stage}: submitted Slurm job {} ({} tasks, {} units{}); script {}",
                self.label,
                s.job_id,
                s.tasks.len(),
                s.units,
                if s.attempt > 0 { ", resubmission" } else { "" },
                s.script.display()
            );
        }
    }
    fn adopted(&self, stage: &str, s: &Submission) {
        if !self.quiet {
            outln!(
                "{}{stage}: Slurm job {} of an earlier run is still queued or running: waiting for it",
                self.label, s.job_id
            );
        }
    }
    fn progress(&self, stage: &str, job: &str, done: usize, total: usize, running: usize) {
        if self.quiet || std::io::stderr().is_terminal() {
            return;
        }
        let mut last = self.last_progress.lock().expect("progress");
        if last.is_some_and(|t| t.elapsed() < Duration::from_secs(10)) {
            return;
        }
        *last = Some(Instant::now());
        errln!(
            "{}{stage}: {done}/{total} units stored, {running} tasks of job {job} running",
            self.label
        );
    }
    fn job_ended(&self, stage: &str, job: &str, missing: usize, failed: &[TaskEnd]) {
        let tasks: Vec<String> = failed
            .iter()
            .map(|t| format!("{job}_{} {}", t.task, t.state))
            .collect();
        errln!(
            "warning: {}{stage}: Slurm job {job} ended with {missing} units not stored{}",
            self.label,
            if tasks.is_empty() {
                String::new()
            } else {
                format!(" (tasks {})", tasks.join(", "))
            }
        );
    }
}

/// One sweep point's plan (or the aggregates).
struct Part {
    label: String,
    labels: BTreeMap<String, Value>,
    plan: Plan,
    seed: u64,
    config: Value,
}

fn user(e: impl std::fmt::Display) -> anyhow::Error {
    UserError(e.to_string()).into()
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    // Phase 1: everything the user typed, validated without touching the store.
    if args.jobs == Some(0) {
        return Err(user("--jobs: must be at least 1"));
    }
    let registry = crate::stages::registry();
    let path = resolve_target_path(&args.target);
    let target = spec::load_target(&path, &args.set).map_err(user)?;
    let mut parts = Vec::new();
    let mut point_plans = Vec::new();
    let n_points = target.points.len();
    for (i, p) in target.points.iter().enumerate() {
        let plan = plan::plan_pipeline(&p.pipeline, &registry).map_err(user)?;
        let label = if n_points == 1 {
            String::new()
        } else {
            let l: Vec<String> = p.labels.iter().map(|(k, v)| format!("{k}={v}")).collect();
            format!("[p{i} {}] ", l.join(" "))
        };
        point_plans.push((p.labels.clone(), plan.clone()));
        parts.push(Part {
            label,
            labels: p.labels.clone(),
            plan,
            seed: p.pipeline.seed,
            config: p.pipeline.doc.clone(),
        });
    }
    let agg = plan::plan_aggregates(
        &target.aggregates,
        &point_plans,
        target.base_seed,
        &registry,
    )
    .map_err(user)?;
    let all_names: Vec<String> = parts[0]
        .plan
        .stages
        .iter()
        .chain(&agg.stages)
        .map(|s| s.name.clone())
        .collect();
    let mut agg_part = (!agg.stages.is_empty()).then(|| Part {
        label: "[aggregate] ".into(),
        labels: BTreeMap::from([("aggregate".to_string(), Value::Bool(true))]),
        plan: agg,
        seed: target.base_seed,
        config: serde_json::json!({"aggregate": target.aggregates.iter().map(|a| (a.name.clone(), serde_json::json!({"kind": a.kind, "params": a.params, "inputs": a.inputs}))).collect::<BTreeMap<_, _>>()}),
    });
    if let Some(u) = &args.until {
        if parts[0].plan.get(u).is_some() {
            for p in &mut parts {
                p.plan = p.plan.until(u).expect("stage exists in every point");
            }
            agg_part = None;
        } else if let Some(a) = agg_part.as_mut().filter(|a| a.plan.get(u).is_some()) {
            a.plan.stages.retain(|s| &s.name == u);
        } else {
            return Err(user(format!(
                "--until {u}: no such stage (stages: {})",
                all_names.join(", ")
            )));
        }
    }
    for f in &args.force {
        if !all_names.contains(f) {
            return Err(user(format!(
                "--force {f}: no such stage (stages: {})",
                all_names.join(", ")
            )));
        }
    }
    let store = Store::new(&args.store);
    let (prev_runs, _) = runs::read_runs(&store);
    let slurm_opts = slurm_options(&args)?;
    if args.dry_run {
        print_plan(&store, &parts, agg_part.as_ref(), &prev_runs, &args.force);
        return Ok(ExitCode::SUCCESS);
    }
    if slurm_opts.is_some() {
        for prog in ["sbatch", "squeue"] {
            if !on_path(prog) {
                return Err(user(format!(
                    "--executor slurm: `{prog}` is not on PATH (run on a Slurm login node, or use --executor local)"
                )));
            }
        }
    }

    // Phase 2: run.
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let opts = ExecOptions {
        jobs,
        keep_going: args.keep_going,
    };
    let bars = Arc::new(Bars::new(args.quiet));
    let obs: Arc<dyn Observer> = bars.clone();
    let group = runs::new_run_id();
    let n_parts = parts.len() + usize::from(agg_part.is_some());
    let mut failed = false;
    let mut slurm_rejected = false;
    let mut all = parts;
    all.extend(agg_part);
    // Every run of this invocation is recorded before anything runs, so that a concurrent
    // `gc` keeps all the artifacts it will use.
    let mut recs = Vec::new();
    for (i, part) in all.iter().enumerate() {
        let run_id = if n_parts == 1 {
            group.clone()
        } else if part.labels.contains_key("aggregate") {
            format!("{group}-agg")
        } else {
            format!("{group}-p{i}")
        };
        let rec = RunRecord {
            schema: RUN_SCHEMA,
            run_id: run_id.clone(),
            group: group.clone(),
            started: now_rfc3339(),
            finished: None,
            status: RunStatus::Running,
            pipeline: target.pipeline_file.display().to_string(),
            experiment: target
                .experiment_file
                .as_ref()
                .map(|p| p.display().to_string()),
            overrides: target.overrides.clone(),
            sweep_point: part.labels.clone(),
            seed: part.seed,
            config: part.config.clone(),
            duration_s: 0.0,
            stages: part
                .plan
                .stages
                .iter()
                .map(|s| StageRun {
                    name: s.name.clone(),
                    kind: s.material.kind.clone(),
                    key: s.key.clone(),
                    material: s.material.clone(),
                    status: "pending".into(),
                    duration_s: 0.0,
                    units_total: 0,
                    units_computed: 0,
                    metrics: Default::default(),
                })
                .collect(),
            error: None,
            tool_version: TOOL_VERSION.into(),
            pid: std::process::id(),
        };
        runs::write_run(&store, &rec).context("recording the run")?;
        recs.push(rec);
    }
    for (part, mut rec) in all.iter().zip(recs) {
        let run_id = rec.run_id.clone();
        if failed {
            // An earlier sweep point failed: later points and aggregates do not run.
            rec.status = RunStatus::Failed;
            rec.finished = Some(now_rfc3339());
            rec.error = Some("not run: an earlier sweep point failed".into());
            for s in &mut rec.stages {
                s.status = "skipped".into();
            }
            runs::write_run(&store, &rec).context("recording the run")?;
            continue;
        }
        rec.started = now_rfc3339();
        let t0 = Instant::now();
        for (j, ps) in part.plan.stages.iter().enumerate() {
            if failed {
                rec.stages[j].status = "skipped".into();
                continue;
            }
            bars.set_prefix(&format!("{}{}", part.label, ps.name));
            let force = args.force.contains(&ps.name);
            let out = match &slurm_opts {
                None => executor::run_stage(&store, ps, force, &opts, &obs),
                Some(so) => {
                    let log = SlurmLog {
                        quiet: args.quiet,
                        label: part.label.clone(),
                        last_progress: Mutex::new(None),
                    };
                    let r = slurm::run_stage(&store, ps, force, &opts, so, &obs, &log);
                    slurm_rejected |= r.rejected;
                    r.outcome
                }
            };
            let sr = &mut rec.stages[j];
            sr.status = out.status.as_str().into();
            sr.duration_s = out.duration_s;
            sr.units_total = out.units_total as u64;
            sr.units_computed = out.units_computed as u64;
            sr.metrics = out.metrics.clone();
            if !args.quiet {
                outln!("{}", stage_line(&part.label, ps, &out));
            }
            if out.status == StageStatus::Failed {
                failed = true;
                rec.error = out.error.clone();
                errln!(
                    "error: {}{}: {}",
                    part.label,
                    ps.name,
                    out.error.as_deref().unwrap_or("failed")
                );
            }
        }
        rec.duration_s = t0.elapsed().as_secs_f64();
        rec.finished = Some(now_rfc3339());
        rec.status = if failed {
            RunStatus::Failed
        } else {
            RunStatus::Ok
        };
        let file = runs::write_run(&store, &rec).context("recording the run")?;
        if !args.quiet {
            let count = |s: &str| rec.stages.iter().filter(|x| x.status == s).count();
            outln!(
                "{}run {run_id} {}: {} computed, {} cached, {} failed, {} skipped in {:.2} s; record {}",
                part.label,
                rec.status.as_str(),
                count("computed"),
                count("cached"),
                count("failed"),
                count("skipped"),
                rec.duration_s,
                file.display()
            );
        }
        if !failed && !args.no_report {
            match super::report::after_run(&store, &rec) {
                Some(Ok(md)) if !args.quiet => outln!("{}report {}", part.label, md.display()),
                Some(Err(e)) => errln!("warning: {e:#}"),
                _ => {}
            }
        }
    }
    Ok(if slurm_rejected {
        ExitCode::from(super::EXIT_USAGE)
    } else if failed {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

fn stage_line(label: &str, ps: &plan::PlannedStage, out: &StageOutcome) -> String {
    let mut s = format!(
        "{label}{} ({} {}): ",
        ps.name,
        ps.material.kind,
        ps.key.short()
    );
    match out.status {
        StageStatus::Cached => s.push_str("cached"),
        StageStatus::Computed => s.push_str(&format!(
            "computed {} of {} units ({} reused) in {:.2} s",
            out.units_computed, out.units_total, out.units_reused, out.duration_s
        )),
        StageStatus::Failed => s.push_str(&format!(
            "FAILED after computing {} of {} units",
            out.units_computed, out.units_total
        )),
    }
    if !out.repaired.is_empty() {
        s.push_str(&format!(" (repaired: {})", out.repaired.join("; ")));
    }
    for (k, v) in &out.metrics {
        s.push_str(&format!("\n{label}    {k} = {v}"));
    }
    s
}

fn print_plan(
    store: &Store,
    parts: &[Part],
    agg: Option<&Part>,
    prev: &[RunRecord],
    force: &[String],
) {
    outln!("plan (store {}):", store.root().display());
    for part in parts.iter().chain(agg) {
        for ps in &part.plan.stages {
            let st = executor::plan_status(store, ps);
            let why = |partial: bool| {
                let r = explain(last_material(prev, &ps.name), &ps.material);
                if !r.is_empty() {
                    r.join("; ")
                } else if partial {
                    "resumes an interrupted run (same config as the last recorded run)".to_string()
                } else {
                    "not in the store (same config as the last recorded run; removed?)".to_string()
                }
            };
            let status = if force.contains(&ps.name) {
                "to run: forced".to_string()
            } else {
                match st {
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
            outln!(
                "  {}{} ({} {}): {status}",
                part.label,
                ps.name,
                ps.material.kind,
                ps.key.short()
            );
        }
    }
}

/// `waiting: STAGE: unit 3 is held by pid 12 on host h, held for 4.0 s, last heartbeat 0.5 s
/// ago (and 2 more); ...`: who holds the units a stage waits for.
pub(crate) fn waiting_line(stage: &str, holders: &[crate::pipeline::claim::ClaimHolder]) -> String {
    let unit = |h: &crate::pipeline::claim::ClaimHolder| {
        h.path
            .file_stem()
            .and_then(|s| s.to_str())
            .and_then(|s| s.parse::<usize>().ok())
            .map_or("a unit".to_string(), |u| format!("unit {u}"))
    };
    let first = &holders[0];
    format!(
        "waiting: {stage}: {} is being computed by {}{}; a claim without a heartbeat for {:.0} s is taken over",
        unit(first),
        first,
        if holders.len() > 1 {
            format!(" (and {} more unit(s) held by other processes)", holders.len() - 1)
        } else {
            String::new()
        },
        crate::pipeline::claim::stale_after().as_secs_f64()
    )
}

/// Progress bars on stderr (hidden when stderr is not a terminal or with --quiet).
struct Bars {
    quiet: bool,
    prefix: Mutex<String>,
    bar: Mutex<Option<ProgressBar>>,
    ticks: AtomicU64,
}

impl Bars {
    fn new(quiet: bool) -> Self {
        Bars {
            quiet,
            prefix: Mutex::new(String::new()),
            bar: Mutex::new(None),
            ticks: AtomicU64::new(0),
        }
    }
    fn set_prefix(&self, p: &str) {
        *self.prefix.lock().expect("prefix") = p.to_string();
    }
    fn bar(&self) -> Option<ProgressBar> {
        self.bar.lock().expect("bar").clone()
    }
}

impl Observer for Bars {
    fn stage_start(&self, _stage: &str, total: usize, done: usize) {
        if self.quiet || !std::io::stderr().is_terminal() {
            return;
        }
        let pb = ProgressBar::with_draw_target(Some(total as u64), ProgressDrawTarget::stderr());
        pb.set_style(
            ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} units {msg} ETA {eta}")
                .expect("template")
                .progress_chars("=> "),
        );
        pb.set_prefix(self.prefix.lock().expect("prefix").clone());
        pb.set_position(done as u64);
        pb.reset_eta();
        self.ticks.store(0, Ordering::Relaxed);
        *self.bar.lock().expect("bar") = Some(pb);
    }
    fn unit_done(&self, _stage: &str, _unit: usize) {
        if let Some(b) = self.bar() {
            b.inc(1);
        }
    }
    fn tick(&self, _stage: &str, n: u64) {
        let t = self.ticks.fetch_add(n, Ordering::Relaxed) + n;
        if let Some(b) = self.bar() {
            if t % 64 < n {
                b.set_message(format!("({t} steps)"));
            }
        }
    }
    fn waiting(&self, _stage: &str, n: usize) {
        if let Some(b) = self.bar() {
            b.set_message(format!(
                "(waiting for {n} units another process is computing)"
            ));
        }
    }
    fn waiting_for(&self, stage: &str, holders: &[crate::pipeline::claim::ClaimHolder]) {
        if self.quiet {
            return;
        }
        let line = waiting_line(stage, holders);
        match self.bar() {
            Some(b) => b.println(line),
            None => errln!("{line}"),
        }
    }
    fn warn(&self, stage: &str, message: &str) {
        let line = format!("warning: {stage}: {message}");
        match self.bar() {
            Some(b) => b.println(line),
            None => errln!("{line}"),
        }
    }
    fn stage_end(&self, _stage: &str, _outcome: &StageOutcome) {
        if let Some(b) = self.bar.lock().expect("bar").take() {
            b.finish_and_clear();
        }
    }
}
