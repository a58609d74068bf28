//! `mpcbo simulate` through the real binary: single runs, batches, trajectories, bad input.
use std::path::{Path, PathBuf};

use crate::common::{authors_table, mpcbo_run, text};

fn linear_table(dir: &Path) -> PathBuf {
    let p = dir.join("map.csv");
    let mut text = String::from("log10_h_u,log10_h_v,log10_a_u,log10_a_v\n");
    for i in 0..5 {
        for j in 0..5 {
            let (u, v) = (-2.0 + i as f64, -2.0 + j as f64);
            text += &format!("{u},{v},{},{}\n", 0.1 * u, 0.5 + 0.2 * v);
        }
    }
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn single_run_prints_its_outcome_and_writes_a_trajectory() {
    let dir = tempfile::tempdir().unwrap();
    let tr = dir.path().join("tr.parquet");
    let o = mpcbo_run(&[
        "simulate",
        "--strategy",
        "known",
        "--omega1",
        "1,10",
        "--omega2",
        "1,1",
        "--p1",
        "0",
        "--v1",
        "10",
        "--p2",
        "-5",
        "--v2",
        "8",
        "--trajectory",
        tr.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for key in [
        "t_f", "energy", "d_min", "safe", "cost", "cost_bo", "steps", "first",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    let t_f = v["t_f"].as_f64().unwrap();
    let steps = v["steps"].as_u64().unwrap() as f64;
    assert!(t_f > (steps - 1.0) * 0.2 - 1e-9 && t_f <= steps * 0.2 + 1e-9);
    assert!(["cav", "hdv", "none"].contains(&v["first"].as_str().unwrap()));
    assert!(std::fs::metadata(&tr).unwrap().len() > 0);
}

#[test]
fn batch_keeps_input_order_and_matches_single_runs() {
    let dir = tempfile::tempdir().unwrap();
    let map = linear_table(dir.path());
    let input = dir.path().join("in.jsonl");
    let lines = [
        r#"{"strategy":"known","p1":3,"v1":7,"p2":2,"v2":9,"omega1":[0.5,20],"omega2":[0.3,4],"steps_max":300}"#,
        r#"{"strategy":"svo","p1":0,"v1":10,"p2":-4,"v2":11,"omega2":[2,0.05],"steps_max":200}"#,
        r#"{"strategy":"bayopt","p1":0,"v1":10,"p2":6,"v2":6,"omega2":[0.02,30],"steps_max":200}"#,
        r#"{"strategy":"fixed","p1":0,"v1":10,"p2":1,"v2":7,"omega1":[1,5],"hdv":"true","omega2":[1,1],"steps_max":200}"#,
    ];
    std::fs::write(&input, lines.join("\n") + "\n").unwrap();
    let out1 = dir.path().join("out1.jsonl");
    let out2 = dir.path().join("out2.jsonl");
    for (threads, out) in [("1", &out1), ("2", &out2)] {
        let o = mpcbo_run(&[
            "simulate",
            "--input",
            input.to_str().unwrap(),
            "--map",
            map.to_str().unwrap(),
            "--threads",
            threads,
            "--output",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", text(&o.stderr));
    }
    let lines = std::fs::read_to_string(&out1).unwrap();
    assert_eq!(
        lines,
        std::fs::read_to_string(&out2).unwrap(),
        "thread count changed a result"
    );
    let rows: Vec<serde_json::Value> = lines
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), 4);
    // Line 2 as a single run gives the same outcome (the svo run reports its angle).
    let o = mpcbo_run(&[
        "simulate",
        "--strategy",
        "svo",
        "--p1",
        "0",
        "--v1",
        "10",
        "--p2",
        "-4",
        "--v2",
        "11",
        "--omega2",
        "2,0.05",
        "--steps-max",
        "200",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let single: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(single, rows[1]);
    assert!(rows[1]["phi"].is_f64() && rows[0]["phi"].is_null());
    // The known run uses the given weights, the fixed run the true HDV weights.
    assert_eq!(
        (rows[0]["a_u"].as_f64(), rows[0]["h_v"].as_f64()),
        (Some(0.5), Some(4.0))
    );
    assert_eq!(
        (rows[3]["a_v"].as_f64(), rows[3]["h_u"].as_f64()),
        (Some(5.0), Some(1.0))
    );
}

#[test]
fn bad_input_names_the_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.jsonl");
    let ok = r#"{"strategy":"svo","p1":0,"v1":10,"p2":0,"v2":9,"omega2":[1,1]}"#;
    let cases = [
        (
            r#"{"strategy":"fast","p1":0,"v1":10,"p2":0,"v2":9,"omega2":[1,1]}"#,
            "fast",
        ),
        (
            r#"{"strategy":"svo","p1":0,"v1":10,"p2":0,"v2":-2,"omega2":[1,1]}"#,
            "v2",
        ),
        (
            r#"{"strategy":"known","p1":0,"v1":10,"p2":0,"v2":9,"omega2":[1,1]}"#,
            "omega1",
        ),
        (
            r#"{"strategy":"svo","p1":0,"v1":10,"p2":0,"v2":9}"#,
            "omega2",
        ),
        (
            r#"{"strategy":"svo","p1":0,"v1":10,"p2":0,"v2":9,"omega2":[1,1],"speed":3}"#,
            "speed",
        ),
        (
            r#"{"strategy":"bayopt","p1":0,"v1":10,"p2":0,"v2":9,"omega2":[1,1]}"#,
            "--map",
        ),
    ];
    for (bad, field) in cases {
        std::fs::write(&input, format!("{ok}\n{bad}\n")).unwrap();
        let o = mpcbo_run(&["simulate", "--input", input.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "{bad}: {}", text(&o.stderr));
        let e = text(&o.stderr);
        assert!(e.contains("line 2") && e.contains(field), "{bad}: {e}");
        // Every line is processed: the good one's outcome, then the bad one's error line.
        let out = String::from_utf8_lossy(&o.stdout).to_string();
        let lines: Vec<&str> = out.lines().collect();
        assert_eq!(lines.len(), 2, "{out}");
        assert!(lines[0].contains("\"safe\""), "{out}");
        assert!(
            lines[1].starts_with("{\"error\"") && lines[1].contains(field),
            "{out}"
        );
    }
    // A map that is not a full grid.
    let map = dir.path().join("holes.csv");
    std::fs::write(
        &map,
        "log10_h_u,log10_h_v,log10_a_u,log10_a_v\n0,0,0,0\n1,0,0,0\n0,1,0,0\n",
    )
    .unwrap();
    std::fs::write(&input, format!("{ok}\n")).unwrap();
    let o = mpcbo_run(&[
        "simulate",
        "--input",
        input.to_str().unwrap(),
        "--map",
        map.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        text(&o.stderr).contains("not a full grid"),
        "{}",
        text(&o.stderr)
    );
    // Flags of a single run.
    let o = mpcbo_run(&[
        "simulate",
        "--strategy",
        "known",
        "--omega1",
        "1,-1",
        "--omega2",
        "1,1",
        "--p1",
        "0",
        "--v1",
        "1",
        "--p2",
        "0",
        "--v2",
        "1",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("--omega1"));
}

#[test]
fn bayopt_runs_with_the_authors_table() {
    let Some(table) = authors_table() else {
        eprintln!("skipped: the authors' table is not next to this checkout");
        return;
    };
    let o = mpcbo_run(&[
        "simulate",
        "--strategy",
        "bayopt",
        "--map",
        table.to_str().unwrap(),
        "--p1",
        "0",
        "--v1",
        "10",
        "--p2",
        "3",
        "--v2",
        "8",
        "--omega2",
        "0.5,2",
        "--steps-max",
        "200",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["estimator_iterations"].as_u64().unwrap() > 0);
    // The authors' CAV weights are within 10^[-1, 3] on their grid.
    let a_v = v["a_v"].as_f64().unwrap();
    assert!(a_v > 0.1 && a_v < 1e3, "{a_v}");
}

/// The lines of a batch of the evaluation's strategies under `authors-sim`, spread over
/// starts and human weights by a golden-ratio sequence.
fn evaluation_batch(n: usize) -> String {
    let frac = |v: f64| v - v.floor();
    (0..n)
        .map(|i| {
            let t = i as f64;
            let strategy = if i % 2 == 0 { "svo" } else { "bayopt" };
            let p2 = -35.0 + 10.0 * frac(t * 0.618_034);
            let v2 = 8.0 + 4.0 * frac(t * 0.414_214);
            let w = |g: f64| libm::pow(10.0, -2.0 + 4.0 * frac(t * g));
            format!(
                r#"{{"strategy":"{strategy}","p1":-30,"v1":10,"p2":{p2},"v2":{v2},"omega2":[{},{}],"model":"authors-sim"}}"#,
                w(0.732_051),
                w(0.236_068)
            )
        })
        .collect::<Vec<_>>()
        .join("\n")
        + "\n"
}

/// A result must not depend on which variant of an elementary function the platform's libm
/// picks for the CPU: glibc picks FMA variants of `log`, `exp`, `sin` and others at run time,
/// and its tunables can turn them off. With glibc's functions (the build before
/// `crate::float`), 28 of such a batch's 120 loops ended differently with FMA off. (Where the
/// libm is not glibc's or the CPU has no FMA, the two runs are alike and the test shows
/// nothing.)
#[test]
fn results_do_not_depend_on_the_cpus_fma() {
    let dir = tempfile::tempdir().unwrap();
    let map = linear_table(dir.path());
    let input = dir.path().join("in.jsonl");
    std::fs::write(&input, evaluation_batch(120)).unwrap();
    let run = |tunables: Option<&str>, name: &str| {
        let out = dir.path().join(name);
        let mut c = crate::common::mpcbo();
        c.args(["simulate", "--input", input.to_str().unwrap()])
            .args(["--map", map.to_str().unwrap(), "--threads", "1"])
            .args(["--output", out.to_str().unwrap()]);
        match tunables {
            Some(t) => c.env("GLIBC_TUNABLES", t),
            None => c.env_remove("GLIBC_TUNABLES"),
        };
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", text(&o.stderr));
        std::fs::read_to_string(out).unwrap()
    };
    let fma = run(None, "fma.jsonl");
    assert_eq!(fma.lines().count(), 120);
    let no_fma = run(Some("glibc.cpu.hwcaps=-AVX2,-FMA"), "no-fma.jsonl");
    let changed = fma
        .lines()
        .zip(no_fma.lines())
        .filter(|(a, b)| a != b)
        .count();
    assert_eq!(changed, 0, "{changed} of 120 loops changed with FMA off");
}
