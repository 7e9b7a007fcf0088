//! Evaluation on held-out poses and held-out lights (the paper's Table 1; `docs/ARCHITECTURE.md`,
//! "Evaluation protocol").
//!
//! For every trained run (its latest checkpoint) and every test sample (held-out frames × all
//! cameras × held-out lights of every sequence): render with the learned shadow (no
//! warm-up), convert to linear radiance (value / 255), tone-map prediction and ground truth with
//! `rh_core::tonemap` at exposure 1 (`srgb(clamp(radiance, 0, 1))`), and compute with
//! `rh_core::metrics` the MSE and SSIM (11×11 Gaussian, σ = 1.5, data range 1) within the mask
//! (coverage > 0.5: MSE over masked pixels, SSIM over window centres in the mask). Per method
//! and sequence the report is the mean over images; MSE is given × 10⁻³ like the paper.
//!
//! Outputs: `EVAL/metrics.json`, `EVAL/table.md`, and the tone-mapped PNGs
//! `EVAL/images/<seq>/<frame>_<cam>_<light>_{pred_<method>,gt,mask}.png` (8-bit; the mask is
//! the binary mask the metrics used), so anyone can recompute the numbers; and the qualitative
//! grids `EVAL/grids/olat_{directional,nearfield}.png` ([`crate::olat_figures`]). Student and DRAM
//! runs are skipped here (they relight environment maps only: see [`crate::env_eval`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rh_core::{GrayImage, io, metrics, tonemap};
use rh_infer::renderer::tensor_image;
use rh_infer::{LoadedRun, load_run};
use rh_stage::Capture;
use rh_train::sample::{SampleSource, Split, render};
use rh_train::{Result, TrainError};
use tch::Device;

/// Exposure of the evaluation tone map.
pub const EXPOSURE: f32 = 1.0;

/// Mean metrics of one method on one sequence.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SeqMetrics {
    /// Mean MSE × 10³ of the tone-mapped images within the mask.
    pub mse_e3: f64,
    /// Mean SSIM within the mask.
    pub ssim: f64,
    /// Number of images.
    pub images: usize,
}

/// `EVAL/metrics.json`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EvalReport {
    /// How the numbers were computed.
    pub protocol: String,
    /// Per method name ("teacher", "ggx"), per sequence name.
    pub methods: BTreeMap<String, BTreeMap<String, SeqMetrics>>,
    /// Run folder and checkpoint step per method.
    pub runs: BTreeMap<String, (String, u64)>,
}

/// Evaluates `runs` on the capture in `capture_dir`, writing into `out`; `progress(n)` counts
/// rendered images.
pub fn evaluate(runs: &[PathBuf], capture_dir: &Path, out: &Path, progress: &dyn Fn(u64)) -> Result<EvalReport> {
    let capture = Capture::open(capture_dir)?;
    let keys = SampleSource::keys(&capture, Split::Test);
    if keys.is_empty() {
        return Err(TrainError::config(capture.layout.splits(), "no test samples (held-out frames × held-out lights)"));
    }
    let loaded: Vec<LoadedRun> = runs.iter().map(|r| Ok(load_run(r)?)).collect::<Result<_>>()?;
    let loaded: Vec<LoadedRun> = loaded.into_iter().filter(|r| r.model.is_olat()).collect();
    if loaded.is_empty() {
        return Err(TrainError::invalid(
            "--run",
            "no teacher or GGX run (the student and DRAM relight environment maps only)",
        ));
    }
    let mut seen = std::collections::HashSet::new();
    for l in &loaded {
        if !seen.insert(l.cfg.method) {
            return Err(TrainError::invalid("--run", format!("two runs train {}", l.cfg.method.name())));
        }
    }
    let images = out.join("images");
    let mut report = EvalReport {
        protocol: "held-out frames × all cameras × held-out lights; prediction with the learned shadow; \
                   linear radiance = value/255, tone map rh_core::tonemap (srgb(clamp(x, 0, 1))), exposure 1; \
                   MSE and SSIM (rh_core::metrics: 11×11 Gaussian σ 1.5, K1 0.01, K2 0.03, data range 1) \
                   within the mask coverage > 0.5; mean over images; MSE × 10³"
            .into(),
        methods: BTreeMap::new(),
        runs: BTreeMap::new(),
    };
    let mut sums: BTreeMap<(String, String), (f64, f64, usize)> = BTreeMap::new();
    for run in &loaded {
        let name = run.cfg.method.name().to_string();
        report.runs.insert(name.clone(), (run.dir.display().to_string(), run.step));
        let mut source = SampleSource::for_config(
            capture.clone(),
            &run.cfg,
            run.cfg.shadow_resolution,
            run.cfg.cache_mib << 20,
            run.rt.device,
        )?;
        for &k in &keys {
            let sample = source.get(k)?;
            let pred =
                tch::no_grad(|| render(&run.model.colour(&run.rt, &sample.features, &sample.theta, None), &sample));
            let pred = tonemap::tonemap(&tensor_image(&pred)?, EXPOSURE);
            let gt = tonemap::tonemap(&tensor_image(&sample.target)?, EXPOSURE);
            let mv: Vec<f32> =
                Vec::try_from(sample.mask.to_device(Device::Cpu).flatten(0, -1)).map_err(TrainError::from)?;
            let mask = GrayImage::from_data(gt.width, gt.height, mv)?;
            let seq = &capture.frames.sequences[k.seq];
            let stem = format!(
                "{}_{}_{}",
                seq.frames[k.frame].name, capture.calibration.cameras[k.cam].name, capture.lights.lights[k.light].name
            );
            let dir = images.join(&seq.name);
            std::fs::create_dir_all(&dir).map_err(|source| TrainError::Io { path: dir.clone(), source })?;
            io::write_png_display(&dir.join(format!("{stem}_pred_{name}.png")), &pred, 8)?;
            io::write_png_display(&dir.join(format!("{stem}_gt.png")), &gt, 8)?;
            io::write_gray_png(&dir.join(format!("{stem}_mask.png")), &mask)?;
            let mse = metrics::mse(&pred, &gt, Some(&mask))?;
            let ssim = metrics::ssim(&pred, &gt, Some(&mask))?;
            let e = sums.entry((name.clone(), seq.name.clone())).or_insert((0.0, 0.0, 0));
            *e = (e.0 + mse, e.1 + ssim, e.2 + 1);
            progress(1);
        }
    }
    for ((method, seq), (mse, ssim, n)) in sums {
        let m = SeqMetrics { mse_e3: mse / n as f64 * 1e3, ssim: ssim / n as f64, images: n };
        report.methods.entry(method).or_default().insert(seq, m);
    }
    let json = serde_json::to_string_pretty(&report).map_err(|e| TrainError::invalid("metrics.json", e.to_string()))?;
    io::write_atomic(&out.join("metrics.json"), json.as_bytes())?;
    io::write_atomic(&out.join("table.md"), table(&report).as_bytes())?;
    crate::olat_figures::olat_figures(&loaded, &capture, &out.join("grids"))?;
    Ok(report)
}

/// The report laid out like the paper's Table 1.
pub fn table(r: &EvalReport) -> String {
    let seqs = ["right", "left", "both"];
    let mut s = String::from(
        "| method | MSE ×10⁻³ right | left | both | SSIM right | left | both |\n| --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for (method, per) in &r.methods {
        let cell = |f: &dyn Fn(&SeqMetrics) -> String, q: &str| per.get(q).map_or_else(|| "n/a".to_string(), f);
        let mse: Vec<String> = seqs.iter().map(|q| cell(&|m| format!("{:.2}", m.mse_e3), q)).collect();
        let ssim: Vec<String> = seqs.iter().map(|q| cell(&|m| format!("{:.3}", m.ssim), q)).collect();
        s.push_str(&format!("| {method} | {} | {} |\n", mse.join(" | "), ssim.join(" | ")));
    }
    s.push_str(&format!("\n{}\n", r.protocol));
    s
}
