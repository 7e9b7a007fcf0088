//! The render plan: MVP ray marching with frozen opacity written out as a sparse linear map.
//!
//! For one (pose, camera), `image = W · slab + (1 − alpha) · bg`, `W` a (pixels × voxels) sparse
//! matrix in CSR form: pixel `p` (row-major, `p = y·width + x`, one ray through the pixel centre)
//! owns entries `row_ptr[p] .. row_ptr[p + 1]` of `voxel` and `weight`. `voxel` holds **spatial
//! voxel indices** `v = (z·H + y)·W + x` of the slab ([`crate::slab`]), and the same weight applies
//! to each colour channel: `I_c[p] = Σ_e weight[e] · slab[((z_e·3 + c)·H + yx_e)]` with
//! `z_e = voxel[e] / (H·W)`, `yx_e = voxel[e] % (H·W)` (slab `[S][3][H][W]`). In tch: view the slab
//! as `[S, 3, H·W]`, permute to `[3, S·H·W]`, `index_select(1, voxel)`, multiply by `weight`, and
//! `index_add` into pixels by the row of each entry (gradients then need no custom autograd).
//!
//! A weight is the sample's compositing weight `A' − A`, times the primitive's share `α_p / α`, times
//! the trilinear weight; repeated voxels of a pixel are merged and weights below `min_weight`
//! dropped. `alpha[p]` is the pixel's accumulated opacity.

use glam::{Mat3, Vec2, Vec3};
use rayon::prelude::*;
use rh_core::{Camera, GrayImage, RgbImage};

use crate::march::{Marcher, Scratch, Step};
use crate::{Result, SlabLayout, VolumeError};

/// The boxes each pixel's rays can cross, for one camera (all of a plan's rays start at its
/// centre): the 8 corners of the part of every box that the march samples ([`Marcher::extent`])
/// are projected and the box is listed at every pixel whose square `[x, x + 1] × [y, y + 1]`
/// meets the corners' bounding rectangle, widened by [`BIN_MARGIN`] against rounding. A box
/// wholly in front of a pinhole camera projects inside the convex hull of its corners, so a
/// pixel's list holds every box its rays cross; the march's exact box test drops the others.
/// This replaces the box BVH's traversal per ray (about a quarter of the build), and each box's
/// local camera origin is computed once instead of once per ray.
///
/// Every list is ordered nearest box first: by the distance from the camera's centre to the
/// marched part of the box, a lower bound of where any of its rays (unit directions) enters it
/// ([`PixelBins::entry_bound`]). The march can then stop testing boxes once the ray is opaque
/// ([`Marcher::march_nearest_first`]); the boxes behind the skin are never looked at.
pub(crate) struct PixelBins {
    width: usize,
    /// `width·height + 1` offsets into `prims`.
    start: Vec<u32>,
    prims: Vec<u32>,
    /// Per primitive: the camera origin in local coordinates, `Rᵀ` and the half-size, as
    /// [`crate::march::local_ray`] uses them (the same operations, so the same local rays).
    local: Vec<(Vec3, Mat3, Vec3)>,
    /// Per primitive: [`PixelBins::entry_bound`] (infinite for a box that is not marched).
    bound: Vec<f32>,
}

/// [`PixelBins`] gives up past this many candidate boxes per pixel on average.
const MAX_CANDIDATES: usize = 64;

/// Pixels by which a box's projected rectangle is widened before binning: far above the rounding
/// of a projection or of a ray's direction (about 10⁻⁴ pixel at the presets' sizes), far below
/// the ring of pixels that a whole-pixel margin adds around every box.
const BIN_MARGIN: f32 = 0.01;

impl PixelBins {
    /// `None` when a box reaches the camera plane or behind it, a corner is not finite, or the
    /// lists would average more than [`MAX_CANDIDATES`] boxes per pixel (the build then
    /// traverses the BVH per ray).
    pub(crate) fn new(marcher: &Marcher, camera: &Camera) -> Option<PixelBins> {
        let grid = marcher.grid;
        let (w, h) = (camera.width as usize, camera.height as usize);
        let origin = camera.origin();
        let mut rects = Vec::with_capacity(grid.primitives.len());
        for (k, p) in grid.primitives.iter().enumerate() {
            // Only the part of the box the march samples ([`Marcher::extent`]), which is a box too.
            let Some((elo, ehi)) = marcher.extent(k) else {
                rects.push(None);
                continue;
            };
            let (mut lo, mut hi) = (Vec2::splat(f32::INFINITY), Vec2::splat(f32::NEG_INFINITY));
            for corner in p.corners_in(elo, ehi) {
                let q = camera.to_camera(corner);
                if !(q.is_finite() && q.z > 1e-6) {
                    return None;
                }
                let uv = Vec2::new(camera.fx * q.x / q.z + camera.cx, camera.fy * q.y / q.z + camera.cy);
                lo = lo.min(uv);
                hi = hi.max(uv);
            }
            let (lo, hi) = (lo - Vec2::splat(BIN_MARGIN), hi + Vec2::splat(BIN_MARGIN));
            let inside = hi.x >= 0.0 && hi.y >= 0.0 && lo.x <= w as f32 && lo.y <= h as f32;
            rects.push(inside.then(|| {
                let clamp = |v: f32, n: usize| (v.max(0.0).floor() as usize).min(n - 1);
                (clamp(lo.x, w), clamp(hi.x, w), clamp(lo.y, h), clamp(hi.y, h))
            }));
        }
        let mut start = vec![0u32; w * h + 1];
        for &(x0, x1, y0, y1) in rects.iter().flatten() {
            for y in y0..=y1 {
                start[y * w + x0 + 1..=y * w + x1 + 1].iter_mut().for_each(|c| *c += 1);
            }
        }
        for i in 1..start.len() {
            start[i] += start[i - 1];
        }
        // A camera among the boxes can make the lists far longer than the BVH's work; past an
        // average of MAX_CANDIDATES per pixel the build traverses the BVH instead.
        if start[w * h] as usize > MAX_CANDIDATES * w * h {
            return None;
        }
        let local: Vec<(Vec3, Mat3, Vec3)> =
            grid.primitives.iter().map(|p| (p.local(origin), p.rotation.transpose(), p.half_size)).collect();
        let bound: Vec<f32> = (0..grid.len())
            .map(|k| match marcher.extent(k) {
                Some((lo, hi)) => PixelBins::entry_bound(local[k].0, local[k].2, lo, hi, grid.step),
                None => f32::INFINITY,
            })
            .collect();
        // Filled nearest box first, so that every pixel's list is in that order.
        let mut order: Vec<u32> = (0..grid.len() as u32).collect();
        order.sort_unstable_by(|&a, &b| bound[a as usize].total_cmp(&bound[b as usize]).then(a.cmp(&b)));
        let mut fill = start.clone();
        let mut prims = vec![0u32; start[w * h] as usize];
        for &k in &order {
            if let Some((x0, x1, y0, y1)) = rects[k as usize] {
                for y in y0..=y1 {
                    for f in &mut fill[y * w + x0..=y * w + x1] {
                        prims[*f as usize] = k;
                        *f += 1;
                    }
                }
            }
        }
        Some(PixelBins { width: w, start, prims, local, bound })
    }

    /// A lower bound of the march's entry parameter `t0` into a box's marched part `[lo, hi]`
    /// (local coordinates; the box's half-size `half`) for every ray from the camera centre, whose
    /// local coordinates are `origin`, with a unit direction: the Euclidean distance from the
    /// centre to that part, `|half ⊙ (origin − clamp(origin, lo, hi))|` (a rotation keeps
    /// lengths), less the march's padding of segments (a thousandth of a step `dt`) and a margin
    /// far above the rounding of the box test (a relative 10⁻⁴ and a hundredth of a step).
    fn entry_bound(origin: Vec3, half: Vec3, lo: Vec3, hi: Vec3, dt: f32) -> f32 {
        let dist = (half * (origin - origin.clamp(lo, hi))).length();
        dist * (1.0 - 1e-4) - 1e-2 * dt
    }

    #[cfg(test)]
    /// The candidate boxes of pixel `(x, y)`, nearest first, with their local rays for the world
    /// direction `dir`.
    pub(crate) fn candidates(&self, x: usize, y: usize, dir: Vec3) -> impl Iterator<Item = (u32, Vec3, Vec3)> + '_ {
        self.nearest_first(x, y).map(move |(k, _)| {
            let (o, d) = self.local_ray(k, dir);
            (k, o, d)
        })
    }

    /// The candidate boxes of pixel `(x, y)` with their [`PixelBins::entry_bound`]s, which do
    /// not decrease along the list: `(k, bound)`, as [`Marcher::march_nearest_first`] takes them.
    pub(crate) fn nearest_first(&self, x: usize, y: usize) -> impl Iterator<Item = (u32, f32)> + '_ {
        let p = y * self.width + x;
        self.prims[self.start[p] as usize..self.start[p + 1] as usize].iter().map(|&k| (k, self.bound[k as usize]))
    }

    /// Whether no box is listed at pixel `(x, y)`: its rays cross none.
    #[inline]
    pub(crate) fn is_empty_at(&self, x: usize, y: usize) -> bool {
        let p = y * self.width + x;
        self.start[p] == self.start[p + 1]
    }

    /// Box `k`'s local ray `(o, d)` for the world direction `dir` from the camera centre.
    #[inline]
    pub(crate) fn local_ray(&self, k: u32, dir: Vec3) -> (Vec3, Vec3) {
        let (o, rt, half) = self.local[k as usize];
        (o, (rt * dir) / half)
    }
}

/// Marches the ray from `camera`'s centre through `(x + ox, y + oy)` in pixel `(x, y)` over
/// `[0, ∞)`: over the pixel's candidate boxes nearest first where the camera has them (`bins`; a
/// pixel without any returns at once, before its ray is computed), else through the box BVH.
/// Returns the final opacity.
#[inline]
pub(crate) fn march_pixel(
    marcher: &Marcher,
    bins: Option<&PixelBins>,
    camera: &Camera,
    (x, y): (usize, usize),
    (ox, oy): (f32, f32),
    scratch: &mut Scratch,
    visit: impl FnMut(&Step),
) -> f32 {
    if bins.is_some_and(|b| b.is_empty_at(x, y)) {
        return 0.0;
    }
    let ray = camera.ray(x as f32 + ox, y as f32 + oy);
    match bins {
        Some(b) => marcher.march_nearest_first(
            b.nearest_first(x, y),
            |k| b.local_ray(k, ray.dir),
            0.0,
            f32::INFINITY,
            scratch,
            visit,
        ),
        None => marcher.march(&ray, 0.0, f32::INFINITY, scratch, visit),
    }
}

/// One image row of a plan: entry counts per pixel, voxels, weights, alphas.
type PlanRow = (Vec<u32>, Vec<u32>, Vec<f32>, Vec<f32>);

/// [`RenderPlan::apply_over`] runs on the calling thread below this many entries.
const PARALLEL_APPLY_ENTRIES: usize = 1 << 20;

/// Weights below this are dropped by default.
pub const DEFAULT_MIN_WEIGHT: f32 = 1e-7;

/// [`RenderPlan::build_silhouette`] supersamples a pixel when the centre-ray alphas of the pixel
/// and its 4-neighbours span more than this.
pub const SILHOUETTE_ALPHA_RANGE: f32 = 0.02;

/// The 4-neighbours of pixel `(x, y)` inside a `w × h` image.
fn silhouette_neighbours(x: usize, y: usize, w: usize, h: usize) -> impl Iterator<Item = (usize, usize)> {
    [(x.wrapping_sub(1), y), (x + 1, y), (x, y.wrapping_sub(1)), (x, y + 1)]
        .into_iter()
        .filter(move |&(a, b)| a < w && b < h)
}

/// The centres of a regular `n × n` grid of sub-pixel strata, row by row: the offsets `(x, y)` in
/// `[0, 1)²` of a pixel's rays when it is sampled `n × n` times.
pub(crate) fn strata(n: u32) -> Vec<(f32, f32)> {
    (0..n * n).map(|k| (((k % n) as f32 + 0.5) / n as f32, ((k / n) as f32 + 0.5) / n as f32)).collect()
}

/// Per pixel of a `w × h` image of centre-ray alphas `alpha` (row-major): whether the alphas of
/// the pixel and its 4-neighbours span at most [`SILHOUETTE_ALPHA_RANGE`], i.e. the pixel is away
/// from the silhouette and its centre ray stands for it.
pub(crate) fn away_from_silhouette(alpha: &[f32], w: usize, h: usize) -> Vec<bool> {
    (0..w * h)
        .map(|p| {
            let (x, y) = (p % w, p / w);
            let (mut lo, mut hi) = (alpha[p], alpha[p]);
            for (xx, yy) in silhouette_neighbours(x, y, w, h) {
                lo = lo.min(alpha[yy * w + xx]);
                hi = hi.max(alpha[yy * w + xx]);
            }
            hi - lo <= SILHOUETTE_ALPHA_RANGE
        })
        .collect()
}

/// The sparse linear map from an RGB slab to an image, plus the alpha image.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderPlan {
    pub width: u32,
    pub height: u32,
    pub layout: SlabLayout,
    /// `width·height + 1` offsets into `voxel` / `weight`.
    pub row_ptr: Vec<u32>,
    /// Spatial voxel index per entry.
    pub voxel: Vec<u32>,
    /// Weight per entry.
    pub weight: Vec<f32>,
    /// Accumulated opacity per pixel.
    pub alpha: Vec<f32>,
}

impl RenderPlan {
    /// Marches one ray per pixel centre of `camera` and records the weights.
    pub fn build(marcher: &Marcher, camera: &Camera, min_weight: f32) -> RenderPlan {
        RenderPlan::build_rays(marcher, camera, min_weight, 1)
    }

    /// Marches `rays × rays` rays per pixel, at the centres of a regular grid of sub-pixel
    /// strata, and averages them: the pixel's box filter, as the light stage's camera integrates
    /// its pixels (stratified samples). Weights of a voxel seen by several rays of a pixel are
    /// merged, so a plan has fewer than `rays²` times the entries of a one-ray plan. `rays = 1`
    /// is [`RenderPlan::build`] (one ray through the pixel centre); 0 is taken as 1.
    pub fn build_rays(marcher: &Marcher, camera: &Camera, min_weight: f32, rays: u32) -> RenderPlan {
        RenderPlan::build_with(marcher, camera, min_weight, rays.max(1), None, true)
    }

    /// [`RenderPlan::build_rays`] with every ray's boxes found by traversing the box BVH: the
    /// plain path that the per-pixel candidate lists of the default build are tested against.
    pub fn build_rays_reference(marcher: &Marcher, camera: &Camera, min_weight: f32, rays: u32) -> RenderPlan {
        RenderPlan::build_with(marcher, camera, min_weight, rays.max(1), None, false)
    }

    /// [`RenderPlan::build_rays`] where it matters: one ray through the pixel centre, and
    /// `rays × rays` rays only at **silhouette pixels**, those where the centre-ray alphas of the
    /// pixel and its 4-neighbours span more than [`SILHOUETTE_ALPHA_RANGE`] (the pixel or a
    /// neighbour partly covered, or covered next to uncovered). Away from the silhouette every ray of a
    /// pixel sees the same opaque surface and the box filter changes little; at the silhouette it
    /// is what turns a stair-stepped edge into the camera's partial coverage. Costs one one-ray
    /// plan plus `rays²` rays per silhouette pixel.
    pub fn build_silhouette(marcher: &Marcher, camera: &Camera, min_weight: f32, rays: u32) -> RenderPlan {
        let centre = RenderPlan::build(marcher, camera, min_weight);
        if rays <= 1 {
            return centre;
        }
        // Away from the silhouette the pixel keeps its centre ray's row.
        let keep = away_from_silhouette(&centre.alpha, camera.width as usize, camera.height as usize);
        RenderPlan::build_with(marcher, camera, min_weight, rays, Some((&centre, &keep)), true)
    }

    /// The plan with `rays²` rays per pixel (`rays` ≥ 1), except at pixels `p` with `keep[p]`,
    /// whose row is copied from the `reuse` plan; `binned`: the boxes of a ray from the pixel's
    /// candidate list ([`PixelBins`]) where the camera allows it, else from the box BVH.
    fn build_with(
        marcher: &Marcher,
        camera: &Camera,
        min_weight: f32,
        rays: u32,
        reuse: Option<(&RenderPlan, &[bool])>,
        binned: bool,
    ) -> RenderPlan {
        let grid = marcher.grid;
        let bins = if binned { PixelBins::new(marcher, camera) } else { None };
        let layout = grid.layout;
        let s = layout.s;
        let (w, h) = (camera.width as usize, camera.height as usize);
        let (hw, ww) = (layout.height() * layout.width(), layout.width());
        // Slab voxel index of local voxel 0 of each primitive; local (ix, iy, iz) adds iz·H·W + iy·W + ix.
        let base: Vec<usize> = (0..grid.len()).map(|k| grid.slab_voxel(k, 0)).collect();
        let local_offset: Vec<u32> =
            (0..s * s * s).map(|l| ((l / (s * s)) * hw + ((l / s) % s) * ww + l % s) as u32).collect();
        let offsets = strata(rays);
        let inv = 1.0 / (rays * rays) as f32;
        // Per thread, kept from build to build: the march's buffers, and a pixel's weights summed
        // per slab voxel (dense, zero between pixels) with the voxels it touched. A fresh
        // slab-sized array per rayon job (about ten per build on 2 threads) cost page faults and
        // zeroing that kept the build from scaling with its threads.
        thread_local! {
            static BUFFERS: std::cell::RefCell<(Scratch, Vec<f32>, Vec<u32>)> = Default::default();
        }
        let row = |y: usize| -> PlanRow {
            BUFFERS.with_borrow_mut(|(scratch, sums, touched)| {
                if sums.len() != layout.voxels() {
                    *sums = vec![0f32; layout.voxels()];
                }
                let (mut counts, mut vox, mut wts, mut alpha) =
                    (Vec::with_capacity(w), Vec::new(), Vec::new(), Vec::with_capacity(w));
                for x in 0..w {
                    let p = y * w + x;
                    if let Some((c, _)) = reuse.filter(|(_, keep)| keep[p]) {
                        let (b, e) = (c.row_ptr[p] as usize, c.row_ptr[p + 1] as usize);
                        vox.extend_from_slice(&c.voxel[b..e]);
                        wts.extend_from_slice(&c.weight[b..e]);
                        counts.push((e - b) as u32);
                        alpha.push(c.alpha[p]);
                        continue;
                    }
                    touched.clear();
                    let mut a = 0.0;
                    for &(ox, oy) in &offsets {
                        let visit = |st: &Step| {
                            st.for_each_corner(inv, |k, c, weight| {
                                let v = base[k as usize] + local_offset[c as usize] as usize;
                                if sums[v] == 0.0 {
                                    touched.push(v as u32);
                                }
                                sums[v] += weight;
                            })
                        };
                        a += inv * march_pixel(marcher, bins.as_ref(), camera, (x, y), (ox, oy), scratch, visit);
                    }
                    touched.sort_unstable();
                    let before = vox.len();
                    for &v in touched.iter() {
                        // A weight that underflowed to 0 may list its voxel twice; the
                        // second read finds 0.
                        let sum = std::mem::take(&mut sums[v as usize]);
                        if sum > 0.0 && sum >= min_weight {
                            vox.push(v);
                            wts.push(sum);
                        }
                    }
                    counts.push((vox.len() - before) as u32);
                    alpha.push(a);
                }
                (counts, vox, wts, alpha)
            })
        };
        let rows: Vec<PlanRow> = (0..h).into_par_iter().with_max_len(2).map(row).collect();
        let nnz: usize = rows.iter().map(|r| r.1.len()).sum();
        let mut plan = RenderPlan {
            width: camera.width,
            height: camera.height,
            layout,
            row_ptr: Vec::with_capacity(w * h + 1),
            voxel: Vec::with_capacity(nnz),
            weight: Vec::with_capacity(nnz),
            alpha: Vec::with_capacity(w * h),
        };
        plan.row_ptr.push(0);
        let mut total = 0u32;
        for (counts, vox, wts, alpha) in rows {
            for c in counts {
                total += c;
                plan.row_ptr.push(total);
            }
            plan.voxel.extend(vox);
            plan.weight.extend(wts);
            plan.alpha.extend(alpha);
        }
        plan
    }

    /// Number of stored weights.
    pub fn nnz(&self) -> usize {
        self.weight.len()
    }

    fn check_slab(&self, slab_rgb: &[f32]) -> Result<()> {
        if slab_rgb.len() != self.layout.rgb_len() {
            return Err(VolumeError::mismatch(format!(
                "RGB slab has {} values, the plan's layout needs 3·S·H·W = {}",
                slab_rgb.len(),
                self.layout.rgb_len()
            )));
        }
        Ok(())
    }

    /// `W · slab` over a black background.
    pub fn apply(&self, slab_rgb: &[f32]) -> Result<RgbImage> {
        self.apply_over(slab_rgb, Vec3::ZERO)
    }

    /// `W · slab + (1 − alpha) · background`.
    pub fn apply_over(&self, slab_rgb: &[f32], background: Vec3) -> Result<RgbImage> {
        self.check_slab(slab_rgb)?;
        let hw = self.layout.height() * self.layout.width();
        let pixel = |p: usize| {
            // A pixel's voxels are in ascending order (as the build writes them), so the slice z
            // of each follows from the previous one's without a division per entry; any order
            // stays correct (z restarts at 0 when a voxel lies below it).
            let (mut z, mut lo) = (0usize, 0usize);
            let mut c = Vec3::ZERO;
            for e in self.row_ptr[p] as usize..self.row_ptr[p + 1] as usize {
                let v = self.voxel[e] as usize;
                if v < lo {
                    (z, lo) = (0, 0);
                }
                while v >= lo + hw {
                    (z, lo) = (z + 1, lo + hw);
                }
                let b = v + 2 * z * hw;
                c += self.weight[e] * Vec3::new(slab_rgb[b], slab_rgb[b + hw], slab_rgb[b + 2 * hw]);
            }
            c + (1.0 - self.alpha[p]) * background
        };
        // A real-time frame's plan (about 2·10⁵ entries at cpu) takes a few tenths of a
        // millisecond on one thread, less than waking the pool's threads costs inside a frame.
        let data: Vec<Vec3> = if self.nnz() < PARALLEL_APPLY_ENTRIES {
            (0..self.alpha.len()).map(pixel).collect()
        } else {
            (0..self.alpha.len()).into_par_iter().with_min_len(1024).with_max_len(1024).map(pixel).collect()
        };
        Ok(RgbImage { width: self.width, height: self.height, data })
    }

    /// `Wᵀ · g`: the gradient of a loss with respect to the RGB slab, given its gradient `g` with
    /// respect to the image (same size as the plan).
    pub fn apply_transpose(&self, grad_image: &RgbImage) -> Result<Vec<f32>> {
        grad_image
            .check_same_size(self.width, self.height, "image gradient versus render plan")
            .map_err(|e| VolumeError::mismatch(e.to_string()))?;
        let hw = self.layout.height() * self.layout.width();
        let n = self.layout.rgb_len();
        let chunk = self.alpha.len().div_ceil(rayon::current_num_threads().max(1) * 2).max(1);
        let parts: Vec<Vec<f32>> = (0..self.alpha.len())
            .collect::<Vec<_>>()
            .par_chunks(chunk)
            .map(|pixels| {
                let mut g = vec![0.0f32; n];
                for &p in pixels {
                    let gp = grad_image.data[p];
                    for e in self.row_ptr[p] as usize..self.row_ptr[p + 1] as usize {
                        let v = self.voxel[e] as usize;
                        let b = (v / hw) * 3 * hw + v % hw;
                        let w = self.weight[e];
                        g[b] += w * gp.x;
                        g[b + hw] += w * gp.y;
                        g[b + 2 * hw] += w * gp.z;
                    }
                }
                g
            })
            .collect();
        let mut out = vec![0.0f32; n];
        for part in parts {
            for (o, v) in out.iter_mut().zip(part) {
                *o += v;
            }
        }
        Ok(out)
    }

    /// The alpha image.
    pub fn alpha_image(&self) -> GrayImage {
        GrayImage { width: self.width, height: self.height, data: self.alpha.clone() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::march::{box_interval_in, local_ray};
    use crate::{GridConfig, PrimitiveGrid};
    use rh_hand::{HandModel, RootTransform, Side, random_pose};

    /// The product does not depend on the order of a pixel's entries (the build writes them in
    /// ascending voxel order, which the product's slice tracking is fastest for).
    #[test]
    fn apply_does_not_depend_on_the_order_of_a_pixels_entries() {
        let model = HandModel::load("procedural", Side::Right).unwrap();
        let mesh = model.pose(&random_pose(1), &RootTransform::default());
        let grid = PrimitiveGrid::build(&[&mesh], 16, 4, &GridConfig::default()).unwrap();
        let cam = rh_core::Framing::fit(Vec3::Z, 0.6, Vec3::Y, &mesh.positions, 0.08, 1.0)
            .and_then(|f| f.camera(40, 40))
            .unwrap();
        let plan = RenderPlan::build(&Marcher::new(&grid), &cam, DEFAULT_MIN_WEIGHT);
        let slab: Vec<f32> = (0..grid.layout.rgb_len()).map(|i| ((i * 7919) % 1000) as f32 / 1000.0).collect();
        let want = plan.apply_over(&slab, Vec3::new(0.1, 0.2, 0.3)).unwrap();
        // Each pixel's entries reversed: descending voxels, every slice change a restart.
        let mut reversed = plan.clone();
        for p in 0..plan.alpha.len() {
            let (b, e) = (plan.row_ptr[p] as usize, plan.row_ptr[p + 1] as usize);
            reversed.voxel[b..e].reverse();
            reversed.weight[b..e].reverse();
        }
        assert_ne!(reversed.voxel, plan.voxel);
        let got = reversed.apply_over(&slab, Vec3::new(0.1, 0.2, 0.3)).unwrap();
        assert!(got.max_abs_diff(&want) < 1e-5, "{}", got.max_abs_diff(&want));
        assert!(want.data.iter().filter(|c| c.max_element() > 0.35).count() > 50);
    }

    /// The nearest-first march takes the steps of its reference, the march over all of a
    /// pixel's candidates: the same samples (primitive, corners, weights, density), compositing
    /// weights and final opacity, bit for bit, at pixel centres and off them; and every box's
    /// segment enters at or after the bound the order relies on.
    #[test]
    fn the_nearest_first_march_is_the_candidates_march() {
        type Steps = Vec<(Vec<(u32, [u32; 8], [u32; 8], u32)>, u32, u32, u32)>;
        let record = |steps: &mut Steps, st: &Step| {
            let samples =
                st.samples.iter().map(|p| (p.k, p.corners, p.weights.map(f32::to_bits), p.alpha.to_bits())).collect();
            steps.push((samples, st.alpha.to_bits(), st.a_before.to_bits(), st.contrib.to_bits()));
        };
        let model = HandModel::load("procedural", Side::Right).unwrap();
        let mut scratch = Scratch::default();
        for seed in 0..3u64 {
            let mesh = model.pose(&random_pose(seed), &RootTransform::default());
            let grid = PrimitiveGrid::build(&[&mesh], 32, 4, &GridConfig::default()).unwrap();
            let marcher = Marcher::new(&grid);
            let dir = [Vec3::Z, Vec3::new(1.0, 0.3, 0.4), Vec3::new(0.2, 1.0, -0.5)][seed as usize].normalize();
            let cam = rh_core::Framing::fit(dir, 0.6, Vec3::Y, &mesh.positions, 0.08, 1.0)
                .and_then(|f| f.camera(64, 64))
                .unwrap();
            let bins = PixelBins::new(&marcher, &cam).expect("a framed camera bins its boxes");
            let (mut opaque, mut sampled, mut bounded) = (0, 0, 0);
            for y in 0..64 {
                for x in 0..64 {
                    for (ox, oy) in [(0.5, 0.5), (0.13, 0.87)] {
                        let ray = cam.ray(x as f32 + ox, y as f32 + oy);
                        let (mut want, mut got) = (Steps::new(), Steps::new());
                        let cands = bins.candidates(x, y, ray.dir);
                        let a = marcher
                            .march_candidates(cands, 0.0, f32::INFINITY, &mut scratch, |st| record(&mut want, st));
                        let local = |k| bins.local_ray(k, ray.dir);
                        let near = bins.nearest_first(x, y);
                        let b = marcher.march_nearest_first(near, local, 0.0, f32::INFINITY, &mut scratch, |st| {
                            record(&mut got, st)
                        });
                        assert_eq!(a.to_bits(), b.to_bits(), "seed {seed}: pixel ({x}, {y}) + ({ox}, {oy}): opacity");
                        assert_eq!(want, got, "seed {seed}: pixel ({x}, {y}) + ({ox}, {oy}): steps");
                        opaque += usize::from(a > 0.99);
                        sampled += want.len();
                        let mut last = f32::NEG_INFINITY;
                        for (k, bound) in bins.nearest_first(x, y) {
                            assert!(bound >= last, "seed {seed}: pixel ({x}, {y}): bounds out of order");
                            last = bound;
                            let (o, d) = bins.local_ray(k, ray.dir);
                            let Some((lo, hi)) = marcher.extent(k as usize) else { continue };
                            if let Some((t0, _)) = box_interval_in(o, d, lo, hi, 0.0, f32::INFINITY) {
                                assert!(t0 - 1e-3 * grid.step >= bound, "seed {seed}: box {k} enters before its bound");
                                bounded += 1;
                            }
                        }
                    }
                }
            }
            assert!(opaque > 1000 && sampled > 1500 && bounded > 10_000, "seed {seed}: {opaque} {sampled} {bounded}");
        }
    }

    /// Every box whose marched part a ray of a pixel crosses (the march's own exact test) is in
    /// that pixel's candidate list, for rays anywhere in the pixel's square.
    #[test]
    fn pixel_bins_hold_every_box_a_ray_crosses() {
        let model = HandModel::load("procedural", Side::Right).unwrap();
        for seed in 0..2u64 {
            let mesh = model.pose(&random_pose(seed), &RootTransform::default());
            let grid = PrimitiveGrid::build(&[&mesh], 32, 4, &GridConfig::default()).unwrap();
            let marcher = Marcher::new(&grid);
            let dir = [Vec3::Z, Vec3::new(1.0, 0.3, 0.4)][seed as usize].normalize();
            let cam = rh_core::Framing::fit(dir, 0.6, Vec3::Y, &mesh.positions, 0.08, 1.0)
                .and_then(|f| f.camera(64, 64))
                .unwrap();
            let bins = PixelBins::new(&marcher, &cam).expect("a framed camera bins its boxes");
            let mut crossings = 0;
            for y in 0..64 {
                for x in 0..64 {
                    let listed: Vec<u32> = bins.candidates(x, y, Vec3::Z).map(|c| c.0).collect();
                    // Sub-pixel positions up to the square's edges.
                    for (ox, oy) in [(0.5, 0.5), (0.001, 0.001), (0.999, 0.3), (0.2, 0.999), (0.999, 0.999)] {
                        let ray = cam.ray(x as f32 + ox, y as f32 + oy);
                        for (k, p) in grid.primitives.iter().enumerate() {
                            let Some((lo, hi)) = marcher.extent(k) else { continue };
                            let (o, d) = local_ray(p, &ray);
                            if box_interval_in(o, d, lo, hi, 0.0, f32::INFINITY).is_some() {
                                crossings += 1;
                                assert!(listed.contains(&(k as u32)), "seed {seed}: pixel ({x}, {y}) misses box {k}");
                            }
                        }
                    }
                }
            }
            assert!(crossings > 10_000, "seed {seed}: only {crossings} ray–box crossings");
        }
    }
}
