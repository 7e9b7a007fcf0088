//! The training loss's SSIM term at the `cpu` preset's image size, forward and backward, the
//! stacked form the trainer uses against the five-convolution reference, alternating in one run
//! (median of 62 each after two warm-up rounds, torch's own thread count, as `cargo bench -p rh-nets`).
//! `cargo bench -p rh-train --bench loss`.

use std::time::Instant;

use rh_train::loss::{ssim, ssim_reference};
use tch::{Device, Kind, Tensor};

type Ssim = fn(&Tensor, &Tensor, Option<&Tensor>) -> Tensor;

fn step_ms(f: Ssim, a0: &Tensor, b: &Tensor, mask: &Tensor) -> f64 {
    let a = a0.detach().copy().set_requires_grad(true);
    let t = Instant::now();
    f(&a, b, Some(mask)).backward();
    t.elapsed().as_secs_f64() * 1e3
}

fn main() {
    let threads = tch::get_num_threads();
    let size = rh_core::preset::Preset::cpu().image as i64;
    println!("SSIM loss, forward + backward, {size}² images, {threads} torch threads");
    println!("| batch | stacked ms | reference ms | reference ÷ stacked |");
    println!("| ---: | ---: | ---: | ---: |");
    for batch in [1, 2] {
        let a = Tensor::rand([batch, 3, size, size], (Kind::Float, Device::Cpu));
        let b = Tensor::rand([batch, 3, size, size], (Kind::Float, Device::Cpu));
        let mask = Tensor::rand([batch, 1, size, size], (Kind::Float, Device::Cpu)).gt(0.5).to_kind(Kind::Float);
        let (mut fast, mut reference) = (Vec::new(), Vec::new());
        for i in 0..64 {
            let (f, r) = (step_ms(ssim, &a, &b, &mask), step_ms(ssim_reference, &a, &b, &mask));
            // The first two rounds warm the allocator and oneDNN's primitive cache.
            if i >= 2 {
                fast.push(f);
                reference.push(r);
            }
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let (f, r) = (median(&mut fast), median(&mut reference));
        println!("| {batch} | {f:.2} | {r:.2} | {:.2} |", r / f);
    }
}
