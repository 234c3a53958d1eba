//! `mipslam bench`: benchmarks that print their figures with the problem size and a baseline
//! measured in the same run (a ratio is stable on a noisy machine; an absolute time is not).

mod export;
mod fuzz;
mod pgo;
mod raster;

use clap::{Args, Subcommand};
use export::ExportBench;
use fuzz::FuzzBench;
use pgo::PgoBench;
use raster::RasterBench;

/// Arguments of `mipslam bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: BenchWhat,
}

#[derive(Debug, Subcommand)]
enum BenchWhat {
    /// Levenberg–Marquardt on g2o benchmark graphs, and the Fiedler value of a 10k-vertex graph.
    Pgo(PgoBench),
    /// Rasterizer forward and backward, WGSL (lavapipe or GPU) beside the CPU reference.
    Raster(RasterBench),
    /// 2D BP-SLAM on the reference implementation's own scenario and measurements, beside the
    /// reference's published figures and our filter in the reference's algorithmic mode.
    Radio(crate::cli::bench_radio::RadioBench),
    /// RSS fingerprinting on synthetic sequences: sweeps of grid spacing, shadowing σ, the
    /// number of base stations and k.
    Fingerprint(crate::cli::bench_radio::FingerprintBench),
    /// The .glb writer and reader on N Gaussians on room0's surfaces, beside the PLY writer.
    Export(ExportBench),
    /// Mutation fuzzing of every file reader (PLY, .glb, g2o, TUM, Replica, cam_params.json,
    /// depth PNG, the radio channel files, measurements, EXR, SLAM config and checkpoint):
    /// every input must give Ok or a clear error, never a panic, a hang or a memory blow-up.
    Fuzz(FuzzBench),
}

/// Runs `mipslam bench`.
pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    match args.what {
        BenchWhat::Pgo(b) => pgo::bench_pgo(&b),
        BenchWhat::Raster(b) => raster::bench_raster(&b),
        BenchWhat::Radio(b) => crate::cli::bench_radio::run(&b),
        BenchWhat::Fingerprint(b) => crate::cli::bench_radio::run_fingerprint(&b),
        BenchWhat::Export(b) => export::bench_export(&b),
        BenchWhat::Fuzz(b) => fuzz::bench_fuzz(&b),
    }
}

/// Gaussians on the surfaces of room0 seen from one camera: positions from the ground-truth
/// depth of a 300×170 view (random pixels, sub-pixel jitter), colours from its image, σ about
/// 1.5 px at 300×170, random orientation, anisotropy and opacity. Deterministic.
pub(super) fn room_gaussians(
    n: usize,
) -> anyhow::Result<(splat::gaussians::Gaussians, glam::DMat4)> {
    let scene = datasets_synth::Scene::preset("room0", 1)?;
    let poses = datasets_synth::trajectory::generate(&scene, 1, 1, &Default::default())?;
    let c2w = poses[0];
    let k = datasets_synth::Intrinsics::replica_scaled(0.25);
    let view = datasets_synth::render(
        &scene,
        &k,
        &c2w,
        &datasets_synth::RenderOptions {
            spp: 1,
            seed: 1,
            jitter: false,
        },
    );
    let pose = fusion::eval::to_pose(&c2w);
    let mut s = splat::rng::Lcg::new(12345);
    let mut rnd = || s.uniform();
    let mut g = splat::gaussians::Gaussians::default();
    for _ in 0..n {
        let (u, v) = (rnd() * f64::from(k.width), rnd() * f64::from(k.height));
        let i = (v as usize).min(k.height as usize - 1) * k.width as usize
            + (u as usize).min(k.width as usize - 1);
        let z = f64::from(view.depth[i]);
        let pc =
            nalgebra::Point3::from(splat::raster::back_project(k.fx, k.fy, k.cx, k.cy, u, v, z));
        let pw = pose * pc;
        let sigma = 1.5 * z / k.fx;
        let an = 1.0 + 3.0 * rnd();
        let ls = [
            (sigma * an).ln() as f32,
            (sigma).ln() as f32,
            (sigma / an).ln() as f32,
        ];
        let q = [
            rnd() as f32 - 0.5,
            rnd() as f32 - 0.5,
            rnd() as f32 - 0.5,
            rnd() as f32 - 0.5,
        ];
        g.push(
            [pw.x as f32, pw.y as f32, pw.z as f32],
            ls,
            q,
            (4.0 * rnd() - 1.0) as f32,
            view.rgb[i],
        );
    }
    Ok((g, c2w))
}
