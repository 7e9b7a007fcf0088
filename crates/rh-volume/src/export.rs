//! PLY export of the primitive boxes for a mesh viewer: 8 corners and 6 quads per box, corners
//! coloured by hand (hand 0 orange, hand 1 blue, others grey) and shaded along the local normal
//! (darker at the inner face), ASCII, written atomically.

use std::fmt::Write as _;
use std::path::Path;

use crate::{PrimitiveGrid, Result};

/// The PLY text of the grid's boxes.
pub fn boxes_ply(grid: &PrimitiveGrid) -> String {
    let n = grid.len();
    let mut s = String::with_capacity(n * 8 * 40 + n * 6 * 20 + 256);
    // Writing into a String cannot fail.
    let _ = write!(
        s,
        "ply\nformat ascii 1.0\ncomment rhands primitive boxes ({} hands, w {}, S {})\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\n\
         property uchar blue\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        grid.layout.hands,
        grid.layout.w,
        grid.layout.s,
        8 * n,
        6 * n
    );
    for p in &grid.primitives {
        let base = match p.hand {
            0 => [230.0, 140.0, 60.0],
            1 => [70.0, 130.0, 230.0],
            _ => [160.0, 160.0, 160.0],
        };
        for (c, x) in p.corners().into_iter().enumerate() {
            let shade = if c & 4 == 4 { 1.0 } else { 0.6 };
            let _ = writeln!(
                s,
                "{} {} {} {} {} {}",
                x.x,
                x.y,
                x.z,
                (base[0] * shade) as u8,
                (base[1] * shade) as u8,
                (base[2] * shade) as u8
            );
        }
    }
    // Faces, counter-clockwise seen from outside for a right-handed frame.
    const FACES: [[u32; 4]; 6] = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    for k in 0..n as u32 {
        for f in FACES {
            let _ = writeln!(s, "4 {} {} {} {}", 8 * k + f[0], 8 * k + f[1], 8 * k + f[2], 8 * k + f[3]);
        }
    }
    s
}

/// Writes [`boxes_ply`] to `path` (temporary name, then rename).
pub fn write_boxes_ply(grid: &PrimitiveGrid, path: &Path) -> Result<()> {
    rh_core::io::write_atomic(path, boxes_ply(grid).as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::GridConfig;
    use glam::Vec3;
    use rh_core::TriMesh;

    #[test]
    fn ply_has_eight_corners_per_box_on_the_box() {
        let m = TriMesh::uv_sphere(Vec3::ZERO, 0.05, 16, 32);
        let g = PrimitiveGrid::build(&[&m], 4, 4, &GridConfig::default()).unwrap();
        let ply = boxes_ply(&g);
        let body: Vec<&str> = ply.split("end_header\n").nth(1).unwrap().lines().collect();
        assert_eq!(body.len(), 14 * g.len());
        for (k, p) in g.primitives.iter().enumerate() {
            for c in 0..8 {
                let v: Vec<f32> = body[8 * k + c].split(' ').take(3).map(|x| x.parse().unwrap()).collect();
                let y = p.local(Vec3::new(v[0], v[1], v[2]));
                assert!((y.abs() - Vec3::ONE).abs().max_element() < 1e-3, "corner {c} of box {k}: {y}");
            }
        }
        let dir = std::env::temp_dir().join(format!("rh-volume-ply-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        write_boxes_ply(&g, &dir.join("b.ply")).unwrap();
        assert_eq!(std::fs::read_to_string(dir.join("b.ply")).unwrap(), ply);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
