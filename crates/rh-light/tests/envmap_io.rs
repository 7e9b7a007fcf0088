//! Environment-map files: lat-long `.exr` (float and half) and `.hdr` (RGBE) round trips through
//! [`EnvMap::load`], the built-in maps, solid angles and energy of the light grids, the rotation
//! convention, and clear errors (naming the file) for truncated, non-image, missing and
//! undecodable files.

use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use glam::{DVec3, Quat, Vec2, Vec3};
use rh_core::RgbImage;
use rh_core::io::{ExrPrecision, write_exr, write_hdr};
use rh_light::EnvMap;
use rh_light::envmap::{lat_long_solid_angle, uv_to_direction};

/// The built-in maps (`assets/envmaps`).
fn builtin() -> PathBuf {
    rh_core::assets::require("envmaps").unwrap()
}

/// A scratch folder removed on drop (unique per process and call).
struct Scratch(PathBuf);

impl Scratch {
    fn new(tag: &str) -> Scratch {
        static N: AtomicUsize = AtomicUsize::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("rh-light-envmap-io-{tag}-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }
    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.0).ok();
    }
}

/// A 32×16 HDR map spanning five decades, with a "sun", a dark corner and distinct channels.
fn synthetic(w: u32, h: u32) -> RgbImage {
    let mut img = RgbImage::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let t = (x + w * y) as f32 / (w * h) as f32;
            img.set(x, y, Vec3::new(0.01 + 3.0 * t, 0.5 + (x % 5) as f32 * 0.25, 2.0 - 1.5 * t + (y % 3) as f32));
        }
    }
    img.set(w / 3, h / 4, Vec3::new(2000.0, 1500.0, 900.0));
    img.set(0, h - 1, Vec3::new(0.001, 0.002, 0.0));
    img
}

fn shared_maps() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(builtin())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "hdr"))
        .collect();
    v.sort();
    v
}

/// `Σ_texels L·Δω` of the map at its own resolution (before rotation and scale), in f64.
fn integral(img: &RgbImage) -> DVec3 {
    let mut total = DVec3::ZERO;
    for y in 0..img.height {
        let dw = lat_long_solid_angle(y, img.height, img.width) as f64;
        for x in 0..img.width {
            total += img.get(x, y).as_dvec3() * dw;
        }
    }
    total
}

fn load_err(path: &Path) -> String {
    let e = EnvMap::load(path).expect_err("loading should fail").to_string();
    let name = path.file_name().unwrap().to_string_lossy().into_owned();
    assert!(e.contains(&name), "error does not name the file: {e}");
    e
}

#[test]
fn exr_float_round_trips_exactly() {
    let dir = Scratch::new("f32");
    let img = synthetic(32, 16);
    for name in ["map.exr", "MAP.EXR"] {
        let p = dir.path(name);
        write_exr(&p, &img, ExrPrecision::F32).unwrap();
        let env = EnvMap::load(&p).unwrap();
        assert_eq!(env.image(), &img, "{name}");
        assert_eq!((env.rotation_deg(), env.scale()), (0.0, 1.0));
    }
}

#[test]
fn exr_half_round_trips_within_half_precision() {
    let dir = Scratch::new("f16");
    let img = synthetic(32, 16);
    let p = dir.path("map_half.exr");
    write_exr(&p, &img, ExrPrecision::F16).unwrap();
    let back = EnvMap::load(&p).unwrap();
    let back = back.image();
    assert_eq!((back.width, back.height), (32, 16));
    let mut worst = 0.0f32;
    for (a, b) in back.data.iter().zip(&img.data) {
        // Half has an 11-bit significand: relative error ≤ 2⁻¹¹ for normal values; tiny values
        // (subnormal range below 6e-5) get an absolute tolerance.
        let err = ((*a - *b).abs() / b.abs().max(Vec3::splat(6.1e-5))).max_element();
        worst = worst.max(err);
    }
    assert!(worst <= 4.9e-4 + 1e-6, "worst relative error {worst}");
    // The file really is half: it differs from float somewhere.
    assert_ne!(back, &img);
}

#[test]
fn rgbe_round_trips_within_one_percent() {
    let dir = Scratch::new("rgbe");
    let img = synthetic(32, 16);
    for name in ["map.hdr", "map.pic"] {
        let p = dir.path(name);
        write_hdr(&p, &img).unwrap();
        let back = EnvMap::load(&p).unwrap();
        let back = back.image();
        assert_eq!((back.width, back.height), (32, 16));
        for (a, b) in back.data.iter().zip(&img.data) {
            // RGBE shares one exponent per texel: channel error is relative to the texel's max.
            assert!((*a - *b).abs().max_element() <= 0.01 * b.max_element(), "{name}: {a} vs {b}");
        }
    }
    // The `#?RGBE` signature many tools write is accepted as well as `#?RADIANCE`.
    let p = dir.path("map.hdr");
    let bytes = std::fs::read(&p).unwrap();
    let body = bytes.strip_prefix(b"#?RADIANCE").expect("image writes the #?RADIANCE signature");
    let alt = dir.path("alt_signature.hdr");
    std::fs::write(&alt, [b"#?RGBE".as_slice(), body].concat()).unwrap();
    assert_eq!(EnvMap::load(&alt).unwrap().image(), EnvMap::load(&p).unwrap().image());
}

#[test]
fn negative_texels_are_clamped_and_non_finite_ones_are_errors() {
    let dir = Scratch::new("values");
    let mut img = synthetic(16, 8);
    img.set(3, 2, Vec3::new(-0.5, 1.0, -2.0));
    let p = dir.path("ringing.exr");
    write_exr(&p, &img, ExrPrecision::F32).unwrap();
    let env = EnvMap::load(&p).unwrap();
    assert_eq!(env.image().get(3, 2), Vec3::new(0.0, 1.0, 0.0));
    assert_eq!(env.image().get(4, 2), img.get(4, 2));
    for (name, bad) in [("nan.exr", f32::NAN), ("inf.exr", f32::INFINITY)] {
        img.set(5, 1, Vec3::new(1.0, bad, 1.0));
        let p = dir.path(name);
        write_exr(&p, &img, ExrPrecision::F32).unwrap();
        load_err(&p);
    }
}

#[test]
fn shared_maps_load_finite_and_non_negative() {
    let maps = shared_maps();
    assert!(maps.len() >= 10, "expected the built-in env maps in {}, found {}", builtin().display(), maps.len());
    for p in &maps {
        let env = EnvMap::load(p).unwrap_or_else(|e| panic!("{e}"));
        let img = env.image();
        assert_eq!(img.width, 2 * img.height, "{}: lat-long maps are 2:1", p.display());
        assert!(img.data.iter().all(|t| t.is_finite() && t.min_element() >= 0.0), "{}", p.display());
        assert!(img.data.iter().any(|t| t.max_element() > 0.0), "{} is black", p.display());
    }
}

#[test]
fn light_grids_cover_four_pi_and_conserve_energy() {
    for (rows, cols) in [(16u32, 32u32), (8, 16)] {
        let total: f64 = (0..rows).map(|r| lat_long_solid_angle(r, rows, cols) as f64 * cols as f64).sum();
        assert!((total - 4.0 * PI).abs() < 1e-5, "{rows}×{cols}: {total}");
        // Every row's cells are equal, and the rows are symmetric about the equator (∝ sin θ).
        for r in 0..rows {
            let (a, b) = (lat_long_solid_angle(r, rows, cols), lat_long_solid_angle(rows - 1 - r, rows, cols));
            assert!((a - b).abs() <= 1e-6 * a, "{rows}×{cols} row {r}");
        }
    }
    let synthetic_env = EnvMap::from_image(synthetic(64, 32)).unwrap();
    let mut envs = vec![("synthetic".to_string(), synthetic_env)];
    for p in shared_maps().into_iter().take(3) {
        envs.push((p.display().to_string(), EnvMap::load(&p).unwrap()));
    }
    for (name, env) in envs {
        let expected = integral(env.image());
        for (rows, cols) in [(16u32, 32u32), (8, 16)] {
            for (deg, scale) in [(0.0f32, 1.0f32), (123.0, 0.25)] {
                let env = env.clone().with_rotation_deg(deg).unwrap().with_scale(scale).unwrap();
                let lights = env.to_directional_lights(rows, cols).unwrap();
                assert_eq!(lights.len(), (rows * cols) as usize);
                let sum: DVec3 = lights.iter().map(|l| l.irradiance.as_dvec3()).sum();
                let want = expected * scale as f64;
                let rel = ((sum - want).abs() / want.max(DVec3::splat(1e-12))).max_element();
                assert!(rel < 1e-4, "{name} {rows}×{cols} rot {deg}: {sum} vs {want}");
                assert!(lights.iter().all(|l| (l.direction.length() - 1.0).abs() < 1e-5));
            }
        }
    }
}

#[test]
fn rotation_by_90_degrees_turns_radiance_about_y() {
    let maps = [EnvMap::from_image(synthetic(64, 32)).unwrap(), EnvMap::load(&builtin().join("studio.hdr")).unwrap()];
    let back = Quat::from_rotation_y((-90f32).to_radians());
    for env in maps {
        let rotated = env.clone().with_rotation_deg(90.0).unwrap();
        for i in 0..200 {
            // Directions spread over the sphere (texel centres of a coarse grid, off the poles).
            let uv = Vec2::new(((i % 20) as f32 + 0.37) / 20.0, ((i / 20) as f32 + 0.5) / 10.0);
            let d = uv_to_direction(uv);
            let want = env.radiance(back * d);
            let got = rotated.radiance(d);
            let tol = 1e-4 * want.max_element().max(1.0);
            assert!((got - want).abs().max_element() <= tol, "d = {d}: {got} vs {want}");
        }
        // +90° about +Y (right handed) takes −Z to −X: the map's centre column now lies at −X.
        let centre = env.radiance(-Vec3::Z);
        assert!((rotated.radiance(-Vec3::X) - centre).abs().max_element() <= 1e-4 * centre.max_element().max(1.0));
    }
}

#[test]
fn bad_files_are_clear_errors_naming_the_file() {
    let dir = Scratch::new("bad");
    let img = synthetic(32, 16);
    // Truncated files: cut in the header and in the pixel data.
    for (name, write) in [
        ("cut.exr", &(|p: &Path, i: &RgbImage| write_exr(p, i, ExrPrecision::F32)) as &dyn Fn(&Path, &RgbImage) -> _),
        ("cut_half.exr", &|p: &Path, i: &RgbImage| write_exr(p, i, ExrPrecision::F16)),
        ("cut.hdr", &|p: &Path, i: &RgbImage| write_hdr(p, i)),
    ] {
        let p = dir.path(name);
        write(&p, &img).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        for keep in [bytes.len() / 2, bytes.len() - 7, 10] {
            std::fs::write(&p, &bytes[..keep]).unwrap();
            load_err(&p);
        }
    }
    // Not an image at all, under each extension; an empty file.
    for name in ["notes.exr", "notes.hdr", "empty.exr", "empty.hdr"] {
        let p = dir.path(name);
        let text: &[u8] = if name.starts_with("empty") { b"" } else { b"this is a text file, not an image\n" };
        std::fs::write(&p, text).unwrap();
        load_err(&p);
    }
    // A format the loader does not take, and paths that do not exist.
    let p = dir.path("map.jpg");
    std::fs::write(&p, b"\xff\xd8\xff\xe0").unwrap();
    let e = load_err(&p);
    assert!(e.contains(".exr") && e.contains(".hdr"), "{e}");
    load_err(&dir.path("missing.exr"));
    load_err(&dir.path("missing.hdr"));
    load_err(&dir.path("no_such_dir").join("map.exr"));
    // A map too small to be lat-long.
    let p = dir.path("one_texel.exr");
    write_exr(&p, &RgbImage::new(1, 1), ExrPrecision::F32).unwrap();
    load_err(&p);
}

/// The byte offset of an EXR header attribute's value (`name\0type\0size:i32` then the value).
fn attribute_value(bytes: &[u8], name: &str, kind: &str) -> (usize, usize) {
    let key = [name.as_bytes(), b"\0", kind.as_bytes(), b"\0"].concat();
    let at = bytes.windows(key.len()).position(|w| w == key.as_slice()).unwrap_or_else(|| panic!("no {name}"));
    let size_at = at + key.len();
    let size = i32::from_le_bytes(bytes[size_at..size_at + 4].try_into().unwrap()) as usize;
    (size_at + 4, size)
}

#[test]
fn exr_with_an_undecodable_compression_is_a_clear_error() {
    // exr 1.7x decodes every OpenEXR compression except HTJ2K (codes 10 and 11), so a valid file
    // whose header says HTJ2K32 (32 scan lines per block, one block for 16 rows, like ZIP16 here)
    // has a well-formed offset table but pixel blocks the decoder cannot read.
    let dir = Scratch::new("htj2k");
    // A smooth image, so that ZIP really compresses (uncompressible blocks are stored raw, and
    // raw blocks are read whatever the header says).
    let img = RgbImage::filled(32, 16, Vec3::new(1.0, 0.5, 0.25));
    let p = dir.path("htj2k.exr");
    write_exr(&p, &img, ExrPrecision::F16).unwrap();
    let mut bytes = std::fs::read(&p).unwrap();
    let (at, size) = attribute_value(&bytes, "compression", "compression");
    assert_eq!(size, 1);
    assert!(matches!(bytes[at], 2 | 3), "expected ZIP, found compression code {}", bytes[at]);
    bytes[at] = 11;
    std::fs::write(&p, &bytes).unwrap();
    let e = load_err(&p);
    assert!(e.to_lowercase().contains("compression"), "{e}");
}

#[test]
fn exr_without_rgb_channels_is_a_clear_error() {
    // Rename channel R to Y (the channel list stays sorted: B, G, Y): a valid EXR with no red.
    let dir = Scratch::new("channels");
    let p = dir.path("no_red.exr");
    write_exr(&p, &synthetic(16, 8), ExrPrecision::F32).unwrap();
    let mut bytes = std::fs::read(&p).unwrap();
    let (at, size) = attribute_value(&bytes, "channels", "chlist");
    // Each entry: name\0, pixel type i32, pLinear u8, 3 reserved, x/y sampling i32; then \0.
    let (mut i, mut renamed) = (at, false);
    while bytes[i] != 0 && i < at + size {
        let end = i + bytes[i..].iter().position(|&b| b == 0).unwrap();
        if &bytes[i..end] == b"R" {
            bytes[i] = b'Y';
            renamed = true;
        }
        i = end + 1 + 16;
    }
    assert!(renamed, "the written EXR has no R channel to rename");
    std::fs::write(&p, &bytes).unwrap();
    let e = load_err(&p);
    // The loader says what it needed; and it failed on the channels, not on a damaged file.
    assert!(e.contains("RGB") && !e.contains("missing bytes"), "{e}");
}
