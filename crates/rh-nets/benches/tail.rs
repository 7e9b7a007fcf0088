//! A frozen decoder layer's output on its way into the next layer (untied bias, LeakyReLU and
//! the bilinear ×2) at the `cpu` preset's shapes, both decoders: ATen's three operators against
//! the one pass of `rh_nets::native::bias_leaky_upsample`, alternating, median of repeated
//! calls, and the largest difference between the two. `cargo bench -p rh-nets --bench tail`.

use std::time::Instant;

use rh_nets::layers::{LEAKY_SLOPE, channels_last, leaky_relu};
use rh_nets::teacher::resize;
use tch::{Device, Kind, Tensor};

fn main() {
    // As `rhands` runs: freed memory kept, so large outputs do not fault their pages each call.
    rh_core::alloc::keep_freed_memory();
    let threads = tch::get_num_threads();
    let units = rh_nets::device::cpu_vector_units().join(", ");
    println!("machine: {units}; torch threads {threads}; median of 60 alternating calls each");
    // (decoder, channels, input resolution) of the layers followed by a ×2 at cpu (UV 32², slab 128²).
    let layers = [("fast", 128, 32), ("fast", 64, 64), ("paper", 256, 32), ("paper", 128, 64)];
    for kind in [Kind::BFloat16, Kind::Float] {
        println!("\n{kind:?}, channels-last");
        println!("| decoder | layer output | ATen add, LeakyReLU, ×2 ms | one pass ms | ratio | max abs diff |");
        println!("| --- | --- | ---: | ---: | ---: | ---: |");
        for (decoder, c, hw) in layers {
            let y = channels_last(&Tensor::randn([1, c, hw, hw], (Kind::Float, Device::Cpu)).to_kind(kind));
            let b = channels_last(&(Tensor::randn([1, c, hw, hw], (Kind::Float, Device::Cpu)) * 0.5).to_kind(kind));
            let composed = || resize(&leaky_relu(&(&y + &b)), 2.0);
            let fused = || rh_nets::native::bias_leaky_upsample(&y, &b, LEAKY_SLOPE).expect("the one-pass kernel");
            let diff = (composed().to_kind(Kind::Float) - fused().to_kind(Kind::Float)).abs().max().double_value(&[]);
            let (mut ta, mut tb) = (Vec::new(), Vec::new());
            for _ in 0..60 {
                let s = Instant::now();
                let _ = composed();
                ta.push(s.elapsed().as_secs_f64() * 1e3);
                let s = Instant::now();
                let _ = fused();
                tb.push(s.elapsed().as_secs_f64() * 1e3);
            }
            let (a, b) = (median(ta), median(tb));
            println!("| {decoder} | {c} × {hw}² → {}² | {a:.3} | {b:.3} | {:.2} | {diff:.2e} |", 2 * hw, b / a);
        }
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}
