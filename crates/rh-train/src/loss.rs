//! Training losses (Goliath defaults; `docs/ARCHITECTURE.md`, "Training").
//!
//! - masked L2 on the 0–255 linear scale, scaled by 1/625 and averaged over masked pixels and
//!   channels;
//! - a structural term in place of the VGG perceptual loss (which needs weights we cannot load
//!   offline): 1 − SSIM on tone-mapped images, with exactly the SSIM of `rh_core::metrics`
//!   (11×11 Gaussian, σ = 1.5, valid windows), differentiable;
//! - a penalty on negative predicted colours: mean of ReLU(−c).
//!
//! Images are `[B, 3, H, W]`; masks `[B, 1, H, W]` in {0, 1}.

use tch::{Kind, Tensor};

/// Scale of the L2 term on the 0–255 scale.
pub const L2_SCALE: f64 = 1.0 / 625.0;

/// Masked L2 (0–255 scale) × 1/625.
pub fn masked_l2(pred: &Tensor, target: &Tensor, mask: &Tensor) -> Tensor {
    masked_mse(pred, target, mask) * L2_SCALE
}

/// Mean squared difference over the masked pixels and the channels (on tone-mapped images: the
/// evaluation's MSE, with a {0, 1} mask), summed in fp32 (in f64 for f64 inputs, which the
/// gradient checks use).
pub fn masked_mse(pred: &Tensor, target: &Tensor, mask: &Tensor) -> Tensor {
    let acc = if pred.kind() == Kind::Double { Kind::Double } else { Kind::Float };
    let d = (pred - target) * mask;
    let n = (mask.sum(acc) * pred.size()[1] as f64).clamp_min(1.0);
    d.pow_tensor_scalar(2).sum(acc) / n
}

/// Mean of ReLU(−c): pushes colours to stay non-negative.
pub fn negative_penalty(colour: &Tensor) -> Tensor {
    (-colour).relu().mean(Kind::Float)
}

/// The normalised 11-tap Gaussian (σ = 1.5) as an outer-product 2D kernel `[C, 1, 11, 11]`.
fn gaussian_kernel(channels: i64, kind: Kind, device: tch::Device) -> Tensor {
    let taps: Vec<f64> = (0..11).map(|i| (-0.5 * ((i as f64 - 5.0) / 1.5).powi(2)).exp()).collect();
    let s: f64 = taps.iter().sum();
    let g = Tensor::from_slice(&taps.iter().map(|t| t / s).collect::<Vec<_>>()).to_kind(kind).to_device(device);
    g.outer(&g).view([1, 1, 11, 11]).repeat([channels, 1, 1, 1])
}

/// Mean SSIM of display images in [0, 1], `[B, C, H, W]`, over valid windows and channels
/// (optionally only at window centres where `mask` > 0.5). Differentiable.
///
/// The five local moments (Gaussian means of a, b, a², b² and ab) come from one grouped
/// convolution over the five maps stacked along the channels: one pass and one backward pass
/// instead of five, the same arithmetic per channel. [`ssim_reference`] is the plain
/// five-convolution form it is tested against.
pub fn ssim(a: &Tensor, b: &Tensor, mask: Option<&Tensor>) -> Tensor {
    let c = a.size()[1];
    let k = gaussian_kernel(5 * c, a.kind(), a.device());
    let stacked = Tensor::cat(&[a, b, &(a * a), &(b * b), &(a * b)], 1);
    let m = stacked.conv2d::<Tensor>(&k, None, [1, 1], [0, 0], [1, 1], 5 * c).split(c, 1);
    let (mx, my) = (&m[0], &m[1]);
    ssim_of_moments(mx, my, &m[2] - mx * mx, &m[3] - my * my, &m[4] - mx * my, mask)
}

/// [`ssim`] with one convolution per moment: the reference form.
pub fn ssim_reference(a: &Tensor, b: &Tensor, mask: Option<&Tensor>) -> Tensor {
    let c = a.size()[1];
    let k = gaussian_kernel(c, a.kind(), a.device());
    let f = |x: &Tensor| x.conv2d::<Tensor>(&k, None, [1, 1], [0, 0], [1, 1], c);
    let (mx, my) = (f(a), f(b));
    let vx = f(&(a * a)) - &mx * &mx;
    let vy = f(&(b * b)) - &my * &my;
    let vxy = f(&(a * b)) - &mx * &my;
    ssim_of_moments(&mx, &my, vx, vy, vxy, mask)
}

/// The SSIM map of the local means, variances and covariance, averaged as [`ssim`] says.
fn ssim_of_moments(mx: &Tensor, my: &Tensor, vx: Tensor, vy: Tensor, vxy: Tensor, mask: Option<&Tensor>) -> Tensor {
    let (c1, c2) = (0.01f64.powi(2), 0.03f64.powi(2));
    let map = ((mx * my * 2.0 + c1) * (vxy * 2.0 + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2));
    match mask {
        None => map.mean(Kind::Float),
        Some(m) => {
            let s = m.size();
            let centre = m.narrow(2, 5, s[2] - 10).narrow(3, 5, s[3] - 10).gt(0.5).to_kind(map.kind());
            let per_channel = (&map * &centre).sum_dim_intlist(&[0i64, 2, 3][..], false, Kind::Float)
                / centre.sum(Kind::Float).clamp_min(1.0);
            per_channel.mean(Kind::Float)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rh_core::{GrayImage, RgbImage, Vec3};
    use tch::Device;

    fn to_tensor(img: &RgbImage) -> Tensor {
        let v: Vec<f32> = img.data.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
        Tensor::from_slice(&v).view([1, img.height as i64, img.width as i64, 3]).permute([0, 3, 1, 2]).contiguous()
    }

    fn pattern(w: u32, h: u32, k: f32) -> RgbImage {
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                Vec3::new((x * k).sin() * 0.5 + 0.5, (y * 0.3 + k).cos() * 0.4 + 0.5, ((x + y) * 0.05 * k).fract())
            })
            .collect();
        RgbImage { width: w, height: h, data }
    }

    #[test]
    fn ssim_loss_equals_the_metric() {
        let (a, b) = (pattern(23, 19, 0.7), pattern(23, 19, 0.9));
        let mut mask = GrayImage::new(23, 19);
        for y in 3..15 {
            for x in 4..20 {
                mask.set(x, y, 1.0);
            }
        }
        let (ta, tb) = (to_tensor(&a), to_tensor(&b));
        let tm = Tensor::from_slice(&mask.data).view([1, 1, 19, 23]);
        for m in [None, Some(&mask)] {
            let reference = rh_core::metrics::ssim(&a, &b, m).unwrap();
            let ours = ssim(&ta, &tb, m.map(|_| &tm)).double_value(&[]);
            assert!((ours - reference).abs() < 1e-5, "{ours} vs {reference}");
        }
    }

    #[test]
    fn stacked_ssim_equals_the_five_convolution_form_in_values_and_gradients() {
        // Two images of a batch, three channels, a mask that covers part of each.
        let a0 = Tensor::cat(&[to_tensor(&pattern(40, 33, 0.7)), to_tensor(&pattern(40, 33, 1.3))], 0);
        let b0 = Tensor::cat(&[to_tensor(&pattern(40, 33, 0.9)), to_tensor(&pattern(40, 33, 0.4))], 0);
        let mask = Tensor::rand([2, 1, 33, 40], (Kind::Float, tch::Device::Cpu)).gt(0.3).to_kind(Kind::Float);
        for kind in [Kind::Float, Kind::Double] {
            for m in [None, Some(&mask)] {
                let run = |f: fn(&Tensor, &Tensor, Option<&Tensor>) -> Tensor| {
                    let a = a0.to_kind(kind).detach().copy().set_requires_grad(true);
                    let b = b0.to_kind(kind).detach().copy().set_requires_grad(true);
                    let s = f(&a, &b, m.map(|t| t.to_kind(kind)).as_ref());
                    s.backward();
                    (s.double_value(&[]), a.grad(), b.grad())
                };
                let (s, ga, gb) = run(ssim);
                let (r, ra, rb) = run(ssim_reference);
                let tol = if kind == Kind::Double { 1e-12 } else { 1e-6 };
                assert!((s - r).abs() <= tol, "{kind:?}: {s} vs {r}");
                assert!(s < 0.9, "{kind:?}: the two patterns differ: {s}");
                for (g, rg) in [(ga, ra), (gb, rb)] {
                    let scale = rg.abs().max().double_value(&[]);
                    assert!(scale > 0.0, "{kind:?}: a zero gradient tests nothing");
                    let err = (g - &rg).abs().max().double_value(&[]);
                    assert!(err <= tol * 10.0 * scale.max(1.0), "{kind:?}: gradient differs by {err} (scale {scale})");
                }
            }
        }
    }

    /// The tone-mapped L2 is the evaluation's MSE (tone map, then the mean over the masked pixels'
    /// channels), and its gradient through the tone map matches central differences (f64).
    #[test]
    fn tone_mapped_l2_is_the_evaluation_mse_and_its_gradient_checks() {
        use crate::trainer::tone_map;
        // Linear 0–255 values spanning the tone map's linear segment, its power branch and its clamp.
        let linear = |k: f32| {
            let mut img = pattern(23, 19, k);
            img.data.iter_mut().for_each(|p| *p = *p * *p * 300.0);
            img
        };
        let (a, b) = (linear(0.7), linear(0.9));
        let mut mask = GrayImage::new(23, 19);
        for y in 3..15 {
            for x in 4..20 {
                mask.set(x, y, 1.0);
            }
        }
        let tm = Tensor::from_slice(&mask.data).view([1, 1, 19, 23]);
        let exposure = 0.8;
        let ours = masked_mse(&tone_map(&to_tensor(&a), exposure), &tone_map(&to_tensor(&b), exposure), &tm);
        let to_unit = |img: &RgbImage| RgbImage { data: img.data.iter().map(|p| *p / 255.0).collect(), ..img.clone() };
        let (ea, eb) = (
            rh_core::tonemap::tonemap(&to_unit(&a), exposure as f32),
            rh_core::tonemap::tonemap(&to_unit(&b), exposure as f32),
        );
        let reference = rh_core::metrics::mse(&ea, &eb, Some(&mask)).unwrap();
        assert!((ours.double_value(&[]) - reference).abs() < 1e-6 * reference, "{ours} vs {reference}");
        assert!(reference > 1e-3, "the images differ: {reference}");

        let p = to_tensor(&a).to_kind(Kind::Double).set_requires_grad(true);
        let t = to_tensor(&b).to_kind(Kind::Double);
        let m = tm.to_kind(Kind::Double);
        let f = |x: &Tensor| masked_mse(&tone_map(x, exposure), &tone_map(&t, exposure), &m);
        f(&p).backward();
        let grad = p.grad();
        let x0 = p.detach();
        let mut checked = 0;
        for i in (0..3 * 19 * 23).step_by(37) {
            let v = x0.view([-1]).double_value(&[i]) * exposure / 255.0;
            // Central differences need both sides on one branch of the tone map.
            if (v - 0.003_130_8).abs() < 1e-3 || (v - 1.0).abs() < 1e-3 {
                continue;
            }
            let h = 1e-4;
            let at = |d: f64| {
                let bump = Tensor::zeros([3 * 19 * 23], (Kind::Double, Device::Cpu));
                let _ = bump.get(i).fill_(d);
                f(&(&x0 + bump.view([1, 3, 19, 23]))).double_value(&[])
            };
            let fd = (at(h) - at(-h)) / (2.0 * h);
            let g = grad.view([-1]).double_value(&[i]);
            assert!((fd - g).abs() <= 1e-6 * (1.0 + g.abs() * 1e3), "element {i}: {g} against {fd}");
            checked += usize::from(g != 0.0);
        }
        assert!(checked > 5, "{checked} nonzero gradients checked");
    }

    #[test]
    fn masked_l2_and_penalty_follow_their_definitions() {
        let p = Tensor::from_slice(&[10.0f32, -5.0, 30.0, 0.0]).view([1, 1, 2, 2]);
        let t = Tensor::from_slice(&[0.0f32, 0.0, 0.0, 100.0]).view([1, 1, 2, 2]);
        let m = Tensor::from_slice(&[1.0f32, 1.0, 0.0, 0.0]).view([1, 1, 2, 2]);
        let l = masked_l2(&p, &t, &m).double_value(&[]);
        assert!((l - (100.0 + 25.0) / 2.0 / 625.0).abs() < 1e-6);
        assert!((negative_penalty(&p).double_value(&[]) - 5.0 / 4.0).abs() < 1e-6);
        let _ = Device::Cpu;
    }
}
