//! What the training tests share: the tiny capture, fresh run folders, the tiny configuration.

#![allow(dead_code)] // each test binary uses its own subset

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use rh_train::{Method, TrainConfig};

/// The tiny capture of `rh_train::fixture`, built once per target folder.
pub fn capture() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        // Under target/tmp and reused between test runs (a rerun finds it complete); rebuilt when
        // it holds another configuration or cannot be completed.
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("rh-train-tiny-capture");
        rh_train::fixture::cached_tiny_capture(&dir).unwrap();
        dir
    })
}

/// A run folder under the system temp dir, unique to this process, removed if it exists.
pub fn run_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rh-train-{name}-{}", std::process::id()));
    std::fs::remove_dir_all(&d).ok();
    d
}

/// The tiny preset of `method` with `steps` steps (fp32, one thread, seed 3).
pub fn config(method: Method, steps: u64) -> TrainConfig {
    let c = rh_train::fixture::tiny_config(method, steps).unwrap();
    assert_eq!(c.w, 8, "the tiny preset must cover the tiny capture's hands (w = 4 does not)");
    c
}
