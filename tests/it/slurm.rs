//! `mpcbo work` and `mpcbo run --executor slurm` through the real binary.
//!
//! The `work` tests and the error paths of the Slurm executor need no Slurm (fake `sbatch` and
//! `squeue` scripts on PATH) and always run. The tests against a real Slurm are `#[ignore]`d:
//! `.ci/slurm-tests` starts a single-node Slurm on localhost and runs them with `--ignored`.
use std::fs;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use super::common::{parquet, text, Proj};

/// The real-Slurm tests run one at a time (they share the cluster's few CPUs).
static SLURM: Mutex<()> = Mutex::new(());

fn assert_same_parquet(a: &Path, b: &Path) {
    let (pa, pb) = (parquet(a), parquet(b));
    assert!(pa.len() >= 2, "no artifacts in {}", a.display());
    assert_eq!(
        pa.keys().collect::<Vec<_>>(),
        pb.keys().collect::<Vec<_>>(),
        "different Parquet files"
    );
    for (k, v) in &pa {
        assert!(v == &pb[k], "{k} differs between the two stores");
    }
}

/// The only entry directory of `stage`.
fn entry(store: &Path, stage: &str) -> PathBuf {
    let mut v: Vec<PathBuf> = fs::read_dir(store.join(stage))
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path())
        .collect();
    assert_eq!(v.len(), 1, "{v:?}");
    v.pop().unwrap()
}

/// The key of the only entry of `stage`.
fn key(store: &Path, stage: &str) -> String {
    entry(store, stage)
        .file_name()
        .unwrap()
        .to_string_lossy()
        .to_string()
}

fn on_path(program: &str) -> bool {
    std::env::var_os("PATH")
        .is_some_and(|p| std::env::split_paths(&p).any(|d| d.join(program).is_file()))
}

/// The real-Slurm tests are `#[ignore]`d; run with `--ignored` they need `sbatch` on PATH.
fn require_slurm() {
    assert!(
        on_path("sbatch"),
        "sbatch is not on PATH: .ci/slurm-tests starts a local Slurm first"
    );
}

const SAMPLE6: &str = "seed: 3\nstages:\n  sample:\n    kind: toy_sample\n    params: {units: 6, rows: 20}\n  square:\n    kind: toy_map\n    inputs: {source: sample}\n    params: {scale: 2.0, units: 3}\n";

/// A directory with fake `sbatch` (prints job id 42, or fails with `sbatch_fail`) and `squeue`
/// (the job has always ended) scripts.
fn fake_slurm(p: &Proj, sbatch_fail: Option<&str>) -> String {
    let bin = p.path().join("fakebin");
    fs::create_dir_all(&bin).unwrap();
    let sbatch = match sbatch_fail {
        None => "#!/bin/sh\necho \"$@\" >> \"$(dirname \"$0\")/sbatch.log\"\necho 42\n".to_string(),
        Some(msg) => format!("#!/bin/sh\necho '{msg}' >&2\nexit 1\n"),
    };
    for (name, body) in [
        ("sbatch", sbatch.as_str()),
        ("squeue", "#!/bin/sh\nexit 0\n"),
    ] {
        let f = bin.join(name);
        fs::write(&f, body).unwrap();
        Command::new("chmod").arg("+x").arg(&f).status().unwrap();
    }
    format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    )
}

/// Plans `sample` (stage.json) without computing it: a Slurm run whose fake job never computes
/// anything fails after its one submission, keeping the planned stage.
fn planned_by_a_fake_slurm_run(p: &Proj) -> String {
    p.write("pipelines/p.yaml", SAMPLE6);
    let path = fake_slurm(p, None);
    let o = p
        .cmd(&[
            "run",
            "p",
            "--executor",
            "slurm",
            "--slurm-retries",
            "0",
            "--slurm-poll",
            "0.05",
            "--slurm-arg",
            "--time=5",
        ])
        .env("PATH", &path)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", text(&o.stderr));
    let err = text(&o.stderr);
    assert!(
        err.contains("6 unit(s) still missing after 1 submission(s) (jobs 42)")
            && err.contains("rerun the same command to resume"),
        "{err}"
    );
    let store = p.path().join("artifacts");
    let e = entry(&store, "sample");
    assert!(e.join("stage.json").exists());
    let script = fs::read_to_string(e.join("slurm/array.sh")).unwrap();
    assert!(script.contains("#SBATCH --array=0-5\n"), "{script}");
    let log = fs::read_to_string(p.path().join("fakebin/sbatch.log")).unwrap();
    assert!(
        log.starts_with("--parsable --time=5 /") && log.trim_end().ends_with("/slurm/array.sh"),
        "{log}"
    );
    key(&store, "sample")
}

#[test]
fn work_alone_two_concurrent_workers_fill_the_store_and_bad_input_exits_2() {
    let p = Proj::new();
    let k = planned_by_a_fake_slurm_run(&p);
    // Bad input: unknown key, key that is not hex, range beyond the stage's units, empty range.
    for (args, want) in [
        (
            vec!["--stage-key", &"f".repeat(64)],
            "no planned stage with key",
        ),
        (vec!["--stage-key", "xyz"], "64 lowercase hex digits"),
        (
            vec!["--stage-key", &k, "--units", "3..9"],
            "has 6 units; allowed: A..B with 0 <= A < B <= 6",
        ),
        (
            vec!["--stage-key", &k, "--units", "4..2"],
            "`4..2` is empty",
        ),
    ] {
        let mut a = vec!["work"];
        a.extend(args.iter().copied());
        let o = p.cmd(&a).output().unwrap();
        assert_eq!(o.status.code(), Some(2), "{a:?}: {}", text(&o.stderr));
        assert!(text(&o.stderr).contains(want), "{a:?}: {}", text(&o.stderr));
    }
    assert!(!entry(&p.path().join("artifacts"), "sample")
        .join("units/000000")
        .exists());

    // Two workers on the same range at once: each unit is computed once, by one of them.
    let spawn = || {
        p.cmd(&[
            "work",
            "--stage-key",
            &k[..16],
            "--units",
            "0..6",
            "-j",
            "1",
        ])
        .env("MPCBO_TOY_UNIT_SLEEP_MS", "150")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
    };
    let (a, b) = (spawn(), spawn());
    let computed = |o: Output| -> usize {
        assert!(o.status.success(), "{}", text(&o.stderr));
        let s = text(&o.stdout);
        s.split("units 0..6: ")
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no summary in {s}"))
    };
    let (ca, cb) = (
        computed(a.wait_with_output().unwrap()),
        computed(b.wait_with_output().unwrap()),
    );
    assert_eq!(
        ca + cb,
        6,
        "units computed twice or not at all: {ca} + {cb}"
    );
    // Re-running skips everything.
    let again = p.ok(&["work", "--stage-key", &k, "--units", "0..=5"]);
    assert!(
        again.contains("0 computed, 6 already stored, 0 failed"),
        "{again}"
    );

    // A local run then finalises with nothing to compute, byte-identical to a plain run.
    let out = p.ok(&["run", "p"]);
    assert!(
        out.contains("sample (toy_sample") && out.contains("computed 0 of 6 units (6 reused)"),
        "{out}"
    );
    let r = Proj::new();
    r.write("pipelines/p.yaml", SAMPLE6);
    r.ok(&["run", "p", "-q"]);
    assert_same_parquet(&p.path().join("artifacts"), &r.path().join("artifacts"));
}

#[test]
fn work_computes_only_the_given_ranges_and_a_failing_unit_exits_1() {
    let p = Proj::new();
    let k = planned_by_a_fake_slurm_run(&p);
    let o = p
        .cmd(&["work", "--stage-key", &k, "--units", "0..2,4"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        text(&o.stdout).contains("units 0..2,4..5: 3 computed"),
        "{}",
        text(&o.stdout)
    );
    let e = entry(&p.path().join("artifacts"), "sample");
    for u in ["000000", "000001", "000004"] {
        assert!(e.join("units").join(u).join("unit.json").exists(), "{u}");
    }
    assert!(!e.join("units/000002").exists());

    // A stage whose unit fails: exit 1, the other units are stored.
    let f = Proj::new();
    f.write(
        "pipelines/p.yaml",
        "seed: 3\nstages:\n  sample:\n    kind: toy_sample\n    params: {units: 4, rows: 5, fail_unit: 1}\n",
    );
    let path = fake_slurm(&f, None);
    let o = f
        .cmd(&[
            "run",
            "p",
            "--executor",
            "slurm",
            "--slurm-retries",
            "0",
            "--slurm-poll",
            "0.05",
        ])
        .env("PATH", &path)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let fk = key(&f.path().join("artifacts"), "sample");
    let o = f
        .cmd(&["work", "--stage-key", &fk, "--keep-going", "-j", "1"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("unit 1: unit 1 failed on purpose"),
        "{}",
        text(&o.stderr)
    );
    assert!(text(&o.stdout).contains("3 computed, 0 already stored, 1 failed"));
}

#[test]
fn slurm_errors_are_clear_and_exit_2_without_losing_work() {
    let p = Proj::new();
    p.write("pipelines/p.yaml", SAMPLE6);
    // No sbatch on PATH (an empty directory as PATH): refused before anything runs.
    let empty = p.path().join("empty");
    fs::create_dir_all(&empty).unwrap();
    let o = p
        .cmd(&["run", "p", "--executor", "slurm"])
        .env("PATH", &empty)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(
        text(&o.stderr).contains("--executor slurm: `sbatch` is not on PATH"),
        "{}",
        text(&o.stderr)
    );
    assert!(!p.path().join("artifacts/sample").exists());
    // Slurm flags without the Slurm executor, and out-of-range flags.
    for (args, want) in [
        (
            vec!["--slurm-partition", "x"],
            "--slurm-partition: only with --executor slurm",
        ),
        (
            vec!["--executor", "slurm", "--slurm-units-per-task", "0"],
            "--slurm-units-per-task: must be at least 1",
        ),
        (
            vec!["--executor", "slurm", "--slurm-max-tasks", "0"],
            "--slurm-max-tasks: must be at least 1",
        ),
    ] {
        let mut a = vec!["run", "p"];
        a.extend(args);
        let o = p.cmd(&a).output().unwrap();
        assert_eq!(o.status.code(), Some(2), "{a:?}");
        assert!(text(&o.stderr).contains(want), "{a:?}: {}", text(&o.stderr));
    }
    // sbatch rejects the job: its message is shown, exit 2, units computed earlier are kept.
    let k = planned_by_a_fake_slurm_run(&p);
    p.ok(&["work", "--stage-key", &k, "--units", "0..3"]);
    let path = fake_slurm(
        &p,
        Some("sbatch: error: Batch job submission failed: Invalid partition name specified"),
    );
    let o = p
        .cmd(&[
            "run",
            "p",
            "--executor",
            "slurm",
            "--slurm-partition",
            "nope",
        ])
        .env("PATH", &path)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("sbatch rejected the job: sbatch: error: Batch job submission failed: Invalid partition name specified"),
        "{}",
        text(&o.stderr)
    );
    let e = entry(&p.path().join("artifacts"), "sample");
    assert!(fs::read_to_string(e.join("slurm/array-1.sh"))
        .unwrap()
        .contains("#SBATCH --partition=nope"));
    for u in 0..3 {
        assert!(e.join(format!("units/{u:06}/unit.json")).exists());
    }
}

// ---------------------------------------------------------------- real Slurm

const CHAIN: &str = "seed: 11\nstages:\n  sample:\n    kind: toy_sample\n    params: {units: 6, rows: 40}\n  square:\n    kind: toy_map\n    inputs: {source: sample}\n    params: {scale: 2.0, units: 3}\n  shift:\n    kind: toy_map\n    inputs: {source: square}\n    params: {offset: 1.5, units: 2}\n";

const FAST_POLL: [&str; 4] = ["--executor", "slurm", "--slurm-poll", "0.2"];

fn submissions(entry: &Path) -> usize {
    fs::read_to_string(entry.join("slurm/submissions.jsonl"))
        .map(|t| t.lines().count())
        .unwrap_or(0)
}

#[test]
#[ignore = "needs a real Slurm: .ci/slurm-tests runs it"]
fn slurm_run_matches_a_local_run_byte_for_byte_and_a_rerun_submits_nothing() {
    require_slurm();
    let _g = SLURM.lock().unwrap_or_else(|e| e.into_inner());
    let p = Proj::new();
    p.write("pipelines/chain.yaml", CHAIN);
    let t = Instant::now();
    let mut args = vec!["run", "chain", "--slurm-units-per-task", "2"];
    args.extend(FAST_POLL);
    let out = p.ok(&args);
    eprintln!(
        "slurm run of 3 toy stages: {:.1} s",
        t.elapsed().as_secs_f64()
    );
    for (stage, tasks, units) in [("sample", 3, 6), ("square", 2, 3), ("shift", 1, 2)] {
        assert!(
            out.contains(&format!("{stage}: submitted Slurm job"))
                && out.contains(&format!("({tasks} tasks, {units} units)")),
            "{out}"
        );
        let e = entry(&p.path().join("artifacts"), stage);
        assert_eq!(submissions(&e), 1);
        assert!(e.join("slurm/array.sh").exists());
        let logs = fs::read_dir(e.join("slurm/logs")).unwrap().count();
        assert_eq!(logs, tasks, "one log per array task");
    }
    let r = Proj::new();
    r.write("pipelines/chain.yaml", CHAIN);
    r.ok(&["run", "chain", "-q"]);
    assert_same_parquet(&p.path().join("artifacts"), &r.path().join("artifacts"));

    // The rerun is cached: nothing submitted.
    let out = p.ok(&args);
    assert!(!out.contains("submitted"), "{out}");
    assert_eq!(out.matches(": cached").count(), 3, "{out}");
    for stage in ["sample", "square", "shift"] {
        assert_eq!(submissions(&entry(&p.path().join("artifacts"), stage)), 1);
    }
}

#[test]
#[ignore = "needs a real Slurm: .ci/slurm-tests runs it"]
fn a_cancelled_array_task_is_resubmitted_and_the_artifacts_still_match() {
    require_slurm();
    let _g = SLURM.lock().unwrap_or_else(|e| e.into_inner());
    let p = Proj::new();
    p.write("pipelines/p.yaml", SAMPLE6);
    let mut args = vec!["run", "p"];
    args.extend(FAST_POLL);
    let mut child = p
        .cmd(&args)
        .env("MPCBO_TOY_UNIT_SLEEP_MS", "2000")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut seen = String::new();
    let job = loop {
        let mut line = String::new();
        assert!(
            stdout.read_line(&mut line).unwrap() > 0,
            "no submission: {seen}"
        );
        seen.push_str(&line);
        if let Some(rest) = line.split("submitted Slurm job ").nth(1) {
            break rest.split_whitespace().next().unwrap().to_string();
        }
    };
    // Cancel task 1 once it runs (its unit is then half done).
    let task = format!("{job}_1");
    let t = Instant::now();
    loop {
        let q = Command::new("squeue")
            .args(["-h", "-j", &task, "-o", "%T"])
            .output()
            .unwrap();
        if text(&q.stdout).trim() == "RUNNING" {
            break;
        }
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "task {task} never ran"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(300));
    assert!(Command::new("scancel")
        .arg(&task)
        .status()
        .unwrap()
        .success());
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stdout, &mut rest).unwrap();
    let o = child.wait_with_output().unwrap();
    let (out, err) = (seen + &rest, text(&o.stderr));
    assert!(o.status.success(), "{err}\n{out}");
    assert!(
        err.contains(&format!(
            "Slurm job {job} ended with 1 units not stored (tasks {job}_1 CANCELLED"
        )),
        "{err}"
    );
    assert!(out.contains("(1 tasks, 1 units, resubmission)"), "{out}");
    let e = entry(&p.path().join("artifacts"), "sample");
    assert_eq!(
        submissions(&e),
        2,
        "sample: first submission and one resubmission: {out}"
    );
    assert_eq!(
        submissions(&entry(&p.path().join("artifacts"), "square")),
        1
    );
    assert!(e.join("slurm/array-1.sh").exists());
    let r = Proj::new();
    r.write("pipelines/p.yaml", SAMPLE6);
    r.ok(&["run", "p", "-q"]);
    assert_same_parquet(&p.path().join("artifacts"), &r.path().join("artifacts"));
}

/// `--set`s that shrink pipelines/quick.yaml to a few seconds.
const TINY_QUICK: [&str; 12] = [
    "--set",
    "stages.bo.params.grid.n=2",
    "--set",
    "stages.initial_conditions.params.n=4",
    "--set",
    "stages.bo.params.bo.j_init=2",
    "--set",
    "stages.bo.params.bo.j_max=1",
    "--set",
    "stages.scenarios.params.n=20",
    "--set",
    "stages.evaluation.params.shard_size=10",
];

#[test]
#[ignore = "needs a real Slurm: .ci/slurm-tests runs it"]
fn a_tiny_quick_pipeline_on_slurm_matches_the_local_run() {
    require_slurm();
    let _g = SLURM.lock().unwrap_or_else(|e| e.into_inner());
    let quick = include_str!("../../pipelines/quick.yaml");
    let p = Proj::new();
    p.write("pipelines/quick.yaml", quick);
    let mut args = vec!["run", "quick", "--no-report"];
    args.extend(TINY_QUICK);
    args.extend(FAST_POLL);
    let t = Instant::now();
    let out = p.ok(&args);
    eprintln!(
        "slurm run of the tiny quick pipeline: {:.1} s",
        t.elapsed().as_secs_f64()
    );
    // one job per stage of the pipeline
    let stages = quick.matches("    kind: ").count();
    assert_eq!(out.matches("submitted Slurm job").count(), stages, "{out}");
    let r = Proj::new();
    r.write("pipelines/quick.yaml", quick);
    let mut args = vec!["run", "quick", "--no-report", "-q"];
    args.extend(TINY_QUICK);
    r.ok(&args);
    assert_same_parquet(&p.path().join("artifacts"), &r.path().join("artifacts"));
}

/// Units of `stage` stored so far.
fn stored(store: &Path, stage: &str) -> usize {
    fs::read_dir(entry(store, stage).join("units"))
        .map(|rd| {
            rd.filter_map(Result::ok)
                .filter(|u| u.path().join("unit.json").exists())
                .count()
        })
        .unwrap_or(0)
}

#[test]
#[ignore = "needs a real Slurm: .ci/slurm-tests runs it"]
fn after_the_run_and_its_job_are_killed_the_same_command_resumes_with_only_the_missing_units() {
    require_slurm();
    let _g = SLURM.lock().unwrap_or_else(|e| e.into_inner());
    let p = Proj::new();
    p.write("pipelines/p.yaml", SAMPLE6);
    let store = p.path().join("artifacts");
    let mut args = vec!["run", "p", "--slurm-max-tasks", "2"];
    args.extend(FAST_POLL);
    let spawn = || {
        p.cmd(&args)
            .env("MPCBO_TOY_UNIT_SLEEP_MS", "1500")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    // The first `mpcbo run` is killed once its job has stored a unit; the job goes on.
    let mut a = spawn();
    let mut out_a = BufReader::new(a.stdout.take().unwrap());
    let mut line = String::new();
    out_a.read_line(&mut line).unwrap();
    let job = line
        .split("submitted Slurm job ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .unwrap_or_else(|| panic!("no submission: {line}"))
        .to_string();
    let t = Instant::now();
    while stored(&store, "sample") == 0 {
        assert!(t.elapsed() < Duration::from_secs(30), "no unit stored");
        std::thread::sleep(Duration::from_millis(100));
    }
    a.kill().unwrap();
    a.wait().unwrap();
    // The same command again waits for that job instead of submitting a duplicate...
    let mut b = spawn();
    let mut out_b = BufReader::new(b.stdout.take().unwrap());
    let mut line = String::new();
    out_b.read_line(&mut line).unwrap();
    assert!(
        line.contains(&format!(
            "Slurm job {job} of an earlier run is still queued or running"
        )),
        "{line}"
    );
    // ... and when that job is cancelled, submits only the units still missing.
    assert!(Command::new("scancel")
        .arg(&job)
        .status()
        .unwrap()
        .success());
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut out_b, &mut rest).unwrap();
    let o = b.wait_with_output().unwrap();
    assert!(o.status.success(), "{}\n{rest}", text(&o.stderr));
    let resub = rest
        .lines()
        .find(|l| l.starts_with("sample: submitted Slurm job"))
        .unwrap_or_else(|| panic!("no resubmission: {rest}"));
    let units: usize = resub
        .split(" tasks, ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap();
    assert!((1..6).contains(&units), "{resub}");
    let done = rest
        .lines()
        .find(|l| l.starts_with("sample (toy_sample"))
        .unwrap();
    // The unit stored before the kill is reused; the finished stage counts all six.
    assert!(
        done.contains(" of 6 units (") && !done.contains("(0 reused)"),
        "{done}"
    );
    assert_eq!(submissions(&entry(&store, "sample")), 2);
    let r = Proj::new();
    r.write("pipelines/p.yaml", SAMPLE6);
    r.ok(&["run", "p", "-q"]);
    assert_same_parquet(&store, &r.path().join("artifacts"));
}

#[test]
#[ignore = "needs a real Slurm: .ci/slurm-tests runs it"]
fn a_unit_that_always_fails_fails_the_stage_after_the_retries_and_names_the_task_and_error() {
    require_slurm();
    let _g = SLURM.lock().unwrap_or_else(|e| e.into_inner());
    let p = Proj::new();
    p.write(
        "pipelines/p.yaml",
        "seed: 3\nstages:\n  sample:\n    kind: toy_sample\n    params: {units: 3, rows: 5, fail_unit: 1}\n",
    );
    let mut args = vec!["run", "p", "--slurm-retries", "1"];
    args.extend(FAST_POLL);
    let o = p.cmd(&args).output().unwrap();
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("1 unit(s) still missing after 2 submission(s)")
            && err
                .contains("_0 FAILED: error: sample unit 1: unit 1 failed on purpose (fail_unit)")
            && err.contains("rerun the same command to resume"),
        "{err}"
    );
    let store = p.path().join("artifacts");
    assert_eq!(stored(&store, "sample"), 2, "the other units are kept");
    assert_eq!(submissions(&entry(&store, "sample")), 2);
}
