//! The run folder: `RUN/config.toml` (the resolved [`TrainConfig`], method at the top),
//! `RUN/checkpoints/` (checkpoint folders and `latest`, [`crate::checkpoint`]) and `RUN/metrics.jsonl` (one
//! JSON object per step: `{"step", "loss", "l2", "ssim", "rate"}`, step counted from 1).
//!
//! A new run refuses a folder that already holds checkpoints (resume it or choose another);
//! resuming reads the folder's config and drops metric lines past the resumed step, so the log
//! matches the weights.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::checkpoint;
use crate::config::TrainConfig;
use crate::error::{InferError, Result};

/// Paths of one run.
#[derive(Clone, Debug)]
pub struct RunDir {
    pub root: PathBuf,
}

/// One line of `metrics.jsonl`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MetricsLine {
    /// Step number, from 1.
    pub step: u64,
    /// Total loss of the step.
    pub loss: f64,
    /// Masked L2 term (0–255 scale × 1/625).
    pub l2: f64,
    /// SSIM of the tone-mapped render against the target within the mask.
    pub ssim: f64,
    /// Steps per second since the start (or resume) of this process.
    pub rate: f64,
    /// Global L2 norm of the step's gradient before any clipping (absent in runs written before
    /// it was logged).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grad_norm: Option<f64>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> InferError + '_ {
    move |source| InferError::Io { path: path.to_path_buf(), source }
}

impl RunDir {
    pub fn new(root: &Path) -> RunDir {
        RunDir { root: root.to_path_buf() }
    }
    pub fn config(&self) -> PathBuf {
        self.root.join("config.toml")
    }
    pub fn checkpoints(&self) -> PathBuf {
        self.root.join("checkpoints")
    }
    pub fn metrics(&self) -> PathBuf {
        self.root.join("metrics.jsonl")
    }

    /// Creates the folders of a new run and writes its config; refuses a folder with checkpoints.
    pub fn create(&self, cfg: &TrainConfig) -> Result<()> {
        if checkpoint::latest(&self.checkpoints())?.is_some() {
            return Err(InferError::config(
                self.checkpoints(),
                "this run already has checkpoints; pass --resume to continue it or choose another --out",
            ));
        }
        std::fs::create_dir_all(self.checkpoints()).map_err(io(&self.checkpoints()))?;
        self.write_config(cfg)?;
        std::fs::write(self.metrics(), b"").map_err(io(&self.metrics()))?;
        Ok(())
    }

    /// Writes `config.toml` atomically.
    pub fn write_config(&self, cfg: &TrainConfig) -> Result<()> {
        let text = format!("# rhands training run (resolved configuration)\n{}", cfg.to_toml()?);
        rh_core::io::write_atomic(&self.config(), text.as_bytes())
            .map_err(|e| InferError::config(self.config(), e.to_string()))
    }

    /// The config of an existing run.
    pub fn load_config(&self) -> Result<TrainConfig> {
        if !self.config().is_file() {
            return Err(InferError::config(self.config(), "missing: not a training run folder"));
        }
        TrainConfig::load(&self.config())
    }

    /// Keeps only the metric lines with `step ≤ last_step` (after a resume).
    pub fn truncate_metrics(&self, last_step: u64) -> Result<()> {
        let p = self.metrics();
        let text = match std::fs::read_to_string(&p) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(e) => return Err(InferError::Io { path: p, source: e }),
        };
        let mut keep = String::new();
        for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            let m: MetricsLine =
                serde_json::from_str(line).map_err(|e| InferError::config(&p, format!("line {}: {e}", i + 1)))?;
            if m.step <= last_step {
                keep.push_str(line);
                keep.push('\n');
            }
        }
        rh_core::io::write_atomic(&p, keep.as_bytes()).map_err(|e| InferError::config(&p, e.to_string()))
    }

    /// Appends lines to `metrics.jsonl`.
    pub fn append_metrics(&self, lines: &[MetricsLine]) -> Result<()> {
        let p = self.metrics();
        let mut f = std::fs::OpenOptions::new().create(true).append(true).open(&p).map_err(io(&p))?;
        let mut text = String::new();
        for l in lines {
            text.push_str(&serde_json::to_string(l).map_err(|e| InferError::config(&p, e.to_string()))?);
            text.push('\n');
        }
        f.write_all(text.as_bytes()).map_err(io(&p))
    }

    /// Reads `metrics.jsonl`.
    pub fn read_metrics(&self) -> Result<Vec<MetricsLine>> {
        let p = self.metrics();
        let text = std::fs::read_to_string(&p).map_err(io(&p))?;
        text.lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
            .map(|(i, l)| serde_json::from_str(l).map_err(|e| InferError::config(&p, format!("line {}: {e}", i + 1))))
            .collect()
    }

    /// Deletes all but the `keep` newest `step_*` checkpoint folders.
    pub fn prune_checkpoints(&self, keep: usize) -> Result<()> {
        let dir = self.checkpoints();
        let mut steps: Vec<PathBuf> = std::fs::read_dir(&dir)
            .map_err(io(&dir))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir() && p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("step_")))
            .collect();
        steps.sort();
        let n = steps.len().saturating_sub(keep);
        for p in &steps[..n] {
            std::fs::remove_dir_all(p).map_err(io(p))?;
        }
        Ok(())
    }
}
