//! The OLAT teacher U-Net (`docs/ARCHITECTURE.md`, "The teacher").
//!
//! Input: the per-voxel features of one (pose, camera, light) in slab layout, `[B, 7S, wS, wS]`
//! (`[light 3S | view 3S | 1 − T S]`). Encoder: 4 levels at resolutions `wS / 2^k` taking
//! (7S, 64, 64, 64) channels to 64, bilinear ×½ between levels. The joint feature (64 channels at
//! the bottleneck resolution `wS / 8`) is concatenated at the bottleneck. Decoder: 4 levels with
//! (128, 128, 128, 4S) output channels, bilinear ×2 and skip connections. Output per depth slice
//! `z`: channel `4z` is the shadow logit and `4z+1..4z+3` the raw RGB `T`; the OLAT voxel colour is
//! `C = σ(shadow) · ReLU(λs·T + λb) · intensity` with λs = 25, λb = 100 on a 0–255 linear scale.
//!
//! The **traced** teacher ([`OlatTeacher::traced`]) has no shadow branch: per slice `6z..6z+2`
//! is the raw RGB of the directly lit colour `ReLU(λs·T + λb)` and `6z+3..6z+5` that of the
//! scattered colour `ReLU(λs·T + λb_scatter)`; the renderer multiplies the directly lit image by
//! each pixel's traced visibility and adds the scattered image (`rh_volume::pixel_shadow`).

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::joint_encoder::JointEncoder;
use crate::layers::{Freeze, WnConv2d, decoder_layer, leaky_relu, like, resize};

/// Colour scale and bias of the teacher output (0–255 scale).
pub const LAMBDA_S: f64 = 25.0;
pub const LAMBDA_B: f64 = 100.0;
/// Bias of the traced teacher's scattered colour: light that reaches a voxel through the skin
/// starts at a quarter of the directly lit colour's.
pub const LAMBDA_B_SCATTER: f64 = 25.0;

/// Encoder and decoder widths from the supplementary material.
pub const ENCODER_WIDTH: i64 = 64;
pub const DECODER_WIDTH: i64 = 128;
/// Encoder/decoder levels; the bottleneck is at `slab / 2^(LEVELS-1)`.
pub const LEVELS: usize = 4;

/// `x` itself (the same values and, through autograd, the same gradient), but its gradient
/// arrives as a dense tensor. Concatenation hands each input a channel slice of the output's
/// gradient, and the bilinear upsample's backward takes its slow, generic path on such a strided
/// tensor (about 3× the time of its channels-last kernel at the U-Net's top level); a
/// multiplication by one (exact in IEEE arithmetic) writes the slice out densely, in the
/// gradient's own layout, in one pass. Without autograd it is skipped.
pub fn dense_gradient(x: Tensor) -> Tensor {
    if x.requires_grad() { x * 1.0 } else { x }
}

/// The U-Net shared by the teacher and the GGX baseline: features `[B, C_in, wS, wS]` and θ in,
/// `[B, C_out, wS, wS]` out.
#[derive(Debug)]
pub struct UNet {
    pub joint: JointEncoder,
    pub encoder: Vec<WnConv2d>,
    pub decoder: Vec<WnConv2d>,
    /// Slab side `wS`.
    pub slab: i64,
}

/// The teacher network: a U-Net from 7S feature channels to 4S outputs (6S when traced).
#[derive(Debug)]
pub struct OlatTeacher {
    pub unet: UNet,
    /// Voxels per primitive side `S`.
    pub s: i64,
    /// Slab side `wS`.
    pub slab: i64,
    /// Directly lit and scattered colours for a traced visibility, instead of a learned shadow.
    pub traced: bool,
}

impl Freeze for UNet {
    fn freeze(&mut self, kind: tch::Kind) {
        self.joint.freeze(kind);
        self.encoder.iter_mut().chain(self.decoder.iter_mut()).for_each(|c| c.freeze(kind));
    }
}

impl Freeze for OlatTeacher {
    fn freeze(&mut self, kind: tch::Kind) {
        self.unet.freeze(kind);
    }
}

impl UNet {
    /// `slab` = wS must be divisible by 8 (every preset's slab is; configs are validated before
    /// networks are built).
    pub fn new(path: &nn::Path, c_in: i64, c_out: i64, slab: i64) -> UNet {
        assert!(slab % 8 == 0, "slab side must be divisible by 8");
        let res = |k: usize| slab >> k;
        let enc_in = [c_in, ENCODER_WIDTH, ENCODER_WIDTH, ENCODER_WIDTH];
        let encoder = (0..LEVELS)
            .map(|k| WnConv2d::new(&(path / format!("enc{k}")), enc_in[k], ENCODER_WIDTH, 3, (res(k), res(k))))
            .collect();
        // Decoder level k (from the bottleneck up): input = previous output (+ skip).
        let dec_out = [DECODER_WIDTH, DECODER_WIDTH, DECODER_WIDTH, c_out];
        let mut decoder = Vec::new();
        for (i, &out) in dec_out.iter().enumerate() {
            let level = LEVELS - 1 - i;
            let c_in = if i == 0 {
                ENCODER_WIDTH + crate::joint_encoder::JOINT_FEATURES
            } else {
                DECODER_WIDTH + ENCODER_WIDTH
            };
            decoder.push(WnConv2d::new(&(path / format!("dec{level}")), c_in, out, 3, (res(level), res(level))));
        }
        UNet { joint: JointEncoder::new(&(path / "joint"), slab >> (LEVELS - 1)), encoder, decoder, slab }
    }

    pub fn forward(&self, features: &Tensor, theta: &Tensor) -> Tensor {
        self.forward_joint(features, &self.joint.forward_theta(theta))
    }

    /// [`UNet::forward`] with the joint feature `[B, 64, wS/8, wS/8]` of θ already computed.
    /// Frozen decoder levels write their bias, activation and the ×2 before the next level in
    /// one pass (`WnConv2d::forward_frozen_upsampled`).
    pub fn forward_joint(&self, features: &Tensor, joint: &Tensor) -> Tensor {
        self.forward_with(features, joint, true)
    }

    /// [`UNet::forward_joint`] with every bias, activation and ×2 as separate operators: what the
    /// one-pass form is compared against.
    pub fn forward_joint_composed(&self, features: &Tensor, joint: &Tensor) -> Tensor {
        self.forward_with(features, joint, false)
    }

    fn forward_with(&self, features: &Tensor, joint: &Tensor, one_pass: bool) -> Tensor {
        let mut skips = Vec::with_capacity(LEVELS);
        let mut x = features.shallow_clone();
        for (k, conv) in self.encoder.iter().enumerate() {
            if k > 0 {
                x = resize(&x, 0.5);
            }
            x = leaky_relu(&conv.forward(&x));
            skips.push(x.shallow_clone());
        }
        x = Tensor::cat(&[x.shallow_clone(), like(&joint.to_kind(features.kind()), &x)], 1);
        // Every decoder level but the last is followed by a ×2; `upsampled`: `x` carries it.
        let mut upsampled = false;
        for (i, conv) in self.decoder.iter().enumerate() {
            if i > 0 {
                let up = if upsampled { x } else { resize(&x, 2.0) };
                x = Tensor::cat(&[dense_gradient(up), skips[LEVELS - 1 - i].shallow_clone()], 1);
            }
            (x, upsampled) = decoder_layer(conv, &x, i + 1 == self.decoder.len(), one_pass);
        }
        x
    }
}

impl OlatTeacher {
    pub fn new(path: &nn::Path, s: i64, slab: i64) -> OlatTeacher {
        OlatTeacher { unet: UNet::new(path, 7 * s, 4 * s, slab), s, slab, traced: false }
    }

    /// The traced teacher: 6S outputs, the directly lit and the scattered colour of each voxel.
    pub fn traced(path: &nn::Path, s: i64, slab: i64) -> OlatTeacher {
        OlatTeacher { unet: UNet::new(path, 7 * s, 6 * s, slab), s, slab, traced: true }
    }

    /// Raw network output `[B, 4S, wS, wS]` (shadow logit and raw RGB per slice).
    pub fn forward_raw(&self, features: &Tensor, theta: &Tensor) -> Tensor {
        self.unet.forward(features, theta)
    }

    /// Splits the raw output into (shadow logit `[B, S, H, W]`, raw RGB `[B, 3S, H, W]` ordered
    /// slice-major: channel `3z + c`).
    pub fn split(&self, raw: &Tensor) -> (Tensor, Tensor) {
        let sz = raw.size();
        let r = raw.view([sz[0], self.s, 4, sz[2], sz[3]]);
        let shadow = r.select(2, 0);
        let rgb = r.narrow(2, 1, 3).reshape([sz[0], 3 * self.s, sz[2], sz[3]]);
        (shadow, rgb)
    }

    /// OLAT voxel colour `[B, 3S, H, W]` on the 0–255 scale for a unit-intensity light.
    /// `transmittance` (`[B, S, H, W]`, the physical deep-shadow T) replaces σ(shadow) when given
    /// (the warm-up of the first steps).
    ///
    /// The traced teacher ignores `transmittance` and gives `[B, 6S, H, W]`: the directly lit
    /// colour's 3S channels (slice-major), then the scattered colour's.
    pub fn colour(&self, raw: &Tensor, transmittance: Option<&Tensor>) -> Tensor {
        if self.traced {
            let sz = raw.size();
            let r = raw.view([sz[0], self.s, 6, sz[2], sz[3]]);
            let part = |from: i64, bias: f64| {
                (r.narrow(2, from, 3) * LAMBDA_S + bias).relu().reshape([sz[0], 3 * self.s, sz[2], sz[3]])
            };
            return Tensor::cat(&[part(0, LAMBDA_B), part(3, LAMBDA_B_SCATTER)], 1);
        }
        let (shadow, rgb) = self.split(raw);
        let vis = match transmittance {
            Some(t) => t.to_kind(rgb.kind()),
            None => shadow.sigmoid(),
        };
        let sz = rgb.size();
        let c = (rgb * LAMBDA_S + LAMBDA_B).relu().view([sz[0], self.s, 3, sz[2], sz[3]]);
        (c * vis.unsqueeze(2)).view([sz[0], 3 * self.s, sz[2], sz[3]])
    }
}

/// Convenience for tests: a zero feature batch.
pub fn zero_features(batch: i64, s: i64, slab: i64) -> Tensor {
    Tensor::zeros([batch, 7 * s, slab, slab], (Kind::Float, tch::Device::Cpu))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, nn::VarStore};

    fn conv_params(ci: i64, co: i64, k: i64, hw: i64) -> i64 {
        co * ci * k * k + co + co * hw * hw
    }

    #[test]
    fn the_frozen_u_net_s_one_pass_upsampling_keeps_the_composed_values() {
        tch::manual_seed(14);
        let vs = VarStore::new(Device::Cpu);
        let mut net = OlatTeacher::new(&vs.root(), 2, 16);
        crate::layers::randomise_untied_biases(&vs, 0.5);
        let x = Tensor::randn([2, 14, 16, 16], (Kind::Float, Device::Cpu));
        let theta = Tensor::randn([2, 25], (Kind::Float, Device::Cpu)) * 0.3;
        for kind in [Kind::Float, Kind::BFloat16] {
            net.freeze(kind);
            let xi = crate::layers::channels_last(&x.to_kind(kind));
            assert!(net.unet.decoder.iter().all(|l| l.is_frozen_for(&xi)), "{kind:?}: the frozen path serves");
            let (fast, composed) = tch::no_grad(|| {
                let j = net.unet.joint.forward_theta(&theta.to_kind(kind));
                (net.unet.forward_joint(&xi, &j), net.unet.forward_joint_composed(&xi, &j))
            });
            assert_eq!(fast.size(), vec![2, 8, 16, 16], "{kind:?}");
            let (fast, composed) = (fast.to_kind(Kind::Float), composed.to_kind(Kind::Float));
            let err = (&fast - &composed).abs().max().double_value(&[]);
            let scale = composed.abs().max().double_value(&[]);
            let tol = if kind == Kind::Float { 1e-5 } else { 1e-2 };
            assert!(err <= tol * scale, "{kind:?}: {err} against {scale}");
        }
    }

    #[test]
    fn dense_gradient_changes_neither_values_nor_gradients() {
        tch::manual_seed(4);
        for kind in [Kind::Float, Kind::BFloat16] {
            let x0 =
                crate::layers::channels_last(&Tensor::randn([1, 6, 4, 4], (Kind::Float, Device::Cpu)).to_kind(kind));
            let skip =
                crate::layers::channels_last(&Tensor::randn([1, 3, 8, 8], (Kind::Float, Device::Cpu)).to_kind(kind));
            let run = |dense: bool| {
                let x = x0.detach().copy().set_requires_grad(true);
                let up = resize(&x, 2.0);
                let up = if dense { dense_gradient(up) } else { up };
                let y = Tensor::cat(&[up, skip.shallow_clone()], 1);
                let w = (Tensor::arange(y.numel() as i64, (Kind::Float, Device::Cpu)).reshape(y.size()) * 0.37).cos();
                (y.to_kind(Kind::Float) * w).sum(Kind::Float).backward();
                (y, x.grad())
            };
            let ((y, g), (y_ref, g_ref)) = (run(true), run(false));
            assert!(y.equal(&y_ref), "{kind:?}: the same values");
            assert!(g.equal(&g_ref), "{kind:?}: the same gradient");
        }
        // Without autograd the tensor passes through untouched.
        let x = Tensor::ones([2, 2], (Kind::Float, Device::Cpu));
        assert_eq!(dense_gradient(x.shallow_clone()).data_ptr(), x.data_ptr());
    }

    #[test]
    fn paper_preset_shapes_and_parameter_count() {
        let (s, slab) = (8, 512);
        let vs = VarStore::new(Device::Cpu);
        let t = OlatTeacher::new(&vs.root(), s, slab);
        let enc = conv_params(56, 64, 3, 512)
            + conv_params(64, 64, 3, 256)
            + conv_params(64, 64, 3, 128)
            + conv_params(64, 64, 3, 64);
        let dec = conv_params(128, 128, 3, 64)
            + conv_params(192, 128, 3, 128)
            + conv_params(192, 128, 3, 256)
            + conv_params(192, 32, 3, 512);
        let joint_block = |ci, co| conv_params(ci, co, 3, 64) + conv_params(co, co, 3, 64) + conv_params(ci, co, 1, 64);
        let joint = joint_block(25, 16) + joint_block(16, 64);
        assert_eq!(crate::layers::parameter_count(&vs), enc + dec + joint);
        // A forward pass at the tiny preset slab (16²) checks the wiring end to end.
        let vs = VarStore::new(Device::Cpu);
        let t_tiny = OlatTeacher::new(&vs.root(), 4, 16);
        let raw = t_tiny.forward_raw(&zero_features(2, 4, 16), &Tensor::zeros([2, 25], (Kind::Float, Device::Cpu)));
        assert_eq!(raw.size(), vec![2, 16, 16, 16]);
        let c = t_tiny.colour(&raw, None);
        assert_eq!(c.size(), vec![2, 12, 16, 16]);
        assert_eq!(t.unet.joint.resolution, 64);
    }

    #[test]
    fn colour_follows_the_formula() {
        let vs = VarStore::new(Device::Cpu);
        let t = OlatTeacher::new(&vs.root(), 2, 8);
        // One voxel column: slice 0 = (shadow 0, rgb -5, 0, 1), slice 1 = (shadow 2, rgb 0.2, 0.4, -1).
        let raw = Tensor::from_slice(&[0.0f32, -5.0, 0.0, 1.0, 2.0, 0.2, 0.4, -1.0]).view([1, 8, 1, 1]);
        let c = t.colour(&raw, None).view([-1]);
        let sig = |x: f64| 1.0 / (1.0 + (-x).exp());
        let expect = [
            0.5 * (25.0f64 * -5.0 + 100.0).max(0.0),
            0.5 * 100.0,
            0.5 * 125.0,
            sig(2.0) * 105.0,
            sig(2.0) * 110.0,
            sig(2.0) * 75.0,
        ];
        for (i, e) in expect.iter().enumerate() {
            assert!((c.double_value(&[i as i64]) - e).abs() < 1e-3, "{i}");
        }
        let tr = Tensor::from_slice(&[1.0f32, 0.0]).view([1, 2, 1, 1]);
        let c = t.colour(&raw, Some(&tr)).view([-1]);
        assert!((c.double_value(&[2]) - 125.0).abs() < 1e-3 && c.double_value(&[4]).abs() < 1e-6);
    }

    #[test]
    fn the_traced_colour_follows_its_formula() {
        let vs = VarStore::new(Device::Cpu);
        let t = OlatTeacher::traced(&vs.root(), 2, 8);
        let raw = t.unet.forward(&zero_features(1, 2, 8), &Tensor::zeros([1, 25], (Kind::Float, Device::Cpu)));
        assert_eq!(raw.size(), vec![1, 12, 8, 8]);
        // Slice 0: direct (-5, 0, 1), scattered (0, 2, -2); slice 1: direct (0.2, 0.4, -1), scattered
        // (1, -1, 0).
        let v = [-5.0f32, 0.0, 1.0, 0.0, 2.0, -2.0, 0.2, 0.4, -1.0, 1.0, -1.0, 0.0];
        let c = t.colour(&Tensor::from_slice(&v).view([1, 12, 1, 1]), None).view([-1]);
        let f = |x: f32, b: f64| (25.0 * x as f64 + b).max(0.0);
        let want = [
            f(-5.0, 100.0),
            f(0.0, 100.0),
            f(1.0, 100.0),
            f(0.2, 100.0),
            f(0.4, 100.0),
            f(-1.0, 100.0),
            f(0.0, 25.0),
            f(2.0, 25.0),
            f(-2.0, 25.0),
            f(1.0, 25.0),
            f(-1.0, 25.0),
            f(0.0, 25.0),
        ];
        for (i, w) in want.iter().enumerate() {
            assert!((c.double_value(&[i as i64]) - w).abs() < 1e-3, "{i}: {} against {w}", c.double_value(&[i as i64]));
        }
    }
}
