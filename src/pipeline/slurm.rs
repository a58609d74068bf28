//! Runs a planned stage's work units as a Slurm job array, so that a sweep can outgrow one
//! machine while its artifacts stay byte-identical to a local run's.
//!
//! The submitting process prepares the stage (`stage.json`), writes an sbatch array script
//! into `<entry>/slurm/` (kept for inspection, with the tasks' logs), submits it, and watches
//! the store's unit directories for progress and `squeue` for the job's end. Each array task
//! runs `<exe> work --store S --stage-key K --units RANGES` (the [`super::executor::work`]
//! primitive) on its slice of the units. Units missing once the job has ended (failed or
//! cancelled tasks) are resubmitted, up to a retry limit. The artifact is then finalised by
//! [`super::executor::run_stage`], the very code path of a local run, which finds every unit
//! stored and merges them in unit order.
//!
//! The store must be on a file system that every node sees at the same path. Correctness
//! never depends on Slurm: a unit's result is deterministic and written atomically, and claims
//! keep concurrent workers from duplicating work.
use std::collections::BTreeSet;
use std::fs;
use std::io::{self, Write};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::executor::{self, ExecError, ExecOptions, Observer, StageOutcome};
use super::invocation::Executor;
use super::plan::PlannedStage;
use super::status::StageStatus;
use super::store::{self, StoreError};
use super::time::now_rfc3339;

/// Slurm's default `MaxArraySize` is 1001: arrays stay at or below this many tasks.
pub const MAX_ARRAY_TASKS: usize = 1000;

/// How long `squeue` may keep failing before the stage is given up (units are kept).
const QUERY_GIVE_UP: Duration = Duration::from_secs(120);
/// Consecutive failed (or unparseable) `squeue` answers after which a wait gives up.
pub const MAX_QUERY_FAILURES: u32 = 10;
/// Default timeout of one `sbatch` or `squeue` call.
pub const COMMAND_TIMEOUT: Duration = Duration::from_secs(60);

/// Settings of the Slurm executor.
#[derive(Clone, Debug)]
pub struct SlurmOptions {
    /// The binary the array tasks run (`<exe> work ...`); absolute, on the shared file system.
    pub exe: PathBuf,
    /// `--partition` (default: the cluster's default partition).
    pub partition: Option<String>,
    /// At most this many array tasks run at once (`--array=0-M%N`; default: no limit).
    pub max_tasks: Option<usize>,
    /// Units per array task (default: 1, or more so that an array has at most
    /// [`MAX_ARRAY_TASKS`] tasks).
    pub units_per_task: Option<usize>,
    /// Extra sbatch arguments, verbatim (e.g. `--time=01:00:00`, `--cpus-per-task=4`).
    pub extra_args: Vec<String>,
    /// Resubmissions of units still missing after a job ended (default 2).
    pub retries: u32,
    /// Interval between progress checks (store scan + `squeue`).
    pub poll: Duration,
    /// The `sbatch` program.
    pub sbatch: PathBuf,
    /// The `squeue` program.
    pub squeue: PathBuf,
    /// Timeout of one `sbatch` or `squeue` call (a hung command is killed).
    pub command_timeout: Duration,
}

impl SlurmOptions {
    /// Defaults for the binary `exe`.
    pub fn new(exe: PathBuf) -> Self {
        SlurmOptions {
            exe,
            partition: None,
            max_tasks: None,
            units_per_task: None,
            extra_args: Vec::new(),
            retries: 2,
            poll: Duration::from_secs(2),
            sbatch: "sbatch".into(),
            squeue: "squeue".into(),
            command_timeout: COMMAND_TIMEOUT,
        }
    }
}

/// Errors of the Slurm executor.
#[derive(Debug, thiserror::Error)]
pub enum SlurmError {
    /// A Slurm command could not be started.
    #[error("cannot run `{program}`: {source} (--executor slurm needs Slurm's client commands sbatch and squeue on PATH)")]
    NotFound {
        /// The program.
        program: String,
        /// Why.
        source: io::Error,
    },
    /// sbatch refused the job.
    #[error("sbatch rejected the job: {0}")]
    Rejected(String),
    /// squeue kept failing.
    #[error("squeue failed: {0}")]
    Query(String),
    /// A Slurm command did not finish in time (it was killed).
    #[error("`{program}` did not answer within {secs:.1} s (killed)")]
    Timeout {
        /// The program.
        program: String,
        /// The timeout.
        secs: f64,
    },
    /// A path that would be written into the array script has a control character (a newline
    /// would end the `#SBATCH` line and run the rest as a command in every task).
    #[error("{what} {value:?} contains a control character (newline, tab, ...); it cannot go into a Slurm array script: use a path without one")]
    Hostile {
        /// What the value is.
        what: &'static str,
        /// The value.
        value: String,
    },
    /// Store failure.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Engine failure (e.g. an input is not complete).
    #[error(transparent)]
    Exec(#[from] ExecError),
    /// Units still missing after every retry.
    #[error("{missing} unit(s) still missing after {submissions} submission(s) (jobs {jobs}){detail}; the finished units are kept: rerun the same command to resume")]
    Incomplete {
        /// Missing units.
        missing: usize,
        /// Submissions made.
        submissions: usize,
        /// Their job ids.
        jobs: String,
        /// Failed tasks and the last error of their logs.
        detail: String,
    },
}

/// One submitted array job, as recorded in `<entry>/slurm/submissions.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Submission {
    /// 0 for the first submission, then 1, 2, ... for resubmissions.
    pub attempt: u32,
    /// Slurm's job id.
    pub job_id: String,
    /// The units of each array task (task i computes `tasks[i]`, e.g. `0..4,9..10`).
    pub tasks: Vec<String>,
    /// Number of units submitted.
    pub units: usize,
    /// The sbatch script.
    pub script: PathBuf,
    /// The sbatch command line.
    pub command: Vec<String>,
    /// RFC 3339 UTC time of submission.
    pub submitted: String,
}

/// The end state of one array task (from `squeue -t all`).
#[derive(Clone, Debug, PartialEq)]
pub struct TaskEnd {
    /// Array task id.
    pub task: usize,
    /// Slurm's state name (COMPLETED, FAILED, CANCELLED, TIMEOUT, ...).
    pub state: String,
}

/// Receives Slurm-specific events (the CLI prints them; the engine never prints).
pub trait SlurmObserver: Send + Sync {
    /// A job was submitted.
    fn submitted(&self, _stage: &str, _s: &Submission) {}
    /// A job of an earlier invocation for this stage is still queued or running: waiting for it.
    fn adopted(&self, _stage: &str, _s: &Submission) {}
    /// Periodic progress: units stored, total, tasks running and tasks pending.
    fn progress(&self, _stage: &str, _job: &str, _done: usize, _total: usize, _run: usize) {}
    /// A job ended with `missing` units not stored; `failed` lists its tasks that did not
    /// complete.
    fn job_ended(&self, _stage: &str, _job: &str, _missing: usize, _failed: &[TaskEnd]) {}
}

/// An observer that ignores everything.
#[derive(Debug, Default)]
pub struct SilentSlurm;
impl SlurmObserver for SilentSlurm {}

/// The result of [`run_stage`].
#[derive(Clone, Debug)]
pub struct SlurmStageOutcome {
    /// As for a local run (`units_computed` counts the units the array tasks stored).
    pub outcome: StageOutcome,
    /// Jobs submitted.
    pub jobs: Vec<String>,
    /// True if sbatch rejected a job or could not be run (bad Slurm options or environment).
    pub rejected: bool,
}

/// Formats unit ranges as `0..4,9..10` (what `work --units` reads).
pub fn format_ranges(ranges: &[Range<usize>]) -> String {
    ranges
        .iter()
        .map(|r| format!("{}..{}", r.start, r.end))
        .collect::<Vec<_>>()
        .join(",")
}

/// Parses `A..B` (B excluded), `A..=B` or `N`, comma-separated, e.g. `0..4,9`. Each range must
/// be non-empty.
pub fn parse_ranges(s: &str) -> Result<Vec<Range<usize>>, String> {
    let num = |t: &str| {
        t.trim()
            .parse::<usize>()
            .map_err(|_| format!("`{t}` is not a unit number"))
    };
    let mut out = Vec::new();
    for part in s.split(',') {
        let part = part.trim();
        let r = if let Some((a, b)) = part.split_once("..=") {
            num(a)?..num(b)?.saturating_add(1)
        } else if let Some((a, b)) = part.split_once("..") {
            num(a)?..num(b)?
        } else {
            let n = num(part)?;
            n..n + 1
        };
        if r.start >= r.end {
            return Err(format!(
                "`{part}` is empty; write A..B with A < B (B excluded), A..=B or N"
            ));
        }
        out.push(r);
    }
    Ok(out)
}

/// Splits `pending` units (sorted) into array tasks of at most `per_task` units each, every
/// task as compact ranges.
pub fn task_slices(pending: &[usize], per_task: usize) -> Vec<Vec<Range<usize>>> {
    pending
        .chunks(per_task.max(1))
        .map(|chunk| {
            let mut ranges: Vec<Range<usize>> = Vec::new();
            for &u in chunk {
                match ranges.last_mut() {
                    Some(r) if r.end == u => r.end += 1,
                    _ => ranges.push(u..u + 1),
                }
            }
            ranges
        })
        .collect()
}

/// Units per task: the option, or the smallest count that keeps the array within
/// [`MAX_ARRAY_TASKS`].
fn units_per_task(opt: Option<usize>, pending: usize) -> usize {
    opt.unwrap_or_else(|| pending.div_ceil(MAX_ARRAY_TASKS))
        .max(1)
}

/// Quotes `s` for a POSIX shell.
fn sh_quote(s: &str) -> String {
    if !s.is_empty()
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"/._-+=:,@%".contains(&b))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// What an array script needs.
#[derive(Clone, Debug)]
pub struct ScriptSpec<'a> {
    /// Stage name (job name `NAME-<stage>`).
    pub stage: &'a str,
    /// Stage kind (comment only).
    pub kind: &'a str,
    /// Stage key.
    pub key: &'a str,
    /// Absolute store root.
    pub store: &'a Path,
    /// Absolute `<entry>/slurm` directory (working directory and logs).
    pub slurm_dir: &'a Path,
    /// The binary tasks run.
    pub exe: &'a Path,
    /// Units of each task.
    pub tasks: &'a [Vec<Range<usize>>],
    /// `%N` throttle.
    pub max_tasks: Option<usize>,
    /// `--partition`.
    pub partition: Option<&'a str>,
}

/// The sbatch array script: task `i` computes the units `tasks[i]`. Safe to resubmit by hand
/// (`sbatch array.sh`): stored units are skipped.
pub fn array_script(s: &ScriptSpec) -> String {
    let last = s.tasks.len().saturating_sub(1);
    let throttle = s.max_tasks.map_or(String::new(), |n| format!("%{n}"));
    let dir = s.slurm_dir.display().to_string();
    let mut t = String::new();
    t.push_str("#!/bin/bash\n");
    t.push_str(&format!(
        "# Generated by {}: the work units of stage `{}` (kind {}, key {}) as a Slurm job\n\
         # array. Task i computes the units UNITS[i] into the store; units already stored are\n\
         # skipped, so a task (or this whole script: `sbatch array.sh`) can be rerun safely.\n",
        super::identity::current().name,
        s.stage,
        s.kind,
        s.key
    ));
    t.push_str(&format!(
        "#SBATCH --job-name={}\n",
        sh_quote(&format!("{}-{}", super::identity::current().name, s.stage))
    ));
    t.push_str(&format!("#SBATCH --array=0-{last}{throttle}\n"));
    t.push_str(&format!("#SBATCH --chdir={}\n", sh_quote(&dir)));
    t.push_str(&format!(
        "#SBATCH --output={}\n",
        sh_quote(&format!("{dir}/logs/%A_%a.out"))
    ));
    if let Some(p) = s.partition {
        t.push_str(&format!("#SBATCH --partition={}\n", sh_quote(p)));
    }
    t.push_str("set -euo pipefail\nUNITS=(\n");
    for task in s.tasks {
        t.push_str(&format!("  {}\n", format_ranges(task)));
    }
    t.push_str(")\n");
    t.push_str(&format!(
        "exec {} work --store {} --stage-key {} \\\n    --units \"${{UNITS[${{SLURM_ARRAY_TASK_ID:?run this script with sbatch}}]}}\" \\\n    --jobs \"${{SLURM_CPUS_PER_TASK:-1}}\"\n",
        sh_quote(&s.exe.display().to_string()),
        sh_quote(&s.store.display().to_string()),
        s.key
    ));
    t
}

/// Units whose directory is in place under `<entry>/units/` (unit directories are renamed
/// into place whole, so presence means finished; checksums are verified at finalisation).
fn stored_units(entry: &Path, n: usize) -> BTreeSet<usize> {
    let Ok(rd) = fs::read_dir(entry.join("units")) else {
        return BTreeSet::new();
    };
    rd.filter_map(Result::ok)
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            (name.len() == 6 && name.bytes().all(|b| b.is_ascii_digit()))
                .then(|| name.parse::<usize>().ok())
                .flatten()
        })
        .filter(|&u| u < n)
        .collect()
}

fn spawn_err(program: &Path) -> impl FnOnce(io::Error) -> SlurmError + '_ {
    move |source| SlurmError::NotFound {
        program: program.display().to_string(),
        source,
    }
}

/// Runs `program args` with a timeout: its output, or [`SlurmError::Timeout`] after killing it.
fn run_bounded(
    program: &Path,
    args: &[String],
    timeout: Duration,
) -> Result<std::process::Output, SlurmError> {
    use std::io::Read;
    use std::process::Stdio;
    let mut child = Command::new(program)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(spawn_err(program))?;
    let pipe = |r: Option<Box<dyn Read + Send>>| {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            if let Some(r) = r {
                let _ = r.take(1 << 20).read_to_end(&mut buf);
            }
            let _ = tx.send(buf);
        });
        rx
    };
    let out_rx = pipe(
        child
            .stdout
            .take()
            .map(|r| Box::new(r) as Box<dyn Read + Send>),
    );
    let err_rx = pipe(
        child
            .stderr
            .take()
            .map(|r| Box::new(r) as Box<dyn Read + Send>),
    );
    let start = Instant::now();
    let status = loop {
        match child.try_wait() {
            Ok(Some(st)) => break st,
            Ok(None) if start.elapsed() >= timeout => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(SlurmError::Timeout {
                    program: program.display().to_string(),
                    secs: timeout.as_secs_f64(),
                });
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(10)),
            Err(e) => return Err(spawn_err(program)(e)),
        }
    };
    // A grandchild that keeps a pipe open must not hang us either.
    let left = timeout
        .saturating_sub(start.elapsed())
        .max(Duration::from_millis(100));
    Ok(std::process::Output {
        status,
        stdout: out_rx.recv_timeout(left).unwrap_or_default(),
        stderr: err_rx.recv_timeout(left).unwrap_or_default(),
    })
}

/// Refuses a value for the array script that has a control character.
pub fn check_script_value(what: &'static str, value: &str) -> Result<(), SlurmError> {
    if value.chars().any(char::is_control) {
        return Err(SlurmError::Hostile {
            what,
            value: value.to_string(),
        });
    }
    Ok(())
}

/// Submits `script`; returns the job id and the command line.
fn submit(o: &SlurmOptions, script: &Path) -> Result<(String, Vec<String>), SlurmError> {
    let mut args = vec!["--parsable".to_string()];
    args.extend(o.extra_args.iter().cloned());
    args.push(script.display().to_string());
    let out = run_bounded(&o.sbatch, &args, o.command_timeout)?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let job = stdout.trim().split(';').next().unwrap_or("").to_string();
    if !out.status.success() || job.is_empty() || !job.bytes().all(|b| b.is_ascii_digit()) {
        let err = String::from_utf8_lossy(&out.stderr).trim().to_string();
        return Err(SlurmError::Rejected(if err.is_empty() {
            format!("{} (stdout: {:?})", out.status, stdout.trim())
        } else {
            err
        }));
    }
    let mut cmd = vec![o.sbatch.display().to_string()];
    cmd.extend(args);
    Ok((job, cmd))
}

/// `Some((running, pending))` task counts while the job is queued or running; `None` once it
/// has left the queue.
fn job_active(
    o: &SlurmOptions,
    job: &str,
    timeout: Duration,
) -> Result<Option<(usize, usize)>, SlurmError> {
    let args: Vec<String> = ["-h", "-j", job, "-o", "%T"].map(String::from).to_vec();
    let out = run_bounded(&o.squeue, &args, timeout)?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        if stderr.contains("Invalid job id") {
            return Ok(None); // purged from the controller: long ended
        }
        return Err(SlurmError::Query(stderr.trim().to_string()));
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let states: Vec<&str> = stdout
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    if states.is_empty() {
        return Ok(None);
    }
    // A job state is an upper-case word (RUNNING, PENDING, COMPLETING, ...).
    if let Some(bad) = states
        .iter()
        .find(|s| s.len() > 32 || !s.bytes().all(|b| b.is_ascii_uppercase() || b == b'_'))
    {
        return Err(SlurmError::Query(format!(
            "unparseable output {:?} (expected one job state per line)",
            bad.chars().take(80).collect::<String>()
        )));
    }
    let running = states.iter().filter(|s| **s == "RUNNING").count();
    Ok(Some((running, states.len() - running)))
}

/// Tasks of an ended job that did not complete (best effort: empty if Slurm forgot the job).
fn failed_tasks(o: &SlurmOptions, job: &str) -> Vec<TaskEnd> {
    let args: Vec<String> = ["-h", "-t", "all", "-j", job, "-o", "%K %T"]
        .map(String::from)
        .to_vec();
    let Ok(out) = run_bounded(&o.squeue, &args, o.command_timeout) else {
        return Vec::new();
    };
    let mut v: Vec<TaskEnd> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| {
            let (k, st) = l.trim().split_once(' ')?;
            let task = k.parse().ok()?;
            (st != "COMPLETED").then(|| TaskEnd {
                task,
                state: st.trim().to_string(),
            })
        })
        .collect();
    v.sort_by_key(|t| t.task);
    v
}

/// The first (most specific) `error:` line of task `task`'s log of job `job`.
fn first_error(slurm_dir: &Path, job: &str, task: usize) -> Option<String> {
    let log = fs::read_to_string(slurm_dir.join("logs").join(format!("{job}_{task}.out"))).ok()?;
    log.lines()
        .find(|l| l.starts_with("error:"))
        .map(str::to_string)
}

fn read_submissions(slurm_dir: &Path) -> Vec<Submission> {
    fs::read_to_string(slurm_dir.join("submissions.jsonl"))
        .map(|t| {
            t.lines()
                .filter_map(|l| serde_json::from_str(l).ok())
                .collect()
        })
        .unwrap_or_default()
}

fn append_submission(slurm_dir: &Path, s: &Submission) -> Result<(), StoreError> {
    let path = slurm_dir.join("submissions.jsonl");
    let mut line = serde_json::to_string(s).expect("json");
    line.push('\n');
    fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .and_then(|mut f| f.write_all(line.as_bytes()))
        .map_err(|source| StoreError::Io { path, source })
}

/// The state shared by the waits of one stage.
struct Watch<'a> {
    o: &'a SlurmOptions,
    ps: &'a PlannedStage,
    entry: &'a Path,
    n: usize,
    stored: BTreeSet<usize>,
    obs: &'a Arc<dyn Observer>,
    ev: &'a dyn SlurmObserver,
}

impl Watch<'_> {
    /// Rescans the store, reporting newly stored units.
    fn rescan(&mut self) {
        let now = stored_units(self.entry, self.n);
        for &u in now.difference(&self.stored) {
            self.obs.unit_done(&self.ps.name, u);
        }
        self.stored = now;
    }
    fn missing(&self) -> Vec<usize> {
        (0..self.n).filter(|u| !self.stored.contains(u)).collect()
    }
    /// Waits until `job` has left the queue or every unit is stored.
    fn wait(&mut self, job: &str) -> Result<(), SlurmError> {
        let mut failing_since: Option<Instant> = None;
        let mut failures = 0u32;
        loop {
            // Query first, then scan: units stored before the job ended are then all seen. A
            // query that fails, hangs or answers garbage is retried; after
            // [`MAX_QUERY_FAILURES`] in a row, or [`QUERY_GIVE_UP`] of failing (a hard
            // deadline: no call outlives it), the wait gives up.
            let timeout = match failing_since {
                Some(t) => self
                    .o
                    .command_timeout
                    .min(QUERY_GIVE_UP.saturating_sub(t.elapsed()))
                    .max(Duration::from_millis(50)),
                None => self.o.command_timeout,
            };
            let active = match job_active(self.o, job, timeout) {
                Ok(a) => {
                    failing_since = None;
                    failures = 0;
                    a
                }
                Err(e @ (SlurmError::Query(_) | SlurmError::Timeout { .. })) => {
                    let t = *failing_since.get_or_insert_with(Instant::now);
                    failures += 1;
                    if failures >= MAX_QUERY_FAILURES || t.elapsed() >= QUERY_GIVE_UP {
                        return Err(SlurmError::Query(format!(
                            "{e}; gave up after {failures} failed queries in {:.1} s",
                            t.elapsed().as_secs_f64()
                        )));
                    }
                    Some((0, 0))
                }
                Err(e) => return Err(e),
            };
            self.rescan();
            if self.stored.len() == self.n {
                return Ok(());
            }
            let Some((running, _pending)) = active else {
                return Ok(());
            };
            self.ev
                .progress(&self.ps.name, job, self.stored.len(), self.n, running);
            self.obs.waiting(&self.ps.name, self.n - self.stored.len());
            std::thread::sleep(self.o.poll);
        }
    }
}

/// Runs one planned stage on Slurm: cached if complete (nothing submitted); else prepares it,
/// submits its missing units as a job array (resubmitting units of failed tasks up to
/// `retries` times), and finalises exactly as a local run does. `force` first deletes the entry.
pub fn run_stage(
    store: &store::Store,
    ps: &PlannedStage,
    force: bool,
    opts: &ExecOptions,
    o: &SlurmOptions,
    obs: &Arc<dyn Observer>,
    ev: &dyn SlurmObserver,
) -> SlurmStageOutcome {
    let t0 = Instant::now();
    let mut res = SlurmStageOutcome {
        outcome: StageOutcome::not_run(),
        jobs: Vec::new(),
        rejected: false,
    };
    if let Err(e) = run_inner(store, ps, force, opts, o, obs, ev, &mut res) {
        res.rejected = matches!(
            e,
            SlurmError::Rejected(_) | SlurmError::NotFound { .. } | SlurmError::Hostile { .. }
        );
        res.outcome.status = StageStatus::Failed;
        res.outcome.error = Some(format!("stage `{}`: {e}", ps.name));
    }
    res.outcome.duration_s = t0.elapsed().as_secs_f64();
    obs.stage_end(&ps.name, &res.outcome);
    res
}

/// Each stage's units as a Slurm job array ([`run_stage`]), for [`Invocation::execute`].
///
/// [`Invocation::execute`]: super::invocation::Invocation::execute
pub struct SlurmExecutor {
    /// Threads per array task and failure policy.
    pub options: ExecOptions,
    /// Partition, retries, polling, extra sbatch arguments.
    pub slurm: SlurmOptions,
    /// Progress events.
    pub observer: Arc<dyn Observer>,
    /// Slurm events; stage names arrive prefixed with the sweep point's label.
    pub events: Arc<dyn SlurmObserver>,
    rejected: AtomicBool,
}

impl std::fmt::Debug for SlurmExecutor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SlurmExecutor")
            .field("options", &self.options)
            .field("slurm", &self.slurm)
            .finish_non_exhaustive()
    }
}

impl SlurmExecutor {
    /// An executor with these settings.
    pub fn new(
        options: ExecOptions,
        slurm: SlurmOptions,
        observer: Arc<dyn Observer>,
        events: Arc<dyn SlurmObserver>,
    ) -> Self {
        SlurmExecutor {
            options,
            slurm,
            observer,
            events,
            rejected: AtomicBool::new(false),
        }
    }
    /// Whether sbatch rejected a job or could not be run (bad Slurm options or environment).
    pub fn rejected(&self) -> bool {
        self.rejected.load(Ordering::Relaxed)
    }
}

impl Executor for SlurmExecutor {
    fn run_stage(
        &self,
        store: &store::Store,
        ps: &PlannedStage,
        force: bool,
        label: &str,
    ) -> StageOutcome {
        let ev = Labelled(label, self.events.as_ref());
        let r = run_stage(
            store,
            ps,
            force,
            &self.options,
            &self.slurm,
            &self.observer,
            &ev,
        );
        if r.rejected {
            self.rejected.store(true, Ordering::Relaxed);
        }
        r.outcome
    }
}

/// Prefixes stage names with a sweep point's label.
struct Labelled<'a>(&'a str, &'a dyn SlurmObserver);
impl SlurmObserver for Labelled<'_> {
    fn submitted(&self, stage: &str, s: &Submission) {
        self.1.submitted(&format!("{}{stage}", self.0), s)
    }
    fn adopted(&self, stage: &str, s: &Submission) {
        self.1.adopted(&format!("{}{stage}", self.0), s)
    }
    fn progress(&self, stage: &str, job: &str, done: usize, total: usize, run: usize) {
        self.1
            .progress(&format!("{}{stage}", self.0), job, done, total, run)
    }
    fn job_ended(&self, stage: &str, job: &str, missing: usize, failed: &[TaskEnd]) {
        self.1
            .job_ended(&format!("{}{stage}", self.0), job, missing, failed)
    }
}

/// Forwards everything but the stage's start and end (which [`run_stage`] reports itself).
struct Inner(Arc<dyn Observer>);
impl Observer for Inner {
    fn unit_done(&self, stage: &str, unit: usize) {
        self.0.unit_done(stage, unit)
    }
    fn tick(&self, stage: &str, n: u64) {
        self.0.tick(stage, n)
    }
    fn waiting(&self, stage: &str, n: usize) {
        self.0.waiting(stage, n)
    }
    fn warn(&self, stage: &str, message: &str) {
        self.0.warn(stage, message)
    }
}

#[allow(clippy::too_many_arguments)]
fn run_inner(
    store: &store::Store,
    ps: &PlannedStage,
    force: bool,
    opts: &ExecOptions,
    o: &SlurmOptions,
    obs: &Arc<dyn Observer>,
    ev: &dyn SlurmObserver,
    res: &mut SlurmStageOutcome,
) -> Result<(), SlurmError> {
    let out = &mut res.outcome;
    let entry = store.entry_dir(&ps.name, &ps.key);
    if executor::reuse_complete(store, ps, force, obs, out)? {
        return Ok(());
    }
    let (_ctx, n) = executor::prepare(store, ps, obs)?;
    out.units_total = n;
    // Tasks run on other nodes: every path they see must be absolute.
    let entry = fs::canonicalize(&entry).map_err(|source| StoreError::Io {
        path: entry.clone(),
        source,
    })?;
    let root = fs::canonicalize(store.root()).map_err(|source| StoreError::Io {
        path: store.root().to_path_buf(),
        source,
    })?;
    let slurm_dir = entry.join("slurm");
    fs::create_dir_all(slurm_dir.join("logs")).map_err(|source| StoreError::Io {
        path: slurm_dir.join("logs"),
        source,
    })?;
    let mut w = Watch {
        o,
        ps,
        entry: &entry,
        n,
        stored: stored_units(&entry, n),
        obs,
        ev,
    };
    let stored0 = w.stored.len();
    obs.stage_start(&ps.name, n, stored0);

    // A job of an earlier invocation (e.g. killed while waiting) may still be running.
    let earlier = read_submissions(&slurm_dir);
    let attempt0 = earlier.last().map_or(0, |s| s.attempt + 1);
    if let Some(last) = earlier.last() {
        if w.stored.len() < n && job_active(o, &last.job_id, o.command_timeout)?.is_some() {
            ev.adopted(&ps.name, last);
            res.jobs.push(last.job_id.clone());
            w.wait(&last.job_id)?;
        }
    }
    let mut submissions = 0;
    let mut last_failed: Vec<(String, TaskEnd)> = Vec::new();
    loop {
        w.rescan();
        let missing = w.missing();
        if missing.is_empty() {
            break;
        }
        if submissions > o.retries as usize {
            return Err(incomplete(
                &slurm_dir,
                missing.len(),
                submissions,
                &res.jobs,
                &last_failed,
            ));
        }
        let attempt = attempt0 + submissions as u32;
        let sub = submit_array(o, ps, &root, &slurm_dir, attempt, &missing)?;
        let job = sub.job_id.clone();
        ev.submitted(&ps.name, &sub);
        res.jobs.push(job.clone());
        submissions += 1;
        w.wait(&job)?;
        let still = w.missing().len();
        if still > 0 {
            let failed = failed_tasks(o, &job);
            ev.job_ended(&ps.name, &job, still, &failed);
            last_failed = failed.into_iter().map(|t| (job.clone(), t)).collect();
        }
    }
    // Every unit is stored: finalise through the local code path (which verifies each unit,
    // recomputes here any found corrupt, and merges in unit order).
    let inner: Arc<dyn Observer> = Arc::new(Inner(obs.clone()));
    let local = executor::run_stage(store, ps, false, opts, &inner);
    out.status = local.status;
    out.error = local.error;
    out.metrics = local.metrics;
    out.repaired.extend(local.repaired);
    out.units_computed = (n - stored0) + local.units_computed;
    out.units_reused = n - out.units_computed.min(n);
    Ok(())
}

/// The error after the last allowed submission left units missing: the failed tasks of the
/// last job, each with the first error line of its log.
fn incomplete(
    slurm_dir: &Path,
    missing: usize,
    submissions: usize,
    jobs: &[String],
    last_failed: &[(String, TaskEnd)],
) -> SlurmError {
    let detail = if last_failed.is_empty() {
        String::new()
    } else {
        let tasks: Vec<String> = last_failed
            .iter()
            .map(|(job, t)| {
                let err =
                    first_error(slurm_dir, job, t.task).map_or(String::new(), |e| format!(": {e}"));
                format!("{job}_{} {}{err}", t.task, t.state)
            })
            .collect();
        format!("; tasks that did not complete: {}", tasks.join("; "))
    };
    SlurmError::Incomplete {
        missing,
        submissions,
        jobs: jobs.join(", "),
        detail: format!("{detail}; logs in {}", slurm_dir.join("logs").display()),
    }
}

/// Writes the array script for the `missing` units (`array.sh`, then `array-N.sh` for
/// resubmission N), submits it and records the submission.
fn submit_array(
    o: &SlurmOptions,
    ps: &PlannedStage,
    root: &Path,
    slurm_dir: &Path,
    attempt: u32,
    missing: &[usize],
) -> Result<Submission, SlurmError> {
    let per = units_per_task(o.units_per_task, missing.len());
    let tasks = task_slices(missing, per);
    let script = slurm_dir.join(if attempt == 0 {
        "array.sh".to_string()
    } else {
        format!("array-{attempt}.sh")
    });
    for (what, v) in [
        ("the store path", root.display().to_string()),
        (
            "the stage's Slurm directory",
            slurm_dir.display().to_string(),
        ),
        ("the binary's path", o.exe.display().to_string()),
        ("the stage name", ps.name.clone()),
        ("--slurm-partition", o.partition.clone().unwrap_or_default()),
    ] {
        check_script_value(what, &v)?;
    }
    let text = array_script(&ScriptSpec {
        stage: &ps.name,
        kind: &ps.material.kind,
        key: ps.key.as_str(),
        store: root,
        slurm_dir,
        exe: &o.exe,
        tasks: &tasks,
        max_tasks: o.max_tasks,
        partition: o.partition.as_deref(),
    });
    store::write_atomic(&script, text.as_bytes())?;
    let (job, command) = submit(o, &script)?;
    let sub = Submission {
        attempt,
        job_id: job,
        tasks: tasks.iter().map(|t| format_ranges(t)).collect(),
        units: missing.len(),
        script,
        command,
        submitted: now_rfc3339(),
    };
    append_submission(slurm_dir, &sub)?;
    Ok(sub)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_round_trip_and_bad_ranges_are_refused() {
        assert_eq!(parse_ranges("0..4,9..10").unwrap(), vec![0..4, 9..10]);
        assert_eq!(parse_ranges("3").unwrap(), vec![3..4]);
        assert_eq!(parse_ranges("2..=5").unwrap(), vec![2..6]);
        assert_eq!(format_ranges(&[0..4, 9..10]), "0..4,9..10");
        assert!(parse_ranges("4..4").unwrap_err().contains("empty"));
        assert!(parse_ranges("5..2").is_err());
        assert!(parse_ranges("a..3").unwrap_err().contains("`a`"));
        assert!(parse_ranges("").is_err());
    }

    #[test]
    fn slices_cover_every_pending_unit_once_in_tasks_of_at_most_k() {
        let pending = [0, 1, 2, 5, 6, 9];
        let t = task_slices(&pending, 4);
        assert_eq!(t, vec![vec![0..3, 5..6], vec![6..7, 9..10]]);
        let flat: Vec<usize> = task_slices(&pending, 1)
            .iter()
            .flat_map(|r| r.iter().flat_map(|r| r.clone()))
            .collect();
        assert_eq!(flat, pending);
        assert_eq!(units_per_task(None, 10), 1);
        assert_eq!(units_per_task(None, 2500), 3);
        assert!(task_slices(&(0..2500).collect::<Vec<_>>(), 3).len() <= MAX_ARRAY_TASKS);
        assert_eq!(units_per_task(Some(7), 3), 7);
    }

    /// The script, run by bash with a fake task id and `echo` as the binary, passes task i its
    /// own units and the store path intact (spaces and quotes included).
    #[test]
    fn the_array_script_gives_each_task_its_units() {
        let d = tempfile::tempdir().unwrap();
        let store = d.path().join("my store's");
        let slurm_dir = store.join("s/k/slurm");
        let tasks = vec![vec![0..2], vec![2..3, 7..8]];
        let text = array_script(&ScriptSpec {
            stage: "s",
            kind: "toy",
            key: "abc",
            store: &store,
            slurm_dir: &slurm_dir,
            exe: Path::new("/bin/echo"),
            tasks: &tasks,
            max_tasks: Some(3),
            partition: Some("debug"),
        });
        assert!(text.contains("#SBATCH --array=0-1%3\n"), "{text}");
        assert!(text.contains("#SBATCH --partition=debug\n"), "{text}");
        let script = d.path().join("array.sh");
        fs::write(&script, &text).unwrap();
        let run = |task: &str| {
            let o = Command::new("bash")
                .arg(&script)
                .env("SLURM_ARRAY_TASK_ID", task)
                .env("SLURM_CPUS_PER_TASK", "3")
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            String::from_utf8_lossy(&o.stdout).trim().to_string()
        };
        let want = |u: &str| {
            format!(
                "work --store {} --stage-key abc --units {u} --jobs 3",
                store.display()
            )
        };
        assert_eq!(run("0"), want("0..2"));
        assert_eq!(run("1"), want("2..3,7..8"));
        let o = Command::new("bash")
            .arg(&script)
            .env_remove("SLURM_ARRAY_TASK_ID")
            .output()
            .unwrap();
        assert!(!o.status.success());
    }

    #[test]
    fn shell_quoting_survives_quotes() {
        assert_eq!(sh_quote("/a/b-c.d"), "/a/b-c.d");
        assert_eq!(sh_quote("it's"), r"'it'\''s'");
        assert_eq!(sh_quote(""), "''");
    }
}
