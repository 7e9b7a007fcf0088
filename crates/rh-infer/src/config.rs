//! The training configuration: one serde (TOML) struct, saved resolved into every run folder as
//! `RUN/config.toml` with the model named at its top level (`method = "teacher"` or `"ggx"`).
//!
//! Defaults live in code ([`TrainConfig::preset`]); the presets `tiny`, `cpu` and `paper` change
//! sizes and step counts only (primitives per side `w`, voxels per side `S`, steps, warm-up,
//! checkpoint interval, deep-shadow rays), never the loss or the code path. Unknown keys are
//! errors.

use std::path::Path;

use rh_core::Preset;
use rh_nets::Precision;
pub use rh_nets::student::Decoder;
use serde::{Deserialize, Serialize};

use crate::error::{InferError, Result};

/// AdamW's hyper-parameters (Goliath defaults: lr 5e-4), as a run's config records them; the
/// optimiser itself is the training crate's.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamWConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl Default for AdamWConfig {
    fn default() -> Self {
        AdamWConfig { lr: 5e-4, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.01 }
    }
}

/// Largest primitives per side `w` a config may ask for (the paper uses 64).
pub const MAX_W: usize = 256;
/// Largest voxels per primitive side `S` (the paper uses 8).
pub const MAX_S: usize = 32;
/// Largest slab side `w·S` in voxels (the paper's is 512): bounds every tensor a run allocates.
pub const MAX_SLAB: usize = 2048;
/// Largest deep-shadow resolution (rays per side).
pub const MAX_SHADOW_RESOLUTION: usize = 4096;
/// Largest map-light grid: rows (columns are at most twice as many).
pub const MAX_MAP_ROWS: u32 = 64;
/// Largest number of map draws (and of procedural maps) of a distillation set.
pub const MAX_DRAWS: usize = 100_000;
/// The GGX preset's `lambda_smooth` (see the field).
pub const GGX_LAMBDA_SMOOTH: f64 = 0.3;
/// The GGX preset's `grad_clip` (see the field): about 2.5 × the median gradient norm of its
/// steps, so that the rare steps whose gradient is 10–1000 × longer (a highlight or a grazing
/// light in the sample) no longer knock the material map off after the warm-up.
pub const GGX_GRAD_CLIP: f64 = 5.0;

/// The GGX preset's `lr`: four times the other methods'. GGX is a small decoder of material maps whose
/// gradients the clip bounds; at 5·10⁻⁴ it was far from converged at the demo's 800 steps
/// (docs/ARCHITECTURE.md, "GGX baseline" → "GGX's learning rate").
pub const GGX_LR: f64 = 2e-3;

/// The teacher's and GGX's preset `lambda_ssim` (see the field): their L2 is on linear values
/// and sees little of the dark shadow cores that the tone-mapped metrics weigh heavily; tripling
/// the structural term lowered both their held-out MSE (8–11 %) and raised their SSIM.
pub const OLAT_LAMBDA_SSIM: f64 = 3.0;

/// Which model a run trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// The neural OLAT teacher (`rh_nets::OlatTeacher`).
    Teacher,
    /// The physically based GGX baseline (`rh_nets::ggx_baseline::GgxBaseline`).
    Ggx,
    /// The environment-map student (`rh_nets::Student`), distilled from a teacher run.
    Student,
    /// The DRAM-style baseline (`rh_nets::Dram`), trained on the same distillation set.
    Dram,
}

impl Method {
    pub fn name(&self) -> &'static str {
        match self {
            Method::Teacher => "teacher",
            Method::Ggx => "ggx",
            Method::Student => "student",
            Method::Dram => "dram",
        }
    }

    /// Whether the method is trained on environment-map distillation samples (student, DRAM).
    pub fn is_env(&self) -> bool {
        matches!(self, Method::Student | Method::Dram)
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "teacher" => Ok(Method::Teacher),
            "ggx" => Ok(Method::Ggx),
            "student" => Ok(Method::Student),
            "dram" => Ok(Method::Dram),
            _ => Err(format!("unknown method {s:?} (expected teacher, ggx, student or dram)")),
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
    /// Learning rate at the last step as a fraction of `lr`: the rate follows a half cosine from
    /// `lr` at step `lr_decay_start · steps` to `lr · lr_final` at `steps` (1 = constant; absent
    /// in runs written before the schedule existed, which were constant). With `--resume --steps
    /// N` the schedule is recomputed for the new total, so the steps after the resume follow it.
    #[serde(default = "default_lr_final")]
    pub lr_final: f64,
    /// Where the half cosine starts, as a fraction of `steps`: the rate stays at `lr` until then
    /// and falls to `lr · lr_final` over the rest (0 = from the first step; absent in runs
    /// written before it existed, which decayed from the first step).
    #[serde(default)]
    pub lr_decay_start: f64,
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
    /// Weight of the masked L2 between the tone-mapped render and target (0–1 values, the tone
    /// map of the SSIM term): the error the evaluation's MSE measures, where the linear L2 sees
    /// little of the dark shadow cores. Absent in runs written before it existed: 0.
    #[serde(default)]
    pub lambda_tone_l2: f64,
    /// Weight of the negative-colour penalty `mean(ReLU(−c))` on the 0–255 voxel colours.
    pub lambda_neg: f64,
    /// Exposure of the tone map used by the SSIM term (rh_core::tonemap; 1 = the evaluation's).
    pub exposure: f64,
    /// For steps below this, the physical deep-shadow transmittance replaces σ(shadow logit).
    pub warmup_steps: u64,
    /// Teacher and GGX: weight of `mean((σ(shadow logit) − T)²)` over the slab's voxels during
    /// the warm-up, so that the learned shadow takes over from the physical transmittance `T`
    /// where `T` left off instead of from an untrained branch (without it the GGX baseline's
    /// error jumped when its warm-up ended and often never recovered). Absent in runs written
    /// before it existed: 0 (no supervision, the old behaviour).
    #[serde(default)]
    pub lambda_shadow: f64,
    /// GGX: weight of the material map's smoothness, the mean squared difference of its logits
    /// between neighbouring voxels ([`rh_nets::ggx_baseline::GgxBaseline::roughness_of_map`]):
    /// voxels the cameras rarely see follow their neighbours instead of drifting into speckle.
    /// Ignored by the other models; absent in runs written before it existed: 0.
    #[serde(default)]
    pub lambda_smooth: f64,
    /// Largest global L2 norm of the gradient an update may use: a step whose gradient is longer
    /// is scaled down to this length before AdamW sees it (0: no clipping, also in runs written
    /// before this field existed).
    #[serde(default)]
    pub grad_clip: f64,
    /// Write a checkpoint every this many steps (and at the end).
    pub checkpoint_every: u64,
    /// Keep this many newest checkpoints (older ones are deleted after a successful save).
    pub keep_checkpoints: usize,
    /// Deep-shadow rays per side (the light's virtual camera resolution).
    pub shadow_resolution: usize,
    /// Render-plan weights below this are dropped.
    pub min_weight: f32,
    /// Render-plan rays per pixel side at silhouette pixels: one ray through every pixel centre,
    /// and `plan_rays²` rays through a regular grid of sub-pixel strata, averaged (the pixel's box
    /// filter, as the light stage's camera integrates its pixels), where the centre-ray alphas
    /// around a pixel differ ([`rh_volume::RenderPlan::build_silhouette`]). Every preset: 2 (the
    /// student's and DRAM's real-time frames march their 2 × 2 silhouette rays straight through
    /// the slab, [`rh_volume::DirectMarch::render_silhouette`]). Absent in runs written before it
    /// existed: 1, one ray per pixel everywhere.
    #[serde(default = "default_plan_rays")]
    pub plan_rays: u32,
    /// Memory budget of the sample cache (plans, features, shadows, targets) in MiB.
    pub cache_mib: usize,
    /// Stop when the loss is not finite, or exceeds this multiple of its running mean for
    /// `explode_patience` consecutive steps (single spikes, e.g. a GGX highlight, are trained on).
    pub explode_factor: f64,
    /// Consecutive steps above `explode_factor` × the running mean that count as divergence
    /// (default 3 when absent: runs written before this field existed still load).
    #[serde(default = "default_explode_patience")]
    pub explode_patience: u64,
    /// The capture the run trains on (recorded by `rhands train`; a student or DRAM run defaults to
    /// its teacher's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capture: Option<std::path::PathBuf>,
    /// Environment-map training (student and DRAM only; absent for teacher and GGX runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub env: Option<EnvConfig>,
    /// How a teacher's or GGX's cast shadows reach the image ([`Visibility`]; the student and
    /// DRAM: `volumetric`, they have their own). Absent in runs written before it existed: the
    /// paper's volumetric shadow.
    #[serde(default)]
    pub visibility: Visibility,
}

/// How the teacher and GGX shadow a light (`docs/ARCHITECTURE.md`, "The teacher").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Visibility {
    /// The paper's form: a learned per-voxel shadow σ(shadow logit) on the voxel colour, sharp
    /// only to the slab's resolution.
    #[default]
    Volumetric,
    /// Two voxel colours, a directly lit one and a scattered one (GGX: its shading, and nothing
    /// scattered); the directly lit image is multiplied per pixel by the light's visibility
    /// traced against the posed meshes (`rh_volume::pixel_shadow`), so cast shadows are as sharp
    /// as the image.
    Traced,
}

/// The environment-map part of a student or DRAM run (`[env]` in `config.toml`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    /// The teacher run whose renders are the distillation targets.
    pub teacher: std::path::PathBuf,
    /// Folder of lat-long environment maps (.hdr/.exr); split into training and held-out maps by
    /// the training crate's `envset`.
    pub envmaps: std::path::PathBuf,
    /// Student UV feature resolution U (the slab is 1, 2 or 4 × U).
    pub uv: usize,
    /// Directional lights per environment map: a `rows × cols` lat-long grid (the paper's code:
    /// 16×32). Also DRAM's environment input resolution.
    pub rows: u32,
    pub cols: u32,
    /// (map, rotation) draws of the training maps the student and DRAM see (any number: a draw's
    /// target is a weighted sum of the frame's per-light teacher images, the training crate's `distill`).
    pub draws: usize,
    /// Cameras per training frame whose per-light teacher images are rendered (the capture's
    /// cameras in turn; each costs one U-Net pass per light).
    pub cameras_per_frame: usize,
    /// Procedural training maps (the training crate's `envset::procedural_map`), one draw each, on top of the
    /// `draws` of the captured maps: lighting augmentation at no teacher cost (their targets are
    /// weighted sums of the same basis). 0 in runs written before they existed.
    #[serde(default)]
    pub procedural: usize,
    /// The student's transfer head (`rh_nets::student`: colour = effective albedo × diffuse
    /// light + residual) instead of the paper's plain head. False in runs written before it
    /// existed (their checkpoints are plain students).
    #[serde(default)]
    pub transfer: bool,
    /// The texture decoder's widths, the student's and DRAM's alike: `paper` or `fast` (half
    /// the widths, `rh_nets::student::Decoder`). A new config gets this machine's default
    /// ([`Decoder::machine_default`]: fast on every CPU); runs written before the
    /// field load as `paper`, which they are.
    #[serde(default)]
    pub decoder: Decoder,
    /// Deep-shadow rays per side for the environment's directional lights.
    pub shadow_resolution: usize,
    /// Lights per teacher batch when summing OLATs.
    pub light_chunk: usize,
}

impl Default for EnvConfig {
    /// The `cpu` preset's settings with empty paths.
    fn default() -> EnvConfig {
        EnvConfig::preset(&Preset::cpu(), std::path::PathBuf::new(), std::path::PathBuf::new())
    }
}

impl EnvConfig {
    /// The environment-map settings of a preset (`rh_core::preset`: 4×8 lights at `tiny`, 8×16 at
    /// `cpu`, 16×32 at `paper`; see `docs/ARCHITECTURE.md`, "Presets", for why).
    pub fn preset(p: &Preset, teacher: std::path::PathBuf, envmaps: std::path::PathBuf) -> EnvConfig {
        let e = p.env;
        EnvConfig {
            teacher,
            envmaps,
            uv: p.student_uv,
            rows: e.rows,
            cols: 2 * e.rows,
            draws: e.draws,
            cameras_per_frame: e.cameras_per_frame,
            procedural: e.procedural,
            transfer: true,
            decoder: Decoder::machine_default(),
            shadow_resolution: e.shadow_resolution,
            light_chunk: e.light_chunk,
        }
    }

    /// The settings of the preset called `name` (an unknown name is an error).
    pub fn named(name: &str, teacher: std::path::PathBuf, envmaps: std::path::PathBuf) -> Result<EnvConfig> {
        Ok(EnvConfig::preset(&Preset::named(name)?, teacher, envmaps))
    }
}

fn default_lr_final() -> f64 {
    1.0
}

fn default_plan_rays() -> u32 {
    1
}

fn default_explode_patience() -> u64 {
    3
}

impl TrainConfig {
    /// The defaults of `method` at preset `name`.
    pub fn preset(method: Method, name: &str) -> Result<TrainConfig> {
        let p = Preset::named(name)?;
        let t = p.train;
        let env = method.is_env().then(|| EnvConfig::preset(&p, Default::default(), Default::default()));
        // The student and DRAM have no shadow branch, hence no warm-up.
        let (steps, warmup) = if method.is_env() { (t.env_steps, 0) } else { (t.olat_steps, t.warmup_steps) };
        let every = t.checkpoint_every;
        let adam = AdamWConfig::default();
        // Constant for 70 % of the steps, then a half cosine to a tenth: the student's and the
        // teacher's held-out errors fell 2–8 % at the cpu budgets, where a half cosine over the
        // whole run had made both worse (docs/ARCHITECTURE.md, "Training").
        let (lr_final, lr_decay_start) = (0.1, 0.7);
        Ok(TrainConfig {
            method,
            preset: p.name.to_string(),
            w: p.w,
            s: p.s,
            steps,
            seed: 0,
            precision: Precision::Auto,
            threads: 0,
            lr: if method == Method::Ggx { GGX_LR } else { adam.lr },
            lr_final,
            lr_decay_start,
            beta1: adam.beta1,
            beta2: adam.beta2,
            eps: adam.eps,
            weight_decay: adam.weight_decay,
            lambda_ssim: if method.is_env() { 1.0 } else { OLAT_LAMBDA_SSIM },
            lambda_tone_l2: 0.0,
            lambda_neg: 0.01,
            exposure: 1.0,
            warmup_steps: warmup,
            lambda_shadow: if method.is_env() { 0.0 } else { 1.0 },
            lambda_smooth: if method == Method::Ggx { GGX_LAMBDA_SMOOTH } else { 0.0 },
            grad_clip: if method == Method::Ggx { GGX_GRAD_CLIP } else { 0.0 },
            checkpoint_every: every,
            keep_checkpoints: 2,
            shadow_resolution: p.image,
            min_weight: rh_volume::plan::DEFAULT_MIN_WEIGHT,
            plan_rays: 2,
            cache_mib: 4096,
            explode_factor: 100.0,
            explode_patience: default_explode_patience(),
            capture: None,
            env,
            visibility: if method.is_env() { Visibility::Volumetric } else { Visibility::Traced },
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

    /// The learning rate of the update that ends step `step + 1` (`step` = steps done):
    /// `lr` up to step `s₀ = lr_decay_start · (steps − 1)`, then
    /// `lr · (f + (1 − f) · ½(1 + cos(π · (step − s₀) / (steps − 1 − s₀))))`, `f = lr_final`.
    pub fn lr_at(&self, step: u64) -> f64 {
        let last = self.steps.saturating_sub(1) as f64;
        let start = self.lr_decay_start * last;
        let t = if last > start { ((step as f64 - start) / (last - start)).clamp(0.0, 1.0) } else { 1.0 };
        let f = self.lr_final;
        self.lr * (f + (1.0 - f) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos()))
    }

    /// The name a run of this config goes by in evaluations, tables and file names: the
    /// method's, with `_fast` for a student or DRAM with the fast decoder (so that a student of
    /// each decoder can be evaluated side by side).
    pub fn label(&self) -> String {
        match &self.env {
            Some(e) if self.method.is_env() && e.decoder == Decoder::Fast => format!("{}_fast", self.method.name()),
            _ => self.method.name().to_string(),
        }
    }

    /// Slab side `w·S`.
    pub fn slab(&self) -> usize {
        self.w * self.s
    }

    /// Checks the values (the error names the field).
    pub fn validate(&self, path: &Path) -> Result<()> {
        let bad = |field: &str, what: &str| Err(InferError::config(path, format!("{field}: {what}")));
        if self.s < 2 || self.s > MAX_S {
            return bad("s", &format!("must be in 2..={MAX_S}"));
        }
        if self.w > MAX_W || self.w * self.s > MAX_SLAB {
            return bad("w", &format!("must be ≤ {MAX_W} with w·S ≤ {MAX_SLAB} (the slab side in voxels)"));
        }
        if self.threads > 4096 {
            return bad("threads", "must be ≤ 4096");
        }
        if self.shadow_resolution > MAX_SHADOW_RESOLUTION {
            return bad("shadow_resolution", &format!("must be ≤ {MAX_SHADOW_RESOLUTION}"));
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
        if !(1..=8).contains(&self.plan_rays) {
            return bad("plan_rays", "must be in 1..=8 (rays per pixel side)");
        }
        if !(self.lr_final.is_finite() && (0.0..=1.0).contains(&self.lr_final)) {
            return bad("lr_final", "must be in [0, 1] (a fraction of lr)");
        }
        if !(self.lr_decay_start.is_finite() && (0.0..1.0).contains(&self.lr_decay_start)) {
            return bad("lr_decay_start", "must be in [0, 1) (a fraction of steps)");
        }
        for (f, v) in [
            ("lr", self.lr),
            ("lambda_ssim", self.lambda_ssim),
            ("lambda_tone_l2", self.lambda_tone_l2),
            ("lambda_neg", self.lambda_neg),
            ("lambda_shadow", self.lambda_shadow),
            ("lambda_smooth", self.lambda_smooth),
            ("grad_clip", self.grad_clip),
        ] {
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
        if self.visibility == Visibility::Traced && self.method.is_env() {
            return bad(
                "visibility",
                "only teacher and GGX runs trace their visibility (\"traced\"); use \"volumetric\"",
            );
        }
        match (&self.env, self.method.is_env()) {
            (None, true) => return bad("env", "a student or DRAM run needs an [env] section"),
            (Some(_), false) => return bad("env", "only student and DRAM runs take an [env] section"),
            (Some(e), true) => {
                if e.uv == 0 || ![1, 2, 4].contains(&(self.slab() / e.uv)) || !self.slab().is_multiple_of(e.uv) {
                    return bad("env.uv", "the slab w·S must be 1, 2 or 4 times the UV resolution");
                }
                if e.rows == 0 || e.cols == 0 {
                    return bad("env.rows", "the light grid needs rows, cols ≥ 1");
                }
                if e.draws == 0 || e.cameras_per_frame == 0 || e.shadow_resolution == 0 || e.light_chunk == 0 {
                    return bad("env", "draws, cameras_per_frame, shadow_resolution and light_chunk must be ≥ 1");
                }
                if e.rows > MAX_MAP_ROWS || e.cols > 2 * MAX_MAP_ROWS {
                    return bad(
                        "env.rows",
                        &format!("the light grid must be at most {MAX_MAP_ROWS} × {}", 2 * MAX_MAP_ROWS),
                    );
                }
                if e.draws > MAX_DRAWS || e.procedural > MAX_DRAWS {
                    return bad("env.draws", &format!("draws and procedural maps must be ≤ {MAX_DRAWS} each"));
                }
                if e.cameras_per_frame > 256 || e.light_chunk > 4096 || e.shadow_resolution > MAX_SHADOW_RESOLUTION {
                    return bad(
                        "env",
                        &format!(
                            "cameras_per_frame ≤ 256, light_chunk ≤ 4096, shadow_resolution ≤ {MAX_SHADOW_RESOLUTION}"
                        ),
                    );
                }
            }
            (None, false) => {}
        }
        Ok(())
    }

    /// Reads a complete config (unknown or missing keys are errors naming the file).
    pub fn load(path: &Path) -> Result<TrainConfig> {
        let text = std::fs::read_to_string(path).map_err(|source| InferError::Io { path: path.into(), source })?;
        let cfg: TrainConfig = toml::from_str(&text).map_err(|e| InferError::config(path, e.to_string().trim()))?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    /// The config with `KEY=VALUE` overrides applied, as `rhands train --set` takes them: `KEY`
    /// names a field of the config (`env.KEY` one of its `[env]` section), `VALUE` is a TOML value
    /// (`0.5`, `true`, `"text"`; a bare word is read as a string). A key the config does not
    /// have, a value of the wrong type, or a result that fails [`TrainConfig::validate`] is an
    /// error naming the key; `method` and `preset` cannot be overridden.
    pub fn with_overrides(&self, overrides: &[String]) -> Result<TrainConfig> {
        let what = "--set";
        let mut table: toml::Table =
            toml::from_str(&self.to_toml()?).map_err(|e| InferError::invalid(what, e.to_string()))?;
        for o in overrides {
            let Some((key, value)) = o.split_once('=') else {
                return Err(InferError::invalid(what, format!("{o:?}: expected KEY=VALUE")));
            };
            let key = key.trim();
            if key == "method" || key == "preset" {
                return Err(InferError::invalid(
                    what,
                    format!("{key}: cannot be overridden (it selects the defaults)"),
                ));
            }
            let value: toml::Value = toml::from_str::<toml::Table>(&format!("v = {}", value.trim()))
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(value.trim().to_string()));
            let mut at = &mut table;
            let mut parts: Vec<&str> = key.split('.').collect();
            let last = parts.pop().unwrap_or_default();
            for p in parts {
                at = match at.get_mut(p) {
                    Some(toml::Value::Table(t)) => t,
                    _ => {
                        return Err(InferError::invalid(
                            what,
                            format!("{key}: this run's config has no [{p}] section"),
                        ));
                    }
                };
            }
            match at.get_mut(last) {
                Some(slot) if !slot.is_table() => *slot = value,
                _ => return Err(InferError::invalid(what, format!("{key}: not a key of this run's config"))),
            }
        }
        let cfg: TrainConfig =
            table.try_into().map_err(|e: toml::de::Error| InferError::invalid(what, e.to_string()))?;
        cfg.validate(Path::new(what))?;
        Ok(cfg)
    }

    /// The TOML text (method first).
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| InferError::invalid("config", e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides_set_known_keys_and_reject_the_rest() {
        let c = TrainConfig::preset(Method::Ggx, "tiny").unwrap();
        let o = c.with_overrides(&["grad_clip=2.5".into(), "steps = 7".into(), "lr=1".into()]).unwrap();
        assert_eq!((o.grad_clip, o.steps, o.lr), (2.5, 7, 1.0));
        assert_eq!(TrainConfig { grad_clip: c.grad_clip, steps: c.steps, lr: c.lr, ..o }, c);
        let s = TrainConfig::preset(Method::Student, "tiny").unwrap();
        assert_eq!(s.with_overrides(&["env.draws=3".into()]).unwrap().env.unwrap().draws, 3);
        for (bad, names) in [
            ("learning_rate=1", "learning_rate"),
            ("grad_clip", "KEY=VALUE"),
            ("grad_clip=-1", "grad_clip"),
            ("steps=\"many\"", "steps"),
            ("method=teacher", "method"),
            ("env.draws=3", "[env]"),
        ] {
            let e = c.with_overrides(&[bad.into()]).unwrap_err().to_string();
            assert!(e.contains(names), "{bad}: {e}");
        }
    }

    #[test]
    fn round_trips_through_toml_with_method_at_the_top_and_rejects_unknown_keys() {
        let c = TrainConfig::preset(Method::Ggx, "tiny").unwrap();
        let text = c.to_toml().unwrap();
        assert!(text.starts_with("method = \"ggx\""), "{text}");
        let dir = std::env::temp_dir().join(format!("rh-infer-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("config.toml");
        std::fs::write(&p, &text).unwrap();
        assert_eq!(TrainConfig::load(&p).unwrap(), c);
        std::fs::write(&p, format!("{text}\nlearning_rate = 1.0\n")).unwrap();
        let e = TrainConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("config.toml") && e.contains("learning_rate"), "{e}");
        // Fields added later (explode_patience, lr_final, lr_decay_start) default when absent, to
        // what runs did before them: a constant rate.
        let old: String = text
            .lines()
            .filter(|l| !["explode_patience", "lr_final", "lr_decay_start"].iter().any(|k| l.starts_with(k)))
            .map(|l| format!("{l}\n"))
            .collect();
        std::fs::write(&p, &old).unwrap();
        assert_eq!(TrainConfig::load(&p).unwrap(), TrainConfig { lr_final: 1.0, lr_decay_start: 0.0, ..c.clone() });
        std::fs::write(&p, text.replace("lr_final = 0.1", "lr_final = 1.5")).unwrap();
        let e = TrainConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("lr_final"), "{e}");
        std::fs::write(&p, text.replace("lr_decay_start = 0.7", "lr_decay_start = 1.0")).unwrap();
        let e = TrainConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("lr_decay_start"), "{e}");
        // GGX and the student render 2 × 2 rays at silhouette pixels; a run written before
        // `plan_rays` existed rendered one ray per pixel, and still does.
        assert_eq!(c.plan_rays, 2);
        assert_eq!(TrainConfig::preset(Method::Student, "cpu").unwrap().plan_rays, 2);
        let old: String = text.lines().filter(|l| !l.starts_with("plan_rays")).map(|l| format!("{l}\n")).collect();
        std::fs::write(&p, &old).unwrap();
        assert_eq!(TrainConfig::load(&p).unwrap().plan_rays, 1);
        // GGX clips its gradient; a run written before `grad_clip` existed does not.
        assert_eq!(c.grad_clip, GGX_GRAD_CLIP);
        assert_eq!(TrainConfig::preset(Method::Teacher, "cpu").unwrap().grad_clip, 0.0);
        let old: String = text.lines().filter(|l| !l.starts_with("grad_clip")).map(|l| format!("{l}\n")).collect();
        std::fs::write(&p, &old).unwrap();
        assert_eq!(TrainConfig::load(&p).unwrap().grad_clip, 0.0);
        // GGX learns at its own rate; a run keeps the rate its config was written with.
        assert_eq!(c.lr, GGX_LR);
        assert_eq!(TrainConfig::preset(Method::Teacher, "cpu").unwrap().lr, 5e-4);
        assert!(text.contains("\nlr = 0.002\n"), "{text}");
        std::fs::write(&p, text.replace("\nlr = 0.002\n", "\nlr = 0.0005\n")).unwrap();
        assert_eq!(TrainConfig::load(&p).unwrap().lr, 5e-4);
        // A run written before the tone-mapped L2 existed trains without it.
        let old: String = text.lines().filter(|l| !l.starts_with("lambda_tone_l2")).map(|l| format!("{l}\n")).collect();
        std::fs::write(&p, &old).unwrap();
        assert_eq!(TrainConfig::load(&p).unwrap().lambda_tone_l2, 0.0);
        std::fs::write(&p, text.replace("lambda_tone_l2 = ", "lambda_tone_l2 = -1")).unwrap();
        let e = TrainConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("lambda_tone_l2"), "{e}");
        // So does the warm-up's shadow supervision (absent: none).
        assert_eq!(c.lambda_shadow, 1.0);
        let old: String = text.lines().filter(|l| !l.starts_with("lambda_shadow")).map(|l| format!("{l}\n")).collect();
        std::fs::write(&p, &old).unwrap();
        assert_eq!(TrainConfig::load(&p).unwrap().lambda_shadow, 0.0);
        // GGX and the teacher trace their visibility; a run written before `visibility` existed
        // has the paper's volumetric shadow; a student cannot trace.
        assert_eq!(c.visibility, Visibility::Traced);
        assert_eq!(TrainConfig::preset(Method::Teacher, "cpu").unwrap().visibility, Visibility::Traced);
        assert_eq!(TrainConfig::preset(Method::Student, "cpu").unwrap().visibility, Visibility::Volumetric);
        let old: String = text.lines().filter(|l| !l.starts_with("visibility")).map(|l| format!("{l}\n")).collect();
        std::fs::write(&p, &old).unwrap();
        assert_eq!(TrainConfig::load(&p).unwrap().visibility, Visibility::Volumetric);
        std::fs::write(&p, text.replace("visibility = \"traced\"", "visibility = \"sharp\"")).unwrap();
        assert!(TrainConfig::load(&p).unwrap_err().to_string().contains("visibility"));
        let mut st = TrainConfig::preset(Method::Student, "tiny").unwrap();
        st.visibility = Visibility::Traced;
        assert!(st.validate(&p).unwrap_err().to_string().contains("visibility"));
        for bad in ["plan_rays = 0", "plan_rays = 9"] {
            std::fs::write(&p, text.replace("plan_rays = 2", bad)).unwrap();
            let e = TrainConfig::load(&p).unwrap_err().to_string();
            assert!(e.contains("plan_rays"), "{e}");
        }
        // A student's [env] written before procedural maps existed loads with none.
        let st = TrainConfig::preset(Method::Student, "tiny").unwrap();
        let st_text = st.to_toml().unwrap();
        assert!(st_text.contains("procedural = 4"), "{st_text}");
        let old: String = st_text.lines().filter(|l| !l.starts_with("procedural")).map(|l| format!("{l}\n")).collect();
        std::fs::write(&p, &old).unwrap();
        assert_eq!(TrainConfig::load(&p).unwrap().env.unwrap().procedural, 0);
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

    #[test]
    fn absurd_sizes_are_refused_before_anything_is_allocated() {
        let dir = std::env::temp_dir().join(format!("rh-infer-config-sizes-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("config.toml");
        let text = TrainConfig::preset(Method::Student, "tiny").unwrap().to_toml().unwrap();
        for (from, to, field) in [
            ("w = 8", "w = 1000000", "w:"),
            ("s = 4", "s = 18446744073709551615", "s:"),
            ("shadow_resolution = 32\n", "shadow_resolution = 100000000\n", "shadow_resolution"),
            ("rows = 4", "rows = 100000", "env.rows"),
            ("draws = 8", "draws = 1000000000", "env.draws"),
        ] {
            assert!(text.contains(from), "{from} in {text}");
            std::fs::write(&p, text.replacen(from, to, 1)).unwrap();
            let e = TrainConfig::load(&p).unwrap_err().to_string();
            assert!(e.contains("config.toml") && e.contains(field), "{to}: {e}");
        }
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn learning_rate_follows_a_half_cosine_from_lr_to_lr_final() {
        let mut c = TrainConfig::preset(Method::Student, "tiny").unwrap();
        assert_eq!((c.lr_final, c.lr_decay_start), (0.1, 0.7), "the presets' schedule");
        (c.steps, c.lr, c.lr_final, c.lr_decay_start) = (101, 1e-3, 0.1, 0.0);
        assert!((c.lr_at(0) - 1e-3).abs() < 1e-15);
        assert!((c.lr_at(50) - 0.55e-3).abs() < 1e-12, "half way: the mean of both ends");
        assert!((c.lr_at(100) - 1e-4).abs() < 1e-15);
        assert!((c.lr_at(500) - 1e-4).abs() < 1e-15, "past the end it stays at the floor");
        assert!((1..=100).all(|s| c.lr_at(s) < c.lr_at(s - 1)), "decreasing");
        // Symmetric about the middle: lr(s) + lr(N−1−s) = lr·(1 + f).
        assert!((0..=100).all(|s| (c.lr_at(s) + c.lr_at(100 - s) - 1.1e-3).abs() < 1e-12));
        // Constant for the first 60 % of the steps, then the same half cosine over the rest.
        c.lr_decay_start = 0.6;
        assert!((0..=60).all(|s| c.lr_at(s) == 1e-3), "constant until the decay starts");
        assert!((c.lr_at(80) - 0.55e-3).abs() < 1e-12, "half way through the decay");
        assert!((c.lr_at(100) - 1e-4).abs() < 1e-15);
        assert!((61..=100).all(|s| c.lr_at(s) < c.lr_at(s - 1)), "decreasing after the start");
        c.lr_final = 1.0;
        assert!((0..=100).all(|s| c.lr_at(s) == 1e-3), "constant");
    }
}
