//! `rhands bench pose`: linear blend skinning time of the built-in procedural hand (and of a glTF
//! hand when given), median over repeated calls, on a rayon pool of `--threads` threads.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use rh_hand::{HandModel, Pose, RootTransform, Side, SubjectParams, random_pose};

/// Time posing a hand (LBS + normals), median of repeated calls.
#[derive(clap::Args)]
pub struct PoseArgs {
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Calls timed; the median is reported.
    #[arg(long, default_value_t = 101)]
    repeats: usize,
    /// Also time this skinned glTF hand.
    #[arg(long)]
    gltf: Option<PathBuf>,
}

fn median_ms(model: &HandModel, repeats: usize) -> f64 {
    let poses: Vec<Pose> = (0..repeats.max(1) as u64).map(random_pose).collect();
    let root = RootTransform::from_euler_deg([10.0, 20.0, 30.0], glam::Vec3::new(0.0, 0.0, 0.1));
    let _ = model.pose(&poses[0], &root);
    let t: Vec<f64> = poses
        .iter()
        .map(|p| {
            let s = Instant::now();
            std::hint::black_box(model.pose(p, &root));
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    rh_core::metrics::median(&t)
}

pub fn run(args: &PoseArgs) -> Result<()> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(args.threads.max(1)).build()?;
    let (cpu, cores) = super::info::machine();
    println!("machine: {cpu} ({cores} logical cores), {} threads, median of {} calls", args.threads, args.repeats);
    println!("| hand | vertices | triangles | pose (LBS + normals) ms |");
    println!("| --- | ---: | ---: | ---: |");
    let mut models = vec![(
        "procedural subject0".to_string(),
        HandModel::procedural(&SubjectParams::default_subject(), Side::Right),
    )];
    if let Some(p) = &args.gltf {
        models.push((p.display().to_string(), HandModel::from_gltf(p, Side::Right)?));
    }
    for (name, m) in &models {
        let ms = pool.install(|| median_ms(m, args.repeats));
        let b = m.bind_mesh();
        println!("| {name} | {} | {} | {ms:.3} |", b.positions.len(), b.triangles.len());
    }
    Ok(())
}
