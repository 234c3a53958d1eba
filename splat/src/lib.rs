//! 3D Gaussian splatting for RGB-D SLAM: Gaussians and cameras, the differentiable rasterizer
//! (WGSL compute kernels from the `shaders` crate run by wgpu, with a plain-Rust CPU reference as
//! the oracle), losses, tracking, mapping, and the spectral-aware pose graph.
//!
//! An algorithm crate: it takes plain arrays, glam types and its own structs, never a dataset
//! path. File formats of datasets live in `datasets-synth`; the command-line program in `fusion`.

pub mod engine;
pub mod gaussians;
pub mod gpu;
pub mod init;
pub mod lie;
pub mod loss;
pub mod map;
pub mod optim;
pub mod pgo;
pub mod ply;
pub mod raster;
pub mod rng;
pub mod slam;
pub mod spectral;
pub mod track;
