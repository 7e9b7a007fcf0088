//! The viewer's messages. The client sends its whole control state as one JSON text message
//! whenever it changes ([`Control`]); the server answers with a JSON text message describing the
//! frame ([`FrameInfo`]) followed by the frame itself as a binary PNG message, or with an error
//! message ([`ServerMsg::Error`]) that names what was wrong. The first message after connecting
//! is the index ([`ServerMsg::Index`]): the maps, poses and methods the client may choose from.
//! A client names maps by their index in that list and poses by name; it never sends a path.

use serde::{Deserialize, Serialize};

/// Largest client message accepted, in bytes (a control state is a few hundred); a larger one
/// gets an error message and is dropped.
pub const MAX_MESSAGE_BYTES: usize = 16 * 1024;
/// Largest WebSocket message read at all: past it the socket is closed (the server goes on
/// serving every other one), so a client cannot make the server buffer more than this.
pub const MAX_SOCKET_BYTES: usize = 1 << 20;

/// Which hands are shown.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Hands {
    Right,
    Left,
    Both,
}

/// What lights the hand.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// An environment map, relit live by the student.
    Env,
    /// One point light, relit by the teacher one light at a time.
    Point,
}

/// The point light of [`Mode::Point`], placed on a sphere around the hands' centre.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointLight {
    pub azimuth_deg: f32,
    pub elevation_deg: f32,
    /// Distance from the hands' centre, metres.
    pub distance_m: f32,
    /// Linear RGB colour, each in [0, 1].
    pub colour: [f32; 3],
    /// Radiant intensity, W/sr.
    pub intensity: f32,
}

impl Default for PointLight {
    fn default() -> PointLight {
        PointLight { azimuth_deg: 30.0, elevation_deg: 30.0, distance_m: 0.5, colour: [1.0, 1.0, 1.0], intensity: 1.0 }
    }
}

/// The client's whole control state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Control {
    /// Index into the index's `maps`.
    pub map: usize,
    /// Rotation of the map about +y, degrees.
    pub rotate_deg: f32,
    /// Tone-map exposure of the displayed image.
    pub exposure: f32,
    /// Named pose, blended toward `pose_b` by `blend` (0: `pose_a`, 1: `pose_b`).
    pub pose_a: String,
    pub pose_b: String,
    pub blend: f32,
    /// A random pose (by seed) instead of the named ones.
    pub random_pose: Option<u64>,
    pub hands: Hands,
    /// Camera orbit about the hands' centre: azimuth and elevation in degrees.
    pub azimuth_deg: f32,
    pub elevation_deg: f32,
    /// Zoom: 1 frames the hands with a margin; 2 halves the field of view.
    pub zoom: f32,
    pub mode: Mode,
    pub point: PointLight,
    /// Also render this method of the index's `methods` (beside the live one), once.
    pub compare: Option<String>,
}

impl Default for Control {
    fn default() -> Control {
        Control {
            map: 0,
            rotate_deg: 0.0,
            exposure: 1.0,
            pose_a: "relaxed".into(),
            pose_b: "fist".into(),
            blend: 0.0,
            random_pose: None,
            hands: Hands::Right,
            azimuth_deg: 0.0,
            elevation_deg: 20.0,
            zoom: 1.0,
            mode: Mode::Env,
            point: PointLight::default(),
            compare: None,
        }
    }
}

/// What the server can offer a client: bounds that [`Control::parse`] checks against.
pub struct Offer<'a> {
    pub maps: usize,
    pub poses: &'a [&'a str],
    pub methods: &'a [String],
    /// Whether a live env-map model (a student or DRAM run) is loaded.
    pub env: bool,
    /// Whether a teacher is loaded (point-light mode, teacher comparisons).
    pub teacher: bool,
}

fn in_range(field: &str, v: f32, lo: f32, hi: f32) -> Result<(), String> {
    if v.is_finite() && (lo..=hi).contains(&v) { Ok(()) } else { Err(format!("{field}: {v} is not in [{lo}, {hi}]")) }
}

impl Control {
    /// Parses and checks a client message against what the server offers; the error names the
    /// field.
    pub fn parse(text: &str, offer: &Offer) -> Result<Control, String> {
        if text.len() > MAX_MESSAGE_BYTES {
            return Err(format!("message of {} bytes exceeds the limit of {MAX_MESSAGE_BYTES}", text.len()));
        }
        let c: Control = serde_json::from_str(text).map_err(|e| format!("not a control message: {e}"))?;
        c.check(offer)?;
        Ok(c)
    }

    fn check(&self, offer: &Offer) -> Result<(), String> {
        if self.map >= offer.maps {
            return Err(format!("map: no map {} (the index has {})", self.map, offer.maps));
        }
        for (field, name) in [("pose_a", &self.pose_a), ("pose_b", &self.pose_b)] {
            if !offer.poses.contains(&name.as_str()) {
                return Err(format!("{field}: unknown pose {name:?}"));
            }
        }
        in_range("rotate_deg", self.rotate_deg, -36000.0, 36000.0)?;
        in_range("exposure", self.exposure, 1e-3, 1e3)?;
        in_range("blend", self.blend, 0.0, 1.0)?;
        in_range("azimuth_deg", self.azimuth_deg, -36000.0, 36000.0)?;
        in_range("elevation_deg", self.elevation_deg, -85.0, 85.0)?;
        in_range("zoom", self.zoom, 0.25, 8.0)?;
        let p = &self.point;
        in_range("point.azimuth_deg", p.azimuth_deg, -36000.0, 36000.0)?;
        in_range("point.elevation_deg", p.elevation_deg, -90.0, 90.0)?;
        in_range("point.distance_m", p.distance_m, 0.15, 10.0)?;
        in_range("point.intensity", p.intensity, 0.0, 1e4)?;
        for (i, c) in p.colour.iter().enumerate() {
            in_range(&format!("point.colour[{i}]"), *c, 0.0, 1.0)?;
        }
        match self.mode {
            Mode::Env if !offer.env => return Err("mode: this run has no environment-map model (point only)".into()),
            Mode::Point if !offer.teacher => return Err("mode: point-light mode needs a teacher".into()),
            _ => {}
        }
        if let Some(m) = &self.compare
            && !offer.methods.contains(m)
        {
            return Err(format!("compare: unknown method {m:?} (offered: {})", offer.methods.join(", ")));
        }
        Ok(())
    }
}

/// One map of the index.
#[derive(Clone, Debug, Serialize)]
pub struct MapEntry {
    pub id: usize,
    pub name: String,
    /// A small tone-mapped lat-long preview as a PNG data URI.
    pub thumbnail: String,
}

/// Server-to-client text messages.
#[derive(Clone, Debug, Serialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum ServerMsg {
    Index {
        maps: Vec<MapEntry>,
        poses: Vec<String>,
        /// Methods a client may ask to compare with (`Control::compare`).
        methods: Vec<String>,
        /// The live model of env mode ("student" or "dram"), if any.
        live: Option<String>,
        preset: String,
        device: String,
        image: u32,
        defaults: Box<Control>,
    },
    /// Describes the binary PNG message that follows it.
    Frame(FrameInfo),
    Error {
        message: String,
    },
}

/// What a frame shows and what it cost.
#[derive(Clone, Debug, Serialize)]
pub struct FrameInfo {
    /// The client's control messages received so far when this frame's state was taken (the
    /// newest one: older ones it replaced were never rendered).
    pub state: u64,
    /// Frames rendered for this client so far.
    pub rendered: u64,
    /// The panels side by side, left to right: (method, milliseconds).
    pub panels: Vec<(String, f64)>,
    /// Stage times of the live panel's last render, milliseconds.
    pub stages: Vec<(String, f64)>,
    /// Milliseconds to encode the PNG.
    pub encode_ms: f64,
    pub width: u32,
    pub height: u32,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn offer<'a>(methods: &'a [String]) -> Offer<'a> {
        Offer { maps: 3, poses: &["relaxed", "fist", "point"], methods, env: true, teacher: true }
    }

    #[test]
    fn a_partial_message_takes_the_defaults_and_bad_fields_are_named() {
        let methods = vec!["teacher".to_string()];
        let c = Control::parse(r#"{"map": 2, "rotate_deg": 45}"#, &offer(&methods)).unwrap();
        assert_eq!((c.map, c.rotate_deg, c.pose_a.as_str()), (2, 45.0, "relaxed"));
        for (text, needle) in [
            (r#"{"map": 3}"#, "map: no map 3"),
            (r#"{"pose_a": "wave"}"#, "pose_a: unknown pose"),
            (r#"{"blend": 1.5}"#, "blend"),
            (r#"{"zoom": 0}"#, "zoom"),
            (r#"{"exposure": -1}"#, "exposure"),
            (
                r#"{"point": {"azimuth_deg": 0, "elevation_deg": 0, "distance_m": 0.01, "colour": [1,1,1], "intensity": 1}}"#,
                "point.distance_m",
            ),
            (r#"{"point": {"azimuth_deg": 0}}"#, "missing field"),
            (r#"{"compare": "ggx"}"#, "compare: unknown method"),
            (r#"{"path": "/etc/passwd"}"#, "unknown field `path`"),
            (r#"{"map": -1}"#, "not a control message"),
            ("[1, 2", "not a control message"),
        ] {
            let e = Control::parse(text, &offer(&methods)).unwrap_err();
            assert!(e.contains(needle), "{text}: {e}");
        }
        let big = format!(r#"{{"pose_a": "{}"}}"#, "x".repeat(MAX_MESSAGE_BYTES));
        assert!(Control::parse(&big, &offer(&methods)).unwrap_err().contains("exceeds the limit"));
        let no_teacher = Offer { teacher: false, ..offer(&methods) };
        assert!(Control::parse(r#"{"mode": "point"}"#, &no_teacher).unwrap_err().contains("needs a teacher"));
    }
}
