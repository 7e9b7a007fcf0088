//! AdamW (Loshchilov & Hutter 2019) written out, so that its state (first and second moments, step
//! count) can be saved and restored exactly; tch's built-in optimiser hides its state.
//!
//! Per parameter `p` with gradient `g`, at step `t` (from 1):
//! `m ← β1 m + (1 − β1) g`, `v ← β2 v + (1 − β2) g²`,
//! `p ← p − lr · (m / (1 − β1^t)) / (√(v / (1 − β2^t)) + ε) − lr · wd · p`.
//! Moments are kept in fp32 whatever the compute precision.
//!
//! The update of an fp32 CPU parameter whose gradient and moments are contiguous runs as one fused
//! loop over the four buffers ([`fused_update`]): about 28 bytes of memory traffic per element
//! against about 90 for the same formula as eight tensor operations, which stay as the reference
//! ([`AdamW::step_reference`]) and serve every other parameter (another precision or device, strided
//! tensors). A test holds the two to fp32 rounding over many steps.

use rayon::prelude::*;
use tch::{Device, Kind, Tensor};

pub use rh_infer::AdamWConfig;

/// The optimiser over a fixed, named list of parameters.
pub struct AdamW {
    pub config: AdamWConfig,
    pub params: Vec<(String, Tensor)>,
    pub m: Vec<Tensor>,
    pub v: Vec<Tensor>,
    pub step: u64,
}

impl AdamW {
    /// Named parameters, e.g. `VarStore::variables()` sorted by name (the order is the checkpoint
    /// order).
    pub fn new(mut params: Vec<(String, Tensor)>, config: AdamWConfig) -> AdamW {
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let zeros = |p: &Tensor| p.zeros_like().to_kind(Kind::Float);
        let m = params.iter().map(|(_, p)| zeros(p)).collect();
        let v = params.iter().map(|(_, p)| zeros(p)).collect();
        AdamW { config, params, m, v, step: 0 }
    }

    pub fn zero_grad(&mut self) {
        for (_, p) in &mut self.params {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
    }

    /// The global L2 norm of the stored gradients: one read of each fp32 CPU gradient (summed
    /// in f64), tensor reductions for any other ([`AdamW::grad_norm_reference`] for all).
    pub fn grad_norm(&self) -> f64 {
        let mut fused = 0.0f64;
        let mut rest = Vec::new();
        for (_, p) in &self.params {
            let g = p.grad();
            if !g.defined() {
                continue;
            }
            if fusable(&[&g]) {
                fused += sum_of_squares(&g);
            } else {
                rest.push(g.square().sum(Kind::Float));
            }
        }
        let rest = if rest.is_empty() { 0.0 } else { Tensor::stack(&rest, 0).sum(Kind::Double).double_value(&[]) };
        (fused + rest).sqrt()
    }

    /// [`AdamW::grad_norm`] as tensor reductions only (one per parameter, one read-back).
    pub fn grad_norm_reference(&self) -> f64 {
        let squares: Vec<Tensor> = self
            .params
            .iter()
            .map(|(_, p)| p.grad())
            .filter(|g| g.defined())
            .map(|g| g.square().sum(Kind::Float))
            .collect();
        if squares.is_empty() { 0.0 } else { Tensor::stack(&squares, 0).sum(Kind::Double).double_value(&[]).sqrt() }
    }

    /// Scales the stored gradients by `max / norm` when their global norm `norm` exceeds `max`
    /// (`max > 0`); a shorter gradient is left as it is.
    pub fn clip_grad_norm(&mut self, norm: f64, max: f64) {
        if !(max > 0.0 && norm > max) {
            return;
        }
        let scale = max / norm;
        tch::no_grad(|| {
            for (_, p) in &self.params {
                let mut g = p.grad();
                if g.defined() {
                    let _ = g.g_mul_scalar_(scale);
                }
            }
        });
    }

    /// One update from the gradients currently stored on the parameters.
    pub fn step(&mut self) {
        self.update(true);
    }

    /// [`AdamW::step`] as tensor operations only (the plain twin of the fused loop).
    pub fn step_reference(&mut self) {
        self.update(false);
    }

    fn update(&mut self, fuse: bool) {
        self.step += 1;
        let c = self.config;
        let t = self.step as i32;
        let bc1 = 1.0 - c.beta1.powi(t);
        let bc2 = 1.0 - c.beta2.powi(t);
        // In-place forms of the formula (two temporaries per parameter instead of about ten: the
        // update is bound by the number of tensor operations, not by arithmetic):
        // m ← m + (1 − β1)(g − m); v ← v + (1 − β2)(g² − v); p ← p·(1 − lr·wd) + m / d with
        // d = (√v / √bc2 + ε) · (−bc1 / lr).
        let k = Coefficients {
            one_minus_beta1: (1.0 - c.beta1) as f32,
            one_minus_beta2: (1.0 - c.beta2) as f32,
            inv_sqrt_bc2: (1.0 / bc2.sqrt()) as f32,
            eps: c.eps as f32,
            step_scale: (-bc1 / c.lr) as f32,
            decay: (1.0 - c.lr * c.weight_decay) as f32,
        };
        let (inv_sqrt_bc2, step_scale) = (1.0 / bc2.sqrt(), -bc1 / c.lr);
        tch::no_grad(|| {
            for (i, (_, p)) in self.params.iter_mut().enumerate() {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let m = &mut self.m[i];
                let v = &mut self.v[i];
                if fuse && fusable(&[&*p, &g, &*m, &*v]) {
                    fused_update(p, &g, m, v, &k);
                    continue;
                }
                let g = g.to_kind(Kind::Float);
                let _ = m.lerp_(&g, 1.0 - c.beta1);
                let _ = v.lerp_(&g.square(), 1.0 - c.beta2);
                let mut d = v.sqrt();
                let _ = d.g_mul_scalar_(inv_sqrt_bc2).g_add_scalar_(c.eps).g_mul_scalar_(step_scale);
                if p.kind() == Kind::Float {
                    let _ = p.g_mul_scalar_(1.0 - c.lr * c.weight_decay).addcdiv_(m, &d);
                } else {
                    let q = p.to_kind(Kind::Float).g_mul_scalar_(1.0 - c.lr * c.weight_decay).addcdiv_(m, &d);
                    p.copy_(&q);
                }
            }
        });
    }
}

/// The per-step constants of the update, in fp32.
struct Coefficients {
    one_minus_beta1: f32,
    one_minus_beta2: f32,
    inv_sqrt_bc2: f32,
    eps: f32,
    step_scale: f32,
    decay: f32,
}

/// Elements per task of the fused loop (large enough that a task's cost dwarfs its scheduling).
const FUSED_CHUNK: usize = 1 << 16;

/// Whether the fused loop may run on these tensors: fp32, on the CPU, contiguous, of one size.
fn fusable(ts: &[&Tensor]) -> bool {
    let n = ts[0].numel();
    ts.iter().all(|t| t.kind() == Kind::Float && t.device() == Device::Cpu && t.is_contiguous() && t.numel() == n)
}

/// `Σ g²` of a [`fusable`] tensor, in f64 (per task, then over the tasks in order); NaN or
/// infinite where an element is.
fn sum_of_squares(g: &Tensor) -> f64 {
    let n = g.numel();
    // SAFETY: `g` is a contiguous fp32 CPU tensor of `n` elements (`fusable`), so its data pointer
    // addresses `n` initialised f32 values; the slice is only read, and no tensor operation runs
    // while it lives (it ends with this function).
    let g = unsafe { std::slice::from_raw_parts(g.data_ptr() as *const f32, n) };
    // Per task, then over the tasks in order: the same sum on any thread count (a parallel `sum`
    // would combine the partial sums in an order that depends on work stealing).
    let partial: Vec<f64> =
        g.par_chunks(FUSED_CHUNK).map(|c| c.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>()).collect();
    partial.iter().sum()
}

/// The update of one parameter `p` from its gradient `g`, moments `m`, `v`, in one pass over
/// the four buffers (the same formula as the tensor operations of [`AdamW::step_reference`]).
/// The caller has checked [`fusable`].
fn fused_update(p: &mut Tensor, g: &Tensor, m: &mut Tensor, v: &mut Tensor, k: &Coefficients) {
    let n = p.numel();
    // SAFETY: the four tensors are contiguous fp32 CPU tensors of `n` elements (`fusable`), so each
    // data pointer addresses `n` initialised f32 values. They are four distinct allocations: `m`
    // and `v` were allocated by `AdamW::new` for this optimiser alone, and a gradient never shares
    // its parameter's storage. Nothing else reads or writes them while these slices live: the
    // optimiser holds the only handles used during the step, no tensor operation runs
    // concurrently (the trainer is single-threaded around libtorch), and the slices end with this
    // function.
    let (p, g, m, v) = unsafe {
        (
            std::slice::from_raw_parts_mut(p.data_ptr() as *mut f32, n),
            std::slice::from_raw_parts(g.data_ptr() as *const f32, n),
            std::slice::from_raw_parts_mut(m.data_ptr() as *mut f32, n),
            std::slice::from_raw_parts_mut(v.data_ptr() as *mut f32, n),
        )
    };
    p.par_chunks_mut(FUSED_CHUNK)
        .zip(g.par_chunks(FUSED_CHUNK))
        .zip(m.par_chunks_mut(FUSED_CHUNK))
        .zip(v.par_chunks_mut(FUSED_CHUNK))
        .for_each(|(((p, g), m), v)| {
            for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                *m += k.one_minus_beta1 * (g - *m);
                *v += k.one_minus_beta2 * (g * g - *v);
                let d = (v.sqrt() * k.inv_sqrt_bc2 + k.eps) * k.step_scale;
                *p = *p * k.decay + *m / d;
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_formula_on_a_scalar_quadratic() {
        let p = Tensor::from_slice(&[1.5f64]).set_requires_grad(true);
        let cfg = AdamWConfig { lr: 0.1, weight_decay: 0.05, ..Default::default() };
        let mut opt = AdamW::new(vec![("p".into(), p.shallow_clone())], cfg);
        let (mut x, mut m, mut v) = (1.5f64, 0.0f64, 0.0f64);
        for t in 1..=20 {
            opt.zero_grad();
            (&p * &p * 3.0).sum(Kind::Double).backward();
            opt.step();
            let g = 6.0 * x;
            m = 0.9 * m + 0.1 * g;
            v = 0.999 * v + 0.001 * g * g;
            let mh = m / (1.0 - 0.9f64.powi(t));
            let vh = v / (1.0 - 0.999f64.powi(t));
            x -= 0.1 * mh / (vh.sqrt() + 1e-8) + 0.1 * 0.05 * x;
            // Moments are fp32, so agreement is to fp32 precision.
            assert!((p.double_value(&[0]) - x).abs() < 1e-5, "step {t}");
        }
        assert!(x.abs() < 1.5);
    }

    /// The fused loop follows the tensor operations over many steps, on parameters of the
    /// shapes a network has (a conv weight, a bias, one longer than a task) and fp32 gradients of
    /// every scale; a parameter that cannot take the fused loop (fp64) gets the tensor operations.
    #[test]
    fn the_fused_update_follows_the_tensor_operations() {
        // Deterministic pseudo-random values (libtorch's global generator is shared with the
        // tests running beside this one): sin of a large multiple of the element index.
        let wave = |size: &[i64], kind: Kind, phase: f64| {
            let n: i64 = size.iter().product();
            (Tensor::arange(n, (Kind::Double, Device::Cpu)) * 12.9898 + phase).sin().view(size).to_kind(kind)
        };
        let make = || -> Vec<(String, Tensor)> {
            [vec![64, 32, 3, 3], vec![64], vec![FUSED_CHUNK as i64 + 77]]
                .into_iter()
                .enumerate()
                .map(|(i, s)| (format!("p{i}"), wave(&s, Kind::Float, i as f64).set_requires_grad(true)))
                .chain(std::iter::once(("q".to_string(), wave(&[5], Kind::Double, 7.0).set_requires_grad(true))))
                .collect()
        };
        let cfg = AdamWConfig { lr: 1e-2, weight_decay: 0.01, ..Default::default() };
        let (a, b) = (make(), make());
        let handles = |ps: &[(String, Tensor)]| ps.iter().map(|(n, t)| (n.clone(), t.shallow_clone())).collect();
        let mut fused = AdamW::new(handles(&a), cfg);
        let mut plain = AdamW::new(handles(&b), cfg);
        assert!(fused.params.iter().take(3).all(|(_, p)| fusable(&[p, p, p, p])));
        assert!(!fusable(&[&fused.params[3].1, &fused.params[3].1]));
        for step in 0..40 {
            for (opt, params) in [(&mut fused, &a), (&mut plain, &b)] {
                opt.zero_grad();
                // A loss whose gradient varies in scale by 10⁴ across steps and elements.
                let loss = params
                    .iter()
                    .map(|(_, p)| {
                        let w = wave(&p.size(), p.kind(), 100.0 + step as f64) * 10f64.powi(step % 5 - 2);
                        (p * &w + p * p * 0.5).sum(Kind::Double)
                    })
                    .fold(Tensor::zeros([], (Kind::Double, Device::Cpu)), |s, x| s + x);
                loss.backward();
            }
            let (nf, np) = (fused.grad_norm(), plain.grad_norm_reference());
            assert!((nf - np).abs() <= 1e-6 * np && np > 0.0, "step {step}: gradient norm {nf} vs {np}");
            fused.step();
            plain.step_reference();
        }
        let mut moved = 0.0f64;
        for ((x, y), (_, start)) in fused.params.iter().zip(&plain.params).zip(make()) {
            let scale = y.1.abs().max().double_value(&[]);
            let diff = (&x.1 - &y.1).abs().max().double_value(&[]);
            assert!(diff <= 1e-5 * scale, "{}: fused and plain differ by {diff} (scale {scale})", x.0);
            moved = moved.max((&y.1 - start).abs().max().double_value(&[]));
        }
        for (mf, mp) in fused.m.iter().zip(&plain.m).chain(fused.v.iter().zip(&plain.v)) {
            let diff = (mf - mp).abs().max().double_value(&[]);
            assert!(diff <= 1e-5 * mp.abs().max().double_value(&[]), "moments differ by {diff}");
        }
        assert!(moved > 0.1, "the parameters moved ({moved})");
        // A non-finite gradient element makes the norm non-finite (the trainer's divergence guard).
        let _ = fused.params[2].1.grad().get(5).fill_(f64::NAN);
        assert!(fused.grad_norm().is_nan());
    }

    #[test]
    fn clipping_shortens_long_gradients_to_the_limit_and_keeps_their_direction() {
        let a = Tensor::from_slice(&[1.0f32, -2.0]).set_requires_grad(true);
        let b = Tensor::from_slice(&[0.5f32]).set_requires_grad(true);
        let mut opt =
            AdamW::new(vec![("a".into(), a.shallow_clone()), ("b".into(), b.shallow_clone())], Default::default());
        let grads = |opt: &AdamW| -> Vec<f64> {
            opt.params.iter().flat_map(|(_, p)| Vec::<f64>::try_from(p.grad().to_kind(Kind::Double)).unwrap()).collect()
        };
        let backward = |opt: &mut AdamW| {
            opt.zero_grad();
            // Gradients 3a = (3, −6) and 4b = 2.
            ((&a * &a * 1.5).sum(Kind::Float) + (&b * &b * 2.0).sum(Kind::Float)).backward();
        };
        backward(&mut opt);
        let before = grads(&opt);
        let norm = opt.grad_norm();
        let want = before.iter().map(|g| g * g).sum::<f64>().sqrt();
        assert!((norm - want).abs() < 1e-5 * want && (want - 7.0).abs() < 1e-5, "{norm} vs {want}");
        // Shorter than the limit: untouched.
        opt.clip_grad_norm(norm, 10.0);
        assert_eq!(grads(&opt), before);
        // Longer: scaled to the limit, the same direction.
        opt.clip_grad_norm(norm, 3.5);
        let after = grads(&opt);
        assert!((opt.grad_norm() - 3.5).abs() < 1e-5);
        for (x, y) in before.iter().zip(&after) {
            assert!((y - x * 0.5).abs() < 1e-6, "{x} → {y}");
        }
        // No limit: untouched.
        opt.clip_grad_norm(3.5, 0.0);
        assert_eq!(grads(&opt), after);
    }
}
