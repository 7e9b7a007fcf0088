//! The one-ray-per-pixel march straight through a lit slab: the image a one-ray
//! [`RenderPlan`](crate::RenderPlan) gives, without writing the plan out.
//!
//! A plan pays for being a matrix: every sample's trilinear weights are summed per voxel in a
//! slab-sized array, each pixel's voxels are sorted and copied into the CSR arrays, and applying
//! it reads them all once more. Where one slab meets one plan (a real-time frame on the CPU, which
//! needs no gradient) the march can read the slab's colours at each sample instead:
//! `I[p] = Σ_samples Σ_corners (A' − A)·(α_p / α)·w_corner · slab[corner] + (1 − A)·background`,
//! the same sum as `W · slab` with the products taken in sample order instead of per voxel (so
//! equal to rounding; weights below the plan's `min_weight` are kept here). The alpha is the march's
//! opacity, bit for bit the one-ray plan's.
//!
//! The slab is read **channels-last**, `[H][W][3S]` with channel `z·3 + c` (depth slice `z`,
//! component `c`; [`SlabLayout::channels_last_rgb_index`]), the layout the CPU decoders write: a
//! corner's three components are adjacent.

use glam::Vec3;
use rayon::prelude::*;
use rh_core::{Camera, RgbImage};

use crate::march::{Marcher, Scratch, Step};
use crate::plan::{PixelBins, away_from_silhouette, march_pixel, strata};
use crate::{Result, SlabLayout, VolumeError};

/// A camera's march over a grid, set up before the slab exists: the pixels' candidate boxes
/// ([`RenderPlan::build`](crate::RenderPlan::build)'s), and where each primitive's voxels sit
/// in a channels-last slab.
pub struct DirectMarch<'m, 'g> {
    marcher: &'m Marcher<'g>,
    camera: Camera,
    /// `None`: each ray traverses the box BVH (a camera among the boxes, as for a plan).
    bins: Option<PixelBins>,
    /// Per primitive: the channels-last index of its voxel (0, 0, 0), component 0.
    base: Vec<usize>,
    /// Per local voxel `(iz·S + iy)·S + ix`: its offset from the primitive's voxel (0, 0, 0).
    local: Vec<u32>,
}

impl<'m, 'g> DirectMarch<'m, 'g> {
    pub fn new(marcher: &'m Marcher<'g>, camera: &Camera) -> DirectMarch<'m, 'g> {
        let grid = marcher.grid;
        let layout = grid.layout;
        let s = layout.s;
        let base = (0..grid.len()).map(|k| layout.channels_last_rgb_index(grid.slab_voxel(k, 0), 0)).collect();
        let local = (0..s * s * s)
            .map(|l| {
                let (ix, iy, iz) = (l % s, (l / s) % s, l / (s * s));
                ((iy * layout.width() + ix) * 3 * s + 3 * iz) as u32
            })
            .collect();
        DirectMarch { marcher, camera: *camera, bins: PixelBins::new(marcher, camera), base, local }
    }

    /// The slab layout this march reads.
    pub fn layout(&self) -> SlabLayout {
        self.marcher.grid.layout
    }

    /// The image over `background` and the alpha per pixel (row-major) of a channels-last RGB slab
    /// `[H][W][3S]`: one ray per pixel centre, the one-ray plan's image.
    pub fn render(&self, slab_hwc: &[f32], background: Vec3) -> Result<(RgbImage, Vec<f32>)> {
        self.render_silhouette(slab_hwc, background, 1)
    }

    /// [`DirectMarch::render`] with `rays × rays` rays (the centres of a regular grid of sub-pixel
    /// strata, averaged) at the pixels near the silhouette, the criterion of
    /// [`RenderPlan::build_silhouette`](crate::RenderPlan::build_silhouette) on the centre rays'
    /// alphas, and the centre ray elsewhere: that plan's image (to rounding) and alpha. `rays`
    /// ≤ 1 is one ray everywhere.
    pub fn render_silhouette(&self, slab_hwc: &[f32], background: Vec3, rays: u32) -> Result<(RgbImage, Vec<f32>)> {
        let layout = self.layout();
        if slab_hwc.len() != layout.rgb_len() {
            return Err(VolumeError::mismatch(format!(
                "RGB slab has {} values, the march's layout needs 3·S·H·W = {}",
                slab_hwc.len(),
                layout.rgb_len()
            )));
        }
        let camera = &self.camera;
        let (w, h) = (camera.width as usize, camera.height as usize);
        thread_local! {
            static SCRATCH: std::cell::RefCell<Scratch> = Default::default();
        }
        // One ray through `(x + ox, y + oy)`, its samples' weights scaled by `scale`: the colour it
        // gathers from the slab (no background) and its opacity.
        let ray_at = |scratch: &mut Scratch, x: usize, y: usize, ox: f32, oy: f32, scale: f32| -> (Vec3, f32) {
            let mut c = Vec3::ZERO;
            let visit = |st: &Step| {
                st.for_each_corner(scale, |k, corner, weight| {
                    let o = self.base[k as usize] + self.local[corner as usize] as usize;
                    c += weight * Vec3::new(slab_hwc[o], slab_hwc[o + 1], slab_hwc[o + 2]);
                })
            };
            let a = march_pixel(self.marcher, self.bins.as_ref(), camera, (x, y), (ox, oy), scratch, visit);
            (c, a)
        };
        // Rows in jobs of at most two, as the plan's build: the hand's rows cost far more than
        // the background's.
        let centre = |y: usize| -> Vec<(Vec3, f32)> {
            SCRATCH.with_borrow_mut(|scratch| (0..w).map(|x| ray_at(scratch, x, y, 0.5, 0.5, 1.0)).collect())
        };
        let mut rows: Vec<Vec<(Vec3, f32)>> = (0..h).into_par_iter().with_max_len(2).map(centre).collect();
        if rays > 1 {
            let alpha: Vec<f32> = rows.iter().flatten().map(|&(_, a)| a).collect();
            let keep = away_from_silhouette(&alpha, w, h);
            let inv = 1.0 / (rays * rays) as f32;
            let offsets = strata(rays);
            rows.par_iter_mut().with_max_len(2).enumerate().for_each(|(y, row)| {
                SCRATCH.with_borrow_mut(|scratch| {
                    for (x, px) in row.iter_mut().enumerate().filter(|(x, _)| !keep[y * w + x]) {
                        let (mut c, mut a) = (Vec3::ZERO, 0.0);
                        for &(ox, oy) in &offsets {
                            let (ci, ai) = ray_at(scratch, x, y, ox, oy, inv);
                            c += ci;
                            a += inv * ai;
                        }
                        *px = (c, a);
                    }
                })
            });
        }
        let (data, alpha): (Vec<Vec3>, Vec<f32>) =
            rows.into_iter().flatten().map(|(c, a)| (c + (1.0 - a) * background, a)).unzip();
        Ok((RgbImage { width: camera.width, height: camera.height, data }, alpha))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::DEFAULT_MIN_WEIGHT;
    use crate::{GridConfig, PrimitiveGrid, RenderPlan};
    use rh_hand::{HandModel, RootTransform, Side, random_pose};

    /// The direct march renders the one-ray plan's image (to rounding and the plan's dropped
    /// weights) and its alpha bit for bit, and with `n × n` rays at the silhouette the silhouette
    /// plan's: framed from two sides, and from a camera among the boxes (where both trace the box
    /// BVH per ray).
    #[test]
    fn the_direct_march_renders_the_one_ray_plan() {
        let model = HandModel::load("procedural", Side::Right).unwrap();
        let mesh = model.pose(&random_pose(2), &RootTransform::default());
        let grid = PrimitiveGrid::build(&[&mesh], 16, 4, &GridConfig::default()).unwrap();
        let marcher = Marcher::new(&grid);
        let framed = |dir: Vec3| {
            rh_core::Framing::fit(dir.normalize(), 0.6, Vec3::Y, &mesh.positions, 0.08, 1.0)
                .and_then(|f| f.camera(48, 40))
                .unwrap()
        };
        let bounds = mesh.bounds();
        let inside = Camera::look_at(bounds.center(), bounds.center() + Vec3::X, Vec3::Y, 90.0, 32, 32).unwrap();
        let layout = grid.layout;
        let planar: Vec<f32> = (0..layout.rgb_len()).map(|i| ((i * 7919) % 1000) as f32 / 4.0).collect();
        let hwc = layout.rgb_channels_last(&planar);
        let bg = Vec3::new(10.0, 20.0, 30.0);
        for (name, camera) in
            [("front", framed(Vec3::Z)), ("side", framed(Vec3::new(1.0, 0.3, 0.4))), ("inside", inside)]
        {
            let direct = DirectMarch::new(&marcher, &camera);
            assert_eq!(direct.bins.is_none(), name == "inside", "{name}: binned");
            let one_ray = RenderPlan::build(&marcher, &camera, DEFAULT_MIN_WEIGHT);
            for rays in [1, 2, 3] {
                let plan = RenderPlan::build_silhouette(&marcher, &camera, DEFAULT_MIN_WEIGHT, rays);
                let want = plan.apply_over(&planar, bg).unwrap();
                let (got, alpha) = direct.render_silhouette(&hwc, bg, rays).unwrap();
                assert_eq!(alpha, plan.alpha, "{name}, {rays}²: alpha");
                // Slab values up to 250: 10⁻³ is a relative 4·10⁻⁶.
                assert!(got.max_abs_diff(&want) < 1e-3, "{name}, {rays}²: {}", got.max_abs_diff(&want));
                assert!(plan.alpha.iter().filter(|a| **a > 0.99).count() > 50, "{name}: the hand covers the image");
                assert!(want.data.iter().filter(|c| c.max_element() > 100.0).count() > 50, "{name}: lit pixels");
                // Supersampling changes the silhouette's pixels and only those.
                let changed = alpha.iter().zip(&one_ray.alpha).filter(|(a, b)| a != b).count();
                assert_eq!(changed > 20, rays > 1, "{name}, {rays}²: {changed} pixels changed");
            }
            assert_eq!(direct.render(&hwc, bg).unwrap(), direct.render_silhouette(&hwc, bg, 1).unwrap());
        }
        assert!(DirectMarch::new(&marcher, &framed(Vec3::Z)).render(&hwc[1..], bg).is_err());
    }
}
