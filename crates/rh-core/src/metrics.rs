//! Image metrics on display values in [0, 1]: MSE, PSNR and SSIM; and the median that
//! benchmarks report.
//!
//! SSIM is Wang et al. 2004 as scikit-image's `structural_similarity(gaussian_weights=True,
//! sigma=1.5, use_sample_covariance=False, data_range=1)` computes it: an 11×11 Gaussian window
//! (σ = 1.5, radius 5, normalised), K1 = 0.01, K2 = 0.03, population (not sample) statistics,
//! the SSIM map averaged over window centres whose window lies entirely inside the image (a
//! 5-pixel border is dropped), then averaged over the three channels. With a mask, MSE averages
//! over masked pixels and SSIM over window centres inside the mask (mask > 0.5). Arithmetic is in
//! f64.

use crate::{CoreError, GrayImage, Result, RgbImage};

/// Window radius and standard deviation of the SSIM Gaussian.
pub const SSIM_RADIUS: usize = 5;
pub const SSIM_SIGMA: f64 = 1.5;
const K1: f64 = 0.01;
const K2: f64 = 0.03;

/// MSE, PSNR (dB, data range 1) and SSIM of two display images.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Metrics {
    pub mse: f64,
    pub psnr: f64,
    pub ssim: f64,
}

fn check(a: &RgbImage, b: &RgbImage, mask: Option<&GrayImage>) -> Result<()> {
    b.check_same_size(a.width, a.height, "image sizes differ")?;
    if let Some(m) = mask {
        m.check_same_size(a.width, a.height, "mask size differs from the images")?;
    }
    if a.first_non_finite().is_some() || b.first_non_finite().is_some() {
        return Err(CoreError::invalid("image", "contains NaN or infinite values"));
    }
    Ok(())
}

fn inside(mask: Option<&GrayImage>, i: usize) -> bool {
    mask.is_none_or(|m| m.data[i] > 0.5)
}

/// Mean squared error over all channels of the (masked) pixels.
pub fn mse(a: &RgbImage, b: &RgbImage, mask: Option<&GrayImage>) -> Result<f64> {
    check(a, b, mask)?;
    let (mut sum, mut n) = (0.0f64, 0usize);
    for (i, (p, q)) in a.data.iter().zip(&b.data).enumerate() {
        if inside(mask, i) {
            let d = (*p - *q).as_dvec3();
            sum += d.length_squared();
            n += 3;
        }
    }
    if n == 0 {
        return Err(CoreError::invalid("mask", "selects no pixel"));
    }
    Ok(sum / n as f64)
}

/// PSNR in dB for data range 1 (infinite for identical images).
pub fn psnr_from_mse(mse: f64) -> f64 {
    10.0 * (1.0 / mse).log10()
}

fn gaussian_taps() -> [f64; 2 * SSIM_RADIUS + 1] {
    let mut w = [0.0; 2 * SSIM_RADIUS + 1];
    for (i, t) in w.iter_mut().enumerate() {
        let x = i as f64 - SSIM_RADIUS as f64;
        *t = (-0.5 * x * x / (SSIM_SIGMA * SSIM_SIGMA)).exp();
    }
    let s: f64 = w.iter().sum();
    w.map(|v| v / s)
}

/// Gaussian filter evaluated only at valid centres: output is (w − 2r) × (h − 2r).
fn filter_valid(src: &[f64], w: usize, h: usize, taps: &[f64]) -> Vec<f64> {
    let r = SSIM_RADIUS;
    let (ow, oh) = (w - 2 * r, h - 2 * r);
    let mut horiz = vec![0.0; ow * h];
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        for x in 0..ow {
            horiz[y * ow + x] = taps.iter().zip(&row[x..x + 2 * r + 1]).map(|(t, v)| t * v).sum();
        }
    }
    let mut out = vec![0.0; ow * oh];
    for y in 0..oh {
        for x in 0..ow {
            out[y * ow + x] = (0..=2 * r).map(|k| taps[k] * horiz[(y + k) * ow + x]).sum();
        }
    }
    out
}

/// Mean SSIM (see the module doc).
pub fn ssim(a: &RgbImage, b: &RgbImage, mask: Option<&GrayImage>) -> Result<f64> {
    check(a, b, mask)?;
    let (w, h) = (a.width as usize, a.height as usize);
    let r = SSIM_RADIUS;
    if w < 2 * r + 1 || h < 2 * r + 1 {
        return Err(CoreError::invalid("image", format!("{w}×{h} is smaller than the 11×11 SSIM window")));
    }
    let taps = gaussian_taps();
    let (ow, oh) = (w - 2 * r, h - 2 * r);
    let centres: Vec<usize> = (0..ow * oh).filter(|&i| inside(mask, (i / ow + r) * w + i % ow + r)).collect();
    if centres.is_empty() {
        return Err(CoreError::invalid("mask", "contains no valid SSIM window centre"));
    }
    let (c1, c2) = (K1 * K1, K2 * K2);
    let mut total = 0.0;
    for c in 0..3 {
        let x: Vec<f64> = a.data.iter().map(|p| p[c] as f64).collect();
        let y: Vec<f64> = b.data.iter().map(|p| p[c] as f64).collect();
        let prod = |f: &dyn Fn(usize) -> f64| -> Vec<f64> { (0..w * h).map(f).collect() };
        let ux = filter_valid(&x, w, h, &taps);
        let uy = filter_valid(&y, w, h, &taps);
        let uxx = filter_valid(&prod(&|i| x[i] * x[i]), w, h, &taps);
        let uyy = filter_valid(&prod(&|i| y[i] * y[i]), w, h, &taps);
        let uxy = filter_valid(&prod(&|i| x[i] * y[i]), w, h, &taps);
        let sum: f64 = centres
            .iter()
            .map(|&i| {
                let (mx, my) = (ux[i], uy[i]);
                let (vx, vy, vxy) = (uxx[i] - mx * mx, uyy[i] - my * my, uxy[i] - mx * my);
                ((2.0 * mx * my + c1) * (2.0 * vxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
            })
            .sum();
        total += sum / centres.len() as f64;
    }
    Ok(total / 3.0)
}

/// All three metrics at once.
pub fn compare(a: &RgbImage, b: &RgbImage, mask: Option<&GrayImage>) -> Result<Metrics> {
    let mse = mse(a, b, mask)?;
    Ok(Metrics { mse, psnr: psnr_from_mse(mse), ssim: ssim(a, b, mask)? })
}

/// The median of `values` (the upper one of the middle two for an even count, as the benchmarks
/// have always reported; NaN when empty). NaNs sort last.
pub fn median(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_even_and_empty() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 3.0);
        assert!(median(&[]).is_nan());
    }
    use glam::Vec3;

    fn noise(w: u32, h: u32, seed: u32) -> RgbImage {
        let mut s = seed.wrapping_mul(2654435761).max(1);
        let data = (0..w * h)
            .map(|_| {
                let mut next = || {
                    s ^= s << 13;
                    s ^= s >> 17;
                    s ^= s << 5;
                    (s % 1000) as f32 / 1000.0
                };
                Vec3::new(next(), next(), next())
            })
            .collect();
        RgbImage { width: w, height: h, data }
    }

    /// A direct, unseparated evaluation of the SSIM window at one centre, as a reference.
    fn ssim_at_reference(a: &RgbImage, b: &RgbImage, c: usize, cx: usize, cy: usize) -> f64 {
        let taps = gaussian_taps();
        let (mut mx, mut my, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for dy in 0..=2 * SSIM_RADIUS {
            for dx in 0..=2 * SSIM_RADIUS {
                let wgt = taps[dx] * taps[dy];
                let (x, y) = ((cx + dx - SSIM_RADIUS) as u32, (cy + dy - SSIM_RADIUS) as u32);
                let (p, q) = (a.get(x, y)[c] as f64, b.get(x, y)[c] as f64);
                mx += wgt * p;
                my += wgt * q;
                sxx += wgt * p * p;
                syy += wgt * q * q;
                sxy += wgt * p * q;
            }
        }
        let (c1, c2) = (K1 * K1, K2 * K2);
        ((2.0 * mx * my + c1) * (2.0 * (sxy - mx * my) + c2))
            / ((mx * mx + my * my + c1) * (sxx - mx * mx + syy - my * my + c2))
    }

    #[test]
    fn ssim_matches_a_direct_window_evaluation() {
        let (a, b) = (noise(17, 14, 1), noise(17, 14, 2));
        let mut reference = 0.0;
        let mut n = 0;
        for c in 0..3 {
            for y in 5..9 {
                for x in 5..12 {
                    reference += ssim_at_reference(&a, &b, c, x, y);
                    n += 1;
                }
            }
        }
        let got = ssim(&a, &b, None).unwrap();
        assert!((got - reference / n as f64).abs() < 1e-12, "{got}");
    }

    #[test]
    fn identical_images_and_masks() {
        let a = noise(20, 20, 3);
        assert!((ssim(&a, &a, None).unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(mse(&a, &a, None).unwrap(), 0.0);
        let mut b = a.clone();
        b.data[0] += Vec3::splat(0.5);
        let mut mask = GrayImage::filled(20, 20, 1.0);
        mask.data[0] = 0.0;
        assert_eq!(mse(&a, &b, Some(&mask)).unwrap(), 0.0);
        assert!(mse(&a, &b, None).unwrap() > 0.0);
        assert!(ssim(&a, &b, Some(&GrayImage::new(20, 20))).is_err());
        assert!(ssim(&noise(8, 8, 1), &noise(8, 8, 2), None).is_err());
    }
}
