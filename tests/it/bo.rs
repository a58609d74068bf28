//! `mpcbo bench bo` through the binary: JSON shape, and bad input exits with code 2.
use super::common::{text, Proj};

#[test]
fn bench_bo_json_has_one_object_per_function_with_ordered_quartiles() {
    let out = Proj::new().ok(&["bench", "bo", "--seeds", "2", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let obj = v.as_object().unwrap();
    let names = [
        "branin",
        "six_hump_camel",
        "goldstein_price",
        "log_goldstein_price",
        "rosenbrock",
        "noisy_branin",
    ];
    assert_eq!(obj.len(), names.len(), "{v}");
    for n in names {
        let row = &obj[n];
        let num = |k: &str| {
            row[k]
                .as_f64()
                .unwrap_or_else(|| panic!("{n}.{k} missing in {row}"))
        };
        let (q25, med, q75) = (num("q25"), num("median_regret"), num("q75"));
        assert!(0.0 <= q25 && q25 <= med && med <= q75, "{n}: {row}");
        assert!(num("wall_s_median") > 0.0, "{n}: {row}");
    }
}

#[test]
fn bench_bo_rejects_bad_settings_with_exit_code_2() {
    let proj = Proj::new();
    let with_settings = &["bench", "bo", "--seeds", "1", "--settings", "bo.yaml"];
    proj.write("bo.yaml", "j_max: 3\nj_inti: 2\n");
    let out = proj.run(with_settings);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("j_inti"));
    proj.write("bo.yaml", "j_init: 0\n");
    let out = proj.run(with_settings);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("j_init"));
    let out = proj.run(&["bench", "bo", "--seeds", "0"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn bench_bo_first_seed_selects_the_seeds_run() {
    // Seeds 0..2 = the union of seeds 0..1 and 1..2: the two one-seed medians are the
    // two-seed quartile extremes (linear interpolation: q25 and q75 lie between them).
    let proj = Proj::new();
    let median = |args: &[&str]| {
        let all = [&["bench", "bo", "--json", "--function", "branin"], args].concat();
        let v: serde_json::Value = serde_json::from_str(&proj.ok(&all)).unwrap();
        let row = v["branin"].clone();
        (row["median_regret"].as_f64().unwrap(), row)
    };
    let (a, ra) = median(&["--seeds", "1"]);
    let (b, rb) = median(&["--seeds", "1", "--first-seed", "1"]);
    let (m, r2) = median(&["--seeds", "2"]);
    assert_eq!(ra["first_seed"], 0);
    assert_eq!(rb["first_seed"], 1);
    assert_ne!(a, b, "seeds 0 and 1 gave the same regret");
    assert!((m - 0.5 * (a + b)).abs() <= 1e-12 * (a + b), "{a} {b} {r2}");
}
