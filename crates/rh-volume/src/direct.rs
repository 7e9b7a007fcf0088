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
use crate::plan::PixelBins;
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
    /// `[H][W][3S]`.
    pub fn render(&self, slab_hwc: &[f32], background: Vec3) -> Result<(RgbImage, Vec<f32>)> {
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
        // Rows in jobs of at most two, as the plan's build: the hand's rows cost far more than
        // the background's.
        let row = |y: usize| -> Vec<(Vec3, f32)> {
            SCRATCH.with_borrow_mut(|scratch| {
                (0..w)
                    .map(|x| {
                        let ray = camera.ray(x as f32 + 0.5, y as f32 + 0.5);
                        let mut c = Vec3::ZERO;
                        let visit = |st: &Step| {
                            st.for_each_corner(1.0, |k, corner, weight| {
                                let o = self.base[k as usize] + self.local[corner as usize] as usize;
                                c += weight * Vec3::new(slab_hwc[o], slab_hwc[o + 1], slab_hwc[o + 2]);
                            })
                        };
                        let a = match &self.bins {
                            Some(b) => self.marcher.march_candidates(
                                b.candidates(x, y, ray.dir),
                                0.0,
                                f32::INFINITY,
                                scratch,
                                visit,
                            ),
                            None => self.marcher.march(&ray, 0.0, f32::INFINITY, scratch, visit),
                        };
                        (c + (1.0 - a) * background, a)
                    })
                    .collect()
            })
        };
        let rows: Vec<Vec<(Vec3, f32)>> = (0..h).into_par_iter().with_max_len(2).map(row).collect();
        let (data, alpha): (Vec<Vec3>, Vec<f32>) = rows.into_iter().flatten().unzip();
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
    /// weights) and its alpha bit for bit: framed from two sides, and from a camera among the boxes
    /// (where both trace the box BVH per ray).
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
            let plan = RenderPlan::build(&marcher, &camera, DEFAULT_MIN_WEIGHT);
            let want = plan.apply_over(&planar, bg).unwrap();
            let direct = DirectMarch::new(&marcher, &camera);
            assert_eq!(direct.bins.is_none(), name == "inside", "{name}: binned");
            let (got, alpha) = direct.render(&hwc, bg).unwrap();
            assert_eq!(alpha, plan.alpha, "{name}: alpha");
            // Slab values up to 250: 10⁻³ is a relative 4·10⁻⁶.
            assert!(got.max_abs_diff(&want) < 1e-3, "{name}: {}", got.max_abs_diff(&want));
            assert!(plan.alpha.iter().filter(|a| **a > 0.99).count() > 50, "{name}: the hand covers the image");
            assert!(want.data.iter().filter(|c| c.max_element() > 100.0).count() > 50, "{name}: lit pixels");
        }
        assert!(DirectMarch::new(&marcher, &framed(Vec3::Z)).render(&hwc[1..], bg).is_err());
    }
}
