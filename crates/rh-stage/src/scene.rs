//! Scene files: the JSON format of `rhands stage render --scene`, resolved into posed
//! meshes, materials, a camera and lights.
//!
//! ```json
//! {
//!   "camera": {"origin": [0, 0, 4], "target": [0, 0, 0], "up": [0, 1, 0],
//!              "fov_x_deg": 40, "width": 64, "height": 64},
//!   "objects": [
//!     {"sphere": {"center": [0, 0, 0], "radius": 1.0},
//!      "material": {"lambert": {"albedo": [0.8, 0.8, 0.8]}}},
//!     {"mesh": "other.obj", "material": {"ggx": {"alpha": 0.3, "f0": 1.0,
//!                                                "specular": [0.9, 0.6, 0.3], "albedo": [0, 0, 0]}}},
//!     {"hand": {"subject": "procedural", "side": "right", "pose": "fist",
//!               "root": {"rotation_deg": [0, 0, 0], "translation": [0, 0, 0]}},
//!      "material": {"skin": {}}}
//!   ],
//!   "lights": [
//!     {"point": {"position": [2, 2, 3], "intensity": [20, 20, 20]}},
//!     {"directional": {"direction": [0, 1, 0], "irradiance": [1, 1, 1]}},
//!     {"env": {"path": "studio.hdr", "rotation_deg": 0, "scale": 1.0}}
//!   ],
//!   "samples_per_pixel": 4,
//!   "seed": 0
//! }
//! ```
//!
//! - `camera`: either `origin`/`target`/`up`/`fov_x_deg` (full horizontal field of view) or `K`
//!   (3×3, row major) and `world_to_camera` (3×4 or 4×4, OpenCV), plus `width` and `height`.
//! - `objects[]`: exactly one of `sphere`, `mesh` (an OBJ path) or `hand`, and a `material`
//!   (`lambert {albedo}`, `ggx {alpha, f0, specular = [1,1,1], albedo = [0,0,0]}`, `skin {}` with
//!   optional overrides `albedo`, `alpha`, `f0`, `mfp_mm`, `sss`, `point_spacing_mm`). A hand
//!   without a material wears its subject's skin; sphere and mesh objects need one.
//!   `hand.subject`: "procedural", "procedural:N" or a .glb/.gltf path; `hand.atlas` (optional):
//!   a procedural hand's atlas layout, "aligned" (default) or "uniform"; `hand.pose`: a pose name
//!   or an array of 25 angles (radians); `hand.root` (optional, identity by default):
//!   `rotation_deg` (XYZ Euler, R = Rz·Ry·Rx) and `translation` (metres).
//! - `lights[]`: `point {position, intensity (W/sr)}`, `directional {direction (toward the light),
//!   irradiance}`, `env {path, rotation_deg = 0, scale = 1, lights = 1024}` where `lights` is the
//!   size of the ground-truth light set ([`rh_light::EnvMap::ground_truth_lights`]).
//! - `samples_per_pixel` (default 4) and `seed` (default 0).
//!
//! Paths are relative to the scene file. Unknown keys and missing fields are errors naming the
//! field (serde's message, with the file path and position). Spheres are tessellated as UV
//! spheres of 96 rings × 192 segments (36 k triangles, shading normals exact at the vertices),
//! which keeps Lambert shading within 0.1 % of the analytic sphere.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use glam::Vec3;
use rh_core::{Camera, TriMesh};
use rh_hand::{AtlasKind, HandModel, Pose, RootTransform, Side};
use rh_light::{DirectionalLight, EnvMap, Light, PointLight};
use serde::Deserialize;

use crate::geometry::{StageGeometry, StageObject};
use crate::material::{Material, SkinParams, SkinTextures};
use crate::render::{Rendered, render, render_unlit_albedo_geometry};
use crate::{Result, StageError};

/// Tessellation of scene spheres.
pub const SPHERE_RINGS: u32 = 96;
pub const SPHERE_SEGMENTS: u32 = 192;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneFile {
    camera: CameraSpec,
    objects: Vec<ObjectSpec>,
    #[serde(default)]
    lights: Vec<LightSpec>,
    #[serde(default = "default_spp")]
    samples_per_pixel: u32,
    #[serde(default)]
    seed: u64,
}

fn default_spp() -> u32 {
    4
}

/// The camera block of a scene file (either form, see the module doc).
#[derive(Clone, Debug, Deserialize, serde::Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    pub origin: Option<[f32; 3]>,
    pub target: Option<[f32; 3]>,
    pub up: Option<[f32; 3]>,
    pub fov_x_deg: Option<f32>,
    #[serde(rename = "K")]
    pub k: Option<[[f32; 3]; 3]>,
    pub world_to_camera: Option<Vec<[f32; 4]>>,
    pub width: u32,
    pub height: u32,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ObjectSpec {
    sphere: Option<SphereSpec>,
    mesh: Option<String>,
    hand: Option<HandSpec>,
    material: Option<MaterialSpec>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SphereSpec {
    center: [f32; 3],
    radius: f32,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct HandSpec {
    subject: String,
    #[serde(default)]
    atlas: Option<String>,
    side: Side,
    pose: serde_json::Value,
    root: Option<RootSpec>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RootSpec {
    #[serde(default)]
    rotation_deg: [f32; 3],
    #[serde(default)]
    translation: [f32; 3],
}

#[derive(Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
enum MaterialSpec {
    Lambert {
        albedo: [f32; 3],
    },
    Ggx {
        alpha: f32,
        f0: f32,
        #[serde(default = "ones")]
        specular: [f32; 3],
        #[serde(default)]
        albedo: [f32; 3],
    },
    Skin(SkinSpec),
}

fn ones() -> [f32; 3] {
    [1.0; 3]
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct SkinSpec {
    albedo: Option<[f32; 3]>,
    alpha: Option<f32>,
    f0: Option<f32>,
    mfp_mm: Option<[f32; 3]>,
    sss: Option<bool>,
    point_spacing_mm: Option<f32>,
}

#[derive(Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
enum LightSpec {
    Point {
        position: [f32; 3],
        intensity: [f32; 3],
    },
    Directional {
        direction: [f32; 3],
        irradiance: [f32; 3],
    },
    Env {
        path: String,
        #[serde(default)]
        rotation_deg: f32,
        #[serde(default = "one")]
        scale: f32,
        #[serde(default = "gt_lights")]
        lights: usize,
    },
}

fn one() -> f32 {
    1.0
}
fn gt_lights() -> usize {
    EnvMap::GROUND_TRUTH_LIGHTS
}

/// A hand object: its model (shared between hands of the same subject and side), pose and root.
#[derive(Clone)]
pub struct PosedHand {
    pub subject: String,
    pub model: Arc<HandModel>,
    pub pose: Pose,
    pub root: RootTransform,
}

/// One resolved object: a world-space mesh (posed, for hands), its material and, for hands, the
/// model that posed it.
#[derive(Clone)]
pub struct SceneObject {
    pub name: String,
    pub mesh: TriMesh,
    pub material: Material,
    pub hand: Option<PosedHand>,
}

/// A resolved light: a point or directional light, or an environment map with the size of its
/// ground-truth light set.
#[derive(Clone, Debug)]
pub enum SceneLight {
    Light(Light),
    Env { map: EnvMap, lights: usize },
}

/// A loaded scene file (see the module doc).
#[derive(Clone)]
pub struct Scene {
    pub path: PathBuf,
    pub camera: Camera,
    pub objects: Vec<SceneObject>,
    pub lights: Vec<SceneLight>,
    pub samples_per_pixel: u32,
    pub seed: u64,
}

fn vec3(field: &str, a: [f32; 3]) -> Result<Vec3> {
    let v = Vec3::from_array(a);
    if !v.is_finite() {
        return Err(StageError::invalid(field, format!("{a:?} is not finite")));
    }
    Ok(v)
}

fn unit_range(field: &str, v: f32, lo: f32, hi: f32) -> Result<f32> {
    if !(v.is_finite() && v >= lo && v <= hi) {
        return Err(StageError::invalid(field, format!("{v} is not in [{lo}, {hi}]")));
    }
    Ok(v)
}

/// Resolves the camera block.
pub fn camera_from_spec(c: &CameraSpec) -> Result<Camera> {
    let wrap = |e: rh_core::CoreError| StageError::invalid("camera", e.to_string());
    match (c.origin, c.target, c.k.as_ref(), c.world_to_camera.as_ref()) {
        (Some(o), Some(t), None, None) => {
            let up = c.up.unwrap_or([0.0, 1.0, 0.0]);
            let fov = c.fov_x_deg.ok_or_else(|| StageError::invalid("camera.fov_x_deg", "missing"))?;
            Camera::look_at(
                vec3("camera.origin", o)?,
                vec3("camera.target", t)?,
                vec3("camera.up", up)?,
                fov,
                c.width,
                c.height,
            )
            .map_err(wrap)
        }
        (None, None, Some(k), Some(rt)) => {
            if c.up.is_some() || c.fov_x_deg.is_some() {
                return Err(StageError::invalid("camera", "`up`/`fov_x_deg` belong to the origin/target form, not K"));
            }
            if k.iter().flatten().chain(rt.iter().flatten()).any(|v| !v.is_finite()) {
                return Err(StageError::invalid("camera", "K or world_to_camera is not finite"));
            }
            Camera::from_k_rt(*k, rt, c.width, c.height).map_err(wrap)
        }
        _ => Err(StageError::invalid(
            "camera",
            "give either origin + target (+ up) + fov_x_deg, or K + world_to_camera (and width, height)",
        )),
    }
}

fn pose_from_value(v: &serde_json::Value, field: &str) -> Result<Pose> {
    match v {
        serde_json::Value::String(name) => Pose::named(name).map_err(|e| StageError::invalid(field, e.to_string())),
        serde_json::Value::Array(items) => {
            let vals = items
                .iter()
                .enumerate()
                .map(|(i, x)| x.as_f64().ok_or_else(|| StageError::invalid(format!("{field}[{i}]"), "not a number")))
                .collect::<Result<Vec<f64>>>()?;
            Pose::from_slice(&vals).map_err(|e| StageError::invalid(field, e.to_string()))
        }
        _ => Err(StageError::invalid(field, "expected a pose name or an array of 25 angles")),
    }
}

fn material_from_spec(m: &MaterialSpec, field: &str, hand: Option<&HandModel>) -> Result<Material> {
    Ok(match m {
        MaterialSpec::Lambert { albedo } => Material::Lambert { albedo: vec3(&format!("{field}.albedo"), *albedo)? },
        MaterialSpec::Ggx { alpha, f0, specular, albedo } => Material::Ggx {
            alpha: unit_range(&format!("{field}.alpha"), *alpha, 1e-4, 10.0)?,
            f0: unit_range(&format!("{field}.f0"), *f0, 0.0, 1.0)?,
            specular: vec3(&format!("{field}.specular"), *specular)?,
            albedo: vec3(&format!("{field}.albedo"), *albedo)?,
        },
        MaterialSpec::Skin(s) => Material::Skin(skin_from_spec(s, field, hand)?),
    })
}

fn skin_from_spec(s: &SkinSpec, field: &str, hand: Option<&HandModel>) -> Result<SkinParams> {
    let textures = match hand {
        Some(h) => {
            let maps = h.skin();
            Arc::new(SkinTextures {
                albedo: maps.albedo.clone(),
                roughness: maps.roughness.clone(),
                nail: maps.nail.clone(),
            })
        }
        None => Arc::new(SkinTextures::uniform(SkinTextures::DEFAULT_ALBEDO, SkinTextures::DEFAULT_ALPHA)),
    };
    let mut p = SkinParams::new(textures);
    if let Some(a) = s.albedo {
        p.albedo = Some(vec3(&format!("{field}.albedo"), a)?);
    }
    if let Some(a) = s.alpha {
        p.alpha = Some(unit_range(&format!("{field}.alpha"), a, 1e-4, 10.0)?);
    }
    if let Some(f) = s.f0 {
        p.f0 = unit_range(&format!("{field}.f0"), f, 0.0, 1.0)?;
    }
    if let Some(m) = s.mfp_mm {
        let m = vec3(&format!("{field}.mfp_mm"), m)?;
        if m.min_element() <= 0.0 {
            return Err(StageError::invalid(format!("{field}.mfp_mm"), "must be positive"));
        }
        p.mfp_mm = m;
    }
    if let Some(b) = s.sss {
        p.sss = b;
    }
    if let Some(h) = s.point_spacing_mm {
        p.point_spacing_mm = unit_range(&format!("{field}.point_spacing_mm"), h, 0.05, 1000.0)?;
    }
    Ok(p)
}

/// A `skin` material with the subject's maps and no overrides.
pub fn subject_skin(model: &HandModel) -> Result<Material> {
    Ok(Material::Skin(skin_from_spec(&SkinSpec::default(), "skin", Some(model))?))
}

impl Scene {
    /// Reads and resolves a scene file; every error names the file.
    pub fn load(path: &Path) -> Result<Scene> {
        let text = std::fs::read_to_string(path).map_err(|e| StageError::io(path, e))?;
        Scene::from_json_str(&text, path)
    }

    /// Parses scene JSON; relative paths resolve against `path`'s folder.
    pub fn from_json_str(text: &str, path: &Path) -> Result<Scene> {
        let in_file = |e: StageError| match e {
            StageError::Invalid { field, what } => StageError::file(path, format!("{field}: {what}")),
            StageError::Hand(h) => StageError::file(path, h.to_string()),
            StageError::Light(l) => StageError::file(path, l.to_string()),
            e => e,
        };
        let spec: SceneFile = serde_json::from_str(text).map_err(|e| StageError::file(path, e.to_string()))?;
        let base = path.parent().unwrap_or(Path::new(""));
        Scene::resolve(spec, base, path).map_err(in_file)
    }

    fn resolve(spec: SceneFile, base: &Path, path: &Path) -> Result<Scene> {
        let camera = camera_from_spec(&spec.camera)?;
        if spec.samples_per_pixel == 0 || spec.samples_per_pixel > 4096 {
            return Err(StageError::invalid(
                "samples_per_pixel",
                format!("{} is not in 1..=4096", spec.samples_per_pixel),
            ));
        }
        let mut models: HashMap<(String, Side, AtlasKind), Arc<HandModel>> = HashMap::new();
        let mut objects = Vec::new();
        for (i, o) in spec.objects.iter().enumerate() {
            let field = format!("objects[{i}]");
            let count = o.sphere.is_some() as u32 + o.mesh.is_some() as u32 + o.hand.is_some() as u32;
            if count != 1 {
                return Err(StageError::invalid(&field, "needs exactly one of `sphere`, `mesh`, `hand`"));
            }
            let need_material =
                || StageError::invalid(format!("{field}.material"), "missing (required for sphere and mesh objects)");
            if let Some(s) = &o.sphere {
                let c = vec3(&format!("{field}.sphere.center"), s.center)?;
                if !(s.radius.is_finite() && s.radius > 0.0) {
                    return Err(StageError::invalid(
                        format!("{field}.sphere.radius"),
                        format!("{} is not positive", s.radius),
                    ));
                }
                let material = material_from_spec(
                    o.material.as_ref().ok_or_else(need_material)?,
                    &format!("{field}.material"),
                    None,
                )?;
                let mesh = TriMesh::uv_sphere(c, s.radius, SPHERE_RINGS, SPHERE_SEGMENTS);
                check_extent(&mesh, &field)?;
                objects.push(SceneObject { name: format!("{field} (sphere)"), mesh, material, hand: None });
            } else if let Some(m) = &o.mesh {
                let mesh = crate::obj::read_obj(&base.join(m))?;
                let material = material_from_spec(
                    o.material.as_ref().ok_or_else(need_material)?,
                    &format!("{field}.material"),
                    None,
                )?;
                check_extent(&mesh, &field)?;
                objects.push(SceneObject { name: format!("{field} (mesh {m})"), mesh, material, hand: None });
            } else if let Some(h) = &o.hand {
                let subject = if h.subject.ends_with(".glb") || h.subject.ends_with(".gltf") {
                    base.join(&h.subject).to_string_lossy().into_owned()
                } else {
                    h.subject.clone()
                };
                let atlas = match &h.atlas {
                    None => AtlasKind::default(),
                    Some(name) => {
                        AtlasKind::parse(name).map_err(|e| StageError::invalid(format!("{field}.hand.atlas"), e))?
                    }
                };
                let model = match models.get(&(subject.clone(), h.side, atlas)) {
                    Some(m) => m.clone(),
                    None => {
                        let m = Arc::new(HandModel::load_with(&subject, h.side, atlas)?);
                        models.insert((subject.clone(), h.side, atlas), m.clone());
                        m
                    }
                };
                let pose = pose_from_value(&h.pose, &format!("{field}.hand.pose"))?;
                let root = match &h.root {
                    Some(r) => RootTransform::from_euler_deg(
                        vec3(&format!("{field}.hand.root.rotation_deg"), r.rotation_deg)?.to_array(),
                        vec3(&format!("{field}.hand.root.translation"), r.translation)?,
                    ),
                    None => RootTransform::IDENTITY,
                };
                let material = match &o.material {
                    Some(m) => material_from_spec(m, &format!("{field}.material"), Some(&model))?,
                    None => subject_skin(&model)?,
                };
                let mesh = model.pose(&pose, &root);
                let hand = Some(PosedHand { subject: h.subject.clone(), model, pose, root });
                check_extent(&mesh, &field)?;
                objects.push(SceneObject { name: format!("{field} (hand)"), mesh, material, hand });
            }
        }
        let mut lights = Vec::new();
        for (i, l) in spec.lights.iter().enumerate() {
            let field = format!("lights[{i}]");
            lights.push(match l {
                LightSpec::Point { position, intensity } => SceneLight::Light(Light::Point(PointLight::new(
                    vec3(&format!("{field}.point.position"), *position)?,
                    vec3(&format!("{field}.point.intensity"), *intensity)?,
                )?)),
                LightSpec::Directional { direction, irradiance } => {
                    SceneLight::Light(Light::Directional(DirectionalLight::new(
                        vec3(&format!("{field}.directional.direction"), *direction)?,
                        vec3(&format!("{field}.directional.irradiance"), *irradiance)?,
                    )?))
                }
                LightSpec::Env { path: p, rotation_deg, scale, lights } => {
                    if *lights == 0 {
                        return Err(StageError::invalid(format!("{field}.env.lights"), "must be at least 1"));
                    }
                    let map = EnvMap::load(&base.join(p))?.with_rotation_deg(*rotation_deg)?.with_scale(*scale)?;
                    SceneLight::Env { map, lights: *lights }
                }
            });
        }
        Ok(Scene {
            path: path.to_path_buf(),
            camera,
            objects,
            lights,
            samples_per_pixel: spec.samples_per_pixel,
            seed: spec.seed,
        })
    }

    /// The objects as stage geometry (BVH, SSS points).
    pub fn geometry(&self) -> Result<StageGeometry> {
        StageGeometry::new(
            self.objects
                .iter()
                .map(|o| StageObject { name: o.name.clone(), mesh: o.mesh.clone(), material: o.material.clone() })
                .collect(),
        )
    }

    /// Every light as a point or directional light (environment maps expanded into their
    /// ground-truth light sets).
    pub fn expanded_lights(&self) -> Vec<Light> {
        let mut out = Vec::new();
        for l in &self.lights {
            match l {
                SceneLight::Light(l) => out.push(*l),
                SceneLight::Env { map, lights } => {
                    out.extend(map.ground_truth_lights(*lights).into_iter().map(Light::Directional))
                }
            }
        }
        out
    }

    /// Renders the scene from its camera with its lights.
    pub fn render(&self) -> Result<Rendered> {
        let geom = self.geometry()?;
        Ok(render(&geom, &self.camera, &self.expanded_lights(), self.samples_per_pixel, self.seed))
    }
}

/// The albedo of the first hit (skin: the texture at the hit UV), no lighting, and the coverage
/// mask, from `camera` with `spp` samples per pixel (the scene's seed).
pub fn render_unlit_albedo(
    scene: &Scene,
    camera: &Camera,
    spp: u32,
) -> Result<(rh_core::RgbImage, rh_core::GrayImage)> {
    let geom = scene.geometry()?;
    let r = render_unlit_albedo_geometry(&geom, camera, spp, scene.seed);
    Ok((r.image, r.mask))
}

/// Largest distance from the origin of any scene vertex, in metres: the light stage images hands
/// about a metre away, and its subsurface sampling spaces points by the mesh's own scale, so a
/// mesh near 10³⁸ m would never finish.
pub const MAX_EXTENT: f32 = 1.0e4;

/// Refuses a mesh with a non-finite vertex or one farther than [`MAX_EXTENT`] from the origin.
fn check_extent(mesh: &TriMesh, field: &str) -> Result<()> {
    match mesh.positions.iter().position(|p| !p.is_finite() || p.abs().max_element() > MAX_EXTENT) {
        Some(i) => Err(StageError::invalid(
            field,
            format!("vertex {i} at {} is not finite or beyond {MAX_EXTENT} m from the origin", mesh.positions[i]),
        )),
        None => Ok(()),
    }
}
