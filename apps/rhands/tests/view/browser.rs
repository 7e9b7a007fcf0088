//! `rhands view` in a real browser: headless Chromium (Debian's `chromium`, which `scripts/test`
//! installs when missing) driven over the DevTools protocol (a small client on the WebSocket
//! crate the protocol test uses). It loads the page and checks by pixels that the hand appears,
//! that a drag on the image rotates the map (the frame changes), that another map changes the
//! colour balance, that point-light mode lights the side of the hand facing the light more than
//! the other, and that the overlay shows frames per second. The page's screenshot is saved as
//! `target/view-screenshot.png` (the README's picture comes from it).

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

use super::common::{Kill, fresh_path};
use super::{Socket, done, runs, start_viewer};

/// The number of the frame the page shows (0 before the page or its first frame has loaded).
const RENDERED: &str = "Number((document.getElementById('frame') || {dataset: {}}).dataset.rendered || 0)";

/// A DevTools session attached to one page.
struct Cdp {
    ws: Socket,
    id: u64,
    session: String,
}

impl Cdp {
    async fn call(&mut self, method: &str, params: Value) -> Value {
        self.id += 1;
        let mut msg = json!({"id": self.id, "method": method, "params": params});
        if !self.session.is_empty() {
            msg["sessionId"] = json!(self.session);
        }
        self.ws.send(Message::Text(msg.to_string().into())).await.unwrap();
        loop {
            let m = tokio::time::timeout(Duration::from_secs(60), self.ws.next())
                .await
                .expect("DevTools answers")
                .unwrap()
                .unwrap();
            let Message::Text(t) = m else { continue };
            let v: Value = serde_json::from_str(t.as_str()).unwrap();
            if v["id"] == self.id {
                assert!(v.get("error").is_none(), "{method}: {v}");
                return v["result"].clone();
            }
        }
    }

    /// Evaluates a JS expression in the page and returns its value.
    async fn eval(&mut self, expr: &str) -> Value {
        let r = self
            .call("Runtime.evaluate", json!({"expression": expr, "returnByValue": true, "awaitPromise": true}))
            .await;
        assert!(r.get("exceptionDetails").is_none(), "{expr}: {r}");
        r["result"]["value"].clone()
    }

    /// Waits until the displayed frame is newer than `after` and returns its number.
    async fn frame_after(&mut self, after: u64) -> u64 {
        let t0 = Instant::now();
        loop {
            let n = self.eval(RENDERED).await.as_u64().unwrap_or(0);
            if n > after {
                // Let the newest state's frame arrive too (drags send several).
                tokio::time::sleep(Duration::from_millis(300)).await;
                let m = self.eval(RENDERED).await.as_u64().unwrap_or(0);
                if m == n {
                    return n;
                }
                continue;
            }
            assert!(t0.elapsed() < Duration::from_secs(120), "no new frame after {after}");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// Statistics of the displayed frame's pixels: mean colour of the hand (pixels
    /// brighter than the background) and the hand's mean brightness in the left and right
    /// halves, plus all pixel values for comparisons.
    async fn pixels(&mut self) -> Value {
        self.eval(
            "(() => { const im = document.getElementById('frame'); const c = document.createElement('canvas');
              c.width = im.naturalWidth; c.height = im.naturalHeight; const g = c.getContext('2d');
              g.drawImage(im, 0, 0); const d = g.getImageData(0, 0, c.width, c.height).data;
              let n = 0, r = 0, gr = 0, b = 0, left = 0, nl = 0, right = 0, nr = 0; const all = [];
              for (let y = 0; y < c.height; y++) for (let x = 0; x < c.width; x++) {
                const i = 4 * (y * c.width + x); const s = d[i] + d[i + 1] + d[i + 2]; all.push(s);
                if (s > 24) { n++; r += d[i]; gr += d[i + 1]; b += d[i + 2];
                  if (x < c.width / 2) { left += s; nl++; } else { right += s; nr++; } } }
              return { n, w: c.width, h: c.height, r: r / Math.max(n, 1), g: gr / Math.max(n, 1), b: b / Math.max(n, 1),
                       left: left / Math.max(nl, 1), right: right / Math.max(nr, 1), all }; })()",
        )
        .await
    }

    async fn mouse(&mut self, kind: &str, x: f64, y: f64, shift: bool) {
        let params = json!({"type": kind, "x": x, "y": y, "button": "left", "buttons": if kind == "mouseReleased" { 0 } else { 1 },
                            "clickCount": 1, "modifiers": if shift { 8 } else { 0 }});
        self.call("Input.dispatchMouseEvent", params).await;
    }

    async fn drag(&mut self, from: (f64, f64), dx: f64) {
        self.mouse("mousePressed", from.0, from.1, false).await;
        for k in 1..=6 {
            self.mouse("mouseMoved", from.0 + dx * k as f64 / 6.0, from.1, false).await;
        }
        self.mouse("mouseReleased", from.0 + dx, from.1, false).await;
    }
}

fn chromium() -> String {
    for c in ["chromium", "chromium-browser", "google-chrome"] {
        if Command::new(c).arg("--version").output().is_ok_and(|o| o.status.success()) {
            return c.to_string();
        }
    }
    panic!("no Chromium found: scripts/test installs Debian's `chromium` (apt-get install chromium)");
}

/// Starts headless Chromium on `url`; returns it and its DevTools WebSocket URL.
fn start_browser(url: &str, profile: &std::path::Path) -> (Child, String) {
    let mut child = Command::new(chromium())
        .args(["--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-extensions"])
        .args(["--remote-debugging-port=0", "--window-size=1280,800", "--hide-scrollbars"])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(url)
        // Chromium's own temporary folders go inside the profile, removed with it.
        .env("TMPDIR", profile)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut reader = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    let ws = loop {
        line.clear();
        assert!(reader.read_line(&mut line).unwrap() > 0, "Chromium exited before DevTools started");
        if let Some(rest) = line.split("DevTools listening on ").nth(1) {
            break rest.trim().to_string();
        }
    };
    // Keep draining its stderr so that it never blocks on a full pipe.
    std::thread::spawn(move || for _ in reader.lines() {});
    (child, ws)
}

fn mean_abs_diff(a: &Value, b: &Value) -> f64 {
    let (a, b) = (a["all"].as_array().unwrap(), b["all"].as_array().unwrap());
    a.iter().zip(b).map(|(x, y)| (x.as_f64().unwrap() - y.as_f64().unwrap()).abs()).sum::<f64>() / a.len() as f64
}

#[tokio::test(flavor = "current_thread")]
async fn the_page_shows_the_hand_and_reacts_to_drags_maps_and_the_point_light() {
    let student = runs()[2].clone();
    let (viewer, addr) = start_viewer(&student, &["--size", "96"]);
    let url = format!("http://{addr}/");
    let _viewer = Kill(viewer);
    let profile = fresh_path("browser", "profile");
    std::fs::create_dir_all(&profile).unwrap();
    let (browser, devtools) = start_browser(&url, &profile);
    let browser = Kill(browser);
    let (ws, _) = tokio_tungstenite::connect_async(devtools.as_str()).await.unwrap();
    let mut cdp = Cdp { ws, id: 0, session: String::new() };
    let targets = cdp.call("Target.getTargets", json!({})).await;
    let page = targets["targetInfos"].as_array().unwrap().iter().find(|t| t["type"] == "page").expect("a page").clone();
    let attached = cdp.call("Target.attachToTarget", json!({"targetId": page["targetId"], "flatten": true})).await;
    cdp.session = attached["sessionId"].as_str().unwrap().to_string();

    // The hand appears.
    let mut seen = cdp.frame_after(0).await;
    let first = cdp.pixels().await;
    let (w, h) = (first["w"].as_f64().unwrap(), first["h"].as_f64().unwrap());
    assert!(first["n"].as_f64().unwrap() > 0.03 * w * h, "the hand covers too little of the frame: {}", first["n"]);

    // A drag on the image rotates the map: the frame changes.
    let rect = cdp.eval("(() => { const r = document.getElementById('stage').getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2]; })()").await;
    let centre = (rect[0].as_f64().unwrap(), rect[1].as_f64().unwrap());
    cdp.drag(centre, 240.0).await;
    seen = cdp.frame_after(seen).await;
    let rotated = cdp.pixels().await;
    let rotation = cdp.eval("Number(document.getElementById('rotate').value)").await.as_f64().unwrap();
    assert!(rotation > 60.0, "the drag turned the map by {rotation}°");
    assert!(mean_abs_diff(&first, &rotated) > 0.5, "the frame did not change with the map's rotation");

    // Another map changes the colour balance.
    let balance = |p: &Value| {
        let (r, b) = (p["r"].as_f64().unwrap(), p["b"].as_f64().unwrap());
        r / b.max(1.0)
    };
    let mut balances = vec![balance(&rotated)];
    let count = cdp.eval("document.querySelectorAll('#maps img').length").await.as_u64().unwrap();
    for k in 1..count.min(4) {
        cdp.eval(&format!("document.querySelectorAll('#maps img')[{k}].click()")).await;
        seen = cdp.frame_after(seen).await;
        balances.push(balance(&cdp.pixels().await));
    }
    let (lo, hi) = balances.iter().fold((f64::MAX, f64::MIN), |(l, h), b| (l.min(*b), h.max(*b)));
    assert!(hi / lo > 1.05, "red/blue of the hand under {count} maps: {balances:?}");

    // The overlay shows frames per second.
    let overlay = cdp.eval("document.getElementById('overlay').textContent").await;
    let fps = overlay.as_str().unwrap().split_whitespace().nth(1).and_then(|v| v.parse::<f64>().ok());
    assert!(fps.is_some_and(|f| f.is_finite() && f >= 0.0), "overlay: {overlay}");

    // Point-light mode: the light on the right (+x), then on the left; the side facing it is
    // brighter.
    cdp.eval("document.getElementById('mode-point').click()").await;
    seen = cdp.frame_after(seen).await;
    let mut sides = Vec::new();
    for az in [90, -90] {
        cdp.eval(&format!(
            "(() => {{ const e = document.getElementById('l-az'); e.value = {az}; e.onchange({{target: e}}); }})()"
        ))
        .await;
        cdp.eval("(() => { const e = document.getElementById('l-el'); e.value = 0; e.onchange({target: e}); })()")
            .await;
        seen = cdp.frame_after(seen).await;
        let p = cdp.pixels().await;
        sides.push(p["right"].as_f64().unwrap() - p["left"].as_f64().unwrap());
    }
    assert!(sides[0] > sides[1] + 10.0, "right − left brightness with the light at +90° and −90°: {sides:?}");

    // Back to the map for the screenshot, with the teacher beside the student.
    cdp.eval("document.getElementById('mode-env').click()").await;
    cdp.eval(
        "(() => { const e = document.getElementById('compare'); e.value = 'teacher'; e.onchange({target: e}); })()",
    )
    .await;
    let t0 = Instant::now();
    while cdp.eval("Number(document.getElementById('frame').dataset.panels)").await.as_u64() != Some(2) {
        assert!(t0.elapsed() < Duration::from_secs(120), "the teacher's panel never came");
        seen = cdp.frame_after(seen).await;
    }
    let shot = cdp.call("Page.captureScreenshot", json!({"format": "png"})).await;
    let png = base64_decode(shot["data"].as_str().unwrap());
    let out = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/view-screenshot.png");
    std::fs::write(&out, &png).unwrap();
    eprintln!("screenshot: {}", out.display());

    drop(browser);
    std::fs::remove_dir_all(profile).ok();
    done();
}

fn base64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        _ => 63,
    } as u32;
    let bytes: Vec<u8> = s.bytes().filter(|&c| c != b'=' && !c.is_ascii_whitespace()).collect();
    let mut out = Vec::with_capacity(bytes.len() * 3 / 4);
    for chunk in bytes.chunks(4) {
        let n = chunk.iter().enumerate().fold(0u32, |acc, (i, &c)| acc | (val(c) << (18 - 6 * i)));
        for i in 0..chunk.len().saturating_sub(1) {
            out.push((n >> (16 - 8 * i)) as u8);
        }
    }
    out
}
