//! A resumed run continues exactly: the same samples and bit-identical losses as an
//! uninterrupted run. Alone in its test binary, so that no other trainer runs in the process
//! meanwhile: beside the other training tests (several trainers at once in one process, which
//! share libtorch's process-wide state) this comparison failed once in eight runs, the last
//! bits of a step differing; a user's run has one trainer per process. fp32 with one libtorch
//! thread.

mod common;

use common::{capture, config, run_dir};
use rh_train::{Checkpoint, Method, TrainConfig, Trainer};

#[test]
fn resume_continues_exactly() {
    let mut cfg = config(Method::Teacher, 12);
    cfg.warmup_steps = 6; // the resume point (8) lies after the warm-up switch
    cfg.checkpoint_every = 4;
    // A constant rate: the schedule follows each run's planned total, so a run planned for 8
    // steps and extended to 12 decays differently from one planned for 12.
    cfg.lr_final = 1.0;
    let full_dir = run_dir("resume-full");
    let mut full = Trainer::new(cfg.clone(), capture(), &full_dir).unwrap();
    let mut want = Vec::new();
    full.train(|s, _| want.push((s.step, s.key, s.loss))).unwrap();

    let dir = run_dir("resume-part");
    let mut part_cfg = cfg.clone();
    part_cfg.steps = 8;
    let mut part = Trainer::new(part_cfg, capture(), &dir).unwrap();
    part.train(|_, _| {}).unwrap();
    drop(part);
    let mut resumed = Trainer::resume(&dir, capture(), Some(12)).unwrap();
    assert_eq!(resumed.step, 8);
    let mut got = Vec::new();
    resumed.train(|s, _| got.push((s.step, s.key, s.loss))).unwrap();
    assert_eq!(got, want[8..].to_vec(), "steps 9..12 after a resume at 8");
    // The log is continuous and the resolved config records the new length.
    let steps: Vec<u64> = resumed.run.read_metrics().unwrap().iter().map(|l| l.step).collect();
    assert_eq!(steps, (1..=12).collect::<Vec<_>>());
    assert_eq!(TrainConfig::load(&resumed.run.config()).unwrap().steps, 12);
    // A new run refuses a folder with checkpoints.
    let e = Trainer::new(cfg, capture(), &dir).err().unwrap().to_string();
    assert!(e.contains("checkpoints") && e.contains("--resume"), "{e}");

    // A corrupt checkpoint is named; an unknown config key is named.
    let latest = Checkpoint::latest(&resumed.run.checkpoints()).unwrap().unwrap();
    std::fs::write(latest.join("weights.safetensors"), b"not a safetensors file").unwrap();
    let e = Trainer::resume(&dir, capture(), None).err().unwrap().to_string();
    assert!(e.contains("weights.safetensors"), "{e}");
    std::fs::write(latest.join("state.json"), b"{\"state\": {\"step\": 3}}").unwrap();
    let e = Trainer::resume(&dir, capture(), None).err().unwrap().to_string();
    assert!(e.contains("state.json") && e.contains("missing field"), "{e}");
    let text = std::fs::read_to_string(resumed.run.config()).unwrap();
    std::fs::write(resumed.run.config(), format!("{text}\nlearning_rate = 0.1\n")).unwrap();
    let e = Trainer::resume(&dir, capture(), None).err().unwrap().to_string();
    assert!(e.contains("config.toml") && e.contains("learning_rate"), "{e}");
    std::fs::remove_dir_all(dir).ok();
    std::fs::remove_dir_all(full_dir).ok();
}
