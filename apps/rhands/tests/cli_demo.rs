//! The main job as a new user runs it, at `--quick` sizes with one subject (the smoke test; the
//! full demo is the same code at the cpu preset): killed while it trains (the training process it
//! started dies with it) and run again, it reuses
//! the finished capture and continues the teacher from its checkpoint; every stage runs, the
//! report is self-contained and names its images, and a second run reuses everything. It starts in an unrelated working
//! directory with no `--envmaps`: the built-in maps are found from anywhere.

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{fresh_path, rhands, rhands_in};

#[test]
fn quick_demo_writes_a_self_contained_report_and_reuses_finished_work() {
    let out = fresh_path("demo", "quick");
    let envmaps = rh_core::assets::require("envmaps").unwrap();
    let envmaps = envmaps.to_str().unwrap();
    let cwd = fresh_path("demo", "cwd");
    std::fs::create_dir_all(&cwd).unwrap();
    let o = out.to_str().unwrap();
    let args = ["demo", "--quick", "--subjects", "1", "--out", o, "--preview-size", "32", "--compare-decoders"];
    // Killed (SIGKILL) while it trains the teacher, after the teacher's first checkpoint.
    let teacher_run = out.join("subjects/subject0/teacher");
    let mut child = Command::new(env!("CARGO_BIN_EXE_rhands"))
        .current_dir(&cwd)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let checkpointed =
        || rh_train::Checkpoint::latest_step(&teacher_run.join("checkpoints")).ok().flatten().is_some_and(|s| s >= 20);
    while !checkpointed() && child.try_wait().unwrap().is_none() && t0.elapsed() < Duration::from_secs(600) {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(child.try_wait().unwrap().is_none(), "the demo ended before it could be killed");
    // The teacher trains in a child process of the demo's, which must die with the demo.
    let trainers = children_of(child.id());
    assert!(!trainers.is_empty(), "the teacher trains in a child process of the demo");
    child.kill().unwrap();
    child.wait().unwrap();
    let t1 = Instant::now();
    while trainers.iter().any(|&p| running(p)) && t1.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(!trainers.iter().any(|&p| running(p)), "the demo's training process outlived the killed demo");
    // Rerun: the capture is reused, the teacher continues from its checkpoint (each step once).
    let first = rhands_in(&cwd, &args);
    let err = String::from_utf8_lossy(&first.stderr);
    assert!(first.status.success(), "{err}");
    assert!(err.contains("capture subject0: already done, reused"), "{err}");
    let steps: Vec<u64> = rh_train::RunDir::new(&teacher_run).read_metrics().unwrap().iter().map(|m| m.step).collect();
    assert_eq!(steps, (1..=60).collect::<Vec<_>>(), "the resumed teacher logs each step once");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    // Self-contained: every image is a data URI, no external references.
    let srcs: Vec<&str> = html.split("src=\"").skip(1).map(|s| &s[..s.find('"').unwrap()]).collect();
    assert!(srcs.len() >= 5, "figures, grids and the turntable are in the page: {}", srcs.len());
    assert!(srcs.iter().all(|s| s.starts_with("data:image/")), "{:?}", &srcs[..srcs.len().min(3)]);
    // (The inline SVG's xmlns is a name, not a fetch.)
    for external in ["src=\"http", "href=\"http", "url(http", "<script", "<link"] {
        assert!(!html.contains(external), "{external}");
    }
    assert!(html.contains("<svg"), "training curves");
    assert!(
        md.contains(&format!("rhands view --run {}", out.join("subjects/subject0/student").display())),
        "the view command"
    );
    for section in ["Table 1", "Student", "Runtime", "Training curves", "Turntable", "differ from the paper"] {
        assert!(html.contains(section) && md.contains(section), "section {section}");
    }
    // The markdown's images exist next to it.
    for link in md.split("](").skip(1).map(|s| &s[..s.find(')').unwrap()]) {
        if link.starts_with("report/") {
            assert!(out.join(link).exists(), "{link}");
        }
    }
    // The hand sheet: every named pose of both sides as meshes, and the contact sheet.
    let names = rh_hand::pose_names();
    for name in names {
        for side in ["right", "left"] {
            for ext in ["obj", "ply", "glb"] {
                assert!(out.join("meshes").join(format!("subject0_{side}_{name}.{ext}")).exists());
            }
        }
    }
    let sheet = rh_core::io::read_rgb(&out.join("previews/contact_sheet.png")).unwrap();
    assert_eq!((sheet.width, sheet.height), (32 * names.len() as u32, 64));
    let cfg = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(cfg.contains("subject0") && cfg.contains("preview_size = 32") && cfg.contains("teacher_steps"));
    // The stages' own outputs.
    let subject = out.join("subjects").join("subject0");
    for f in [
        "eval/metrics.json",
        "eval/table.md",
        "eval/grids/olat_nearfield.png",
        "eval/env/metrics.json",
        "eval/env/grids/env.png",
    ] {
        assert!(subject.join(f).exists(), "{f}");
    }
    // Both decoders' students, evaluated side by side: the machine's default in student/, the
    // other in student_<name>/.
    let env_m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(subject.join("eval/env/metrics.json")).unwrap()).unwrap();
    let fast_default = rh_train::Decoder::machine_default() == rh_train::Decoder::Fast;
    let other = subject.join(if fast_default { "student_paper" } else { "student_fast" });
    assert!(other.join("config.toml").exists(), "{}", other.display());
    for m in ["student", "student_fast", "teacher"] {
        assert!(env_m["methods"][m]["right"]["mse_e3"].as_f64().is_some(), "{m} in the env-map table");
    }
    assert!(md.contains("student_fast MSE / student MSE"), "the two decoders' ratio");
    let gif = std::fs::read(out.join("turntable").join("turntable.gif")).unwrap();
    assert!(gif.starts_with(b"GIF89a"));
    let bench: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("bench.json")).unwrap()).unwrap();
    assert!(bench.is_object());
    // A second run reuses every stage.
    let second = rhands_in(&cwd, &args);
    let err2 = String::from_utf8_lossy(&second.stderr);
    assert!(second.status.success(), "{err2}");
    for stage in [
        "capture subject0",
        "teacher subject0",
        "ggx subject0",
        "eval subject0",
        "student",
        if fast_default { "student (paper decoder)" } else { "student (fast decoder)" },
        "dram",
        "eval env",
        "turntable",
        "bench",
    ] {
        assert!(err2.contains(&format!("{stage}: already done, reused")), "{stage} was redone:\n{err2}");
    }
    // Its report still says what each stage cost when it was made.
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let made: std::collections::BTreeMap<String, f64> =
        serde_json::from_slice(&std::fs::read(out.join("stage_times.json")).unwrap()).unwrap();
    let teacher = made["teacher subject0"];
    assert!(teacher > 0.0);
    assert!(md.contains(&format!("| time: teacher subject0 | reused (made in {teacher:.1} s) |")), "{md}");
    assert!(md.contains("time: total, every stage as made"), "{md}");
    // An evaluation that finds the ground truth cached scores exactly as the first one did.
    let again = out.join("eval_again");
    let gt = subject.join("eval/env/gt");
    copy_dir(&gt, &again.join("env/gt"));
    let (student, capture) = (subject.join("student"), subject.join("capture"));
    let args = [
        "--quiet",
        "eval",
        "--run",
        student.to_str().unwrap(),
        "--capture",
        capture.to_str().unwrap(),
        "--envmaps",
        envmaps,
        "--out",
        again.to_str().unwrap(),
        "--env-draws",
        "1",
        "--env-cameras",
        "1",
    ];
    let third = rhands(&args);
    assert!(third.status.success(), "{}", String::from_utf8_lossy(&third.stderr));
    let metrics = |p: &std::path::Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(p.join("env/metrics.json")).unwrap()).unwrap()
    };
    let (first_m, again_m) = (metrics(&subject.join("eval")), metrics(&again));
    let label = if fast_default { "student_fast" } else { "student" };
    for seq in ["right", "left", "both"] {
        for field in ["mse_e3", "ssim"] {
            let (a, b) = (&first_m["methods"][label][seq][field], &again_m["methods"][label][seq][field]);
            let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
            // The same images up to the last bits of a bf16 reduction; a changed mask moves MSE
            // by whole percents.
            assert!(
                (a - b).abs() <= 1e-4 * a.abs().max(1e-3),
                "{seq} {field}: {a} first, {b} from the cached ground truth"
            );
        }
    }
    std::fs::remove_dir_all(&out).ok();
    std::fs::remove_dir_all(&cwd).ok();
}

/// The processes whose parent is `pid` (from `/proc/*/stat`).
fn children_of(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(child) = e.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else { continue };
        // "pid (comm) state ppid ...": the command name may hold spaces, so split after its ')'.
        let fields: Vec<&str> = stat[stat.rfind(')').unwrap() + 1..].split_whitespace().collect();
        if fields.get(1).and_then(|p| p.parse::<u32>().ok()) == Some(pid) {
            out.push(child);
        }
    }
    out
}

/// Whether process `pid` exists and is not a zombie.
fn running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .is_ok_and(|stat| stat[stat.rfind(')').unwrap() + 1..].split_whitespace().next() != Some("Z"))
}

fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    rh_train::fixture::copy_dir(from, to).unwrap();
}
