//! Qualitative figure grids (PNG) like the paper's Figures 1–9: tiles of tone-mapped images in
//! rows, with a thin dark border, an optional dot marking a projected point light, an
//! environment map's thumbnail at the start of a row, error maps, and labels drawn into the image
//! ([`labelled`]: column names in a strip above the columns, each row's name in a strip above
//! the row) with the 8×8 bitmap font of the `font8x8` crate (public-domain glyphs, MIT).

use font8x8::UnicodeFonts;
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
            blit(&mut out, tile, x0, y0);
            x0 += col_w[c] + GAP;
        }
        y0 += row_h[r] + GAP;
    }
    out
}

/// Copies `tile` into `out` with its top-left corner at (`x0`, `y0`).
fn blit(out: &mut RgbImage, tile: &RgbImage, x0: u32, y0: u32) {
    for y in 0..tile.height {
        for x in 0..tile.width {
            out.set(x0 + x, y0 + y, tile.get(x, y));
        }
    }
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

/// Height of one line of text at scale 1, in pixels.
pub const GLYPH: u32 = 8;
/// Colour of label text (display values).
const TEXT_COLOUR: Vec3 = Vec3::splat(0.95);

fn glyph(c: char) -> [u8; 8] {
    let c = match c {
        '−' | '–' | '—' => '-',
        '×' => 'x',
        _ => c,
    };
    font8x8::BASIC_FONTS
        .get(c)
        .or_else(|| font8x8::LATIN_FONTS.get(c))
        .unwrap_or(font8x8::BASIC_FONTS.get('?').unwrap_or([0; 8]))
}

/// Width in pixels of `text` drawn at `scale`.
pub fn text_width(text: &str, scale: u32) -> u32 {
    text.chars().count() as u32 * GLYPH * scale
}

/// Draws `text` with its top-left corner at (`x`, `y`), each font pixel a `scale` × `scale`
/// block; what falls off the image is clipped.
pub fn draw_text(img: &mut RgbImage, x: u32, y: u32, text: &str, scale: u32, colour: Vec3) {
    for (i, c) in text.chars().enumerate() {
        let rows = glyph(c);
        let x0 = x + i as u32 * GLYPH * scale;
        for (ry, bits) in rows.iter().enumerate() {
            for rx in 0..8u32 {
                if bits & (1 << rx) == 0 {
                    continue;
                }
                for dy in 0..scale {
                    for dx in 0..scale {
                        let (px, py) = (x0 + rx * scale + dx, y + ry as u32 * scale + dy);
                        if px < img.width && py < img.height {
                            img.set(px, py, colour);
                        }
                    }
                }
            }
        }
    }
}

/// `img` enlarged `k`× by pixel replication (what a person sees is the rendered pixels, larger).
pub fn upscale(img: &RgbImage, k: u32) -> RgbImage {
    let k = k.max(1);
    let mut out = RgbImage::new(img.width * k, img.height * k);
    for y in 0..out.height {
        for x in 0..out.width {
            out.set(x, y, img.get(x / k, y / k));
        }
    }
    out
}

/// The absolute error of two display images (mean over channels) × `gain`, as a heat map:
/// black (0) → red → yellow → white (≥ 1).
pub fn error_map(pred: &RgbImage, gt: &RgbImage, gain: f32) -> RgbImage {
    let mut out = RgbImage::new(gt.width, gt.height);
    for y in 0..gt.height.min(pred.height) {
        for x in 0..gt.width.min(pred.width) {
            let e = ((pred.get(x, y) - gt.get(x, y)).abs().element_sum() / 3.0 * gain).clamp(0.0, 1.0);
            out.set(
                x,
                y,
                Vec3::new((3.0 * e).min(1.0), (3.0 * e - 1.0).clamp(0.0, 1.0), (3.0 * e - 2.0).clamp(0.0, 1.0)),
            );
        }
    }
    out
}

/// The largest text scale (≤ `scale`, ≥ 1) at which `text` fits in `width` pixels.
fn fitting_scale(text: &str, width: u32, scale: u32) -> u32 {
    (1..=scale.max(1)).rev().find(|&s| text_width(text, s) <= width).unwrap_or(1)
}

/// How a column's name is drawn in `width` pixels at text `scale` or smaller: the lines and their
/// scale. A name that fits is one line at `scale`; one that does not but whose words fit on two
/// lines at `scale` is wrapped there (split at the space that makes the longer line shortest);
/// otherwise it is one line, shrunk to the largest scale at which it fits and cut to what fits
/// at scale 1.
fn column_label(name: &str, width: u32, scale: u32) -> (Vec<String>, u32) {
    let scale = scale.max(1);
    if text_width(name, scale) <= width {
        return (vec![name.to_string()], scale);
    }
    let chars: Vec<char> = name.chars().collect();
    // Spaces inside the name only: a split there leaves a word on each line.
    let split = (1..chars.len().saturating_sub(1))
        .filter(|&i| chars[i] == ' ')
        .map(|i| {
            let (a, b): (String, String) = (chars[..i].iter().collect(), chars[i + 1..].iter().collect());
            let longer = text_width(&a, scale).max(text_width(&b, scale));
            (longer, a, b)
        })
        .min_by_key(|(longer, _, _)| *longer);
    if let Some((longer, a, b)) = split
        && longer <= width
    {
        return (vec![a, b], scale);
    }
    let fit = (width / GLYPH).max(1) as usize;
    let cut: String = if text_width(name, 1) > width { chars.iter().take(fit).collect() } else { name.to_string() };
    let s = fitting_scale(&cut, width, scale);
    (vec![cut], s)
}

/// A grid of tiles with its labels drawn in: a strip above the columns names each column
/// (centred; wrapped onto two lines, or shrunk, or cut, where a name is wider than its column:
/// [`column_label`]), and a strip above each row names the row (left-aligned, shrunk where it is
/// wider than the figure), at text `scale`. Rows may have fewer tiles than there are columns.
pub fn labelled(columns: &[String], rows: &[(String, Vec<RgbImage>)], scale: u32) -> RgbImage {
    let scale = scale.max(1);
    let tiles: Vec<Vec<RgbImage>> = rows.iter().map(|(_, r)| r.clone()).collect();
    let n = columns.len().max(tiles.iter().map(|r| r.len()).max().unwrap_or(0));
    let col_w: Vec<u32> =
        (0..n).map(|c| tiles.iter().filter_map(|r| r.get(c)).map(|t| t.width).max().unwrap_or(0)).collect();
    let line = GLYPH * scale + 2 * GAP;
    let labels: Vec<(Vec<String>, u32)> =
        columns.iter().enumerate().map(|(c, name)| column_label(name, col_w[c], scale)).collect();
    let header_lines = labels.iter().map(|(l, _)| l.len() as u32).max().unwrap_or(1).max(1);
    let header = header_lines * GLYPH * scale + (header_lines - 1) * GAP + 2 * GAP;
    let width = col_w.iter().sum::<u32>() + GAP * (n as u32 + 1);
    let row_h: Vec<u32> = tiles.iter().map(|r| r.iter().map(|t| t.height).max().unwrap_or(0)).collect();
    let height = header + row_h.iter().map(|h| h + line + GAP).sum::<u32>() + GAP;
    let mut out = RgbImage::filled(width, height, GAP_COLOUR);
    let mut x0 = GAP;
    for (c, (lines, s)) in labels.iter().enumerate() {
        // The lines are centred in the header as a block.
        let block = lines.len() as u32 * GLYPH * s + (lines.len() as u32 - 1) * GAP;
        let mut y = (header - block) / 2;
        for text in lines {
            let tw = text_width(text, *s);
            draw_text(&mut out, x0 + col_w[c].saturating_sub(tw) / 2, y, text, *s, TEXT_COLOUR);
            y += GLYPH * s + GAP;
        }
        x0 += col_w[c] + GAP;
    }
    let mut y0 = header;
    for (r, (name, row)) in rows.iter().enumerate() {
        let s = fitting_scale(name, width - 2 * GAP, scale);
        draw_text(&mut out, GAP, y0 + GAP, name, s, TEXT_COLOUR);
        y0 += line;
        let mut x0 = GAP;
        for (c, tile) in row.iter().enumerate() {
            blit(&mut out, tile, x0, y0);
            x0 += col_w[c] + GAP;
        }
        y0 += row_h[r] + GAP;
    }
    out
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

    #[test]
    fn labels_are_drawn_above_their_columns_and_rows() {
        let tile = RgbImage::filled(40, 20, Vec3::splat(0.5));
        let cols = vec!["GT".to_string(), "teacher".to_string()];
        let rows = vec![
            ("right cam00".to_string(), vec![tile.clone(), tile.clone()]),
            ("left".to_string(), vec![tile.clone()]),
        ];
        let g = labelled(&cols, &rows, 1);
        let line = GLYPH + 2 * GAP;
        assert_eq!((g.width, g.height), (3 * GAP + 80, line + 2 * (line + 20 + GAP) + GAP));
        // Some text pixels in the header over each column, none over the tiles themselves.
        let lit = |x0: u32, x1: u32, y0: u32, y1: u32| {
            (y0..y1).flat_map(|y| (x0..x1).map(move |x| (x, y))).filter(|&(x, y)| g.get(x, y) == TEXT_COLOUR).count()
        };
        assert!(lit(GAP, GAP + 40, 0, line) > 10 && lit(2 * GAP + 40, 2 * GAP + 80, 0, line) > 10);
        assert!(lit(0, g.width, line, 2 * line) > 10, "the first row's name");
        assert_eq!(lit(GAP, GAP + 40, 2 * line, 2 * line + 20), 0);
        assert_eq!(g.get(GAP + 3, 2 * line + 3), Vec3::splat(0.5));
        // A name wider than its column is drawn smaller rather than over the neighbour, and cut
        // where even that is too wide: nothing is drawn over the gap to the next column.
        assert_eq!(fitting_scale("teacher", 40, 2), 1);
        assert_eq!(fitting_scale("GT", 40, 2), 2);
        let narrow = labelled(&["studentstudent".to_string()], &[(String::new(), vec![tile.clone()])], 1);
        assert!((0..line).all(|y| (GAP + 40..narrow.width).all(|x| narrow.get(x, y) != TEXT_COLOUR)));
        // A two-word name too wide for its column at the figure's scale, whose words fit there,
        // is wrapped onto two lines at that scale (the header grows by a line), centred in its
        // column, and nothing is drawn over the gap to the next column.
        assert_eq!(column_label("student fast", 128, 2), (vec!["student".to_string(), "fast".to_string()], 2));
        assert_eq!(column_label("GT", 128, 2), (vec!["GT".to_string()], 2));
        assert_eq!(column_label("teacher", 56, 2), (vec!["teacher".to_string()], 1));
        assert_eq!(column_label("teacher", 40, 2), (vec!["teach".to_string()], 1), "cut to what fits");
        assert_eq!(column_label("a studentstudent", 40, 2).0.len(), 1, "a word wider than the column");
        let wide = RgbImage::filled(128, 20, Vec3::splat(0.5));
        let cols = vec!["student fast".to_string(), "GT".to_string()];
        let g = labelled(&cols, &[(String::new(), vec![wide.clone(), wide.clone()])], 2);
        let header = 2 * GLYPH * 2 + 3 * GAP;
        assert_eq!(g.height, header + (2 * GLYPH + 2 * GAP) + 20 + GAP + GAP);
        let lit2 = |x0: u32, x1: u32, y0: u32, y1: u32| {
            (y0..y1).flat_map(|y| (x0..x1).map(move |x| (x, y))).filter(|&(x, y)| g.get(x, y) == TEXT_COLOUR).count()
        };
        let first_line = GAP + 2 * GLYPH;
        assert!(lit2(GAP, GAP + 128, GAP, first_line) > 40, "'student' on the first line");
        assert!(lit2(GAP, GAP + 128, first_line + GAP, header - GAP) > 20, "'fast' on the second");
        assert_eq!(lit2(GAP + 128, 2 * GAP + 128, 0, header), 0);
        // Error maps: zero error is black, large error white; upscaling replicates pixels.
        let a = RgbImage::filled(2, 2, Vec3::splat(0.2));
        assert_eq!(error_map(&a, &a, 4.0).get(1, 1), Vec3::ZERO);
        assert_eq!(error_map(&a, &RgbImage::filled(2, 2, Vec3::ONE), 4.0).get(0, 0), Vec3::ONE);
        let mut b = RgbImage::new(2, 1);
        b.set(1, 0, Vec3::ONE);
        let u = upscale(&b, 3);
        assert_eq!((u.width, u.height, u.get(2, 2), u.get(3, 0)), (6, 3, Vec3::ZERO, Vec3::ONE));
    }
}
