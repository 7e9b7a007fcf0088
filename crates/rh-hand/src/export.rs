//! Writers of posed meshes: Wavefront OBJ, PLY (ASCII) and binary glTF (GLB). Every writer
//! encodes in memory and writes atomically (`rh_core::io::write_atomic`).
//!
//! - **OBJ**: `v`, `vt`, `vn`, `f v/vt/vn` with face-varying UV indices. OBJ's texture v points
//!   up, ours down, so `vt` holds `(u, 1 − v)`.
//! - **PLY** (ASCII 1.0): per-vertex `x y z nx ny nz`; per face a `vertex_indices` list and a
//!   `texcoord` list of six floats `u0 v0 u1 v1 u2 v2` (MeshLab's per-face convention, v as
//!   stored in the mesh: down).
//! - **GLB**: POSITION, NORMAL, TEXCOORD_0 (glTF's v also points down) and u32 indices; glTF
//!   attributes are per vertex, so vertices are duplicated where the atlas has seams (one
//!   output vertex per distinct (position, uv) pair).
//!
//! The topology written depends only on the mesh's triangles, so every pose of a model gives
//! the same file structure.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;

use glam::{Vec2, Vec3};
use rh_core::TriMesh;

use crate::error::{HandError, Result};

fn has_uvs(m: &TriMesh) -> bool {
    !m.uv_triangles.is_empty() && m.uv_triangles.len() == m.triangles.len()
}

/// OBJ text of a mesh.
pub fn obj_string(m: &TriMesh) -> String {
    let mut s = String::with_capacity(m.positions.len() * 80);
    s.push_str("# rhands posed hand\n");
    for p in &m.positions {
        let _ = writeln!(s, "v {} {} {}", p.x, p.y, p.z);
    }
    for uv in &m.uvs {
        let _ = writeln!(s, "vt {} {}", uv.x, 1.0 - uv.y);
    }
    for n in &m.normals {
        let _ = writeln!(s, "vn {} {} {}", n.x, n.y, n.z);
    }
    let uv = has_uvs(m);
    for (i, t) in m.triangles.iter().enumerate() {
        s.push('f');
        for (k, &tv) in t.iter().enumerate() {
            let v = tv + 1;
            if uv {
                let _ = write!(s, " {v}/{}/{v}", m.uv_triangles[i][k] + 1);
            } else {
                let _ = write!(s, " {v}//{v}");
            }
        }
        s.push('\n');
    }
    s
}

/// ASCII PLY text of a mesh.
pub fn ply_string(m: &TriMesh) -> String {
    let uv = has_uvs(m);
    let mut s = String::with_capacity(m.positions.len() * 80);
    s.push_str("ply\nformat ascii 1.0\ncomment rhands posed hand; texcoord per face: u0 v0 u1 v1 u2 v2, v down\n");
    let _ = writeln!(s, "element vertex {}", m.positions.len());
    s.push_str("property float x\nproperty float y\nproperty float z\n");
    s.push_str("property float nx\nproperty float ny\nproperty float nz\n");
    let _ = writeln!(s, "element face {}", m.triangles.len());
    s.push_str("property list uchar int vertex_indices\n");
    if uv {
        s.push_str("property list uchar float texcoord\n");
    }
    s.push_str("end_header\n");
    for (i, p) in m.positions.iter().enumerate() {
        let n = m.normals.get(i).copied().unwrap_or(Vec3::Z);
        let _ = writeln!(s, "{} {} {} {} {} {}", p.x, p.y, p.z, n.x, n.y, n.z);
    }
    for (i, t) in m.triangles.iter().enumerate() {
        let _ = write!(s, "3 {} {} {}", t[0], t[1], t[2]);
        if uv {
            let c = m.uv_corners(i);
            let _ = write!(s, " 6 {} {} {} {} {} {}", c[0].x, c[0].y, c[1].x, c[1].y, c[2].x, c[2].y);
        }
        s.push('\n');
    }
    s
}

/// Per-vertex arrays for glTF: one vertex per distinct (position index, uv index) pair.
pub struct SplitMesh {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub uvs: Vec<Vec2>,
    pub indices: Vec<u32>,
}

/// Duplicates vertices at UV seams.
pub fn split_at_seams(m: &TriMesh) -> SplitMesh {
    let uv = has_uvs(m);
    let mut map: HashMap<(u32, u32), u32> = HashMap::new();
    let mut out = SplitMesh { positions: Vec::new(), normals: Vec::new(), uvs: Vec::new(), indices: Vec::new() };
    for (i, t) in m.triangles.iter().enumerate() {
        for (k, &v) in t.iter().enumerate() {
            let u = if uv { m.uv_triangles[i][k] } else { u32::MAX };
            let idx = *map.entry((v, u)).or_insert_with(|| {
                out.positions.push(m.positions[v as usize]);
                out.normals.push(m.normals.get(v as usize).copied().unwrap_or(Vec3::Z));
                out.uvs.push(if uv { m.uvs[u as usize] } else { Vec2::ZERO });
                (out.positions.len() - 1) as u32
            });
            out.indices.push(idx);
        }
    }
    out
}

/// GLB bytes of a mesh (one mesh, one node, no material).
pub fn glb_bytes(m: &TriMesh) -> Result<Vec<u8>> {
    let s = split_at_seams(m);
    let n = s.positions.len();
    let mut bin: Vec<u8> = Vec::with_capacity(n * 32 + s.indices.len() * 4);
    let push_vec3 =
        |bin: &mut Vec<u8>, v: &[Vec3]| v.iter().flat_map(|p| p.to_array()).for_each(|f| bin.extend(f.to_le_bytes()));
    push_vec3(&mut bin, &s.positions);
    let nrm_off = bin.len();
    push_vec3(&mut bin, &s.normals);
    let uv_off = bin.len();
    s.uvs.iter().flat_map(|p| p.to_array()).for_each(|f| bin.extend(f.to_le_bytes()));
    let idx_off = bin.len();
    s.indices.iter().for_each(|i| bin.extend(i.to_le_bytes()));
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let (mut lo, mut hi) = (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN));
    for p in &s.positions {
        lo = lo.min(*p);
        hi = hi.max(*p);
    }
    if n == 0 {
        return Err(HandError::invalid("mesh", "no vertices to write"));
    }
    let json = serde_json::json!({
        "asset": {"version": "2.0", "generator": "rhands"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "hand"}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2}, "indices": 3, "mode": 4}]}],
        "buffers": [{"byteLength": bin.len()}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": nrm_off, "target": 34962},
            {"buffer": 0, "byteOffset": nrm_off, "byteLength": uv_off - nrm_off, "target": 34962},
            {"buffer": 0, "byteOffset": uv_off, "byteLength": idx_off - uv_off, "target": 34962},
            {"buffer": 0, "byteOffset": idx_off, "byteLength": s.indices.len() * 4, "target": 34963}
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": n, "type": "VEC3", "min": lo.to_array(), "max": hi.to_array()},
            {"bufferView": 1, "componentType": 5126, "count": n, "type": "VEC3"},
            {"bufferView": 2, "componentType": 5126, "count": n, "type": "VEC2"},
            {"bufferView": 3, "componentType": 5125, "count": s.indices.len(), "type": "SCALAR"}
        ]
    });
    let mut j = serde_json::to_vec(&json).map_err(|e| HandError::invalid("glb json", e.to_string()))?;
    while !j.len().is_multiple_of(4) {
        j.push(b' ');
    }
    let total = 12 + 8 + j.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend(b"glTF");
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((j.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(&j);
    out.extend((bin.len() as u32).to_le_bytes());
    out.extend(b"BIN\0");
    out.extend(&bin);
    Ok(out)
}

/// Writes an OBJ file.
pub fn write_obj(path: &Path, m: &TriMesh) -> Result<()> {
    Ok(rh_core::io::write_atomic(path, obj_string(m).as_bytes())?)
}

/// Writes an ASCII PLY file.
pub fn write_ply(path: &Path, m: &TriMesh) -> Result<()> {
    Ok(rh_core::io::write_atomic(path, ply_string(m).as_bytes())?)
}

/// Writes a GLB file.
pub fn write_glb(path: &Path, m: &TriMesh) -> Result<()> {
    Ok(rh_core::io::write_atomic(path, &glb_bytes(m)?)?)
}

/// Writes by extension: `.obj`, `.ply` or `.glb`.
pub fn write_mesh(path: &Path, m: &TriMesh) -> Result<()> {
    match path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
        Some("obj") => write_obj(path, m),
        Some("ply") => write_ply(path, m),
        Some("glb") => write_glb(path, m),
        _ => Err(HandError::Unknown {
            kind: "mesh format of".into(),
            name: path.display().to_string(),
            expected: ".obj, .ply, .glb".into(),
        }),
    }
}
