//! Where a method's error lives: every masked pixel of a ground-truth image is put in one region,
//! and a method's squared error is summed per region.
//!
//! Regions, decided on the tone-mapped ground truth and its binary mask alone (so every method is
//! split the same way), first match wins:
//! 1. **silhouette band**: within [`BAND`] pixels (Chebyshev) of a pixel outside the mask;
//! 2. **highlights**: pixels brighter (display luminance) than both [`HIGHLIGHT_MIN`] and the
//!    remaining pixels' (1 − [`HIGHLIGHT_FRACTION`]) quantile: about the brightest 5 %, none
//!    where the brightest values tie;
//! 3. **shadow boundaries**: the display luminance's Sobel gradient magnitude (per pixel, over
//!    the 3×3 neighbourhood inside the mask) above [`EDGE_GRADIENT`];
//! 4. **interior**: the rest.

use std::collections::BTreeMap;

use rh_core::{GrayImage, RgbImage};

/// Width of the silhouette band, pixels.
pub const BAND: i64 = 2;
/// Share of the non-band pixels counted as highlights.
pub const HIGHLIGHT_FRACTION: f64 = 0.05;
/// Least display luminance of a highlight.
pub const HIGHLIGHT_MIN: f32 = 0.3;
/// Least Sobel gradient magnitude (display luminance per pixel, the kernel's sum normalised to
/// a unit step) of a shadow boundary.
pub const EDGE_GRADIENT: f32 = 0.08;

/// The regions in report order.
pub const REGIONS: [&str; 4] = ["silhouette band", "highlights", "shadow boundaries", "interior"];

/// Region index (into [`REGIONS`]) of every pixel, `None` outside the mask (mask ≤ 0.5).
pub fn classify(gt: &RgbImage, mask: &GrayImage) -> Vec<Option<u8>> {
    let (w, h) = (gt.width as i64, gt.height as i64);
    let inside = |x: i64, y: i64| x >= 0 && y >= 0 && x < w && y < h && mask.data[(y * w + x) as usize] > 0.5;
    let lum: Vec<f32> = gt.data.iter().map(|p| 0.2126 * p.x + 0.7152 * p.y + 0.0722 * p.z).collect();
    let mut out: Vec<Option<u8>> = vec![None; gt.data.len()];
    let mut rest = Vec::new();
    for y in 0..h {
        for x in 0..w {
            if !inside(x, y) {
                continue;
            }
            let band = (-BAND..=BAND).any(|dy| (-BAND..=BAND).any(|dx| !inside(x + dx, y + dy)));
            let i = (y * w + x) as usize;
            if band {
                out[i] = Some(0);
            } else {
                rest.push(i);
            }
        }
    }
    let mut sorted: Vec<f32> = rest.iter().map(|&i| lum[i]).collect();
    sorted.sort_by(|a, b| b.total_cmp(a));
    let k = (sorted.len() as f64 * HIGHLIGHT_FRACTION).floor() as usize;
    let threshold = sorted.get(k).map_or(f32::INFINITY, |q| q.max(HIGHLIGHT_MIN));
    for &i in &rest {
        let (x, y) = ((i as i64) % w, (i as i64) / w);
        if lum[i] > threshold {
            out[i] = Some(1);
            continue;
        }
        // Sobel on luminance, neighbours outside the mask replaced by the centre (no edge there).
        let l = |dx: i64, dy: i64| if inside(x + dx, y + dy) { lum[((y + dy) * w + x + dx) as usize] } else { lum[i] };
        let gx = (l(1, -1) + 2.0 * l(1, 0) + l(1, 1)) - (l(-1, -1) + 2.0 * l(-1, 0) + l(-1, 1));
        let gy = (l(-1, 1) + 2.0 * l(0, 1) + l(1, 1)) - (l(-1, -1) + 2.0 * l(0, -1) + l(1, -1));
        let g = (gx * gx + gy * gy).sqrt() / 4.0;
        out[i] = Some(if g > EDGE_GRADIENT { 2 } else { 3 });
    }
    out
}

/// Summed squared error (over channels) and pixel count per region.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RegionSums {
    pub squared_error: [f64; 4],
    pub pixels: [u64; 4],
}

impl RegionSums {
    /// Adds one image: `pred` against `gt` over `regions` ([`classify`]).
    pub fn add(&mut self, pred: &RgbImage, gt: &RgbImage, regions: &[Option<u8>]) {
        for ((p, g), r) in pred.data.iter().zip(&gt.data).zip(regions) {
            if let Some(r) = r {
                self.squared_error[*r as usize] += (*p - *g).as_dvec3().length_squared();
                self.pixels[*r as usize] += 1;
            }
        }
    }
}

/// Per region: its share of the pixels, its share of the squared error, and its own MSE × 10³.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RegionShare {
    pub pixel_share: f64,
    pub error_share: f64,
    pub mse_e3: f64,
}

impl RegionShare {
    /// "error share % / pixel share % / MSE ×10⁻³", as tables show it.
    pub fn cell(&self) -> String {
        format!("{:.0} % / {:.0} % / {:.2}", 100.0 * self.error_share, 100.0 * self.pixel_share, self.mse_e3)
    }
}

/// The shares of `sums`, keyed by region name.
pub fn shares(sums: &RegionSums) -> BTreeMap<String, RegionShare> {
    let (e, n) = (sums.squared_error.iter().sum::<f64>(), sums.pixels.iter().sum::<u64>());
    REGIONS
        .iter()
        .enumerate()
        .map(|(r, name)| {
            let share = RegionShare {
                pixel_share: sums.pixels[r] as f64 / n.max(1) as f64,
                error_share: if e > 0.0 { sums.squared_error[r] / e } else { 0.0 },
                mse_e3: sums.squared_error[r] / (3 * sums.pixels[r]).max(1) as f64 * 1e3,
            };
            (name.to_string(), share)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn a_disc_with_a_shadow_edge_and_a_highlight_splits_into_the_four_regions() {
        // A lit disc of radius 12 in a 32² image: its left half dim (a shadow edge down the
        // middle), one bright pixel block as a highlight.
        let (w, h) = (32u32, 32u32);
        let mut gt = RgbImage::new(w, h);
        let mut mask = GrayImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f32 - 16.0, y as f32 - 16.0);
                if dx * dx + dy * dy <= 144.0 {
                    mask.data[(y * w + x) as usize] = 1.0;
                    let v = if x < 16 { 0.1 } else { 0.5 };
                    gt.set(x, y, Vec3::splat(v));
                }
            }
        }
        for (x, y) in [(20, 14), (21, 14), (20, 15), (21, 15)] {
            gt.set(x, y, Vec3::splat(0.95));
        }
        let r = classify(&gt, &mask);
        let at = |x: u32, y: u32| r[(y * w + x) as usize];
        assert_eq!(at(0, 0), None, "outside the mask");
        assert_eq!(at(5, 16), Some(0), "next to the rim");
        assert_eq!(at(20, 14), Some(1), "the bright block");
        assert_eq!(at(16, 22), Some(2), "on the shadow edge");
        assert_eq!(at(10, 16), Some(3), "flat, dim");
        assert_eq!(at(23, 20), Some(3), "flat, lit");
        // Errors are attributed to the regions they fall in; shares sum to one.
        let mut pred = gt.clone();
        pred.set(16, 22, gt.get(16, 22) + Vec3::splat(0.2));
        let mut sums = RegionSums::default();
        sums.add(&pred, &gt, &r);
        let s = shares(&sums);
        assert!((s["shadow boundaries"].error_share - 1.0).abs() < 1e-9);
        assert!((s.values().map(|v| v.pixel_share).sum::<f64>() - 1.0).abs() < 1e-9);
        let n_edge = sums.pixels[2] as f64;
        assert!((s["shadow boundaries"].mse_e3 - 0.04 * 3.0 / (3.0 * n_edge) * 1e3).abs() < 1e-6);
    }
}
