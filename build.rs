//! Tells the crate whether it is built without LLVM's loop vectorizer (`-C no-vectorize-loops`,
//! from `.cargo/config.toml`), which the eight-lane AVX-512 path needs to be fast
//! (`simd::dispatch::eight_lanes`). A build with other `RUSTFLAGS` still works, with four lanes.
fn main() {
    println!("cargo::rustc-check-cfg=cfg(mpcbo_no_loop_vectorizer)");
    println!("cargo::rerun-if-env-changed=CARGO_ENCODED_RUSTFLAGS");
    println!("cargo::rerun-if-changed=build.rs");
    let flags = std::env::var("CARGO_ENCODED_RUSTFLAGS").unwrap_or_default();
    let args: Vec<&str> = flags.split('\x1f').collect();
    // `-C flag` arrives as two arguments, `-Cflag` as one
    let codegen = args
        .iter()
        .enumerate()
        .filter_map(|(i, a)| match a.strip_prefix("-C") {
            Some("") => args.get(i + 1).copied(),
            Some(f) => Some(f),
            None => None,
        });
    let off = codegen
        .map(|f| f.split_once('=').unwrap_or((f, "yes")))
        .rfind(|(name, _)| *name == "no-vectorize-loops")
        .is_some_and(|(_, v)| matches!(v, "yes" | "y" | "on" | "true"));
    if off {
        println!("cargo::rustc-cfg=mpcbo_no_loop_vectorizer");
    }
}
