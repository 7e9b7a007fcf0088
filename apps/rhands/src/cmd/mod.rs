//! Subcommands and what they share: logging, progress bars, one-line errors.

pub mod bench;
pub mod bench_pose;
pub mod bench_relight;
pub mod demo;
pub mod eval;
pub mod info;
pub mod metrics;
pub mod pose;
pub mod relight;
pub mod stage;
pub mod train;
pub mod twin;
pub mod volume;

use indicatif::{ProgressBar, ProgressStyle};

/// Sets up `tracing` (info level unless `--quiet`; `RUST_LOG` overrides).
pub fn init_logging(quiet: bool) {
    QUIET.store(quiet, std::sync::atomic::Ordering::Relaxed);
    let default = if quiet { "warn" } else { "info" };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .try_init();
}

static QUIET: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Whether `--quiet` was given.
pub fn quiet() -> bool {
    QUIET.load(std::sync::atomic::Ordering::Relaxed)
}

/// Claims the output folder `dir` (`--out`) for this process (`rh_core::io::lock_dir`): a second
/// rhands writing into the same folder at the same time refuses with the owner's pid.
pub fn lock_out(dir: &std::path::Path) -> anyhow::Result<rh_core::io::DirLock> {
    rh_core::io::lock_dir(dir).map_err(|e| anyhow::anyhow!("--out {e}"))
}

/// Runs this executable with `args` (and `--quiet` when this process has it) as a child process
/// of its own (`docs/ARCHITECTURE.md`, "Stages in processes of their own"): stdin closed, its
/// progress bars and logs on this process's stderr, killed if this process ends first. Returns
/// its stdout; a child that fails is an error naming `what` and the command (its own error is
/// already on stderr).
pub fn run_self(args: &[std::ffi::OsString], what: &str) -> anyhow::Result<Vec<u8>> {
    use anyhow::Context;
    let exe = std::env::current_exe().with_context(|| format!("{what}: finding the rhands executable"))?;
    let mut all: Vec<std::ffi::OsString> = Vec::with_capacity(args.len() + 1);
    if quiet() {
        all.push("--quiet".into());
    }
    all.extend(args.iter().cloned());
    let shown: Vec<_> = all.iter().map(|a| a.to_string_lossy()).collect();
    let command = format!("{} {}", exe.display(), shown.join(" "));
    let mut cmd = std::process::Command::new(&exe);
    cmd.args(&all).stdin(std::process::Stdio::null()).stderr(std::process::Stdio::inherit());
    rh_core::process::die_with_parent(&mut cmd);
    let out = cmd.output().with_context(|| format!("{what}: starting `{command}`"))?;
    if !out.status.success() {
        anyhow::bail!("{what}: `{command}` failed ({}); its error is above", out.status);
    }
    Ok(out.stdout)
}

/// The subject and atlas layout of a run's hand, from the capture it was trained on; the built-in
/// procedural subject with the default layout where the run names no readable capture.
pub(crate) fn run_hand(cfg: &rh_train::TrainConfig) -> anyhow::Result<(String, rh_hand::AtlasKind)> {
    match cfg.capture.as_ref().and_then(|c| rh_stage::Capture::read_info(c).ok()) {
        Some(info) => {
            let atlas = info.atlas_kind()?;
            Ok((info.subject, atlas))
        }
        None => Ok(("procedural".to_string(), rh_hand::AtlasKind::default())),
    }
}

/// A progress bar with step/total, rate and ETA (hidden under `--quiet`).
pub fn progress(total: u64, what: &str) -> ProgressBar {
    if quiet() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    // The template is a constant known to be valid.
    bar.set_style(
        ProgressStyle::with_template("{prefix:>12} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}")
            .expect("valid progress template")
            .progress_chars("=> "),
    );
    bar.set_prefix(what.to_string());
    bar
}

/// The error and its causes on one line: "outer: inner: root".
pub fn one_line(e: &anyhow::Error) -> String {
    let mut parts: Vec<String> = Vec::new();
    for cause in e.chain() {
        let s = cause.to_string();
        if !parts.iter().any(|p| p.contains(&s)) {
            parts.push(s);
        }
    }
    parts.join(": ").replace('\n', " ")
}
