//! The report's training-curve chart: `metrics.jsonl` of each run read back (a resumed run's
//! re-logged steps replace the earlier lines), smoothed with a centred moving average, and drawn
//! as one SVG (loss on a log scale, training SSIM, and the gradient norm where the runs logged it)
//! with numeric ticks and a legend.

use std::path::Path;

use anyhow::{Context, Result, bail};
use rh_infer::run::MetricsLine;

use super::doc::esc;

// ---------------------------------------------------------------------------------------------
// Training curves.

pub(super) struct Curve {
    pub(super) label: String,
    pub(super) points: Vec<MetricsLine>,
}

/// Reads `metrics.jsonl`; a resumed run that re-logs steps replaces the earlier lines from there.
pub(super) fn read_curve(label: &str, path: &Path) -> Result<Curve> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut points: Vec<MetricsLine> = Vec::new();
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let m: MetricsLine =
            serde_json::from_str(line).with_context(|| format!("parsing {} line {}", path.display(), i + 1))?;
        let keep = points.partition_point(|p| p.step < m.step);
        points.truncate(keep);
        points.push(m);
    }
    if points.is_empty() {
        bail!("{}: no metrics lines", path.display());
    }
    Ok(Curve { label: label.to_string(), points })
}

/// Centred moving average with a window of ≈2% of the points (at least 1).
pub(super) fn smooth(v: &[f64]) -> Vec<f64> {
    let half = ((v.len() as f64 * 0.02).round() as usize).max(1) / 2;
    let mut prefix = Vec::with_capacity(v.len() + 1);
    let mut acc = 0.0;
    prefix.push(acc);
    for x in v {
        acc += x;
        prefix.push(acc);
    }
    (0..v.len())
        .map(|i| {
            let (a, b) = (i.saturating_sub(half), (i + half + 1).min(v.len()));
            (prefix[b] - prefix[a]) / (b - a) as f64
        })
        .collect()
}

pub(super) const PALETTE: [&str; 8] =
    ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf"];

/// "Nice" linear ticks (1, 2, 5 × 10ᵏ) covering [lo, hi].
pub(super) fn linear_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = (hi - lo).max(1e-12);
    let raw = span / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + step * 1e-9 {
        out.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    out
}

/// Log ticks: the decades in [lo, hi], with 2 and 5 between them when the range is short.
pub(super) fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let (a, b) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let mults: &[f64] = if hi / lo < 1e3 { &[1.0, 2.0, 5.0] } else { &[1.0] };
    let mut out = Vec::new();
    for e in a..=b {
        for m in mults {
            let t = m * 10f64.powi(e);
            if t >= lo * (1.0 - 1e-9) && t <= hi * (1.0 + 1e-9) {
                out.push(t);
            }
        }
    }
    out
}

pub(super) fn fmt_tick(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        let e = a.log10().floor() as i32;
        let m = v / 10f64.powi(e);
        if (m - m.round()).abs() < 1e-6 { format!("{}e{e}", m.round()) } else { format!("{m:.1}e{e}") }
    } else {
        let s = format!("{v:.4}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// One panel of the chart: axes, ticks, a raw and a smoothed polyline per run.
pub(super) fn panel(
    svg: &mut String,
    runs: &[Curve],
    (x0, y0, w, h): (f64, f64, f64, f64),
    title: &str,
    log: bool,
    get: fn(&MetricsLine) -> f64,
) {
    let ok = |v: f64| v.is_finite() && (!log || v > 0.0);
    let vals: Vec<f64> = runs.iter().flat_map(|r| r.points.iter().map(get)).filter(|v| ok(*v)).collect();
    let max_step = runs.iter().filter_map(|r| r.points.last()).map(|p| p.step).max().unwrap_or(1).max(1) as f64;
    svg.push_str(&format!(
        "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"14\" font-weight=\"bold\" text-anchor=\"middle\">{}</text>\n",
        x0 + w / 2.0,
        y0 - 10.0,
        esc(title)
    ));
    svg.push_str(&format!(
        "<rect x=\"{x0:.1}\" y=\"{y0:.1}\" width=\"{w:.1}\" height=\"{h:.1}\" fill=\"none\" stroke=\"#444\"/>\n"
    ));
    if vals.is_empty() {
        return;
    }
    let (mut lo, mut hi) = vals.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(*v), b.max(*v)));
    if log {
        (lo, hi) = (lo.log10(), hi.log10());
    }
    if hi - lo < 1e-9 {
        (lo, hi) = (lo - 0.5, hi + 0.5);
    }
    let pad = 0.04 * (hi - lo);
    (lo, hi) = (lo - pad, hi + pad);
    let sx = |s: f64| x0 + w * s / max_step;
    let sy = |v: f64| {
        let t = if log { v.log10() } else { v };
        y0 + h * (1.0 - (t - lo) / (hi - lo))
    };
    let yt = if log { log_ticks(10f64.powf(lo), 10f64.powf(hi)) } else { linear_ticks(lo, hi) };
    for t in yt {
        let y = sy(t);
        svg.push_str(&format!(
            "<line x1=\"{x0:.1}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"#ddd\"/>\
             <text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"end\">{}</text>\n",
            x0 + w,
            x0 - 4.0,
            y + 4.0,
            fmt_tick(t)
        ));
    }
    for t in linear_ticks(0.0, max_step) {
        let x = sx(t);
        svg.push_str(&format!(
            "<line x1=\"{x:.1}\" y1=\"{:.1}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"#444\"/>\
             <text x=\"{x:.1}\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"middle\">{}</text>\n",
            y0 + h,
            y0 + h + 4.0,
            y0 + h + 16.0,
            fmt_tick(t)
        ));
    }
    svg.push_str(&format!(
        "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"12\" text-anchor=\"middle\">step</text>\n",
        x0 + w / 2.0,
        y0 + h + 32.0
    ));
    for (i, r) in runs.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        let pts: Vec<(f64, f64)> = r.points.iter().map(|p| (p.step as f64, get(p))).filter(|(_, v)| ok(*v)).collect();
        if pts.is_empty() {
            continue;
        }
        // A log panel averages the logarithms (a geometric mean): one spike 1000× the rest would
        // otherwise lift the whole window.
        let smoothed = if log {
            smooth(&pts.iter().map(|p| p.1.ln()).collect::<Vec<_>>()).into_iter().map(f64::exp).collect()
        } else {
            smooth(&pts.iter().map(|p| p.1).collect::<Vec<_>>())
        };
        // At most ~800 vertices per line keeps the page small.
        let stride = pts.len().div_ceil(800).max(1);
        let line = |vals: &mut dyn Iterator<Item = (f64, f64)>| -> String {
            vals.enumerate()
                .filter(|(j, _)| j % stride == 0 || *j == pts.len() - 1)
                .map(|(_, (s, v))| format!("{:.1},{:.1}", sx(s), sy(v)))
                .collect::<Vec<_>>()
                .join(" ")
        };
        let raw = line(&mut pts.iter().copied());
        let sm = line(&mut pts.iter().map(|p| p.0).zip(smoothed.iter().copied()));
        svg.push_str(&format!(
            "<polyline fill=\"none\" stroke=\"{color}\" stroke-opacity=\"0.25\" stroke-width=\"1\" points=\"{raw}\"/>\n\
             <polyline fill=\"none\" stroke=\"{color}\" stroke-width=\"2\" points=\"{sm}\"/>\n"
        ));
    }
}

/// The curves chart: loss (log y) and SSIM side by side; below them, when any run logged it, the
/// gradient norm before clipping (log y, where a spike that would knock a run off shows); a legend
/// below.
pub(super) fn curves_svg(runs: &[Curve]) -> String {
    let (width, pw, ph, top) = (980.0, 400.0, 280.0, 40.0);
    let grads = runs.iter().any(|r| r.points.iter().any(|p| p.grad_norm.is_some()));
    let row2 = if grads { ph + 80.0 } else { 0.0 };
    let legend_rows = runs.len().div_ceil(2);
    let height = top + ph + row2 + 50.0 + 20.0 * legend_rows as f64 + 10.0;
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" viewBox=\"0 0 {width} {height}\" \
         font-family=\"sans-serif\" role=\"img\" aria-label=\"training curves\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    panel(&mut svg, runs, (70.0, top, pw, ph), "loss (log scale)", true, |p| p.loss);
    panel(&mut svg, runs, (70.0 + pw + 90.0, top, pw, ph), "training SSIM", false, |p| p.ssim);
    if grads {
        let title = "gradient norm before clipping (log scale)";
        panel(&mut svg, runs, (70.0, top + row2, pw, ph), title, true, |p| p.grad_norm.unwrap_or(f64::NAN));
    }
    for (i, r) in runs.iter().enumerate() {
        let (x, y) = (70.0 + (i % 2) as f64 * (pw + 90.0), top + ph + row2 + 50.0 + 20.0 * (i / 2) as f64);
        svg.push_str(&format!(
            "<line x1=\"{x:.1}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"{}\" stroke-width=\"3\"/>\
             <text x=\"{:.1}\" y=\"{:.1}\" font-size=\"12\">{}</text>\n",
            x + 24.0,
            PALETTE[i % PALETTE.len()],
            x + 30.0,
            y + 4.0,
            esc(&r.label)
        ));
    }
    svg.push_str("</svg>\n");
    svg
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(grad: bool) -> Curve {
        let points = (1..=20u64)
            .map(|s| MetricsLine {
                step: s,
                loss: 1.0 / s as f64,
                l2: 0.5 / s as f64,
                ssim: 0.5,
                rate: 1.0,
                grad_norm: grad.then_some(s as f64),
            })
            .collect();
        Curve { label: "run".into(), points }
    }

    #[test]
    fn the_gradient_panel_appears_only_for_runs_that_logged_gradients() {
        let old = curves_svg(&[run(false)]);
        assert_eq!(old.matches("<polyline").count(), 4);
        assert!(!old.contains("gradient norm"));
        let new = curves_svg(&[run(false), run(true)]);
        // Loss and SSIM for both runs, the gradient norm for the one that has it.
        assert_eq!(new.matches("<polyline").count(), 10);
        assert!(new.contains("gradient norm before clipping"));
    }
}
