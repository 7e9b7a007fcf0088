//! Evaluation under held-out environment maps against the **true** ground truth
//! (`docs/ARCHITECTURE.md`, "Evaluation protocol"): the light stage renders the same posed meshes under the map's fine ground-truth light
//! set (`EnvMap::ground_truth_lights`, 1024 lights by default, with subsurface scattering and
//! ray-traced shadows), independent of every model; the student, DRAM, the teacher (sum of its
//! OLATs over the map's `rows × cols` lights) and GGX render the same frames, cameras and maps.
//!
//! - **Items**: held-out frames of every sequence × `draws` held-out map draws (held-out maps of
//!   [`crate::envset`], rotations from their own seed) × `cameras_per_draw` cameras per (frame,
//!   draw), cycling through the capture's cameras.
//! - **Metrics**: both images tone-mapped with `rh_core::tonemap` at the draw's exposure
//!   (`envset::exposure`: a white Lambertian surface under a uniform map of the same power → ½),
//!   MSE and SSIM (rh_core::metrics) within the ground truth's mask (coverage > 0.5); means per
//!   method and sequence; MSE × 10⁻³.
//! - **Noise floor**: the ground truth (2× the capture's training spp by default) of each
//!   sequence's first item against a render with 4× its samples at other positions, scored the
//!   same way: the row "noise floor (ground truth N spp vs 4N spp)", what a perfect model scores.
//! - **Outputs** under `EVAL/env/`: `metrics.json`, `table.md`, the PNGs
//!   `images/<seq>/<frame>_<cam>_<map>_r<deg>_{pred_<method>,gt,mask}.png`, the ground truth as
//!   linear EXR under `gt/` with its binary mask (reused by later runs of the same evaluation,
//!   which therefore score exactly as the first did; the file name carries a hash of the camera,
//!   light count, spp and seed), and the grid
//!   `grids/env.png` (one row per map draw: the map's thumbnail, then for two frames the ground
//!   truth followed by each method in the order of `--run`), described in `grids/README.md`.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

use rh_core::{GrayImage, RgbImage, io, metrics, tonemap};
use rh_light::Light;
use rh_stage::{Capture, LitScene};

use rh_infer::env::{exposure, map_lights};
use rh_infer::renderer::tensor_image;
use rh_infer::{HandsFrame, InferTimes, Lighting, LoadedRun, Renderer, load_run};
use rh_train::envset::{EnvSet, EnvSplit};
use rh_train::sample::SampleSource;
use rh_train::{Result, TrainError};

use crate::figure;
use crate::olat_eval::{EvalReport, SeqMetrics, table};

/// What to evaluate.
#[derive(Clone, Debug)]
pub struct EnvEvalOptions {
    /// Held-out map draws (default: one per held-out map).
    pub draws: usize,
    pub cameras_per_draw: usize,
    /// Size of the ground truth's light set.
    pub gt_lights: usize,
    /// Ground-truth samples per pixel (default: twice the capture's training spp, 8 at cpu).
    pub spp: Option<u32>,
    pub seed: u64,
    /// Every map of the folder is held out (a folder that trained none of the runs), not only
    /// every third ([`EnvSet::every_map_held_out`]).
    pub all_maps: bool,
}

impl Default for EnvEvalOptions {
    fn default() -> EnvEvalOptions {
        EnvEvalOptions { draws: 3, cameras_per_draw: 2, gt_lights: 1024, spp: None, seed: 0, all_maps: false }
    }
}

/// Seed offset of the noise-floor render (other sample positions than the ground truth's).
const NOISE_SEED: u64 = 0x4E01_5E00_F100_0002;

/// 64-bit FNV-1a over 64-bit words.
struct Fnv(u64);

impl Default for Fnv {
    fn default() -> Fnv {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv {
    fn add(&mut self, v: u64) {
        for b in v.to_le_bytes() {
            self.0 = (self.0 ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

/// The pixels that count: coverage > 0.5, as 0/1.
fn inside_mask(coverage: &GrayImage) -> Result<GrayImage> {
    let binary = coverage.data.iter().map(|&m| if m > 0.5 { 1.0 } else { 0.0 }).collect();
    Ok(GrayImage::from_data(coverage.width, coverage.height, binary)?)
}

fn mkdir(p: &Path) -> Result<()> {
    std::fs::create_dir_all(p).map_err(|source| TrainError::Io { path: p.to_path_buf(), source })
}

/// Evaluates `runs` under held-out maps of `envmaps_dir` on the capture's held-out frames,
/// writing into `out/env`; `progress(n)` counts (item, method) renders.
pub fn evaluate_env(
    runs: &[PathBuf],
    capture_dir: &Path,
    envmaps_dir: &Path,
    out: &Path,
    opts: &EnvEvalOptions,
    progress: &dyn Fn(u64),
) -> Result<EvalReport> {
    let capture = Capture::open(capture_dir)?;
    let envs = EnvSet::open(envmaps_dir)?;
    let envs = if opts.all_maps { envs.every_map_held_out() } else { envs };
    let draws = envs.draws(EnvSplit::Test, opts.draws, opts.seed ^ 0xE7A1)?;
    let loaded: Vec<LoadedRun> = runs.iter().map(|r| Ok(load_run(r)?)).collect::<Result<_>>()?;
    crate::olat_eval::check_atlas(runs, &loaded, &capture)?;
    // What each run is called in the tables, file names and figures.
    let labels: Vec<String> = loaded.iter().map(|r| r.cfg.label()).collect();
    let mut seen = std::collections::HashSet::new();
    for label in &labels {
        if !seen.insert(label) {
            return Err(TrainError::invalid("--run", format!("two runs train {label}")));
        }
    }
    let root = out.join("env");
    let (images, gt_dir, grid_dir) = (root.join("images"), root.join("gt"), root.join("grids"));
    let cams = capture.camera_count();
    let per = opts.cameras_per_draw.clamp(1, cams);
    let spp = opts.spp.unwrap_or(2 * capture.info.samples_per_pixel).clamp(1, 1024);
    let floor_name = crate::olat_eval::noise_floor_name(spp, 4 * spp);
    let mut floor_sums: BTreeMap<String, (f64, f64, usize)> = BTreeMap::new();
    let mut groups = Vec::new();
    let mut next = 0;
    for (si, seq) in capture.frames.sequences.iter().enumerate() {
        for &frame in capture.splits.test_frames.get(&seq.name).map(|v| v.as_slice()).unwrap_or(&[]) {
            for d in 0..draws.len() {
                groups.push((si, frame, d, (0..per).map(|j| (next + j) % cams).collect::<Vec<_>>()));
                next += per;
            }
        }
    }
    if groups.is_empty() {
        return Err(TrainError::config(capture.layout.splits(), "no held-out frames"));
    }
    let mut report = EvalReport {
        protocol: format!(
            "held-out frames × {} held-out environment-map draws ({}) × {per} cameras per (frame, draw); ground truth: \
             the light stage under {} lights of the map (subsurface scattering, ray-traced shadows), {spp} spp; \
             tone map rh_core::tonemap at the draw's exposure 2π / lum(Σ E) for every method; MSE and SSIM \
             (rh_core::metrics: 11×11 Gaussian σ 1.5, K1 0.01, K2 0.03, data range 1) within the ground truth's \
             mask (coverage > 0.5); mean over images; MSE × 10³",
            draws.len(),
            draws.iter().map(|d| format!("{} at {:.0}°", d.name, d.rotation_deg)).collect::<Vec<_>>().join(", "),
            opts.gt_lights
        ),
        methods: BTreeMap::new(),
        runs: BTreeMap::new(),
        floors: BTreeMap::new(),
        regions: BTreeMap::new(),
        chroma: BTreeMap::new(),
    };
    for (r, label) in loaded.iter().zip(&labels) {
        report.runs.insert(label.clone(), (r.dir.display().to_string(), r.step));
    }
    let mut sources: Vec<SampleSource> = loaded
        .iter()
        .map(|r| SampleSource::for_config(capture.clone(), &r.cfg, 1, 0, r.rt.device))
        .collect::<Result<_>>()?;
    let mut sums: BTreeMap<(String, String), (f64, f64, usize, f64)> = BTreeMap::new();
    let mut grid_rows: HashMap<usize, Vec<RgbImage>> = HashMap::new();
    let mut grid_frames: HashMap<usize, usize> = HashMap::new();
    let mut grid_names: HashMap<usize, Vec<String>> = HashMap::new();
    for (seq, frame, d, cam_list) in groups {
        let draw = &draws[d];
        let map = envs.map(draw)?;
        let seq_name = capture.frames.sequences[seq].name.clone();
        let frame_name = capture.frames.sequences[seq].frames[frame].name.clone();
        let stem_of = |cam: usize| {
            format!(
                "{frame_name}_{}_{}_r{:03.0}",
                capture.calibration.cameras[cam].name,
                draw.name.trim_end_matches(".hdr").trim_end_matches(".exr"),
                draw.rotation_deg
            )
        };
        // The cache name also carries what the ground truth depends on besides the frame and the
        // draw: the camera, the light count, spp and seed (another capture's or setting's ground
        // truth is never reused).
        let cached_stem = |cam: usize| {
            let c = capture.camera(seq, frame, cam);
            let mut h = Fnv::default();
            c.k().iter().flatten().chain(c.world_to_camera().iter().flatten()).for_each(|v| h.add(v.to_bits() as u64));
            [opts.gt_lights as u64, spp as u64, opts.seed, c.width as u64, c.height as u64]
                .iter()
                .for_each(|v| h.add(*v));
            format!("{}_{:016x}", stem_of(cam), h.0)
        };
        let model_lights = map_lights(&map, 16, 32)?;
        let exposure = exposure(&model_lights);
        // Ground truth (cached as EXR) and its mask, binarised before it is cached: an 8-bit
        // coverage PNG cannot tell 0.5 from just above it, so a cached coverage mask would admit
        // the half-covered silhouette pixels a fresh one excludes.
        let mut gts = Vec::new();
        let paths: Vec<(PathBuf, PathBuf)> = cam_list
            .iter()
            .map(|&cam| {
                let dir = gt_dir.join(&seq_name);
                (dir.join(format!("{}.exr", cached_stem(cam))), dir.join(format!("{}_inside.png", cached_stem(cam))))
            })
            .collect();
        let cached: Vec<Option<(RgbImage, GrayImage)>> = paths
            .iter()
            .map(|(gp, mp)| match (io::read_rgb(gp), io::read_gray(mp)) {
                (Ok(i), Ok(m)) if i.width == capture.info.width && i.height == capture.info.height => Some((i, m)),
                _ => None,
            })
            .collect();
        // The noise floor: the first (frame, draw) of each sequence, its first camera, against a
        // render with 4× the samples at other positions (cached beside the ground truth).
        let floor_path = (!floor_sums.contains_key(&seq_name))
            .then(|| gt_dir.join(&seq_name).join(format!("{}_noise.json", cached_stem(cam_list[0]))));
        let floor_cached: Option<(f64, f64)> = floor_path
            .as_ref()
            .and_then(|np| std::fs::read_to_string(np).ok())
            .and_then(|t| serde_json::from_str(&t).ok());
        // The light stage's scene for this (frame, draw), prepared once (shadow rays and
        // scattering at the points) for every camera that needs it.
        let geom = if cached.iter().any(Option::is_none) || (floor_path.is_some() && floor_cached.is_none()) {
            Some(capture.frame_geometry(seq, frame)?)
        } else {
            None
        };
        let gt_lights: Vec<Light> = match geom {
            Some(_) => map.ground_truth_lights(opts.gt_lights).into_iter().map(Light::Directional).collect(),
            None => Vec::new(),
        };
        let scene = geom.as_ref().map(|g| LitScene::prepare(g, &gt_lights));
        let scene_or_err = || scene.as_ref().ok_or_else(|| TrainError::invalid("ground truth", "no scene"));
        for ((&cam, (gp, mp)), cached) in cam_list.iter().zip(&paths).zip(cached) {
            // Ground truth (cached as EXR) and its mask, binarised before it is cached: an 8-bit
            // coverage PNG cannot tell 0.5 from just above it, so a cached coverage mask would
            // admit the half-covered silhouette pixels a fresh one excludes.
            let (img, mask) = match cached {
                Some(x) => x,
                None => {
                    let r = scene_or_err()?.render(capture.camera(seq, frame, cam), spp, opts.seed);
                    let inside = inside_mask(&r.mask)?;
                    mkdir(&gt_dir.join(&seq_name))?;
                    io::write_rgb(gp, &r.image)?;
                    io::write_gray_png(mp, &inside)?;
                    (r.image, inside)
                }
            };
            let mask = inside_mask(&mask)?;
            if let (true, Some(np)) = (cam == cam_list[0], &floor_path) {
                let (mse, ssim) = match floor_cached {
                    Some(x) => x,
                    None => {
                        let r =
                            scene_or_err()?.render(capture.camera(seq, frame, cam), 4 * spp, opts.seed ^ NOISE_SEED);
                        let (a, b) = (tonemap::tonemap(&img, exposure), tonemap::tonemap(&r.image, exposure));
                        let x = (metrics::mse(&a, &b, Some(&mask))?, metrics::ssim(&a, &b, Some(&mask))?);
                        let text =
                            serde_json::to_string(&x).map_err(|e| TrainError::invalid("noise", e.to_string()))?;
                        io::write_atomic(np, text.as_bytes())?;
                        x
                    }
                };
                floor_sums.insert(seq_name.clone(), (mse, ssim, 1));
            }
            gts.push((tonemap::tonemap(&img, exposure), mask));
        }
        let dir = images.join(&seq_name);
        mkdir(&dir)?;
        for (ci, &cam) in cam_list.iter().enumerate() {
            io::write_png_display(&dir.join(format!("{}_gt.png", stem_of(cam))), &gts[ci].0, 8)?;
            io::write_gray_png(&dir.join(format!("{}_mask.png", stem_of(cam))), &gts[ci].1)?;
        }
        let in_grid = grid_frames.entry(d).or_insert(0);
        let add_to_grid = *in_grid < 2;
        if add_to_grid {
            *in_grid += 1;
            grid_names.entry(d).or_default().push(format!("{seq_name} {frame_name}"));
            let row = grid_rows.entry(d).or_default();
            if row.is_empty() {
                let h = capture.info.height / 2;
                row.push(figure::env_thumbnail(&map, h.max(8), exposure));
            }
            row.push(gts[0].0.clone());
        }
        for ((run, source), name) in loaded.iter().zip(sources.iter_mut()).zip(&labels) {
            let frame_hands: HandsFrame = source.hands_frame(seq, frame, &run.cfg)?;
            let renderer = Renderer { model: &run.model, rt: &run.rt, cfg: &run.cfg };
            let cameras: Vec<_> = cam_list.iter().map(|&cam| *capture.camera(seq, frame, cam)).collect();
            let t0 = Instant::now();
            let mut times = InferTimes::default();
            let rendered = renderer.render_cameras(&frame_hands, &cameras, &Lighting::Env(&map), &mut times)?;
            // The teacher shares its deep shadows among the cameras: each image gets an equal share.
            let seconds = t0.elapsed().as_secs_f64() / cameras.len() as f64;
            for (ci, (&cam, (img, _))) in cam_list.iter().zip(&rendered).enumerate() {
                let pred = tonemap::tonemap(&tensor_image(img)?, exposure);
                io::write_png_display(&dir.join(format!("{}_pred_{name}.png", stem_of(cam))), &pred, 8)?;
                let (gt, mask) = &gts[ci];
                let mse = metrics::mse(&pred, gt, Some(mask))?;
                let ssim = metrics::ssim(&pred, gt, Some(mask))?;
                let e = sums.entry((name.clone(), seq_name.clone())).or_insert((0.0, 0.0, 0, 0.0));
                *e = (e.0 + mse, e.1 + ssim, e.2 + 1, e.3 + seconds);
                if add_to_grid && ci == 0 {
                    grid_rows.entry(d).or_default().push(pred);
                }
                progress(1);
            }
        }
    }
    for ((method, seq), (mse, ssim, n, _)) in &sums {
        let m = SeqMetrics::new(mse / *n as f64 * 1e3, ssim / *n as f64, *n);
        report.methods.entry(method.clone()).or_default().insert(seq.clone(), m);
    }
    mkdir(&root)?;
    for (seq, (mse, ssim, n)) in floor_sums {
        let m = SeqMetrics::new(mse * 1e3, ssim, n);
        report.floors.entry(floor_name.clone()).or_default().insert(seq, m);
    }
    let json = serde_json::to_string_pretty(&report).map_err(|e| TrainError::invalid("metrics.json", e.to_string()))?;
    io::write_atomic(&root.join("metrics.json"), json.as_bytes())?;
    let mut text = table(&report);
    text.push_str("\nMean render time per image (s, this machine): ");
    let mut per_method: BTreeMap<&str, (f64, usize)> = BTreeMap::new();
    for ((method, _), (_, _, n, secs)) in &sums {
        let e = per_method.entry(method).or_insert((0.0, 0));
        *e = (e.0 + secs, e.1 + n);
    }
    let times: Vec<String> =
        per_method.iter().map(|(m, (s, n))| format!("{m} {:.3}", s / (*n).max(1) as f64)).collect();
    text.push_str(&times.join(", "));
    text.push('\n');
    io::write_atomic(&root.join("table.md"), text.as_bytes())?;
    mkdir(&grid_dir)?;
    let mut keys: Vec<usize> = grid_rows.keys().copied().collect();
    keys.sort();
    let order: Vec<&str> = labels.iter().map(String::as_str).collect();
    let rows: Vec<(String, Vec<RgbImage>)> = keys
        .iter()
        .map(|k| {
            let name = format!(
                "{} at {:.0}°: {}",
                draws[*k].name.trim_end_matches(".hdr").trim_end_matches(".exr"),
                draws[*k].rotation_deg,
                grid_names.get(k).map(|n| n.join(" | ")).unwrap_or_default()
            );
            (name, grid_rows[k].clone())
        })
        .collect();
    let shown = |m: &str| match m {
        "ggx" => "GGX".to_string(),
        "dram" => "DRAM".to_string(),
        "dram_fast" => "DRAM fast".to_string(),
        "student_fast" => "student fast".to_string(),
        m => m.to_string(),
    };
    let mut columns = vec!["map".to_string()];
    for _ in 0..2 {
        columns.push("GT".into());
        columns.extend(order.iter().map(|m| shown(m)));
    }
    // Small renders (the tiny preset) are enlarged so that a person can see them and their labels.
    let k = 96u32.div_ceil(capture.info.width.max(1)).max(1);
    let rows: Vec<(String, Vec<RgbImage>)> =
        rows.into_iter().map(|(n, r)| (n, r.iter().map(|t| figure::upscale(t, k)).collect())).collect();
    io::write_png_display(&grid_dir.join("env.png"), &figure::labelled(&columns, &rows, 2), 8)?;
    let readme = format!(
        "# env.png\n\nOne row per held-out map draw ({}). Columns: the map (lat-long, tone-mapped), then for each of two \
         held-out frames: ground truth, {}.\n",
        keys.iter()
            .map(|&k| format!("{} at {:.0}°", draws[k].name, draws[k].rotation_deg))
            .collect::<Vec<_>>()
            .join("; "),
        order.join(", ")
    );
    io::write_atomic(&grid_dir.join("README.md"), readme.as_bytes())?;
    Ok(report)
}
