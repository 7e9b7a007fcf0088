//! A brute-force MVP marcher for tests: no BVH, no render plan. Every lattice sample between the
//! first and last box the ray meets tests every primitive, and colours are accumulated directly
//! from an RGB slab (`[S][3][H][W]`, see [`crate::slab`]). Same sampling rules as
//! [`crate::march`], so the render plan must reproduce its images to rounding.

use glam::Vec3;
use rayon::prelude::*;
use rh_core::{Camera, GrayImage, RgbImage};

use crate::march::{TERMINATE, box_interval, local_ray, sample_primitive};
use crate::{PrimitiveGrid, Result, VolumeError};

/// Renders `slab_rgb` from `camera` over `background`; returns the image and its alpha.
pub fn render_reference(
    grid: &PrimitiveGrid,
    camera: &Camera,
    slab_rgb: &[f32],
    background: Vec3,
) -> Result<(RgbImage, GrayImage)> {
    let layout = grid.layout;
    if slab_rgb.len() != layout.rgb_len() {
        return Err(VolumeError::mismatch(format!(
            "RGB slab has {} values, expected {}",
            slab_rgb.len(),
            layout.rgb_len()
        )));
    }
    let dt = grid.step;
    let pixels: Vec<(Vec3, f32)> = (0..camera.pixel_count())
        .into_par_iter()
        .map(|p| {
            let (x, y) = (p % camera.width as usize, p / camera.width as usize);
            let ray = camera.ray(x as f32 + 0.5, y as f32 + 0.5);
            let local: Vec<_> = grid.primitives.iter().map(|pr| local_ray(pr, &ray)).collect();
            let (mut t_near, mut t_far) = (f32::INFINITY, f32::NEG_INFINITY);
            for (o, d) in &local {
                if let Some((t0, t1)) = box_interval(*o, *d, 0.0, f32::INFINITY) {
                    t_near = t_near.min(t0);
                    t_far = t_far.max(t1);
                }
            }
            let (mut colour, mut acc) = (Vec3::ZERO, 0.0f32);
            if t_near > t_far {
                return (background, 0.0);
            }
            let mut k = ((t_near - dt).max(0.0) / dt).ceil() as i64;
            while (k as f32 * dt) <= t_far + dt {
                let t = k as f32 * dt;
                k += 1;
                let mut alpha = 0.0f32;
                let mut weighted = Vec3::ZERO;
                let mut any = false;
                for (kp, (o, d)) in local.iter().enumerate() {
                    let Some(ps) = sample_primitive(grid, kp as u32, *o, *d, t) else { continue };
                    any = true;
                    alpha += ps.alpha;
                    let mut c = Vec3::ZERO;
                    for (corner, w) in ps.corners.iter().zip(ps.weights) {
                        let v = grid.slab_voxel(kp, *corner as usize);
                        c += w * Vec3::new(
                            slab_rgb[layout.rgb_index(v, 0)],
                            slab_rgb[layout.rgb_index(v, 1)],
                            slab_rgb[layout.rgb_index(v, 2)],
                        );
                    }
                    weighted += ps.alpha * c;
                }
                if !any {
                    continue;
                }
                let next = (acc + alpha * dt).min(1.0);
                if alpha > 0.0 {
                    colour += weighted / alpha * (next - acc);
                }
                acc = next;
                if acc >= TERMINATE {
                    break;
                }
            }
            (colour + (1.0 - acc) * background, acc)
        })
        .collect();
    let img = RgbImage { width: camera.width, height: camera.height, data: pixels.iter().map(|p| p.0).collect() };
    let alpha = GrayImage { width: camera.width, height: camera.height, data: pixels.iter().map(|p| p.1).collect() };
    Ok((img, alpha))
}
