//! Deep shadow maps against ray-traced shadows of the mesh (rh_core::bvh) at surface voxels.

mod common;

use glam::Vec3;
use rh_core::Preset;
use rh_core::bvh::TriangleBvh;
use rh_core::{Ray, TriMesh};
use rh_light::{DirectionalLight, Light, PointLight};
use rh_volume::march::Marcher;
use rh_volume::sdf::SurfaceDistance;
use rh_volume::{DeepShadow, GridConfig, PrimitiveGrid};

/// Transmittance above which a voxel counts as lit.
const THRESHOLD: f32 = 0.5;

/// Share of surface voxels whose deep-shadow class (T > THRESHOLD) matches a shadow ray from the
/// closest surface point (offset 1 mm along its normal; lit only where that normal faces the
/// light). Surface voxels: shifted signed distance `d + offset` (0 where the opacity field starts)
/// in [−¼, ½] median normal voxel spacings, i.e. around where the volume turns opaque, since voxels
/// deeper in the shell are partly shadowed by the shell itself.
fn agreement(grid: &PrimitiveGrid, meshes: &[&TriMesh], light: &Light, resolution: usize) -> (f64, usize) {
    let shadow = DeepShadow::compute(&Marcher::new(grid), light, resolution).unwrap();
    let mut all = TriMesh::default();
    for m in meshes {
        all.append(m);
    }
    let bvh = TriangleBvh::new(&all);
    let sdf = SurfaceDistance::new(meshes, 0.01);
    let s3 = grid.s().pow(3);
    // The median normal voxel spacing (the grid's step is half of it by default).
    let spacing = grid.step / GridConfig::default().step_voxels;
    // Where the opacity field starts: the shifted distance d + offset is 0 there.
    let offset = GridConfig::default().surface_offset_voxels * spacing;
    let (mut agree, mut total) = (0usize, 0usize);
    for k in 0..grid.len() {
        for l in 0..s3 {
            let d = grid.voxel_sdf[k * s3 + l];
            if !(d + offset >= -0.25 * spacing && d + offset <= 0.5 * spacing) {
                continue;
            }
            let c = sdf.query(grid.voxel_position(k, l)).unwrap();
            let inc = light.incident(c.point);
            let origin = c.point + c.normal * 1e-3;
            let traced = c.normal.dot(inc.dir) > 0.0 && !bvh.occluded(&Ray::new(origin, inc.dir), 1e-5, inc.distance);
            let deep = shadow.at(grid, k, l) > THRESHOLD;
            total += 1;
            agree += (traced == deep) as usize;
        }
    }
    (agree as f64 / total as f64, total)
}

/// A small sphere above a larger one: self-shadowing plus a cast shadow on the big sphere.
fn stacked_spheres() -> [TriMesh; 2] {
    [TriMesh::uv_sphere(Vec3::ZERO, 0.04, 32, 64), TriMesh::uv_sphere(Vec3::new(0.01, 0.07, 0.0), 0.022, 32, 64)]
}

/// A point light above the spheres and a directional light from the side.
fn key_lights() -> [Light; 2] {
    [
        Light::Point(PointLight::new(Vec3::new(0.02, 0.4, 0.05), Vec3::ONE).unwrap()),
        Light::Directional(DirectionalLight::new(Vec3::new(0.4, 1.0, -0.3), Vec3::ONE).unwrap()),
    ]
}

#[test]
fn deep_shadows_agree_with_ray_traced_shadows() {
    let meshes = stacked_spheres();
    let refs: Vec<_> = meshes.iter().collect();
    let cpu = Preset::cpu();
    let grid = PrimitiveGrid::build(&refs, cpu.w, cpu.s, &GridConfig::default()).unwrap();
    let lights = key_lights();
    for light in &lights {
        // At the preset's image resolution, as the pipeline computes it.
        let (share, n) = agreement(&grid, &refs, light, cpu.image);
        eprintln!("{light:?}: {:.2}% of {n} surface voxels agree", 100.0 * share);
        assert!(n > 1000);
        // Measured 99.3 % (point) and 99.4 % (directional); the issue asks for 95 %.
        assert!(share >= 0.98, "{light:?}: only {:.1}% agree", 100.0 * share);
    }
}

/// A point light among the primitives (between the two spheres, by the small one) uses the
/// all-around lattice and still agrees with the ray-traced shadows.
#[test]
fn near_field_point_light_inside_the_bounding_sphere() {
    let meshes = stacked_spheres();
    let refs: Vec<_> = meshes.iter().collect();
    let cpu = Preset::cpu();
    let grid = PrimitiveGrid::build(&refs, cpu.w, cpu.s, &GridConfig::default()).unwrap();
    let light = Light::Point(PointLight { position: Vec3::new(0.035, 0.06, 0.01), intensity: Vec3::splat(0.01) });
    let (share, total) = agreement(&grid, &refs, &light, cpu.image);
    eprintln!("near-field point light: {:.2}% of {total} surface voxels agree", 100.0 * share);
    assert!(share >= 0.95, "only {:.1}% agree", 100.0 * share);
}

/// The lookup geometry built once per grid gives every voxel the lookup point the plain
/// per-voxel form computes, to the bit, and so the same shadows; built for another grid, it is
/// refused.
#[test]
fn shadow_points_match_the_plain_lookup() {
    use rh_volume::shadow::{ShadowPoints, lookup_point};
    let meshes = stacked_spheres();
    let refs: Vec<_> = meshes.iter().collect();
    let tiny = Preset::tiny();
    let grid = PrimitiveGrid::build(&refs, tiny.w, tiny.s, &GridConfig::default()).unwrap();
    let points = ShadowPoints::new(&grid);
    let marcher = Marcher::new(&grid);
    let lights = key_lights();
    let s3 = grid.s().pow(3);
    let mut offset = 0usize;
    for light in &lights {
        for i in 0..grid.len() * s3 {
            let q = lookup_point(&grid, light, i / s3, i % s3);
            let x = grid.voxel_position(i / s3, i % s3);
            assert_eq!(points.lookup(&grid, light, i).to_array().map(f32::to_bits), q.to_array().map(f32::to_bits));
            offset += usize::from(q != x);
        }
        let with = DeepShadow::compute_with(&marcher, &points, light, 24).unwrap();
        assert_eq!(with, DeepShadow::compute(&marcher, light, 24).unwrap());
        assert!(with.transmittance.iter().any(|&t| t < 0.5) && with.transmittance.iter().any(|&t| t > 0.5));
    }
    assert!(offset > grid.len(), "most voxels look up a biased surface point, not their centre");
    let other = PrimitiveGrid::build(&refs[..1], tiny.w / 2, tiny.s, &GridConfig::default()).unwrap();
    assert!(DeepShadow::compute_with(&Marcher::new(&other), &points, &lights[0], 24).is_err());
}
