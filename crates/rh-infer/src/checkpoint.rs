//! The checkpoint folder layout and reading a checkpoint's weights (without the optimiser).
//!
//! Layout of `RUN/checkpoints/step_<N>/` (and `latest` = a text file naming the newest):
//! `weights.safetensors` (the var store's variables by their stable names; readable from PyTorch
//! with `safetensors.torch.load_file`), `optimizer.safetensors` (`m.<name>`, `v.<name>`) and
//! `state.json` (`step`, `rng`, `lr`...). Writing and restoring the whole training state,
//! optimiser included, is the training crate's; inference reads only the weights and the step.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use tch::{Tensor, nn};

use crate::error::{InferError, Result};

/// The weights file of a checkpoint folder.
pub const WEIGHTS: &str = "weights.safetensors";
/// The scalar state file of a checkpoint folder.
pub const STATE: &str = "state.json";

pub fn ck_err(path: &Path, what: impl Into<String>) -> InferError {
    InferError::Checkpoint { path: path.to_path_buf(), what: what.into() }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> InferError + '_ {
    move |source| InferError::Io { path: path.to_path_buf(), source }
}

/// The newest complete checkpoint folder of a `checkpoints/` folder, if any.
pub fn latest(dir: &Path) -> Result<Option<PathBuf>> {
    let latest = dir.join("latest");
    if !latest.exists() {
        return Ok(None);
    }
    let name = std::fs::read_to_string(&latest).map_err(io(&latest))?;
    let path = dir.join(name.trim());
    if !path.join(STATE).exists() {
        return Err(ck_err(&latest, format!("names {}, which is not a complete checkpoint", name.trim())));
    }
    Ok(Some(path))
}

/// The step of a checkpoint folder, from its name `step_NNNNNNNN`.
pub fn step_of(path: &Path) -> Result<u64> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
    name.strip_prefix("step_")
        .and_then(|n| n.parse().ok())
        .ok_or_else(|| ck_err(path, "checkpoint folder name is not step_N"))
}

/// The step of the newest complete checkpoint in `dir`, or `None` without one.
pub fn latest_step(dir: &Path) -> Result<Option<u64>> {
    latest(dir)?.map(|p| step_of(&p)).transpose()
}

/// Every tensor of one safetensors file of a checkpoint folder, by name.
pub fn read_tensors(checkpoint: &Path, file: &str) -> Result<HashMap<String, Tensor>> {
    let p = checkpoint.join(file);
    if !p.exists() {
        return Err(ck_err(&p, "missing"));
    }
    Ok(Tensor::read_safetensors(&p).map_err(|e| ck_err(&p, e.to_string()))?.into_iter().collect())
}

/// `map[key]`, checked to have the shape and kind of `like` and only finite values (the error
/// names the file and tensor).
pub fn take(map: &HashMap<String, Tensor>, key: &str, like: &Tensor, file: &Path) -> Result<Tensor> {
    let t = map.get(key).ok_or_else(|| ck_err(file, format!("missing tensor {key}")))?;
    if t.size() != like.size() {
        return Err(ck_err(file, format!("tensor {key}: shape {:?}, expected {:?}", t.size(), like.size())));
    }
    if t.kind() != like.kind() {
        return Err(ck_err(file, format!("tensor {key}: {:?}, expected {:?}", t.kind(), like.kind())));
    }
    if t.numel() > 0 && !bool::try_from(t.isfinite().all()).unwrap_or(false) {
        return Err(ck_err(file, format!("tensor {key}: contains NaN or infinite values")));
    }
    Ok(t.shallow_clone())
}

/// Copies a checkpoint's weights into the variables of `vs`, by name; every variable must be
/// present with its shape.
pub fn load_weights(checkpoint: &Path, vs: &nn::VarStore) -> Result<()> {
    let weights = read_tensors(checkpoint, WEIGHTS)?;
    let file = checkpoint.join(WEIGHTS);
    let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    tch::no_grad(|| -> Result<()> {
        for (name, var) in &mut vars {
            let w = take(&weights, name, var, &file)?;
            var.copy_(&w);
        }
        Ok(())
    })
}
