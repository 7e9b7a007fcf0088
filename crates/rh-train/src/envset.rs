//! Environment maps for training and evaluating the student and DRAM: the training / held-out
//! split of a folder of maps, seeded (map, rotation) draws and procedural maps.
//!
//! - **Split**: the folder's `.hdr` and `.exr` maps sorted by file name; map `i` is held out when
//!   `i % 3 == 2` (with 3 or more maps; the built-in folder's 10 maps give 7 training and 3
//!   held-out maps: dawn, lab, sunset). Training and evaluation also draw different rotations
//!   (different seeds).
//! - **Draws**: draw `i` takes map `split[i % n]` (every map equally often) and a rotation about
//!   +y uniform in [0°, 360°) from a SplitMix64 of the seed.
//! - **Lights, normalisation, exposure, DRAM input**: [`rh_infer::env`] (what the networks see
//!   of a map is inference's; this module only chooses the maps).
//! - **Procedural maps**: [`procedural_map`], seeded lighting augmentation for training.

use std::path::{Path, PathBuf};

use glam::{Vec2, Vec3};
use rh_core::rng::SplitMix64;
use rh_infer::env::luminance;
use rh_light::EnvMap;

use crate::error::{Result, TrainError};

/// Training or held-out maps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EnvSplit {
    Train,
    Test,
}

/// One (map, rotation) draw.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnvDraw {
    /// Index into [`EnvSet::names`].
    pub map: usize,
    /// Map file name (for people).
    pub name: String,
    pub rotation_deg: f32,
}

/// The maps of a folder.
pub struct EnvSet {
    pub dir: PathBuf,
    pub names: Vec<String>,
    pub maps: Vec<EnvMap>,
    pub train: Vec<usize>,
    pub test: Vec<usize>,
}

impl EnvSet {
    /// Loads every `.hdr` / `.exr` map of `dir` (errors name the file).
    pub fn open(dir: &Path) -> Result<EnvSet> {
        let rd = std::fs::read_dir(dir).map_err(|source| TrainError::Io { path: dir.into(), source })?;
        let mut paths: Vec<PathBuf> = rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| e.eq_ignore_ascii_case("hdr") || e.eq_ignore_ascii_case("exr"))
            })
            .collect();
        paths.sort();
        if paths.is_empty() {
            return Err(TrainError::config(dir, "no environment maps (.hdr or .exr) in this folder"));
        }
        let mut maps = Vec::with_capacity(paths.len());
        for p in &paths {
            maps.push(EnvMap::load(p).map_err(|e| TrainError::config(p, e.to_string()))?);
        }
        let names = paths.iter().map(|p| p.file_name().unwrap_or_default().to_string_lossy().into_owned()).collect();
        let n = paths.len();
        let (train, test) = if n >= 3 {
            ((0..n).filter(|i| i % 3 != 2).collect(), (0..n).filter(|i| i % 3 == 2).collect())
        } else {
            ((0..n).collect(), Vec::new())
        };
        Ok(EnvSet { dir: dir.into(), names, maps, train, test })
    }

    /// This set with every map held out and none for training: for evaluating runs under a
    /// folder of maps that none of them trained on (maps a user brings, or the repository's
    /// unseen maps), where holding out only every third map would waste the others.
    pub fn every_map_held_out(mut self) -> EnvSet {
        self.test = (0..self.maps.len()).collect();
        self.train.clear();
        self
    }

    /// `n` seeded draws from a split (see the module doc).
    pub fn draws(&self, split: EnvSplit, n: usize, seed: u64) -> Result<Vec<EnvDraw>> {
        let maps = match split {
            EnvSplit::Train => &self.train,
            EnvSplit::Test => &self.test,
        };
        if maps.is_empty() {
            return Err(TrainError::config(&self.dir, "no held-out environment maps (need at least 3 maps)"));
        }
        let mut rng = SplitMix64::stream(seed, if split == EnvSplit::Train { 0xE17 } else { 0x7E57 });
        Ok((0..n)
            .map(|i| {
                let map = maps[i % maps.len()];
                EnvDraw { map, name: self.names[map].clone(), rotation_deg: rng.uniform(0.0, 360.0) }
            })
            .collect())
    }

    /// The rotated map of a draw.
    pub fn map(&self, draw: &EnvDraw) -> Result<EnvMap> {
        let m = self.maps.get(draw.map).ok_or_else(|| TrainError::invalid("env draw", "map index out of range"))?;
        m.clone().with_rotation_deg(draw.rotation_deg).map_err(|e| TrainError::invalid("env draw", e.to_string()))
    }
}

/// A seeded procedural lat-long map for lighting augmentation, `8·rows × 8·cols` texels (so its
/// cells line up with a `rows × cols` light grid): a sky colour above and a ground colour below
/// a soft horizon, plus one to three lobes `L_k · exp(κ_k (cos ∠(d, μ_k) − 1))` of random
/// direction (uniform on the sphere), angular radius 3°–35° (`κ = 1/r²`), tint and power
/// (log-uniform 0.3–20 × the sky and ground's): from overcast to a hard sun, in colours the
/// captured maps do not cover.
pub fn procedural_map(seed: u64, rows: u32, cols: u32) -> Result<EnvMap> {
    let mut rng = SplitMix64::stream(seed, 0x9E0C_ED00);
    let tint = |rng: &mut SplitMix64, sat: f32| {
        let c = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 2.0 - Vec3::ONE;
        let c = (Vec3::ONE + c * sat).max(Vec3::splat(0.05));
        c / luminance(c)
    };
    let sky = tint(&mut rng, 0.6) * rng.uniform(0.2, 1.0);
    let ground = tint(&mut rng, 0.4) * rng.uniform(0.05, 0.5);
    let base_power = std::f32::consts::TAU * (luminance(sky) + luminance(ground));
    let lobes: Vec<(Vec3, f32, Vec3)> = (0..1 + rng.below(3))
        .map(|_| {
            let mu = Vec3::new(rng.normal(), rng.normal(), rng.normal()).normalize_or(Vec3::Y);
            let r = rng.uniform(3.0, 35.0).to_radians();
            let kappa = 1.0 / (r * r);
            let power = base_power * (rng.uniform(0.3f32.ln(), 20.0f32.ln())).exp();
            // ∫ exp(κ(cos − 1)) dω = 2π(1 − e^{−2κ})/κ.
            let peak = power * kappa / (std::f32::consts::TAU * (1.0 - (-2.0 * kappa).exp()));
            (mu, kappa, tint(&mut rng, 0.8) * peak)
        })
        .collect();
    let (w, h) = (8 * cols, 8 * rows);
    let mut data = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            let d =
                rh_light::envmap::uv_to_direction(Vec2::new((x as f32 + 0.5) / w as f32, (y as f32 + 0.5) / h as f32));
            let t = (0.5 + d.y / 0.2).clamp(0.0, 1.0);
            let mut c = ground.lerp(sky, t * t * (3.0 - 2.0 * t));
            for &(mu, kappa, l) in &lobes {
                c += l * (kappa * (d.dot(mu) - 1.0)).exp();
            }
            data.push(c);
        }
    }
    let img =
        rh_core::RgbImage::from_data(w, h, data).map_err(|e| TrainError::invalid("procedural map", e.to_string()))?;
    EnvMap::from_image(img).map_err(|e| TrainError::invalid("procedural map", e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rh_infer::env::map_lights as lights;

    fn builtin() -> PathBuf {
        rh_core::assets::require("envmaps").unwrap()
    }

    #[test]
    fn split_and_seeded_draws() {
        let set = EnvSet::open(&builtin()).unwrap();
        assert_eq!((set.train.len(), set.test.len()), (7, 3));
        let held: Vec<&str> = set.test.iter().map(|&i| set.names[i].as_str()).collect();
        assert_eq!(held, ["dawn.hdr", "lab.hdr", "sunset.hdr"]);
        let d = set.draws(EnvSplit::Train, 14, 1).unwrap();
        assert!(d.iter().all(|d| set.train.contains(&d.map) && (0.0..360.0).contains(&d.rotation_deg)));
        assert_eq!(d, set.draws(EnvSplit::Train, 14, 1).unwrap(), "seeded");
        assert!(set.draws(EnvSplit::Test, 3, 1).unwrap().iter().all(|d| set.test.contains(&d.map)));
    }

    /// The unseen maps load, all held out, each drawn once in 7 draws; none of them shares a
    /// name with a built-in map.
    #[test]
    fn unseen_maps_are_all_held_out() {
        let set = EnvSet::open(&rh_core::assets::require("envmaps-unseen").unwrap()).unwrap().every_map_held_out();
        assert_eq!((set.train.len(), set.test.len()), (0, 7));
        let mut drawn: Vec<usize> = set.draws(EnvSplit::Test, 7, 5).unwrap().iter().map(|d| d.map).collect();
        drawn.sort();
        assert_eq!(drawn, (0..7).collect::<Vec<_>>());
        assert!(set.draws(EnvSplit::Train, 1, 5).is_err(), "no training maps");
        let builtin = EnvSet::open(&builtin()).unwrap();
        assert!(set.names.iter().all(|n| !builtin.names.contains(n)), "{:?}", set.names);
        for m in &set.maps {
            assert_eq!((m.image().width, m.image().height), (512, 256));
        }
    }

    #[test]
    fn procedural_maps_are_seeded_finite_and_fall_on_the_light_grid() {
        let a = procedural_map(3, 8, 16).unwrap();
        assert_eq!((a.image().width, a.image().height), (128, 64));
        assert_eq!(a.image().data, procedural_map(3, 8, 16).unwrap().image().data, "seeded");
        assert_ne!(a.image().data, procedural_map(4, 8, 16).unwrap().image().data);
        let set = EnvSet::open(&builtin()).unwrap();
        let cfg = rh_infer::EnvConfig::named("cpu", PathBuf::new(), builtin()).unwrap();
        let basis = crate::distill::basis_lights(&set, &cfg).unwrap();
        let mut ratios = Vec::new();
        for seed in 0..16 {
            let m = procedural_map(seed, 8, 16).unwrap();
            assert!(m.image().data.iter().all(|c| c.is_finite() && c.min_element() >= 0.0));
            let l = lights(&m, 8, 16).unwrap();
            // Every light sits on a basis cell, and the normalised weights sum to Σ E / (Ē/π) = 4π
            // per channel.
            let w = crate::distill::basis_weights(&basis, &l).unwrap();
            let total = w.sum(tch::Kind::Double).double_value(&[]);
            let want = 3.0 * 4.0 * std::f64::consts::PI;
            assert!((total - want).abs() < 1e-3 * want, "{total} vs {want}");
            let e: Vec<f32> = l.iter().map(|l| luminance(l.irradiance)).collect();
            ratios.push(e.iter().cloned().fold(0.0, f32::max) / (e.iter().sum::<f32>() / e.len() as f32));
        }
        // From nearly uniform to a dominant sun.
        ratios.sort_by(f32::total_cmp);
        assert!(ratios[0] < 6.0 && ratios[15] > 20.0, "peak / mean cell irradiance {ratios:?}");
    }
}
