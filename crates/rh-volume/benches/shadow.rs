//! Deep-shadow time at the `cpu` preset's sizes (w 32, S 4) on posed procedural hands, 2 rayon
//! threads: per light, the ray lattice's march (`resolution²` opacity profiles) and the voxels'
//! look-up, at the environment maps' 64² lattice and the training lights' 128²; directional
//! lights from eight directions and one near-field point light; median of 5 per light, then the
//! median over lights and poses; each with the voxels' lookup geometry built once per pose
//! ([`ShadowPoints`], as the renderers and training do) and, for comparison, per shadow
//! ([`DeepShadow::compute`]). `cargo bench -p rh-volume --bench shadow`.

mod common;

use common::median_ms;
use glam::Vec3;
use rh_hand::{HandModel, RootTransform, Side, random_pose};
use rh_light::{DirectionalLight, Light, PointLight};
use rh_volume::march::Marcher;
use rh_volume::shadow::ShadowPoints;
use rh_volume::{DeepShadow, GridConfig, PrimitiveGrid};

fn main() {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().expect("a 2-thread pool");
    let p = rh_core::preset::Preset::cpu();
    let model = HandModel::load("procedural", Side::Right).expect("the built-in procedural hand");
    println!("preset cpu: w {}, S {}, 2 threads; median of 5 per light", p.w, p.s);
    println!(
        "| pose | resolution | directional ms (median of 8) | point ms | directional, geometry per shadow | geometry ms |"
    );
    println!("| --- | ---: | ---: | ---: | ---: | ---: |");
    let (mut all, mut plain) = ([Vec::new(), Vec::new()], [Vec::new(), Vec::new()]);
    for seed in 0..3u64 {
        let mesh = model.pose(&random_pose(seed), &RootTransform::default());
        let grid = PrimitiveGrid::build(&[&mesh], p.w, p.s, &GridConfig::default()).expect("a primitive grid");
        let marcher = Marcher::new(&grid);
        let points_ms = median_ms(1, 5, || pool.install(|| ShadowPoints::new(&grid)));
        let points = pool.install(|| ShadowPoints::new(&grid));
        let centre = mesh.positions.iter().copied().sum::<Vec3>() / mesh.positions.len() as f32;
        let dirs: Vec<Light> = (0..8)
            .map(|k| {
                let a = k as f32 * std::f32::consts::TAU / 8.0;
                let d = Vec3::new(a.cos(), 0.4 * (k as f32 - 3.5) / 3.5, a.sin()).normalize();
                Light::Directional(DirectionalLight { direction: d, irradiance: Vec3::ONE })
            })
            .collect();
        let point = Light::Point(PointLight { position: centre + Vec3::new(0.05, 0.12, 0.08), intensity: Vec3::ONE });
        for (ri, res) in [64usize, 128].into_iter().enumerate() {
            let with = |light: &Light| {
                median_ms(1, 5, || {
                    pool.install(|| DeepShadow::compute_with(&marcher, &points, light, res).expect("a shadow"))
                })
            };
            let alone = |light: &Light| {
                median_ms(1, 5, || pool.install(|| DeepShadow::compute(&marcher, light, res).expect("a shadow")))
            };
            let mut dir_ms: Vec<f64> = dirs.iter().map(with).collect();
            let mut dir_plain: Vec<f64> = dirs.iter().map(alone).collect();
            dir_ms.sort_by(f64::total_cmp);
            dir_plain.sort_by(f64::total_cmp);
            let point_ms = with(&point);
            let (d, dp) = ((dir_ms[3] + dir_ms[4]) / 2.0, (dir_plain[3] + dir_plain[4]) / 2.0);
            println!("| {seed} | {res}² | {d:.2} | {point_ms:.2} | {dp:.2} | {points_ms:.2} |");
            all[ri].extend(dir_ms);
            all[ri].push(point_ms);
            plain[ri].extend(dir_plain);
        }
    }
    for (ri, res) in [64, 128].into_iter().enumerate() {
        let (v, q) = (&mut all[ri], &mut plain[ri]);
        v.sort_by(f64::total_cmp);
        q.sort_by(f64::total_cmp);
        println!(
            "median over poses and lights, {res}²: {:.2} ms (directional lights, geometry per shadow: {:.2} ms)",
            v[v.len() / 2],
            q[q.len() / 2]
        );
    }
}
