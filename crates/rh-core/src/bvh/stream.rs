//! Any-hit tests of many rays at once through a [`TriangleBvh`]: a ray stream (Barringer and
//! Akenine-Möller, "Dynamic ray stream traversal", SIGGRAPH 2014).
//!
//! The tree is walked once, depth first, with the list of rays whose path crosses the current
//! box. At an interior node the list is filtered against its grandchildren's boxes (a child that
//! is a leaf stands for itself: up to four boxes) in one pass into up to four new lists (copies
//! of the rays, every column contiguous), and a leaf tests its triangles against every ray of its
//! list. The binary tree is thus walked as a four-wide one: half the passes over the rays and the
//! copies of a binary walk. A ray meets the boxes its own traversal would and the grandchildren of
//! the boxes it misses (inside them, so it misses those too, up to rounding; a grandchild's normal
//! cone may keep a ray its parent's culled, whose triangles the leaves then skip as seen from
//! behind), but the cost of visiting a node (loads, loop control, mispredicted branches) is paid
//! once per node and list instead of once per node and ray, and the filter is a straight loop
//! over contiguous columns: eight rays per step with AVX2 where the CPU has it (a left-packing
//! permutation writes the kept rays, and a box that keeps none of the eight writes nothing), the
//! same arithmetic one ray at a time elsewhere; the leaves' triangle tests likewise. Both give
//! the same bits (same operations in the same order, no fused multiply-adds; a test compares
//! them). Rays found occluded in one sibling's subtree leave the later siblings' lists before
//! those are walked, by a compaction that gathers the rays' flags and packs the rest, eight or
//! sixteen per step (a test holds it to the one-ray loop).
//!
//! On a tree declared closed ([`TriangleBvh::set_closed`]) a child whose normal cone faces away
//! from a ray leaves it out of its list, and a triangle seen from behind is not tested.

use std::ops::Range;

use glam::Vec3;

use super::{NO_CONE, Node, TriangleBvh};

/// Rays per AVX2 step.
const LANES: usize = 8;

/// Every list has this much slack after it for whole-vector loads and stores (the widest step:
/// sixteen rays with AVX-512).
const SLACK: usize = 16;

/// The most nodes a list is filtered against in one pass.
const WIDTH: usize = 4;

/// Columns of a ray: origin, inverse direction, direction.
const COLUMNS: usize = 9;

/// The stacked ray lists: per column one array, and the rays' indices. Entries past `top` are
/// scratch.
struct Lists {
    f: [Vec<f32>; COLUMNS],
    id: Vec<u32>,
    top: usize,
    /// Rays found occluded so far.
    hits: usize,
}

impl Lists {
    /// Room for `n` entries (and a vector's slack) from `top`.
    fn ensure(&mut self, n: usize) {
        let need = self.top + n + 2 * SLACK;
        if self.id.len() < need {
            let cap = need.max(2 * self.id.len());
            self.f.iter_mut().for_each(|c| c.resize(cap, 0.0));
            self.id.resize(cap, 0);
        }
    }
}

/// What a child's filter tests: its box, its normal cone's axis and the cone's cull bound
/// (`NO_CONE` when nothing may be culled).
#[derive(Clone, Copy)]
struct Filter {
    min: Vec3,
    max: Vec3,
    axis: Vec3,
    cull: f32,
}

/// Which filter loop runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Path {
    /// One ray at a time.
    Scalar,
    /// Eight rays per step (x86-64 with AVX2 only).
    Avx2,
    /// Sixteen rays per filter step (x86-64 with AVX-512F and AVX2 only); the leaves as `Avx2`.
    Avx512,
}

impl Path {
    /// Whether this CPU runs the path.
    pub(super) fn available(self) -> bool {
        match self {
            Path::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            Path::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Path::Avx512 => {
                std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("avx512f")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The fastest path this CPU runs.
    pub(super) fn best() -> Path {
        [Path::Avx512, Path::Avx2].into_iter().find(|p| p.available()).unwrap_or(Path::Scalar)
    }
}

#[inline(always)]
fn fmax(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

#[inline(always)]
fn fmin(a: f32, b: f32) -> f32 {
    if a < b { a } else { b }
}

impl TriangleBvh {
    /// Any-hit test of many rays `origins[i] + t·dirs[i]` (unit directions), `0 < t < ∞`:
    /// `occluded[i]` is set for each ray that hits a triangle (flags already set stay set and
    /// those rays are not traced). Equal to [`TriangleBvh::occluded`] per ray up to rounding on
    /// an open tree; on a closed one, to what it would be without the triangles facing away from
    /// the ray, which changes nothing for rays from outside the closed surfaces. See the
    /// module's doc for how.
    pub fn occluded_rays(&self, origins: &[Vec3], dirs: &[Vec3], occluded: &mut [bool]) {
        self.occluded_rays_on(Path::best(), origins, dirs, None, occluded);
    }

    /// [`TriangleBvh::occluded_rays`] for segments: ray `i` counts a hit only at
    /// `0 < t < t_max[i]` (shadow rays toward a point light). Equal to
    /// [`TriangleBvh::occluded`] with `t_min = 0` and the same `t_max` per ray up to rounding on
    /// an open tree. The boxes are tested as for whole rays (a segment's list may hold a few
    /// rays that end before the box); the bound is applied to the leaves' hits, which are few.
    pub fn occluded_segments(&self, origins: &[Vec3], dirs: &[Vec3], t_max: &[f32], occluded: &mut [bool]) {
        assert!(t_max.len() == origins.len(), "one bound per origin");
        self.occluded_rays_on(Path::best(), origins, dirs, Some(t_max), occluded);
    }

    pub(super) fn occluded_rays_on(
        &self,
        path: Path,
        origins: &[Vec3],
        dirs: &[Vec3],
        t_max: Option<&[f32]>,
        occluded: &mut [bool],
    ) {
        assert!(origins.len() == dirs.len() && dirs.len() == occluded.len(), "one direction and flag per origin");
        if self.nodes.is_empty() || origins.is_empty() {
            return;
        }
        let path = if path.available() { path } else { Path::Scalar };
        // The lists' memory is kept per thread from call to call: growing fresh columns (page
        // faults, zeroing) would cost more than the traversal.
        thread_local! {
            static LISTS: std::cell::RefCell<Lists> =
                std::cell::RefCell::new(Lists { f: Default::default(), id: Vec::new(), top: 0, hits: 0 });
        }
        LISTS.with_borrow_mut(|s| self.trace_stream(path, origins, dirs, t_max, occluded, s));
    }

    fn trace_stream(
        &self,
        path: Path,
        origins: &[Vec3],
        dirs: &[Vec3],
        t_max: Option<&[f32]>,
        occluded: &mut [bool],
        s: &mut Lists,
    ) {
        let n = origins.len();
        (s.top, s.hits) = (0, 0);
        s.ensure(2 * n);
        for (i, (o, d)) in origins.iter().zip(dirs).enumerate() {
            // A zero direction component gives a huge finite inverse instead of ∞, so no box
            // test computes 0·∞ and the compare-and-select min/max never see a NaN.
            let inv = (Vec3::ONE / *d).clamp(Vec3::splat(-1e30), Vec3::splat(1e30));
            for (c, v) in [o.x, o.y, o.z, inv.x, inv.y, inv.z, d.x, d.y, d.z].into_iter().enumerate() {
                s.f[c][i] = v;
            }
            s.id[i] = i as u32;
        }
        s.top = n;
        let mut occ: Vec<u32> = occluded.iter().map(|&o| o as u32).collect();
        // The root's box is not tested: the walk tests its grandchildren's, which lie inside it.
        let alive = if occ.contains(&1) { compact(path, 0..n, s, &occ) } else { 0..n };
        if !alive.is_empty() {
            self.walk(path, 0, alive, t_max, s, &mut occ);
        }
        for (o, &w) in occluded.iter_mut().zip(&occ) {
            *o = w != 0;
        }
    }

    fn filter_of(&self, k: usize) -> Filter {
        let Node { min, max, .. } = self.nodes[k];
        let cone = &self.cones[k];
        Filter { min, max, axis: cone.axis, cull: if self.closed { cone.sin } else { NO_CONE } }
    }

    /// Filters list `list` against `nodes` (one to [`WIDTH`]): for each node, the rays that cross
    /// its box and may meet one of its triangles from the front (`axis·d ≤ cull`), written from
    /// `s.top` one after the other (room for the whole list and a vector's slack each); returns
    /// the ranges (empty past `nodes.len()`) and raises `top` past them.
    fn filter(&self, path: Path, nodes: &[usize], list: Range<usize>, s: &mut Lists) -> [Range<usize>; WIDTH] {
        let (len, n) = (list.len(), nodes.len());
        debug_assert!((1..=WIDTH).contains(&n));
        s.ensure(n * (len + SLACK));
        let (top, stride) = (s.top, len + SLACK);
        let mut fs = [self.filter_of(nodes[0]); WIDTH];
        for (f, &k) in fs.iter_mut().zip(nodes).skip(1) {
            *f = self.filter_of(k);
        }
        let kept = match path {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Path::Avx2` is only used where the CPU has AVX2 (`occluded_rays_on`), and
            // `ensure` made the columns long enough for the reads and writes it does.
            Path::Avx2 => unsafe { avx2::filter(&fs[..n], list, top, stride, s) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above, for AVX-512F.
            Path::Avx512 => unsafe { avx512::filter(&fs[..n], list, top, stride, s) },
            _ => filter_scalar(&fs[..n], list, top, stride, s),
        };
        s.top = top + n * stride;
        std::array::from_fn(|j| if j < n { top + j * stride..top + j * stride + kept[j] } else { 0..0 })
    }

    /// Traces the rays of list `list` through the subtree of node `k` (hits only below
    /// `t_max[id]` where bounds are given). The rays have passed `k`'s filter, or `k` is the
    /// root, whose box is not tested: a ray that misses it misses every box below.
    fn walk(&self, path: Path, k: usize, list: Range<usize>, t_max: Option<&[f32]>, s: &mut Lists, occ: &mut [u32]) {
        let n = self.nodes[k];
        if n.count > 0 {
            let first = n.offset as usize;
            for tri in &self.tris[first..first + n.count as usize] {
                let (v0, e1, e2) = (tri.v0, tri.e1, tri.e2);
                #[cfg(target_arch = "x86_64")]
                if path != Path::Scalar {
                    // SAFETY: the CPU has AVX2 (`occluded_rays_on`), and every list has a vector's
                    // slack after it inside the columns (`filter` and `ensure`).
                    unsafe { avx2::leaf((v0, e1, e2), self.closed, list.clone(), t_max, s, occ) };
                    continue;
                }
                for i in list.clone() {
                    let f = |c: usize| s.f[c][i];
                    let d = Vec3::new(f(6), f(7), f(8));
                    // Möller–Trumbore as in the per-ray test; det = −d·(e1 × e2) is negative for
                    // a triangle seen from behind, skipped on a closed tree.
                    let p = d.cross(e2);
                    let det = e1.dot(p);
                    let inv = 1.0 / det;
                    let o = Vec3::new(f(0), f(1), f(2)) - v0;
                    let b1 = o.dot(p) * inv;
                    let q = o.cross(e1);
                    let b2 = d.dot(q) * inv;
                    let t = e2.dot(q) * inv;
                    let front = if self.closed { det > 0.0 } else { det != 0.0 };
                    let id = s.id[i] as usize;
                    let end = t_max.map_or(f32::INFINITY, |b| b[id]);
                    let hit = front
                        & det.is_finite()
                        & (0.0..=1.0).contains(&b1)
                        & (b2 >= 0.0)
                        & (b1 + b2 <= 1.0)
                        & (t > 0.0)
                        & (t < end);
                    s.hits += (hit & (occ[id] == 0)) as usize;
                    occ[id] |= hit as u32;
                }
            }
            return;
        }
        let top = s.top;
        // The list is filtered against the node's grandchildren at once (a child that is a
        // leaf stands for itself): one pass over the rays instead of two, and half the copies.
        let mut nodes = [0usize; WIDTH];
        let mut m = 0;
        for c in [k + 1, n.offset as usize] {
            let child = self.nodes[c];
            if child.count == 0 {
                nodes[m..m + 2].copy_from_slice(&[c + 1, child.offset as usize]);
                m += 2;
            } else {
                nodes[m] = c;
                m += 1;
            }
        }
        // Every ray of `list` is unoccluded here: the list was just filtered, or compacted below.
        let lists = self.filter(path, &nodes[..m], list, s);
        let hits = s.hits;
        for (&node, sub) in nodes[..m].iter().zip(lists) {
            // Rays an earlier subtree retired leave the later lists.
            let sub = if s.hits != hits { compact(path, sub, s, occ) } else { sub };
            if !sub.is_empty() {
                self.walk(path, node, sub, t_max, s, occ);
            }
        }
        s.top = top;
    }
}

/// Drops the occluded rays from list `list`, in place; returns what is left of it.
fn compact(path: Path, list: Range<usize>, s: &mut Lists, occ: &[u32]) -> Range<usize> {
    match path {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has AVX2 or AVX-512F as the path says (`occluded_rays_on`), every list
        // has a vector's slack after it inside the columns (`filter` and `ensure`), and every id
        // of the list indexes `occ` (one flag per ray of the stream).
        Path::Avx2 => unsafe { avx2::compact(list, s, occ) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Path::Avx512 => unsafe { avx512::compact(list, s, occ) },
        _ => compact_scalar(list, s, occ),
    }
}

/// [`compact`] one ray at a time.
fn compact_scalar(list: Range<usize>, s: &mut Lists, occ: &[u32]) -> Range<usize> {
    let mut k = list.start;
    for i in list.clone() {
        let id = s.id[i];
        for c in 0..COLUMNS {
            s.f[c][k] = s.f[c][i];
        }
        s.id[k] = id;
        k += (occ[id as usize] == 0) as usize;
    }
    list.start..k
}

/// Whether the ray with columns `r` passes filter `f`.
#[inline(always)]
fn keeps(f: &Filter, r: &[f32; COLUMNS]) -> bool {
    let [x, y, z, ix, iy, iz, dx, dy, dz] = *r;
    // Slab test: the entry and exit distances of the box's three slabs.
    let (ax, bx) = ((f.min.x - x) * ix, (f.max.x - x) * ix);
    let (ay, by) = ((f.min.y - y) * iy, (f.max.y - y) * iy);
    let (az, bz) = ((f.min.z - z) * iz, (f.max.z - z) * iz);
    let t0 = fmax(fmax(fmin(ax, bx), fmin(ay, by)), fmax(fmin(az, bz), 0.0));
    let t1 = fmin(fmin(fmax(ax, bx), fmax(ay, by)), fmax(az, bz));
    (t0 <= t1) & (f.axis.x * dx + f.axis.y * dy + f.axis.z * dz <= f.cull)
}

/// The plain filter: one ray at a time, written to `top + j·stride` for filter `j`; returns how
/// many rays each kept.
fn filter_scalar(fs: &[Filter], list: Range<usize>, top: usize, stride: usize, s: &mut Lists) -> [usize; WIDTH] {
    let mut kept = [0usize; WIDTH];
    for i in list {
        let r: [f32; COLUMNS] = std::array::from_fn(|c| s.f[c][i]);
        let id = s.id[i];
        for (j, f) in fs.iter().enumerate() {
            // Branchless compaction: always write, advance only for a kept ray.
            let at = top + j * stride + kept[j];
            for (c, v) in r.into_iter().enumerate() {
                s.f[c][at] = v;
            }
            s.id[at] = id;
            kept[j] += keeps(f, &r) as usize;
        }
    }
    kept
}

/// The vector filters' test of `keeps`, written once for both widths from the width's
/// intrinsics: the slab test's entry and exit distances `(t0, t1)` and the cone's `axis·d`, the
/// same operations in the same order as the one-ray test.
#[cfg(target_arch = "x86_64")]
macro_rules! slab_and_cone {
    ($f:expr, $r:expr, $set1:ident, $zero:ident, $sub:ident, $mul:ident, $add:ident, $min:ident, $max:ident) => {{
        let (f, r) = ($f, $r);
        let slab = |lo: f32, hi: f32, o, inv| {
            let a = $mul($sub($set1(lo), o), inv);
            let b = $mul($sub($set1(hi), o), inv);
            ($min(a, b), $max(a, b))
        };
        let (nx, fx) = slab(f.min.x, f.max.x, r[0], r[3]);
        let (ny, fy) = slab(f.min.y, f.max.y, r[1], r[4]);
        let (nz, fz) = slab(f.min.z, f.max.z, r[2], r[5]);
        let t0 = $max($max(nx, ny), $max(nz, $zero()));
        let t1 = $min($min(fx, fy), fz);
        let dot = $add($add($mul($set1(f.axis.x), r[6]), $mul($set1(f.axis.y), r[7])), $mul($set1(f.axis.z), r[8]));
        (t0, t1, dot)
    }};
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;
    use std::ops::Range;

    use glam::Vec3;

    use super::{COLUMNS, Filter, LANES, Lists, WIDTH};

    /// For each 8-bit mask, the lane permutation that moves the set lanes to the front in order.
    static LEFT_PACK: [[u32; LANES]; 256] = {
        let mut t = [[0u32; LANES]; 256];
        let mut m = 0;
        while m < 256 {
            let (mut k, mut lane) = (0, 0);
            while lane < LANES {
                if m >> lane & 1 == 1 {
                    t[m][k] = lane as u32;
                    k += 1;
                }
                lane += 1;
            }
            m += 1;
        }
        t
    };

    /// The lanes of `r` that pass `f`, as a mask vector (same operations as `super::keeps`).
    #[target_feature(enable = "avx2")]
    fn keeps(f: &Filter, r: &[__m256; COLUMNS]) -> __m256 {
        // _mm256_min_ps(a, b) is `a < b ? a : b`, as `fmin`; likewise max.
        let (t0, t1, dot) = slab_and_cone!(
            f,
            r,
            _mm256_set1_ps,
            _mm256_setzero_ps,
            _mm256_sub_ps,
            _mm256_mul_ps,
            _mm256_add_ps,
            _mm256_min_ps,
            _mm256_max_ps
        );
        _mm256_and_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(t0, t1), _mm256_cmp_ps::<_CMP_LE_OQ>(dot, _mm256_set1_ps(f.cull)))
    }

    /// The leaf test of `TriangleBvh::walk` for one triangle `(v0, e1, e2)` against every ray of `list`, eight
    /// per step: the same Möller–Trumbore operations in the same order (glam's `cross` and `dot`
    /// written out), so the same bits. With bounds, a lane's hit counts only below its ray's
    /// `t_max` (checked one hit at a time: hits are rare next to tests).
    ///
    /// # Safety
    /// The CPU must have AVX2, and the columns and ids of `s` must be readable for a whole vector
    /// past `list.end`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn leaf(
        (v0, e1, e2): (Vec3, Vec3, Vec3),
        closed: bool,
        list: Range<usize>,
        t_max: Option<&[f32]>,
        s: &mut Lists,
        occ: &mut [u32],
    ) {
        let sp = _mm256_set1_ps;
        let (mul, sub, add) = (_mm256_mul_ps, _mm256_sub_ps, _mm256_add_ps);
        let (e1x, e1y, e1z, e2x, e2y, e2z) = (sp(e1.x), sp(e1.y), sp(e1.z), sp(e2.x), sp(e2.y), sp(e2.z));
        let zero = _mm256_setzero_ps();
        let lane_index = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let mut i = list.start;
        while i < list.end {
            let rest = (list.end - i).min(LANES) as i32;
            let tail = _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(rest), lane_index));
            // SAFETY: lanes i..i + 8 are inside the columns (the caller's contract); lanes past
            // the list are masked out before any use of their ids.
            let (ox, oy, oz, dx, dy, dz) = unsafe {
                let c = |k: usize| _mm256_loadu_ps(s.f[k].as_ptr().add(i));
                (c(0), c(1), c(2), c(6), c(7), c(8))
            };
            // p = d × e2
            let (px, py, pz) =
                (sub(mul(dy, e2z), mul(e2y, dz)), sub(mul(dz, e2x), mul(e2z, dx)), sub(mul(dx, e2y), mul(e2x, dy)));
            let det = add(add(mul(e1x, px), mul(e1y, py)), mul(e1z, pz));
            let inv = _mm256_div_ps(sp(1.0), det);
            let (sx, sy, sz) = (sub(ox, sp(v0.x)), sub(oy, sp(v0.y)), sub(oz, sp(v0.z)));
            let b1 = mul(add(add(mul(sx, px), mul(sy, py)), mul(sz, pz)), inv);
            // q = s × e1
            let (qx, qy, qz) =
                (sub(mul(sy, e1z), mul(e1y, sz)), sub(mul(sz, e1x), mul(e1z, sx)), sub(mul(sx, e1y), mul(e1x, sy)));
            let b2 = mul(add(add(mul(dx, qx), mul(dy, qy)), mul(dz, qz)), inv);
            let t = mul(add(add(mul(e2x, qx), mul(e2y, qy)), mul(e2z, qz)), inv);
            let inf = sp(f32::INFINITY);
            let abs_det = _mm256_andnot_ps(sp(-0.0), det);
            let front =
                if closed { _mm256_cmp_ps::<_CMP_GT_OQ>(det, zero) } else { _mm256_cmp_ps::<_CMP_NEQ_OQ>(det, zero) };
            let tests = [
                front,
                _mm256_cmp_ps::<_CMP_LT_OQ>(abs_det, inf),
                _mm256_cmp_ps::<_CMP_GE_OQ>(b1, zero),
                _mm256_cmp_ps::<_CMP_LE_OQ>(b1, sp(1.0)),
                _mm256_cmp_ps::<_CMP_GE_OQ>(b2, zero),
                _mm256_cmp_ps::<_CMP_LE_OQ>(add(b1, b2), sp(1.0)),
                _mm256_cmp_ps::<_CMP_GT_OQ>(t, zero),
                _mm256_cmp_ps::<_CMP_LT_OQ>(t, inf),
            ];
            let mut hit = tail;
            for test in tests {
                hit = _mm256_and_ps(hit, test);
            }
            let mut m = _mm256_movemask_ps(hit) as u32;
            let mut ts = [0.0f32; LANES];
            if m != 0 && t_max.is_some() {
                // SAFETY: `ts` holds a whole vector.
                unsafe { _mm256_storeu_ps(ts.as_mut_ptr(), t) };
            }
            while m != 0 {
                let lane = m.trailing_zeros() as usize;
                let id = s.id[i + lane] as usize;
                m &= m - 1;
                if t_max.is_some_and(|b| ts[lane] >= b[id]) {
                    continue;
                }
                s.hits += (occ[id] == 0) as usize;
                occ[id] = 1;
            }
            i += LANES;
        }
    }

    /// `super::compact_scalar`, eight rays per step: the flags gathered by id, the kept rays
    /// moved to the front with the left-packing permutation. A step's whole-vector stores at
    /// `k ≤ i` reach at most the lanes it has just loaded, so the compaction may run in place.
    ///
    /// # Safety
    /// The CPU must have AVX2, the columns and ids of `s` must be readable and writable for a
    /// whole vector past `list.end`, and every id of the list must index `occ`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn compact(list: Range<usize>, s: &mut Lists, occ: &[u32]) -> Range<usize> {
        let cols: [*mut f32; COLUMNS] = std::array::from_fn(|c| s.f[c].as_mut_ptr());
        let ids = s.id.as_mut_ptr();
        let lane_index = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let (mut i, mut k) = (list.start, list.start);
        while i < list.end {
            let rest = (list.end - i).min(LANES) as i32;
            let tail = _mm256_cmpgt_epi32(_mm256_set1_epi32(rest), lane_index);
            // SAFETY: lanes i..i + 8 are inside the columns (the caller's contract); the gather
            // reads `occ` only for the lanes of the list (`tail`), whose ids index it; the stores
            // at k ≤ i stay below i + 8.
            unsafe {
                let id = _mm256_loadu_si256(ids.add(i) as *const __m256i);
                let flags =
                    _mm256_mask_i32gather_epi32::<4>(_mm256_set1_epi32(1), occ.as_ptr() as *const i32, id, tail);
                let keep = _mm256_cmpeq_epi32(flags, _mm256_setzero_si256());
                let m = _mm256_movemask_ps(_mm256_castsi256_ps(keep)) as usize;
                let perm = _mm256_loadu_si256(LEFT_PACK[m].as_ptr() as *const __m256i);
                let r: [__m256; COLUMNS] = std::array::from_fn(|c| _mm256_loadu_ps(cols[c].add(i)));
                for c in 0..COLUMNS {
                    _mm256_storeu_ps(cols[c].add(k), _mm256_permutevar8x32_ps(r[c], perm));
                }
                _mm256_storeu_si256(ids.add(k) as *mut __m256i, _mm256_permutevar8x32_epi32(id, perm));
                k += m.count_ones() as usize;
            }
            i += LANES;
        }
        list.start..k
    }

    /// `super::filter_scalar`, eight rays per step.
    ///
    /// # Safety
    /// The CPU must have AVX2, and every column of `s` must hold `top + fs.len()·stride` entries,
    /// with `list.end + LANES ≤ top` or the columns long enough past `list.end` for a vector read,
    /// and `stride ≥ list.len() + LANES`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn filter(
        fs: &[Filter],
        list: Range<usize>,
        top: usize,
        stride: usize,
        s: &mut Lists,
    ) -> [usize; WIDTH] {
        let mut kept = [0usize; WIDTH];
        let cols: [*mut f32; COLUMNS] = std::array::from_fn(|c| s.f[c].as_mut_ptr());
        let ids = s.id.as_mut_ptr();
        let lane_index = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let mut i = list.start;
        while i < list.end {
            let rest = (list.end - i).min(LANES) as i32;
            let tail = _mm256_cmpgt_epi32(_mm256_set1_epi32(rest), lane_index);
            // SAFETY (all pointer use below): reads of lanes i..i + 8 stay inside the columns
            // (the caller's contract); lanes past the list are masked out of the kept mask, and
            // the writes at `top + j·stride + kept[j]` stay below `top + (j + 1)·stride`
            // because at most `list.len()` rays are kept per filter.
            unsafe {
                let r: [__m256; COLUMNS] = std::array::from_fn(|c| _mm256_loadu_ps(cols[c].add(i)));
                let id = _mm256_loadu_si256(ids.add(i) as *const __m256i);
                let alive = _mm256_castsi256_ps(tail);
                for (j, f) in fs.iter().enumerate() {
                    let m = _mm256_movemask_ps(_mm256_and_ps(alive, keeps(f, &r))) as usize;
                    if m == 0 {
                        // Nothing to write: most rays miss most of a node's children.
                        continue;
                    }
                    let perm = _mm256_loadu_si256(LEFT_PACK[m].as_ptr() as *const __m256i);
                    let at = top + j * stride + kept[j];
                    for c in 0..COLUMNS {
                        _mm256_storeu_ps(cols[c].add(at), _mm256_permutevar8x32_ps(r[c], perm));
                    }
                    _mm256_storeu_si256(ids.add(at) as *mut __m256i, _mm256_permutevar8x32_epi32(id, perm));
                    kept[j] += m.count_ones() as usize;
                }
            }
            i += LANES;
        }
        kept
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;
    use std::ops::Range;

    use super::{COLUMNS, Filter, Lists, WIDTH};

    /// Rays per step.
    const LANES: usize = 16;

    /// The lanes of `r` that pass `f`, as a mask (same operations as `super::keeps`;
    /// `_mm512_min_ps(a, b)` is `a < b ? a : b`, as `fmin`, likewise max).
    #[target_feature(enable = "avx512f")]
    fn keeps(f: &Filter, r: &[__m512; COLUMNS]) -> __mmask16 {
        let (t0, t1, dot) = slab_and_cone!(
            f,
            r,
            _mm512_set1_ps,
            _mm512_setzero_ps,
            _mm512_sub_ps,
            _mm512_mul_ps,
            _mm512_add_ps,
            _mm512_min_ps,
            _mm512_max_ps
        );
        _mm512_cmp_ps_mask::<_CMP_LE_OQ>(t0, t1) & _mm512_cmp_ps_mask::<_CMP_LE_OQ>(dot, _mm512_set1_ps(f.cull))
    }

    /// `super::compact_scalar`, sixteen rays per step (as the AVX2 loop, with the compress
    /// instruction).
    ///
    /// # Safety
    /// The CPU must have AVX-512F, the columns and ids of `s` must be readable and writable for
    /// a whole vector past `list.end`, and every id of the list must index `occ`.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn compact(list: Range<usize>, s: &mut Lists, occ: &[u32]) -> Range<usize> {
        let cols: [*mut f32; COLUMNS] = std::array::from_fn(|c| s.f[c].as_mut_ptr());
        let ids = s.id.as_mut_ptr();
        let (mut i, mut k) = (list.start, list.start);
        while i < list.end {
            let rest = (list.end - i).min(LANES);
            let alive: __mmask16 = if rest == LANES { 0xffff } else { (1u16 << rest) - 1 };
            // SAFETY: lanes i..i + 16 are inside the columns (the caller's contract); the gather
            // reads `occ` only for the lanes of the list (`alive`), whose ids index it; the
            // stores at k ≤ i stay below i + 16.
            unsafe {
                let id = _mm512_loadu_si512(ids.add(i) as *const __m512i);
                let flags =
                    _mm512_mask_i32gather_epi32::<4>(_mm512_set1_epi32(1), alive, id, occ.as_ptr() as *const i32);
                let m = _mm512_mask_cmpeq_epi32_mask(alive, flags, _mm512_setzero_si512());
                for col in cols {
                    let r = _mm512_loadu_ps(col.add(i));
                    _mm512_storeu_ps(col.add(k), _mm512_maskz_compress_ps(m, r));
                }
                _mm512_storeu_si512(ids.add(k) as *mut __m512i, _mm512_maskz_compress_epi32(m, id));
                k += m.count_ones() as usize;
            }
            i += LANES;
        }
        list.start..k
    }

    /// `super::filter_scalar`, sixteen rays per step; the kept rays are written with the
    /// compress instruction into a register and stored whole (a compressing store to memory is
    /// slow on some CPUs).
    ///
    /// # Safety
    /// The CPU must have AVX-512F, and every column of `s` must hold `top + fs.len()·stride`
    /// entries, with `list.end + LANES ≤ top` or the columns long enough past `list.end` for a
    /// vector read, and `stride ≥ list.len() + LANES`.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn filter(
        fs: &[Filter],
        list: Range<usize>,
        top: usize,
        stride: usize,
        s: &mut Lists,
    ) -> [usize; WIDTH] {
        let mut kept = [0usize; WIDTH];
        let cols: [*mut f32; COLUMNS] = std::array::from_fn(|c| s.f[c].as_mut_ptr());
        let ids = s.id.as_mut_ptr();
        let mut i = list.start;
        while i < list.end {
            let rest = (list.end - i).min(LANES);
            let alive: __mmask16 = if rest == LANES { 0xffff } else { (1u16 << rest) - 1 };
            // SAFETY (all pointer use below): reads of lanes i..i + 16 stay inside the columns
            // (the caller's contract); lanes past the list are masked out of the kept mask, and
            // the writes at `top + j·stride + kept[j]` stay below `top + (j + 1)·stride`
            // because at most `list.len()` rays are kept per filter.
            unsafe {
                let r: [__m512; COLUMNS] = std::array::from_fn(|c| _mm512_loadu_ps(cols[c].add(i)));
                let id = _mm512_loadu_si512(ids.add(i) as *const __m512i);
                for (j, f) in fs.iter().enumerate() {
                    let m = alive & keeps(f, &r);
                    if m == 0 {
                        continue;
                    }
                    let at = top + j * stride + kept[j];
                    for c in 0..COLUMNS {
                        _mm512_storeu_ps(cols[c].add(at), _mm512_maskz_compress_ps(m, r[c]));
                    }
                    _mm512_storeu_si512(ids.add(at) as *mut __m512i, _mm512_maskz_compress_epi32(m, id));
                    kept[j] += m.count_ones() as usize;
                }
            }
            i += LANES;
        }
        kept
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Ray, TriMesh};

    /// The vector filter keeps exactly the rays the scalar one keeps, on open and closed trees,
    /// for lists of every length modulo eight.
    #[test]
    fn vector_and_scalar_filters_give_the_same_bits() {
        let mut mesh = TriMesh::uv_sphere(Vec3::ZERO, 0.5, 16, 32);
        mesh.append(&TriMesh::uv_sphere(Vec3::new(0.6, 0.2, 0.0), 0.3, 12, 24));
        let mut bvh = TriangleBvh::new(&mesh);
        let mut x = 0x9e37_79b9u32;
        let mut f = move || {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x as f32 / u32::MAX as f32 * 2.0 - 1.0
        };
        let mut occluded = 0;
        for closed in [false, true] {
            bvh.set_closed(closed);
            for n in [1usize, 7, 8, 9, 15, 16, 17, 300, 1001] {
                let origins: Vec<Vec3> = (0..n).map(|_| Vec3::new(f(), f(), f()) * 1.2).collect();
                let dirs: Vec<Vec3> = (0..n).map(|_| Vec3::new(f(), f(), f()).normalize()).collect();
                let mut a = vec![false; n];
                bvh.occluded_rays_on(Path::Scalar, &origins, &dirs, None, &mut a);
                for path in [Path::Avx2, Path::Avx512].into_iter().filter(|p| p.available()) {
                    let mut b = vec![false; n];
                    bvh.occluded_rays_on(path, &origins, &dirs, None, &mut b);
                    assert_eq!(a, b, "{path:?}, closed {closed}, {n} rays");
                }
                if !closed {
                    // And the open tree answers what single rays answer (up to edge grazers).
                    let differ = (0..n)
                        .filter(|&i| a[i] != bvh.occluded(&Ray::new(origins[i], dirs[i]), 0.0, f32::INFINITY))
                        .count();
                    assert!(differ * 500 <= n, "{differ} of {n} rays differ");
                    occluded += a.iter().filter(|&&o| o).count();
                }
            }
        }
        assert!(occluded > 100, "only {occluded} rays occluded");
    }

    /// Every compaction path keeps exactly the unoccluded rays, in order, with their columns,
    /// for lists of every length modulo 16 and starting anywhere.
    #[test]
    fn compaction_paths_keep_what_the_scalar_loop_keeps() {
        let mut x = 0x1234_5677u32;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x
        };
        let rays = 200usize;
        for (start, len) in [(0usize, 0usize), (0, 1), (3, 15), (5, 16), (7, 17), (1, 100), (0, 200)] {
            let occ: Vec<u32> = (0..rays).map(|_| (next() % 3 == 0) as u32).collect();
            let mut base = Lists { f: Default::default(), id: Vec::new(), top: 0, hits: 0 };
            base.ensure(start + len + 2 * SLACK);
            for c in 0..COLUMNS {
                base.f[c].iter_mut().for_each(|v| *v = next() as f32);
            }
            base.id.iter_mut().for_each(|v| *v = next() % rays as u32);
            let mut want = Lists { f: base.f.clone(), id: base.id.clone(), top: 0, hits: 0 };
            let kept = compact_scalar(start..start + len, &mut want, &occ);
            assert_eq!(kept.len(), (start..start + len).filter(|&i| occ[base.id[i] as usize] == 0).count());
            for path in [Path::Avx2, Path::Avx512].into_iter().filter(|p| p.available()) {
                let mut got = Lists { f: base.f.clone(), id: base.id.clone(), top: 0, hits: 0 };
                assert_eq!(compact(path, start..start + len, &mut got, &occ), kept, "{path:?}");
                assert_eq!(got.id[kept.clone()], want.id[kept.clone()], "{path:?}");
                for c in 0..COLUMNS {
                    assert_eq!(got.f[c][kept.clone()], want.f[c][kept.clone()], "{path:?} column {c}");
                }
            }
        }
    }

    /// Segments: a hit counts only below each ray's bound, as in the per-ray test with the same
    /// `t_max`; every filter path agrees bit for bit.
    #[test]
    fn segments_answer_what_single_rays_answer() {
        let mut mesh = TriMesh::uv_sphere(Vec3::ZERO, 0.5, 16, 32);
        mesh.append(&TriMesh::uv_sphere(Vec3::new(0.6, 0.2, 0.0), 0.3, 12, 24));
        let bvh = TriangleBvh::new(&mesh);
        let mut x = 0x2545_f491u32;
        let mut f = move || {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x as f32 / u32::MAX as f32
        };
        let n = 4000;
        let origins: Vec<Vec3> = (0..n).map(|_| (Vec3::new(f(), f(), f()) * 2.0 - 1.0) * 1.2).collect();
        let dirs: Vec<Vec3> = (0..n).map(|_| (Vec3::new(f(), f(), f()) * 2.0 - 1.0).normalize()).collect();
        let t_max: Vec<f32> = (0..n).map(|_| f() * 2.0).collect();
        let (mut a, mut b, mut whole) = (vec![false; n], vec![false; n], vec![false; n]);
        bvh.occluded_rays_on(Path::Scalar, &origins, &dirs, Some(&t_max), &mut a);
        bvh.occluded_segments(&origins, &dirs, &t_max, &mut b);
        bvh.occluded_rays(&origins, &dirs, &mut whole);
        assert_eq!(a, b);
        for path in [Path::Avx2, Path::Avx512].into_iter().filter(|p| p.available()) {
            let mut c = vec![false; n];
            bvh.occluded_rays_on(path, &origins, &dirs, Some(&t_max), &mut c);
            assert_eq!(a, c, "{path:?}");
        }
        let differ = (0..n).filter(|&i| a[i] != bvh.occluded(&Ray::new(origins[i], dirs[i]), 0.0, t_max[i])).count();
        assert!(differ * 500 <= n, "{differ} of {n} segments differ");
        // The bounds matter: some rays hit only beyond their segment's end.
        let cut = (0..n).filter(|&i| whole[i] && !a[i]).count();
        assert!(cut > 100 && (0..n).all(|i| whole[i] || !a[i]), "{cut} rays cut by their bound");
    }
}
