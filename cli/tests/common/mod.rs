//! Helpers of the command line's tests: the library's test helpers (tests/common at the
//! repository root), and the `pachs` binary run from the repository root, as a user runs it.
#![allow(dead_code)]

#[path = "../../../tests/common/mod.rs"]
mod shared;
pub use shared::*;

/// The repository root (the binary's working directory in these tests: the shipped weights,
/// configs and recipes are found relative to it).
pub const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// The `pachs` binary, to be run from the repository root.
pub fn bin() -> std::process::Command {
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_pachs"));
    c.current_dir(ROOT);
    c
}

/// A path under the repository root.
pub fn root(rel: &str) -> std::path::PathBuf {
    std::path::Path::new(ROOT).join(rel)
}

/// Runs the `pachs` binary with `args`.
pub fn pachs(args: &[&str]) -> std::process::Output {
    bin().args(args).output().expect("the binary runs")
}

/// Asserts that the command succeeded (its stderr in the message) and parses its JSON stdout.
pub fn json_ok(out: &std::process::Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}
