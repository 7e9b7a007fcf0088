//! The end-to-end report (`runs/demo/report.html` and `report.md`).
//!
//! One list of blocks (headings, paragraphs, tables, images, the curves chart) is rendered twice:
//! as a self-contained HTML page (CSS inline, every image a base64 `data:` URI, the chart as inline
//! SVG; it opens from disk with no server and no network) and as Markdown whose images are copies
//! under `OUT/report/`, linked by relative path, so the report survives the runs being moved.
//!
//! Inputs are the files the pipeline already writes: `EVAL/metrics.json`
//! ([`rh_eval::olat_eval::EvalReport`]), `RUN/metrics.jsonl` ([`rh_infer::run::MetricsLine`]), the JSON
//! of `rhands bench relight --json`, PNG grids and the turntable. The paper's numbers quoted here
//! are the paper's (Table 1, subject 1; runtime on a V100; `docs/ARCHITECTURE.md`,
//! "Evaluation protocol" and "Runtime budget").

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use rh_eval::olat_eval::{EvalReport, SeqMetrics};

pub mod curves;
pub mod doc;
mod runtime;

use curves::{Curve, curves_svg, read_curve};
use doc::{Block, Doc, ext_of, read_image, safe_stem};
use runtime::bench_section;

/// Everything the report shows; see [`write_report`].
pub struct ReportInputs {
    pub title: String,
    /// "What was run": ordered key/value rows (preset, sizes, machine, seeds, per-stage wall times...).
    pub run_info: Vec<(String, String)>,
    /// Per subject: its name and the path of an OLAT evaluation's metrics.json.
    pub olat: Vec<(String, PathBuf)>,
    /// The env-map evaluation's metrics.json (student, DRAM, teacher, maybe ggx vs ground truth).
    pub env: Option<PathBuf>,
    /// `rhands bench relight --json` output saved to a file (one JSON object, times in ms).
    pub bench: Option<PathBuf>,
    /// Training curves: (label, e.g. "teacher (subject procedural)", RUN/metrics.jsonl).
    pub curves: Vec<(String, PathBuf)>,
    /// The figures the report opens with, before any table (caption, PNG path): the side-by-side
    /// comparisons a reader looks at first.
    pub lead: Vec<(String, PathBuf)>,
    /// Qualitative figures: (caption, PNG path); a README.md beside a figure is shown with it.
    pub figures: Vec<(String, PathBuf)>,
    /// Turntable: an animated GIF, or a folder of `frame_*.png` (shown as a row of frames).
    pub turntable: Option<PathBuf>,
    /// (heading, body): plain-text paragraphs, blank-line separated, "- " bullets.
    pub notes: Vec<(String, String)>,
}

/// Paper, Table 1, subject 1 (right, left, both): MSE ×10⁻³ and SSIM.
const PAPER_GGX: ([f64; 3], [f64; 3]) = ([15.2, 19.5, 59.8], [0.959, 0.958, 0.920]);
const PAPER_OURS: ([f64; 3], [f64; 3]) = ([4.9, 5.9, 15.8], [0.979, 0.981, 0.954]);
/// Sequences in the paper's order; any others follow alphabetically.
const SEQS: [&str; 3] = ["right", "left", "both"];
/// At most this many turntable frames are shown (evenly subsampled).
const MAX_FRAMES: usize = 48;

/// Writes `out_dir/report.html`, `out_dir/report.md` and `out_dir/report/curves.svg` (with copies
/// of every image under `out_dir/report/`); returns the paths of the HTML and the Markdown.
///
/// Missing optional inputs are skipped with a line saying what is missing; a listed file that does
/// not exist or does not parse is an error naming the file. Nothing is written before every input
/// has been read.
pub fn write_report(inputs: &ReportInputs, out_dir: &Path) -> Result<(PathBuf, PathBuf)> {
    let mut doc = Doc::default();
    let mut assets: Vec<(String, Vec<u8>)> = Vec::new();

    if !inputs.lead.is_empty() {
        doc.h2("At a glance");
        for (i, (caption, path)) in inputs.lead.iter().enumerate() {
            let bytes = read_image(path)?;
            let name = format!("lead_{:02}_{}.{}", i + 1, safe_stem(path), ext_of(&bytes));
            doc.blocks.push(Block::Image {
                caption: caption.clone(),
                rel: format!("report/{name}"),
                bytes: bytes.clone(),
            });
            assets.push((name, bytes));
        }
    }

    doc.h2("What was run");
    if inputs.run_info.is_empty() {
        doc.para("No run information was given.");
    } else {
        let rows = inputs.run_info.iter().map(|(k, v)| vec![k.clone(), v.clone()]).collect();
        doc.table(vec!["what".into(), "value".into()], rows, 2);
    }

    olat_section(&mut doc, &inputs.olat)?;
    env_section(&mut doc, inputs.env.as_deref())?;
    bench_section(&mut doc, inputs.bench.as_deref())?;

    doc.h2("Training curves");
    if inputs.curves.is_empty() {
        doc.para("Missing: no training runs (metrics.jsonl) were given.");
    } else {
        let runs: Vec<Curve> = inputs.curves.iter().map(|(l, p)| read_curve(l, p)).collect::<Result<_>>()?;
        let svg = curves_svg(&runs);
        doc.para(&format!(
            "Loss (log scale) and training SSIM against the step, and below them each step's gradient norm before \
             clipping (log scale; runs that logged it); thin lines are the raw values, thick lines a centred moving \
             average over ≈2% of each run's steps (of the logarithm on the log scales). {}.",
            runs.iter()
                .map(|r| format!("{}: {} steps", r.label, r.points.last().map_or(0, |p| p.step)))
                .collect::<Vec<_>>()
                .join("; ")
        ));
        doc.blocks.push(Block::Svg { svg: svg.clone(), rel: "report/curves.svg".into() });
        assets.push(("curves.svg".into(), svg.into_bytes()));
    }

    doc.h2("Qualitative results");
    if inputs.figures.is_empty() {
        doc.para("Missing: no figures were given.");
    }
    let mut readmes_shown = std::collections::HashSet::new();
    for (i, (caption, path)) in inputs.figures.iter().enumerate() {
        let bytes = read_image(path)?;
        let name = format!("fig_{:02}_{}.{}", i + 1, safe_stem(path), ext_of(&bytes));
        doc.blocks.push(Block::Image { caption: caption.clone(), rel: format!("report/{name}"), bytes: bytes.clone() });
        assets.push((name, bytes));
        let readme = path.parent().map(|d| d.join("README.md"));
        if let Some(readme) = readme.filter(|r| r.is_file())
            && readmes_shown.insert(readme.clone())
        {
            let text = std::fs::read_to_string(&readme).with_context(|| format!("reading {}", readme.display()))?;
            let dir = readme.parent().and_then(|d| d.file_name()).map(|d| d.to_string_lossy().into_owned());
            let summary = format!("About this figure ({}/README.md)", dir.unwrap_or_default());
            doc.blocks.push(Block::Details { summary, text });
        }
    }

    doc.h2("Turntable");
    match &inputs.turntable {
        None => doc.para("Missing: no turntable was given."),
        Some(path) => turntable(&mut doc, &mut assets, path)?,
    }

    for (heading, body) in &inputs.notes {
        doc.h2(heading);
        doc.text(body);
    }

    let html = doc.html(&inputs.title);
    let md = doc.markdown(&inputs.title);
    let assets_dir = out_dir.join("report");
    for (name, bytes) in &assets {
        rh_core::io::write_atomic(&assets_dir.join(name), bytes)?;
    }
    let (html_path, md_path) = (out_dir.join("report.html"), out_dir.join("report.md"));
    rh_core::io::write_atomic(&html_path, html.as_bytes())?;
    rh_core::io::write_atomic(&md_path, md.as_bytes())?;
    Ok((html_path, md_path))
}

// ---------------------------------------------------------------------------------------------
// Sections.

fn read_eval(path: &Path) -> Result<EvalReport> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {} (an evaluation's metrics.json)", path.display()))
}

/// Sequences of a report: the paper's three first, then any others.
fn seqs_of(r: &EvalReport) -> Vec<String> {
    let mut all: Vec<String> = r.methods.values().flat_map(|m| m.keys().cloned()).collect();
    all.sort();
    all.dedup();
    let mut out: Vec<String> = SEQS.iter().filter(|s| all.iter().any(|a| a == *s)).map(|s| s.to_string()).collect();
    out.extend(all.into_iter().filter(|a| !SEQS.contains(&a.as_str())));
    if out.is_empty() {
        out = SEQS.iter().map(|s| s.to_string()).collect();
    }
    out
}

/// Methods in `preferred` order first, then the rest alphabetically.
fn methods_of<'a>(r: &'a EvalReport, preferred: &[&str]) -> Vec<&'a str> {
    let mut out: Vec<&str> =
        preferred.iter().filter_map(|p| r.methods.get_key_value(*p).map(|(k, _)| k.as_str())).collect();
    out.extend(r.methods.keys().map(String::as_str).filter(|k| !preferred.contains(k)));
    out
}

fn metrics_header(seqs: &[String]) -> Vec<String> {
    let mut h = vec!["method".to_string()];
    h.extend(seqs.iter().map(|s| format!("MSE ×10⁻³ {s}")));
    h.extend(seqs.iter().map(|s| format!("SSIM {s}")));
    h
}

fn metrics_row(name: &str, per: &BTreeMap<String, SeqMetrics>, seqs: &[String]) -> Vec<String> {
    let mut row = vec![name.to_string()];
    row.extend(seqs.iter().map(|s| per.get(s).map_or("—".into(), |m| m.mse_cell(2))));
    row.extend(seqs.iter().map(|s| per.get(s).map_or("—".into(), |m| m.ssim_cell(3))));
    row
}

/// "a MSE / b MSE: right 0.43, left 0.40, both 0.30".
fn ratio_line(r: &EvalReport, a: &str, b: &str, seqs: &[String]) -> Option<String> {
    let row = |n: &str| r.methods.get(n).or_else(|| r.floors.get(n));
    let (pa, pb) = (row(a)?, row(b)?);
    let parts: Vec<String> = seqs
        .iter()
        .filter_map(|s| {
            let (x, y) = (pa.get(s)?.mse_e3, pb.get(s)?.mse_e3);
            Some(format!("{s} {}", if y > 0.0 { format!("{:.2}", x / y) } else { "n/a".into() }))
        })
        .collect();
    (!parts.is_empty()).then(|| format!("{a} MSE / {b} MSE: {}", parts.join(", ")))
}

fn provenance(doc: &mut Doc, r: &EvalReport, seqs: &[String]) {
    let images: Vec<String> = seqs
        .iter()
        .filter_map(|s| r.methods.values().find_map(|m| m.get(s)).map(|m| format!("{s} {}", m.images)))
        .collect();
    let mut items = Vec::new();
    if !images.is_empty() {
        items.push(format!("Images per sequence: {}.", images.join(", ")));
    }
    for (method, (run, step)) in &r.runs {
        items.push(format!("{method}: {run} at step {step}"));
    }
    if !items.is_empty() {
        doc.blocks.push(Block::Bullets(items));
    }
    doc.para("Protocol:");
    doc.blocks.push(Block::Pre(r.protocol.clone()));
}

fn olat_section(doc: &mut Doc, olat: &[(String, PathBuf)]) -> Result<()> {
    doc.h2("Table 1 analog: neural teacher vs GGX");
    if olat.is_empty() {
        doc.para("Missing: no OLAT evaluation (metrics.json) was given.");
        return Ok(());
    }
    doc.para(
        "Held-out poses and lights of the synthetic light stage, one point light at a time (OLAT). Lower MSE and \
         higher SSIM are better. The paper's rows are its subject 1 on a real light stage: the absolute numbers \
         are not comparable with ours, the ratio between the two methods is.",
    );
    for (subject, path) in olat {
        let r = read_eval(path)?;
        let seqs = seqs_of(&r);
        doc.h3(&format!("Subject {subject}"));
        let seeds = r.methods.values().flat_map(|p| p.values()).find_map(|m| m.spread.map(|s| s.seeds));
        match seeds {
            Some(n) => doc.para(&format!(
                "Each cell: mean ± sample standard deviation over {n} training seeds of the teacher and GGX (same \
                 capture)."
            )),
            None => doc.para("One training seed (seed 0); `rhands demo --seeds 3` reports mean ± std over seeds."),
        }
        let mut rows: Vec<Vec<String>> =
            methods_of(&r, &["ggx", "teacher"]).into_iter().map(|m| metrics_row(m, &r.methods[m], &seqs)).collect();
        rows.extend(r.floors.iter().map(|(name, per)| metrics_row(name, per, &seqs)));
        for (name, (mse, ssim)) in [("paper GGX (subject 1)", PAPER_GGX), ("paper ours (subject 1)", PAPER_OURS)] {
            let mut row = vec![name.to_string()];
            row.extend(
                seqs.iter()
                    .map(|s| SEQS.iter().position(|q| q == s).map_or("—".into(), |i| format!("{:.2}", mse[i]))),
            );
            row.extend(
                seqs.iter()
                    .map(|s| SEQS.iter().position(|q| q == s).map_or("—".into(), |i| format!("{:.3}", ssim[i]))),
            );
            rows.push(row);
        }
        doc.table(metrics_header(&seqs), rows, 1);
        let paper: Vec<String> =
            SEQS.iter().enumerate().map(|(i, s)| format!("{s} {:.2}", PAPER_OURS.0[i] / PAPER_GGX.0[i])).collect();
        match ratio_line(&r, "teacher", "ggx", &seqs) {
            Some(line) => doc.para(&format!("{line} (paper, subject 1: {}).", paper.join(", "))),
            None => doc.para("teacher MSE / GGX MSE: n/a (this evaluation lacks the teacher or GGX)."),
        }
        for floor in r.floors.keys() {
            if let Some(line) = ratio_line(&r, "teacher", floor, &seqs) {
                doc.para(&format!("{line}."));
            }
        }
        if !r.regions.is_empty() {
            doc.para(
                "Where the error lives, over every held-out image: each region's share of the squared error, its share \
                 of the pixels, and the MSE ×10⁻³ within it (silhouette band: 2 px from the mask's edge; highlights: \
                 the brightest 5 % of the rest; shadow boundaries: strong luminance gradients; interior: the rest).",
            );
            let header = std::iter::once("method".to_string())
                .chain(rh_eval::regions::REGIONS.iter().map(|g| g.to_string()))
                .collect();
            let rows = r
                .regions
                .iter()
                .map(|(m, per)| {
                    std::iter::once(m.clone())
                        .chain(rh_eval::regions::REGIONS.iter().map(|g| per.get(*g).map_or("—".into(), |x| x.cell())))
                        .collect()
                })
                .collect();
            doc.table(header, rows, 1);
        }
        provenance(doc, &r, &seqs);
    }
    Ok(())
}

fn env_section(doc: &mut Doc, env: Option<&Path>) -> Result<()> {
    doc.h2("Student vs DRAM vs teacher (environment maps)");
    let Some(path) = env else {
        doc.para("Missing: no environment-map evaluation (metrics.json) was given.");
        return Ok(());
    };
    let r = read_eval(path)?;
    let seqs = seqs_of(&r);
    doc.para(
        "Held-out environment maps and rotations against the synthetic stage's ground truth (a finer light set than \
         any model uses). Lower MSE and higher SSIM are better.",
    );
    let rows = methods_of(&r, &["student", "student_fast", "dram", "dram_fast", "teacher", "ggx"])
        .into_iter()
        .map(|m| metrics_row(m, &r.methods[m], &seqs))
        .collect();
    doc.table(metrics_header(&seqs), rows, 1);
    if r.methods.contains_key("student_fast") {
        doc.para(
            "student_fast is the student with the fast decoder (every width halved, a quarter of the arithmetic), the \
             default on every CPU; student and DRAM without the suffix have the paper's decoder.",
        );
    }
    let pairs = [
        ("student", "teacher"),
        ("student_fast", "teacher"),
        ("student_fast", "student"),
        ("student", "dram"),
        ("student_fast", "dram_fast"),
    ];
    let lines: Vec<String> = pairs.iter().filter_map(|(a, b)| ratio_line(&r, a, b, &seqs)).collect();
    for line in lines {
        doc.para(&format!("{line}."));
    }
    provenance(doc, &r, &seqs);
    Ok(())
}

fn turntable(doc: &mut Doc, assets: &mut Vec<(String, Vec<u8>)>, path: &Path) -> Result<()> {
    if path.is_dir() {
        let mut frames: Vec<PathBuf> = std::fs::read_dir(path)
            .with_context(|| format!("reading {}", path.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                let n = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
                n.starts_with("frame_") && n.ends_with(".png")
            })
            .collect();
        frames.sort();
        if frames.is_empty() {
            bail!("{}: no frame_*.png in the turntable folder", path.display());
        }
        let n = frames.len();
        let shown: Vec<PathBuf> =
            if n > MAX_FRAMES { (0..MAX_FRAMES).map(|i| frames[i * n / MAX_FRAMES].clone()).collect() } else { frames };
        let mut out = Vec::new();
        for f in &shown {
            let bytes = read_image(f)?;
            let name = format!("turntable_{}", f.file_name().unwrap_or_default().to_string_lossy());
            out.push((format!("report/{name}"), bytes.clone()));
            assets.push((name, bytes));
        }
        doc.para(&format!(
            "A relit hand under a rotating environment map: {} of {n} frames from {}, in order.",
            shown.len(),
            path.display()
        ));
        doc.blocks.push(Block::Frames(out));
    } else {
        let bytes = read_image(path)?;
        let name = format!("turntable.{}", ext_of(&bytes));
        doc.blocks.push(Block::Image {
            caption: "A relit hand under a rotating environment map.".into(),
            rel: format!("report/{name}"),
            bytes: bytes.clone(),
        });
        assets.push((name, bytes));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::curves::*;
    use super::doc::{base64, esc};
    use super::*;
    use rh_infer::run::MetricsLine;

    /// A fresh scratch folder under the system temp dir (removed by the test on success).
    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("rhands-report-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn unbase64(s: &str) -> Vec<u8> {
        let val = |c: u8| match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => panic!("not base64: {c}"),
        } as u32;
        let mut out = Vec::new();
        for q in s.as_bytes().chunks(4) {
            assert_eq!(q.len(), 4, "base64 length is a multiple of 4");
            let pad = q.iter().filter(|c| **c == b'=').count();
            let n = q.iter().take(4 - pad).enumerate().fold(0u32, |n, (i, c)| n | val(*c) << (18 - 6 * i));
            out.extend_from_slice(&[(n >> 16) as u8, (n >> 8) as u8, n as u8][..3 - pad]);
        }
        out
    }

    /// A 1×1, two-frame, looping GIF written by hand (black, then white).
    fn tiny_gif() -> Vec<u8> {
        let mut g = b"GIF89a\x01\x00\x01\x00\x80\x00\x00\x00\x00\x00\xff\xff\xff".to_vec();
        g.extend_from_slice(b"\x21\xff\x0bNETSCAPE2.0\x03\x01\x00\x00\x00");
        for lzw in [[0x44u8, 0x01], [0x4c, 0x01]] {
            g.extend_from_slice(b"\x21\xf9\x04\x00\x32\x00\x00\x00\x2c\x00\x00\x00\x00\x01\x00\x01\x00\x00\x02\x02");
            g.extend_from_slice(&lzw);
            g.push(0);
        }
        g.push(0x3b);
        g
    }

    fn eval_report(methods: &[(&str, f64)]) -> EvalReport {
        let mut m = BTreeMap::new();
        let mut runs = BTreeMap::new();
        for (name, base) in methods {
            let per = SEQS
                .iter()
                .enumerate()
                .map(|(i, s)| (s.to_string(), SeqMetrics::new(base * (1.0 + i as f64), 0.9 + 0.01 * i as f64, 12)))
                .collect();
            m.insert(name.to_string(), per);
            runs.insert(name.to_string(), (format!("runs/{name}"), 500));
        }
        EvalReport {
            protocol: "tone map t/(1+t), masked MSE and SSIM (11×11, σ 1.5)".into(),
            methods: m,
            runs,
            floors: BTreeMap::new(),
            regions: BTreeMap::new(),
            chroma: BTreeMap::new(),
        }
    }

    struct Fixture {
        dir: PathBuf,
        inputs: ReportInputs,
        /// Bytes of every image the report must embed.
        images: Vec<Vec<u8>>,
    }

    fn fixture(name: &str, gif: bool) -> Fixture {
        let dir = scratch(name);
        let olat = dir.join("eval/metrics.json");
        let env = dir.join("eval_env/metrics.json");
        let mut olat_r = eval_report(&[("ggx", 15.0), ("teacher", 6.4821)]);
        let floor = rh_eval::olat_eval::noise_floor_name(32, 128);
        let per = SEQS.iter().map(|s| (s.to_string(), SeqMetrics::new(0.0216, 0.9991, 8))).collect();
        olat_r.floors.insert(floor, per);
        rh_core::io::write_atomic(&olat, serde_json::to_string(&olat_r).unwrap().as_bytes()).unwrap();
        let env_r = eval_report(&[("student", 8.0), ("dram", 12.0), ("teacher", 6.0)]);
        rh_core::io::write_atomic(&env, serde_json::to_string_pretty(&env_r).unwrap().as_bytes()).unwrap();
        let jsonl = dir.join("run/metrics.jsonl");
        let lines: String = (1..=50u64)
            .map(|s| {
                let l = MetricsLine {
                    step: s,
                    loss: 10.0 / s as f64,
                    l2: 5.0 / s as f64,
                    ssim: 0.5 + 0.009 * s as f64,
                    rate: 3.0,
                    grad_norm: Some(1.0 / s as f64),
                };
                serde_json::to_string(&l).unwrap() + "\n"
            })
            .collect();
        rh_core::io::write_atomic(&jsonl, lines.as_bytes()).unwrap();
        let bench = dir.join("bench.json");
        rh_core::io::write_atomic(
            &bench,
            br#"{"preset":"tiny","machine":{"cpu":"Test CPU","cores":2},"one_hand":{"grid_ms":1.5,"total_ms":9.0,"meets_target":true},"speedup":12.3,
                "twin":{"precision":"fp32","threads":2,"reps":3,"decoder_gflop":0.6,"decoder_gflops":45.0,"decoder_gflops_over_gemm":0.28,
                "rhands":{"decoder_ms":13.4,"decoder_step_ms":40.0,"unet_forward_ms":8.8,"unet_step_ms":26.0,"gemm_ms":107.6},
                "pytorch":{"torch":"2.15.0","decoder_ms":13.7,"decoder_step_ms":41.0,"unet_forward_ms":12.7,"unet_step_ms":23.0,"gemm_ms":113.4},
                "rhands_over_pytorch":{"decoder":0.978,"decoder_step":0.976,"unet_forward":0.693,"unet_step":1.13,"gemm":0.949}}}"#,
        )
        .unwrap();
        let mut img = rh_core::RgbImage::new(8, 6);
        for (i, p) in img.data.iter_mut().enumerate() {
            *p = rh_core::Vec3::new(i as f32 / 48.0, 0.5, 1.0 - i as f32 / 48.0);
        }
        let png = dir.join("grids/directional.png");
        rh_core::io::write_png_display(&png, &img, 8).unwrap();
        rh_core::io::write_atomic(&dir.join("grids/README.md"), b"Rows: methods.\nColumns: lights.").unwrap();
        // A lead figure wider than the text column.
        let lead = dir.join("grids/side_by_side.png");
        rh_core::io::write_png_display(&lead, &rh_core::RgbImage::filled(1200, 4, rh_core::Vec3::splat(0.5)), 8)
            .unwrap();
        let mut images = vec![std::fs::read(&png).unwrap(), std::fs::read(&lead).unwrap()];
        let turntable = if gif {
            let p = dir.join("turntable.gif");
            rh_core::io::write_atomic(&p, &tiny_gif()).unwrap();
            images.push(tiny_gif());
            p
        } else {
            let d = dir.join("frames");
            for i in 0..3 {
                let mut f = img.clone();
                f.data[i] = rh_core::Vec3::ONE;
                rh_core::io::write_png_display(&d.join(format!("frame_{i:03}.png")), &f, 8).unwrap();
                images.push(std::fs::read(d.join(format!("frame_{i:03}.png"))).unwrap());
            }
            d
        };
        let inputs = ReportInputs {
            title: "rhands demo <test> & report".into(),
            run_info: vec![("preset".into(), "tiny".into()), ("seed".into(), "7".into())],
            olat: vec![("procedural".into(), olat)],
            env: Some(env),
            bench: Some(bench),
            curves: vec![("teacher (subject procedural)".into(), jsonl)],
            lead: vec![("Side by side, held out".into(), lead)],
            figures: vec![("Directional light, held out".into(), png)],
            turntable: Some(turntable),
            notes: vec![(
                "Where we differ from the paper and why".into(),
                "Synthetic stage.\nSecond line.\n\n- CPU sizes\n- fewer steps".into(),
            )],
        };
        Fixture { dir, inputs, images }
    }

    /// Every `src="…"` value in `html`.
    fn srcs(html: &str) -> Vec<&str> {
        html.split("src=\"").skip(1).map(|s| &s[..s.find('"').unwrap()]).collect()
    }

    /// Every relative link target `](…)` in `md` (anchors excluded).
    fn md_links(md: &str) -> Vec<&str> {
        md.split("](").skip(1).map(|s| &s[..s.find(')').unwrap()]).filter(|l| !l.starts_with('#')).collect()
    }

    fn check_report(f: &Fixture) -> (String, String) {
        let out = f.dir.join("out");
        let (html_path, md_path) = write_report(&f.inputs, &out).unwrap();
        assert_eq!((html_path.clone(), md_path.clone()), (out.join("report.html"), out.join("report.md")));
        let html = std::fs::read_to_string(&html_path).unwrap();
        let md = std::fs::read_to_string(&md_path).unwrap();

        // Self-contained: every image is a data URI whose payload is exactly one input file.
        let s = srcs(&html);
        assert_eq!(s.len(), f.images.len(), "one <img> per input image");
        for src in &s {
            assert!(src.starts_with("data:image/"), "img src is not a data URI: {}", &src[..src.len().min(60)]);
            let (_, b64) = src.split_once(";base64,").unwrap();
            let bytes = unbase64(b64);
            assert!(f.images.contains(&bytes), "a data URI decodes to none of the input images");
        }
        assert!(!html.contains("href=\"http") && !html.contains("<script") && !html.contains("<link"));
        assert!(!html.contains("<test>"), "the title is escaped");
        assert!(html.contains("rhands demo &lt;test&gt; &amp; report"));

        // Tables: Table 1 analog, paper rows, ratios, student table, runtime.
        for text in [&html, &md] {
            for needle in [
                "6.48",
                "12.96",
                "15.00",
                "0.900",
                "paper GGX (subject 1)",
                "59.80",
                "0.954",
                "teacher MSE / ggx MSE: right 0.43",
                "noise floor (ground truth 32 spp vs 128 spp)",
                "0.02",
                "0.999",
                "teacher MSE / noise floor (ground truth 32 spp vs 128 spp) MSE: right 300.10",
                "student MSE / teacher MSE: right 1.33",
                "student MSE / dram MSE: right 0.67",
                "| 1.50",
                "speedup: 12.3",
                "PyTorch twin",
                "| 13.70",
                "| 0.69",
                "0.60 GFLOP per frame at 45 GFLOP/s, 0.28",
                "preset: tiny",
                "machine.cpu: Test CPU",
                "meets_target: true",
                "Synthetic stage. Second line.",
                "CPU sizes",
                "Rows: methods.",
            ] {
                let needle =
                    if text == &html { esc(needle).replace("| ", "<td class=\"n\">") } else { needle.to_string() };
                assert!(text.contains(&needle), "missing {needle:?}");
            }
        }
        assert!(html.contains("t/(1+t)"), "protocol shown");
        // The lead figure opens the report, before any table, and breaks out of the text column.
        for text in [&html, &md] {
            let (lead, run, table) = (
                text.find("At a glance").unwrap(),
                text.find("What was run").unwrap(),
                text.find("paper GGX").unwrap(),
            );
            assert!(lead < run && run < table, "lead figure first");
        }
        assert!(html.contains("<figure class=\"wide\" style=\"width:min(96vw,1200px)\">"));

        // The chart: one <svg>, balanced, with one raw + one smoothed line per run, inlined.
        let svg = std::fs::read_to_string(out.join("report/curves.svg")).unwrap();
        assert!(svg.starts_with("<svg"));
        assert_eq!(svg.matches("<svg").count(), 1);
        assert_eq!(svg.matches("</svg>").count(), 1);
        assert_eq!(svg.matches("<polyline").count(), 6, "3 panels × (raw + smoothed)");
        for needle in ["teacher (subject procedural)", ">0.2<", ">10<", ">50<", "loss (log scale)", "gradient norm"] {
            assert!(svg.contains(needle), "curves.svg lacks {needle:?}");
        }
        assert!(html.contains(svg.trim_end()), "the SVG is inlined in the HTML");

        // Markdown links resolve to copies under out/report/.
        let links = md_links(&md);
        assert!(links.len() > f.images.len(), "{links:?}");
        for l in links {
            assert!(l.starts_with("report/"), "{l}");
            assert!(out.join(l).is_file(), "md link {l} does not exist");
        }
        (html, md)
    }

    #[test]
    fn report_with_gif_is_self_contained_and_complete() {
        let f = fixture("gif", true);
        let (html, _) = check_report(&f);
        assert!(html.contains("data:image/gif;base64,"));
        std::fs::remove_dir_all(&f.dir).unwrap();
    }

    #[test]
    fn report_with_frame_folder_shows_every_frame() {
        let f = fixture("frames", false);
        let (html, md) = check_report(&f);
        assert_eq!(html.matches("alt=\"frame ").count(), 3);
        assert!(md.contains("report/turntable_frame_002.png"));
        std::fs::remove_dir_all(&f.dir).unwrap();
    }

    #[test]
    fn missing_optional_inputs_are_said_missing() {
        let f = fixture("optional", true);
        let inputs = ReportInputs {
            env: None,
            bench: None,
            turntable: None,
            curves: vec![],
            lead: vec![],
            figures: vec![],
            notes: vec![],
            run_info: vec![],
            olat: vec![],
            title: "t".into(),
        };
        let (_, md) = write_report(&inputs, &f.dir.join("out")).unwrap();
        let md = std::fs::read_to_string(md).unwrap();
        for what in
            ["no OLAT evaluation", "no environment-map evaluation", "no benchmark", "no training runs", "no turntable"]
        {
            assert!(md.contains(what), "{what}");
        }
        std::fs::remove_dir_all(&f.dir).unwrap();
    }

    #[test]
    fn a_listed_file_that_is_missing_or_corrupt_is_an_error_naming_it() {
        let f = fixture("errors", true);
        let out = f.dir.join("out");
        let msg = |inputs: &ReportInputs| format!("{:#}", write_report(inputs, &out).unwrap_err());

        let gone = f.dir.join("nope/metrics.json");
        let mut inputs = fixture("errors2", true).inputs;
        inputs.olat.push(("two".into(), gone.clone()));
        assert!(msg(&inputs).contains(&gone.display().to_string()));
        assert!(!out.join("report.html").exists(), "nothing written on error");

        let bad = f.dir.join("bad.jsonl");
        std::fs::write(&bad, "{\"step\":1,\"loss\":1,\"l2\":1,\"ssim\":0.5,\"rate\":1}\n{\"step\":2,\"lo").unwrap();
        inputs.olat.pop();
        inputs.curves.push(("bad".into(), bad.clone()));
        let m = msg(&inputs);
        assert!(m.contains(&bad.display().to_string()) && m.contains("line 2"), "{m}");

        inputs.curves.pop();
        let not_png = f.dir.join("eval/metrics.json");
        inputs.figures.push(("x".into(), not_png.clone()));
        assert!(msg(&inputs).contains(&not_png.display().to_string()));

        inputs.figures.pop();
        inputs.env = Some(f.dir.join("bench.json"));
        assert!(msg(&inputs).contains("bench.json"), "a bench JSON is not an EvalReport");
        std::fs::remove_dir_all(&f.dir).unwrap();
        std::fs::remove_dir_all(std::env::temp_dir().join(format!("rhands-report-errors2-{}", std::process::id())))
            .unwrap();
    }

    #[test]
    fn base64_matches_rfc4648_vectors_and_round_trips() {
        for (raw, enc) in
            [("", ""), ("f", "Zg=="), ("fo", "Zm8="), ("foo", "Zm9v"), ("foob", "Zm9vYg=="), ("foobar", "Zm9vYmFy")]
        {
            assert_eq!(base64(raw.as_bytes()), enc);
        }
        let bytes: Vec<u8> = (0..=255u8).chain(0..7).collect();
        assert_eq!(unbase64(&base64(&bytes)), bytes);
    }

    #[test]
    fn resumed_runs_replace_relogged_steps_and_smoothing_keeps_the_mean() {
        let d = scratch("resume");
        let p = d.join("m.jsonl");
        let line = |s: u64, loss: f64| format!("{{\"step\":{s},\"loss\":{loss},\"l2\":0,\"ssim\":0,\"rate\":1}}\n");
        std::fs::write(&p, [line(1, 1.0), line(2, 2.0), line(3, 3.0), line(2, 20.0), line(3, 30.0)].concat()).unwrap();
        let c = read_curve("r", &p).unwrap();
        assert_eq!(c.points.iter().map(|m| (m.step, m.loss)).collect::<Vec<_>>(), [(1, 1.0), (2, 20.0), (3, 30.0)]);
        // A linear ramp is unchanged by a centred average away from the ends.
        let ramp: Vec<f64> = (0..200).map(|i| i as f64).collect();
        let s = smooth(&ramp);
        assert!((50..150).all(|i| (s[i] - ramp[i]).abs() < 1e-9));
        assert!(s[0] > ramp[0], "the window is wider than one point");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn ticks_cover_the_range_with_round_numbers() {
        assert_eq!(linear_ticks(0.0, 50.0), [0.0, 10.0, 20.0, 30.0, 40.0, 50.0]);
        assert_eq!(log_ticks(0.15, 12.0), [0.2, 0.5, 1.0, 2.0, 5.0, 10.0]);
        assert_eq!(log_ticks(1e-4, 1e2), [1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0]);
        assert_eq!((fmt_tick(0.2), fmt_tick(1e-4), fmt_tick(2500.0)), ("0.2".into(), "1e-4".into(), "2500".into()));
    }

    fn chromium() -> Option<PathBuf> {
        let path = std::env::var_os("PATH")?;
        std::env::split_paths(&path)
            .flat_map(|d| ["chromium", "chromium-browser"].map(|n| d.join(n)))
            .find(|p| p.is_file())
    }

    #[test]
    fn report_renders_in_headless_chromium() {
        let Some(chromium) = chromium() else {
            eprintln!("skipped: no chromium or chromium-browser on PATH");
            return;
        };
        let f = fixture("chromium", true);
        let (html, _) = write_report(&f.inputs, &f.dir.join("out")).unwrap();
        let shot = f.dir.join("shot.png");
        let status = std::process::Command::new(chromium)
            .args(["--headless", "--disable-gpu", "--no-sandbox", "--window-size=1200,3000"])
            .arg(format!("--screenshot={}", shot.display()))
            .arg(format!("file://{}", html.canonicalize().unwrap().display()))
            .status()
            .unwrap();
        assert!(status.success());
        let img = rh_core::io::read_display(&shot).unwrap();
        let lum: Vec<f32> = img.data.iter().map(|p| p.x + p.y + p.z).collect();
        let (lo, hi) = lum.iter().fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
        assert!(hi - lo > 0.5, "the screenshot is blank");
        std::fs::remove_dir_all(&f.dir).unwrap();
    }
}
