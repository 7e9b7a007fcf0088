//! `rhands bench view`: the viewer end to end, as one browser tab meets it during a continuous
//! drag. The server runs in this process on a loopback port; a WebSocket client sends a control
//! state every 10 ms (the map turning by 0.5° each) for `--seconds`, and records each frame's
//! arrival. Reported (medians): frames per second delivered, the student's render time per frame
//! (measured by the server in the same run), the interval between frames, the viewer's own cost
//! per frame (the interval before a frame less its render: assembling and encoding the image,
//! sending it, taking the next state) as a fraction of the render, the PNG encode time, and the latency from a control message to the arrival of the
//! frame that shows it, in milliseconds and in frame times.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use futures_util::{SinkExt, StreamExt};
use rh_core::metrics::median;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

/// Time the viewer during a continuous drag.
#[derive(clap::Args)]
pub struct BenchArgs {
    /// A student or DRAM run (or a teacher run: point-light mode).
    #[arg(long)]
    run: PathBuf,
    /// Length of the drag in seconds.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Image side [default: the run preset's].
    #[arg(long)]
    size: Option<u32>,
    /// libtorch threads [default: the run's config; 0: libtorch's default].
    #[arg(long)]
    threads: Option<usize>,
    /// Print the results as one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(a: &BenchArgs) -> Result<()> {
    if !(a.seconds.is_finite() && (1.0..=600.0).contains(&a.seconds)) {
        bail!("--seconds: {} is not in [1, 600]", a.seconds);
    }
    let maps = super::load_maps(&rh_core::assets::require("envmaps").map_err(anyhow::Error::msg)?)?;
    let scene = super::render::load(&a.run, &[], maps, a.size)?;
    let threads = super::set_threads(&scene, a.threads);
    let point = scene.live.is_none();
    let shared = Arc::new(super::share(scene)?);
    let mut v = super::runtime()?.block_on(drag(shared, a.seconds, point))?;
    let (cpu, cores) = crate::cmd::info::machine();
    v["machine"] = json!(format!("{cpu}, {cores} logical cores"));
    v["threads"] = json!(threads);
    if a.json {
        println!("{}", serde_json::to_string(&v)?);
    } else {
        print_table(&v);
    }
    Ok(())
}

async fn drag(shared: Arc<super::Shared>, seconds: f64, point: bool) -> Result<Value> {
    let app = super::router(shared.clone());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    let server = tokio::spawn(async move { axum::serve(listener, app).await });
    let (ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws")).await.context("connecting")?;
    let (mut tx, mut rx) = ws.split();
    let Some(Ok(Message::Text(_index))) = rx.next().await else { bail!("no index from the viewer") };
    let mode = if point { "point" } else { "env" };
    let t0 = Instant::now();
    let span = Duration::from_secs_f64(seconds);
    // The sender: a state every 10 ms, its send time kept by number (1, 2, ...).
    let sender = tokio::spawn(async move {
        let mut sent = Vec::new();
        let mut tick = tokio::time::interval(Duration::from_millis(10));
        while t0.elapsed() < span {
            tick.tick().await;
            let k = sent.len() + 1;
            let state = json!({"mode": mode, "rotate_deg": 0.5 * k as f64, "point": {"azimuth_deg": 0.5 * k as f64,
                "elevation_deg": 30.0, "distance_m": 0.5, "colour": [1.0, 1.0, 1.0], "intensity": 1.0}});
            sent.push(t0.elapsed().as_secs_f64());
            if tx.send(Message::Text(state.to_string().into())).await.is_err() {
                break;
            }
        }
        (sent, tx)
    });
    // The receiver: every frame until the drag ends and the last state's frame has come.
    let mut frames: Vec<(f64, u64, f64, f64)> = Vec::new(); // (arrival s, state, render ms, encode ms)
    let mut info: Option<Value> = None;
    loop {
        let next = tokio::time::timeout(Duration::from_secs(120), rx.next()).await.context("no frame for 120 s")?;
        let Some(Ok(msg)) = next else { bail!("the viewer closed the socket") };
        match msg {
            Message::Text(t) => {
                let v: Value = serde_json::from_str(t.as_str())?;
                if v["type"] == "error" {
                    bail!("the viewer answered: {}", v["message"]);
                }
                info = Some(v);
            }
            Message::Binary(_) => {
                let v = info.take().context("a frame without its description")?;
                let render = v["panels"][0][1].as_f64().unwrap_or(f64::NAN);
                frames.push((
                    t0.elapsed().as_secs_f64(),
                    v["state"].as_u64().unwrap_or(0),
                    render,
                    v["encode_ms"].as_f64().unwrap_or(0.0),
                ));
                if sender.is_finished() {
                    break;
                }
            }
            _ => {}
        }
    }
    let (sent, _tx) = sender.await?;
    server.abort();
    if frames.len() < 3 {
        bail!("only {} frames in {seconds} s: lengthen --seconds", frames.len());
    }
    // Frames after the first (which includes the connection's warm-up).
    let f = &frames[1..];
    let intervals: Vec<f64> = f.windows(2).map(|w| (w[1].0 - w[0].0) * 1e3).collect();
    let render_ms = median(&f.iter().map(|x| x.2).collect::<Vec<_>>());
    let interval_ms = median(&intervals);
    // Per frame: the time from the previous frame's arrival to this one's, less this one's render
    // (during a drag a newer state is always waiting, so the rest is the viewer's own work).
    let own: Vec<f64> = f.windows(2).map(|w| (w[1].0 - w[0].0) * 1e3 - w[1].2).collect();
    let viewer_ms = median(&own);
    let latency: Vec<f64> = f.iter().filter_map(|x| sent.get(x.1 as usize - 1).map(|s| (x.0 - s) * 1e3)).collect();
    let latency_ms = median(&latency);
    let span_s = f.last().map_or(0.0, |l| l.0) - f[0].0;
    Ok(json!({
        "messages": sent.len(),
        "frames": frames.len(),
        "fps": (f.len() - 1) as f64 / span_s.max(1e-9),
        "render_ms": render_ms,
        "interval_ms": interval_ms,
        "viewer_ms": viewer_ms,
        "viewer_share": viewer_ms / render_ms,
        "encode_ms": median(&f.iter().map(|x| x.3).collect::<Vec<_>>()),
        "latency_ms": latency_ms,
        "latency_max_ms": latency.iter().cloned().fold(0.0, f64::max),
        "latency_frames": latency_ms / interval_ms,
        "mode": mode,
    }))
}

fn print_table(v: &Value) {
    let g = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    println!(
        "rhands bench view ({} mode) on {}, {} libtorch threads",
        v["mode"].as_str().unwrap_or("?"),
        v["machine"].as_str().unwrap_or("?"),
        v["threads"]
    );
    println!("| what | value |");
    println!("| --- | ---: |");
    println!("| control messages sent (every 10 ms) | {} |", v["messages"]);
    println!("| frames delivered | {} |", v["frames"]);
    println!("| frames per second | {:.2} |", g("fps"));
    println!("| render per frame (median, ms) | {:.1} |", g("render_ms"));
    println!("| interval between frames (median, ms) | {:.1} |", g("interval_ms"));
    println!(
        "| viewer's own cost per frame (ms; share of the render) | {:.1} ({:.1} %) |",
        g("viewer_ms"),
        100.0 * g("viewer_share")
    );
    println!("| PNG encode (median, ms) | {:.2} |", g("encode_ms"));
    println!("| latency, control → frame (median / max, ms) | {:.0} / {:.0} |", g("latency_ms"), g("latency_max_ms"));
    println!("| latency in frame times (median) | {:.2} |", g("latency_frames"));
}
