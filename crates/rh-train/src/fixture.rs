//! A tiny light-stage capture for tests (of this crate and of the CLI): the `tiny` capture
//! preset (32² images, 8 lights, 2 cameras) with one right-hand sequence of 2 poses, so the
//! training split is frame 0 × 2 cameras × 7 lights and the test split frame 1 × 2 cameras ×
//! light 3. Written once per folder (rerunning resumes and finds it complete).

use std::path::Path;

use crate::error::Result;

/// Writes (or completes) the tiny test capture in `dir`.
pub fn tiny_capture(dir: &Path) -> Result<()> {
    let mut cfg = rh_stage::CaptureConfig::preset("tiny")?;
    cfg.poses = 2;
    rh_stage::capture(dir, &cfg, &|_| {})?;
    Ok(())
}
