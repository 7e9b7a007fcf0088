//! A tiny light-stage capture for tests (of this crate and of the CLI): the `tiny` capture
//! preset (32² images, 8 lights, 2 cameras) with the right-hand, left-hand and two-hand
//! sequences of 2 poses each, so the training split of each sequence is frame 0 × 2 cameras × 7
//! lights and its test split frame 1 × 2 cameras × light 3. Written once per folder (rerunning
//! resumes and finds it complete).

use std::path::Path;

use rh_hand::SequenceKind;
use rh_infer::{Method, TrainConfig};
use rh_nets::Precision;

use crate::error::Result;

/// Copies the folder tree `from` to `to` (tests edit copies of fixtures, never the cached ones).
pub fn copy_dir(from: &Path, to: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(to)?;
    for e in std::fs::read_dir(from)? {
        let e = e?;
        let t = to.join(e.file_name());
        if e.file_type()?.is_dir() {
            copy_dir(&e.path(), &t)?;
        } else {
            std::fs::copy(e.path(), t)?;
        }
    }
    Ok(())
}

/// Writes (or completes) the tiny test capture in `dir`.
pub fn tiny_capture(dir: &Path) -> Result<()> {
    let mut cfg = rh_stage::CaptureConfig::preset("tiny")?;
    cfg.poses = 2;
    cfg.sequences = vec![SequenceKind::Right, SequenceKind::Left, SequenceKind::Both];
    rh_stage::capture(dir, &cfg, &|_| {})?;
    Ok(())
}

/// The tiny capture in `dir`, reused when a previous run left it complete and rebuilt when it
/// holds another configuration or cannot be completed.
pub fn cached_tiny_capture(dir: &Path) -> Result<()> {
    if tiny_capture(dir).and_then(|_| Ok(rh_stage::Capture::open(dir)?)).is_err() {
        std::fs::remove_dir_all(dir).ok();
        tiny_capture(dir)?;
    }
    Ok(())
}

/// The `tiny` preset of `method` with `steps` steps, pinned to fp32 on one libtorch thread (so
/// that tests are bit-reproducible) and seed 3.
pub fn tiny_config(method: Method, steps: u64) -> Result<TrainConfig> {
    let mut c = TrainConfig::preset(method, "tiny")?;
    c.steps = steps;
    c.precision = Precision::Fp32;
    c.threads = 1;
    c.seed = 3;
    Ok(c)
}
