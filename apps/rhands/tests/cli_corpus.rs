//! The corpus of known-bad inputs (`tests/corpus/`), run through the commands a user runs them
//! with: each input that once crashed, hung or allocated without bound (cameras of 10⁹ or 65,536²
//! pixels, a skin mesh near 10³⁸ m, run configs of absurd sizes) and each of its neighbours must
//! fail within seconds with exit 1 or 2, an error naming the file and field, no panic, and no
//! output written.

mod common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::{assert_clean_failure, fresh_path, rhands};

fn corpus(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus").join(name).display().to_string()
}

#[test]
fn every_known_bad_input_fails_cleanly_and_quickly() {
    let scratch = fresh_path("corpus", "out");
    std::fs::create_dir_all(&scratch).unwrap();
    let cap = fresh_path("corpus", "capture");
    rh_train::fixture::tiny_capture(&cap).unwrap();
    let c = cap.display().to_string();
    let out = |name: &str| -> PathBuf { scratch.join(name) };
    // (command, the file it must name, what it must say about it)
    let mut cases: Vec<(Vec<String>, String, &str)> = Vec::new();
    let scenes = [
        ("scene_camera_width_1e9.json", "camera.width/height"),
        ("scene_camera_u32_max.json", "camera.width/height"),
        ("scene_camera_65536.json", "camera.width/height"),
        ("scene_k_camera_65536.json", "camera.width/height"),
        ("scene_skin_mesh_1e38.json", "objects[0]"),
        ("scene_fov_400.json", "camera.fov_x_deg"),
    ];
    for (file, needle) in scenes {
        for cmd in [&["stage", "render"][..], &["volume", "render", "--preset", "tiny"][..], &["volume", "shadow"][..]]
        {
            let o = out(&format!("{}_{file}.png", cmd.join("_")));
            let args = cmd.iter().map(|s| s.to_string()).chain(["--scene".into(), corpus(file), "--out".into()]);
            cases.push((args.chain([o.display().to_string()]).collect(), corpus(file), needle));
        }
    }
    for (file, needle) in [("theta_24_angles.json", "25"), ("theta_nan.json", "")] {
        let o = out(&format!("{file}.obj")).display().to_string();
        cases.push((["pose", "--theta", &corpus(file), "--out", &o].map(String::from).to_vec(), corpus(file), needle));
    }
    for (run, needle) in
        [("run_w_1e6", "w: must be"), ("run_s_u64_max", "s: must be"), ("run_unknown_key", "learning_rate")]
    {
        let config = format!("{}/config.toml", corpus(run));
        let o = out(run).display().to_string();
        cases.push((
            ["eval", "--run", &corpus(run), "--capture", &c, "--out", &o].map(String::from).to_vec(),
            config.clone(),
            needle,
        ));
        let o = out(&format!("{run}.png")).display().to_string();
        let scene = corpus("scene_fov_400.json");
        cases.push((
            ["relight", "--run", &corpus(run), "--scene", &scene, "--out", &o].map(String::from).to_vec(),
            config,
            needle,
        ));
    }
    for (args, file, needle) in &cases {
        let t0 = Instant::now();
        let r = rhands(&args.iter().map(String::as_str).collect::<Vec<_>>());
        let took = t0.elapsed();
        assert_clean_failure(&r, file);
        assert_clean_failure(&r, needle);
        assert!(took < Duration::from_secs(10), "{args:?} took {took:?}");
    }
    let left: Vec<_> = std::fs::read_dir(&scratch).unwrap().flatten().map(|e| e.path()).collect();
    assert!(left.is_empty(), "outputs written by failing commands: {left:?}");
    std::fs::remove_dir_all(&scratch).ok();
    std::fs::remove_dir_all(&cap).ok();
}
