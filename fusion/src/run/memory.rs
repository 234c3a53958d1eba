//! The process's resident memory (Linux `/proc/self/status`), and the log of it after each
//! stage of a SLAM run that `timings.json` reports.

use splat::slam::Slam;
use std::path::Path;

/// Peak resident memory of this process (Linux `VmHWM`), MiB.
pub fn peak_rss_mib() -> Option<f64> {
    status_mib("VmHWM:")
}

/// Resident memory of this process now, MiB (Linux; None elsewhere).
pub fn rss_mib() -> Option<f64> {
    status_mib("VmRSS:")
}

fn status_mib(key: &str) -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with(key))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Resident memory after each stage of a run (frames streamed one at a time, so what grows is
/// the map and the keyframes' images, both reported; the images are bounded by
/// `map.max_keyframe_images`).
#[derive(Debug, Default)]
pub struct MemoryLog(Vec<(String, Option<f64>, Option<f64>)>);

impl MemoryLog {
    /// Records the peak and current resident memory at the end of `stage`.
    pub fn record(&mut self, stage: &str) -> &mut Self {
        self.0.push((stage.into(), peak_rss_mib(), rss_mib()));
        self
    }

    /// The stages with the keyframes' image memory and the size of `dir`'s map.ply.
    pub fn json(&self, s: &Slam, dir: &Path) -> serde_json::Value {
        let kfs = s.keyframes();
        let np = (s.cam().width * s.cam().height) as usize;
        let mib = |bytes: usize| bytes as f64 / (1024.0 * 1024.0);
        serde_json::json!({
            "stages": self.0.iter().map(|(stage, peak, now)| serde_json::json!({
                "stage": stage,
                "peak_rss_mib": peak,
                "rss_mib": now,
            })).collect::<Vec<_>>(),
            // Colour (3 f32) and depth (1 f32) per pixel of the keyframes whose images are in
            // memory now, and of all of them (what an unbounded run holds).
            "keyframe_images_mib": mib(kfs.resident_bytes()),
            "keyframe_images_all_mib": mib(kfs.len() * np * 16),
            "keyframes": kfs.len(),
            "keyframes_with_images": kfs.resident_count(),
            "max_keyframe_images": s.config().map.max_keyframe_images,
            "keyframe_image_reads": kfs.reloads(),
            // The map as stored (map.ply).
            "map_mib": std::fs::metadata(dir.join("map.ply")).map(|m| mib(m.len() as usize)).ok(),
        })
    }
}
