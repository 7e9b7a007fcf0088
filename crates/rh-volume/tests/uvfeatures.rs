//! Student UV features against their definition: an unoccluded sphere's lobes in closed form and
//! visibility against brute-force ray casting.

mod common;

use common::{Lcg, two_spheres};
use glam::Vec3;
use rh_core::bvh::intersect_brute_force;
use rh_core::{Ray, TriMesh};
use rh_light::DirectionalLight;
use rh_volume::uvfeatures::{DEFAULT_OFFSET, STUDENT_CHANNELS, StudentUv};

/// The 128 cell centres of an 8 × 16 lat-long map, where an environment map's lights lie.
fn cell_directions() -> Vec<Vec3> {
    (0..128)
        .map(|i| {
            let theta = std::f32::consts::PI * ((i / 16) as f32 + 0.5) / 8.0;
            let phi = 2.0 * std::f32::consts::PI * ((i % 16) as f32 + 0.5) / 16.0;
            Vec3::new(theta.sin() * phi.sin(), theta.cos(), -theta.sin() * phi.cos())
        })
        .collect()
}

#[test]
fn single_light_on_a_sphere_gives_the_closed_form_lobes() {
    let m = TriMesh::uv_sphere(Vec3::ZERO, 0.05, 48, 96);
    let res = 8;
    let uv = StudentUv::new(&[&m], res, DEFAULT_OFFSET).unwrap();
    let cam = Vec3::new(0.1, 0.3, 0.5);
    let light = DirectionalLight::new(Vec3::new(0.2, 1.0, 0.4), Vec3::new(2.0, 1.0, 0.5)).unwrap();
    let f = uv.features_traced(cam, &[light]).unwrap();
    assert_eq!(f.len(), STUDENT_CHANNELS * res * res);
    let plane = res * res;
    let mut lit = 0;
    for t in 0..plane {
        let (p, n) = uv.points[t].unwrap();
        let v = (cam - p).normalize();
        let r = 2.0 * n.dot(v) * n - v;
        let nl = n.dot(light.direction).max(0.0);
        let rl = if nl > 0.0 { r.dot(light.direction).max(0.0) } else { 0.0 };
        let want = [nl, rl, rl.powi(16), rl.powi(32)];
        for (g, w) in want.iter().enumerate() {
            for c in 0..3 {
                // Normalised by Σ E per channel: a single light gives the lobe itself.
                let got = f[(g * 3 + c) * plane + t];
                assert!((got - w).abs() < 1e-4, "texel {t} lobe {g}: {got} vs {w}");
            }
        }
        lit += (nl > 0.0) as usize;
    }
    assert!(lit > 10 && lit < plane - 10);
}

#[test]
fn visibility_matches_brute_force_ray_casting() {
    let meshes = two_spheres();
    let refs: Vec<_> = meshes.iter().collect();
    let uv = StudentUv::new(&refs, 8, DEFAULT_OFFSET).unwrap();
    let mut rng = Lcg(5);
    let dirs: Vec<Vec3> =
        (0..70).map(|_| Vec3::new(rng.next() - 0.5, rng.next() - 0.5, rng.next() - 0.5).normalize()).collect();
    let vis = uv.visibility(&dirs);
    let mut all = TriMesh::default();
    for m in &meshes {
        all.append(m);
    }
    let (mut occluded_by_other, mut checked) = (0, 0);
    for (t, pt) in uv.points.iter().enumerate() {
        let Some((p, n)) = pt else { continue };
        for (l, d) in dirs.iter().enumerate() {
            let want = n.dot(*d) > 0.0
                && intersect_brute_force(&all, &Ray::new(*p + *n * DEFAULT_OFFSET, *d), 0.0, f32::INFINITY).is_none();
            assert_eq!(vis.get(t, l), want, "texel {t}, light {l}");
            occluded_by_other += (n.dot(*d) > 0.0 && !want) as usize;
            checked += 1;
        }
    }
    assert!(checked > 5000 && occluded_by_other > 20, "{occluded_by_other} inter-object shadows in {checked}");
    // Features: a light no texel sees contributes nothing; visibility-weighted sums stay in [0, 1].
    let lights: Vec<DirectionalLight> = dirs.iter().map(|d| DirectionalLight::new(*d, Vec3::ONE).unwrap()).collect();
    let f = uv.features(Vec3::new(0.0, 0.2, 0.6), &lights, &vis).unwrap();
    assert!(f.iter().all(|v| (0.0..=1.0 + 1e-5).contains(v)));
    assert!(uv.features(Vec3::ZERO, &lights[1..], &vis).is_err());
}

#[test]
fn stream_visibility_matches_the_per_ray_reference_on_posed_hands() {
    let model = rh_hand::HandModel::load("procedural", rh_hand::Side::Right).unwrap();
    let dirs = cell_directions();
    let (mut rays, mut differ, mut shadowed) = (0usize, 0usize, 0usize);
    for seed in 0..3 {
        let mesh = model.pose(&rh_hand::random_pose(seed), &rh_hand::RootTransform::default());
        let uv = StudentUv::new(&[&mesh], 32, DEFAULT_OFFSET).unwrap();
        let (fast, reference) = (uv.visibility(&dirs), uv.visibility_reference(&dirs));
        for (t, pt) in uv.points.iter().enumerate() {
            let Some((_, n)) = pt else {
                assert!((0..dirs.len()).all(|l| !fast.get(t, l)), "an uncovered texel sees no light");
                continue;
            };
            for (l, d) in dirs.iter().enumerate() {
                if n.dot(*d) <= 0.0 {
                    assert!(!fast.get(t, l), "a light below the horizon is not seen");
                    continue;
                }
                rays += 1;
                shadowed += !reference.get(t, l) as usize;
                differ += (fast.get(t, l) != reference.get(t, l)) as usize;
            }
        }
    }
    // The hand shadows itself often enough for the comparison to mean something, and only
    // rays grazing an edge may round differently.
    assert!(shadowed * 20 > rays, "{shadowed} of {rays} rays shadowed");
    assert!(differ * 2000 <= rays, "{differ} of {rays} rays differ");
}

/// Visibility toward a reordering of the directions, taken from the bits already traced, equals
/// tracing the reordered directions (a rotated map's cells are the same directions in another
/// order); a selection keeps only its lights and an index out of range is refused.
#[test]
fn remapped_visibility_equals_tracing_the_reordered_directions() {
    let model = rh_hand::HandModel::load("procedural", rh_hand::Side::Right).unwrap();
    let mesh = model.pose(&rh_hand::random_pose(7), &rh_hand::RootTransform::default());
    let uv = StudentUv::new(&[&mesh], 16, DEFAULT_OFFSET).unwrap();
    let dirs = cell_directions();
    let base = uv.visibility(&dirs);
    // A rotation by five columns, then a selection of 70 lights in a scrambled order.
    let rotated: Vec<usize> = (0..128).map(|i| i / 16 * 16 + (i % 16 + 5) % 16).collect();
    let selected: Vec<usize> = (0..70).map(|i| (i * 37 + 11) % 128).collect();
    for from in [rotated, selected] {
        let got = base.remapped(&from).unwrap();
        let want = uv.visibility(&from.iter().map(|&j| dirs[j]).collect::<Vec<_>>());
        assert_eq!(got.lights, from.len());
        let (mut seen, mut checked) = (0, 0);
        for t in 0..uv.points.len() {
            for i in 0..from.len() {
                assert_eq!(got.get(t, i), want.get(t, i), "texel {t}, light {i}");
                seen += got.get(t, i) as usize;
                checked += 1;
            }
        }
        assert!(seen * 10 > checked && seen * 10 < 9 * checked, "{seen} of {checked} visible");
    }
    assert!(base.remapped(&[0, 128]).is_err());
}

/// A mesh that is not closed (a sphere with a cap of triangles removed) gets no culling: rays
/// from texels by the rim that enter the hole meet the inside of the far wall from behind, and
/// must still count it. Its visibility equals the per-ray reference.
#[test]
fn open_meshes_are_traced_without_culling() {
    let mut open = TriMesh::uv_sphere(Vec3::ZERO, 0.05, 24, 48);
    let keep: Vec<[u32; 3]> = (0..open.triangles.len())
        .filter(|&i| open.corners(i).iter().all(|p| p.y < 0.035))
        .map(|i| open.triangles[i])
        .collect();
    let keep_uv: Vec<[u32; 3]> = (0..open.triangles.len())
        .filter(|&i| open.corners(i).iter().all(|p| p.y < 0.035))
        .map(|i| open.uv_triangles[i])
        .collect();
    (open.triangles, open.uv_triangles) = (keep, keep_uv);
    assert!(!open.non_manifold_edges().is_empty(), "the cap is gone");
    let other = TriMesh::uv_sphere(Vec3::new(0.08, 0.03, 0.0), 0.03, 16, 32);
    let uv = StudentUv::new(&[&open, &other], 16, DEFAULT_OFFSET).unwrap();
    let mut rng = Lcg(11);
    let dirs: Vec<Vec3> =
        (0..96).map(|_| Vec3::new(rng.next() - 0.5, rng.next() - 0.5, rng.next() - 0.5).normalize()).collect();
    let (fast, reference) = (uv.visibility(&dirs), uv.visibility_reference(&dirs));
    let (mut rays, mut differ, mut shadowed) = (0usize, 0usize, 0usize);
    for (t, pt) in uv.points.iter().enumerate() {
        let Some((_, n)) = pt else { continue };
        for (l, d) in dirs.iter().enumerate() {
            if n.dot(*d) > 0.0 {
                rays += 1;
                shadowed += !reference.get(t, l) as usize;
                differ += (fast.get(t, l) != reference.get(t, l)) as usize;
            }
        }
    }
    assert!(shadowed * 20 > rays && rays > 10_000, "{shadowed} of {rays} rays shadowed");
    assert!(differ * 2000 <= rays, "{differ} of {rays} rays differ");
}

/// Texel points from texel maps located once per hand model (the atlas does not move with the
/// pose) equal texel points located again on every posed mesh, bit for bit, and so does their
/// visibility; a hand template keeps one map per resolution, and a map refuses a mesh of another
/// topology.
#[test]
fn texel_maps_located_once_give_the_points_located_per_pose() {
    use rh_core::bvh::TriangleBvh;
    use rh_hand::{HandModel, RootTransform, Side, random_pose};
    use rh_volume::uvfeatures::TexelAnchors;
    use rh_volume::{GridConfig, HandTemplate, SurfaceParts};
    let models = [Side::Right, Side::Left].map(|s| HandModel::load("procedural", s).unwrap());
    let res = 16;
    let maps: Vec<TexelAnchors> = models.iter().map(|m| TexelAnchors::new(m.bind_mesh(), res).unwrap()).collect();
    let dirs = cell_directions();
    for seed in 0..2 {
        let posed: Vec<TriMesh> = models
            .iter()
            .zip([-0.06f32, 0.06])
            .map(|(m, x)| {
                let root = RootTransform { translation: Vec3::new(x, 0.0, 0.0), ..Default::default() };
                m.pose(&random_pose(seed), &root)
            })
            .collect();
        let refs: Vec<&TriMesh> = posed.iter().collect();
        let located = StudentUv::new(&refs, res, DEFAULT_OFFSET).unwrap();
        let mut all = TriMesh::default();
        refs.iter().for_each(|m| all.append(m));
        let mut bvh = TriangleBvh::new(&all);
        bvh.set_closed(refs.iter().all(|m| m.bounds_solids()));
        let kept = StudentUv::with_anchors(&refs, &maps.iter().collect::<Vec<_>>(), DEFAULT_OFFSET, bvh).unwrap();
        assert!(located.points.iter().filter(|p| p.is_some()).count() > located.points.len() / 2);
        assert_eq!(format!("{:?}", kept.points), format!("{:?}", located.points), "pose {seed}");
        let (a, b) = (kept.visibility(&dirs), located.visibility(&dirs));
        for t in 0..kept.points.len() {
            assert!((0..dirs.len()).all(|l| a.get(t, l) == b.get(t, l)), "pose {seed}, texel {t}");
        }
    }
    // A template locates its map once per resolution.
    let bind = models[0].bind_mesh();
    let parts = SurfaceParts { label: vec![0; bind.triangles.len()], parent: vec![None] };
    let template = HandTemplate::new(bind, &parts, 8, 4, &GridConfig::default()).unwrap();
    let posed = models[0].pose(&random_pose(7), &RootTransform::default());
    let first = template.texel_anchors(&posed, res).unwrap();
    assert!(std::sync::Arc::ptr_eq(&first, &template.clone().texel_anchors(bind, res).unwrap()));
    assert_eq!(template.texel_anchors(bind, 8).unwrap().res, 8);
    // Another topology is refused, by the template and by the points.
    let sphere = TriMesh::uv_sphere(Vec3::ZERO, 0.05, 12, 24);
    assert!(template.texel_anchors(&sphere, 4).is_err());
    let sphere_map = TexelAnchors::new(&sphere, res).unwrap();
    let err = StudentUv::with_anchors(&[&posed], &[&sphere_map], DEFAULT_OFFSET, TriangleBvh::new(&posed))
        .err()
        .expect("a map of another mesh is refused");
    assert!(err.to_string().contains("meshes[0]"), "{err}");
}
