//! Training on a tiny light-stage capture (built once under target/tmp by
//! `rh_train::fixture::tiny_capture`): the teacher's and the GGX baseline's losses fall, a resumed
//! corrupt inputs give errors naming the file, the divergence guard keeps
//! the last good checkpoint, and the render path (features, plan, gradient) matches its plain
//! references (the evaluation's tests are `rh-eval`'s; exact resume is `resume.rs`, alone in its process). fp32 with one libtorch thread everywhere.

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::{capture, config, run_dir};

use rh_light::Light;
use rh_train::trainer::{MAX_ROLLBACKS, losses};
use rh_train::{Checkpoint, Decoder, Method, SampleSource, Split, TrainConfig, Trainer};
use rh_volume::march::Marcher;
use rh_volume::{DeepShadow, RenderPlan};
use tch::Kind;

fn copy_dir(from: &Path, to: &Path) {
    rh_train::fixture::copy_dir(from, to).unwrap();
}

/// Trains `method` for `steps` on three training samples (the first of the right-hand, left-hand
/// and two-hand sequences) and checks their mean loss (with the learned shadow, before and after)
/// falls by at least `factor`.
fn loss_falls(method: Method, steps: u64, factor: f64) {
    let dir = run_dir(&format!("falls-{}", method.name()));
    let mut t = Trainer::new(config(method, steps), capture(), &dir).unwrap();
    assert_eq!(t.keys.len(), 3 * 14, "3 sequences × 1 training frame × 2 cameras × 7 training lights");
    t.keys = vec![t.keys[0], t.keys[14], t.keys[28]];
    assert_eq!(t.keys.iter().map(|k| k.seq).collect::<Vec<_>>(), [0, 1, 2]);
    let keys = t.keys.clone();
    let before = t.mean_loss(&keys, false).unwrap().0;
    let summary = t.train(|_, _| {}).unwrap();
    let after = t.mean_loss(&keys, false).unwrap().0;
    eprintln!("{}: mean loss {before:.4} → {after:.4}", method.name());
    assert!(after < factor * before, "{}: mean loss {before:.4} → {after:.4}", method.name());
    assert_eq!(summary.steps, steps);
    let lines = t.run.read_metrics().unwrap();
    assert_eq!(lines.iter().map(|l| l.step).collect::<Vec<_>>(), (1..=steps).collect::<Vec<_>>());
    assert!(lines.iter().all(|l| l.loss.is_finite() && l.rate > 0.0 && (-1.0..=1.0).contains(&l.ssim)));
    let text = std::fs::read_to_string(t.run.config()).unwrap();
    let body: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(body[0], format!("method = \"{}\"", method.name()));
    assert_eq!(TrainConfig::load(&t.run.config()).unwrap(), t.cfg);
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn teacher_loss_falls() {
    loss_falls(Method::Teacher, 60, 0.75);
}

#[test]
fn ggx_loss_falls() {
    loss_falls(Method::Ggx, 60, 0.9);
}

/// With `lambda_shadow` the warm-up fits the learned shadow σ(shadow logit) to the physical
/// transmittance T that replaces it in the colour, so the learned shadow takes over where T left
/// off; without it, nothing pulls the shadow branch towards T.
#[test]
fn warmup_fits_the_learned_shadow_to_the_transmittance() {
    for method in [Method::Teacher, Method::Ggx] {
        let mut after = Vec::new();
        for lambda in [0.0, 1.0] {
            let dir = run_dir(&format!("shadow-{}-{lambda}", method.name()));
            let mut cfg = config(method, 40);
            (cfg.warmup_steps, cfg.lambda_shadow) = (40, lambda);
            // The traced teacher has no shadow branch; the volumetric one learns σ(shadow).
            cfg.visibility = rh_infer::Visibility::Volumetric;
            let mut t = Trainer::new(cfg, capture(), &dir).unwrap();
            t.keys = vec![t.keys[0], t.keys[14], t.keys[28]];
            let samples: Vec<_> = t.keys.clone().into_iter().map(|k| t.sample(k).unwrap()).collect();
            let err = |t: &Trainer| {
                samples
                    .iter()
                    .map(|s| {
                        let (_, _, vis) = tch::no_grad(|| t.predict_with_shadow(s, true, true));
                        rh_train::trainer::shadow_loss(&vis.unwrap(), &s.transmittance).double_value(&[])
                    })
                    .sum::<f64>()
                    / samples.len() as f64
            };
            let before = err(&t);
            t.train(|_, _| {}).unwrap();
            after.push(err(&t));
            eprintln!("{} λ {lambda}: mean (σ − T)² {before:.4} → {:.4}", method.name(), after.last().unwrap());
            if lambda > 0.0 {
                assert!(after[1] < 0.75 * before, "{}: (σ − T)² {before:.4} → {:.4}", method.name(), after[1]);
            }
            std::fs::remove_dir_all(dir).ok();
        }
        assert!(
            after[1] < 0.75 * after[0],
            "{}: supervised {:.4}, unsupervised {:.4}",
            method.name(),
            after[1],
            after[0]
        );
    }
}

#[test]
fn divergence_rolls_back_to_the_last_good_checkpoint_then_stops() {
    let mut cfg = config(Method::Ggx, 10);
    cfg.checkpoint_every = 3;
    let dir = run_dir("diverge");
    let mut t = Trainer::new(cfg.clone(), capture(), &dir).unwrap();
    for _ in 0..3 {
        t.step().unwrap();
    }
    let good = t.save().unwrap();
    let before = std::fs::read(good.join("weights.safetensors")).unwrap();
    // A NaN in one weight makes the next loss NaN: step() refuses the update and names the
    // last good checkpoint, which stays intact.
    // (The traced GGX's only weights are its material map.)
    let (_, w) = t.opt.params.iter().find(|(n, _)| n.ends_with(".v") || n.ends_with("material_map")).unwrap();
    tch::no_grad(|| {
        let _ = w.shallow_clone().fill_(f64::NAN);
    });
    let msg = t.step().err().unwrap().to_string();
    assert!(msg.contains("diverged at step 4") && msg.contains("not finite"), "{msg}");
    assert!(msg.contains(&good.display().to_string()), "{msg}");
    assert_eq!(std::fs::read(good.join("weights.safetensors")).unwrap(), before);
    // train() rolls back to it (the NaN weight is gone), halves the learning rate and finishes.
    let s = t.train(|_, _| {}).unwrap();
    assert_eq!((s.steps, s.rollbacks, t.lr_scale), (10, 1, 0.5));
    assert!(s.last_loss.is_finite());
    let steps: Vec<u64> = t.run.read_metrics().unwrap().iter().map(|m| m.step).collect();
    assert_eq!(steps, (4..=10).collect::<Vec<_>>(), "each step logged once");
    std::fs::remove_dir_all(&dir).ok();

    // An injected fault: the rolled-back run is the uninterrupted run from the checkpoint on with
    // half the learning rate, and the halved rate is saved, so a resumed run keeps it.
    let mut a = Trainer::new(cfg.clone(), capture(), &dir).unwrap();
    a.inject_nan_at(5);
    let sa = a.train(|_, _| {}).unwrap();
    assert_eq!(sa.rollbacks, 1);
    let ck = Checkpoint::latest(&a.run.checkpoints()).unwrap().unwrap();
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ck.join("state.json")).unwrap()).unwrap();
    assert_eq!((state["state"]["lr_scale"].as_f64(), state["state"]["rollbacks"].as_u64()), (Some(0.5), Some(1)));
    let a_weights = std::fs::read(ck.join("weights.safetensors")).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    let mut b = Trainer::new(cfg.clone(), capture(), &dir).unwrap();
    for _ in 0..3 {
        b.step().unwrap();
    }
    b.save().unwrap();
    b.lr_scale = 0.5;
    b.train(|_, _| {}).unwrap();
    let ck = Checkpoint::latest(&b.run.checkpoints()).unwrap().unwrap();
    assert_eq!(std::fs::read(ck.join("weights.safetensors")).unwrap(), a_weights, "bit-exact");
    std::fs::remove_dir_all(&dir).ok();

    // A fault that comes back every time: three rollbacks, then a clear stop.
    let mut c = Trainer::new(cfg, capture(), &dir).unwrap();
    for _ in 0..=MAX_ROLLBACKS {
        c.inject_nan_at(5);
    }
    let msg = c.train(|_, _| {}).err().unwrap().to_string();
    assert!(msg.contains("diverged at step 5") && msg.contains("after 3 rollbacks"), "{msg}");
    assert!(msg.contains("step_00000003"), "{msg}");
    assert_eq!(c.lr_scale, 0.125);
    std::fs::remove_dir_all(&dir).ok();

    // Before any checkpoint there is nothing to return to: the run stops at once.
    let mut d = Trainer::new(config(Method::Ggx, 10), capture(), &dir).unwrap();
    d.inject_nan_at(2);
    let msg = d.train(|_, _| {}).err().unwrap().to_string();
    assert!(msg.contains("diverged at step 2") && msg.contains("last good checkpoint: none"), "{msg}");
    std::fs::remove_dir_all(&dir).ok();

    // A loss above the running mean × factor for `patience` steps in a row is a divergence too
    // (factor 1.2, patience 2: the per-sample losses of the tiny capture vary far more than
    // that, at the teacher's learning rate, whose loss falls slowly enough for its running mean
    // to sit among the per-sample losses); with no checkpoint yet it stops the run.
    let mut cfg = config(Method::Ggx, 60);
    (cfg.explode_factor, cfg.explode_patience, cfg.checkpoint_every, cfg.lr) = (1.2, 2, 1000, 5e-4);
    let mut t = Trainer::new(cfg, capture(), &dir).unwrap();
    let msg = t.train(|_, _| {}).err().unwrap().to_string();
    assert!(msg.contains("2 consecutive steps above 1.2× the running mean"), "{msg}");
    let step: u64 = msg.split("diverged at step ").nth(1).unwrap().split(':').next().unwrap().parse().unwrap();
    assert!(step > 20, "the guard is armed after 20 steps: {msg}");
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn missing_and_corrupt_capture_files_are_named() {
    let dir = run_dir("corrupt-capture");
    copy_dir(capture(), &dir);
    let cap = rh_stage::Capture::open(&dir).unwrap();
    // A truncated OLAT image of a training sample: building that sample names the file.
    let victim = cap.layout.olat("right", "frame000", "cam01", "light002");
    let bytes = std::fs::read(&victim).unwrap();
    std::fs::write(&victim, &bytes[..bytes.len() / 3]).unwrap();
    let run = run_dir("corrupt-run");
    let mut t = Trainer::new(config(Method::Teacher, 5), &dir, &run).unwrap();
    let keys = t.keys.clone();
    let e = t.source.prefetch(&keys, &|_| {}).err().unwrap().to_string();
    assert!(e.contains("light002.exr"), "{e}");
    // A missing mask is named when the capture is opened.
    std::fs::remove_file(cap.layout.mask("right", "frame000", "cam00")).unwrap();
    let e = Trainer::new(config(Method::Teacher, 5), &dir, &run_dir("corrupt-run2")).err().unwrap().to_string();
    assert!(e.contains("cam00.png") && e.contains("missing"), "{e}");
    std::fs::remove_dir_all(dir).ok();
    std::fs::remove_dir_all(run).ok();
}

#[test]
fn render_matches_the_plain_plan_and_gradients_reach_the_teacher() {
    let dir = run_dir("render");
    let mut cfg = config(Method::Teacher, 1);
    cfg.visibility = rh_infer::Visibility::Volumetric;
    let mut t = Trainer::new(cfg, capture(), &dir).unwrap();
    let keys = SampleSource::keys(&t.source.capture, Split::Test);
    assert_eq!(keys.len(), 3 * 2, "3 sequences × 1 held-out frame × 2 cameras × 1 held-out light");
    let key = t.keys[5];
    let sample = t.source.get(key).unwrap();
    let (s, slab) = (4i64, 32i64);
    assert_eq!(sample.features.size(), vec![1, 7 * s, slab, slab]);
    assert_eq!(sample.light_factor.size(), vec![1, 3 * s, slab, slab]);

    // The assembled features equal rh-volume's teacher features.
    let grid = t.source.grid(key.seq, key.frame).unwrap();
    let camera = *t.source.capture.camera(key.seq, key.frame, key.cam);
    let light = Light::Point(t.source.capture.rig.lights[key.light]);
    let shadow = DeepShadow::compute(&Marcher::new(&grid), &light, t.cfg.shadow_resolution).unwrap();
    let want = rh_volume::features::teacher_features(&grid, camera.origin(), &light, &shadow).unwrap();
    let got: Vec<f32> = Vec::try_from(sample.features.flatten(0, -1)).unwrap();
    let worst = want.iter().zip(&got).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(worst < 1e-5, "features differ by {worst}");
    // The light factor is I / (π r²) at a voxel (stage light: π W/sr at about 1 m).
    let lf: Vec<f32> = Vec::try_from(sample.light_factor.flatten(0, -1)).unwrap();
    let (k, l) = (grid.len() / 2, 21);
    let v = grid.slab_voxel(k, l);
    let pl = t.source.capture.rig.lights[key.light];
    let e = pl.intensity.x / (std::f32::consts::PI * (pl.position - grid.voxel_position(k, l)).length_squared());
    assert!((grid.layout.rgb_index(v, 0) < lf.len()) && (lf[grid.layout.rgb_index(v, 0)] - e).abs() < 1e-4 * e);

    // The tch render equals the plain-Rust plan applied to the same lit slab.
    let (colour, pred) = t.predict(&sample, false);
    assert_eq!(pred.size(), sample.target.size());
    assert_eq!(pred.size(), vec![1, 3, 32, 32]);
    let lit: Vec<f32> = Vec::try_from((&colour * &sample.light_factor).detach().flatten(0, -1)).unwrap();
    let plan = RenderPlan::build_silhouette(&Marcher::new(&grid), &camera, t.cfg.min_weight, t.cfg.plan_rays);
    let reference = plan.apply(&lit).unwrap();
    let peak = reference.data.iter().map(|p| p.max_element()).fold(0.0f32, f32::max);
    assert!(peak > 1.0, "the hand is in view");
    for (i, p) in reference.data.iter().enumerate() {
        let (y, x) = ((i / 32) as i64, (i % 32) as i64);
        for c in 0..3 {
            let g = pred.double_value(&[0, c as i64, y, x]) as f32;
            assert!((g - p[c]).abs() <= 1e-4 * peak, "pixel {i} channel {c}: {g} vs {}", p[c]);
        }
    }
    // bf16 (channels-last on the CPU, fp32 master weights) agrees with fp32 within bf16's precision.
    let bf16 = rh_nets::Runtime { device: tch::Device::Cpu, kind: Kind::BFloat16 };
    let c16 = tch::no_grad(|| t.model.colour(&bf16, &sample.features, &sample.theta, None));
    let rel = ((&c16 - colour.detach()).abs().max() / colour.abs().max()).double_value(&[]);
    assert!(c16.kind() == Kind::Float && rel < 3e-2, "bf16 vs fp32 colour: relative error {rel}");
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let ggx = rh_infer::model::Model::new(&vs, &config(Method::Ggx, 1));
    let fp32 = rh_nets::Runtime::cpu_fp32();
    let (g32, g16) = tch::no_grad(|| {
        let c = |rt| ggx.colour(rt, &sample.features, &sample.theta, Some(&sample.transmittance));
        (c(&fp32), c(&bf16))
    });
    // GGX highlights are sharp, so a bf16 normal moves their peaks; the mean error stays small.
    let mean_rel = ((&g16 - &g32).abs().mean(Kind::Float) / g32.abs().mean(Kind::Float)).double_value(&[]);
    assert!(mean_rel < 3e-2, "GGX bf16 vs fp32 colour: mean relative error {mean_rel}");
    // A gradient of the loss reaches the teacher's weights, at the input level and through the
    // joint encoder at the bottleneck.
    let (total, _, _, _) = losses(&t.cfg, &pred, &colour, &sample);
    t.opt.zero_grad();
    total.backward();
    let grad = |name: &str| {
        let (_, p) = t.opt.params.iter().find(|(n, _)| n == name).unwrap_or_else(|| panic!("no parameter {name}"));
        p.grad().abs().sum(Kind::Double).double_value(&[])
    };
    for name in ["enc0.v", "enc0.bias", "dec0.v", "joint.block1.conv_a.v"] {
        let g = grad(name);
        assert!(g.is_finite() && g > 0.0, "{name}: |grad| = {g}");
    }
    std::fs::remove_dir_all(dir).ok();
}

/// A traced teacher's training render is `V · plan(direct) + plan(scattered)` with the plain
/// plan and the per-ray pixel visibility; the renderer's image of the same light (the inference
/// path, light by light) is the same image; and the render's gradient with respect to the
/// colour matches central differences.
#[test]
fn the_traced_teacher_renders_its_halves_with_the_pixel_visibility() {
    use rh_infer::{InferTimes, Lighting, Renderer};
    let dir = run_dir("traced");
    let mut t = Trainer::new(config(Method::Teacher, 1), capture(), &dir).unwrap();
    assert!(t.model.is_traced());
    let key = t.keys[5];
    let sample = t.source.get(key).unwrap();
    let vis = sample.visibility.as_ref().expect("a traced sample carries its pixel visibility").shallow_clone();
    let (colour, pred) = t.predict(&sample, false);
    assert_eq!(colour.size(), vec![1, 6 * 4, 32, 32]);
    let camera = *t.source.capture.camera(key.seq, key.frame, key.cam);
    let light = Light::Point(t.source.capture.rig.lights[key.light]);
    let frame = t.source.hands_frame(key.seq, key.frame, &t.cfg).unwrap();
    let hits = frame.pixel_hits(&camera).unwrap();
    let want_v = hits.visibility_reference(&frame.mesh_bvh, &light);
    let got_v: Vec<f32> = Vec::try_from(vis.flatten(0, -1)).unwrap();
    let differ = want_v.iter().zip(&got_v).filter(|(a, b)| (*a - *b).abs() > 1e-6).count();
    assert!(differ <= 2, "{differ} pixels' visibility differs from the per-ray reference");
    assert!(got_v.iter().any(|v| *v < 1.0), "the light misses some of the hand");

    let grid = t.source.grid(key.seq, key.frame).unwrap();
    let plan = RenderPlan::build_silhouette(&Marcher::new(&grid), &camera, t.cfg.min_weight, t.cfg.plan_rays);
    let lit = rh_infer::model::lit(&colour, &sample.light_factor).detach();
    let (direct, scattered) = rh_infer::model::traced_halves(&lit);
    let flat = |x: &tch::Tensor| Vec::<f32>::try_from(x.contiguous().flatten(0, -1)).unwrap();
    let (d, s) = (plan.apply(&flat(&direct)).unwrap(), plan.apply(&flat(&scattered)).unwrap());
    let peak = d.data.iter().map(|p| p.max_element()).fold(0.0f32, f32::max);
    assert!(peak > 1.0, "the hand is in view");
    for (i, ((dp, sp), v)) in d.data.iter().zip(&s.data).zip(&want_v).enumerate() {
        let (y, x) = ((i / 32) as i64, (i % 32) as i64);
        for c in 0..3 {
            let want = v * dp[c] + sp[c];
            let g = pred.double_value(&[0, c as i64, y, x]) as f32;
            assert!((g - want).abs() <= 1e-3 * peak, "pixel {i} channel {c}: {g} vs {want}");
        }
    }

    // The renderer's OLAT image of the same light.
    let r = Renderer { model: &t.model, rt: &t.rt, cfg: &t.cfg };
    let (img, _) = r.render(&frame, &camera, &Lighting::Lights(&[light]), &mut InferTimes::default()).unwrap();
    let diff = (&img - pred.detach()).abs().max().double_value(&[]);
    assert!(diff <= 2e-3 * peak as f64, "renderer vs training render: {diff} (peak {peak})");

    // The gradient of Σ w·render with respect to the colour, against central differences.
    let leaf = colour.detach().copy().set_requires_grad(true);
    let w = (tch::Tensor::arange(3 * 32 * 32, (Kind::Float, tch::Device::Cpu)).view([1, 3, 32, 32]) * 0.71).sin();
    let objective = |c: &tch::Tensor| (rh_train::sample::render(c, &sample) * &w).sum(Kind::Double);
    objective(&leaf).backward();
    let grad = leaf.grad().flatten(0, -1);
    let half = 3 * 4 * 32 * 32;
    // The largest gradients of each half (directly lit, scattered).
    for (from, len) in [(0i64, half), (half, half)] {
        let g = grad.narrow(0, from, len).abs();
        let i = from + g.argmax(0, false).int64_value(&[]);
        let h = 0.5;
        let base = colour.detach().flatten(0, -1);
        let at = |delta: f64| {
            let c = base.copy();
            let _ = c.get(i).fill_(base.double_value(&[i]) + delta);
            tch::no_grad(|| objective(&c.view([1, 6 * 4, 32, 32]))).double_value(&[])
        };
        let fd = (at(h) - at(-h)) / (2.0 * h);
        let an = grad.double_value(&[i]);
        assert!(an.abs() > 1e-6, "entry {i} has a gradient");
        assert!((fd - an).abs() <= 1e-3 * an.abs().max(1e-3), "entry {i}: analytic {an}, central difference {fd}");
    }
    std::fs::remove_dir_all(dir).ok();
}

/// A two-hand sample: side-by-side slabs, each hand run through the network with its own θ, equal
/// to running the network on each hand alone; the render covers both hands.
#[test]
fn two_hand_samples_run_each_hand_through_the_network() {
    let dir = run_dir("two-hands");
    let mut t = Trainer::new(config(Method::Teacher, 1), capture(), &dir).unwrap();
    let key = *t.keys.iter().find(|k| t.source.capture.frames.sequences[k.seq].name == "both").unwrap();
    let sample = t.source.get(key).unwrap();
    let (s, slab) = (4i64, 32i64);
    assert_eq!(sample.features.size(), vec![1, 7 * s, slab, 2 * slab]);
    assert_eq!(sample.theta.size(), vec![2, 25]);
    let rt = rh_nets::Runtime::cpu_fp32();
    let (both, halves) = tch::no_grad(|| {
        let both = t.model.colour(&rt, &sample.features, &sample.theta, None);
        let halves: Vec<tch::Tensor> = (0..2)
            .map(|h| {
                let f = sample.features.narrow(3, h * slab, slab).contiguous();
                t.model.colour(&rt, &f, &sample.theta.narrow(0, h, 1), None)
            })
            .collect();
        (both, halves)
    });
    assert!(t.model.is_traced(), "the preset's teacher traces its visibility");
    assert_eq!(both.size(), vec![1, 6 * s, slab, 2 * slab]);
    for (h, half) in halves.iter().enumerate() {
        let d = (both.narrow(3, h as i64 * slab, slab) - half).abs().max().double_value(&[]);
        assert!(d < 1e-3, "hand {h}: batched and single colours differ by {d}");
    }
    let th: Vec<f32> = Vec::try_from(sample.theta.flatten(0, -1)).unwrap();
    let entry = &t.source.capture.frames.sequences[key.seq].frames[key.frame];
    assert_eq!(th, [entry.hands[0].theta.clone(), entry.hands[1].theta.clone()].concat());
    let split = rh_infer::model::split_hands(&sample.features, 2);
    assert_eq!(split.size(), vec![2, 7 * s, slab, slab]);
    assert!(rh_infer::model::join_hands(&split, 2).equal(&sample.features));
    let (_, pred) = t.predict(&sample, true);
    assert_eq!(pred.size(), sample.target.size());
    t.step().unwrap();
    std::fs::remove_dir_all(dir).ok();
}

fn envmaps() -> &'static Path {
    static DIR: std::sync::OnceLock<std::path::PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| rh_core::assets::require("envmaps").unwrap())
}

/// A tiny teacher (a few steps: the distillation only needs a deterministic teacher) shared by
/// the student and DRAM tests.
fn tiny_teacher() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        // Under Cargo's per-target temporary folder: a static is never dropped, so a folder in
        // the system temp dir would outlive the run.
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("rh-train-env-teacher");
        std::fs::remove_dir_all(&dir).ok();
        Trainer::new(config(Method::Teacher, 20), capture(), &dir).unwrap().train(|_, _| {}).unwrap();
        dir
    })
}

fn env_config(method: Method, steps: u64) -> TrainConfig {
    let mut c = config(method, steps);
    c.env = Some(rh_train::EnvConfig::named("tiny", tiny_teacher().to_path_buf(), envmaps().to_path_buf()).unwrap());
    c
}

/// The student and DRAM learn the teacher's env-map renders: a target (a weighted sum of the
/// frame's per-light teacher images) equals the teacher's render under the draw's map, the loss
/// falls, and the basis files are on disk for a rerun.
fn env_loss_falls(method: Method, decoder: Decoder, steps: u64, factor: f64) {
    let dir = run_dir(&format!("env-{}-{}", method.name(), decoder.name()));
    let mut cfg = env_config(method, steps);
    cfg.env.as_mut().unwrap().decoder = decoder;
    let mut t = Trainer::new(cfg, capture(), &dir).unwrap();
    let env = t.env.as_ref().unwrap();
    assert_eq!(env.draws.len(), 8 + 4, "8 captured-map draws, 4 procedural maps");
    assert!(env.draws[8..].iter().all(|d| d.name.starts_with("procedural_")));
    assert!(env.draws.iter().all(|d| (d.rotation_deg / 45.0 - (d.rotation_deg / 45.0).round()).abs() < 1e-4));
    assert_eq!(t.keys.len(), 3 * 12, "3 sequences × 1 training frame × 1 camera × 12 draws");
    t.prepare(&|_| {}).unwrap();
    let keys = t.keys.clone();
    for k in &keys {
        assert!(t.env.as_ref().unwrap().basis_path(&t.source.capture, k.seq, k.frame, k.cam).exists());
    }
    let sample = t.sample(keys[32]).unwrap();
    assert_eq!(sample.theta.size(), vec![2, 25], "the two-hand frame");
    if method == Method::Student {
        use rh_infer::{InferTimes, Lighting, Renderer};
        let teacher = rh_infer::load_run(tiny_teacher()).unwrap();
        // Distillation targets are the teacher's colours through the student's render plan.
        let cfg = rh_train::TrainConfig { plan_rays: t.cfg.plan_rays, ..teacher.cfg.clone() };
        let r = Renderer { model: &teacher.model, rt: &teacher.rt, cfg: &cfg };
        // keys[32]: the two-hand sequence under the first procedural map.
        assert!(t.env.as_ref().unwrap().draws[keys[32].light].name.starts_with("procedural_"));
        for &k in [keys[3], keys[32]].iter() {
            let frame = t.source.hands_frame(k.seq, k.frame, &teacher.cfg).unwrap();
            let env = t.env.as_ref().unwrap();
            let map = env.envs.map(&env.draws[k.light]).unwrap();
            let camera = *t.source.capture.camera(k.seq, k.frame, k.cam);
            let (img, _) = r.render(&frame, &camera, &Lighting::Env(&map), &mut InferTimes::default()).unwrap();
            let lights = rh_infer::env::map_lights(&map, 4, 8).unwrap();
            let unit = rh_infer::env::mean_irradiance(&lights) / rh_infer::light::REFERENCE_IRRADIANCE;
            let want = img / tch::Tensor::from_slice(&unit.to_array()).view([1, 3, 1, 1]);
            let got = t.sample(k).unwrap().target;
            let rel = ((&got - &want).abs().max() / want.abs().max()).double_value(&[]);
            assert!(rel < 4e-3, "key {k:?}: target vs the teacher's env render: relative difference {rel}");
            // The sample's visibility is traced once per frame toward the basis lights and
            // reordered for the draw: its features equal those traced toward the draw's lights.
            let uv = t.env.as_ref().unwrap().cfg.uv;
            let inputs = rh_infer::env::StudentInputs::new(&frame, uv).unwrap();
            let want =
                inputs.features(camera.origin(), &lights, &inputs.visibility(&lights), tch::Device::Cpu).unwrap();
            let got = t.sample(k).unwrap().features;
            assert!(want.abs().max().double_value(&[]) > 0.1, "some texels are lit");
            assert!(got.equal(&want), "key {k:?}: features from the reordered basis visibility differ");
        }
    }
    let before = t.mean_loss(&keys, false).unwrap().0;
    t.train(|_, _| {}).unwrap();
    let after = t.mean_loss(&keys, false).unwrap().0;
    eprintln!("{}: mean loss {before:.4} → {after:.4}", method.name());
    assert!(after < factor * before, "{}: mean loss {before:.4} → {after:.4}", method.name());
    let text = std::fs::read_to_string(t.run.config()).unwrap();
    let body: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(body[0], format!("method = \"{}\"", method.name()));
    assert!(body.contains(&"[env]"), "{text}");
    let line = format!("decoder = \"{}\"", decoder.name());
    assert!(body.contains(&line.as_str()), "{text}");
    // The run loads with its decoder's widths; read as the other decoder, its checkpoint is
    // refused with the tensor named, not loaded into the wrong shapes.
    let loaded = rh_infer::load_run(&dir).unwrap();
    assert_eq!(
        loaded.cfg.label(),
        if decoder == Decoder::Fast { format!("{}_fast", method.name()) } else { method.name().into() }
    );
    let widths: Vec<i64> = match &loaded.model {
        rh_infer::Model::Student(s) => s.layers[..7].iter().map(|c| c.g.size()[0]).collect(),
        rh_infer::Model::Dram(d) => d.layers[..7].iter().map(|c| c.g.size()[0]).collect(),
        _ => unreachable!("an env-map run"),
    };
    assert_eq!(widths, decoder.widths().to_vec());
    let wrong = text.replace(&line, &format!("decoder = \"{}\"", decoder.other().name()));
    std::fs::write(t.run.config(), wrong).unwrap();
    let err = format!("{:#}", rh_infer::load_run(&dir).err().expect("a checkpoint of the other decoder is refused"));
    assert!(err.contains("shape") && err.contains("conv"), "{err}");
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn student_loss_falls() {
    env_loss_falls(Method::Student, Decoder::Paper, 30, 0.7);
}

#[test]
fn fast_student_loss_falls() {
    env_loss_falls(Method::Student, Decoder::Fast, 30, 0.7);
}

#[test]
fn dram_loss_falls() {
    env_loss_falls(Method::Dram, Decoder::Paper, 30, 0.8);
}

/// The distillation target is the teacher's render under the map's directional lights: the sum
/// of its single-light renders.
#[test]
fn distillation_targets_are_sums_of_teacher_olats() {
    use rh_infer::{InferTimes, Lighting, Renderer};
    let teacher = rh_infer::load_run(tiny_teacher()).unwrap();
    let rt = rh_nets::Runtime::cpu_fp32();
    let r = Renderer { model: &teacher.model, rt: &rt, cfg: &teacher.cfg };
    let mut source = SampleSource::new(
        rh_stage::Capture::open(capture()).unwrap(),
        teacher.cfg.w,
        teacher.cfg.s,
        32,
        teacher.cfg.min_weight,
        0,
        tch::Device::Cpu,
    )
    .unwrap();
    let frame = source.hands_frame(0, 0, &teacher.cfg).unwrap();
    let camera = *source.capture.camera(0, 0, 0);
    let set = rh_train::envset::EnvSet::open(envmaps()).unwrap();
    let map = set.maps[set.train[1]].clone();
    let lights: Vec<Light> =
        rh_infer::env::map_lights(&map, 4, 8).unwrap().into_iter().map(Light::Directional).collect();
    let mut times = InferTimes::default();
    let (all, alpha) = r.render(&frame, &camera, &Lighting::Env(&map), &mut times).unwrap();
    assert!(alpha.max().double_value(&[]) > 0.9, "the hand is in view");
    let mut sum = all.zeros_like();
    for l in lights.iter().filter(|l| match l {
        Light::Directional(d) => d.irradiance.max_element() > 0.0,
        _ => true,
    }) {
        sum += r.render(&frame, &camera, &Lighting::Lights(std::slice::from_ref(l)), &mut times).unwrap().0;
    }
    let rel = ((&all - &sum).abs().max() / sum.abs().max()).double_value(&[]);
    assert!(rel < 1e-4, "env render vs sum of OLAT renders: relative difference {rel}");
    // Several cameras at once (one deep shadow per light for all of them) give each camera's own
    // render.
    let cameras = [camera, *source.capture.camera(0, 0, 1)];
    let together = r.render_cameras(&frame, &cameras, &Lighting::Env(&map), &mut times).unwrap();
    assert_eq!(together.len(), 2);
    for (cam, (img, a)) in cameras.iter().zip(&together) {
        let (alone, alpha) = r.render(&frame, cam, &Lighting::Env(&map), &mut times).unwrap();
        let rel = ((img - &alone).abs().max() / alone.abs().max()).double_value(&[]);
        assert!(rel < 1e-6 && a.equal(&alpha), "two cameras at once vs one: relative difference {rel}");
    }
    assert!(!together[0].0.allclose(&together[1].0, 1e-3, 1e-3, false), "the two cameras see different images");
}

/// Rotating the environment map, the hands and the camera together about +y leaves the student's
/// UV features unchanged (they are in the texels' own frames: only relative directions matter).
#[test]
fn student_features_rotate_with_the_scene() {
    use glam::Quat;
    use rh_infer::HandsFrame;
    use rh_infer::env::StudentInputs;
    let cfg = env_config(Method::Student, 1);
    let mut source =
        SampleSource::new(rh_stage::Capture::open(capture()).unwrap(), cfg.w, cfg.s, 32, 0.0, 0, tch::Device::Cpu)
            .unwrap();
    let frame = source.hands_frame(2, 0, &cfg).unwrap();
    let set = rh_train::envset::EnvSet::open(envmaps()).unwrap();
    let map = set.maps[set.train[0]].clone();
    let cam = source.capture.camera(2, 0, 1).origin();
    let angle = 70f32;
    let q = Quat::from_rotation_y(angle.to_radians());
    let rotate = |m: &rh_core::TriMesh| {
        let mut m = m.clone();
        m.positions.iter_mut().for_each(|p| *p = q * *p);
        m.normals.iter_mut().for_each(|n| *n = q * *n);
        m
    };
    let meshes: Vec<_> = frame.meshes.iter().map(rotate).collect();
    let thetas = vec![vec![0.0; 25]; meshes.len()];
    let sides: Vec<_> = frame.roots.iter().map(|r| r.0).collect();
    let templates = source.templates(&sides).unwrap();
    let rotated = HandsFrame::new(meshes, &thetas, frame.roots.clone(), &templates, &cfg, tch::Device::Cpu).unwrap();
    let feats = |f: &HandsFrame, map: &rh_light::EnvMap, origin| {
        let lights = rh_infer::env::map_lights(map, 8, 16).unwrap();
        let inputs = StudentInputs::new(f, 8).unwrap();
        let vis = inputs.visibility(&lights);
        inputs.features(origin, &lights, &vis, tch::Device::Cpu).unwrap()
    };
    let a = feats(&frame, &map, cam);
    let b = feats(&rotated, &map.clone().with_rotation_deg(angle).unwrap(), q * cam);
    assert_eq!(a.size(), vec![1, 12, 8, 16]);
    assert!(a.abs().max().double_value(&[]) > 0.05, "features are not all zero");
    let diff = (&a - &b).abs();
    let mean = diff.mean(Kind::Float).double_value(&[]) / a.abs().mean(Kind::Float).double_value(&[]);
    assert!(mean < 1e-3, "mean relative change {mean}");
}
