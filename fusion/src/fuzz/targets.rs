//! The fuzz targets: each reader of the project's file formats with the valid seed input its
//! mutants start from (made here, or written into the fuzzer's work folder and read back).

use super::Target;
use radio::rng::Rng;
use std::path::{Path, PathBuf};

fn file_target(
    name: &'static str,
    file: PathBuf,
    text: bool,
    read: impl Fn(&Path) -> Result<(), String> + 'static,
) -> anyhow::Result<Target> {
    let seed =
        std::fs::read(&file).map_err(|e| anyhow::anyhow!("fuzz seed {}: {e}", file.display()))?;
    let original = seed.clone();
    Ok(Target {
        name,
        seed,
        text,
        parse: Box::new(move |bytes| {
            std::fs::write(&file, bytes).map_err(|e| format!("writing the input: {e}"))?;
            let r = read(&file);
            // Put the valid file back for the next target that reads the same folder.
            std::fs::write(&file, &original).map_err(|e| format!("restoring: {e}"))?;
            r
        }),
    })
}

fn g2o_se3_text(n: usize) -> String {
    let mut t = String::new();
    for i in 0..n {
        let a = i as f64 * 0.3;
        t.push_str(&format!(
            "VERTEX_SE3:QUAT {i} {:.4} {:.4} 0.1 0 0 {:.6} {:.6}\n",
            a.cos() * 2.0,
            a.sin() * 2.0,
            (a / 2.0).sin(),
            (a / 2.0).cos()
        ));
    }
    let info = "100 0 0 0 0 0 100 0 0 0 0 100 0 0 0 400 0 0 400 0 400";
    for i in 0..n {
        let j = (i + 1) % n;
        t.push_str(&format!(
            "EDGE_SE3:QUAT {i} {j} 0.6 0.05 0 0 0 0.149 0.989 {info}\n"
        ));
    }
    t
}

fn g2o_se2_text(n: usize) -> String {
    let mut t = String::new();
    for i in 0..n {
        t.push_str(&format!("VERTEX_SE2 {i} {:.3} 0 0\n", i as f64 * 0.5));
    }
    for i in 1..n {
        t.push_str(&format!(
            "EDGE_SE2 {} {i} 0.5 0 0 100 0 0 100 0 400\n",
            i - 1
        ));
    }
    t.push_str(&format!(
        "EDGE_SE2 0 {} {:.1} 0 0 50 0 0 50 0 200\n",
        n - 1,
        (n - 1) as f64 * 0.5
    ));
    t
}

/// The targets, their seeds made in `work` (a folder the fuzzer may write).
pub fn targets(work: &Path) -> anyhow::Result<Vec<Target>> {
    std::fs::create_dir_all(work)?;
    let mut out = Vec::new();
    for make in TARGET_GROUPS {
        out.extend(make(work)?);
    }
    Ok(out)
}

/// Makes a group of targets, their seeds made in the given folder.
type TargetGroup = fn(&Path) -> anyhow::Result<Vec<Target>>;

/// The target groups, in the order the fuzzer runs them.
const TARGET_GROUPS: [TargetGroup; 6] = [
    gaussian_targets,
    g2o_targets,
    sequence_targets,
    measurement_targets,
    exr_targets,
    slam_targets,
];

/// A PLY of random Gaussians, and a .glb with the same Gaussians.
fn gaussian_targets(_work: &Path) -> anyhow::Result<Vec<Target>> {
    let mut out = Vec::new();
    let mut rng = Rng::new(7, 0xF022);
    // PLY of random Gaussians.
    let mut g = splat::gaussians::Gaussians::default();
    for _ in 0..24 {
        let mut r = || rng.range(-1.0, 1.0) as f32;
        g.push(
            [r(), r(), r() + 2.0],
            [r() - 3.0, r() - 3.0, r() - 3.0],
            [1.0, r(), r(), r()],
            r(),
            [r().abs(), r().abs(), r().abs()],
        );
    }
    out.push(Target {
        name: "ply",
        seed: splat::ply::write(&g),
        text: false,
        parse: Box::new(|b| splat::ply::read(b).map(|_| ()).map_err(|e| e.to_string())),
    });
    // .glb with the same Gaussians.
    let scene = crate::glb::write::MapScene {
        gaussians: g.clone(),
        frame: crate::glb::SourceFrame::ZUpWorld,
        polylines: Vec::new(),
        cameras: Vec::new(),
        markers: Vec::new(),
        walls: Vec::new(),
        extras: serde_json::Map::new(),
    };
    out.push(Target {
        name: "glb",
        seed: crate::glb::write::write(&scene)?,
        text: false,
        parse: Box::new(|b| {
            crate::glb::read::read(b)
                .map(|_| ())
                .map_err(|e| e.to_string())
        }),
    });
    Ok(out)
}

/// g2o, SE(3) and SE(2), both read modes.
fn g2o_targets(_work: &Path) -> anyhow::Result<Vec<Target>> {
    let mut out = Vec::new();
    for (name, text) in [("g2o-se3", g2o_se3_text(12)), ("g2o-se2", g2o_se2_text(10))] {
        out.push(Target {
            name,
            seed: text.into_bytes(),
            text: true,
            parse: Box::new(|b| {
                let t = String::from_utf8_lossy(b);
                let mut opts = splat::pgo::g2o::ReadOptions::default();
                let lenient = splat::pgo::g2o::read_with(&t, &opts).map(|_| ());
                opts.strict = true;
                let _ = splat::pgo::g2o::read_with(&t, &opts);
                lenient.map_err(|e| e.to_string())
            }),
        });
    }
    Ok(out)
}

/// A tiny synthetic sequence with its radio channel (made in `work` once): its files are the
/// seeds of the sequence and radio readers.
fn sequence_targets(work: &Path) -> anyhow::Result<Vec<Target>> {
    use datasets_synth::dataset::{SynthConfig, synthesize};
    let mut out = Vec::new();
    let seq = work.join("seq");
    if !seq.join("cam_params.json").is_file() {
        let cfg = SynthConfig {
            frames: 2,
            scale: 0.05,
            spp: 1,
            ..SynthConfig::default()
        };
        synthesize(&cfg, &seq, true, &mut |_, _| true)?;
    }
    let open_seq = |root: PathBuf| {
        move |_: &Path| -> Result<(), String> {
            let s = datasets_synth::Sequence::open(&root).map_err(|e| e.to_string())?;
            for i in 0..s.len().min(2) {
                s.frame(i).map_err(|e| e.to_string())?;
            }
            Ok(())
        }
    };
    out.push(file_target(
        "cam_params.json",
        seq.join("cam_params.json"),
        true,
        open_seq(seq.clone()),
    )?);
    out.push(file_target(
        "replica traj.txt",
        seq.join("traj.txt"),
        true,
        open_seq(seq.clone()),
    )?);
    out.push(file_target(
        "tum trajectory",
        seq.join("groundtruth.txt"),
        true,
        |p| {
            datasets_synth::sequence::read_tum_trajectory(p)
                .map(|_| ())
                .map_err(|e| e.to_string())
        },
    )?);
    let depth = std::fs::read_dir(seq.join("results"))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .find(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("depth"))
        })
        .ok_or_else(|| anyhow::anyhow!("fuzz: no depth PNG in {}", seq.display()))?;
    out.push(file_target(
        "depth png",
        depth,
        false,
        open_seq(seq.clone()),
    )?);
    let read_radio = |root: PathBuf| {
        move |_: &Path| -> Result<(), String> {
            datasets_synth::radio::RadioDataset::read(&root)
                .map(|_| ())
                .map_err(|e| e.to_string())
        }
    };
    for (name, file, text) in [
        ("radio config.json", "config.json", true),
        ("cfr.json", "cfr.json", true),
        ("cfr.bin", "cfr.bin", false),
        ("paths.json", "paths.json", true),
    ] {
        out.push(file_target(
            name,
            seq.join("radio").join(file),
            text,
            read_radio(seq.clone()),
        )?);
    }
    Ok(out)
}

/// A radio measurement file.
fn measurement_targets(work: &Path) -> anyhow::Result<Vec<Target>> {
    let meas = radio::measurement::Measurements {
        dimension: 3,
        anchors: vec![radio::measurement::Anchor {
            id: 0,
            position: glam::DVec3::new(0.5, 0.5, 2.1),
        }],
        frames: (0..3)
            .map(|f| radio::measurement::Frame {
                frame: f,
                timestamp: f as f64 / 30.0,
                orientation: Some(glam::DQuat::IDENTITY),
                measurements: (0..3)
                    .map(|k| radio::Measurement {
                        pa: 0,
                        distance: 1.0 + k as f64,
                        var_distance: 1e-4,
                        aoa: Some(radio::measurement::Aoa {
                            az: 0.3 * k as f64,
                            el: 0.1,
                            var_az: 1e-3,
                            var_el: 1e-3,
                        }),
                        amplitude: Some(0.5),
                    })
                    .collect(),
            })
            .collect(),
    };
    let meas_path = work.join("measurements.json");
    datasets_synth::files::write_atomic(&meas_path, meas.to_json().as_bytes())
        .map_err(|e| anyhow::anyhow!("{}: {e}", meas_path.display()))?;
    Ok(vec![file_target(
        "measurements.json",
        meas_path,
        true,
        |p| {
            radio::measurement::Measurements::read(p)
                .map(|_| ())
                .map_err(|e| e.to_string())
        },
    )?])
}

/// An EXR depth image.
fn exr_targets(work: &Path) -> anyhow::Result<Vec<Target>> {
    let vals: Vec<f32> = (0..48).map(|i| i as f32 * 0.1).collect();
    let exr = datasets_synth::files::encode_exr(8, 6, &[("Y", &vals)])
        .map_err(|e| anyhow::anyhow!("fuzz: EXR seed: {e}"))?;
    let exr_path = work.join("depth.exr");
    std::fs::write(&exr_path, exr)?;
    Ok(vec![file_target("exr", exr_path, false, |p| {
        datasets_synth::files::read_exr_channel(p, "Y")
            .map(|_| ())
            .map_err(|e| e.to_string())
    })?])
}

/// A SLAM configuration and a checkpoint.
fn slam_targets(_work: &Path) -> anyhow::Result<Vec<Target>> {
    let mut out = Vec::new();
    let config = splat::slam::SlamConfig::default();
    out.push(Target {
        name: "slam config",
        seed: serde_json::to_vec_pretty(&config)?,
        text: true,
        parse: Box::new(|b| {
            serde_json::from_slice::<splat::slam::SlamConfig>(b)
                .map(|_| ())
                .map_err(|e| e.to_string())
        }),
    });
    let k = datasets_synth::camera::Intrinsics::replica_scaled(0.05);
    let cam = crate::eval::camera_at(&k, &splat::lie::Pose::identity());
    let slam = splat::slam::Slam::new(config, cam).map_err(|e| anyhow::anyhow!("{e}"))?;
    let np = (k.width * k.height) as usize;
    out.push(Target {
        name: "slam checkpoint",
        seed: serde_json::to_vec_pretty(&slam.checkpoint())?,
        text: true,
        parse: Box::new(move |b| {
            let c: splat::slam::Checkpoint =
                serde_json::from_slice(b).map_err(|e| e.to_string())?;
            let images = move |_: usize| {
                Ok(splat::map::KeyframeImages {
                    rgb: vec![[0.5; 3]; np],
                    depth: vec![1.0; np],
                })
            };
            splat::slam::Slam::restore(c, cam, Default::default(), std::sync::Arc::new(images))
                .map(|_| ())
                .map_err(|e| e.to_string())
        }),
    });
    Ok(out)
}
