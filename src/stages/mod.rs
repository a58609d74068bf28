//! Stage kinds: one file per kind (config, output schema, units). The engine in
//! [`crate::pipeline`] runs whatever [`registry`] returns.
use crate::pipeline::Registry;

/// Every stage kind this binary knows. The `toy_*` kinds are for tests of the engine only.
pub fn registry() -> Registry {
    let mut r = Registry::new();
    crate::pipeline::toy::register(&mut r);
    r
}
