//! A tiny light-stage capture for tests (of this crate and of the CLI): the `tiny` capture
//! preset (32² images, 8 lights, 2 cameras) with the right-hand, left-hand and two-hand
//! sequences of 2 poses each, so the training split of each sequence is frame 0 × 2 cameras × 7
//! lights and its test split frame 1 × 2 cameras × light 3. Written once per folder (rerunning
//! resumes and finds it complete).

use std::path::Path;

use rh_hand::SequenceKind;

use crate::error::Result;

/// Writes (or completes) the tiny test capture in `dir`.
pub fn tiny_capture(dir: &Path) -> Result<()> {
    let mut cfg = rh_stage::CaptureConfig::preset("tiny")?;
    cfg.poses = 2;
    cfg.sequences = vec![SequenceKind::Right, SequenceKind::Left, SequenceKind::Both];
    rh_stage::capture(dir, &cfg, &|_| {})?;
    Ok(())
}
