//! Subject parameters (size, proportions, skin tone) and the anatomy they define: joint
//! positions, bone directions and cross-sections of the built-in procedural hand, in the
//! canonical right-hand frame (metres; wrist at the origin, middle finger +y, palm +z, thumb +x).
//!
//! The default subject measures about 18.5 cm from the wrist joint to the middle fingertip.

use glam::Vec3;
use serde::{Deserialize, Serialize};

/// Subject parameters; several presets make distinct subjects. In config files every field is
/// optional (missing fields take the default subject's values) and unknown keys are errors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SubjectParams {
    /// Human-readable name ("subject0", ...).
    pub name: String,
    /// Overall size multiplier (1 = the default subject).
    pub scale: f32,
    /// Multiplier of the palm width and finger spacing (x).
    pub palm_width: f32,
    /// Multiplier of the palm length (wrist to knuckles, y).
    pub palm_length: f32,
    /// Multipliers of the digit lengths: thumb, index, middle, ring, pinky.
    pub finger_length: [f32; 5],
    /// Multiplier of the finger and thumb cross-sections.
    pub finger_thickness: f32,
    /// Linear diffuse albedo of the dorsal skin (the palm is lighter).
    pub skin_tone: [f32; 3],
    /// Seed of the skin texture's variation.
    pub seed: u64,
}

impl Default for SubjectParams {
    fn default() -> Self {
        SubjectParams::default_subject()
    }
}

impl SubjectParams {
    /// Subject 0, the built-in default.
    pub fn default_subject() -> SubjectParams {
        SubjectParams {
            name: "subject0".into(),
            scale: 1.0,
            palm_width: 1.0,
            palm_length: 1.0,
            finger_length: [1.0; 5],
            finger_thickness: 1.0,
            skin_tone: [0.56, 0.37, 0.28],
            seed: 0,
        }
    }

    /// Preset `index`: 0 is the default; 1 a larger hand with a darker tone and long fingers;
    /// 2 a smaller, slender hand with a light tone; 3 a broad hand with short fingers and a deep
    /// tone; larger indices vary these deterministically.
    pub fn preset(index: usize) -> SubjectParams {
        let mut p = SubjectParams::default_subject();
        p.name = format!("subject{index}");
        p.seed = index as u64;
        match index {
            0 => {}
            1 => {
                p.scale = 1.05;
                p.palm_width = 1.02;
                p.finger_length = [1.0, 1.05, 1.05, 1.06, 1.04];
                p.finger_thickness = 1.05;
                p.skin_tone = [0.30, 0.18, 0.12];
            }
            2 => {
                p.scale = 0.94;
                p.palm_width = 0.95;
                p.palm_length = 1.02;
                p.finger_length = [1.02, 1.03, 1.04, 1.02, 1.0];
                p.finger_thickness = 0.9;
                p.skin_tone = [0.68, 0.48, 0.39];
            }
            3 => {
                p.scale = 1.0;
                p.palm_width = 1.08;
                p.palm_length = 0.97;
                p.finger_length = [0.95, 0.93, 0.94, 0.95, 0.95];
                p.finger_thickness = 1.1;
                p.skin_tone = [0.14, 0.075, 0.05];
            }
            _ => {
                let mut rng = crate::poses::SplitMix64::new(0x5eed_0000 + index as u64);
                let mut u = |lo: f32, hi: f32| lo + (hi - lo) * rng.next_f32();
                p.scale = u(0.92, 1.06);
                p.palm_width = u(0.94, 1.06);
                p.palm_length = u(0.96, 1.04);
                let f = u(0.94, 1.06);
                p.finger_length = [f * u(0.97, 1.03), f, f * u(0.98, 1.02), f * u(0.97, 1.03), f * u(0.95, 1.04)];
                p.finger_thickness = u(0.9, 1.1);
                let t = u(0.0, 1.0);
                let light = Vec3::new(0.68, 0.48, 0.39);
                let dark = Vec3::new(0.14, 0.075, 0.05);
                p.skin_tone = dark.lerp(light, t).to_array();
            }
        }
        p
    }
}

/// Volar (pad) direction of the thumb's rest frames in the canonical right-hand frame: the pad
/// faces the fingers (ulnar) and forward; thumb MCP and IP flexion curl towards it.
pub const THUMB_VOLAR: Vec3 = Vec3::new(-0.85, 0.0, 0.52);

/// One digit of the procedural anatomy: base joint (MCP, or CMC for the thumb), three bone
/// directions and lengths, the volar direction of the rest frames, and cage cross-sections.
#[derive(Clone, Debug)]
pub(crate) struct Digit {
    pub base: Vec3,
    pub dirs: [Vec3; 3],
    pub lengths: [f32; 3],
    pub volar: Vec3,
    /// Cage cross-section at the base: width (across, local x) and thickness (local z).
    pub width: f32,
    pub thickness: f32,
}

impl Digit {
    /// Joint positions: base, second, third joint and the tip.
    pub fn joints(&self) -> [Vec3; 4] {
        let j1 = self.base + self.dirs[0] * self.lengths[0];
        let j2 = j1 + self.dirs[1] * self.lengths[1];
        [self.base, j1, j2, j2 + self.dirs[2] * self.lengths[2]]
    }
    /// Point and direction at arc length `s` along the joint chain.
    pub fn at(&self, s: f32) -> (Vec3, Vec3) {
        let j = self.joints();
        let mut rem = s;
        for (k, &jk) in j.iter().enumerate().take(3) {
            if rem <= self.lengths[k] || k == 2 {
                let dir = if k < 2 && rem > self.lengths[k] - 1e-6 {
                    (self.dirs[k] + self.dirs[k + 1]).normalize()
                } else {
                    self.dirs[k]
                };
                return (jk + self.dirs[k] * rem, dir);
            }
            rem -= self.lengths[k];
        }
        (j[3], self.dirs[2])
    }
}

/// The procedural anatomy of one subject (right hand, canonical frame).
#[derive(Clone, Debug)]
pub(crate) struct Anatomy {
    /// Thumb, index, middle, ring, pinky.
    pub digits: [Digit; 5],
    /// Ring and pinky carpometacarpal joints (palm arch).
    pub ring_cmc: Vec3,
    pub pinky_cmc: Vec3,
    /// Scale factors.
    pub sx: f32,
    pub sy: f32,
    pub s: f32,
}

impl Anatomy {
    /// The anatomy of a subject; parameters are clamped into plausible ranges (non-finite
    /// values count as 1), so every parameter set gives a valid cage.
    pub fn new(p: &SubjectParams) -> Anatomy {
        let c = |v: f32, lo: f32, hi: f32| if v.is_finite() { v.clamp(lo, hi) } else { 1.0 };
        let s = c(p.scale, 0.5, 2.0);
        let sx = s * c(p.palm_width, 0.8, 1.25);
        let sy = s * c(p.palm_length, 0.8, 1.25);
        let th = s * c(p.finger_thickness, 0.75, 1.3);
        let fl = p.finger_length.map(|f| s * c(f, 0.75, 1.3));
        let splay = |deg: f32| Vec3::new(deg.to_radians().sin(), deg.to_radians().cos(), 0.0);
        // x of the MCP joint, y of the MCP joint, splay (deg, + towards the thumb), phalanx
        // lengths, width and thickness of the cage at the base.
        let fingers = [
            (0.0320, 0.0860, 4.0, [0.0410, 0.0245, 0.0205], 0.0240, 0.0220),
            (0.0100, 0.0900, 0.0, [0.0450, 0.0280, 0.0215], 0.0245, 0.0225),
            (-0.0120, 0.0860, -3.5, [0.0420, 0.0265, 0.0210], 0.0235, 0.0215),
            (-0.0325, 0.0770, -8.5, [0.0330, 0.0200, 0.0190], 0.0210, 0.0195),
        ];
        let finger = |k: usize| {
            let (x, y, deg, l, w, t) = fingers[k];
            let d = splay(deg);
            Digit {
                base: Vec3::new(x * sx, y * sy, 0.0),
                dirs: [d; 3],
                lengths: l.map(|v| v * fl[k + 1]),
                volar: Vec3::Z,
                width: w * th,
                thickness: t * th,
            }
        };
        let thumb = Digit {
            base: Vec3::new(0.0200 * sx, 0.0180 * sy, 0.0040 * s),
            dirs: [
                Vec3::new(0.66, 0.70, 0.22).normalize(),
                Vec3::new(0.52, 0.82, 0.18).normalize(),
                Vec3::new(0.42, 0.89, 0.14).normalize(),
            ],
            lengths: [0.0440, 0.0320, 0.0270].map(|v| v * fl[0]),
            volar: THUMB_VOLAR,
            width: 0.0255 * th,
            thickness: 0.0235 * th,
        };
        Anatomy {
            digits: [thumb, finger(0), finger(1), finger(2), finger(3)],
            ring_cmc: Vec3::new(-0.0040 * sx, 0.0120 * sy, 0.0),
            pinky_cmc: Vec3::new(-0.0150 * sx, 0.0100 * sy, 0.0),
            sx,
            sy,
            s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partial_json_takes_defaults_and_unknown_keys_fail() {
        let p: SubjectParams = serde_json::from_str(r#"{"scale": 1.1}"#).unwrap();
        assert_eq!(p.scale, 1.1);
        assert_eq!(p.skin_tone, SubjectParams::default_subject().skin_tone);
        assert!(serde_json::from_str::<SubjectParams>(r#"{"scael": 1.1}"#).is_err());
    }

    #[test]
    fn digit_chain_interpolates_along_its_bones() {
        let a = Anatomy::new(&SubjectParams::default_subject());
        let d = &a.digits[2];
        let j = d.joints();
        let (p, _) = d.at(d.lengths[0] + 0.5 * d.lengths[1]);
        assert!((p - (j[1] + j[2]) * 0.5).length() < 1e-6);
        assert!((d.at(0.0).0 - d.base).length() < 1e-6);
    }
}
