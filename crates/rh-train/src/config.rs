//! The training configuration: one serde (TOML) struct, saved resolved into every run folder as
//! `RUN/config.toml` with the model named at its top level (`method = "teacher"` or `"ggx"`).
//!
//! Defaults live in code ([`TrainConfig::preset`]); the presets `tiny`, `cpu` and `paper` change
//! sizes and step counts only (primitives per side `w`, voxels per side `S`, steps, warm-up,
//! checkpoint interval, deep-shadow rays), never the loss or the code path. Unknown keys are
//! errors.

use std::path::Path;

use rh_nets::Precision;
use serde::{Deserialize, Serialize};

use crate::adamw::AdamWConfig;
use crate::error::{Result, TrainError};

/// Which model a run trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// The neural OLAT teacher (`rh_nets::OlatTeacher`).
    Teacher,
    /// The physically based GGX baseline (`rh_nets::ggx_baseline::GgxBaseline`).
    Ggx,
}

impl Method {
    pub fn name(&self) -> &'static str {
        match self {
            Method::Teacher => "teacher",
            Method::Ggx => "ggx",
        }
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "teacher" => Ok(Method::Teacher),
            "ggx" => Ok(Method::Ggx),
            _ => Err(format!("unknown method {s:?} (expected teacher or ggx)")),
        }
    }
}

/// Everything a training run needs besides the capture; all fields resolved.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The model: "teacher" or "ggx".
    pub method: Method,
    /// Scale preset the sizes came from (tiny, cpu, paper).
    pub preset: String,
    /// Primitives per side of one hand's UV grid.
    pub w: usize,
    /// Voxels per primitive side (S); the slab side is w·S.
    pub s: usize,
    /// Total optimiser steps (one (frame, camera, light) sample per step).
    pub steps: u64,
    /// Seed of the network initialisation and of the sample sequence.
    pub seed: u64,
    /// Network precision: auto (bf16 where the machine has native bf16 units), fp32 or bf16.
    /// Master weights and optimiser moments stay fp32.
    pub precision: Precision,
    /// libtorch intra-op threads (0: libtorch's default). Fixing it makes runs reproducible.
    pub threads: usize,
    /// AdamW learning rate (Goliath: 5e-4).
    pub lr: f64,
    /// AdamW β1.
    pub beta1: f64,
    /// AdamW β2.
    pub beta2: f64,
    /// AdamW ε.
    pub eps: f64,
    /// AdamW decoupled weight decay.
    pub weight_decay: f64,
    /// Weight of the structural term `1 − SSIM` (on tone-mapped images, within the mask), which
    /// stands in for Goliath's VGG loss.
    pub lambda_ssim: f64,
    /// Weight of the negative-colour penalty `mean(ReLU(−c))` on the 0–255 voxel colours.
    pub lambda_neg: f64,
    /// Exposure of the tone map used by the SSIM term (rh_core::tonemap; 1 = the evaluation's).
    pub exposure: f64,
    /// For steps below this, the physical deep-shadow transmittance replaces σ(shadow logit).
    pub warmup_steps: u64,
    /// Write a checkpoint every this many steps (and at the end).
    pub checkpoint_every: u64,
    /// Keep this many newest checkpoints (older ones are deleted after a successful save).
    pub keep_checkpoints: usize,
    /// Deep-shadow rays per side (the light's virtual camera resolution).
    pub shadow_resolution: usize,
    /// Render-plan weights below this are dropped.
    pub min_weight: f32,
    /// Memory budget of the sample cache (plans, features, shadows, targets) in MiB.
    pub cache_mib: usize,
    /// Stop when the loss is not finite, or exceeds this multiple of its running mean for
    /// `explode_patience` consecutive steps (single spikes, e.g. a GGX highlight, are trained on).
    pub explode_factor: f64,
    /// Consecutive steps above `explode_factor` × the running mean that count as divergence
    /// (default 3 when absent: runs written before this field existed still load).
    #[serde(default = "default_explode_patience")]
    pub explode_patience: u64,
}

fn default_explode_patience() -> u64 {
    3
}

impl TrainConfig {
    /// The defaults of `method` at preset `name`.
    pub fn preset(method: Method, name: &str) -> Result<TrainConfig> {
        let p = rh_volume::Preset::named(name)?;
        let (steps, warmup, every) = match name {
            "tiny" => (60, 10, 20),
            "cpu" => (3000, 200, 250),
            _ => (100_000, 1000, 1000),
        };
        let adam = AdamWConfig::default();
        Ok(TrainConfig {
            method,
            preset: p.name.clone(),
            w: p.w,
            s: p.s,
            steps,
            seed: 0,
            precision: Precision::Auto,
            threads: 0,
            lr: adam.lr,
            beta1: adam.beta1,
            beta2: adam.beta2,
            eps: adam.eps,
            weight_decay: adam.weight_decay,
            lambda_ssim: 1.0,
            lambda_neg: 0.01,
            exposure: 1.0,
            warmup_steps: warmup,
            checkpoint_every: every,
            keep_checkpoints: 2,
            shadow_resolution: p.image,
            min_weight: rh_volume::plan::DEFAULT_MIN_WEIGHT,
            cache_mib: 4096,
            explode_factor: 100.0,
            explode_patience: default_explode_patience(),
        })
    }

    /// The optimiser's hyper-parameters.
    pub fn adamw(&self) -> AdamWConfig {
        AdamWConfig {
            lr: self.lr,
            beta1: self.beta1,
            beta2: self.beta2,
            eps: self.eps,
            weight_decay: self.weight_decay,
        }
    }

    /// Slab side `w·S`.
    pub fn slab(&self) -> usize {
        self.w * self.s
    }

    /// Checks the values (the error names the field).
    pub fn validate(&self, path: &Path) -> Result<()> {
        let bad = |field: &str, what: &str| Err(TrainError::config(path, format!("{field}: {what}")));
        if self.s < 2 {
            return bad("s", "must be ≥ 2");
        }
        if self.w == 0 || !self.slab().is_multiple_of(8) {
            return bad("w", "w·S must be a positive multiple of 8 (the U-Net halves the slab three times)");
        }
        if self.steps == 0 {
            return bad("steps", "must be ≥ 1");
        }
        if self.checkpoint_every == 0 {
            return bad("checkpoint_every", "must be ≥ 1");
        }
        if self.keep_checkpoints == 0 {
            return bad("keep_checkpoints", "must be ≥ 1");
        }
        if self.shadow_resolution == 0 {
            return bad("shadow_resolution", "must be ≥ 1");
        }
        for (f, v) in [("lr", self.lr), ("lambda_ssim", self.lambda_ssim), ("lambda_neg", self.lambda_neg)] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(f, "must be finite and ≥ 0");
            }
        }
        if !(self.exposure.is_finite() && self.exposure > 0.0) {
            return bad("exposure", "must be finite and > 0");
        }
        if self.explode_factor.is_nan() || self.explode_factor <= 1.0 {
            return bad("explode_factor", "must be > 1");
        }
        if self.explode_patience == 0 {
            return bad("explode_patience", "must be ≥ 1");
        }
        Ok(())
    }

    /// Reads a complete config (unknown or missing keys are errors naming the file).
    pub fn load(path: &Path) -> Result<TrainConfig> {
        let text = std::fs::read_to_string(path).map_err(|source| TrainError::Io { path: path.into(), source })?;
        let cfg: TrainConfig = toml::from_str(&text).map_err(|e| TrainError::config(path, e.to_string().trim()))?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    /// The TOML text (method first).
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| TrainError::invalid("config", e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_through_toml_with_method_at_the_top_and_rejects_unknown_keys() {
        let c = TrainConfig::preset(Method::Ggx, "tiny").unwrap();
        let text = c.to_toml().unwrap();
        assert!(text.starts_with("method = \"ggx\""), "{text}");
        let dir = std::env::temp_dir().join(format!("rh-train-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("config.toml");
        std::fs::write(&p, &text).unwrap();
        assert_eq!(TrainConfig::load(&p).unwrap(), c);
        std::fs::write(&p, format!("{text}\nlearning_rate = 1.0\n")).unwrap();
        let e = TrainConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("config.toml") && e.contains("learning_rate"), "{e}");
        // A field added later (explode_patience) defaults when absent.
        let old: String =
            text.lines().filter(|l| !l.starts_with("explode_patience")).map(|l| format!("{l}\n")).collect();
        std::fs::write(&p, &old).unwrap();
        assert_eq!(TrainConfig::load(&p).unwrap(), c);
        std::fs::write(&p, text.replace("steps = 60", "steps = 0")).unwrap();
        let e = TrainConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("steps"), "{e}");
        std::fs::remove_dir_all(dir).ok();
        // Presets change sizes only.
        let (a, b) = (
            TrainConfig::preset(Method::Teacher, "tiny").unwrap(),
            TrainConfig::preset(Method::Teacher, "paper").unwrap(),
        );
        assert_eq!((a.lr, a.lambda_ssim, a.lambda_neg), (b.lr, b.lambda_ssim, b.lambda_neg));
        assert_eq!((b.w, b.s, b.warmup_steps), (64, 8, 1000));
    }
}
