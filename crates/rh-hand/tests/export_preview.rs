//! Exporters (OBJ, PLY, GLB round trips, same topology for every pose) and the preview render.

mod common;

use common::{right, temp_dir};
use glam::Vec3;
use rh_hand::export::{split_at_seams, write_mesh};
use rh_hand::preview::{PREVIEW_BACKGROUND, PreviewItem, framing_camera, render_preview, write_preview};
use rh_hand::*;

#[test]
fn obj_ply_glb_round_trip_with_the_same_topology_for_every_pose() {
    let dir = temp_dir("export");
    let model = right();
    let poses = [Pose::rest(), Pose::named("fist").unwrap()];
    let mut faces: Vec<Vec<String>> = Vec::new();
    for (k, pose) in poses.iter().enumerate() {
        let m = model.pose(pose, &RootTransform::from_euler_deg([0.0, 30.0, 0.0], Vec3::X));
        // OBJ
        let obj = dir.join(format!("p{k}.obj"));
        write_mesh(&obj, &m).unwrap();
        let text = std::fs::read_to_string(&obj).unwrap();
        let count = |p: &str| text.lines().filter(|l| l.starts_with(p)).count();
        assert_eq!(count("v "), m.positions.len());
        assert_eq!(count("vt "), m.uvs.len());
        assert_eq!(count("vn "), m.normals.len());
        assert_eq!(count("f "), m.triangles.len());
        let first_v: Vec<f32> =
            text.lines().find(|l| l.starts_with("v ")).unwrap()[2..].split(' ').map(|x| x.parse().unwrap()).collect();
        assert!((Vec3::from_slice(&first_v) - m.positions[0]).length() < 1e-6);
        faces.push(text.lines().filter(|l| l.starts_with("f ")).map(str::to_string).collect());
        // PLY
        let ply = dir.join(format!("p{k}.ply"));
        write_mesh(&ply, &m).unwrap();
        let text = std::fs::read_to_string(&ply).unwrap();
        assert!(text.contains(&format!("element vertex {}", m.positions.len())));
        assert!(text.contains(&format!("element face {}", m.triangles.len())));
        let body = text.split("end_header\n").nth(1).unwrap();
        assert_eq!(body.lines().count(), m.positions.len() + m.triangles.len());
        // GLB, read back with the gltf crate.
        let glb = dir.join(format!("p{k}.glb"));
        write_mesh(&glb, &m).unwrap();
        let (doc, buffers, _) = gltf::import(&glb).unwrap();
        let prim = doc.meshes().next().unwrap().primitives().next().unwrap();
        let reader = prim.reader(|b| Some(&buffers[b.index()].0[..]));
        let pos: Vec<Vec3> = reader.read_positions().unwrap().map(Vec3::from_array).collect();
        let uvs: Vec<[f32; 2]> = reader.read_tex_coords(0).unwrap().into_f32().collect();
        let idx: Vec<u32> = reader.read_indices().unwrap().into_u32().collect();
        let split = split_at_seams(&m);
        assert_eq!(pos.len(), split.positions.len());
        assert!(pos.len() > m.positions.len(), "seams duplicate vertices");
        assert_eq!(idx.len(), 3 * m.triangles.len());
        for (t, tri) in m.triangles.iter().enumerate().step_by(97) {
            for c in 0..3 {
                let v = idx[3 * t + c] as usize;
                assert!((pos[v] - m.positions[tri[c] as usize]).length() < 1e-6);
                let uv = m.uvs[m.uv_triangles[t][c] as usize];
                assert!((uv.x - uvs[v][0]).abs() < 1e-6 && (uv.y - uvs[v][1]).abs() < 1e-6);
            }
        }
    }
    assert_eq!(faces[0], faces[1], "OBJ topology depends on the pose");
    assert!(write_mesh(&dir.join("x.stl"), &right().bind_mesh().clone()).is_err());
    // Atomic writes leave no temporary files behind.
    assert!(std::fs::read_dir(&dir).unwrap().all(|e| !e.unwrap().file_name().to_string_lossy().ends_with(".tmp")));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn previews_of_every_named_pose_show_a_hand() {
    let dir = temp_dir("preview");
    let model = right();
    let mut coverage = Vec::new();
    for name in pose_names() {
        let m = model.pose(&Pose::named(name).unwrap(), &RootTransform::IDENTITY);
        let cam = framing_camera(&[&m], Vec3::NEG_Z, Vec3::Y, 96, 96).unwrap();
        let items = [PreviewItem::new(&m, Some(model.skin()))];
        let img = render_preview(&items, &cam);
        let fg = img.data.iter().filter(|p| **p != PREVIEW_BACKGROUND).count() as f32 / img.data.len() as f32;
        assert!((0.08..0.8).contains(&fg), "{name}: foreground {fg}");
        // Shaded skin: foreground pixels are warm (red > blue) and not all the same.
        let fgp: Vec<Vec3> = img.data.iter().copied().filter(|p| *p != PREVIEW_BACKGROUND).collect();
        assert!(fgp.iter().all(|p| p.x >= p.z && p.is_finite()));
        let (lo, hi) = fgp.iter().fold((f32::MAX, 0.0f32), |(l, h), p| (l.min(p.x), h.max(p.x)));
        assert!(hi > 1.5 * lo, "{name}: flat shading {lo}..{hi}");
        let path = dir.join(format!("{name}.png"));
        write_preview(&path, &items, &cam).unwrap();
        assert!(std::fs::metadata(&path).unwrap().len() > 500);
        coverage.push(fg);
    }
    // A fist covers less of its (framed) image than an open hand seen from the palm... not
    // necessarily; but poses differ, so coverages differ.
    assert!(coverage.iter().any(|c| (c - coverage[0]).abs() > 0.02));
    // Two hands in one image.
    let l = common::left();
    let both = sequence(SequenceKind::Both, 1, 3);
    let meshes: Vec<_> = both[0]
        .hands
        .iter()
        .map(|h| if h.side == Side::Right { model.pose(&h.pose, &h.root) } else { l.pose(&h.pose, &h.root) })
        .collect();
    let cam = framing_camera(&[&meshes[0], &meshes[1]], Vec3::NEG_Z, Vec3::Y, 96, 96).unwrap();
    let items: Vec<PreviewItem> = meshes.iter().map(|m| PreviewItem::new(m, Some(model.skin()))).collect();
    write_preview(&dir.join("both.png"), &items, &cam).unwrap();
    std::fs::remove_dir_all(&dir).ok();
}
