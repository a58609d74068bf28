//! What the batch commands (`solve-mpc`, `simulate --input`) share: reading an input file of
//! one JSON object per line with a bound on its size, splitting it into numbered lines (a line
//! that is not UTF-8 is an error of that line only), refusing an output that is the input, and
//! the ranges of state values (as strict as the pipeline's params: `sample_scenarios` and
//! `sample_initial_conditions` allow positions -60 ..= 50 m from the entry and speeds
//! 0 ..= 30 m/s, weights 10^-6 ..= 10^6).
use std::io::{Read, Write};
use std::path::Path;
use std::process::ExitCode;

use super::UserError;

/// Largest batch input read (bytes).
pub const MAX_INPUT: u64 = 256 << 20;

/// Positions from the entry (m), as `sample_scenarios`' `p1`, `p2_range`.
pub const POSITION: (f64, f64) = (-60.0, 50.0);
/// Speeds (m/s), as `sample_scenarios`' `v1`, `v2_range`.
pub const SPEED: (f64, f64) = (0.0, 30.0);
/// Weights (linear), as `sample_scenarios`' `log10_omega2_range` (-6 ..= 6).
pub const WEIGHT: (f64, f64) = (1e-6, 1e6);
/// Distances to the conflict point (m) of an MPC state: a position from the entry minus the
/// conflict point's distance, anywhere in or before the zone.
pub const DISTANCE: (f64, f64) = (-200.0, 200.0);

/// Reads `path` whole, at most [`MAX_INPUT`] bytes (`/dev/zero` is refused, not read forever).
pub fn read_input(path: &Path) -> anyhow::Result<Vec<u8>> {
    let f = std::fs::File::open(path)
        .map_err(|e| UserError(format!("cannot open input {}: {e}", path.display())))?;
    let mut bytes = Vec::new();
    f.take(MAX_INPUT + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| UserError(format!("reading {}: {e}", path.display())))?;
    if bytes.len() as u64 > MAX_INPUT {
        return Err(UserError(format!(
            "{}: larger than {} MiB; allowed: at most {} MiB (split the batch)",
            path.display(),
            MAX_INPUT >> 20,
            MAX_INPUT >> 20
        ))
        .into());
    }
    Ok(bytes)
}

/// Refuses a JSON text in which an object (at any depth, e.g. inside `model`) has the same key
/// twice: serde would silently keep the last value.
pub fn check_unique_keys(text: &str) -> Result<(), String> {
    use serde::de::{Deserializer, MapAccess, SeqAccess, Visitor};
    struct Unique;
    impl<'de> serde::Deserialize<'de> for Unique {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            d.deserialize_any(Unique)
        }
    }
    impl<'de> Visitor<'de> for Unique {
        type Value = Unique;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("JSON")
        }
        fn visit_bool<E>(self, _: bool) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_i64<E>(self, _: i64) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_u64<E>(self, _: u64) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_f64<E>(self, _: f64) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_str<E>(self, _: &str) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_unit<E>(self) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_seq<A: SeqAccess<'de>>(self, mut a: A) -> Result<Unique, A::Error> {
            while a.next_element::<Unique>()?.is_some() {}
            Ok(Unique)
        }
        fn visit_map<A: MapAccess<'de>>(self, mut a: A) -> Result<Unique, A::Error> {
            let mut seen = std::collections::BTreeSet::new();
            while let Some(k) = a.next_key::<String>()? {
                if !seen.insert(k.clone()) {
                    return Err(serde::de::Error::custom(format!("duplicate key `{k}`")));
                }
                a.next_value::<Unique>()?;
            }
            Ok(Unique)
        }
    }
    serde_json::from_str::<Unique>(text)
        .map(|_| ())
        .map_err(|e| e.to_string())
}

/// The non-blank lines of `bytes`, numbered from 1: the text, or why it is not text.
pub fn lines(bytes: &[u8]) -> Vec<(usize, Result<&str, String>)> {
    bytes
        .split(|&b| b == b'\n')
        .enumerate()
        .map(|(i, l)| {
            let l = l.strip_suffix(b"\r").unwrap_or(l);
            (
                i + 1,
                std::str::from_utf8(l).map_err(|e| {
                    format!(
                        "not UTF-8 text (invalid byte at column {})",
                        e.valid_up_to() + 1
                    )
                }),
            )
        })
        .filter(|(_, l)| !matches!(l, Ok(t) if t.trim().is_empty()))
        .collect()
}

/// Refuses `output` if it names the same file as `input` (writing would truncate the input).
pub fn refuse_same_file(input: &Path, output: &Path) -> Result<(), UserError> {
    use std::os::unix::fs::MetadataExt;
    let same = match (std::fs::metadata(input), std::fs::metadata(output)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    };
    if same {
        return Err(UserError(format!(
            "--output {} is the input file {}: refusing to overwrite the input",
            output.display(),
            input.display()
        )));
    }
    Ok(())
}

/// Checks that `value` of `field` is finite and within `range`; the error names both.
pub fn check(field: &str, value: f64, range: (f64, f64)) -> Result<(), String> {
    if value.is_finite() && value >= range.0 && value <= range.1 {
        Ok(())
    } else {
        let v = if value != 0.0 && !(1e-4..1e9).contains(&value.abs()) {
            format!("{value:e}")
        } else {
            format!("{value}")
        };
        Err(format!(
            "{field} = {v} is out of range; allowed: {} ..= {}",
            range.0, range.1
        ))
    }
}

/// The initial state, the human's weights and constant CAV weights of a simulation job.
pub fn check_job(job: &crate::sim::Job) -> Result<(), String> {
    let x = &job.x0;
    check("p1", x.p1, POSITION)?;
    check("v1", x.v1, SPEED)?;
    check("p2", x.p2, POSITION)?;
    check("v2", x.v2, SPEED)?;
    check("omega2[0]", job.omega2_true[0], WEIGHT)?;
    check("omega2[1]", job.omega2_true[1], WEIGHT)?;
    if let crate::sim::Strategy::Known { omega1 } | crate::sim::Strategy::Fixed { omega1, .. } =
        &job.strategy
    {
        check("omega1[0]", omega1[0], WEIGHT)?;
        check("omega1[1]", omega1[1], WEIGHT)?;
    }
    Ok(())
}

/// An output write that failed: a closed pipe ends the batch quietly with exit 1, anything
/// else is an error.
pub fn write_failed(e: std::io::Error) -> anyhow::Result<ExitCode> {
    if e.kind() == std::io::ErrorKind::BrokenPipe {
        return Ok(ExitCode::from(1));
    }
    Err(anyhow::Error::new(e).context("writing output"))
}

/// Ends a batch whose rows are written: flushes `out`, and with `n_bad` error lines says so
/// on stderr and exits with [`super::EXIT_USAGE`].
pub fn finish(out: &mut dyn Write, n_bad: usize, input: &Path) -> anyhow::Result<ExitCode> {
    if let Err(e) = out.flush() {
        return write_failed(e);
    }
    if n_bad > 0 {
        errln!(
            "error: {n_bad} bad line(s) in {} (see the error lines in the output)",
            input.display()
        );
        return Ok(ExitCode::from(super::EXIT_USAGE));
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn duplicate_keys_at_any_depth_are_refused() {
        assert!(check_unique_keys(r#"{"a": 1, "model": {"b": [1, {"c": 2}]}}"#).is_ok());
        let e = check_unique_keys(r#"{"a": 1, "model": {"x": 1, "x": 2}}"#).unwrap_err();
        assert!(e.contains("duplicate key `x`"), "{e}");
    }
    use crate::pipeline::Registry;

    #[test]
    fn lines_are_numbered_and_bad_utf8_is_an_error_of_its_line_only() {
        let v = lines(b"a\n\n  \nb\xff\r\nc\r\n");
        assert_eq!(v.len(), 3);
        assert_eq!(v[0], (1, Ok("a")));
        assert_eq!(v[1].0, 4);
        assert!(v[1].1.as_ref().unwrap_err().contains("column 2"));
        assert_eq!(v[2], (5, Ok("c")));
    }

    #[test]
    fn the_ranges_are_the_pipelines() {
        let r = crate::stages::registry();
        let k = Registry::get(&r, "sample_scenarios").unwrap();
        let ok = |p: serde_json::Value| k.build(&p).is_ok();
        assert!(ok(serde_json::json!({"p1": POSITION.0, "v1": SPEED.1})));
        assert!(ok(serde_json::json!({"p1": POSITION.1, "v1": SPEED.0})));
        assert!(!ok(serde_json::json!({"p1": POSITION.1 + 0.1})));
        assert!(!ok(serde_json::json!({"v1": SPEED.1 + 0.1})));
        assert!(!ok(serde_json::json!({"log10_omega2_range": [-6.1, 0.0]})));
        assert!(ok(serde_json::json!({"log10_omega2_range": [-6.0, 6.0]})));
    }
}
