//! `mpcbo solve-mpc` through the binary: good lines are solved, a malformed line yields an
//! error line naming its number, and the exit code is then 2.
use crate::common::mpcbo;

#[test]
fn solve_mpc_solves_good_lines_and_reports_malformed_ones() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("states.jsonl");
    let output = dir.path().join("out.jsonl");
    let u0: Vec<String> = (0..20).map(|_| "0.5".to_string()).collect();
    std::fs::write(
        &input,
        format!(
            "{}\n{}\n{}\n{}\n",
            r#"{"d1": -30, "v1": 8, "d2": -40, "v2": 9, "a_u": 1, "a_v": 1, "h_u": 1, "h_v": 1}"#,
            r#"{"d1": -30, "v1": 8, "d2": -40, "a_u": 1, "a_v": 1, "h_u": 1, "h_v": 1}"#,
            format_args!(
                r#"{{"d1": -20, "v1": 5, "d2": -25, "v2": 6, "a_u": 0.1, "a_v": 10, "h_u": 2, "h_v": 0.5, "s": 1000, "u0": [{}]}}"#,
                u0.join(",")
            ),
            r#"{"d1": -3, "v1": 10, "d2": -3, "v2": 10, "a_u": 1, "a_v": 1, "h_u": 1, "h_v": 1}"#,
        ),
    )
    .unwrap();
    for solver in ["dense", "clarabel-sqp"] {
        let out = mpcbo()
            .args(["solve-mpc", "--input"])
            .arg(&input)
            .args(["--solver", solver, "--output"])
            .arg(&output)
            .output()
            .unwrap();
        assert_eq!(
            out.status.code(),
            Some(2),
            "stderr: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = std::fs::read_to_string(&output).unwrap();
        let rows: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(rows.len(), 4);
        for (i, row) in rows.iter().enumerate() {
            assert_eq!(row["line"], i + 1);
        }
        let err = rows[1]["error"].as_str().unwrap();
        assert!(err.contains(":2:") && err.contains("v2"), "{err}");
        for row in [&rows[0], &rows[2], &rows[3]] {
            assert_eq!(row["u"].as_array().unwrap().len(), 20);
            assert!(row["objective"].as_f64().unwrap().is_finite());
            assert!(row["solve_us"].as_f64().unwrap() > 0.0);
            assert!(row["iterations"].as_u64().unwrap() >= 1);
        }
        assert_eq!(rows[0]["status"], "solved");
        assert_eq!(rows[0]["max_violation"], 0.0);
        assert_eq!(rows[2]["status"], "solved");
        // both 3 m before the conflict at 10 m/s: cannot be made safe
        assert_eq!(rows[3]["status"], "elastic");
        assert!(rows[3]["max_violation"].as_f64().unwrap() > 0.0);
        // the CAV's planned accelerations respect the bounds
        for a in rows[0]["u"].as_array().unwrap() {
            let a = a.as_f64().unwrap();
            assert!((-5.0..=3.0).contains(&a));
        }
    }
}

#[test]
fn solve_mpc_all_good_lines_to_stdout_exit_zero() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("states.jsonl");
    std::fs::write(&input, "{\"d1\": -30, \"v1\": 8, \"d2\": -40, \"v2\": 9, \"a_u\": 1, \"a_v\": 1, \"h_u\": 1, \"h_v\": 1}\n\n").unwrap();
    let out = mpcbo()
        .args(["solve-mpc", "--input"])
        .arg(&input)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0));
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.lines().count(), 1);
    let row: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    assert_eq!(row["status"], "solved");
}

#[test]
fn solve_mpc_missing_input_is_a_user_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = mpcbo()
        .args(["solve-mpc", "--input"])
        .arg(dir.path().join("nope.jsonl"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("nope.jsonl"));
}
