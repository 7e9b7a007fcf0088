//! The MVP ray marcher over the primitive boxes (`docs/ARCHITECTURE.md`, "Ray marching"), shared by the render plan and the
//! deep shadow maps.
//!
//! - Local coordinates `y = Rᵀ(x − centre) ⊙ (1 / half_size)`, inside when every |y_i| < 1; along a
//!   ray they are affine in `t`, so each crossed box keeps its local origin and direction.
//! - Trilinear sampling with continuous index `(y + 1)/2 · (S − 1)`; alpha fade
//!   `exp(−8 Σ|y_i|⁸)`.
//! - Samples lie on the fixed lattice `t_k = k·dt` along the ray (dt = the grid's step), so
//!   skipping empty space never moves a sample.
//! - Overlapping primitives: their densities add, `α = Σ_p α_p`; the sample's colour is the
//!   α-weighted mean `Σ_p α_p c_p / α` (order independent, linear in the colours).
//! - Accumulation: `A' = min(A + α·dt, 1)`, colour += c·(A' − A); stop once A ≥ 1 − 10⁻⁴.
//!   The caller adds the background: `final = colour + (1 − A)·bg`.

use glam::Vec3;
use rayon::prelude::*;
use rh_core::Ray;

use crate::PrimitiveGrid;
use crate::bvh::BoxBvh;
use crate::primitive::{Primitive, fade};

/// The march stops once the accumulated opacity reaches this.
pub const TERMINATE: f32 = 1.0 - 1e-4;

/// A box crossed by a ray: primitive index `k`, parameter interval, local ray `y(t) = o + t·d`.
#[derive(Clone, Copy, Debug)]
pub struct Segment {
    pub k: u32,
    pub t0: f32,
    pub t1: f32,
    pub o: Vec3,
    pub d: Vec3,
}

/// One primitive's contribution to one sample.
#[derive(Clone, Copy, Debug)]
pub struct PrimSample {
    /// Primitive index (in `grid.primitives`).
    pub k: u32,
    /// Local voxel indices `(iz·S + iy)·S + ix` of the 8 trilinear corners, and their weights.
    pub corners: [u32; 8],
    pub weights: [f32; 8],
    /// Faded density α_p (1/m).
    pub alpha: f32,
}

/// The local ray of a primitive: `y(t) = o + t·d`.
pub fn local_ray(p: &Primitive, ray: &Ray) -> (Vec3, Vec3) {
    (p.local(ray.origin), (p.rotation.transpose() * ray.dir) / p.half_size)
}

/// The interval of `t ∈ [t_min, t_max]` where `o + t·d` lies in [−1, 1]³.
pub fn box_interval(o: Vec3, d: Vec3, t_min: f32, t_max: f32) -> Option<(f32, f32)> {
    box_interval_in(o, d, Vec3::NEG_ONE, Vec3::ONE, t_min, t_max)
}

/// The interval of `t ∈ [t_min, t_max]` where `o + t·d` lies in the box `[lo, hi]`.
pub fn box_interval_in(o: Vec3, d: Vec3, lo: Vec3, hi: Vec3, t_min: f32, t_max: f32) -> Option<(f32, f32)> {
    let inv = d.recip();
    let a = (lo - o) * inv;
    let b = (hi - o) * inv;
    let t0 = a.min(b).max_element().max(t_min);
    let t1 = a.max(b).min_element().min(t_max);
    (t0 <= t1).then_some((t0, t1))
}

/// The trilinear cell `(ix, iy, iz)` (each < S − 1) of local coordinates `y` and the continuous
/// index `f` within the primitive's voxels.
#[inline]
fn cell(y: Vec3, s: usize) -> ((usize, usize, usize), Vec3) {
    let f = ((y + Vec3::ONE) * 0.5 * (s - 1) as f32).clamp(Vec3::ZERO, Vec3::splat((s - 1) as f32));
    // f ≥ 0, so truncation is the floor (without a libm call per component on CPUs where the
    // build has no SSE4.1 rounding instruction).
    (((f.x as usize).min(s - 2), (f.y as usize).min(s - 2), (f.z as usize).min(s - 2)), f)
}

/// Trilinear corners (local voxel indices) and weights at local coordinates `y` ∈ (−1, 1)³.
pub fn trilinear(y: Vec3, s: usize) -> ([u32; 8], [f32; 8]) {
    let (c, f) = cell(y, s);
    trilinear_in(c, f, s)
}

/// [`trilinear`] from the sample's cell and continuous index ([`cell`]).
#[inline]
fn trilinear_in((ix, iy, iz): (usize, usize, usize), f: Vec3, s: usize) -> ([u32; 8], [f32; 8]) {
    let fr = f - Vec3::new(ix as f32, iy as f32, iz as f32);
    let mut corners = [0u32; 8];
    let mut weights = [0f32; 8];
    for c in 0..8 {
        let (dx, dy, dz) = (c & 1, (c >> 1) & 1, c >> 2);
        corners[c] = (((iz + dz) * s + iy + dy) * s + ix + dx) as u32;
        let wx = if dx == 1 { fr.x } else { 1.0 - fr.x };
        let wy = if dy == 1 { fr.y } else { 1.0 - fr.y };
        let wz = if dz == 1 { fr.z } else { 1.0 - fr.z };
        weights[c] = wx * wy * wz;
    }
    (corners, weights)
}

/// Primitive `k`'s sample at `t` on its local ray, or `None` outside its box.
pub fn sample_primitive(grid: &PrimitiveGrid, k: u32, o: Vec3, d: Vec3, t: f32) -> Option<PrimSample> {
    let y = o + d * t;
    if y.abs().max_element() >= 1.0 {
        return None;
    }
    let (c, f) = cell(y, grid.s());
    Some(sample_in(grid, k, y, c, f))
}

/// Primitive `k`'s sample at local `y` (inside its box), in cell `c` at continuous index `f`.
#[inline]
fn sample_in(grid: &PrimitiveGrid, k: u32, y: Vec3, c: (usize, usize, usize), f: Vec3) -> PrimSample {
    let s = grid.s();
    let (corners, weights) = trilinear_in(c, f, s);
    let occ = grid.sample_density(k as usize, &corners, &weights);
    // Outside the skin's shell the density is 0, and so is α whatever the fade (one `exp` saved).
    let alpha = if occ == 0.0 { 0.0 } else { occ * fade(y) };
    PrimSample { k, corners, weights, alpha }
}

/// Box `k`'s segment of the local ray `(o, d)` within `[t_min, t_max]`, if it crosses the local
/// box `extent` (the whole box or the part where its density may be nonzero), padded by a
/// thousandth of a step so that lattice samples on its faces are kept.
#[inline]
fn segment(
    k: u32,
    (o, d): (Vec3, Vec3),
    extent: Option<(Vec3, Vec3)>,
    t_min: f32,
    t_max: f32,
    dt: f32,
) -> Option<Segment> {
    let (lo, hi) = extent?;
    let (t0, t1) = box_interval_in(o, d, lo, hi, t_min, t_max)?;
    let pad = 1e-3 * dt;
    Some(Segment { k, t0: t0 - pad, t1: t1 + pad, o, d })
}

/// The order segments enter the march in: by entry, ties by primitive, as
/// `a.t0.total_cmp(&b.t0).then(a.k.cmp(&b.k))` on one integer (IEEE order as `total_cmp` maps
/// it: negative values' bits flipped, positive ones' sign bit set).
#[inline]
fn entry_key(s: &Segment) -> u64 {
    let b = s.t0.to_bits();
    let ordered = if b >> 31 == 1 { !b } else { b | 0x8000_0000 };
    (ordered as u64) << 32 | s.k as u64
}

/// The candidate boxes of [`Marcher::march_nearest_first`], tested as the march reaches them,
/// and the segments found and not yet entered: `pending[head..]`, by entry (first to enter first).
struct NearestFirst<'e, I: Iterator<Item = (u32, f32)>, L> {
    candidates: std::iter::Peekable<I>,
    local: L,
    extent: &'e [Option<(Vec3, Vec3)>],
    t_min: f32,
    t_max: f32,
    dt: f32,
    pending: &'e mut Vec<Segment>,
    head: usize,
}

impl<I: Iterator<Item = (u32, f32)>, L: Fn(u32) -> (Vec3, Vec3)> NearestFirst<'_, I, L> {
    /// Tests the next candidate if its bound is at most `limit` (whether it was); a segment it
    /// has joins the pending ones in order.
    #[inline]
    fn test_next(&mut self, limit: f32) -> bool {
        let Some((k, _)) = self.candidates.next_if(|(_, bound)| *bound <= limit) else { return false };
        if let Some(sg) = segment(k, (self.local)(k), self.extent[k as usize], self.t_min, self.t_max, self.dt) {
            // Insertion from the back: the list is short, and a box found later mostly enters
            // later (a segment that enters before the ones already entered joins them at `head`:
            // it enters at once, and the order of a step's segments does not matter).
            let key = entry_key(&sg);
            let pending = &mut *self.pending;
            pending.push(sg);
            let mut at = pending.len() - 1;
            while at > self.head && entry_key(&pending[at - 1]) > key {
                pending.swap(at - 1, at);
                at -= 1;
            }
        }
        true
    }

    /// The first pending segment.
    #[inline]
    fn first(&self) -> Option<&Segment> {
        self.pending.get(self.head)
    }

    /// The next pending segment if it enters by `t`.
    #[inline]
    fn enter(&mut self, t: f32) -> Option<Segment> {
        let sg = *self.first().filter(|p| p.t0 <= t)?;
        self.head += 1;
        Some(sg)
    }

    /// Tests every candidate whose bound is at most `limit`: then the pending segments hold
    /// every one not yet entered that enters by `limit`.
    #[inline]
    fn take(&mut self, limit: f32) {
        while self.test_next(limit) {}
    }

    /// Tests candidates until the first pending segment is the first of all that are not yet
    /// entered (no untested box can enter before it), or none is left.
    #[inline]
    fn earliest(&mut self) {
        while self.test_next(self.first().map_or(f32::INFINITY, |p| p.t0)) {}
    }
}

/// Reusable per-thread buffers.
#[derive(Default)]
pub struct Scratch {
    segments: Vec<Segment>,
    active: Vec<usize>,
    samples: Vec<PrimSample>,
    /// [`Marcher::march_nearest_first`]'s segments the march is inside of.
    live: Vec<Segment>,
}

/// What a march reports at every lattice sample inside at least one box (with
/// [`Marcher::new`]: at least one box with nonzero density there).
pub struct Step<'a> {
    /// The primitives containing the sample (with [`Marcher::new`]: those with nonzero density
    /// there; the others add nothing), by ascending `k`.
    pub samples: &'a [PrimSample],
    /// Total density α = Σ α_p.
    pub alpha: f32,
    /// Accumulated opacity before this sample.
    pub a_before: f32,
    /// `A' − A` (the compositing weight of this sample's colour).
    pub contrib: f32,
}

impl Step<'_> {
    /// Calls `f(k, corner, weight)` for every trilinear corner of nonzero weight of every sample
    /// with density: primitive `k`, the corner's local voxel index `(iz·S + iy)·S + ix`, and
    /// `scale · (A' − A) · (α_p / α) · w_corner`, the share of the step's compositing weight that
    /// the corner's colour gets (what a render plan sums per voxel, and what a direct march
    /// multiplies the corner's colour by).
    #[inline]
    pub fn for_each_corner(&self, scale: f32, mut f: impl FnMut(u32, u32, f32)) {
        if self.contrib <= 0.0 || self.alpha <= 0.0 {
            return;
        }
        for ps in self.samples {
            if ps.alpha <= 0.0 {
                continue;
            }
            let share = scale * self.contrib * ps.alpha / self.alpha;
            for (c, wt) in ps.corners.iter().zip(ps.weights) {
                if wt > 0.0 {
                    f(ps.k, *c, share * wt);
                }
            }
        }
    }
}

/// A primitive grid with its box BVH, ready to march.
pub struct Marcher<'g> {
    pub grid: &'g PrimitiveGrid,
    /// Built on the first march that traverses it: a render plan whose camera bins the boxes per
    /// pixel ([`crate::RenderPlan::build`]) never does, and the student's frame pays for no tree.
    bvh: std::sync::OnceLock<BoxBvh>,
    /// Per primitive: the local box a ray is marched over. Most samples inside a box fall
    /// where its density is exactly 0 (the shell around the skin is thin), so by default this is
    /// the box of the cells that may have density ([`PrimitiveGrid::occupied_cells`]; `None` for
    /// a primitive without any: not marched), and a sample in a cell without density is not
    /// taken. [`Marcher::plain`] marches the whole box `[−1, 1]³` and samples every cell. Both
    /// give the same march: the samples skipped are ones of zero density, which change no sum.
    extent: Vec<Option<(Vec3, Vec3)>>,
    /// Per primitive `words` words of cell bits (empty for [`Marcher::plain`]).
    cells: Vec<u64>,
    words: usize,
}

impl<'g> Marcher<'g> {
    pub fn new(grid: &'g PrimitiveGrid) -> Marcher<'g> {
        let words = (grid.s() - 1).pow(3).div_ceil(64);
        let mut cells = vec![0u64; grid.len() * words];
        let extent =
            cells.par_chunks_mut(words.max(1)).enumerate().map(|(k, bits)| grid.occupied_cells(k, bits)).collect();
        Marcher::with(grid, extent, cells, words)
    }

    /// The reference twin of [`Marcher::new`]: every box marched whole, every cell sampled.
    pub fn plain(grid: &'g PrimitiveGrid) -> Marcher<'g> {
        Marcher::with(grid, vec![Some((Vec3::NEG_ONE, Vec3::ONE)); grid.len()], Vec::new(), 0)
    }

    fn with(grid: &'g PrimitiveGrid, extent: Vec<Option<(Vec3, Vec3)>>, cells: Vec<u64>, words: usize) -> Marcher<'g> {
        Marcher { grid, bvh: std::sync::OnceLock::new(), extent, cells, words }
    }

    /// The box BVH over the primitives' world boxes (built once, on first use).
    fn bvh(&self) -> &BoxBvh {
        self.bvh.get_or_init(|| {
            let boxes: Vec<_> = self.grid.primitives.iter().map(|p| p.aabb()).collect();
            BoxBvh::build(&boxes)
        })
    }

    /// The local box of primitive `k` that a ray is marched over (`None`: not marched).
    pub fn extent(&self, k: usize) -> Option<(Vec3, Vec3)> {
        self.extent[k]
    }

    /// Whether a sample of primitive `k` in cell `(ix, iy, iz)` may have density (always, for
    /// [`Marcher::plain`]).
    #[inline]
    fn may_have_density(&self, k: u32, (ix, iy, iz): (usize, usize, usize)) -> bool {
        if self.cells.is_empty() {
            return true;
        }
        let s = self.grid.s();
        let c = (iz * (s - 1) + iy) * (s - 1) + ix;
        self.cells[k as usize * self.words + c / 64] >> (c % 64) & 1 == 1
    }

    /// Marches `ray` over `[t_min, t_max]`, calling `visit` at every sample inside a box; returns
    /// the final accumulated opacity A.
    pub fn march(&self, ray: &Ray, t_min: f32, t_max: f32, scratch: &mut Scratch, visit: impl FnMut(&Step)) -> f32 {
        self.march_to(ray, t_min, t_max, TERMINATE, scratch, visit)
    }

    /// [`Marcher::march`] stopping once A reaches `terminate` (never when above 1: every sample
    /// inside a box is visited, the saturated ones with `a_before = 1`).
    pub fn march_to(
        &self,
        ray: &Ray,
        t_min: f32,
        t_max: f32,
        terminate: f32,
        scratch: &mut Scratch,
        visit: impl FnMut(&Step),
    ) -> f32 {
        let grid = self.grid;
        let dt = grid.step;
        scratch.segments.clear();
        let segments = &mut scratch.segments;
        let extent = &self.extent;
        self.bvh().for_each_hit(ray.origin, ray.dir, t_min, t_max, |k| {
            let local = local_ray(&grid.primitives[k as usize], ray);
            segments.extend(segment(k, local, extent[k as usize], t_min, t_max, dt));
        });
        self.march_segments(t_min, t_max, terminate, scratch, visit)
    }

    /// [`Marcher::march`] over the boxes of `candidates` only, each with its local ray
    /// `(o, d)` (as [`local_ray`] gives it), instead of the boxes the BVH finds: the same march
    /// whenever `candidates` holds every box the ray crosses (boxes it misses are dropped by the
    /// exact box test), whatever their order.
    pub fn march_candidates(
        &self,
        candidates: impl Iterator<Item = (u32, Vec3, Vec3)>,
        t_min: f32,
        t_max: f32,
        scratch: &mut Scratch,
        visit: impl FnMut(&Step),
    ) -> f32 {
        let dt = self.grid.step;
        scratch.segments.clear();
        for (k, o, d) in candidates {
            scratch.segments.extend(segment(k, (o, d), self.extent[k as usize], t_min, t_max, dt));
        }
        self.march_segments(t_min, t_max, TERMINATE, scratch, visit)
    }

    /// [`Marcher::march_candidates`] over candidates that come nearest first: `(k, bound)` with
    /// `bound` a lower bound of where the ray can enter box `k` (its segment's `t0`), not
    /// decreasing along the list, and `local(k)` box `k`'s local ray. A box is tested only once
    /// the march reaches its bound, so the boxes behind the point where the ray turns opaque
    /// are never tested, nor sorted, nor marched. The same march (the same steps, each with the
    /// same samples: the boxes entered by every lattice sample are the same, and a step's samples
    /// are ordered by primitive either way) whenever the bounds hold; `march_candidates` is its
    /// reference.
    pub fn march_nearest_first<I: Iterator<Item = (u32, f32)>>(
        &self,
        candidates: I,
        local: impl Fn(u32) -> (Vec3, Vec3),
        t_min: f32,
        t_max: f32,
        scratch: &mut Scratch,
        mut visit: impl FnMut(&Step),
    ) -> f32 {
        let dt = self.grid.step;
        let Scratch { segments: pending, live, samples, .. } = scratch;
        pending.clear();
        live.clear();
        let candidates = candidates.peekable();
        let extent = &self.extent;
        let mut boxes = NearestFirst { candidates, local, extent, t_min, t_max, dt, pending, head: 0 };
        let lattice = |t: f32| (t.max(t_min) / dt).ceil() as i64;
        boxes.earliest();
        let Some(first) = boxes.first() else { return 0.0 };
        let mut k = lattice(first.t0);
        let mut acc = 0.0f32;
        loop {
            let t = k as f32 * dt;
            if t > t_max {
                break;
            }
            boxes.take(t);
            while let Some(p) = boxes.enter(t) {
                live.push(p);
            }
            live.retain(|p| p.t1 >= t);
            if live.is_empty() {
                boxes.earliest();
                let Some(first) = boxes.first() else { break };
                k = lattice(first.t0).max(k + 1);
                continue;
            }
            self.samples_at(live.iter(), t, samples);
            if self.composite(samples, &mut acc, TERMINATE, &mut visit) {
                break;
            }
            k += 1;
        }
        acc
    }

    /// The samples at `t` of the segments in `segments` that have density there (with
    /// [`Marcher::plain`]: of every segment whose box holds `t`), by ascending primitive.
    #[inline]
    fn samples_at<'s>(&self, segments: impl Iterator<Item = &'s Segment>, t: f32, samples: &mut Vec<PrimSample>) {
        let grid = self.grid;
        samples.clear();
        for sg in segments {
            // As `sample_primitive`, with the cell found once for the test and the sample.
            let y = sg.o + sg.d * t;
            if y.abs().max_element() >= 1.0 {
                continue;
            }
            let (c, f) = cell(y, grid.s());
            if self.may_have_density(sg.k, c) {
                let s = sample_in(grid, sg.k, y, c, f);
                // A sample of zero density adds nothing: [`Marcher::new`] leaves it out.
                if s.alpha > 0.0 || self.cells.is_empty() {
                    samples.push(s);
                }
            }
        }
        samples.sort_unstable_by_key(|s| s.k);
    }

    /// Composites one step's `samples` (if any) onto the accumulated opacity `acc`, calling
    /// `visit`; whether the march is done (`acc` reached `terminate`).
    #[inline]
    fn composite(&self, samples: &[PrimSample], acc: &mut f32, terminate: f32, visit: &mut impl FnMut(&Step)) -> bool {
        if samples.is_empty() {
            return false;
        }
        let alpha: f32 = samples.iter().map(|s| s.alpha).sum();
        let next_acc = (*acc + alpha * self.grid.step).min(1.0);
        visit(&Step { samples, alpha, a_before: *acc, contrib: next_acc - *acc });
        *acc = next_acc;
        *acc >= terminate
    }

    /// The march over the segments in `scratch.segments`.
    fn march_segments(
        &self,
        t_min: f32,
        t_max: f32,
        terminate: f32,
        scratch: &mut Scratch,
        mut visit: impl FnMut(&Step),
    ) -> f32 {
        let grid = self.grid;
        let dt = grid.step;
        let Scratch { segments, active, samples, .. } = scratch;
        if segments.is_empty() {
            return 0.0;
        }
        // By entry, ties by primitive: the march does not depend on the order segments were found in.
        segments.sort_unstable_by_key(entry_key);
        active.clear();
        let lattice = |t: f32| (t.max(t_min) / dt).ceil() as i64;
        let mut next = 0usize;
        let mut k = lattice(segments[0].t0);
        let mut acc = 0.0f32;
        loop {
            let t = k as f32 * dt;
            if t > t_max {
                break;
            }
            while next < segments.len() && segments[next].t0 <= t {
                active.push(next);
                next += 1;
            }
            active.retain(|&i| segments[i].t1 >= t);
            if active.is_empty() {
                if next >= segments.len() {
                    break;
                }
                k = lattice(segments[next].t0).max(k + 1);
                continue;
            }
            self.samples_at(active.iter().map(|&i| &segments[i]), t, samples);
            if self.composite(samples, &mut acc, terminate, &mut visit) {
                break;
            }
            k += 1;
        }
        acc
    }
}
