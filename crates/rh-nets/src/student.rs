//! The student (`docs/ARCHITECTURE.md`, "The student" and "Transfer head"): relights the whole hand for one environment map in one pass.
//!
//! Input `[B, 76, U, U]` in UV space: visibility-aware diffuse (3) and specular (3 Phong lobes ×
//! RGB = 9) features, plus the 64-channel joint feature at resolution U. An 8-layer CNN with
//! channels (76, 256, 256, 128, 128, 64, 64, 32, 3S) decodes it to the RGB slab `[B, 3S, wS, wS]`;
//! the slab is `wS = 4U` at the `cpu` and `paper` presets (2U at `tiny`), so the decoder
//! upsamples bilinearly ×2 before its 3rd and 5th layers (only the 3rd at ratio 2). Output colour `C = ReLU(λs·T + λb)`, 0–255 scale, like the teacher's
//! (the paper's code writes `ReLU(λs·T) + λb`; with λb = 100 that floor would keep the student from
//! rendering anything darker than 100/255 of the reference white, i.e. from rendering shadows,
//! so the bias goes inside the ReLU as in the teacher: the output starts at 100 and can reach 0).
//!
//! **Transfer head** (`transfer = true`, our default; the plain head above is the paper's): the
//! last layer has 6S channels, `T_a` and `T_r`, and
//!
//! `C = ReLU( ReLU(λs·T_a + λb) ⊙ 4·↑d + λs·T_r )`,
//!
//! `d` the diffuse feature (visibility-aware `Σ V cos E / Σ E` per channel) upsampled bilinearly
//! to the slab and repeated over the S slices. `4d = 1` on an unshadowed surface under a uniform
//! map, so `ReLU(λs·T_a + λb)` is the voxel's colour under uniform light (an effective albedo,
//! 100/255 at the start) and the light's colour and shadows reach the output multiplicatively,
//! as they do in the teacher (whose OLAT colour is multiplied by the light's); `T_r` adds what
//! is not proportional to the diffuse irradiance (highlights, light bled from elsewhere). With
//! the plain head the network must carry a map's colour through its nonlinearities and, trained
//! on a few captured maps, learns their colour balance instead: under held-out maps its images
//! were tinted (about twice the teacher's error; `docs/ARCHITECTURE.md`, "Transfer head").

use tch::Tensor;
use tch::nn::{self, Module};

use crate::joint_encoder::JointEncoder;
use crate::layers::{Freeze, WnConv2d, decoder_layer, leaky_relu, like, resize};
use crate::teacher::{LAMBDA_B, LAMBDA_S};

/// Lighting feature channels: diffuse 3 + specular 9.
pub const LIGHT_FEATURES: i64 = 12;
/// The paper's decoder widths after the 76-channel input (the last, 3S, is added per preset).
pub const WIDTHS: [i64; 7] = [256, 256, 128, 128, 64, 64, 32];
/// The fast decoder's widths: every layer of [`WIDTHS`] halved, about a quarter of the
/// arithmetic (2.6 against 9.6 GFLOP per frame at `cpu`).
pub const FAST_WIDTHS: [i64; 7] = [128, 128, 64, 64, 32, 32, 16];

/// Which texture decoder a student (or DRAM) has: the paper's, or the fast one for CPUs, where
/// the paper's 9.6 GFLOP per frame does not fit a real-time frame beside the frame's other
/// stages (`docs/ARCHITECTURE.md`, "Fast decoder"). Same layers, upsamplings and heads; only the
/// widths differ.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Decoder {
    #[default]
    Paper,
    Fast,
}

impl Decoder {
    /// The hidden widths after the input.
    pub fn widths(self) -> &'static [i64; 7] {
        match self {
            Decoder::Paper => &WIDTHS,
            Decoder::Fast => &FAST_WIDTHS,
        }
    }

    /// The decoder a new run gets on this machine: the paper's on a CUDA device, the fast one on
    /// every CPU. On a CPU the paper's decoder does not fit a real-time frame: in fp32 (AVX2
    /// only) it alone costs more than the budget, with AVX-512-BF16 dot products its two-hand
    /// frame missed the budget, and with AMX-BF16 matrix units it takes twice the fast one's
    /// time in the frame; and the fast student, trained for more steps in a similar time,
    /// scores better under held-out maps (`docs/ARCHITECTURE.md`, "Fast decoder").
    pub fn machine_default() -> Decoder {
        if tch::Cuda::is_available() { Decoder::Paper } else { Decoder::Fast }
    }

    /// The other decoder: the fast one for the paper's and the other way round.
    pub fn other(self) -> Decoder {
        match self {
            Decoder::Paper => Decoder::Fast,
            Decoder::Fast => Decoder::Paper,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Decoder::Paper => "paper",
            Decoder::Fast => "fast",
        }
    }
}

/// Layers (0-based) that may be preceded by a bilinear ×2 upsampling, in order of use.
pub const UPSAMPLE_BEFORE: [usize; 2] = [2, 4];

/// The student network.
#[derive(Debug)]
pub struct Student {
    pub joint: JointEncoder,
    pub layers: Vec<WnConv2d>,
    pub s: i64,
    pub uv: i64,
    /// Layers preceded by a ×2 upsampling (a prefix of [`UPSAMPLE_BEFORE`]).
    pub upsample_before: Vec<usize>,
    /// Whether the head is the transfer head (see the module doc).
    pub transfer: bool,
    /// The decoder's widths.
    pub decoder: Decoder,
}

/// `4d = 1` on an unshadowed surface under a uniform map (see the module doc).
pub const DIFFUSE_GAIN: f64 = 4.0;

impl Freeze for Student {
    fn freeze(&mut self, kind: tch::Kind) {
        self.joint.freeze(kind);
        self.layers.iter_mut().for_each(|c| c.freeze(kind));
    }
}

impl Student {
    /// `uv` = U, the student feature resolution; `slab` = wS must be U, 2U or 4U (every preset's
    /// is; configs are validated before networks are built); `transfer` picks the head and
    /// `kind` the decoder's widths.
    pub fn new(path: &nn::Path, s: i64, uv: i64, slab: i64, transfer: bool, kind: Decoder) -> Student {
        let out = if transfer { 6 * s } else { 3 * s };
        let (layers, upsample_before) =
            decoder(path, LIGHT_FEATURES + crate::joint_encoder::JOINT_FEATURES, out, uv, slab, kind);
        Student {
            joint: JointEncoder::new(&(path / "joint"), uv),
            layers,
            s,
            uv,
            upsample_before,
            transfer,
            decoder: kind,
        }
    }

    /// Raw output `T` `[B, 3S, 4U, 4U]` (`[B, 6S, ..]` with the transfer head: `T_a` then `T_r`)
    /// from lighting features `[B, 12, U, U]` and θ `[B, 25]`.
    pub fn forward_raw(&self, light_features: &Tensor, theta: &Tensor) -> Tensor {
        self.decode(light_features, &self.joint.forward_theta(theta))
    }

    /// [`Student::forward_raw`] with the joint feature `[B, 64, U, U]` of θ already computed (so
    /// that a renderer can time the two stages apart).
    pub fn decode(&self, light_features: &Tensor, joint: &Tensor) -> Tensor {
        let j = like(&joint.to_kind(light_features.kind()), light_features);
        decode(&self.layers, &self.upsample_before, Tensor::cat(&[light_features.shallow_clone(), j], 1))
    }

    /// Voxel colour `[B, 3S, wS, wS]` on the 0–255 scale from the raw output and the lighting
    /// features it was computed from.
    pub fn colour(&self, raw: &Tensor, light_features: &Tensor) -> Tensor {
        if !self.transfer {
            return plain_colour(raw);
        }
        let n = 3 * self.s;
        let (t_a, t_r) = (raw.narrow(1, 0, n), raw.narrow(1, n, n));
        let sz = raw.size();
        let d = light_features.narrow(1, 0, 3).to_kind(raw.kind());
        let d = d.upsample_bilinear2d([sz[2], sz[3]], false, None, None).repeat([1, self.s, 1, 1]);
        ((t_a * LAMBDA_S + LAMBDA_B).relu() * d * DIFFUSE_GAIN + t_r * LAMBDA_S).relu()
    }
}

/// The plain head's colour `ReLU(λs·T + λb)` (the paper's student; DRAM's).
pub fn plain_colour(raw: &Tensor) -> Tensor {
    (raw * LAMBDA_S + LAMBDA_B).relu()
}

/// The student's texture decoder, shared with the DRAM baseline ([`crate::dram`]): 3×3
/// weight-normalised convolutions named `conv0..conv7` under `path`, with channels
/// (`c_in`, `kind`'s widths, `c_out`) and a bilinear ×2 before the layers of a prefix of
/// [`UPSAMPLE_BEFORE`] (none, one or both for `slab / uv` = 1, 2 or 4). Returns the layers and
/// the indices of the layers preceded by an upsampling.
pub fn decoder(
    path: &nn::Path,
    c_in: i64,
    c_out: i64,
    uv: i64,
    slab: i64,
    kind: Decoder,
) -> (Vec<WnConv2d>, Vec<usize>) {
    assert_eq!(slab % uv, 0, "student slab {slab} must be a multiple of the UV resolution {uv}");
    let ups = match slab / uv {
        1 => 0,
        2 => 1,
        4 => 2,
        _ => panic!("student slab {slab} must be 1, 2 or 4 times the UV resolution {uv}"),
    };
    let upsample_before = UPSAMPLE_BEFORE[..ups].to_vec();
    let mut chans = vec![c_in];
    chans.extend_from_slice(kind.widths());
    chans.push(c_out);
    let mut res = uv;
    let mut layers = Vec::new();
    for i in 0..chans.len() - 1 {
        if upsample_before.contains(&i) {
            res *= 2;
        }
        layers.push(WnConv2d::new(&(path / format!("conv{i}")), chans[i], chans[i + 1], 3, (res, res)));
    }
    (layers, upsample_before)
}

/// Runs the layers of [`decoder`] on `x` `[B, c_in, U, U]`: LeakyReLU 0.2 after every layer but
/// the last, bilinear ×2 before the layers in `upsample_before`.
pub fn decode(layers: &[WnConv2d], upsample_before: &[usize], mut x: Tensor) -> Tensor {
    // A frozen layer followed by a ×2 writes its bias, activation and that ×2 in one pass
    // (`WnConv2d::forward_frozen_upsampled`); `upsampled` says that `x` already carries it.
    let mut upsampled = false;
    for (i, conv) in layers.iter().enumerate() {
        if upsample_before.contains(&i) && !upsampled {
            x = resize(&x, 2.0);
        }
        (x, upsampled) = decoder_layer(conv, &x, i + 1 == layers.len(), upsample_before.contains(&(i + 1)));
    }
    x
}

/// [`decode`] with every layer's bias, activation and ×2 as separate operators (the frozen
/// convolutions, then ATen's add, LeakyReLU and bilinear resize): what the one-pass
/// bias-activation-×2 is compared and timed against.
pub fn decode_composed(layers: &[WnConv2d], upsample_before: &[usize], x: Tensor) -> Tensor {
    decode_via(layers, upsample_before, x, |conv, x| conv.forward(x))
}

/// [`decode`] through every layer's plain path ([`WnConv2d::forward_reference`]), whether or
/// not the layers are frozen: the reference the frozen decoder is compared and timed against.
pub fn decode_reference(layers: &[WnConv2d], upsample_before: &[usize], x: Tensor) -> Tensor {
    decode_via(layers, upsample_before, x, |conv, x| conv.forward_reference(x))
}

fn decode_via(
    layers: &[WnConv2d],
    upsample_before: &[usize],
    mut x: Tensor,
    conv_forward: impl Fn(&WnConv2d, &Tensor) -> Tensor,
) -> Tensor {
    for (i, conv) in layers.iter().enumerate() {
        if upsample_before.contains(&i) {
            x = resize(&x, 2.0);
        }
        x = conv_forward(conv, &x);
        if i + 1 < layers.len() {
            x = leaky_relu(&x);
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind, nn::VarStore};

    #[test]
    fn paper_preset_shapes_and_parameter_count() {
        let vs = VarStore::new(Device::Cpu);
        let _ = Student::new(&vs.root(), 8, 128, 512, false, Decoder::Paper);
        let conv = |ci: i64, co: i64, hw: i64| co * ci * 9 + co + co * hw * hw;
        let chans = [76, 256, 256, 128, 128, 64, 64, 32, 24];
        let res = [128, 128, 256, 256, 512, 512, 512, 512];
        let layers: i64 = (0..8).map(|i| conv(chans[i], chans[i + 1], res[i])).sum();
        let jb = |ci, co| {
            let c = |ci: i64, co: i64, k: i64| co * ci * k * k + co + co * 128 * 128;
            c(ci, co, 3) + c(co, co, 3) + c(ci, co, 1)
        };
        assert_eq!(crate::layers::parameter_count(&vs), layers + jb(25, 16) + jb(16, 64));
        let vs = VarStore::new(Device::Cpu);
        let tiny = Student::new(&vs.root(), 4, 8, 16, false, Decoder::Paper);
        let out = tiny.forward_raw(
            &Tensor::zeros([1, 12, 8, 8], (Kind::Float, Device::Cpu)),
            &Tensor::zeros([1, 25], (Kind::Float, Device::Cpu)),
        );
        assert_eq!(out.size(), vec![1, 12, 16, 16]);
        let f = Tensor::zeros([1, 12, 8, 8], (Kind::Float, Device::Cpu));
        let c = tiny.colour(&out, &f);
        assert!(c.min().double_value(&[]) >= 0.0);
        assert_eq!(tiny.colour(&(out.ones_like() * -5.0), &f).max().double_value(&[]), 0.0, "can render black");
        assert_eq!(tiny.colour(&out.zeros_like(), &f).min().double_value(&[]), LAMBDA_B);
    }

    #[test]
    fn the_frozen_decoder_s_one_pass_upsampling_keeps_the_composed_values() {
        tch::manual_seed(13);
        let vs = VarStore::new(Device::Cpu);
        let mut net = Student::new(&vs.root(), 4, 8, 32, true, Decoder::Fast);
        crate::layers::randomise_untied_biases(&vs, 0.5);
        assert_eq!(net.upsample_before, vec![2, 4], "two ×2 stages at slab / UV = 4");
        let x = Tensor::randn([2, 76, 8, 8], (Kind::Float, Device::Cpu));
        for kind in [Kind::Float, Kind::BFloat16] {
            net.freeze(kind);
            let xi = crate::layers::channels_last(&x.to_kind(kind));
            assert!(net.layers.iter().all(|l| l.is_frozen_for(&xi)), "{kind:?}: the frozen path serves");
            let (fast, composed) = tch::no_grad(|| {
                (
                    decode(&net.layers, &net.upsample_before, xi.shallow_clone()),
                    decode_composed(&net.layers, &net.upsample_before, xi.shallow_clone()),
                )
            });
            assert_eq!(fast.size(), vec![2, 24, 32, 32], "{kind:?}");
            let (fast, composed) = (fast.to_kind(Kind::Float), composed.to_kind(Kind::Float));
            let err = (&fast - &composed).abs().max().double_value(&[]);
            let scale = composed.abs().max().double_value(&[]);
            let tol = if kind == Kind::Float { 1e-5 } else { 1e-2 };
            assert!(err <= tol * scale, "{kind:?}: {err} against {scale}");
        }
        // Unfrozen (training) layers take the plain path: the same bits as composing it.
        let vs = VarStore::new(Device::Cpu);
        let net = Student::new(&vs.root(), 4, 8, 32, true, Decoder::Fast);
        let a = decode(&net.layers, &net.upsample_before, x.shallow_clone());
        assert!(a.equal(&decode_composed(&net.layers, &net.upsample_before, x.shallow_clone())));
    }

    #[test]
    fn fast_decoder_has_half_the_widths_and_a_quarter_of_the_arithmetic() {
        // The same layers, resolutions and heads as the paper's; every hidden width halved.
        let flops = |widths: &[i64; 7]| -> i64 {
            let mut chans = vec![76];
            chans.extend_from_slice(widths);
            chans.push(24);
            let res = [32, 32, 64, 64, 128, 128, 128, 128];
            (0..8).map(|i| 2 * 9 * chans[i] * chans[i + 1] * res[i] * res[i]).sum()
        };
        let (paper, fast) = (flops(&WIDTHS), flops(&FAST_WIDTHS));
        assert!((paper as f64 / 1e9 - 9.64).abs() < 0.01, "paper decoder {paper} FLOP");
        assert!((fast as f64 / paper as f64 - 0.266).abs() < 0.01, "fast / paper {fast} / {paper}");
        let cpu = (Kind::Float, Device::Cpu);
        for (kind, widths) in [(Decoder::Paper, WIDTHS), (Decoder::Fast, FAST_WIDTHS)] {
            let vs = VarStore::new(Device::Cpu);
            let st = Student::new(&vs.root(), 4, 8, 32, true, kind);
            let got: Vec<i64> = st.layers[..7].iter().map(|c| c.g.size()[0]).collect();
            assert_eq!(got, widths.to_vec(), "{kind:?}");
            let out = st.forward_raw(&Tensor::zeros([1, 12, 8, 8], cpu), &Tensor::zeros([1, 25], cpu));
            assert_eq!(out.size(), vec![1, 24, 32, 32], "{kind:?}: the same slab and head");
        }
        let parsed: Decoder = serde_json::from_str("\"fast\"").unwrap();
        assert_eq!(parsed, Decoder::Fast);
        assert!(serde_json::from_str::<Decoder>("\"narrow\"").is_err());
    }

    #[test]
    fn transfer_head_carries_the_diffuse_light_multiplicatively() {
        let vs = VarStore::new(Device::Cpu);
        let st = Student::new(&vs.root(), 4, 8, 16, true, Decoder::Paper);
        let cpu = (Kind::Float, Device::Cpu);
        let out = st.forward_raw(&Tensor::zeros([2, 12, 8, 8], cpu), &Tensor::zeros([2, 25], cpu));
        assert_eq!(out.size(), vec![2, 24, 16, 16], "T_a and T_r: 2 × 3S channels");
        // Uniform unshadowed light: 4d = 1, so zero raw output is the colour λb in every channel.
        let f = Tensor::zeros([2, 12, 8, 8], cpu);
        let _ = f.narrow(1, 0, 3).fill_(0.25);
        let zero = out.zeros_like();
        let c = st.colour(&zero, &f);
        assert_eq!(c.size(), vec![2, 12, 16, 16]);
        assert!((c - LAMBDA_B).abs().max().double_value(&[]) < 1e-4);
        // With T_r = 0 the colour is linear in each channel's diffuse light: a red-only light
        // (slice-major channels 3z + c) lights only the red channels, in proportion.
        let raw = out.detach();
        let n = 12;
        let t_r_zero = Tensor::cat(&[raw.narrow(1, 0, n), raw.narrow(1, n, n).zeros_like()], 1);
        let red = Tensor::zeros([2, 12, 8, 8], cpu);
        let _ = red.narrow(1, 0, 1).fill_(0.3);
        let c1 = st.colour(&t_r_zero, &red);
        let c2 = st.colour(&t_r_zero, &(&red * 2.0));
        assert!((&c2 - &c1 * 2.0).abs().max().double_value(&[]) < 1e-3, "proportional to the light");
        for z in 0..4 {
            assert_eq!(c1.narrow(1, 3 * z + 1, 2).abs().max().double_value(&[]), 0.0, "green and blue stay dark");
        }
        assert!(c1.narrow(1, 0, 1).min().double_value(&[]) > 0.0);
        // Shadowed (d = 0): only the residual lights it, and it can render black.
        let dark = st.colour(&(raw.ones_like() * -5.0), &f);
        assert_eq!(dark.max().double_value(&[]), 0.0);
    }

    #[test]
    fn transfer_head_gradients_match_finite_differences() {
        // d/d(raw) and d/d(features) of Σ w ⊙ colour, in f64, away from the ReLU kinks.
        let vs = VarStore::new(Device::Cpu);
        let st = Student::new(&vs.root(), 2, 4, 8, true, Decoder::Fast);
        let f64c = (Kind::Double, Device::Cpu);
        tch::manual_seed(5);
        let raw = (Tensor::randn([1, 12, 8, 8], f64c) * 0.5).set_requires_grad(true);
        let feat = (Tensor::rand([1, 12, 4, 4], f64c) * 0.5 + 0.05).set_requires_grad(true);
        let w = Tensor::randn([1, 6, 8, 8], f64c);
        let loss = |r: &Tensor, f: &Tensor| (st.colour(r, f) * &w).sum(Kind::Double);
        let l = loss(&raw, &feat);
        l.backward();
        let (g_raw, g_feat) = (raw.grad(), feat.grad());
        let h = 1e-6;
        let fd = |x: &Tensor, idx: &[i64], other: &Tensor, first: bool| {
            let e = x.zeros_like();
            let _ = e.get(idx[0]).get(idx[1]).get(idx[2]).get(idx[3]).fill_(h);
            let (p, m) = (x.detach() + &e, x.detach() - &e);
            let (lp, lm) = if first { (loss(&p, other), loss(&m, other)) } else { (loss(other, &p), loss(other, &m)) };
            (lp - lm).double_value(&[]) / (2.0 * h)
        };
        for idx in [[0, 0, 1, 2], [0, 3, 4, 5], [0, 7, 6, 1], [0, 10, 2, 7], [0, 11, 7, 7]] {
            let a = g_raw.double_value(&idx);
            let n = fd(&raw, &idx, &feat.detach(), true);
            assert!((a - n).abs() < 1e-5 * (1.0 + a.abs()), "raw {idx:?}: autograd {a} vs fd {n}");
        }
        for idx in [[0, 0, 1, 1], [0, 1, 2, 3], [0, 2, 3, 0]] {
            let a = g_feat.double_value(&idx);
            let n = fd(&feat, &idx, &raw.detach(), false);
            assert!((a - n).abs() < 1e-5 * (1.0 + a.abs()), "features {idx:?}: autograd {a} vs fd {n}");
            assert!(a.abs() > 0.0, "the diffuse feature reaches the colour");
        }
        // The specular features do not enter the head (only through the CNN).
        assert_eq!(g_feat.narrow(1, 3, 9).abs().max().double_value(&[]), 0.0);
    }
}
