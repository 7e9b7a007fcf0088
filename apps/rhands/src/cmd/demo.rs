//! `rhands demo`: the main job, one command from nothing to the paper's results, on built-in
//! defaults (no files needed besides the shared environment maps).
//!
//! Stages (each shows progress and reuses finished work when re-run, see [`super::demo_stages`]):
//! 1. **hands**: two built-in subjects (different proportions and skin tones), right and left, in
//!    every named pose: meshes (OBJ, PLY, GLB), shaded previews and a contact sheet;
//! 2. **capture**, per subject: a light-stage OLAT capture of the right-hand, left-hand and
//!    two-hand sequences (`subjects/<name>/capture`);
//! 3. **teacher** and **GGX**, per subject, the same number of steps; **eval**: the Table 1
//!    analog on held-out poses and lights, with the OLAT grids (`subjects/<name>/eval`);
//! 4. **student** and **DRAM** for the first subject, distilled from its teacher on the training
//!    environment maps; **eval env**: student, DRAM and teacher under held-out maps against the
//!    light stage's ground truth (`subjects/<name>/eval/env`);
//! 5. **turntable** (the student under a rotating held-out map, `turntable/`), **bench** (`rhands
//!    bench relight --json` → `bench.json`), and the **report** (`report.html`, `report.md`).
//!
//! `--quick` runs the same stages at the tiny sizes with few steps (a smoke test, minutes).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use glam::Vec3;
use rh_core::{RgbImage, io};
use rh_hand::preview::{PreviewItem, framing_camera, render_preview};
use rh_hand::{HandModel, Pose, RootTransform, Side, SubjectParams};
use rh_train::{Method, TrainConfig};

use crate::demo_stages::{self as st, DemoPlan, StageTimes};

/// Run the end-to-end demo on built-in defaults and write everything under --out.
#[derive(clap::Args)]
pub struct Args {
    /// Output folder.
    #[arg(long, default_value = "runs/demo")]
    out: PathBuf,
    /// Size preset of the captures and networks (tiny, cpu, paper).
    #[arg(long, default_value = "cpu")]
    preset: String,
    /// The same stages at the tiny sizes with few steps (minutes; lower quality).
    #[arg(long)]
    quick: bool,
    /// Folder of environment maps (training and held-out maps) [default: the built-in maps in the
    /// assets folder; without one, procedural maps written into --out].
    #[arg(long)]
    envmaps: Option<PathBuf>,
    /// Preview image side in pixels.
    #[arg(long, default_value_t = 256)]
    preview_size: u32,
    /// Number of built-in subjects (presets 0..N).
    #[arg(long, default_value_t = 2)]
    subjects: usize,
    /// Training seeds of the teacher and GGX per subject (1..=8): with more than one, Table 1
    /// reports each cell as mean ± standard deviation over the seeds (`eval_seeds/`).
    #[arg(long, default_value_t = 1)]
    seeds: u64,
    /// Also train the student with the other decoder than this machine's default (the paper's
    /// where the default is the fast one, and the other way round) and evaluate both side by side.
    #[arg(long)]
    compare_decoders: bool,
}

/// The settings the demo resolved, saved as `config.toml` in the output folder.
#[derive(serde::Serialize)]
struct DemoConfig {
    plan: DemoPlan,
    /// Subjects (built-in presets).
    subjects: Vec<SubjectParams>,
    /// Named poses of the hand sheet, in order.
    poses: Vec<String>,
    /// Preview image side in pixels.
    preview_size: u32,
}

pub fn run(args: Args) -> Result<()> {
    let start = Instant::now();
    if args.subjects == 0 || args.preview_size < 16 {
        anyhow::bail!("--subjects must be ≥ 1 and --preview-size ≥ 16");
    }
    if !(1..=8).contains(&args.seeds) {
        anyhow::bail!("--seeds: {} is not in 1..=8", args.seeds);
    }
    rh_core::Preset::named(&args.preset).map_err(|e| anyhow::anyhow!("--preset: {e}"))?;
    let out = &args.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let _lock = super::lock_out(out)?;
    let (envmaps, envmaps_what) = crate::defaults::envmaps(args.envmaps.as_deref(), rh_core::assets::dir(), out)?;
    tracing::info!("environment maps: {envmaps_what}");
    let plan = DemoPlan::new(&args.preset, args.quick, args.subjects, args.seeds);
    let subjects: Vec<SubjectParams> = (0..args.subjects).map(SubjectParams::preset).collect();
    let poses: Vec<String> = rh_hand::pose_names().iter().map(|s| s.to_string()).collect();
    let config = DemoConfig {
        plan: plan.clone(),
        subjects: subjects.clone(),
        poses: poses.clone(),
        preview_size: args.preview_size,
    };
    let toml = toml::to_string_pretty(&config).context("serialising the demo config")?;
    io::write_atomic(&out.join("config.toml"), toml.as_bytes())?;
    let mut times = StageTimes::new(out.join("stage_times.json"));
    let sheet_path = times.run("hands", || Ok((hand_sheet(out, &subjects, &poses, args.preview_size)?, true)))?;
    let p = plan.preset.as_str();
    let mut olat_evals = Vec::new();
    let mut curves = Vec::new();
    let mut lead = Vec::new();
    let mut figures =
        vec![("The built-in hands in every named pose (two subjects, right and left)".to_string(), sheet_path)];
    for (si, subject) in subjects.iter().enumerate() {
        let dir = out.join("subjects").join(&subject.name);
        let cap = dir.join("capture");
        times.run(&format!("capture {}", subject.name), || Ok(((), st::capture(&cap, p, si)?)))?;
        // Seed 0 trains into teacher/ and ggx/ (what the student distils and the figures show);
        // further seeds into teacher_seedK/, ggx_seedK/, evaluated into eval_seedK/.
        let mut seed_evals = Vec::new();
        for seed in 0..plan.seeds {
            let suffix = if seed == 0 { String::new() } else { format!("_seed{seed}") };
            let label = if seed == 0 { subject.name.clone() } else { format!("{} seed {seed}", subject.name) };
            let (teacher, ggx) = (dir.join(format!("teacher{suffix}")), dir.join(format!("ggx{suffix}")));
            let mut tcfg = TrainConfig::preset(Method::Teacher, p)?;
            tcfg.seed = seed;
            times
                .run(&format!("teacher {label}"), || Ok(((), st::train(&teacher, &cap, tcfg, plan.teacher_steps)?)))?;
            let mut gcfg = TrainConfig::preset(Method::Ggx, p)?;
            gcfg.seed = seed;
            times.run(&format!("ggx {label}"), || Ok(((), st::train(&ggx, &cap, gcfg, plan.ggx_steps)?)))?;
            let eval = dir.join(format!("eval{suffix}"));
            let runs = [teacher.clone(), ggx.clone()];
            times.run(&format!("eval {label}"), || Ok(((), st::eval_olat(&eval, &cap, &runs)?)))?;
            seed_evals.push(eval.join("metrics.json"));
            if seed == 0 {
                curves.push((format!("teacher ({})", subject.name), teacher.join("metrics.jsonl")));
                curves.push((format!("GGX ({})", subject.name), ggx.join("metrics.jsonl")));
            }
        }
        if plan.seeds > 1 {
            let folded = dir.join("eval_seeds");
            st::fold_seeds(&seed_evals, &folded)?;
            olat_evals.push((subject.name.clone(), folded.join("metrics.json")));
        } else {
            olat_evals.push((subject.name.clone(), seed_evals[0].clone()));
        }
        let eval = dir.join("eval");
        let g = eval.join("grids");
        lead.push((
            format!(
                "{}: one held-out pose and light per sequence: ground truth, teacher, GGX and their absolute \
                 errors (×4, black 0 → white ≥ 0.25)",
                subject.name
            ),
            g.join("side_by_side.png"),
        ));
        figures.push((
            format!(
                "{}: ground truth, teacher, GGX under a key and a rim directional light (held-out poses)",
                subject.name
            ),
            g.join("olat_directional.png"),
        ));
        figures.push((
            format!(
                "{}: near-field point light by the fingertip (yellow dot): ground truth, teacher, GGX",
                subject.name
            ),
            g.join("olat_nearfield.png"),
        ));
    }
    // The student and DRAM of the first subject.
    let first = &subjects[0];
    let dir = out.join("subjects").join(&first.name);
    let (cap, teacher) = (dir.join("capture"), dir.join("teacher"));
    let (student, dram) = (dir.join("student"), dir.join("dram"));
    let scfg = st::env_config(Method::Student, p, &teacher, &envmaps, plan.env_draws)?;
    let other_cfg = st::other_decoder(&scfg);
    let student_steps = plan.student_steps_for(&scfg);
    let student_decoder = scfg.env.as_ref().map_or("paper", |e| e.decoder.name());
    times.run("student", || Ok(((), st::train(&student, &cap, scfg, student_steps)?)))?;
    let dcfg = st::env_config(Method::Dram, p, &teacher, &envmaps, plan.env_draws)?;
    times.run("dram", || Ok(((), st::train(&dram, &cap, dcfg, plan.dram_steps)?)))?;
    curves.push((format!("student ({})", first.name), student.join("metrics.jsonl")));
    curves.push((format!("DRAM ({})", first.name), dram.join("metrics.jsonl")));
    let mut env_runs = vec![student.clone()];
    if args.compare_decoders {
        let (name, cfg) = other_cfg;
        let other = dir.join(format!("student_{name}"));
        let steps = plan.student_steps_for(&cfg);
        times.run(&format!("student ({name} decoder)"), || Ok(((), st::train(&other, &cap, cfg, steps)?)))?;
        curves.push((format!("student, {name} decoder ({})", first.name), other.join("metrics.jsonl")));
        env_runs.push(other);
    }
    env_runs.extend([dram.clone(), teacher.clone()]);
    let eval = dir.join("eval");
    times.run("eval env", || Ok(((), st::eval_env(&eval, &cap, &envmaps, &env_runs, &plan)?)))?;
    figures.push((
        "Held-out environment maps (left) and poses: ground truth, student, DRAM, teacher".to_string(),
        eval.join("env").join("grids").join("env.png"),
    ));
    let envs = rh_train::envset::EnvSet::open(&envmaps)?;
    let held = envs.test.first().or(envs.train.first()).copied().context("no environment maps")?;
    let tt = out.join("turntable");
    times
        .run("turntable", || Ok(((), st::turntable(&tt, &student, &cap, &envs.maps[held], plan.turntable_frames)?)))?;
    let bench = out.join("bench.json");
    times
        .run("bench", || Ok(((), st::write_once(&bench, || super::bench_relight::demo_json(p, plan.bench_frames))?)))?;
    let total = start.elapsed().as_secs_f64();
    let mut run_info = vec![
        ("preset".to_string(), format!("{} ({})", plan.preset, if args.quick { "--quick" } else { "default" })),
        ("machine".to_string(), {
            let (cpu, cores) = super::info::machine();
            format!("{cpu}, {cores} logical cores")
        }),
        ("subjects".to_string(), subjects.iter().map(|s| s.name.clone()).collect::<Vec<_>>().join(", ")),
        (
            "steps".to_string(),
            format!(
                "teacher {}, GGX {}, student {student_steps} ({student_decoder} decoder), DRAM {}",
                plan.teacher_steps, plan.ggx_steps, plan.dram_steps
            ),
        ),
        (
            "seeds".to_string(),
            if plan.seeds > 1 {
                format!(
                    "captures, student and DRAM 0; teacher and GGX 0..{} (Table 1: mean ± std over {} seeds; figures: seed 0)",
                    plan.seeds - 1,
                    plan.seeds
                )
            } else {
                "0 (captures, weights, samples, draws)".to_string()
            },
        ),
    ];
    let made = &times.made;
    for (name, secs, worked) in &times.runs {
        let v = match (worked, made.get(name)) {
            (true, _) => format!("{secs:.1} s"),
            (false, Some(m)) => format!("reused (made in {m:.1} s)"),
            (false, None) => "reused".into(),
        };
        run_info.push((format!("time: {name}"), v));
    }
    run_info.push(("time: total".to_string(), format!("{total:.1} s")));
    run_info.push((
        "view the student live".to_string(),
        format!("`rhands view --run {}` and open the URL it prints (GGX, DRAM, the teacher and the ground truth on request)", display(&student)),
    ));
    if times.runs.iter().any(|t| !t.2) {
        let all: Option<f64> = times.runs.iter().map(|t| made.get(&t.0)).sum();
        if let Some(all) = all {
            run_info.push(("time: total, every stage as made".to_string(), format!("{all:.1} s")));
        }
    }
    let inputs = crate::report::ReportInputs {
        title: "rhands demo: RelightableHands on a synthetic light stage".into(),
        run_info,
        olat: olat_evals,
        env: Some(eval.join("env").join("metrics.json")),
        bench: Some(bench),
        curves,
        lead,
        figures,
        turntable: Some(tt.join("turntable.gif")),
        notes: vec![("Where we differ from the paper and why".to_string(), differences(&plan)?)],
    };
    let (html, md) = crate::report::write_report(&inputs, out)?;
    println!(
        "demo: {} stages in {:.1} s → open {} (or {}); relight it live: rhands view --run {}",
        times.runs.len(),
        start.elapsed().as_secs_f64(),
        display(&html),
        display(&md),
        display(&student)
    );
    Ok(())
}

/// The report's section on how our setting differs from the paper's.
fn differences(plan: &DemoPlan) -> Result<String> {
    let env = rh_train::EnvConfig::named(&plan.preset, PathBuf::new(), PathBuf::new())?;
    Ok(format!(
        "- Data: a synthetic light stage (a procedural hand with Christensen–Burley subsurface scattering, GGX specular and ray-traced shadows) instead of real light-stage captures of people; errors are lower in absolute terms where the synthetic skin is simpler than real skin, and the two-hand sequences have less contact than real interactions.
- Sizes: preset `{}` on a 2-core CPU (primitives, voxels, images and steps far below the paper's 64×64 primitives, 512² slabs and 100k+ GPU steps), so absolute numbers are not comparable with the paper's; the comparison that carries over is the ranking and the ratios (teacher well ahead of GGX; student close to the teacher and better than DRAM).
- Shadows: the paper's teacher learns a per-voxel shadow from deep-shadow features, which at our slab resolution (4 voxels per primitive side, 1.5 mm) blurs every cast shadow; ours predicts a directly lit and a scattered colour per voxel, and each pixel's directly lit image is multiplied by the light's visibility traced against the posed meshes (16 rays per pixel), so cast shadows are as sharp as the image while the learned scattered light keeps their red glow. The deep shadow stays an input.
- GGX: a physically based material (albedo, roughness, specular reflectance, a bounded normal offset) learned per voxel as a pose-independent map on the primitives, shaded with GGX under the same traced pixel visibility as the teacher; it cannot scatter light under the skin.
- Cameras: framed on each frame's hands (one hand covers about 28 % of the image) instead of the light stage's fixed rig; held-out ground truth rendered at 32 samples per pixel, and its own noise reported as the noise floor.
- Loss: SSIM on tone-mapped renders stands in for the VGG perceptual term (no pretrained weights offline), weighted 3 for the teacher and GGX (the L2 is on linear values and sees little of the dark shadow cores that the tone-mapped metrics weigh).
- Primitives: the paper's MVP decodes each frame's primitives with a network; ours are built once per hand at the bind pose from the mesh (opacity from the signed distance to each primitive's own stretch of skin) and re-placed on every posed mesh, each voxel's distance re-evaluated at its bind-pose closest point (a few ms per frame instead of an exact per-pose rebuild).
- Render plan: at our 128² images one ray per pixel leaves stair-stepped silhouettes where the stage's camera integrates its pixels, so every method marches 2×2 rays at silhouette pixels (the student's and DRAM's real-time frames march them straight through the slab, with no plan written out).
- Environment maps: {} training-map draws for distillation (rotations on the light grid) plus {} procedural maps (sky, ground and coloured lobes: lighting augmentation, since only 7 captured maps train), each a weighted sum of the teacher's per-light images of a frame and camera (the teacher is linear in the lights); {}×{} directional lights per map (the paper's code: 16×32).
- Student head: the paper's student regresses colour directly; ours predicts an effective albedo that multiplies its visibility-aware diffuse feature, plus a residual, so a held-out map's colour and shadows reach the image multiplicatively (with the direct head and 7 training maps the student's held-out images were tinted toward the training maps' colour balance, about 2× the teacher's error).
- Metrics: MSE and SSIM on images tone-mapped with srgb(clamp(x, 0, 1)) within the foreground mask; the paper's exact tone map and masks are not published.
- Decoder: {}",
        plan.preset,
        plan.env_draws,
        env.procedural,
        env.rows,
        env.cols,
        decoder_note(env.decoder),
    ))
}

/// The report's line on the student's and DRAM's texture decoder on this machine.
fn decoder_note(d: rh_train::Decoder) -> &'static str {
    match d {
        rh_train::Decoder::Paper => {
            "the student and DRAM have the paper's texture decoder, the default where the networks run on a GPU; `--compare-decoders` also trains a student with the fast decoder (every width halved)."
        }
        rh_train::Decoder::Fast => {
            "the student and DRAM have the fast texture decoder, the default on every CPU (the paper's with every width halved: 2.6 instead of 9.6 GFLOP per frame at cpu), which keeps the frame near real time without a GPU; `--compare-decoders` also trains the paper's decoder and evaluates both side by side."
        }
    }
}

/// The hand sheet: meshes, previews and a contact sheet; returns the sheet's path.
fn hand_sheet(out: &Path, subjects: &[SubjectParams], poses: &[String], size: u32) -> Result<PathBuf> {
    let combos: Vec<(usize, Side)> = (0..subjects.len()).flat_map(|s| [(s, Side::Right), (s, Side::Left)]).collect();
    let bar = super::progress((combos.len() * poses.len()) as u64, "hand");
    let mut rows: Vec<Vec<RgbImage>> = Vec::new();
    for &(s, side) in &combos {
        let model = HandModel::procedural(&subjects[s], side);
        let mut row = Vec::new();
        for name in poses {
            bar.set_message(format!("{} {} {name}", subjects[s].name, side.name()));
            let pose = Pose::named(name)?;
            let mesh = model.pose(&pose, &RootTransform::IDENTITY);
            let stem = format!("{}_{}_{name}", subjects[s].name, side.name());
            for ext in ["obj", "ply", "glb"] {
                rh_hand::write_mesh(&out.join("meshes").join(format!("{stem}.{ext}")), &mesh)?;
            }
            let cam = framing_camera(&[&mesh], Vec3::NEG_Z, Vec3::Y, size, size)?;
            let img = render_preview(&[PreviewItem::new(&mesh, Some(model.skin()))], &cam);
            io::write_rgb(&out.join("previews").join(format!("{stem}.png")), &img)?;
            row.push(img);
            bar.inc(1);
        }
        rows.push(row);
    }
    bar.finish_and_clear();
    let sheet_path = out.join("previews").join("contact_sheet.png");
    io::write_rgb(&sheet_path, &contact_sheet(&rows))?;
    Ok(sheet_path)
}

fn display(p: &Path) -> String {
    p.display().to_string()
}

/// Tiles equally sized images row by row.
pub fn contact_sheet(rows: &[Vec<RgbImage>]) -> RgbImage {
    let (tw, th) = rows.first().and_then(|r| r.first()).map(|i| (i.width, i.height)).unwrap_or((1, 1));
    let cols = rows.iter().map(|r| r.len()).max().unwrap_or(1) as u32;
    let mut sheet = RgbImage::new(tw * cols, th * rows.len() as u32);
    for (r, row) in rows.iter().enumerate() {
        for (c, img) in row.iter().enumerate() {
            for y in 0..img.height.min(th) {
                for x in 0..img.width.min(tw) {
                    sheet.set(c as u32 * tw + x, r as u32 * th + y, img.get(x, y));
                }
            }
        }
    }
    sheet
}
