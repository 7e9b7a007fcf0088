//! The PyTorch twin of `rhands bench relight` (`docs/ARCHITECTURE.md`, "PyTorch twin"): the
//! student decoder and the U-Net of the teacher (the traced teacher's, 6S outputs), run by rhands and by the pinned torch
//! wheel's own Python on the same weights, inputs, precision, layouts and thread count, in the
//! same benchmark run, with a square GEMM of the same precision as the practical peak.
//!
//! rhands writes the weights (`v`, `g`, untied bias of every convolution), the inputs and its
//! own outputs as raw little-endian fp32 files with a `manifest.json` into a temporary folder and
//! starts `torch_twin.py` (embedded in the binary) there. The script answers first with its
//! outputs' differences from rhands' (`*_rel_diff`; the benchmark stops if they exceed rounding,
//! so a twin that computed something else cannot pass for a fast one), then with one timed
//! repetition per case name rhands sends it, alternating with rhands' own repetitions.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use rh_infer::times::sync;
use rh_infer::{Method, TrainConfig};
use rh_nets::layers::{Freeze, WnConv2d, is_channels_last};
use rh_nets::student::decode;
use rh_nets::teacher::UNet;
use rh_nets::{Runtime, Student};
use serde_json::{Map, Value, json};
use tch::{Device, Kind, Tensor, nn};

/// The twin's source, written next to the tensors it reads.
const SCRIPT: &str = include_str!("torch_twin.py");

/// Side of the square GEMM that measures the practical peak.
pub const GEMM_N: i64 = 2048;

/// The Python of the pinned torch wheel: `RHANDS_TORCH_PYTHON` when set, else the `bin/python`
/// of the virtual environment whose `torch/lib` the binary was linked against.
/// `None` where neither exists; an error where `RHANDS_TORCH_PYTHON` names a missing file.
pub fn torch_python() -> Result<Option<PathBuf>> {
    if let Some(p) = std::env::var_os("RHANDS_TORCH_PYTHON") {
        let p = PathBuf::from(p);
        if !p.is_file() {
            bail!("RHANDS_TORCH_PYTHON={}: no such file", p.display());
        }
        return Ok(Some(p));
    }
    // <venv>/lib/python3.X/site-packages/torch/lib
    let Some(lib) = rh_nets::device::torch_lib_dir() else { return Ok(None) };
    let python = Path::new(lib).ancestors().nth(5).map(|v| v.join("bin/python"));
    Ok(python.filter(|p| p.is_file()))
}

/// Where the twin's files go and what the manifest lists.
struct Writer {
    dir: PathBuf,
    count: usize,
}

impl Writer {
    /// `t` as fp32, row-major in its logical shape, plus the layout it had.
    fn tensor(&mut self, t: &Tensor) -> Result<Value> {
        let file = format!("t{}.f32", self.count);
        self.count += 1;
        let flat = t.to_device(Device::Cpu).to_kind(Kind::Float).contiguous().view(-1);
        let values = Vec::<f32>::try_from(&flat).context("copying a tensor for the PyTorch twin")?;
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let path = self.dir.join(&file);
        std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))?;
        Ok(json!({"file": file, "shape": t.size(), "channels_last": is_channels_last(t)}))
    }

    fn conv(&mut self, c: &WnConv2d) -> Result<Value> {
        Ok(json!({"kernel": c.kernel, "v": self.tensor(&c.v)?, "g": self.tensor(&c.g)?, "bias": self.tensor(&c.bias)?}))
    }
}

/// Zeroes the gradients that exist (a training step's start).
fn zero_grads(vars: &[Tensor]) {
    for v in vars {
        let mut g = v.grad();
        if g.defined() {
            let _ = g.zero_();
        }
    }
}

/// Floating-point operations of one decoder pass over `input` (multiply-adds count two).
pub fn decoder_flops(s: &Student, input: &[i64]) -> f64 {
    let (mut h, mut w) = (input[2] as f64, input[3] as f64);
    let mut flops = 0.0;
    for (i, c) in s.layers.iter().enumerate() {
        if s.upsample_before.contains(&i) {
            h *= 2.0;
            w *= 2.0;
        }
        let sz = c.v.size();
        flops += 2.0 * (sz[0] * sz[1] * sz[2] * sz[3]) as f64 * h * w * input[0] as f64;
    }
    flops
}

/// A U-Net at the teacher's sizes (`s`, `slab`; 6S outputs, the default traced teacher's) twice
/// over: one frozen for inference and one with the same weights left unfrozen for the training
/// step.
fn unets(s: i64, slab: i64, rt: &Runtime) -> Result<(nn::VarStore, UNet, nn::VarStore, UNet)> {
    let train_vs = nn::VarStore::new(rt.device);
    let train = UNet::new(&train_vs.root(), 7 * s, 6 * s, slab);
    let mut frozen_vs = nn::VarStore::new(rt.device);
    let mut frozen = UNet::new(&frozen_vs.root(), 7 * s, 6 * s, slab);
    frozen_vs.copy(&train_vs)?;
    frozen.freeze(rt.kind);
    Ok((frozen_vs, frozen, train_vs, train))
}

/// rhands' and the twin's times for the student decoder (on `input`, the concatenation a frame
/// feeds it, in the layout the model gives it), the U-Net at `preset` (forward and one training
/// step) and the GEMM; `reps` timed repetitions each (medians). The JSON object is
/// `{"rhands": {..}, "pytorch": {..}, "rhands_over_pytorch": {..}, ..}`, or `{"skipped": why}`
/// where the pinned Python cannot be found.
pub fn measure(s: &Student, input: &Tensor, preset: &str, rt: &Runtime, threads: usize, reps: usize) -> Result<Value> {
    let Some(python) = torch_python()? else {
        return Ok(json!({"skipped": "the pinned torch wheel's Python was not found (set RHANDS_TORCH_PYTHON)"}));
    };
    if rt.device != Device::Cpu {
        return Ok(json!({"skipped": "the twin runs on the CPU only"}));
    }
    let dir = std::env::temp_dir().join(format!("rhands-twin-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let result = measure_in(&dir, &python, s, input, preset, rt, threads, reps);
    std::fs::remove_dir_all(&dir).ok();
    result
}

/// The cases rhands times itself and asks the twin for (the twin's own names).
const CASES: [&str; 5] = ["decoder_ms", "decoder_step_ms", "unet_forward_ms", "unet_step_ms", "gemm_ms"];

/// The pause before each timed repetition of either side (see `measure_in`).
const IDLE_GAP: std::time::Duration = std::time::Duration::from_millis(30);

/// A case rhands times: its name and one repetition.
type RhandsCase<'a> = (&'static str, Box<dyn Fn() + 'a>);

/// The running twin: one timed repetition per request.
struct Twin {
    child: std::process::Child,
    stdin: std::process::ChildStdin,
    stdout: std::io::Lines<std::io::BufReader<std::process::ChildStdout>>,
    /// Where its stderr goes (a file, so that nothing blocks on a full pipe).
    stderr: PathBuf,
}

impl Twin {
    fn start(python: &Path, script: &Path, dir: &Path, threads: usize) -> Result<(Twin, Map<String, Value>)> {
        use std::io::BufRead;
        use std::process::Stdio;
        let stderr = dir.join("twin.stderr");
        let err_file = std::fs::File::create(&stderr).with_context(|| format!("creating {}", stderr.display()))?;
        let mut child = Command::new(python)
            .arg(script)
            .arg(dir)
            .env("OMP_NUM_THREADS", threads.to_string())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(err_file)
            .spawn()
            .with_context(|| format!("running {}", python.display()))?;
        let (Some(stdin), Some(stdout)) = (child.stdin.take(), child.stdout.take()) else {
            bail!("the PyTorch twin's pipes were not opened");
        };
        let mut twin = Twin { child, stdin, stdout: std::io::BufReader::new(stdout).lines(), stderr };
        let checks = twin.line()?;
        Ok((twin, checks))
    }

    /// The next JSON line; the twin's last line of stderr if it ended instead.
    fn line(&mut self) -> Result<Map<String, Value>> {
        match self.stdout.next() {
            Some(Ok(l)) => serde_json::from_str(&l).with_context(|| format!("reading the PyTorch twin's answer {l:?}")),
            _ => {
                let _ = self.child.wait();
                let err = std::fs::read_to_string(&self.stderr).unwrap_or_default();
                bail!("the PyTorch twin failed: {}", err.lines().last().unwrap_or("no message"))
            }
        }
    }

    /// One timed repetition of `case`, in ms.
    fn time(&mut self, case: &str) -> Result<f64> {
        use std::io::Write;
        writeln!(self.stdin, "{case}").context("writing to the PyTorch twin")?;
        let a = self.line()?;
        a.get(case).and_then(Value::as_f64).with_context(|| format!("the PyTorch twin answered {a:?} to {case}"))
    }
}

impl Drop for Twin {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[allow(clippy::too_many_arguments)]
fn measure_in(
    dir: &Path,
    python: &Path,
    s: &Student,
    input: &Tensor,
    preset: &str,
    rt: &Runtime,
    threads: usize,
    reps: usize,
) -> Result<Value> {
    let mut w = Writer { dir: dir.to_path_buf(), count: 0 };

    // The student decoder, frozen, as a frame runs it.
    let run_decoder = || tch::no_grad(|| sync(&decode(&s.layers, &s.upsample_before, input.shallow_clone())));
    let decoder = tch::no_grad(|| -> Result<Value> {
        let y = decode(&s.layers, &s.upsample_before, input.shallow_clone());
        let convs = s.layers.iter().map(|c| w.conv(c)).collect::<Result<Vec<_>>>()?;
        Ok(
            json!({"convs": convs, "upsample_before": s.upsample_before, "input": w.tensor(input)?, "output": w.tensor(&y)?}),
        )
    })?;

    // A decoder training step: layers of the same shapes, unfrozen, on the same input in the
    // training layout (channels-last for bf16 only); the loss is the mean square of the output.
    let dvs = nn::VarStore::new(rt.device);
    let (c_in, c_out) = (input.size()[1], s.layers.last().map_or(0, |c| c.v.size()[0]));
    let slab = input.size()[2] * (1 << s.upsample_before.len());
    let (dlayers, dups) = rh_nets::student::decoder(&dvs.root(), c_in, c_out, input.size()[2], slab, s.decoder);
    let dinput = if rt.kind == Kind::BFloat16 { input.shallow_clone() } else { input.contiguous() };
    let dvars = dvs.trainable_variables();
    let dstep = || {
        zero_grads(&dvars);
        let y = decode(&dlayers, &dups, dinput.shallow_clone());
        y.to_kind(Kind::Float).square().mean(Kind::Float).backward();
        y
    };
    let dy = dstep();
    let dgrad = dlayers[0].v.grad().copy();
    let decoder_step = json!({
        "convs": dlayers.iter().map(|c| w.conv(c)).collect::<Result<Vec<_>>>()?,
        "input": w.tensor(&dinput)?,
        "output": w.tensor(&dy)?,
        "grad_conv0_v": w.tensor(&dgrad)?,
    });

    // The U-Net: forward (frozen) and one training step (unfrozen), on the same weights.
    let cfg = TrainConfig::preset(Method::Teacher, preset)?;
    let (sd, slab) = (cfg.s as i64, cfg.slab() as i64);
    let (_fvs, frozen, train_vs, train) = unets(sd, slab, rt)?;
    tch::manual_seed(11);
    let features = Tensor::rand([1, 7 * sd, slab, slab], (Kind::Float, rt.device)).to_kind(rt.kind);
    // The model's input layouts (`Model::network_input`): inference's, and training's
    // (channels-last for bf16 only).
    let step_features = if rt.kind == Kind::BFloat16 { rt.layout(&features) } else { features.shallow_clone() };
    let features = rt.layout(&features);
    let theta = Tensor::randn([1, 25], (Kind::Float, rt.device)) * 0.3;
    let joint = tch::no_grad(|| frozen.joint.forward_theta(&theta.to_kind(rt.kind)));
    let y = tch::no_grad(|| frozen.forward_joint(&features, &joint));
    let run_unet = || tch::no_grad(|| sync(&frozen.forward_joint(&features, &joint)));
    let vars: Vec<Tensor> = train_vs.trainable_variables();
    let step = || {
        zero_grads(&vars);
        let y = train.forward_joint(&step_features, &joint);
        y.to_kind(Kind::Float).square().mean(Kind::Float).backward();
        y
    };
    let y_step = step();
    let grad = train.encoder[0].v.grad().copy();
    if (&y_step.to_kind(Kind::Float) - y.to_kind(Kind::Float)).abs().max().double_value(&[]) > 1e-2 {
        bail!("the U-Net's frozen and training paths disagree; the twin would compare different things");
    }
    let unet = json!({
        "encoder": train.encoder.iter().map(|c| w.conv(c)).collect::<Result<Vec<_>>>()?,
        "decoder": train.decoder.iter().map(|c| w.conv(c)).collect::<Result<Vec<_>>>()?,
        "input": w.tensor(&features)?,
        "step_input": w.tensor(&step_features)?,
        "joint": w.tensor(&joint)?,
        "output": w.tensor(&y)?,
        "grad_enc0_v": w.tensor(&grad)?,
    });

    // The practical peak: a square GEMM in the runtime's precision.
    let (a, b) =
        (Tensor::randn([GEMM_N, GEMM_N], (rt.kind, rt.device)), Tensor::randn([GEMM_N, GEMM_N], (rt.kind, rt.device)));
    let run_gemm = || sync(&a.mm(&b));

    let precision = if rt.kind == Kind::BFloat16 { "bf16" } else { "fp32" };
    let manifest = json!({
        "threads": threads, "precision": precision, "reps": reps, "decoder": decoder,
        "decoder_step": decoder_step, "unet": unet, "gemm": {"n": GEMM_N},
    });
    let manifest_path = dir.join("manifest.json");
    std::fs::write(&manifest_path, serde_json::to_vec(&manifest)?)
        .with_context(|| format!("writing {}", manifest_path.display()))?;
    let script = dir.join("torch_twin.py");
    std::fs::write(&script, SCRIPT).with_context(|| format!("writing {}", script.display()))?;
    tracing::info!("PyTorch twin: {}", python.display());
    let (mut twin, checks) = Twin::start(python, &script, dir, threads)?;
    // Both run the same libtorch: in fp32 the outputs agree to rounding; bf16 leaves more room.
    let tol = if rt.kind == Kind::BFloat16 { 5e-2 } else { 1e-4 };
    for (k, v) in checks.iter().filter(|(k, _)| k.ends_with("_rel_diff")) {
        let d = v.as_f64().unwrap_or(f64::INFINITY);
        if d.is_nan() || d > tol {
            bail!("the PyTorch twin computes something else than rhands: {k} = {d:e} (tolerance {tol:e})");
        }
    }
    // Alternating: one repetition of rhands, one of the twin, case by case; a warm-up of each
    // first. Medians of the repetitions. Each repetition starts after a pause long enough for
    // the other process's OpenMP workers, which spin for milliseconds after a parallel region,
    // to have gone to sleep: otherwise each side runs beside the other's spinning threads.
    let rh_runs: [RhandsCase; 5] = [
        (CASES[0], Box::new(run_decoder)),
        (CASES[1], Box::new(|| drop(dstep()))),
        (CASES[2], Box::new(run_unet)),
        (CASES[3], Box::new(|| drop(step()))),
        (CASES[4], Box::new(run_gemm)),
    ];
    let mut rh_ms: Vec<Vec<f64>> = vec![Vec::new(); CASES.len()];
    let mut py_ms: Vec<Vec<f64>> = vec![Vec::new(); CASES.len()];
    for rep in 0..=reps.max(1) {
        for (k, (case, run)) in rh_runs.iter().enumerate() {
            std::thread::sleep(IDLE_GAP);
            let start = Instant::now();
            run();
            let ms = start.elapsed().as_secs_f64() * 1e3;
            std::thread::sleep(IDLE_GAP);
            let py = twin.time(case)?;
            if rep > 0 {
                rh_ms[k].push(ms);
                py_ms[k].push(py);
            }
        }
    }
    drop(twin);
    let mut rh = Map::new();
    let mut py = checks;
    for (k, case) in CASES.iter().enumerate() {
        rh.insert(case.to_string(), json!(rh_core::metrics::median(&rh_ms[k])));
        py.insert(case.to_string(), json!(rh_core::metrics::median(&py_ms[k])));
    }
    let gflops = |ms: f64| 2.0 * (GEMM_N as f64).powi(3) / (ms * 1e-3) / 1e9;
    for m in [&mut rh, &mut py] {
        let g = gflops(m["gemm_ms"].as_f64().unwrap_or(f64::NAN));
        m.insert("gemm_gflops".into(), json!(g));
    }

    let f = |m: &Map<String, Value>, k: &str| m.get(k).and_then(Value::as_f64).unwrap_or(f64::NAN);
    let flops = decoder_flops(s, &input.size());
    let mut ratios = Map::new();
    for key in CASES {
        ratios.insert(key.replace("_ms", ""), json!(f(&rh, key) / f(&py, key)));
    }
    let decoder_gflops = flops / (f(&rh, "decoder_ms") * 1e-3) / 1e9;
    Ok(json!({
        "python": python.display().to_string(),
        "precision": precision,
        "threads": threads,
        "reps": reps,
        "decoder_gflop": flops / 1e9,
        "decoder_gflops": decoder_gflops,
        "decoder_gflops_over_gemm": decoder_gflops / f(&rh, "gemm_gflops"),
        "rhands": rh,
        "pytorch": py,
        "rhands_over_pytorch": ratios,
    }))
}
