//! Fault injection through the real binary (issue 13, "Integrity end to end"): every case of
//! the issue as a regression test, named after the bug it guards, plus a seeded loop that
//! flips a random byte of a random file of a store, runs every read command (never a panic,
//! exit 101) and then `run` (which must leave the store byte-identical to a clean one).
//! The pipelines are the engine's toy stages, except for `report` and the science-kind
//! validation, which need the science kinds at a tiny size.
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Output, Stdio};
use std::time::{Duration, Instant, SystemTime};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::common::{parquet, snapshot, text, Proj};

pub(super) const CHAIN: &str = "seed: 3
stages:
  sample:
    kind: toy_sample
    params: {units: 6, rows: 20}
  square:
    kind: toy_map
    inputs: {source: sample}
    params: {scale: 2.0, units: 3}
";

/// The science stages at the smallest size that still makes a report (about a second).
pub(super) const TINY: &str = r#"
seed: 5
stages:
  initial_conditions: {kind: sample_initial_conditions, params: {n: 2}}
  bo:
    kind: bo_grid
    inputs: {initial_conditions: initial_conditions}
    params: {grid: {lo: -1, hi: 1, n: 2}, bo: {j_init: 2, j_max: 1}, sim: {steps_max: 100}}
  map: {kind: gp_map, inputs: {cells: bo}, params: {prediction_grid: {lo: -2, hi: 2, n: 5}}}
  scenarios: {kind: sample_scenarios, params: {n: 6}}
  evaluation:
    kind: evaluate
    inputs: {scenarios: scenarios, map: map}
    params: {strategies: [bayopt, svo], shard_size: 3, sim: {steps_max: 100}}
  statistics: {kind: statistics, inputs: {evaluation: evaluation}, params: {bootstrap_resamples: 100}}
"#;

/// The only artifact directory of `stage`.
pub(super) fn entry(store: &Path, stage: &str) -> PathBuf {
    let mut v: Vec<PathBuf> = fs::read_dir(store.join(stage))
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| !p.file_name().unwrap().to_string_lossy().starts_with('.'))
        .collect();
    assert_eq!(v.len(), 1, "{v:?}");
    v.pop().unwrap()
}

pub(super) fn key_of(dir: &Path) -> String {
    dir.file_name().unwrap().to_string_lossy().to_string()
}

fn flip(path: &Path, at: usize, bit: u8) {
    let mut b = fs::read(path).unwrap();
    let i = at % b.len();
    b[i] ^= bit;
    fs::write(path, &b).unwrap();
}

fn code(o: &Output) -> Option<i32> {
    o.status.code()
}

/// Exit code `code`, and stderr names `needle`.
pub(super) fn fails_with(o: &Output, code: i32, needle: &str) {
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(code), "{err}");
    assert!(err.contains(needle), "{err}");
}

/// No panic: not exit 101, no panic message.
pub(super) fn no_panic(o: &Output, what: &str) {
    let err = text(&o.stderr);
    assert_ne!(code(o), Some(101), "{what} panicked: {err}");
    assert!(!err.contains("panicked"), "{what}: {err}");
}

fn set_mtime(p: &Path, t: SystemTime) {
    fs::File::open(p).unwrap().set_modified(t).unwrap();
}

// ---- 1. `work` computes from a corrupt input; `run` then reuses those units ----

#[test]
fn work_refuses_a_corrupt_input_and_run_repairs_it_without_reusing_bad_units() {
    let r = Proj::new();
    r.write("p.yaml", CHAIN);
    r.ok(&["run", "p.yaml", "-q"]);
    let reference = parquet(&r.path().join("artifacts"));

    let p = Proj::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml", "-q"]);
    let store = p.path().join("artifacts");
    let sq = entry(&store, "square");
    // `square` planned but not finished: one unit missing, no manifest.
    fs::remove_file(sq.join("manifest.json")).unwrap();
    fs::remove_dir_all(sq.join("units/000001")).unwrap();
    flip(&entry(&store, "sample").join("points.parquet"), 1000, 0x10);
    let o = p.run(&["work", "--store", "artifacts", "--stage-key", &key_of(&sq)]);
    no_panic(&o, "work");
    let err = text(&o.stderr);
    assert_eq!(code(&o), Some(1), "{err}");
    assert!(
        err.contains("is corrupt") && err.contains("checksum"),
        "{err}"
    );
    assert!(
        !sq.join("units/000001").exists(),
        "a unit computed from a corrupt input"
    );
    let o = p.run(&["run", "p.yaml"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(parquet(&store), reference);
}

// ---- 2. A stored unit is not tied to its slot or its key ----

#[test]
fn a_unit_copied_into_another_slot_or_from_another_key_is_recomputed_not_merged() {
    let r = Proj::new();
    r.write("p.yaml", CHAIN);
    r.ok(&["run", "p.yaml", "-q"]);
    let reference = parquet(&r.path().join("artifacts"));

    let p = Proj::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml", "-q"]);
    p.ok(&[
        "run", "p.yaml", "-q", "--set", "seed=4", "--until", "sample",
    ]);
    let store = p.path().join("artifacts");
    let keys: Vec<PathBuf> = fs::read_dir(store.join("sample"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    let (mine, other) = {
        let seed3 = p.ok(&["run", "p.yaml", "--dry-run"]);
        let short = seed3
            .lines()
            .find(|l| l.contains("sample (toy_sample"))
            .and_then(|l| l.split_whitespace().nth(2))
            .unwrap()
            .trim_end_matches("):")
            .to_string();
        let mine = keys.iter().find(|k| key_of(k).starts_with(&short)).unwrap();
        let other = keys
            .iter()
            .find(|k| !key_of(k).starts_with(&short))
            .unwrap();
        (mine.clone(), other.clone())
    };
    let copy = |from: &Path, to: &Path| {
        fs::remove_dir_all(to).unwrap();
        fs::create_dir_all(to).unwrap();
        for f in fs::read_dir(from).unwrap() {
            let f = f.unwrap();
            fs::copy(f.path(), to.join(f.file_name())).unwrap();
        }
    };
    // Unit 3 over unit 4; unit 2 of another key over unit 2. The merge is forced by
    // removing the final tables (as after a corrupt table).
    copy(&mine.join("units/000003"), &mine.join("units/000004"));
    copy(&other.join("units/000002"), &mine.join("units/000002"));
    fs::remove_file(mine.join("manifest.json")).unwrap();
    let o = p.run(&["run", "p.yaml"]);
    let (out, err) = (text(&o.stdout), text(&o.stderr));
    assert!(o.status.success(), "{err}");
    assert!(err.contains("unit 4: unit.json is of unit 3"), "{err}");
    assert!(err.contains("unit 2: unit.json is of stage key"), "{err}");
    assert!(out.contains("computed 2 of 6 units"), "{out}");
    let now = parquet(&store);
    for (k, v) in &reference {
        assert!(now.get(k) == Some(v), "{k} differs from a clean run's");
    }
    // The same copies into a complete entry are found and repaired by a rerun too.
    copy(&mine.join("units/000003"), &mine.join("units/000005"));
    let o = p.run(&["run", "p.yaml"]);
    assert!(text(&o.stderr).contains("unit 5: unit.json is of unit 3"));
    let now = parquet(&store);
    for (k, v) in &reference {
        assert!(now.get(k) == Some(v), "{k} differs from a clean run's");
    }
}

// ---- 3. `report` and `plot` do not verify checksums ----

#[test]
fn report_and_plot_refuse_a_flipped_table_and_never_panic() {
    let p = Proj::new();
    p.write("tiny.yaml", TINY);
    p.ok(&["run", "tiny.yaml", "-q", "--no-report"]);
    let store = p.path().join("artifacts");
    p.ok(&["report", "--out", "r0"]);
    let t1 = entry(&store, "statistics").join("table1.parquet");
    let good = fs::read(&t1).unwrap();
    for (i, at) in [good.len() / 5, good.len() / 2, good.len() - 20]
        .iter()
        .enumerate()
    {
        flip(&t1, *at, 0x08);
        let o = p.run(&["report", "--out", &format!("r{}", i + 1)]);
        no_panic(&o, "report");
        let err = text(&o.stderr);
        assert_eq!(code(&o), Some(1), "{err}");
        assert!(
            err.contains("table1.parquet") && err.contains("checksum"),
            "{err}"
        );
        fs::write(&t1, &good).unwrap();
    }
    let pred = entry(&store, "map").join("prediction.parquet");
    flip(&pred, 300, 0x01);
    let o = p.run(&["plot", "--out", "figs"]);
    no_panic(&o, "plot");
    fails_with(&o, 1, "prediction.parquet");
}

// ---- 4. `gc --keep-last N` counts each sweep point as a run; leftovers never cleaned ----

#[test]
fn gc_keep_last_counts_a_sweep_as_one_run_and_removes_leftovers() {
    let p = Proj::new();
    p.write("pipelines/p.yaml", CHAIN);
    p.write(
        "experiments/e.yaml",
        "pipeline: ../pipelines/p.yaml\nsweep:\n  seed: [1, 2, 3]\naggregate:\n  over:\n    kind: toy_aggregate\n    inputs: {each: square}\n",
    );
    p.ok(&["run", "e", "-q"]);
    let store = p.path().join("artifacts");
    let before = parquet(&store);
    let gc = p.ok(&["gc", "--keep-last", "1"]);
    assert!(gc.contains("removed 0 artifact(s)"), "{gc}");
    assert_eq!(
        parquet(&store),
        before,
        "gc removed a sweep point's artifacts"
    );
    let out = p.ok(&["run", "e"]);
    assert_eq!(out.matches(": cached").count(), 7, "{out}");

    // Leftovers of killed processes: a half-written table, a tree being deleted, a claim.
    let e = entry(&store, "over");
    let old = SystemTime::now() - Duration::from_secs(7200);
    let tmp = e.join(".summary.parquet.tmp-999999-0");
    fs::write(&tmp, b"half").unwrap();
    set_mtime(&tmp, old);
    let trash = store.join("sample/.trash-x.tmp-999999-0");
    fs::create_dir_all(trash.join("units")).unwrap();
    fs::write(trash.join("units/f"), b"x").unwrap();
    set_mtime(&trash, old);
    let fresh = e.join(".summary.parquet.tmp-1-abcdef01-0");
    fs::write(&fresh, b"someone else's, young").unwrap();
    let gc = p.ok(&["gc"]);
    assert!(gc.contains("2 leftover temporary file(s)"), "{gc}");
    assert!(!tmp.exists() && !trash.exists() && fresh.exists());
    // A rerun cleans them too, in the directories of the stages it touches.
    fs::write(&tmp, b"half").unwrap();
    set_mtime(&tmp, old);
    p.ok(&["run", "e", "-q"]);
    assert!(!tmp.exists(), "a rerun left a stale temporary");
}

// ---- 5. `solve-mpc --input F --output F` truncates F ----

#[test]
fn an_output_that_is_the_input_is_refused() {
    let p = Proj::new();
    let line = r#"{"d1":-20,"v1":5,"d2":-30,"v2":6,"a_u":1,"a_v":1,"h_u":1,"h_v":1}"#;
    let f = p.write("s.jsonl", &format!("{line}\n"));
    let o = p.run(&["solve-mpc", "--input", "s.jsonl", "--output", "./s.jsonl"]);
    fails_with(&o, 2, "is the input file");
    assert_eq!(fs::read_to_string(&f).unwrap(), format!("{line}\n"));
    let b = r#"{"strategy":"svo","p1":0,"v1":10,"p2":-5,"v2":9,"omega2":[1,0.1]}"#;
    p.write("b.jsonl", &format!("{b}\n"));
    std::os::unix::fs::symlink(p.path().join("b.jsonl"), p.path().join("link.jsonl")).unwrap();
    let o = p.run(&["simulate", "--input", "b.jsonl", "--output", "link.jsonl"]);
    assert_eq!(code(&o), Some(2));
    assert_eq!(
        fs::read_to_string(p.path().join("b.jsonl")).unwrap(),
        format!("{b}\n")
    );
}

// ---- 6. Panics: corrupt Parquet pages, a full or closed stdout ----

#[test]
fn corrupt_parquet_files_named_by_path_never_panic_show_or_diff() {
    let p = Proj::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml", "-q"]);
    let good =
        fs::read(entry(&p.path().join("artifacts"), "sample").join("points.parquet")).unwrap();
    let f = p.path().join("loose.parquet");
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    // About one flip in fifty makes the Parquet decoder itself panic (e.g. an index out of
    // bounds in its RLE decoder): go on until a few of those have been seen.
    let (mut tried, mut decoder_panics) = (0, 0);
    while tried < 40 || (decoder_panics < 2 && tried < 600) {
        tried += 1;
        let mut b = good.clone();
        // Every tenth case flips the footer (thrift metadata), the rest the data pages.
        let at = if tried % 10 == 0 {
            b.len() - 8 - rng.random_range(1..200.min(b.len() - 8))
        } else {
            rng.random_range(4..b.len() - 8)
        };
        b[at] ^= 1 << rng.random_range(0..8);
        fs::write(&f, &b).unwrap();
        for args in [
            vec!["show", "loose.parquet", "--rows", "1000"],
            vec!["diff", "loose.parquet", "loose.parquet"],
        ] {
            let o = p.run(&args);
            no_panic(&o, &format!("{args:?} with byte {at} flipped"));
            let err = text(&o.stderr);
            assert!(
                o.status.success() || err.contains("corrupt Parquet"),
                "{args:?}: {err}"
            );
            if err.contains("the decoder failed") {
                decoder_panics += 1;
            }
        }
    }
    assert!(
        decoder_panics >= 2,
        "{tried} flips, {decoder_panics} decoder panics"
    );
}

#[test]
fn a_full_stdout_is_an_error_and_a_closed_one_still_finishes_the_run() {
    let p = Proj::new();
    p.write("p.yaml", CHAIN);
    let full = || fs::File::options().write(true).open("/dev/full").unwrap();
    let o = p.cmd(&["run", "p.yaml"]).stdout(full()).output().unwrap();
    no_panic(&o, "run > /dev/full");
    fails_with(&o, 1, "writing to stdout");
    // The work itself was done: a rerun finds everything cached.
    let plan = p.ok(&["run", "p.yaml", "--dry-run"]);
    assert_eq!(plan.matches(": cached").count(), 2, "{plan}");
    let runs: serde_json::Value = serde_json::from_str(&p.ok(&["runs", "--json"])).unwrap();
    let (run_id, key) = (
        runs[0]["run_id"].as_str().unwrap().to_string(),
        runs[0]["stages"][1]["key"].as_str().unwrap().to_string(),
    );
    for args in [
        vec!["runs"],
        vec!["runs", "--json"],
        vec!["show", "square"],
        vec!["show", &run_id],
        vec!["diff", &run_id, &run_id],
        vec!["gc", "--dry-run"],
        vec!["work", "--stage-key", &key],
        vec!["run", "p.yaml", "--dry-run"],
    ] {
        let o = p.cmd(&args).stdout(full()).output().unwrap();
        no_panic(&o, &format!("{args:?} > /dev/full"));
        assert_eq!(code(&o), Some(1), "{args:?}: {}", text(&o.stderr));
    }
    // A reader that has gone (`| head -0`): quiet, and the run is finished.
    let q = Proj::new();
    q.write("p.yaml", CHAIN);
    let mut child = q
        .cmd(&["run", "p.yaml"])
        .env("MPCBO_TOY_UNIT_SLEEP_MS", "20")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    no_panic(&o, "run | head -0");
    assert!(text(&o.stderr).is_empty(), "{}", text(&o.stderr));
    assert_eq!(code(&o), Some(0));
    let runs: serde_json::Value = serde_json::from_str(&q.ok(&["runs", "--json"])).unwrap();
    assert_eq!(runs[0]["status"], "ok", "exit 0 only for a finished run");
}

// ---- 7. Claims from the future stall `run`; waiting is silent ----

#[test]
fn a_foreign_claim_from_the_future_is_stale_and_waiting_says_who_holds_a_claim() {
    let p = Proj::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml", "-q"]);
    let store = p.path().join("artifacts");
    let reference = parquet(&store);
    let s = entry(&store, "sample");
    let claim = s.join("units/000000.claim");
    let foreign = br#"{"pid": 1, "host": "elsewhere.example"}"#;
    let reset = || {
        fs::remove_file(s.join("manifest.json")).ok();
        fs::remove_dir_all(s.join("units/000000")).ok();
        fs::write(&claim, foreign).unwrap();
    };
    // A heartbeat an hour in the future (clock skew): taken over at once.
    reset();
    set_mtime(&claim, SystemTime::now() + Duration::from_secs(3600));
    let t0 = Instant::now();
    let mut child = p
        .cmd(&["run", "p.yaml", "-q"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if t0.elapsed() > Duration::from_secs(20) {
            child.kill().unwrap();
            panic!("run stalled on a claim from the future");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(child.wait().unwrap().success());
    assert_eq!(parquet(&store), reference);
    // A current foreign claim: waited for, saying who holds it, taken over when stale.
    reset();
    let o = p
        .cmd(&["run", "p.yaml"])
        .env("MPCBO_CLAIM_STALE_SECS", "1.5")
        .output()
        .unwrap();
    let err = text(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains(
            "waiting: sample: unit 0 is being computed by pid 1 on host elsewhere.example"
        ) && err.contains("last heartbeat"),
        "{err}"
    );
    assert_eq!(parquet(&store), reference);
}

// ---- 8. Batches ----

#[test]
fn batches_process_every_line_and_bad_lines_get_numbered_errors() {
    let p = Proj::new();
    let ok = r#"{"d1":-20,"v1":5,"d2":-30,"v2":6,"a_u":1,"a_v":1,"h_u":1,"h_v":1}"#;
    let mut f = fs::File::create(p.path().join("s.jsonl")).unwrap();
    f.write_all(format!("{ok}\n").as_bytes()).unwrap();
    f.write_all(b"{\"d1\": \xff}\n").unwrap();
    f.write_all(format!("{}\n", ok.replace("-20", "1e308")).as_bytes())
        .unwrap();
    f.write_all(format!("{ok}\n").as_bytes()).unwrap();
    drop(f);
    let o = p.run(&["solve-mpc", "--input", "s.jsonl"]);
    assert_eq!(code(&o), Some(2), "{}", text(&o.stderr));
    let lines: Vec<serde_json::Value> = text(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 4);
    assert!(lines[1]["error"]
        .as_str()
        .unwrap()
        .contains("s.jsonl:2: not UTF-8"));
    assert!(lines[2]["error"]
        .as_str()
        .unwrap()
        .contains("d1 = 1e308 is out of range"));
    assert_eq!(lines[3]["status"], "solved");

    let good = r#"{"strategy":"svo","p1":0,"v1":10,"p2":-5,"v2":9,"omega2":[1,0.1]}"#;
    let mut f = fs::File::create(p.path().join("b.jsonl")).unwrap();
    writeln!(f, "{good}").unwrap();
    writeln!(f, "{}", good.replace("\"p1\":0", "\"p1\":1e308")).unwrap();
    writeln!(f, "not json").unwrap();
    f.write_all(b"\xfe\xff\n").unwrap();
    writeln!(f, "{good}").unwrap();
    drop(f);
    let o = p.run(&["simulate", "--input", "b.jsonl"]);
    assert_eq!(code(&o), Some(2), "{}", text(&o.stderr));
    let lines: Vec<serde_json::Value> = text(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 5, "{}", text(&o.stdout));
    assert_eq!(lines[0]["safe"], true);
    assert_eq!(
        (
            lines[1]["line"].as_u64(),
            lines[2]["line"].as_u64(),
            lines[3]["line"].as_u64()
        ),
        (Some(2), Some(3), Some(4))
    );
    assert!(lines[1]["error"]
        .as_str()
        .unwrap()
        .contains("p1 = 1e308 is out of range"));
    assert!(lines[3]["error"].as_str().unwrap().contains("not UTF-8"));
    assert_eq!(lines[4], lines[0]);
    // A single run: the same range check, exit 2.
    let o = p.run(&[
        "simulate",
        "--strategy",
        "svo",
        "--p1",
        "1e308",
        "--v1",
        "10",
        "--p2",
        "-5",
        "--v2",
        "9",
        "--omega2",
        "1,0.1",
    ]);
    fails_with(&o, 2, "allowed: -60 ..= 50");
}

// ---- 9. Validation that comes late, or never ----

#[test]
fn bad_pipelines_are_refused_before_the_store_is_touched() {
    let p = Proj::new();
    let cases: Vec<(String, &str)> = vec![
        (
            "stages:\n  a: {kind: toy_aggregate, inputs: {each: b}}\n  b: {kind: toy_sample}\n  c: {kind: toy_map, inputs: {source: a}}\n".into(),
            "stages.c.inputs.source: stage `a` is of kind `toy_aggregate`; kind `toy_map` takes its `source` input from a stage of kind `toy_sample` or `toy_map`",
        ),
        (
            format!("stages:\n  {}:\n    kind: toy_sample\n", "s".repeat(300)),
            "the stage name is 300 characters long; allowed: 1 ..= 64",
        ),
        (
            format!("stages:\n  a: {{kind: toy_sample, params: {{units: {}{}}}}}\n", "[".repeat(200_000), "]".repeat(200_000)),
            "nested more than 64 levels deep",
        ),
        (
            "stages:\n  a: {kind: toy_map, inputs: {source: b}, params: {scale: .nan}}\n  b: {kind: toy_sample}\n".into(),
            "stages.a.params.scale: `.nan` is not allowed; allowed: a finite number",
        ),
    ];
    for (yaml, needle) in &cases {
        p.write("bad.yaml", yaml);
        let t0 = Instant::now();
        let o = p.run(&["run", "bad.yaml"]);
        let err = text(&o.stderr);
        assert_eq!(code(&o), Some(2), "{err}");
        assert!(err.contains(needle), "missing `{needle}` in {err}");
        assert!(t0.elapsed() < Duration::from_secs(10), "{needle}: slow");
    }
    p.write("pipelines/p.yaml", CHAIN);
    let seeds: Vec<String> = (0..1000).map(|i| i.to_string()).collect();
    p.write(
        "experiments/big.yaml",
        &format!(
            "pipeline: ../pipelines/p.yaml\nsweep:\n  seed: [{}]\n  description: [{}]\n",
            seeds.join(", "),
            seeds.join(", ")
        ),
    );
    let o = p.run(&["run", "big"]);
    fails_with(
        &o,
        2,
        "sweep: 1000000 points (seed: 1000 x description: 1000); allowed: at most 10000",
    );
    let t0 = Instant::now();
    let o = p.run(&["run", "/dev/zero"]);
    fails_with(&o, 2, "allowed: at most 1024 KiB");
    assert!(t0.elapsed() < Duration::from_secs(10));
    assert!(
        !p.path().join("artifacts").exists(),
        "a rejected run touched the store"
    );
}

/// Shell-like words of one command line (single and double quotes group).
fn words(line: &str) -> Vec<String> {
    let (mut out, mut cur, mut quote, mut any) = (Vec::new(), String::new(), None, false);
    for c in line.chars() {
        match (quote, c) {
            (None, '\'') | (None, '"') => {
                quote = Some(c);
                any = true;
            }
            (Some(q), c) if c == q => quote = None,
            (None, c) if c.is_whitespace() => {
                if any {
                    out.push(std::mem::take(&mut cur));
                    any = false;
                }
            }
            (_, c) => {
                cur.push(c);
                any = true;
            }
        }
    }
    if any {
        out.push(cur);
    }
    out
}

/// A README command with placeholders (`[--flag X]`, `KEY`, `A|B`, `...`) is a synopsis.
fn is_placeholder(w: &str) -> bool {
    w.starts_with('[')
        || w.ends_with(']')
        || w.contains('|')
        || w == "..."
        || (!w.is_empty() && w.chars().all(|c| c.is_ascii_uppercase()))
}

#[test]
fn the_readme_and_help_examples_run() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    // the user's entry and the pipeline guide, where the command-line examples are
    let readme = ["README.md", "docs/pipelines.md"]
        .iter()
        .map(|f| fs::read_to_string(repo.join(f)).unwrap())
        .collect::<Vec<_>>()
        .join("\n");
    let store = tempfile::tempdir().unwrap();
    let st = store.path().join("s").display().to_string();
    let run_in_repo = |args: &[String]| {
        std::process::Command::new(super::common::BIN)
            .args(args)
            .current_dir(repo)
            .output()
            .unwrap()
    };
    // Commands of the ```sh blocks (continuations joined, comments dropped); the prose
    // outside code blocks.
    let (mut commands, mut prose) = (Vec::new(), String::new());
    let (mut fence, mut sh) = (false, false);
    let mut pending = String::new();
    for l in readme.lines() {
        if l.starts_with("```") {
            fence = !fence;
            sh = fence && l == "```sh";
            continue;
        }
        if !fence {
            prose.push_str(l);
            prose.push('\n');
            continue;
        }
        if !sh {
            continue;
        }
        let l = match l.find(" #") {
            Some(i) if !l[..i].contains('\'') => &l[..i],
            _ => l,
        };
        if let Some(s) = l.trim_end().strip_suffix('\\') {
            pending.push_str(s);
            continue;
        }
        pending.push_str(l);
        commands.push(std::mem::take(&mut pending));
    }
    let mut ran = 0;
    for c in &commands {
        let c = c.trim().replace("cargo run --release -- ", "mpcbo ");
        let Some(rest) = c.strip_prefix("mpcbo ") else {
            continue;
        };
        let mut w = words(rest);
        // Optional groups `[--flag X]` are dropped; what is left must run, unless it still
        // has placeholders or needs files (then its flags must at least exist).
        let mut kept = Vec::new();
        let mut depth = 0;
        for x in &w {
            if x.starts_with('[') {
                depth += 1;
            }
            if depth == 0 {
                kept.push(x.clone());
            }
            if x.ends_with(']') {
                depth -= 1;
            }
        }
        let runnable = !kept.iter().any(|x| is_placeholder(x))
            && (kept[0] == "run" || (kept[0] == "simulate" && kept.contains(&"--omega2".into())));
        if !runnable {
            let sub: Vec<String> = w
                .iter()
                .take_while(|x| {
                    x.bytes().all(|b| b.is_ascii_lowercase() || b == b'-') && !x.starts_with('-')
                })
                .cloned()
                .chain(["--help".to_string()])
                .collect();
            let help = text(&run_in_repo(&sub).stdout);
            for f in &w {
                let f = f.trim_start_matches('[');
                if let Some(flag) = f.strip_prefix("--") {
                    let flag = format!("--{}", flag.split(['=', ']']).next().unwrap());
                    assert!(
                        help.contains(&flag),
                        "README `{c}`: {flag} is not a flag of {sub:?}"
                    );
                }
            }
            continue;
        }
        w = kept;
        if w[0] == "run" {
            if let Some(i) = w.iter().position(|x| x == "--store") {
                w.drain(i..i + 2);
            }
            w.retain(|x| x != "--dry-run");
            w.extend(["--dry-run".into(), "--store".into(), st.clone()]);
        }
        let o = run_in_repo(&w);
        assert!(o.status.success(), "README `{c}`: {}", text(&o.stderr));
        ran += 1;
    }
    assert!(ran >= 6, "{ran} README commands run");
    // Every `--set stages...` of the prose and of `mpcbo run --help`, on the experiment that
    // has every stage.
    let mut sets = Vec::new();
    for chunk in prose.split('`').skip(1).step_by(2) {
        let w = words(chunk);
        for (i, x) in w.iter().enumerate() {
            if x == "--set" && w.get(i + 1).is_some_and(|v| v.starts_with("stages.")) {
                sets.push(w[i + 1].clone());
            }
        }
    }
    assert!(sets.len() >= 5, "{sets:?}");
    let help = text(&run_in_repo(&["run".into(), "--help".into()]).stdout);
    let from_help: Vec<String> = words(&help)
        .into_iter()
        .filter(|x| x.starts_with("stages.") && x.contains('='))
        .collect();
    assert!(!from_help.is_empty(), "{help}");
    for s in sets.iter().chain(&from_help) {
        let s = s.trim_end_matches(['.', ',', ')']);
        if s.split_once('=').is_some_and(|(_, v)| is_placeholder(v)) {
            continue; // e.g. `--set stages.map.params.path=FILE`
        }
        let args: Vec<String> = [
            "run",
            "experiments/map-ablation.yaml",
            "--dry-run",
            "--store",
            &st,
            "--set",
            s,
        ]
        .iter()
        .map(|x| x.to_string())
        .collect();
        let o = run_in_repo(&args);
        assert!(o.status.success(), "example --set {s}: {}", text(&o.stderr));
    }
    assert!(!store.path().join("s").exists());
}

// ---- 10. Leftovers and messages ----

#[test]
fn short_key_prefixes_missing_tables_and_nested_keys_are_named() {
    let p = Proj::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml", "-q"]);
    let store = p.path().join("artifacts");
    let (a, b) = (
        key_of(&entry(&store, "sample")),
        key_of(&entry(&store, "square")),
    );
    let runs: serde_json::Value = serde_json::from_str(&p.ok(&["runs", "--json"])).unwrap();
    let run_id = runs[0]["run_id"].as_str().unwrap();
    let n = (1..12)
        .find(|&n| a[..n] != b[..n] && !run_id.starts_with(&b[..n]))
        .unwrap();
    let show = p.ok(&["show", &b[..n]]);
    assert!(show.contains("stage square"), "{show}");
    let o = p.run(&["show", "square", "--table", "nosuch"]);
    assert_eq!(code(&o), Some(2));
    assert!(
        text(&o.stderr).contains("--table nosuch") && text(&o.stderr).contains("tables: points")
    );
    // The leaf of a nested key (the science kinds' params, checked before the store is made).
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let st = p.path().join("s").display().to_string();
    for (set, needle) in [
        (
            "stages.bo.params.bo.j_init=0",
            "stages.bo.params.bo.j_init: ",
        ),
        (
            "stages.bo.params.bo.j_init=x",
            "stages.bo.params.bo.j_init: invalid type",
        ),
        (
            "stages.bo.params.bo.j_inix=3",
            "stages.bo.params.bo.j_inix: unknown field",
        ),
        (
            "stages.bo.params.grid.n=.nan",
            "stages.bo.params.grid.n: `.nan` is not allowed",
        ),
    ] {
        let o = std::process::Command::new(super::common::BIN)
            .args(["run", "quick", "--dry-run", "--store", &st, "--set", set])
            .current_dir(repo)
            .output()
            .unwrap();
        assert_eq!(code(&o), Some(2));
        assert!(
            text(&o.stderr).contains(needle),
            "{set}: {}",
            text(&o.stderr)
        );
    }
}

// ---- Stores of an older mpcbo ----

#[test]
fn an_old_store_once_migrated_stays_cached_and_its_old_units_are_recomputed_only_for_a_merge() {
    let p = Proj::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml", "-q"]);
    let store = p.path().join("artifacts");
    let reference = parquet(&store);
    // The layout of the previous version: unit.json {unit, tables, compute_s}; no checksums.
    for f in files(&store) {
        let path = store.join(&f);
        let name = f.file_name().unwrap().to_string_lossy().to_string();
        if !name.ends_with(".json") {
            continue;
        }
        let mut v: serde_json::Value = serde_json::from_slice(&fs::read(&path).unwrap()).unwrap();
        let m = v.as_object_mut().unwrap();
        m.remove("checksum");
        if name == "unit.json" {
            m.retain(|k, _| ["unit", "tables", "compute_s"].contains(&k.as_str()));
        }
        fs::write(&path, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
    }
    // Refused until migrated (explicitly: the files are verified, then signed).
    fs::remove_file(store.join(".mpcbo-store")).unwrap();
    fails_with(&p.run(&["run", "p.yaml"]), 2, "store migrate");
    p.ok(&["store", "migrate"]);
    let o = p.run(&["run", "p.yaml"]);
    let (out, err) = (text(&o.stdout), text(&o.stderr));
    assert!(o.status.success(), "{err}");
    assert_eq!(out.matches(": cached").count(), 2, "{out}");
    assert!(!err.contains("warning"), "{err}");
    assert_eq!(parquet(&store), reference);
    // A merge never trusts them: rebuilt from recomputed units, byte-identical.
    fs::remove_file(entry(&store, "sample").join("manifest.json")).unwrap();
    let out = p.ok(&["run", "p.yaml"]);
    assert!(out.contains("computed 6 of 6 units"), "{out}");
    assert_eq!(parquet(&store), reference);
}

// ---- The seeded fault loop ----

/// Every file of a store (run records included), relative paths, sorted.
fn files(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut todo = vec![root.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in fs::read_dir(&d).unwrap().filter_map(Result::ok) {
            let p = e.path();
            if p.is_dir() {
                todo.push(p);
            } else {
                out.push(p.strip_prefix(root).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

fn copy_tree(from: &Path, to: &Path) {
    for f in files(from) {
        let dst = to.join(&f);
        fs::create_dir_all(dst.parent().unwrap()).unwrap();
        fs::copy(from.join(&f), dst).unwrap();
    }
}

#[test]
fn random_byte_flips_never_panic_a_read_command_and_run_repairs_the_store() {
    let clean = Proj::new();
    clean.write("p.yaml", CHAIN);
    clean.ok(&["run", "p.yaml", "-q"]);
    clean.ok(&[
        "run",
        "p.yaml",
        "-q",
        "--set",
        "stages.square.params.scale=3.0",
    ]);
    let cstore = clean.path().join("artifacts");
    let reference = parquet(&cstore);
    // The store's own hidden files (marker, lock files) are not part of the fault loop.
    let all: Vec<PathBuf> = files(&cstore)
        .into_iter()
        .filter(|f| !f.file_name().unwrap().to_string_lossy().starts_with('.'))
        .collect();
    let runs: serde_json::Value = serde_json::from_str(&clean.ok(&["runs", "--json"])).unwrap();
    let (ra, rb) = (
        runs[0]["run_id"].as_str().unwrap().to_string(),
        runs[1]["run_id"].as_str().unwrap().to_string(),
    );
    let sample = key_of(&entry(&cstore, "sample"));
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    let p = Proj::new();
    p.write("p.yaml", CHAIN);
    let store = p.path().join("artifacts");
    let iterations = 30;
    let fresh = |f: &Path, at: usize, bit: u8| {
        if store.exists() {
            fs::remove_dir_all(&store).unwrap();
        }
        copy_tree(&cstore, &store);
        flip(&store.join(f), at, bit);
    };
    let check_runs = |what: &str| {
        for args in [
            vec!["run", "p.yaml", "-q"],
            vec![
                "run",
                "p.yaml",
                "-q",
                "--set",
                "stages.square.params.scale=3.0",
            ],
        ] {
            let o = p.run(&args);
            no_panic(&o, &format!("{what}: {args:?}"));
            assert!(o.status.success(), "{what}: {args:?}: {}", text(&o.stderr));
        }
        let now = parquet(&store);
        assert_eq!(
            now.keys().collect::<Vec<_>>(),
            reference.keys().collect::<Vec<_>>(),
            "{what}"
        );
        for (k, v) in &reference {
            assert!(
                &now[k] == v,
                "{what}: {k} differs from a clean store's after `run`"
            );
        }
    };
    for it in 0..iterations {
        let f = &all[rng.random_range(0..all.len())];
        let len = fs::metadata(cstore.join(f)).unwrap().len() as usize;
        let at = rng.random_range(0..len);
        let bit = 1u8 << rng.random_range(0..8);
        let what = format!("iteration {it}: {} byte {at} ^ {bit:#x}", f.display());
        fresh(f, at, bit);
        let square_keys: Vec<String> = fs::read_dir(store.join("square"))
            .unwrap()
            .map(|e| key_of(&e.unwrap().path()))
            .collect();
        let table = store.join(f).display().to_string();
        let mut cmds: Vec<Vec<String>> = vec![
            vec!["runs".into()],
            vec!["runs".into(), "--json".into()],
            vec!["show".into(), "sample".into()],
            vec![
                "show".into(),
                "square".into(),
                "--rows".into(),
                "100".into(),
            ],
            vec!["show".into(), ra.clone()],
            vec!["show".into(), sample[..6].to_string()],
            vec!["diff".into(), ra.clone(), rb.clone()],
            vec![
                "diff".into(),
                square_keys[0].clone(),
                square_keys[1].clone(),
            ],
            vec!["report".into(), "--out".into(), "rep".into()],
            vec!["run".into(), "p.yaml".into(), "--dry-run".into()],
        ];
        if f.extension().is_some_and(|e| e == "parquet") {
            cmds.push(vec!["show".into(), table.clone()]);
            cmds.push(vec!["diff".into(), table.clone(), table.clone()]);
        }
        for c in &cmds {
            let args: Vec<&str> = c.iter().map(String::as_str).collect();
            let o = p.run(&args);
            no_panic(&o, &format!("{what}: {c:?}"));
        }
        // `run` alone restores the store (no `work` ran before it to repair units).
        check_runs(&what);
        // `work` on every stage of the same damaged store, then `run` again.
        fresh(f, at, bit);
        for k in [&sample, &square_keys[0], &square_keys[1]] {
            let o = p.run(&["work", "--stage-key", k, "-q"]);
            no_panic(&o, &format!("{what}: work {k}"));
        }
        check_runs(&what);
        assert!(
            snapshot(&store, Some(".claim")).is_empty(),
            "{what}: claims left"
        );
    }
}
