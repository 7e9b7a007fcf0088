//! The per-frame geometry of the student's frame at the `cpu` preset, split into its parts: the
//! pose (linear blend skinning and the posed normals), the primitives placed from the template
//! (boxes and voxel opacities), the refitted mesh BVH, and the texel points of the UV features
//! (located in the atlas, or from the texel map the template keeps).
//! One procedural right hand, 2 rayon threads, median of repeated calls per pose.
//! `cargo bench -p rh-infer --bench frame_geometry`.

#[path = "../../rh-volume/benches/common/mod.rs"]
mod common;

use common::median_ms;
use rh_core::preset::Preset;
use rh_hand::{HandModel, RootTransform, Side, random_pose};
use rh_volume::HandTemplate;
use rh_volume::uvfeatures::{DEFAULT_OFFSET, StudentUv};
use rh_volume::uvmap::UvLocator;

fn main() {
    rh_core::alloc::keep_freed_memory();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().expect("a 2-thread pool");
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("a 1-thread pool");
    let p = Preset::cpu();
    let model = HandModel::load("procedural", Side::Right).expect("the built-in procedural hand");
    let template = rh_infer::frame::hand_template(&model, p.w, p.s).expect("a template");
    let bind = model.bind_mesh();
    println!(
        "preset cpu: w {}, S {}; procedural hand of {} vertices, {} triangles; 2 threads; median of 15 calls per pose",
        p.w,
        p.s,
        bind.positions.len(),
        bind.triangles.len()
    );
    println!(
        "| pose | LBS + normals ms | place primitives ms | mesh BVH refit ms | place, 1 thread ms \
         | texel points, located ms | of which UV locator ms | texel points, kept map ms |"
    );
    println!("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |");
    for seed in 0..4u64 {
        let (pose, root) = (random_pose(seed), RootTransform::default());
        let lbs = median_ms(1, 15, || model.pose(&pose, &root));
        let mesh = model.pose(&pose, &root);
        let place = median_ms(1, 15, || pool.install(|| HandTemplate::place(&[&template], &[&mesh]).expect("placed")));
        let bvh = median_ms(1, 15, || HandTemplate::mesh_bvh(&[&template], &[&mesh]).expect("a BVH"));
        let place1 = median_ms(1, 15, || one.install(|| HandTemplate::place(&[&template], &[&mesh]).expect("placed")));
        let tree = HandTemplate::mesh_bvh(&[&template], &[&mesh]).expect("a BVH");
        let res = p.student_uv;
        let texels = median_ms(1, 15, || {
            pool.install(|| StudentUv::with_bvh(&[&mesh], res, DEFAULT_OFFSET, tree.clone()).expect("texel points"))
        });
        let locator = median_ms(1, 15, || UvLocator::new(&mesh).expect("a UV locator"));
        let map = template.texel_anchors(&mesh, res).expect("a texel map");
        let kept = median_ms(1, 15, || {
            pool.install(|| {
                StudentUv::with_anchors(&[&mesh], &[&map], DEFAULT_OFFSET, tree.clone()).expect("texel points")
            })
        });
        println!(
            "| {seed} | {lbs:.3} | {place:.3} | {bvh:.3} | {place1:.3} | {texels:.3} | {locator:.3} | {kept:.3} |"
        );
    }
}
