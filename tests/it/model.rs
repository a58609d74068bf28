//! The model options through the binary (SPEC sec. 9): the report's trajectory figure is
//! simulated under the evaluation's recorded model, and `simulate` takes presets and options.
use std::fs;
use std::path::Path;

use arrow_array::{Array, Float64Array, RecordBatch};
use mpcbo::pipeline::store::read_parquet;

use crate::common::{text, Proj};

/// A 3x3 table in log10 weights (CSV with a header).
const TABLE: &str = "log10_h_u,log10_h_v,log10_a_u,log10_a_v
-2,-2,-1,0.5
-2,0,-0.5,1
-2,2,0,1.5
0,-2,-0.5,0.3
0,0,0,0.8
0,2,0.5,1.2
2,-2,0,0.2
2,0,0.5,0.6
2,2,1,1
";

fn pipeline(model: &str) -> String {
    format!(
        "seed: 3
stages:
  map:
    kind: weight_table
    params: {{path: table.csv, format: csv}}
  scenarios:
    kind: sample_scenarios
    params: {{n: 16}}
  evaluation:
    kind: evaluate
    inputs: {{scenarios: scenarios, map: map}}
    params:
      strategies: [bayopt, svo]
      shard_size: 8
      sim: {{steps_max: 200, model: {model}}}
  statistics:
    kind: statistics
    inputs: {{evaluation: evaluation}}
    params: {{bootstrap_resamples: 200}}
  figure_trajectories:
    kind: human_trajectories
    inputs: {{evaluation: evaluation, map: map}}
"
    )
}

fn col(b: &RecordBatch, name: &str) -> Vec<f64> {
    let c = b.column_by_name(name).expect(name);
    let f = c.as_any().downcast_ref::<Float64Array>().unwrap();
    (0..f.len()).map(|i| f.value(i)).collect()
}

/// The rows of the report's trajectory figure: the `figure_trajectories` stage's table.
fn report_trajectories(store: &Path) -> RecordBatch {
    let dir = fs::read_dir(store.join("figure_trajectories"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    assert!(
        fs::read_dir(store.join("reports")).unwrap().any(|d| d
            .unwrap()
            .path()
            .join("trajectories.png")
            .is_file()),
        "the report draws the figure"
    );
    read_parquet(&dir.join("steps.parquet")).unwrap().0
}

/// The figure's altruistic human (scenario 0 of the stage's steps) by `mpcbo simulate`.
fn simulated(p: &Proj, options: &[&str]) -> RecordBatch {
    let h = format!("{0},{0}", libm::pow(10f64, -1.5));
    let mut args = vec![
        "simulate",
        "--strategy",
        "bayopt",
        "--p1",
        "0",
        "--v1",
        "10",
        "--p2",
        "0",
        "--v2",
        "10",
        "--omega2",
        &h,
        "--map",
        "table.csv",
        "--steps-max",
        "200",
        "--trajectory",
        "t.parquet",
    ];
    args.extend_from_slice(options);
    p.ok(&args);
    read_parquet(&p.path().join("t.parquet")).unwrap().0
}

#[test]
fn report_trajectories_follow_the_evaluations_model() {
    let p = Proj::new();
    p.write("table.csv", TABLE);
    p.write(
        "p.yaml",
        &pipeline("{irl_features: weighted, hdv_root: smallest}"),
    );
    p.ok(&["run", "p.yaml", "--store", "s", "--quiet"]);
    let fig = report_trajectories(&p.path().join("s"));
    let n0 = (0..fig.num_rows())
        .filter(|&i| {
            let s = fig.column_by_name("scenario").unwrap();
            s.as_any()
                .downcast_ref::<arrow_array::UInt32Array>()
                .unwrap()
                .value(i)
                == 0
        })
        .count();
    let same = simulated(
        &p,
        &[
            "--model-option",
            "irl_features=weighted",
            "--model-option",
            "hdv_root=smallest",
        ],
    );
    assert_eq!(same.num_rows(), n0, "one row per step of scenario 0");
    for c in ["p1", "v1", "p2", "v2", "a_u", "a_v", "h_u", "h_v"] {
        assert_eq!(col(&fig, c)[..n0], col(&same, c)[..], "column {c}");
    }
    // SPEC's model draws another figure: the test would see a default-model figure
    let spec = simulated(&p, &[]);
    assert_ne!(
        col(&spec, "h_v")[..spec.num_rows().min(n0)],
        col(&fig, "h_v")[..spec.num_rows().min(n0)]
    );
}

#[test]
fn simulate_takes_presets_on_the_command_line_and_on_batch_lines() {
    let p = Proj::new();
    let line = |model: &str| {
        format!(
            "{{\"strategy\":\"svo\",\"p1\":0,\"v1\":10,\"p2\":-3,\"v2\":9,\"omega2\":[0.5,2],\"steps_max\":200{model}}}\n"
        )
    };
    let spelled = r#","model":{"hdv_perception":"hdv_conflict","hdv_root":"smallest","irl_rescale":"log_power","irl_features":"weighted","irl_prediction":"unclamped","irl_stop":"euclidean","svo_features":"weighted","svo_prediction":"unclamped","accounting":"authors","hdv_speed_bound":"none","safety_margin":0.0001}"#;
    p.write(
        "b.jsonl",
        &[line(""), line(r#","model":"authors-sim""#), line(spelled)].concat(),
    );
    let out = p.ok(&["simulate", "--input", "b.jsonl", "--threads", "1"]);
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 3);
    assert_ne!(lines[0], lines[1], "the preset changes the run");
    assert_eq!(
        lines[1], lines[2],
        "a preset equals its options spelled out"
    );
    let flag = p.ok(&[
        "simulate",
        "--input",
        "b.jsonl",
        "--threads",
        "1",
        "--model",
        "authors-sim",
    ]);
    assert_eq!(
        flag.lines().next(),
        Some(lines[1]),
        "--model is the default of a line"
    );
    let bad = p.run(&["simulate", "--input", "b.jsonl", "--model", "authors"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(
        text(&bad.stderr).contains("authors-bo"),
        "{}",
        text(&bad.stderr)
    );
}

/// docs/parameters.md is what `mpcbo kinds --markdown` prints (regenerate it with that).
#[test]
fn the_parameter_reference_is_current() {
    let p = Proj::new();
    let now = p.ok(&["kinds", "--markdown"]);
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/parameters.md");
    let doc = fs::read_to_string(&file).unwrap();
    assert!(
        now == doc,
        "docs/parameters.md is stale: run `mpcbo kinds --markdown > docs/parameters.md`"
    );
    assert!(now.contains("## `bo_grid`") && now.contains("`hdv_root`"));
}

/// The one artifact directory of stage `name` in `store`.
fn artifact_dir(store: &Path, name: &str) -> std::path::PathBuf {
    let mut dirs: Vec<_> = fs::read_dir(store.join(name))
        .unwrap()
        .map(|d| d.unwrap().path())
        .filter(|d| d.join("manifest.json").is_file())
        .collect();
    assert_eq!(dirs.len(), 1, "one artifact of {name}");
    dirs.pop().unwrap()
}

/// (safe, cost bits, d_min bits) per (scenario, strategy) of a table with those columns.
fn outcomes(b: &RecordBatch) -> std::collections::BTreeMap<(u32, String), (bool, u64, u64)> {
    let sc = b.column_by_name("scenario").unwrap();
    let sc = sc
        .as_any()
        .downcast_ref::<arrow_array::UInt32Array>()
        .unwrap();
    let st = b.column_by_name("strategy").unwrap();
    let st = st
        .as_any()
        .downcast_ref::<arrow_array::StringArray>()
        .unwrap();
    let safe = b.column_by_name("safe").unwrap();
    let safe = safe
        .as_any()
        .downcast_ref::<arrow_array::BooleanArray>()
        .unwrap();
    let (cost, d_min) = (col(b, "cost"), col(b, "d_min"));
    (0..b.num_rows())
        .map(|i| {
            let key = (sc.value(i), st.value(i).to_string());
            (key, (safe.value(i), cost[i].to_bits(), d_min[i].to_bits()))
        })
        .collect()
}

/// `failure_trajectories` draws the first unsafe runs of an evaluation under a noisy human:
/// the scenarios are those the evaluation counted unsafe, every re-run has the recorded
/// outcome, the recorded steps' smallest separation is the outcome's D_min, the report (made
/// before the stage was added) is redrawn with it, and a stage wired to other scenarios than
/// the evaluation's is refused.
#[test]
fn failure_trajectories_redraw_what_the_evaluation_counted() {
    let p = Proj::new();
    p.write("table.csv", TABLE);
    let failure = "
  failure:
    kind: failure_trajectories
    inputs: {evaluation: evaluation, scenarios: scenarios, map: map}
    params: {n: 2}
";
    let without = pipeline("{hdv_action_noise: 1.0}").replace("n: 16", "n: 48");
    p.write("p.yaml", &without);
    p.ok(&["run", "p.yaml", "--store", "s", "--quiet"]);
    let store = p.path().join("s");
    let reports = || -> Vec<std::path::PathBuf> {
        fs::read_dir(store.join("reports"))
            .unwrap()
            .map(|d| d.unwrap().path())
            .collect()
    };
    let before = reports();
    assert_eq!(before.len(), 1);
    assert!(!fs::read_to_string(before[0].join("report.md"))
        .unwrap()
        .contains("## A failure"));
    // the same statistics with a failure stage added: the report is redrawn, not kept
    p.write("p.yaml", &(without + failure));
    p.ok(&["run", "p.yaml", "--store", "s", "--quiet"]);
    assert_eq!(reports(), before, "one report, under the statistics' key");
    let eval = read_parquet(&artifact_dir(&store, "evaluation").join("runs.parquet"))
        .unwrap()
        .0;
    let eval = outcomes(&eval);
    let unsafe_ids: Vec<u32> = eval
        .iter()
        .filter(|((_, st), (safe, _, _))| st == "bayopt" && !safe)
        .map(|((id, _), _)| *id)
        .collect();
    assert!(
        unsafe_ids.len() >= 2,
        "the noisy human makes failures: {unsafe_ids:?}"
    );
    let dir = artifact_dir(&store, "failure");
    let drawn = outcomes(&read_parquet(&dir.join("outcomes.parquet")).unwrap().0);
    let want: Vec<(u32, String)> = unsafe_ids[..2]
        .iter()
        .flat_map(|&id| [(id, "bayopt".to_string()), (id, "svo".to_string())])
        .collect();
    assert_eq!(drawn.keys().cloned().collect::<Vec<_>>(), want);
    for (k, v) in &drawn {
        assert_eq!(
            Some(v),
            eval.get(k),
            "{k:?}: the re-run has the recorded outcome"
        );
    }
    let steps = read_parquet(&dir.join("steps.parquet")).unwrap().0;
    let (sep, sc) = (
        col(&steps, "separation"),
        steps.column_by_name("scenario").unwrap(),
    );
    let sc = sc
        .as_any()
        .downcast_ref::<arrow_array::UInt32Array>()
        .unwrap();
    let st = steps.column_by_name("strategy").unwrap();
    let st = st
        .as_any()
        .downcast_ref::<arrow_array::StringArray>()
        .unwrap();
    for ((id, strategy), (_, _, d_min)) in &drawn {
        let min = (0..steps.num_rows())
            .filter(|&i| sc.value(i) == *id && st.value(i) == strategy)
            .map(|i| sep[i])
            .fold(f64::INFINITY, f64::min);
        assert_eq!(
            min.to_bits(),
            *d_min,
            "scenario {id} under {strategy}: D_min"
        );
    }
    assert!(
        before[0].join("failure.png").is_file(),
        "the report draws the failure"
    );
    let md = fs::read_to_string(before[0].join("report.md")).unwrap();
    assert!(md.contains("## A failure"), "{md}");

    let wrong = p.run(&[
        "run",
        "p.yaml",
        "--store",
        "s",
        "--quiet",
        "--set",
        "stages.other={kind: sample_scenarios, params: {n: 8}}",
        "--set",
        "stages.failure.inputs.scenarios=other",
    ]);
    assert!(!wrong.status.success());
    let err = text(&wrong.stderr);
    assert!(err.contains("wire the evaluation's `scenarios`"), "{err}");
}
