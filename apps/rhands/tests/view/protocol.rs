//! `rhands view` over its WebSocket, without a browser: the index, a frame per control state,
//! malformed, oversized and out-of-range messages answered with an error while the server goes
//! on serving, 200 rapid control messages coalesced into far fewer frames whose last one shows
//! the last state, 16 clients at once, a flood of junk that leaves the server's memory as it was,
//! and Ctrl-C stopping the server cleanly.

use std::process::Command;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

use super::common::Kill;
use super::{Socket, done, runs, start_viewer};

pub async fn connect(addr: &str) -> (Socket, Value) {
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws")).await.unwrap();
    let index = next_text(&mut ws).await;
    assert_eq!(index["type"], "index");
    (ws, index)
}

pub async fn next(ws: &mut Socket) -> Message {
    tokio::time::timeout(Duration::from_secs(120), ws.next()).await.expect("a message in time").unwrap().unwrap()
}

pub async fn next_text(ws: &mut Socket) -> Value {
    match next(ws).await {
        Message::Text(t) => serde_json::from_str(t.as_str()).unwrap(),
        other => panic!("expected text, got {other:?}"),
    }
}

/// The next frame: its info and the decoded image.
async fn next_frame(ws: &mut Socket) -> (Value, image::RgbImage) {
    let info = next_text(ws).await;
    assert_eq!(info["type"], "frame", "{info}");
    let Message::Binary(png) = next(ws).await else { panic!("expected the PNG") };
    let img = image::load_from_memory(&png).unwrap().to_rgb8();
    (info, img)
}

async fn send(ws: &mut Socket, v: Value) {
    ws.send(Message::Text(v.to_string().into())).await.unwrap();
}

#[tokio::test(flavor = "current_thread")]
async fn the_viewer_serves_frames_coalesces_rapid_controls_and_survives_bad_messages() {
    let student = runs()[2].clone();
    let (server, addr) = start_viewer(&student, &[]);
    let mut server = Kill(server);
    let (mut ws, index) = connect(&addr).await;
    let maps = index["maps"].as_array().unwrap().len();
    assert!(maps >= 2 && index["live"] == "student", "{index}");
    assert!(index["maps"][0]["thumbnail"].as_str().unwrap().starts_with("data:image/png;base64,"));
    let side = index["image"].as_u64().unwrap() as u32;

    // One state, one frame of the student.
    send(&mut ws, json!({"map": 0})).await;
    let (info, img) = next_frame(&mut ws).await;
    assert_eq!((img.width(), img.height()), (side, side));
    assert_eq!(info["panels"][0][0], "student (under the map)");
    assert!(img.pixels().any(|p| p.0.iter().any(|&c| c > 20)), "the hand is visible");
    // Beside it, on request: the light stage's ground truth of the same scene and the teacher.
    assert_eq!(index["methods"], json!(["teacher", "ground truth"]));
    for (k, m) in ["ground truth", "teacher"].iter().enumerate() {
        send(&mut ws, json!({"map": 0, "compare": m})).await;
        let (info, img) = next_frame(&mut ws).await;
        assert_eq!(info["state"], 2 + k as u64);
        assert_eq!((img.width(), img.height()), (2 * side, side));
        assert_eq!(info["panels"][1][0], format!("{m} (under the map)"));
        let right = (0..side).flat_map(|y| (side..2 * side).map(move |x| (x, y)));
        assert!(right.map(|(x, y)| img.get_pixel(x, y).0[0] as u32).max().unwrap() > 20, "{m} shows the hand");
    }

    // Bad messages: an error each, the socket stays open.
    let huge = format!("{{\"pose_a\": \"{}\"}}", "x".repeat(20_000));
    for (text, needle) in [
        ("not json".to_string(), "not a control message"),
        (huge, "exceeds the limit"),
        (json!({"map": maps}).to_string(), "map: no map"),
        (json!({"blend": 7}).to_string(), "blend"),
        (json!({"pose_a": "../../etc/passwd"}).to_string(), "unknown pose"),
        (json!({"envmap_path": "/etc/passwd"}).to_string(), "unknown field"),
    ] {
        ws.send(Message::Text(text.into())).await.unwrap();
        let e = next_text(&mut ws).await;
        assert_eq!(e["type"], "error", "{e}");
        assert!(e["message"].as_str().unwrap().contains(needle), "{e}");
    }
    ws.send(Message::Binary(vec![1, 2, 3].into())).await.unwrap();
    assert_eq!(next_text(&mut ws).await["type"], "error");

    // 200 rapid states: far fewer frames, the last one showing state 200.
    for i in 1..=200 {
        send(&mut ws, json!({"map": 1, "rotate_deg": i as f32 * 1.5})).await;
    }
    let mut frames = 0;
    let last = loop {
        let (info, img) = next_frame(&mut ws).await;
        frames += 1;
        // States count accepted messages only: the first three and these 200.
        if info["state"].as_u64().unwrap() == 3 + 200 {
            break img;
        }
    };
    assert!(frames <= 20, "{frames} frames rendered for 200 messages");
    // A fresh client asking for the last state alone sees the same image.
    let (mut other, _) = connect(&addr).await;
    send(&mut other, json!({"map": 1, "rotate_deg": 300.0})).await;
    let (_, alone) = next_frame(&mut other).await;
    let diff =
        last.pixels().zip(alone.pixels()).flat_map(|(a, b)| (0..3).map(move |c| a[c].abs_diff(b[c]))).max().unwrap();
    assert!(diff <= 1, "the last frame differs from its state rendered alone by {diff}");

    // 16 clients at once each get their frame.
    let mut many = Vec::new();
    for i in 0..16 {
        let (mut c, _) = connect(&addr).await;
        send(&mut c, json!({"map": i % maps, "rotate_deg": 10.0 * i as f32})).await;
        many.push(c);
    }
    for c in &mut many {
        let (info, _) = next_frame(c).await;
        assert_eq!(info["state"], 1);
    }
    drop(many);
    // A flood of near-limit junk from 4 clients (4,000 messages, 60 MB) is answered message by
    // message and leaves the server's memory where it was.
    let rss = || -> u64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", server.0.id())).unwrap();
        let line = status.lines().find(|l| l.starts_with("VmRSS:")).unwrap().to_string();
        line.split_whitespace().nth(1).unwrap().parse::<u64>().unwrap() * 1024
    };
    let before = rss();
    let junk = format!("{{\"pose_a\": \"{}\"}}", "y".repeat(15_000));
    let mut flooders = Vec::new();
    for _ in 0..4 {
        flooders.push(connect(&addr).await.0);
    }
    // In rounds of 50 per client, so that neither side's socket buffers fill while the other
    // waits.
    for _ in 0..20 {
        for f in &mut flooders {
            for _ in 0..50 {
                f.send(Message::Text(junk.clone().into())).await.unwrap();
            }
        }
        for f in &mut flooders {
            for _ in 0..50 {
                assert_eq!(next_text(f).await["type"], "error");
            }
        }
    }
    let after = rss();
    assert!(after < before + 64 * 1024 * 1024, "the server grew from {before} to {after} bytes");
    drop(flooders);
    drop(ws);
    drop(other);

    // Ctrl-C: a clean stop.
    let pid = server.0.id().to_string();
    assert!(Command::new("kill").args(["-INT", &pid]).status().unwrap().success());
    let status = server.0.wait().unwrap();
    assert!(status.success(), "{status:?}");
    done();
}
