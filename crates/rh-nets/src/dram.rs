//! The DRAM-style baseline (Deep Relightable Appearance Models; the comparison of the paper's
//! Table 2): a student whose lighting input is one **global** code of the environment map instead
//! of per-texel, visibility-aware features.
//!
//! What we built (a code concatenated at the decoder input, not a hypernetwork):
//!
//! - **Environment encoder.** Input `[B, 3, R, C]`: the lat-long map already rotated into the
//!   hand's root frame and downsampled to `R × C` (16 × 32 at the `paper` preset) by the caller
//!   (rh-light owns rotation and resampling; this crate knows only tensors). The encoder applies
//!   `log1p` itself (radiance is non-negative linear HDR up to ~10⁴ on the shared maps; the log
//!   keeps a sun from saturating the code), then three 3×3 weight-normalised convolutions with
//!   untied biases of widths [`ENV_WIDTHS`] (32, 64, 64) at `R×C`, `R/2×C/2`, `R/4×C/4` with a
//!   bilinear ×½ before the second and third (as the teacher's encoder), LeakyReLU 0.2 after
//!   each; the `64 × R/4 × C/4` map is flattened (channel-major) and a linear layer
//!   (`tch::nn::linear`, cast to the input's dtype) gives the code of [`ENV_CODE`] = 256 values
//!   (no activation: the code is an affine feature the decoder's first convolution reads).
//!   `R` and `C` must be multiples of 4.
//! - **Pose.** The student's [`JointEncoder`] at the UV resolution `U` (64 × U × U).
//! - **Decoder.** The code is tiled over `U × U` and concatenated with the joint feature
//!   (256 + 64 = 320 channels), then the student's decoder ([`crate::student::decoder`]): channels
//!   (320, 256, 256, 128, 128, 64, 64, 32, 3S), bilinear ×2 before layers 2 and 4 as `wS / U`
//!   is 1, 2 or 4. Colour `C = ReLU(λs·T + λb)` ([`crate::student::plain_colour`]).
//!
//! So DRAM and the student share the pose path and the decoder and differ only in how lighting
//! enters, which is the comparison the paper makes.
//!
//! **Parameter names** (stable: checkpoints depend on them), each convolution holding `v`, `g`
//! and `bias`: `env.conv0`, `env.conv1`, `env.conv2`, `env.fc.weight` `[256, 64·R/4·C/4]`,
//! `env.fc.bias` `[256]`, `joint.block{1,2}.{conv_a,conv_b,skip}`, `conv0` … `conv7`.
//!
//! **Parameter count.** With `conv(ci, co, h, w) = co·ci·k² + co + co·h·w` (k = 3 unless noted):
//! `conv(3, 32, R, C) + conv(32, 64, R/2, C/2) + conv(64, 64, R/4, C/4) + 256·(64·R/4·C/4) + 256`
//! + the joint encoder at `U` + Σ decoder layers (input 320); see the tests for the totals.

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::joint_encoder::{JOINT_FEATURES, JointEncoder};
use crate::layers::resize;
use crate::layers::{Freeze, WnConv2d, leaky_relu};
use crate::student::{Decoder, decode, decoder};

/// Widths of the environment encoder's convolutions.
pub const ENV_WIDTHS: [i64; 3] = [32, 64, 64];
/// Length of the global environment code.
pub const ENV_CODE: i64 = 256;

/// The DRAM-style baseline network.
#[derive(Debug)]
pub struct Dram {
    /// Environment encoder convolutions `env.conv{k}`.
    pub env_convs: Vec<WnConv2d>,
    /// `env.fc`: flattened encoder map → [`ENV_CODE`].
    pub env_fc: nn::Linear,
    pub joint: JointEncoder,
    /// Decoder layers `conv0..conv7` (the student's).
    pub layers: Vec<WnConv2d>,
    /// Decoder layers preceded by a ×2 upsampling.
    pub upsample_before: Vec<usize>,
    pub s: i64,
    pub uv: i64,
    pub slab: i64,
    pub env_rows: i64,
    pub env_cols: i64,
}

impl Freeze for Dram {
    fn freeze(&mut self, kind: tch::Kind) {
        self.joint.freeze(kind);
        self.env_convs.iter_mut().chain(self.layers.iter_mut()).for_each(|c| c.freeze(kind));
    }
}

impl Dram {
    /// `uv` = U; `slab` = wS must be U, 2U or 4U; the env map is `env_rows × env_cols`, both
    /// multiples of 4 (configs are validated before networks are built); `kind` picks the
    /// decoder's widths (the student's choice, so that the two compare like for like).
    pub fn new(path: &nn::Path, s: i64, uv: i64, slab: i64, env_rows: i64, env_cols: i64, kind: Decoder) -> Dram {
        assert!(
            env_rows >= 4 && env_cols >= 4 && env_rows % 4 == 0 && env_cols % 4 == 0,
            "DRAM env map {env_rows}×{env_cols} must have sides that are multiples of 4"
        );
        let env = path / "env";
        let mut c_in = 3;
        let env_convs = ENV_WIDTHS
            .iter()
            .enumerate()
            .map(|(k, &co)| {
                let conv = WnConv2d::new(&(&env / format!("conv{k}")), c_in, co, 3, (env_rows >> k, env_cols >> k));
                c_in = co;
                conv
            })
            .collect();
        let last = ENV_WIDTHS.len() - 1;
        let flat = ENV_WIDTHS[last] * (env_rows >> last) * (env_cols >> last);
        let env_fc = nn::linear(&env / "fc", flat, ENV_CODE, Default::default());
        let (layers, upsample_before) = decoder(path, ENV_CODE + JOINT_FEATURES, 3 * s, uv, slab, kind);
        Dram {
            env_convs,
            env_fc,
            joint: JointEncoder::new(&(path / "joint"), uv),
            layers,
            upsample_before,
            s,
            uv,
            slab,
            env_rows,
            env_cols,
        }
    }

    /// The global code `[B, 256]` of a linear-radiance env map `[B, 3, R, C]` (log1p applied
    /// here), in the input's dtype.
    pub fn encode_env(&self, env: &Tensor) -> Tensor {
        let sz = env.size();
        assert_eq!(
            &sz[1..],
            &[3, self.env_rows, self.env_cols],
            "DRAM env map must be [B, 3, {}, {}]",
            self.env_rows,
            self.env_cols
        );
        let kind = env.kind();
        // Radiance is non-negative; the clamp keeps ringing from a lossy source out of log1p's
        // pole.
        let mut x = env.clamp_min(0.0).log1p();
        for (k, conv) in self.env_convs.iter().enumerate() {
            if k > 0 {
                x = resize(&x, 0.5);
            }
            x = leaky_relu(&conv.forward(&x));
        }
        let bias = self.env_fc.bs.as_ref().map(|b| b.to_kind(kind));
        x.flatten(1, -1).linear(&self.env_fc.ws.to_kind(kind), bias.as_ref())
    }

    /// Raw output `T` `[B, 3S, wS, wS]` from the env map `[B, 3, R, C]` (linear radiance in the
    /// hand's root frame; not log-compressed: [`Dram::encode_env`] applies log1p) and θ `[B, 25]`.
    pub fn forward_raw(&self, env: &Tensor, theta: &Tensor) -> Tensor {
        let code = self.encode_env(env);
        let u = self.uv;
        let tiled = code.view([-1, ENV_CODE, 1, 1]).expand([-1, ENV_CODE, u, u], false);
        let j = self.joint.forward_theta(theta).to_kind(code.kind());
        let mut x = Tensor::cat(&[tiled, j], 1);
        if crate::layers::is_channels_last(env) {
            x = crate::layers::channels_last(&x);
        }
        decode(&self.layers, &self.upsample_before, x)
    }

    /// Voxel colour on the 0–255 scale (the student's `ReLU(λs·T + λb)`).
    pub fn colour(raw: &Tensor) -> Tensor {
        crate::student::plain_colour(raw)
    }

    /// Convenience: a zero (black) env batch of the network's size.
    pub fn zero_env(&self, batch: i64) -> Tensor {
        Tensor::zeros([batch, 3, self.env_rows, self.env_cols], (Kind::Float, tch::Device::Cpu))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layers::{channels_last, parameter_count};
    use crate::teacher::LAMBDA_B;
    use tch::{Device, nn::VarStore};

    const CPU: (Kind, Device) = (Kind::Float, Device::Cpu);

    /// The documented formula (module doc).
    fn expected_parameters(s: i64, uv: i64, slab: i64, rows: i64, cols: i64) -> i64 {
        let conv = |ci: i64, co: i64, k: i64, h: i64, w: i64| co * ci * k * k + co + co * h * w;
        let env = conv(3, 32, 3, rows, cols)
            + conv(32, 64, 3, rows / 2, cols / 2)
            + conv(64, 64, 3, rows / 4, cols / 4)
            + 256 * 64 * (rows / 4) * (cols / 4)
            + 256;
        let block = |ci, co| conv(ci, co, 3, uv, uv) + conv(co, co, 3, uv, uv) + conv(ci, co, 1, uv, uv);
        let joint = block(25, 16) + block(16, 64);
        let chans = [320, 256, 256, 128, 128, 64, 64, 32, 3 * s];
        let ratio = slab / uv;
        let mut res = uv;
        let mut dec = 0;
        for i in 0..8 {
            if (i == 2 && ratio >= 2) || (i == 4 && ratio >= 4) {
                res *= 2;
            }
            dec += conv(chans[i], chans[i + 1], 3, res, res);
        }
        env + joint + dec
    }

    fn build(s: i64, uv: i64, slab: i64, rows: i64, cols: i64) -> (VarStore, Dram) {
        let vs = VarStore::new(Device::Cpu);
        let d = Dram::new(&vs.root(), s, uv, slab, rows, cols, crate::student::Decoder::Paper);
        (vs, d)
    }

    /// A positive HDR env batch with a bright "sun" texel (different per `seed`).
    fn env_map(seed: i64, rows: i64, cols: i64) -> Tensor {
        tch::manual_seed(seed);
        let e = Tensor::rand([1, 3, rows, cols], CPU) * 2.0;
        let _ = e.get(0).get(0).get(rows / 4).get((seed * 3) % cols).fill_(500.0);
        e
    }

    #[test]
    fn shapes_and_parameter_counts_at_every_preset() {
        for (s, uv, slab, rows, cols) in [(4, 8, 16, 8, 16), (8, 32, 128, 8, 16), (8, 128, 512, 16, 32)] {
            let (vs, d) = build(s, uv, slab, rows, cols);
            assert_eq!(parameter_count(&vs), expected_parameters(s, uv, slab, rows, cols), "{s} {uv} {slab}");
            let names: Vec<String> = vs.variables().into_keys().collect();
            for n in ["env.conv0.v", "env.conv2.bias", "env.fc.weight", "env.fc.bias", "joint.block1.skip.g", "conv7.v"]
            {
                assert!(names.iter().any(|k| k == n), "missing {n}");
            }
            assert_eq!(d.upsample_before.len(), [0, 0, 1, 0, 2][(slab / uv) as usize]);
        }
        let (_vs, d) = build(4, 8, 16, 8, 16);
        let out = d.forward_raw(&env_map(1, 8, 16).repeat([2, 1, 1, 1]), &Tensor::zeros([2, 25], CPU));
        assert_eq!(out.size(), vec![2, 12, 16, 16]);
        assert_eq!(d.encode_env(&d.zero_env(3)).size(), vec![3, ENV_CODE]);
        assert!(Dram::colour(&out).min().double_value(&[]) >= 0.0);
        assert!(Dram::colour(&(out.ones_like() * -5.0)).max().double_value(&[]) == 0.0);
        assert!(Dram::colour(&out.zeros_like()).min().double_value(&[]) == LAMBDA_B);
    }

    #[test]
    fn output_depends_on_the_env_map_and_on_the_pose() {
        let (_vs, d) = build(4, 8, 16, 8, 16);
        let (e0, e1) = (env_map(2, 8, 16), env_map(3, 8, 16));
        tch::manual_seed(4);
        let t0 = Tensor::randn([1, 25], CPU);
        let t1 = Tensor::randn([1, 25], CPU);
        let base = d.forward_raw(&e0, &t0);
        let scale = base.abs().mean(Kind::Float).double_value(&[]);
        assert!(scale > 0.0);
        for other in [d.forward_raw(&e1, &t0), d.forward_raw(&e0, &t1), d.forward_raw(&(&e0 * 4.0), &t0)] {
            let diff = (&other - &base).abs().mean(Kind::Float).double_value(&[]);
            assert!(diff > 1e-3 * scale, "{diff} vs {scale}");
        }
        // Same inputs, same output (no hidden state).
        assert!(d.forward_raw(&e0, &t0).equal(&base));
    }

    #[test]
    fn gradients_reach_the_env_encoder() {
        let (vs, d) = build(4, 8, 16, 8, 16);
        let out = d.forward_raw(&env_map(5, 8, 16), &Tensor::ones([1, 25], CPU));
        out.pow_tensor_scalar(2).sum(Kind::Float).backward();
        let vars = vs.variables();
        for n in ["env.conv0.v", "env.fc.weight", "joint.block1.conv_a.v", "conv0.v"] {
            let g = vars[n].grad().abs().sum(Kind::Float).double_value(&[]);
            assert!(g > 0.0 && g.is_finite(), "{n}: {g}");
        }
    }

    #[test]
    fn bf16_channels_last_matches_fp32() {
        let (_vs, d) = build(4, 8, 16, 8, 16);
        let env = env_map(6, 8, 16);
        tch::manual_seed(7);
        let theta = Tensor::randn([1, 25], CPU);
        let reference = d.forward_raw(&env, &theta);
        // As rh-train casts inputs: bf16, channels-last on the CPU; weights stay fp32.
        let x = channels_last(&env.to_kind(Kind::BFloat16));
        let low = d.forward_raw(&x, &theta.to_kind(Kind::BFloat16));
        assert_eq!(low.kind(), Kind::BFloat16);
        let low = low.to_kind(Kind::Float);
        let err = (&low - &reference).norm().double_value(&[]) / reference.norm().double_value(&[]);
        assert!(err < 2e-2, "relative error {err}");
    }
}
