//! The GGX baseline (paper Table 1; `docs/ARCHITECTURE.md`, "GGX baseline"): the teacher's U-Net
//! predicts only the shadow logit per voxel; a **material map** holds per voxel an albedo, a
//! roughness, a specular reflectance and a normal offset, learned like a texture on the
//! primitives and the same for every pose (a material does not change when the hand bends; the
//! primitives carry it with the surface); the colour is shaded with the GGX BRDF under the same
//! light: `C = 255 · π · σ(shadow) · f(A, R, F0, N; l, v) · max(0, N·l)` per unit light factor, on
//! the 0–255 scale. The factor π is the reference irradiance the networks' colours are predicted
//! for (radiance = f · cos · E with E = π W/m² per unit light factor): without it a white Lambert
//! surface facing the light would reach only 255/π, and the albedo would saturate at 1 in every
//! channel trying to reach the skin's brightness (a grey hand).
//!
//! Material map `[8S, slab, slab]`, 8 values per slice `z`: albedo `255·σ(·)` (3; the 0–255
//! scale of the teacher), roughness `r = σ(·)` mapped to **α = r²** (clamped to ≥ 0.02), specular
//! reflectance at normal incidence `F0 = 0.08·σ(·)` (dielectrics; skin ≈ 0.028), and a normal
//! `normalize((0, 0, 1) + 0.5·tanh(·))` in the primitive's local frame (the frame of the light
//! and view features, whose +z is the surface normal where the primitive sits).
//!
//! The **traced** GGX ([`GgxBaseline::traced`]) has no shadow U-Net: its colour is the shading
//! alone, and the renderer multiplies its image by the light's pixel visibility traced against
//! the posed meshes, as for the traced teacher (it scatters nothing: its second half is zero).

use std::f64::consts::PI;

use tch::nn;
use tch::{Kind, Tensor};

use crate::ggx;
use crate::layers::Freeze;
use crate::teacher::UNet;

/// Lower bound on α (keeps D finite for very smooth predictions).
pub const MIN_ALPHA: f64 = 0.02;
/// Upper bound of the specular reflectance F0 (dielectrics).
pub const MAX_F0: f64 = 0.08;
/// Values per slice of the material map.
pub const MATERIAL_CHANNELS: i64 = 8;
/// The stored map is multiplied by this before use: the optimiser moves each stored value by
/// about its learning rate per step whatever the gradient's scale, so a per-voxel texture at the
/// networks' learning rate (5e-4) could move its logits by only 0.4 in 800 steps; with the gain
/// they move as far as a network's outputs do.
pub const MAP_GAIN: f64 = 25.0;

/// Per-voxel material, `[1, ·, S, H, W]` channel-first per quantity.
#[derive(Debug)]
pub struct Material {
    /// 0–255 scale, `[1, 3, S, H, W]`.
    pub albedo: Tensor,
    /// GGX α, `[1, 1, S, H, W]`.
    pub alpha: Tensor,
    /// Specular reflectance at normal incidence, `[1, 1, S, H, W]`.
    pub f0: Tensor,
    /// Unit normal in the primitive frame, `[1, 3, S, H, W]`.
    pub normal: Tensor,
}

#[derive(Debug)]
pub struct GgxBaseline {
    /// The shadow U-Net (`None` for the traced GGX, whose shadows are traced per pixel).
    pub shadow: Option<UNet>,
    /// The material map `[8S, slab, slab]` (see the module doc), stored ÷ [`MAP_GAIN`].
    pub material: Tensor,
    pub s: i64,
    pub slab: i64,
}

impl Freeze for GgxBaseline {
    fn freeze(&mut self, kind: Kind) {
        if let Some(u) = self.shadow.as_mut() {
            u.freeze(kind);
        }
    }
}

impl GgxBaseline {
    /// The shadow U-Net under `path / "shadow"` and the material map `path / "material_map"`
    /// (zeros: albedo ½, roughness ½, F0 0.04, the primitive's normal).
    pub fn new(path: &nn::Path, s: i64, slab: i64) -> GgxBaseline {
        let shadow = Some(UNet::new(&(path / "shadow"), 7 * s, s, slab));
        let material = path.zeros("material_map", &[MATERIAL_CHANNELS * s, slab, slab]);
        GgxBaseline { shadow, material, s, slab }
    }

    /// The traced GGX: the material map alone, shadowed by the traced pixel visibility.
    pub fn traced(path: &nn::Path, s: i64, slab: i64) -> GgxBaseline {
        let material = path.zeros("material_map", &[MATERIAL_CHANNELS * s, slab, slab]);
        GgxBaseline { shadow: None, material, s, slab }
    }

    /// σ(shadow logit) `[B, S, H, W]`, or ones for the traced GGX.
    pub fn visibility(&self, features: &Tensor, theta: &Tensor) -> Tensor {
        match &self.shadow {
            Some(u) => u.forward(features, theta).sigmoid(),
            None => {
                let sz = features.size();
                Tensor::ones([sz[0], self.s, sz[2], sz[3]], (features.kind(), features.device()))
            }
        }
    }

    /// The material in `kind`.
    pub fn material(&self, kind: Kind) -> Material {
        let (s, slab) = (self.s, self.slab);
        let x = (&self.material * MAP_GAIN).to_kind(kind).view([1, s, MATERIAL_CHANNELS, slab, slab]).transpose(1, 2);
        let albedo = x.narrow(1, 0, 3).sigmoid() * 255.0;
        let r = x.narrow(1, 3, 1).sigmoid();
        let alpha = (&r * &r).clamp_min(MIN_ALPHA);
        let f0 = x.narrow(1, 4, 1).sigmoid() * MAX_F0;
        let offset = x.narrow(1, 5, 3).tanh() * 0.5;
        let z = Tensor::from_slice(&[0.0f32, 0.0, 1.0]).to_kind(kind).to_device(x.device()).view([1, 3, 1, 1, 1]);
        let raw_n = offset + z;
        let normal = &raw_n / (&raw_n * &raw_n).sum_dim_intlist(&[1i64][..], true, kind).sqrt().clamp_min(1e-6);
        Material { albedo, alpha, f0, normal }
    }

    /// How far the material map is from smooth: the mean squared difference of its logits (× the
    /// gain, the values the material is computed from) between neighbouring voxels along the
    /// slab's two sides and between a voxel and the one behind it (the next slice), summed over
    /// the three directions. Neighbours across a primitive's border are neighbours on the hand's
    /// surface too (the slab lays the primitives out in the order of their UV cells).
    pub fn roughness_of_map(&self) -> Tensor {
        let (s, slab) = (self.s, self.slab);
        let x = (&self.material * MAP_GAIN).view([s, MATERIAL_CHANNELS, slab, slab]);
        let step = |dim: i64, n: i64| (x.narrow(dim, 1, n - 1) - x.narrow(dim, 0, n - 1)).square().mean(x.kind());
        let across = step(2, slab) + step(3, slab);
        if s > 1 { across + step(0, s) } else { across }
    }

    /// OLAT colour `[B, 3S, H, W]` (slice-major `3z + c`) for a unit light factor, from the
    /// teacher features `[B, 7S, H, W]` (`[light 3S | view 3S | 1 − T S]`, directions slice-major)
    /// and θ (the shadow's input). `transmittance` replaces σ(shadow) during the warm-up.
    pub fn colour(&self, features: &Tensor, theta: &Tensor, transmittance: Option<&Tensor>) -> Tensor {
        let s = self.s;
        let sz = features.size();
        let (b, h, w) = (sz[0], sz[2], sz[3]);
        let dirs = |from: i64| features.narrow(1, from, 3 * s).view([b, s, 3, h, w]).transpose(1, 2);
        let (l, v) = (dirs(0), dirs(3 * s));
        let m = self.material(features.kind());
        let shaded = ggx::shade(&m.normal, &l, &v, &m.alpha, &m.f0, &(m.albedo / 255.0), 1) * (255.0 * PI);
        let vis = match transmittance {
            Some(t) => t.to_kind(features.kind()),
            None => self.visibility(features, theta),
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
        let m = g.material(Kind::Float);
        let norms = (&m.normal * &m.normal).sum_dim_intlist(&[1i64][..], false, Kind::Float);
        assert!((norms - 1.0).abs().max().double_value(&[]) < 1e-5);
        assert!(m.alpha.min().double_value(&[]) >= MIN_ALPHA - 1e-7);
    }

    #[test]
    fn a_white_lambert_voxel_facing_a_unit_light_reads_255() {
        // The networks' unit: under the reference irradiance a white Lambert surface facing the
        // light has radiance 1, i.e. 255. Albedo 1 (σ(20)), α = 1, F0 = 0.08·σ(0) = 0.04 and the
        // +z normal everywhere, light and view along +z: C = 255 (diffuse) + 255π·F·D·G/4 with
        // D = 1/π, G = 1, i.e. 255 + 255·0.04/4.
        let vs = VarStore::new(Device::Cpu);
        let (s, slab) = (2, 16);
        let g = GgxBaseline::new(&vs.root(), s, slab);
        tch::no_grad(|| {
            let per_slice = Tensor::from_slice(&[20.0f32, 20.0, 20.0, 20.0, 0.0, 0.0, 0.0, 0.0]) / MAP_GAIN;
            let map = per_slice
                .repeat([s])
                .view([MATERIAL_CHANNELS * s, 1, 1])
                .expand([MATERIAL_CHANNELS * s, slab, slab], false);
            g.material.shallow_clone().copy_(&map);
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
        let want = 255.0 + 255.0 * 0.04 / 4.0;
        let (lo, hi) = (c.min().double_value(&[]), c.max().double_value(&[]));
        assert!((lo - want).abs() < 0.05 && (hi - want).abs() < 0.05, "{lo}..{hi} vs {want}");
    }

    #[test]
    fn map_roughness_is_zero_when_constant_and_its_gradient_matches_finite_differences() {
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let mut g = GgxBaseline::new(&vs.root(), 2, 8);
        let _ = g.material.requires_grad_(false).fill_(0.3);
        assert!(g.roughness_of_map().double_value(&[]).abs() < 1e-12);
        // A ramp along one side: every step there is 0.1 × gain; none along the others.
        let ramp = Tensor::arange(8, (Kind::Float, tch::Device::Cpu)).view([1, 1, 8]) * 0.1;
        g.material = ramp.expand([16, 8, 8], false).contiguous();
        let expected = (0.1 * MAP_GAIN).powi(2);
        assert!((g.roughness_of_map().double_value(&[]) - expected).abs() < 1e-3 * expected);
        // Autograd against central differences on a random map, in double precision.
        let base = Tensor::randn([16, 8, 8], (Kind::Double, tch::Device::Cpu)) * 0.1;
        g.material = base.set_requires_grad(true);
        let r = g.roughness_of_map();
        r.backward();
        let grad = g.material.grad();
        for i in [0i64, 37, 101, 555, 1023] {
            let e = 1e-6;
            let mut bump = |d: f64| {
                let m = base.detach().view([-1]).copy();
                let _ = m.get(i).fill_(base.view([-1]).double_value(&[i]) + d);
                g.material = m.view([16, 8, 8]);
                g.roughness_of_map().double_value(&[])
            };
            let fd = (bump(e) - bump(-e)) / (2.0 * e);
            let ad = grad.view([-1]).double_value(&[i]);
            assert!((fd - ad).abs() <= 1e-5 * ad.abs().max(1.0), "voxel {i}: autograd {ad}, finite differences {fd}");
        }
    }

    #[test]
    fn the_material_is_bounded() {
        tch::manual_seed(2);
        let vs = VarStore::new(Device::Cpu);
        let g = GgxBaseline::new(&vs.root(), 2, 16);
        tch::no_grad(|| {
            let _ = g.material.shallow_clone().normal_(0.0, 30.0);
        });
        let m = g.material(Kind::Float);
        assert!(m.albedo.min().double_value(&[]) >= 0.0 && m.albedo.max().double_value(&[]) <= 255.0);
        assert!(m.f0.max().double_value(&[]) <= MAX_F0 + 1e-9 && m.alpha.min().double_value(&[]) >= MIN_ALPHA - 1e-7);
        // Offsets of at most 0.5 per axis keep every normal within 55° of the primitive's +z
        // (the extreme (0.5, 0.5, 0.5) has z = 1/√3).
        assert!(m.normal.narrow(1, 2, 1).min().double_value(&[]) > 0.577);
    }
}
