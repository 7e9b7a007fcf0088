//! Teacher features: unit local directions, invariance under a rigid rotation of the whole scene,
//! and the joint tiling.

mod common;

use common::{camera, two_spheres};
use glam::{Mat3, Quat, Vec3};
use rh_core::Preset;
use rh_core::{Camera, TriMesh};
use rh_light::{Light, PointLight};
use rh_volume::features::{joint_tiling, teacher_features};
use rh_volume::march::Marcher;
use rh_volume::{DeepShadow, GridConfig, PrimitiveGrid};

fn features(meshes: &[TriMesh], cam: &Camera, light: &Light, p: &Preset) -> (PrimitiveGrid, Vec<f32>) {
    let refs: Vec<_> = meshes.iter().collect();
    let grid = PrimitiveGrid::build(&refs, p.w, p.s, &GridConfig::default()).unwrap();
    let shadow = DeepShadow::compute(&Marcher::new(&grid), light, p.image).unwrap();
    let f = teacher_features(&grid, cam.origin(), light, &shadow).unwrap();
    (grid, f)
}

#[test]
fn local_directions_are_unit_and_rotation_invariant() {
    let p = Preset { w: 8, ..Preset::tiny() };
    let meshes = two_spheres();
    let cam = camera(p.image as u32);
    let light = Light::Point(PointLight::new(Vec3::new(0.3, 0.4, 0.2), Vec3::ONE).unwrap());
    let (grid, f) = features(&meshes, &cam, &light, &p);
    let l = grid.layout;
    let (s, hw) = (l.s, l.height() * l.width());
    assert_eq!(f.len(), 7 * s * hw);

    let q = Quat::from_euler(glam::EulerRot::XYZ, 0.7, -1.1, 0.4);
    let rotated: Vec<TriMesh> = meshes
        .iter()
        .map(|m| TriMesh {
            positions: m.positions.iter().map(|x| q * *x).collect(),
            normals: m.normals.iter().map(|n| q * *n).collect(),
            ..m.clone()
        })
        .collect();
    let cam_r = Camera { rotation: cam.rotation * Mat3::from_quat(q.inverse()), ..cam };
    let light_r = Light::Point(PointLight::new(q * Vec3::new(0.3, 0.4, 0.2), Vec3::ONE).unwrap());
    let (grid_r, f_r) = features(&rotated, &cam_r, &light_r, &p);
    assert_eq!(grid.valid, grid_r.valid);

    let (mut checked, mut shadow_diff, mut shadowed) = (0usize, 0.0f64, 0usize);
    for k in 0..grid.len() {
        for vl in 0..s * s * s {
            let v = grid.slab_voxel(k, vl);
            let (z, yx) = (v / hw, v % hw);
            for block in 0..2 {
                let d = Vec3::from_array([0, 1, 2].map(|c| f[(3 * s * block + z * 3 + c) * hw + yx]));
                let d_r = Vec3::from_array([0, 1, 2].map(|c| f_r[(3 * s * block + z * 3 + c) * hw + yx]));
                assert!((d.length() - 1.0).abs() < 1e-4, "block {block}: |d| = {}", d.length());
                assert!((d - d_r).length() < 2e-3, "block {block}, voxel {v}: {d} vs {d_r}");
            }
            let sh = f[(6 * s + z) * hw + yx];
            assert!((0.0..=1.0).contains(&sh));
            shadowed += (sh > 0.5) as usize;
            shadow_diff += (sh - f_r[(6 * s + z) * hw + yx]).abs() as f64;
            checked += 1;
        }
    }
    assert!(checked > 1000 && shadowed > checked / 10 && shadowed < checked * 9 / 10);
    // The shadow rays' lattice rotates with the scene; lattice samples can still flip at box
    // boundaries by rounding, so compare on average.
    assert!(shadow_diff / (checked as f64) < 2e-3, "mean |Δ(1 − T)| = {}", shadow_diff / checked as f64);
    // The light really is in the local frame: the world light direction differs between the scenes.
    let x = grid.voxel_position(0, 0);
    assert!(
        ((Vec3::new(0.3, 0.4, 0.2) - x).normalize() - (q * Vec3::new(0.3, 0.4, 0.2) - q * x).normalize()).length()
            > 0.1
    );
}

#[test]
fn joint_tiling_repeats_each_hands_angles_over_its_block() {
    let a: Vec<f32> = (0..25).map(|i| i as f32 * 0.1).collect();
    let b: Vec<f32> = (0..25).map(|i| -(i as f32)).collect();
    let r = Preset::tiny().joint_res();
    let t = joint_tiling(&[&a, &b], r).unwrap();
    assert_eq!(t.len(), 25 * r * 2 * r);
    for j in 0..25 {
        for y in 0..r {
            for x in 0..2 * r {
                let want = if x < r { a[j] } else { b[j] };
                assert_eq!(t[(j * r + y) * 2 * r + x], want);
            }
        }
    }
    assert!(joint_tiling(&[&a[..24]], r).is_err());
    let mut nan = a.clone();
    nan[3] = f32::NAN;
    assert!(joint_tiling(&[&nan], r).is_err());
}
