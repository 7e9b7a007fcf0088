//! `rhands bench <what>`: timings printed as a table with the machine, the preset and the median
//! of repeated runs.
//!
//! `stage`: the light stage at the `cpu` preset (128², 4 spp, 6 cameras) on one posed hand
//! (frame 0 of the right-hand capture sequence), on a rayon pool of `--threads` threads:
//! geometry (BVH + SSS points), a camera's primary hits, the per-light work shared by all cameras
//! (shadow rays at the SSS points + diffusion), the shading of one OLAT image; OLAT images per
//! second with sharing (the capture path: G-buffers per camera, per-light work once per light)
//! and without (every image rendered on its own: per-light work and primary rays per image);
//! and one environment-map ground-truth image (1024 directional lights).
//!
//! `volume`: the MVP path (rh-volume) at a preset on one posed procedural hand: render plan build
//! and apply, a deep shadow map, the teacher features, the student UV features for 128 lights.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use glam::Vec3;
use rh_core::metrics::median;
use rh_hand::{HandModel, SequenceKind, Side};
use rh_light::{EnvMap, Light, StageRig};
use rh_stage::capture::{capture_frames, frame_geometry, frame_points, framed_rig};
use rh_stage::{CaptureConfig, GBuffer, LitScene, render};

/// Benchmarks (median of repeated runs, printed as a table).
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand)]
enum What {
    /// The synthetic light stage: OLAT images per second and an env-map ground-truth image.
    Stage(StageArgs),
    /// Posing (linear blend skinning) of the procedural hand.
    Pose(super::bench_pose::PoseArgs),
    /// The volume path: render plan, deep shadow, teacher and student features.
    Volume(super::volume::BenchArgs),
    /// Relighting one frame under an environment map: the student's stages, the teacher, DRAM.
    Relight(super::bench_relight::Args),
    /// The live viewer end to end: frames per second and latency during a continuous drag.
    View(crate::view::bench::BenchArgs),
}

#[derive(clap::Args)]
struct StageArgs {
    /// Worker threads (the target machine has 2 cores).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Repetitions; the median is reported.
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Stage lights timed per repetition (the cpu preset has 32; the rate does not depend on it
    /// beyond the geometry's share).
    #[arg(long, default_value_t = 8)]
    lights: usize,
    /// Environment map for the ground-truth image [default: the built-in studio map, or a built-in
    /// sky with a sun where the assets folder is missing].
    #[arg(long)]
    env: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    match args.what {
        What::Pose(a) => super::bench_pose::run(&a),
        What::Volume(a) => super::volume::bench(&a),
        What::Relight(a) => super::bench_relight::run(&a),
        What::View(a) => crate::view::bench::run(&a),
        What::Stage(a) => {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(a.threads.max(1)).build()?;
            pool.install(|| bench_stage(&a))
        }
    }
}

fn time<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let t = Instant::now();
    let r = f();
    (r, t.elapsed().as_secs_f64())
}

fn bench_stage(a: &StageArgs) -> Result<()> {
    let cfg = CaptureConfig::preset("cpu")?;
    let reps = a.repeats.max(1);
    let model = HandModel::load(&cfg.subject, Side::Right)?;
    let frame = capture_frames(SequenceKind::Right, 1, cfg.seed).remove(0);
    let models = [(Side::Right, std::sync::Arc::new(model))].into_iter().collect();
    let points = frame_points(&models, &frame)?;
    let cameras = framed_rig(cfg.cameras, cfg.camera_distance, cfg.framing_margin, &points, 1.0)?
        .iter()
        .map(|f| Ok(f.camera(cfg.width, cfg.height)?))
        .collect::<Result<Vec<_>>>()?;
    let rig = StageRig::fibonacci(a.lights.max(1), 1.0, Vec3::ZERO, Vec3::splat(std::f32::consts::PI))?;
    let lights: Vec<Light> = rig.lights.iter().map(|l| Light::Point(*l)).collect();
    let spp = cfg.samples_per_pixel;
    let (mut t_geom, mut t_gbuf, mut t_prep, mut t_shade, mut t_shared, mut t_naive, mut t_env) =
        (vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
    let (env, env_name) = crate::defaults::env_map(a.env.as_deref())?;
    let env_lights: Vec<Light> =
        env.ground_truth_lights(EnvMap::GROUND_TRUTH_LIGHTS).into_iter().map(Light::Directional).collect();
    let mut points = 0;
    let images = cameras.len() * lights.len();
    for _ in 0..reps {
        let (geom, tg) = time(|| frame_geometry(&models, &frame));
        let geom = geom.context("posing the hand")?;
        points = geom.sss_point_count();
        t_geom.push(tg);
        // Shared: G-buffer per camera, per-light work once, shading per image.
        let (_, ts) = time(|| {
            let (gb, tb) = time(|| cameras.iter().map(|c| GBuffer::trace(&geom, c, spp, 0)).collect::<Vec<_>>());
            t_gbuf.push(tb / cameras.len() as f64);
            for l in &lights {
                let (lit, tp) = time(|| LitScene::prepare(&geom, std::slice::from_ref(l)));
                t_prep.push(tp);
                for g in &gb {
                    let (img, tsh) = time(|| lit.shade(g));
                    t_shade.push(tsh);
                    std::hint::black_box(img);
                }
            }
        });
        t_shared.push(tg + ts);
        // No sharing: every image on its own.
        let (_, tn) = time(|| {
            for l in &lights {
                for c in &cameras {
                    std::hint::black_box(render(&geom, c, std::slice::from_ref(l), spp, 0));
                }
            }
        });
        t_naive.push(tg + tn);
        let (_, te) = time(|| std::hint::black_box(render(&geom, &cameras[0], &env_lights, spp, 0)));
        t_env.push(te);
    }
    let (cpu, cores) = crate::cmd::info::machine();
    let (geom_ms, gbuf_ms, prep_ms, shade_ms) =
        (median(&t_geom) * 1e3, median(&t_gbuf) * 1e3, median(&t_prep) * 1e3, median(&t_shade) * 1e3);
    // The full cpu-preset frame (32 lights × 6 cameras) from the component medians.
    let (nl, nc) = (cfg.lights as f64, cfg.cameras as f64);
    let frame_shared = geom_ms + nc * gbuf_ms + nl * prep_ms + nl * nc * shade_ms;
    println!("machine: {cpu}, {cores} logical cores; rayon threads: {}", a.threads);
    println!(
        "preset: cpu ({}×{}, {} spp, {} cameras); one posed hand ({} SSS points); {} lights timed; median of {reps}",
        cfg.width,
        cfg.height,
        spp,
        cfg.cameras,
        points,
        lights.len()
    );
    println!("| measurement | median |");
    println!("| --- | --- |");
    println!("| geometry per frame (pose, BVH, SSS points) | {geom_ms:.1} ms |");
    println!("| primary hits (G-buffer) per camera | {gbuf_ms:.1} ms |");
    println!("| per-light work shared by cameras (shadow rays at points + SSS) | {prep_ms:.1} ms |");
    println!("| shading one OLAT image (per-pixel shadow rays) | {shade_ms:.1} ms |");
    println!("| OLAT images/s, shared ({images} images incl. geometry) | {:.1} |", images as f64 / median(&t_shared));
    println!(
        "| OLAT images/s, no sharing ({images} images incl. geometry) | {:.1} |",
        images as f64 / median(&t_naive)
    );
    println!(
        "| OLAT images/s, shared, full cpu frame ({} lights × {} cameras, from the components) | {:.1} |",
        cfg.lights,
        cfg.cameras,
        nl * nc / (frame_shared * 1e-3)
    );
    println!(
        "| env-map ground-truth image ({} lights, {env_name}) | {:.0} ms |",
        env_lights.len(),
        median(&t_env) * 1e3
    );
    Ok(())
}
