//! Properties of the built-in procedural hand: closed manifold bind mesh, LBS, mirror, poses,
//! UV atlas, joint quality, subjects and skin maps.

mod common;

use std::collections::HashSet;

use common::{left, right};
use glam::{Vec2, Vec3};
use rh_core::TriMesh;
use rh_hand::skinning::skin_positions_reference;
use rh_hand::*;

fn named_and_random() -> Vec<(String, Pose)> {
    let mut v: Vec<(String, Pose)> = pose_names().iter().map(|n| (n.to_string(), Pose::named(n).unwrap())).collect();
    v.extend((0..8).map(|s| (format!("random{s}"), random_pose(s))));
    v
}

#[test]
fn bind_mesh_is_a_large_closed_outward_manifold() {
    let m = right().bind_mesh();
    m.validate().unwrap();
    assert!(m.positions.len() >= 5000, "{} vertices", m.positions.len());
    assert!(m.non_manifold_edges().is_empty());
    assert!(m.signed_volume() > 0.0);
    // Euler characteristic 2: a closed surface of genus 0.
    let edges = m.triangles.len() * 3 / 2;
    assert_eq!(m.positions.len() as i64 - edges as i64 + m.triangles.len() as i64, 2);
    // Anatomical volume: a hand plus a short forearm stump is a few hundred cm³.
    let cm3 = m.signed_volume() * 1e6;
    assert!((250.0..700.0).contains(&cm3), "{cm3} cm³");
}

#[test]
fn wrist_to_middle_fingertip_is_17_to_20_cm() {
    let m = right().bind_mesh();
    let tip = m.positions.iter().map(|p| p.y).fold(f32::MIN, f32::max);
    assert!((0.17..=0.20).contains(&tip), "{tip} m");
    // The tip joint of the middle finger agrees with the surface.
    let tips = right().fingertips(&Pose::rest(), &RootTransform::IDENTITY);
    assert!((tips[2].y - tip).abs() < 0.006, "{} vs {tip}", tips[2].y);
    // Thumb to the +x side, palm faces +z: the palm surface is lighter than the back (below).
    assert!(tips[0].x > 0.05 && tips[4].x < -0.02);
}

#[test]
fn zero_pose_reproduces_the_bind_mesh() {
    let model = right();
    let posed = model.pose(&Pose::rest(), &RootTransform::IDENTITY);
    let bind = model.bind_mesh();
    assert_eq!(posed.triangles, bind.triangles);
    assert_eq!(posed.uv_triangles, bind.uv_triangles);
    let err = posed.positions.iter().zip(&bind.positions).map(|(a, b)| (*a - *b).length()).fold(0.0, f32::max);
    assert!(err < 1e-6, "{err}");
    let nerr = posed.normals.iter().zip(&bind.normals).map(|(a, b)| (*a - *b).length()).fold(0.0, f32::max);
    assert!(nerr < 1e-4, "{nerr}");
}

#[test]
fn skin_weights_sum_to_one_and_blend_at_joints() {
    let model = right();
    let w = model.skin_weights();
    w.validate(model.bind_mesh().positions.len(), model.rig().len()).unwrap();
    // Tip joints carry no weight; joints blend (some vertices have two or more influences).
    for t in model.tip_joints() {
        assert!((0..w.len()).all(|v| w.weight_of(v, t) == 0.0));
    }
    let blended = w.weights.iter().filter(|x| x[1] > 0.1).count();
    assert!(blended > w.len() / 10, "{blended}");
}

#[test]
fn pose_matches_the_reference_kernel_and_root_is_applied_after_lbs() {
    let model = right();
    let pose = random_pose(3);
    let root = RootTransform::from_euler_deg([10.0, -30.0, 70.0], Vec3::new(0.1, -0.2, 0.3));
    let posed = model.pose(&pose, &root);
    let mats = model.skinning_matrices(&pose, &RootTransform::IDENTITY);
    let reference = skin_positions_reference(&model.bind_mesh().positions, model.skin_weights(), &mats);
    let err = posed.positions.iter().zip(&reference).map(|(a, b)| (*a - root.apply(*b)).length()).fold(0.0, f32::max);
    assert!(err < 1e-5, "{err}");
}

#[test]
fn posed_mesh_stays_closed_outward_and_keeps_its_volume() {
    let model = right();
    let v0 = model.bind_mesh().signed_volume();
    for (name, pose) in named_and_random() {
        let m = model.pose(&pose, &RootTransform::IDENTITY);
        m.validate().unwrap();
        assert!(m.non_manifold_edges().is_empty(), "{name}");
        let r = m.signed_volume() / v0;
        assert!((0.85..1.1).contains(&r), "{name}: volume ratio {r}");
    }
}

#[test]
fn left_rest_mesh_is_the_mirrored_right_rest_mesh() {
    let (r, l) = (right(), left());
    let rm = r.pose(&Pose::rest(), &RootTransform::IDENTITY);
    let lm = l.pose(&Pose::rest(), &RootTransform::IDENTITY);
    assert_eq!(l.side(), Side::Left);
    for (a, b) in rm.positions.iter().zip(&lm.positions) {
        assert!((Vec3::new(-a.x, a.y, a.z) - *b).length() < 1e-5);
    }
    assert_eq!(rm.uvs, lm.uvs);
    assert!(lm.signed_volume() > 0.0 && lm.non_manifold_edges().is_empty());
    // Also posed: the left hand at θ is the mirror image of the right hand at θ.
    let p = random_pose(11);
    let (a, b) = (r.pose(&p, &RootTransform::IDENTITY), l.pose(&p, &RootTransform::IDENTITY));
    let err = a
        .positions
        .iter()
        .zip(&b.positions)
        .map(|(x, y)| (Vec3::new(-x.x, x.y, x.z) - *y).length())
        .fold(0.0, f32::max);
    assert!(err < 1e-5, "{err}");
    // Normals of the left hand point out too.
    let nr = b.normals.iter().zip(&a.normals).all(|(nl, nr)| (Vec3::new(-nr.x, nr.y, nr.z) - *nl).length() < 1e-3);
    assert!(nr);
}

/// Vertices of the palm's front surface (weighted to the wrist, normal towards +z).
fn palm_front(model: &HandModel, mesh: &TriMesh) -> Vec<Vec3> {
    let w = model.skin_weights();
    let bind = model.bind_mesh();
    (0..mesh.positions.len())
        .filter(|&v| w.weight_of(v, 1) > 0.6 && bind.normals[v].z > 0.7 && bind.positions[v].y > 0.02)
        .map(|v| mesh.positions[v])
        .collect()
}

fn nearest(points: &[Vec3], q: Vec3) -> f32 {
    points.iter().map(|p| (*p - q).length()).fold(f32::MAX, f32::min)
}

#[test]
fn fist_brings_fingertips_to_the_palm_and_spread_moves_them_apart() {
    let model = right();
    let id = RootTransform::IDENTITY;
    let rest = model.fingertips(&Pose::rest(), &id);
    let fist_pose = Pose::named("fist").unwrap();
    let fist = model.fingertips(&fist_pose, &id);
    let palm = palm_front(model, &model.pose(&fist_pose, &id));
    assert!(palm.len() > 100);
    for f in 1..5 {
        let d = nearest(&palm, fist[f]);
        assert!(d < 0.03, "finger {f}: {d} m from the palm in a fist");
        let d0 = nearest(&palm_front(model, &model.pose(&Pose::rest(), &id)), rest[f]);
        assert!(d0 > 0.06, "finger {f}: {d0} at rest");
    }
    // The thumb closes over the fingers.
    assert!((fist[0] - fist[2]).length() < 0.05, "{}", (fist[0] - fist[2]).length());
    let spread = model.fingertips(&Pose::named("spread").unwrap(), &id);
    for f in 0..4 {
        let (a, b) = ((rest[f] - rest[f + 1]).length(), (spread[f] - spread[f + 1]).length());
        assert!(b > a + 0.01, "digits {f},{}: {a} -> {b}", f + 1);
    }
    // Pinch and ok bring the thumb tip to the index tip.
    for name in ["pinch", "ok"] {
        let t = model.fingertips(&Pose::named(name).unwrap(), &id);
        assert!((t[0] - t[1]).length() < 0.03, "{name}: {}", (t[0] - t[1]).length());
    }
}

/// Strict 2D triangle overlap (interiors intersect), by separating axes with a tolerance so
/// that touching triangles (shared edges or vertices) do not count.
fn overlap(a: &[Vec2; 3], b: &[Vec2; 3], eps: f32) -> bool {
    for tri in [a, b] {
        for k in 0..3 {
            let e = tri[(k + 1) % 3] - tri[k];
            let n = Vec2::new(-e.y, e.x);
            let (amin, amax) = a.iter().map(|p| p.dot(n)).fold((f32::MAX, f32::MIN), |(l, h), x| (l.min(x), h.max(x)));
            let (bmin, bmax) = b.iter().map(|p| p.dot(n)).fold((f32::MAX, f32::MIN), |(l, h), x| (l.min(x), h.max(x)));
            let tol = eps * n.length();
            if amax <= bmin + tol || bmax <= amin + tol {
                return false;
            }
        }
    }
    true
}

#[test]
fn overlap_test_detects_overlap_and_ignores_touching() {
    let t = [Vec2::new(0.0, 0.0), Vec2::new(1.0, 0.0), Vec2::new(0.0, 1.0)];
    let shared_edge = [Vec2::new(1.0, 0.0), Vec2::new(1.0, 1.0), Vec2::new(0.0, 1.0)];
    let inside = [Vec2::new(0.1, 0.1), Vec2::new(0.3, 0.1), Vec2::new(0.1, 0.3)];
    let crossing = [Vec2::new(0.4, 0.4), Vec2::new(1.0, 1.0), Vec2::new(0.2, 0.9)];
    assert!(!overlap(&t, &shared_edge, 1e-6));
    assert!(overlap(&t, &inside, 1e-6));
    assert!(overlap(&t, &crossing, 1e-6));
}

#[test]
fn uv_atlas_has_no_overlaps_positive_areas_and_good_coverage() {
    let m = right().bind_mesh();
    assert_eq!(m.uv_triangles.len(), m.triangles.len());
    assert!(m.uvs.iter().all(|uv| uv.x >= 0.0 && uv.x <= 1.0 && uv.y >= 0.0 && uv.y <= 1.0));
    let tris: Vec<[Vec2; 3]> = (0..m.triangles.len()).map(|i| m.uv_corners(i)).collect();
    let mut total = 0.0;
    for t in &tris {
        let a = 0.5 * (t[1] - t[0]).perp_dot(t[2] - t[0]);
        assert!(a > 1e-9, "UV area {a}");
        total += a;
    }
    // Bucketed all-pairs test.
    let g = 128usize;
    let mut cells: Vec<Vec<u32>> = vec![Vec::new(); g * g];
    for (i, t) in tris.iter().enumerate() {
        let lo = t[0].min(t[1]).min(t[2]) * g as f32;
        let hi = t[0].max(t[1]).max(t[2]) * g as f32;
        for y in (lo.y as usize)..=(hi.y as usize).min(g - 1) {
            for x in (lo.x as usize)..=(hi.x as usize).min(g - 1) {
                cells[y * g + x].push(i as u32);
            }
        }
    }
    let mut seen = HashSet::new();
    let mut bad = 0;
    for c in &cells {
        for (k, &i) in c.iter().enumerate() {
            for &j in &c[k + 1..] {
                if seen.insert((i.min(j), i.max(j))) && overlap(&tris[i as usize], &tris[j as usize], 1e-7) {
                    bad += 1;
                }
            }
        }
    }
    assert_eq!(bad, 0, "{bad} overlapping UV triangle pairs");
    let layout = right().atlas().unwrap();
    assert!((total - layout.coverage()).abs() < 0.02, "{total} vs {}", layout.coverage());
    assert!(total > 0.75, "UV coverage {total}");
}

/// Joint quality at a pose: (smallest ratio posed/bind of the distance from a surface vertex
/// near a finger joint to that joint's centre, fraction of triangles whose normal turned
/// against the rotation of their dominant joint, smallest triangle-area ratio).
fn joint_quality(model: &HandModel, pose: &Pose) -> (f32, f32, f32) {
    let bind = model.bind_mesh();
    let posed = model.pose(pose, &RootTransform::IDENTITY);
    let mats = model.skinning_matrices(pose, &RootTransform::IDENTITY);
    let w = model.skin_weights();
    let rig = model.rig();
    let jp = rig.joint_positions(pose);
    let mut knuckle = f32::MAX;
    for (j, joint) in rig.joints().iter().enumerate() {
        if !matches!(joint.role, rig::JointRole::Digit { .. }) {
            continue;
        }
        let parent = joint.parent.unwrap_or(j);
        for v in 0..bind.positions.len() {
            let l = rig.rest_inverse(j).transform_point3(bind.positions[v]);
            let r = (l.x * l.x + l.z * l.z).sqrt();
            // Skin of the joint's own cross-section: close to the joint along the bone.
            if l.y.abs() < 0.6 * r && r < 0.016 && (w.weight_of(v, j) > 0.05 || w.weight_of(v, parent) > 0.05) {
                let d = (posed.positions[v] - jp[j]).length() / (bind.positions[v] - joint.position()).length();
                knuckle = knuckle.min(d);
            }
        }
    }
    let (mut amin, mut flipped) = (f32::MAX, 0usize);
    for t in &bind.triangles {
        let b = t.map(|v| bind.positions[v as usize]);
        let p = t.map(|v| posed.positions[v as usize]);
        let nb = (b[1] - b[0]).cross(b[2] - b[0]);
        let np = (p[1] - p[0]).cross(p[2] - p[0]);
        amin = amin.min(np.length() / nb.length());
        let rot = mats[w.dominant(t[0] as usize)].matrix3;
        if np.normalize().dot(Vec3::from(rot * glam::Vec3A::from(nb.normalize()))) < 0.0 {
            flipped += 1;
        }
    }
    (knuckle, flipped as f32 / bind.triangles.len() as f32, amin)
}

#[test]
fn joints_keep_their_shape_no_candy_wrapper_no_inverted_triangles() {
    let model = right();
    for (name, pose) in named_and_random() {
        let (knuckle, flipped, amin) = joint_quality(model, &pose);
        // A collapsing knuckle or a candy wrapper pulls the skin towards the joint centre.
        assert!(knuckle > 0.4, "{name}: skin came to {knuckle} of its distance to a joint centre");
        // Only the inner creases of strongly flexed joints (where real skin folds) may fold.
        let strong = pose.theta.iter().any(|t| *t > 1.3);
        let limit = if strong { 0.008 } else { 0.003 };
        assert!(flipped < limit, "{name}: {flipped} of the triangles flipped");
        assert!(amin > 0.0, "{name}: degenerate triangle");
    }
    // The measure does see a collapse: the index PIP bent far past its limit (pose() does not
    // clamp) folds the finger onto itself.
    let mut broken = Pose::rest();
    broken.theta[2] = 3.0;
    let (knuckle, flipped, _) = joint_quality(model, &broken);
    assert!(knuckle < 0.4 || flipped > 0.003, "{knuckle} {flipped}");
}

#[test]
fn presets_are_distinct_valid_subjects() {
    let mut lengths = Vec::new();
    for i in 0..4 {
        let p = SubjectParams::preset(i);
        let m = HandModel::procedural(&p, Side::Right);
        let b = m.bind_mesh();
        assert!(b.non_manifold_edges().is_empty() && b.signed_volume() > 0.0, "preset {i}");
        let len = b.positions.iter().map(|p| p.y).fold(f32::MIN, f32::max);
        assert!((0.15..0.22).contains(&len), "preset {i}: {len}");
        lengths.push((len, p.skin_tone));
    }
    for i in 0..4 {
        for j in i + 1..4 {
            let (a, b) = (lengths[i], lengths[j]);
            let tone = (Vec3::from(a.1) - Vec3::from(b.1)).length();
            assert!((a.0 - b.0).abs() > 0.002 || tone > 0.05, "presets {i} and {j} are alike");
        }
    }
    assert_ne!(SubjectParams::preset(5), SubjectParams::preset(6));
    assert_eq!(SubjectParams::preset(0), SubjectParams::default_subject());
}

#[test]
fn extreme_and_non_finite_subject_parameters_still_give_a_valid_hand() {
    let mut lo = SubjectParams::default_subject();
    lo.scale = 0.0;
    lo.palm_width = -3.0;
    lo.palm_length = 0.1;
    lo.finger_length = [0.0; 5];
    lo.finger_thickness = 0.0;
    let mut hi = SubjectParams::default_subject();
    hi.scale = 10.0;
    hi.palm_width = 9.0;
    hi.palm_length = 9.0;
    hi.finger_length = [9.0; 5];
    hi.finger_thickness = 9.0;
    hi.skin_tone = [5.0, -1.0, f32::NAN];
    let mut nan = SubjectParams::default_subject();
    nan.scale = f32::NAN;
    nan.finger_length[2] = f32::INFINITY;
    for p in [lo, hi, nan] {
        let m = HandModel::try_procedural(&p, Side::Left, AtlasKind::default()).unwrap();
        let b = m.bind_mesh();
        assert!(b.non_manifold_edges().is_empty() && b.signed_volume() > 0.0);
        assert!(m.skin().albedo.first_non_finite().is_none());
    }
}

#[test]
fn skin_maps_have_a_lighter_palm_glossy_nails_and_plausible_roughness() {
    let model = right();
    let m = model.bind_mesh();
    let skin = model.skin();
    let w = model.skin_weights();
    let (mut palm, mut back, mut np, mut nb) = (Vec3::ZERO, Vec3::ZERO, 0.0, 0.0);
    let mut nail_uvs = 0;
    for (i, t) in m.triangles.iter().enumerate() {
        let c = m.uv_corners(i);
        let uv = (c[0] + c[1] + c[2]) / 3.0;
        let n = m.normals[t[0] as usize];
        let p = m.positions[t[0] as usize];
        if w.weight_of(t[0] as usize, 1) > 0.9 && p.y > 0.02 && p.y < 0.07 {
            if n.z > 0.8 {
                palm += skin.albedo_at(uv);
                np += 1.0;
                assert!(skin.nail_at(uv) < 0.01);
            } else if n.z < -0.8 {
                back += skin.albedo_at(uv);
                nb += 1.0;
            }
        }
        if skin.nail_at(uv) > 0.9 {
            nail_uvs += 1;
            assert!(n.z < 0.0, "nail on the palm side at {p}");
            assert!(skin.roughness_at(uv) < 0.15);
        }
    }
    let (palm, back) = (palm / np, back / nb);
    assert!(palm.x > back.x * 1.05, "palm {palm} vs back {back}");
    assert!(nail_uvs > 50, "{nail_uvs} nail triangles");
    let r = &skin.roughness.data;
    let skin_r: Vec<f32> = r.iter().copied().filter(|v| *v > 0.3).collect();
    assert!(skin_r.len() > r.len() / 2);
    assert!(skin_r.iter().all(|v| *v <= 0.55));
    // Deterministic.
    let again = HandModel::procedural(&SubjectParams::default_subject(), Side::Right);
    assert_eq!(again.skin().albedo, skin.albedo);
}
