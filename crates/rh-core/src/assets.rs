//! Where the built-in assets live (the repository's `assets/` folder: environment maps, the
//! glTF hands, test fixtures; see its README), found the same way from any working directory.
//!
//! Resolution order, first hit wins:
//! 1. the environment variable [`ENV_VAR`] (`RHANDS_ASSETS`), when set and non-empty: that folder,
//!    whether or not it exists (a user who names a folder means it);
//! 2. the checkout the crate was built from (`<workspace>/assets`, fixed at compile time), when it
//!    still exists: `cargo run`, `cargo test` and `target/*/rhands` of a clone;
//! 3. `assets/` beside or above the running executable (up to three levels: a binary copied
//!    together with the folder into an install prefix).
//!
//! Nothing here reads the current working directory, so `rhands demo` behaves the same wherever
//! it is started.

use std::path::{Path, PathBuf};

/// Environment variable that overrides the assets folder.
pub const ENV_VAR: &str = "RHANDS_ASSETS";

/// The assets folder, or `None` when none of the places above has one.
pub fn dir() -> Option<PathBuf> {
    if let Some(v) = std::env::var_os(ENV_VAR).filter(|v| !v.is_empty()) {
        return Some(PathBuf::from(v));
    }
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets");
    if built.is_dir() {
        return Some(built.canonicalize().unwrap_or(built));
    }
    let exe = std::env::current_exe().ok()?;
    exe.ancestors().skip(1).take(4).map(|d| d.join("assets")).find(|d| d.is_dir())
}

/// `dir()/relative`, or `None` when there is no assets folder or it has no such entry.
pub fn find(relative: &str) -> Option<PathBuf> {
    dir().map(|d| d.join(relative)).filter(|p| p.exists())
}

/// `dir()/relative` for callers that must have it (tests, defaults that cannot do without it),
/// with an error that says where it looked and how to point elsewhere.
pub fn require(relative: &str) -> Result<PathBuf, String> {
    match dir() {
        None => Err(format!(
            "no assets folder found (looked beside the build's checkout and the executable); set {ENV_VAR}=DIR"
        )),
        Some(d) => {
            let p = d.join(relative);
            if p.exists() {
                Ok(p)
            } else {
                Err(format!(
                    "{}: missing from the assets folder {} (set {ENV_VAR} to change it)",
                    relative,
                    d.display()
                ))
            }
        }
    }
}

/// The built-in environment maps folder (`assets/envmaps`), if present.
pub fn envmaps() -> Option<PathBuf> {
    find("envmaps")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_checkout_has_its_assets() {
        // Built from a checkout, the folder is found without any environment variable, and holds
        // what the README of the folder lists.
        let d = dir().expect("assets folder");
        for entry in ["README.md", "envmaps/studio.hdr", "hands/right.glb", "fixtures/ssim/expected.json"] {
            assert!(d.join(entry).is_file(), "{entry} in {}", d.display());
        }
        assert!(require("no/such/file").unwrap_err().contains("no/such/file"));
        assert_eq!(find("no/such/file"), None);
    }
}
