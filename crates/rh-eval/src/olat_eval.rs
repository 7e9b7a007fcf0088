//! Evaluation on held-out poses and held-out lights (the paper's Table 1; `docs/ARCHITECTURE.md`,
//! "Evaluation protocol").
//!
//! For every trained run (its latest checkpoint) and every test sample (held-out frames × all
//! cameras × held-out lights of every sequence): render with the run's own visibility (the
//! learned shadow, no warm-up; a traced teacher's pixel visibility), convert to linear radiance (value / 255), tone-map prediction and ground truth with
//! `rh_core::tonemap` at exposure 1 (`srgb(clamp(radiance, 0, 1))`), and compute with
//! `rh_core::metrics` the MSE and SSIM (11×11 Gaussian, σ = 1.5, data range 1) within the mask
//! (coverage > 0.5: MSE over masked pixels, SSIM over window centres in the mask). Per method
//! and sequence the report is the mean over images; MSE is given × 10⁻³ like the paper.
//!
//! Outputs: `EVAL/metrics.json`, `EVAL/table.md`, and the tone-mapped PNGs
//! `EVAL/images/<seq>/<frame>_<cam>_<light>_{pred_<method>,gt,mask}.png` (8-bit; the mask is
//! the binary mask the metrics used), so anyone can recompute the numbers; the qualitative
//! grids `EVAL/grids/olat_{directional,nearfield}.png` ([`crate::olat_figures`]); and
//! `EVAL/grids/side_by_side.png`, ground truth, each method and its error map for one held-out
//! image per sequence, labelled and at least 256 pixels a side ([`ERROR_GAIN`]). When the
//! capture has a `noise.json`, its noise floor rows join the table ([`noise_rows`]). Student and DRAM
//! runs are skipped here (they relight environment maps only: see [`crate::env_eval`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rh_core::{GrayImage, RgbImage, io, metrics, tonemap};

use crate::regions::{REGIONS, RegionShare, RegionSums, classify, shares};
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
    /// Over several seeds ([`over_seeds`]): `mse_e3` and `ssim` are then the means of the seeds'
    /// values, and this holds their spread.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spread: Option<Spread>,
}

/// The spread of a metric over training seeds: sample standard deviations (n − 1).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Spread {
    pub seeds: usize,
    pub mse_std_e3: f64,
    pub ssim_std: f64,
}

impl SeqMetrics {
    /// One evaluation's mean metrics (no spread).
    pub fn new(mse_e3: f64, ssim: f64, images: usize) -> SeqMetrics {
        SeqMetrics { mse_e3, ssim, images, spread: None }
    }

    /// "mean" or "mean ± std" of the MSE × 10³, with `digits` decimals.
    pub fn mse_cell(&self, digits: usize) -> String {
        match &self.spread {
            Some(s) => format!("{:.digits$} ± {:.digits$}", self.mse_e3, s.mse_std_e3),
            None => format!("{:.digits$}", self.mse_e3),
        }
    }

    /// "mean" or "mean ± std" of the SSIM, with `digits` decimals.
    pub fn ssim_cell(&self, digits: usize) -> String {
        match &self.spread {
            Some(s) => format!("{:.digits$} ± {:.digits$}", self.ssim, s.ssim_std),
            None => format!("{:.digits$}", self.ssim),
        }
    }
}

/// Evaluations of the same methods and sequences trained with different seeds, folded into one
/// report: each cell the mean over the seeds with their sample standard deviation ([`Spread`]).
/// Floor rows (the capture's noise, the same for every seed) are taken from the first report.
/// Errors when the reports do not hold the same methods and sequences.
pub fn over_seeds(reports: &[EvalReport]) -> Result<EvalReport> {
    let first = reports.first().ok_or_else(|| TrainError::invalid("seeds", "no evaluation to fold"))?;
    let cells = |r: &EvalReport| -> Vec<(String, String)> {
        r.methods.iter().flat_map(|(m, per)| per.keys().map(move |q| (m.clone(), q.clone()))).collect()
    };
    if reports.iter().any(|r| cells(r) != cells(first)) {
        return Err(TrainError::invalid("seeds", "the evaluations differ in methods or sequences"));
    }
    let n = reports.len();
    let mut methods: BTreeMap<String, BTreeMap<String, SeqMetrics>> = BTreeMap::new();
    for (method, q) in cells(first) {
        let values: Vec<&SeqMetrics> = reports.iter().map(|r| &r.methods[&method][&q]).collect();
        let stat = |f: &dyn Fn(&SeqMetrics) -> f64| {
            let mean = values.iter().map(|m| f(m)).sum::<f64>() / n as f64;
            let var =
                if n > 1 { values.iter().map(|m| (f(m) - mean).powi(2)).sum::<f64>() / (n - 1) as f64 } else { 0.0 };
            (mean, var.sqrt())
        };
        let ((mse, mse_std), (ssim, ssim_std)) = (stat(&|m| m.mse_e3), stat(&|m| m.ssim));
        let images = values.iter().map(|m| m.images).sum();
        let spread = Some(Spread { seeds: n, mse_std_e3: mse_std, ssim_std });
        methods.entry(method).or_default().insert(q, SeqMetrics { mse_e3: mse, ssim, images, spread });
    }
    let mut runs = BTreeMap::new();
    for (i, r) in reports.iter().enumerate() {
        for (m, run) in &r.runs {
            runs.insert(if i == 0 { m.clone() } else { format!("{m} (seed run {i})") }, run.clone());
        }
    }
    Ok(EvalReport {
        protocol: format!("{}; each cell: mean ± sample standard deviation over {n} training seeds", first.protocol),
        methods,
        runs,
        floors: first.floors.clone(),
        regions: mean_regions(reports),
        chroma: mean_chroma(reports),
    })
}

/// Per method and region, the mean over the reports of the error share, pixel share and MSE
/// (where every report has the region).
fn mean_regions(reports: &[EvalReport]) -> BTreeMap<String, BTreeMap<String, RegionShare>> {
    let mut out: BTreeMap<String, BTreeMap<String, RegionShare>> = BTreeMap::new();
    let Some(first) = reports.first() else { return out };
    for (method, per) in &first.regions {
        for g in per.keys() {
            let v: Option<Vec<&RegionShare>> = reports.iter().map(|r| r.regions.get(method)?.get(g)).collect();
            if let Some(v) = v {
                let mean = |f: &dyn Fn(&RegionShare) -> f64| v.iter().map(|x| f(x)).sum::<f64>() / v.len() as f64;
                let share = RegionShare {
                    pixel_share: mean(&|x| x.pixel_share),
                    error_share: mean(&|x| x.error_share),
                    mse_e3: mean(&|x| x.mse_e3),
                };
                out.entry(method.clone()).or_default().insert(g.clone(), share);
            }
        }
    }
    out
}

/// Per method and sequence, the mean of the reports' colour errors (where every report has one).
fn mean_chroma(reports: &[EvalReport]) -> BTreeMap<String, BTreeMap<String, f64>> {
    let mut out: BTreeMap<String, BTreeMap<String, f64>> = BTreeMap::new();
    let Some(first) = reports.first() else { return out };
    for (method, per) in &first.chroma {
        for q in per.keys() {
            let v: Option<Vec<f64>> = reports.iter().map(|r| r.chroma.get(method)?.get(q).copied()).collect();
            if let Some(v) = v {
                out.entry(method.clone()).or_default().insert(q.clone(), v.iter().sum::<f64>() / v.len() as f64);
            }
        }
    }
    out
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
    /// Rows that are not models, per name, per sequence: the ground truth's own noise (what a
    /// perfect model would score) and the training images' noise, from the capture's
    /// `noise.json` ([`noise_rows`]).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub floors: BTreeMap<String, BTreeMap<String, SeqMetrics>>,
    /// Per method, over every image of every sequence: where its squared error lives
    /// ([`crate::regions`]).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub regions: BTreeMap<String, BTreeMap<String, RegionShare>>,
    /// Per method, per sequence: the colour error ([`chroma_error`]) of the method's masked
    /// pixels summed over the sequence against the ground truth's.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub chroma: BTreeMap<String, BTreeMap<String, f64>>,
}

/// Linear RGB summed over the pixels whose mask coverage exceeds ½.
pub fn masked_sum(img: &RgbImage, mask: &GrayImage) -> [f64; 3] {
    let mut s = [0.0; 3];
    for (p, &m) in img.data.iter().zip(&mask.data) {
        if m > 0.5 {
            for c in 0..3 {
                s[c] += f64::from(p[c]);
            }
        }
    }
    s
}

/// Chromaticity error of `pred` against `gt` (linear RGB sums): the largest relative difference
/// of one channel's share `c / (r + g + b)`, worst channel. 0 for the same colour at any
/// brightness; grey against skin's (0.425, 0.305, 0.270) is 0.235 (blue: (1/3 − 0.270) / 0.270).
pub fn chroma_error(pred: [f64; 3], gt: [f64; 3]) -> f64 {
    let (sp, sg) = (pred.iter().sum::<f64>(), gt.iter().sum::<f64>());
    if sp <= 0.0 || sg <= 0.0 {
        return f64::INFINITY;
    }
    (0..3).map(|c| ((pred[c] / sp - gt[c] / sg) / (gt[c] / sg)).abs()).fold(0.0, f64::max)
}

/// Name of the noise-floor row for ground truth at `eval` spp measured against `reference` spp.
pub fn noise_floor_name(eval: u32, reference: u32) -> String {
    format!("noise floor (ground truth {eval} spp vs {reference} spp)")
}

/// The floor rows of a capture's `noise.json`: the held-out images' noise (the noise floor) and
/// the training images'.
pub fn noise_rows(noise: &rh_stage::dataset::NoiseFile) -> BTreeMap<String, BTreeMap<String, SeqMetrics>> {
    let mut rows: BTreeMap<String, BTreeMap<String, SeqMetrics>> = BTreeMap::new();
    let floor = noise_floor_name(noise.eval_spp, noise.reference_spp);
    let training = format!("training images ({} spp vs {} spp)", noise.training_spp, noise.reference_spp);
    for (seq, n) in &noise.sequences {
        let m = |mse_e3, ssim| SeqMetrics::new(mse_e3, ssim, n.images);
        rows.entry(floor.clone()).or_default().insert(seq.clone(), m(n.eval_mse_e3, n.eval_ssim));
        rows.entry(training.clone()).or_default().insert(seq.clone(), m(n.training_mse_e3, n.training_ssim));
    }
    rows
}

/// Refuses a run trained on a capture whose hand atlas layout differs from the evaluated
/// capture's: the run's primitives would sit elsewhere on the skin than where it learned them.
pub(crate) fn check_atlas(runs: &[PathBuf], loaded: &[LoadedRun], capture: &Capture) -> Result<()> {
    let want = capture.info.atlas_kind()?;
    for (path, run) in runs.iter().zip(loaded) {
        let Some(own) = run.cfg.capture.as_ref().and_then(|c| Capture::read_info(c).ok()) else { continue };
        let have = own.atlas_kind()?;
        if have != want {
            return Err(TrainError::config(
                path.join("config.toml"),
                format!(
                    "capture: the run was trained with the {} hand atlas, {} has the {} one",
                    have.name(),
                    capture.layout.dir.display(),
                    want.name()
                ),
            ));
        }
    }
    Ok(())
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
    check_atlas(runs, &loaded, &capture)?;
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
        protocol: "held-out frames × all cameras × held-out lights; prediction with each run's own \
                   visibility (learned shadow; traced teacher: traced pixel visibility); \
                   linear radiance = value/255, tone map rh_core::tonemap (srgb(clamp(x, 0, 1))), exposure 1; \
                   MSE and SSIM (rh_core::metrics: 11×11 Gaussian σ 1.5, K1 0.01, K2 0.03, data range 1) \
                   within the mask coverage > 0.5; mean over images; MSE × 10³"
            .into(),
        methods: BTreeMap::new(),
        runs: BTreeMap::new(),
        floors: capture.noise.as_ref().map(noise_rows).unwrap_or_default(),
        regions: BTreeMap::new(),
        chroma: BTreeMap::new(),
    };
    // Per (method, sequence): the prediction's and the ground truth's masked linear RGB sums.
    let mut colour: BTreeMap<(String, String), ([f64; 3], [f64; 3])> = BTreeMap::new();
    let mut region_sums: BTreeMap<String, RegionSums> = BTreeMap::new();
    let mut sums: BTreeMap<(String, String), (f64, f64, usize)> = BTreeMap::new();
    // The side-by-side figure's candidates: camera 0 of each sequence's first held-out frame,
    // every held-out light (ground truth, and each method's prediction), tone-mapped.
    let mut lead: BTreeMap<(usize, usize), LeadImage> = BTreeMap::new();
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
            let (pred_linear, gt_linear) = (tensor_image(&pred)?, tensor_image(&sample.target)?);
            let pred = tonemap::tonemap(&pred_linear, EXPOSURE);
            let gt = tonemap::tonemap(&gt_linear, EXPOSURE);
            let mv: Vec<f32> =
                Vec::try_from(sample.mask.to_device(Device::Cpu).flatten(0, -1)).map_err(TrainError::from)?;
            let mask = GrayImage::from_data(gt.width, gt.height, mv)?;
            let seq = &capture.frames.sequences[k.seq];
            let c = colour.entry((name.clone(), seq.name.clone())).or_insert(([0.0; 3], [0.0; 3]));
            let (p, g) = (masked_sum(&pred_linear, &mask), masked_sum(&gt_linear, &mask));
            for i in 0..3 {
                c.0[i] += p[i];
                c.1[i] += g[i];
            }
            let stem = format!(
                "{}_{}_{}",
                seq.frames[k.frame].name, capture.calibration.cameras[k.cam].name, capture.lights.lights[k.light].name
            );
            let dir = images.join(&seq.name);
            std::fs::create_dir_all(&dir).map_err(|source| TrainError::Io { path: dir.clone(), source })?;
            io::write_png_display(&dir.join(format!("{stem}_pred_{name}.png")), &pred, 8)?;
            io::write_png_display(&dir.join(format!("{stem}_gt.png")), &gt, 8)?;
            io::write_gray_png(&dir.join(format!("{stem}_mask.png")), &mask)?;
            let first_test = capture.splits.test_frames.get(&seq.name).and_then(|v| v.first()) == Some(&k.frame);
            if first_test && k.cam == 0 {
                let entry = lead.entry((k.seq, k.light)).or_insert_with(|| (stem.clone(), gt.clone(), BTreeMap::new()));
                entry.2.insert(name.clone(), pred.clone());
            }
            region_sums.entry(name.clone()).or_default().add(&pred, &gt, &classify(&gt, &mask));
            let mse = metrics::mse(&pred, &gt, Some(&mask))?;
            let ssim = metrics::ssim(&pred, &gt, Some(&mask))?;
            let e = sums.entry((name.clone(), seq.name.clone())).or_insert((0.0, 0.0, 0));
            *e = (e.0 + mse, e.1 + ssim, e.2 + 1);
            progress(1);
        }
    }
    report.regions = region_sums.iter().map(|(m, r)| (m.clone(), shares(r))).collect();
    for ((method, seq), (p, g)) in colour {
        report.chroma.entry(method).or_default().insert(seq, chroma_error(p, g));
    }
    for ((method, seq), (mse, ssim, n)) in sums {
        let m = SeqMetrics::new(mse / n as f64 * 1e3, ssim / n as f64, n);
        report.methods.entry(method).or_default().insert(seq, m);
    }
    let json = serde_json::to_string_pretty(&report).map_err(|e| TrainError::invalid("metrics.json", e.to_string()))?;
    io::write_atomic(&out.join("metrics.json"), json.as_bytes())?;
    io::write_atomic(&out.join("table.md"), table(&report).as_bytes())?;
    crate::olat_figures::olat_figures(&loaded, &capture, &out.join("grids"))?;
    side_by_side(&capture, &lead, &out.join("grids"))?;
    Ok(report)
}

/// A candidate of the side-by-side figure: its file stem, the ground truth and each method's
/// prediction (tone-mapped).
type LeadImage = (String, RgbImage, BTreeMap<String, RgbImage>);

/// Gain of the error columns of the side-by-side figure (display-value error × this).
pub const ERROR_GAIN: f32 = 4.0;

/// `EVAL/grids/side_by_side.png`: per sequence, the best-lit held-out light (largest mean ground
/// truth) of camera 0 on the first held-out frame: ground truth, each method, and each method's
/// error map, enlarged to at least 256 pixels a side, every column and row labelled.
fn side_by_side(capture: &Capture, lead: &BTreeMap<(usize, usize), LeadImage>, dir: &Path) -> Result<()> {
    let mut best: BTreeMap<usize, &LeadImage> = BTreeMap::new();
    for ((seq, _), entry) in lead {
        let mean = |i: &RgbImage| i.data.iter().map(|p| p.element_sum() as f64).sum::<f64>();
        if best.get(seq).is_none_or(|b| mean(&entry.1) > mean(&b.1)) {
            best.insert(*seq, entry);
        }
    }
    let Some(first) = best.values().next() else { return Ok(()) };
    let order = |m: &str| match m {
        "teacher" => 0,
        "ggx" => 1,
        _ => 2,
    };
    let mut methods: Vec<&String> = first.2.keys().collect();
    methods.sort_by_key(|m| (order(m), m.to_string()));
    let k = 256u32.div_ceil(first.1.width.max(1)).max(1);
    let label = |m: &str| if m == "ggx" { "GGX".to_string() } else { m.to_string() };
    let mut columns = vec!["ground truth".to_string()];
    columns.extend(methods.iter().map(|m| label(m)));
    columns.extend(methods.iter().map(|m| format!("{} error x{ERROR_GAIN}", label(m))));
    let rows: Vec<(String, Vec<RgbImage>)> = best
        .iter()
        .map(|(seq, (stem, gt, preds))| {
            let mut tiles = vec![crate::figure::upscale(gt, k)];
            tiles.extend(methods.iter().filter_map(|m| preds.get(*m)).map(|p| crate::figure::upscale(p, k)));
            tiles.extend(
                methods
                    .iter()
                    .filter_map(|m| preds.get(*m))
                    .map(|p| crate::figure::upscale(&crate::figure::error_map(p, gt, ERROR_GAIN), k)),
            );
            (format!("{} {}", capture.frames.sequences[*seq].name, stem.replace('_', " ")), tiles)
        })
        .collect();
    std::fs::create_dir_all(dir).map_err(|source| TrainError::Io { path: dir.into(), source })?;
    io::write_png_display(&dir.join("side_by_side.png"), &crate::figure::labelled(&columns, &rows, 2), 8)?;
    Ok(())
}

/// The report laid out like the paper's Table 1.
pub fn table(r: &EvalReport) -> String {
    let seqs = ["right", "left", "both"];
    let mut s = String::from(
        "| method | MSE ×10⁻³ right | left | both | SSIM right | left | both |\n| --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for (method, per) in r.methods.iter().chain(&r.floors) {
        let cell = |f: &dyn Fn(&SeqMetrics) -> String, q: &str| per.get(q).map_or_else(|| "n/a".to_string(), f);
        let mse: Vec<String> = seqs.iter().map(|q| cell(&|m| m.mse_cell(2), q)).collect();
        let ssim: Vec<String> = seqs.iter().map(|q| cell(&|m| m.ssim_cell(3), q)).collect();
        s.push_str(&format!("| {method} | {} | {} |\n", mse.join(" | "), ssim.join(" | ")));
    }
    let seeds = r.methods.values().flat_map(|p| p.values()).find_map(|m| m.spread.map(|x| x.seeds));
    let over = seeds.map_or(String::new(), |n| format!("Means over the {n} seeds.\n"));
    if !r.regions.is_empty() {
        s.push_str(&format!("\n{}{over}", region_table(r)));
    }
    if !r.chroma.is_empty() {
        s.push_str(&format!("\n{}{over}", chroma_table(r)));
    }
    s.push_str(&format!("\n{}\n", r.protocol));
    s
}

/// Each method's colour error per sequence, as a Markdown table.
pub fn chroma_table(r: &EvalReport) -> String {
    let mut s = String::from(
        "Colour (chromaticity of the masked pixels summed over the sequence, linear RGB, against the ground truth's; \
         worst channel's relative error):\n\n| method | right | left | both |\n| --- | --- | --- | --- |\n",
    );
    for (method, per) in &r.chroma {
        let cells: Vec<String> = ["right", "left", "both"]
            .iter()
            .map(|q| per.get(*q).map_or("n/a".into(), |e| format!("{:.1} %", 100.0 * e)))
            .collect();
        s.push_str(&format!("| {method} | {} |\n", cells.join(" | ")));
    }
    s
}

/// Where each method's error lives, as a Markdown table: per region its share of the squared
/// error, its share of the pixels and its own MSE × 10³.
pub fn region_table(r: &EvalReport) -> String {
    let mut s = format!(
        "Where the error lives (share of the squared error / share of the pixels / MSE ×10⁻³ within the region):\n\n\
         | method | {} |\n| --- |{}\n",
        REGIONS.join(" | "),
        " --- |".repeat(REGIONS.len())
    );
    for (method, per) in &r.regions {
        let cells: Vec<String> = REGIONS.iter().map(|g| per.get(*g).map_or("n/a".into(), |x| x.cell())).collect();
        s.push_str(&format!("| {method} | {} |\n", cells.join(" | ")));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(teacher_mse: f64, ssim: f64) -> EvalReport {
        let per = |mse: f64| -> BTreeMap<String, SeqMetrics> {
            [("right".to_string(), SeqMetrics::new(mse, ssim, 48))].into_iter().collect()
        };
        EvalReport {
            protocol: "p".into(),
            methods: [("teacher".to_string(), per(teacher_mse)), ("ggx".to_string(), per(3.0 * teacher_mse))]
                .into_iter()
                .collect(),
            runs: [("teacher".to_string(), ("runs/t".to_string(), 10))].into_iter().collect(),
            floors: BTreeMap::new(),
            regions: BTreeMap::new(),
            chroma: BTreeMap::new(),
        }
    }

    #[test]
    fn chroma_error_ignores_brightness_and_names_the_worst_channel() {
        let skin = [0.425, 0.305, 0.270];
        assert!(chroma_error(skin.map(|c| 7.0 * c), skin) < 1e-12, "the same colour, brighter");
        let grey = chroma_error([2.0, 2.0, 2.0], skin);
        assert!((grey - (1.0 / 3.0 - 0.270) / 0.270).abs() < 1e-12, "{grey}");
        assert!(chroma_error([0.0; 3], skin).is_infinite(), "black has no chromaticity");
        // Only pixels with coverage above ½ count.
        let img = RgbImage::from_data(2, 1, vec![glam::Vec3::new(1.0, 2.0, 3.0), glam::Vec3::splat(10.0)]).unwrap();
        let mask = GrayImage::from_data(2, 1, vec![0.9, 0.5]).unwrap();
        assert_eq!(masked_sum(&img, &mask), [1.0, 2.0, 3.0]);
    }

    #[test]
    fn seeds_fold_into_mean_and_sample_deviation() {
        let r = over_seeds(&[report(3.0, 0.90), report(5.0, 0.94), report(4.0, 0.92)]).unwrap();
        let t = &r.methods["teacher"]["right"];
        let s = t.spread.unwrap();
        assert!((t.mse_e3 - 4.0).abs() < 1e-12 && (s.mse_std_e3 - 1.0).abs() < 1e-12, "{t:?}");
        assert!((t.ssim - 0.92).abs() < 1e-12 && (s.ssim_std - 0.02).abs() < 1e-12, "{t:?}");
        assert_eq!((s.seeds, t.images), (3, 144));
        assert!((r.methods["ggx"]["right"].spread.unwrap().mse_std_e3 - 3.0).abs() < 1e-12);
        let text = table(&r);
        assert!(text.contains("| teacher | 4.00 ± 1.00 | n/a | n/a | 0.920 ± 0.020 |"), "{text}");
        assert!(text.contains("over 3 training seeds"));
        assert_eq!(r.runs.len(), 3, "every seed's run is named");
        // Region shares and colour errors are the seeds' means.
        let region = |e: f64| RegionShare { pixel_share: 0.25, error_share: e, mse_e3: 10.0 * e };
        let with = |e: f64, c: f64| {
            let mut x = report(4.0, 0.9);
            x.regions.insert("teacher".into(), [("interior".to_string(), region(e))].into_iter().collect());
            x.chroma.insert("teacher".into(), [("right".to_string(), c)].into_iter().collect());
            x
        };
        let m = over_seeds(&[with(0.2, 0.01), with(0.4, 0.03), with(0.6, 0.05)]).unwrap();
        let g = &m.regions["teacher"]["interior"];
        assert!((g.error_share - 0.4).abs() < 1e-12 && (g.mse_e3 - 4.0).abs() < 1e-12 && g.pixel_share == 0.25);
        assert!((m.chroma["teacher"]["right"] - 0.03).abs() < 1e-12);
        assert!(table(&m).contains("Means over the 3 seeds."));
        // Evaluations of different methods do not fold.
        let mut other = report(4.0, 0.9);
        other.methods.remove("ggx");
        assert!(over_seeds(&[report(3.0, 0.9), other]).is_err());
        assert!(over_seeds(&[]).is_err());
    }
}
