//! glTF import of the shared WebXR hands: counts, canonical frame, weights, closure, mirror
//! consistency, posing, and errors (never panics) on corrupt input.

mod common;

use common::{hands_dir, temp_dir};
use glam::Vec3;
use rh_hand::gltf_import::{WEBXR_JOINTS, read_skinned_mesh};
use rh_hand::*;

#[test]
fn shared_hands_have_the_documented_counts() {
    for f in ["right.glb", "left.glb"] {
        let raw = read_skinned_mesh(&hands_dir().join(f)).unwrap();
        assert_eq!(raw.positions.len(), 1360, "{f}");
        assert_eq!(raw.triangles.len(), 2314, "{f}");
        assert_eq!(raw.joint_names.len(), 25, "{f}");
        for n in WEBXR_JOINTS {
            assert!(raw.joint_names.iter().any(|j| j == n), "{f}: {n}");
        }
    }
    // The two files list joints in different orders.
    let r = read_skinned_mesh(&hands_dir().join("right.glb")).unwrap();
    let l = read_skinned_mesh(&hands_dir().join("left.glb")).unwrap();
    assert_ne!(r.joint_names, l.joint_names);
}

#[test]
fn imported_hands_are_closed_canonical_and_weighted() {
    for (f, side) in [("right.glb", Side::Right), ("left.glb", Side::Left)] {
        let m = HandModel::from_gltf(&hands_dir().join(f), side).unwrap();
        let b = m.bind_mesh();
        assert_eq!(b.triangles.len(), 2314);
        assert!(b.positions.len() < 1360, "seam vertices were merged");
        assert!(b.non_manifold_edges().is_empty(), "{f} is not closed after merging");
        assert!(b.signed_volume() > 0.0, "{f}");
        assert_eq!(m.rig().len(), 25);
        m.skin_weights().validate(b.positions.len(), 25).unwrap();
        // Tips carry no weight.
        for t in m.tip_joints() {
            assert!((0..b.positions.len()).all(|v| m.skin_weights().weight_of(v, t) == 0.0));
        }
        // Canonical frame: wrist at the origin, middle MCP on +y, thumb towards +x (right) or
        // -x (left), palm +z (the fingers of the bind pose curl towards +z).
        let j = m.joint_positions(&Pose::rest(), &RootTransform::IDENTITY);
        assert!(j[0].length() < 1e-5);
        assert!(j[11].x.abs() < 1e-4 && j[11].z.abs() < 1e-4 && j[11].y > 0.05, "{}", j[11]);
        let tips = m.fingertips(&Pose::rest(), &RootTransform::IDENTITY);
        assert!(tips[0].x * side.sign() > 0.03, "{f}: thumb {}", tips[0]);
        assert!((0.15..0.22).contains(&tips[2].y), "{f}: middle tip {}", tips[2]);
        // Zero pose reproduces the bind mesh; a fist closes the hand.
        let posed = m.pose(&Pose::rest(), &RootTransform::IDENTITY);
        let err = posed.positions.iter().zip(&b.positions).map(|(a, c)| (*a - *c).length()).fold(0.0, f32::max);
        assert!(err < 1e-6);
        let fist = m.fingertips(&Pose::named("fist").unwrap(), &RootTransform::IDENTITY);
        for f in 1..5 {
            assert!(fist[f].distance(j[0]) < tips[f].distance(j[0]) - 0.04, "digit {f} did not close");
            assert!(fist[f].z > 0.0, "digit {f} curls to the palm side");
        }
        let p = m.pose(&Pose::named("fist").unwrap(), &RootTransform::IDENTITY);
        assert!(p.signed_volume() > 0.0 && p.non_manifold_edges().is_empty());
        // Skin regions from bind geometry: nails exist, only on the back of the hand.
        let skin = m.skin();
        let mut nails = 0;
        for (i, t) in b.triangles.iter().enumerate() {
            let c = b.uv_corners(i);
            if skin.nail_at((c[0] + c[1] + c[2]) / 3.0) > 0.9 {
                nails += 1;
                assert!(b.normals[t[0] as usize].z < 0.3, "{f}: nail on the palm side");
            }
        }
        assert!(nails > 5, "{f}: {nails} nail triangles");
    }
}

#[test]
fn left_and_right_files_are_mirror_images() {
    let r = HandModel::from_gltf(&hands_dir().join("right.glb"), Side::Right).unwrap();
    // The left file loaded as a right hand is mirrored into a right hand.
    let l = HandModel::from_gltf(&hands_dir().join("left.glb"), Side::Right).unwrap();
    let (a, b) = (&r.bind_mesh().positions, &l.bind_mesh().positions);
    let worst = a.iter().map(|p| b.iter().map(|q| p.distance(*q)).fold(f32::MAX, f32::min)).fold(0.0, f32::max);
    assert!(worst < 0.004, "mirror mismatch {worst} m");
    let (ja, jb) = (
        r.joint_positions(&Pose::rest(), &RootTransform::IDENTITY),
        l.joint_positions(&Pose::rest(), &RootTransform::IDENTITY),
    );
    for k in 0..25 {
        assert!(ja[k].distance(jb[k]) < 0.01, "joint {k}: {} vs {}", ja[k], jb[k]);
    }
    // And the same file as a left hand is its exact mirror.
    let rl = HandModel::from_gltf(&hands_dir().join("right.glb"), Side::Left).unwrap();
    for (p, q) in r.bind_mesh().positions.iter().zip(&rl.bind_mesh().positions) {
        assert!((Vec3::new(-p.x, p.y, p.z) - *q).length() < 1e-6);
    }
}

#[test]
fn corrupt_truncated_and_missing_files_are_errors() {
    let bytes = std::fs::read(hands_dir().join("right.glb")).unwrap();
    let dir = temp_dir("gltf_corrupt");
    let mut cases: Vec<(String, Vec<u8>)> = vec![
        ("empty".into(), vec![]),
        ("garbage".into(), (0..5000u32).map(|i| (i.wrapping_mul(2654435761) >> 13) as u8).collect()),
        ("header_only".into(), bytes[..12].to_vec()),
        ("bad_json".into(), {
            let mut b = bytes.clone();
            b[30] = b'#';
            b
        }),
    ];
    for cut in [20, 100, 1000, bytes.len() / 2, bytes.len() - 100, bytes.len() - 1] {
        cases.push((format!("cut{cut}"), bytes[..cut].to_vec()));
    }
    for (name, data) in &cases {
        let p = dir.join(format!("{name}.glb"));
        std::fs::write(&p, data).unwrap();
        let r = HandModel::from_gltf(&p, Side::Right);
        let e = r.err().unwrap_or_else(|| panic!("{name} loaded"));
        assert!(e.to_string().contains(&format!("{name}.glb")), "{name}: {e}");
    }
    assert!(HandModel::from_gltf(&dir.join("missing.glb"), Side::Right).is_err());
    assert!(HandModel::load(&dir.join("missing.glb").display().to_string(), Side::Right).is_err());
    assert!(HandModel::load("nonsense", Side::Right).is_err());
    assert!(HandModel::load("procedural:x", Side::Right).is_err());
    assert_eq!(HandModel::load("procedural:2", Side::Left).unwrap().name(), "subject2");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_poses_are_errors() {
    assert!(Pose::from_slice(&[0.0; 24]).is_err());
    let mut v = vec![0.0; 25];
    v[3] = f64::NAN;
    assert!(Pose::from_slice(&v).is_err());
    let dir = temp_dir("gltf_pose");
    let f = dir.join("theta.json");
    std::fs::write(&f, "[1, 2, \"three\"]").unwrap();
    assert!(Pose::from_json_file(&f).is_err());
    std::fs::write(&f, format!("[{}]", vec!["0.1"; 25].join(","))).unwrap();
    assert!(Pose::from_json_file(&f).is_ok());
    std::fs::remove_dir_all(&dir).ok();
}
