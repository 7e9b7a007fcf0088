//! Times `HandModel::pose` (LBS + normals) on the procedural hand: median of 50 calls.
//! Run with `cargo run --release -p rh-hand --example pose_timing`.

use std::time::Instant;

use rh_hand::*;

fn main() {
    let model = HandModel::procedural(&SubjectParams::default_subject(), Side::Right);
    let root = RootTransform::from_euler_deg([10.0, 20.0, 30.0], glam::Vec3::new(0.1, 0.0, 0.2));
    let poses: Vec<Pose> = (0..50).map(random_pose).collect();
    let mut times = Vec::new();
    let mut lbs_only = Vec::new();
    for p in &poses {
        let t = Instant::now();
        let m = model.pose(p, &root);
        times.push(t.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(m);
        let t = Instant::now();
        let mats = model.skinning_matrices(p, &root);
        let v = skinning::skin_positions(&model.bind_mesh().positions, model.skin_weights(), &mats);
        lbs_only.push(t.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(v);
    }
    times.sort_by(f64::total_cmp);
    lbs_only.sort_by(f64::total_cmp);
    let b = model.bind_mesh();
    let atlas = model.atlas().map(|a| (a.tiles, a.grid, a.coverage())).unwrap_or_default();
    let length = b.positions.iter().map(|p| p.y).fold(f32::MIN, f32::max);
    println!(
        "cage quads (atlas tiles) {}, grid {}², UV coverage {:.3}, wrist to middle fingertip {:.1} cm, volume {:.0} cm³",
        atlas.0,
        atlas.1,
        atlas.2,
        length * 100.0,
        b.signed_volume() * 1e6
    );
    println!("| rayon threads | vertices | triangles | pose() median ms | LBS only median ms |");
    println!(
        "| {} | {} | {} | {:.3} | {:.3} |",
        rayon::current_num_threads(),
        b.positions.len(),
        b.triangles.len(),
        times[times.len() / 2],
        lbs_only[lbs_only.len() / 2]
    );
}
