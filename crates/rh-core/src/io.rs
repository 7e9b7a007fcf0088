//! Image files: PNG (8/16-bit, sRGB-encoded), OpenEXR (float or half, linear) and Radiance HDR
//! (RGBE, linear).
//!
//! Reading: [`read_rgb`] returns **linear** RGB (PNG is decoded with the sRGB curve);
//! [`read_display`] returns **display** values in [0, 1] (PNG as stored / max; EXR and HDR through
//! [`crate::tonemap`]), which is what image metrics compare. Writing is atomic: the file is
//! encoded in memory, written under a temporary name in the same folder and renamed, so a crash
//! never leaves a truncated image under the final name.

use std::io::{BufReader, Cursor};
use std::path::{Path, PathBuf};

use glam::Vec3;

use crate::tonemap::{srgb_eotf, srgb_oetf, tonemap};
use crate::{CoreError, GrayImage, Result, RgbImage};

/// Image formats by file extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Png,
    Exr,
    Hdr,
}

impl Format {
    pub fn of(path: &Path) -> Result<Format> {
        match path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
            Some("png") => Ok(Format::Png),
            Some("exr") => Ok(Format::Exr),
            Some("hdr") | Some("pic") => Ok(Format::Hdr),
            _ => Err(CoreError::UnsupportedFormat { path: path.into(), expected: ".png, .exr, .hdr".into() }),
        }
    }
}

/// Sample type of an EXR file written by [`write_exr`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExrPrecision {
    F32,
    F16,
}

/// An exclusive claim on an output folder for the life of one process ([`lock_dir`]).
#[derive(Debug)]
pub struct DirLock {
    _file: std::fs::File,
    pub path: PathBuf,
    /// The highest folder [`lock_dir`] had to create, if it created any.
    created: Option<PathBuf>,
}

impl Drop for DirLock {
    /// A job that fails before it writes anything (bad input) leaves no trace: when the folder
    /// was created by [`lock_dir`] and holds nothing but the lock file, both go, and so do the
    /// parents it created, as far as they are empty.
    fn drop(&mut self) {
        let Some(top) = &self.created else { return };
        let Some(dir) = self.path.parent() else { return };
        let only_lock = std::fs::read_dir(dir)
            .map(|entries| entries.flatten().all(|e| e.file_name() == LOCK_FILE))
            .unwrap_or(false);
        if !only_lock || std::fs::remove_file(&self.path).is_err() {
            return;
        }
        for d in dir.ancestors() {
            if std::fs::remove_dir(d).is_err() || d == top.as_path() {
                break;
            }
        }
    }
}

/// Name of the lock file [`lock_dir`] keeps in a folder.
pub const LOCK_FILE: &str = ".rhands.lock";

/// Claims `dir` (created if missing) for this process: an advisory lock on `dir/.rhands.lock`,
/// which holds the owner's process id. A second process claiming the same folder gets an error
/// naming the folder and the owner's pid; the operating system drops the lock when its process
/// ends in any way (a SIGKILL included), so a killed run never leaves the folder stuck. A folder
/// this call creates and the job leaves empty is removed when the lock is dropped.
pub fn lock_dir(dir: &Path) -> Result<DirLock> {
    use std::io::{Read, Seek, Write};
    let created =
        dir.ancestors().take_while(|d| !d.as_os_str().is_empty() && !d.exists()).last().map(Path::to_path_buf);
    std::fs::create_dir_all(dir).map_err(|e| CoreError::io(dir, e))?;
    let path = dir.join(LOCK_FILE);
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| CoreError::io(&path, e))?;
    match file.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let mut owner = String::new();
            file.read_to_string(&mut owner).ok();
            let owner = owner.trim();
            return Err(CoreError::Invalid {
                field: dir.display().to_string(),
                what: format!(
                    "another rhands process{} is writing to this folder; wait for it or use another --out",
                    if owner.is_empty() { String::new() } else { format!(" (pid {owner})") }
                ),
            });
        }
        Err(std::fs::TryLockError::Error(e)) => return Err(CoreError::io(&path, e)),
    }
    file.set_len(0).map_err(|e| CoreError::io(&path, e))?;
    file.rewind().map_err(|e| CoreError::io(&path, e))?;
    writeln!(file, "{}", std::process::id()).map_err(|e| CoreError::io(&path, e))?;
    Ok(DirLock { _file: file, path, created })
}

/// Writes `bytes` to `path` atomically (temporary file in the same folder, then rename). On any
/// failure (a full disk included) the temporary file is removed and `path` is left as it was.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = temp_path(path);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| CoreError::io(dir, e))?;
    }
    std::fs::write(&tmp, bytes).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        CoreError::io(path, e)
    })?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        CoreError::io(path, e)
    })
}

/// The temporary name used while `path` is being written.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| CoreError::io(path, e))
}

/// Reads an image as linear RGB.
pub fn read_rgb(path: &Path) -> Result<RgbImage> {
    match Format::of(path)? {
        Format::Png => {
            let (img, max) = read_png_raw(path)?;
            Ok(map(&img, |v| srgb_eotf(v / max)))
        }
        Format::Exr => read_exr(path),
        Format::Hdr => read_hdr(path),
    }
}

/// Reads an image as display values in [0, 1]: PNG as stored divided by 255 (or 65535), EXR and
/// HDR through the rhands tone map at exposure 1.
pub fn read_display(path: &Path) -> Result<RgbImage> {
    match Format::of(path)? {
        Format::Png => {
            let (img, max) = read_png_raw(path)?;
            Ok(map(&img, |v| v / max))
        }
        Format::Exr | Format::Hdr => Ok(tonemap(&read_rgb(path)?, 1.0)),
    }
}

fn map(img: &RgbImage, f: impl Fn(f32) -> f32) -> RgbImage {
    let data = img.data.iter().map(|p| Vec3::new(f(p.x), f(p.y), f(p.z))).collect();
    RgbImage { width: img.width, height: img.height, data }
}

fn decode(path: &Path, format: image::ImageFormat) -> Result<image::DynamicImage> {
    let bytes = read_bytes(path)?;
    image::load_from_memory_with_format(&bytes, format).map_err(|e| CoreError::format(path, e.to_string()))
}

/// PNG pixels as stored (0..=255 or 0..=65535, as f32) and the maximum code value.
fn read_png_raw(path: &Path) -> Result<(RgbImage, f32)> {
    let img = decode(path, image::ImageFormat::Png)?;
    let sixteen = matches!(
        img.color(),
        image::ColorType::L16 | image::ColorType::La16 | image::ColorType::Rgb16 | image::ColorType::Rgba16
    );
    let (w, h) = (img.width(), img.height());
    if sixteen {
        let px = img.into_rgb16();
        let data = px.pixels().map(|p| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32)).collect();
        Ok((RgbImage { width: w, height: h, data }, 65535.0))
    } else {
        let px = img.into_rgb8();
        let data = px.pixels().map(|p| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32)).collect();
        Ok((RgbImage { width: w, height: h, data }, 255.0))
    }
}

/// Reads a single-channel PNG (a mask) as values in [0, 1]; colour PNGs use their first channel.
pub fn read_gray(path: &Path) -> Result<GrayImage> {
    if Format::of(path)? != Format::Png {
        return Err(CoreError::UnsupportedFormat { path: path.into(), expected: ".png (masks)".into() });
    }
    let img = decode(path, image::ImageFormat::Png)?;
    let (w, h) = (img.width(), img.height());
    let px = img.into_luma16();
    Ok(GrayImage { width: w, height: h, data: px.pixels().map(|p| p[0] as f32 / 65535.0).collect() })
}

fn read_hdr(path: &Path) -> Result<RgbImage> {
    let mut bytes = read_bytes(path)?;
    // Many tools write the signature `#?RGBE` instead of `#?RADIANCE`; the `image` crate accepts
    // only the latter, and the rest of the header and data are the same.
    if let Some(rest) = bytes.strip_prefix(b"#?RGBE") {
        let mut fixed = b"#?RADIANCE".to_vec();
        fixed.extend_from_slice(rest);
        bytes = fixed;
    }
    let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Hdr)
        .map_err(|e| CoreError::format(path, e.to_string()))?;
    let (w, h) = (img.width(), img.height());
    let px = img.into_rgb32f();
    let data: Vec<Vec3> = px.pixels().map(|p| Vec3::new(p[0], p[1], p[2])).collect();
    if data.iter().any(|p| !p.is_finite()) {
        return Err(CoreError::format(path, "contains non-finite texels"));
    }
    Ok(RgbImage { width: w, height: h, data })
}

/// The largest image file rhands decodes: per side, and in pixels (2²⁶: 768 MiB of linear RGB
/// `f32`, an 8192² map). Checked against the header before the pixels are allocated.
pub const MAX_FILE_IMAGE_SIDE: u64 = 16384;
pub const MAX_FILE_IMAGE_PIXELS: u64 = 1 << 26;

fn check_file_image_size(path: &Path, width: u64, height: u64) -> Result<()> {
    if width > MAX_FILE_IMAGE_SIDE || height > MAX_FILE_IMAGE_SIDE || width * height > MAX_FILE_IMAGE_PIXELS {
        return Err(CoreError::format(
            path,
            format!(
                "{width}×{height} pixels exceeds the limit ({MAX_FILE_IMAGE_SIDE} per side, {MAX_FILE_IMAGE_PIXELS} pixels)"
            ),
        ));
    }
    Ok(())
}

fn read_exr(path: &Path) -> Result<RgbImage> {
    use exr::prelude::*;
    let bytes = read_bytes(path)?;
    let meta = exr::meta::MetaData::read_from_buffered(Cursor::new(&bytes[..]), false)
        .map_err(|e| CoreError::format(path, format!("not a readable OpenEXR file: {e}")))?;
    for h in &meta.headers {
        check_file_image_size(path, h.layer_size.width() as u64, h.layer_size.height() as u64)?;
    }
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .rgba_channels(
            |resolution, _| RgbImage::new(resolution.width() as u32, resolution.height() as u32),
            |img: &mut RgbImage, pos, (r, g, b, _a): (f32, f32, f32, f32)| {
                img.set(pos.x() as u32, pos.y() as u32, Vec3::new(r, g, b))
            },
        )
        .first_valid_layer()
        .all_attributes()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| CoreError::format(path, format!("not a readable RGB OpenEXR file: {e}")))?;
    let img = image.layer_data.channel_data.pixels;
    if let Some(i) = img.first_non_finite() {
        return Err(CoreError::format(path, format!("pixel {i} is not finite")));
    }
    Ok(img)
}

/// Writes a linear image by extension: `.exr` (float), `.hdr` (RGBE) or `.png` (tone-mapped,
/// 8-bit sRGB).
pub fn write_rgb(path: &Path, img: &RgbImage) -> Result<()> {
    match Format::of(path)? {
        Format::Exr => write_exr(path, img, ExrPrecision::F32),
        Format::Hdr => write_hdr(path, img),
        Format::Png => write_png_display(path, &tonemap(img, 1.0), 8),
    }
}

/// Writes a linear image as OpenEXR (RGB, ZIP compressed).
pub fn write_exr(path: &Path, img: &RgbImage, precision: ExrPrecision) -> Result<()> {
    use exr::prelude::*;
    let (w, h) = (img.width as usize, img.height as usize);
    let mut buf = Cursor::new(Vec::new());
    let res = match precision {
        ExrPrecision::F32 => {
            let ch = SpecificChannels::rgb(|p: Vec2<usize>| {
                let v = img.data[p.y() * w + p.x()];
                (v.x, v.y, v.z)
            });
            Image::from_encoded_channels((w, h), Encoding::SMALL_LOSSLESS, ch).write().to_buffered(&mut buf)
        }
        ExrPrecision::F16 => {
            let ch = SpecificChannels::rgb(|p: Vec2<usize>| {
                let v = img.data[p.y() * w + p.x()];
                (f16::from_f32(v.x), f16::from_f32(v.y), f16::from_f32(v.z))
            });
            Image::from_encoded_channels((w, h), Encoding::SMALL_LOSSLESS, ch).write().to_buffered(&mut buf)
        }
    };
    res.map_err(|e| CoreError::format(path, format!("encoding EXR: {e}")))?;
    write_atomic(path, &buf.into_inner())
}

/// Writes a linear image as Radiance RGBE.
pub fn write_hdr(path: &Path, img: &RgbImage) -> Result<()> {
    let mut buf = Vec::new();
    let px: Vec<image::Rgb<f32>> =
        img.data.iter().map(|p| image::Rgb([p.x.max(0.0), p.y.max(0.0), p.z.max(0.0)])).collect();
    image::codecs::hdr::HdrEncoder::new(&mut buf)
        .encode(&px, img.width as usize, img.height as usize)
        .map_err(|e| CoreError::format(path, format!("encoding HDR: {e}")))?;
    write_atomic(path, &buf)
}

/// Writes display values in [0, 1] (already tone-mapped or sRGB-encoded) as an 8- or 16-bit PNG.
pub fn write_png_display(path: &Path, img: &RgbImage, bits: u8) -> Result<()> {
    let bytes = encode_png_display(img, bits).map_err(|e| CoreError::format(path, e))?;
    write_atomic(path, &bytes)
}

/// The PNG file of display values in [0, 1] (8 or 16 bits), in memory.
pub fn encode_png_display(img: &RgbImage, bits: u8) -> std::result::Result<Vec<u8>, String> {
    let q = |v: f32, max: f32| (v.clamp(0.0, 1.0) * max).round();
    let mut buf = Cursor::new(Vec::new());
    let res = match bits {
        8 => {
            let raw: Vec<u8> = img.data.iter().flat_map(|p| [p.x, p.y, p.z]).map(|v| q(v, 255.0) as u8).collect();
            image::RgbImage::from_raw(img.width, img.height, raw)
                .ok_or("pixel count does not match the size")?
                .write_to(&mut buf, image::ImageFormat::Png)
        }
        16 => {
            let raw: Vec<u16> = img.data.iter().flat_map(|p| [p.x, p.y, p.z]).map(|v| q(v, 65535.0) as u16).collect();
            image::ImageBuffer::<image::Rgb<u16>, _>::from_raw(img.width, img.height, raw)
                .ok_or("pixel count does not match the size")?
                .write_to(&mut buf, image::ImageFormat::Png)
        }
        _ => return Err(format!("bits: {bits} (expected 8 or 16)")),
    };
    res.map_err(|e| format!("encoding PNG: {e}"))?;
    Ok(buf.into_inner())
}

/// Writes a linear image as PNG with the sRGB curve but no clamping other than [0, 1] (albedo
/// maps, textures).
pub fn write_png_linear(path: &Path, img: &RgbImage, bits: u8) -> Result<()> {
    write_png_display(path, &map(img, |v| srgb_oetf(v.clamp(0.0, 1.0))), bits)
}

/// Writes a single-channel image in [0, 1] as an 8-bit grayscale PNG (masks).
pub fn write_gray_png(path: &Path, img: &GrayImage) -> Result<()> {
    let raw: Vec<u8> = img.data.iter().map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
    let mut buf = Cursor::new(Vec::new());
    image::GrayImage::from_raw(img.width, img.height, raw)
        .ok_or_else(|| CoreError::Mismatch { what: "pixel count".into() })?
        .write_to(&mut buf, image::ImageFormat::Png)
        .map_err(|e| CoreError::format(path, format!("encoding PNG: {e}")))?;
    write_atomic(path, &buf.into_inner())
}

/// Opens a file for buffered reading with a path-naming error.
pub fn open(path: &Path) -> Result<BufReader<std::fs::File>> {
    std::fs::File::open(path).map(BufReader::new).map_err(|e| CoreError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(w: u32, h: u32) -> RgbImage {
        let data = (0..w * h).map(|i| Vec3::new(i as f32 / (w * h) as f32, 0.5, 2.0 + (i % 7) as f32)).collect();
        RgbImage { width: w, height: h, data }
    }

    #[test]
    fn a_locked_folder_refuses_a_second_claim_until_released() {
        let dir = std::env::temp_dir().join(format!("rh-core-lock-{}", std::process::id()));
        let first = lock_dir(&dir).unwrap();
        let e = lock_dir(&dir).unwrap_err().to_string();
        assert!(e.contains(&dir.display().to_string()) && e.contains(&format!("pid {}", std::process::id())), "{e}");
        drop(first);
        let again = lock_dir(&dir).unwrap();
        assert_eq!(std::fs::read_to_string(&again.path).unwrap().trim(), std::process::id().to_string());
        drop(again);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_folder_the_lock_created_goes_when_left_empty_and_stays_otherwise() {
        let root = std::env::temp_dir().join(format!("rh-core-lock-created-{}", std::process::id()));
        std::fs::create_dir_all(&root).unwrap();
        // Created (with a parent) and left empty: both removed, the existing root kept.
        let dir = root.join("a/b");
        drop(lock_dir(&dir).unwrap());
        assert!(!root.join("a").exists() && root.exists());
        // Created and written to: kept, with its lock file.
        let lock = lock_dir(&dir).unwrap();
        std::fs::write(dir.join("out.txt"), "x").unwrap();
        drop(lock);
        assert!(dir.join("out.txt").exists() && dir.join(LOCK_FILE).exists());
        // Existing and empty: kept.
        let empty = root.join("empty");
        std::fs::create_dir_all(&empty).unwrap();
        drop(lock_dir(&empty).unwrap());
        assert!(empty.exists());
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn an_exr_header_claiming_a_huge_image_is_refused_before_decoding() {
        let dir = std::env::temp_dir().join(format!("rh-core-io-huge-{}", std::process::id()));
        let p = dir.join("a.exr");
        write_exr(&p, &ramp(13, 7), ExrPrecision::F32).unwrap();
        let mut bytes = std::fs::read(&p).unwrap();
        // dataWindow and displayWindow: box2i (xMin, yMin, xMax, yMax), i32 each.
        for key in [&b"dataWindow\0box2i\0"[..], &b"displayWindow\0box2i\0"[..]] {
            let at = bytes.windows(key.len()).position(|w| w == key).unwrap() + key.len() + 4;
            bytes[at + 8..at + 12].copy_from_slice(&99_999i32.to_le_bytes());
            bytes[at + 12..at + 16].copy_from_slice(&99_999i32.to_le_bytes());
        }
        std::fs::write(&p, &bytes).unwrap();
        let t = std::time::Instant::now();
        let e = read_rgb(&p).unwrap_err().to_string();
        assert!(e.contains("a.exr") && e.contains("100000×100000 pixels exceeds the limit"), "{e}");
        assert!(t.elapsed().as_secs_f64() < 1.0);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn exr_round_trips_float_and_half() {
        let dir = std::env::temp_dir().join(format!("rh-core-io-{}", std::process::id()));
        let img = ramp(13, 7);
        let p = dir.join("a.exr");
        write_exr(&p, &img, ExrPrecision::F32).unwrap();
        assert_eq!(read_rgb(&p).unwrap(), img);
        write_exr(&p, &img, ExrPrecision::F16).unwrap();
        assert!(read_rgb(&p).unwrap().max_abs_diff(&img) < 5e-3);
        let h = dir.join("a.hdr");
        write_hdr(&h, &img).unwrap();
        let back = read_rgb(&h).unwrap();
        for (a, b) in back.data.iter().zip(&img.data) {
            assert!((*a - *b).abs().max_element() / b.max_element() < 0.01);
        }
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn png_round_trips_8_and_16_bit() {
        let dir = std::env::temp_dir().join(format!("rh-core-png-{}", std::process::id()));
        let disp = RgbImage::from_data(3, 2, (0..6).map(|i| Vec3::splat(i as f32 / 5.0)).collect()).unwrap();
        for bits in [8u8, 16] {
            let p = dir.join(format!("d{bits}.png"));
            write_png_display(&p, &disp, bits).unwrap();
            let tol = if bits == 8 { 0.5 / 255.0 + 1e-6 } else { 0.5 / 65535.0 + 1e-7 };
            assert!(read_display(&p).unwrap().max_abs_diff(&disp) <= tol);
        }
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn built_in_rgbe_env_maps_load() {
        let p = crate::assets::require("envmaps/studio.hdr").unwrap();
        let img = read_rgb(&p).unwrap();
        assert_eq!((img.width, img.height), (512, 256));
        assert!(img.data.iter().all(|p| p.min_element() >= 0.0) && img.data.iter().any(|p| p.max_element() > 1.0));
    }

    #[test]
    fn corrupt_and_truncated_files_are_errors() {
        let dir = std::env::temp_dir().join(format!("rh-core-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let img = ramp(8, 8);
        for name in ["t.exr", "t.png", "t.hdr"] {
            let p = dir.join(name);
            write_rgb(&p, &img).unwrap();
            let bytes = std::fs::read(&p).unwrap();
            std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
            let e = read_rgb(&p).unwrap_err().to_string();
            assert!(e.contains(name), "{e}");
            std::fs::write(&p, b"garbage").unwrap();
            assert!(read_rgb(&p).is_err());
        }
        assert!(read_rgb(&dir.join("missing.exr")).is_err());
        assert!(matches!(read_rgb(&dir.join("x.jpg")), Err(CoreError::UnsupportedFormat { .. })));
        std::fs::remove_dir_all(dir).ok();
    }
}
