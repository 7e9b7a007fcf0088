//! Convolution layers in the Goliath style.
//!
//! `WnConv2d`: weight normalisation (Salimans & Kingma 2016) `w = g · v / ‖v‖` per output channel,
//! and an **untied bias** of shape `[C_out, H, W]` (one bias per channel per output pixel), so
//! the network can learn position-dependent offsets on the UV slab. Activation: LeakyReLU 0.2,
//! ATen's own operator through [`crate::native`] (tch's `leaky_relu` has no slope argument);
//! [`leaky_relu_reference`] is the same function as `max(x, 0.2 x)`, built from tch's operators.
//!
//! **Frozen weights.** Training recomputes `g · v / ‖v‖`, casts it to the input's precision and,
//! for channels-last inputs, copies it channels-last on every call (autograd needs that). For
//! inference, [`Freeze::freeze`] prepares the effective weight and the bias once, for one
//! precision in both layouts; `forward` then uses them whenever the input's precision and layout
//! match, and the training path ([`WnConv2d::forward_training`]) otherwise. Both are compared
//! to the plain path ([`WnConv2d::forward_reference`]) by tests.

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

/// Slope of the activation for negative inputs.
pub const LEAKY_SLOPE: f64 = 0.2;

/// LeakyReLU with slope 0.2: ATen's operator (one pass forward, one backward). Where it refuses
/// an input (a kind it does not take), the reference form computes it or reports the error.
pub fn leaky_relu(x: &Tensor) -> Tensor {
    crate::native::leaky_relu(x, LEAKY_SLOPE).unwrap_or_else(|_| leaky_relu_reference(x))
}

/// The plain form of [`leaky_relu`], `max(x, 0.2 x)`: the same values (both round `0.2 x` once
/// to the input's precision) and, away from `x = 0`, the same gradients, at about ten times the
/// cost in training (`maximum`'s backward takes six element-wise passes).
pub fn leaky_relu_reference(x: &Tensor) -> Tensor {
    x.maximum(&(x * LEAKY_SLOPE))
}

/// Bilinear resampling by `factor` (align_corners = false).
pub fn resize(x: &Tensor, factor: f64) -> Tensor {
    let s = x.size();
    let (h, w) = ((s[2] as f64 * factor).round() as i64, (s[3] as f64 * factor).round() as i64);
    x.upsample_bilinear2d([h, w], false, None, None)
}

/// One layer of a decoder: `conv`, then its LeakyReLU unless it is the `last` layer; where a
/// bilinear ×2 comes next (`upsample_next`, never after the last) and the layer is frozen for `x`,
/// the bias, the activation and that ×2 in one pass ([`WnConv2d::forward_frozen_upsampled`]).
/// Returns the output and whether it already carries the ×2.
pub fn decoder_layer(conv: &WnConv2d, x: &Tensor, last: bool, upsample_next: bool) -> (Tensor, bool) {
    if !last
        && upsample_next
        && let Some(y) = conv.forward_frozen_upsampled(x)
    {
        return (y, true);
    }
    let y = conv.forward(x);
    (if last { y } else { leaky_relu(&y) }, false)
}

/// A weight-normalised 2D convolution with an untied bias; `padding = kernel / 2`.
#[derive(Debug)]
pub struct WnConv2d {
    /// Direction `v`, `[C_out, C_in, k, k]`.
    pub v: Tensor,
    /// Gain `g`, `[C_out]`.
    pub g: Tensor,
    /// Untied bias `[C_out, H, W]` at the output resolution.
    pub bias: Tensor,
    pub kernel: i64,
    /// Weights prepared for inference ([`Freeze::freeze`]): none until frozen.
    frozen: Vec<Frozen>,
}

/// The effective weight and bias of a [`WnConv2d`] in one precision and layout.
#[derive(Debug)]
struct Frozen {
    kind: Kind,
    channels_last: bool,
    weight: Tensor,
    /// `[1, C_out, H, W]`.
    bias: Tensor,
}

/// Networks whose weights can be prepared once for inference in one precision.
pub trait Freeze {
    /// Prepares every convolution's effective weight and bias in `kind`, for inputs in either
    /// layout. For inference only: call it once the weights are final (a loaded checkpoint). The
    /// frozen path neither sees later changes to the parameters nor gives them gradients
    /// (gradients with respect to the input are unaffected).
    fn freeze(&mut self, kind: Kind);
}

impl WnConv2d {
    /// Parameters named `v`, `g`, `bias` under `path`. `out_hw` is the output resolution (the bias
    /// is untied). Initialisation: `v` Kaiming-uniform, `g = ‖v‖` (so `w = v` at start), bias 0.
    pub fn new(path: &nn::Path, c_in: i64, c_out: i64, kernel: i64, out_hw: (i64, i64)) -> WnConv2d {
        let fan_in = (c_in * kernel * kernel) as f64;
        let bound = (6.0 / fan_in).sqrt() / 2.0f64.sqrt();
        let v = path.var("v", &[c_out, c_in, kernel, kernel], nn::Init::Uniform { lo: -bound, up: bound });
        let norm = tch::no_grad(|| v.flatten(1, -1).norm_scalaropt_dim(2.0, [1], false));
        let g = path.var_copy("g", &norm);
        let bias = path.zeros("bias", &[c_out, out_hw.0, out_hw.1]);
        WnConv2d { v, g, bias, kernel, frozen: Vec::new() }
    }

    /// The effective weight `g · v / ‖v‖`.
    pub fn weight(&self) -> Tensor {
        let norm = self.v.flatten(1, -1).norm_scalaropt_dim(2.0, [1], true).clamp_min(1e-12);
        let scale = (&self.g.unsqueeze(1) / norm).view([-1, 1, 1, 1]);
        &self.v * scale
    }
}

/// Whether a 4D tensor has channels-last (NHWC) strides.
pub fn is_channels_last(x: &Tensor) -> bool {
    let st = x.stride();
    x.dim() == 4 && st[1] == 1 && x.size()[1] > 1
}

/// The same values with channels-last strides (tch has no memory-format call; libtorch's
/// convolutions keep this layout, which is what makes bf16 fast on CPUs).
pub fn channels_last(x: &Tensor) -> Tensor {
    x.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

/// `t` in the memory layout of `of` (channels-last or not), so that a concatenation of the two
/// keeps that layout: libtorch makes a concatenation of mixed layouts contiguous (NCHW), which
/// would drop a channels-last network back to the slower layout from there on.
pub fn like(t: &Tensor, of: &Tensor) -> Tensor {
    if is_channels_last(of) && !is_channels_last(t) { channels_last(t) } else { t.shallow_clone() }
}

impl WnConv2d {
    /// The plain path: the weight normalised, cast and laid out for this call.
    pub fn forward_reference(&self, x: &Tensor) -> Tensor {
        self.composed_bias(self.convolve(x))
    }

    /// The convolution without its bias, the weight normalised, cast and laid out for `x`.
    fn convolve(&self, x: &Tensor) -> Tensor {
        let w = self.weight().to_kind(x.kind());
        let w = if is_channels_last(x) { channels_last(&w) } else { w };
        let p = self.kernel / 2;
        x.conv2d::<Tensor>(&w, None, [1, 1], [p, p], [1, 1], 1)
    }

    /// `y` plus the untied bias, composed from tch's operators.
    fn composed_bias(&self, y: Tensor) -> Tensor {
        let kind = y.kind();
        y + self.bias.to_kind(kind).unsqueeze(0)
    }

    /// The training path: [`WnConv2d::forward_reference`] with the untied bias added by one
    /// autograd node ([`crate::native::untied_bias_add`]): the same values and gradients, without
    /// the bias's per-call cast, the mixed-layout add and the backward pass's reduction and cast.
    /// Where the node refuses an input, the composed form computes it or reports the error.
    pub fn forward_training(&self, x: &Tensor) -> Tensor {
        let y = self.convolve(x);
        crate::native::untied_bias_add(&y, &self.bias).unwrap_or_else(|_| self.composed_bias(y))
    }

    /// The frozen layer, its LeakyReLU and the bilinear ×2 before the next layer, with the
    /// bias, the activation and the ×2 in one pass over the convolution's output
    /// ([`crate::native::bias_leaky_upsample`]). `None` where no frozen weight serves `x`.
    pub fn forward_frozen_upsampled(&self, x: &Tensor) -> Option<Tensor> {
        let f = self.frozen_for(x)?;
        let y = self.convolve_frozen(f, x);
        Some(
            crate::native::bias_leaky_upsample(&y, &f.bias, LEAKY_SLOPE)
                .unwrap_or_else(|_| resize(&leaky_relu(&(y + &f.bias)), 2.0)),
        )
    }

    /// Whether the layer has been frozen ([`Freeze::freeze`]) in `kind`.
    pub fn is_frozen_in(&self, kind: Kind) -> bool {
        self.frozen.iter().any(|f| f.kind == kind)
    }

    /// Whether a frozen weight serves `x` (see the module doc).
    pub fn is_frozen_for(&self, x: &Tensor) -> bool {
        self.frozen_for(x).is_some()
    }

    /// The convolution with frozen weight `f`, without its bias.
    fn convolve_frozen(&self, f: &Frozen, x: &Tensor) -> Tensor {
        let p = self.kernel / 2;
        x.conv2d::<Tensor>(&f.weight, None, [1, 1], [p, p], [1, 1], 1)
    }

    fn frozen_for(&self, x: &Tensor) -> Option<&Frozen> {
        let cl = is_channels_last(x);
        self.frozen.iter().find(|f| f.kind == x.kind() && f.channels_last == cl)
    }
}

impl Freeze for WnConv2d {
    fn freeze(&mut self, kind: Kind) {
        let (w, b) = tch::no_grad(|| (self.weight().to_kind(kind), self.bias.to_kind(kind).unsqueeze(0)));
        self.frozen = vec![
            Frozen { kind, channels_last: false, weight: w.contiguous(), bias: b.contiguous() },
            Frozen { kind, channels_last: true, weight: channels_last(&w), bias: channels_last(&b) },
        ];
    }
}

impl Module for WnConv2d {
    fn forward(&self, x: &Tensor) -> Tensor {
        match self.frozen_for(x) {
            Some(f) => self.convolve_frozen(f, x) + &f.bias,
            _ => self.forward_training(x),
        }
    }
}

/// Residual block: `leaky(conv3(leaky(conv3(x)))) + conv1(x)`, all weight-normalised, untied bias.
#[derive(Debug)]
pub struct ResBlock {
    pub conv_a: WnConv2d,
    pub conv_b: WnConv2d,
    pub skip: WnConv2d,
}

impl ResBlock {
    pub fn new(path: &nn::Path, c_in: i64, c_out: i64, hw: (i64, i64)) -> ResBlock {
        ResBlock {
            conv_a: WnConv2d::new(&(path / "conv_a"), c_in, c_out, 3, hw),
            conv_b: WnConv2d::new(&(path / "conv_b"), c_out, c_out, 3, hw),
            skip: WnConv2d::new(&(path / "skip"), c_in, c_out, 1, hw),
        }
    }
}

impl Freeze for ResBlock {
    fn freeze(&mut self, kind: Kind) {
        for c in [&mut self.conv_a, &mut self.conv_b, &mut self.skip] {
            c.freeze(kind);
        }
    }
}

impl Module for ResBlock {
    fn forward(&self, x: &Tensor) -> Tensor {
        let h = leaky_relu(&self.conv_a.forward(x));
        leaky_relu(&self.conv_b.forward(&h)) + self.skip.forward(x)
    }
}

/// Sets every untied bias (the 3-D variables) of `vs` to normal noise of deviation `std`: a
/// network fresh from `new` has zero biases, which would hide a bias added wrongly.
#[cfg(test)]
pub(crate) fn randomise_untied_biases(vs: &nn::VarStore, std: f64) {
    tch::no_grad(|| {
        for (_, v) in vs.variables() {
            if v.dim() == 3 {
                let _ = v.shallow_clone().normal_(0.0, std);
            }
        }
    });
}

/// Number of scalar parameters in a var store.
pub fn parameter_count(vs: &nn::VarStore) -> i64 {
    vs.trainable_variables().iter().map(|t| t.numel() as i64).sum()
}

/// A view of one element (for tests and checks).
pub fn element(t: &Tensor, index: &[i64]) -> Tensor {
    index.iter().fold(t.shallow_clone(), |t, &i| t.get(i))
}

/// Sum of all elements as f64 (helper for gradient checks).
pub fn sum_f64(t: &Tensor) -> f64 {
    t.to_kind(Kind::Double).sum(Kind::Double).double_value(&[])
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, nn::VarStore};

    #[test]
    fn weight_norm_is_invariant_to_the_scale_of_v() {
        tch::manual_seed(0);
        let vs = VarStore::new(Device::Cpu);
        let conv = WnConv2d::new(&vs.root(), 3, 4, 3, (5, 5));
        let x = Tensor::randn([2, 3, 5, 5], (Kind::Float, Device::Cpu));
        let y0 = conv.forward(&x);
        tch::no_grad(|| {
            let _ = conv.v.shallow_clone().g_mul_scalar_(7.5);
        });
        let y1 = conv.forward(&x);
        assert!(sum_f64(&(y0 - y1).abs()) < 1e-3);
        // At initialisation w = v, so per-output-channel norms equal g.
        let n = conv.weight().flatten(1, -1).norm_scalaropt_dim(2.0, [1], false);
        assert!(sum_f64(&(n - &conv.g).abs()) < 1e-4);
    }

    #[test]
    fn frozen_weights_give_the_reference_path_in_both_layouts_and_precisions() {
        tch::manual_seed(2);
        let vs = VarStore::new(Device::Cpu);
        let mut conv = WnConv2d::new(&vs.root(), 5, 7, 3, (6, 6));
        tch::no_grad(|| {
            let _ = conv.bias.shallow_clone().normal_(0.0, 1.0);
        });
        let x = Tensor::randn([2, 5, 6, 6], (Kind::Float, Device::Cpu));
        for kind in [Kind::Float, Kind::BFloat16] {
            conv.freeze(kind);
            for xi in [x.to_kind(kind), channels_last(&x.to_kind(kind))] {
                assert!(conv.is_frozen_for(&xi), "{kind:?}, channels-last {}", is_channels_last(&xi));
                let (fast, plain) = tch::no_grad(|| (conv.forward(&xi), conv.forward_reference(&xi)));
                let tol = if kind == Kind::Float { 1e-5 } else { 2e-2 };
                let err = (fast.to_kind(Kind::Float) - plain.to_kind(Kind::Float)).abs().max().double_value(&[]);
                assert!(err <= tol, "{kind:?}: {err}");
                assert_eq!(is_channels_last(&conv.forward(&xi)), is_channels_last(&xi), "the layout is kept");
            }
        }
        // Another precision than the frozen one takes the plain path.
        assert!(!conv.is_frozen_for(&x));
    }

    #[test]
    fn native_leaky_relu_equals_the_reference_form() {
        tch::manual_seed(3);
        for kind in [Kind::Float, Kind::BFloat16, Kind::Double] {
            let x0 = Tensor::randn([2, 5, 6, 7], (Kind::Float, Device::Cpu)).to_kind(kind);
            for x0 in [x0.shallow_clone(), channels_last(&x0)] {
                // An upstream gradient that is not all ones, so the backward's scaling shows.
                let w = (Tensor::arange(x0.numel() as i64, (Kind::Float, Device::Cpu)).reshape(x0.size()) + 0.5)
                    .sin()
                    .to_kind(kind);
                let run = |f: fn(&Tensor) -> Tensor| {
                    let x = x0.detach().copy().set_requires_grad(true);
                    let y = f(&x);
                    (y.shallow_clone() * &w).sum(Kind::Float).backward();
                    (y, x.grad())
                };
                let (y, g) = run(leaky_relu);
                let (y_ref, g_ref) = run(leaky_relu_reference);
                assert!(y.equal(&y_ref), "{kind:?}: the same values, bit for bit");
                assert!(g.equal(&g_ref), "{kind:?}: the same gradients");
                assert_eq!(is_channels_last(&y), is_channels_last(&x0), "the layout is kept");
                // The law: upstream gradient × 1 above zero, × 0.2 below.
                let (above, below) = (x0.gt(0.0).to_kind(kind), x0.lt(0.0).to_kind(kind));
                let law = &w * above + &w * below * LEAKY_SLOPE;
                let err = (g.to_kind(Kind::Double) - law.to_kind(Kind::Double)).abs().max().double_value(&[]);
                assert!(err <= if kind == Kind::BFloat16 { 4e-3 } else { 1e-6 }, "{kind:?}: {err}");
            }
        }
        // A kind ATen's operator refuses is an error from the native call, not a crash.
        let b = Tensor::from_slice(&[true, false]);
        let err = crate::native::leaky_relu(&b, LEAKY_SLOPE).expect_err("bool input");
        assert!(err.to_string().contains("leaky_relu"), "{err}");
    }

    #[test]
    fn leaky_relu_gradient_matches_finite_differences() {
        let x = Tensor::from_slice(&[-1.5f64, -0.25, 0.3, 2.0]).set_requires_grad(true);
        leaky_relu(&x).pow_tensor_scalar(2).sum(Kind::Double).backward();
        let g = Vec::<f64>::try_from(x.grad()).unwrap();
        let f = |v: f64| if v > 0.0 { v } else { LEAKY_SLOPE * v };
        for (i, v) in [-1.5f64, -0.25, 0.3, 2.0].into_iter().enumerate() {
            let eps = 1e-6;
            let numeric = (f(v + eps).powi(2) - f(v - eps).powi(2)) / (2.0 * eps);
            assert!((g[i] - numeric).abs() < 1e-6 * (1.0 + numeric.abs()), "{v}: {} vs {numeric}", g[i]);
        }
    }

    #[test]
    fn untied_bias_gradient_matches_finite_differences() {
        tch::manual_seed(1);
        let mut vs = VarStore::new(Device::Cpu);
        vs.set_kind(Kind::Double);
        let conv = WnConv2d::new(&vs.root(), 2, 3, 3, (4, 4));
        let x = Tensor::randn([1, 2, 4, 4], (Kind::Double, Device::Cpu));
        let loss = |c: &WnConv2d| leaky_relu(&c.forward(&x)).pow_tensor_scalar(2).sum(Kind::Double);
        let l = loss(&conv);
        l.backward();
        let eps = 1e-6;
        for (param, idx) in [(&conv.g, vec![1i64]), (&conv.v, vec![2, 1, 0, 2]), (&conv.bias, vec![0, 3, 1])] {
            let analytic = param.grad().double_value(&idx);
            let bump = |d: f64| {
                tch::no_grad(|| {
                    let cur = param.double_value(&idx);
                    let _ = element(param, &idx).fill_(cur + d);
                });
            };
            bump(eps);
            let lp = loss(&conv).double_value(&[]);
            bump(-2.0 * eps);
            let lm = loss(&conv).double_value(&[]);
            bump(eps);
            let numeric = (lp - lm) / (2.0 * eps);
            assert!((analytic - numeric).abs() < 1e-5 * (1.0 + numeric.abs()), "{analytic} vs {numeric}");
        }
    }

    /// Runs `forward` on a copy of `x0` that requires a gradient and back-propagates
    /// `Σ out · w`; returns the output and the gradients of x, v, g and the bias.
    fn run_conv(conv: &WnConv2d, x0: &Tensor, w: &Tensor, forward: fn(&WnConv2d, &Tensor) -> Tensor) -> Vec<Tensor> {
        for p in [&conv.v, &conv.g, &conv.bias] {
            let mut grad = p.grad();
            if grad.defined() {
                let _ = grad.zero_();
            }
        }
        let x = x0.detach().copy().set_requires_grad(true);
        let y = forward(conv, &x);
        (y.to_kind(Kind::Float) * w).sum(Kind::Float).backward();
        vec![y, x.grad(), conv.v.grad().copy(), conv.g.grad().copy(), conv.bias.grad().copy()]
    }

    #[test]
    fn the_untied_bias_node_gives_the_composed_values_and_gradients_bit_for_bit() {
        tch::manual_seed(5);
        let vs = VarStore::new(Device::Cpu);
        let conv = WnConv2d::new(&vs.root(), 3, 5, 3, (6, 7));
        tch::no_grad(|| {
            let _ = conv.bias.shallow_clone().normal_(0.0, 1.0);
        });
        for kind in [Kind::Float, Kind::BFloat16] {
            for batch in [1, 2, 3] {
                let x = Tensor::randn([batch, 3, 6, 7], (Kind::Float, Device::Cpu)).to_kind(kind);
                // An upstream gradient that is not uniform, so the bias's batch sum shows.
                let w = Tensor::randn([batch, 5, 6, 7], (Kind::Float, Device::Cpu));
                for xi in [x.shallow_clone(), channels_last(&x)] {
                    // The upstream gradient in the output's layout, as a network's next layer gives it.
                    let w = like(&w, &xi);
                    let fast = run_conv(&conv, &xi, &w, WnConv2d::forward_training);
                    let plain = run_conv(&conv, &xi, &w, WnConv2d::forward_reference);
                    let what = format!("{kind:?}, batch {batch}, channels-last {}", is_channels_last(&xi));
                    assert_eq!(is_channels_last(&fast[0]), is_channels_last(&xi), "{what}: the layout is kept");
                    for (name, (a, b)) in ["output", "x", "v", "g", "bias"].iter().zip(fast.iter().zip(&plain)) {
                        if kind == Kind::BFloat16 && batch == 3 && *name == "bias" {
                            // Three bf16 gradients summed in another order than ATen's: within one
                            // rounding of the result.
                            let err = (a - b).abs().max().double_value(&[]);
                            let scale = b.abs().max().double_value(&[]);
                            assert!(err <= scale / 128.0, "{what}: {name} {err}");
                        } else {
                            assert!(a.equal(b), "{what}: {name} differs");
                        }
                    }
                }
            }
        }
    }

    /// Bias, LeakyReLU and the bilinear ×2 from ATen's three operators.
    fn composed_bias_leaky_upsample(y: &Tensor, b: &Tensor) -> Tensor {
        resize(&leaky_relu(&(y + b)), 2.0)
    }

    #[test]
    fn the_one_pass_bias_leaky_upsample_gives_aten_s_values() {
        tch::manual_seed(11);
        // Odd sizes, a single row and column, two images (the bias shared across them).
        for (n, c, h, w) in [(1, 5, 4, 6), (2, 3, 1, 3), (1, 16, 7, 1), (2, 33, 5, 8)] {
            for kind in [Kind::Float, Kind::BFloat16] {
                let y = channels_last(&(Tensor::randn([n, c, h, w], (Kind::Float, Device::Cpu)) * 3.0).to_kind(kind));
                let b = channels_last(&Tensor::randn([1, c, h, w], (Kind::Float, Device::Cpu)).to_kind(kind));
                let fast = crate::native::bias_leaky_upsample(&y, &b, LEAKY_SLOPE).unwrap();
                let want = composed_bias_leaky_upsample(&y, &b);
                let what = format!("{kind:?}, [{n}, {c}, {h}, {w}]");
                assert_eq!(fast.size(), vec![n, c, 2 * h, 2 * w], "{what}");
                assert_eq!(fast.kind(), kind, "{what}");
                assert!(is_channels_last(&fast) || c == 1, "{what}: channels-last out");
                let (fast, want) = (fast.to_kind(Kind::Double), want.to_kind(Kind::Double));
                // The interpolation's additions in another order: within one rounding of the
                // result (fp32: a few units in the last place; bf16: 2⁻⁸ relative).
                let slack = if kind == Kind::Float { 1e-6 } else { 1.0 / 256.0 };
                let excess = ((&fast - &want).abs() - want.abs() * slack - 1e-6).max().double_value(&[]);
                assert!(excess <= 0.0, "{what}: {excess}");
                if kind == Kind::Float && n * c * h * w > 1000 {
                    // The one pass ran, not ATen's operators: its order of additions shows in
                    // some of fp32's last bits.
                    assert!(!fast.equal(&want), "{what}: ATen's bits everywhere");
                }
                if kind == Kind::BFloat16 {
                    // bf16's rounding hides the order of the additions almost everywhere.
                    let exact = fast.eq_tensor(&want).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
                    assert!(exact > 0.9, "{what}: only {exact} of the values are ATen's bit for bit");
                }
            }
        }
    }

    #[test]
    fn the_one_pass_bias_leaky_upsample_composes_what_it_does_not_serve() {
        tch::manual_seed(12);
        let y = Tensor::randn([1, 4, 3, 5], (Kind::Float, Device::Cpu));
        let b = Tensor::randn([1, 4, 3, 5], (Kind::Float, Device::Cpu));
        // NCHW, f64, and a bias in another layout than `y`: ATen's operators, so the same bits.
        for (y, b) in [
            (y.shallow_clone(), b.shallow_clone()),
            (channels_last(&y.to_kind(Kind::Double)), channels_last(&b.to_kind(Kind::Double))),
            (channels_last(&y), b.shallow_clone()),
        ] {
            let out = crate::native::bias_leaky_upsample(&y, &b, LEAKY_SLOPE).unwrap();
            assert!(out.equal(&composed_bias_leaky_upsample(&y, &b)), "{:?} {:?}", y.kind(), y.stride());
        }
        // With a gradient to carry, ATen's operators carry it.
        let yg = channels_last(&y).set_requires_grad(true);
        crate::native::bias_leaky_upsample(&yg, &channels_last(&b), LEAKY_SLOPE).unwrap().sum(Kind::Float).backward();
        assert!(yg.grad().defined(), "the gradient reaches y");
        for b in [
            Tensor::zeros([1, 4, 3, 6], (Kind::Float, Device::Cpu)),
            Tensor::zeros([4, 3, 5], (Kind::Float, Device::Cpu)),
        ] {
            let err =
                crate::native::bias_leaky_upsample(&channels_last(&y), &b, LEAKY_SLOPE).expect_err("wrong shapes");
            assert!(err.to_string().contains("x2") && err.to_string().contains("[1, C, H, W]"), "{err}");
        }
    }

    #[test]
    fn the_untied_bias_node_takes_other_layouts_and_refuses_wrong_shapes() {
        tch::manual_seed(6);
        let bias = Tensor::randn([4, 3, 5], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        // A layout neither NCHW nor channels-last (a transposed view) and f64 take the composed form.
        for y in [
            Tensor::randn([2, 4, 5, 3], (Kind::Float, Device::Cpu)).transpose(2, 3),
            Tensor::randn([2, 4, 3, 5], (Kind::Double, Device::Cpu)),
        ] {
            let out = crate::native::untied_bias_add(&y, &bias).unwrap();
            let want = &y + bias.to_kind(y.kind()).unsqueeze(0);
            assert!(out.equal(&want), "{:?} {:?}", y.kind(), y.stride());
            out.sum(Kind::Double).backward();
            let g = bias.grad();
            assert!(g.equal(&Tensor::full([4, 3, 5], 2.0, (Kind::Float, Device::Cpu))), "two images' gradient");
            let _ = bias.grad().zero_();
        }
        for (y, b) in [
            (Tensor::zeros([1, 4, 3, 6], (Kind::Float, Device::Cpu)), bias.shallow_clone()),
            (Tensor::zeros([4, 3, 5], (Kind::Float, Device::Cpu)), bias.shallow_clone()),
            (
                Tensor::zeros([1, 4, 3, 5], (Kind::Float, Device::Cpu)),
                Tensor::zeros([4, 15], (Kind::Float, Device::Cpu)),
            ),
        ] {
            let err = crate::native::untied_bias_add(&y, &b).expect_err("wrong shapes");
            assert!(err.to_string().contains("untied bias"), "{err}");
        }
    }

    #[test]
    fn the_untied_bias_node_gradient_matches_finite_differences_in_fp32() {
        // Σ w · (y + b) is linear in the bias: central differences are exact up to fp32 rounding.
        tch::manual_seed(7);
        let bias = Tensor::randn([3, 4, 5], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let y0 = Tensor::randn([2, 3, 4, 5], (Kind::Float, Device::Cpu));
        let w = Tensor::randn([2, 3, 4, 5], (Kind::Float, Device::Cpu));
        for y in [y0.shallow_clone(), channels_last(&y0)] {
            let w = like(&w, &y);
            let loss = || (crate::native::untied_bias_add(&y, &bias).unwrap() * &w).sum(Kind::Float);
            loss().backward();
            let grad = bias.grad().copy();
            let _ = bias.grad().zero_();
            for idx in [[0i64, 0, 0], [1, 2, 3], [2, 3, 4]] {
                let eps = 0.25;
                let at = |d: f64| {
                    tch::no_grad(|| {
                        let cur = bias.double_value(&idx);
                        let _ = element(&bias, &idx).fill_(cur + d);
                    });
                    let l = tch::no_grad(|| loss().double_value(&[]));
                    tch::no_grad(|| {
                        let cur = bias.double_value(&idx);
                        let _ = element(&bias, &idx).fill_(cur - d);
                    });
                    l
                };
                let numeric = (at(eps) - at(-eps)) / (2.0 * eps);
                let analytic = grad.double_value(&idx);
                assert!((analytic - numeric).abs() < 1e-4 * (1.0 + numeric.abs()), "{idx:?}: {analytic} vs {numeric}");
            }
        }
    }
}
