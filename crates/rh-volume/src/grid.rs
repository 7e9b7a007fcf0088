//! The mixture of volumetric primitives attached to a posed mesh (MVP, Lombardi et al. 2021).
//!
//! One primitive per UV texel centre `((i + ½)/w, (j + ½)/w)` of each hand's atlas; texels no
//! chart covers (within a snap distance) are invalid and skipped (`valid`). A primitive is an
//! S×S×S voxel box:
//! - **position**: the surface point at the texel centre;
//! - **frame** `R = [t b n]` (columns, local → world): the interpolated normal, the u direction
//!   made orthogonal to it, the v direction made orthogonal to both (so the box's x, y axes follow
//!   the atlas, as the slab does; the frame is left-handed where the atlas is mirrored);
//! - **half-size**: along t and b, `overlap` × half the texel's footprint on the surface (the
//!   surface Jacobian `∂p/∂(u,v)` times the texel size `1/w`, bounding the parallelogram); the
//!   default `overlap = 1.5` because the alpha fade `exp(−8 Σ|y|⁸)` already dims the outer quarter
//!   of a box; the smaller of the two is raised to at least `1/max_aspect` of the larger. Along n:
//!   `thickness_ratio` × the larger tangent half-size, clamped to [`min_half_thickness`,
//!   `max_half_thickness`]. Then [`crate::coverage`] grows boxes until every mesh vertex and
//!   triangle centroid is covered (an atlas whose tiles do not line up with the texel grid leaves
//!   rings of quads without a primitive). On the procedural hand at the cpu preset boxes end up
//!   about 2.5 × 2.2 × 1.7 cm (median full size), at the paper preset 4× smaller;
//! - **opacity** (frozen): voxel `(ix, iy, iz)` sits at local `y = 2·i/(S − 1) − 1` (the lattice of
//!   the trilinear index `(y + 1)/2·(S − 1)`); from the signed distance `d` of its centre to the
//!   meshes (all hands, positive outside), `α = density · occ(d + offset)`, `occ` = 1 on
//!   `[−shell, −ramp]`, smoothstep ramps of width `ramp` on either side, 0 outside
//!   `(−shell − ramp, 0)`. `shell`, `ramp`, the offset, the marching step and
//!   `density = saturation / shell` (per metre) are global, from the median normal voxel spacing,
//!   so overlapping boxes describe one consistent field. Where boxes overlap, a voxel's α is
//!   divided by the summed alpha fade of the boxes containing it (when above 1), so the summed
//!   density of MVP's marcher stays `density · occ` instead of growing with the overlap count.
//! - **sampling** ([`GridConfig::interpolate_sdf`], default on): a sample's density is
//!   `density · ñ · occ(d̃)` with `d̃`, `ñ` the trilinear interpolations of the voxels' shifted
//!   signed distance and overlap normalisation, instead of the trilinear interpolation of the
//!   voxels' α. A signed distance interpolates almost exactly across a voxel (it is nearly linear),
//!   a thin opacity profile does not: at the cpu preset (voxels 2.5 mm along the normal, 3–4 mm
//!   along the surface) interpolated α spread opacity about a voxel outward and fattened every
//!   silhouette by about a pixel at 128² (IoU with the stage's mask 0.946–0.970), while sampling
//!   `occ(d̃)` keeps the profile as sharp as `ramp` asks (0.5 voxel by default, with
//!   `saturation` 30 so a grazing ray saturates within it): IoU ≥ 0.977. The frozen field is
//!   still a fixed function of the voxels, so the render plan stays linear in the colours.
//!   `opacity` holds `density · occ(d + offset)` at the voxel centres either way.
//!
//! Each voxel also keeps the closest surface point's hand and UV (used to bake textures) and its
//! signed distance (NaN where no surface lies within the query radius).

use glam::{Mat2, Mat3, Vec2, Vec3};
use rayon::prelude::*;
use rh_core::{Aabb, TriMesh};

use crate::bvh::BoxBvh;
use crate::primitive::{Primitive, fade};
use crate::sdf::{SurfaceDistance, closest_among, connected_within};
use crate::uvmap::{SurfacePoint, UvLocator, tangent_frame};
use crate::{Result, SlabLayout, VolumeError};

/// Knobs of the primitive construction (defaults documented on each field).
#[derive(Clone, Debug, PartialEq)]
pub struct GridConfig {
    /// Tangent half-size as a multiple of half the texel footprint (1.5).
    pub overlap: f32,
    /// Half-thickness along the normal as a multiple of the larger tangent half-size (0.6).
    pub thickness_ratio: f32,
    /// Smallest half-thickness in metres (1.5 mm).
    pub min_half_thickness: f32,
    /// Largest half-thickness in metres (10 mm).
    pub max_half_thickness: f32,
    /// Largest tangent half-size in metres (5 cm), against degenerate UV triangles.
    pub max_half_size: f32,
    /// Largest ratio of the two tangent half-sizes (2): a texel squeezed by the UV map (a
    /// sphere's pole, a stretched chart) still gets a box wide enough to be hit by rays.
    pub max_aspect: f32,
    /// Depth of the opaque shell inside the surface, in median normal voxel spacings (2).
    pub shell_voxels: f32,
    /// Width of the smooth ramps, in median normal voxel spacings (0.5).
    pub ramp_voxels: f32,
    /// The field starts this far inside the surface, in median normal voxel spacings (−0.15,
    /// i.e. slightly outside: with a sharp field a ray grazing the silhouette must cross a little
    /// opacity to reach A = ½ where the mesh's silhouette is).
    pub surface_offset_voxels: f32,
    /// Opacity reaches 1 after `shell / saturation` at normal incidence (30).
    pub saturation: f32,
    /// Marching step in median normal voxel spacings (0.5).
    pub step_voxels: f32,
    /// Texel centres outside every chart snap to the closest chart within this many texels (0.5).
    pub snap_texels: f32,
    /// Grow boxes until every mesh vertex and triangle centroid is covered ([`crate::coverage`]).
    pub cover_surface: bool,
    /// Sample opacity as `occ` of the trilinearly interpolated signed distance (true) instead of
    /// trilinearly interpolating the per-voxel opacity (false). See the module docs.
    pub interpolate_sdf: bool,
}

impl Default for GridConfig {
    fn default() -> Self {
        GridConfig {
            overlap: 1.5,
            thickness_ratio: 0.6,
            min_half_thickness: 0.0015,
            max_half_thickness: 0.010,
            max_half_size: 0.05,
            max_aspect: 2.0,
            shell_voxels: 2.0,
            ramp_voxels: 0.5,
            surface_offset_voxels: -0.15,
            saturation: 30.0,
            step_voxels: 0.5,
            snap_texels: 0.5,
            cover_surface: true,
            interpolate_sdf: true,
        }
    }
}

/// Where a primitive sits on its mesh: the triangle and barycentrics of its centre, and its
/// half-size before [`crate::coverage`] grew it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Anchor {
    pub triangle: u32,
    pub bary: [f32; 3],
    pub half_size: Vec3,
}

/// Which triangles of a hand may shape one another's primitives: each triangle's part (the
/// joint that moves it most) and which parts are related: the same joint, parent and child, or
/// two children of the root (a hand's metacarpals, which together make the palm).
/// Built from the skinning weights by the caller ([`crate::template`] knows no rig).
#[derive(Clone, Debug, PartialEq)]
pub struct SurfaceParts {
    /// Part per triangle.
    pub label: Vec<u16>,
    /// Parent part per part (`None` for the root).
    pub parent: Vec<Option<u16>>,
}

impl SurfaceParts {
    /// Whether triangles `a` and `b` belong to related parts (see the type's docs).
    pub fn related(&self, a: u32, b: u32) -> bool {
        let (la, lb) = (self.label[a as usize], self.label[b as usize]);
        let (pa, pb) = (self.parent[la as usize], self.parent[lb as usize]);
        let root_child = |p: Option<u16>| p.is_some_and(|p| self.parent[p as usize].is_none());
        la == lb || pa == Some(lb) || pb == Some(la) || (pa == pb && root_child(pa))
    }
}

/// Per primitive: opacity, signed distance, hand and UV of its voxels, and the sampled field.
/// Per primitive: opacity, signed distance, hand and UV of its voxels, the sampled field, the
/// triangles of its own surface (local mode) and each voxel's closest point on them.
type VoxelColumns = (Vec<f32>, Vec<f32>, Vec<u16>, Vec<Vec2>, Vec<f32>, Option<Vec<u32>>, Vec<VoxelAnchor>);

/// A voxel's closest point on its primitive's own surface at the bind pose: triangle (u32::MAX
/// for none) and barycentrics.
pub(crate) type VoxelAnchor = (u32, [f32; 3]);

/// The opacity profile `occ(d)` (before × density) at shifted signed distance `d`: 1 on
/// `[−shell, −ramp]`, smoothstep ramps of width `ramp` on either side, 0 outside `(−shell − ramp, 0)`.
pub fn occupancy(d: f32, shell: f32, ramp: f32) -> f32 {
    smooth01(-d / ramp) * smooth01((d + shell + ramp) / ramp)
}

/// Smoothstep of `x` clamped to [0, 1].
fn smooth01(x: f32) -> f32 {
    let t = x.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// The primitives of a posed mesh (or of the meshes of several hands).
#[derive(Clone, Debug)]
pub struct PrimitiveGrid {
    pub layout: SlabLayout,
    /// The valid primitives, by ascending slot.
    pub primitives: Vec<Primitive>,
    /// Per slot (`layout.primitive_slots()`): whether a primitive exists there.
    pub valid: Vec<bool>,
    /// Per primitive S³ voxels, order `[k][z][y][x]` (k the index in `primitives`): α in 1/m.
    pub opacity: Vec<f32>,
    /// Same order: signed distance of the voxel centre to the surface (NaN beyond the radius).
    pub voxel_sdf: Vec<f32>,
    /// Same order: hand and UV of the voxel centre's closest surface point (the primitive's own
    /// first-order UV map where no surface is near).
    pub voxel_hand: Vec<u16>,
    pub voxel_uv: Vec<Vec2>,
    /// Marching step in metres.
    pub step: f32,
    /// Shell depth, ramp width (metres) and density (1/m) of the opacity field.
    pub shell: f32,
    pub ramp: f32,
    pub density: f32,
    /// With [`GridConfig::interpolate_sdf`], per voxel (same order as `opacity`): the signed
    /// distance shifted by the surface offset and clamped to ± the query radius (its sign from a
    /// wider query where `voxel_sdf` is NaN), and the overlap normalisation `1 / max(Σ fade, 1)`;
    /// both empty otherwise.
    pub(crate) field: Vec<f32>,
    pub(crate) norm: Vec<f32>,
}

impl PrimitiveGrid {
    /// Builds `w × w` primitives of `s³` voxels per mesh; mesh `h` is hand `h` of the slab.
    pub fn build(meshes: &[&TriMesh], w: usize, s: usize, config: &GridConfig) -> Result<PrimitiveGrid> {
        Ok(Self::build_anchored(meshes, w, s, config, None)?.0)
    }

    /// [`PrimitiveGrid::build`], also returning each primitive's anchor on its mesh (for
    /// [`crate::template`]). With `local`, a voxel's signed distance is to the primitive's own
    /// stretch of surface only (the triangles connected to its anchor near the box,
    /// [`connected_within`]) instead of to every mesh: a template's primitives then describe
    /// their own skin and not a neighbouring finger that the bind pose puts close by.
    pub(crate) fn build_anchored(
        meshes: &[&TriMesh],
        w: usize,
        s: usize,
        config: &GridConfig,
        parts: Option<&SurfaceParts>,
    ) -> Result<(PrimitiveGrid, Vec<Anchor>, Vec<VoxelAnchor>)> {
        let local = parts.is_some();
        let layout = SlabLayout::new(meshes.len(), w, s)?;
        if !(config.overlap > 0.0 && config.saturation > 0.0 && config.step_voxels > 0.0 && config.shell_voxels > 0.0) {
            return Err(VolumeError::invalid(
                "grid config",
                "overlap, saturation, step_voxels, shell_voxels must be > 0",
            ));
        }
        let mut valid = vec![false; layout.primitive_slots()];
        let mut primitives = Vec::new();
        let mut anchors = Vec::new();
        for (h, mesh) in meshes.iter().enumerate() {
            let loc = UvLocator::new(mesh).map_err(|e| VolumeError::invalid(format!("meshes[{h}]"), e.to_string()))?;
            let found: Vec<Option<(Primitive, Anchor)>> = (0..w * w)
                .into_par_iter()
                .map(|ij| {
                    let (i, j) = (ij % w, ij / w);
                    let uv = Vec2::new((i as f32 + 0.5) / w as f32, (j as f32 + 0.5) / w as f32);
                    let sp = loc.locate(mesh, uv, config.snap_texels / w as f32)?;
                    let p = primitive_at(&sp, layout.primitive_index(h, i, j) as u32, h as u16, w, config)?;
                    Some((p, Anchor { triangle: sp.triangle, bary: sp.bary, half_size: p.half_size }))
                })
                .collect();
            for (p, a) in found.into_iter().flatten() {
                valid[p.slot as usize] = true;
                primitives.push(p);
                anchors.push(a);
            }
        }
        if primitives.is_empty() {
            return Err(VolumeError::invalid("meshes", "no UV texel centre lies on any chart: no primitives"));
        }
        if config.cover_surface {
            crate::coverage::cover_surface(&mut primitives, meshes, config.max_half_size);
        }
        let mut spacing: Vec<f32> = primitives.iter().map(|p| 2.0 * p.half_size.z / (s - 1) as f32).collect();
        spacing.sort_by(f32::total_cmp);
        let sp = spacing[spacing.len() / 2];
        let (shell, ramp, offset) =
            (config.shell_voxels * sp, config.ramp_voxels * sp, config.surface_offset_voxels * sp);
        let density = config.saturation / shell;
        let radius = shell + ramp + offset + 2.0 * sp;
        let sdf = SurfaceDistance::new(meshes, radius);
        // Voxels farther than `radius` from every surface only need the sign of their distance.
        let wide = config.interpolate_sdf.then(|| SurfaceDistance::new(meshes, 8.0 * radius));
        let vertex_tris: Vec<Vec<Vec<u32>>> =
            if local { meshes.iter().map(|m| crate::sdf::vertex_triangles(m)).collect() } else { Vec::new() };
        let s3 = s * s * s;
        let per_prim: Vec<VoxelColumns> = primitives
            .par_iter()
            .zip(&anchors)
            .map(|(p, anchor)| {
                // With `local`, the primitive's own stretch of surface: the triangles connected to
                // its anchor within the ball around the box that the query radius reaches.
                let own = parts.map(|parts| {
                    let h = p.hand as usize;
                    let reach = p.half_size.length() + radius;
                    let keep = |t: u32| parts.related(anchor.triangle, t);
                    (h, connected_within(meshes[h], &vertex_tris[h], anchor.triangle, p.center, reach, &keep))
                });
                // Per voxel: the closest surface point within the radius, whether a farther voxel
                // is inside, and (local mode) the closest point of the own surface at any distance.
                let lookup = |x: Vec3| match &own {
                    None => {
                        let c = sdf.query(x);
                        let inside =
                            c.is_none() && wide.as_ref().is_some_and(|w| w.query(x).is_some_and(|c| c.distance < 0.0));
                        (c, inside, None)
                    }
                    Some((h, tris)) => {
                        let c = closest_among(meshes[*h], *h as u16, tris, x);
                        let anchor = c.map(|c| (c.triangle, c.bary));
                        let inside = c.is_some_and(|c| c.distance < 0.0);
                        (c.filter(|c| c.distance.abs() <= radius), inside, anchor)
                    }
                };
                let (mut a, mut d, mut hs, mut uvs, mut f, mut va) = (
                    Vec::with_capacity(s3),
                    Vec::with_capacity(s3),
                    Vec::with_capacity(s3),
                    Vec::with_capacity(s3),
                    Vec::new(),
                    Vec::new(),
                );
                for l in 0..s3 {
                    let y = voxel_local(l, s);
                    let x = p.world(y);
                    let (near, inside, anchor) = lookup(x);
                    if local {
                        va.push(anchor.unwrap_or((u32::MAX, [0.0; 3])));
                    }
                    match near {
                        Some(c) => {
                            let dist = c.distance;
                            let dd = dist + offset;
                            a.push(density * occupancy(dd, shell, ramp));
                            if wide.is_some() {
                                f.push(dd.clamp(-radius, radius));
                            }
                            d.push(dist);
                            hs.push(c.mesh);
                            uvs.push(c.uv);
                        }
                        None => {
                            a.push(0.0);
                            if wide.is_some() {
                                f.push(if inside { -radius } else { radius });
                            }
                            d.push(f32::NAN);
                            hs.push(p.hand);
                            uvs.push(p.uv + p.uv_per_metre * Vec2::new(y.x * p.half_size.x, y.y * p.half_size.y));
                        }
                    }
                }
                let mut own = own.map(|(_, t)| t);
                if let Some(t) = &mut own {
                    t.sort_unstable();
                }
                (a, d, hs, uvs, f, own, va)
            })
            .collect();
        let mut grid = PrimitiveGrid {
            layout,
            primitives,
            valid,
            opacity: Vec::with_capacity(per_prim.len() * s3),
            voxel_sdf: Vec::with_capacity(per_prim.len() * s3),
            voxel_hand: Vec::with_capacity(per_prim.len() * s3),
            voxel_uv: Vec::with_capacity(per_prim.len() * s3),
            step: config.step_voxels * sp,
            shell,
            ramp,
            density,
            field: Vec::new(),
            norm: Vec::new(),
        };
        let mut owns = Vec::new();
        let mut voxel_anchors = Vec::new();
        for (a, d, h, u, f, own, va) in per_prim {
            owns.extend(own);
            voxel_anchors.extend(va);
            grid.opacity.extend(a);
            grid.voxel_sdf.extend(d);
            grid.voxel_hand.extend(h);
            grid.voxel_uv.extend(u);
            grid.field.extend(f);
        }
        if local {
            // A box only overlaps a voxel of the same stretch of surface: boxes of another finger
            // that the bind pose puts close by move away with it.
            let related = |j: usize, k: usize| j == k || owns[j].binary_search(&anchors[k].triangle).is_ok();
            grid.normalise_overlap(&related);
        } else {
            grid.normalise_overlap(&|_, _| true);
        }
        Ok((grid, anchors, voxel_anchors))
    }

    /// Divides each voxel's α by the summed alpha fade of all boxes containing its centre (when
    /// above 1), so that where boxes overlap the summed density stays `density · occ(d)` instead of
    /// growing with the overlap count.
    /// `related(j, k)`: whether box `k` counts at the voxels of primitive `j`.
    fn normalise_overlap(&mut self, related: &(dyn Fn(usize, usize) -> bool + Sync)) {
        let boxes: Vec<_> = self.primitives.iter().map(|p| p.aabb()).collect();
        let bvh = BoxBvh::build(&boxes);
        let s3 = self.s().pow(3);
        let scale: Vec<f32> = (0..self.opacity.len())
            .into_par_iter()
            .map(|i| {
                // With the interpolated field, a voxel whose own α is 0 can still weigh in a
                // sample next to the shell: normalise every voxel within the query radius.
                let far = self.field.is_empty() || self.voxel_sdf[i].is_nan();
                if self.opacity[i] == 0.0 && far {
                    return 1.0;
                }
                let x = self.voxel_position(i / s3, i % s3);
                let mut coverage = 0.0;
                bvh.for_each_containing(x, |k| {
                    let y = self.primitives[k as usize].local(x);
                    if y.abs().max_element() <= 1.0 && related(i / s3, k as usize) {
                        coverage += fade(y);
                    }
                });
                1.0 / coverage.max(1.0)
            })
            .collect();
        for (a, s) in self.opacity.iter_mut().zip(&scale) {
            *a *= s;
        }
        if !self.field.is_empty() {
            self.norm = scale;
        }
    }

    /// Which trilinear cells of primitive `k` may hold a sample of nonzero density: bit
    /// `(cz·(S−1) + cy)·(S−1) + cx` of `bits` (at least `(S−1)³` bits, cleared by the caller) for
    /// cell `(cx, cy, cz)`, the cell [`crate::march::trilinear`] puts a sample in. Returns the
    /// local box (`y` ∈ [lo, hi] ⊂ [−1, 1]³) those cells span, `None` when there are none.
    ///
    /// A sample's density comes from its cell's 8 corner voxels with nonnegative weights, so a
    /// cell whose corners all have α = 0 (interpolated field: all at shifted distance ≥ 0, or all
    /// ≤ −shell − ramp, where [`occupancy`] is 0 on the whole convex hull) has none. The lower
    /// bound is loosened by a relative 10⁻⁴, since weights summing to 1 − ε would lift a corner
    /// value of exactly −shell − ramp just inside.
    pub fn occupied_cells(&self, k: usize, bits: &mut [u64]) -> Option<(Vec3, Vec3)> {
        let s = self.s();
        let base = k * s * s * s;
        let floor = -(self.shell + self.ramp) * (1.0 - 1e-4);
        let (mut lo, mut hi) = ([usize::MAX; 3], [0usize; 3]);
        for cz in 0..s - 1 {
            for cy in 0..s - 1 {
                for cx in 0..s - 1 {
                    let (mut min, mut max, mut any) = (f32::INFINITY, f32::NEG_INFINITY, false);
                    for c in 0..8 {
                        let v = base + ((cz + (c >> 2)) * s + cy + ((c >> 1) & 1)) * s + cx + (c & 1);
                        if self.field.is_empty() {
                            any |= self.opacity[v] != 0.0;
                        } else {
                            min = min.min(self.field[v]);
                            max = max.max(self.field[v]);
                        }
                    }
                    if any || (min < 0.0 && max > floor) {
                        let cell = (cz * (s - 1) + cy) * (s - 1) + cx;
                        bits[cell / 64] |= 1 << (cell % 64);
                        for (a, c) in [cx, cy, cz].into_iter().enumerate() {
                            lo[a] = lo[a].min(c);
                            hi[a] = hi[a].max(c + 1);
                        }
                    }
                }
            }
        }
        if lo[0] == usize::MAX {
            return None;
        }
        let y = |f: usize| f as f32 / (s - 1) as f32 * 2.0 - 1.0;
        Some((Vec3::new(y(lo[0]), y(lo[1]), y(lo[2])), Vec3::new(y(hi[0]), y(hi[1]), y(hi[2]))))
    }

    /// Density (1/m, before the alpha fade) of primitive `k` at trilinear `corners` / `weights`.
    #[inline]
    pub fn sample_density(&self, k: usize, corners: &[u32; 8], weights: &[f32; 8]) -> f32 {
        let base = k * self.s().pow(3);
        if self.field.is_empty() {
            return corners.iter().zip(weights).map(|(&c, w)| self.opacity[base + c as usize] * w).sum();
        }
        let mut d = 0.0;
        for (&c, w) in corners.iter().zip(weights) {
            d += w * self.field[base + c as usize];
        }
        // Outside (−shell − ramp, 0) the occupancy is 0 (most samples a march takes): skip the
        // normalisation's loads and the smoothsteps.
        // (The same expressions as `occupancy`'s clamps, so the early 0 is exactly its 0.)
        if d >= 0.0 || d + self.shell + self.ramp <= 0.0 {
            return 0.0;
        }
        let mut n = 0.0;
        for (&c, w) in corners.iter().zip(weights) {
            n += w * self.norm[base + c as usize];
        }
        self.density * n * occupancy(d, self.shell, self.ramp)
    }

    /// Voxels per side.
    pub fn s(&self) -> usize {
        self.layout.s
    }

    /// Number of valid primitives.
    pub fn len(&self) -> usize {
        self.primitives.len()
    }
    pub fn is_empty(&self) -> bool {
        self.primitives.is_empty()
    }

    /// World bounds of all boxes.
    pub fn bounds(&self) -> Aabb {
        self.primitives.iter().fold(Aabb::EMPTY, |b, p| b.union(p.aabb()))
    }

    /// Slab voxel index of local voxel `l = (iz·S + iy)·S + ix` of primitive `k` (index in
    /// `primitives`).
    pub fn slab_voxel(&self, k: usize, l: usize) -> usize {
        let s = self.layout.s;
        self.layout.voxel_index(self.primitives[k].slot as usize, l % s, (l / s) % s, l / (s * s))
    }

    /// World position of voxel `l` of primitive `k`.
    pub fn voxel_position(&self, k: usize, l: usize) -> Vec3 {
        self.primitives[k].world(voxel_local(l, self.layout.s))
    }
}

/// The primitive of slot `slot` (hand `hand`) at surface point `sp` of a `w × w` grid, before
/// [`crate::coverage`] grows it (`None` where the texel's footprint degenerates). See the module
/// docs for the frame and the half-sizes.
pub(crate) fn primitive_at(
    sp: &SurfacePoint,
    slot: u32,
    hand: u16,
    w: usize,
    config: &GridConfig,
) -> Option<Primitive> {
    let [t, b, n] = tangent_frame(sp);
    let texel = 1.0 / w as f32;
    let (jt, jb) = (Vec2::new(sp.dpdu.dot(t), sp.dpdv.dot(t)), Vec2::new(sp.dpdu.dot(b), sp.dpdv.dot(b)));
    let ht = (0.5 * config.overlap * texel * (jt.x.abs() + jt.y.abs())).min(config.max_half_size);
    let hb = (0.5 * config.overlap * texel * (jb.x.abs() + jb.y.abs())).min(config.max_half_size);
    if !(ht > 1e-7 && hb > 1e-7) {
        return None;
    }
    let aspect = config.max_aspect.max(1.0);
    let (ht, hb) = (ht.max(hb / aspect), hb.max(ht / aspect));
    let hn = (config.thickness_ratio * ht.max(hb))
        .clamp(config.min_half_thickness, config.max_half_thickness.max(config.min_half_thickness));
    let jac = Mat2::from_cols(Vec2::new(jt.x, jb.x), Vec2::new(jt.y, jb.y));
    let uv_per_metre = if jac.determinant().abs() > 1e-12 { jac.inverse() } else { Mat2::ZERO };
    Some(Primitive {
        slot,
        hand,
        center: sp.position,
        rotation: Mat3::from_cols(t, b, n),
        half_size: Vec3::new(ht, hb, hn),
        uv: sp.uv,
        uv_per_metre,
    })
}

/// Local coordinates of the centre of voxel `l = (iz·S + iy)·S + ix` (corners of the box at ±1).
pub fn voxel_local(l: usize, s: usize) -> Vec3 {
    let f = |i: usize| 2.0 * i as f32 / (s - 1) as f32 - 1.0;
    Vec3::new(f(l % s), f((l / s) % s), f(l / (s * s)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sphere_primitives_sit_on_the_surface_with_orthonormal_frames() {
        let m = TriMesh::uv_sphere(Vec3::ZERO, 0.05, 32, 64);
        let g = PrimitiveGrid::build(&[&m], 8, 4, &GridConfig::default()).unwrap();
        assert_eq!(g.len(), 64, "a sphere's equirectangular atlas covers every texel");
        for p in &g.primitives {
            assert!((p.center.length() - 0.05).abs() < 5e-4);
            let r = p.rotation;
            assert!((r.transpose() * r).abs_diff_eq(Mat3::IDENTITY, 1e-5));
            assert!(r.z_axis.dot(p.center.normalize()) > 0.99, "normal points outward");
            assert!(p.half_size.min_element() > 0.0);
            let y = Vec3::new(0.3, -0.7, 0.2);
            assert!((p.local(p.world(y)) - y).length() < 1e-4);
        }
        // Voxels outside the surface have no opacity, voxels in the shell are opaque.
        let s3 = 64;
        let mut opaque = 0;
        for k in 0..g.len() {
            for l in 0..s3 {
                let x = g.voxel_position(k, l);
                // The field's shifted distance d + offset (offset in metres, negative by default).
                let cfg = GridConfig::default();
                let offset = cfg.surface_offset_voxels * g.step / cfg.step_voxels;
                let d = x.length() - 0.05 + offset;
                if d > 2e-4 {
                    assert_eq!(g.opacity[k * s3 + l], 0.0, "voxel at d = {d}");
                }
                if d < -g.ramp - 2e-4 && d > -g.shell + 2e-4 {
                    // Full density, divided by the overlap of the boxes containing the voxel.
                    let a = g.opacity[k * s3 + l];
                    assert!(a > 0.1 * g.density && a <= g.density * 1.001, "voxel at d = {d}: α {a}");
                    opaque += 1;
                }
                if !g.voxel_sdf[k * s3 + l].is_nan() {
                    assert!((g.voxel_sdf[k * s3 + l] + offset - d).abs() < 5e-4);
                }
            }
        }
        assert!(opaque > 0);
    }

    #[test]
    fn texels_off_the_atlas_are_invalid() {
        let mut m = TriMesh::uv_sphere(Vec3::ZERO, 0.05, 16, 32);
        for uv in &mut m.uvs {
            uv.x *= 0.5; // the atlas only covers the left half
        }
        let g = PrimitiveGrid::build(&[&m], 8, 4, &GridConfig::default()).unwrap();
        // Columns 0..3 lie on the atlas; column 4's centre (u = 0.5625) is half a texel off and snaps.
        assert_eq!(g.len(), 40);
        for (slot, v) in g.valid.iter().enumerate() {
            assert_eq!(*v, slot % 8 <= 4, "slot {slot}");
        }
    }
}
