//! The Table 1 evaluation on the tiny capture (`rh_train::fixture`): `metrics.json`, `table.md`
//! and the PNGs agree, and a run without checkpoints is named. fp32 on one libtorch thread.

use std::path::{Path, PathBuf};

use rh_train::fixture::{cached_tiny_capture, tiny_config};
use rh_train::{Method, Trainer};

fn capture() -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("rh-eval-tiny-capture");
    cached_tiny_capture(&dir).unwrap();
    dir
}

fn run_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rh-eval-{name}-{}", std::process::id()));
    std::fs::remove_dir_all(&d).ok();
    d
}

fn config(method: Method, steps: u64) -> rh_train::TrainConfig {
    tiny_config(method, steps).unwrap()
}

#[test]
fn evaluation_writes_metrics_that_the_pngs_reproduce() {
    let mut runs = Vec::new();
    for method in [Method::Teacher, Method::Ggx] {
        let dir = run_dir(&format!("eval-{}", method.name()));
        // The capture recorded as `rhands train` records it.
        let cfg = rh_train::TrainConfig { capture: Some(capture()), ..config(method, 4) };
        Trainer::new(cfg, &capture(), &dir).unwrap().train(|_, _| {}).unwrap();
        runs.push(dir);
    }
    let out = run_dir("eval-out");
    let report = rh_eval::evaluate(&runs, &capture(), &out, &|_| {}).unwrap();
    let json: rh_eval::EvalReport =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(json.runs, report.runs);
    for (method, per) in &report.methods {
        let m = &per["right"];
        let j = &json.methods[method]["right"];
        assert!((m.mse_e3 - j.mse_e3).abs() < 1e-9 * m.mse_e3 && (m.ssim - j.ssim).abs() < 1e-12, "{method}");
    }
    let table = std::fs::read_to_string(out.join("table.md")).unwrap();
    for method in ["teacher", "ggx"] {
        let per = &report.methods[method];
        let q = ["right", "left", "both"];
        assert!(q.iter().all(|s| per[*s].images == 2), "1 held-out frame × 2 cameras × 1 held-out light per sequence");
        let mse: Vec<String> = q.iter().map(|s| format!("{:.2}", per[*s].mse_e3)).collect();
        let ssim: Vec<String> = q.iter().map(|s| format!("{:.3}", per[*s].ssim)).collect();
        assert!(table.contains(&format!("| {method} | {} | {} |", mse.join(" | "), ssim.join(" | "))), "{table}");
        let m = &per["right"];
        // The PNGs reproduce the numbers (up to 8-bit quantisation).
        let (mut mse, mut ssim) = (0.0, 0.0);
        for cam in ["cam00", "cam01"] {
            let p = |s: &str| out.join("images/right").join(format!("frame001_{cam}_light003_{s}.png"));
            let pred = rh_core::io::read_display(&p(&format!("pred_{method}"))).unwrap();
            let gt = rh_core::io::read_display(&p("gt")).unwrap();
            let mask = rh_core::io::read_gray(&p("mask")).unwrap();
            mse += rh_core::metrics::mse(&pred, &gt, Some(&mask)).unwrap() / 2.0;
            ssim += rh_core::metrics::ssim(&pred, &gt, Some(&mask)).unwrap() / 2.0;
        }
        assert!((mse * 1e3 - m.mse_e3).abs() < 0.02 * m.mse_e3 + 0.05, "{method}: {} vs {}", mse * 1e3, m.mse_e3);
        assert!((ssim - m.ssim).abs() < 0.01, "{method}: {ssim} vs {}", m.ssim);
    }
    // The noise-floor rows come from the capture's noise.json: held-out images (8 spp) are
    // closer to the 32-spp reference than the 2-spp training images, and the table shows both.
    let floor = rh_eval::olat_eval::noise_floor_name(8, 32);
    for q in ["right", "left", "both"] {
        let (f, t) = (&report.floors[&floor][q], &report.floors["training images (2 spp vs 32 spp)"][q]);
        assert!(f.mse_e3 < t.mse_e3 && f.ssim > t.ssim, "{q}: {f:?} vs {t:?}");
    }
    assert!(table.contains(&format!("| {floor} |")), "{table}");
    // serde_json's default parser may read a number back one unit in the last place off.
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(b.abs());
    assert_eq!(json.floors.keys().collect::<Vec<_>>(), report.floors.keys().collect::<Vec<_>>());
    for (name, per) in &report.floors {
        for (q, f) in per {
            let j = &json.floors[name][q];
            assert!(j.images == f.images && close(j.mse_e3, f.mse_e3) && close(j.ssim, f.ssim), "{name} {q}");
        }
    }
    // Where the error lives: every method split over the same pixels, shares summing to one.
    let px = |m: &str| report.regions[m].values().map(|r| r.pixel_share).collect::<Vec<_>>();
    assert_eq!(px("teacher"), px("ggx"));
    for (m, per) in &report.regions {
        for f in [|r: &rh_eval::regions::RegionShare| r.error_share, |r: &rh_eval::regions::RegionShare| r.pixel_share]
        {
            assert!((per.values().map(f).sum::<f64>() - 1.0).abs() < 1e-9, "{m}");
        }
    }
    assert!(table.contains("Where the error lives") && table.contains("| teacher |"), "{table}");
    for (m, per) in &report.regions {
        for (g, r) in per {
            let j = &json.regions[m][g];
            assert!((j.error_share - r.error_share).abs() < 1e-12 && (j.mse_e3 - r.mse_e3).abs() < 1e-9 * r.mse_e3);
        }
    }
    // The colour error: every method and sequence, finite, the same in metrics.json and the
    // table (one decimal of a percentage).
    assert_eq!(json.chroma.keys().collect::<Vec<_>>(), report.chroma.keys().collect::<Vec<_>>());
    for (m, per) in &report.chroma {
        assert!(per.iter().all(|(q, &e)| close(json.chroma[m][q], e)), "{m}: {:?} vs {per:?}", json.chroma[m]);
    }
    for method in ["teacher", "ggx"] {
        let cells: Vec<String> = ["right", "left", "both"]
            .iter()
            .map(|q| {
                let e = report.chroma[method][*q];
                assert!(e.is_finite() && e >= 0.0, "{method} {q}: {e}");
                format!("{:.1} %", 100.0 * e)
            })
            .collect();
        assert!(table.contains(&format!("| {method} | {} |", cells.join(" | "))), "{table}");
    }
    // A run without checkpoints is named.
    let empty = run_dir("eval-empty");
    Trainer::new(config(Method::Ggx, 4), &capture(), &empty).unwrap();
    let e = rh_eval::evaluate(std::slice::from_ref(&empty), &capture(), &out, &|_| {}).err().unwrap().to_string();
    assert!(e.contains("checkpoints") && e.contains("no checkpoint"), "{e}");
    // A capture whose hand has another atlas layout than the run's own capture is refused, naming
    // the run's config and both layouts.
    let other = run_dir("eval-uniform-capture");
    rh_train::fixture::copy_dir(&capture(), &other).unwrap();
    let layout = rh_stage::dataset::Layout { dir: other.clone() };
    let mut info = rh_stage::Capture::read_info(&other).unwrap();
    assert_eq!(info.atlas.as_deref(), Some("aligned"));
    info.atlas = None;
    rh_stage::dataset::write_json(&layout.info(), &info).unwrap();
    let e = rh_eval::evaluate(&runs[..1], &other, &out, &|_| {}).err().unwrap().to_string();
    assert!(e.contains("config.toml") && e.contains("aligned") && e.contains("uniform"), "{e}");
    std::fs::remove_dir_all(&other).ok();
    for d in runs.iter().chain([&out, &empty]) {
        std::fs::remove_dir_all(d).ok();
    }
}
