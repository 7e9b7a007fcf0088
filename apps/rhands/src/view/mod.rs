//! `rhands view`: relight a trained hand live in the browser (`docs/ARCHITECTURE.md`, "Viewer").
//!
//! An axum server on tokio serves one embedded page (`page.html`: plain HTML, CSS and JS, no
//! network fetches) and a WebSocket per tab. Each socket's task reads control states
//! ([`protocol::Control`]) and keeps only the newest in a `watch` channel; a renderer task per
//! socket takes the newest state whenever it is free, renders it on the blocking pool through
//! [`render::render`] (one scene, shared by all tabs behind a mutex: the models are loaded once)
//! and sends the frame. So while a frame renders, any number of control messages collapse into
//! one, and the queue never grows. The server opens no file after start: the client chooses maps
//! by their index in the list built at start, poses by name.

pub mod bench;
pub mod protocol;
pub mod render;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{Context, Result};
use axum::extract::State;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::response::{Html, IntoResponse};
use axum::routing::get;
use rh_core::RgbImage;
use tokio::sync::{mpsc, watch};

use protocol::{Control, FrameInfo, MapEntry, Offer, ServerMsg};

/// Relight a trained hand live in the browser.
#[derive(clap::Args)]
pub struct Args {
    /// A student or DRAM run (its teacher is found through its config and enables point-light
    /// mode and comparisons), or a teacher run (point-light mode only).
    #[arg(long)]
    run: PathBuf,
    #[arg(long, default_value_t = 8080)]
    port: u16,
    /// Address to bind: 127.0.0.1 by default; 0.0.0.0 exposes the viewer to the network.
    #[arg(long, default_value = "127.0.0.1")]
    host: std::net::IpAddr,
    /// Folder of environment maps (.hdr, .exr) [default: the built-in maps].
    #[arg(long)]
    envmaps: Option<PathBuf>,
    /// GGX or DRAM runs to compare with [default: the `ggx` and `dram` runs beside --run, as the
    /// demo lays them out, when present].
    #[arg(long = "with")]
    with: Vec<PathBuf>,
    /// Image side in pixels [default: the run preset's image size].
    #[arg(long)]
    size: Option<u32>,
    /// libtorch threads [default: the run's config; 0: libtorch's default].
    #[arg(long)]
    threads: Option<usize>,
}

/// What every connection shares.
struct Shared {
    scene: Mutex<render::Scene>,
    index: String,
    maps: usize,
    methods: Vec<String>,
    env: bool,
    teacher: bool,
}

pub fn run(a: Args) -> Result<()> {
    let dir = match &a.envmaps {
        Some(d) => d.clone(),
        None => rh_core::assets::require("envmaps").map_err(anyhow::Error::msg)?,
    };
    let maps = load_maps(&dir)?;
    let scene = render::load(&a.run, &a.with, maps, a.size)?;
    set_threads(&scene, a.threads);
    let shared = Arc::new(share(scene)?);
    runtime()?.block_on(serve(shared, SocketAddr::new(a.host, a.port)))
}

/// Sets libtorch's threads: `arg`, else the run's config (0: libtorch's default); returns them.
fn set_threads(scene: &render::Scene, arg: Option<usize>) -> usize {
    let threads =
        arg.unwrap_or_else(|| scene.live.as_ref().or(scene.teacher.as_ref()).map_or(0, |l| l.run.cfg.threads));
    if threads > 0 {
        tch::set_num_threads(threads as i32);
    }
    threads
}

/// The async runtime: one worker thread (rendering runs on the blocking pool, libtorch has its own).
fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// Every `.hdr`/`.exr` of `dir`, sorted by name.
fn load_maps(dir: &std::path::Path) -> Result<Vec<(String, rh_light::EnvMap)>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("--envmaps {}", dir.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.extension()
                .and_then(|x| x.to_str())
                .is_some_and(|x| matches!(x.to_ascii_lowercase().as_str(), "hdr" | "exr"))
        })
        .collect();
    paths.sort();
    if paths.is_empty() {
        anyhow::bail!("--envmaps {}: no .hdr or .exr map", dir.display());
    }
    let mut maps = Vec::new();
    for p in paths {
        let m = rh_light::EnvMap::load(&p).with_context(|| format!("--envmaps: {}", p.display()))?;
        let name = p.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        maps.push((name, m));
    }
    Ok(maps)
}

/// A 64 × 32 tone-mapped preview of a map (box-filtered), as a PNG data URI.
fn thumbnail(map: &rh_light::EnvMap) -> Result<String> {
    let img = map.image();
    let (w, h) = (64u32, 32u32);
    let mut data = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            let (x0, x1) = (x * img.width / w, ((x + 1) * img.width / w).max(x * img.width / w + 1));
            let (y0, y1) = (y * img.height / h, ((y + 1) * img.height / h).max(y * img.height / h + 1));
            let mut s = glam::Vec3::ZERO;
            for yy in y0..y1.min(img.height) {
                for xx in x0..x1.min(img.width) {
                    s += img.data[(yy * img.width + xx) as usize];
                }
            }
            data.push(s / ((x1 - x0) * (y1 - y0)) as f32);
        }
    }
    let small = RgbImage::from_data(w, h, data)?;
    let mean = small.data.iter().map(|p| (p.x + p.y + p.z) / 3.0).sum::<f32>() / (w * h) as f32;
    let shown = rh_core::tonemap::tonemap(&small, 0.4 / mean.max(1e-6));
    let png = rh_core::io::encode_png_display(&shown, 8).map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(format!("data:image/png;base64,{}", crate::report::doc::base64(&png)))
}

fn share(scene: render::Scene) -> Result<Shared> {
    let mut entries = Vec::new();
    for (id, (name, m)) in scene.maps.iter().enumerate() {
        entries.push(MapEntry { id, name: name.clone(), thumbnail: thumbnail(m)? });
    }
    let methods = render::compare_methods(&scene);
    let live = scene.live.as_ref().map(|l| l.run.cfg.method.name().to_string());
    let any = scene.live.as_ref().or(scene.teacher.as_ref()).context("nothing to render")?;
    let (cpu, cores) = crate::cmd::info::machine();
    let device = format!("{cpu}, {cores} cores, {:?} {:?}", any.run.rt.device, any.run.rt.kind);
    let mut defaults = Control::default();
    if scene.live.is_none() {
        defaults.mode = protocol::Mode::Point;
    }
    let index = ServerMsg::Index {
        maps: entries,
        poses: rh_hand::pose_names().iter().map(|s| s.to_string()).collect(),
        methods: methods.clone(),
        live,
        preset: any.run.cfg.preset.clone(),
        device,
        image: scene.image,
        defaults: Box::new(defaults),
    };
    Ok(Shared {
        index: serde_json::to_string(&index)?,
        maps: scene.maps.len(),
        methods,
        env: scene.live.is_some(),
        teacher: scene.teacher.is_some(),
        scene: Mutex::new(scene),
    })
}

/// The page at `/` and the WebSocket at `/ws`.
fn router(shared: Arc<Shared>) -> axum::Router {
    axum::Router::new()
        .route("/", get(|| async { Html(include_str!("page.html")) }))
        .route("/ws", get(upgrade))
        .with_state(shared)
}

async fn serve(shared: Arc<Shared>, addr: SocketAddr) -> Result<()> {
    let app = router(shared);
    let listener = tokio::net::TcpListener::bind(addr).await.with_context(|| format!("binding {addr}"))?;
    let bound = listener.local_addr()?;
    // A closed stdout (the launcher went away) must not stop the server: write, don't print.
    say(&format!("rhands view: open http://{bound}/ (Ctrl-C stops)"));
    axum::serve(listener, app)
        .with_graceful_shutdown(async {
            let _ = tokio::signal::ctrl_c().await;
        })
        .await
        .context("serving")?;
    say("rhands view: stopped");
    Ok(())
}

fn say(line: &str) {
    use std::io::Write;
    let mut out = std::io::stdout();
    let _ = writeln!(out, "{line}").and_then(|_| out.flush());
}

async fn upgrade(ws: WebSocketUpgrade, State(shared): State<Arc<Shared>>) -> impl IntoResponse {
    ws.max_message_size(protocol::MAX_SOCKET_BYTES)
        .max_frame_size(protocol::MAX_SOCKET_BYTES)
        .on_upgrade(move |socket| connection(socket, shared))
}

/// A rendered frame or an error for the socket.
enum Out {
    Frame(FrameInfo, Vec<u8>),
    Error(String),
}

fn error_text(message: String) -> String {
    serde_json::to_string(&ServerMsg::Error { message }).unwrap_or_else(|_| "{\"type\":\"error\"}".into())
}

async fn connection(mut socket: WebSocket, shared: Arc<Shared>) {
    if socket.send(Message::Text(shared.index.clone().into())).await.is_err() {
        return;
    }
    let (state_tx, state_rx) = watch::channel::<Option<(u64, Control)>>(None);
    let (out_tx, mut out_rx) = mpsc::channel::<Out>(1);
    let renderer = tokio::spawn(render_loop(shared.clone(), state_rx, out_tx));
    let mut received = 0u64;
    loop {
        tokio::select! {
            msg = socket.recv() => {
                let text = match msg {
                    Some(Ok(Message::Text(t))) => t,
                    Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break,
                    Some(Ok(Message::Binary(_))) => {
                        if socket.send(Message::Text(error_text("binary messages are not accepted".into()).into())).await.is_err() { break }
                        continue;
                    }
                    Some(Ok(_)) => continue,
                };
                let offer = Offer { maps: shared.maps, poses: rh_hand::pose_names(), methods: &shared.methods, env: shared.env, teacher: shared.teacher };
                match Control::parse(text.as_str(), &offer) {
                    Ok(c) => {
                        received += 1;
                        state_tx.send_replace(Some((received, c)));
                    }
                    Err(e) => {
                        if socket.send(Message::Text(error_text(e).into())).await.is_err() { break }
                    }
                }
            }
            out = out_rx.recv() => {
                let Some(out) = out else { break };
                let sent = match out {
                    Out::Frame(info, png) => {
                        let text = serde_json::to_string(&ServerMsg::Frame(info)).unwrap_or_default();
                        socket.send(Message::Text(text.into())).await.is_ok() && socket.send(Message::Binary(png.into())).await.is_ok()
                    }
                    Out::Error(e) => socket.send(Message::Text(error_text(e).into())).await.is_ok(),
                };
                if !sent { break }
            }
        }
    }
    renderer.abort();
}

/// Renders the newest state whenever one arrives (older unrendered ones are dropped by the
/// `watch` channel) and hands the frame to the socket's task.
async fn render_loop(shared: Arc<Shared>, mut states: watch::Receiver<Option<(u64, Control)>>, out: mpsc::Sender<Out>) {
    let mut rendered = 0u64;
    while states.changed().await.is_ok() {
        let Some((state, control)) = states.borrow_and_update().clone() else { continue };
        let s = shared.clone();
        let result = tokio::task::spawn_blocking(move || frame(&s, &control)).await;
        let msg = match result {
            Ok(Ok((mut info, png))) => {
                rendered += 1;
                info.state = state;
                info.rendered = rendered;
                Out::Frame(info, png)
            }
            Ok(Err(e)) => Out::Error(crate::cmd::one_line(&e)),
            Err(e) => Out::Error(format!("the renderer failed: {e}")),
        };
        if out.send(msg).await.is_err() {
            break;
        }
    }
}

/// One frame of `c`: the panels side by side, tone-mapped and encoded as PNG.
fn frame(shared: &Shared, c: &Control) -> Result<(FrameInfo, Vec<u8>)> {
    let r = {
        let scene = shared.scene.lock().map_err(|_| anyhow::anyhow!("the renderer failed earlier"))?;
        render::render(&scene, c)?
    };
    let t0 = Instant::now();
    let (w, h) = (r.panels[0].image.width, r.panels[0].image.height);
    let mut data = vec![glam::Vec3::ZERO; (w as usize * r.panels.len()) * h as usize];
    for (i, p) in r.panels.iter().enumerate() {
        let shown = rh_core::tonemap::tonemap(&p.image, r.exposure * c.exposure);
        for y in 0..h as usize {
            for x in 0..w as usize {
                data[y * w as usize * r.panels.len() + i * w as usize + x] = shown.data[y * w as usize + x];
            }
        }
    }
    let strip = RgbImage::from_data(w * r.panels.len() as u32, h, data)?;
    let png = rh_core::io::encode_png_display(&strip, 8).map_err(|e| anyhow::anyhow!("{e}"))?;
    let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
    let t = &r.times;
    let stages = [
        ("joint", t.joint),
        ("shadows", t.shadows),
        ("uv points", t.uv_points),
        ("visibility", t.visibility),
        ("features", t.features),
        ("network", t.network),
        ("plan", t.plan),
        ("march", t.march),
    ]
    .into_iter()
    .filter(|(_, d)| !d.is_zero())
    .map(|(n, d)| (n.to_string(), ms(d)))
    .collect();
    let info = FrameInfo {
        state: 0,
        rendered: 0,
        panels: r.panels.iter().map(|p| (p.method.clone(), p.ms)).collect(),
        stages,
        encode_ms: ms(t0.elapsed()),
        width: strip.width,
        height: strip.height,
    };
    Ok((info, png))
}
