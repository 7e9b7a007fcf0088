//! `rhands view`, as a client and as a person meet it: over its WebSocket without a browser
//! (`protocol.rs`) and in headless Chromium (`browser.rs`). Both use one tiny teacher and its
//! student, trained once for this test binary.

#[path = "../common/mod.rs"]
mod common;

mod browser;
mod protocol;

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;

use common::fresh_path;

/// The tiny capture, teacher and student (trained on first use), and how many tests still use them.
static RUNS: Mutex<Option<([PathBuf; 3], usize)>> = Mutex::new(None);

/// The test's runs: [capture, teacher, student]; [`done`] when finished with them.
fn runs() -> [PathBuf; 3] {
    let mut g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((r, users)) = g.as_mut() {
        *users += 1;
        return r.clone();
    }
    let cap = fresh_path("view", "capture");
    rh_train::fixture::tiny_capture(&cap).unwrap();
    let maps = rh_core::assets::require("envmaps").unwrap();
    let (teacher, student) = (fresh_path("view", "teacher"), fresh_path("view", "student"));
    let run = |args: &[&str]| {
        let out = common::rhands(args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    };
    let (c, t, s) = (cap.to_str().unwrap(), teacher.to_str().unwrap(), student.to_str().unwrap());
    run(&["--quiet", "train", "teacher", "--capture", c, "--preset", "tiny", "--steps", "20", "--out", t]);
    let m = maps.to_str().unwrap();
    run(&[
        "--quiet",
        "train",
        "student",
        "--teacher",
        t,
        "--envmaps",
        m,
        "--preset",
        "tiny",
        "--steps",
        "20",
        "--out",
        s,
    ]);
    let r = [cap, teacher, student];
    *g = Some((r.clone(), 1));
    r
}

/// Removes the runs once the last test using them is done.
fn done() {
    let mut g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((r, users)) = g.as_mut() {
        *users -= 1;
        if *users == 0 {
            for d in r.iter() {
                std::fs::remove_dir_all(d).ok();
            }
        }
    }
}

/// Starts the viewer on a free port with `extra` arguments; returns it and its address
/// (`127.0.0.1:PORT`).
fn start_viewer(run: &std::path::Path, extra: &[&str]) -> (Child, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_rhands"))
        .args(["view", "--run", run.to_str().unwrap(), "--port", "0", "--threads", "1"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    out.read_line(&mut line).unwrap();
    // Keep reading, so that the server never writes into a closed pipe.
    std::thread::spawn(move || for _ in out.lines() {});
    let addr = line.split("http://").nth(1).and_then(|s| s.split('/').next()).unwrap_or_else(|| panic!("{line}"));
    (child, addr.to_string())
}

type Socket = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;
