//! `rhands relight`: renders a scene with the trained model of a run (teacher, student, GGX or
//! DRAM), so that the light stage (`rhands stage render`) and the model render identical scenes.
//!
//! - **Scene form**: `--scene SCENE.json`, the file format of `rhands stage render`
//!   (`rh_stage::scene`). Every object must be a hand (the networks model hands only; one or two
//!   hands); hand materials are ignored (the network learned the run's skin). The scene's camera
//!   is used as is. Lights: the teacher and GGX take every light (point, directional, env); an env
//!   light is the run's `rows × cols` directional lights of the rotated, scaled map (`[env]` of
//!   the config for student/DRAM runs; for teacher/GGX runs the env defaults of their preset, the
//!   settings a student of that preset distils with: 4×8 at tiny, 8×16 at cpu, 16×32 at paper;
//!   the env light's `lights` count only sizes the stage's ground truth). The student and DRAM take exactly one env light.
//!   `samples_per_pixel` and `seed` are the stage's and are ignored.
//! - **Flag form**: `--env MAP [--rotate DEG] [--scale S] [--hand right|left|both] [--pose NAME |
//!   --theta FILE.json] [--subject S] [--size N]`: the hands placed like the capture's (one hand:
//!   palm centre at the origin; both: the `both` sequence's rest placement, right hand in front),
//!   seen by the capture rig's first camera (distance and field of view of the run's preset, 20°
//!   above the front). `--write-scene FILE.json` saves the equivalent scene file, so the stage
//!   can render its ground truth.
//! - **Outputs**: `.exr` (and `.hdr`) hold linear radiance in the light stage's units (the
//!   network's 0–255 scale / 255), directly comparable with `rhands stage render` of the same
//!   scene; `.png` is `rh_core::tonemap` (sRGB, clamped) at `--exposure` (default 1, exactly what
//!   `rhands stage render` writes; `auto` = the evaluation's env-map exposure `2π / lum(Σ E)`).
//!   Everything is rendered before anything is written, and every write is atomic, so a failed
//!   run leaves no output.
//! - **Turntable**: `--turntable N --out DIR` writes `DIR/frame_000.png` … (and `.exr` with
//!   `--exr`), frame i with every env map rotated by a further 360°·i/N about +y, and the frames
//!   as a looping `DIR/turntable.gif`.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use rh_core::{Camera, GrayImage, RgbImage, io};
use rh_hand::{Pose, Side};
use rh_infer::renderer::tensor_image;
use rh_infer::{HandsFrame, InferTimes, Lighting, Renderer};
use rh_infer::{LoadedRun, load_run};
use rh_light::{EnvMap, Light};
use rh_stage::{CaptureConfig, Scene, SceneLight};
use rh_train::{EnvConfig, TrainConfig};
use rh_volume::HandTemplate;
use serde_json::json;

/// Relight a scene file, or a hand under an environment map, with a trained run.
#[derive(clap::Args)]
pub struct Args {
    /// Run folder (from `rhands train`): its config.toml and latest checkpoint are loaded.
    #[arg(long)]
    run: PathBuf,
    /// Scene file (JSON, the format of `rhands stage render`; hands only). Without it, the flag
    /// form (--env, --hand, --pose ...) builds the scene.
    #[arg(long, conflicts_with_all = ["env", "rotate", "scale", "hand", "pose", "theta", "subject", "size"])]
    scene: Option<PathBuf>,
    /// Output: .exr or .hdr (linear radiance, the light stage's units) or .png (tone-mapped at
    /// --exposure, like `rhands stage render`). With --turntable: a folder.
    #[arg(long)]
    out: PathBuf,
    /// Also write the alpha (coverage) image as an 8-bit grayscale PNG.
    #[arg(long, conflicts_with = "turntable")]
    alpha: Option<PathBuf>,
    /// Tone-map exposure of PNG outputs: a positive number (1, the default, is what `rhands stage
    /// render` uses) or `auto` (2π / luminance of the env map's total irradiance, the evaluation's
    /// exposure for env-lit images; 1 without an env light).
    #[arg(long, default_value = "1")]
    exposure: Exposure,
    /// Flag form: environment map (lat-long .hdr or .exr).
    #[arg(long, required_unless_present = "scene")]
    env: Option<PathBuf>,
    /// Flag form: rotation of the map about +y in degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    rotate: f32,
    /// Flag form: scale of the map's radiance.
    #[arg(long, default_value_t = 1.0)]
    scale: f32,
    /// Flag form: which hands: right, left or both (right in front of left, as in the capture's
    /// `both` sequence).
    #[arg(long, default_value = "right")]
    hand: HandChoice,
    /// Flag form: named pose (see `rhands pose --list`) for every hand [default: relaxed].
    #[arg(long, conflicts_with = "theta")]
    pose: Option<String>,
    /// Flag form: θ as JSON: an array of 25 angles (radians) for every hand, or with --hand both
    /// an array of two such arrays (right, left).
    #[arg(long)]
    theta: Option<PathBuf>,
    /// Flag form: subject: procedural, procedural:N or a .glb/.gltf hand [default: the run's
    /// capture's subject, else procedural]; the hand keeps the atlas layout of the run's capture.
    #[arg(long)]
    subject: Option<String>,
    /// Flag form: image side in pixels [default: the run preset's image size].
    #[arg(long)]
    size: Option<u32>,
    /// Flag form: also save the built scene as a scene file (for `rhands stage render`).
    #[arg(long, conflicts_with = "scene")]
    write_scene: Option<PathBuf>,
    /// Write N frames of the environment turning once about +y into the --out folder.
    #[arg(long)]
    turntable: Option<usize>,
    /// With --turntable: also write each frame as linear EXR.
    #[arg(long, requires = "turntable")]
    exr: bool,
    /// libtorch threads [default: the run's config; 0: libtorch's default].
    #[arg(long)]
    threads: Option<usize>,
}

/// PNG exposure: a number or `auto`.
#[derive(Clone, Copy, Debug)]
enum Exposure {
    Fixed(f32),
    Auto,
}

impl std::str::FromStr for Exposure {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Exposure, String> {
        if s == "auto" {
            return Ok(Exposure::Auto);
        }
        match s.parse::<f32>() {
            Ok(v) if v.is_finite() && v > 0.0 => Ok(Exposure::Fixed(v)),
            _ => Err(format!("{s:?} is neither a positive number nor `auto`")),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum HandChoice {
    Right,
    Left,
    Both,
}

/// Default named pose of the flag form.
const DEFAULT_POSE: &str = "relaxed";

/// What the model renders: the posed hands, the camera and the lights (env maps rotated and
/// scaled), with the name of what they came from for messages.
struct Job {
    what: String,
    camera: Camera,
    frame: HandsFrame,
    lights: Vec<Light>,
    envs: Vec<EnvMap>,
}

pub fn run(a: Args) -> Result<()> {
    let t0 = Instant::now();
    if a.turntable == Some(0) {
        bail!("--turntable: needs at least 1 frame");
    }
    if a.turntable.is_some() && io::Format::of(&a.out).is_ok() {
        bail!("--out {}: with --turntable, --out is a folder for the frames", a.out.display());
    }
    if a.turntable.is_none() {
        io::Format::of(&a.out).with_context(|| format!("--out {}", a.out.display()))?;
    }
    if let Some(p) = &a.alpha
        && !matches!(io::Format::of(p), Ok(io::Format::Png))
    {
        bail!("--alpha {}: the alpha image is written as PNG (.png)", p.display());
    }
    let run = load_run(&a.run).with_context(|| format!("loading the run {}", a.run.display()))?;
    let (scene, scene_text) = match &a.scene {
        Some(path) => (Scene::load(path)?, None),
        None => {
            let (s, t) = flag_scene(&a, &run)?;
            (s, Some(t))
        }
    };
    let mut job = job_from_scene(&scene, &run)?;
    if scene_text.is_some() {
        job.what = flag_summary(&a);
    }
    let exposure = match a.exposure {
        Exposure::Fixed(v) => v,
        Exposure::Auto => auto_exposure(&job, &run)?,
    };
    let threads = a.threads.unwrap_or(run.cfg.threads);
    if threads > 0 {
        tch::set_num_threads(threads as i32);
    }
    let cfg = render_config(&run.cfg)?;
    let renderer = Renderer { model: &run.model, rt: &run.rt, cfg: &cfg };
    let mut times = InferTimes::default();
    let method = run.cfg.method.name();
    match a.turntable {
        None => {
            let (img, alpha) = render(&renderer, &job, 0.0, &mut times)?;
            write_image(&a.out, &img, exposure)?;
            if let Some(p) = &a.alpha {
                io::write_gray_png(p, &alpha).with_context(|| format!("writing {}", p.display()))?;
            }
            write_scene(&a, scene_text.as_deref())?;
            println!(
                "relit {} with {method} (step {}): {} ({}×{}) in {:.2} s (network {:.2} s)",
                job.what,
                run.step,
                a.out.display(),
                img.width,
                img.height,
                t0.elapsed().as_secs_f64(),
                secs(times.network),
            );
        }
        Some(n) => {
            if job.envs.is_empty() {
                bail!("--turntable turns the environment, but {} has no env light", job.what);
            }
            let bar = super::progress(n as u64, "relight");
            let digits = n.saturating_sub(1).to_string().len().max(3);
            let mut shown = Vec::with_capacity(n);
            for i in 0..n {
                let (img, _) = render(&renderer, &job, 360.0 * i as f32 / n as f32, &mut times)?;
                let stem = a.out.join(format!("frame_{i:0digits$}"));
                write_image(&stem.with_extension("png"), &img, exposure)?;
                shown.push(rh_core::tonemap::tonemap(&img, exposure));
                if a.exr {
                    write_image(&stem.with_extension("exr"), &img, exposure)?;
                }
                bar.inc(1);
            }
            bar.finish_and_clear();
            io::write_atomic(&a.out.join("turntable.gif"), &crate::demo_stages::encode_gif(&shown, 80)?)?;
            write_scene(&a, scene_text.as_deref())?;
            println!(
                "relit {} with {method} (step {}): {n} turntable frames and turntable.gif in {} in {:.2} s (network {:.2} s)",
                job.what,
                run.step,
                a.out.display(),
                t0.elapsed().as_secs_f64(),
                secs(times.network),
            );
        }
    }
    Ok(())
}

/// Saves the flag form's scene file (--write-scene).
fn write_scene(a: &Args, text: Option<&str>) -> Result<()> {
    if let (Some(p), Some(text)) = (&a.write_scene, text) {
        io::write_atomic(p, text.as_bytes()).with_context(|| format!("--write-scene {}", p.display()))?;
    }
    Ok(())
}

/// "right hand (relaxed) under studio.hdr (rotated 30°)" for the summary line.
fn flag_summary(a: &Args) -> String {
    let hands = match a.hand {
        HandChoice::Both => "both hands",
        HandChoice::Right => "the right hand",
        HandChoice::Left => "the left hand",
    };
    let pose = match (&a.theta, &a.pose) {
        (Some(t), _) => format!("θ from {}", t.display()),
        (None, p) => p.as_deref().unwrap_or(DEFAULT_POSE).to_string(),
    };
    let env = a.env.as_ref().map_or_else(String::new, |e| e.display().to_string());
    format!("{hands} ({pose}) under {env} (rotated {}°, scale {})", a.rotate, a.scale)
}

fn secs(d: Duration) -> f64 {
    d.as_secs_f64()
}

/// Writes `img` by extension: EXR/HDR linear, PNG tone-mapped at `exposure` (atomic).
fn write_image(path: &Path, img: &RgbImage, exposure: f32) -> Result<()> {
    let res = match io::Format::of(path)? {
        io::Format::Png => io::write_png_display(path, &rh_core::tonemap::tonemap(img, exposure), 8),
        _ => io::write_rgb(path, img),
    };
    res.with_context(|| format!("writing {}", path.display()))
}

/// The model's image (linear radiance) and alpha of `job` with its env maps turned by a further
/// `turn_deg`. Light groups (the point and directional lights; each env map) render separately and
/// add up: rendering is linear in the lights, and each env map then goes through the same path
/// (shadow resolution, light chunks) as the evaluation's env-lit renders.
fn render(r: &Renderer, job: &Job, turn_deg: f32, times: &mut InferTimes) -> Result<(RgbImage, GrayImage)> {
    let mut envs = Vec::with_capacity(job.envs.len());
    for m in &job.envs {
        envs.push(m.clone().with_rotation_deg(m.rotation_deg() + turn_deg)?);
    }
    let mut groups: Vec<Lighting> = envs.iter().map(Lighting::Env).collect();
    if !job.lights.is_empty() {
        groups.insert(0, Lighting::Lights(&job.lights));
    }
    let mut sum: Option<tch::Tensor> = None;
    let mut alpha = None;
    for g in &groups {
        let (img, a) = r.render(&job.frame, &job.camera, g, times)?;
        sum = Some(match sum {
            Some(s) => s + img,
            None => img,
        });
        alpha = Some(a);
    }
    // `job_from_scene` guarantees at least one light group.
    let (Some(sum), Some(alpha)) = (sum, alpha) else { bail!("the scene has no lights") };
    let img = tensor_image(&sum)?;
    let a: Vec<f32> = Vec::try_from(alpha.to_kind(tch::Kind::Float).to_device(tch::Device::Cpu).flatten(0, -1))
        .context("reading the alpha image")?;
    let alpha = GrayImage::from_data(img.width, img.height, a)?;
    Ok((img, alpha))
}

/// The run's config with its env-map settings resolved: teacher and GGX runs have no `[env]`
/// section and take the env-map defaults of their preset (the settings a student of the same
/// preset distils them with: 4×8 lights at tiny, 8×16 at cpu, 16×32 at paper).
pub(crate) fn render_config(cfg: &TrainConfig) -> Result<TrainConfig> {
    let mut cfg = cfg.clone();
    if cfg.env.is_none() {
        cfg.env = Some(EnvConfig::named(&cfg.preset, PathBuf::new(), PathBuf::new())?);
    }
    Ok(cfg)
}

/// The evaluation's exposure of env-lit images (of the first env map), else 1.
fn auto_exposure(job: &Job, run: &LoadedRun) -> Result<f32> {
    let Some(map) = job.envs.first() else { return Ok(1.0) };
    let env = render_config(&run.cfg)?.env.unwrap_or_default();
    Ok(rh_infer::env::exposure(&rh_infer::env::map_lights(map, env.rows, env.cols)?))
}

/// Checks a scene against what the run's model can render and builds its hands frame.
fn job_from_scene(scene: &Scene, run: &LoadedRun) -> Result<Job> {
    let file = scene.path.display();
    let mut meshes = Vec::new();
    let mut thetas = Vec::new();
    let mut roots = Vec::new();
    let mut templates = Vec::new();
    for (i, o) in scene.objects.iter().enumerate() {
        let Some(h) = &o.hand else {
            let kind = o.name.split_once(" (").map_or("not a hand", |(_, k)| k.trim_end_matches(')'));
            bail!("{file}: objects[{i}] is a {kind}: the networks model hands only");
        };
        meshes.push(o.mesh.clone());
        thetas.push(h.pose.theta.to_vec());
        roots.push((h.model.side(), h.root.rotation));
        templates.push(
            rh_infer::frame::hand_template(&h.model, run.cfg.w, run.cfg.s)
                .with_context(|| format!("{file}: objects[{i}]: the hand's primitives"))?,
        );
    }
    match meshes.len() {
        0 => bail!("{file}: objects: no hand to relight"),
        1 | 2 => {}
        n => bail!("{file}: objects: {n} hands (the networks take one or two)"),
    }
    let mut lights = Vec::new();
    let mut envs = Vec::new();
    for (i, l) in scene.lights.iter().enumerate() {
        match l {
            SceneLight::Light(l) => {
                if !run.model.is_olat() {
                    let kind = match l {
                        Light::Point(_) => "a point light",
                        Light::Directional(_) => "a directional light",
                    };
                    bail!(
                        "{file}: lights[{i}] is {kind}: a {} run relights one env light only (point and \
                         directional lights need a teacher or GGX run)",
                        run.cfg.method.name()
                    );
                }
                lights.push(*l);
            }
            SceneLight::Env { map, .. } => envs.push(map.clone()),
        }
    }
    if lights.is_empty() && envs.is_empty() {
        bail!("{file}: lights: none (add a point, directional or env light)");
    }
    if !run.model.is_olat() && envs.len() != 1 {
        bail!("{file}: lights: a {} run relights exactly one env light, got {}", run.cfg.method.name(), envs.len());
    }
    let templates: Vec<&HandTemplate> = templates.iter().collect();
    let frame = HandsFrame::new(meshes, &thetas, roots, &templates, &run.cfg, run.rt.device)
        .with_context(|| format!("{file}: building the hands' primitives"))?;
    Ok(Job { what: file.to_string(), camera: scene.camera, frame, lights, envs })
}

/// Roots of the flag form's hands (root rotation identity; translation in metres): the capture's
/// base placement (`rh_hand::sequence`: palm centre, (0, 0.075, 0) in the canonical frame, at the
/// origin) and, for both hands, the `both` sequence's offsets (right hand 3.75 cm in front, 3 cm
/// lower, 1.5 cm to the right; left hand as far behind, higher and to the left).
pub(crate) fn flag_roots(hand: HandChoice) -> Vec<(Side, [f32; 3])> {
    const PALM: f32 = 0.075;
    match hand {
        HandChoice::Right => vec![(Side::Right, [0.0, -PALM, 0.0])],
        HandChoice::Left => vec![(Side::Left, [0.0, -PALM, 0.0])],
        HandChoice::Both => {
            vec![(Side::Right, [0.015, -PALM - 0.03, 0.0375]), (Side::Left, [-0.015, -PALM + 0.03, -0.0375])]
        }
    }
}

/// θ of each hand from --theta (one array for all hands, or one per hand) or --pose.
fn flag_poses(a: &Args, hands: usize) -> Result<Vec<Pose>> {
    if let Some(path) = &a.theta {
        let text = std::fs::read_to_string(path).with_context(|| format!("--theta {}", path.display()))?;
        let at = |e: rh_hand::HandError| anyhow::anyhow!("--theta {}: {e}", path.display());
        let value: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("--theta {}: not valid JSON: {e}", path.display()))?;
        let nested = value.as_array().is_some_and(|v| v.first().is_some_and(|x| x.is_array()));
        if !nested {
            return Ok(vec![Pose::from_json_str(&text).map_err(at)?; hands]);
        }
        let items = value.as_array().map(Vec::as_slice).unwrap_or_default();
        if items.len() != hands {
            bail!("--theta {}: {} arrays of θ for {hands} hand(s)", path.display(), items.len());
        }
        return items
            .iter()
            .enumerate()
            .map(|(h, v)| {
                Pose::from_json_str(&v.to_string())
                    .map_err(|e| anyhow::anyhow!("--theta {}: hand {h}: {e}", path.display()))
            })
            .collect();
    }
    let name = a.pose.as_deref().unwrap_or(DEFAULT_POSE);
    let pose = Pose::named(name).map_err(|e| anyhow::anyhow!("--pose: {e}"))?;
    Ok(vec![pose; hands])
}

/// The flag form's scene, built as a scene file (so it matches `rhands stage render` of
/// --write-scene exactly) and loaded through the same path as --scene.
fn flag_scene(a: &Args, run: &LoadedRun) -> Result<(Scene, String)> {
    let env_path = a.env.as_ref().context("--env MAP (or --scene FILE) is required")?;
    if !a.rotate.is_finite() {
        bail!("--rotate: {} is not finite", a.rotate);
    }
    if !(a.scale.is_finite() && a.scale >= 0.0) {
        bail!("--scale: {} is not a non-negative number", a.scale);
    }
    // Load the map here so that a bad file is reported against the flag.
    EnvMap::load(env_path).with_context(|| format!("--env {}", env_path.display()))?;
    let abs = |p: &Path| -> Result<PathBuf> {
        Ok(if p.is_absolute() { p.to_path_buf() } else { std::env::current_dir()?.join(p) })
    };
    let roots = flag_roots(a.hand);
    let poses = flag_poses(a, roots.len())?;
    // `--subject` overrides the subject only: the networks were trained on primitives laid out
    // by the atlas of the run's capture.
    let (capture_subject, atlas) = super::run_hand(&run.cfg)?;
    let subject = a.subject.clone().unwrap_or(capture_subject);
    let subject = if subject.ends_with(".glb") || subject.ends_with(".gltf") {
        abs(Path::new(&subject))?.to_string_lossy().into_owned()
    } else {
        subject
    };
    let preset = rh_core::Preset::named(&run.cfg.preset).map_err(|e| anyhow::anyhow!("{e}"))?;
    let size = a.size.unwrap_or(preset.image as u32);
    if size == 0 || size > 8192 {
        bail!("--size: {size} is not in 1..=8192");
    }
    let objects: Vec<_> = roots
        .iter()
        .zip(&poses)
        .map(|((side, t), pose)| {
            json!({
                "hand": {
                    "subject": subject,
                    "atlas": atlas.name(),
                    "side": side.name(),
                    "pose": pose.theta.to_vec(),
                    "root": {"rotation_deg": [0.0, 0.0, 0.0], "translation": t},
                },
            })
        })
        .collect();
    let camera = |origin: glam::Vec3, target: glam::Vec3, fov: f32| {
        json!({
            "origin": origin.to_array(), "target": target.to_array(), "up": [0.0, 1.0, 0.0],
            "fov_x_deg": fov, "width": size, "height": size,
        })
    };
    let rig = CaptureConfig::preset(preset.name)?;
    let nominal = rh_stage::capture::nominal_rig(1, rig.camera_distance, size, size)?[0];
    let mut doc = json!({
        "camera": camera(nominal.origin(), glam::Vec3::ZERO, rh_stage::capture::NOMINAL_FOV_X_DEG),
        "objects": objects,
        "lights": [{"env": {
            "path": abs(env_path)?.to_string_lossy(),
            "rotation_deg": a.rotate,
            "scale": a.scale,
        }}],
    });
    let name = format!("{} (flags)", env_path.display());
    let scene = Scene::from_json_str(&serde_json::to_string(&doc)?, &abs(Path::new(&name))?)?;
    // The capture's first ring camera, framed on the posed hands the scene holds, as the capture
    // frames its own.
    let points: Vec<glam::Vec3> = scene.objects.iter().flat_map(|o| o.mesh.positions.iter().copied()).collect();
    let framing = rh_stage::capture::framed_rig(1, rig.camera_distance, rig.framing_margin, &points, 1.0)?[0];
    doc["camera"] = camera(framing.origin, framing.target, framing.fov_x_deg);
    let text = serde_json::to_string_pretty(&doc)?;
    let scene = Scene { camera: framing.camera(size, size)?, ..scene };
    Ok((Scene { path: PathBuf::from(name), ..scene }, text))
}
