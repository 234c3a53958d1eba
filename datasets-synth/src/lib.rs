//! Synthetic Replica-like data with exact ground truth, and the dataset formats of the field.
//!
//! Owns: procedural indoor scenes ([`Scene::preset`]), the supersampled CPU ray-casting renderer
//! ([`render()`]), handheld-like trajectories ([`trajectory::generate`]), the synthetic dataset
//! writer ([`synthesize`]) and readers of the synthetic, Replica and TUM RGB-D layouts into one
//! [`Sequence`] type, and the radio channel simulator for the same geometry ([`radio`]: base
//! stations, image-method virtual anchors, occlusion-checked specular paths and per-antenna
//! channel frequency responses, written to `<seq>/radio/`).
//!
//! Must not know about: Gaussians, rasterizers, SLAM. Other crates read what this one writes.

pub mod camera;
pub mod dataset;
pub mod degrade;
pub mod files;
pub mod presets;
pub mod radio;
pub mod render;
pub mod rng;
pub mod scene;
pub mod sequence;
pub mod texture;
pub mod trajectory;

pub use camera::Intrinsics;
pub use dataset::{SynthConfig, SynthError, SynthSummary, synthesize};
pub use presets::{PRESETS, PresetError};
pub use radio::{RadioConfig, RadioDataset, RadioError};
pub use render::{RenderOptions, View, render};
pub use scene::Scene;
pub use sequence::{Layout, RgbdFrame, Sequence, SequenceError};

/// Renders the ground truth of preset `preset` (built with `seed`) at any pose and intrinsics:
/// the views the multi-resolution evaluation compares against.
pub fn render_preset_view(
    preset: &str,
    seed: u64,
    intrinsics: &Intrinsics,
    c2w: &glam::DMat4,
    spp: u32,
) -> Result<View, PresetError> {
    let scene = Scene::preset(preset, seed)?;
    Ok(render(
        &scene,
        intrinsics,
        c2w,
        &RenderOptions {
            spp,
            seed,
            jitter: true,
        },
    ))
}
