//! The synthetic dataset writer: scene + trajectory + ground-truth renders, written in the
//! Replica/NICE-SLAM layout with TUM ground truth and float EXR depth beside it:
//!
//! ```text
//! <seq>/results/frame000000.png   8-bit sRGB colour
//! <seq>/results/depth000000.png   16-bit depth, metres = value / 6553.5
//! <seq>/depth_exr/depth000000.exr float32 depth in metres (channel Y)
//! <seq>/traj.txt                  16 floats per line, row-major c2w
//! <seq>/groundtruth.txt           TUM: timestamp tx ty tz qx qy qz qw
//! <seq>/cam_params.json           w, h, fx, fy, cx, cy, depth_scale, fps, scale, rule
//! <seq>/scene.json                the analytic scene (geometry, materials, lights)
//! <seq>/radio/config.json         radio: effective RadioConfig, noise variance, conventions
//! <seq>/radio/surfaces.json       radio: reflecting surfaces (plane, corners, coefficient)
//! <seq>/radio/vas.json            radio: base stations and true virtual anchors, visibility
//! <seq>/radio/paths.json          radio: true specular paths per frame
//! <seq>/radio/cfr.json, cfr.bin   radio: channel frequency responses (header + complex64 LE)
//! ```
//!
//! The radio folder (see [`crate::radio`]) is written unless [`SynthConfig::radio`] is `None`.
//!
//! Everything is written into a hidden sibling directory that is renamed into place at the end,
//! so an interrupted or failed run leaves no partial dataset under the requested name.

use crate::camera::{
    Intrinsics, REPLICA_DEPTH_SCALE, SCALE_RULE, quaternion, row_major, translation,
};
use crate::files::{FileError, encode_depth_png, encode_exr, encode_rgb_png, write_atomic};
use crate::presets::PresetError;
use crate::radio::{RadioConfig, RadioDataset, RadioError, RadioSummary};
use crate::render::{RenderOptions, View, render};
use crate::scene::Scene;
use crate::trajectory::{TrajectoryError, TrajectoryOptions, generate};
use glam::DMat4;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What to synthesise.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthConfig {
    /// Preset name (see [`crate::PRESETS`]).
    pub preset: String,
    /// Number of frames.
    pub frames: usize,
    /// Resolution scale relative to Replica's 1200×680.
    pub scale: f64,
    /// Seed of the scene layout, the trajectory and the sample jitter.
    pub seed: u64,
    /// Supersampling: spp × spp samples per pixel.
    pub spp: u32,
    /// Frames per second (timestamps of groundtruth.txt).
    pub fps: f64,
    /// The radio channel simulation written to `<seq>/radio/`; `None` writes no radio folder.
    /// Default: `Some(RadioConfig::default())`.
    pub radio: Option<RadioConfig>,
    /// Walk the path out and back, so the second half revisits the first half's places in
    /// reverse (a loop-closure sequence).
    pub revisit: bool,
    /// Walk a circuit back to the start by another way ([`TrajectoryOptions::closed`]).
    pub closed: bool,
    /// Degraded-vision segments ([`crate::degrade`]): colour and depth spoiled over frame
    /// ranges, the radio channel untouched; written to `degraded.json`.
    pub degrade: Vec<crate::degrade::Degradation>,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            preset: "room0".into(),
            frames: 200,
            scale: 0.25,
            seed: 1,
            spp: 4,
            fps: 30.0,
            radio: Some(RadioConfig::default()),
            revisit: false,
            closed: false,
            degrade: Vec::new(),
        }
    }
}

/// Why synthesis failed.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// A parameter is out of range.
    #[error("invalid {what}: {message}")]
    Invalid {
        /// The parameter.
        what: &'static str,
        /// Why.
        message: String,
    },
    /// The preset does not exist or could not be built.
    #[error(transparent)]
    Preset(#[from] PresetError),
    /// No trajectory fits the room.
    #[error(transparent)]
    Trajectory(#[from] TrajectoryError),
    /// The output directory holds files and `force` was not given.
    #[error("output directory {0} exists and is not empty (use --force to replace it)")]
    NotEmpty(PathBuf),
    /// The radio simulation cannot run (bad configuration or base station).
    #[error(transparent)]
    Radio(#[from] RadioError),
    /// Writing failed.
    #[error(transparent)]
    File(#[from] FileError),
    /// The progress callback asked to stop.
    #[error("cancelled after {0} frames; nothing was written")]
    Cancelled(usize),
}

/// `cam_params.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CamParams {
    /// Width, pixels.
    pub w: u32,
    /// Height, pixels.
    pub h: u32,
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (pixel-centre convention).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Depth PNG scale: metres = value / depth_scale.
    pub depth_scale: f64,
    /// Frames per second.
    pub fps: f64,
    /// Resolution scale relative to Replica, when synthetic.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<f64>,
    /// How the intrinsics follow from the scale.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intrinsics_rule: Option<String>,
    /// Supersampling of the ground truth (samples per axis), when synthetic.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spp: Option<u32>,
}

impl CamParams {
    /// The intrinsics.
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics {
            width: self.w,
            height: self.h,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
        }
    }
}

/// What a finished synthesis produced.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthSummary {
    /// Where.
    pub out: PathBuf,
    /// Frames written.
    pub frames: usize,
    /// Intrinsics of the frames.
    pub intrinsics: Intrinsics,
    /// Length of the camera path, metres.
    pub path_length: f64,
    /// Total rotation of the camera, radians.
    pub rotation: f64,
    /// The radio folder, when one was written.
    pub radio: Option<RadioSummary>,
}

/// File name of colour frame `i` inside `results/`.
pub fn frame_name(i: usize) -> String {
    format!("frame{i:06}.png")
}

/// File name of depth frame `i` inside `results/` (PNG) or `depth_exr/` (with `ext` = "exr").
pub fn depth_name(i: usize, ext: &str) -> String {
    format!("depth{i:06}.{ext}")
}

/// Decimals of the ground truth in `traj.txt`: enough for every f64 to read back exactly.
pub const TRAJ_TRUTH_DECIMALS: usize = 18;
/// Decimals of an estimated trajectory (`traj_est.txt`): ten significant digits, 1e-10 relative,
/// far below any estimate's error and as precise as the TUM files' 1e-9 m.
pub const TRAJ_ESTIMATE_DECIMALS: usize = 9;

/// One `traj.txt` line: the 16 row-major floats of a ground-truth pose.
pub fn traj_line(pose: &DMat4) -> String {
    traj_record(&row_major(pose), TRAJ_TRUTH_DECIMALS)
}

/// The one `traj.txt` record format of every Replica-layout trajectory mipslam writes: 16
/// row-major numbers of the 4×4 camera-to-world matrix in scientific notation with `decimals`
/// decimals, separated by single spaces.
pub fn traj_record(m: &[f64; 16], decimals: usize) -> String {
    let parts: Vec<String> = m.iter().map(|x| format!("{x:.decimals$e}")).collect();
    parts.join(" ")
}

/// One TUM line: `timestamp tx ty tz qx qy qz qw`.
pub fn tum_line(timestamp: f64, pose: &DMat4) -> String {
    let t = translation(pose);
    let q = quaternion(pose);
    tum_record(timestamp, [t.x, t.y, t.z], [q.x, q.y, q.z, q.w])
}

/// The one TUM record format of every trajectory file mipslam writes: the timestamp to the
/// microsecond, position and unit quaternion (x, y, z, w) to 1e-9.
pub fn tum_record(timestamp: f64, t: [f64; 3], q: [f64; 4]) -> String {
    format!(
        "{timestamp:.6} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}",
        t[0], t[1], t[2], q[0], q[1], q[2], q[3]
    )
}

/// Checks a configuration without doing any work.
pub fn validate(cfg: &SynthConfig) -> Result<(), SynthError> {
    let invalid = |what, message: String| Err(SynthError::Invalid { what, message });
    if cfg.frames == 0 {
        return invalid("frame count", "must be at least 1".into());
    }
    if !(cfg.scale.is_finite() && cfg.scale > 0.0) {
        return invalid("scale", format!("{} must be positive", cfg.scale));
    }
    if cfg.scale > 8.0 {
        return invalid("scale", format!("{} is above the supported 8", cfg.scale));
    }
    if cfg.spp == 0 || cfg.spp > 64 {
        return invalid("samples per axis", format!("{} must be in 1..=64", cfg.spp));
    }
    if !(cfg.fps.is_finite() && cfg.fps > 0.0) {
        return invalid("fps", format!("{} must be positive", cfg.fps));
    }
    if let Some(radio) = &cfg.radio {
        crate::radio::validate_config(radio)?;
    }
    for d in &cfg.degrade {
        d.validate().map_err(|message| SynthError::Invalid {
            what: "degradation",
            message,
        })?;
        if d.last >= cfg.frames {
            return invalid(
                "degradation",
                format!(
                    "{} segment {}-{} ends past the last frame {}",
                    d.kind.name(),
                    d.first,
                    d.last,
                    cfg.frames - 1
                ),
            );
        }
    }
    Ok(())
}

fn dir_is_nonempty(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|mut d| d.next().is_some())
}

/// Writes the rendered view `i` into `root`.
fn write_frame(root: &Path, i: usize, view: &View) -> Result<(), FileError> {
    let (w, h) = (view.width, view.height);
    write_atomic(
        &root.join("results").join(frame_name(i)),
        &encode_rgb_png(w, h, &view.rgb),
    )?;
    write_atomic(
        &root.join("results").join(depth_name(i, "png")),
        &encode_depth_png(w, h, &view.depth, REPLICA_DEPTH_SCALE),
    )?;
    let exr_path = root.join("depth_exr").join(depth_name(i, "exr"));
    let exr = encode_exr(w, h, &[("Y", &view.depth)])
        .map_err(|m| FileError::format(&exr_path, None, m))?;
    write_atomic(&exr_path, &exr)
}

/// Synthesises a sequence into `out`. `progress(done, total)` is called after each frame; it
/// returns false to cancel (then nothing is left behind).
pub fn synthesize(
    cfg: &SynthConfig,
    out: &Path,
    force: bool,
    progress: &mut dyn FnMut(usize, usize) -> bool,
) -> Result<SynthSummary, SynthError> {
    validate(cfg)?;
    if out.exists() && !out.is_dir() {
        return Err(SynthError::File(FileError::format(
            out,
            None,
            "exists and is not a directory",
        )));
    }
    if dir_is_nonempty(out) && !force {
        return Err(SynthError::NotEmpty(out.to_owned()));
    }
    let scene = Scene::preset(&cfg.preset, cfg.seed)?;
    let k = Intrinsics::replica_scaled(cfg.scale);
    let topts = TrajectoryOptions {
        fps: cfg.fps,
        revisit: cfg.revisit,
        closed: cfg.closed,
        ..Default::default()
    };
    let poses = generate(&scene, cfg.frames, cfg.seed, &topts)?;
    // The radio channel is simulated before anything is written, so a bad base station fails
    // early and leaves nothing behind.
    let radio = match &cfg.radio {
        Some(rc) => {
            let start = std::time::Instant::now();
            let ds = crate::radio::simulate(&scene, &poses, cfg.fps, rc, cfg.seed)?;
            Some((ds, start.elapsed().as_secs_f64()))
        }
        None => None,
    };

    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "dataset".into());
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).map_err(|e| FileError::io(&parent, e))?;
    let tmp = parent.join(format!(".{name}.partial-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| FileError::io(&tmp, e))?;
    }
    let result = write_all(cfg, &scene, &k, &poses, radio.as_ref(), &tmp, progress);
    let radio = match result {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    // Move the finished dataset into place (replacing an old one only now, under --force).
    if out.exists() {
        let old = parent.join(format!(".{name}.old-{}", std::process::id()));
        std::fs::rename(out, &old).map_err(|e| FileError::io(out, e))?;
        std::fs::rename(&tmp, out).map_err(|e| FileError::io(out, e))?;
        std::fs::remove_dir_all(&old).map_err(|e| FileError::io(&old, e))?;
    } else {
        std::fs::rename(&tmp, out).map_err(|e| FileError::io(out, e))?;
    }

    let path_length = poses
        .windows(2)
        .map(|w| (translation(&w[1]) - translation(&w[0])).length())
        .sum();
    let rotation = poses
        .windows(2)
        .map(|w| crate::camera::rotation_angle_between(&w[0], &w[1]))
        .sum();
    Ok(SynthSummary {
        out: out.to_owned(),
        frames: poses.len(),
        intrinsics: k,
        path_length,
        rotation,
        radio,
    })
}

fn write_all(
    cfg: &SynthConfig,
    scene: &Scene,
    k: &Intrinsics,
    poses: &[DMat4],
    radio: Option<&(RadioDataset, f64)>,
    root: &Path,
    progress: &mut dyn FnMut(usize, usize) -> bool,
) -> Result<Option<RadioSummary>, SynthError> {
    for sub in ["results", "depth_exr"] {
        let d = root.join(sub);
        std::fs::create_dir_all(&d).map_err(|e| FileError::io(&d, e))?;
    }
    let cam = CamParams {
        w: k.width,
        h: k.height,
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        depth_scale: REPLICA_DEPTH_SCALE,
        fps: cfg.fps,
        scale: Some(cfg.scale),
        intrinsics_rule: Some(SCALE_RULE.into()),
        spp: Some(cfg.spp),
    };
    write_json(&root.join("cam_params.json"), &cam)?;
    write_json(&root.join("scene.json"), scene)?;
    let traj: String = poses.iter().map(|p| traj_line(p) + "\n").collect();
    write_atomic(&root.join("traj.txt"), traj.as_bytes())?;
    let mut gt = String::from(
        "# ground truth trajectory (mipslam synth)\n# timestamp tx ty tz qx qy qz qw\n",
    );
    for (i, p) in poses.iter().enumerate() {
        gt += &tum_line(i as f64 / cfg.fps, p);
        gt.push('\n');
    }
    write_atomic(&root.join("groundtruth.txt"), gt.as_bytes())?;
    let radio = match radio {
        Some((ds, simulate_seconds)) => {
            let start = std::time::Instant::now();
            ds.write(root)?;
            Some(ds.summary(*simulate_seconds, start.elapsed().as_secs_f64()))
        }
        None => None,
    };

    if !cfg.degrade.is_empty() {
        write_json(
            &root.join("degraded.json"),
            &crate::degrade::file_of(&cfg.degrade),
        )?;
    }
    let ropts = RenderOptions {
        spp: cfg.spp,
        seed: cfg.seed,
        jitter: true,
    };
    let flat = cfg
        .degrade
        .iter()
        .any(|d| d.kind == crate::degrade::DegradationKind::Textureless)
        .then(|| crate::degrade::textureless(scene));
    for (i, pose) in poses.iter().enumerate() {
        let shown = match &flat {
            Some(f) if crate::degrade::is_textureless(&cfg.degrade, i) => f,
            _ => scene,
        };
        let mut view = render(shown, k, pose, &ropts);
        crate::degrade::apply(&cfg.degrade, i, cfg.seed, &mut view.rgb, &mut view.depth);
        write_frame(root, i, &view)?;
        if !progress(i + 1, poses.len()) {
            return Err(SynthError::Cancelled(i + 1));
        }
    }
    Ok(radio)
}

/// Serialises `value` as pretty JSON and writes it atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), FileError> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| FileError::format(path, None, e.to_string()))?;
    write_atomic(path, (text + "\n").as_bytes())
}
