//! `mipslam render`: render a 3DGS map (INRIA PLY or KHR_gaussian_splatting .glb) at one camera into PNG and float EXR images.
//! Renders with the WGSL rasterizer (lavapipe or a GPU) by default, or with the f64 CPU
//! reference (`--renderer cpu`), the oracle the WGSL path is tested against.

use anyhow::{Context, bail};
use clap::Args;
use datasets_synth::files;
use splat::lie::Pose;
use splat::raster::{AntiAliasing, Camera, RasterParams, cpu};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `mipslam render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// The map: an INRIA 3DGS PLY file or a KHR_gaussian_splatting .glb.
    map: PathBuf,
    /// Image width, pixels.
    #[arg(long)]
    width: u32,
    /// Image height, pixels.
    #[arg(long)]
    height: u32,
    /// Focal length x, pixels.
    #[arg(long)]
    fx: f64,
    /// Focal length y, pixels.
    #[arg(long)]
    fy: f64,
    /// Principal point x, pixels (default (width − 1)/2).
    #[arg(long)]
    cx: Option<f64>,
    /// Principal point y, pixels (default (height − 1)/2).
    #[arg(long)]
    cy: Option<f64>,
    /// Camera-to-world pose, 16 numbers row-major (OpenCV camera axes).
    #[arg(long, allow_hyphen_values = true)]
    c2w: String,
    /// Anti-aliasing: eaa, mip or point.
    #[arg(long, default_value = "eaa")]
    aa: String,
    /// Each Gaussian's depth planar across its footprint (a map trained with `planar_depth`);
    /// default: its centre's depth.
    #[arg(long)]
    planar_depth: bool,
    /// Output directory: rgb.png, rgb.exr, depth.exr (α-weighted depth), alpha.exr.
    #[arg(long)]
    out: PathBuf,
    /// Rasterizer: gpu (the WGSL path) or cpu (the f64 reference).
    #[arg(long, default_value = "gpu")]
    renderer: String,
}

/// Converts a c2w matrix to the rasterizer's world-to-camera pose.
pub fn world_to_camera(c2w: &glam::DMat4) -> anyhow::Result<Pose> {
    let m = nalgebra::Matrix4::from_column_slice(&c2w.to_cols_array());
    let r = m.fixed_view::<3, 3>(0, 0).into_owned();
    let rot = nalgebra::Rotation3::from_matrix_eps(&r, 1e-9, 50, nalgebra::Rotation3::identity());
    if (rot.matrix() - r).abs().max() > 1e-4 {
        bail!("--c2w: the rotation part is not a rotation matrix");
    }
    let t = nalgebra::Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    Ok(Pose::from_parts(t, nalgebra::UnitQuaternion::from_rotation_matrix(&rot)).inverse())
}

/// Reads a map, INRIA PLY or KHR_gaussian_splatting .glb (told apart by their magic bytes), with
/// an error naming the file.
pub fn read_map(path: &Path) -> anyhow::Result<splat::gaussians::Gaussians> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    if bytes.starts_with(b"glTF") {
        fusion::glb::read::read(&bytes).with_context(|| format!("parsing {}", path.display()))
    } else {
        splat::ply::read(&bytes).with_context(|| format!("parsing {}", path.display()))
    }
}

/// Runs `mipslam render`.
pub fn run(a: RenderArgs) -> anyhow::Result<()> {
    let aa: AntiAliasing = a.aa.parse().map_err(anyhow::Error::msg)?;
    if a.width == 0
        || a.height == 0
        || a.width
            .checked_mul(a.height)
            .is_none_or(|p| p > 16384 * 16384)
    {
        bail!(
            "--width {} --height {}: both must be positive and width·height at most 16384²",
            a.width,
            a.height
        );
    }
    if !(a.fx.is_finite() && a.fy.is_finite() && a.fx > 0.0 && a.fy > 0.0) {
        bail!(
            "--fx {} --fy {}: focal lengths must be positive and finite",
            a.fx,
            a.fy
        );
    }
    let g = read_map(&a.map)?;
    let cam = Camera {
        width: a.width,
        height: a.height,
        fx: a.fx,
        fy: a.fy,
        cx: a.cx.unwrap_or((f64::from(a.width) - 1.0) / 2.0),
        cy: a.cy.unwrap_or((f64::from(a.height) - 1.0) / 2.0),
        world_to_camera: world_to_camera(&super::parse_c2w(&a.c2w)?)?,
    };
    let params = RasterParams {
        aa,
        planar_depth: a.planar_depth,
        ..Default::default()
    };
    let start = Instant::now();
    let (out, which) = match a.renderer.as_str() {
        "cpu" => (cpu::render(&g, &cam, &params)?, "CPU reference".to_string()),
        "gpu" => {
            let ctx = splat::gpu::GpuContext::for_process()
                .context("GPU context for rendering (--renderer cpu avoids it)")?;
            let r = splat::raster::gpu::GpuRasterizer::new(&ctx);
            (
                r.render(&ctx, &g, &cam, &params)?,
                format!("WGSL on {}", ctx.describe()),
            )
        }
        other => bail!("--renderer {other}: expected gpu or cpu"),
    };
    let secs = start.elapsed().as_secs_f64();
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let (w, h) = (a.width, a.height);
    files::write_atomic(
        &a.out.join("rgb.png"),
        &files::encode_rgb_png(w, h, &out.rgb),
    )?;
    let ch: Vec<Vec<f32>> = (0..3)
        .map(|c| out.rgb.iter().map(|p| p[c]).collect())
        .collect();
    let exr = |chans: &[(&str, &[f32])]| files::encode_exr(w, h, chans).map_err(anyhow::Error::msg);
    files::write_atomic(
        &a.out.join("rgb.exr"),
        &exr(&[("R", &ch[0]), ("G", &ch[1]), ("B", &ch[2])])?,
    )?;
    files::write_atomic(&a.out.join("depth.exr"), &exr(&[("Y", &out.depth)])?)?;
    files::write_atomic(&a.out.join("alpha.exr"), &exr(&[("Y", &out.alpha)])?)?;
    println!(
        "render: {} Gaussians ({} invalid skipped) at {w}x{h}, {aa:?}, {which} in {secs:.2} s -> {}",
        g.len(),
        out.invalid,
        a.out.display()
    );
    Ok(())
}
