//! In-memory images: linear RGB `f32` and single-channel `f32`, row-major, (0, 0) top left.

use glam::{Vec2, Vec3};

use crate::{CoreError, Result};

/// A linear RGB image (radiance or reflectance, no transfer curve applied).
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    /// `width * height` pixels, row by row from the top.
    pub data: Vec<Vec3>,
}

/// A single-channel image (masks in [0, 1], depth, visibility, ...).
#[derive(Clone, Debug, PartialEq)]
pub struct GrayImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

macro_rules! image_common {
    ($t:ty, $px:ty, $zero:expr) => {
        impl $t {
            /// An image filled with `value`.
            pub fn filled(width: u32, height: u32, value: $px) -> Self {
                Self { width, height, data: vec![value; width as usize * height as usize] }
            }
            /// An all-zero image.
            pub fn new(width: u32, height: u32) -> Self {
                Self::filled(width, height, $zero)
            }
            /// Wraps existing pixels; fails when the length is not `width * height`.
            pub fn from_data(width: u32, height: u32, data: Vec<$px>) -> Result<Self> {
                if data.len() != width as usize * height as usize {
                    return Err(CoreError::Mismatch {
                        what: format!("{} pixels for a {width}×{height} image", data.len()),
                    });
                }
                Ok(Self { width, height, data })
            }
            pub fn len(&self) -> usize {
                self.data.len()
            }
            pub fn is_empty(&self) -> bool {
                self.data.is_empty()
            }
            pub fn index(&self, x: u32, y: u32) -> usize {
                y as usize * self.width as usize + x as usize
            }
            pub fn get(&self, x: u32, y: u32) -> $px {
                self.data[self.index(x, y)]
            }
            pub fn set(&mut self, x: u32, y: u32, v: $px) {
                let i = self.index(x, y);
                self.data[i] = v;
            }
            /// Fails unless both images have the same size.
            pub fn check_same_size(&self, w: u32, h: u32, what: &str) -> Result<()> {
                if (self.width, self.height) != (w, h) {
                    return Err(CoreError::Mismatch {
                        what: format!("{what}: {}×{} vs {w}×{h}", self.width, self.height),
                    });
                }
                Ok(())
            }
            /// Bilinear lookup at continuous UV in [0, 1]² (u right, v down), clamped at the border.
            pub fn sample_bilinear(&self, uv: Vec2) -> $px {
                let x = (uv.x * self.width as f32 - 0.5).clamp(0.0, (self.width - 1) as f32);
                let y = (uv.y * self.height as f32 - 0.5).clamp(0.0, (self.height - 1) as f32);
                let (x0, y0) = (x.floor() as u32, y.floor() as u32);
                let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
                let (fx, fy) = (x - x0 as f32, y - y0 as f32);
                let top = self.get(x0, y0) * (1.0 - fx) + self.get(x1, y0) * fx;
                let bottom = self.get(x0, y1) * (1.0 - fx) + self.get(x1, y1) * fx;
                top * (1.0 - fy) + bottom * fy
            }
        }
    };
}

image_common!(RgbImage, Vec3, Vec3::ZERO);
image_common!(GrayImage, f32, 0.0);

impl RgbImage {
    /// Pixel-wise sum (linearity checks, summing OLATs).
    pub fn add(&self, other: &RgbImage) -> Result<RgbImage> {
        other.check_same_size(self.width, self.height, "adding images")?;
        let data = self.data.iter().zip(&other.data).map(|(a, b)| *a + *b).collect();
        Ok(RgbImage { width: self.width, height: self.height, data })
    }
    /// Multiplies every pixel by `s`.
    pub fn scaled(&self, s: f32) -> RgbImage {
        RgbImage { width: self.width, height: self.height, data: self.data.iter().map(|p| *p * s).collect() }
    }
    /// Largest absolute difference of any channel.
    pub fn max_abs_diff(&self, other: &RgbImage) -> f32 {
        self.data.iter().zip(&other.data).map(|(a, b)| (*a - *b).abs().max_element()).fold(0.0, f32::max)
    }
    /// Index of the first non-finite pixel, if any.
    pub fn first_non_finite(&self) -> Option<usize> {
        self.data.iter().position(|p| !p.is_finite())
    }
}
