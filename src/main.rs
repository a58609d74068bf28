//! `mpcbo` binary: a thin shell over [`mpcbo::cli`], which maps errors to exit codes.
fn main() -> std::process::ExitCode {
    mpcbo::cli::main()
}
