//! Import of skinned glTF 2.0 hands (WebXR "generic-hand" naming) into our rig and pose space.
//!
//! Steps: read the first skinned mesh (positions, UVs, JOINTS_0/WEIGHTS_0, indices) and the
//! skin's inverse bind matrices; joint rest positions are `IBM⁻¹ · 0` in mesh space. Joints are
//! matched **by WebXR name** (the skeleton is flat and the two files list joints in different
//! orders), chains are rebuilt from the names, and every rest frame is recomputed from joint
//! positions (local +y towards the child joint, +z volar) so flexion axes match the procedural
//! hand. The mesh is moved into the canonical frame (wrist at the origin, middle MCP on +y, palm
//! +z); the palm side is the side the fingers curl towards in the bind pose. A left-hand file
//! is mirrored into the internal right-hand representation. Vertices duplicated at UV seams are
//! merged by position so the mesh is closed; UVs stay face-varying. Any malformed input gives a
//! [`HandError`] naming the file and the field, never a panic.

use std::collections::HashMap;
use std::path::Path;

use glam::{Affine3A, Mat3, Mat4, Vec2, Vec3};
use rh_core::TriMesh;

use crate::error::{HandError, Result};
use crate::pose::{PINKY_ARCH, RING_ARCH, THUMB_BASE, WRIST_DEVIATION, WRIST_FLEXION, finger_base};
use crate::procedural::arch_axis;
use crate::rig::{Dof, Joint, JointRole, Rig, frame_from, thumb_cmc_dofs};
use crate::skin_maps::{SKIN_MAP_SIZE, SkinMaps, generate};
use crate::skinning::SkinWeights;
use crate::subject::SubjectParams;

/// The 25 WebXR joint names in our rig order.
pub const WEBXR_JOINTS: [&str; 25] = [
    "wrist",
    "thumb-metacarpal",
    "thumb-phalanx-proximal",
    "thumb-phalanx-distal",
    "thumb-tip",
    "index-finger-metacarpal",
    "index-finger-phalanx-proximal",
    "index-finger-phalanx-intermediate",
    "index-finger-phalanx-distal",
    "index-finger-tip",
    "middle-finger-metacarpal",
    "middle-finger-phalanx-proximal",
    "middle-finger-phalanx-intermediate",
    "middle-finger-phalanx-distal",
    "middle-finger-tip",
    "ring-finger-metacarpal",
    "ring-finger-phalanx-proximal",
    "ring-finger-phalanx-intermediate",
    "ring-finger-phalanx-distal",
    "ring-finger-tip",
    "pinky-finger-metacarpal",
    "pinky-finger-phalanx-proximal",
    "pinky-finger-phalanx-intermediate",
    "pinky-finger-phalanx-distal",
    "pinky-finger-tip",
];

/// Largest vertex coordinate a hand file may hold, in its own units (a hand in metres is about
/// 0.2; in millimetres 200): beyond it the file is refused rather than skinned and sampled.
pub const MAX_COORDINATE: f32 = 1.0e4;

/// Raw skinned mesh as stored in the file (mesh space), before merging and canonicalisation.
#[derive(Clone, Debug)]
pub struct RawSkinnedMesh {
    pub positions: Vec<Vec3>,
    pub uvs: Vec<Vec2>,
    pub triangles: Vec<[u32; 3]>,
    /// Per vertex: four (index into `joint_names`, weight).
    pub joints: Vec<[u16; 4]>,
    pub weights: Vec<[f32; 4]>,
    pub joint_names: Vec<String>,
    /// Joint bind positions in mesh space (`IBM⁻¹ · 0`).
    pub joint_positions: Vec<Vec3>,
}

fn fmt_err(path: &Path, field: &str, what: impl std::fmt::Display) -> HandError {
    HandError::format(path, field, what.to_string())
}

/// What an attribute's accessor must be: its element type and the component types that gltf's
/// readers accept for it (they panic on any other).
struct AccessorSpec {
    dimensions: gltf::accessor::Dimensions,
    data_types: &'static [gltf::accessor::DataType],
}

fn spec(field: &str) -> AccessorSpec {
    use gltf::accessor::{DataType as D, Dimensions as N};
    let (dimensions, data_types): (N, &'static [D]) = match field {
        "POSITION" => (N::Vec3, &[D::F32]),
        "TEXCOORD_0" => (N::Vec2, &[D::U8, D::U16, D::F32]),
        "JOINTS_0" => (N::Vec4, &[D::U8, D::U16]),
        "WEIGHTS_0" => (N::Vec4, &[D::U8, D::U16, D::F32]),
        "indices" => (N::Scalar, &[D::U8, D::U16, D::U32]),
        _ => (N::Mat4, &[D::F32]),
    };
    AccessorSpec { dimensions, data_types }
}

/// Checks an accessor against what its reader assumes (the gltf crate trusts the file here and
/// panics otherwise): the element and component type of its attribute, at least one element, a
/// stride no smaller than an element, and every element inside its view and the view inside its
/// buffer, with no arithmetic overflow.
fn check_accessor(path: &Path, acc: &gltf::Accessor, buffers: &[gltf::buffer::Data], field: &str) -> Result<()> {
    let want = spec(field);
    if acc.dimensions() != want.dimensions || !want.data_types.contains(&acc.data_type()) {
        return Err(fmt_err(
            path,
            field,
            format!(
                "{:?} of {:?}, expected {:?} of one of {:?}",
                acc.dimensions(),
                acc.data_type(),
                want.dimensions,
                want.data_types
            ),
        ));
    }
    if acc.sparse().is_some() {
        return Err(fmt_err(path, field, "sparse accessors are not supported"));
    }
    let view = acc.view().ok_or_else(|| fmt_err(path, field, "sparse or view-less accessors are not supported"))?;
    let buf = buffers.get(view.buffer().index()).ok_or_else(|| fmt_err(path, field, "buffer missing"))?;
    let overflow = || fmt_err(path, field, "offsets overflow");
    let view_end = view.offset().checked_add(view.length()).ok_or_else(overflow)?;
    if view_end > buf.len() {
        return Err(fmt_err(
            path,
            field,
            format!("buffer view ends at {view_end} past the buffer's {} bytes", buf.len()),
        ));
    }
    let elem = acc.size();
    let stride = view.stride().unwrap_or(elem);
    if stride < elem {
        return Err(fmt_err(path, field, format!("byteStride {stride} is smaller than an element ({elem} bytes)")));
    }
    if acc.count() == 0 {
        return Err(fmt_err(path, field, "no elements"));
    }
    let need = stride
        .checked_mul(acc.count() - 1)
        .and_then(|n| n.checked_add(acc.offset()))
        .and_then(|n| n.checked_add(elem))
        .ok_or_else(overflow)?;
    if need > view.length() {
        return Err(fmt_err(path, field, format!("accessor needs {need} bytes, view has {}", view.length())));
    }
    Ok(())
}

/// Reads the first skinned mesh of a glTF/GLB file.
pub fn read_skinned_mesh(path: &Path) -> Result<RawSkinnedMesh> {
    let bytes = std::fs::read(path).map_err(|e| HandError::io(path, e))?;
    let is_gltf_text = path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("gltf"));
    let imported = if is_gltf_text { gltf::import(path) } else { gltf::import_slice(&bytes) };
    let (doc, buffers, _images) = imported.map_err(|e| fmt_err(path, "glTF", e))?;
    // Every accessor is checked against what gltf's readers assume before they run
    // (`check_accessor`), so reading cannot panic; the mutation tests hold it to that.
    read_document(path, &doc, &buffers)
}

fn read_document(path: &Path, doc: &gltf::Document, buffers: &[gltf::buffer::Data]) -> Result<RawSkinnedMesh> {
    let node = doc
        .nodes()
        .find(|n| n.mesh().is_some() && n.skin().is_some())
        .ok_or_else(|| fmt_err(path, "nodes", "no node with both a mesh and a skin"))?;
    let (Some(mesh), Some(skin)) = (node.mesh(), node.skin()) else {
        return Err(fmt_err(path, "nodes", "no skinned mesh"));
    };
    let prim = mesh.primitives().next().ok_or_else(|| fmt_err(path, "meshes[0].primitives", "empty"))?;
    if prim.mode() != gltf::mesh::Mode::Triangles {
        return Err(fmt_err(path, "primitive.mode", "only triangle lists are supported"));
    }
    for (sem, name) in [
        (gltf::Semantic::Positions, "POSITION"),
        (gltf::Semantic::TexCoords(0), "TEXCOORD_0"),
        (gltf::Semantic::Joints(0), "JOINTS_0"),
        (gltf::Semantic::Weights(0), "WEIGHTS_0"),
    ] {
        let acc = prim.get(&sem).ok_or_else(|| fmt_err(path, name, "attribute missing"))?;
        check_accessor(path, &acc, buffers, name)?;
    }
    if let Some(acc) = prim.indices() {
        check_accessor(path, &acc, buffers, "indices")?;
    }
    let ibm_acc = skin.inverse_bind_matrices().ok_or_else(|| fmt_err(path, "skin.inverseBindMatrices", "missing"))?;
    check_accessor(path, &ibm_acc, buffers, "skin.inverseBindMatrices")?;

    let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
    let positions: Vec<Vec3> =
        reader.read_positions().ok_or_else(|| fmt_err(path, "POSITION", "unreadable"))?.map(Vec3::from_array).collect();
    let n = positions.len();
    let uvs: Vec<Vec2> = reader
        .read_tex_coords(0)
        .ok_or_else(|| fmt_err(path, "TEXCOORD_0", "unreadable"))?
        .into_f32()
        .map(Vec2::from_array)
        .collect();
    let joints: Vec<[u16; 4]> =
        reader.read_joints(0).ok_or_else(|| fmt_err(path, "JOINTS_0", "unreadable"))?.into_u16().collect();
    let weights: Vec<[f32; 4]> =
        reader.read_weights(0).ok_or_else(|| fmt_err(path, "WEIGHTS_0", "unreadable"))?.into_f32().collect();
    for (name, len) in [("TEXCOORD_0", uvs.len()), ("JOINTS_0", joints.len()), ("WEIGHTS_0", weights.len())] {
        if len != n {
            return Err(fmt_err(path, name, format!("{len} values for {n} positions")));
        }
    }
    let indices: Vec<u32> = match reader.read_indices() {
        Some(i) => i.into_u32().collect(),
        None => (0..n as u32).collect(),
    };
    if !indices.len().is_multiple_of(3) {
        return Err(fmt_err(path, "indices", format!("{} is not a multiple of 3", indices.len())));
    }
    if let Some(&bad) = indices.iter().find(|&&i| i as usize >= n) {
        return Err(fmt_err(path, "indices", format!("index {bad} past {n} vertices")));
    }
    let triangles: Vec<[u32; 3]> = indices.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    check_uvs(path, &uvs, &triangles)?;
    let joint_names: Vec<String> =
        skin.joints().map(|j| j.name().map(str::to_string).unwrap_or_else(|| format!("node{}", j.index()))).collect();
    let ibms: Vec<Mat4> =
        reader_ibm(&skin, buffers).ok_or_else(|| fmt_err(path, "skin.inverseBindMatrices", "unreadable"))?;
    if ibms.len() != joint_names.len() {
        return Err(fmt_err(
            path,
            "skin.inverseBindMatrices",
            format!("{} for {} joints", ibms.len(), joint_names.len()),
        ));
    }
    let mut joint_positions = Vec::with_capacity(ibms.len());
    for (k, m) in ibms.iter().enumerate() {
        if !m.is_finite() || m.determinant().abs() < 1e-12 {
            return Err(fmt_err(path, &format!("skin.inverseBindMatrices[{k}]"), "singular or not finite"));
        }
        joint_positions.push(m.inverse().w_axis.truncate());
    }
    for (v, j) in joints.iter().enumerate() {
        if j.iter().any(|&k| k as usize >= joint_names.len()) {
            return Err(fmt_err(path, &format!("JOINTS_0[{v}]"), "joint index past the skin's joints"));
        }
    }
    if let Some(v) = positions.iter().position(|p| !p.is_finite() || p.abs().max_element() > MAX_COORDINATE) {
        return Err(fmt_err(path, &format!("POSITION[{v}]"), format!("not finite or beyond ±{MAX_COORDINATE}")));
    }
    Ok(RawSkinnedMesh { positions, uvs, triangles, joints, weights, joint_names, joint_positions })
}

/// How many times the triangles' UV bounding boxes may cover the atlas, summed: a hand's atlas is
/// covered about once; corrupt coordinates make triangles span the whole atlas, and painting the
/// skin maps over them would take hours.
pub const MAX_UV_COVERAGE: f32 = 16.0;

/// Texture coordinates must be finite and inside the atlas (with a small margin), and the
/// triangles must not cover it more than [`MAX_UV_COVERAGE`] times.
fn check_uvs(path: &Path, uvs: &[Vec2], triangles: &[[u32; 3]]) -> Result<()> {
    let inside = |u: &Vec2| u.is_finite() && u.min_element() >= -0.01 && u.max_element() <= 1.01;
    if let Some(v) = uvs.iter().position(|u| !inside(u)) {
        return Err(fmt_err(path, &format!("TEXCOORD_0[{v}]"), format!("{} is not in the atlas [0, 1]²", uvs[v])));
    }
    let coverage: f32 = triangles
        .iter()
        .map(|t| {
            let c = t.map(|i| uvs[i as usize]);
            let (lo, hi) = (c[0].min(c[1]).min(c[2]), c[0].max(c[1]).max(c[2]));
            (hi - lo).x * (hi - lo).y
        })
        .sum();
    if coverage > MAX_UV_COVERAGE {
        return Err(fmt_err(
            path,
            "TEXCOORD_0",
            format!("the triangles' UV boxes cover the atlas {coverage:.0} times (corrupt texture coordinates)"),
        ));
    }
    Ok(())
}

fn reader_ibm(skin: &gltf::Skin, buffers: &[gltf::buffer::Data]) -> Option<Vec<Mat4>> {
    let r = skin.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
    Some(r.read_inverse_bind_matrices()?.map(|m| Mat4::from_cols_array_2d(&m)).collect())
}

/// Merges vertices at identical positions (to 1e-6 m); returns the merged positions and the
/// old → new index map.
fn merge_by_position(positions: &[Vec3]) -> (Vec<Vec3>, Vec<u32>) {
    let mut map: HashMap<[i64; 3], u32> = HashMap::new();
    let mut out = Vec::new();
    let remap = positions
        .iter()
        .map(|p| {
            let key = [p.x, p.y, p.z].map(|c| (c as f64 * 1e6).round() as i64);
            *map.entry(key).or_insert_with(|| {
                out.push(*p);
                (out.len() - 1) as u32
            })
        })
        .collect();
    (out, remap)
}

/// Everything a glTF hand gives a [`crate::HandModel`]: its name and right-handed parts (rig, bind
/// mesh and weights in the canonical right-hand frame, a left-hand file mirrored) and skin maps.
pub(crate) struct GltfHand {
    pub name: String,
    pub rig: Rig,
    pub mesh: TriMesh,
    pub weights: SkinWeights,
    pub skin: SkinMaps,
}

/// Loads a glTF hand into right-handed parts (a file of the other side is mirrored).
pub(crate) fn load_gltf(path: &Path) -> Result<GltfHand> {
    let raw = read_skinned_mesh(path)?;
    // Our joint index of every file joint, by name.
    let mut ours = vec![usize::MAX; raw.joint_names.len()];
    let mut pos = [Vec3::ZERO; 25];
    for (k, want) in WEBXR_JOINTS.iter().enumerate() {
        let f = raw
            .joint_names
            .iter()
            .position(|n| n == want)
            .ok_or_else(|| fmt_err(path, "skin.joints", format!("no joint named {want:?}")))?;
        ours[f] = k;
        pos[k] = raw.joint_positions[f];
    }
    // Canonical frame: wrist at the origin, middle MCP on +y, palm +z.
    let wrist = pos[0];
    let y = (pos[11] - wrist).try_normalize().ok_or_else(|| fmt_err(path, "skin", "degenerate joints"))?;
    let lateral = pos[6] - pos[21];
    let lateral = (lateral - y * lateral.dot(y)).try_normalize().ok_or_else(|| fmt_err(path, "skin", "degenerate"))?;
    let c = lateral.cross(y);
    // Fingers curl towards the palm in the bind pose.
    let curl: f32 = [6usize, 11, 16, 21].iter().map(|&m| (pos[m + 3] - pos[m]).dot(c)).sum();
    let palm = if curl >= 0.0 { c } else { -c };
    let x_axis = y.cross(palm);
    let file_is_right = lateral.dot(x_axis) > 0.0;
    let to_canon =
        Affine3A::from_mat3(Mat3::from_cols(x_axis, y, palm).transpose()) * Affine3A::from_translation(-wrist);
    let mirror_x = |v: Vec3| if file_is_right { v } else { Vec3::new(-v.x, v.y, v.z) };
    let canon = |p: Vec3| mirror_x(to_canon.transform_point3(p));
    let jp: Vec<Vec3> = pos.iter().map(|&p| canon(p)).collect();
    // Mesh: canonical right-hand coordinates, merged at seams, face-varying UVs kept.
    let (merged, remap) = merge_by_position(&raw.positions);
    let mut mesh = TriMesh {
        positions: merged.iter().map(|&p| canon(p)).collect(),
        normals: Vec::new(),
        triangles: raw.triangles.iter().map(|t| t.map(|v| remap[v as usize])).collect(),
        uvs: raw.uvs.iter().map(|uv| uv.clamp(Vec2::ZERO, Vec2::ONE)).collect(),
        uv_triangles: raw.triangles.clone(),
    };
    if !file_is_right {
        // Positions were mirrored by `canon`; flip the winding so normals point out again.
        mesh.triangles.iter_mut().for_each(|t| t.swap(1, 2));
        mesh.uv_triangles.iter_mut().for_each(|t| t.swap(1, 2));
    }
    mesh.recompute_normals();
    let mut weights = SkinWeights::default();
    let mut first_of = vec![usize::MAX; merged.len()];
    for (v, &m) in remap.iter().enumerate() {
        if first_of[m as usize] == usize::MAX {
            first_of[m as usize] = v;
        }
    }
    for &v in &first_of {
        let pairs = (0..4).map(|k| (ours[raw.joints[v][k] as usize] as u16, raw.weights[v][k]));
        weights.push_normalized(pairs.filter(|(j, _)| *j != u16::MAX), 0);
    }
    let rig = gltf_rig(&jp).map_err(|e| match e {
        HandError::Invalid { field, what } => HandError::format(path, field, what),
        other => other,
    })?;
    let subject = SubjectParams::default_subject();
    let skin = generate(&mesh, &weights, &rig, subject.skin_tone, subject.seed, SKIN_MAP_SIZE);
    let name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "gltf".into());
    Ok(GltfHand { name, rig, mesh, weights, skin })
}

/// Builds our rig from the 25 canonical (right-hand) WebXR joint positions.
fn gltf_rig(p: &[Vec3]) -> Result<Rig> {
    let frame = |o: Vec3, child: Vec3, volar: Vec3, name: &str| {
        frame_from(o, child - o, volar).ok_or_else(|| HandError::invalid(format!("joint {name}"), "degenerate frame"))
    };
    let dof = |theta, axis| Dof { theta, axis };
    let mut joints = Vec::with_capacity(25);
    joints.push(Joint {
        name: WEBXR_JOINTS[0].into(),
        role: JointRole::Root,
        parent: None,
        rest: Affine3A::from_translation(p[0]),
        dofs: vec![dof(WRIST_DEVIATION, Vec3::NEG_Z), dof(WRIST_FLEXION, Vec3::X)],
    });
    let thumb_volar = crate::subject::THUMB_VOLAR;
    for d in 0..5usize {
        let first = if d == 0 { 1 } else { 5 * d };
        let chain: Vec<usize> = (first..first + if d == 0 { 4 } else { 5 }).collect();
        let volar = if d == 0 { thumb_volar } else { Vec3::Z };
        for (k, &j) in chain.iter().enumerate() {
            let is_tip = k + 1 == chain.len();
            let child = if is_tip { p[j] + (p[j] - p[chain[k - 1]]) } else { p[chain[k + 1]] };
            let rest = frame(p[j], child, volar, WEBXR_JOINTS[j])?;
            let parent = Some(if k == 0 { 0 } else { chain[k - 1] });
            // Segment of the digit's articulated joints: thumb CMC/MCP/IP; finger MCP/PIP/DIP.
            let seg = if d == 0 { k } else { k.wrapping_sub(1) };
            let role = if is_tip {
                JointRole::Tip { digit: d as u8 }
            } else if seg < 3 {
                JointRole::Digit { digit: d as u8, segment: seg as u8 }
            } else {
                JointRole::Palm
            };
            let dofs = match (d, seg) {
                _ if is_tip => vec![],
                (0, 0) => thumb_cmc_dofs(&rest, THUMB_BASE, THUMB_BASE + 1, THUMB_BASE + 2),
                (0, 1) => vec![dof(THUMB_BASE + 3, Vec3::X)],
                (0, 2) => vec![dof(THUMB_BASE + 4, Vec3::X)],
                (3, usize::MAX) => vec![dof(RING_ARCH, arch_axis())],
                (4, usize::MAX) => vec![dof(PINKY_ARCH, arch_axis())],
                (_, usize::MAX) => vec![],
                (f, 0) => {
                    let b = finger_base(f - 1);
                    let abd = if f <= 2 { Vec3::NEG_Z } else { Vec3::Z };
                    vec![dof(b, abd), dof(b + 1, Vec3::X)]
                }
                (f, s) => vec![dof(finger_base(f - 1) + 1 + s, Vec3::X)],
            };
            joints.push(Joint { name: WEBXR_JOINTS[j].into(), role, parent, rest, dofs });
        }
    }
    Rig::new(joints)
}
