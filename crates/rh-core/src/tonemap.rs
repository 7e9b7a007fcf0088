//! The one tone map rhands uses to turn linear radiance into display values in [0, 1].
//!
//! `display = srgb_oetf(clamp(exposure · linear, 0, 1))` per channel, with the IEC 61966-2-1 sRGB
//! curve. It is the same for every method and for ground truth, so metrics computed on
//! tone-mapped images compare like with like. Linear values are in the light stage's units
//! (radiance; a white Lambert surface facing a unit-irradiance light has radiance 1/π), and the
//! default exposure is 1.

use glam::Vec3;

use crate::RgbImage;

/// sRGB opto-electronic transfer function for one value in [0, 1].
pub fn srgb_oetf(x: f32) -> f32 {
    if x <= 0.003_130_8 { 12.92 * x } else { 1.055 * x.powf(1.0 / 2.4) - 0.055 }
}

/// Inverse of [`srgb_oetf`].
pub fn srgb_eotf(x: f32) -> f32 {
    if x <= 0.040_45 { x / 12.92 } else { ((x + 0.055) / 1.055).powf(2.4) }
}

/// Tone maps one linear pixel (NaN maps to 0).
pub fn tonemap_pixel(p: Vec3, exposure: f32) -> Vec3 {
    let f = |v: f32| {
        let v = v * exposure;
        if v.is_nan() { 0.0 } else { srgb_oetf(v.clamp(0.0, 1.0)) }
    };
    Vec3::new(f(p.x), f(p.y), f(p.z))
}

/// Tone maps a linear image into display values in [0, 1].
pub fn tonemap(img: &RgbImage, exposure: f32) -> RgbImage {
    RgbImage {
        width: img.width,
        height: img.height,
        data: img.data.iter().map(|p| tonemap_pixel(*p, exposure)).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_curve_round_trips_and_is_continuous() {
        for i in 0..=1000 {
            let x = i as f32 / 1000.0;
            assert!((srgb_eotf(srgb_oetf(x)) - x).abs() < 1e-5);
        }
        let t = 0.003_130_8;
        assert!((12.92 * t - (1.055 * f32::powf(t, 1.0 / 2.4) - 0.055)).abs() < 1e-5);
        assert!(tonemap_pixel(Vec3::new(-1.0, 2.0, f32::NAN), 1.0).abs_diff_eq(Vec3::new(0.0, 1.0, 0.0), 1e-6));
    }
}
