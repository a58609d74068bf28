//! `mpcbo solve-mpc`: solves the game-theoretic MPC (SPEC sec. 2) for states read from a JSONL
//! file, one output line per input line. A malformed line gives an error line naming its line
//! number (a line that is not UTF-8 too); the other lines are still solved, and the exit code
//! is then 2. State values are range-checked as strictly as the pipeline's params.
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use serde::Deserialize;

use super::batch::{self, DISTANCE, SPEED, WEIGHT};
use super::UserError;
use crate::model::Scenario;
use crate::mpc::{Mpc, MpcSettings, MpcState, MpcWeights, SolverKind, NU};

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum SolverArg {
    /// Dense interior point (default).
    Dense,
    /// SQP with Clarabel QPs.
    ClarabelSqp,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// JSONL file, one state per line: d1, v1, d2, v2, a_u, a_v, h_u, h_v, optional s
    /// (default 1000) and u0 (20 floats: u1_0..u1_9 then u2_0..u2_9; default zeros).
    #[arg(long)]
    pub input: PathBuf,
    /// Which solver to use.
    #[arg(long, value_enum, default_value = "dense")]
    pub solver: SolverArg,
    /// Output JSONL file (stdout if absent).
    #[arg(long)]
    pub output: Option<PathBuf>,
}

/// One input line.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct InputLine {
    d1: f64,
    v1: f64,
    d2: f64,
    v2: f64,
    a_u: f64,
    a_v: f64,
    h_u: f64,
    h_v: f64,
    #[serde(default)]
    s: Option<f64>,
    #[serde(default)]
    u0: Option<Vec<f64>>,
}

/// Parses and checks one line; the error says what is wrong and the allowed range.
fn parse_line(text: &str) -> Result<(MpcState, MpcWeights, [f64; NU]), String> {
    let l: InputLine = super::batch::check_unique_keys(text)
        .and_then(|()| serde_json::from_str(text).map_err(|e| e.to_string()))
        .map_err(|e| format!("invalid JSON state: {e}"))?;
    let w = MpcWeights {
        a_u: l.a_u,
        a_v: l.a_v,
        h_u: l.h_u,
        h_v: l.h_v,
        s: l.s.unwrap_or(1000.0),
    };
    for (name, v) in [
        ("a_u", w.a_u),
        ("a_v", w.a_v),
        ("h_u", w.h_u),
        ("h_v", w.h_v),
    ] {
        batch::check(name, v, WEIGHT)?;
    }
    batch::check("s", w.s, (1e-6, 1e9))?;
    batch::check("d1", l.d1, DISTANCE)?;
    batch::check("d2", l.d2, DISTANCE)?;
    batch::check("v1", l.v1, SPEED)?;
    batch::check("v2", l.v2, SPEED)?;
    let mut u0 = [0.0; NU];
    if let Some(v) = l.u0 {
        if v.len() != NU {
            return Err(format!(
                "`u0` has {} entries: allowed exactly {NU} (u1_0..u1_9 then u2_0..u2_9)",
                v.len()
            ));
        }
        for (i, &x) in v.iter().enumerate() {
            batch::check(&format!("u0[{i}]"), x, (-100.0, 100.0))?;
        }
        u0.copy_from_slice(&v);
    }
    Ok((
        MpcState {
            d1: l.d1,
            v1: l.v1,
            d2: l.d2,
            v2: l.v2,
        },
        w,
        u0,
    ))
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let settings = MpcSettings {
        solver: match args.solver {
            SolverArg::Dense => SolverKind::Dense,
            SolverArg::ClarabelSqp => SolverKind::ClarabelSqp,
        },
        ..Default::default()
    };
    settings.validate().map_err(|e| UserError(e.to_string()))?;
    if let Some(p) = &args.output {
        batch::refuse_same_file(&args.input, p)?;
    }
    let bytes = batch::read_input(&args.input)?;
    let mut out: Box<dyn Write> = match &args.output {
        Some(p) => Box::new(BufWriter::new(File::create(p).map_err(|e| {
            UserError(format!("cannot create output {}: {e}", p.display()))
        })?)),
        None => Box::new(BufWriter::new(std::io::stdout().lock())),
    };
    let mut mpc = Mpc::new(Scenario::default(), settings);
    let mut n_bad = 0usize;
    for (lineno, text) in batch::lines(&bytes) {
        let row = match text.and_then(parse_line) {
            Ok((x, w, u0)) => {
                let t = Instant::now();
                let sol = mpc.solve_from(&x, &w, &u0);
                let solve_us = t.elapsed().as_secs_f64() * 1e6;
                serde_json::json!({
                    "line": lineno,
                    "objective": mpc.problem(&x, &w).objective(&sol.u),
                    "u": sol.u.to_vec(),
                    "status": sol.status.as_str(),
                    "max_violation": sol.max_violation,
                    "iterations": sol.iterations,
                    "solve_us": solve_us,
                })
            }
            Err(msg) => {
                n_bad += 1;
                serde_json::json!({ "line": lineno, "error": format!("{}:{lineno}: {msg}", args.input.display()) })
            }
        };
        if let Err(e) = writeln!(out, "{row}") {
            return batch::write_failed(e);
        }
    }
    batch::finish(&mut out, n_bad, &args.input)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_line_defaults_and_errors() {
        let (x, w, u0) =
            parse_line(r#"{"d1":-20,"v1":5,"d2":-30,"v2":6,"a_u":1,"a_v":1,"h_u":1,"h_v":1}"#)
                .unwrap();
        assert_eq!(x.d1, -20.0);
        assert_eq!(w.s, 1000.0);
        assert_eq!(u0, [0.0; NU]);
        let e = parse_line(
            r#"{"d1":-20,"v1":5,"d2":-30,"v2":6,"a_u":1,"a_v":1,"h_u":1,"h_v":1,"u0":[1,2]}"#,
        )
        .unwrap_err();
        assert!(e.contains("u0") && e.contains("20"), "{e}");
        let e = parse_line(r#"{"d1":-20,"v1":5,"d2":-30,"v2":6,"a_u":-1,"a_v":1,"h_u":1,"h_v":1}"#)
            .unwrap_err();
        assert!(e.contains("a_u"), "{e}");
        let e = parse_line(r#"{"d1":-20,"v1":5}"#).unwrap_err();
        assert!(e.contains("d2"), "{e}");
    }
}
