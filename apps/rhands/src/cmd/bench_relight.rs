//! `rhands bench relight`: where the time of one relit frame goes (the paper's runtime analysis,
//! `docs/ARCHITECTURE.md`, "Runtime budget": joint features 0.3 ms, ray tracing 2.7 ms, grid
//! sampling 1.5 ms, texture decoding 15.8 ms on a V100).
//!
//! A frame is a new pose each repetition (the capture's motion sequences, one hand and two
//! hands, from one of the capture rig's cameras in turn), so nothing is cached between frames.
//! Every method's frame is the one inference path: posing (LBS) and placing the primitives
//! ([`HandsFrame::new`]), then [`Renderer::render`], whose [`InferTimes`] split the rest into
//! stages (student: joint encoder, texel points + mesh BVH, visibility ray tracing for the map's
//! `rows × cols` lights, UV feature assembly, texture decoding, the ray march's set-up and the
//! march through the slab: on the CPU the direct march (with its 2 × 2 rays at the silhouette),
//! its pixel bins then the march, otherwise the render plan's build then its product; teacher and DRAM
//! likewise, with the teacher's deep shadows). The total is the wall time around
//! the whole frame, not the sum of the parts. The teacher (128 OLATs × U-Net at `cpu`) and DRAM
//! render under the same map on the same frames; the speedup is teacher ÷ student total,
//! measured in the same run.
//!
//! The visibility row gives the rays traced (texel-light pairs above the horizon) and rays per
//! second. Two what-ifs follow the table (not part of the frames): the primitive grid built
//! without `cover_surface` / `interpolate_sdf`, and the decoder in NCHW rather than
//! channels-last and with its weight norm recomputed per call. Then the PyTorch twin ([`crate::cmd::twin`]). The output records libgomp's wait settings (`GOMP_SPINCOUNT`,
//! `OMP_WAIT_POLICY`; rhands bounds the spin unless the user set either, `rh_core::openmp`): idle
//! OpenMP workers that spin while rayon's stages run take one of two cores from them.
//!
//! Tensor work is synchronised (one value read back) before a clock stops. Networks are randomly
//! initialised at the preset unless `--run` names a trained run: the timings do not depend on
//! the weights.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use glam::Quat;
use rayon::prelude::*;
use rh_core::metrics::median;
use rh_core::{Camera, TriMesh};
use rh_hand::{HandModel, SequenceKind, Side};
use rh_infer::env::{StudentInputs, map_lights};
use rh_infer::model::split_hands;
use rh_infer::times::sync;
use rh_infer::{EnvConfig, HandsFrame, InferTimes, Lighting, Method, Model, Renderer, TrainConfig};
use rh_light::{DirectionalLight, EnvMap};
use rh_nets::student::{decode, decode_composed, decode_reference};
use rh_nets::{Precision, Runtime, Student};
use rh_stage::CaptureConfig;
use rh_stage::capture::framed_rig;
use rh_volume::{GridConfig, HandTemplate, PrimitiveGrid};
use serde_json::{Map, Value, json};
use tch::{Device, Kind, Tensor, nn};

/// The end-to-end target of a one-hand frame at the `cpu` preset on 2 cores (15 fps); two hands
/// get twice that.
const TARGET_MS: f64 = 66.0;

/// Time one relit frame per stage: the student, the teacher under the same map, DRAM.
#[derive(clap::Args)]
pub struct Args {
    /// Sizes: tiny, cpu or paper (ignored with --run: the run's config decides).
    #[arg(long, default_value = "cpu")]
    preset: String,
    /// A trained student run to time (its teacher too, when its config names one that exists);
    /// otherwise the networks are randomly initialised at the preset.
    #[arg(long)]
    run: Option<PathBuf>,
    /// Environment map (lat-long .hdr/.exr), split into the preset's rows × cols lights
    /// [default: the built-in studio map, or a built-in sky where the assets folder is missing].
    #[arg(long)]
    env: Option<PathBuf>,
    /// Hands per frame: 1, 2 or both (a one-hand and a two-hand section).
    #[arg(long, default_value = "both", value_parser = ["1", "2", "both"])]
    hands: String,
    /// Timed frames per case; the median is reported.
    #[arg(long, default_value_t = 10)]
    frames: usize,
    /// Untimed warm-up frames before the timed ones.
    #[arg(long, default_value_t = 2)]
    warmup: usize,
    /// libtorch and rayon threads (the target machine has 2 cores).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Network precision: auto (bf16 where the machine has native bf16 units), fp32 or bf16.
    #[arg(long, default_value = "auto")]
    precision: Precision,
    /// Timed teacher frames (one hand; after one warm-up frame); 0 skips the teacher.
    #[arg(long, default_value_t = 2)]
    teacher_frames: usize,
    /// Timed DRAM frames per case; 0 skips DRAM.
    #[arg(long, default_value_t = 3)]
    dram_frames: usize,
    /// Print one JSON object (times in ms) instead of the table.
    #[arg(long)]
    json: bool,
    /// Skip the PyTorch twin (the decoder and U-Net run by the pinned torch wheel's Python on
    /// the same weights and inputs, and a GEMM of the same precision).
    #[arg(long)]
    no_twin: bool,
}

/// The stages of a frame as [`time_frame`] returns them: JSON key of the teacher and DRAM, JSON
/// key of the student (`None`: not a student stage), table label.
const STAGES: [(&str, Option<&str>, &str); 10] = [
    ("pose_ms", Some("pose_ms"), "pose (LBS)"),
    ("grid_ms", Some("grid_ms"), "primitives (placed from the templates)"),
    ("joint_ms", Some("joint_ms"), "joint features (encoder on θ)"),
    ("uv_points_ms", Some("uv_points_ms"), "texel points + mesh BVH"),
    ("visibility_ms", Some("visibility_ms"), "visibility ray tracing"),
    ("shadows_ms", None, "deep shadow maps"),
    ("features_ms", Some("uv_features_ms"), "UV feature assembly"),
    ("network_ms", Some("decoder_ms"), "texture decoding (student CNN)"),
    ("plan_ms", Some("plan_ms"), "ray march: set-up (render plan build; direct march: its pixel bins)"),
    ("march_ms", Some("march_ms"), "ray march: through the slab (plan apply; direct march: the march)"),
];

/// The student's stages: (index into [`STAGES`], JSON key, label).
fn student_stages() -> Vec<(usize, &'static str, &'static str)> {
    STAGES.iter().enumerate().filter_map(|(i, (_, k, label))| k.map(|k| (i, k, *label))).collect()
}

pub fn run(a: &Args) -> Result<()> {
    if a.frames == 0 {
        bail!("--frames must be ≥ 1");
    }
    let threads = a.threads.max(1);
    tch::set_num_threads(threads as i32);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
    if let Some(v) = pool.install(|| bench(a, threads))? {
        println!("{}", serde_json::to_string(&v)?);
    }
    Ok(())
}

/// The demo's benchmark: `rhands bench relight --json` at `preset` with `frames` frames per case
/// (both cases, the teacher and DRAM, the twin), run as a process of its own so that it times a
/// relighting process as a user starts one. Inside the demo's process, after the training stages,
/// the same frames measured the decoder at about 1.6× its time in a fresh process in three demos
/// (`docs/ARCHITECTURE.md`, "Runtime budget"). The child's log goes to this process's stderr;
/// its JSON comes back pretty-printed.
pub fn demo_json(preset: &str, frames: usize) -> Result<Vec<u8>> {
    let mut args: Vec<std::ffi::OsString> =
        ["bench", "relight", "--preset", preset, "--frames", &frames.max(1).to_string()].map(Into::into).into();
    args.extend(
        "--hands both --warmup 2 --threads 2 --precision auto --teacher-frames 1 --dram-frames 3 --json"
            .split(' ')
            .map(Into::into),
    );
    let stdout = super::run_self(&args, "the benchmark")?;
    let v: Value = serde_json::from_slice(&stdout).context("reading the JSON printed by the benchmark process")?;
    Ok(serde_json::to_vec_pretty(&v)?)
}

/// A network with its variables and where its weights came from.
struct Net {
    cfg: TrainConfig,
    model: Model,
    _vs: nn::VarStore,
    weights: String,
}

impl Net {
    fn random(method: Method, preset: &str, rt: &Runtime) -> Result<Net> {
        Net::random_with(TrainConfig::preset(method, preset)?, rt)
    }

    /// Random weights for the network of `cfg`, frozen.
    fn random_with(cfg: TrainConfig, rt: &Runtime) -> Result<Net> {
        let preset = cfg.preset.clone();
        let vs = nn::VarStore::new(rt.device);
        let mut model = Model::new(&vs, &cfg);
        // Prepared for inference, as a loaded run is.
        model.freeze(rt);
        Ok(Net { cfg, model, _vs: vs, weights: format!("random init at {preset}") })
    }

    fn load(dir: &std::path::Path) -> Result<Net> {
        let r = rh_infer::load_run(dir).with_context(|| format!("loading {}", dir.display()))?;
        Ok(Net { weights: format!("{} step {}", dir.display(), r.step), cfg: r.cfg, model: r.model, _vs: r.vs })
    }
}

/// Hand models, frames and cameras of one case (one or two hands).
struct Scene {
    models: Vec<(Side, HandModel)>,
    /// Each model's primitives at its bind pose (built once, like the models).
    templates: Vec<HandTemplate>,
    frames: Vec<rh_hand::Frame>,
    cameras: Vec<Camera>,
}

/// What one frame's networks see, posed.
struct Posed {
    meshes: Vec<TriMesh>,
    thetas: Vec<Vec<f32>>,
    roots: Vec<(Side, Quat)>,
}

impl Scene {
    fn new(
        kind: SequenceKind,
        count: usize,
        capture: &CaptureConfig,
        seed: u64,
        (w, s): (usize, usize),
    ) -> Result<Scene> {
        let sides = if kind == SequenceKind::Both { vec![Side::Right, Side::Left] } else { vec![Side::Right] };
        let models = sides
            .iter()
            .map(|&s| Ok((s, HandModel::load_with(&capture.subject, s, capture.atlas)?)))
            .collect::<Result<Vec<_>>>()?;
        let templates =
            models.iter().map(|(_, m)| Ok(rh_infer::frame::hand_template(m, w, s)?)).collect::<Result<Vec<_>>>()?;
        // Every 7th frame of the motion: distinct poses, still plausible.
        let frames: Vec<rh_hand::Frame> = rh_hand::sequence(kind, 7 * count, seed).into_iter().step_by(7).collect();
        // Frame i is seen by ring camera i mod N, framed on its posed hands as the capture does.
        let mut scene = Scene { models, templates, frames, cameras: vec![] };
        for i in 0..scene.frames.len() {
            let points: Vec<glam::Vec3> = scene.pose(i)?.meshes.into_iter().flat_map(|m| m.positions).collect();
            let ring = framed_rig(capture.cameras, capture.camera_distance, capture.framing_margin, &points, 1.0)?;
            scene.cameras.push(ring[i % ring.len()].camera(capture.width, capture.height)?);
        }
        Ok(scene)
    }

    /// The templates of a posed frame's hands, in order.
    fn templates(&self, posed: &Posed) -> Result<Vec<&HandTemplate>> {
        posed
            .roots
            .iter()
            .map(|(side, _)| {
                let i = self.models.iter().position(|(s, _)| s == side).context("no hand model for this side")?;
                Ok(&self.templates[i])
            })
            .collect()
    }

    fn hands(&self) -> usize {
        self.models.len()
    }

    fn camera(&self, i: usize) -> &Camera {
        &self.cameras[i % self.cameras.len()]
    }

    fn pose(&self, i: usize) -> Result<Posed> {
        let f = &self.frames[i % self.frames.len()];
        // Scene::new loads a model for every side its sequence kind shows.
        let models = f
            .hands
            .iter()
            .map(|h| Ok(&self.models.iter().find(|(s, _)| *s == h.side).context("no hand model for this side")?.1))
            .collect::<Result<Vec<&HandModel>>>()?;
        // Two hands are posed side by side, as the viewer poses them.
        let meshes = f.hands.par_iter().zip(models).map(|(h, m)| m.pose(&h.pose, &h.root)).collect();
        Ok(Posed {
            meshes,
            thetas: f.hands.iter().map(|h| h.pose.theta.to_vec()).collect(),
            roots: f.hands.iter().map(|h| (h.side, h.root.rotation)).collect(),
        })
    }
}

/// One frame through the one inference path: the stage times of [`STAGES`] (seconds) and the
/// wall time of the whole frame.
fn time_frame(net: &Net, rt: &Runtime, scene: &Scene, i: usize, map: &EnvMap) -> Result<([f64; 10], f64)> {
    let start = Instant::now();
    let posed = scene.pose(i)?;
    let pose = start.elapsed();
    let t0 = Instant::now();
    let templates = scene.templates(&posed)?;
    let frame = HandsFrame::new(posed.meshes, &posed.thetas, posed.roots, &templates, &net.cfg, rt.device)?;
    let grid = t0.elapsed();
    let mut t = InferTimes::default();
    let r = Renderer { model: &net.model, rt, cfg: &net.cfg };
    let (img, _alpha) = r.render(&frame, scene.camera(i), &Lighting::Env(map), &mut t)?;
    sync(&img);
    let total = start.elapsed().as_secs_f64();
    let stages = [pose, grid, t.joint, t.uv_points, t.visibility, t.shadows, t.features, t.network, t.plan, t.march];
    Ok((stages.map(|d| d.as_secs_f64()), total))
}

/// Per-stage medians (ms) of `stages` (index into the frame's times, JSON key) and the median
/// total, as a JSON object `{key: ms, .., "total_ms", "frames"}`.
fn summary(stages: &[(usize, &str)], runs: &[([f64; 10], f64)]) -> Map<String, Value> {
    let mut m = Map::new();
    for &(k, key) in stages {
        m.insert(key.to_string(), json!(median(&runs.iter().map(|r| r.0[k]).collect::<Vec<_>>()) * 1e3));
    }
    m.insert("total_ms".into(), json!(median(&runs.iter().map(|r| r.1).collect::<Vec<_>>()) * 1e3));
    m.insert("frames".into(), json!(runs.len()));
    m
}

/// The teacher's and DRAM's keys: every stage under its own name.
fn renderer_keys() -> Vec<(usize, &'static str)> {
    STAGES.iter().enumerate().map(|(i, s)| (i, s.0)).collect()
}

fn ms(m: &Map<String, Value>, key: &str) -> f64 {
    m.get(key).and_then(Value::as_f64).unwrap_or(f64::NAN)
}

/// Median decoder time (ms) on the first frame's inputs as `Student::forward_raw` lays them out
/// (the concatenation of the lighting features with the joint feature, channels-last on a CPU),
/// in NCHW, and with the weight norm recomputed per call, alternating, `reps` each; and that
/// concatenation (the decoder's input).
fn decoder_what_if(
    s: &Student,
    cfg: &TrainConfig,
    rt: &Runtime,
    scene: &Scene,
    lights: &[DirectionalLight],
    reps: usize,
) -> Result<(Map<String, Value>, Tensor)> {
    let _guard = tch::no_grad_guard();
    let posed = scene.pose(0)?;
    let templates = scene.templates(&posed)?;
    let frame = HandsFrame::new(posed.meshes, &posed.thetas, posed.roots, &templates, cfg, rt.device)?;
    let inputs = StudentInputs::new(&frame, cfg.env.as_ref().map_or(s.uv as usize, |e| e.uv))?;
    let features = inputs.features(scene.camera(0).origin(), lights, &inputs.visibility(lights), rt.device)?;
    let hands = frame.theta.size()[0];
    let x = rt.layout(&split_hands(&features, hands).to_kind(rt.kind));
    // The concatenation as `Student::decode` makes it.
    let j = rh_nets::layers::like(&s.joint.forward_theta(&frame.theta.to_kind(rt.kind)).to_kind(x.kind()), &x);
    let cat = Tensor::cat(&[x.shallow_clone(), j.shallow_clone()], 1);
    let (mut plain, mut composed, mut nchw, mut unfrozen) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let input = || Tensor::cat(&[x.shallow_clone(), j.shallow_clone()], 1);
    for _ in 0..reps.max(1) {
        let start = Instant::now();
        sync(&decode(&s.layers, &s.upsample_before, input()));
        plain.push(start.elapsed().as_secs_f64());
        let start = Instant::now();
        sync(&decode_composed(&s.layers, &s.upsample_before, input()));
        composed.push(start.elapsed().as_secs_f64());
        let start = Instant::now();
        sync(&decode(&s.layers, &s.upsample_before, input().contiguous()));
        nchw.push(start.elapsed().as_secs_f64());
        let start = Instant::now();
        sync(&decode_reference(&s.layers, &s.upsample_before, input()));
        unfrozen.push(start.elapsed().as_secs_f64());
    }
    let mut m = Map::new();
    m.insert("concat_channels_last".into(), json!(rh_nets::layers::is_channels_last(&cat)));
    m.insert("as_model_ms".into(), json!(median(&plain) * 1e3));
    m.insert("composed_ms".into(), json!(median(&composed) * 1e3));
    m.insert("nchw_ms".into(), json!(median(&nchw) * 1e3));
    m.insert("frozen".into(), json!(s.layers.first().is_some_and(|c| c.is_frozen_for(&cat))));
    m.insert("unfrozen_ms".into(), json!(median(&unfrozen) * 1e3));
    Ok((m, cat))
}

/// The rays one frame's visibility stage traces: per texel of the first frame's hands, the lights
/// above its horizon (`n·ω > 0`); every frame of a case traces about as many.
fn visibility_rays(
    cfg: &TrainConfig,
    rt: &Runtime,
    scene: &Scene,
    lights: &[DirectionalLight],
    res: usize,
) -> Result<usize> {
    let posed = scene.pose(0)?;
    let templates = scene.templates(&posed)?;
    let frame = HandsFrame::new(posed.meshes, &posed.thetas, posed.roots, &templates, cfg, rt.device)?;
    let uv = StudentInputs::new(&frame, res)?.uv;
    Ok(uv.points.iter().flatten().map(|(_, n)| lights.iter().filter(|l| n.dot(l.direction) > 0.0).count()).sum())
}

/// Median primitive-grid build time (ms) of `reps` of the scene's frames with the default
/// [`GridConfig`] and with `cover_surface` / `interpolate_sdf` off (a diagnostic for where the
/// per-pose geometry time goes).
fn grid_what_if(scene: &Scene, (w, s): (usize, usize), reps: usize) -> Result<Map<String, Value>> {
    let d = GridConfig::default();
    let variants = [
        ("default_ms", d.clone()),
        ("no_cover_surface_ms", GridConfig { cover_surface: false, ..d.clone() }),
        ("no_interpolate_sdf_ms", GridConfig { interpolate_sdf: false, ..d.clone() }),
        ("neither_ms", GridConfig { cover_surface: false, interpolate_sdf: false, ..d.clone() }),
    ];
    let mut m = Map::new();
    for (key, gc) in variants {
        let mut t = Vec::new();
        for i in 0..reps.max(1) {
            let posed = scene.pose(i)?;
            let refs: Vec<&TriMesh> = posed.meshes.iter().collect();
            let start = Instant::now();
            std::hint::black_box(PrimitiveGrid::build(&refs, w, s, &gc)?);
            t.push(start.elapsed().as_secs_f64());
        }
        m.insert(key.into(), json!(median(&t) * 1e3));
    }
    Ok(m)
}

/// One case (one or two hands): the student's stages, DRAM's total.
struct Case {
    name: &'static str,
    hands: usize,
    student: Map<String, Value>,
    /// The same frames through a student with the other decoder ([`rh_nets::student::Decoder`]).
    other_decoder: Option<Map<String, Value>>,
    dram: Option<Map<String, Value>>,
    scene: Scene,
}

/// Runs the benchmark; prints the table, or returns the JSON object under `--json`.
fn bench(a: &Args, threads: usize) -> Result<Option<Value>> {
    let rt = Runtime::resolve(a.precision);
    let (student, preset) = match &a.run {
        Some(dir) => {
            let n = Net::load(dir)?;
            if n.cfg.method != Method::Student {
                bail!("--run {}: a {} run; bench relight times a student run", dir.display(), n.cfg.method.name());
            }
            let p = n.cfg.preset.clone();
            (n, p)
        }
        None => (Net::random(Method::Student, &a.preset, &rt)?, a.preset.clone()),
    };
    let Model::Student(s) = &student.model else { unreachable!("checked or built as a student above") };
    let env = match &student.cfg.env {
        Some(e) => e.clone(),
        None => EnvConfig::named(&preset, "".into(), "".into())?,
    };
    let (map, env_name) = crate::defaults::env_map(a.env.as_deref())?;
    let lights = map_lights(&map, env.rows, env.cols)?;
    let capture = CaptureConfig::preset(&preset)?;
    let seed = 7;
    let count = a.warmup + a.frames.max(a.teacher_frames + 1).max(a.dram_frames);
    let kinds: Vec<(&'static str, SequenceKind)> = match a.hands.as_str() {
        "1" => vec![("one_hand", SequenceKind::Right)],
        "2" => vec![("two_hands", SequenceKind::Both)],
        _ => vec![("one_hand", SequenceKind::Right), ("two_hands", SequenceKind::Both)],
    };
    // The teacher and DRAM at the same sizes, under the same lights and deep-shadow resolution.
    let teacher = if a.teacher_frames == 0 {
        None
    } else {
        let trained = a.run.as_ref().map(|_| env.teacher.clone()).filter(|t| t.join("config.toml").exists());
        let mut n = match trained {
            Some(t) => Net::load(&t)?,
            None => Net::random(Method::Teacher, &preset, &rt)?,
        };
        n.cfg.env = Some(env.clone());
        Some(n)
    };
    let dram = if a.dram_frames == 0 {
        None
    } else {
        let mut n = Net::random(Method::Dram, &preset, &rt)?;
        n.cfg.env = Some(env.clone());
        Some(n)
    };

    // A student with the other decoder (random weights, the same sizes and head), timed on the
    // same frames: the paper's where the default is the fast one, and the other way round.
    let other = match &student.cfg.env {
        Some(e) => {
            let mut cfg = student.cfg.clone();
            cfg.env = Some(EnvConfig { decoder: e.decoder.other(), ..e.clone() });
            Some(Net::random_with(cfg, &rt)?)
        }
        None => None,
    };
    let decoder_name = |n: &Net| n.cfg.env.as_ref().map_or("paper", |e| e.decoder.name());

    let mut cases = Vec::new();
    let mut decoder_variants = None;
    let mut twin = None;
    for (name, kind) in kinds {
        let scene = Scene::new(kind, count, &capture, seed, (student.cfg.w, student.cfg.s))?;
        tracing::info!("student, {name}: {} warm-up + {} frames", a.warmup, a.frames);
        let mut runs = Vec::new();
        for i in 0..a.warmup + a.frames {
            let (t, total) = time_frame(&student, &rt, &scene, i, &map)?;
            if i >= a.warmup {
                runs.push((t, total));
            }
        }
        if decoder_variants.is_none() {
            let (m, input) = decoder_what_if(s, &student.cfg, &rt, &scene, &lights, a.frames.min(5))?;
            decoder_variants = Some(m);
            if !a.no_twin {
                tracing::info!("PyTorch twin: decoder, U-Net forward and training step, GEMM");
                twin = Some(crate::cmd::twin::measure(s, &input, &preset, &rt, threads, a.frames.clamp(3, 9))?);
            }
        }
        let stages: Vec<(usize, &str)> = student_stages().iter().map(|&(i, k, _)| (i, k)).collect();
        let mut student_summary = summary(&stages, &runs);
        // The paper's scope: from θ and the posed mesh to the image, without the per-pose LBS
        // and primitive placement; the sum of the stage medians.
        let scope: f64 = stages[2..].iter().map(|(_, k)| ms(&student_summary, k)).sum();
        student_summary.insert("without_pose_grid_ms".into(), json!(scope));
        let dram_summary = match &dram {
            Some(d) => {
                tracing::info!("DRAM, {name}: 1 warm-up + {} frames", a.dram_frames);
                let mut runs = Vec::new();
                for i in 0..=a.dram_frames {
                    let r = time_frame(d, &rt, &scene, a.warmup + i, &map)?;
                    if i > 0 {
                        runs.push(r);
                    }
                }
                Some(summary(&renderer_keys(), &runs))
            }
            None => None,
        };
        let rays = visibility_rays(&student.cfg, &rt, &scene, &lights, env.uv)?;
        student_summary.insert("visibility_rays".into(), json!(rays));
        student_summary
            .insert("visibility_rays_per_s".into(), json!(rays as f64 / (ms(&student_summary, "visibility_ms") / 1e3)));
        student_summary.insert("decoder".into(), json!(decoder_name(&student)));
        let other_decoder = match &other {
            Some(o) => {
                tracing::info!("student with the {} decoder, {name}: 1 warm-up + {} frames", decoder_name(o), a.frames);
                let mut runs = Vec::new();
                // One untimed frame, then the frames the default student was timed on.
                time_frame(o, &rt, &scene, 0, &map)?;
                for i in a.warmup..a.warmup + a.frames {
                    runs.push(time_frame(o, &rt, &scene, i, &map)?);
                }
                let mut m = summary(&stages, &runs);
                m.insert("decoder".into(), json!(decoder_name(o)));
                Some(m)
            }
            None => None,
        };
        cases.push(Case {
            name,
            hands: scene.hands(),
            student: student_summary,
            other_decoder,
            dram: dram_summary,
            scene,
        });
    }
    // The decoder's rate inside the frame (the first case's, whose first frame gave the twin its
    // input): there it follows the joint encoder with libgomp's team awake, where the twin times
    // each call after an idle pause (the team asleep), as PyTorch's.
    if let Some(Value::Object(t)) = &mut twin {
        let in_frame = ms(&cases[0].student, "decoder_ms");
        let gflop = t.get("decoder_gflop").and_then(Value::as_f64).unwrap_or(f64::NAN);
        let gemm = t.get("rhands").and_then(|r| r.get("gemm_gflops")).and_then(Value::as_f64).unwrap_or(f64::NAN);
        let rate = gflop / (in_frame * 1e-3);
        t.insert("frame_case".into(), json!(cases[0].name));
        t.insert("frame_decoder_ms".into(), json!(in_frame));
        t.insert("frame_decoder_gflops".into(), json!(rate));
        t.insert("frame_decoder_gflops_over_gemm".into(), json!(rate / gemm));
    }
    // The teacher on the first case's frames (one hand unless --hands 2).
    let teacher_summary = match &teacher {
        Some(t) => {
            let c = &cases[0];
            tracing::info!("teacher, {}: 1 warm-up + {} frames ({} lights)", c.name, a.teacher_frames, lights.len());
            let mut runs = Vec::new();
            for i in 0..=a.teacher_frames {
                let r = time_frame(t, &rt, &c.scene, a.warmup + i, &map)?;
                if i > 0 {
                    runs.push(r);
                }
            }
            Some(summary(&renderer_keys(), &runs))
        }
        None => None,
    };
    // What-if: the grid build without its two costliest refinements (not used by the frames).
    let grid_variants = grid_what_if(&cases[0].scene, (student.cfg.w, student.cfg.s), a.frames.min(3))?;
    let speedup = teacher_summary.as_ref().map(|t| ms(t, "total_ms") / ms(&cases[0].student, "total_ms"));

    let (cpu, cores) = crate::cmd::info::machine();
    let load = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(String::from))
        .unwrap_or_else(|| "?".into());
    let precision = match rt.kind {
        Kind::BFloat16 => "bf16",
        _ => "fp32",
    };
    let device = match rt.device {
        Device::Cpu => "cpu".to_string(),
        d => format!("{d:?}").to_lowercase(),
    };
    let image = (capture.width, capture.height);
    let omp = rh_core::openmp::wait_settings();
    let cfg = &student.cfg;
    if a.json {
        let mut o = Map::new();
        o.insert("preset".into(), json!(preset));
        o.insert("precision".into(), json!(precision));
        o.insert("device".into(), json!(device));
        o.insert(
            "machine".into(),
            json!({"cpu": cpu, "vector_units": rh_nets::device::cpu_vector_units(), "cores": cores, "threads": threads, "load_average": load, "openmp_wait": omp}),
        );
        o.insert("weights".into(), json!(student.weights));
        o.insert("env".into(), json!(env_name));
        o.insert("lights".into(), json!(lights.len()));
        o.insert("image".into(), json!([image.0, image.1]));
        o.insert("student_uv".into(), json!(env.uv));
        o.insert("slab".into(), json!(cfg.slab()));
        for c in &cases {
            let mut m = c.student.clone();
            m.insert("target_ms".into(), json!(TARGET_MS * c.hands as f64));
            m.insert("meets_target".into(), json!(ms(&c.student, "total_ms") <= TARGET_MS * c.hands as f64));
            o.insert(c.name.into(), Value::Object(m));
            if let Some(m) = &c.other_decoder {
                let key = format!("{}_{}_decoder", c.name, m["decoder"].as_str().unwrap_or("other"));
                o.insert(key, Value::Object(m.clone()));
            }
            if let Some(d) = &c.dram {
                o.insert(format!("dram_{}", c.name), Value::Object(d.clone()));
            }
        }
        if let Some(t) = &teacher_summary {
            let mut m = t.clone();
            m.insert("hands".into(), json!(cases[0].name));
            m.insert("weights".into(), json!(teacher.as_ref().map(|t| t.weights.clone())));
            o.insert("teacher".into(), Value::Object(m));
        }
        o.insert("grid_variants".into(), Value::Object(grid_variants));
        o.insert("decoder_variants".into(), json!(decoder_variants));
        o.insert("twin".into(), json!(twin));
        o.insert("speedup".into(), json!(speedup));
        return Ok(Some(Value::Object(o)));
    }

    println!(
        "machine: {cpu}, {cores} logical cores; libtorch + rayon threads: {threads}; {omp}; load average {load} (other jobs make these upper bounds)"
    );
    println!(
        "preset: {preset} (w {}, S {}, slab {}², student UV {}², image {}×{}); {device}, {precision}; {} decoder; weights: {} (timings do not depend on them)",
        cfg.w,
        cfg.s,
        cfg.slab(),
        env.uv,
        image.0,
        image.1,
        decoder_name(&student),
        student.weights
    );
    println!(
        "env: {} → {}×{} = {} lights; median of {} frames ({} warm-up), a new pose and camera each frame",
        env_name,
        env.rows,
        env.cols,
        lights.len(),
        a.frames,
        a.warmup
    );
    println!();
    let mut head = "| stage |".to_string();
    let mut rule = "| --- |".to_string();
    for c in &cases {
        head += &format!(" {} ms | share |", c.name.replace('_', " "));
        rule += " ---: | ---: |";
    }
    println!("{head}\n{rule}");
    let row = |label: &str, f: &dyn Fn(&Case) -> f64| {
        let mut r = format!("| {label} |");
        for c in &cases {
            let v = f(c);
            r += &format!(" {v:.2} | {:.0}% |", 100.0 * v / ms(&c.student, "total_ms"));
        }
        println!("{r}");
    };
    for (_, key, label) in student_stages() {
        let label = if key == "visibility_ms" { format!("{label} ({} lights)", lights.len()) } else { label.into() };
        row(&label, &|c| ms(&c.student, key));
        if key == "visibility_ms" {
            let mut r = "| visibility: rays traced (M rays/s) |".to_string();
            for c in &cases {
                r += &format!(
                    " {} | ({:.1}) |",
                    c.student["visibility_rays"],
                    ms(&c.student, "visibility_rays_per_s") / 1e6
                );
            }
            println!("{r}");
        }
    }
    row("sum of stages without pose and grid (the paper's scope)", &|c| ms(&c.student, "without_pose_grid_ms"));
    row("median total − Σ stage medians", &|c| {
        ms(&c.student, "total_ms") - student_stages().iter().map(|(_, k, _)| ms(&c.student, k)).sum::<f64>()
    });
    row("**total, end to end (wall time)**", &|c| ms(&c.student, "total_ms"));
    let mut r = "| fps |".to_string();
    for c in &cases {
        r += &format!(" {:.1} | |", 1e3 / ms(&c.student, "total_ms"));
    }
    println!("{r}");
    if let Some(o) = &other {
        let name = decoder_name(o);
        for (label, key) in [("texture decoding", "decoder_ms"), ("end to end", "total_ms")] {
            let mut r = format!("| {label}, {name} decoder instead (same frames) |");
            for c in &cases {
                match &c.other_decoder {
                    Some(m) => r += &format!(" {:.2} | |", ms(m, key)),
                    None => r += " – | |",
                }
            }
            println!("{r}");
        }
    }
    if cases.iter().any(|c| c.dram.is_some()) {
        let mut r = "| DRAM end to end (same frames) |".to_string();
        for c in &cases {
            match &c.dram {
                Some(d) => r += &format!(" {:.2} | ({} frames) |", ms(d, "total_ms"), a.dram_frames),
                None => r += " – | |",
            }
        }
        println!("{r}");
    }
    println!();
    let g = |k: &str| ms(&grid_variants, k);
    println!(
        "primitive grid build, {} (what-if, median of {}): default {:.0} ms; cover_surface off {:.0} ms; interpolate_sdf off {:.0} ms; both off {:.0} ms",
        cases[0].name.replace('_', " "),
        a.frames.min(3),
        g("default_ms"),
        g("no_cover_surface_ms"),
        g("no_interpolate_sdf_ms"),
        g("neither_ms")
    );
    if let Some(d) = &decoder_variants {
        println!(
            "texture decoding, {} (what-if, same inputs, alternating): as Student::forward_raw (channels-last: {}, frozen weights: {}) {:.1} ms; bias, activation and ×2 as separate operators {:.1} ms; in NCHW {:.1} ms; weights normalised per call (unfrozen) {:.1} ms",
            cases[0].name.replace('_', " "),
            d["concat_channels_last"],
            d["frozen"],
            ms(d, "as_model_ms"),
            ms(d, "composed_ms"),
            ms(d, "nchw_ms"),
            ms(d, "unfrozen_ms")
        );
    }
    if let Some(t) = &twin {
        print_twin(t);
    }
    println!();
    if let (Some(t), Some(sp)) = (&teacher_summary, speedup) {
        println!(
            "teacher ({}, {} lights, deep shadows {}², chunks of {}; {}; median of {}), {}:",
            cases[0].name.replace('_', " "),
            lights.iter().filter(|l| l.irradiance.max_element() > 0.0).count(),
            env.shadow_resolution,
            env.light_chunk,
            teacher.as_ref().map(|t| t.weights.as_str()).unwrap_or("?"),
            a.teacher_frames,
            device
        );
        println!("| teacher stage | ms | share |\n| --- | ---: | ---: |");
        let total = ms(t, "total_ms");
        for (key, label) in [
            ("pose_ms", "pose (LBS)"),
            ("grid_ms", "primitives (grid)"),
            ("shadows_ms", "deep shadow maps"),
            ("features_ms", "per-light features"),
            ("network_ms", "U-Net (all lights)"),
            ("plan_ms", "render plan build"),
            ("march_ms", "plan apply"),
        ] {
            println!("| {label} | {:.1} | {:.0}% |", ms(t, key), 100.0 * ms(t, key) / total);
        }
        println!("| **total** | {total:.1} | |");
        println!(
            "speedup, student vs teacher ({}): {sp:.0}× ({:.1} ms vs {total:.0} ms)",
            cases[0].name.replace('_', " "),
            ms(&cases[0].student, "total_ms")
        );
    }
    for c in &cases {
        let target = TARGET_MS * c.hands as f64;
        let total = ms(&c.student, "total_ms");
        let verdict = if total <= target { "met" } else { "MISSED" };
        let note = if preset == "cpu" { "" } else { " (the target is defined at the cpu preset)" };
        println!(
            "target, {}: ≤ {target:.0} ms end to end{note}: {verdict} ({total:.1} ms, {:.1} fps)",
            c.name.replace('_', " "),
            1e3 / total
        );
    }
    Ok(None)
}

/// The PyTorch twin's table (see [`crate::cmd::twin`]).
fn print_twin(t: &Value) {
    if let Some(why) = t["skipped"].as_str() {
        println!("\nPyTorch twin: skipped ({why})");
        return;
    }
    let f = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
    println!(
        "\nPyTorch twin (torch {}, {}, {} threads, median of {}; same weights, inputs and layouts; outputs agree to a relative {:.1e} / {:.1e}):",
        t["pytorch"]["torch"].as_str().unwrap_or("?"),
        t["precision"].as_str().unwrap_or("?"),
        t["threads"],
        t["reps"],
        f(&t["pytorch"]["decoder_rel_diff"]),
        f(&t["pytorch"]["unet_rel_diff"]),
    );
    println!("| network | rhands ms | PyTorch ms | rhands ÷ PyTorch |");
    println!("| --- | ---: | ---: | ---: |");
    for (label, key) in [
        ("student decoder forward", "decoder_ms"),
        ("student decoder training step", "decoder_step_ms"),
        ("U-Net forward (teacher, GGX)", "unet_forward_ms"),
        ("U-Net training step", "unet_step_ms"),
        ("GEMM 2048² (same precision)", "gemm_ms"),
    ] {
        let (r, p) = (f(&t["rhands"][key]), f(&t["pytorch"][key]));
        println!("| {label} | {r:.1} | {p:.1} | {:.2} |", r / p);
    }
    println!(
        "decoder: {:.2} GFLOP per frame at {:.0} GFLOP/s = {:.2} of the same-precision GEMM's {:.0} GFLOP/s",
        f(&t["decoder_gflop"]),
        f(&t["decoder_gflops"]),
        f(&t["decoder_gflops_over_gemm"]),
        f(&t["rhands"]["gemm_gflops"])
    );
    if t.get("frame_decoder_ms").is_some() {
        println!(
            "decoder in the frame ({}, median texture decoding, libgomp's team awake): {:.2} ms, {:.0} GFLOP/s = {:.2} of the GEMM's",
            t["frame_case"].as_str().unwrap_or("?").replace('_', " "),
            f(&t["frame_decoder_ms"]),
            f(&t["frame_decoder_gflops"]),
            f(&t["frame_decoder_gflops_over_gemm"])
        );
    }
}
