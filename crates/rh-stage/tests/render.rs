//! Renderer tests against closed forms and conservation laws.

use std::f32::consts::PI;
use std::sync::Arc;

use glam::Vec3;
use rh_core::{Camera, Ray, TriMesh};
use rh_light::{DirectionalLight, EnvMap, Light, PointLight};
use rh_stage::brdf::ggx_brdf;
use rh_stage::render::render_unlit_albedo_geometry;
use rh_stage::{GBuffer, LitScene, Material, SkinParams, SkinTextures, StageGeometry, StageObject, render};

fn sphere(center: Vec3, radius: f32, material: Material) -> StageObject {
    StageObject { name: "sphere".into(), mesh: TriMesh::uv_sphere(center, radius, 96, 192), material }
}

/// The analytic hit of a pixel-centre ray with a sphere, if the ray hits it comfortably.
fn analytic_hit(ray: &Ray, c: Vec3, r: f32) -> Option<Vec3> {
    let oc = ray.origin - c;
    let b = oc.dot(ray.dir);
    let disc = b * b - (oc.length_squared() - r * r);
    (disc > 0.05 * r * r).then(|| ray.at(-b - disc.sqrt()))
}

#[test]
fn lambert_sphere_under_a_point_light_matches_the_closed_form() {
    let albedo = Vec3::new(0.8, 0.5, 0.3);
    let geom = StageGeometry::new(vec![sphere(Vec3::ZERO, 1.0, Material::Lambert { albedo })]).unwrap();
    let cam = Camera::look_at(Vec3::new(0.0, 0.0, 4.0), Vec3::ZERO, Vec3::Y, 40.0, 64, 64).unwrap();
    let light = PointLight::new(Vec3::new(2.0, 2.0, 3.0), Vec3::splat(20.0)).unwrap();
    let out = render(&geom, &cam, &[light.into()], 1, 0);
    let mut checked = 0;
    for y in 0..64 {
        for x in 0..64 {
            let ray = cam.ray(x as f32 + 0.5, y as f32 + 0.5);
            let Some(p) = analytic_hit(&ray, Vec3::ZERO, 1.0) else { continue };
            let n = p.normalize();
            let d = light.position - p;
            let cos = n.dot(d.normalize());
            if cos < 0.05 {
                continue; // the terminator is not an interior pixel
            }
            let expected = albedo / PI * light.intensity * cos / d.length_squared();
            let got = out.image.get(x, y);
            assert!(((got - expected) / expected).abs().max_element() < 0.01, "({x}, {y}): {got} vs {expected}");
            assert_eq!(out.mask.get(x, y), 1.0);
            checked += 1;
        }
    }
    assert!(checked > 800, "{checked}");
    assert_eq!(out.mask.get(0, 0), 0.0);
    assert_eq!(out.image.get(0, 0), Vec3::ZERO);
}

#[test]
fn white_furnace_albedo_one_lambert_under_a_constant_environment() {
    let l = 0.7;
    let geom = StageGeometry::new(vec![sphere(Vec3::ZERO, 1.0, Material::Lambert { albedo: Vec3::ONE })]).unwrap();
    let env = EnvMap::constant(Vec3::splat(l), 64, 32).unwrap().with_rotation_deg(17.0).unwrap();
    let lights: Vec<Light> = env.ground_truth_lights(1024).into_iter().map(Light::Directional).collect();
    let cam = Camera::look_at(Vec3::new(0.0, 0.0, 4.0), Vec3::ZERO, Vec3::Y, 40.0, 24, 24).unwrap();
    let out = render(&geom, &cam, &lights, 1, 0);
    let mut checked = 0;
    for (i, (p, m)) in out.image.data.iter().zip(&out.mask.data).enumerate() {
        if *m == 1.0 {
            assert!((*p / l - Vec3::ONE).abs().max_element() < 0.02, "pixel {i}: {p}");
            checked += 1;
        }
    }
    assert!(checked > 100);
}

#[test]
fn ggx_sphere_matches_a_direct_evaluation_of_the_formula() {
    let (alpha, f0, specular, albedo) = (0.3, 0.04, Vec3::new(0.9, 0.6, 0.3), Vec3::splat(0.1));
    let geom =
        StageGeometry::new(vec![sphere(Vec3::ZERO, 1.0, Material::Ggx { alpha, f0, specular, albedo })]).unwrap();
    let cam = Camera::look_at(Vec3::new(0.0, 0.0, 4.0), Vec3::ZERO, Vec3::Y, 40.0, 64, 64).unwrap();
    let dl = DirectionalLight::new(Vec3::new(0.5, 0.6, 1.0), Vec3::splat(3.0)).unwrap();
    let out = render(&geom, &cam, &[dl.into()], 1, 0);
    let mut checked = 0;
    for y in 0..64 {
        for x in 0..64 {
            let ray = cam.ray(x as f32 + 0.5, y as f32 + 0.5);
            let Some(p) = analytic_hit(&ray, Vec3::ZERO, 1.0) else { continue };
            let n = p.normalize();
            let cos = n.dot(dl.direction);
            if cos < 0.05 {
                continue;
            }
            let expected = ggx_brdf(alpha, f0, specular, albedo, n, dl.direction, -ray.dir) * dl.irradiance * cos;
            let got = out.image.get(x, y);
            let err = ((got - expected).abs() / expected.max(Vec3::splat(1e-3))).max_element();
            assert!(err < 0.01, "({x}, {y}): {got} vs {expected}");
            checked += 1;
        }
    }
    assert!(checked > 800, "{checked}");
}

fn skin(albedo: Vec3, sss: bool) -> Material {
    let mut p = SkinParams::new(Arc::new(SkinTextures::uniform(albedo, 0.3)));
    p.sss = sss;
    Material::Skin(p)
}

/// Hand-scale test scene: three spheres (Lambert, GGX, scattering skin) near each other.
fn small_scene() -> (StageGeometry, Camera) {
    let geom = StageGeometry::new(vec![
        sphere(Vec3::new(-0.06, 0.0, 0.0), 0.04, Material::Lambert { albedo: Vec3::splat(0.7) }),
        sphere(
            Vec3::new(0.05, 0.03, -0.02),
            0.035,
            Material::Ggx { alpha: 0.2, f0: 1.0, specular: Vec3::new(0.9, 0.6, 0.3), albedo: Vec3::ZERO },
        ),
        StageObject {
            name: "skin sphere".into(),
            mesh: TriMesh::uv_sphere(Vec3::new(0.0, -0.04, 0.03), 0.03, 40, 80),
            material: skin(Vec3::new(0.6, 0.4, 0.3), true),
        },
    ])
    .unwrap();
    let cam = Camera::look_at(Vec3::new(0.0, 0.05, 0.45), Vec3::ZERO, Vec3::Y, 35.0, 48, 40).unwrap();
    (geom, cam)
}

#[test]
fn the_image_under_two_lights_is_the_sum_of_the_olats() {
    let (geom, cam) = small_scene();
    let a: Light = PointLight::new(Vec3::new(0.3, 0.4, 0.5), Vec3::new(1.0, 0.8, 0.6)).unwrap().into();
    let b: Light = DirectionalLight::new(Vec3::new(-1.0, 0.2, -0.3), Vec3::new(0.5, 0.7, 1.0)).unwrap().into();
    let both = render(&geom, &cam, &[a, b], 4, 3).image;
    let sum = render(&geom, &cam, &[a], 4, 3).image.add(&render(&geom, &cam, &[b], 4, 3).image).unwrap();
    let peak = both.data.iter().map(|p| p.max_element()).fold(0.0, f32::max);
    assert!(peak > 0.0);
    assert!(both.max_abs_diff(&sum) <= 1e-5 * peak, "{} vs peak {peak}", both.max_abs_diff(&sum));
    // Sharing across cameras changes nothing: a prepared scene shades any camera's G-buffer.
    let lit = LitScene::prepare(&geom, &[a]);
    let g = GBuffer::trace(&geom, &cam, 4, 3);
    assert_eq!(lit.shade(&g), render(&geom, &cam, &[a], 4, 3).image);
}

#[test]
fn renders_are_deterministic_for_a_seed() {
    let (geom, cam) = small_scene();
    let l: Light = PointLight::new(Vec3::new(0.3, 0.4, 0.5), Vec3::ONE).unwrap().into();
    let dir = std::env::temp_dir().join(format!("rh-stage-det-{}", std::process::id()));
    let (p1, p2) = (dir.join("a.exr"), dir.join("b.exr"));
    rh_core::io::write_rgb(&p1, &render(&geom, &cam, &[l], 4, 11).image).unwrap();
    rh_core::io::write_rgb(&p2, &render(&geom, &cam, &[l], 4, 11).image).unwrap();
    assert_eq!(std::fs::read(&p1).unwrap(), std::fs::read(&p2).unwrap());
    // Another seed moves the jitter (silhouette pixels change).
    assert_ne!(render(&geom, &cam, &[l], 4, 12).image, render(&geom, &cam, &[l], 4, 11).image);
    std::fs::remove_dir_all(dir).ok();
}

/// A flattened ellipsoid: 40 × 40 mm across, `thickness` through z.
fn slab(thickness: f32, material: Material) -> StageObject {
    let mut m = TriMesh::uv_sphere(Vec3::ZERO, 1.0, 64, 128);
    for p in &mut m.positions {
        *p *= Vec3::new(0.02, 0.02, 0.5 * thickness);
    }
    m.recompute_normals();
    StageObject { name: "slab".into(), mesh: m, material }
}

#[test]
fn a_thin_slab_lit_from_behind_transmits_light_only_with_sss() {
    let albedo = Vec3::new(0.6, 0.4, 0.3);
    let cam = Camera::look_at(Vec3::new(0.0, 0.0, 0.2), Vec3::ZERO, Vec3::Y, 20.0, 16, 16).unwrap();
    let back: Light = DirectionalLight::new(-Vec3::Z, Vec3::splat(1.0)).unwrap().into();
    let front: Light = DirectionalLight::new(Vec3::Z, Vec3::splat(1.0)).unwrap().into();
    let centre = |sss: bool, light: Light| {
        let geom = StageGeometry::new(vec![slab(0.002, skin(albedo, sss))]).unwrap();
        let out = render(&geom, &cam, &[light], 1, 0);
        assert_eq!(out.mask.get(8, 8), 1.0);
        out.image.get(8, 8)
    };
    let lit = centre(true, front);
    let through = centre(true, back);
    let blocked = centre(false, back);
    assert_eq!(blocked, Vec3::ZERO, "no SSS: nothing reaches the unlit face");
    // With SSS a good part of the light crosses 2 mm, red most, blue least.
    assert!(through.x > 0.1 * lit.x, "{through} vs lit {lit}");
    assert!(through.x / lit.x > through.z / lit.z, "{through} vs {lit}");
    // A thick slab (2 cm) lets much less through, and almost no blue.
    let geom = StageGeometry::new(vec![slab(0.02, skin(albedo, true))]).unwrap();
    let thick = render(&geom, &cam, &[back], 1, 0).image.get(8, 8);
    assert!(thick.x < 0.25 * through.x && thick.z < 1e-3 * lit.z, "{thick} vs {through}");
}

#[test]
fn unlit_albedo_shows_the_material_albedo() {
    let albedo = Vec3::new(0.2, 0.4, 0.6);
    let geom = StageGeometry::new(vec![sphere(Vec3::ZERO, 1.0, Material::Lambert { albedo })]).unwrap();
    let cam = Camera::look_at(Vec3::new(0.0, 0.0, 4.0), Vec3::ZERO, Vec3::Y, 40.0, 32, 32).unwrap();
    let out = render_unlit_albedo_geometry(&geom, &cam, 4, 0);
    for (p, m) in out.image.data.iter().zip(&out.mask.data) {
        assert!((*p - albedo * *m).abs().max_element() < 1e-6);
    }
    assert!(out.mask.data.iter().any(|m| *m > 0.0 && *m < 1.0), "anti-aliased silhouette");
}

/// The ray-stream shading (points and samples) against its plain twin, one shadow ray at a time,
/// under many point and directional lights whose shadows the spheres cast on each other.
#[test]
fn stream_shading_matches_the_per_ray_reference() {
    let (geom, cam) = small_scene();
    let n = 48;
    let mut lights: Vec<Light> = (0..n)
        .map(|i| {
            // Fibonacci directions over the sphere.
            let z = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
            let phi = i as f32 * PI * (3.0 - 5f32.sqrt());
            let r = (1.0 - z * z).sqrt();
            let d = Vec3::new(r * phi.cos(), r * phi.sin(), z);
            DirectionalLight::new(d, Vec3::new(0.5, 0.4, 0.3)).unwrap().into()
        })
        .collect();
    for p in [Vec3::new(0.3, 0.4, 0.5), Vec3::new(-0.4, -0.1, 0.2), Vec3::new(0.2, -0.3, -0.4)] {
        lights.push(PointLight::new(p, Vec3::new(0.1, 0.08, 0.06)).unwrap().into());
    }
    // The scene shadows itself: some of the skin's points see some lights blocked.
    let (pos, nrm) = (&geom.mesh.positions, &geom.mesh.normals);
    let blocked = (0..pos.len())
        .step_by(7)
        .flat_map(|v| lights.iter().map(move |l| (v, l.incident(pos[v]))))
        .filter(|(v, inc)| nrm[*v].dot(inc.dir) > 0.0)
        .filter(|(v, inc)| {
            let o = pos[*v] + nrm[*v] * geom.ray_eps;
            geom.bvh.occluded(&Ray::new(o, inc.dir), 0.0, inc.distance - 2.0 * geom.ray_eps)
        })
        .count();
    assert!(blocked > 200, "only {blocked} shadowed point rays");

    let fast = rh_stage::render::ShadedPoints::prepare(&geom, &lights);
    let reference = rh_stage::render::ShadedPoints::prepare_reference(&geom, &lights);
    let peak = reference.irradiance.iter().map(|e| e.max_element()).fold(0.0, f32::max);
    let differ = fast
        .irradiance
        .iter()
        .zip(&reference.irradiance)
        .filter(|(a, b)| (**a - **b).abs().max_element() > 1e-6 * peak)
        .count();
    assert!(peak > 0.0 && differ * 1000 <= fast.irradiance.len(), "{differ} points differ");

    let lit = LitScene::prepare(&geom, &lights);
    for spp in [1, 4] {
        let g = GBuffer::trace(&geom, &cam, spp, 5);
        let (a, b) = (lit.shade(&g), lit.shade_reference(&g));
        let peak = b.data.iter().map(|p| p.max_element()).fold(0.0, f32::max);
        let differ = a.data.iter().zip(&b.data).filter(|(x, y)| (**x - **y).abs().max_element() > 1e-6 * peak).count();
        assert!(peak > 0.0 && differ * 200 <= a.data.len(), "spp {spp}: {differ} of {} pixels differ", a.data.len());
    }
}
