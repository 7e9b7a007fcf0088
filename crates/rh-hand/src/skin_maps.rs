//! Procedural skin maps in the hand's UV atlas: linear albedo, GGX roughness (α) and nail mask.
//!
//! The maps are made by rasterising every bind-pose triangle into UV space and evaluating, per
//! texel, regions derived from bind geometry and the rig: *palm side* from the normal in the
//! dominant joint's rest frame (local +z is volar), *nails* on the dorsal side of the distal
//! phalanges towards the fingertip, *creases* on the palm side at the finger joints. Albedo =
//! skin tone, lighter on the palm side, modulated by low-frequency 3D value noise, darker in the
//! creases; nails are pale pink. Roughness α ≈ 0.35–0.5 on skin, 0.1 on nails. Empty texels
//! (gutters) are filled by dilation so bilinear lookups near chart borders stay on skin. The
//! same maps serve the left hand (identical UVs).

use glam::{Vec2, Vec3};
use rh_core::{GrayImage, RgbImage, TriMesh};

use crate::rig::{JointRole, Rig};
use crate::skinning::SkinWeights;

/// Default texture size (square).
pub const SKIN_MAP_SIZE: u32 = 512;

/// Skin maps in the hand's UV atlas space (u right, v down; the same atlas as the mesh's uvs).
#[derive(Clone, Debug, PartialEq)]
pub struct SkinMaps {
    /// Linear diffuse albedo.
    pub albedo: RgbImage,
    /// GGX α of the specular layer.
    pub roughness: GrayImage,
    /// 1 on nails, 0 elsewhere (nails are glossier and do not scatter light below the surface).
    pub nail: GrayImage,
}

impl SkinMaps {
    /// Bilinear albedo lookup.
    pub fn albedo_at(&self, uv: Vec2) -> Vec3 {
        self.albedo.sample_bilinear(uv)
    }
    /// Bilinear roughness (α) lookup.
    pub fn roughness_at(&self, uv: Vec2) -> f32 {
        self.roughness.sample_bilinear(uv)
    }
    /// Bilinear nail-mask lookup.
    pub fn nail_at(&self, uv: Vec2) -> f32 {
        self.nail.sample_bilinear(uv)
    }
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn hash3(i: i32, j: i32, k: i32, seed: u64) -> f32 {
    let mut h = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (k as u64).wrapping_mul(0x1656_67B1_9E37_79F9)
        ^ seed.wrapping_mul(0x27D4_EB2F_1656_67C5);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Trilinear value noise in [0, 1] with lattice spacing 1.
fn value_noise(p: Vec3, seed: u64) -> f32 {
    let f = p.floor();
    let t = p - f;
    let s = t * t * (Vec3::splat(3.0) - 2.0 * t);
    let (i, j, k) = (f.x as i32, f.y as i32, f.z as i32);
    let mut acc = 0.0;
    for c in 0..8 {
        let (a, b, d) = (c & 1, (c >> 1) & 1, (c >> 2) & 1);
        let w = (if a == 1 { s.x } else { 1.0 - s.x })
            * (if b == 1 { s.y } else { 1.0 - s.y })
            * (if d == 1 { s.z } else { 1.0 - s.z });
        acc += w * hash3(i.wrapping_add(a), j.wrapping_add(b), k.wrapping_add(d), seed);
    }
    acc
}

/// Per-texel region values.
struct Regions {
    palm: f32,
    nail: f32,
    crease: f32,
}

/// Skin regions at bind position `p` with normal `n`, for dominant joint `dom`.
fn regions(rig: &Rig, p: Vec3, n: Vec3, dom: usize, scale: f32) -> Regions {
    let joints = rig.joints();
    let inv = rig.rest_inverse(dom);
    let nl = inv.transform_vector3(n).normalize_or_zero();
    let palm = smoothstep(-0.25, 0.45, nl.z);
    // Nails: dorsal side of a distal phalanx, towards its tip.
    let mut nail = 0.0;
    if let JointRole::Digit { digit, segment: 2 } = joints[dom].role
        && let Some(tip) = rig.tips().map(|t| t[digit as usize])
    {
        let len = (joints[tip].position() - joints[dom].position()).length().max(1e-4);
        let pl = inv.transform_point3(p);
        let along = pl.y / len;
        nail = smoothstep(0.30, 0.42, along) * smoothstep(-0.45, -0.70, nl.z) * smoothstep(0.75, 0.5, nl.x.abs());
        nail *= smoothstep(1.02, 0.9, along);
    }
    // Creases: palm side, close to a finger joint, near the bone axis.
    let mut crease = 0.0f32;
    for (ji, j) in joints.iter().enumerate() {
        if let JointRole::Digit { digit, segment } = j.role {
            let pl = rig.rest_inverse(ji).transform_point3(p);
            let nlj = rig.rest_inverse(ji).transform_vector3(n);
            let radial = (pl.x * pl.x + pl.z * pl.z).sqrt();
            if digit == 0 && segment == 0 {
                continue; // the thumb CMC lies inside the thenar: no crease
            }
            // The palm-side crease of a finger's MCP lies distal of the joint, at the web.
            let offset = if segment == 0 { 0.013 * scale } else { 0.0 };
            let sigma = 0.0012 * scale;
            let c = (-(pl.y - offset).powi(2) / (2.0 * sigma * sigma)).exp()
                * smoothstep(0.016 * scale, 0.009 * scale, radial)
                * smoothstep(0.2, 0.6, nlj.z);
            crease = crease.max(c);
        }
    }
    Regions { palm, nail, crease }
}

/// Builds the skin maps of a hand from its right-handed bind mesh, weights and rig.
pub fn generate(
    mesh: &TriMesh,
    weights: &SkinWeights,
    rig: &Rig,
    skin_tone: [f32; 3],
    seed: u64,
    size: u32,
) -> SkinMaps {
    let size = size.max(4);
    let n = (size * size) as usize;
    let mut albedo = vec![Vec3::ZERO; n];
    let mut rough = vec![0f32; n];
    let mut nail = vec![0f32; n];
    let mut filled = vec![false; n];
    let base = Vec3::from(skin_tone).clamp(Vec3::splat(0.01), Vec3::splat(0.95));
    let palm_tone = base.lerp(Vec3::new(0.78, 0.56, 0.47), 0.35 + 0.35 * (1.0 - base.x / 0.7).clamp(0.0, 1.0));
    let nail_tone = base.lerp(Vec3::new(0.80, 0.60, 0.58), 0.6);
    let bounds = mesh.bounds();
    let scale = (bounds.extent().y / 0.25).clamp(0.3, 3.0);
    if mesh.uv_triangles.len() != mesh.triangles.len() {
        // No atlas: uniform skin.
        return SkinMaps {
            albedo: RgbImage::filled(size, size, base),
            roughness: GrayImage::filled(size, size, 0.42),
            nail: GrayImage::new(size, size),
        };
    }
    for (t, tri) in mesh.triangles.iter().enumerate() {
        let uv = mesh.uv_corners(t).map(|u| u * size as f32);
        let p = tri.map(|v| mesh.positions[v as usize]);
        let nn = tri.map(|v| mesh.normals[v as usize]);
        let dom = weights.dominant(tri[0] as usize);
        let lo = uv[0].min(uv[1]).min(uv[2]).floor().max(Vec2::ZERO);
        let hi = uv[0].max(uv[1]).max(uv[2]).ceil().min(Vec2::splat(size as f32));
        let area = (uv[1] - uv[0]).perp_dot(uv[2] - uv[0]);
        if area.abs() < 1e-12 {
            continue;
        }
        for y in lo.y as u32..hi.y as u32 {
            for x in lo.x as u32..hi.x as u32 {
                let c = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                let w0 = (uv[2] - uv[1]).perp_dot(c - uv[1]) / area;
                let w1 = (uv[0] - uv[2]).perp_dot(c - uv[2]) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < -1e-4 || w1 < -1e-4 || w2 < -1e-4 {
                    continue;
                }
                let i = (y * size + x) as usize;
                let pos = p[0] * w0 + p[1] * w1 + p[2] * w2;
                let nor = (nn[0] * w0 + nn[1] * w1 + nn[2] * w2).normalize_or_zero();
                let r = regions(rig, pos, nor, dom, scale);
                let low = value_noise(pos / (0.02 * scale), seed) - 0.5;
                let fine = value_noise(pos / (0.004 * scale), seed ^ 0xABCD) - 0.5;
                let tone = base.lerp(palm_tone, r.palm);
                let mut a = tone * (1.0 + 0.16 * low + 0.06 * fine);
                a *= 1.0 - 0.35 * r.crease;
                a = a.lerp(nail_tone, r.nail);
                albedo[i] = a.clamp(Vec3::splat(0.005), Vec3::splat(0.98));
                let skin_alpha = 0.40 + 0.05 * r.palm + 0.05 * fine + 0.05 * r.crease;
                rough[i] = skin_alpha + (0.10 - skin_alpha) * r.nail;
                nail[i] = r.nail;
                filled[i] = true;
            }
        }
    }
    dilate(size, &mut albedo, &mut rough, &mut nail, &mut filled, 6);
    for i in 0..n {
        if !filled[i] {
            albedo[i] = base;
            rough[i] = 0.42;
            nail[i] = 0.0;
        }
    }
    SkinMaps {
        albedo: RgbImage { width: size, height: size, data: albedo },
        roughness: GrayImage { width: size, height: size, data: rough },
        nail: GrayImage { width: size, height: size, data: nail },
    }
}

/// Grows filled texels into empty neighbours `iterations` times (mean of filled 4-neighbours).
fn dilate(size: u32, a: &mut [Vec3], r: &mut [f32], m: &mut [f32], filled: &mut [bool], iterations: usize) {
    let s = size as i32;
    for _ in 0..iterations {
        let snapshot = filled.to_vec();
        for y in 0..s {
            for x in 0..s {
                let i = (y * s + x) as usize;
                if snapshot[i] {
                    continue;
                }
                let (mut acc, mut ra, mut ma, mut k) = (Vec3::ZERO, 0.0, 0.0, 0.0);
                for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx >= 0 && ny >= 0 && nx < s && ny < s {
                        let j = (ny * s + nx) as usize;
                        if snapshot[j] {
                            acc += a[j];
                            ra += r[j];
                            ma += m[j];
                            k += 1.0;
                        }
                    }
                }
                if k > 0.0 {
                    a[i] = acc / k;
                    r[i] = ra / k;
                    m[i] = ma / k;
                    filled[i] = true;
                }
            }
        }
    }
}
