//! `rhands train teacher|ggx`: trains the OLAT teacher or the GGX baseline on a light-stage
//! capture (rh-train). The run folder holds `config.toml` (resolved, `method` at the top),
//! `checkpoints/` (atomic; `--resume` continues exactly) and `metrics.jsonl`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use rh_nets::Precision;
use rh_train::{Method, TrainConfig, Trainer};

/// Train the neural OLAT teacher or the GGX baseline on a capture from `rhands stage capture`.
#[derive(clap::Args)]
pub struct Args {
    /// Model: teacher (neural OLAT teacher) or ggx (physically based GGX baseline).
    method: Method,
    /// Capture folder (from `rhands stage capture`).
    #[arg(long)]
    capture: PathBuf,
    /// Run folder: config.toml, checkpoints/, metrics.jsonl.
    #[arg(long)]
    out: PathBuf,
    /// Size preset: tiny, cpu or paper (primitives per side, voxels, steps, warm-up). Ignored with
    /// --resume (the run's config.toml holds it).
    #[arg(long, default_value = "cpu")]
    preset: String,
    /// Total steps (default: the preset's; with --resume, extends or shortens the run).
    #[arg(long)]
    steps: Option<u64>,
    /// Continue the run in --out from its latest checkpoint.
    #[arg(long)]
    resume: bool,
    /// Network precision: auto (bf16 where the machine has native bf16 units), fp32 or bf16.
    #[arg(long)]
    precision: Option<Precision>,
    /// Seed of the initial weights and of the sample sequence.
    #[arg(long)]
    seed: Option<u64>,
    /// libtorch threads (0: libtorch's default).
    #[arg(long)]
    threads: Option<usize>,
}

pub fn run(a: Args) -> Result<()> {
    let mut trainer = if a.resume {
        if a.precision.is_some() || a.seed.is_some() || a.threads.is_some() {
            bail!("--precision, --seed and --threads cannot change on --resume (edit {}/config.toml)", a.out.display());
        }
        let t = Trainer::resume(&a.out, &a.capture, a.steps)
            .with_context(|| format!("resuming {} on {}", a.out.display(), a.capture.display()))?;
        if t.cfg.method != a.method {
            bail!(
                "{}: the run trains {}, not {}",
                a.out.join("config.toml").display(),
                t.cfg.method.name(),
                a.method.name()
            );
        }
        t
    } else {
        let mut cfg = TrainConfig::preset(a.method, &a.preset)?;
        if let Some(n) = a.steps {
            cfg.steps = n;
        }
        if let Some(p) = a.precision {
            cfg.precision = p;
        }
        if let Some(s) = a.seed {
            cfg.seed = s;
        }
        if let Some(n) = a.threads {
            cfg.threads = n;
        }
        Trainer::new(cfg, &a.capture, &a.out).with_context(|| {
            format!("starting a {} run in {} on {}", a.method.name(), a.out.display(), a.capture.display())
        })?
    };
    if !trainer.skipped.is_empty() {
        tracing::warn!("left out two-hand sequences {:?} (the networks take one hand per slab)", trainer.skipped);
    }
    tracing::info!(
        "{} at preset {} (w {}, S {}), {} on {:?}, {} training samples, steps {}..{}",
        trainer.cfg.method.name(),
        trainer.cfg.preset,
        trainer.cfg.w,
        trainer.cfg.s,
        if trainer.rt.kind == tch::Kind::BFloat16 { "bf16" } else { "fp32" },
        trainer.rt.device,
        trainer.keys.len(),
        trainer.step + 1,
        trainer.cfg.steps
    );
    let start = Instant::now();
    let bar = super::progress(trainer.cfg.steps, "train");
    bar.set_position(trainer.step);
    let summary = trainer
        .train(|s, rate| {
            bar.set_position(s.step);
            bar.set_message(format!("loss {:.4} (l2 {:.4}, ssim {:.3}) {rate:.1} steps/s", s.loss, s.l2, s.ssim));
        })
        .with_context(|| format!("training {}", a.out.display()))?;
    bar.finish_and_clear();
    let t = &trainer.times;
    let st = &trainer.source.times;
    let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3 / summary.ran.max(1) as f64;
    tracing::info!(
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
        trainer.source.cached_bytes() >> 20,
        ms(t.forward),
        ms(t.backward),
        ms(t.optimizer),
    );
    println!(
        "trained {} for {} steps ({} this run) in {:.1} s ({:.2} steps/s): loss {:.4} (mean of the last 10%: {:.4}); checkpoint {}",
        trainer.cfg.method.name(),
        summary.steps,
        summary.ran,
        start.elapsed().as_secs_f64(),
        summary.ran as f64 / summary.seconds.max(1e-9),
        summary.last_loss,
        summary.recent_loss,
        summary.checkpoint.map_or_else(|| "none".into(), |p| p.display().to_string()),
    );
    Ok(())
}
