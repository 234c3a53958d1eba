//! Fusion of the visual (Gaussian) and radio (virtual-anchor) maps, evaluation (ATE/RPE, PSNR,
//! SSIM), glTF export, the drivers of the long runs (`run`: slam, radio, fit, fuse, the demo's
//! checks), and the `mipslam` command-line program (`src/main.rs`, with one module per
//! subcommand under `cli/` that parses its arguments, calls a driver and prints).
//!
//! The only crate that knows about all the others: it turns files into the plain arrays the
//! algorithm crates take, and their results back into files.

pub mod align;
pub mod eval;
pub mod export;
pub mod fused;
pub mod fused_run;
pub mod fuzz;
pub mod glb;
pub mod overrides;
pub mod plane_factors;
pub mod planes;
pub mod radio_baselines;
pub mod radio_run;
pub mod run;
pub mod va_map;
pub mod viewer;
