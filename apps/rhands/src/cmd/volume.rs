//! `rhands volume render|shadow|export`: the scene of `rhands stage render` through the mixture of
//! volumetric primitives (rh-volume), for comparing the two renderers on identical scenes.
//!
//! Every object of the scene (hand, sphere, mesh with UVs) becomes one "hand" slab of the
//! primitive grid at the chosen preset (w, S); images use the scene's camera. `--bake albedo`
//! fills each voxel with the object's material albedo at the voxel's closest-surface UV (the
//! subject's skin texture for hands), the same quantity `render_unlit_albedo` shows for meshes.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use glam::Vec3;
use rh_core::Preset;
use rh_core::metrics::median;
use rh_core::{GrayImage, RgbImage, TriMesh, io};
use rh_light::Light;
use rh_stage::{Scene, SceneLight};
use rh_volume::march::Marcher;
use rh_volume::plan::DEFAULT_MIN_WEIGHT;
use rh_volume::{DeepShadow, GridConfig, PrimitiveGrid, RenderPlan, bake, export};

/// Render a scene through the volumetric primitives, visualise a deep shadow map, or export the
/// primitive boxes.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand)]
enum What {
    /// Bake a texture into the voxels and render it through the render plan.
    Render(RenderArgs),
    /// Visualise 1 − T (deep-shadow opacity) of the scene's first light.
    Shadow(ShadowArgs),
    /// Write the primitive boxes as a PLY mesh (8 corners, 6 quads per box).
    Export(ExportArgs),
}

/// Scene and scale shared by the subcommands.
#[derive(clap::Args)]
struct Common {
    /// Scene JSON, the format of `rhands stage render --scene`.
    #[arg(long)]
    scene: PathBuf,
    /// Scale preset: tiny, cpu or paper (primitives per side w, voxels per side S).
    #[arg(long, default_value = "cpu")]
    preset: String,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Bake {
    /// The object's material albedo at each voxel's UV.
    Albedo,
    /// The voxel's UV as colour (red = u, green = v), to inspect the atlas mapping.
    Uv,
}

#[derive(clap::Args)]
struct RenderArgs {
    #[command(flatten)]
    common: Common,
    /// What to bake into the voxels.
    #[arg(long, value_enum, default_value = "albedo")]
    bake: Bake,
    /// Output image (.png tone-mapped, .exr or .hdr linear).
    #[arg(long)]
    out: PathBuf,
    /// Optional alpha image (PNG) of the render plan.
    #[arg(long)]
    alpha: Option<PathBuf>,
}

#[derive(clap::Args)]
struct ShadowArgs {
    #[command(flatten)]
    common: Common,
    /// Output image. By default 1 − T rendered through the plan from the scene's camera (grey);
    /// with `--slab`, the slab's mean of 1 − T over depth (hands side by side, UV layout).
    #[arg(long)]
    out: PathBuf,
    /// Write the UV-space slab image instead of a render.
    #[arg(long)]
    slab: bool,
    /// Deep-shadow rays per side (default: the preset's image size).
    #[arg(long)]
    resolution: Option<usize>,
}

#[derive(clap::Args)]
struct ExportArgs {
    #[command(flatten)]
    common: Common,
    /// Output PLY.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    match args.what {
        What::Render(a) => render(a),
        What::Shadow(a) => shadow(a),
        What::Export(a) => export_boxes(a),
    }
}

/// The scene, its meshes and their primitive grid.
fn load(c: &Common) -> Result<(Scene, Preset, PrimitiveGrid)> {
    let preset = Preset::named(&c.preset)?;
    let scene = Scene::load(&c.scene)?; // its errors name the file
    if scene.objects.is_empty() {
        bail!("{}: the scene has no objects", c.scene.display());
    }
    let meshes: Vec<&TriMesh> = scene.objects.iter().map(|o| &o.mesh).collect();
    let grid = PrimitiveGrid::build(&meshes, preset.w, preset.s, &GridConfig::default())
        .with_context(|| format!("{}: building the primitives", c.scene.display()))?;
    tracing::info!(
        "{} objects, {} primitives of {}³ voxels (preset {})",
        meshes.len(),
        grid.len(),
        preset.s,
        preset.name
    );
    Ok((scene, preset, grid))
}

fn write_image(path: &Path, img: &RgbImage) -> Result<()> {
    io::write_rgb(path, img).with_context(|| format!("writing {}", path.display()))
}

fn render(a: RenderArgs) -> Result<()> {
    let (scene, _, grid) = load(&a.common)?;
    let slab = match a.bake {
        Bake::Albedo => bake::bake_rgb(&grid, |h, uv| scene.objects[h].material.albedo_at(uv)),
        Bake::Uv => bake::bake_rgb(&grid, |_, uv| Vec3::new(uv.x, uv.y, 0.0)),
    };
    let plan = RenderPlan::build(&Marcher::new(&grid), &scene.camera, DEFAULT_MIN_WEIGHT);
    let img = plan.apply(&slab)?;
    write_image(&a.out, &img)?;
    if let Some(p) = &a.alpha {
        io::write_gray_png(p, &plan.alpha_image()).with_context(|| format!("writing {}", p.display()))?;
    }
    let covered = plan.alpha.iter().filter(|x| **x > 0.5).count();
    println!(
        "wrote {} ({}×{}, {} pixels covered, {} plan weights)",
        a.out.display(),
        img.width,
        img.height,
        covered,
        plan.nnz()
    );
    Ok(())
}

fn first_light(scene: &Scene) -> Result<Light> {
    match scene.lights.first() {
        Some(SceneLight::Light(l)) => Ok(*l),
        Some(SceneLight::Env { .. }) => bail!(
            "{}: lights[0] is an environment map; the deep shadow needs a point or directional light",
            scene.path.display()
        ),
        None => bail!("{}: the scene has no lights", scene.path.display()),
    }
}

fn shadow(a: ShadowArgs) -> Result<()> {
    let (scene, preset, grid) = load(&a.common)?;
    let light = first_light(&scene)?;
    let marcher = Marcher::new(&grid);
    let ds = DeepShadow::compute(&marcher, &light, a.resolution.unwrap_or(preset.image))
        .with_context(|| format!("{}: deep shadow of lights[0]", scene.path.display()))?;
    let opacity: Vec<f32> = ds.transmittance.iter().map(|t| 1.0 - t).collect();
    let l = grid.layout;
    if a.slab {
        // Invalid slots are zero rather than "unreached".
        let mut masked = opacity.clone();
        for p in 0..l.primitive_slots() {
            if !grid.valid[p] {
                for v in (0..l.s.pow(3)).map(|i| l.voxel_index(p, i % l.s, (i / l.s) % l.s, i / (l.s * l.s))) {
                    masked[v] = 0.0;
                }
            }
        }
        let mean = bake::mean_over_depth(&l, &masked);
        let img = GrayImage::from_data(l.width() as u32, l.height() as u32, mean)?;
        io::write_gray_png(&a.out, &img).with_context(|| format!("writing {}", a.out.display()))?;
    } else {
        let mut slab = vec![0.0f32; l.rgb_len()];
        for (v, o) in opacity.iter().enumerate() {
            for c in 0..3 {
                slab[l.rgb_index(v, c)] = *o;
            }
        }
        let plan = RenderPlan::build(&marcher, &scene.camera, DEFAULT_MIN_WEIGHT);
        let img = plan.apply(&slab)?;
        let grey = GrayImage::from_data(img.width, img.height, img.data.iter().map(|p| p.x).collect())?;
        io::write_gray_png(&a.out, &grey).with_context(|| format!("writing {}", a.out.display()))?;
    }
    println!("wrote {} (1 − T of lights[0])", a.out.display());
    Ok(())
}

fn export_boxes(a: ExportArgs) -> Result<()> {
    let (_, _, grid) = load(&a.common)?;
    export::write_boxes_ply(&grid, &a.out).with_context(|| format!("writing {}", a.out.display()))?;
    println!("wrote {} ({} boxes)", a.out.display(), grid.len());
    Ok(())
}

/// `rhands bench volume`: the volume path at a preset on one posed procedural hand.
#[derive(clap::Args)]
pub struct BenchArgs {
    /// Worker threads (the target machine has 2 cores).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Repetitions; the median is reported.
    #[arg(long, default_value_t = 15)]
    repeats: usize,
    /// Scale preset (tiny, cpu, paper).
    #[arg(long, default_value = "cpu")]
    preset: String,
    /// Directional lights for the student UV features (an 8 × 16 grid of a sky map for 128).
    #[arg(long, default_value_t = 128)]
    lights: usize,
}

fn timed<T>(out: &mut Vec<f64>, f: impl FnOnce() -> T) -> T {
    let t = std::time::Instant::now();
    let r = f();
    out.push(t.elapsed().as_secs_f64());
    r
}

/// Runs the volume benchmark on a rayon pool of `--threads` threads.
pub fn bench(a: &BenchArgs) -> Result<()> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(a.threads.max(1)).build()?;
    pool.install(|| bench_inner(a))
}

fn bench_inner(a: &BenchArgs) -> Result<()> {
    use rh_core::Camera;
    use rh_hand::{HandModel, Pose, RootTransform, Side, SubjectParams};
    use rh_light::{DirectionalLight, EnvMap, PointLight};
    use rh_volume::features::teacher_features;
    use rh_volume::uvfeatures::{DEFAULT_OFFSET, StudentUv};

    let preset = Preset::named(&a.preset)?;
    let reps = a.repeats.max(1);
    let model = HandModel::procedural(&SubjectParams::default_subject(), Side::Right);
    let mesh = model.pose(&Pose::named("spread")?, &RootTransform::IDENTITY);
    let size = preset.image as u32;
    let camera = Camera::look_at(Vec3::new(0.05, 0.1, 0.45), Vec3::new(0.0, 0.09, 0.0), Vec3::Y, 38.0, size, size)?;
    let light = Light::Point(PointLight::new(Vec3::new(0.3, 0.4, 0.5), Vec3::splat(5.0))?);
    // A sky-like map (brighter above) split into rows × cols directional lights.
    let mut sky = RgbImage::new(64, 32);
    for y in 0..32 {
        for x in 0..64 {
            sky.set(x, y, Vec3::new(0.4, 0.5, 0.8) * (1.5 - y as f32 / 32.0) + Vec3::splat(0.05 * (x % 7) as f32));
        }
    }
    let rows = ((a.lights as f32 / 2.0).sqrt().round() as u32).max(1);
    let cols = (a.lights as u32).div_ceil(rows);
    let mut env_lights: Vec<DirectionalLight> = EnvMap::from_image(sky)?.to_directional_lights(rows, cols)?;
    env_lights.truncate(a.lights);
    let (mut t_grid, mut t_plan, mut t_apply, mut t_shadow, mut t_feat, mut t_uv_points, mut t_vis, mut t_uv) =
        (vec![], vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
    let (mut nnz, mut prims) = (0, 0);
    let dirs: Vec<Vec3> = env_lights.iter().map(|l| l.direction).collect();
    for _ in 0..reps {
        let grid = timed(&mut t_grid, || PrimitiveGrid::build(&[&mesh], preset.w, preset.s, &GridConfig::default()))?;
        prims = grid.len();
        let slab = bake::bake_rgb(&grid, |_, uv| model.skin().albedo_at(uv));
        let marcher = Marcher::new(&grid);
        let plan = timed(&mut t_plan, || RenderPlan::build(&marcher, &camera, DEFAULT_MIN_WEIGHT));
        nnz = plan.nnz();
        std::hint::black_box(timed(&mut t_apply, || plan.apply(&slab))?);
        let shadow = timed(&mut t_shadow, || DeepShadow::compute(&marcher, &light, preset.image))?;
        std::hint::black_box(timed(&mut t_feat, || teacher_features(&grid, camera.origin(), &light, &shadow))?);
        let uv = timed(&mut t_uv_points, || StudentUv::new(&[&mesh], preset.student_uv, DEFAULT_OFFSET))?;
        let vis = timed(&mut t_vis, || uv.visibility(&dirs));
        std::hint::black_box(timed(&mut t_uv, || uv.features(camera.origin(), &env_lights, &vis))?);
    }
    let (cpu, cores) = crate::cmd::info::machine();
    let (plan_ms, apply_ms) = ((median(&t_plan) * 1e3), (median(&t_apply) * 1e3));
    let (vis_ms, uvf_ms) = ((median(&t_vis) * 1e3), (median(&t_uv) * 1e3));
    println!("machine: {cpu}, {cores} logical cores; rayon threads: {}", a.threads);
    println!(
        "preset: {} (w {}, S {}, image {size}², student UV {}²); procedural right hand, pose spread ({} triangles, {prims} primitives); median of {reps}",
        preset.name,
        preset.w,
        preset.s,
        preset.student_uv,
        mesh.triangles.len()
    );
    println!("| measurement | median |");
    println!("| --- | --- |");
    println!("| primitive grid build (per pose; not in the aims) | {:.1} ms |", (median(&t_grid) * 1e3));
    println!("| render plan build ({size}², {nnz} weights) | {plan_ms:.1} ms |");
    println!("| render plan apply | {apply_ms:.2} ms |");
    println!("| plan build + apply (aim < 50 ms) | {:.1} ms |", plan_ms + apply_ms);
    println!(
        "| deep shadow map, point light, {}² rays (aim < 50 ms) | {:.1} ms |",
        preset.image,
        (median(&t_shadow) * 1e3)
    );
    println!("| teacher feature tensor (7S × {0} × {0}) | {1:.1} ms |", preset.slab, (median(&t_feat) * 1e3));
    println!("| student UV texel points + mesh BVH (per pose) | {:.1} ms |", (median(&t_uv_points) * 1e3));
    println!("| student visibility, {} lights (per pose and light set) | {vis_ms:.1} ms |", env_lights.len());
    println!("| student UV features given visibility | {uvf_ms:.2} ms |");
    println!("| student UV features incl. visibility (aim < 30 ms) | {:.1} ms |", vis_ms + uvf_ms);
    Ok(())
}
