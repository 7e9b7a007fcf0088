//! The CLI as a user meets it: `rhands pose`, `rhands metrics`, `rhands demo`; bad input gives a
//! one-line error and exit code 1 or 2, never a panic (101), and nothing under the output name.

mod common;

use std::path::{Path, PathBuf};

use common::{assert_clean_failure, rhands};

fn tmp(name: &str) -> PathBuf {
    let d = common::fresh_path("cli", name);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn obj_counts(p: &Path) -> (usize, usize) {
    let s = std::fs::read_to_string(p).unwrap();
    (s.lines().filter(|l| l.starts_with("v ")).count(), s.lines().filter(|l| l.starts_with("f ")).count())
}

#[test]
fn pose_writes_meshes_with_one_topology_and_rejects_bad_theta() {
    let d = tmp("pose");
    let mut counts = Vec::new();
    for pose in ["rest", "fist", "spread"] {
        let p = d.join(format!("{pose}.obj"));
        let out = rhands(&["pose", "--hand", "left", "--pose", pose, "--out", p.to_str().unwrap()]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        counts.push(obj_counts(&p));
    }
    assert!(counts.windows(2).all(|w| w[0] == w[1]) && counts[0].0 >= 5000, "{counts:?}");
    let glb = d.join("a.glb");
    let png = d.join("a.png");
    let out = rhands(&["pose", "--pose", "ok", "--out", glb.to_str().unwrap(), "--preview", png.to_str().unwrap()]);
    assert!(out.status.success());
    assert_eq!(&std::fs::read(&glb).unwrap()[..4], b"glTF");
    assert!(rh_core::io::read_rgb(&png).is_ok());

    let target = d.join("bad.obj");
    let t = |name: &str, text: &str| {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let short = t("short.json", "[0.1, 0.2]");
    let nonnum = t("nonnum.json", &format!("[{}\"x\"]", "0.0, ".repeat(24)));
    let nan = t("nan.json", &format!("[{}NaN]", "0.0, ".repeat(24)));
    let huge = t("huge.json", &format!("[{}1e300]", "0.0, ".repeat(24)));
    for (file, needle) in [(&short, "25"), (&nonnum, "nonnum.json"), (&nan, "nan.json"), (&huge, "theta[24]")] {
        let out = rhands(&["pose", "--theta", file.to_str().unwrap(), "--out", target.to_str().unwrap()]);
        assert_clean_failure(&out, needle);
    }
    assert_clean_failure(
        &rhands(&["pose", "--theta", d.join("missing.json").to_str().unwrap(), "--out", target.to_str().unwrap()]),
        "missing.json",
    );
    assert_clean_failure(&rhands(&["pose", "--pose", "wave", "--out", target.to_str().unwrap()]), "wave");
    assert_clean_failure(&rhands(&["pose", "--pose", "fist", "--out", d.join("x.stl").to_str().unwrap()]), "x.stl");
    let corrupt = t("corrupt.glb", "glTF garbage");
    assert_clean_failure(
        &rhands(&["pose", "--subject", corrupt.to_str().unwrap(), "--out", target.to_str().unwrap()]),
        "corrupt.glb",
    );
    assert_clean_failure(&rhands(&["pose", "--root-deg", "1,2", "--out", target.to_str().unwrap()]), "root-deg");
    assert!(!target.exists(), "a failed run must not leave its output");
    std::fs::remove_dir_all(d).ok();
}

#[test]
fn metrics_prints_json_and_rejects_bad_images() {
    let fx = rh_core::assets::require("fixtures/ssim").unwrap();
    let out = rhands(&["metrics", fx.join("a2.png").to_str().unwrap(), fx.join("b2.png").to_str().unwrap()]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fx.join("expected.json")).unwrap()).unwrap();
    assert!((v["ssim"].as_f64().unwrap() - expected["pair2"]["ssim"].as_f64().unwrap()).abs() < 1e-4);
    let d = tmp("metrics");
    let bad = d.join("bad.png");
    std::fs::write(&bad, b"\x89PNG\r\n\x1a\nbroken").unwrap();
    assert_clean_failure(&rhands(&["metrics", bad.to_str().unwrap(), fx.join("a0.png").to_str().unwrap()]), "bad.png");
    assert_clean_failure(
        &rhands(&["metrics", fx.join("a0.png").to_str().unwrap(), fx.join("a1.png").to_str().unwrap()]),
        "differ",
    );
    assert_clean_failure(&rhands(&["metrics", "--bogus"]), "--bogus");
    std::fs::remove_dir_all(d).ok();
}

/// libgomp itself (`OMP_DISPLAY_ENV`) reports the spin count that rhands sets before libgomp
/// reads its environment; a user's `GOMP_SPINCOUNT` or `OMP_WAIT_POLICY` is left alone, and
/// `rhands info` reports what the process runs with.
#[test]
fn openmp_spin_is_bounded_before_libgomp_reads_it() {
    let run = |env: &[(&str, &str)]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_rhands"))
            .arg("info")
            .env_remove("GOMP_SPINCOUNT")
            .env_remove("OMP_WAIT_POLICY")
            .env("OMP_DISPLAY_ENV", "verbose")
            .envs(env.iter().copied())
            .output()
            .expect("run rhands");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let info: serde_json::Value = serde_json::from_slice(&out.stdout).expect("info prints JSON");
        // The last report is the process that ran the command (the first one restarted).
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        let spin =
            stderr.lines().rfind(|l| l.trim_start().starts_with("GOMP_SPINCOUNT =")).unwrap_or("").trim().to_string();
        (spin, info["openmp_wait"].as_str().unwrap_or("").to_string())
    };
    let (libgomp, info) = run(&[]);
    assert_eq!(libgomp, format!("GOMP_SPINCOUNT = '{}'", rh_core::openmp::SPIN_COUNT));
    assert_eq!(info, format!("GOMP_SPINCOUNT {}, OMP_WAIT_POLICY unset", rh_core::openmp::SPIN_COUNT));
    let (libgomp, info) = run(&[("GOMP_SPINCOUNT", "777")]);
    assert_eq!(libgomp, "GOMP_SPINCOUNT = '777'");
    assert_eq!(info, "GOMP_SPINCOUNT 777, OMP_WAIT_POLICY unset");
    // An explicit policy keeps libgomp's own spin for it (active: 3·10¹⁰ iterations).
    let (libgomp, info) = run(&[("OMP_WAIT_POLICY", "active")]);
    assert_eq!(libgomp, "GOMP_SPINCOUNT = '30000000000'");
    assert_eq!(info, "GOMP_SPINCOUNT unset, OMP_WAIT_POLICY active");
}
