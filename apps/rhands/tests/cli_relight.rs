//! `rhands relight` as a user meets it, with a tiny teacher and a tiny student trained once on
//! the tiny test capture: scene files (two hands under an env map; point and directional lights),
//! the flag form and its turntable, and one-line errors that leave no output behind.
//!
//! Properties checked: EXR outputs are finite, non-negative radiance that is zero where the alpha
//! is zero and covers pixels; the PNG is the EXR through `rh_core::tonemap` (within one 8-bit
//! step); the teacher's image under two lights is the sum of its one-light images; the flag form
//! and the scene file it writes render the same image, as does turntable frame 0.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

use common::{assert_clean_failure, rhands};
use rh_core::{RgbImage, io, tonemap::tonemap};
use serde_json::json;

/// The built-in maps (`assets/envmaps`).
fn envmaps() -> String {
    rh_core::assets::require("envmaps").unwrap().to_string_lossy().into_owned()
}

fn tmp(name: &str) -> PathBuf {
    common::fresh_path("cli-relight", name)
}

fn studio() -> String {
    format!("{}/studio.hdr", envmaps())
}

struct Runs {
    teacher: String,
    student: String,
}

/// A fixture shared by every test of this binary, under Cargo's per-target temporary folder (a
/// static is never dropped, so a folder in the system temp dir would outlive the run), made anew
/// by each run.
fn shared(name: &str) -> PathBuf {
    let d = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("cli-relight-{name}"));
    std::fs::remove_dir_all(&d).ok();
    d
}

/// A tiny teacher (2 steps) and a tiny student distilled from it (2 steps), trained once.
fn runs() -> &'static Runs {
    static RUNS: OnceLock<Runs> = OnceLock::new();
    RUNS.get_or_init(|| {
        let cap = shared("capture");
        rh_train::fixture::tiny_capture(&cap).unwrap();
        let (teacher, student) = (shared("teacher"), shared("student"));
        let common = ["--preset", "tiny", "--steps", "2", "--precision", "fp32", "--threads", "1"];
        let t = ["--quiet", "train", "teacher", "--capture", cap.to_str().unwrap(), "--out", teacher.to_str().unwrap()];
        let out = rhands(&[&t[..], &common[..]].concat());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let envmaps = envmaps();
        let s = ["--quiet", "train", "student", "--teacher", teacher.to_str().unwrap(), "--envmaps", &envmaps];
        let out = rhands(&[&s[..], &["--out", student.to_str().unwrap()], &common[..]].concat());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        Runs { teacher: teacher.to_string_lossy().into(), student: student.to_string_lossy().into() }
    })
}

/// The capture rig's first camera at the tiny preset (0.6 m, 20° up, 36°, 32²).
fn camera() -> serde_json::Value {
    let el = 20f32.to_radians();
    json!({"origin": [0.0, 0.6 * el.sin(), 0.6 * el.cos()], "target": [0, 0, 0], "up": [0, 1, 0],
           "fov_x_deg": 36, "width": 32, "height": 32})
}

fn hand(side: &str, pose: &str, translation: [f32; 3]) -> serde_json::Value {
    json!({"hand": {"subject": "procedural", "side": side, "pose": pose,
                    "root": {"rotation_deg": [0, 0, 0], "translation": translation}}})
}

/// The two hands of the capture's `both` placement.
fn two_hands() -> Vec<serde_json::Value> {
    vec![hand("right", "relaxed", [0.015, -0.105, 0.0375]), hand("left", "spread", [-0.015, -0.045, -0.0375])]
}

fn write_scene(dir: &Path, name: &str, objects: Vec<serde_json::Value>, lights: serde_json::Value) -> String {
    std::fs::create_dir_all(dir).unwrap();
    let p = dir.join(name);
    let scene = json!({"camera": camera(), "objects": objects, "lights": lights});
    std::fs::write(&p, serde_json::to_string_pretty(&scene).unwrap()).unwrap();
    p.to_string_lossy().into()
}

fn ok(out: Output) -> String {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into()
}

fn relight(run: &str, args: &[&str]) -> String {
    ok(rhands(&[&["--quiet", "relight", "--run", run][..], args].concat()))
}

fn max_abs_diff(a: &RgbImage, b: &RgbImage) -> f32 {
    assert_eq!((a.width, a.height), (b.width, b.height));
    a.data.iter().zip(&b.data).map(|(x, y)| (*x - *y).abs().max_element()).fold(0.0, f32::max)
}

fn max_value(a: &RgbImage) -> f32 {
    a.data.iter().map(|p| p.max_element()).fold(0.0, f32::max)
}

#[test]
fn scene_file_with_two_hands_under_an_env_map_for_teacher_and_student() {
    let r = runs();
    let dir = tmp("scene");
    let lights = json!([{"env": {"path": studio(), "rotation_deg": 40, "scale": 1.5}}]);
    let scene = write_scene(&dir, "scene.json", two_hands(), lights);
    for (name, run) in [("teacher", &r.teacher), ("student", &r.student)] {
        let (exr, png, alpha) = (dir.join(format!("{name}.exr")), dir.join(format!("{name}.png")), dir.join("a.png"));
        let stdout =
            relight(run, &["--scene", &scene, "--out", exr.to_str().unwrap(), "--alpha", alpha.to_str().unwrap()]);
        assert!(stdout.starts_with(&format!("relit {scene} with {name} (step 2)")), "{stdout}");
        relight(run, &["--scene", &scene, "--out", png.to_str().unwrap()]);
        let img = io::read_rgb(&exr).unwrap();
        let a = io::read_gray(&alpha).unwrap();
        assert_eq!((img.width, img.height, a.width, a.height), (32, 32, 32, 32));
        assert!(img.data.iter().all(|p| p.is_finite() && p.min_element() >= 0.0), "{name}: negative or NaN radiance");
        let covered = a.data.iter().filter(|&&v| v > 0.5).count();
        assert!(covered >= 10, "{name}: the hands cover only {covered} pixels");
        // Background: no light where no primitive is hit (alpha rounds to 0 in the PNG below
        // half an 8-bit step, so a trace of colour may remain there).
        let peak = max_value(&img);
        assert!(peak > 0.0, "{name}: black image");
        for (p, v) in img.data.iter().zip(&a.data) {
            if *v == 0.0 {
                assert!(p.max_element() <= 0.01 * peak, "{name}: radiance {p} outside the alpha (peak {peak})");
            }
        }
        // The PNG is the EXR through the one tone map at exposure 1 (what `stage render` writes).
        let shown = io::read_display(&png).unwrap();
        let d = max_abs_diff(&shown, &tonemap(&img, 1.0));
        assert!(d <= 1.0 / 255.0 + 1e-4, "{name}: PNG differs from the tone-mapped EXR by {d}");
    }
    // --exposure scales before the tone map.
    let png = dir.join("bright.png");
    relight(&r.teacher, &["--scene", &scene, "--out", png.to_str().unwrap(), "--exposure", "4"]);
    let img = io::read_rgb(&dir.join("teacher.exr")).unwrap();
    let d = max_abs_diff(&io::read_display(&png).unwrap(), &tonemap(&img, 4.0));
    assert!(d <= 1.0 / 255.0 + 1e-4, "exposure 4: {d}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn teacher_images_are_linear_in_point_and_directional_lights() {
    let r = runs();
    let dir = tmp("linear");
    let point = json!({"point": {"position": [0.3, 0.4, 0.5], "intensity": [0.4, 0.3, 0.2]}});
    let sun = json!({"directional": {"direction": [-0.3, 0.5, 1.0], "irradiance": [1.0, 1.2, 0.8]}});
    let objects = || vec![hand("right", "fist", [0.0, -0.075, 0.0])];
    let mut imgs = Vec::new();
    for (name, lights) in [("a", json!([point])), ("b", json!([sun])), ("ab", json!([point, sun]))] {
        let scene = write_scene(&dir, &format!("{name}.json"), objects(), lights);
        let out = dir.join(format!("{name}.exr"));
        relight(&r.teacher, &["--scene", &scene, "--out", out.to_str().unwrap()]);
        imgs.push(io::read_rgb(&out).unwrap());
    }
    let (a, b, ab) = (&imgs[0], &imgs[1], &imgs[2]);
    assert!(max_value(a) > 0.0 && max_value(b) > 0.0, "a light gives a black image");
    let sum =
        RgbImage { width: a.width, height: a.height, data: a.data.iter().zip(&b.data).map(|(x, y)| *x + *y).collect() };
    let d = max_abs_diff(ab, &sum);
    assert!(d <= 1e-3 * max_value(ab) + 1e-7, "image(A+B) − (image(A) + image(B)) = {d} (max {})", max_value(ab));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn flag_form_matches_its_scene_file_and_turntable_frames_turn() {
    let r = runs();
    let dir = tmp("flags");
    std::fs::create_dir_all(&dir).unwrap();
    let (f, s, g) = (dir.join("flags.exr"), dir.join("scene.json"), dir.join("from-scene.exr"));
    let env = studio();
    let flags = ["--env", env.as_str(), "--rotate", "30", "--pose", "fist"];
    let stdout = relight(
        &r.teacher,
        &[&flags[..], &["--out", f.to_str().unwrap(), "--write-scene", s.to_str().unwrap()]].concat(),
    );
    assert!(stdout.contains("the right hand (fist)") && stdout.contains("with teacher"), "{stdout}");
    relight(&r.teacher, &["--scene", s.to_str().unwrap(), "--out", g.to_str().unwrap()]);
    let (img, from_scene) = (io::read_rgb(&f).unwrap(), io::read_rgb(&g).unwrap());
    assert_eq!((img.width, img.height), (32, 32), "the tiny preset's image size");
    assert!(max_value(&img) > 0.0);
    assert!(max_abs_diff(&img, &from_scene) <= 1e-5 * max_value(&img), "the flag form and its scene file differ");

    // Frame 0 of the turntable is the flag render; the environment turns between frames.
    let tt = dir.join("turntable");
    let stdout =
        relight(&r.teacher, &[&flags[..], &["--turntable", "3", "--exr", "--out", tt.to_str().unwrap()]].concat());
    assert!(stdout.contains("3 turntable frames"), "{stdout}");
    assert!(std::fs::read(tt.join("turntable.gif")).unwrap().starts_with(b"GIF89a"), "the frames as a GIF");
    let frames: Vec<RgbImage> = (0..3).map(|i| io::read_rgb(&tt.join(format!("frame_{i:03}.exr"))).unwrap()).collect();
    for i in 0..3 {
        assert!(tt.join(format!("frame_{i:03}.png")).is_file());
    }
    assert!(max_abs_diff(&frames[0], &img) <= 1e-5 * max_value(&img), "frame 0 is not the --rotate 30 render");
    for (i, j) in [(0, 1), (1, 2), (0, 2)] {
        let d = max_abs_diff(&frames[i], &frames[j]);
        assert!(d > 1e-3 * max_value(&frames[i]), "frames {i} and {j} are the same ({d})");
    }

    // The student under the flag form, both hands, one θ per hand.
    let theta = dir.join("theta.json");
    let rest = vec![0.0f32; 25];
    let mut bent = rest.clone();
    bent[1] = 1.2;
    std::fs::write(&theta, serde_json::to_string(&json!([bent, rest])).unwrap()).unwrap();
    let out = dir.join("student.png");
    let stdout = relight(
        &r.student,
        &["--env", &env, "--hand", "both", "--theta", theta.to_str().unwrap(), "--out", out.to_str().unwrap()],
    );
    assert!(stdout.contains("both hands") && stdout.contains("with student"), "{stdout}");
    assert!(out.is_file());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_inputs_fail_in_one_line_and_write_nothing() {
    let r = runs();
    let dir = tmp("errors");
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("out.exr");
    let o = out.to_str().unwrap();
    let env = studio();
    let check = |args: &[&str], needle: &str| {
        let res = rhands(&[&["relight"][..], args, &["--out", o]].concat());
        assert_clean_failure(&res, needle);
        let err = String::from_utf8_lossy(&res.stderr);
        assert_eq!(err.trim_end().lines().filter(|l| l.starts_with("error:")).count(), 1, "{err}");
        assert!(!out.exists(), "{needle}: an output was written");
        let tmps: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
            .collect();
        assert!(tmps.is_empty(), "{needle}: temporary files left");
    };

    // The student takes one env light only.
    let point = json!({"point": {"position": [0.3, 0.4, 0.5], "intensity": [1, 1, 1]}});
    let lights = json!([{"env": {"path": env}}, point]);
    let scene = write_scene(&dir, "student-point.json", vec![hand("right", "fist", [0.0, -0.075, 0.0])], lights);
    check(&["--run", &r.student, "--scene", &scene], "lights[1]");
    // Objects other than hands.
    let sphere =
        json!({"sphere": {"center": [0, 0, 0], "radius": 0.1}, "material": {"lambert": {"albedo": [0.5, 0.5, 0.5]}}});
    let scene = write_scene(
        &dir,
        "sphere.json",
        vec![hand("right", "fist", [0.0, -0.075, 0.0]), sphere],
        json!([{"env": {"path": env}}]),
    );
    check(&["--run", &r.teacher, "--scene", &scene], "objects[1] is a sphere");
    // A corrupt env map, in the flag form and in a scene.
    let bad = dir.join("x.hdr");
    std::fs::write(&bad, b"#?RADIANCE\nthis is not a picture\n").unwrap();
    check(&["--run", &r.teacher, "--env", bad.to_str().unwrap()], "x.hdr");
    let scene = write_scene(&dir, "bad-env.json", two_hands(), json!([{"env": {"path": "x.hdr"}}]));
    check(&["--run", &r.teacher, "--scene", &scene], "x.hdr");
    // Poses: an unknown name, 24 angles, a NaN, an out-of-range number.
    check(&["--run", &r.teacher, "--env", &env, "--pose", "wiggle"], "wiggle");
    for (name, text) in [
        ("short.json", format!("{:?}", vec![0.0f32; 24])),
        ("nan.json", {
            let mut v: Vec<serde_json::Value> = vec![json!(0.0); 25];
            v[3] = json!("NaN");
            serde_json::to_string(&v).unwrap()
        }),
        ("huge.json", format!("[1e999{}]", ", 0".repeat(24))),
    ] {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        check(&["--run", &r.teacher, "--env", &env, "--theta", p.to_str().unwrap()], name);
    }
    let res = rhands(&[
        "relight",
        "--run",
        &r.teacher,
        "--env",
        &env,
        "--theta",
        dir.join("short.json").to_str().unwrap(),
        "--out",
        o,
    ]);
    assert!(String::from_utf8_lossy(&res.stderr).contains("expected 25 numbers, got 24"));
    // A missing run, and a run without checkpoints.
    let missing = dir.join("no-such-run");
    check(&["--run", missing.to_str().unwrap(), "--env", &env], "no-such-run");
    let empty = dir.join("untrained");
    std::fs::create_dir_all(&empty).unwrap();
    std::fs::copy(Path::new(&r.teacher).join("config.toml"), empty.join("config.toml")).unwrap();
    check(&["--run", empty.to_str().unwrap(), "--env", &env], "no checkpoint");
    std::fs::remove_dir_all(&dir).ok();
}
