//! What the viewer renders for one control state, on the project's one inference path
//! (`rh_infer::Renderer`, as `rhands relight` uses it): the hands posed and placed like
//! `relight`'s flag form, a camera orbiting their centre, framed on them like the capture's
//! cameras, and the live model (student or DRAM) under the rotated map, or the teacher under one
//! point light. Other methods (the teacher under the map) render on request beside it.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use glam::{Quat, Vec3};
use rayon::prelude::*;
use rh_core::{Camera, Framing, RgbImage, TriMesh};
use rh_hand::{HandModel, Pose, RootTransform, Side};
use rh_infer::renderer::tensor_image;
use rh_infer::{HandsFrame, InferTimes, Lighting, LoadedRun, Renderer};
use rh_light::{EnvMap, Light, PointLight as StagePoint};
use rh_train::TrainConfig;
use rh_volume::HandTemplate;

use super::protocol::{Control, Hands, Mode};

/// A loaded run with its render config and primitive templates (one per side).
pub struct Loaded {
    pub run: LoadedRun,
    cfg: TrainConfig,
    templates: HashMap<Side, HandTemplate>,
}

impl Loaded {
    fn new(run: LoadedRun, models: &HashMap<Side, Arc<HandModel>>) -> Result<Loaded> {
        let cfg = crate::cmd::relight::render_config(&run.cfg)?;
        let mut templates = HashMap::new();
        for (side, m) in models {
            templates.insert(*side, rh_infer::frame::hand_template(m, cfg.w, cfg.s)?);
        }
        Ok(Loaded { run, cfg, templates })
    }

    fn name(&self) -> &'static str {
        self.run.cfg.method.name()
    }
}

/// Everything the viewer can show, loaded once at start.
pub struct Scene {
    /// The live model of env mode (student or DRAM).
    pub live: Option<Loaded>,
    /// The teacher (point-light mode and comparisons).
    pub teacher: Option<Loaded>,
    /// Further runs to compare with (GGX, DRAM), by method name.
    pub extras: Vec<Loaded>,
    /// The hands' subject (as the light stage names it), for the ground truth.
    subject: String,
    /// Its procedural hand's atlas layout.
    atlas: rh_hand::AtlasKind,
    pub maps: Vec<(String, EnvMap)>,
    /// Display exposure of each map (see [`Rendered::exposure`]), computed once: the total
    /// irradiance does not depend on the map's rotation.
    exposures: Vec<f32>,
    models: HashMap<Side, Arc<HandModel>>,
    pub image: u32,
}

/// One rendered panel.
pub struct Panel {
    pub method: String,
    pub image: RgbImage,
    pub ms: f64,
}

/// What one render produced.
pub struct Rendered {
    pub panels: Vec<Panel>,
    pub times: InferTimes,
    /// Display exposure before the client's own factor: under a map, the evaluation's env-map
    /// exposure `2π / lum(Σ E)` of the map's lights; 1 under the point light.
    pub exposure: f32,
}

/// The run folders: `run` (a student/DRAM run, whose teacher is found through its config, or a
/// teacher run) and `with` (GGX or DRAM runs to compare with; with none given, the `ggx` and
/// `dram` folders beside `run`, as the demo lays its runs out, when they hold trained runs).
pub fn load(run: &std::path::Path, with: &[PathBuf], maps: Vec<(String, EnvMap)>, size: Option<u32>) -> Result<Scene> {
    let first = rh_infer::load_run(run).with_context(|| format!("loading the run {}", run.display()))?;
    let (subject, atlas) = crate::cmd::run_hand(&first.cfg)?;
    let mut models = HashMap::new();
    for side in [Side::Right, Side::Left] {
        let model = HandModel::load_with(&subject, side, atlas).with_context(|| format!("subject {subject}"))?;
        models.insert(side, Arc::new(model));
    }
    let preset = rh_core::Preset::named(&first.cfg.preset).map_err(|e| anyhow::anyhow!("{e}"))?;
    let image = size.unwrap_or(preset.image as u32);
    if !(16..=1024).contains(&image) {
        bail!("--size: {image} is not in 16..=1024");
    }
    let method = first.cfg.method;
    let (live, teacher) = match method {
        rh_train::Method::Teacher => (None, Some(Loaded::new(first, &models)?)),
        rh_train::Method::Student | rh_train::Method::Dram => {
            let teacher_dir: Option<PathBuf> = first.cfg.env.as_ref().map(|e| e.teacher.clone());
            let teacher = match teacher_dir {
                Some(t) if t.join("config.toml").exists() => Some(Loaded::new(
                    rh_infer::load_run(&t).with_context(|| format!("loading its teacher {}", t.display()))?,
                    &models,
                )?),
                _ => None,
            };
            (Some(Loaded::new(first, &models)?), teacher)
        }
        rh_train::Method::Ggx => bail!("{}: a GGX run; the viewer takes a student, DRAM or teacher run", run.display()),
    };
    let siblings: Vec<PathBuf> = match run.parent() {
        Some(parent) if with.is_empty() => ["ggx", "dram"]
            .iter()
            .map(|n| parent.join(n))
            .filter(|d| {
                d.as_path() != run && rh_train::Checkpoint::latest_step(&d.join("checkpoints")).ok().flatten().is_some()
            })
            .collect(),
        _ => with.to_vec(),
    };
    let mut extras = Vec::new();
    for d in &siblings {
        let r = rh_infer::load_run(d).with_context(|| format!("--with {}", d.display()))?;
        if !matches!(r.cfg.method, rh_train::Method::Ggx | rh_train::Method::Dram) {
            bail!("--with {}: a {} run (GGX or DRAM runs only)", d.display(), r.cfg.method.name());
        }
        if extras.iter().any(|e: &Loaded| e.name() == r.cfg.method.name()) {
            bail!("--with {}: a second {} run", d.display(), r.cfg.method.name());
        }
        extras.push(Loaded::new(r, &models)?);
    }
    let env = live.as_ref().or(teacher.as_ref()).context("nothing to render")?.cfg.env.clone().unwrap_or_default();
    let exposures = maps
        .iter()
        .map(|(name, m)| {
            Ok(rh_infer::env::exposure(
                &rh_infer::env::map_lights(m, env.rows, env.cols).with_context(|| format!("map {name}"))?,
            ))
        })
        .collect::<Result<Vec<f32>>>()?;
    Ok(Scene { live, teacher, extras, subject, atlas, maps, exposures, models, image })
}

/// Hand placement of `relight`'s flag form.
fn roots(hands: Hands) -> Vec<(Side, [f32; 3])> {
    crate::cmd::relight::flag_roots(match hands {
        Hands::Right => crate::cmd::relight::HandChoice::Right,
        Hands::Left => crate::cmd::relight::HandChoice::Left,
        Hands::Both => crate::cmd::relight::HandChoice::Both,
    })
}

fn pose_of(c: &Control) -> Result<Pose> {
    if let Some(seed) = c.random_pose {
        return Ok(rh_hand::random_pose(seed));
    }
    let a = Pose::named(&c.pose_a).map_err(|e| anyhow::anyhow!("pose_a: {e}"))?;
    let b = Pose::named(&c.pose_b).map_err(|e| anyhow::anyhow!("pose_b: {e}"))?;
    Ok(a.lerp(&b, c.blend))
}

/// Unit direction from the centre at `azimuth`, `elevation` (degrees; azimuth 0 = +z, 90 = +x).
pub fn direction(azimuth_deg: f32, elevation_deg: f32) -> Vec3 {
    let (az, el) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
    Vec3::new(el.cos() * az.sin(), el.sin(), el.cos() * az.cos())
}

/// The hands of `c`, posed once per render and shared by every panel: the pose, each hand's side
/// and posed mesh, the camera orbiting their centre (framed on them) and that centre.
struct Posed {
    pose: Pose,
    hands: Vec<(Side, [f32; 3], TriMesh)>,
    camera: Camera,
    centre: Vec3,
}

fn pose_hands(scene: &Scene, c: &Control) -> Result<Posed> {
    let pose = pose_of(c)?;
    // Two hands are posed side by side.
    let models = &scene.models;
    let hands: Vec<(Side, [f32; 3], TriMesh)> = roots(c.hands)
        .into_par_iter()
        .map(|(side, t)| {
            let root = RootTransform { rotation: Quat::IDENTITY, translation: Vec3::from(t) };
            (side, t, models[&side].pose(&pose, &root))
        })
        .collect();
    let points: Vec<Vec3> = hands.iter().flat_map(|h| h.2.positions.iter().copied()).collect();
    let (lo, hi) =
        points.iter().fold((Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
    let dir = direction(c.azimuth_deg, c.elevation_deg);
    let up = if dir.y.abs() > 0.99 { Vec3::Z } else { Vec3::Y };
    let mut f = Framing::fit(dir, 0.6, up, &points, rh_stage::capture::FRAMING_MARGIN, 1.0)?;
    let half = (f.fov_x_deg.to_radians() * 0.5).tan() / c.zoom;
    f.fov_x_deg = (2.0 * half.atan()).to_degrees().clamp(1.0, 170.0);
    Ok(Posed { pose, hands, camera: f.camera(scene.image, scene.image)?, centre: (lo + hi) * 0.5 })
}

/// The light stage's ground truth of `c`: the same posed hands with their subject's skin, the
/// same camera, under the rotated map (1024 lights) or the point light, at 4 samples per pixel.
fn ground_truth(scene: &Scene, posed: &Posed, light: Option<Light>, map: &EnvMap) -> Result<RgbImage> {
    let camera = posed.camera;
    let objects: Vec<serde_json::Value> = posed
        .hands
        .iter()
        .map(|(side, t, _)| {
            serde_json::json!({"hand": {"subject": scene.subject, "atlas": scene.atlas.name(), "side": side.name(), "pose": posed.pose.theta.to_vec(),
                "root": {"rotation_deg": [0.0, 0.0, 0.0], "translation": t}}})
        })
        .collect();
    let doc = serde_json::json!({
        "camera": {"origin": [0.0, 0.0, 1.0], "target": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_x_deg": 30.0,
                   "width": camera.width, "height": camera.height},
        "objects": objects,
        "lights": [{"point": {"position": [0.0, 1.0, 0.0], "intensity": [1.0, 1.0, 1.0]}}],
        "samples_per_pixel": 4,
    });
    let mut s = rh_stage::Scene::from_json_str(&doc.to_string(), std::path::Path::new("viewer scene"))?;
    s.camera = camera;
    s.lights = match light {
        Some(l) => vec![rh_stage::SceneLight::Light(l)],
        None => vec![rh_stage::SceneLight::Env { map: map.clone(), lights: 1024 }],
    };
    Ok(s.render()?.image)
}

/// The posed hands placed as `loaded`'s primitives (its `w`, `S`).
fn hands_frame(loaded: &Loaded, posed: &Posed) -> Result<HandsFrame> {
    let meshes = posed.hands.iter().map(|h| h.2.clone()).collect();
    let thetas = vec![posed.pose.theta.to_vec(); posed.hands.len()];
    let roots = posed.hands.iter().map(|h| (h.0, Quat::IDENTITY)).collect();
    let templates: Vec<&HandTemplate> = posed.hands.iter().map(|h| &loaded.templates[&h.0]).collect();
    Ok(HandsFrame::new(meshes, &thetas, roots, &templates, &loaded.cfg, loaded.run.rt.device)?)
}

fn render_one(
    loaded: &Loaded,
    frame: &HandsFrame,
    camera: &Camera,
    lighting: &Lighting,
    times: &mut InferTimes,
) -> Result<RgbImage> {
    let r = Renderer { model: &loaded.run.model, rt: &loaded.run.rt, cfg: &loaded.cfg };
    let (img, _alpha) = r.render(frame, camera, lighting, times)?;
    Ok(tensor_image(&img)?)
}

/// Renders the panels of `c`: the live one (student under the map, or teacher under the point
/// light) and, when `c.compare` names one, that method beside it.
pub fn render(scene: &Scene, c: &Control) -> Result<Rendered> {
    let mut panels = Vec::new();
    let mut live_times = InferTimes::default();
    let (name, map) = &scene.maps[c.map];
    let map = map.clone().with_rotation_deg(c.rotate_deg).with_context(|| format!("map {name}"))?;
    let exposure = match c.mode {
        Mode::Env => scene.exposures[c.map],
        Mode::Point => 1.0,
    };
    // The point light of point mode, placed about the hands' centre.
    let point = |centre: Vec3| {
        let p = &c.point;
        Light::Point(StagePoint {
            position: centre + direction(p.azimuth_deg, p.elevation_deg) * p.distance_m,
            intensity: Vec3::from(p.colour) * p.intensity,
        })
    };
    let t0 = Instant::now();
    let (live, lit_by) = match c.mode {
        Mode::Env => (scene.live.as_ref().context("no environment-map model")?, "under the map"),
        Mode::Point => (scene.teacher.as_ref().context("no teacher")?, "point light"),
    };
    let posed = pose_hands(scene, c)?;
    let frame = hands_frame(live, &posed)?;
    let light = (c.mode == Mode::Point).then(|| point(posed.centre));
    let lights: Vec<Light> = light.into_iter().collect();
    let lighting = if lights.is_empty() { Lighting::Env(&map) } else { Lighting::Lights(&lights) };
    let image = render_one(live, &frame, &posed.camera, &lighting, &mut live_times)?;
    panels.push(Panel { method: format!("{} ({lit_by})", live.name()), image, ms: t0.elapsed().as_secs_f64() * 1e3 });
    if let Some(m) = &c.compare {
        let t0 = Instant::now();
        let image = if m == "ground truth" {
            ground_truth(scene, &posed, light, &map)?
        } else {
            let loaded = match m.as_str() {
                "teacher" => scene.teacher.as_ref(),
                _ => scene.extras.iter().find(|e| e.name() == m),
            }
            .with_context(|| format!("compare: {m} is not loaded"))?;
            if c.mode == Mode::Point && !loaded.run.model.is_olat() {
                bail!("compare: {m} relights environment maps only, not a point light");
            }
            if c.mode == Mode::Point && m == "teacher" {
                bail!("compare: the teacher is already the live panel in point-light mode");
            }
            let mut t = InferTimes::default();
            render_one(loaded, &hands_frame(loaded, &posed)?, &posed.camera, &lighting, &mut t)?
        };
        panels.push(Panel { method: format!("{m} ({lit_by})"), image, ms: t0.elapsed().as_secs_f64() * 1e3 });
    }
    Ok(Rendered { panels, times: live_times, exposure })
}

/// The methods a client may compare with.
pub fn compare_methods(scene: &Scene) -> Vec<String> {
    let mut m = Vec::new();
    if scene.teacher.is_some() && scene.live.is_some() {
        m.push("teacher".to_string());
    }
    m.extend(scene.extras.iter().map(|e| e.name().to_string()));
    m.push("ground truth".to_string());
    m
}
