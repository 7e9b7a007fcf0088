//! A trained run loaded for inference: its config and the latest checkpoint's weights, with no
//! optimiser state (`docs/ARCHITECTURE.md`, "Run folders"), frozen for inference in the
//! runtime's precision (`Model::freeze`).

use std::path::{Path, PathBuf};

use rh_nets::Runtime;
use tch::nn;

use crate::checkpoint;
use crate::config::TrainConfig;
use crate::error::{InferError, Result};
use crate::model::Model;
use crate::run::RunDir;

/// A trained model loaded from its run folder.
pub struct LoadedRun {
    pub dir: PathBuf,
    pub cfg: TrainConfig,
    pub rt: Runtime,
    pub vs: nn::VarStore,
    pub model: Model,
    /// Step of the loaded checkpoint.
    pub step: u64,
}

/// Loads the latest checkpoint of the run in `dir` (fp32 on the CPU unless the config says bf16
/// and the machine has it; see `Runtime::resolve`).
pub fn load_run(dir: &Path) -> Result<LoadedRun> {
    let run = RunDir::new(dir);
    let cfg = run.load_config()?;
    let rt = Runtime::resolve(cfg.precision);
    let vs = nn::VarStore::new(rt.device);
    let mut model = Model::new(&vs, &cfg);
    let ck = checkpoint::latest(&run.checkpoints())?
        .ok_or_else(|| InferError::config(run.checkpoints(), "no checkpoint: train the run first"))?;
    checkpoint::load_weights(&ck, &vs)?;
    model.freeze(&rt);
    let step = checkpoint::step_of(&ck)?;
    Ok(LoadedRun { dir: dir.to_path_buf(), cfg, rt, vs, model, step })
}
