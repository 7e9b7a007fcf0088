//! Renders a contact sheet of every named pose (palm, back, ulnar and radial views) of a subject
//! to /tmp/rh_look/sheet*.png. `RH_SUBJECT` (default "procedural"), `RH_SIZE` (tile pixels),
//! `RH_POSES` (comma-separated subset). Run: `cargo run -p rh-hand --example hand_sheet`.

use std::path::Path;

use glam::Vec3;
use rh_core::RgbImage;
use rh_hand::preview::{PreviewItem, framing_camera, render_preview};
use rh_hand::*;

fn sheet(tiles: &[RgbImage], cols: usize) -> RgbImage {
    let (w, h) = (tiles[0].width as usize, tiles[0].height as usize);
    let rows = tiles.len().div_ceil(cols);
    let mut out = RgbImage::new((w * cols) as u32, (h * rows) as u32);
    for (k, t) in tiles.iter().enumerate() {
        let (ox, oy) = ((k % cols) * w, (k / cols) * h);
        for y in 0..h {
            for x in 0..w {
                out.set((ox + x) as u32, (oy + y) as u32, t.get(x as u32, y as u32));
            }
        }
    }
    out
}

fn main() {
    let subject = std::env::var("RH_SUBJECT").unwrap_or("procedural".into());
    let m = HandModel::load(&subject, Side::Right).unwrap();
    let b = m.bind_mesh();
    eprintln!(
        "verts {} tris {} bounds {:?} vol {} nonmanifold {}",
        b.positions.len(),
        b.triangles.len(),
        b.bounds(),
        b.signed_volume(),
        b.non_manifold_edges().len()
    );
    let out = Path::new("/tmp/rh_look");
    std::fs::create_dir_all(out).unwrap();
    let views = [
        ("palm", Vec3::NEG_Z, Vec3::Y),
        ("back", Vec3::Z, Vec3::Y),
        ("side", Vec3::new(-1.0, 0.0, -0.4), Vec3::Y),
        ("thumbside", Vec3::new(1.0, -0.3, -0.3), Vec3::Y),
    ];
    let mut tiles = Vec::new();
    let only: Vec<String> =
        std::env::var("RH_POSES").map(|v| v.split(',').map(str::to_string).collect()).unwrap_or_default();
    for name in pose_names().iter().filter(|n| only.is_empty() || only.iter().any(|o| o == *n)) {
        let posed = m.pose(&Pose::named(name).unwrap(), &RootTransform::IDENTITY);
        for (_, dir, up) in views {
            let size: u32 = std::env::var("RH_SIZE").ok().and_then(|v| v.parse().ok()).unwrap_or(200);
            let cam = framing_camera(&[&posed], dir, up, size, size).unwrap();
            tiles.push(render_preview(&[PreviewItem::new(&posed, Some(m.skin()))], &cam));
        }
    }
    let cols: usize = std::env::var("RH_COLS").ok().and_then(|v| v.parse().ok()).unwrap_or(8);
    let n = tiles.len();
    let half = (n / 2).div_ceil(cols) * cols;
    rh_core::io::write_rgb(&out.join("sheet1.png"), &sheet(&tiles[..half.min(n)], cols)).unwrap();
    if half < n {
        rh_core::io::write_rgb(&out.join("sheet2.png"), &sheet(&tiles[half..], cols)).unwrap();
    }
    rh_core::io::write_rgb(&out.join("albedo.png"), &m.skin().albedo).unwrap();
    // Two-hand sequence frames, seen from a camera on +z.
    let l = HandModel::load(&subject, Side::Left).unwrap();
    let mut frames = Vec::new();
    for f in sequence(SequenceKind::Both, 48, 1).iter().step_by(12) {
        let meshes: Vec<_> = f
            .hands
            .iter()
            .map(|h| if h.side == Side::Right { m.pose(&h.pose, &h.root) } else { l.pose(&h.pose, &h.root) })
            .collect();
        for dir in [Vec3::NEG_Z, Vec3::new(-1.0, 0.0, -0.2)] {
            let cam = framing_camera(&[&meshes[0], &meshes[1]], dir, Vec3::Y, 250, 250).unwrap();
            let items: Vec<PreviewItem> = meshes.iter().map(|x| PreviewItem::new(x, Some(m.skin()))).collect();
            frames.push(render_preview(&items, &cam));
        }
    }
    rh_core::io::write_rgb(&out.join("both.png"), &sheet(&frames, 4)).unwrap();
}
