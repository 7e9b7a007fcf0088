//! `rhands train` and `rhands eval` as a user meets them, on the tiny test capture
//! (`rh_train::fixture`): a run folder with its config, metrics and checkpoint; a resume that
//! extends it; an evaluation with its table; and one-line errors (exit 1, no panic) for a
//! missing capture, a run that already exists and an unknown method.

mod common;

use std::path::PathBuf;

use common::{assert_clean_failure, rhands};

fn tmp(name: &str) -> PathBuf {
    common::fresh_path("cli-train", name)
}

#[test]
fn train_resume_and_eval_from_the_command_line() {
    let cap = tmp("capture");
    rh_train::fixture::tiny_capture(&cap).unwrap();
    let c = cap.to_str().unwrap();
    let mut runs = Vec::new();
    for method in ["teacher", "ggx"] {
        let run = tmp(method);
        let r = run.to_str().unwrap();
        let args = ["--quiet", "train", method, "--capture", c, "--out", r, "--preset", "tiny", "--steps", "3"];
        let out = rhands(&[&args[..], &["--precision", "fp32", "--threads", "1"]].concat());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(stdout.starts_with(&format!("trained {method} for 3 steps")), "{stdout}");
        let cfg = std::fs::read_to_string(run.join("config.toml")).unwrap();
        assert!(cfg.contains(&format!("\nmethod = \"{method}\"\n")), "{cfg}");
        assert!(run.join("checkpoints/step_00000003/weights.safetensors").is_file());
        // Resuming extends the run; starting again over it is refused.
        let out = rhands(&["--quiet", "train", method, "--capture", c, "--out", r, "--resume", "--steps", "5"]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert_eq!(std::fs::read_to_string(run.join("metrics.jsonl")).unwrap().lines().count(), 5);
        assert_clean_failure(&rhands(&["--quiet", "train", method, "--capture", c, "--out", r]), "--resume");
        runs.push(run);
    }
    let eval = tmp("eval");
    let (t, g) = (runs[0].to_str().unwrap(), runs[1].to_str().unwrap());
    let out = rhands(&["--quiet", "eval", "--run", t, "--run", g, "--capture", c, "--out", eval.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = std::fs::read_to_string(eval.join("table.md")).unwrap();
    assert!(table.contains("| teacher |") && table.contains("| ggx |"), "{table}");
    assert!(eval.join("images/right/frame001_cam01_light003_pred_ggx.png").is_file());
    assert!(eval.join("images/right/frame001_cam01_light003_gt.png").is_file());
    // Holding out every map needs a folder of maps.
    let e = eval.to_str().unwrap();
    assert_clean_failure(
        &rhands(&["--quiet", "eval", "--run", t, "--capture", c, "--out", e, "--env-all-maps"]),
        "--envmaps",
    );

    let missing = tmp("missing-capture");
    let out = rhands(&["--quiet", "train", "teacher", "--capture", missing.to_str().unwrap(), "--out", t]);
    assert_clean_failure(&out, "capture.json");
    assert_clean_failure(&rhands(&["train", "dram", "--capture", c, "--out", t]), "dram");
    for d in runs.iter().chain([&cap, &eval]) {
        std::fs::remove_dir_all(d).ok();
    }
}
