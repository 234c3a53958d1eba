//! Readers: one [`Sequence`] type for the synthetic layout, real Replica (NICE-SLAM `results/`
//! + `traj.txt`) and real TUM RGB-D folders (`rgb.txt`, `depth.txt`, `groundtruth.txt`).
//!
//! Opening a sequence reads the index files and checks that every frame's files exist, so a
//! missing frame is reported up front with its index and path; images are loaded on demand.

use crate::camera::{
    Intrinsics, REPLICA_DEPTH_SCALE, REPLICA_FOCAL, REPLICA_HEIGHT, REPLICA_WIDTH, TUM_DEPTH_SCALE,
    from_row_major, from_translation_quaternion,
};
use crate::dataset::{CamParams, depth_name};
use crate::files::{FileError, parse_table, read_depth_png, read_exr_channel, read_rgb, read_text};
use crate::scene::Scene;
use glam::{DMat3, DMat4, DQuat, DVec3};
use std::path::{Path, PathBuf};

/// TUM's association tolerance between colour, depth and ground-truth timestamps, seconds.
pub const TUM_MAX_DIFFERENCE: f64 = 0.08;

/// Which layout a sequence was read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// Written by `mipslam synth` (Replica layout plus `cam_params.json`, EXR depth, TUM gt).
    Synthetic,
    /// Replica as distributed with NICE-SLAM.
    Replica,
    /// TUM RGB-D.
    Tum,
}

/// One frame's files and pose.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameInfo {
    /// Index in the sequence (0-based, after association for TUM).
    pub index: usize,
    /// Timestamp, seconds.
    pub timestamp: f64,
    /// Colour image.
    pub rgb: PathBuf,
    /// 16-bit depth PNG.
    pub depth: PathBuf,
    /// Float EXR depth, when the layout has it.
    pub depth_exr: Option<PathBuf>,
    /// Ground-truth camera-to-world pose, when known.
    pub c2w: Option<DMat4>,
}

/// A loaded RGB-D frame: linear RGB and depth in metres.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdFrame {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Linear RGB per pixel, row-major.
    pub rgb: Vec<[f32; 3]>,
    /// Depth in metres per pixel (0 = invalid).
    pub depth: Vec<f32>,
}

/// A sequence of RGB-D frames with intrinsics and (optionally) ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    /// Folder.
    pub root: PathBuf,
    /// Layout it was read from.
    pub layout: Layout,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
    /// Where the intrinsics came from (file, or which default).
    pub intrinsics_source: String,
    /// Depth PNG scale: metres = value / depth_scale.
    pub depth_scale: f64,
    /// Frames per second, where known.
    pub fps: Option<f64>,
    /// The frames.
    pub frames: Vec<FrameInfo>,
}

/// Why a sequence could not be read.
#[derive(Debug, thiserror::Error)]
pub enum SequenceError {
    /// A file or folder the layout needs is not there.
    #[error("{what}: missing {path}")]
    Missing {
        /// What it was (e.g. `frame 17 depth`).
        what: String,
        /// Where it should be.
        path: PathBuf,
    },
    /// A file is malformed.
    #[error(transparent)]
    File(#[from] FileError),
    /// The folder is no known layout, or its parts disagree.
    #[error("{path}: {message}")]
    Layout {
        /// The folder or file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

fn missing(what: impl Into<String>, path: PathBuf) -> SequenceError {
    SequenceError::Missing {
        what: what.into(),
        path,
    }
}

fn check_rotation(path: &Path, line: usize, pose: &DMat4) -> Result<(), SequenceError> {
    let r = DMat3::from_mat4(*pose);
    let e = (r.transpose() * r - DMat3::IDENTITY).to_cols_array();
    if e.iter().any(|x| x.abs() > 1e-3) || (r.determinant() - 1.0).abs() > 1e-3 {
        return Err(
            FileError::format(path, Some(line), "rotation part is not a rotation matrix").into(),
        );
    }
    Ok(())
}

/// Reads a Replica `traj.txt` (16 floats per line, row-major c2w).
pub fn read_traj(path: &Path) -> Result<Vec<DMat4>, SequenceError> {
    let text = read_text(path)?;
    let mut poses = Vec::new();
    for (line, v) in parse_table(path, &text, 16)? {
        let arr: [f64; 16] = v
            .try_into()
            .map_err(|_| FileError::format(path, Some(line), "expected 16 numbers"))?;
        let pose = from_row_major(&arr);
        check_rotation(path, line, &pose)?;
        poses.push(pose);
    }
    Ok(poses)
}

/// Reads a TUM trajectory (`timestamp tx ty tz qx qy qz qw`).
pub fn read_tum_trajectory(path: &Path) -> Result<Vec<(f64, DMat4)>, SequenceError> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (line, v) in parse_table(path, &text, 8)? {
        let q = DQuat::from_xyzw(v[4], v[5], v[6], v[7]);
        if (q.length() - 1.0).abs() > 1e-2 {
            return Err(FileError::format(
                path,
                Some(line),
                format!("quaternion norm {:.4} is not 1", q.length()),
            )
            .into());
        }
        out.push((
            v[0],
            from_translation_quaternion(DVec3::new(v[1], v[2], v[3]), q),
        ));
    }
    Ok(out)
}

/// Reads a TUM file list (`timestamp path` per line, `#` comments).
fn read_tum_list(path: &Path) -> Result<Vec<(f64, String)>, SequenceError> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut parts = line.split_whitespace();
        let (Some(t), Some(file), None) = (parts.next(), parts.next(), parts.next()) else {
            return Err(
                FileError::format(path, Some(i + 1), "expected `timestamp filename`").into(),
            );
        };
        let t: f64 = t
            .parse()
            .map_err(|e| FileError::format(path, Some(i + 1), format!("bad timestamp: {e}")))?;
        out.push((t, file.to_owned()));
    }
    Ok(out)
}

/// TUM's `associate.py`: all pairs closer than `max_difference`, taken greedily from the closest,
/// each timestamp used once; returned as index pairs sorted by the first list's time.
pub fn associate(a: &[f64], b: &[f64], max_difference: f64) -> Vec<(usize, usize)> {
    let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
    for (i, &ta) in a.iter().enumerate() {
        // Both lists are sorted in TUM files, but do not rely on it.
        for (j, &tb) in b.iter().enumerate() {
            let d = (ta - tb).abs();
            if d < max_difference {
                candidates.push((d, i, j));
            }
        }
    }
    candidates.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    let (mut used_a, mut used_b) = (vec![false; a.len()], vec![false; b.len()]);
    let mut pairs = Vec::new();
    for (_, i, j) in candidates {
        if !used_a[i] && !used_b[j] {
            used_a[i] = true;
            used_b[j] = true;
            pairs.push((i, j));
        }
    }
    pairs.sort_by(|x, y| a[x.0].total_cmp(&a[y.0]));
    pairs
}

/// Ground-truth pose at time t: interpolated between the bracketing samples (linear in
/// translation, slerp in rotation) when both lie within the tolerance, else the nearest sample
/// within the tolerance, else none.
pub fn pose_at(gt: &[(f64, DMat4)], t: f64, max_difference: f64) -> Option<DMat4> {
    let i = gt.partition_point(|(tg, _)| *tg <= t);
    let before = i.checked_sub(1).map(|k| &gt[k]);
    let after = gt.get(i);
    match (before, after) {
        (Some((t0, p0)), Some((t1, p1))) if t - t0 < max_difference && t1 - t < max_difference => {
            let s = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
            let (_, q0, x0) = p0.to_scale_rotation_translation();
            let (_, q1, x1) = p1.to_scale_rotation_translation();
            Some(DMat4::from_rotation_translation(
                q0.slerp(q1, s),
                x0.lerp(x1, s),
            ))
        }
        (b, a) => {
            let near = [b, a]
                .into_iter()
                .flatten()
                .filter(|(tg, _)| (tg - t).abs() < max_difference)
                .min_by(|x, y| (x.0 - t).abs().total_cmp(&(y.0 - t).abs()));
            near.map(|(_, p)| *p)
        }
    }
}

/// Parses cam_params.json in either the flat mipslam form or NICE-SLAM's `{"camera": {...}}`.
fn read_cam_params(path: &Path) -> Result<(Intrinsics, f64, Option<f64>), SequenceError> {
    let text = read_text(path)?;
    let value: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| FileError::format(path, Some(e.line()), e.to_string()))?;
    if let Some(cam) = value.get("camera") {
        let num = |k: &str| -> Result<f64, SequenceError> {
            cam.get(k)
                .and_then(serde_json::Value::as_f64)
                .ok_or_else(|| {
                    FileError::format(path, None, format!("camera.{k} missing or not a number"))
                        .into()
                })
        };
        let k = Intrinsics {
            width: num("w")? as u32,
            height: num("h")? as u32,
            fx: num("fx")?,
            fy: num("fy")?,
            cx: num("cx")?,
            cy: num("cy")?,
        };
        let scale = cam
            .get("scale")
            .and_then(serde_json::Value::as_f64)
            .unwrap_or(REPLICA_DEPTH_SCALE);
        return Ok((
            k,
            scale,
            value.get("fps").and_then(serde_json::Value::as_f64),
        ));
    }
    // The flat form: our own extra fields may be absent in a folder another tool wrote (depth
    // scale: Replica's 6553.5; frame rate: unknown).
    let mut value = value;
    let fps_given = value.get("fps").is_some();
    if let Some(o) = value.as_object_mut() {
        o.entry("depth_scale")
            .or_insert(serde_json::Value::from(REPLICA_DEPTH_SCALE));
        o.entry("fps").or_insert(serde_json::Value::from(0.0));
    }
    let cam: CamParams =
        serde_json::from_value(value).map_err(|e| FileError::format(path, None, e.to_string()))?;
    let k = cam.intrinsics();
    k.validate().map_err(|m| FileError::format(path, None, m))?;
    Ok((k, cam.depth_scale, fps_given.then_some(cam.fps)))
}

impl Sequence {
    /// Opens a folder in any supported layout (TUM if it has `rgb.txt`, else Replica/synthetic
    /// if it has `results/`).
    pub fn open(root: &Path) -> Result<Sequence, SequenceError> {
        if !root.is_dir() {
            return Err(missing("sequence folder", root.to_owned()));
        }
        if root.join("rgb.txt").is_file() {
            Self::open_tum(root)
        } else if root.join("results").is_dir() {
            Self::open_replica(root)
        } else {
            Err(SequenceError::Layout {
                path: root.to_owned(),
                message: "neither a TUM folder (rgb.txt) nor a Replica folder (results/)".into(),
            })
        }
    }

    fn open_replica(root: &Path) -> Result<Sequence, SequenceError> {
        let traj_path = root.join("traj.txt");
        if !traj_path.is_file() {
            return Err(missing("Replica trajectory", traj_path));
        }
        let poses = read_traj(&traj_path)?;
        let results = root.join("results");
        // Count colour frames by name so a short traj.txt is caught.
        let mut n_images = 0usize;
        for entry in std::fs::read_dir(&results).map_err(|e| FileError::io(&results, e))? {
            let name = entry.map_err(|e| FileError::io(&results, e))?.file_name();
            let name = name.to_string_lossy();
            if name.starts_with("frame") && (name.ends_with(".png") || name.ends_with(".jpg")) {
                n_images += 1;
            }
        }
        if poses.len() != n_images {
            return Err(SequenceError::Layout {
                path: traj_path,
                message: format!(
                    "has {} poses but results/ holds {} colour frames",
                    poses.len(),
                    n_images
                ),
            });
        }
        let own = root.join("cam_params.json");
        let parent = root.parent().map(|p| p.join("cam_params.json"));
        let (layout, (intrinsics, depth_scale, fps), source) = if own.is_file() {
            let layout = if root.join("depth_exr").is_dir() {
                Layout::Synthetic
            } else {
                Layout::Replica
            };
            (layout, read_cam_params(&own)?, own.display().to_string())
        } else if let Some(p) = parent.filter(|p| p.is_file()) {
            (
                Layout::Replica,
                read_cam_params(&p)?,
                p.display().to_string(),
            )
        } else {
            let k = Intrinsics {
                width: REPLICA_WIDTH,
                height: REPLICA_HEIGHT,
                fx: REPLICA_FOCAL,
                fy: REPLICA_FOCAL,
                cx: 599.5,
                cy: 339.5,
            };
            (
                Layout::Replica,
                (k, REPLICA_DEPTH_SCALE, None),
                "Replica default (no cam_params.json)".into(),
            )
        };
        let fps_or = fps.unwrap_or(30.0);
        let mut frames = Vec::with_capacity(poses.len());
        for (i, pose) in poses.into_iter().enumerate() {
            let png = results.join(format!("frame{i:06}.png"));
            let jpg = results.join(format!("frame{i:06}.jpg"));
            let rgb = if png.is_file() {
                png
            } else if jpg.is_file() {
                jpg
            } else {
                return Err(missing(format!("frame {i} colour"), png));
            };
            let depth = results.join(depth_name(i, "png"));
            if !depth.is_file() {
                return Err(missing(format!("frame {i} depth"), depth));
            }
            let exr = root.join("depth_exr").join(depth_name(i, "exr"));
            let depth_exr = if layout == Layout::Synthetic {
                if !exr.is_file() {
                    return Err(missing(format!("frame {i} EXR depth"), exr));
                }
                Some(exr)
            } else {
                exr.is_file().then_some(exr)
            };
            frames.push(FrameInfo {
                index: i,
                timestamp: i as f64 / fps_or,
                rgb,
                depth,
                depth_exr,
                c2w: Some(pose),
            });
        }
        Ok(Sequence {
            root: root.to_owned(),
            layout,
            intrinsics,
            intrinsics_source: source,
            depth_scale,
            fps,
            frames,
        })
    }

    fn open_tum(root: &Path) -> Result<Sequence, SequenceError> {
        let rgb_list = read_tum_list(&root.join("rgb.txt"))?;
        let depth_path = root.join("depth.txt");
        if !depth_path.is_file() {
            return Err(missing("TUM depth list", depth_path));
        }
        let depth_list = read_tum_list(&depth_path)?;
        let gt_path = root.join("groundtruth.txt");
        let gt = if gt_path.is_file() {
            read_tum_trajectory(&gt_path)?
        } else {
            Vec::new()
        };
        let mut gt_sorted = gt;
        gt_sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
        let ta: Vec<f64> = rgb_list.iter().map(|x| x.0).collect();
        let tb: Vec<f64> = depth_list.iter().map(|x| x.0).collect();
        let pairs = associate(&ta, &tb, TUM_MAX_DIFFERENCE);
        if pairs.is_empty() {
            return Err(SequenceError::Layout {
                path: root.to_owned(),
                message: format!("no rgb/depth pair within {TUM_MAX_DIFFERENCE} s"),
            });
        }
        let mut frames = Vec::with_capacity(pairs.len());
        for (index, (i, j)) in pairs.into_iter().enumerate() {
            let rgb = root.join(&rgb_list[i].1);
            if !rgb.is_file() {
                return Err(missing(
                    format!("frame {index} colour (rgb.txt, t = {:.6})", rgb_list[i].0),
                    rgb,
                ));
            }
            let depth = root.join(&depth_list[j].1);
            if !depth.is_file() {
                return Err(missing(
                    format!(
                        "frame {index} depth (depth.txt, t = {:.6})",
                        depth_list[j].0
                    ),
                    depth,
                ));
            }
            let timestamp = rgb_list[i].0;
            frames.push(FrameInfo {
                index,
                timestamp,
                rgb,
                depth,
                depth_exr: None,
                c2w: pose_at(&gt_sorted, timestamp, TUM_MAX_DIFFERENCE),
            });
        }
        let own = root.join("cam_params.json");
        let (intrinsics, depth_scale, source) = if own.is_file() {
            let (k, s, _) = read_cam_params(&own)?;
            (k, s, own.display().to_string())
        } else {
            let (k, which) = tum_default_intrinsics(root);
            (k, TUM_DEPTH_SCALE, which)
        };
        Ok(Sequence {
            root: root.to_owned(),
            layout: Layout::Tum,
            intrinsics,
            intrinsics_source: source,
            depth_scale,
            fps: Some(30.0),
            frames,
        })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// A fingerprint of the sequence as a run sees it, 16 hex digits: the layout, the
    /// intrinsics and depth scale, every frame's timestamp, file names, file sizes and
    /// ground-truth pose, and the full bytes of the first and the last frame's colour and depth
    /// files. A resumed run checks it, so that a changed or a different sequence is refused
    /// rather than resumed. It reads two frames' files and stats the others (a 2000-frame
    /// sequence costs a few milliseconds).
    pub fn identity(&self) -> Result<String, SequenceError> {
        use crate::rng::hash;
        let text = |h: u64, s: &str| {
            s.bytes()
                .fold(hash(&[h, s.len() as u64]), |h, b| hash(&[h, u64::from(b)]))
        };
        let size = |p: &Path| -> Result<u64, SequenceError> {
            std::fs::metadata(p)
                .map(|m| m.len())
                .map_err(|_| missing("frame file", p.to_owned()))
        };
        let k = &self.intrinsics;
        let mut h = hash(&[
            0x0005_E91D,
            u64::from(k.width),
            u64::from(k.height),
            k.fx.to_bits(),
            k.fy.to_bits(),
            k.cx.to_bits(),
            k.cy.to_bits(),
            self.depth_scale.to_bits(),
            self.frames.len() as u64,
        ]);
        h = text(h, &format!("{:?}", self.layout));
        for f in &self.frames {
            h = hash(&[h, f.index as u64, f.timestamp.to_bits()]);
            for p in [&f.rgb, &f.depth] {
                let name = p.file_name().map(|n| n.to_string_lossy().into_owned());
                h = text(h, name.as_deref().unwrap_or(""));
                h = hash(&[h, size(p)?]);
            }
            if let Some(m) = f.c2w {
                for v in m.to_cols_array() {
                    h = hash(&[h, v.to_bits()]);
                }
            }
        }
        let ends = [self.frames.first(), self.frames.last()];
        for f in ends.into_iter().flatten() {
            for p in [&f.rgb, &f.depth] {
                let bytes = std::fs::read(p).map_err(|_| missing("frame file", p.clone()))?;
                for c in bytes.chunks(8) {
                    let mut w = [0u8; 8];
                    w[..c.len()].copy_from_slice(c);
                    h = hash(&[h, u64::from_le_bytes(w)]);
                }
            }
        }
        Ok(format!("{h:016x}"))
    }

    /// Ground-truth poses of every frame, when all are known.
    pub fn poses(&self) -> Option<Vec<DMat4>> {
        self.frames.iter().map(|f| f.c2w).collect()
    }

    /// Loads frame `i` (depth from the 16-bit PNG).
    pub fn frame(&self, i: usize) -> Result<RgbdFrame, SequenceError> {
        let info = self.frames.get(i).ok_or_else(|| SequenceError::Layout {
            path: self.root.clone(),
            message: format!(
                "frame {i} out of range (sequence has {})",
                self.frames.len()
            ),
        })?;
        let (w, h, rgb) = read_rgb(&info.rgb)?;
        let (dw, dh, depth) = read_depth_png(&info.depth, self.depth_scale)?;
        let k = &self.intrinsics;
        for (what, path, (x, y)) in [
            ("colour", &info.rgb, (w, h)),
            ("depth", &info.depth, (dw, dh)),
        ] {
            if (x, y) != (k.width, k.height) {
                return Err(FileError::format(
                    path,
                    None,
                    format!(
                        "frame {i} {what} is {x}x{y}, the camera is {}x{}",
                        k.width, k.height
                    ),
                )
                .into());
            }
        }
        Ok(RgbdFrame {
            width: w,
            height: h,
            rgb,
            depth,
        })
    }

    /// Loads the float EXR depth of frame `i`, when the layout has one.
    pub fn depth_exr(&self, i: usize) -> Result<Option<Vec<f32>>, SequenceError> {
        let Some(path) = self.frames.get(i).and_then(|f| f.depth_exr.as_ref()) else {
            return Ok(None);
        };
        let (w, h, d) = read_exr_channel(path, "Y")?;
        if (w, h) != (self.intrinsics.width, self.intrinsics.height) {
            return Err(FileError::format(
                path,
                None,
                format!("is {w}x{h}, expected the camera size"),
            )
            .into());
        }
        Ok(Some(d))
    }

    /// The degraded-vision segments of a synthetic sequence (`degraded.json`; empty when the
    /// file is absent: a clean sequence).
    pub fn degradations(&self) -> Result<Vec<crate::degrade::Degradation>, SequenceError> {
        let path = self.root.join("degraded.json");
        if !path.is_file() {
            return Ok(Vec::new());
        }
        let text = read_text(&path)?;
        let file: crate::degrade::DegradedFile = serde_json::from_str(&text)
            .map_err(|e| FileError::format(&path, Some(e.line()), e.to_string()))?;
        if file.format != crate::degrade::DEGRADED_FORMAT {
            return Err(FileError::format(
                &path,
                None,
                format!(
                    "format {:?}, expected {:?}",
                    file.format,
                    crate::degrade::DEGRADED_FORMAT
                ),
            )
            .into());
        }
        for d in &file.segments {
            d.validate()
                .map_err(|m| FileError::format(&path, None, m))?;
        }
        Ok(file.segments)
    }

    /// The analytic scene of a synthetic sequence (`scene.json`).
    pub fn scene(&self) -> Result<Option<Scene>, SequenceError> {
        let path = self.root.join("scene.json");
        if !path.is_file() {
            return Ok(None);
        }
        let text = read_text(&path)?;
        let scene = serde_json::from_str(&text)
            .map_err(|e| FileError::format(&path, Some(e.line()), e.to_string()))?;
        Ok(Some(scene))
    }
}

/// TUM's published intrinsics by sensor (freiburg1/2/3 from the folder name), else the ROS
/// defaults that TUM recommends for registered depth.
pub fn tum_default_intrinsics(root: &Path) -> (Intrinsics, String) {
    let name = root.to_string_lossy().to_lowercase();
    let (fx, fy, cx, cy, which) = if name.contains("freiburg1") {
        (517.3, 516.5, 318.6, 255.3, "TUM freiburg1")
    } else if name.contains("freiburg2") {
        (520.9, 521.0, 325.1, 249.7, "TUM freiburg2")
    } else if name.contains("freiburg3") {
        (535.4, 539.2, 320.1, 247.6, "TUM freiburg3")
    } else {
        (525.0, 525.0, 319.5, 239.5, "ROS default")
    };
    (
        Intrinsics {
            width: 640,
            height: 480,
            fx,
            fy,
            cx,
            cy,
        },
        format!("{which} intrinsics (no cam_params.json)"),
    )
}
