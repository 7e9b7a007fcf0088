//! Subsurface scattering by a normalised diffusion profile (Christensen & Burley 2015), convolved
//! over 3D distance between dense surface points.
//!
//! Profile, per channel with shape parameter `d`:
//!
//! ```text
//! R(r) = A · (e^{−r/d} + e^{−r/(3d)}) / (8π d r),     ∫₀^∞ R(r) 2πr dr = A
//! CDF(r) = 1 − ¼e^{−r/d} − ¾e^{−r/(3d)}               (fraction within radius r of R/A)
//! d = ℓ / s(A),   s(A) = 1.85 − A + 7|A − 0.8|³      (ℓ the diffuse mean free path)
//! ```
//!
//! Each channel is cut off at `r_max = 10·d` (CDF ≈ 0.97) and renormalised by 1/CDF(r_max), so a
//! flat surface under uniform irradiance `E` gets `M = E` back (energy conserving).
//!
//! Discretisation: points `x_j` carry irradiance `E_j` and an area `a_j` (a third of the adjacent
//! triangles' area); `ρ_j = √(a_j/π)` is the radius of a disc of that area. The convolved
//! irradiance is
//!
//! ```text
//! M_i = CDF(ρ_i)·E_i + Σ_{j≠i, r_ij < r_max} R̂(max(r_ij, ρ_j)) · a_j · E_j
//! ```
//!
//! divided by the same sum with every `E = 1` (R̂ = R/A: the albedo is applied at the exit point,
//! which keeps texture detail sharp). The self term integrates the profile over the point's own
//! disc, removing the 1/r singularity. The row normalisation makes uniform irradiance map to
//! itself on any geometry and point spacing (a white furnace stays white), removes the
//! discretisation loss of the steep blue profile at mm spacing, and stops thin parts (where both
//! faces are within reach) from gaining energy; light still crosses a thin finger because the far
//! face's points carry part of the weight.
//! [`SssSurface::convolve`] uses a spatial hash: nearby points exactly, farther cells as
//! clusters at their centroids (see [`SssSurface::new`]), near-linear in the point count;
//! [`SssSurface::convolve_naive`] is the exact O(N²) reference with the same weights.

use std::collections::HashMap;
use std::f32::consts::PI;

use glam::Vec3;
use rayon::prelude::*;

/// Cut-off radius in units of the channel's `d`.
pub const CUTOFF_D: f32 = 10.0;

/// A normalised, truncated Burley profile per RGB channel (lengths in metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BurleyProfile {
    /// Shape parameter `d` per channel.
    pub d: Vec3,
    /// Surface albedo `A` per channel (the profile's integral).
    pub albedo: Vec3,
    /// Per-channel cut-off radius.
    pub r_max: Vec3,
    /// 1 / CDF(r_max) per channel.
    norm: Vec3,
}

fn burley_scale(a: f32) -> f32 {
    1.85 - a + 7.0 * (a - 0.8).abs().powi(3)
}

fn cdf1(r: f32, d: f32) -> f32 {
    1.0 - 0.25 * (-r / d).exp() - 0.75 * (-r / (3.0 * d)).exp()
}

impl BurleyProfile {
    /// From the diffuse mean free path (metres) and the albedo, per channel.
    pub fn from_mfp(mfp: Vec3, albedo: Vec3) -> BurleyProfile {
        let albedo = albedo.clamp(Vec3::ZERO, Vec3::ONE);
        let d =
            Vec3::new(mfp.x / burley_scale(albedo.x), mfp.y / burley_scale(albedo.y), mfp.z / burley_scale(albedo.z))
                .max(Vec3::splat(1e-9));
        let r_max = d * CUTOFF_D;
        let norm = Vec3::new(1.0 / cdf1(r_max.x, d.x), 1.0 / cdf1(r_max.y, d.y), 1.0 / cdf1(r_max.z, d.z));
        BurleyProfile { d, albedo, r_max, norm }
    }

    /// The largest cut-off radius.
    pub fn support(&self) -> f32 {
        self.r_max.max_element()
    }

    /// Normalised radial profile R̂(r) = R(r)/A (1/m²), 0 beyond the cut-off.
    #[inline]
    pub fn radial(&self, r: f32) -> Vec3 {
        let one = |d: f32, rmax: f32, norm: f32| -> f32 {
            if r >= rmax { 0.0 } else { norm * ((-r / d).exp() + (-r / (3.0 * d)).exp()) / (8.0 * PI * d * r) }
        };
        Vec3::new(
            one(self.d.x, self.r_max.x, self.norm.x),
            one(self.d.y, self.r_max.y, self.norm.y),
            one(self.d.z, self.r_max.z, self.norm.z),
        )
    }

    /// The diffuse reflectance profile R(r) = A·R̂(r).
    pub fn reflectance(&self, r: f32) -> Vec3 {
        self.albedo * self.radial(r)
    }

    /// Fraction of R̂ within radius `r` (1 at and beyond the cut-off).
    #[inline]
    pub fn cdf(&self, r: f32) -> Vec3 {
        let one = |d: f32, rmax: f32, norm: f32| if r >= rmax { 1.0 } else { norm * cdf1(r, d) };
        Vec3::new(
            one(self.d.x, self.r_max.x, self.norm.x),
            one(self.d.y, self.r_max.y, self.norm.y),
            one(self.d.z, self.r_max.z, self.norm.z),
        )
    }
}

/// The irradiance points of one scattering object and its profile; geometry only, so it is built
/// once per pose and reused for every light and camera.
#[derive(Clone, Debug)]
pub struct SssSurface {
    pub profile: BurleyProfile,
    positions: Vec<Vec3>,
    areas: Vec<f32>,
    rho: Vec<f32>,
    /// Points sorted by cell: `sorted[k]` is a point index.
    sorted: Vec<u32>,
    cells: Vec<Cell>,
    /// Per cell: the cells summed point by point (its `NEAR`-neighbourhood), then the cells
    /// summed as clusters (the rest within reach), as indices into `cells`.
    near: Vec<Vec<u32>>,
    far: Vec<Vec<u32>>,
    /// 1 / (sum of the weights) per point and channel (the row normalisation).
    inv_norm: Vec<Vec3>,
    /// Per point (input order): the weights of its near points (indices into `positions`) and
    /// of its far clusters (indices into `cells`), in the order the sums add them. Geometry only,
    /// so they are computed once and every light's convolution is a sparse product.
    near_pairs: Pairs,
    far_pairs: Pairs,
}

/// One point's sparse row before packing: (index, weight) pairs.
type Row = Vec<(u32, Vec3)>;

/// A sparse row per point: `index[start[i]..start[i + 1]]` with the same range of `weight`.
#[derive(Clone, Debug, Default)]
struct Pairs {
    start: Vec<usize>,
    index: Vec<u32>,
    weight: Vec<Vec3>,
}

impl Pairs {
    /// From the rows of every point, in point order.
    fn from_rows(rows: Vec<Row>) -> Pairs {
        let mut p = Pairs { start: Vec::with_capacity(rows.len() + 1), ..Pairs::default() };
        let total = rows.iter().map(Vec::len).sum();
        (p.index, p.weight) = (Vec::with_capacity(total), Vec::with_capacity(total));
        p.start.push(0);
        for row in rows {
            for (j, w) in row {
                p.index.push(j);
                p.weight.push(w);
            }
            p.start.push(p.index.len());
        }
        p
    }

    /// `m + Σ w·values[index]` over row `i`, in row order.
    #[inline]
    fn add_row(&self, i: usize, mut m: Vec3, values: &[Vec3]) -> Vec3 {
        let r = self.start[i]..self.start[i + 1];
        for (&j, &w) in self.index[r.clone()].iter().zip(&self.weight[r]) {
            m += w * values[j as usize];
        }
        m
    }
}

#[derive(Clone, Debug)]
struct Cell {
    start: u32,
    end: u32,
    /// Area-weighted centroid of the cell's points.
    centroid: Vec3,
}

/// Cells within this many cells (per axis) of a point's cell are summed point by point.
pub const NEAR: i32 = 2;
/// The cell size is the profile's support divided by this.
pub const CELLS_PER_SUPPORT: f32 = 8.0;

impl SssSurface {
    /// `positions` and `areas` (m²) per point.
    ///
    /// Convolution is two-level: points in cells within [`NEAR`] cells (cell size = support /
    /// [`CELLS_PER_SUPPORT`]) contribute exactly; farther cells within the support contribute as
    /// clusters, `R̂(|x_i − x̄_c|)·Σ_{j∈c} a_j E_j` at their area-weighted centroid `x̄_c` (at
    /// least `NEAR` cells away, where the profile varies slowly across a cell).
    pub fn new(positions: Vec<Vec3>, areas: Vec<f32>, profile: BurleyProfile) -> SssSurface {
        let cell_size = (profile.support() / CELLS_PER_SUPPORT).max(1e-7);
        debug_assert_eq!(CELLS_PER_SUPPORT.fract(), 0.0, "the coarse grid nests the fine one");
        let key = |p: Vec3| {
            let c = (p / cell_size).floor();
            (c.x as i32, c.y as i32, c.z as i32)
        };
        let mut sorted: Vec<u32> = (0..positions.len() as u32).collect();
        sorted.sort_by_key(|&i| key(positions[i as usize]));
        let mut cells = Vec::new();
        let mut keys = Vec::new();
        let mut index: HashMap<(i32, i32, i32), u32> = HashMap::new();
        let mut start = 0usize;
        while start < sorted.len() {
            let k = key(positions[sorted[start] as usize]);
            let mut end = start + 1;
            while end < sorted.len() && key(positions[sorted[end] as usize]) == k {
                end += 1;
            }
            let (mut c, mut a) = (Vec3::ZERO, 0.0f32);
            for &i in &sorted[start..end] {
                c += positions[i as usize] * areas[i as usize].max(1e-20);
                a += areas[i as usize].max(1e-20);
            }
            index.insert(k, cells.len() as u32);
            cells.push(Cell { start: start as u32, end: end as u32, centroid: c / a });
            keys.push(k);
            start = end;
        }
        // Candidates: the fine cells of the 27 coarse cells (size = support) around a cell's
        // coarse cell; of those, cells within NEAR are summed point by point and the others
        // are clusters if their closest approach is within the support.
        let per = CELLS_PER_SUPPORT as i32;
        let coarse = |k: (i32, i32, i32)| (k.0.div_euclid(per), k.1.div_euclid(per), k.2.div_euclid(per));
        let mut by_coarse: HashMap<(i32, i32, i32), Vec<u32>> = HashMap::new();
        for (ci, &k) in keys.iter().enumerate() {
            by_coarse.entry(coarse(k)).or_default().push(ci as u32);
        }
        let lists: Vec<(Vec<u32>, Vec<u32>)> = keys
            .par_iter()
            .map(|&(x, y, z)| {
                let (cx, cy, cz) = coarse((x, y, z));
                let (mut near, mut far) = (Vec::new(), Vec::new());
                for dz in -1..=1 {
                    for dy in -1..=1 {
                        for dx in -1..=1 {
                            let Some(list) = by_coarse.get(&(cx + dx, cy + dy, cz + dz)) else { continue };
                            for &c in list {
                                let k = keys[c as usize];
                                let d = (k.0 - x, k.1 - y, k.2 - z);
                                if d.0.abs().max(d.1.abs()).max(d.2.abs()) <= NEAR {
                                    near.push(c);
                                } else {
                                    let gap = Vec3::new(d.0 as f32, d.1 as f32, d.2 as f32).length() - 3f32.sqrt();
                                    if gap * cell_size < profile.support() {
                                        far.push(c);
                                    }
                                }
                            }
                        }
                    }
                }
                near.sort_unstable();
                far.sort_unstable();
                (near, far)
            })
            .collect();
        let (near, far) = lists.into_iter().unzip();
        let rho = areas.iter().map(|a| (a.max(0.0) / PI).sqrt()).collect();
        let n = positions.len();
        let mut s = SssSurface {
            profile,
            positions,
            areas,
            rho,
            sorted,
            cells,
            near,
            far,
            inv_norm: Vec::new(),
            near_pairs: Pairs::default(),
            far_pairs: Pairs::default(),
        };
        (s.near_pairs, s.far_pairs) = s.pairs();
        s.inv_norm =
            s.weighted_sums(&vec![Vec3::ONE; n]).into_iter().map(|w| w.max(Vec3::splat(1e-12)).recip()).collect();
        s
    }

    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Per point (input order): the normalised self weight `s_i = CDF(ρ_i) / Σ_j w_ij`, the
    /// fraction of a point's own irradiance that it re-emits itself (the rest comes from its
    /// neighbours).
    pub fn self_fractions(&self) -> Vec<Vec3> {
        (0..self.positions.len()).map(|i| self.self_weight(i) * self.inv_norm[i]).collect()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    #[inline]
    fn pair_weight(&self, j: usize, r2: f32) -> Vec3 {
        let r = r2.sqrt().max(self.rho[j]);
        self.profile.radial(r) * self.areas[j]
    }

    #[inline]
    fn self_weight(&self, i: usize) -> Vec3 {
        self.profile.cdf(self.rho[i])
    }

    /// Convolved irradiance `M_i` for irradiance `E_j` per point (see the module doc and
    /// [`SssSurface::new`]); parallel over cells.
    pub fn convolve(&self, irradiance: &[Vec3]) -> Vec<Vec3> {
        assert_eq!(irradiance.len(), self.positions.len(), "one irradiance per SSS point");
        let mut m = self.weighted_sums(irradiance);
        for (m, w) in m.iter_mut().zip(&self.inv_norm) {
            *m *= *w;
        }
        m
    }

    /// The weights of every point's near points and far clusters within the support (see
    /// [`SssSurface::new`]), in the order [`SssSurface::weighted_sums`] adds them.
    fn pairs(&self) -> (Pairs, Pairs) {
        let r2max = self.profile.support() * self.profile.support();
        let per_cell: Vec<Vec<(Row, Row)>> = (0..self.cells.len())
            .into_par_iter()
            .map(|ci| {
                let c = &self.cells[ci];
                self.sorted[c.start as usize..c.end as usize]
                    .iter()
                    .map(|&iu| {
                        let i = iu as usize;
                        let p = self.positions[i];
                        let mut near = Vec::new();
                        for &n in &self.near[ci] {
                            let nc = &self.cells[n as usize];
                            for &ju in &self.sorted[nc.start as usize..nc.end as usize] {
                                let r2 = (self.positions[ju as usize] - p).length_squared();
                                if ju as usize != i && r2 < r2max {
                                    near.push((ju, self.pair_weight(ju as usize, r2)));
                                }
                            }
                        }
                        let far = self.far[ci]
                            .iter()
                            .filter_map(|&f| {
                                let r2 = (self.cells[f as usize].centroid - p).length_squared();
                                (r2 < r2max).then(|| (f, self.profile.radial(r2.sqrt())))
                            })
                            .collect();
                        (near, far)
                    })
                    .collect()
            })
            .collect();
        let mut rows: Vec<(Row, Row)> = vec![Default::default(); self.positions.len()];
        for (c, vals) in self.cells.iter().zip(per_cell) {
            for (&i, v) in self.sorted[c.start as usize..c.end as usize].iter().zip(vals) {
                rows[i as usize] = v;
            }
        }
        let (near, far): (Vec<_>, Vec<_>) = rows.into_iter().unzip();
        (Pairs::from_rows(near), Pairs::from_rows(far))
    }

    /// `Σ_j w_ij E_j` for every point (near points exactly, far cells as clusters).
    fn weighted_sums(&self, irradiance: &[Vec3]) -> Vec<Vec3> {
        // Cluster power Σ a_j E_j per cell.
        let power: Vec<Vec3> = self
            .cells
            .iter()
            .map(|c| {
                self.sorted[c.start as usize..c.end as usize]
                    .iter()
                    .map(|&j| irradiance[j as usize] * self.areas[j as usize])
                    .sum()
            })
            .collect();
        (0..self.positions.len())
            .into_par_iter()
            .with_min_len(256)
            .map(|i| {
                let m = self.self_weight(i) * irradiance[i];
                let m = self.near_pairs.add_row(i, m, irradiance);
                self.far_pairs.add_row(i, m, &power)
            })
            .collect()
    }

    /// The exact O(N²) reference of [`SssSurface::convolve`] (same weights, every pair, no
    /// clusters).
    pub fn convolve_naive(&self, irradiance: &[Vec3]) -> Vec<Vec3> {
        assert_eq!(irradiance.len(), self.positions.len(), "one irradiance per SSS point");
        (0..self.positions.len())
            .map(|i| {
                let mut m = self.self_weight(i) * irradiance[i];
                let mut total = self.self_weight(i);
                for (j, (pj, ej)) in self.positions.iter().zip(irradiance).enumerate() {
                    if j != i {
                        let w = self.pair_weight(j, (*pj - self.positions[i]).length_squared());
                        m += w * *ej;
                        total += w;
                    }
                }
                m / total.max(Vec3::splat(1e-12))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profile_integrates_to_its_albedo() {
        let albedo = Vec3::new(0.6, 0.4, 0.25);
        let p = BurleyProfile::from_mfp(Vec3::new(3.67e-3, 1.37e-3, 0.68e-3), albedo);
        // A 2D midpoint-rule integral over a square grid covering the support (an even cell
        // count keeps the origin on a cell corner, away from the 1/r singularity).
        for (c, rmax) in p.r_max.to_array().into_iter().enumerate() {
            let n = 1600;
            let h = 2.0 * rmax / n as f32;
            let mut s = 0.0f64;
            for iy in 0..n {
                let y = -rmax + (iy as f32 + 0.5) * h;
                for ix in 0..n {
                    let x = -rmax + (ix as f32 + 0.5) * h;
                    s += p.reflectance((x * x + y * y).sqrt())[c] as f64;
                }
            }
            s *= (h * h) as f64;
            assert!((s / albedo[c] as f64 - 1.0).abs() < 0.01, "channel {c}: {s} vs {}", albedo[c]);
        }
        // Red travels furthest; the CDF is monotone and reaches 1.
        assert!(p.d.x > p.d.y && p.d.y > p.d.z);
        assert!(p.cdf(p.support()).abs_diff_eq(Vec3::ONE, 1e-6));
        assert!(p.cdf(1e-4).x < p.cdf(1e-3).x);
    }

    fn plane(n: usize, h: f32) -> (Vec<Vec3>, Vec<f32>) {
        let mut pos = Vec::new();
        for y in 0..n {
            for x in 0..n {
                pos.push(Vec3::new(x as f32 * h, y as f32 * h, 0.0));
            }
        }
        let areas = vec![h * h; pos.len()];
        (pos, areas)
    }

    #[test]
    fn spatial_hash_matches_the_naive_convolution_and_conserves_flat_irradiance() {
        let profile = BurleyProfile::from_mfp(Vec3::new(3.67e-3, 1.37e-3, 0.68e-3), Vec3::splat(0.5));
        let (pos, areas) = plane(60, 1e-3);
        let n = pos.len();
        let surf = SssSurface::new(pos.clone(), areas, profile);
        // Irradiance: a lit half-plane with some texture.
        let e: Vec<Vec3> = pos
            .iter()
            .enumerate()
            .map(|(i, p)| if p.x < 0.03 { Vec3::splat(1.0 + (i % 5) as f32 * 0.1) } else { Vec3::ZERO })
            .collect();
        let fast = surf.convolve(&e);
        let slow = surf.convolve_naive(&e);
        let peak = slow.iter().map(|v| v.max_element()).fold(0.0, f32::max);
        for i in 0..n {
            assert!((fast[i] - slow[i]).abs().max_element() <= 0.01 * peak, "{i}: {} vs {}", fast[i], slow[i]);
        }
        // Light bleeds across the shadow edge, more in red than in blue.
        let probe = 30 * 60 + 33; // x = 33 mm, 3 mm into the dark half
        assert!(fast[probe].x > fast[probe].z && fast[probe].z >= 0.0 && fast[probe].x > 0.0);
        // Uniform irradiance on a flat plane: the centre gets E back (kernel support 0.03 m fits).
        let ones = vec![Vec3::ONE; n];
        for m in surf.convolve(&ones) {
            assert!((m - Vec3::ONE).abs().max_element() < 1e-5, "{m}");
        }
        // Energy moves but is not created: total exitance ≤ total irradiance (up to the
        // boundary of the patch) and it is close to it.
        let (te, tm): (f32, f32) = (e.iter().map(|v| v.x).sum(), fast.iter().map(|v| v.x).sum());
        assert!((tm / te - 1.0).abs() < 0.05, "{tm} vs {te}");
    }

    #[test]
    fn clustered_convolution_matches_the_naive_one_on_a_finger_sized_cylinder() {
        // A closed finger-like surface (8 mm radius, 60 mm long capsule-ish sphere stretch),
        // lit on one side: the far-field clusters must agree with the exact O(N²) sum.
        let mut m = rh_core::TriMesh::uv_sphere(Vec3::ZERO, 1.0, 40, 48);
        for p in &mut m.positions {
            *p *= Vec3::new(0.008, 0.03, 0.008);
        }
        let areas = crate::geometry::vertex_areas(&m);
        let profile = BurleyProfile::from_mfp(Vec3::new(3.67e-3, 1.37e-3, 0.68e-3), Vec3::new(0.6, 0.4, 0.3));
        let surf = SssSurface::new(m.positions.clone(), areas, profile);
        let e: Vec<Vec3> = m.positions.iter().map(|p| Vec3::splat((p.x / 0.008).max(0.0))).collect();
        let fast = surf.convolve(&e);
        let slow = surf.convolve_naive(&e);
        let peak = slow.iter().map(|v| v.max_element()).fold(0.0, f32::max);
        let mut worst = 0.0f32;
        for (a, b) in fast.iter().zip(&slow) {
            worst = worst.max((*a - *b).abs().max_element());
        }
        assert!(worst <= 0.02 * peak, "worst {worst} vs peak {peak}");
        // Light reaches the unlit side through the finger (red most).
        let dark = m.positions.iter().position(|p| p.x < -0.0079 && p.y.abs() < 0.002).unwrap();
        assert!(fast[dark].x > 0.02 && fast[dark].x > 3.0 * fast[dark].z, "{}", fast[dark]);
    }
}
