//! Bounds on what a pipeline or experiment may ask for, checked before anything is planned or
//! the store is touched: the size and nesting depth of YAML input (a 400 KB deeply nested
//! document would take the YAML parser minutes; `run /dev/zero` would read forever), the
//! length of stage names (a directory name in the store), the number of sweep points, numbers
//! that JSON cannot hold (`.nan`, `.inf`), and that each input role is fed by a stage of a
//! kind that role accepts.
use std::io::Read;
use std::path::Path;

use serde_yaml_ng::Value as Yaml;

/// Largest pipeline or experiment file (bytes).
pub const MAX_YAML_BYTES: u64 = 1 << 20;
/// Deepest nesting of mappings and lists in YAML input.
pub const MAX_YAML_DEPTH: usize = 64;
/// Longest stage name (it is a directory name; file systems allow 255 bytes).
pub const MAX_STAGE_NAME: usize = 64;
/// Most points a sweep may have.
pub const MAX_SWEEP_POINTS: usize = 10_000;

/// Reads a YAML file of at most [`MAX_YAML_BYTES`] whose nesting is at most
/// [`MAX_YAML_DEPTH`] deep.
/// The error is a message (the caller names the file).
pub fn read_yaml_text(file: &Path) -> Result<String, String> {
    let f = std::fs::File::open(file).map_err(|e| format!("cannot read: {e}"))?;
    let mut bytes = Vec::new();
    f.take(MAX_YAML_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("cannot read: {e}"))?;
    if bytes.len() as u64 > MAX_YAML_BYTES {
        return Err(format!(
            "larger than {} KiB; allowed: at most {} KiB of YAML",
            MAX_YAML_BYTES >> 10,
            MAX_YAML_BYTES >> 10
        ));
    }
    // A UTF-8 byte-order mark (as some editors write) is not part of the document.
    let body = bytes
        .strip_prefix(b"\xEF\xBB\xBF")
        .unwrap_or(&bytes)
        .to_vec();
    let text = String::from_utf8(body).map_err(|e| format!("cannot read: not UTF-8 text ({e})"))?;
    check_yaml_text(&text)?;
    Ok(text)
}

/// Checks the size and nesting depth of YAML text (a file, or a `--set` value) before it is
/// parsed. Depth counts flow brackets (`[`, `{`) and block indentation levels (including
/// `- ` list markers), outside quotes and comments: an upper bound of the parsed depth.
pub fn check_yaml_text(text: &str) -> Result<(), String> {
    if text.len() as u64 > MAX_YAML_BYTES {
        return Err(format!(
            "{} bytes of YAML; allowed: at most {} KiB",
            text.len(),
            MAX_YAML_BYTES >> 10
        ));
    }
    let mut indents: Vec<usize> = Vec::new();
    let mut flow = 0usize;
    let mut deepest = 0usize;
    for line in text.lines() {
        let trimmed = line.trim_start_matches(' ');
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        let mut block = 0;
        if flow == 0 {
            let ind = line.len() - trimmed.len();
            while indents.last().is_some_and(|&i| i > ind) {
                indents.pop();
            }
            if indents.last() != Some(&ind) {
                indents.push(ind);
            }
            // `- - - x` nests a list per marker.
            let mut rest = trimmed;
            while let Some(r) = rest.strip_prefix("- ").or_else(|| rest.strip_prefix("-\t")) {
                block += 1;
                rest = r.trim_start();
            }
        }
        let (mut quote, mut prev) = (None::<char>, ' ');
        for c in trimmed.chars() {
            match (quote, c) {
                (None, '#') if prev == ' ' => break,
                (None, '"') | (None, '\'') => quote = Some(c),
                (Some(q), c) if c == q => quote = None,
                (None, '[') | (None, '{') => flow += 1,
                (None, ']') | (None, '}') => flow = flow.saturating_sub(1),
                _ => {}
            }
            prev = c;
            deepest = deepest.max(indents.len() + block + flow);
        }
        deepest = deepest.max(indents.len() + block + flow);
        if deepest > MAX_YAML_DEPTH {
            return Err(format!(
                "nested more than {MAX_YAML_DEPTH} levels deep; allowed: at most {MAX_YAML_DEPTH}"
            ));
        }
    }
    Ok(())
}

/// Checks a stage name's length.
pub fn check_stage_name(name: &str) -> Result<(), String> {
    if name.len() > MAX_STAGE_NAME {
        return Err(format!(
            "the stage name is {} characters long; allowed: 1 ..= {MAX_STAGE_NAME}",
            name.len()
        ));
    }
    Ok(())
}

/// The number of points of a sweep with axes of these lengths, at most
/// [`MAX_SWEEP_POINTS`] (the error is the message for the `sweep` key).
pub fn sweep_points(axes: &[(String, Vec<Yaml>)]) -> Result<usize, String> {
    let mut n: usize = 1;
    for (_, v) in axes {
        n = n.saturating_mul(v.len());
    }
    if n > MAX_SWEEP_POINTS {
        let sizes: Vec<String> = axes
            .iter()
            .map(|(p, v)| format!("{p}: {}", v.len()))
            .collect();
        return Err(format!(
            "{} points ({}); allowed: at most {MAX_SWEEP_POINTS} runs in one sweep",
            if n == usize::MAX {
                "too many".to_string()
            } else {
                n.to_string()
            },
            sizes.join(" x ")
        ));
    }
    Ok(n)
}

/// The first number in `v` that JSON cannot hold (`.nan`, `.inf`, `-.inf`): its dotted path
/// inside `v` and a message.
pub fn non_finite(v: &Yaml) -> Option<(String, String)> {
    fn walk(v: &Yaml, path: &mut Vec<String>) -> Option<(String, String)> {
        match v {
            Yaml::Number(n) => n.as_f64().filter(|x| !x.is_finite()).map(|x| {
                let spelled = if x.is_nan() {
                    ".nan"
                } else if x > 0.0 {
                    ".inf"
                } else {
                    "-.inf"
                };
                (
                    path.join("."),
                    format!("`{spelled}` is not allowed; allowed: a finite number"),
                )
            }),
            Yaml::Sequence(s) => s.iter().enumerate().find_map(|(i, x)| {
                path.push(i.to_string());
                let r = walk(x, path);
                path.pop();
                r
            }),
            Yaml::Mapping(m) => m.iter().find_map(|(k, x)| {
                path.push(k.as_str().map_or_else(|| format!("{k:?}"), str::to_string));
                let r = walk(x, path);
                path.pop();
                r
            }),
            Yaml::Tagged(t) => walk(&t.value, path),
            _ => None,
        }
    }
    walk(v, &mut Vec::new())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_counts_flow_and_block_nesting_outside_quotes_and_comments() {
        assert!(check_yaml_text("a:\n  b:\n    c: [1, {d: 2}]\n").is_ok());
        let deep = format!("x: {}{}\n", "[".repeat(100), "]".repeat(100));
        assert!(check_yaml_text(&deep).unwrap_err().contains("nested"));
        let block: String = (0..100)
            .map(|i| format!("{}k{i}:\n", " ".repeat(i)))
            .collect();
        assert!(check_yaml_text(&block).is_err());
        let dashes = format!("{}x\n", "- ".repeat(100));
        assert!(check_yaml_text(&dashes).is_err());
        let quoted = format!("x: \"{}\" # {}\n", "[".repeat(100), "{".repeat(100));
        assert!(check_yaml_text(&quoted).is_ok());
    }

    #[test]
    fn non_finite_numbers_are_found_with_their_path() {
        let v: Yaml = serde_yaml_ng::from_str("a: {b: [1, .nan]}\nc: 2").unwrap();
        let (p, m) = non_finite(&v).unwrap();
        assert_eq!(p, "a.b.1");
        assert!(m.contains("`.nan`"), "{m}");
        let v: Yaml = serde_yaml_ng::from_str("a: -.inf").unwrap();
        assert!(non_finite(&v).unwrap().1.contains("-.inf"));
        assert!(non_finite(&serde_yaml_ng::from_str("a: 1e300").unwrap()).is_none());
    }
}
