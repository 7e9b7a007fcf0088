//! `rhands train teacher|ggx|student|dram`: trains the OLAT teacher or the GGX baseline on a
//! light-stage capture, or distils the environment-map student (or trains the DRAM baseline) from
//! a teacher run and a folder of environment maps (rh-train). The run folder holds `config.toml`
//! (resolved, `method` at the top), `checkpoints/` (atomic; `--resume` continues exactly),
//! `metrics.jsonl`; the student and DRAM distillation set (the teacher's renders) goes to `TEACHER/distill/<set>/`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use rh_nets::Precision;
use rh_train::{EnvConfig, Method, RunDir, TrainConfig, Trainer};

/// Train the neural OLAT teacher or the GGX baseline on a capture from `rhands stage capture`, or
/// the environment-map student / DRAM baseline from a teacher run.
#[derive(clap::Args)]
pub struct Args {
    /// Model: teacher (neural OLAT teacher), ggx (physically based GGX baseline), student
    /// (environment-map student distilled from --teacher) or dram (DRAM-style baseline, same data).
    method: Method,
    /// Capture folder (from `rhands stage capture`). Student and DRAM: default the teacher's; with
    /// --resume: default the run's.
    #[arg(long)]
    capture: Option<PathBuf>,
    /// Student and DRAM: the teacher run to distil.
    #[arg(long)]
    teacher: Option<PathBuf>,
    /// Student and DRAM: folder of lat-long environment maps (.hdr, .exr); map i is held out for
    /// evaluation when i % 3 == 2 (sorted by name).
    #[arg(long)]
    envmaps: Option<PathBuf>,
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
    /// Override a key of the resolved config (repeatable), e.g. `--set grad_clip=1.0` or
    /// `--set env.draws=64`; applied after the other flags. Unknown keys and bad values are errors.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

pub fn run(a: Args) -> Result<()> {
    if !a.method.is_env() && (a.teacher.is_some() || a.envmaps.is_some()) {
        bail!("--teacher and --envmaps are for student and dram runs, not {}", a.method.name());
    }
    let _lock = super::lock_out(&a.out)?;
    let mut trainer = if a.resume {
        if a.precision.is_some()
            || a.seed.is_some()
            || a.threads.is_some()
            || a.teacher.is_some()
            || a.envmaps.is_some()
            || !a.set.is_empty()
        {
            bail!(
                "--precision, --seed, --threads, --teacher, --envmaps and --set cannot change on --resume (edit {}/config.toml)",
                a.out.display()
            );
        }
        let recorded = RunDir::new(&a.out).load_config().ok().and_then(|c| c.capture);
        let capture = a.capture.clone().or(recorded).with_context(|| {
            format!("{}: the run records no capture; pass --capture", a.out.join("config.toml").display())
        })?;
        let t = Trainer::resume(&a.out, &capture, a.steps)
            .with_context(|| format!("resuming {} on {}", a.out.display(), capture.display()))?;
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
        let capture = if a.method.is_env() {
            let (Some(teacher), Some(envmaps)) = (&a.teacher, &a.envmaps) else {
                bail!("a {} run needs --teacher RUN and --envmaps DIR", a.method.name());
            };
            let tcfg = RunDir::new(teacher)
                .load_config()
                .with_context(|| format!("reading the teacher run {}", teacher.display()))?;
            cfg.w = tcfg.w;
            cfg.s = tcfg.s;
            cfg.env = Some(EnvConfig::named(&a.preset, absolute(teacher)?, absolute(envmaps)?)?);
            match a.capture.clone().or(tcfg.capture) {
                Some(c) => c,
                None => bail!(
                    "{}: the teacher run records no capture; pass --capture",
                    teacher.join("config.toml").display()
                ),
            }
        } else {
            a.capture.clone().context("--capture DIR is required")?
        };
        cfg.capture = Some(absolute(&capture)?);
        let cfg = cfg.with_overrides(&a.set)?;
        Trainer::new(cfg, &capture, &a.out).with_context(|| {
            format!("starting a {} run in {} on {}", a.method.name(), a.out.display(), capture.display())
        })?
    };
    // A student's or DRAM's distillation targets, for a new run and a resumed one alike.
    if let (Some(n), Some(line)) = (trainer.distill_bases(), trainer.describe_distillation()) {
        tracing::info!("{line}");
        let bar = super::progress(n, "distil");
        let t0 = Instant::now();
        trainer.prepare(&|k| bar.inc(k)).context("rendering the teacher's distillation targets")?;
        bar.finish_and_clear();
        if let Some(times) = trainer.describe_distillation_times() {
            tracing::info!("distillation set ready in {:.1} s ({times})", t0.elapsed().as_secs_f64());
        }
    }
    tracing::info!("{}", trainer.describe());
    let start = Instant::now();
    let bar = super::progress(trainer.cfg.steps, "train");
    bar.set_position(trainer.steps_done());
    let summary = trainer
        .train(|s, rate| {
            bar.set_position(s.step);
            bar.set_message(format!("loss {:.4} (l2 {:.4}, ssim {:.3}) {rate:.1} steps/s", s.loss, s.l2, s.ssim));
        })
        .with_context(|| format!("training {}", a.out.display()))?;
    bar.finish_and_clear();
    tracing::info!("{}", trainer.describe_times(summary.ran));
    if let Some(line) = trainer.describe_sample_times(summary.ran) {
        tracing::info!("{line}");
    }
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

/// `p` made absolute (run configs record paths that must survive a change of directory).
fn absolute(p: &std::path::Path) -> Result<PathBuf> {
    std::path::absolute(p).with_context(|| format!("{}: cannot make the path absolute", p.display()))
}
