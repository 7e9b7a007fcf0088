//! `rhands`: the command-line tool. Each subcommand lives in `cmd/<name>.rs` and owns its
//! arguments (a clap `Args` struct) and a `run` function; this file only dispatches.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cmd;
mod defaults;
mod demo_stages;
mod report;
mod view;

/// RelightableHands in Rust: pose a hand, render it in a synthetic light stage, train relightable
/// neural hand models and relight them under any environment map.
#[derive(Parser)]
#[command(name = "rhands", version, about, long_about = None, propagate_version = true)]
struct Cli {
    /// Silence progress bars and info logs.
    #[arg(long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The main job: run the end-to-end demo on built-in defaults (see README).
    Demo(cmd::demo::Args),
    /// Pose a hand and write the mesh (.obj/.ply/.glb), or list the named poses.
    Pose(cmd::pose::Args),
    /// Compare two images: prints {"mse", "psnr", "ssim"} as one JSON object.
    Metrics(cmd::metrics::Args),
    /// Show the machine, the tensor engine (torch) and the precision `auto` picks.
    Info(cmd::info::Args),
    /// Render a scene through the volumetric primitives (render plan), visualise deep shadows,
    /// export the primitive boxes.
    Volume(cmd::volume::Args),
    /// The synthetic light stage: render scene files, capture OLAT data sets.
    Stage(cmd::stage::Args),
    /// Benchmarks: timing tables with the machine, preset and medians.
    Bench(cmd::bench::Args),
    /// Train the OLAT teacher or the GGX baseline on a light-stage capture.
    Train(cmd::train::Args),
    /// Evaluate trained runs on held-out poses and lights (metrics.json, table.md, PNGs).
    Eval(cmd::eval::Args),
    /// Relight a scene (or a hand under an environment map) with a trained run.
    Relight(cmd::relight::Args),
    /// Relight a trained hand live in the browser (prints the URL to open).
    View(view::Args),
}

impl Command {
    /// Whether the command runs tensor work (libtorch's OpenMP team) alongside rayon's stages,
    /// or reports the settings such runs get (`info`).
    fn runs_networks(&self) -> bool {
        matches!(
            self,
            Command::Demo(_)
                | Command::Train(_)
                | Command::Eval(_)
                | Command::Relight(_)
                | Command::Bench(_)
                | Command::View(_)
                | Command::Info(_)
        )
    }
}

fn main() -> ExitCode {
    // Before any thread or tensor exists: keep freed tensor memory for reuse (rh_core::alloc).
    rh_core::alloc::keep_freed_memory();
    let cli = Cli::parse();
    // Commands that run networks between rayon stages start once more with libgomp's spin
    // bounded (rh_core::openmp); this call does not return when that restart succeeds.
    let restart_failed = if cli.command.runs_networks() { rh_core::openmp::bound_spin() } else { None };
    cmd::init_logging(cli.quiet);
    if let Some(e) = restart_failed {
        tracing::warn!(
            "could not restart with {}={} ({e}); libgomp keeps its default spin",
            rh_core::openmp::SPIN_VAR,
            rh_core::openmp::SPIN_COUNT
        );
    }
    let result = match cli.command {
        Command::Demo(a) => cmd::demo::run(a),
        Command::Pose(a) => cmd::pose::run(a),
        Command::Metrics(a) => cmd::metrics::run(a),
        Command::Info(a) => cmd::info::run(a),
        Command::Volume(a) => cmd::volume::run(a),
        Command::Stage(a) => cmd::stage::run(a),
        Command::Bench(a) => cmd::bench::run(a),
        Command::Train(a) => cmd::train::run(a),
        Command::Eval(a) => cmd::eval::run(a),
        Command::Relight(a) => cmd::relight::run(a),
        Command::View(a) => view::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", cmd::one_line(&e));
            ExitCode::from(1)
        }
    }
}
