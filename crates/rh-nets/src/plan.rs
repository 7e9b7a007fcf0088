//! Applying a render plan in tch, differentiably.
//!
//! With frozen opacity the image is linear in the RGB slab: `I[p, c] = Σ_k w_k · slab[c, v_k]`
//! over the plan entries `k` of pixel `p`, plus `(1 − A_p) · bg`. The plan is CSR (per pixel
//! contiguous entries, `row_ptr` of length pixels + 1). Here it becomes a gather of the slab at the
//! entries' voxels, a multiply by the weights and an `index_add` into the pixels; autograd gives
//! the gradient with respect to the slab (the transpose product) with no custom backward.

use tch::{Device, Kind, Tensor};

/// A render plan moved to the tensor device.
#[derive(Debug)]
pub struct TensorPlan {
    /// Pixel of every entry, `[E]` (i64).
    pub pixel: Tensor,
    /// Voxel of every entry (index into one colour channel of the flattened slab), `[E]` (i64).
    pub voxel: Tensor,
    /// Weight of every entry, `[E]`.
    pub weight: Tensor,
    /// Accumulated opacity per pixel, `[P]`.
    pub alpha: Tensor,
    pub width: i64,
    pub height: i64,
}

impl TensorPlan {
    /// From CSR arrays: `row_ptr` (pixels + 1), `voxel` and `weight` (entries), `alpha` (pixels).
    pub fn from_csr(
        row_ptr: &[u32],
        voxel: &[u32],
        weight: &[f32],
        alpha: &[f32],
        width: u32,
        height: u32,
        device: Device,
    ) -> TensorPlan {
        let pixel: Vec<i64> = row_ptr
            .windows(2)
            .enumerate()
            .flat_map(|(p, w)| std::iter::repeat_n(p as i64, (w[1] - w[0]) as usize))
            .collect();
        let voxel: Vec<i64> = voxel.iter().map(|&v| v as i64).collect();
        TensorPlan {
            pixel: Tensor::from_slice(&pixel).to_device(device),
            voxel: Tensor::from_slice(&voxel).to_device(device),
            weight: Tensor::from_slice(weight).to_device(device),
            alpha: Tensor::from_slice(alpha).to_device(device),
            width: width as i64,
            height: height as i64,
        }
    }

    /// `slab`: `[3, V]` (colour channels × voxels); `background`: RGB. Returns `[3, H, W]`.
    pub fn apply(&self, slab: &Tensor, background: [f64; 3]) -> Tensor {
        self.apply_batch(slab, background).squeeze_dim(0)
    }

    /// [`TensorPlan::apply`] to `B` slabs at once: `slabs` `[3B, V]` (slab `b`'s channels in rows
    /// `3b..3b + 3`), returns `[B, 3, H, W]`, each image what `apply` gives its slab alone (the
    /// same gather, products and additions in the same order, one pass over the entries for all).
    pub fn apply_batch(&self, slabs: &Tensor, background: [f64; 3]) -> Tensor {
        let rows = slabs.size()[0];
        let b = rows / 3;
        let gathered = slabs.index_select(1, &self.voxel) * self.weight.to_kind(slabs.kind()).unsqueeze(0);
        let pixels = self.width * self.height;
        let img = Tensor::zeros([rows, pixels], (slabs.kind(), slabs.device())).index_add(1, &self.pixel, &gathered);
        let bg =
            Tensor::from_slice(&background).to_kind(slabs.kind()).to_device(slabs.device()).repeat([b]).view([rows, 1]);
        let img = img + bg * (-self.alpha.to_kind(slabs.kind()) + 1.0).unsqueeze(0);
        img.view([b, 3, self.height, self.width])
    }

    /// Alpha image `[1, H, W]`.
    pub fn alpha_image(&self) -> Tensor {
        self.alpha.view([1, self.height, self.width])
    }
}

/// Kind of the plan's weights.
pub const PLAN_KIND: Kind = Kind::Float;

#[cfg(test)]
mod tests {
    use super::*;

    /// A small random plan (deterministic LCG) and the plain-loop image as the reference.
    fn random_plan(pixels: usize, voxels: usize) -> (Vec<u32>, Vec<u32>, Vec<f32>, Vec<f32>) {
        let mut s = 12345u64;
        let mut next = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 33) as u32
        };
        let (mut row, mut vox, mut w, mut alpha) = (vec![0u32], vec![], vec![], vec![]);
        for _ in 0..pixels {
            let n = next() % 5;
            let mut a = 0.0;
            for _ in 0..n {
                vox.push(next() % voxels as u32);
                let wt = (next() % 1000) as f32 / 5000.0;
                w.push(wt);
                a += wt;
            }
            row.push(vox.len() as u32);
            alpha.push(a);
        }
        (row, vox, w, alpha)
    }

    /// Several slabs at once give each slab's own image, to the bit, in fp32 and bf16.
    #[test]
    fn apply_batch_gives_each_slab_its_own_image() {
        let (w, h, voxels) = (7u32, 6u32, 40usize);
        let (row, vox, wt, alpha) = random_plan((w * h) as usize, voxels);
        let plan = TensorPlan::from_csr(&row, &vox, &wt, &alpha, w, h, Device::Cpu);
        let bg = [0.1, 0.2, 0.3];
        for kind in [Kind::Float, Kind::BFloat16] {
            let slabs = (Tensor::arange(4 * 3 * voxels as i64, (Kind::Float, Device::Cpu)) * 0.37).sin().to_kind(kind);
            let slabs = slabs.view([12, voxels as i64]);
            let together = plan.apply_batch(&slabs, bg);
            assert_eq!(together.size(), vec![4, 3, h as i64, w as i64]);
            for b in 0..4 {
                let alone = plan.apply(&slabs.narrow(0, 3 * b, 3), bg);
                assert!(together.get(b).equal(&alone), "{kind:?} slab {b}");
            }
            assert!(!together.get(0).equal(&together.get(1)));
        }
    }

    #[test]
    fn apply_matches_a_plain_loop_and_its_gradient_matches_finite_differences() {
        let (w, h, voxels) = (5u32, 4u32, 30usize);
        let (row, vox, wt, alpha) = random_plan((w * h) as usize, voxels);
        let plan = TensorPlan::from_csr(&row, &vox, &wt, &alpha, w, h, Device::Cpu);
        let slab_v: Vec<f64> = (0..3 * voxels).map(|i| ((i * 37 % 101) as f64) / 50.0 - 1.0).collect();
        let slab = Tensor::from_slice(&slab_v).view([3, voxels as i64]).set_requires_grad(true);
        let bg = [0.1, 0.2, 0.3];
        let img = plan.apply(&slab, bg);
        for p in 0..(w * h) as usize {
            for c in 0..3 {
                let mut want = bg[c] * (1.0 - alpha[p] as f64);
                for k in row[p] as usize..row[p + 1] as usize {
                    want += wt[k] as f64 * slab_v[c * voxels + vox[k] as usize];
                }
                let got = img.double_value(&[c as i64, (p as u32 / w) as i64, (p as u32 % w) as i64]);
                assert!((got - want).abs() < 1e-6, "pixel {p} channel {c}");
            }
        }
        // Gradient of a non-linear loss through the plan vs central differences.
        let loss = |s: &Tensor| plan.apply(s, bg).pow_tensor_scalar(3).sum(Kind::Double);
        loss(&slab).backward();
        let grad = slab.grad();
        for idx in [[0i64, 3], [1, 17], [2, 29], [0, 0]] {
            let eps = 1e-6;
            let bump = |d: f64| {
                let t = slab.detach().copy();
                let _ = t.get(idx[0]).get(idx[1]).g_add_scalar_(d);
                loss(&t).double_value(&[])
            };
            let numeric = (bump(eps) - bump(-eps)) / (2.0 * eps);
            let analytic = grad.double_value(&idx);
            assert!((numeric - analytic).abs() < 1e-5 * (1.0 + numeric.abs()), "{idx:?}: {analytic} vs {numeric}");
        }
    }
}
