//! Student visibility time at the `cpu` preset's sizes: 32² texels per posed procedural hand, 128
//! light directions on the 8 × 16 lat-long grid of an environment map's cells, one shadow ray per
//! texel and light above the texel's horizon through the hand's triangle BVH, 2 rayon threads;
//! median of repeated passes per pose, rays traced and rays per second: the per-ray reference
//! through a tree built for the pose and through the bind pose's tree refitted to it, and the
//! ray stream (what a frame uses: `StudentUv::visibility`, all texels' rays toward a chunk of
//! the lights traced together, culling what faces away) through the refitted tree. The buried
//! texels are found when the texel points are located, outside the timed pass.
//! `cargo bench -p rh-volume --bench visibility`.

mod common;

use common::median_ms;
use glam::Vec3;
use rh_core::bvh::TriangleBvh;
use rh_hand::{HandModel, RootTransform, Side, random_pose};
use rh_volume::uvfeatures::{DEFAULT_OFFSET, StudentUv};

fn main() {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().expect("a 2-thread pool");
    let p = rh_core::preset::Preset::cpu();
    let res = p.student_uv;
    let (rows, cols) = (8usize, 16usize);
    // Cell centres of the lat-long grid (θ from +y, φ around it), as the map's lights lie.
    let dirs: Vec<Vec3> = (0..rows * cols)
        .map(|i| {
            let (r, c) = (i / cols, i % cols);
            let theta = std::f32::consts::PI * (r as f32 + 0.5) / rows as f32;
            let phi = 2.0 * std::f32::consts::PI * ((c as f32 + 0.5) / cols as f32 - 0.5);
            Vec3::new(theta.sin() * phi.sin(), theta.cos(), -theta.sin() * phi.cos())
        })
        .collect();
    let model = HandModel::load("procedural", Side::Right).expect("the built-in procedural hand");
    println!("preset cpu: {res}² texels, {} lights, 2 threads; median of 9 passes per pose", dirs.len());
    println!(
        "| pose | triangles | rays | per ray, built ms | M rays/s | per ray, refitted ms | M rays/s | stream, refitted ms | M rays/s |"
    );
    println!("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |");
    let (mut all, mut all_refit, mut all_stream, mut build_ms) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut refit_ms = Vec::new();
    for seed in 0..4u64 {
        let mesh = model.pose(&random_pose(seed), &RootTransform::default());
        let built = StudentUv::new(&[&mesh], res, DEFAULT_OFFSET).expect("texel points");
        let mut tree = TriangleBvh::new(model.bind_mesh());
        tree.set_closed(true);
        let corners: Vec<[Vec3; 3]> = (0..mesh.triangles.len()).map(|i| mesh.corners(i)).collect();
        tree.refit(&corners).expect("the same triangles");
        refit_ms.push(median_ms(0, 9, || tree.refit(&corners).expect("the same triangles")));
        let refitted = StudentUv::with_bvh(&[&mesh], res, DEFAULT_OFFSET, tree).expect("texel points");
        let rays: usize =
            built.points.iter().flatten().map(|(_, n)| dirs.iter().filter(|d| n.dot(**d) > 0.0).count()).sum();
        let time = |uv: &StudentUv, stream: bool| {
            median_ms(1, 9, || {
                pool.install(|| if stream { uv.visibility(&dirs) } else { uv.visibility_reference(&dirs) })
            })
        };
        let (a, b, c) = (time(&built, false), time(&refitted, false), time(&refitted, true));
        build_ms.push(median_ms(0, 5, || pool.install(|| TriangleBvh::new(&mesh))));
        let rate = |ms: f64| rays as f64 / ms / 1e3;
        println!(
            "| {seed} | {} | {rays} | {a:.2} | {:.2} | {b:.2} | {:.2} | {c:.2} | {:.2} |",
            mesh.triangles.len(),
            rate(a),
            rate(b),
            rate(c)
        );
        all.push(a);
        all_refit.push(b);
        all_stream.push(c);
    }
    all_refit.sort_by(f64::total_cmp);
    all_stream.sort_by(f64::total_cmp);
    println!(
        "median over poses, ray stream through the refitted tree: {:.2} ms",
        (all_stream[1] + all_stream[2]) / 2.0
    );
    build_ms.sort_by(f64::total_cmp);
    println!("building a tree for the pose (median over poses): {:.2} ms", (build_ms[1] + build_ms[2]) / 2.0);
    refit_ms.sort_by(f64::total_cmp);
    println!(
        "refitting the bind pose's tree to the pose, normal cones included (median over poses, one thread): {:.2} ms",
        (refit_ms[1] + refit_ms[2]) / 2.0
    );
    println!("median over poses, per ray, refitted tree: {:.2} ms", (all_refit[1] + all_refit[2]) / 2.0);
    all.sort_by(f64::total_cmp);
    println!("median over poses, per ray, built tree: {:.2} ms", (all[1] + all[2]) / 2.0);
}
