//! The report's runtime section: the JSON of `rhands bench relight --json` as tables (the student's
//! stages per case, the teacher, the what-ifs), its PyTorch twin side by side, and the paper's
//! runtime on a V100 for scale.

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde_json::Value;

use super::doc::{Block, Doc};

/// The paper's student runtime on a V100, one hand (ms).
const PAPER_RUNTIME: [(&str, f64); 5] = [
    ("joint features", 0.3),
    ("ray tracing (visibility)", 2.7),
    ("grid sampling 3D→UV", 1.5),
    ("texture decoding", 15.8),
    ("total (≈)", 21.0),
];

/// One group of the bench JSON: `_ms` rows and other scalar lines.
#[derive(Default)]
struct BenchGroup {
    name: String,
    ms: Vec<(String, f64)>,
    other: Vec<(String, String)>,
}

fn scalar(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Null => "n/a".into(),
        Value::Number(n) => match n.as_f64() {
            Some(f) if n.is_f64() => format!("{}", (f * 1000.0).round() / 1000.0),
            _ => n.to_string(),
        },
        v => v.to_string(),
    }
}

/// Walks `obj`: numeric `_ms` fields go to the group `name`; other scalars and arrays are lines
/// (prefixed with `prefix`); nested objects with `_ms` fields become their own groups, others are
/// flattened into this group's lines.
fn bench_walk(name: &str, prefix: &str, obj: &serde_json::Map<String, Value>, groups: &mut Vec<BenchGroup>) -> usize {
    let idx = groups.len();
    groups.push(BenchGroup { name: name.to_string(), ..Default::default() });
    bench_fill(idx, prefix, obj, groups);
    idx
}

fn bench_fill(idx: usize, prefix: &str, obj: &serde_json::Map<String, Value>, groups: &mut Vec<BenchGroup>) {
    for (k, v) in obj {
        match v {
            Value::Number(n) if k.ends_with("_ms") => {
                let label = k.trim_end_matches("_ms").replace('_', " ");
                groups[idx].ms.push((format!("{prefix}{label}"), n.as_f64().unwrap_or(f64::NAN)));
            }
            Value::Object(o) if o.iter().any(|(k, v)| k.ends_with("_ms") && v.is_number()) => {
                let group = if groups[idx].name.is_empty() { k.clone() } else { format!("{}.{k}", groups[idx].name) };
                bench_walk(&group, "", o, groups);
            }
            Value::Object(o) => bench_fill(idx, &format!("{prefix}{k}."), o, groups),
            v => groups[idx].other.push((format!("{prefix}{k}"), scalar(v))),
        }
    }
}

pub(super) fn bench_section(doc: &mut Doc, bench: Option<&Path>) -> Result<()> {
    doc.h2("Runtime");
    let Some(path) = bench else {
        doc.para("Missing: no benchmark (rhands bench relight --json) was given.");
        return Ok(());
    };
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: Value = serde_json::from_str(text.trim())
        .with_context(|| format!("parsing {} (rhands bench relight --json output)", path.display()))?;
    let Value::Object(mut obj) = v else { bail!("parsing {}: expected one JSON object", path.display()) };
    let twin = obj.remove("twin");
    let mut groups = Vec::new();
    bench_walk("", "", &obj, &mut groups);
    doc.para(
        "Median wall time per stage of one frame, in milliseconds, on the machine below. `plan` is the ray \
         march's set-up and `march` the march through the network's slab: for a frame on the CPU with one \
         ray per pixel (the student, DRAM) the direct march's per-pixel candidate boxes and then the march \
         itself; otherwise (the teacher's supersampled silhouettes, other devices) the render plan's build \
         and then its product.",
    );
    let top = groups.remove(0);
    if !top.other.is_empty() {
        doc.blocks.push(Block::Bullets(top.other.iter().map(|(k, v)| format!("{k}: {v}")).collect()));
    }
    // The student cases and the teacher first, then the what-ifs.
    let rank = |n: &str| ["one_hand", "two_hands", "teacher"].iter().position(|p| *p == n).unwrap_or(3);
    groups.sort_by_key(|g| rank(&g.name));
    let mut loose = top.ms;
    for g in groups {
        doc.h3(&g.name);
        if !g.ms.is_empty() {
            doc.table(
                vec!["stage".into(), "ms".into()],
                g.ms.iter().map(|(k, v)| vec![k.clone(), fmt_ms(*v)]).collect(),
                1,
            );
        }
        if !g.other.is_empty() {
            doc.blocks.push(Block::Bullets(g.other.iter().map(|(k, v)| format!("{k}: {v}")).collect()));
        }
    }
    if !loose.is_empty() {
        doc.h3("other");
        let rows = loose.drain(..).map(|(k, v)| vec![k, fmt_ms(v)]).collect();
        doc.table(vec!["stage".into(), "ms".into()], rows, 1);
    }
    if let Some(t) = twin.filter(|t| !t.is_null()) {
        twin_section(doc, &t);
    }
    doc.para("The paper's student, one hand, on a V100 GPU (for scale; our numbers are from the machine above):");
    let rows = PAPER_RUNTIME.iter().map(|(k, v)| vec![k.to_string(), format!("{v:.1}")]).collect();
    doc.table(vec!["stage".into(), "ms".into()], rows, 1);
    Ok(())
}

/// The PyTorch twin of the benchmark (`crate::cmd::twin`): rhands and PyTorch side by side.
fn twin_section(doc: &mut Doc, t: &Value) {
    doc.h3("PyTorch twin");
    if let Some(why) = t["skipped"].as_str() {
        doc.para(&format!("Not run: {why}."));
        return;
    }
    let f = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
    doc.para(&format!(
        "The same networks, weights, inputs, precision ({}), layouts and threads ({}), run by the pinned torch \
         wheel's own Python (torch {}) in the same benchmark, repetitions alternating; medians of {}.",
        t["precision"].as_str().unwrap_or("?"),
        t["threads"],
        t["pytorch"]["torch"].as_str().unwrap_or("?"),
        t["reps"]
    ));
    let rows = [
        ("student decoder forward", "decoder"),
        ("student decoder training step", "decoder_step"),
        ("U-Net forward (teacher, GGX)", "unet_forward"),
        ("U-Net training step", "unet_step"),
        ("GEMM 2048² (same precision)", "gemm"),
    ]
    .iter()
    .map(|(label, k)| {
        let key = format!("{k}_ms");
        vec![
            label.to_string(),
            fmt_ms(f(&t["rhands"][&key])),
            fmt_ms(f(&t["pytorch"][&key])),
            format!("{:.2}", f(&t["rhands_over_pytorch"][*k])),
        ]
    })
    .collect();
    doc.table(vec!["network".into(), "rhands ms".into(), "PyTorch ms".into(), "rhands ÷ PyTorch".into()], rows, 1);
    doc.para(&format!(
        "Decoder: {:.2} GFLOP per frame at {:.0} GFLOP/s, {:.2} of the same-precision GEMM's rate.",
        f(&t["decoder_gflop"]),
        f(&t["decoder_gflops"]),
        f(&t["decoder_gflops_over_gemm"])
    ));
    if t.get("frame_decoder_ms").is_some() {
        doc.para(&format!(
            "In the frame ({}; the median texture decoding, after the joint encoder has woken libgomp's team, where \
             the twin times each call after an idle pause): {} ms, {:.0} GFLOP/s, {:.2} of the GEMM's rate.",
            t["frame_case"].as_str().unwrap_or("?").replace('_', " "),
            fmt_ms(f(&t["frame_decoder_ms"])),
            f(&t["frame_decoder_gflops"]),
            f(&t["frame_decoder_gflops_over_gemm"])
        ));
    }
}

fn fmt_ms(v: f64) -> String {
    if v.abs() >= 100.0 {
        format!("{v:.1}")
    } else if v.abs() >= 1.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.3}")
    }
}
