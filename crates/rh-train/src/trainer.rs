//! The training loop of the OLAT teacher and the GGX baseline (`docs/ARCHITECTURE.md`, "Training").
//!
//! One step: draw a (frame, camera, light) of the training split with a seeded SplitMix64 (its
//! state is saved in every checkpoint, so a resumed run draws the same samples), build or fetch
//! the sample ([`crate::sample`]), predict the voxel colours, multiply by the light factor,
//! render through the plan and take
//!
//! `loss = L2 + λ_ssim·(1 − SSIM) + λ_neg·mean(ReLU(−c))`,
//!
//! with `L2` the masked L2 on the 0–255 linear scale × 1/625 (Goliath), SSIM (rh_core's, 11×11
//! Gaussian) between the renders tone-mapped with rh_core's tone map (`srgb(clamp(exposure ·
//! radiance, 0, 1))`, radiance = value / 255) within the mask, in place of the VGG term; λ_ssim =
//! 1 (at a typical mid-training L2 of 0.2–0.5 it makes the structural term about a third of the
//! loss) and λ_neg = 0.01 (per unit of 0–255 colour below zero). GGX adds `λ_smooth` × its material
//! map's roughness ([`rh_infer::Model::regulariser`]). AdamW (lr 5e-4). For the first
//! `warmup_steps` the physical transmittance T replaces σ(shadow logit). Each step's gradient norm
//! is logged, and a gradient longer than `grad_clip` (when > 0) is scaled down to it before the
//! update.
//!
//! A non-finite loss or gradient, or a loss above `explode_factor` × its running mean for
//! `explode_patience` consecutive steps (armed after 20 steps), is a divergence, caught before the
//! update: nothing is written for that step. [`Trainer::train`] then **rolls back**: it restores
//! the last good checkpoint (weights, optimiser moments, sampler state, step), halves the learning
//! rate from there on (`lr_scale`, saved in every later checkpoint) and continues; after
//! [`MAX_ROLLBACKS`] rollbacks, or with no checkpoint to return to, it stops with
//! [`TrainError::Diverged`] naming the last good checkpoint. Single spikes are trained on as usual,
//! and a rollback is deterministic, so a resumed run still reproduces the uninterrupted one exactly.

use rh_core::rng::SplitMix64;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use rh_nets::Runtime;
use rh_stage::Capture;
use tch::{Kind, Tensor, nn};

use crate::adamw::AdamW;
use crate::checkpoint::{Checkpoint, TrainState};
use crate::distill::EnvSource;
use crate::error::{Result, TrainError};
use crate::loss;
use crate::sample::{Sample, SampleKey, SampleSource, Split, render};
use rh_infer::run::{MetricsLine, RunDir};
use rh_infer::{Model, TrainConfig};

/// Steps after which the exploding-loss guard is armed.
const GUARD_AFTER: u64 = 20;
/// Rollbacks to the last good checkpoint (each halving the learning rate) before a diverging run
/// stops.
pub const MAX_ROLLBACKS: u32 = 3;

/// Serialises seeding + network construction: libtorch's generator is global, and two runs in one
/// process (tests) must each see their own seed's initial weights.
static INIT: Mutex<()> = Mutex::new(());

/// Seed mixing of the sample stream (keeps it distinct from other streams of the same seed).
const SAMPLE_STREAM: u64 = 0x5DEE_CE66_D1CE_5EED;

/// The loss terms of one render.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepStats {
    /// Step number, from 1.
    pub step: u64,
    pub key: SampleKey,
    pub loss: f64,
    pub l2: f64,
    pub ssim: f64,
    pub negative: f64,
    /// Global L2 norm of the gradient, before clipping.
    pub grad_norm: f64,
    /// Whether the physical transmittance replaced σ(shadow).
    pub warmup: bool,
}

/// Where a step's time went (summed over steps).
#[derive(Clone, Copy, Debug, Default)]
pub struct StepTimes {
    /// Fetching or building the sample (features, plans, shadows, images when not cached).
    pub sample: Duration,
    /// Network forward, render and loss.
    pub forward: Duration,
    pub backward: Duration,
    pub optimizer: Duration,
    pub checkpoint: Duration,
}

/// What a finished `train` reports.
#[derive(Clone, Debug)]
pub struct TrainSummary {
    pub steps: u64,
    /// Steps run by this call.
    pub ran: u64,
    pub last_loss: f64,
    /// Mean loss over the last 10% of this call's steps (at least one).
    pub recent_loss: f64,
    pub seconds: f64,
    pub checkpoint: Option<PathBuf>,
    /// Rollbacks after divergences, over the run's whole history.
    pub rollbacks: u32,
}

/// A training run: model, optimiser, samples, RNG and run folder.
pub struct Trainer {
    pub cfg: TrainConfig,
    pub run: RunDir,
    pub rt: Runtime,
    pub vs: nn::VarStore,
    pub model: Model,
    pub opt: AdamW,
    pub source: SampleSource,
    /// The distillation samples of a student or DRAM run.
    pub env: Option<EnvSource>,
    /// The training samples the RNG draws from.
    pub keys: Vec<SampleKey>,
    pub rng: SplitMix64,
    /// Completed steps.
    pub step: u64,
    pub times: StepTimes,
    pub last_checkpoint: Option<PathBuf>,
    ema: Option<f64>,
    /// Consecutive steps above the explosion threshold.
    spikes: u64,
    last_loss: f64,
    /// Factor on the scheduled learning rate (halved at each rollback).
    pub lr_scale: f64,
    /// Rollbacks so far.
    pub rollbacks: u32,
    /// Steps whose loss is made NaN once each ([`Trainer::inject_nan_at`]).
    faults: Vec<u64>,
}

/// Tone-maps 0–255 linear values like `rh_core::tonemap` (clamp, then the sRGB curve),
/// differentiably: the power branch is evaluated at ≥ the linear segment's end so its gradient
/// stays finite where it is not selected.
pub fn tone_map(x255: &Tensor, exposure: f64) -> Tensor {
    let x = (x255 * (exposure / 255.0)).clamp(0.0, 1.0);
    let pow = x.clamp_min(0.003_130_8).pow_tensor_scalar(1.0 / 2.4) * 1.055 - 0.055;
    (&x * 12.92).where_self(&x.le(0.003_130_8), &pow)
}

/// `(total, l2, ssim, negative)` of a render against its target: the linear L2, the SSIM of the
/// tone-mapped images, the negative-colour penalty; the total adds the tone-mapped images' L2
/// where `lambda_tone_l2` asks for it.
pub fn losses(cfg: &TrainConfig, pred: &Tensor, colour: &Tensor, sample: &Sample) -> (Tensor, Tensor, Tensor, Tensor) {
    let l2 = loss::masked_l2(pred, &sample.target, &sample.mask);
    let (tm_pred, tm_target) = (tone_map(pred, cfg.exposure), tone_map(&sample.target, cfg.exposure));
    let ssim = loss::ssim(&tm_pred, &tm_target, Some(&sample.mask));
    let neg = loss::negative_penalty(colour);
    let mut total = &l2 + (-&ssim + 1.0) * cfg.lambda_ssim + &neg * cfg.lambda_neg;
    if cfg.lambda_tone_l2 > 0.0 {
        total += loss::masked_mse(&tm_pred, &tm_target, &sample.mask) * cfg.lambda_tone_l2;
    }
    (total, l2, ssim, neg)
}

/// The warm-up's shadow supervision: mean squared difference between the learned visibility
/// σ(shadow logit) and the physical transmittance, both `[B, S, H, W]`, over all voxels.
pub fn shadow_loss(visibility: &Tensor, transmittance: &Tensor) -> Tensor {
    (visibility - transmittance.to_kind(visibility.kind())).square().mean(Kind::Float)
}

impl Trainer {
    /// Starts a new run in `run_dir` (which must not hold checkpoints).
    pub fn new(cfg: TrainConfig, capture_dir: &Path, run_dir: &Path) -> Result<Trainer> {
        cfg.validate(Path::new("config"))?;
        let run = RunDir::new(run_dir);
        let capture = Capture::open(capture_dir)?;
        let t = Trainer::build(cfg, capture, run)?;
        t.run.create(&t.cfg)?;
        Ok(t)
    }

    /// Resumes the run in `run_dir` from its latest checkpoint (or from scratch when it has none),
    /// optionally with a new total step count.
    pub fn resume(run_dir: &Path, capture_dir: &Path, steps: Option<u64>) -> Result<Trainer> {
        let run = RunDir::new(run_dir);
        let mut cfg = run.load_config()?;
        if let Some(n) = steps {
            cfg.steps = n;
        }
        let capture = Capture::open(capture_dir)?;
        let mut t = Trainer::build(cfg, capture, run)?;
        std::fs::create_dir_all(t.run.checkpoints())
            .map_err(|source| TrainError::Io { path: t.run.checkpoints(), source })?;
        if let Some(ck) = Checkpoint::latest(&t.run.checkpoints())? {
            t.restore(&ck)?;
        }
        t.run.truncate_metrics(t.step)?;
        t.run.write_config(&t.cfg)?;
        Ok(t)
    }

    fn build(cfg: TrainConfig, capture: Capture, run: RunDir) -> Result<Trainer> {
        if cfg.threads > 0 {
            tch::set_num_threads(cfg.threads as i32);
        }
        let rt = Runtime::resolve(cfg.precision);
        let env = match &cfg.env {
            Some(e) => Some(EnvSource::new(e, cfg.method, cfg.seed, cfg.plan_rays.max(1))?),
            None => None,
        };
        let keys = match &env {
            Some(e) => e.keys(&capture),
            None => SampleSource::keys(&capture, Split::Train),
        };
        if keys.is_empty() {
            return Err(TrainError::config(
                capture.layout.splits(),
                "no training samples (train frames × cameras × train lights)",
            ));
        }
        let (w, h) = (capture.info.width, capture.info.height);
        if w < 11 || h < 11 {
            return Err(TrainError::config(
                capture.layout.info(),
                format!("images are {w}×{h}; SSIM needs at least 11×11"),
            ));
        }
        let source = SampleSource::for_config(capture, &cfg, cfg.shadow_resolution, cfg.cache_mib << 20, rt.device)?;
        let (vs, model) = {
            // The guard only serialises initialisation; a poisoned lock still serialises.
            let _g = INIT.lock().unwrap_or_else(|p| p.into_inner());
            tch::manual_seed(cfg.seed as i64);
            let vs = nn::VarStore::new(rt.device);
            let model = Model::new(&vs, &cfg);
            (vs, model)
        };
        let opt = AdamW::new(vs.variables().into_iter().collect(), cfg.adamw());
        let rng = SplitMix64::new(cfg.seed ^ SAMPLE_STREAM);
        Ok(Trainer {
            cfg,
            run,
            rt,
            vs,
            model,
            opt,
            source,
            env,
            keys,
            rng,
            step: 0,
            times: StepTimes::default(),
            last_checkpoint: None,
            ema: None,
            spikes: 0,
            last_loss: f64::NAN,
            lr_scale: 1.0,
            rollbacks: 0,
            faults: Vec::new(),
        })
    }

    /// Renders the distillation targets of a student or DRAM run that are not on disk yet
    /// (nothing for the teacher and GGX); `progress(n)` counts images. [`Trainer::train`] calls
    /// it when it has not run.
    pub fn prepare(&mut self, progress: &dyn Fn(u64)) -> Result<()> {
        let Some(env) = self.env.as_mut() else { return Ok(()) };
        let teacher = RunDir::new(&env.cfg.teacher).load_config()?;
        if (teacher.w, teacher.s) != (self.cfg.w, self.cfg.s) {
            return Err(TrainError::config(
                self.run.config(),
                format!(
                    "w = {}, s = {} differ from the teacher's w = {}, s = {} (the student decodes the teacher's slab)",
                    self.cfg.w, self.cfg.s, teacher.w, teacher.s
                ),
            ));
        }
        env.prepare(&mut self.source, &self.keys, progress)
    }

    /// The sample of `key` (OLAT, or distillation for a student or DRAM run).
    pub fn sample(&mut self, key: SampleKey) -> Result<Sample> {
        match self.env.as_mut() {
            Some(env) => env.get(&mut self.source, key, &self.cfg),
            None => self.source.get(key),
        }
    }

    /// Predicted voxel colour `[1, 3S, H, W]` (unit irradiance) and the render `[1, 3, H, W]`.
    pub fn predict(&self, sample: &Sample, physical_shadow: bool) -> (Tensor, Tensor) {
        let (colour, pred, _) = self.predict_with_shadow(sample, physical_shadow, false);
        (colour, pred)
    }

    /// [`Trainer::predict`] and, with `want_shadow`, the learned shadow visibility of a teacher or
    /// GGX ([`Model::colour_and_shadow`]).
    pub fn predict_with_shadow(
        &self,
        sample: &Sample,
        physical_shadow: bool,
        want_shadow: bool,
    ) -> (Tensor, Tensor, Option<Tensor>) {
        let t = physical_shadow.then_some(&sample.transmittance);
        let (colour, shadow) = self.model.colour_and_shadow(&self.rt, &sample.features, &sample.theta, t, want_shadow);
        let pred = render(&colour, sample);
        (colour, pred, shadow)
    }

    /// Restores the checkpoint `ck`: weights, moments, step, sampler state, learning-rate scale.
    fn restore(&mut self, ck: &Path) -> Result<()> {
        let state = Checkpoint::load(ck, &mut self.opt)?;
        self.step = state.step;
        self.rng = SplitMix64::new(state.rng);
        self.last_loss = state.loss;
        self.ema = Some(state.loss);
        self.spikes = 0;
        self.lr_scale = state.lr_scale;
        self.rollbacks = state.rollbacks;
        self.last_checkpoint = Some(ck.to_path_buf());
        Ok(())
    }

    /// Makes the loss of step `step` NaN, once (each call adds one such fault): how the tests
    /// exercise the divergence guard and the rollback.
    pub fn inject_nan_at(&mut self, step: u64) {
        self.faults.push(step);
    }

    fn last_good(&self) -> String {
        self.last_checkpoint.as_ref().map_or_else(|| "none".to_string(), |p| p.display().to_string())
    }

    /// One optimiser step; writes its metrics line and, when due, a checkpoint.
    pub fn step(&mut self) -> Result<StepStats> {
        let t0 = Instant::now();
        let key = self.keys[self.rng.below(self.keys.len() as u64) as usize];
        let sample = self.sample(key)?;
        let t1 = Instant::now();
        let warmup = self.step < self.cfg.warmup_steps;
        let supervise = warmup && self.cfg.lambda_shadow > 0.0 && self.model.has_shadow_branch();
        let (colour, pred, shadow) = self.predict_with_shadow(&sample, warmup, supervise);
        let (mut total, l2, ssim, neg) = losses(&self.cfg, &pred, &colour, &sample);
        if let Some(vis) = shadow {
            total += shadow_loss(&vis, &sample.transmittance) * self.cfg.lambda_shadow;
        }
        if self.cfg.lambda_smooth > 0.0
            && let Some(r) = self.model.regulariser()
        {
            total += r * self.cfg.lambda_smooth;
        }
        if let Some(i) = self.faults.iter().position(|&f| f == self.step + 1) {
            self.faults.remove(i);
            total *= f64::NAN;
        }
        let loss = total.double_value(&[]);
        let t2 = Instant::now();
        let step = self.step + 1;
        let spike = self.ema.is_some_and(|m| self.step >= GUARD_AFTER && loss > self.cfg.explode_factor * m);
        let spikes = if spike { self.spikes + 1 } else { 0 };
        let why = if !loss.is_finite() {
            Some("not finite".to_string())
        } else if spikes >= self.cfg.explode_patience {
            Some(format!(
                "{spikes} consecutive steps above {}× the running mean {:.4}",
                self.cfg.explode_factor,
                self.ema.unwrap_or(f64::NAN)
            ))
        } else {
            None
        };
        if let Some(why) = why {
            return Err(self.diverged(step, loss, why));
        }
        self.opt.zero_grad();
        total.backward();
        let grad_norm = self.opt.grad_norm();
        if !grad_norm.is_finite() {
            return Err(self.diverged(step, loss, "gradient not finite".into()));
        }
        self.opt.clip_grad_norm(grad_norm, self.cfg.grad_clip);
        let t3 = Instant::now();
        self.opt.config.lr = self.cfg.lr_at(self.step) * self.lr_scale;
        self.opt.step();
        let t4 = Instant::now();
        self.step = step;
        self.spikes = spikes;
        self.last_loss = loss;
        self.ema = Some(self.ema.map_or(loss, |m| 0.98 * m + 0.02 * loss));
        let stats = StepStats {
            step,
            key,
            loss,
            l2: l2.double_value(&[]),
            ssim: ssim.double_value(&[]),
            negative: neg.double_value(&[]),
            grad_norm,
            warmup,
        };
        self.times.sample += t1 - t0;
        self.times.forward += t2 - t1;
        self.times.backward += t3 - t2;
        self.times.optimizer += t4 - t3;
        Ok(stats)
    }

    fn diverged(&self, step: u64, loss: f64, why: String) -> TrainError {
        let after = if self.rollbacks > 0 {
            format!(" (after {} rollbacks to it, each halving the learning rate)", self.rollbacks)
        } else {
            String::new()
        };
        TrainError::Diverged { step, loss, why, last_good: self.last_good(), after }
    }

    /// Returns to the last good checkpoint with half the learning rate, when a rollback is left
    /// and there is a checkpoint; `Ok(false)` otherwise.
    fn roll_back(&mut self) -> Result<bool> {
        let Some(ck) = self.last_checkpoint.clone() else { return Ok(false) };
        if self.rollbacks >= MAX_ROLLBACKS {
            return Ok(false);
        }
        let (scale, rollbacks) = (self.lr_scale * 0.5, self.rollbacks + 1);
        self.restore(&ck)?;
        (self.lr_scale, self.rollbacks) = (scale, rollbacks);
        self.run.truncate_metrics(self.step)?;
        Ok(true)
    }

    /// Writes a checkpoint of the current state and prunes old ones.
    pub fn save(&mut self) -> Result<PathBuf> {
        let t0 = Instant::now();
        let state = TrainState {
            step: self.step,
            rng: self.rng.state(),
            loss: self.last_loss,
            lr_scale: self.lr_scale,
            rollbacks: self.rollbacks,
        };
        let p = Checkpoint::save(&self.run.checkpoints(), &self.opt, &state)?;
        self.run.prune_checkpoints(self.cfg.keep_checkpoints)?;
        self.last_checkpoint = Some(p.clone());
        self.times.checkpoint += t0.elapsed();
        Ok(p)
    }

    /// Trains up to `cfg.steps`, logging every step to `metrics.jsonl`, checkpointing every
    /// `checkpoint_every` steps and at the end; `on_step` sees every step (progress bars).
    pub fn train(&mut self, mut on_step: impl FnMut(&StepStats, f64)) -> Result<TrainSummary> {
        self.prepare(&|_| {})?;
        let start = Instant::now();
        let first = self.step;
        let mut recent = Vec::new();
        while self.step < self.cfg.steps {
            let s = match self.step() {
                Ok(s) => s,
                Err(e @ TrainError::Diverged { .. }) => {
                    if self.roll_back()? {
                        tracing::warn!(
                            "{e}: rolled back to step {} with learning rate × {} (rollback {} of {MAX_ROLLBACKS})",
                            self.step,
                            self.lr_scale,
                            self.rollbacks
                        );
                        continue;
                    }
                    return Err(e);
                }
                Err(e) => return Err(e),
            };
            let rate = (self.step - first) as f64 / start.elapsed().as_secs_f64().max(1e-9);
            self.run.append_metrics(&[MetricsLine {
                step: s.step,
                loss: s.loss,
                l2: s.l2,
                ssim: s.ssim,
                rate,
                grad_norm: Some(s.grad_norm),
            }])?;
            recent.push(s.loss);
            on_step(&s, rate);
            if self.step.is_multiple_of(self.cfg.checkpoint_every) || self.step == self.cfg.steps {
                self.save()?;
            }
        }
        let ran = self.step - first;
        let tail = recent.len().div_ceil(10).max(1).min(recent.len().max(1));
        let recent_loss = if recent.is_empty() {
            self.last_loss
        } else {
            recent[recent.len() - tail..].iter().sum::<f64>() / tail as f64
        };
        Ok(TrainSummary {
            steps: self.step,
            ran,
            last_loss: self.last_loss,
            recent_loss,
            seconds: start.elapsed().as_secs_f64(),
            checkpoint: self.last_checkpoint.clone(),
            rollbacks: self.rollbacks,
        })
    }

    /// Steps completed so far (the step the next [`Trainer::step`] ends is one more).
    pub fn steps_done(&self) -> u64 {
        self.step
    }

    /// Student and DRAM: how many (frame, camera) distillation bases [`Trainer::prepare`] renders
    /// (the unit of its progress); `None` for the teacher and GGX.
    pub fn distill_bases(&self) -> Option<u64> {
        self.env.as_ref().map(|_| EnvSource::basis_count(&self.keys) as u64)
    }

    /// One line: method, preset, sizes, precision, device, samples and the steps still to run.
    pub fn describe(&self) -> String {
        let decoder = match &self.cfg.env {
            Some(e) => format!(", {} decoder", e.decoder.name()),
            None => String::new(),
        };
        format!(
            "{}{decoder} at preset {} (w {}, S {}), {} on {:?}, {} training samples, steps {}..{}",
            self.cfg.method.name(),
            self.cfg.preset,
            self.cfg.w,
            self.cfg.s,
            if self.rt.kind == Kind::BFloat16 { "bf16" } else { "fp32" },
            self.rt.device,
            self.keys.len(),
            self.step + 1,
            self.cfg.steps
        )
    }

    /// Student and DRAM: one line on the distillation set (bases, lights, samples, draws, folder).
    pub fn describe_distillation(&self) -> Option<String> {
        let env = self.env.as_ref()?;
        Some(format!(
            "distillation set: {} (frame, camera) bases of {} lights each; {} samples ({} draws of {} training maps) in {}",
            EnvSource::basis_count(&self.keys),
            env.cfg.rows * env.cfg.cols,
            self.keys.len(),
            env.draws.len(),
            env.envs.train.len(),
            env.dir.display()
        ))
    }

    /// Student and DRAM, after [`Trainer::prepare`]: where the teacher's render time went.
    pub fn describe_distillation_times(&self) -> Option<String> {
        let p = &self.env.as_ref()?.prepare_times;
        Some(format!(
            "teacher renders: deep shadows {:.1} s, light features {:.1} s, U-Net {:.1} s, pixel visibility {:.1} s, \
             images {:.1} s",
            p.shadows.as_secs_f64(),
            p.features.as_secs_f64(),
            p.network.as_secs_f64(),
            p.visibility.as_secs_f64(),
            p.march.as_secs_f64()
        ))
    }

    /// One line: where the time of the last `ran` steps went, per step, and the sample cache.
    pub fn describe_times(&self, ran: u64) -> String {
        let (t, st) = (&self.times, &self.source.times);
        let ms = |d: Duration| d.as_secs_f64() * 1e3 / ran.max(1) as f64;
        format!(
            "per step: sample {:.1} ms (grid {:.0} ms, plans {:.0} ms, shadows {:.0} ms, features {:.0} ms, images {:.0} ms in all; \
             {} of {} samples fully cached, cache {} MiB), forward {:.1} ms, backward {:.1} ms, optimiser {:.1} ms",
            ms(t.sample),
            st.grid.as_secs_f64() * 1e3,
            st.plan.as_secs_f64() * 1e3,
            st.shadow.as_secs_f64() * 1e3,
            st.features.as_secs_f64() * 1e3,
            st.images.as_secs_f64() * 1e3,
            st.hits,
            st.served,
            self.source.cached_bytes() >> 20,
            ms(t.forward),
            ms(t.backward),
            ms(t.optimizer),
        )
    }

    /// Student and DRAM: one line on where the samples' time went, per step.
    pub fn describe_sample_times(&self, ran: u64) -> Option<String> {
        let g = &self.env.as_ref()?.get_times;
        let ms = |d: Duration| d.as_secs_f64() * 1e3 / ran.max(1) as f64;
        Some(format!(
            "distillation sample per step: view {:.1} ms, frame {:.1} ms, visibility {:.1} ms, input {:.1} ms, target {:.1} ms",
            ms(g.view),
            ms(g.frame),
            ms(g.visibility),
            ms(g.input),
            ms(g.target)
        ))
    }

    /// Mean loss terms `(loss, l2, ssim)` over `keys` without gradients (σ(shadow) unless
    /// `physical_shadow`).
    pub fn mean_loss(&mut self, keys: &[SampleKey], physical_shadow: bool) -> Result<(f64, f64, f64)> {
        let mut sum = (0.0, 0.0, 0.0);
        for &k in keys {
            let sample = self.sample(k)?;
            let (l, l2, ssim) = tch::no_grad(|| {
                let (colour, pred) = self.predict(&sample, physical_shadow);
                let (l, l2, ssim, _) = losses(&self.cfg, &pred, &colour, &sample);
                (l.double_value(&[]), l2.double_value(&[]), ssim.double_value(&[]))
            });
            sum = (sum.0 + l, sum.1 + l2, sum.2 + ssim);
        }
        let n = keys.len().max(1) as f64;
        Ok((sum.0 / n, sum.1 / n, sum.2 / n))
    }
}
