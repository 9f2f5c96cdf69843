//! Helpers for the end-to-end tests: locate (and build) the real `fractune`
//! binary, run it, capture its output.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// Path of the `fractune` binary, built once per test process with the
/// same cargo that runs the tests, so the binary is never stale.
pub fn fractune_bin() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        // Set by tests/vcan/run: the binary built on the host, used as is in
        // the vcan guest (where a cargo build would be slow).
        if let Some(bin) = std::env::var_os("FRACTUNE_BIN") {
            return PathBuf::from(bin);
        }
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let root = workspace_root();
        let status = Command::new(cargo)
            .current_dir(&root)
            .args(["build", "--quiet", "-p", "fractune", "--bin", "fractune"])
            .status()
            .expect("run cargo build");
        assert!(status.success(), "cargo build -p fractune failed");
        let target = std::env::var_os("CARGO_TARGET_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| root.join("target"));
        let bin = target.join("debug").join("fractune");
        assert!(bin.exists(), "{} missing after build", bin.display());
        bin
    })
}

/// Runs `fractune` with `args` from the workspace root.
pub fn run(args: &[&str]) -> Output {
    Command::new(fractune_bin())
        .current_dir(workspace_root())
        .args(args)
        .output()
        .expect("spawn fractune")
}

/// Runs `fractune … --json` expecting success; returns the parsed object.
pub fn run_json(args: &[&str]) -> serde_json::Value {
    let out = run(args);
    assert!(
        out.status.success(),
        "fractune {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(text.trim().lines().count(), 1, "not one JSON line: {text}");
    serde_json::from_str(text.trim()).expect("valid JSON")
}

/// Runs `fractune` expecting failure; returns (exit code, stderr).
pub fn run_err(args: &[&str]) -> (i32, String) {
    let out = run(args);
    assert!(!out.status.success(), "fractune {args:?} should fail");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Where skipped tests leave a note for `tests/summary`: one file per test
/// under `{target}/test-skips/`, named after the test.
pub fn skips_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join("target"))
        .join("test-skips")
}

/// The running test's name (libtest names its thread after the test).
fn test_name() -> String {
    std::thread::current()
        .name()
        .unwrap_or("unnamed-test")
        .replace("::", ".")
}

/// This test cannot run here: says so in one line with the reason and the
/// fix, and leaves a note that `tests/summary` counts.
pub fn skip(reason: &str, fix: &str) {
    let name = test_name();
    let line = format!("skipped: {name}: {reason} — {fix}");
    eprintln!("{line}");
    let dir = skips_dir();
    let _ = std::fs::create_dir_all(&dir);
    let _ = std::fs::write(dir.join(&name), format!("{line}\n"));
}

/// This test runs here: clears a note an earlier skip left.
pub fn ran() {
    let _ = std::fs::remove_file(skips_dir().join(test_name()));
}
