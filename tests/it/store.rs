//! The store protocol through the real binary (issue 19): the marker, gc confined to the
//! store, locks between gc and runs or workers, no file trusted without its checksum, one
//! verified read path for every reader, bounded reads, thread counts and knobs.
use std::fs;
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use super::common::{parquet, text, Proj};
use super::integrity::{entry, fails_with, key_of, no_panic, CHAIN, TINY};

const OTHER: &str = "seed: 4
stages:
  sample:
    kind: toy_sample
    params: {units: 2, rows: 10}
  cube:
    kind: toy_map
    inputs: {source: sample}
    params: {scale: 3.0, units: 2}
";

/// Every stage artifact of every recorded run, opened and fully verified in-process.
fn verify_recorded_runs(store: &Path) -> usize {
    let _ = mpcbo::pipeline::identity::install(mpcbo::IDENTITY);
    let s = mpcbo::pipeline::store::Store::new(store);
    let (runs, errs) = mpcbo::pipeline::runs::read_runs(&s);
    assert!(errs.is_empty(), "{errs:?}");
    let mut n = 0;
    for r in &runs {
        for st in &r.stages {
            let art = mpcbo::pipeline::store::Artifact::open(&s.entry_dir(&st.name, &st.key), true)
                .unwrap_or_else(|e| panic!("run {} lost {}: {e}", r.run_id, st.name));
            for t in art.manifest.tables.keys() {
                art.table(t).unwrap();
            }
            n += 1;
        }
    }
    n
}

// ---- 1. The marker ----

#[test]
fn every_command_but_run_refuses_a_folder_without_a_marker_and_gc_deletes_nothing() {
    let p = Proj::new();
    // Shaped like a store, but not one: gc must not touch it.
    let key = "a".repeat(64);
    let victim = p.write(&format!("data/photos/{key}/keep.txt"), "precious");
    for args in [
        vec!["gc", "--store", "data"],
        vec!["gc", "--store", "data", "--keep-last", "0"],
        vec!["runs", "--store", "data"],
        vec!["show", "photos", "--store", "data"],
        vec!["diff", "x", "y", "--store", "data"],
        vec!["report", "--store", "data"],
        vec!["plot", "--store", "data"],
        vec!["work", "--store", "data", "--stage-key", &key[..8]],
    ] {
        let o = p.run(&args);
        no_panic(&o, args[0]);
        // Shaped like the older layout: refused with the advice to migrate.
        fails_with(&o, 2, "but no .mpcbo-store");
    }
    p.write("notes/a.txt", "x");
    for store in ["notes", "nowhere"] {
        fails_with(
            &p.run(&["gc", "--store", store]),
            2,
            "not a store (no .mpcbo-store)",
        );
    }
    assert_eq!(fs::read_to_string(&victim).unwrap(), "precious");
    // `run` refuses a non-empty folder that is not a store, and creates one in an empty folder.
    p.write("p.yaml", CHAIN);
    fails_with(
        &p.run(&["run", "p.yaml", "--store", "notes"]),
        2,
        "not a store",
    );
    fails_with(
        &p.run(&["run", "p.yaml", "--store", "notes", "--dry-run"]),
        2,
        "not a store",
    );
    assert!(!p.path().join("notes/.mpcbo-store").exists());
    p.ok(&["run", "p.yaml", "--dry-run", "--store", "fresh"]);
    assert!(
        !p.path().join("fresh").exists(),
        "--dry-run created the store"
    );
    fs::create_dir_all(p.path().join("empty")).unwrap();
    p.ok(&["run", "p.yaml", "-q", "--store", "empty"]);
    let marker: serde_json::Value =
        serde_json::from_slice(&fs::read(p.path().join("empty/.mpcbo-store")).unwrap()).unwrap();
    assert_eq!(marker["format"], 2, "{marker}");
    p.ok(&["runs", "--store", "empty"]);
}

#[test]
fn a_store_of_the_older_layout_is_refused_with_advice_and_migrate_verifies_it() {
    let p = Proj::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml", "-q"]);
    let store = p.path().join("artifacts");
    let reference = parquet(&store);
    // The layout of the previous version: no marker, no checksums; one manifest edited.
    fs::remove_file(store.join(".mpcbo-store")).unwrap();
    for e in ["sample", "square"] {
        for f in ["manifest.json", "stage.json"] {
            let path = entry(&store, e).join(f);
            let mut v: serde_json::Value =
                serde_json::from_slice(&fs::read(&path).unwrap()).unwrap();
            v.as_object_mut().unwrap().remove("checksum");
            if e == "square" && f == "manifest.json" {
                v["tables"]["points"]["blake3"] = serde_json::json!("0".repeat(64));
            }
            fs::write(&path, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
        }
    }
    for args in [
        vec!["run", "p.yaml"],
        vec!["gc"],
        vec!["runs"],
        vec!["show", "square"],
    ] {
        fails_with(&p.run(&args), 2, "mpcbo store migrate --store artifacts");
    }
    let out = p.ok(&["store", "migrate"]);
    assert!(out.contains("3 file(s) signed, 1 dropped"), "{out}");
    let out = p.ok(&["run", "p.yaml"]);
    assert!(out.contains("sample (toy_sample"), "{out}");
    assert!(out.contains("square") && out.contains("computed"), "{out}");
    assert_eq!(parquet(&store), reference);
    assert!(p.ok(&["store", "migrate"]).contains("0 file(s) signed"));
}

// ---- 2. gc confined to the store ----

#[test]
fn gc_never_follows_a_symlinked_stage_folder_or_entry() {
    let p = Proj::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml", "-q"]);
    let key = "b".repeat(64);
    let outside = p.write(&format!("outside/{key}/manifest.json"), "not the store's");
    let outside2 = p.write(&format!("outside2/{key}/x.parquet"), "mine");
    let store = p.path().join("artifacts");
    std::os::unix::fs::symlink(p.path().join("outside"), store.join("linked")).unwrap();
    std::os::unix::fs::symlink(
        p.path().join(format!("outside2/{key}")),
        store.join("sample").join("c".repeat(64)),
    )
    .unwrap();
    for args in [vec!["gc", "--keep-last", "0"], vec!["gc"]] {
        let o = p.run(&args);
        let err = text(&o.stderr);
        assert!(o.status.success(), "{err}");
        assert!(
            err.contains("linked: a symbolic link, not entered or removed"),
            "{err}"
        );
        assert!(!text(&o.stdout).contains("linked"), "{}", text(&o.stdout));
    }
    assert_eq!(fs::read_to_string(outside).unwrap(), "not the store's");
    assert_eq!(fs::read_to_string(outside2).unwrap(), "mine");
    assert!(store.join("linked").exists());
}

#[test]
fn gc_that_cannot_remove_claims_no_removal_and_exits_non_zero() {
    let p = Proj::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml", "-q"]);
    let store = p.path().join("artifacts");
    let stage = store.join("sample");
    // Root ignores permissions: an immutable folder is what a read-only store is to it.
    let immutable = std::process::Command::new("chattr")
        .arg("+i")
        .arg(&stage)
        .status()
        .is_ok_and(|s| s.success());
    if !immutable {
        use std::os::unix::fs::PermissionsExt;
        fs::set_permissions(&stage, fs::Permissions::from_mode(0o555)).unwrap();
    }
    let o = p.run(&["gc", "--keep-last", "0"]);
    let _ = std::process::Command::new("chattr")
        .arg("-i")
        .arg(&stage)
        .status();
    {
        use std::os::unix::fs::PermissionsExt;
        fs::set_permissions(&stage, fs::Permissions::from_mode(0o755)).unwrap();
    }
    let (out, err) = (text(&o.stdout), text(&o.stderr));
    if fs::read_dir(&stage).unwrap().count() == 0 {
        return; // neither chattr nor permissions stop this user: nothing to test
    }
    assert_eq!(o.status.code(), Some(1), "{out}\n{err}");
    assert!(!out.contains("removed sample/"), "{out}");
    assert!(
        err.contains("sample/") && err.contains("not removed"),
        "{err}"
    );
    assert!(entry(&store, "sample").join("manifest.json").exists());
}

// ---- 3. Locks ----

/// The square stage of CHAIN planned but not computed (what a worker is given).
fn planned_square(p: &Proj) -> String {
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml", "-q"]);
    let e = entry(&p.path().join("artifacts"), "square");
    fs::remove_file(e.join("manifest.json")).unwrap();
    fs::remove_file(e.join("points.parquet")).unwrap();
    fs::remove_dir_all(e.join("units")).unwrap();
    key_of(&e)
}

#[test]
fn gc_beside_a_worker_holding_a_unit_loses_nothing_with_locks_or_with_their_lease() {
    for locks in ["on", "off"] {
        let p = Proj::new();
        let reference = {
            let r = Proj::new();
            r.write("p.yaml", CHAIN);
            r.ok(&["run", "p.yaml", "-q"]);
            parquet(&r.path().join("artifacts"))
        };
        let k = planned_square(&p);
        let mut worker = p
            .cmd(&["work", "--stage-key", &k, "-j", "1", "-q"])
            .env("MPCBO_TOY_UNIT_SLEEP_MS", "600")
            .env("MPCBO_STORE_LOCK", locks)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let claim = p
            .path()
            .join("artifacts/square")
            .join(&k)
            .join("units/000000.claim");
        let t = Instant::now();
        while !claim.exists() && t.elapsed() < Duration::from_secs(20) {
            std::thread::sleep(Duration::from_millis(10));
        }
        let o = p
            .cmd(&["gc", "--keep-last", "0"])
            .env("MPCBO_STORE_LOCK", locks)
            .output()
            .unwrap();
        let (out, err) = (text(&o.stdout), text(&o.stderr));
        if locks == "on" {
            fails_with(&o, 1, "is busy");
        } else {
            assert!(o.status.success(), "{err}");
            assert!(out.contains("that a live worker holds a claim on"), "{out}");
            assert!(
                !out.contains("removed sample/") && !out.contains("removed square/"),
                "{out}"
            );
        }
        let w = worker.wait().unwrap();
        assert!(w.success(), "work failed ({locks})");
        let out = p.ok(&["run", "p.yaml"]);
        assert!(
            !out.contains("computed 1") && !out.contains("computed 3"),
            "{out}"
        );
        assert_eq!(
            parquet(&p.path().join("artifacts")),
            reference,
            "locks {locks}"
        );
    }
}

#[test]
fn two_hundred_rounds_of_gc_beside_cached_runs_of_two_pipelines_lose_nothing() {
    // Each round starts a cached run of one pipeline and `gc --keep-last 1` together (the
    // other pipeline's artifacts are garbage then), then checks that every recorded run's
    // artifacts are present and verify. Without the locks (MPCBO_STORE_LOCK=off) gc deletes
    // entries that the run then records as cached.
    let p = Proj::new();
    p.write("a.yaml", CHAIN);
    p.write("b.yaml", OTHER);
    p.ok(&["run", "a.yaml", "-q"]);
    p.ok(&["run", "b.yaml", "-q"]);
    let store = p.path().join("artifacts");
    // A worker beside them too: on the pipeline's last stage (planned by its runs).
    let keys = [
        key_of(&entry(&store, "square")),
        key_of(&entry(&store, "cube")),
    ];
    let t = Instant::now();
    let mut checked = 0;
    let mut worked = 0;
    for round in 0..200 {
        let f = ["a.yaml", "b.yaml"][round % 2];
        let spawn = |args: &[&str]| {
            p.cmd(args)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        };
        let (run, gc) = if round % 4 < 2 {
            let r = spawn(&["run", f, "-q", "-j", "1"]);
            (r, spawn(&["gc", "--keep-last", "1", "--wait", "60"]))
        } else {
            let g = spawn(&["gc", "--keep-last", "1", "--wait", "60"]);
            (spawn(&["run", f, "-q", "-j", "1"]), g)
        };
        let work = spawn(&["work", "--stage-key", &keys[round % 2], "-q", "-j", "1"]);
        for (what, c) in [("run", run), ("gc", gc)] {
            let o = c.wait_with_output().unwrap();
            assert!(
                o.status.success(),
                "round {round}: {what}: {}",
                text(&o.stderr)
            );
        }
        // The worker either found its stage (and then computed or reused every unit) or
        // found it collected before it started (exit 2): never a failure halfway.
        let o = work.wait_with_output().unwrap();
        let err = text(&o.stderr);
        match o.status.code() {
            Some(0) => worked += 1,
            Some(2) if err.contains("no planned stage") => {}
            c => panic!("round {round}: work exited {c:?}: {err}"),
        }
        checked += verify_recorded_runs(&store);
    }
    eprintln!(
        "200 rounds of gc beside a cached run and a worker ({worked} found their stage) in {:.1} s; {checked} recorded stage artifacts verified",
        t.elapsed().as_secs_f64()
    );
}

// ---- 4. No unchecked file, one verified read path ----

#[test]
fn a_stripped_checksum_is_refused_in_a_manifest_and_a_run_record() {
    let p = Proj::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml", "-q"]);
    let store = p.path().join("artifacts");
    let m = entry(&store, "square").join("manifest.json");
    let good = fs::read(&m).unwrap();
    let mut v: serde_json::Value = serde_json::from_slice(&good).unwrap();
    v.as_object_mut().unwrap().remove("checksum");
    v["metrics"]["rows"] = serde_json::json!(12345);
    fs::write(&m, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
    let o = p.run(&["show", "square"]);
    no_panic(&o, "show");
    assert_ne!(o.status.code(), Some(0));
    assert!(!text(&o.stdout).contains("12345"));
    let out = p.ok(&["run", "p.yaml"]);
    assert!(out.contains("square") && !out.contains("12345"), "{out}");
    assert!(
        out.contains("computed") || out.contains("repaired"),
        "{out}"
    );
    // A run record whose checksum key is renamed.
    let _ = mpcbo::pipeline::identity::install(mpcbo::IDENTITY);
    let rec = fs::read_dir(store.join("runs"))
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "parquet"))
        .unwrap();
    let (batch, mut kv) = mpcbo::pipeline::store::read_parquet(&rec).unwrap();
    let sum = kv.remove("mpcbo.run.blake3").unwrap();
    kv.insert("mpcbo.run.blake3-old".into(), sum);
    mpcbo::pipeline::store::write_parquet(&rec, &batch, &kv, &["run_id"]).unwrap();
    for args in [vec!["runs"], vec!["gc"]] {
        let o = p.run(&args);
        no_panic(&o, args[0]);
        assert!(
            text(&o.stderr).contains("no `mpcbo.run.blake3` metadata"),
            "{}",
            text(&o.stderr)
        );
    }
    assert_eq!(p.run(&["gc"]).status.code(), Some(1));
}

#[test]
fn a_misplaced_artifact_is_refused_by_report_plot_show_and_diff() {
    let p = Proj::new();
    p.write("tiny.yaml", TINY);
    p.ok(&["run", "tiny.yaml", "-q", "--no-report"]);
    p.ok(&["run", "tiny.yaml", "-q", "--no-report", "--set", "seed=6"]);
    let store = p.path().join("artifacts");
    let runs: serde_json::Value = serde_json::from_str(&p.ok(&["runs", "--json"])).unwrap();
    let key = |run: usize, stage: &str| -> String {
        runs[run]["stages"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["name"] == stage)
            .unwrap()["key"]
            .as_str()
            .unwrap()
            .to_string()
    };
    // Run 0's statistics and map copied over run 1's.
    for stage in ["statistics", "map"] {
        let (a, b) = (
            store.join(stage).join(key(0, stage)),
            store.join(stage).join(key(1, stage)),
        );
        for f in fs::read_dir(&a).unwrap().filter_map(Result::ok) {
            if f.path().is_file() {
                fs::copy(f.path(), b.join(f.file_name())).unwrap();
            }
        }
    }
    let (ka, kb) = (key(0, "statistics"), key(1, "statistics"));
    let (ra, rb) = (
        runs[0]["run_id"].as_str().unwrap().to_string(),
        runs[1]["run_id"].as_str().unwrap().to_string(),
    );
    for args in [
        vec!["report", "--out", "r"],
        vec!["plot", "--out", "f"],
        vec!["show", "statistics"],
        vec!["show", &kb[..12]],
        vec!["diff", &ka[..12], &kb[..12]],
        vec!["diff", &ra, &rb],
    ] {
        let o = p.run(&args);
        no_panic(&o, args[0]);
        let err = text(&o.stderr);
        assert_ne!(
            o.status.code(),
            Some(0),
            "{args:?} served a misplaced artifact"
        );
        assert!(
            err.contains("is of key") || err.contains("not of this directory"),
            "{args:?}: {err}"
        );
    }
    assert!(!p.path().join("r/report.md").exists());
}

// ---- 5. Bounds ----

#[test]
fn endless_files_huge_thread_counts_and_bad_knobs_are_refused_fast() {
    let p = Proj::new();
    let t = Instant::now();
    let o = p.run(&[
        "simulate",
        "--strategy",
        "bayopt",
        "--map",
        "/dev/zero",
        "--p1",
        "0",
        "--v1",
        "10",
        "--p2",
        "-5",
        "--v2",
        "9",
        "--omega2",
        "1,0.1",
    ]);
    no_panic(&o, "simulate");
    assert!(
        text(&o.stderr).contains("/dev/zero") && text(&o.stderr).contains("64 MiB"),
        "{}",
        text(&o.stderr)
    );
    p.write(
        "w.yaml",
        "seed: 1\nstages:\n  map: {kind: weight_table, params: {path: /dev/zero}}\n",
    );
    for dry in [true, false] {
        let mut args = vec!["run", "w.yaml", "-q"];
        if dry {
            args.push("--dry-run");
        }
        let o = p.run(&args);
        no_panic(&o, "run");
        fails_with(&o, 2, "64 MiB");
    }
    assert!(t.elapsed() < Duration::from_secs(20), "{:?}", t.elapsed());
    p.write("p.yaml", CHAIN);
    for args in [
        vec!["run", "p.yaml", "--jobs", "30000"],
        vec!["simulate", "--input", "x.jsonl", "--threads", "30000"],
    ] {
        fails_with(&p.run(&args), 2, "30000: out of range; allowed: 1 ..= 256");
    }
    for (knob, v) in [
        ("MPCBO_CLAIM_STALE_SECS", "nan"),
        ("MPCBO_CLAIM_STALE_SECS", "-5"),
        ("MPCBO_CLAIM_STALE_SECS", "1e300"),
        ("MPCBO_STORE_LOCK_WAIT_SECS", "inf"),
        ("MPCBO_STORE_LOCK", "maybe"),
    ] {
        let o = p
            .cmd(&["run", "p.yaml", "-q"])
            .env(knob, v)
            .output()
            .unwrap();
        no_panic(&o, knob);
        fails_with(&o, 2, &format!("{knob}=\"{v}\": allowed"));
    }
}

// ---- 6. The cluster path ----

/// A PATH whose `sbatch` logs its arguments and prints job id 42, and whose `squeue` runs
/// `squeue_body`.
fn fake_slurm(p: &Proj, squeue_body: &str) -> String {
    use std::os::unix::fs::PermissionsExt;
    let bin = p.path().join("fakebin");
    fs::create_dir_all(&bin).unwrap();
    for (name, body) in [
        (
            "sbatch",
            "#!/bin/sh\necho \"$@\" >> \"$(dirname \"$0\")/sbatch.log\"\necho 42\n",
        ),
        ("squeue", squeue_body),
    ] {
        let f = bin.join(name);
        fs::write(&f, body).unwrap();
        fs::set_permissions(&f, fs::Permissions::from_mode(0o755)).unwrap();
    }
    format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    )
}

#[test]
fn a_hostile_store_path_is_refused_before_any_script_is_submitted() {
    let p = Proj::new();
    p.write("p.yaml", CHAIN);
    let path = fake_slurm(&p, "#!/bin/sh\nexit 0\n");
    let hostile = "st\ntouch INJECTED\n#";
    let o = p
        .cmd(&["run", "p.yaml", "--executor", "slurm", "--store", hostile])
        .env("PATH", &path)
        .output()
        .unwrap();
    no_panic(&o, "run");
    fails_with(&o, 2, "--store");
    assert!(
        text(&o.stderr).contains("control character"),
        "{}",
        text(&o.stderr)
    );
    assert!(
        !p.path().join("fakebin/sbatch.log").exists(),
        "sbatch was called"
    );
    assert!(!p.path().join("INJECTED").exists());
}

#[test]
fn a_hung_or_babbling_squeue_ends_the_run_within_its_bounds() {
    for (squeue, needle) in [
        (
            "#!/bin/sh\necho 'garbage; rm -rf /'\n",
            "unparseable output",
        ),
        ("#!/bin/sh\nexec sleep 60\n", "did not answer within 0.3 s"),
    ] {
        let p = Proj::new();
        p.write("p.yaml", CHAIN);
        let path = fake_slurm(&p, squeue);
        let t = Instant::now();
        let o = p
            .cmd(&[
                "run",
                "p.yaml",
                "--executor",
                "slurm",
                "--slurm-poll",
                "0.05",
                "--slurm-retries",
                "0",
            ])
            .env("PATH", &path)
            .env("MPCBO_SLURM_COMMAND_TIMEOUT_SECS", "0.3")
            .output()
            .unwrap();
        no_panic(&o, "run");
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert!(
            err.contains(needle) && err.contains("gave up after 10 failed queries"),
            "{err}"
        );
        assert!(t.elapsed() < Duration::from_secs(30), "{:?}", t.elapsed());
    }
}

// ---- 7. The smaller ones ----

#[test]
fn bom_seed_duplicate_keys_and_a_run_without_figures_get_clear_answers() {
    let p = Proj::new();
    // A YAML file with a byte-order mark is read as the document it is.
    let mut bom = b"\xEF\xBB\xBF".to_vec();
    bom.extend_from_slice(CHAIN.as_bytes());
    fs::write(p.path().join("bom.yaml"), &bom).unwrap();
    p.ok(&["run", "bom.yaml", "--dry-run"]);
    // Errors about the seed name the key.
    p.write("p.yaml", CHAIN);
    for set in ["seed=-3", "seed=1.5", "seed=x"] {
        fails_with(
            &p.run(&["run", "p.yaml", "--dry-run", "--set", set]),
            2,
            "seed",
        );
    }
    p.write("f.yaml", &CHAIN.replace("seed: 3", "seed: 2.5"));
    fails_with(&p.run(&["run", "f.yaml", "--dry-run"]), 2, "seed:");
    // A duplicate key inside `model` is an error of that line, not the last value.
    p.write(
        "b.jsonl",
        r#"{"strategy":"svo","p1":0,"v1":10,"p2":-5,"v2":9,"omega2":[1,0.1],"model":{"safety":"none","safety":"hard"}}"#,
    );
    fails_with(
        &p.run(&["simulate", "--input", "b.jsonl"]),
        2,
        "duplicate key `safety`",
    );
    // `plot` of a run without figures says so.
    p.ok(&["run", "p.yaml", "-q"]);
    let runs: serde_json::Value = serde_json::from_str(&p.ok(&["runs", "--json"])).unwrap();
    let id = runs[0]["run_id"].as_str().unwrap();
    fails_with(
        &p.run(&["plot", id, "--out", "figs"]),
        2,
        "has no figures to draw",
    );
}

#[test]
fn a_worker_whose_units_vanish_meanwhile_does_not_exit_0() {
    // What a gc without working locks would do to a worker between two units: its finished
    // unit and its plan removed. The worker must not report success.
    let p = Proj::new();
    let k = planned_square(&p);
    let e = p.path().join("artifacts/square").join(&k);
    let worker = p
        .cmd(&["work", "--stage-key", &k, "-j", "1", "-q"])
        .env("MPCBO_TOY_UNIT_SLEEP_MS", "400")
        .env("MPCBO_STORE_LOCK", "off")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while !e.join("units/000000/unit.json").exists() && t.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(5));
    }
    fs::remove_dir_all(e.join("units/000000")).unwrap();
    fs::remove_file(e.join("stage.json")).unwrap();
    let o = worker.wait_with_output().unwrap();
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("vanished from the store while this worker ran"),
        "{err}"
    );
}
