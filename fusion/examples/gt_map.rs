//! Builds a Gaussian map from a dataset's ground truth (RGB-D back-projection of every K-th
//! frame at pixel stride S) and writes `RUN/map.ply` and `RUN/traj_est.txt` (the ground-truth
//! trajectory): a reference run for `mipslam eval`, before any SLAM has made one.
//!
//! `cargo run --release --example gt_map -- SEQ RUN [K=20] [S=2]`

use anyhow::Context;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        anyhow::bail!("usage: gt_map SEQ RUN [every-kth-frame=20] [pixel-stride=2]");
    }
    let k: usize = args.get(3).map_or(Ok(20), |s| s.parse()).context("K")?;
    let s: u32 = args.get(4).map_or(Ok(2), |s| s.parse()).context("S")?;
    let seq = datasets_synth::Sequence::open(std::path::Path::new(&args[1]))?;
    let run = std::path::PathBuf::from(&args[2]);
    std::fs::create_dir_all(&run)?;
    let kk = seq.intrinsics;
    let mut g = splat::gaussians::Gaussians::default();
    for f in seq.frames.iter().step_by(k.max(1)) {
        let fr = seq.frame(f.index)?;
        let c2w = fusion::eval::to_pose(&f.c2w.context("no pose")?);
        splat::init::from_rgbd(
            &fr.rgb,
            &fr.depth,
            kk.width,
            kk.height,
            (kk.fx, kk.fy, kk.cx, kk.cy),
            &c2w,
            s,
            &mut g,
        );
    }
    datasets_synth::files::write_atomic(&run.join("map.ply"), &splat::ply::write(&g))?;
    std::fs::copy(seq.root.join("traj.txt"), run.join("traj_est.txt"))?;
    println!(
        "gt_map: {} Gaussians from {} frames -> {}",
        g.len(),
        seq.len().div_ceil(k.max(1)),
        run.display()
    );
    Ok(())
}
