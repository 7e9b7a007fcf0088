//! A small Wavefront OBJ reader for scene meshes.
//!
//! Reads `v x y z`, `vt u v`, `vn x y z` and `f` with any of `i`, `i/t`, `i//n`, `i/t/n`
//! (1-based, negative = relative to the end); polygons are fan-triangulated. Other statements
//! (`o`, `g`, `s`, `usemtl`, `mtllib`, `l`, `p`, comments) are ignored. Corners that reference
//! normals get them (one mesh vertex per distinct position/normal pair, so hard edges stay
//! hard); a mesh without `vn` gets smooth angle-weighted normals. OBJ texture coordinates have
//! v up; they are stored with v down (`v_mesh = 1 − v_obj`) as everywhere in rhands.

use std::collections::HashMap;
use std::path::Path;

use glam::{Vec2, Vec3};
use rh_core::TriMesh;

use crate::{Result, StageError};

/// Reads an OBJ file (see the module doc); every error names the file and the line.
pub fn read_obj(path: &Path) -> Result<TriMesh> {
    let text = std::fs::read_to_string(path).map_err(|e| StageError::io(path, e))?;
    parse_obj(&text, path)
}

/// Parses OBJ text; `path` is only used in messages.
pub fn parse_obj(text: &str, path: &Path) -> Result<TriMesh> {
    let err = |line: usize, what: String| StageError::Obj { path: path.into(), line, what };
    let (mut v, mut vt, mut vn) = (Vec::<Vec3>::new(), Vec::<Vec2>::new(), Vec::<Vec3>::new());
    // Faces as corner triples (position, uv, normal) with resolved 0-based indices.
    let mut faces: Vec<[Corner; 3]> = Vec::new();
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let s = raw.split('#').next().unwrap_or("").trim();
        let mut it = s.split_whitespace();
        let Some(tag) = it.next() else { continue };
        let nums = |it: std::str::SplitWhitespace, n: usize| -> Result<Vec<f32>> {
            let vals: Vec<&str> = it.collect();
            if vals.len() < n {
                return Err(err(line, format!("`{tag}` needs {n} numbers, found {}", vals.len())));
            }
            vals[..n]
                .iter()
                .map(|t| match t.parse::<f32>() {
                    Ok(x) if x.is_finite() => Ok(x),
                    _ => Err(err(line, format!("`{t}` is not a finite number"))),
                })
                .collect()
        };
        match tag {
            "v" => {
                let a = nums(it, 3)?;
                v.push(Vec3::new(a[0], a[1], a[2]));
            }
            "vt" => {
                let a = nums(it, 2)?;
                vt.push(Vec2::new(a[0], 1.0 - a[1]));
            }
            "vn" => {
                let a = nums(it, 3)?;
                let n = Vec3::new(a[0], a[1], a[2]);
                if n.length() < 1e-12 {
                    return Err(err(line, "zero-length normal".into()));
                }
                vn.push(n.normalize());
            }
            "f" => {
                let resolve = |t: &str, len: usize, what: &str| -> Result<usize> {
                    let i: i64 = t.parse().map_err(|_| err(line, format!("`{t}` is not a {what} index")))?;
                    let r = if i > 0 { i - 1 } else { len as i64 + i };
                    if i == 0 || r < 0 || r >= len as i64 {
                        return Err(err(line, format!("{what} index {i} is out of range (1..={len})")));
                    }
                    Ok(r as usize)
                };
                let mut corners = Vec::new();
                for c in it {
                    let mut parts = c.split('/');
                    let p = resolve(parts.next().unwrap_or(""), v.len(), "vertex")?;
                    let t = match parts.next() {
                        Some(t) if !t.is_empty() => Some(resolve(t, vt.len(), "texture")?),
                        _ => None,
                    };
                    let n = match parts.next() {
                        Some(n) if !n.is_empty() => Some(resolve(n, vn.len(), "normal")?),
                        _ => None,
                    };
                    corners.push((p, t, n));
                }
                if corners.len() < 3 {
                    return Err(err(line, format!("a face needs at least 3 corners, found {}", corners.len())));
                }
                for k in 1..corners.len() - 1 {
                    faces.push([corners[0], corners[k], corners[k + 1]]);
                }
            }
            _ => {}
        }
    }
    if faces.is_empty() {
        return Err(StageError::file(path, "no faces (`f` lines) in the OBJ file"));
    }
    build(&v, &vt, &vn, &faces, path)
}

type Corner = (usize, Option<usize>, Option<usize>);

fn build(v: &[Vec3], vt: &[Vec2], vn: &[Vec3], faces: &[[Corner; 3]], path: &Path) -> Result<TriMesh> {
    let mut mesh = TriMesh::default();
    let mut vertex_of: HashMap<(usize, Option<usize>), u32> = HashMap::new();
    let any_normals = faces.iter().flatten().any(|c| c.2.is_some());
    let any_uvs = faces.iter().flatten().any(|c| c.1.is_some());
    if any_uvs {
        mesh.uvs = vt.to_vec();
        mesh.uvs.push(Vec2::ZERO); // for corners without a `vt`
    }
    for f in faces {
        let mut tri = [0u32; 3];
        let mut uvt = [0u32; 3];
        for (k, &(p, t, n)) in f.iter().enumerate() {
            let key = (p, if any_normals { n } else { None });
            tri[k] = *vertex_of.entry(key).or_insert_with(|| {
                mesh.positions.push(v[p]);
                mesh.normals.push(n.map(|n| vn[n]).unwrap_or(Vec3::ZERO));
                (mesh.positions.len() - 1) as u32
            });
            uvt[k] = t.unwrap_or(vt.len()) as u32;
        }
        mesh.triangles.push(tri);
        if any_uvs {
            mesh.uv_triangles.push(uvt);
        }
    }
    if !any_normals {
        mesh.recompute_normals();
    } else if mesh.normals.contains(&Vec3::ZERO) {
        // Some corners had normals and some did not: fill the missing ones from the faces.
        let given = mesh.normals.clone();
        mesh.recompute_normals();
        for (n, g) in mesh.normals.iter_mut().zip(given) {
            if g != Vec3::ZERO {
                *n = g;
            }
        }
    }
    mesh.validate().map_err(|e| StageError::file(path, e.to_string()))?;
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_quads_uvs_normals_and_reports_bad_lines() {
        let p = Path::new("quad.obj");
        let text = "# a quad\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\n\
                    f 1/1/1 2/2/1 3/3/1 4/4/1\n";
        let m = parse_obj(text, p).unwrap();
        assert_eq!(m.triangles.len(), 2);
        assert_eq!(m.positions.len(), 4);
        assert_eq!(m.normals[0], Vec3::Z);
        assert_eq!(m.uv_corners(0)[0], Vec2::new(0.0, 1.0));
        assert!((m.area() - 1.0).abs() < 1e-6);
        // Negative indices and no normals: smooth normals are computed.
        let m = parse_obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n", p).unwrap();
        assert!((m.normals[0] - Vec3::Z).length() < 1e-6);
        for (bad, needle) in [
            ("v 0 0\nf 1 1 1\n", ":1:"),
            ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n", "out of range"),
            ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", "at least 3"),
            ("v 0 0 x\n", "not a finite number"),
            ("v 0 0 0\n", "no faces"),
            ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/a 2 3\n", "texture index"),
        ] {
            let e = parse_obj(bad, p).unwrap_err().to_string();
            assert!(e.contains("quad.obj") && e.contains(needle), "{bad:?}: {e}");
        }
    }
}
