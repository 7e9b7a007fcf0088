//! Network forward times at the `cpu` preset: fp32 (NCHW) vs bf16 channels-last, median of
//! repeated runs. `cargo bench -p rh-nets`.

use std::time::Instant;

use rh_nets::layers::channels_last;
use rh_nets::{OlatTeacher, Student};
use tch::{Device, Kind, Tensor, nn};

fn median_ms(mut f: impl FnMut(), reps: usize) -> f64 {
    f(); // warm-up
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    t[reps / 2]
}

fn main() {
    let threads = tch::get_num_threads();
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_default();
    println!("machine: {cpu}, torch threads {threads}; preset cpu (S = 8, slab 128², student UV 32²)");
    println!("| network | fp32 NCHW ms | bf16 channels-last ms | max rel. diff |");
    println!("| --- | ---: | ---: | ---: |");
    let vs = nn::VarStore::new(Device::Cpu);
    let teacher = OlatTeacher::new(&(vs.root() / "teacher"), 8, 128);
    let student = Student::new(&(vs.root() / "student"), 8, 32, 128, true);
    let theta = Tensor::randn([1, 25], (Kind::Float, Device::Cpu)) * 0.3;
    let xt = Tensor::randn([1, 56, 128, 128], (Kind::Float, Device::Cpu));
    let xs = Tensor::randn([1, 12, 32, 32], (Kind::Float, Device::Cpu));
    tch::no_grad(|| {
        for (name, run) in [
            (
                "teacher U-Net forward",
                Box::new(|x: &Tensor| teacher.forward_raw(x, &theta)) as Box<dyn Fn(&Tensor) -> Tensor>,
            ),
            ("student CNN forward", Box::new(|x: &Tensor| student.forward_raw(x, &theta))),
        ] {
            let x = if name.starts_with("teacher") { &xt } else { &xs };
            let y32 = run(x);
            let fp32 = median_ms(|| drop(run(x)), 9);
            let xb = channels_last(&x.to_kind(Kind::BFloat16));
            let yb = run(&xb).to_kind(Kind::Float);
            let bf16 = median_ms(|| drop(run(&xb)), 9);
            let rel = ((&yb - &y32).abs().max() / y32.abs().max()).double_value(&[]);
            println!("| {name} | {fp32:.1} | {bf16:.1} | {rel:.1e} |");
        }
    });
}
