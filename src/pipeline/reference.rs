//! What a kind's validation allows for each parameter, read off the validator itself: each
//! leaf of the default params is set to probe values (extreme numbers, an unknown string)
//! and what the error says is allowed is kept. The reference therefore cannot drift from the
//! checks: there is no second table of ranges to keep in step.
use serde_json::Value;

use super::stage::{KindInfo, ParamError};

/// One leaf of a kind's params.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamRange {
    /// Dotted path inside `params`.
    pub path: String,
    /// The resolved default.
    pub default: Value,
    /// What the validator says is allowed, from its messages for the probe values (several
    /// checks joined with `; `); `None` if it accepted every probe.
    pub allowed: Option<String>,
    /// False if the kind resets this leaf to its default ([`Stage::normalized`]): a changed
    /// value leaves the resolved params, and so the key, unchanged.
    ///
    /// [`Stage::normalized`]: super::Stage::normalized
    pub read: bool,
}

/// Every leaf of the default params (objects are walked; a list is one leaf), with what the
/// validator allows for it.
pub fn param_ranges(info: &KindInfo) -> Result<Vec<ParamRange>, ParamError> {
    let defaults = info.defaults()?;
    // Kinds whose defaults are incomplete (a required path) cannot tell what they reset.
    let resolved = info.build(&defaults).ok().map(|s| s.params());
    let mut leaves = Vec::new();
    walk(&defaults, &mut Vec::new(), &mut leaves);
    Ok(leaves
        .into_iter()
        .map(|(path, default)| {
            let mut allowed: Vec<String> = Vec::new();
            for probe in probes(&default) {
                let params = with_leaf(&defaults, &path, probe);
                let Err(e) = info.build(&params) else {
                    continue;
                };
                // A probe beyond the field's type (an integer too large for u32) says
                // nothing about the range.
                if e.message.contains("invalid value: integer") {
                    continue;
                }
                let a = allowed_part(&e.message);
                if !allowed.contains(&a) {
                    allowed.push(a);
                }
            }
            let read = match (&resolved, changed(&default)) {
                (Some(r), Some(c)) => !info
                    .build(&with_leaf(&defaults, &path, c))
                    .is_ok_and(|s| &s.params() == r),
                _ => true,
            };
            ParamRange {
                path: path.join("."),
                default,
                allowed: (!allowed.is_empty()).then(|| allowed.join("; ")),
                read,
            }
        })
        .collect())
}

fn walk(v: &Value, path: &mut Vec<String>, out: &mut Vec<(Vec<String>, Value)>) {
    match v {
        Value::Object(m) if !m.is_empty() => {
            for (k, x) in m {
                path.push(k.clone());
                walk(x, path, out);
                path.pop();
            }
        }
        _ if !path.is_empty() => out.push((path.clone(), v.clone())),
        _ => {}
    }
}

/// A different value of the same type (`None` for strings and lists).
fn changed(default: &Value) -> Option<Value> {
    match default {
        Value::Bool(b) => Some(Value::Bool(!b)),
        Value::Number(n) if n.is_u64() => n.as_u64().map(|x| Value::from(x + 1)),
        Value::Number(n) => n.as_f64().map(|x| Value::from(x * 1.5 + 0.5)),
        _ => None,
    }
}

/// Values that a range check rejects if it has a bound on that side (`2^31 - 1` for
/// integer fields too narrow for `2^53`).
fn probes(default: &Value) -> Vec<Value> {
    match default {
        Value::Number(n) if n.is_u64() || n.is_i64() => {
            vec![
                Value::from(0u64),
                Value::from((1u64 << 31) - 1),
                Value::from(1u64 << 53),
            ]
        }
        Value::Number(_) => vec![Value::from(-1e300), Value::from(0.0), Value::from(1e300)],
        Value::String(_) => vec![Value::from("?")],
        Value::Array(a) => {
            let mut p = vec![Value::Array(Vec::new())];
            match a.first() {
                Some(Value::Number(_)) => {
                    p.push(Value::from(vec![-1e300, -1e300]));
                    p.push(Value::from(vec![1e300, 1e300]));
                }
                Some(Value::String(_)) => p.push(Value::from(vec!["?"])),
                _ => {}
            }
            p
        }
        _ => Vec::new(),
    }
}

/// `defaults` with the leaf at `path` (one of its own leaves) replaced.
fn with_leaf(defaults: &Value, path: &[String], leaf: Value) -> Value {
    let mut v = defaults.clone();
    let pointer: String = path
        .iter()
        .map(|k| format!("/{}", k.replace('~', "~0").replace('/', "~1")))
        .collect();
    if let Some(at) = v.pointer_mut(&pointer) {
        *at = leaf;
    }
    v
}

/// The part of a validation message that says what is allowed (`allowed: 1 ..= 9`,
/// `need 0 <= x <= 1`, serde's `expected one of ...`), else the whole message.
fn allowed_part(message: &str) -> String {
    const MARKERS: [(&str, &str); 7] = [
        ("allowed: ", ""),
        ("allowed ", ""),
        ("need ", ""),
        ("out of range: ", ""),
        ("expected one of ", "one of "),
        ("expected ", ""),
        ("must be ", ""),
    ];
    for (marker, prefix) in MARKERS {
        if let Some(i) = message.find(marker) {
            let rest = &message[i + marker.len()..];
            let rest = rest.split(" at line ").next().unwrap_or(rest);
            return format!("{prefix}{rest}");
        }
    }
    message.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::{toy, Registry};

    #[test]
    fn ranges_come_from_the_validator() {
        let mut r = Registry::new();
        toy::register(&mut r);
        let ranges = param_ranges(r.get("toy_sample").unwrap()).unwrap();
        let units = ranges.iter().find(|p| p.path == "units").unwrap();
        assert_eq!(units.default, Value::from(4u64));
        assert_eq!(units.allowed.as_deref(), Some("1 ..= 100000"));
        let rows = ranges.iter().find(|p| p.path == "rows").unwrap();
        assert_eq!(rows.allowed.as_deref(), Some("0 ..= 1000000"));
        assert!(ranges.iter().all(|p| p.read));
    }

    #[test]
    fn the_allowed_part_of_messages() {
        assert_eq!(
            allowed_part("0 is out of range; allowed: 1 ..= 9"),
            "1 ..= 9"
        );
        assert_eq!(
            allowed_part("unknown variant `?`, expected one of `a`, `b` at line 1 column 3"),
            "one of `a`, `b`"
        );
        assert_eq!(
            allowed_part("eta = 0 is out of range: finite and > 0"),
            "finite and > 0"
        );
    }
}
