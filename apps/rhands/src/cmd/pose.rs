//! `rhands pose`: write a posed hand mesh (and optionally a preview), or list the named poses.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use glam::Vec3;
use rh_hand::preview::{PreviewItem, framing_camera, write_preview};
use rh_hand::{HandModel, Pose, RootTransform, Side};

/// Pose a hand and write the mesh: positions, normals and UVs, the same topology for every pose.
///
/// Output format by extension: `.obj` (face-varying UVs), `.ply`, `.glb` (vertices split at UV
/// seams, since glTF attributes are per vertex). The mesh is in the canonical hand frame (metres;
/// wrist at the origin, middle finger +y, palm +z) moved by the optional root transform.
#[derive(clap::Args)]
pub struct Args {
    /// List the named poses and exit.
    #[arg(long)]
    list: bool,
    /// Which hand.
    #[arg(long, value_enum, default_value_t = HandSide::Right)]
    hand: HandSide,
    /// `procedural` (the built-in subject 0), `procedural:N` (subject preset N) or a skinned
    /// glTF 2.0 hand (.glb/.gltf).
    #[arg(long, default_value = "procedural")]
    subject: String,
    /// A named pose (see --list).
    #[arg(long, conflicts_with = "theta")]
    pose: Option<String>,
    /// A JSON file with exactly 25 joint angles in radians (see crates/rh-hand/src/pose.rs).
    #[arg(long)]
    theta: Option<PathBuf>,
    /// Root rotation as XYZ Euler angles in degrees, e.g. `--root-deg 0,90,0`.
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    root_deg: Option<Vec3>,
    /// Root translation in metres, e.g. `--translate 0,0,0.1`.
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    translate: Option<Vec3>,
    /// Output mesh: .obj, .ply or .glb.
    #[arg(long, required_unless_present = "list")]
    out: Option<PathBuf>,
    /// Also write a shaded preview PNG of the posed hand (seen from the palm side).
    #[arg(long)]
    preview: Option<PathBuf>,
}

/// Hand side on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum HandSide {
    Right,
    Left,
}

impl From<HandSide> for Side {
    fn from(s: HandSide) -> Side {
        match s {
            HandSide::Right => Side::Right,
            HandSide::Left => Side::Left,
        }
    }
}

/// Parses "x,y,z" into finite numbers.
pub fn parse_vec3(s: &str) -> std::result::Result<Vec3, String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|p| p.trim().parse::<f32>().map_err(|e| format!("{p:?}: {e}")))
        .collect::<std::result::Result<_, _>>()?;
    match v[..] {
        [x, y, z] if x.is_finite() && y.is_finite() && z.is_finite() => Ok(Vec3::new(x, y, z)),
        _ => Err(format!("expected three finite numbers x,y,z, got {s:?}")),
    }
}

/// The pose from `--pose NAME` or `--theta FILE` (rest when neither is given).
pub fn resolve_pose(name: Option<&str>, theta: Option<&Path>) -> Result<Pose> {
    Ok(match (name, theta) {
        (Some(n), _) => Pose::named(n)?,
        (None, Some(p)) => Pose::from_json_file(p)?,
        (None, None) => Pose::rest(),
    })
}

/// Checks an output path's extension before any work is done.
pub fn check_mesh_extension(path: &Path) -> Result<()> {
    match path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
        Some("obj" | "ply" | "glb") => Ok(()),
        _ => bail!("{}: unsupported mesh format (expected .obj, .ply or .glb)", path.display()),
    }
}

pub fn run(args: Args) -> Result<()> {
    if args.list {
        for name in rh_hand::pose_names() {
            println!("{name}");
        }
        return Ok(());
    }
    // `required_unless_present = "list"` guarantees --out here.
    let out = args.out.as_deref().context("--out is required")?;
    check_mesh_extension(out)?;
    if let Some(p) = &args.preview
        && p.extension().and_then(|e| e.to_str()) != Some("png")
    {
        bail!("{}: the preview must be a .png", p.display());
    }
    let pose = resolve_pose(args.pose.as_deref(), args.theta.as_deref())?;
    let model = HandModel::load(&args.subject, args.hand.into())?;
    let root = RootTransform::from_euler_deg(
        args.root_deg.unwrap_or(Vec3::ZERO).to_array(),
        args.translate.unwrap_or(Vec3::ZERO),
    );
    let mesh = model.pose(&pose, &root);
    rh_hand::export::write_mesh(out, &mesh)?;
    if let Some(p) = &args.preview {
        let cam = framing_camera(&[&mesh], Vec3::NEG_Z, Vec3::Y, 512, 512)?;
        write_preview(p, &[PreviewItem::new(&mesh, Some(model.skin()))], &cam)?;
    }
    println!(
        "{}: {} vertices, {} triangles ({} hand, subject {})",
        out.display(),
        mesh.positions.len(),
        mesh.triangles.len(),
        model.side().name(),
        model.name()
    );
    Ok(())
}
