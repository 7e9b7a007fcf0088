//! MSE, PSNR and SSIM against values computed by scikit-image 0.26 (`assets/fixtures/ssim`,
//! `structural_similarity(gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
//! data_range=1.0, channel_axis=-1)` on the PNGs as stored divided by 255).

use std::path::PathBuf;

use rh_core::{io, metrics};

fn fixtures() -> PathBuf {
    rh_core::assets::require("fixtures/ssim").unwrap()
}

#[test]
fn metrics_match_scikit_image_to_1e_4() {
    let dir = fixtures();
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("expected.json")).expect("fixtures present")).unwrap();
    let pairs = expected.as_object().unwrap();
    assert!(pairs.len() >= 4);
    for (name, e) in pairs {
        let a = io::read_display(&dir.join(e["a"].as_str().unwrap())).unwrap();
        let b = io::read_display(&dir.join(e["b"].as_str().unwrap())).unwrap();
        let m = metrics::compare(&a, &b, None).unwrap();
        let (ssim, mse, psnr) = (e["ssim"].as_f64().unwrap(), e["mse"].as_f64().unwrap(), e["psnr"].as_f64().unwrap());
        assert!((m.ssim - ssim).abs() < 1e-4, "{name}: ssim {} vs {ssim}", m.ssim);
        assert!((m.mse - mse).abs() < 1e-4 * mse.max(1e-3), "{name}: mse {} vs {mse}", m.mse);
        assert!((m.psnr - psnr).abs() < 1e-3, "{name}: psnr {} vs {psnr}", m.psnr);
    }
}
