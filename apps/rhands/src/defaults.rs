//! The commands' built-in defaults: which environment maps to use when the user names none.
//!
//! The built-in maps live in the assets folder (`rh_core::assets`). Without it the demo still
//! runs the whole method: it writes seeded procedural maps (sky, ground and coloured lobes, the
//! student's lighting augmentation) into its output folder and uses those; the benchmarks light
//! with a built-in sky. Either way the command says which it used.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use glam::Vec3;
use rh_core::RgbImage;
use rh_light::EnvMap;

/// The map the benchmarks light with by default, relative to the assets folder.
pub const DEFAULT_ENV: &str = "envmaps/studio.hdr";

/// Procedural maps the demo writes when it has no built-in ones: 10, like the built-in folder,
/// so that the split holds 7 training and 3 held-out maps.
pub const PROCEDURAL_MAPS: u64 = 10;

/// A sky: blue above, brighter toward the zenith, dark below the horizon, with a small bright sun.
pub fn builtin_sky() -> Result<EnvMap> {
    let (w, h) = (256, 128);
    let mut img = RgbImage::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let up = (1.0 - y as f32 / (h / 2) as f32).max(0.0);
            img.set(x, y, Vec3::new(0.4, 0.5, 0.8) * (0.3 + up) + Vec3::splat(0.1));
        }
    }
    for (x, y) in [(100, 30), (101, 30), (100, 31), (101, 31)] {
        img.set(x, y, Vec3::splat(5000.0));
    }
    Ok(EnvMap::from_image(img)?)
}

/// `--env` of the benchmarks: the given map, else the built-in studio map, else the built-in sky;
/// with a description for the output.
pub fn env_map(given: Option<&Path>) -> Result<(EnvMap, String)> {
    if let Some(p) = given {
        return Ok((EnvMap::load(p).with_context(|| format!("--env {}", p.display()))?, p.display().to_string()));
    }
    match rh_core::assets::find(DEFAULT_ENV) {
        Some(p) => Ok((EnvMap::load(&p).with_context(|| format!("loading {}", p.display()))?, p.display().to_string())),
        None => Ok((builtin_sky()?, format!("built-in sky (no assets folder with {DEFAULT_ENV})"))),
    }
}

/// The demo's environment maps: `given` (which must be a folder), else the built-in maps of
/// `assets` (the assets folder, if any), else [`PROCEDURAL_MAPS`] procedural maps written once
/// into `out/envmaps`. Returns the folder and what it is.
pub fn envmaps(given: Option<&Path>, assets: Option<PathBuf>, out: &Path) -> Result<(PathBuf, String)> {
    if let Some(p) = given {
        if !p.is_dir() {
            anyhow::bail!("--envmaps {}: not a folder of environment maps", p.display());
        }
        return Ok((p.to_path_buf(), format!("{} (--envmaps)", p.display())));
    }
    if let Some(dir) = assets.map(|a| a.join("envmaps")).filter(|d| d.is_dir()) {
        return Ok((dir.clone(), format!("the built-in maps in {}", dir.display())));
    }
    let dir = out.join("envmaps");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    for seed in 0..PROCEDURAL_MAPS {
        let p = dir.join(format!("procedural_{seed:02}.hdr"));
        if !p.exists() {
            let map = rh_train::envset::procedural_map(1000 + seed, 32, 64)?;
            // Written atomically: an interrupted demo leaves no partial map.
            rh_core::io::write_hdr(&p, map.image())?;
        }
    }
    tracing::warn!(
        "no built-in environment maps (no assets folder; set {}=DIR or pass --envmaps DIR): using {} procedural maps in {}",
        rh_core::assets::ENV_VAR,
        PROCEDURAL_MAPS,
        dir.display()
    );
    Ok((dir.clone(), format!("{PROCEDURAL_MAPS} procedural maps in {} (no built-in maps found)", dir.display())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn without_assets_the_demo_gets_procedural_maps_that_split_like_the_built_in_ones() {
        let out = std::env::temp_dir().join(format!("rhands-defaults-{}", std::process::id()));
        std::fs::remove_dir_all(&out).ok();
        let (dir, what) = envmaps(None, None, &out).unwrap();
        assert!(what.contains("procedural"), "{what}");
        let set = rh_train::envset::EnvSet::open(&dir).unwrap();
        assert_eq!((set.train.len(), set.test.len()), (7, 3));
        assert!(set.maps.iter().all(|m| m.image().data.iter().all(|c| c.is_finite() && c.min_element() >= 0.0)));
        // A second call reuses the files.
        let t = std::fs::metadata(dir.join("procedural_00.hdr")).unwrap().modified().unwrap();
        envmaps(None, None, &out).unwrap();
        assert_eq!(std::fs::metadata(dir.join("procedural_00.hdr")).unwrap().modified().unwrap(), t);
        // A named folder must exist; the built-in one wins over procedural maps.
        assert!(envmaps(Some(&out.join("missing")), None, &out).unwrap_err().to_string().contains("missing"));
        let (builtin, _) = envmaps(None, rh_core::assets::dir(), &out).unwrap();
        assert!(builtin.ends_with("assets/envmaps"), "{}", builtin.display());
        std::fs::remove_dir_all(&out).ok();
    }
}
