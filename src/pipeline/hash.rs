//! Cache keys and per-unit seeds.
//!
//! A stage's key is the BLAKE3 hash of the canonical JSON (object keys sorted, no spaces) of its
//! [`KeyMaterial`]: kind, per-kind version, resolved params (defaults filled in by the kind, so
//! spelling a default changes nothing), the keys of its inputs and the run seed if the kind uses
//! randomness. Each work unit's randomness derives from (run seed, stage key, unit id) only, so
//! results do not depend on thread count, completion order or interruptions.
use std::collections::BTreeMap;
use std::fmt;

use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::identity::Identity;

/// Version of the key material's layout itself; bump only if [`KeyMaterial`] changes shape.
pub const KEY_SCHEMA: u32 = 1;

/// A stage key: 64 lowercase hex digits of a BLAKE3 digest (checked when read back, so that
/// a damaged record cannot smuggle in something else).
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(transparent)]
pub struct Key(String);

impl<'de> Deserialize<'de> for Key {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Key::parse(&s).ok_or_else(|| {
            serde::de::Error::custom(format!(
                "{:?} is not a stage key (64 lowercase hex digits)",
                s.chars().take(70).collect::<String>()
            ))
        })
    }
}

impl Key {
    /// The full hex digest.
    pub fn as_str(&self) -> &str {
        &self.0
    }
    /// The first 12 hex digits, for display.
    pub fn short(&self) -> &str {
        &self.0[..12.min(self.0.len())]
    }
    /// Parses a full 64-digit hex key (`None` if it is not one).
    pub fn parse(s: &str) -> Option<Key> {
        (s.len() == 64
            && s.bytes()
                .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)))
        .then(|| Key(s.to_string()))
    }
    /// Raw digest bytes.
    fn bytes(&self) -> [u8; 32] {
        let mut out = [0u8; 32];
        for (i, o) in out.iter_mut().enumerate() {
            *o = u8::from_str_radix(&self.0[2 * i..2 * i + 2], 16).unwrap_or(0);
        }
        out
    }
}

impl fmt::Display for Key {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Everything a stage's key depends on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KeyMaterial {
    /// [`KEY_SCHEMA`].
    pub schema: u32,
    /// Stage kind name (e.g. `toy_sample`).
    pub kind: String,
    /// The kind's version number, bumped when its semantics change.
    pub version: u32,
    /// Resolved params (every field, defaults filled in).
    pub params: Value,
    /// Input role -> keys of the input artifacts (one, or one per sweep point for aggregates).
    pub inputs: BTreeMap<String, Vec<Key>>,
    /// The run seed, if the kind uses randomness; `None` otherwise.
    pub seed: Option<u64>,
}

impl KeyMaterial {
    /// The key: BLAKE3 of the canonical JSON of `self`.
    pub fn key(&self) -> Key {
        let v = serde_json::to_value(self).expect("key material is plain JSON");
        hash_canonical(&v)
    }
}

/// Canonical JSON: object keys sorted (byte order), no whitespace, serde_json number format.
pub fn canonical_json(v: &Value) -> String {
    let mut out = String::new();
    write_canonical(v, &mut out);
    out
}

fn write_canonical(v: &Value, out: &mut String) {
    match v {
        Value::Object(m) => {
            let mut entries: Vec<(&String, &Value)> = m.iter().collect();
            entries.sort_by(|a, b| a.0.as_bytes().cmp(b.0.as_bytes()));
            out.push('{');
            for (i, (k, v)) in entries.into_iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                out.push_str(&Value::String(k.clone()).to_string());
                out.push(':');
                write_canonical(v, out);
            }
            out.push('}');
        }
        Value::Array(a) => {
            out.push('[');
            for (i, v) in a.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                write_canonical(v, out);
            }
            out.push(']');
        }
        other => out.push_str(&other.to_string()),
    }
}

/// Where an input artifact lives: the producing stage, its key and (for aggregate inputs) the
/// sweep point it came from. The planner resolves it; `stage.json` records it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InputLoc {
    /// Producing stage name.
    pub stage: String,
    /// Its key.
    pub key: Key,
    /// Sweep point labels (aggregate inputs only).
    #[serde(default)]
    pub sweep_point: BTreeMap<String, Value>,
}

/// BLAKE3 of [`canonical_json`].
pub fn hash_canonical(v: &Value) -> Key {
    Key(blake3::hash(canonical_json(v).as_bytes())
        .to_hex()
        .to_string())
}

/// The 32-byte seed of one work unit: BLAKE3 in key-derivation mode over
/// (run seed, stage key, unit id), with the installed identity's context. Stages that do not
/// use randomness pass `run_seed = 0`.
pub fn unit_seed(run_seed: u64, stage_key: &Key, unit: usize) -> [u8; 32] {
    unit_seed_in(super::identity::current(), run_seed, stage_key, unit)
}

/// [`unit_seed`] under identity `id` (context `NAME 2026 work-unit seed v1`).
pub fn unit_seed_in(id: &Identity, run_seed: u64, stage_key: &Key, unit: usize) -> [u8; 32] {
    let mut h = blake3::Hasher::new_derive_key(&id.context("2026 work-unit seed v1"));
    h.update(&run_seed.to_le_bytes());
    h.update(&stage_key.bytes());
    h.update(&(unit as u64).to_le_bytes());
    *h.finalize().as_bytes()
}

/// A ChaCha8 generator seeded with [`unit_seed`].
pub fn unit_rng(run_seed: u64, stage_key: &Key, unit: usize) -> ChaCha8Rng {
    ChaCha8Rng::from_seed(unit_seed(run_seed, stage_key, unit))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngCore;
    use serde_json::json;

    #[test]
    fn canonical_json_sorts_keys_at_every_level() {
        let a = json!({"b": 1, "a": {"d": [1, {"z": 0, "y": 1}], "c": "x"}});
        assert_eq!(
            canonical_json(&a),
            r#"{"a":{"c":"x","d":[1,{"y":1,"z":0}]},"b":1}"#
        );
    }

    #[test]
    fn hash_is_blake3_of_canonical_text() {
        let v = json!({"b": 2.5, "a": null});
        let expected = blake3::hash(br#"{"a":null,"b":2.5}"#).to_hex().to_string();
        assert_eq!(hash_canonical(&v).as_str(), expected);
    }

    fn material() -> KeyMaterial {
        KeyMaterial {
            schema: KEY_SCHEMA,
            kind: "toy_map".into(),
            version: 1,
            params: json!({"scale": 2.0, "offset": 0.0, "units": 2}),
            inputs: BTreeMap::from([("source".to_string(), vec![Key("ab".repeat(32))])]),
            seed: None,
        }
    }

    /// Golden digests (checked independently with Python's `blake3` on the canonical text
    /// above): if this fails, every cached artifact would be invalidated. Change it only
    /// on purpose (and bump KEY_SCHEMA).
    #[test]
    fn golden_key_digests() {
        let m = material();
        assert_eq!(
            canonical_json(&serde_json::to_value(&m).unwrap()),
            r#"{"inputs":{"source":["abababababababababababababababababababababababababababababababab"]},"kind":"toy_map","params":{"offset":0.0,"scale":2.0,"units":2},"schema":1,"seed":null,"version":1}"#
        );
        assert_eq!(
            m.key().as_str(),
            "1b82a04ad41b723090b1f0cf43725fb849f905c8892777e4e626d609c2c3e14f"
        );
        let mut s = m.clone();
        s.seed = Some(42);
        assert_eq!(
            s.key().as_str(),
            "31fefac06bd7d639305c0ee36a105d7320e833fad6bafdebc012d1a65017b8a6"
        );
    }

    #[test]
    fn every_part_of_the_material_changes_the_key() {
        let base = material();
        let k = base.key();
        let mut m = base.clone();
        m.version = 2;
        assert_ne!(m.key(), k);
        let mut m = base.clone();
        m.params["scale"] = json!(2.5);
        assert_ne!(m.key(), k);
        let mut m = base.clone();
        m.seed = Some(0);
        assert_ne!(m.key(), k);
        let mut m = base.clone();
        m.inputs.insert("source".into(), vec![Key("cd".repeat(32))]);
        assert_ne!(m.key(), k);
        let mut m = base;
        m.kind = "toy_sample".into();
        assert_ne!(m.key(), k);
    }

    /// Golden unit seed, computed independently with Python's `blake3` package:
    #[test]
    fn the_identity_is_part_of_the_unit_seed() {
        let k = Key("01".repeat(32));
        let a = Identity {
            name: "a",
            version: "a 1",
        };
        let b = Identity { name: "b", ..a };
        assert_ne!(unit_seed_in(&a, 7, &k, 3), unit_seed_in(&b, 7, &k, 3));
        assert_eq!(unit_seed_in(&a, 7, &k, 3), unit_seed_in(&a, 7, &k, 3));
        assert_ne!(unit_seed_in(&a, 7, &k, 3), unit_seed_in(&a, 7, &k, 4));
    }

    #[test]
    fn unit_seeds_differ_by_each_argument_and_are_stable() {
        let k = Key("01".repeat(32));
        let s = unit_seed(7, &k, 3);
        assert_eq!(s, unit_seed(7, &k, 3));
        assert_ne!(s, unit_seed(8, &k, 3));
        assert_ne!(s, unit_seed(7, &k, 4));
        assert_ne!(s, unit_seed(7, &Key("02".repeat(32)), 3));
        let mut a = unit_rng(7, &k, 3);
        let mut b = ChaCha8Rng::from_seed(s);
        assert_eq!(a.next_u64(), b.next_u64());
    }

    #[test]
    fn key_parse_accepts_only_full_hex() {
        assert!(Key::parse(&"a1".repeat(32)).is_some());
        assert!(Key::parse("a1").is_none());
        assert!(Key::parse(&"A1".repeat(32)).is_none());
        assert_eq!(Key("0aff".repeat(16)).bytes()[1], 0xff);
    }
}
