//! The pipeline engine through the real binary, with the test-only `toy_*` stage kinds:
//! caching, selective reruns, exact resume after SIGKILL, thread-count independence,
//! corruption repair, concurrent runs, bad input, sweeps with aggregates, runs/diff/show/gc.
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use mpcbo::pipeline::store::read_parquet;
use mpcbo::pipeline::table::col_f64;

use super::common::{parquet, snapshot, text, Proj};

/// `stage (kind key): computed N of M units` -> N; `cached` -> 0.
fn computed(out: &str, stage: &str) -> usize {
    let line = out
        .lines()
        .find(|l| l.split_whitespace().next() == Some(stage) || l.contains(&format!("] {stage} (")))
        .unwrap_or_else(|| panic!("no line for {stage} in:\n{out}"));
    if line.contains(": cached") {
        return 0;
    }
    let after = line
        .split("computed ")
        .nth(1)
        .unwrap_or_else(|| panic!("{line}"));
    after.split_whitespace().next().unwrap().parse().unwrap()
}

/// Finished unit records of stage `stage` in the store.
fn done_units(store: &Path, stage: &str) -> usize {
    let Ok(keys) = fs::read_dir(store.join(stage)) else {
        return 0;
    };
    keys.filter_map(Result::ok)
        .map(|k| {
            fs::read_dir(k.path().join("units"))
                .map(|rd| {
                    rd.filter_map(Result::ok)
                        .filter(|u| !u.file_name().to_string_lossy().starts_with('.'))
                        .filter(|u| u.path().join("unit.json").exists())
                        .count()
                })
                .unwrap_or(0)
        })
        .sum()
}

/// The only artifact directory of `stage`.
fn entry(store: &Path, stage: &str) -> PathBuf {
    let mut v: Vec<PathBuf> = fs::read_dir(store.join(stage))
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path())
        .collect();
    assert_eq!(v.len(), 1, "{v:?}");
    v.pop().unwrap()
}

const CHAIN: &str = "seed: 11
stages:
  sample:
    kind: toy_sample
    params: {units: 6, rows: 40}
  square:
    kind: toy_map
    inputs: {source: sample}
    params: {scale: 2.0, units: 3}
  shift:
    kind: toy_map
    inputs: {source: square}
    params: {offset: 1.5, units: 2}
";

#[test]
fn reruns_are_cached_and_a_param_change_reruns_only_what_depends_on_it() {
    let p = Proj::new();
    p.write("pipelines/chain.yaml", CHAIN);
    let out = p.ok(&["run", "chain", "-q"]);
    assert!(out.is_empty(), "--quiet prints nothing: {out}");
    let out = p.ok(&["run", "pipelines/chain.yaml", "-j", "2"]);
    for s in ["sample", "square", "shift"] {
        assert_eq!(computed(&out, s), 0, "{out}");
        assert!(out.contains(&format!("{s} (")) && out.contains("cached"));
    }

    // The last stage's param: only it reruns. --dry-run says why and changes nothing.
    let before = snapshot(&p.path().join("artifacts"), None);
    let plan = p.ok(&[
        "run",
        "chain",
        "--dry-run",
        "--set",
        "stages.shift.params.offset=2.5",
    ]);
    assert!(
        plan.contains("sample (toy_sample") && plan.contains("cached"),
        "{plan}"
    );
    assert!(plan.contains("to run: params.offset: 1.5 -> 2.5"), "{plan}");
    assert_eq!(
        snapshot(&p.path().join("artifacts"), None),
        before,
        "--dry-run wrote to the store"
    );
    let out = p.ok(&["run", "chain", "--set", "stages.shift.params.offset=2.5"]);
    assert_eq!(
        (
            computed(&out, "sample"),
            computed(&out, "square"),
            computed(&out, "shift")
        ),
        (0, 0, 2),
        "{out}"
    );

    // Spelling a default changes nothing.
    let out = p.ok(&[
        "run",
        "chain",
        "--set",
        "stages.shift.params.scale=1.0",
        "--set",
        "stages.shift.params.offset=2.5",
    ]);
    assert_eq!(computed(&out, "shift"), 0, "{out}");

    // The first stage's param: everything reruns (the seed too, since toy_sample is random).
    let out = p.ok(&["run", "chain", "--set", "stages.sample.params.rows=41"]);
    assert_eq!(
        (
            computed(&out, "sample"),
            computed(&out, "square"),
            computed(&out, "shift")
        ),
        (6, 3, 2),
        "{out}"
    );
    let plan = p.ok(&["run", "chain", "--dry-run", "--set", "seed=12"]);
    assert!(plan.contains("seed 11 -> 12"), "{plan}");
    assert!(
        plan.contains("shift (toy_map") && plan.contains("input `source` changed"),
        "{plan}"
    );

    // --until runs only the named stage and its inputs; --force recomputes a cached stage.
    let out = p.ok(&["run", "chain", "--set", "seed=12", "--until", "square"]);
    assert_eq!(
        (computed(&out, "sample"), computed(&out, "square")),
        (6, 3),
        "{out}"
    );
    assert!(!out.contains("shift ("), "{out}");
    let out = p.ok(&["run", "chain", "--force", "square"]);
    assert_eq!(
        (
            computed(&out, "sample"),
            computed(&out, "square"),
            computed(&out, "shift")
        ),
        (0, 3, 0),
        "{out}"
    );
}

#[test]
fn sigkill_mid_stage_then_rerun_computes_only_missing_units_byte_identically_whatever_the_jobs() {
    let yaml = "seed: 5\nstages:\n  sample:\n    kind: toy_sample\n    params: {units: 12, rows: 30}\n  square:\n    kind: toy_map\n    inputs: {source: sample}\n    params: {units: 4}\n";
    // Reference: uninterrupted, one thread.
    let r = Proj::new();
    r.write("p.yaml", yaml);
    r.ok(&["run", "p.yaml", "-q", "-j", "1"]);
    let reference = parquet(&r.path().join("artifacts"));
    assert_eq!(
        reference.keys().filter(|k| k.contains("/units/")).count(),
        16
    );
    // Two threads, uninterrupted: byte-identical.
    let t = Proj::new();
    t.write("p.yaml", yaml);
    t.ok(&["run", "p.yaml", "-q", "-j", "2"]);
    assert_eq!(
        parquet(&t.path().join("artifacts")),
        reference,
        "--jobs 1 and --jobs 2 differ"
    );

    // Killed with SIGKILL in the middle of the 12-unit stage.
    let p = Proj::new();
    p.write("p.yaml", yaml);
    let mut child = p
        .cmd(&["run", "p.yaml", "-q", "-j", "2"])
        // slow units: the kill must land mid-stage even on a loaded CI machine
        .env("MPCBO_TOY_UNIT_SLEEP_MS", "300")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let store = p.path().join("artifacts");
    let t0 = Instant::now();
    while done_units(&store, "sample") < 4 {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "units never appeared"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let done = done_units(&store, "sample");
    assert!((4..12).contains(&done), "{done} units done when killed");
    assert!(!entry(&store, "sample").join("manifest.json").exists());
    let plan = p.ok(&["run", "p.yaml", "--dry-run"]);
    assert!(
        plan.contains(&format!(
            "partial ({done} of 12 units): resumes an interrupted run"
        )),
        "{plan}"
    );
    let runs = p.ok(&["runs"]);
    assert!(runs.contains("interrupted"), "{runs}");

    let out = p.ok(&["run", "p.yaml", "-j", "2"]);
    assert_eq!(computed(&out, "sample"), 12 - done, "{out}");
    assert_eq!(computed(&out, "square"), 4, "{out}");
    assert_eq!(
        parquet(&store),
        reference,
        "resumed artifacts differ from an uninterrupted run's"
    );
    // No claim is left behind.
    assert!(
        snapshot(&store, Some(".claim")).is_empty(),
        "claims left behind"
    );
}

#[test]
fn truncated_or_flipped_files_are_detected_and_recomputed() {
    let p = Proj::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml", "-q"]);
    let store = p.path().join("artifacts");
    let good = parquet(&store);

    // Truncate a final table: reported, rebuilt from the stored units.
    let f = entry(&store, "sample").join("points.parquet");
    let bytes = fs::read(&f).unwrap();
    fs::write(&f, &bytes[..bytes.len() / 2]).unwrap();
    let plan = p.ok(&["run", "p.yaml", "--dry-run"]);
    assert!(
        plan.contains("corrupt, will recompute") && plan.contains("truncated"),
        "{plan}"
    );
    let o = p.run(&["run", "p.yaml"]);
    assert!(o.status.success());
    let (out, err) = (text(&o.stdout), text(&o.stderr));
    assert!(
        err.contains("warning: sample: corrupt entry") && err.contains("truncated"),
        "{err}"
    );
    assert!(out.contains("repaired"), "{out}");
    assert_eq!(computed(&out, "square"), 0, "{out}");
    assert_eq!(parquet(&store), good);

    // Flip one byte in a unit file and in the final table of `square`: the unit is recomputed.
    let e = entry(&store, "square");
    for f in [
        e.join("units/000001/points.parquet"),
        e.join("points.parquet"),
    ] {
        let mut b = fs::read(&f).unwrap();
        let i = b.len() / 3;
        b[i] ^= 0x10;
        fs::write(&f, &b).unwrap();
    }
    let o = p.run(&["run", "p.yaml"]);
    let (out, err) = (text(&o.stdout), text(&o.stderr));
    assert!(o.status.success(), "{err}");
    assert!(err.contains("checksum"), "{err}");
    assert_eq!(computed(&out, "square"), 1, "{out}");
    assert_eq!(parquet(&store), good);
}

#[test]
fn two_concurrent_runs_share_the_work_and_leave_a_correct_store() {
    let yaml = "seed: 2\nstages:\n  sample:\n    kind: toy_sample\n    params: {units: 10, rows: 20}\n  square:\n    kind: toy_map\n    inputs: {source: sample}\n";
    let r = Proj::new();
    r.write("p.yaml", yaml);
    r.ok(&["run", "p.yaml", "-q"]);
    let reference = parquet(&r.path().join("artifacts"));

    let p = Proj::new();
    p.write("p.yaml", yaml);
    let spawn = || {
        p.cmd(&["run", "p.yaml", "-j", "2"])
            .env("MPCBO_TOY_UNIT_SLEEP_MS", "60")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, b) = (spawn(), spawn());
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    assert!(
        a.status.success() && b.status.success(),
        "{}\n{}",
        text(&a.stderr),
        text(&b.stderr)
    );
    let (oa, ob) = (text(&a.stdout), text(&b.stdout));
    assert_eq!(
        computed(&oa, "sample") + computed(&ob, "sample"),
        10,
        "claims should split the units:\n{oa}\n{ob}"
    );
    assert_eq!(parquet(&p.path().join("artifacts")), reference);
    let runs = p.ok(&["runs", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&runs).unwrap();
    assert_eq!(v.as_array().unwrap().len(), 2);
    assert!(v.as_array().unwrap().iter().all(|r| r["status"] == "ok"));
}

#[test]
fn bad_input_exits_2_names_file_line_and_key_and_leaves_the_store_untouched() {
    let p = Proj::new();
    p.write("good.yaml", CHAIN);
    p.ok(&["run", "good.yaml", "-q"]);
    let store = p.path().join("artifacts");
    let before = snapshot(&store, None);
    let runs_before = fs::read_dir(store.join("runs")).unwrap().count();
    let stage = |body: &str| format!("stages:\n  a:\n    kind: toy_sample\n{body}");
    let cases: Vec<(String, Vec<&str>, Vec<&str>)> = vec![
        (stage("    colour: red\n"), vec![], vec!["bad.yaml:4", "stages.a", "unknown field `colour`", "`kind`"]),
        (stage("    params: {units: many}\n"), vec![], vec!["bad.yaml", "stages.a.params.units", "invalid type"]),
        (stage("    params: {units: 0}\n"), vec![], vec!["stages.a.params.units", "out of range; allowed: 1 ..= 100000"]),
        (stage("    params: {rowz: 3}\n"), vec![], vec!["stages.a.params.rowz", "unknown field `rowz`"]),
        ("stages:\n  a:\n    kind: toy_nope\n".into(), vec![], vec!["stages.a.kind", "unknown stage kind `toy_nope`", "toy_sample"]),
        (stage("  b:\n    kind: toy_map\n    inputs: {source: zz}\n"), vec![], vec!["stages.b.inputs.source", "no stage `zz` (stages: a, b)"]),
        (stage("  b:\n    kind: toy_map\n"), vec![], vec!["stages.b.inputs", "needs inputs [source]"]),
        (
            "stages:\n  a: {kind: toy_map, inputs: {source: b}}\n  b: {kind: toy_map, inputs: {source: a}}\n".into(),
            vec![],
            vec!["bad.yaml", "cycle"],
        ),
        ("stages:\n  a: {kind: toy_sample\n  b: 1\n".into(), vec![], vec!["bad.yaml:"]),
        ("seed: -3\nstages:\n  a: {kind: toy_sample}\n".into(), vec![], vec!["bad.yaml:1", "seed"]),
        (stage(""), vec!["--set", "stages.zz.params.units=2"], vec!["--set stages.zz.params.units", "no stage `zz`"]),
        (stage(""), vec!["--set", "stages.a.params.units=[1"], vec!["--set", "not YAML"]),
        (stage(""), vec!["--set", "stages.a.params.units=-1"], vec!["stages.a.params.units", "invalid value"]),
        (stage(""), vec!["--until", "nope"], vec!["--until nope", "no such stage"]),
        (stage(""), vec!["--jobs", "0"], vec!["--jobs"]),
    ];
    for (yaml, extra, needles) in &cases {
        p.write("bad.yaml", yaml);
        let mut args = vec!["run", "bad.yaml"];
        args.extend(extra);
        let o = p.run(&args);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{yaml}\n{extra:?}\n{err}");
        for n in needles {
            assert!(err.contains(n), "missing `{n}` in: {err}\n(yaml: {yaml})");
        }
        assert!(!err.contains("panicked"), "{err}");
    }
    // A missing file and a bad experiment.
    let o = p.run(&["run", "missing.yaml"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("missing.yaml: cannot read"));
    p.write("e.yaml", "pipeline: good.yaml\nsweep: {seed: []}\n");
    let o = p.run(&["run", "e.yaml"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        text(&o.stderr).contains("e.yaml: sweep.seed: must be a non-empty list"),
        "{}",
        text(&o.stderr)
    );
    assert_eq!(
        snapshot(&store, None),
        before,
        "a rejected run touched the store"
    );
    assert_eq!(
        fs::read_dir(store.join("runs")).unwrap().count(),
        runs_before
    );
    // A fresh store directory is not even created.
    let o = p.run(&["run", "bad.yaml", "--store", "fresh", "--jobs", "0"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(!p.path().join("fresh").exists());
}

#[test]
fn a_failed_unit_fails_the_stage_but_keeps_the_finished_units() {
    let p = Proj::new();
    p.write("p.yaml", "stages:\n  s:\n    kind: toy_sample\n    params: {units: 6, rows: 5, fail_unit: 2}\n  m:\n    kind: toy_map\n    inputs: {source: s}\n");
    let o = p.run(&["run", "p.yaml", "-j", "2", "--keep-going"]);
    assert_eq!(o.status.code(), Some(1));
    let err = text(&o.stderr);
    assert!(
        err.contains("unit 2: unit 2 failed on purpose") && err.contains("5 finished units kept"),
        "{err}"
    );
    let store = p.path().join("artifacts");
    assert_eq!(done_units(&store, "s"), 5);
    assert!(
        !store.join("m").exists(),
        "the downstream stage must not run"
    );
    let runs: serde_json::Value = serde_json::from_str(&p.ok(&["runs", "--json"])).unwrap();
    let r = &runs[0];
    assert_eq!(r["status"], "failed");
    assert_eq!(r["stages"][1]["status"], "skipped");
    // The next run reuses the 5 units and only retries the failing one.
    let o = p.run(&["run", "p.yaml"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o.stdout).contains("FAILED after computing 0 of 6 units"),
        "{}",
        text(&o.stdout)
    );
}

#[test]
fn a_sweep_records_one_run_per_point_and_an_aggregate_sees_every_point() {
    let p = Proj::new();
    p.write("pipelines/p.yaml", "seed: 1\nstages:\n  sample:\n    kind: toy_sample\n    params: {units: 2, rows: 10}\n  square:\n    kind: toy_map\n    inputs: {source: sample}\n");
    p.write(
        "experiments/e.yaml",
        "pipeline: ../pipelines/p.yaml\nset: {stages.square.params.scale: 3.0}\nsweep:\n  seed: [1, 2, 3]\naggregate:\n  over_seeds:\n    kind: toy_aggregate\n    inputs: {each: square}\n",
    );
    let out = p.ok(&["run", "e"]);
    assert!(
        out.contains("[p2 seed=3] sample") && out.contains("[aggregate] over_seeds"),
        "{out}"
    );
    let runs: serde_json::Value = serde_json::from_str(&p.ok(&["runs", "--json"])).unwrap();
    let runs = runs.as_array().unwrap();
    assert_eq!(runs.len(), 4);
    assert!(runs.iter().all(|r| r["group"] == runs[0]["group"]));
    // The aggregate's rows are the per-point means of the three `square` artifacts, in order.
    let store = p.path().join("artifacts");
    let (summary, kv) = read_parquet(&entry(&store, "over_seeds").join("summary.parquet")).unwrap();
    assert_eq!(kv["mpcbo.key_columns"], "[\"point\"]");
    let means = col_f64(&summary, "mean").unwrap().values().to_vec();
    for (i, r) in runs[..3].iter().enumerate() {
        assert_eq!(r["sweep_point"]["seed"], i as u64 + 1);
        let key = r["stages"][1]["key"].as_str().unwrap();
        let (t, _) = read_parquet(&store.join("square").join(key).join("points.parquet")).unwrap();
        let x = col_f64(&t, "x").unwrap();
        let m = x.values().iter().sum::<f64>() / x.len() as f64;
        assert_eq!(means[i], m);
    }
    assert!(
        means[0] != means[1] && means[1] != means[2],
        "seeds must give different samples"
    );
    // Rerun: all cached, aggregate included.
    let out = p.ok(&["run", "e"]);
    assert_eq!(out.matches(": cached").count(), 7, "{out}");
}

#[test]
fn runs_diff_show_and_gc_read_the_store() {
    let p = Proj::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml", "-q"]);
    p.ok(&[
        "run",
        "p.yaml",
        "-q",
        "--set",
        "stages.shift.params.offset=2.0",
    ]);
    let runs: serde_json::Value = serde_json::from_str(&p.ok(&["runs", "--json"])).unwrap();
    let (a, b) = (
        runs[0]["run_id"].as_str().unwrap(),
        runs[1]["run_id"].as_str().unwrap(),
    );
    let listing = p.ok(&["runs"]);
    assert!(
        listing.contains(a) && listing.contains(b) && listing.contains("shift.mean_x"),
        "{listing}"
    );

    let d: serde_json::Value = serde_json::from_str(&p.ok(&["diff", a, b, "--json"])).unwrap();
    assert_eq!(d["stages"].as_array().unwrap().len(), 1);
    assert_eq!(d["stages"][0]["stage"], "shift");
    assert_eq!(d["same_stages"], serde_json::json!(["sample", "square"]));
    let t = &d["artifacts"][0]["tables"][0];
    assert_eq!(t["table"], "points");
    assert_eq!(t["key_columns"], serde_json::json!(["unit", "row"]));
    let x = t["columns"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["column"] == "x")
        .unwrap();
    // offset 1.5 -> 2.0 shifts every x by exactly 0.5 (up to rounding).
    assert_eq!(x["differing"], 240);
    assert!((x["max_abs"].as_f64().unwrap() - 0.5).abs() < 1e-12);
    let y = t["columns"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["column"] == "y")
        .unwrap();
    assert_eq!(y["differing"], 0);
    // Within tolerance, the tables agree; --exit-code says so.
    let human = p.ok(&["diff", a, b, "--atol", "0.51"]);
    assert!(
        human.contains("config.stages.shift.params.offset: 1.5 -> 2.0"),
        "{human}"
    );
    assert!(
        human.contains("table points: 240 rows in A, 240 in B (joined on unit, row)"),
        "{human}"
    );
    assert_eq!(p.run(&["diff", a, b, "--exit-code"]).status.code(), Some(1));
    assert_eq!(p.run(&["diff", a, a, "--exit-code"]).status.code(), Some(0));
    // Artifacts by key prefix and table files by path work too.
    let (ka, kb) = (
        runs[0]["stages"][2]["key"].as_str().unwrap(),
        runs[1]["stages"][2]["key"].as_str().unwrap(),
    );
    let art = p.ok(&["diff", &ka[..10], &kb[..10]]);
    assert!(
        art.contains("params.offset: 1.5 -> 2.0") && art.contains("x: 240 of 240 cells differ"),
        "{art}"
    );
    let fa = format!("artifacts/shift/{ka}/points.parquet");
    let tf = p.ok(&["diff", &fa, &fa]);
    assert!(tf.contains("identical"), "{tf}");
    assert_eq!(p.run(&["diff", a, &ka[..10]]).status.code(), Some(2));

    let show = p.ok(&["show", "shift", "--rows", "2"]);
    assert!(
        show.contains("stage shift  kind toy_map v1") && show.contains("\"offset\":2.0"),
        "{show}"
    );
    assert!(
        show.contains("table points")
            && show.contains("key columns [unit, row]")
            && show.contains("x: Float64"),
        "{show}"
    );
    assert!(show.contains("... 238 more rows"), "{show}");
    assert_eq!(p.run(&["show", "nothing-here"]).status.code(), Some(2));

    // gc --keep-last 1 drops the first run's `shift` artifact and record; the rest stays cached.
    let gc = p.ok(&["gc", "--keep-last", "1"]);
    assert!(
        gc.contains("removed 1 artifact(s)") && gc.contains("1 run record(s)"),
        "{gc}"
    );
    assert!(!p.path().join("artifacts/shift").join(ka).exists());
    let out = p.ok(&["run", "p.yaml", "--set", "stages.shift.params.offset=2.0"]);
    assert_eq!(out.matches(": cached").count(), 3, "{out}");
    let gc = p.ok(&["gc"]);
    assert!(gc.contains("removed 0 artifact(s)"), "{gc}");
}
