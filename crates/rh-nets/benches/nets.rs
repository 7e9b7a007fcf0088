//! Network times at the `cpu` preset, median of repeated runs, in three layouts and precisions:
//! fp32 NCHW, fp32 channels-last and bf16 channels-last; forward alone, and one training step
//! (forward, a squared-error loss, backward). `cargo bench -p rh-nets`.

use std::time::Instant;

use rh_nets::layers::channels_last;
use rh_nets::student::Decoder;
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

type Net<'a> = Box<dyn Fn(&Tensor) -> Tensor + 'a>;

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
    let units = rh_nets::device::cpu_vector_units().join(", ");
    let p = rh_core::preset::Preset::cpu();
    let (s, slab, uv) = (p.s as i64, p.slab as i64, p.student_uv as i64);
    println!("machine: {cpu} ({units}), torch threads {threads}; preset cpu (S = {s}, slab {slab}², student UV {uv}²)");
    println!("| network | fp32 NCHW ms | fp32 channels-last ms | bf16 channels-last ms | max rel. diff bf16 |");
    println!("| --- | ---: | ---: | ---: | ---: |");
    let vs = nn::VarStore::new(Device::Cpu);
    let teacher = OlatTeacher::new(&(vs.root() / "teacher"), s, slab);
    let student = Student::new(&(vs.root() / "student"), s, uv, slab, true, Decoder::Paper);
    let fast = Student::new(&(vs.root() / "fast"), s, uv, slab, true, Decoder::Fast);
    let theta = Tensor::randn([1, 25], (Kind::Float, Device::Cpu)) * 0.3;
    let xt = Tensor::randn([1, 7 * s, slab, slab], (Kind::Float, Device::Cpu));
    let xs = Tensor::randn([1, 12, uv, uv], (Kind::Float, Device::Cpu));
    let nets: [(&str, Net, &Tensor); 3] = [
        ("teacher U-Net", Box::new(|x: &Tensor| teacher.forward_raw(x, &theta)), &xt),
        ("student CNN", Box::new(|x: &Tensor| student.forward_raw(x, &theta)), &xs),
        ("fast student CNN", Box::new(|x: &Tensor| fast.forward_raw(x, &theta)), &xs),
    ];
    for (name, run, x) in &nets {
        let inputs = [x.shallow_clone(), channels_last(x), channels_last(&x.to_kind(Kind::BFloat16))];
        let (fwd, rel) = tch::no_grad(|| {
            let y32 = run(x);
            let yb = run(&inputs[2]).to_kind(Kind::Float);
            let rel = ((&yb - &y32).abs().max() / y32.abs().max()).double_value(&[]);
            (inputs.each_ref().map(|xi| median_ms(|| drop(run(xi)), 9)), rel)
        });
        println!("| {name} forward | {:.1} | {:.1} | {:.1} | {rel:.1e} |", fwd[0], fwd[1], fwd[2]);
        let step = inputs.each_ref().map(|xi| {
            median_ms(
                || {
                    vs.variables().values().for_each(|v| {
                        let _ = v.grad().f_zero_();
                    });
                    run(xi).to_kind(Kind::Float).square().mean(Kind::Float).backward();
                },
                5,
            )
        });
        println!("| {name} training step | {:.1} | {:.1} | {:.1} | |", step[0], step[1], step[2]);
    }
}
