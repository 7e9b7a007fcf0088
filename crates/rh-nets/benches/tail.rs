//! A frozen decoder layer's output on its way into the next layer (untied bias, LeakyReLU and
//! the bilinear ×2) at the `cpu` preset's shapes, both decoders: ATen's three operators against
//! the one pass of `rh_nets::native::bias_leaky_upsample`, alternating, median of repeated
//! calls, and the largest difference between the two; then whole frozen networks (the fast and
//! the paper's student decoder, the teacher's U-Net) with their ×2s in one pass against the
//! separate operators. `cargo bench -p rh-nets --bench tail`.

use std::time::Instant;

use rh_nets::layers::{Freeze, LEAKY_SLOPE, channels_last, leaky_relu, resize};
use rh_nets::student::{Decoder, decode, decode_composed};
use rh_nets::{OlatTeacher, Student};
use tch::{Device, Kind, Tensor, nn};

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
            let (a, b) = alternate(60, composed, fused);
            println!("| {decoder} | {c} × {hw}² → {}² | {a:.3} | {b:.3} | {:.2} | {diff:.2e} |", 2 * hw, b / a);
        }
    }
    networks();
}

/// Frozen networks at cpu sizes, bf16 channels-last, random weights: the ×2s in one pass
/// against separate operators, alternating, median of 30 calls each.
fn networks() {
    let p = rh_core::preset::Preset::cpu();
    let (s, slab, uv) = (p.s as i64, p.slab as i64, p.student_uv as i64);
    let kind = Kind::BFloat16;
    let vs = nn::VarStore::new(Device::Cpu);
    let mut fast = Student::new(&(vs.root() / "fast"), s, uv, slab, true, Decoder::Fast);
    let mut paper = Student::new(&(vs.root() / "paper"), s, uv, slab, true, Decoder::Paper);
    let mut teacher = OlatTeacher::new(&(vs.root() / "teacher"), s, slab);
    fast.freeze(kind);
    paper.freeze(kind);
    teacher.freeze(kind);
    let xs = channels_last(&Tensor::randn([1, 76, uv, uv], (Kind::Float, Device::Cpu)).to_kind(kind));
    let xt = channels_last(&Tensor::randn([1, 7 * s, slab, slab], (Kind::Float, Device::Cpu)).to_kind(kind));
    let theta = (Tensor::randn([1, 25], (Kind::Float, Device::Cpu)) * 0.3).to_kind(kind);
    let joint = tch::no_grad(|| teacher.unet.joint.forward_theta(&theta));
    println!("\nwhole frozen networks, bf16 channels-last, median of 30 alternating calls");
    println!("| network | separate operators ms | ×2s in one pass ms | ratio |");
    println!("| --- | ---: | ---: | ---: |");
    type Pair<'a> = (&'a str, Box<dyn Fn() -> Tensor + 'a>, Box<dyn Fn() -> Tensor + 'a>);
    let cases: [Pair; 3] = [
        (
            "fast student decoder",
            Box::new(|| decode_composed(&fast.layers, &fast.upsample_before, xs.shallow_clone())),
            Box::new(|| decode(&fast.layers, &fast.upsample_before, xs.shallow_clone())),
        ),
        (
            "paper student decoder",
            Box::new(|| decode_composed(&paper.layers, &paper.upsample_before, xs.shallow_clone())),
            Box::new(|| decode(&paper.layers, &paper.upsample_before, xs.shallow_clone())),
        ),
        (
            "teacher U-Net",
            Box::new(|| teacher.unet.forward_joint_composed(&xt, &joint)),
            Box::new(|| teacher.unet.forward_joint(&xt, &joint)),
        ),
    ];
    tch::no_grad(|| {
        for (name, composed, one_pass) in &cases {
            let (a, b) = alternate(31, composed, one_pass);
            println!("| {name} | {a:.2} | {b:.2} | {:.2} |", b / a);
        }
    });
}

/// Medians (ms) of `calls` calls of `a` and of `b`, alternating.
fn alternate<T>(calls: usize, a: impl Fn() -> T, b: impl Fn() -> T) -> (f64, f64) {
    let (mut ta, mut tb) = (Vec::new(), Vec::new());
    for _ in 0..calls {
        let s = Instant::now();
        std::hint::black_box(a());
        ta.push(s.elapsed().as_secs_f64() * 1e3);
        let s = Instant::now();
        std::hint::black_box(b());
        tb.push(s.elapsed().as_secs_f64() * 1e3);
    }
    (median(ta), median(tb))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}
