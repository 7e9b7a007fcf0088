//! A quick preview renderer: z-buffered rasterisation of one or more triangle meshes with a
//! pinhole [`Camera`] (OpenCV convention), Lambert shading from a key light near the camera plus
//! a fill light and ambient, albedo from the skin maps when given. Linear RGB out; write it with
//! `rh_core::io::write_rgb` (PNG is tone-mapped and sRGB-encoded).

use std::path::Path;

use glam::{Vec2, Vec3};
use rh_core::{Camera, RgbImage, TriMesh};

use crate::error::Result;
use crate::skin_maps::SkinMaps;

/// One mesh to draw: its albedo comes from `skin` (UV lookup) when given, else `color`.
#[derive(Clone, Copy)]
pub struct PreviewItem<'a> {
    pub mesh: &'a TriMesh,
    pub skin: Option<&'a SkinMaps>,
    pub color: Vec3,
}

impl<'a> PreviewItem<'a> {
    pub fn new(mesh: &'a TriMesh, skin: Option<&'a SkinMaps>) -> Self {
        PreviewItem { mesh, skin, color: Vec3::new(0.6, 0.45, 0.38) }
    }
}

/// Background colour (linear).
pub const PREVIEW_BACKGROUND: Vec3 = Vec3::new(0.05, 0.06, 0.08);

/// A camera that frames all meshes, looking from `direction` (world, towards the scene) with
/// world `up` appearing up.
pub fn framing_camera(meshes: &[&TriMesh], direction: Vec3, up: Vec3, width: u32, height: u32) -> Result<Camera> {
    let b = meshes.iter().fold(rh_core::Aabb::EMPTY, |b, m| b.union(m.bounds()));
    let (center, radius) = if b.is_empty() { (Vec3::ZERO, 0.1) } else { (b.center(), 0.5 * b.extent().length()) };
    let fov = 30.0f32;
    let aspect = (width as f32 / height.max(1) as f32).min(1.0);
    let dist = radius.max(1e-3) / ((0.5 * fov.to_radians()).tan() * aspect) * 1.05;
    let dir = direction.try_normalize().unwrap_or(Vec3::NEG_Z);
    Ok(Camera::look_at(center - dir * dist, center, up, fov, width, height)?)
}

/// Renders the items; pixels no triangle covers get [`PREVIEW_BACKGROUND`].
pub fn render_preview(items: &[PreviewItem], camera: &Camera) -> RgbImage {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut depth = vec![f32::INFINITY; w * h];
    let mut img = RgbImage::filled(camera.width, camera.height, PREVIEW_BACKGROUND);
    let eye = camera.origin();
    let cam_right = camera.rotation.row(0);
    let cam_down = camera.rotation.row(1);
    let cam_fwd = camera.rotation.row(2);
    let key = (-cam_fwd - 0.6 * cam_down + 0.4 * cam_right).normalize();
    let fill = (-cam_fwd + 0.5 * cam_down - 0.7 * cam_right).normalize();
    for item in items {
        let m = item.mesh;
        let cam: Vec<Vec3> = m.positions.iter().map(|&p| camera.to_camera(p)).collect();
        let has_uv = item.skin.is_some() && m.uv_triangles.len() == m.triangles.len();
        for (t, tri) in m.triangles.iter().enumerate() {
            let c = tri.map(|v| cam[v as usize]);
            if c.iter().any(|p| p.z < 1e-4) {
                continue;
            }
            let s = c.map(|p| Vec2::new(camera.fx * p.x / p.z + camera.cx, camera.fy * p.y / p.z + camera.cy));
            let area = (s[1] - s[0]).perp_dot(s[2] - s[0]);
            if area.abs() < 1e-12 {
                continue;
            }
            let lo = s[0].min(s[1]).min(s[2]).floor().max(Vec2::ZERO);
            let hi = s[0].max(s[1]).max(s[2]).ceil().min(Vec2::new(w as f32, h as f32));
            if lo.x >= hi.x || lo.y >= hi.y {
                continue;
            }
            let n = tri.map(|v| m.normals.get(v as usize).copied().unwrap_or(Vec3::Z));
            let uv = if has_uv { m.uv_corners(t) } else { [Vec2::ZERO; 3] };
            let inv_z = c.map(|p| 1.0 / p.z);
            for y in lo.y as usize..hi.y as usize {
                for x in lo.x as usize..hi.x as usize {
                    let q = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                    let b0 = (s[2] - s[1]).perp_dot(q - s[1]) / area;
                    let b1 = (s[0] - s[2]).perp_dot(q - s[2]) / area;
                    let b2 = 1.0 - b0 - b1;
                    if b0 < 0.0 || b1 < 0.0 || b2 < 0.0 {
                        continue;
                    }
                    // Perspective-correct weights.
                    let pw = [b0 * inv_z[0], b1 * inv_z[1], b2 * inv_z[2]];
                    let sum = pw[0] + pw[1] + pw[2];
                    let z = 1.0 / sum;
                    let i = y * w + x;
                    if z >= depth[i] {
                        continue;
                    }
                    depth[i] = z;
                    let wts = pw.map(|v| v / sum);
                    let mut nn = (n[0] * wts[0] + n[1] * wts[1] + n[2] * wts[2]).normalize_or(Vec3::Z);
                    let p_world = {
                        let pc = c[0] * wts[0] + c[1] * wts[1] + c[2] * wts[2];
                        camera.rotation.transpose() * (pc - camera.translation)
                    };
                    let view = (eye - p_world).normalize_or_zero();
                    if nn.dot(view) < 0.0 {
                        nn = -nn;
                    }
                    let albedo = match item.skin {
                        Some(sk) if has_uv => sk.albedo_at(uv[0] * wts[0] + uv[1] * wts[1] + uv[2] * wts[2]),
                        _ => item.color,
                    };
                    let light = 0.22 + 0.85 * nn.dot(key).max(0.0) + 0.3 * nn.dot(fill).max(0.0);
                    img.data[i] = albedo * light;
                }
            }
        }
    }
    img
}

/// Renders and writes a preview PNG (atomic write).
pub fn write_preview(path: &Path, items: &[PreviewItem], camera: &Camera) -> Result<()> {
    let img = render_preview(items, camera);
    rh_core::io::write_rgb(path, &img)?;
    Ok(())
}
