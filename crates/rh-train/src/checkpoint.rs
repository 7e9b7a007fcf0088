//! Checkpoints: network weights, optimiser moments, step and RNG state, written atomically and
//! restored exactly. The folder layout is [`rh_infer::checkpoint`]'s. A checkpoint folder is written under a temporary name
//! and renamed when complete, so an interrupted save never replaces the last good one.

use std::path::{Path, PathBuf};

use tch::Tensor;

use rh_infer::checkpoint as ck;

use crate::adamw::AdamW;
use crate::error::{Result, TrainError};

/// Scalar training state stored beside the tensors.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainState {
    pub step: u64,
    /// State of the sampler's random number generator.
    pub rng: u64,
    /// Loss of the last step (for logs).
    pub loss: f64,
    /// Factor on the scheduled learning rate: halved at every rollback after a divergence.
    #[serde(default = "unit_scale")]
    pub lr_scale: f64,
    /// Rollbacks so far.
    #[serde(default)]
    pub rollbacks: u32,
}

fn unit_scale() -> f64 {
    1.0
}

/// Saving and loading checkpoints in a run's `checkpoints/` folder.
pub struct Checkpoint;

fn ck_err(path: &Path, what: impl Into<String>) -> TrainError {
    TrainError::Checkpoint { path: path.to_path_buf(), what: what.into() }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io { path: path.to_path_buf(), source }
}

impl Checkpoint {
    /// Writes `dir/step_<N>` and points `dir/latest` at it.
    pub fn save(dir: &Path, opt: &AdamW, state: &TrainState) -> Result<PathBuf> {
        let name = format!("step_{:08}", state.step);
        let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
        let saved = Checkpoint::write(dir, &name, &tmp, opt, state);
        if saved.is_err() {
            // A failed save (a full disk) leaves no partial folder; the last good one is untouched.
            let _ = std::fs::remove_dir_all(&tmp);
        }
        saved
    }

    fn write(dir: &Path, name: &str, tmp: &Path, opt: &AdamW, state: &TrainState) -> Result<PathBuf> {
        let final_dir = dir.join(name);
        std::fs::create_dir_all(tmp).map_err(io(tmp))?;
        let weights: Vec<(&str, &Tensor)> = opt.params.iter().map(|(n, t)| (n.as_str(), t)).collect();
        Tensor::write_safetensors(&weights, tmp.join("weights.safetensors"))?;
        let mut moments: Vec<(String, &Tensor)> = Vec::new();
        for (i, (n, _)) in opt.params.iter().enumerate() {
            moments.push((format!("m.{n}"), &opt.m[i]));
            moments.push((format!("v.{n}"), &opt.v[i]));
        }
        let moments_ref: Vec<(&str, &Tensor)> = moments.iter().map(|(n, t)| (n.as_str(), *t)).collect();
        Tensor::write_safetensors(&moments_ref, tmp.join("optimizer.safetensors"))?;
        let json = serde_json::to_string_pretty(&serde_json::json!({
            "state": state, "adam_step": opt.step, "config": opt.config,
        }))
        .map_err(|e| ck_err(tmp, e.to_string()))?;
        std::fs::write(tmp.join("state.json"), json).map_err(io(tmp))?;
        if final_dir.exists() {
            std::fs::remove_dir_all(&final_dir).map_err(io(&final_dir))?;
        }
        std::fs::rename(tmp, &final_dir).map_err(io(&final_dir))?;
        rh_core::io::write_atomic(&dir.join("latest"), name.as_bytes())
            .map_err(|e| ck_err(&dir.join("latest"), e.to_string()))?;
        Ok(final_dir)
    }

    /// The newest complete checkpoint folder, if any ([`rh_infer::checkpoint::latest`]).
    pub fn latest(dir: &Path) -> Result<Option<PathBuf>> {
        Ok(ck::latest(dir)?)
    }

    /// The step of the newest complete checkpoint in `dir`, or `None` without one.
    pub fn latest_step(dir: &Path) -> Result<Option<u64>> {
        Ok(ck::latest_step(dir)?)
    }

    /// Restores weights (in place, by name), optimiser moments and step; returns the train state.
    pub fn load(path: &Path, opt: &mut AdamW) -> Result<TrainState> {
        let state_path = path.join("state.json");
        let text = std::fs::read_to_string(&state_path).map_err(io(&state_path))?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| ck_err(&state_path, e.to_string()))?;
        let state: TrainState =
            serde_json::from_value(v["state"].clone()).map_err(|e| ck_err(&state_path, format!("field state: {e}")))?;
        if !(state.lr_scale.is_finite() && state.lr_scale > 0.0 && state.lr_scale <= 1.0) {
            return Err(ck_err(&state_path, format!("state.lr_scale: {} is not in (0, 1]", state.lr_scale)));
        }
        let adam_step = v["adam_step"].as_u64().ok_or_else(|| ck_err(&state_path, "missing field adam_step"))?;
        let weights = ck::read_tensors(path, ck::WEIGHTS)?;
        let moments = ck::read_tensors(path, "optimizer.safetensors")?;
        let (wfile, mfile) = (path.join(ck::WEIGHTS), path.join("optimizer.safetensors"));
        tch::no_grad(|| -> Result<()> {
            for i in 0..opt.params.len() {
                let name = opt.params[i].0.clone();
                let w = ck::take(&weights, &name, &opt.params[i].1, &wfile)?;
                opt.params[i].1.copy_(&w);
                let m = ck::take(&moments, &format!("m.{name}"), &opt.m[i], &mfile)?;
                opt.m[i].copy_(&m);
                let vv = ck::take(&moments, &format!("v.{name}"), &opt.v[i], &mfile)?;
                opt.v[i].copy_(&vv);
            }
            Ok(())
        })?;
        opt.step = adam_step;
        Ok(state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::adamw::AdamWConfig;
    use tch::{Device, Kind, nn};

    fn model(vs: &nn::VarStore) -> (Tensor, Tensor) {
        let layer = vs.root() / "layer";
        (layer.randn("w", &[4, 3], 0.0, 1.0), layer.zeros("b", &[4]))
    }

    fn train_step(opt: &mut AdamW, w: &Tensor, b: &Tensor, k: i64) -> f64 {
        let x = Tensor::arange(3 * 5, (Kind::Float, Device::Cpu)).view([5, 3]) * (0.1 * (k + 1) as f64);
        let y = x.matmul(&w.tr()) + b;
        let loss = (y - 1.0).pow_tensor_scalar(2).mean(Kind::Float);
        opt.zero_grad();
        loss.backward();
        opt.step();
        loss.double_value(&[])
    }

    #[test]
    fn resume_continues_exactly() {
        let dir = std::env::temp_dir().join(format!("rh-train-ck-{}", std::process::id()));
        tch::manual_seed(7);
        let vs = nn::VarStore::new(Device::Cpu);
        let (w, b) = model(&vs);
        let mut opt = AdamW::new(vs.variables().into_iter().collect(), AdamWConfig::default());
        let mut losses = Vec::new();
        for k in 0..6 {
            losses.push(train_step(&mut opt, &w, &b, k));
            if k == 2 {
                Checkpoint::save(
                    &dir,
                    &opt,
                    &TrainState { step: 3, rng: 42, loss: losses[k as usize], lr_scale: 1.0, rollbacks: 0 },
                )
                .unwrap();
            }
        }
        // A fresh model with other weights, restored from step 3, reproduces steps 4..6 exactly.
        tch::manual_seed(99);
        let vs2 = nn::VarStore::new(Device::Cpu);
        let (w2, b2) = model(&vs2);
        let mut opt2 = AdamW::new(vs2.variables().into_iter().collect(), AdamWConfig::default());
        let latest = Checkpoint::latest(&dir).unwrap().unwrap();
        let state = Checkpoint::load(&latest, &mut opt2).unwrap();
        assert_eq!((state.step, state.rng), (3, 42));
        for k in 3..6 {
            assert_eq!(train_step(&mut opt2, &w2, &b2, k), losses[k as usize], "step {}", k + 1);
        }
        // Corrupt files give errors naming them.
        std::fs::write(latest.join("weights.safetensors"), b"junk").unwrap();
        let e = Checkpoint::load(&latest, &mut opt2).err().unwrap().to_string();
        assert!(e.contains("weights.safetensors"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
