//! Qualitative figure grids (PNG) like the paper's Figures 1–9: tiles of tone-mapped images in
//! rows, with a thin dark border, an optional dot marking a projected point light, and an
//! environment map's thumbnail at the start of a row.

use glam::{Vec2, Vec3};
use rh_core::{RgbImage, tonemap};
use rh_light::EnvMap;

/// Gap between tiles, in pixels.
pub const GAP: u32 = 4;
/// Colour of the gaps (display values).
const GAP_COLOUR: Vec3 = Vec3::splat(0.12);

/// Tone-mapped (display-ready, [0, 1]) tiles laid out row by row; rows may differ in length
/// (missing tiles are left dark). Tiles are drawn at their own size from the top-left of their
/// cell; cells are as wide as the widest tile of their column and as tall as the tallest of their
/// row.
pub fn compose(rows: &[Vec<RgbImage>]) -> RgbImage {
    let cols = rows.iter().map(|r| r.len()).max().unwrap_or(0);
    let col_w: Vec<u32> =
        (0..cols).map(|c| rows.iter().filter_map(|r| r.get(c)).map(|t| t.width).max().unwrap_or(0)).collect();
    let row_h: Vec<u32> = rows.iter().map(|r| r.iter().map(|t| t.height).max().unwrap_or(0)).collect();
    let width = col_w.iter().sum::<u32>() + GAP * (cols as u32 + 1);
    let height = row_h.iter().sum::<u32>() + GAP * (rows.len() as u32 + 1);
    let mut out = RgbImage::filled(width, height, GAP_COLOUR);
    let mut y0 = GAP;
    for (r, row) in rows.iter().enumerate() {
        let mut x0 = GAP;
        for (c, tile) in row.iter().enumerate() {
            for y in 0..tile.height {
                for x in 0..tile.width {
                    out.set(x0 + x, y0 + y, tile.get(x, y));
                }
            }
            x0 += col_w[c] + GAP;
        }
        y0 += row_h[r] + GAP;
    }
    out
}

/// Draws a dot (yellow disc with a black ring) of radius `r` pixels at `p` on a display image;
/// points off the image are skipped.
pub fn dot(img: &mut RgbImage, p: Vec2, r: f32) {
    let ring = r + 1.5;
    let (x0, x1) = ((p.x - ring).floor().max(0.0) as u32, (p.x + ring).ceil().min(img.width as f32) as u32);
    let (y0, y1) = ((p.y - ring).floor().max(0.0) as u32, (p.y + ring).ceil().min(img.height as f32) as u32);
    for y in y0..y1 {
        for x in x0..x1 {
            let d = (Vec2::new(x as f32 + 0.5, y as f32 + 0.5) - p).length();
            if d <= r {
                img.set(x, y, Vec3::new(1.0, 0.85, 0.1));
            } else if d <= ring {
                img.set(x, y, Vec3::ZERO);
            }
        }
    }
}

/// A display thumbnail of an environment map, `2h × h`, tone-mapped at `exposure` (box-filtered).
pub fn env_thumbnail(map: &EnvMap, h: u32, exposure: f32) -> RgbImage {
    let src = map.image();
    let (w, hh) = (2 * h, h);
    let mut out = RgbImage::new(w, hh);
    for y in 0..hh {
        for x in 0..w {
            let (sx0, sx1) = (x * src.width / w, ((x + 1) * src.width / w).max(x * src.width / w + 1));
            let (sy0, sy1) = (y * src.height / hh, ((y + 1) * src.height / hh).max(y * src.height / hh + 1));
            let mut acc = Vec3::ZERO;
            for sy in sy0..sy1.min(src.height) {
                for sx in sx0..sx1.min(src.width) {
                    acc += src.get(sx, sy);
                }
            }
            let n = ((sx1.min(src.width) - sx0) * (sy1.min(src.height) - sy0)).max(1) as f32;
            out.set(x, y, acc / n * map.scale());
        }
    }
    tonemap::tonemap(&out, exposure)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compose_places_tiles_and_dots_mark_points() {
        let a = RgbImage::filled(3, 2, Vec3::ONE);
        let b = RgbImage::filled(2, 4, Vec3::splat(0.5));
        let g = compose(&[vec![a.clone(), b.clone()], vec![b.clone()]]);
        assert_eq!((g.width, g.height), (GAP * 3 + 3 + 2, GAP * 3 + 4 + 4));
        assert_eq!(g.get(GAP, GAP), Vec3::ONE);
        assert_eq!(g.get(GAP * 2 + 3, GAP), Vec3::splat(0.5));
        assert_eq!(g.get(GAP, GAP * 2 + 4), Vec3::splat(0.5));
        assert_eq!(g.get(0, 0), GAP_COLOUR);
        let mut img = RgbImage::new(16, 16);
        dot(&mut img, Vec2::new(8.0, 8.0), 2.0);
        assert_eq!(img.get(8, 8), Vec3::new(1.0, 0.85, 0.1));
        assert_eq!(img.get(0, 0), Vec3::ZERO);
        dot(&mut img, Vec2::new(-50.0, 3.0), 2.0); // off the image: nothing, no panic
        let uniform = EnvMap::constant(Vec3::splat(0.25), 64, 32).unwrap();
        let t = env_thumbnail(&uniform, 8, 1.0);
        assert_eq!((t.width, t.height), (16, 8));
        assert!((t.get(3, 3) - tonemap::tonemap_pixel(Vec3::splat(0.25), 1.0)).abs().max_element() < 1e-6);
    }
}
