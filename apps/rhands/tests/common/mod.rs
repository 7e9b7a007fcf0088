//! What the CLI tests share: running the binary, a fresh temporary folder, and the check that a
//! failure is clean (exit 1 or 2, a message naming the culprit, no panic).

#![allow(dead_code)] // each test binary uses its own subset

use std::path::PathBuf;
use std::process::{Command, Output};

/// Runs `rhands` with `args`.
pub fn rhands(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rhands")).args(args).output().expect("run rhands")
}

/// Runs `rhands` with `args` and the environment variables `env` set.
pub fn rhands_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rhands")).args(args).envs(env.iter().copied()).output().expect("run rhands")
}

/// Runs `rhands` with `args` from the working directory `cwd`, as a user starting it elsewhere.
pub fn rhands_in(cwd: &std::path::Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rhands")).current_dir(cwd).args(args).output().expect("run rhands")
}

/// A path under the temp dir, unique to this process, removed if it exists (not created).
pub fn fresh_path(test: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rhands-{test}-{}-{name}", std::process::id()));
    std::fs::remove_dir_all(&d).ok();
    d
}

/// Asserts exit code 1 or 2, no panic, and `needle` in stderr.
pub fn assert_clean_failure(out: &Output, needle: &str) {
    let code = out.status.code().unwrap_or(-1);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(code == 1 || code == 2, "exit code {code}, stderr: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains(needle), "expected {needle:?} in: {err}");
}

/// A child process killed when the test ends, passed or failed (a panicking test must not leave
/// a server or a browser running, holding the test's output open).
pub struct Kill(pub std::process::Child);

impl Drop for Kill {
    fn drop(&mut self) {
        self.0.kill().ok();
        self.0.wait().ok();
    }
}
