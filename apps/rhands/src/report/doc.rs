//! The report's document model and its two renderings (see [`super::report`]): a list of
//! blocks rendered as a self-contained HTML page (inline CSS, images as base64 `data:` URIs) and
//! as Markdown linking image copies; plus the image helpers both need (signature sniffing, width,
//! base64).

use std::path::Path;

use anyhow::{Context, Result, bail};

// ---------------------------------------------------------------------------------------------
// Images.

pub(super) fn mime_of(bytes: &[u8]) -> Option<&'static str> {
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        Some("image/png")
    } else if bytes.starts_with(b"GIF87a") || bytes.starts_with(b"GIF89a") {
        Some("image/gif")
    } else if bytes.starts_with(&[0xff, 0xd8, 0xff]) {
        Some("image/jpeg")
    } else {
        None
    }
}

pub(super) fn ext_of(bytes: &[u8]) -> &'static str {
    match mime_of(bytes) {
        Some("image/gif") => "gif",
        Some("image/jpeg") => "jpg",
        _ => "png",
    }
}

/// Reads an image file, checking that it is PNG, GIF or JPEG by its signature.
pub(super) fn read_image(path: &Path) -> Result<Vec<u8>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    if mime_of(&bytes).is_none() {
        bail!("{}: not a PNG, GIF or JPEG image", path.display());
    }
    Ok(bytes)
}

/// Pixel width from the header (PNG IHDR or GIF logical screen), to upscale small images.
pub(super) fn image_width(bytes: &[u8]) -> Option<u32> {
    match mime_of(bytes)? {
        "image/png" if bytes.len() >= 24 => Some(u32::from_be_bytes(bytes[16..20].try_into().ok()?)),
        "image/gif" if bytes.len() >= 10 => Some(u16::from_le_bytes([bytes[6], bytes[7]]) as u32),
        _ => None,
    }
}

pub(super) fn safe_stem(path: &Path) -> String {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let s: String = stem.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' }).collect();
    if s.is_empty() { "figure".into() } else { s }
}

/// Standard base64 (RFC 4648, with padding).
pub(crate) fn base64(bytes: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let b = [c[0], c.get(1).copied().unwrap_or(0), c.get(2).copied().unwrap_or(0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for i in 0..4 {
            s.push(if i <= c.len() { T[(n >> (18 - 6 * i)) as usize & 63] as char } else { '=' });
        }
    }
    s
}

pub(super) fn data_uri(bytes: &[u8]) -> String {
    format!("data:{};base64,{}", mime_of(bytes).unwrap_or("application/octet-stream"), base64(bytes))
}

// ---------------------------------------------------------------------------------------------
// The document and its two renderings.

pub(super) enum Block {
    H2(String),
    H3(String),
    Para(String),
    Bullets(Vec<String>),
    /// Header (all empty: no header row in HTML), rows; columns from `num_from` are right-aligned.
    Table {
        head: Vec<String>,
        rows: Vec<Vec<String>>,
        num_from: usize,
    },
    Pre(String),
    Image {
        caption: String,
        rel: String,
        bytes: Vec<u8>,
    },
    Frames(Vec<(String, Vec<u8>)>),
    Svg {
        svg: String,
        rel: String,
    },
    Details {
        summary: String,
        text: String,
    },
}

#[derive(Default)]
pub(super) struct Doc {
    pub(super) blocks: Vec<Block>,
}

/// Escapes text for HTML (element content and quoted attributes).
pub(super) fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

/// A Markdown table cell: no pipes or line breaks.
pub(super) fn md_cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// GitHub-style heading anchor.
pub(super) fn slug(s: &str) -> String {
    s.to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

/// Widest figure (px) shown inside the text column; wider ones break out of it.
const WIDE_FIGURE: u32 = 896;

const CSS: &str = "body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;margin:0;background:#fafafa;color:#222;line-height:1.45}\
main{max-width:1040px;margin:0 auto;padding:24px 32px;background:#fff}\
h1{font-size:1.8em;margin-top:0}h2{border-bottom:1px solid #ccc;padding-bottom:4px;margin-top:2em}\
nav ul{columns:2;padding-left:1.2em}\
table{border-collapse:collapse;margin:8px 0 12px}th,td{border:1px solid #ccc;padding:3px 8px}\
th{background:#f0f0f0}td.n{text-align:right;font-variant-numeric:tabular-nums}\
pre{background:#f4f4f4;padding:8px;white-space:pre-wrap;font-size:.85em}\
figure{margin:12px 0}figcaption{color:#555;font-size:.9em}\
img{max-width:100%;image-rendering:pixelated}figure.wide{position:relative;left:50%;transform:translateX(-50%);margin:16px 0}.frames img{width:128px;margin:2px}\
details{margin:4px 0 16px}svg{max-width:100%;height:auto}";

impl Doc {
    pub(super) fn h2(&mut self, s: &str) {
        self.blocks.push(Block::H2(s.to_string()));
    }
    pub(super) fn h3(&mut self, s: &str) {
        self.blocks.push(Block::H3(s.to_string()));
    }
    pub(super) fn para(&mut self, s: &str) {
        self.blocks.push(Block::Para(s.to_string()));
    }
    pub(super) fn table(&mut self, head: Vec<String>, rows: Vec<Vec<String>>, num_from: usize) {
        self.blocks.push(Block::Table { head, rows, num_from });
    }

    /// Plain text: blank-line separated paragraphs, lines starting with "- " as bullets.
    pub(super) fn text(&mut self, body: &str) {
        for chunk in body.split("\n\n").map(str::trim).filter(|c| !c.is_empty()) {
            let mut para: Vec<&str> = Vec::new();
            let mut bullets: Vec<String> = Vec::new();
            for line in chunk.lines().map(str::trim) {
                if let Some(b) = line.strip_prefix("- ") {
                    if !para.is_empty() {
                        self.para(&para.join(" "));
                        para.clear();
                    }
                    bullets.push(b.to_string());
                } else if let Some(last) = bullets.last_mut().filter(|_| !line.is_empty() && para.is_empty()) {
                    // A continuation line of the last bullet.
                    last.push(' ');
                    last.push_str(line);
                } else {
                    para.push(line);
                }
            }
            if !bullets.is_empty() {
                self.blocks.push(Block::Bullets(bullets));
            }
            if !para.is_empty() {
                self.para(&para.join(" "));
            }
        }
    }

    pub(super) fn html(&self, title: &str) -> String {
        let mut o = format!(
            "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
             <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
             <title>{t}</title>\n<style>{CSS}</style>\n</head>\n<body>\n<main>\n<h1>{t}</h1>\n<nav><ul>\n",
            t = esc(title)
        );
        for b in &self.blocks {
            if let Block::H2(s) = b {
                o.push_str(&format!("<li><a href=\"#{}\">{}</a></li>\n", esc(&slug(s)), esc(s)));
            }
        }
        o.push_str("</ul></nav>\n");
        for b in &self.blocks {
            match b {
                Block::H2(s) => o.push_str(&format!("<h2 id=\"{}\">{}</h2>\n", esc(&slug(s)), esc(s))),
                Block::H3(s) => o.push_str(&format!("<h3>{}</h3>\n", esc(s))),
                Block::Para(s) => o.push_str(&format!("<p>{}</p>\n", esc(s))),
                Block::Bullets(items) => {
                    o.push_str("<ul>\n");
                    for i in items {
                        o.push_str(&format!("<li>{}</li>\n", esc(i)));
                    }
                    o.push_str("</ul>\n");
                }
                Block::Table { head, rows, num_from } => {
                    o.push_str("<table>\n");
                    if head.iter().any(|h| !h.is_empty()) {
                        o.push_str("<tr>");
                        for h in head {
                            o.push_str(&format!("<th>{}</th>", esc(h)));
                        }
                        o.push_str("</tr>\n");
                    }
                    for r in rows {
                        o.push_str("<tr>");
                        for (j, c) in r.iter().enumerate() {
                            let class = if j >= *num_from { " class=\"n\"" } else { "" };
                            o.push_str(&format!("<td{class}>{}</td>", esc(c)));
                        }
                        o.push_str("</tr>\n");
                    }
                    o.push_str("</table>\n");
                }
                Block::Pre(s) => o.push_str(&format!("<pre>{}</pre>\n", esc(s))),
                Block::Image { caption, bytes, .. } => {
                    // Small renders are shown enlarged (pixelated) so that detail is visible.
                    let width = image_width(bytes)
                        .filter(|w| *w > 0 && *w < 480)
                        .map(|w| format!(" width=\"{}\"", w * (480 / w).min(8)))
                        .unwrap_or_default();
                    // Figures wider than the text column break out of it (centred, up to the
                    // window's width), so that their tiles are seen at their own size.
                    let wide = image_width(bytes)
                        .filter(|w| *w > WIDE_FIGURE)
                        .map(|w| format!(" class=\"wide\" style=\"width:min(96vw,{w}px)\""))
                        .unwrap_or_default();
                    o.push_str(&format!(
                        "<figure{wide}><img src=\"{}\" alt=\"{c}\"{width}><figcaption>{c}</figcaption></figure>\n",
                        data_uri(bytes),
                        c = esc(caption)
                    ));
                }
                Block::Frames(frames) => {
                    o.push_str("<div class=\"frames\">");
                    for (i, (_, bytes)) in frames.iter().enumerate() {
                        o.push_str(&format!("<img src=\"{}\" alt=\"frame {}\">", data_uri(bytes), i + 1));
                    }
                    o.push_str("</div>\n");
                }
                Block::Svg { svg, .. } => o.push_str(&format!("<figure>{svg}</figure>\n")),
                Block::Details { summary, text } => o.push_str(&format!(
                    "<details><summary>{}</summary><pre>{}</pre></details>\n",
                    esc(summary),
                    esc(text)
                )),
            }
        }
        o.push_str("</main>\n</body>\n</html>\n");
        o
    }

    pub(super) fn markdown(&self, title: &str) -> String {
        let mut o = format!("# {title}\n\n");
        for b in &self.blocks {
            if let Block::H2(s) = b {
                o.push_str(&format!("- [{s}](#{})\n", slug(s)));
            }
        }
        o.push('\n');
        for b in &self.blocks {
            match b {
                Block::H2(s) => o.push_str(&format!("## {s}\n\n")),
                Block::H3(s) => o.push_str(&format!("### {s}\n\n")),
                Block::Para(s) => o.push_str(&format!("{s}\n\n")),
                Block::Bullets(items) => {
                    for i in items {
                        o.push_str(&format!("- {i}\n"));
                    }
                    o.push('\n');
                }
                Block::Table { head, rows, num_from } => {
                    let cols = head.len().max(rows.iter().map(Vec::len).max().unwrap_or(0));
                    let cell = |r: &Vec<String>, j: usize| md_cell(r.get(j).map_or("", String::as_str));
                    o.push_str(&format!("| {} |\n|", (0..cols).map(|j| cell(head, j)).collect::<Vec<_>>().join(" | ")));
                    for j in 0..cols {
                        o.push_str(if j >= *num_from { " ---: |" } else { " --- |" });
                    }
                    o.push('\n');
                    for r in rows {
                        o.push_str(&format!("| {} |\n", (0..cols).map(|j| cell(r, j)).collect::<Vec<_>>().join(" | ")));
                    }
                    o.push('\n');
                }
                Block::Pre(s) => o.push_str(&format!("```text\n{s}\n```\n\n")),
                Block::Image { caption, rel, .. } => {
                    o.push_str(&format!("![{}]({rel})\n\n*{caption}*\n\n", md_cell(caption)))
                }
                Block::Frames(frames) => {
                    let row: Vec<String> =
                        frames.iter().enumerate().map(|(i, (rel, _))| format!("![frame {}]({rel})", i + 1)).collect();
                    o.push_str(&format!("{}\n\n", row.join(" ")));
                }
                Block::Svg { rel, .. } => o.push_str(&format!("![training curves]({rel})\n\n")),
                Block::Details { summary, text } => {
                    o.push_str(&format!("*{summary}:*\n\n"));
                    for line in text.lines() {
                        o.push_str(&format!("> {line}\n"));
                    }
                    o.push('\n');
                }
            }
        }
        o
    }
}
