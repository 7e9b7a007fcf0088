//! The GGX baseline (paper Table 1; `docs/ARCHITECTURE.md`, "GGX baseline"): the teacher's U-Net predicts only the shadow
//! logit per voxel; a material decoder predicts per-voxel albedo, roughness and normal from the
//! pose; the colour is shaded with the GGX BRDF under the same light:
//! `C = 255 · π · σ(shadow) · f(A, R, N; l, v) · max(0, N·l)` per unit light factor, on the 0–255
//! scale. The factor π is the reference irradiance the networks' colours are predicted for
//! (radiance = f · cos · E with E = π W/m² per unit light factor): without it a white Lambert
//! surface facing the light would reach only 255/π, and the decoder would saturate every albedo
//! channel at 1 trying to reach the skin's brightness (a grey hand).
//!
//! Material decoder: the joint feature (64 × wS/8²) → three ×2 bilinear upsamplings with
//! weight-normalised convs (128, 64, 32 channels) → 7S outputs per slice `z`: albedo
//! `255·σ(·)` (3; the 0–255 scale of the teacher), roughness `r = σ(·)` mapped to **α = r²**
//! (clamped to ≥ 0.02), and a normal `normalize((0, 0, 1) + ·)` in the primitive's local frame
//! (the frame of the light and view features). Specular f0 is the dielectric 0.04 (skin).

use std::f64::consts::PI;

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::ggx;
use crate::joint_encoder::{JOINT_FEATURES, JointEncoder};
use crate::layers::{Freeze, WnConv2d, leaky_relu};
use crate::teacher::{LEVELS, UNet, resize};

/// Dielectric Fresnel reflectance at normal incidence used by the baseline.
pub const F0: f64 = 0.04;
/// Lower bound on α (keeps D finite for very smooth predictions).
pub const MIN_ALPHA: f64 = 0.02;
const DECODER_WIDTHS: [i64; 3] = [128, 64, 32];

/// Per-voxel material predicted by the decoder, `[B, ·, S, H, W]` channel-first per quantity.
#[derive(Debug)]
pub struct Material {
    /// 0–255 scale, `[B, 3, S, H, W]`.
    pub albedo: Tensor,
    /// GGX α, `[B, 1, S, H, W]`.
    pub alpha: Tensor,
    /// Unit normal in the primitive frame, `[B, 3, S, H, W]`.
    pub normal: Tensor,
}

#[derive(Debug)]
pub struct GgxBaseline {
    pub shadow: UNet,
    pub joint: JointEncoder,
    pub material: Vec<WnConv2d>,
    pub s: i64,
    pub slab: i64,
}

impl Freeze for GgxBaseline {
    fn freeze(&mut self, kind: Kind) {
        self.shadow.freeze(kind);
        self.joint.freeze(kind);
        self.material.iter_mut().for_each(|c| c.freeze(kind));
    }
}

impl GgxBaseline {
    pub fn new(path: &nn::Path, s: i64, slab: i64) -> GgxBaseline {
        let shadow = UNet::new(&(path / "shadow"), 7 * s, s, slab);
        let base = slab >> (LEVELS - 1);
        let joint = JointEncoder::new(&(path / "material_joint"), base);
        let mut material = Vec::new();
        let mut c_in = JOINT_FEATURES;
        for (i, &c) in DECODER_WIDTHS.iter().enumerate() {
            let res = base << (i + 1);
            material.push(WnConv2d::new(&(path / format!("material{i}")), c_in, c, 3, (res, res)));
            c_in = c;
        }
        material.push(WnConv2d::new(&(path / "material_out"), c_in, 7 * s, 3, (slab, slab)));
        GgxBaseline { shadow, joint, material, s, slab }
    }

    /// The pose-dependent material.
    pub fn material(&self, theta: &Tensor, kind: Kind) -> Material {
        let mut x = self.joint.forward_theta(theta).to_kind(kind);
        let n = self.material.len();
        for (i, conv) in self.material.iter().enumerate() {
            if i + 1 < n {
                x = leaky_relu(&conv.forward(&resize(&x, 2.0)));
            } else {
                x = conv.forward(&x);
            }
        }
        let sz = x.size();
        let x = x.view([sz[0], self.s, 7, sz[2], sz[3]]).transpose(1, 2); // [B, 7, S, H, W]
        let albedo = x.narrow(1, 0, 3).sigmoid() * 255.0;
        let r = x.narrow(1, 3, 1).sigmoid();
        let alpha = (&r * &r).clamp_min(MIN_ALPHA);
        let offset = x.narrow(1, 4, 3);
        let z = Tensor::from_slice(&[0.0f32, 0.0, 1.0]).to_kind(kind).to_device(x.device()).view([1, 3, 1, 1, 1]);
        let raw_n = offset + z;
        let normal = &raw_n / (&raw_n * &raw_n).sum_dim_intlist(&[1i64][..], true, kind).sqrt().clamp_min(1e-6);
        Material { albedo, alpha, normal }
    }

    /// OLAT colour `[B, 3S, H, W]` (slice-major `3z + c`) for a unit-intensity light, from the
    /// teacher features `[B, 7S, H, W]` (`[light 3S | view 3S | 1 − T S]`, directions slice-major)
    /// and θ. `transmittance` replaces σ(shadow) during the warm-up.
    pub fn colour(&self, features: &Tensor, theta: &Tensor, transmittance: Option<&Tensor>) -> Tensor {
        let s = self.s;
        let sz = features.size();
        let (b, h, w) = (sz[0], sz[2], sz[3]);
        let dirs = |from: i64| features.narrow(1, from, 3 * s).view([b, s, 3, h, w]).transpose(1, 2);
        let (l, v) = (dirs(0), dirs(3 * s));
        let m = self.material(theta, features.kind());
        let f0 = Tensor::from_slice(&[F0]).to_kind(features.kind()).to_device(features.device());
        let shaded = ggx::shade(&m.normal, &l, &v, &m.alpha, &f0, &(m.albedo / 255.0), 1) * (255.0 * PI);
        let vis = match transmittance {
            Some(t) => t.to_kind(features.kind()),
            None => self.shadow.forward(features, theta).sigmoid(),
        };
        (shaded * vis.unsqueeze(1)).transpose(1, 2).reshape([b, 3 * s, h, w])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, nn::VarStore};

    #[test]
    fn colour_is_zero_for_a_light_behind_and_positive_in_front() {
        tch::manual_seed(5);
        let vs = VarStore::new(Device::Cpu);
        let (s, slab) = (2, 16);
        let g = GgxBaseline::new(&vs.root(), s, slab);
        let theta = Tensor::zeros([1, 25], (Kind::Float, Device::Cpu));
        let mk = |lz: f32| {
            // Light and view directions per slice: light (0, 0, lz), view (0, 0, 1), 1 − T = 0.
            let mut ch = Vec::new();
            for _ in 0..s {
                ch.extend_from_slice(&[0.0f32, 0.0, lz]);
            }
            for _ in 0..s {
                ch.extend_from_slice(&[0.0f32, 0.0, 1.0]);
            }
            ch.extend(std::iter::repeat_n(0.0f32, s as usize));
            Tensor::from_slice(&ch).view([1, 7 * s, 1, 1]).expand([1, 7 * s, slab, slab], false).contiguous()
        };
        let ones = Tensor::ones([1, s, slab, slab], (Kind::Float, Device::Cpu));
        let front = g.colour(&mk(1.0), &theta, Some(&ones));
        let back = g.colour(&mk(-1.0), &theta, Some(&ones));
        assert_eq!(front.size(), vec![1, 3 * s, slab, slab]);
        // Normals start near +z (offsets are small), so a light from +z lights every voxel.
        assert!(front.min().double_value(&[]) > 0.0);
        assert!(back.abs().max().double_value(&[]) < 1e-3 * front.max().double_value(&[]));
        let m = g.material(&theta, Kind::Float);
        let norms = (&m.normal * &m.normal).sum_dim_intlist(&[1i64][..], false, Kind::Float);
        assert!((norms - 1.0).abs().max().double_value(&[]) < 1e-5);
        assert!(m.alpha.min().double_value(&[]) >= MIN_ALPHA - 1e-7);
    }

    #[test]
    fn a_white_lambert_voxel_facing_a_unit_light_reads_255() {
        // The networks' unit: under the reference irradiance a white Lambert surface facing the
        // light has radiance 1, i.e. 255. Make the decoder output albedo 1 (σ(20)), α = 1 and
        // the +z normal everywhere, then light and view along +z: C = 255 (diffuse) + 255π·F·D·G/4
        // with F = 0.04, D = 1/π, G = 1, i.e. 255 + 2.55.
        tch::manual_seed(3);
        let vs = VarStore::new(Device::Cpu);
        let (s, slab) = (2, 16);
        let g = GgxBaseline::new(&vs.root(), s, slab);
        let out = g.material.last().unwrap();
        tch::no_grad(|| {
            let _ = out.g.shallow_clone().fill_(0.0);
            let b = out.bias.size();
            let per_slice = Tensor::from_slice(&[20.0f32, 20.0, 20.0, 20.0, 0.0, 0.0, 0.0]);
            let bias = per_slice.repeat([s]).view([7 * s, 1, 1]).expand(&b[..], false);
            out.bias.shallow_clone().copy_(&bias);
        });
        let mut ch = Vec::new();
        for _ in 0..2 * s {
            ch.extend_from_slice(&[0.0f32, 0.0, 1.0]);
        }
        ch.extend(std::iter::repeat_n(0.0f32, s as usize));
        let features = Tensor::from_slice(&ch).view([1, 7 * s, 1, 1]).expand([1, 7 * s, slab, slab], false);
        let ones = Tensor::ones([1, s, slab, slab], (Kind::Float, Device::Cpu));
        let theta = Tensor::zeros([1, 25], (Kind::Float, Device::Cpu));
        let c = g.colour(&features.contiguous(), &theta, Some(&ones));
        let want = 255.0 + 255.0 * F0 / 4.0;
        let (lo, hi) = (c.min().double_value(&[]), c.max().double_value(&[]));
        assert!((lo - want).abs() < 0.05 && (hi - want).abs() < 0.05, "{lo}..{hi} vs {want}");
    }
}
