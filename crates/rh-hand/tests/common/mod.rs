//! Shared fixtures of the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;
use std::sync::OnceLock;

use rh_hand::{HandModel, Side, SubjectParams};

pub fn right() -> &'static HandModel {
    static M: OnceLock<HandModel> = OnceLock::new();
    M.get_or_init(|| HandModel::procedural(&SubjectParams::default_subject(), Side::Right))
}

pub fn left() -> &'static HandModel {
    static M: OnceLock<HandModel> = OnceLock::new();
    M.get_or_init(|| HandModel::procedural(&SubjectParams::default_subject(), Side::Left))
}

/// The built-in glTF hands (`assets/hands`).
pub fn hands_dir() -> PathBuf {
    rh_core::assets::require("hands").unwrap()
}

/// A fresh temporary directory for one test.
pub fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rh_hand_{tag}_{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}
