//! Scene files: a full scene loads and renders; bad files give clear errors naming the file and
//! the field.

use std::path::{Path, PathBuf};

use glam::Vec3;
use rh_stage::{Scene, SceneLight, render_unlit_albedo};

fn envmaps() -> PathBuf {
    rh_core::assets::require("envmaps").unwrap().canonicalize().unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rh-stage-scene-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

const CUBE: &str = "v -1 -1 -1\nv 1 -1 -1\nv 1 1 -1\nv -1 1 -1\nv -1 -1 1\nv 1 -1 1\nv 1 1 1\nv -1 1 1\n\
f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 3 4 8 7\nf 2 3 7 6\nf 1 5 8 4\n";

fn full_scene(dir: &Path) -> String {
    std::fs::write(dir.join("cube.obj"), CUBE).unwrap();
    let env = envmaps().join("studio.hdr");
    format!(
        r#"{{
  "camera": {{"origin": [0, 0.05, 0.6], "target": [0, 0.05, 0], "up": [0, 1, 0], "fov_x_deg": 40, "width": 24, "height": 24}},
  "objects": [
    {{"sphere": {{"center": [0.12, 0, 0], "radius": 0.03}}, "material": {{"lambert": {{"albedo": [0.8, 0.8, 0.8]}}}}}},
    {{"mesh": "cube.obj", "material": {{"ggx": {{"alpha": 0.3, "f0": 1.0, "specular": [0.9, 0.6, 0.3], "albedo": [0, 0, 0]}}}}}},
    {{"hand": {{"subject": "procedural", "side": "right", "pose": "fist",
               "root": {{"rotation_deg": [0, 0, 0], "translation": [0, 0, 0]}}}}}}
  ],
  "lights": [
    {{"point": {{"position": [2, 2, 3], "intensity": [20, 20, 20]}}}},
    {{"directional": {{"direction": [0, 1, 0], "irradiance": [1, 1, 1]}}}},
    {{"env": {{"path": "{}", "rotation_deg": 30, "scale": 0.5, "lights": 64}}}}
  ],
  "samples_per_pixel": 1,
  "seed": 5
}}"#,
        env.display()
    )
    .replace("\"mesh\": \"cube.obj\"", "\"mesh\": \"cube.obj\"")
}

#[test]
fn a_full_scene_loads_and_renders() {
    let dir = tmp("full");
    let path = dir.join("scene.json");
    // Scale the cube down and out of the way via a second OBJ (the reader keeps coordinates).
    std::fs::write(&path, full_scene(&dir)).unwrap();
    let cube: String = CUBE
        .lines()
        .map(|l| {
            if let Some(rest) = l.strip_prefix("v ") {
                let v: Vec<f32> = rest.split_whitespace().map(|t| t.parse::<f32>().unwrap()).collect();
                format!("v {} {} {}\n", v[0] * 0.02 - 0.12, v[1] * 0.02, v[2] * 0.02)
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    std::fs::write(dir.join("cube.obj"), cube).unwrap();
    let scene = Scene::load(&path).unwrap();
    assert_eq!(scene.objects.len(), 3);
    assert_eq!(scene.lights.len(), 3);
    assert!(matches!(scene.lights[2], SceneLight::Env { lights: 64, .. }));
    assert_eq!(scene.expanded_lights().len(), 2 + 64);
    let hand = scene.objects[2].hand.as_ref().expect("posed hand is accessible");
    assert_eq!(hand.model.bind_mesh().triangles.len(), scene.objects[2].mesh.triangles.len());
    assert_eq!((scene.samples_per_pixel, scene.seed), (1, 5));
    let out = scene.render().unwrap();
    assert!(out.image.first_non_finite().is_none());
    assert!(out.mask.data.iter().filter(|m| **m > 0.0).count() > 20);
    let lit = out.image.data.iter().zip(&out.mask.data).filter(|(p, m)| **m > 0.0 && p.max_element() > 0.0).count();
    assert!(lit > 20, "{lit}");
    // Unlit albedo: skin albedo on the hand, the Lambert albedo on the sphere, nothing outside.
    let (albedo, mask) = render_unlit_albedo(&scene, &scene.camera, 1).unwrap();
    assert_eq!(mask, out.mask);
    for (a, m) in albedo.data.iter().zip(&mask.data) {
        assert!(*m > 0.0 || *a == Vec3::ZERO);
        assert!(a.max_element() <= 1.0);
    }
    // The K + world_to_camera form gives the same camera.
    let k = scene.camera.k();
    let rt = scene.camera.world_to_camera();
    let text = full_scene(&dir).replace(
        r#""origin": [0, 0.05, 0.6], "target": [0, 0.05, 0], "up": [0, 1, 0], "fov_x_deg": 40,"#,
        &format!(r#""K": {k:?}, "world_to_camera": {rt:?},"#),
    );
    let p2 = dir.join("k.json");
    std::fs::write(&p2, text).unwrap();
    let s2 = Scene::load(&p2).unwrap();
    assert!((s2.camera.origin() - scene.camera.origin()).length() < 1e-5);
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn two_hand_objects_make_a_two_hand_scene_sharing_one_model_per_side() {
    let dir = tmp("two");
    let hand = |side: &str, x: f32| {
        format!(
            r#"{{"hand": {{"subject": "procedural", "side": "{side}", "pose": [{}], "root": {{"translation": [{x}, 0, 0]}}}}}}"#,
            vec!["0.1"; 25].join(", ")
        )
    };
    let text = format!(
        r#"{{"camera": {{"origin": [0, 0, 0.8], "target": [0, 0.05, 0], "fov_x_deg": 40, "width": 16, "height": 16}},
            "objects": [{}, {}, {}], "lights": [{{"directional": {{"direction": [0, 0, 1], "irradiance": [1, 1, 1]}}}}]}}"#,
        hand("right", 0.1),
        hand("right", -0.1),
        hand("left", 0.0)
    );
    let path = dir.join("two.json");
    std::fs::write(&path, text).unwrap();
    let scene = Scene::load(&path).unwrap();
    let h: Vec<_> = scene.objects.iter().map(|o| o.hand.clone().unwrap()).collect();
    assert!(std::sync::Arc::ptr_eq(&h[0].model, &h[1].model));
    assert!(!std::sync::Arc::ptr_eq(&h[0].model, &h[2].model));
    assert!((h[0].pose.theta[3] - 0.1).abs() < 1e-6);
    assert!((scene.objects[0].mesh.bounds().center().x - scene.objects[1].mesh.bounds().center().x - 0.2).abs() < 1e-4);
    let geom = scene.geometry().unwrap();
    assert_eq!(geom.sss.iter().flatten().count(), 3, "each hand scatters on its own");
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn bad_scene_files_give_errors_naming_the_file_and_field() {
    let dir = tmp("bad");
    let good = full_scene(&dir);
    let cases: Vec<(String, &str)> = vec![
        (good.replace("\"seed\": 5", "\"seed\": 5, \"colour\": 1"), "unknown field `colour`"),
        (good.replace("\"radius\": 0.03", "\"radius_m\": 0.03"), "unknown field `radius_m`"),
        (good.replace(", \"radius\": 0.03", ""), "missing field `radius`"),
        (good.replace("\"width\": 24, ", ""), "missing field `width`"),
        (good.replace("\"width\": 24", "\"width\": 1000000000"), "camera.width/height"),
        (
            good.replace("\"width\": 24", "\"width\": 65536").replace("\"height\": 24", "\"height\": 65536"),
            "camera.width/height",
        ),
        (good.replace("\"radius\": 0.03", "\"radius\": 1e30"), "objects[0]"),
        (good.replace("\"pose\": \"fist\"", "\"pose\": [0, 0, 0]"), "objects[2].hand.pose"),
        (good.replace("\"pose\": \"fist\"", "\"pose\": \"wave\""), "objects[2].hand.pose"),
        (good.replace("\"radius\": 0.03", "\"radius\": NaN"), "line"),
        (good.replace("\"radius\": 0.03", "\"radius\": -1"), "objects[0].sphere.radius"),
        (good.replace("[0.8, 0.8, 0.8]", "[0.8, 1e39, 0.8]"), "objects[0].material.albedo"),
        (good.replace("\"samples_per_pixel\": 1", "\"samples_per_pixel\": 0"), "samples_per_pixel"),
        (good.replace("\"lambert\"", "\"velvet\""), "unknown variant `velvet`"),
        (
            good.replace(
                "\"mesh\": \"cube.obj\"",
                "\"mesh\": \"cube.obj\", \"sphere\": {\"center\": [0,0,0], \"radius\": 1}",
            ),
            "exactly one",
        ),
        (good.replace("cube.obj", "missing.obj"), "missing.obj"),
        (good.replace("\"fov_x_deg\": 40", "\"fov_x_deg\": 400"), "fov_x_deg"),
        (good.replace("\"side\": \"right\"", "\"side\": \"middle\""), "unknown variant `middle`"),
        (good.replace("\"side\": \"right\"", "\"side\": \"right\", \"atlas\": \"ptex\""), "hand.atlas"),
        ("{\"camera\": ".to_string(), "EOF"),
    ];
    for (i, (text, needle)) in cases.iter().enumerate() {
        let path = dir.join(format!("bad{i}.json"));
        std::fs::write(&path, text).unwrap();
        let e = match Scene::load(&path) {
            Ok(_) => panic!("case {i} ({needle}) loaded"),
            Err(e) => e.to_string(),
        };
        assert!(e.contains(&format!("bad{i}.json")) || needle.contains(".obj"), "case {i}: {e}");
        assert!(e.contains(needle), "case {i}: expected {needle:?} in {e}");
    }
    // A corrupt mesh and a corrupt environment map name their own files.
    std::fs::write(dir.join("cube.obj"), "v 0 0 0\nv 1 0 0\nf 1 2 3\n").unwrap();
    let path = dir.join("corrupt_mesh.json");
    std::fs::write(&path, &good).unwrap();
    let e = Scene::load(&path).err().unwrap().to_string();
    assert!(e.contains("cube.obj:3") && e.contains("out of range"), "{e}");
    // A mesh far beyond the stage (coordinates near 10³⁸ m) is refused instead of sampled forever.
    std::fs::write(dir.join("cube.obj"), CUBE.replace("v 1 ", "v 3e38 ")).unwrap();
    let e = Scene::load(&path).err().unwrap().to_string();
    assert!(e.contains("objects[1]") && e.contains("beyond"), "{e}");
    std::fs::write(dir.join("cube.obj"), CUBE).unwrap();
    std::fs::write(dir.join("broken.hdr"), b"#?RADIANCE\n\ngarbage").unwrap();
    let text = good.replace(&envmaps().join("studio.hdr").display().to_string(), "broken.hdr");
    let path = dir.join("corrupt_env.json");
    std::fs::write(&path, text).unwrap();
    let e = Scene::load(&path).err().unwrap().to_string();
    assert!(e.contains("broken.hdr"), "{e}");
    std::fs::remove_dir_all(dir).ok();
}
