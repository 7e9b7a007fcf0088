//! Render-plan build time at the `cpu` preset's sizes (w 32, S 4, 128² image, one ray per pixel
//! as the student's frame builds it), on posed procedural hands framed as the capture frames them,
//! with 2 rayon threads; median of repeated builds per pose, and the plan's size; also the
//! marcher's set-up (box BVH and the cells that may hold density), which a frame pays too, and
//! the build on one thread (the ratio is how well the build's jobs share two threads). Then the
//! one-ray frame's two ways from geometry to image, alternating in one process: the plan's build
//! and product, and the direct march through the slab (its set-up and the march), with one ray
//! per pixel and with the presets' 2 × 2 rays at the silhouette pixels.
//! `cargo bench -p rh-volume --bench plan`.

mod common;

use common::median_ms;
use glam::Vec3;
use rh_core::Framing;
use rh_hand::{HandModel, RootTransform, Side, random_pose};
use rh_volume::march::Marcher;
use rh_volume::plan::DEFAULT_MIN_WEIGHT;
use rh_volume::{DirectMarch, GridConfig, PrimitiveGrid, RenderPlan};

fn main() {
    rh_core::alloc::keep_freed_memory();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().expect("a 2-thread pool");
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("a 1-thread pool");
    let p = rh_core::preset::Preset::cpu();
    let model = HandModel::load("procedural", Side::Right).expect("the built-in procedural hand");
    println!("preset cpu: w {}, S {}, image {}², 2 threads; median of 9 builds per pose", p.w, p.s, p.image);
    println!("| pose | camera | build ms | marcher set-up ms | entries | pixels with entries | 1-thread build ms |");
    println!("| --- | --- | ---: | ---: | ---: | ---: | ---: |");
    let mut all = Vec::new();
    let mut scenes = Vec::new();
    for seed in 0..4u64 {
        let mesh = model.pose(&random_pose(seed), &RootTransform::default());
        let grid = PrimitiveGrid::build(&[&mesh], p.w, p.s, &GridConfig::default()).expect("a primitive grid");
        let marcher = Marcher::new(&grid);
        let dir = [Vec3::Z, Vec3::new(1.0, 0.3, 0.4), Vec3::new(-0.6, -0.2, 1.0), Vec3::new(0.2, 1.0, -0.5)]
            [seed as usize]
            .normalize();
        let camera = Framing::fit(dir, 0.6, Vec3::Y, &mesh.positions, 0.08, 1.0)
            .and_then(|f| f.camera(p.image as u32, p.image as u32))
            .expect("a framed camera");
        let build_ms = median_ms(1, 9, || pool.install(|| RenderPlan::build(&marcher, &camera, DEFAULT_MIN_WEIGHT)));
        let setup_ms = median_ms(0, 9, || pool.install(|| Marcher::new(&grid)));
        let one_ms = median_ms(1, 9, || one.install(|| RenderPlan::build(&marcher, &camera, DEFAULT_MIN_WEIGHT)));
        let plan = RenderPlan::build(&marcher, &camera, DEFAULT_MIN_WEIGHT);
        let rows = plan.row_ptr.windows(2).filter(|w| w[1] > w[0]).count();
        println!(
            "| {seed} | {:.2} {:.2} {:.2} | {:.2} | {:.2} | {} | {rows} | {one_ms:.2} |",
            dir.x,
            dir.y,
            dir.z,
            build_ms,
            setup_ms,
            plan.nnz()
        );
        all.push(build_ms);
        scenes.push((grid, camera));
    }
    all.sort_by(f64::total_cmp);
    println!("median over poses: {:.2} ms", (all[1] + all[2]) / 2.0);
    println!();
    println!("one slab to one image (2 threads), the two ways alternating, 5 rounds of 9 each; medians");
    println!("| pose | plan build + apply ms | direct march ms | ratio | direct march, 2 × 2 silhouette rays, ms |");
    println!("| --- | ---: | ---: | ---: | ---: |");
    let layout = scenes[0].0.layout;
    let planar: Vec<f32> = (0..layout.rgb_len()).map(|i| ((i * 7919) % 1000) as f32 / 4.0).collect();
    let hwc = layout.rgb_channels_last(&planar);
    for (seed, (grid, camera)) in scenes.iter().enumerate() {
        let marcher = Marcher::new(grid);
        let (mut plan_ms, mut direct_ms, mut silhouette_ms) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..5 {
            plan_ms.push(median_ms(1, 9, || {
                pool.install(|| RenderPlan::build(&marcher, camera, DEFAULT_MIN_WEIGHT).apply(&planar))
            }));
            direct_ms
                .push(median_ms(1, 9, || pool.install(|| DirectMarch::new(&marcher, camera).render(&hwc, Vec3::ZERO))));
            silhouette_ms.push(median_ms(1, 9, || {
                pool.install(|| DirectMarch::new(&marcher, camera).render_silhouette(&hwc, Vec3::ZERO, 2))
            }));
        }
        plan_ms.sort_by(f64::total_cmp);
        direct_ms.sort_by(f64::total_cmp);
        silhouette_ms.sort_by(f64::total_cmp);
        let (a, b, c) = (plan_ms[2], direct_ms[2], silhouette_ms[2]);
        println!("| {seed} | {a:.2} | {b:.2} | {:.2} | {c:.2} |", b / a);
    }
}
