//! A killed job, a doubled one and a full disk, as a user meets them: `rhands stage capture`,
//! `rhands train` (teacher, GGX and DRAM while they train; the student while it renders its
//! distillation basis) and `rhands eval` killed with SIGKILL part-way resume to exactly the result
//! of an uninterrupted run (capture: every file byte-identical; training: the same weights at the
//! same step; evaluation: the same metrics), nothing under a final name is incomplete in between,
//! and a second process started on the same `--out` while the first runs refuses with a clear
//! message (the lock is not left stuck by the killed process). The demo killed part-way is in
//! `cli_demo.rs`.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{assert_clean_failure, fresh_path, rhands};

fn spawn(args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_rhands"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn rhands")
}

/// Every file under `dir` (relative path → bytes), without the lock file.
fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().unwrap() != ".rhands.lock" {
                out.insert(p.strip_prefix(dir).unwrap().to_path_buf(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

/// Waits (at most `limit`) until `ready()` holds while `child` still runs; false if it exited.
fn wait_for(child: &mut Child, limit: Duration, ready: impl Fn() -> bool) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        if ready() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// Waits (at most 300 s) until the run in `run` has a checkpoint at `step` or later while `child`
/// still runs; false if it exited.
fn wait_for_checkpoint(child: &mut Child, run: &Path, step: u64) -> bool {
    let ck = run.join("checkpoints");
    wait_for(child, Duration::from_secs(300), || {
        rh_train::Checkpoint::latest_step(&ck).ok().flatten().is_some_and(|s| s >= step)
    })
}

/// The small cpu-preset capture the kill and full-disk tests interrupt (a few seconds of work).
fn capture_args(out: &Path) -> Vec<String> {
    ["--quiet", "stage", "capture", "--preset", "cpu", "--poses", "2", "--lights", "8", "--cameras", "2", "--out"]
        .iter()
        .map(|s| s.to_string())
        .chain([out.display().to_string()])
        .collect()
}

fn run_capture(out: &Path) -> std::process::Output {
    let a = capture_args(out);
    rhands(&a.iter().map(String::as_str).collect::<Vec<_>>())
}

fn count_files(dir: &Path, ext: &str) -> usize {
    if !dir.exists() {
        return 0;
    }
    let mut n = 0;
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == ext) {
                n += 1;
            }
        }
    }
    n
}

#[test]
fn a_killed_capture_resumes_byte_identical_and_a_second_writer_is_refused() {
    let (reference, killed) = (fresh_path("kill", "capture-ref"), fresh_path("kill", "capture-killed"));
    let out = run_capture(&reference);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // An unknown atlas layout is refused before anything is written.
    let mut bad = capture_args(&killed);
    bad.extend(["--atlas".to_string(), "ptex".to_string()]);
    assert_clean_failure(&rhands(&bad.iter().map(String::as_str).collect::<Vec<_>>()), "--atlas");
    assert!(!killed.exists(), "nothing written for a refused flag");

    let a = capture_args(&killed);
    let mut child = spawn(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(
        wait_for(&mut child, Duration::from_secs(120), || count_files(&killed, "exr") >= 6),
        "the capture ended before it could be killed"
    );
    // While it runs, a second capture into the same folder refuses, naming the owner.
    let second = run_capture(&killed);
    assert_clean_failure(&second, "another rhands process");
    assert!(String::from_utf8_lossy(&second.stderr).contains(&format!("pid {}", child.id())));
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    // Every file under its final name is complete: the images decode at the capture's size.
    for (path, _) in files(&killed) {
        if path.extension().is_some_and(|x| x == "exr") {
            let img = rh_core::io::read_rgb(&killed.join(&path)).unwrap();
            assert_eq!((img.width, img.height), (128, 128), "{}", path.display());
        }
    }
    // The lock died with its process: the rerun starts, completes, and matches the reference.
    let out = run_capture(&killed);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (a, b) = (files(&reference), files(&killed));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(b[k] == *v, "{} differs after the resume", k.display());
    }
    std::fs::remove_dir_all(reference).ok();
    std::fs::remove_dir_all(killed).ok();
}

/// A teacher and a GGX run, each killed after its first checkpoint and resumed, end with the
/// weights of an uninterrupted run.
#[test]
fn killed_teacher_and_ggx_runs_resume_to_the_same_weights() {
    let cap = fresh_path("kill", "train-capture");
    rh_train::fixture::tiny_capture(&cap).unwrap();
    for method in ["teacher", "ggx"] {
        killed_run_resumes(&cap, method);
    }
    std::fs::remove_dir_all(cap).ok();
}

/// Trains `method` on `cap` in a run planned for 6000 steps, kills it after its first checkpoint
/// (tiny: every 20 steps) and resumes it to the checkpoint after its latest; an uninterrupted run of
/// that length must end with the same weights, and the resumed run must log each step once.
fn killed_run_resumes(cap: &Path, method: &str) {
    let c = cap.to_str().unwrap();
    let (reference, killed) =
        (fresh_path("kill", &format!("{method}-ref")), fresh_path("kill", &format!("{method}-killed")));
    // A new run pins one thread (bit-reproducible); a resumed run keeps its config's. A constant
    // learning rate (`lr_final=1`) makes the first n steps of any planned total the same, so the
    // run to kill can plan far more steps than it will take: it is certainly still running (and
    // holding its lock) when the second writer tries, however slow the machine.
    let base = ["--quiet", "train", method, "--capture", c];
    let with = |extra: &[&str]| -> Vec<String> { base.iter().chain(extra).map(|s| s.to_string()).collect() };
    let go = |a: Vec<String>| rhands(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let new_run = |steps: &str, out: &str| {
        with(&["--preset", "tiny", "--threads", "1", "--set", "lr_final=1", "--steps", steps, "--out", out])
    };
    let (r, k) = (reference.to_str().unwrap(), killed.to_str().unwrap());
    let mut child = spawn(&new_run("6000", k).iter().map(String::as_str).collect::<Vec<_>>());
    assert!(wait_for_checkpoint(&mut child, &killed, 20), "{method}: the run ended before it could be killed");
    assert_clean_failure(&go(with(&["--out", k, "--resume"])), "another rhands process");
    child.kill().unwrap();
    child.wait().unwrap();
    let latest = rh_train::Checkpoint::latest_step(&killed.join("checkpoints")).unwrap().unwrap();
    let total = (latest + 20).to_string();

    let out = go(new_run(&total, r));
    assert!(out.status.success(), "{method}: {}", String::from_utf8_lossy(&out.stderr));
    let out = go(with(&["--out", k, "--resume", "--steps", &total]));
    assert!(out.status.success(), "{method}: {}", String::from_utf8_lossy(&out.stderr));
    let last = format!("checkpoints/step_{:08}/weights.safetensors", latest + 20);
    let weights = |run: &Path| std::fs::read(run.join(&last)).unwrap();
    assert!(
        weights(&reference) == weights(&killed),
        "{method}: the resumed run's weights differ (killed after {latest})"
    );
    let steps: Vec<u64> = rh_train::RunDir::new(&killed).read_metrics().unwrap().iter().map(|m| m.step).collect();
    assert_eq!(steps, (1..=latest + 20).collect::<Vec<_>>(), "{method}: each step logged once");
    for d in [reference, killed] {
        std::fs::remove_dir_all(d).ok();
    }
}

/// A size-limited tmpfs mounted for one test, unmounted when dropped.
struct SmallFs(PathBuf);

impl SmallFs {
    /// Mounts a tmpfs of `size` (e.g. "2m") at a fresh folder, or says why it cannot.
    fn mount(name: &str, size: &str) -> Result<SmallFs, String> {
        let dir = fresh_path("full", name);
        std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir)
            .output()
            .map_err(|e| format!("mount: {e}"))?;
        if !out.status.success() {
            return Err(String::from_utf8_lossy(&out.stderr).into_owned());
        }
        Ok(SmallFs(dir))
    }

    fn resize(&self, size: &str) {
        let out = Command::new("mount").args(["-o", &format!("remount,size={size}")]).arg(&self.0).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
}

impl Drop for SmallFs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A capture that fills its disk stops with a clear error naming the file, leaves no partial or
/// temporary file behind, and, once there is room, resumes to the uninterrupted result. Needs a
/// tmpfs mount (root, or a container that allows it); where the mount is refused the test prints
/// that it was skipped and why.
#[test]
fn a_full_disk_stops_the_capture_cleanly_and_it_resumes() {
    let fs = match SmallFs::mount("capture", "1m") {
        Ok(fs) => fs,
        Err(why) => {
            eprintln!("SKIPPED: this machine refuses a tmpfs mount ({why}); the full-disk path is not exercised here");
            return;
        }
    };
    let reference = fresh_path("full", "capture-ref");
    let target = fs.0.join("cap");
    let out = run_capture(&reference);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = run_capture(&target);
    assert_clean_failure(&out, "No space left on device");
    assert!(String::from_utf8_lossy(&out.stderr).contains(&fs.0.display().to_string()), "names the file");
    let left = files(&target);
    assert!(left.keys().all(|p| !p.to_string_lossy().ends_with(".tmp")), "temporary files removed");
    for path in left.keys().filter(|p| p.extension().is_some_and(|x| x == "exr")) {
        rh_core::io::read_rgb(&target.join(path)).unwrap();
    }
    assert!(left.len() < files(&reference).len(), "the disk filled before the end");
    fs.resize("64m");
    let out = run_capture(&target);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (a, b) = (files(&reference), files(&target));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    assert!(a.iter().all(|(k, v)| b[k] == *v), "the resumed capture differs");
    std::fs::remove_dir_all(reference).ok();
}

/// A student killed while it renders its distillation basis, and a DRAM run killed while it
/// trains, resume to the weights of uninterrupted runs; a killed evaluation, rerun, writes the
/// same metrics.
#[test]
fn a_killed_student_and_a_killed_evaluation_resume_to_the_same_result() {
    let cap = fresh_path("kill", "student-capture");
    rh_train::fixture::tiny_capture(&cap).unwrap();
    let c = cap.to_str().unwrap();
    let maps = rh_core::assets::require("envmaps").unwrap();
    let m = maps.to_str().unwrap();
    // Two identical teachers, so that each student renders its own basis (it lives in the
    // teacher's folder).
    let teachers = [fresh_path("kill", "teacher-a"), fresh_path("kill", "teacher-b")];
    for t in &teachers {
        let args = ["--quiet", "train", "teacher", "--capture", c, "--preset", "tiny", "--threads", "1"];
        let out = rhands(&[&args[..], &["--steps", "20", "--out", t.to_str().unwrap()]].concat());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    let (reference, killed) = (fresh_path("kill", "student-ref"), fresh_path("kill", "student-killed"));
    let env_run = |method: &str, teacher: &Path, out: &Path| -> Vec<String> {
        ["--quiet", "train", method, "--capture", c, "--envmaps", m, "--preset", "tiny", "--threads", "1"]
            .iter()
            .map(|s| s.to_string())
            .chain(["--steps", "40", "--teacher"].iter().map(|s| s.to_string()))
            .chain([teacher.display().to_string(), "--out".into(), out.display().to_string()])
            .collect()
    };
    let go = |a: &[String]| rhands(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let student = |teacher: &Path, out: &Path| env_run("student", teacher, out);
    let out = go(&student(&teachers[0], &reference));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let a = student(&teachers[1], &killed);
    let mut child = spawn(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let basis = teachers[1].join("distill");
    assert!(
        wait_for(&mut child, Duration::from_secs(300), || count_files(&basis, "f16") >= 1),
        "the student ended before it could be killed"
    );
    child.kill().unwrap();
    child.wait().unwrap();
    let k = killed.display().to_string();
    let out = rhands(&["--quiet", "train", "student", "--capture", c, "--out", &k, "--resume"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let weights = |run: &Path| std::fs::read(run.join("checkpoints/step_00000040/weights.safetensors")).unwrap();
    assert!(weights(&reference) == weights(&killed), "the resumed student's weights differ");

    // DRAM on the first teacher's basis (rendered by now), killed after its first checkpoint.
    let (dram_ref, dram_killed) = (fresh_path("kill", "dram-ref"), fresh_path("kill", "dram-killed"));
    let out = go(&env_run("dram", &teachers[0], &dram_ref));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let a = env_run("dram", &teachers[0], &dram_killed);
    let mut child = spawn(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(wait_for_checkpoint(&mut child, &dram_killed, 20), "DRAM ended before it could be killed");
    child.kill().unwrap();
    child.wait().unwrap();
    let k = dram_killed.display().to_string();
    let out = rhands(&["--quiet", "train", "dram", "--capture", c, "--out", &k, "--resume"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(weights(&dram_ref) == weights(&dram_killed), "the resumed DRAM run's weights differ");

    // The OLAT evaluation of a teacher, killed part-way and rerun, equals an uninterrupted one.
    let t = teachers[0].display().to_string();
    let (ref_eval, killed_eval) = (fresh_path("kill", "eval-ref"), fresh_path("kill", "eval-killed"));
    let eval = |out: &Path| -> Vec<String> {
        ["--quiet", "eval", "--run", &t, "--capture", c, "--out"]
            .iter()
            .map(|s| s.to_string())
            .chain([out.display().to_string()])
            .collect()
    };
    let out = go(&eval(&ref_eval));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let a = eval(&killed_eval);
    let mut child = spawn(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(
        wait_for(&mut child, Duration::from_secs(120), || count_files(&killed_eval, "png") >= 2),
        "the evaluation ended before it could be killed"
    );
    child.kill().unwrap();
    child.wait().unwrap();
    let out = go(&eval(&killed_eval));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let metrics = |d: &Path| {
        let r: rh_eval::EvalReport =
            serde_json::from_str(&std::fs::read_to_string(d.join("metrics.json")).unwrap()).unwrap();
        r.methods
    };
    assert_eq!(metrics(&ref_eval), metrics(&killed_eval));
    for d in [cap, reference, killed, dram_ref, dram_killed, ref_eval, killed_eval].into_iter().chain(teachers) {
        std::fs::remove_dir_all(d).ok();
    }
}
