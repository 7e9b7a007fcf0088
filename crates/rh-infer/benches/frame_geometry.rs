//! The per-frame geometry of the student's frame at the `cpu` preset, split into its parts: the
//! pose (linear blend skinning and the posed normals), the primitives placed from the template
//! (boxes and voxel opacities), the refitted mesh BVH, and the texel points of the UV features
//! (located in the atlas, or from the texel map the template keeps).
//! One procedural right hand, 2 rayon threads, median of repeated calls per pose. Then, for one
//! and two hands, what `HandsFrame::new` and the frame's posing overlap, against the same work
//! one step after the other, alternating in one process: the placement and the mesh BVH's
//! refit, and two hands' posing. `cargo bench -p rh-infer --bench frame_geometry`.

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
    overlap(&pool, &model, &template);
}

/// Sequential against overlapped: placement then refit against `rayon::join` of the two, and
/// (two hands) posing the hands one after the other against side by side; medians of 40
/// alternating rounds over four poses.
fn overlap(pool: &rayon::ThreadPool, right: &HandModel, right_template: &HandTemplate) {
    let p = Preset::cpu();
    let left = HandModel::load("procedural", Side::Left).expect("the built-in procedural left hand");
    let left_template = rh_infer::frame::hand_template(&left, p.w, p.s).expect("a template");
    println!();
    println!(
        "| hands | place, then refit ms | place ‖ refit ms | pose one after the other ms | pose side by side ms |"
    );
    println!("| --- | ---: | ---: | ---: | ---: |");
    for hands in [1usize, 2] {
        let models: Vec<&HandModel> = [right, &left][..hands].to_vec();
        let templates: Vec<&HandTemplate> = [right_template, &left_template][..hands].to_vec();
        let root = RootTransform::default();
        let mut t = [Vec::new(), Vec::new(), Vec::new(), Vec::new()];
        for round in 0..40u64 {
            let pose = random_pose(round % 4);
            let meshes: Vec<_> = models.iter().map(|m| m.pose(&pose, &root)).collect();
            let refs: Vec<_> = meshes.iter().collect();
            pool.install(|| {
                t[0].push(median_ms(0, 1, || {
                    (
                        HandTemplate::place(&templates, &refs).expect("placed"),
                        HandTemplate::mesh_bvh(&templates, &refs).expect("a BVH"),
                    )
                }));
                t[1].push(median_ms(0, 1, || {
                    rayon::join(|| HandTemplate::place(&templates, &refs), || HandTemplate::mesh_bvh(&templates, &refs))
                }));
                t[2].push(median_ms(0, 1, || models.iter().map(|m| m.pose(&pose, &root)).collect::<Vec<_>>()));
                t[3].push(median_ms(0, 1, || {
                    use rayon::prelude::*;
                    models.par_iter().map(|m| m.pose(&pose, &root)).collect::<Vec<_>>()
                }));
            });
        }
        let m = t.map(|mut v| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        });
        println!("| {hands} | {:.3} | {:.3} | {:.3} | {:.3} |", m[0], m[1], m[2], m[3]);
    }
}
