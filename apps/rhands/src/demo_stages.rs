//! The stages of `rhands demo` after the hand sheet: light-stage captures, training, evaluation,
//! the runtime benchmark, the turntable and the report. Each stage reuses finished work: a
//! capture resumes (complete images are kept), a run whose latest checkpoint has reached its
//! step count is not trained again (a shorter one is resumed), an evaluation whose
//! `metrics.json` names the same checkpoints is kept, and the turntable and benchmark files are
//! kept when present.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use rh_core::io;
use rh_eval::olat_eval::EvalReport;
use rh_train::{Checkpoint, Decoder, EnvConfig, Method, RunDir, TrainConfig};

/// Sizes and step counts of one demo preset.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DemoPlan {
    /// Capture and network size preset (tiny for `--quick`).
    pub preset: String,
    pub subjects: usize,
    /// Training seeds of the teacher and GGX per subject.
    pub seeds: u64,
    pub teacher_steps: u64,
    pub ggx_steps: u64,
    /// Student steps with the paper's decoder.
    pub student_steps: u64,
    /// Student steps with the fast decoder (the default on every CPU): more than the paper
    /// decoder's `student_steps` for a similar wall time.
    pub fast_student_steps: u64,
    pub dram_steps: u64,
    /// Training-map draws the student and DRAM see (targets are sums of per-light teacher images).
    pub env_draws: usize,
    /// Held-out map draws and cameras per (frame, draw) of the env-map evaluation.
    pub eval_draws: usize,
    pub eval_cameras: usize,
    pub turntable_frames: usize,
    pub bench_frames: usize,
}

impl DemoPlan {
    pub fn new(preset: &str, quick: bool, subjects: usize, seeds: u64) -> DemoPlan {
        if quick {
            DemoPlan {
                preset: "tiny".into(),
                subjects,
                seeds,
                teacher_steps: 60,
                ggx_steps: 60,
                student_steps: 40,
                fast_student_steps: 40,
                dram_steps: 40,
                env_draws: 4,
                eval_draws: 1,
                eval_cameras: 1,
                turntable_frames: 8,
                bench_frames: 2,
            }
        } else {
            DemoPlan {
                preset: preset.into(),
                subjects,
                seeds,
                // Fewer GGX steps than teacher steps, to fit the 45-minute budget: measured on
                // subject 0, GGX at 800 steps is ~10 % worse than at 1200 (held-out MSE right
                // 20.6 vs 18.2 ×10⁻³); with equal steps (3000 each) the teacher's MSE was
                // 0.14–0.20 of GGX's. The teacher has the preset's 4000 steps: it underfits, and
                // each further 1000 steps have paid (the traced teacher on subject 0 at 2000 /
                // 3000 steps: 2.21 / 2.26 / 2.21 and 1.90 / 1.96 / 1.92 ×10⁻³; with λ_ssim 3 on
                // subject 1 at 3000 / 4500 steps: 1.70 / 1.71 / 1.63 and 1.46 / 1.49 / 1.44),
                // about 60 s per 500 steps and subject on a 2-core AVX-512-BF16 CPU; 4500 would
                // leave too little of the 45 minutes on an AVX2-only CPU.
                teacher_steps: 4000,
                ggx_steps: 800,
                student_steps: 1500,
                // Measured on subject 0 on a 2-core AVX2 CPU: 3600 fast-decoder steps took 854 s,
                // 1500 paper-decoder steps 785 s; under held-out maps the fast student scored
                // 1.73 / 1.91 / 1.77 ×10⁻³ at 3600 steps, 2.46 / 2.36 / 2.25 at 1500, and the
                // paper decoder's 3.20 / 3.18 / 3.00 at 1500. With the visibility ray stream the
                // same training runs at 5.99 steps/s instead of 4.22 (6000 steps: 1002 s, scoring
                // 1.67 / 1.67 / 1.58). On a CPU with AVX-512-BF16 (bf16, the late learning-rate
                // decay) 6000 steps scored 1.86 / 1.86 / 1.85 against 3600's 1.98 / 2.04 / 2.03
                // (the teacher: 1.50 / 1.60 / 1.76), and 9000 steps 1.73 / 1.74 / 1.75 (trained
                // in fp32: 1.78 / 1.78 / 1.77 against 6000's 1.95 / 1.92 / 1.88), within 1.2× the
                // teacher for both precisions, for about 190 s more.
                fast_student_steps: 9000,
                dram_steps: 1500,
                env_draws: 64,
                eval_draws: 3,
                eval_cameras: 2,
                turntable_frames: 24,
                bench_frames: 10,
            }
        }
    }
}

/// Wall time of each stage, for the report, and the seconds each stage took when it last did its
/// work, kept in `OUT/stage_times.json`. The file is rewritten (atomically) as soon as a stage
/// finishes, so a demo that is killed keeps its finished stages' times and a rerun that reuses
/// them still reports what they cost; a stage resumed after a kill counts the run that finished
/// it. An unreadable file counts as empty (it only feeds the report).
pub struct StageTimes {
    /// (stage, seconds in this run, whether it did work) in the order run.
    pub runs: Vec<(String, f64, bool)>,
    /// Seconds each stage took when it last did its work, this run's included.
    pub made: std::collections::BTreeMap<String, f64>,
    path: PathBuf,
}

impl StageTimes {
    /// Times kept in `path`, with those already recorded there.
    pub fn new(path: PathBuf) -> StageTimes {
        let made = std::fs::read_to_string(&path).ok().and_then(|t| serde_json::from_str(&t).ok()).unwrap_or_default();
        StageTimes { runs: Vec::new(), made, path }
    }

    /// Runs `f` as stage `name` (timed; `f` returns whether it did work or reused it).
    pub fn run<T>(&mut self, name: &str, f: impl FnOnce() -> Result<(T, bool)>) -> Result<T> {
        let t0 = Instant::now();
        let (v, worked) = f().with_context(|| format!("demo stage {name}"))?;
        let s = t0.elapsed().as_secs_f64();
        if worked {
            tracing::info!("{name}: {s:.1} s");
            self.made.insert(name.to_string(), s);
            io::write_atomic(&self.path, serde_json::to_string_pretty(&self.made)?.as_bytes())?;
        } else {
            tracing::info!("{name}: already done, reused");
        }
        self.runs.push((name.to_string(), s, worked));
        Ok(v)
    }
}

/// Captures (or completes) the subject's light-stage data set.
pub fn capture(dir: &Path, preset: &str, subject: usize) -> Result<bool> {
    let mut cfg = rh_stage::CaptureConfig::preset(preset)?;
    cfg.subject = if subject == 0 { "procedural".into() } else { format!("procedural:{subject}") };
    cfg.sequences = vec![rh_hand::SequenceKind::Right, rh_hand::SequenceKind::Left, rh_hand::SequenceKind::Both];
    let total = rh_stage::capture::image_count(&cfg);
    let bar = crate::cmd::progress(total, &format!("capture {}", cfg.subject));
    let s = rh_stage::capture(dir, &cfg, &|n| bar.inc(n))?;
    bar.finish_and_clear();
    Ok(s.images_written > 0)
}

/// Trains the run in `run` on `capture` to `steps` steps (`cfg` for a new run). Returns whether
/// it trained: a run whose latest checkpoint has reached `steps` is left as it is. The training
/// runs in a child process, `rhands train METHOD --out RUN --resume --steps N` on the config
/// written here (`docs/ARCHITECTURE.md`, "Stages in processes of their own"), so that each
/// stage starts from a fresh process, as a user's own `rhands train` does.
pub fn train(run: &Path, capture: &Path, mut cfg: TrainConfig, steps: u64) -> Result<bool> {
    let dir = RunDir::new(run);
    let method = match dir.load_config() {
        Ok(existing) => {
            let done = Checkpoint::latest_step(&dir.checkpoints())?.unwrap_or(0);
            if existing.method == cfg.method && done >= steps && existing.steps >= steps {
                return Ok(false);
            }
            existing.method
        }
        Err(_) => {
            cfg.steps = steps;
            cfg.capture = Some(std::path::absolute(capture)?);
            cfg.validate(&dir.config())?;
            dir.create(&cfg)?;
            cfg.method
        }
    };
    let args: [std::ffi::OsString; 9] = [
        "train".into(),
        method.name().into(),
        "--out".into(),
        std::path::absolute(run)?.into(),
        "--capture".into(),
        std::path::absolute(capture)?.into(),
        "--resume".into(),
        "--steps".into(),
        steps.to_string().into(),
    ];
    let stdout = crate::cmd::run_self(&args, &format!("training {}", run.display()))?;
    for line in String::from_utf8_lossy(&stdout).lines().filter(|l| !l.trim().is_empty()) {
        tracing::info!("{line}");
    }
    Ok(true)
}

/// Whether an evaluation's metrics name exactly the runs' current checkpoints.
fn eval_current(metrics: &Path, runs: &[PathBuf]) -> bool {
    let Ok(text) = std::fs::read_to_string(metrics) else { return false };
    let Ok(r) = serde_json::from_str::<EvalReport>(&text) else { return false };
    runs.iter().all(|run| {
        let Ok(cfg) = RunDir::new(run).load_config() else { return false };
        let step = Checkpoint::latest_step(&RunDir::new(run).checkpoints()).ok().flatten();
        r.runs.get(&cfg.label()).is_some_and(|(_, s)| Some(*s) == step)
    })
}

/// The OLAT evaluation (Table 1 analog and OLAT grids) of a subject.
pub fn eval_olat(out: &Path, capture: &Path, runs: &[PathBuf]) -> Result<bool> {
    if eval_current(&out.join("metrics.json"), runs) {
        return Ok(false);
    }
    let c = rh_stage::Capture::open(capture)?;
    let n = rh_train::SampleSource::keys(&c, rh_train::Split::Test).len() * runs.len();
    let bar = crate::cmd::progress(n as u64, "eval");
    rh_eval::olat_eval::evaluate(runs, capture, out, &|k| bar.inc(k))?;
    bar.finish_and_clear();
    Ok(true)
}

/// Folds the per-seed evaluations `metrics` into `out/metrics.json` and `out/table.md` (mean ±
/// standard deviation per cell, [`rh_eval::olat_eval::over_seeds`]); always rewritten (cheap).
pub fn fold_seeds(metrics: &[PathBuf], out: &Path) -> Result<()> {
    let reports = metrics
        .iter()
        .map(|p| {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str::<EvalReport>(&text).with_context(|| format!("parsing {}", p.display()))
        })
        .collect::<Result<Vec<_>>>()?;
    let folded = rh_eval::olat_eval::over_seeds(&reports)?;
    io::write_atomic(&out.join("metrics.json"), serde_json::to_string_pretty(&folded)?.as_bytes())?;
    io::write_atomic(&out.join("table.md"), rh_eval::olat_eval::table(&folded).as_bytes())?;
    Ok(())
}

/// The env-map evaluation of the student, DRAM and teacher against the stage's ground truth.
pub fn eval_env(out: &Path, capture: &Path, envmaps: &Path, runs: &[PathBuf], plan: &DemoPlan) -> Result<bool> {
    if eval_current(&out.join("env").join("metrics.json"), runs) {
        return Ok(false);
    }
    let opts = rh_eval::env_eval::EnvEvalOptions {
        draws: plan.eval_draws,
        cameras_per_draw: plan.eval_cameras,
        ..Default::default()
    };
    let bar = crate::cmd::progress(0, "eval env");
    rh_eval::env_eval::evaluate_env(runs, capture, envmaps, out, &opts, &|k| bar.inc(k))?;
    bar.finish_and_clear();
    Ok(true)
}

/// The student or DRAM config of the demo.
pub fn env_config(method: Method, preset: &str, teacher: &Path, envmaps: &Path, draws: usize) -> Result<TrainConfig> {
    let mut cfg = TrainConfig::preset(method, preset)?;
    let mut env = EnvConfig::named(preset, std::path::absolute(teacher)?, std::path::absolute(envmaps)?)?;
    env.draws = draws;
    cfg.env = Some(env);
    Ok(cfg)
}

impl DemoPlan {
    /// The student steps of a student config: [`DemoPlan::fast_student_steps`] with the fast
    /// decoder, [`DemoPlan::student_steps`] with the paper's.
    pub fn student_steps_for(&self, cfg: &TrainConfig) -> u64 {
        match &cfg.env {
            Some(e) if e.decoder == Decoder::Fast => self.fast_student_steps,
            _ => self.student_steps,
        }
    }
}

/// `cfg` with the other decoder than its own (`rh_train::Decoder`), and that decoder's name.
pub fn other_decoder(cfg: &TrainConfig) -> (&'static str, TrainConfig) {
    let mut other = cfg.clone();
    let mut name = "paper";
    if let Some(e) = other.env.as_mut() {
        e.decoder = e.decoder.other();
        name = e.decoder.name();
    }
    (name, other)
}

/// Writes `bytes` to `path` unless it exists; returns whether it wrote.
pub fn write_once(path: &Path, make: impl FnOnce() -> Result<Vec<u8>>) -> Result<bool> {
    if path.exists() {
        return Ok(false);
    }
    io::write_atomic(path, &make()?)?;
    Ok(true)
}

/// A turntable of a relit hand: the run's model renders the first held-out frame of the capture's
/// first sequence from its first camera under `map` turned by 360°·i/N, tone-mapped at the map's
/// exposure; frames `DIR/frame_NNN.png` and `DIR/turntable.gif`.
pub fn turntable(dir: &Path, run: &Path, capture: &Path, map: &rh_light::EnvMap, frames: usize) -> Result<bool> {
    let gif = dir.join("turntable.gif");
    if gif.exists() {
        return Ok(false);
    }
    let loaded = rh_infer::load_run(run)?;
    let cap = rh_stage::Capture::open(capture)?;
    let seq = &cap.frames.sequences[0];
    let frame = *cap.splits.test_frames.get(&seq.name).and_then(|v| v.first()).context("no held-out frame")?;
    let mut source = rh_train::SampleSource::for_config(cap.clone(), &loaded.cfg, 1, 0, loaded.rt.device)?;
    let hands = source.hands_frame(0, frame, &loaded.cfg)?;
    let renderer = rh_infer::Renderer { model: &loaded.model, rt: &loaded.rt, cfg: &loaded.cfg };
    let exposure = rh_infer::env::exposure(&rh_infer::env::map_lights(map, 16, 32)?);
    let bar = crate::cmd::progress(frames as u64, "turntable");
    let mut images = Vec::new();
    for i in 0..frames {
        let m = map.clone().with_rotation_deg(map.rotation_deg() + 360.0 * i as f32 / frames as f32)?;
        let mut times = rh_infer::InferTimes::default();
        let (img, _) = renderer.render(&hands, cap.camera(0, frame, 0), &rh_infer::Lighting::Env(&m), &mut times)?;
        let display = rh_core::tonemap::tonemap(&rh_infer::renderer::tensor_image(&img)?, exposure);
        io::write_png_display(&dir.join(format!("frame_{i:03}.png")), &display, 8)?;
        images.push(display);
        bar.inc(1);
    }
    bar.finish_and_clear();
    io::write_atomic(&gif, &encode_gif(&images, 80)?)?;
    Ok(true)
}

/// An endlessly looping GIF of display images (`delay_ms` per frame).
pub fn encode_gif(images: &[rh_core::RgbImage], delay_ms: u32) -> Result<Vec<u8>> {
    use image::codecs::gif::{GifEncoder, Repeat};
    let mut buf = Vec::new();
    {
        let mut enc = GifEncoder::new_with_speed(&mut buf, 10);
        enc.set_repeat(Repeat::Infinite)?;
        for img in images {
            let rgba: Vec<u8> = img
                .data
                .iter()
                .flat_map(|p| {
                    let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
                    [q(p.x), q(p.y), q(p.z), 255]
                })
                .collect();
            let frame = image::RgbaImage::from_raw(img.width, img.height, rgba).context("frame size")?;
            enc.encode_frame(image::Frame::from_parts(frame, 0, 0, image::Delay::from_numer_denom_ms(delay_ms, 1)))?;
        }
    }
    Ok(buf)
}
