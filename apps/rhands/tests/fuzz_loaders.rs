//! Seeded mutations of valid inputs for every loader a user reaches besides glTF (which has its
//! own harness in rh-hand): scene files, θ files, OBJ meshes, PNG/EXR/HDR images, environment
//! maps, a capture's metadata, a run's `config.toml` and its checkpoint. JSON and TOML inputs get
//! structure-aware mutations (a node replaced by an extreme number, a string, null, a deep nest;
//! a key removed or added; the text truncated); binary inputs get header-field and byte
//! mutations (a 32-bit field set to 0 or 2³²−1 near the start, bytes overwritten, a truncation).
//! Every mutant must load or fail with an error naming the file, within 10 s, and nothing may
//! panic, not even a panic that a loader catches (a panic hook counts them).
//! `RHANDS_FUZZ_CASES` sets the cases per loader (default 60; the long run uses 800+ per loader) and
//! `RHANDS_FUZZ_SEED` which mutants (default 0, the suite's fixed set).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use rh_core::rng::SplitMix64;
use serde_json::Value;

static PANICS: AtomicUsize = AtomicUsize::new(0);

fn cases() -> u64 {
    std::env::var("RHANDS_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(60)
}

/// `RHANDS_FUZZ_SEED` (default 0, the suite's fixed set): other seeds draw other mutants.
fn seed() -> u64 {
    std::env::var("RHANDS_FUZZ_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(0)
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rhands-fuzz-{name}-{}", std::process::id()));
    std::fs::remove_dir_all(&d).ok();
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Values that break assumptions.
fn odd_value(rng: &mut SplitMix64) -> Value {
    match rng.below(12) {
        0 => Value::from(0),
        1 => Value::from(-1),
        2 => Value::from(u32::MAX),
        3 => Value::from(u64::MAX),
        4 => Value::from(1e308),
        5 => Value::from(-1e38),
        6 => Value::from(65536),
        7 => Value::from(1_000_000_000),
        8 => Value::Null,
        9 => Value::from("x"),
        10 => {
            // Deep nesting (a parser's recursion limit).
            let mut v = Value::from(1);
            for _ in 0..(200 + rng.below(300)) {
                v = Value::Array(vec![v]);
            }
            v
        }
        _ => Value::Array(vec![Value::from(0.5); 1 + rng.below(40) as usize]),
    }
}

/// A random node of `v` (by a random walk from the root), replaced or removed.
fn mutate_json(rng: &mut SplitMix64, v: &mut Value) {
    let depth = rng.below(6);
    mutate_at(rng, v, depth);
}

fn mutate_at(rng: &mut SplitMix64, node: &mut Value, depth: u64) {
    if depth > 0 {
        let len = match node {
            Value::Object(m) => m.len(),
            Value::Array(a) => a.len(),
            _ => 0,
        };
        if len > 0 {
            let i = rng.below(len as u64) as usize;
            let child = match node {
                Value::Object(m) => m.values_mut().nth(i),
                Value::Array(a) => a.get_mut(i),
                _ => None,
            };
            if let Some(c) = child {
                return mutate_at(rng, c, depth - 1);
            }
        }
    }
    match (rng.below(4), node) {
        (0, Value::Object(m)) if !m.is_empty() => {
            let k = m.keys().nth(rng.below(m.len() as u64) as usize).cloned().unwrap();
            m.remove(&k);
        }
        (1, Value::Object(m)) => {
            m.insert("unexpected_key".into(), Value::from(1));
        }
        (2, Value::Array(a)) if !a.is_empty() => {
            let keep = rng.below(a.len() as u64) as usize;
            a.truncate(keep);
        }
        (_, n) => *n = odd_value(rng),
    }
}

/// A mutated JSON text of `valid`: structure-aware most of the time, else the text truncated.
fn mutate_json_text(rng: &mut SplitMix64, valid: &str) -> Vec<u8> {
    if rng.below(8) == 0 {
        return valid.as_bytes()[..rng.below(valid.len() as u64) as usize].to_vec();
    }
    let mut v: Value = serde_json::from_str(valid).unwrap();
    for _ in 0..1 + rng.below(3) {
        mutate_json(rng, &mut v);
    }
    serde_json::to_vec_pretty(&v).unwrap()
}

/// A mutated binary file: a 32-bit field near the start set to an extreme, bytes overwritten, or
/// a truncation.
fn mutate_bytes(rng: &mut SplitMix64, valid: &[u8]) -> Vec<u8> {
    let mut b = valid.to_vec();
    for _ in 0..1 + rng.below(3) {
        match rng.below(4) {
            0 if b.len() > 4 => {
                let at = rng.below(b.len().min(400) as u64 - 3) as usize;
                let v: u32 = [0, 1, u32::MAX, 0x7FFF_FFFF, 65_536, 1 << 20][rng.below(6) as usize];
                b[at..at + 4].copy_from_slice(&v.to_le_bytes());
            }
            1 if b.len() > 4 => {
                let at = rng.below(b.len().min(400) as u64 - 3) as usize;
                let v: u32 = [0, u32::MAX, 65_536, 1 << 20][rng.below(4) as usize];
                b[at..at + 4].copy_from_slice(&v.to_be_bytes());
            }
            2 if !b.is_empty() => {
                for _ in 0..1 + rng.below(8) {
                    let at = rng.below(b.len() as u64) as usize;
                    b[at] = rng.below(256) as u8;
                }
            }
            _ => {
                let keep = rng.below(b.len() as u64 + 1) as usize;
                b.truncate(keep);
            }
        }
    }
    b
}

/// Writes case `n`'s mutant: (path, bytes).
type Maker<'a> = dyn FnMut(&mut SplitMix64, u64) -> (PathBuf, Vec<u8>) + 'a;

/// Counts of one loader's run.
#[derive(Default)]
struct Tally {
    loaded: usize,
    refused: usize,
    failures: Vec<String>,
}

/// Runs `load` on `n` mutants written by `make` (path, bytes); `load` gets the file and returns
/// its error text, if any, which must name the file.
fn run_cases(what: &str, n: u64, make: &mut Maker, load: &dyn Fn(&Path) -> Result<(), String>) -> Tally {
    run_cases_naming(what, n, make, load, &|p| p.file_name().unwrap().to_string_lossy().into_owned())
}

/// [`run_cases`] where an error must contain `named(file)` instead of the file's name.
fn run_cases_naming(
    what: &str,
    n: u64,
    make: &mut Maker,
    load: &dyn Fn(&Path) -> Result<(), String>,
    named: &dyn Fn(&Path) -> String,
) -> Tally {
    let mut tally = Tally::default();
    for case in 0..n {
        let mut rng = SplitMix64::stream(case, 0xF022 ^ seed().wrapping_mul(0x9E37_79B9));
        let (path, bytes) = make(&mut rng, case);
        std::fs::write(&path, &bytes).unwrap();
        let before = PANICS.load(Ordering::SeqCst);
        let start = Instant::now();
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| load(&path)));
        let panicked = PANICS.load(Ordering::SeqCst) > before;
        let secs = start.elapsed().as_secs_f64();
        let name = named(&path);
        if secs > 10.0 {
            tally.failures.push(format!("{what} case {case}: took {secs:.0} s"));
        }
        match result {
            _ if panicked => tally.failures.push(format!("{what} case {case}: panicked")),
            Ok(Ok(())) => tally.loaded += 1,
            Ok(Err(e)) if e.contains(&name) => tally.refused += 1,
            Ok(Err(e)) => tally.failures.push(format!("{what} case {case}: error without the file name: {e}")),
            Err(_) => tally.failures.push(format!("{what} case {case}: panicked")),
        }
    }
    eprintln!("{what}: {n} cases, {} loaded, {} refused with an error naming the file", tally.loaded, tally.refused);
    tally
}

fn with_panic_counter<T>(f: impl FnOnce() -> T) -> T {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(|info| {
        PANICS.fetch_add(1, Ordering::SeqCst);
        eprintln!("panic: {info}");
    }));
    let r = f();
    std::panic::set_hook(previous);
    r
}

fn check(tallies: Vec<(&str, Tally)>) {
    let mut failures = Vec::new();
    for (what, t) in tallies {
        if t.refused == 0 {
            failures.push(format!("{what}: no mutant was refused (the mutations hit nothing)"));
        }
        failures.extend(t.failures);
    }
    assert!(failures.is_empty(), "{} failures:\n{}", failures.len(), failures.join("\n"));
}

const SCENE: &str = r#"{
  "camera": {"origin": [0, 0.05, 0.6], "target": [0, 0.05, 0], "up": [0, 1, 0], "fov_x_deg": 40, "width": 16, "height": 16},
  "objects": [
    {"sphere": {"center": [0, 0.05, 0], "radius": 0.05}, "material": {"lambert": {"albedo": [0.6, 0.5, 0.4]}}},
    {"hand": {"subject": "procedural", "side": "right", "pose": "fist", "root": {"rotation_deg": [0, 0, 0], "translation": [0, -0.07, 0]}}}
  ],
  "lights": [{"point": {"position": [0.5, 0.8, 1.0], "intensity": [3, 3, 3]}}, {"directional": {"direction": [0, 1, 0], "irradiance": [1, 1, 1]}}],
  "samples_per_pixel": 1,
  "seed": 3
}"#;

#[test]
fn mutated_text_inputs_load_or_fail_cleanly() {
    let n = cases();
    let dir = scratch("text");
    let theta = serde_json::to_string(&vec![0.1f64; 25]).unwrap();
    let obj = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvn 0 0 1\nvt 0 0\nf 1 2 3\nf 1//1 3//1 4//1\nf 1/1 2/1 4/1\n";
    let toml_text = rh_infer::TrainConfig::preset(rh_infer::Method::Teacher, "tiny").unwrap().to_toml().unwrap();
    let tallies = with_panic_counter(|| {
        let mut out = Vec::new();
        let d = dir.clone();
        out.push((
            "scene",
            run_cases(
                "scene JSON",
                n,
                &mut |rng, case| (d.join(format!("{case}_scene.json")), mutate_json_text(rng, SCENE)),
                &|p| rh_stage::Scene::load(p).map(|_| ()).map_err(|e| e.to_string()),
            ),
        ));
        out.push((
            "theta",
            run_cases(
                "θ JSON",
                n,
                &mut |rng, case| (d.join(format!("{case}_theta.json")), mutate_json_text(rng, &theta)),
                &|p| {
                    let text = std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()))?;
                    rh_hand::Pose::from_json_str(&text).map(|_| ()).map_err(|e| format!("{}: {e}", p.display()))
                },
            ),
        ));
        out.push((
            "obj",
            run_cases(
                "OBJ",
                n,
                &mut |rng, case| {
                    let mut text = obj.to_string();
                    for _ in 0..1 + rng.below(3) {
                        let odd = ["1e38", "-1", "0", "4294967295", "nan", "inf", "x", "", "1e400", "/"];
                        let tokens: Vec<&str> = text.split(' ').collect();
                        let at = rng.below(tokens.len() as u64) as usize;
                        let mut t: Vec<String> = tokens.iter().map(|s| s.to_string()).collect();
                        t[at] = odd[rng.below(odd.len() as u64) as usize].to_string()
                            + if t[at].ends_with('\n') { "\n" } else { "" };
                        text = t.join(" ");
                    }
                    (d.join(format!("{case}_mesh.obj")), text.into_bytes())
                },
                &|p| rh_stage::obj::read_obj(p).map(|_| ()).map_err(|e| e.to_string()),
            ),
        ));
        out.push((
            "config",
            run_cases(
                "run config.toml",
                n,
                &mut |rng, case| {
                    let path = d.join(format!("{case}_config.toml"));
                    if rng.below(8) == 0 {
                        return (path, toml_text.as_bytes()[..rng.below(toml_text.len() as u64) as usize].to_vec());
                    }
                    // Structure-aware through JSON: the same tree, mutated, written back as TOML.
                    let tree: toml::Value = toml::from_str(&toml_text).unwrap();
                    let mut v: Value = serde_json::to_value(&tree).unwrap();
                    mutate_json(rng, &mut v);
                    let back: Result<toml::Value, _> = serde_json::from_value(strip_nulls(v));
                    let text = back.ok().and_then(|t| toml::to_string(&t).ok()).unwrap_or_else(|| "steps = [[[".into());
                    (path, text.into_bytes())
                },
                &|p| rh_infer::TrainConfig::load(p).map(|_| ()).map_err(|e| e.to_string()),
            ),
        ));
        out
    });
    std::fs::remove_dir_all(&dir).ok();
    check(tallies);
}

/// TOML has no null: drop null members and array items (a mutation that made one is then a
/// removal).
fn strip_nulls(v: Value) -> Value {
    match v {
        Value::Object(m) => {
            Value::Object(m.into_iter().filter(|(_, v)| !v.is_null()).map(|(k, v)| (k, strip_nulls(v))).collect())
        }
        Value::Array(a) => Value::Array(a.into_iter().filter(|v| !v.is_null()).map(strip_nulls).collect()),
        other => other,
    }
}

#[test]
fn mutated_images_and_maps_load_or_fail_cleanly() {
    let n = cases();
    let dir = scratch("images");
    let mut img = rh_core::RgbImage::new(24, 12);
    for (i, p) in img.data.iter_mut().enumerate() {
        *p = rh_core::Vec3::new(i as f32 / 288.0, 0.5, 2.0);
    }
    let (png, exr, hdr) = (dir.join("valid.png"), dir.join("valid.exr"), dir.join("valid.hdr"));
    rh_core::io::write_png_display(&png, &rh_core::tonemap::tonemap(&img, 1.0), 8).unwrap();
    rh_core::io::write_exr(&exr, &img, rh_core::io::ExrPrecision::F32).unwrap();
    rh_core::io::write_hdr(&hdr, &img).unwrap();
    let valid: Vec<(&str, Vec<u8>)> = vec![
        ("png", std::fs::read(&png).unwrap()),
        ("exr", std::fs::read(&exr).unwrap()),
        ("hdr", std::fs::read(&hdr).unwrap()),
    ];
    let tallies = with_panic_counter(|| {
        let mut out = Vec::new();
        for (ext, bytes) in &valid {
            let d = dir.clone();
            out.push((
                *ext,
                run_cases(
                    &format!("{ext} image"),
                    n,
                    &mut |rng, case| (d.join(format!("{case}_image.{ext}")), mutate_bytes(rng, bytes)),
                    &|p| rh_core::io::read_rgb(p).map(|_| ()).map_err(|e| e.to_string()),
                ),
            ));
            if *ext != "png" {
                out.push((
                    *ext,
                    run_cases(
                        &format!("{ext} environment map"),
                        n / 2,
                        &mut |rng, case| (d.join(format!("{case}_map.{ext}")), mutate_bytes(rng, bytes)),
                        &|p| rh_light::EnvMap::load(p).map(|_| ()).map_err(|e| e.to_string()),
                    ),
                ));
            }
        }
        let d = dir.clone();
        out.push((
            "mask",
            run_cases(
                "png mask",
                n / 2,
                &mut |rng, case| (d.join(format!("{case}_mask.png")), mutate_bytes(rng, &valid[0].1)),
                &|p| rh_core::io::read_gray(p).map(|_| ()).map_err(|e| e.to_string()),
            ),
        ));
        out
    });
    std::fs::remove_dir_all(&dir).ok();
    check(tallies);
}

/// A capture's metadata (capture.json, calibration.json, lights.json, frames.json, splits.json,
/// noise.json) and a run's checkpoint (weights.safetensors, state.json), each mutated in a copy.
#[test]
fn mutated_captures_and_checkpoints_open_or_fail_cleanly() {
    let n = cases().div_ceil(2);
    let dir = scratch("folders");
    let capture = dir.join("capture");
    rh_train::fixture::tiny_capture(&capture).unwrap();
    let run = dir.join("run");
    let mut cfg = rh_train::fixture::tiny_config(rh_infer::Method::Teacher, 2).unwrap();
    cfg.checkpoint_every = 2;
    rh_train::Trainer::new(cfg, &capture, &run).unwrap().train(|_, _| {}).unwrap();
    let ck = rh_train::Checkpoint::latest(&run.join("checkpoints")).unwrap().unwrap();
    let metadata = ["capture.json", "calibration.json", "lights.json", "frames.json", "splits.json", "noise.json"];
    let tallies = with_panic_counter(|| {
        let mut out = Vec::new();
        for file in metadata {
            let original = std::fs::read_to_string(capture.join(file)).unwrap();
            let cap = capture.clone();
            // A mutation can make two files disagree; the error may then name either: it must
            // name a file of the capture.
            out.push((
                file,
                run_cases_naming(
                    &format!("capture {file}"),
                    n,
                    &mut |rng, _| (cap.join(file), mutate_json_text(rng, &original)),
                    &|p| rh_stage::Capture::open(p.parent().unwrap()).map(|_| ()).map_err(|e| e.to_string()),
                    &|p| p.parent().unwrap().display().to_string(),
                ),
            ));
            std::fs::write(capture.join(file), &original).unwrap();
        }
        for file in ["weights.safetensors", "state.json"] {
            let original = std::fs::read(ck.join(file)).unwrap();
            let c = ck.clone();
            let r = run.clone();
            out.push((
                file,
                run_cases(
                    &format!("checkpoint {file}"),
                    n,
                    &mut |rng, _| {
                        let bytes = if file.ends_with(".json") {
                            mutate_json_text(rng, std::str::from_utf8(&original).unwrap())
                        } else {
                            mutate_safetensors(rng, &original)
                        };
                        (c.join(file), bytes)
                    },
                    &|_| {
                        // The checkpoint as evaluation loads it, and as training resumes it.
                        rh_infer::load_run(&r).map(|_| ()).map_err(|e| e.to_string())?;
                        rh_train::Trainer::resume(&r, &capture, None).map(|_| ()).map_err(|e| e.to_string())
                    },
                ),
            ));
            std::fs::write(ck.join(file), &original).unwrap();
        }
        out
    });
    std::fs::remove_dir_all(&dir).ok();
    check(tallies);
}

/// A safetensors file mutated in its JSON header (dtype, shape, offsets of one tensor) or its
/// data (a NaN written over a value, bytes overwritten, a truncation).
fn mutate_safetensors(rng: &mut SplitMix64, valid: &[u8]) -> Vec<u8> {
    let len = u64::from_le_bytes(valid[..8].try_into().unwrap()) as usize;
    let mut header: Value = serde_json::from_slice(&valid[8..8 + len]).unwrap();
    let data = valid[8 + len..].to_vec();
    match rng.below(4) {
        0 | 1 => {
            let names: Vec<String> =
                header.as_object().unwrap().keys().filter(|k| *k != "__metadata__").cloned().collect();
            let name = &names[rng.below(names.len() as u64) as usize];
            let t = &mut header[name];
            match rng.below(3) {
                0 => t["dtype"] = Value::from(["F16", "I64", "BF16", "Q8", "F64"][rng.below(5) as usize]),
                1 => {
                    t["shape"] = [
                        serde_json::json!([1_000_000, 1_000_000]),
                        serde_json::json!([0]),
                        serde_json::json!([u32::MAX]),
                        serde_json::json!([-1]),
                    ][rng.below(4) as usize]
                        .clone()
                }
                _ => {
                    t["data_offsets"] = serde_json::json!([[0, u64::MAX], [8, 4], [0, 1 << 40]][rng.below(3) as usize])
                }
            }
            let mut h = serde_json::to_vec(&header).unwrap();
            while !h.len().is_multiple_of(8) {
                h.push(b' ');
            }
            let mut out = (h.len() as u64).to_le_bytes().to_vec();
            out.extend(h);
            out.extend(data);
            out
        }
        2 => {
            let mut out = valid.to_vec();
            let at = 8 + len + 4 * rng.below((data.len() / 4) as u64) as usize;
            out[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
            out
        }
        _ => mutate_bytes(rng, valid),
    }
}
