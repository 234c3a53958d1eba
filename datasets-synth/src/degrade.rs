//! Degraded vision: sequence options that spoil the camera over a stated frame range without
//! touching the radio channel (which is simulated from the same true poses as always), so that
//! a fused system can show what the radio half is worth where the visual half struggles.
//!
//! Kinds (each over frames `first..=last`):
//! - `lights-off`: the room goes dark. Colour is the clean render times `gain` (default 0.03)
//!   plus sensor noise in linear light (shot noise of variance `shot`·x and read noise of
//!   standard deviation `read`, defaults 2e-4 and 0.01), clamped to [0, 1]. Depth is kept (an
//!   active depth sensor works in the dark) unless a `depth-dropout` is stated as well.
//! - `textureless`: every material of the scene renders as its plain mean colour (no stripes,
//!   checkers, noise or glyphs); shading by the lights stays.
//! - `depth-dropout`: a fraction `fraction` (default 1: all) of the depth pixels reads 0
//!   (invalid), chosen per frame by a seeded draw.
//! - `depth-noise`: every valid depth pixel gets axial Gaussian noise of standard deviation
//!   `noise`·z² (default 0.0025 m⁻¹: 1 cm at 2 m, the quadratic growth of structured-light and
//!   stereo sensors, about twice a Kinect v1's), the noisy depth that makes a tracker drift.
//!
//! The list is written to `<seq>/degraded.json` ([`DegradedFile`]) and read back by
//! [`crate::Sequence::degradations`], so an evaluation can score the segment on its own.

use crate::rng::Rng;
use crate::scene::Scene;
use crate::texture::Texture;
use serde::{Deserialize, Serialize};

/// What spoils the frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DegradationKind {
    /// Dark, noisy colour.
    LightsOff,
    /// Textures removed.
    Textureless,
    /// Depth pixels lost.
    DepthDropout,
    /// Axial depth noise growing with z².
    DepthNoise,
}

impl DegradationKind {
    /// The name used on the command line and in `degraded.json`.
    pub fn name(self) -> &'static str {
        match self {
            Self::LightsOff => "lights-off",
            Self::Textureless => "textureless",
            Self::DepthDropout => "depth-dropout",
            Self::DepthNoise => "depth-noise",
        }
    }
}

/// One degraded segment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Degradation {
    /// What happens.
    pub kind: DegradationKind,
    /// First degraded frame.
    pub first: usize,
    /// Last degraded frame (inclusive).
    pub last: usize,
    /// `lights-off`: colour gain (default 0.03).
    #[serde(default = "default_gain")]
    pub gain: f64,
    /// `lights-off`: shot-noise variance per unit of linear intensity (default 2e-4).
    #[serde(default = "default_shot")]
    pub shot: f64,
    /// `lights-off`: read-noise standard deviation, linear (default 0.01).
    #[serde(default = "default_read")]
    pub read: f64,
    /// `depth-dropout`: fraction of depth pixels lost (default 1).
    #[serde(default = "default_fraction")]
    pub fraction: f64,
    /// `depth-noise`: standard deviation per squared metre of depth, m⁻¹ (σ = noise·z²;
    /// default 0.0025).
    #[serde(default = "default_noise")]
    pub noise: f64,
}

fn default_gain() -> f64 {
    0.03
}
fn default_shot() -> f64 {
    2e-4
}
fn default_read() -> f64 {
    0.01
}
fn default_fraction() -> f64 {
    1.0
}
fn default_noise() -> f64 {
    0.0025
}

/// `<seq>/degraded.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DegradedFile {
    /// Format tag.
    pub format: String,
    /// What each kind does.
    pub description: String,
    /// The segments.
    pub segments: Vec<Degradation>,
}

/// Format tag of `degraded.json`.
pub const DEGRADED_FORMAT: &str = "mipslam-degraded-1";

impl Degradation {
    /// A segment of `kind` over `first..=last` with the default parameters.
    pub fn new(kind: DegradationKind, first: usize, last: usize) -> Self {
        Self {
            kind,
            first,
            last,
            gain: default_gain(),
            shot: default_shot(),
            read: default_read(),
            fraction: default_fraction(),
            noise: default_noise(),
        }
    }

    /// Parses `KIND:FIRST-LAST[:VALUE]` (VALUE: the gain of `lights-off`, the fraction of
    /// `depth-dropout`, the coefficient of `depth-noise`), e.g. `lights-off:60-99`,
    /// `depth-dropout:60-99:0.5`, `depth-noise:0-199:0.004`.
    pub fn parse(text: &str) -> Result<Self, String> {
        let parts: Vec<&str> = text.split(':').collect();
        let usage = || {
            format!(
                "{text:?}: expected KIND:FIRST-LAST[:VALUE] with KIND lights-off, textureless, depth-dropout or depth-noise"
            )
        };
        if parts.len() < 2 || parts.len() > 3 {
            return Err(usage());
        }
        let kind = match parts[0] {
            "lights-off" => DegradationKind::LightsOff,
            "textureless" => DegradationKind::Textureless,
            "depth-dropout" => DegradationKind::DepthDropout,
            "depth-noise" => DegradationKind::DepthNoise,
            _ => return Err(usage()),
        };
        let (a, b) = parts[1].split_once('-').ok_or_else(usage)?;
        let first: usize = a.trim().parse().map_err(|_| usage())?;
        let last: usize = b.trim().parse().map_err(|_| usage())?;
        let mut d = Self::new(kind, first, last);
        if let Some(v) = parts.get(2) {
            let v: f64 = v.trim().parse().map_err(|_| usage())?;
            match kind {
                DegradationKind::LightsOff => d.gain = v,
                DegradationKind::DepthDropout => d.fraction = v,
                DegradationKind::DepthNoise => d.noise = v,
                DegradationKind::Textureless => {
                    return Err(format!("{text:?}: textureless takes no value"));
                }
            }
        }
        d.validate()?;
        Ok(d)
    }

    /// Checks the parameters.
    pub fn validate(&self) -> Result<(), String> {
        let name = self.kind.name();
        if self.first > self.last {
            return Err(format!(
                "{name}: first frame {} after last frame {}",
                self.first, self.last
            ));
        }
        if !(self.gain.is_finite() && self.gain > 0.0 && self.gain <= 1.0) {
            return Err(format!("{name}: gain {} must lie in (0, 1]", self.gain));
        }
        if !(self.fraction.is_finite() && self.fraction > 0.0 && self.fraction <= 1.0) {
            return Err(format!(
                "{name}: fraction {} must lie in (0, 1]",
                self.fraction
            ));
        }
        if !(self.noise.is_finite() && self.noise >= 0.0 && self.noise <= 0.1) {
            return Err(format!(
                "{name}: noise {} m^-1 must lie in [0, 0.1]",
                self.noise
            ));
        }
        if !(self.shot.is_finite() && self.shot >= 0.0 && self.read.is_finite() && self.read >= 0.0)
        {
            return Err(format!("{name}: noise levels must be finite and >= 0"));
        }
        Ok(())
    }

    /// Whether frame `i` lies in the segment.
    pub fn covers(&self, i: usize) -> bool {
        (self.first..=self.last).contains(&i)
    }
}

/// The scene with every material's texture replaced by its plain mean colour.
pub fn textureless(scene: &Scene) -> Scene {
    let mut s = scene.clone();
    let flatten = |m: &mut crate::scene::Material| {
        let mean: [f64; 3] = std::array::from_fn(|c| 0.5 * (m.color_a[c] + m.color_b[c]));
        m.texture = Texture::Solid;
        m.color_a = mean;
        m.color_b = mean;
    };
    s.surfaces.iter_mut().for_each(|w| flatten(&mut w.material));
    s.objects.iter_mut().for_each(|o| flatten(&mut o.material));
    s
}

/// Applies the colour and depth degradations that cover frame `frame` (textureless is applied
/// by rendering [`textureless`] instead). Seeded by (`seed`, `frame`): the same inputs give the
/// same frames.
pub fn apply(
    segments: &[Degradation],
    frame: usize,
    seed: u64,
    rgb: &mut [[f32; 3]],
    depth: &mut [f32],
) {
    for (k, d) in segments.iter().enumerate() {
        if !d.covers(frame) {
            continue;
        }
        let mut rng = Rng::new(seed ^ 0xDE6_4ADE, (frame as u64) << 8 | (k as u64 & 0xff));
        match d.kind {
            DegradationKind::LightsOff => {
                for px in rgb.iter_mut() {
                    for c in px.iter_mut() {
                        let x = f64::from(*c) * d.gain;
                        let sd = (d.shot * x + d.read * d.read).sqrt();
                        *c = (x + sd * rng.normal()).clamp(0.0, 1.0) as f32;
                    }
                }
            }
            DegradationKind::DepthDropout => {
                for z in depth.iter_mut() {
                    if d.fraction >= 1.0 || rng.uniform() < d.fraction {
                        *z = 0.0;
                    }
                }
            }
            DegradationKind::DepthNoise => {
                for z in depth.iter_mut().filter(|z| **z > 0.0) {
                    let zf = f64::from(*z);
                    // A noisy reading stays a valid (positive) depth.
                    *z = (zf + d.noise * zf * zf * rng.normal()).max(0.5 * zf) as f32;
                }
            }
            DegradationKind::Textureless => {}
        }
    }
}

/// Whether any textureless segment covers frame `frame`.
pub fn is_textureless(segments: &[Degradation], frame: usize) -> bool {
    segments
        .iter()
        .any(|d| d.kind == DegradationKind::Textureless && d.covers(frame))
}

/// The `degraded.json` document for `segments`.
pub fn file_of(segments: &[Degradation]) -> DegradedFile {
    DegradedFile {
        format: DEGRADED_FORMAT.into(),
        description: "frames first..=last (inclusive) spoiled for vision only; the radio channel is simulated from the true poses as always. lights-off: colour = clean x gain + noise (shot variance shot*x, read std read, linear), depth kept; textureless: materials rendered as their plain mean colour; depth-dropout: that fraction of depth pixels reads 0; depth-noise: valid depth + Gaussian noise of std noise*z^2".into(),
        segments: segments.to_vec(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_and_validate() {
        let d = Degradation::parse("lights-off:60-99").expect("parses");
        assert_eq!(
            (d.kind, d.first, d.last),
            (DegradationKind::LightsOff, 60, 99)
        );
        assert_eq!(d.gain, 0.03);
        let d = Degradation::parse("depth-dropout:5-9:0.5").expect("parses");
        assert_eq!(d.fraction, 0.5);
        for bad in [
            "lights-off",
            "fog:1-2",
            "lights-off:9-2",
            "textureless:1-2:0.5",
            "depth-dropout:1-2:1.5",
            "depth-noise:1-2:-0.01",
        ] {
            assert!(Degradation::parse(bad).is_err(), "{bad} accepted");
        }
    }

    #[test]
    fn apply_darkens_and_drops_only_inside_the_segment() {
        let segs = vec![
            Degradation::new(DegradationKind::LightsOff, 3, 4),
            Degradation::new(DegradationKind::DepthDropout, 4, 4),
        ];
        let clean_rgb = vec![[0.5f32, 0.6, 0.7]; 1000];
        let clean_depth = vec![2.0f32; 1000];
        for frame in 0..6 {
            let (mut rgb, mut depth) = (clean_rgb.clone(), clean_depth.clone());
            apply(&segs, frame, 1, &mut rgb, &mut depth);
            let mean: f64 = rgb.iter().map(|p| f64::from(p[0])).sum::<f64>() / 1000.0;
            if (3..=4).contains(&frame) {
                assert!((mean - 0.015).abs() < 0.005, "frame {frame}: mean {mean}");
                let spread = rgb
                    .iter()
                    .map(|p| (f64::from(p[0]) - mean).abs())
                    .sum::<f64>();
                assert!(spread / 1000.0 > 0.003, "no noise");
            } else {
                assert_eq!(rgb, clean_rgb);
            }
            let valid = depth.iter().filter(|z| **z > 0.0).count();
            assert_eq!(valid, if frame == 4 { 0 } else { 1000 });
        }
        // Depth noise: zero mean, σ = noise·z² (2 m, 0.0025: 1 cm), only inside the segment.
        let noisy = vec![Degradation::parse("depth-noise:2-2").expect("parses")];
        let mut depth = clean_depth.clone();
        apply(&noisy, 2, 1, &mut vec![[0.0; 3]; 1000], &mut depth);
        let n = depth.len() as f64;
        let mean = depth.iter().map(|z| f64::from(*z)).sum::<f64>() / n;
        let sd = (depth
            .iter()
            .map(|z| (f64::from(*z) - mean).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        assert!(
            (mean - 2.0).abs() < 0.002 && (sd - 0.01).abs() < 0.0015,
            "{mean} {sd}"
        );
        let mut depth = clean_depth.clone();
        apply(&noisy, 3, 1, &mut vec![[0.0; 3]; 1000], &mut depth);
        assert_eq!(depth, clean_depth);
        // Seeded: the same call gives the same frame.
        let (mut a, mut b) = (clean_rgb.clone(), clean_rgb.clone());
        apply(&segs, 3, 7, &mut a, &mut vec![1.0; 1000]);
        apply(&segs, 3, 7, &mut b, &mut vec![1.0; 1000]);
        assert_eq!(a, b);
    }

    #[test]
    fn textureless_scene_has_solid_materials() {
        let s = Scene::preset("room0", 1).expect("preset");
        let t = textureless(&s);
        assert!(
            s.surfaces
                .iter()
                .any(|w| w.material.texture != Texture::Solid)
        );
        assert!(
            t.surfaces
                .iter()
                .all(|w| w.material.texture == Texture::Solid
                    && w.material.color_a == w.material.color_b)
        );
        assert_eq!(s.surfaces.len(), t.surfaces.len());
        assert_eq!(s.surfaces[0].offset, t.surfaces[0].offset);
    }
}
