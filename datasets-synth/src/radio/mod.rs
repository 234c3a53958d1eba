//! The radio channel simulator: specular multipath between base stations and the camera (the
//! user equipment, UE) in the analytic room of [`Scene`](crate::Scene), by the image method,
//! and the channel frequency response (CFR) that an antenna array on the camera would measure.
//!
//! # Model and conventions
//!
//! - **World frame**: the scene's (right-handed, z up, metres). Base stations (the physical
//!   anchors) are points in it; the room spans [0, Lx] × [0, Ly] × [0, H].
//! - **Body frame**: the camera's OpenCV frame (x right, y down, z forward), origin at the camera
//!   centre. A c2w pose maps body to world: `p_world = R_c2w p_body + t_c2w`. The UE position is
//!   the camera centre `t_c2w`; antenna `a` sits at `t_c2w + R_c2w · positions_body[a]`.
//! - **Reflecting surfaces**: the six room surfaces (floor, ceiling, four walls) in scene order,
//!   each a rectangle on the plane `n · x = offset` (n the inward unit normal) with the
//!   reflection coefficient of its radio material. Furniture does not reflect; it only blocks.
//! - **Virtual anchors** (VAs), per base station: order 0 is the base station itself (the
//!   line-of-sight path, id 0); order 1 is its mirror image in each surface (ids 1..=6, in surface
//!   order); order 2 (if `max_order ≥ 2`) is the mirror of the order-1 VA of surface i in another
//!   surface j ≠ i (ids 7..=36, i major, j minor). `surfaces` lists the surfaces in the order the
//!   wave hits them on its way from the base station to the UE (`[i, j]` for the VA above).
//!   Mirror images in perpendicular surfaces commute, so `[i, j]` and `[j, i]` of perpendicular
//!   walls share one position (a corner reflector); in a box room at most one of the two paths
//!   is valid at a time. Only the 6 pairs of parallel surfaces give distinct positions for the
//!   two orders, so the 30 order-2 VAs have 18 distinct positions.
//! - **Path validity**: the reflection points are back-traced from the UE towards the VA; a path
//!   exists only if every reflection point lies strictly between its segment's ends, on the
//!   surface's rectangle (tolerance [`SURFACE_TOLERANCE`]), and no segment (BS → q1 → … → UE, or
//!   BS → UE for line of sight) is blocked by an object ([`crate::scene::Tracer::occluded`]).
//!   Thin objects (rugs on the floor, paintings on walls) therefore block the reflections off the
//!   surface they cover.
//! - **Distance and delay**: `distance_m = ‖VA − p_UE‖` (the unfolded specular path length) and
//!   `delay_s = distance_m / c`.
//! - **Angle of arrival**, body frame: `u_world` is the unit vector from the UE towards the last
//!   reflection point (towards the base station for line of sight), i.e. the direction the wave
//!   comes from; `u_body = R_c2wᵀ u_world`; azimuth `atan2(u_body.x, u_body.z)` (0 = camera
//!   forward, positive to the right), elevation `asin(−u_body.y)` (positive = up).
//! - **Gain**: `g = (Π reflection coefficients) · c / (4π fc d)`: real and frequency-flat (free
//!   space amplitude at the carrier, no polarisation or angle dependence), stored as `[re, im]`.
//! - **Subcarriers**: `f_n = fc + (n − (N − 1)/2) · B/N`, n = 0..N−1 (spacing B/N; the delay axis
//!   is unambiguous over N/B, 128 ns = 38 m with the defaults: 2 GHz, 256 subcarriers).
//! - **CFR**: `H[a][n] = Σ_p g_p exp(−j 2π f_n (τ_p − u_p,world · r_a,world / c)) + w` (plane
//!   waves across the array), with `r_a,world = R_c2w · positions_body[a]`, and w complex white
//!   Gaussian with `E|w|² = σ²`.
//! - **SNR**: `σ² = (c / (4π fc · 1 m))² / 10^(snr_db/10)`: `snr_db` is the per-sample SNR of a
//!   free-space path at 1 m.
//! - **Noise stream**: the crate's SplitMix64 ([`crate::rng::Rng`]) seeded with `seed` and the
//!   stream `hash(frame, bs index)`, drawn antenna-major, subcarrier-minor, real part first; so
//!   identical inputs give identical bytes whatever the thread order.
//!
//! # Files (under `<seq>/radio/`, see [`RadioDataset::write`])
//!
//! ```text
//! config.json    the effective RadioConfig, noise variance, frequency rule and conventions
//! surfaces.json  the reflecting surfaces: index, name, label, coefficient, plane, corners
//! vas.json       every VA (order 0 = the base station) with the frames in which it is visible
//! paths.json     {"frames": [{"frame", "timestamp", "paths": [...]}]}: the true paths
//! cfr.json       the header of cfr.bin (dimensions, frequencies, noise variance, byte count)
//! cfr.bin        complex64 little-endian (f32 re, f32 im), [frame][bs][antenna][subcarrier]
//! ```

mod channel;
mod config;
mod image_method;
mod io;
mod placement;
mod simulation;

pub use channel::channel_response;
pub use config::{
    ArrayGeometry, BaseStation, MAX_ANTENNAS, MAX_SUBCARRIERS, RadioConfig, RadioError,
    SPEED_OF_LIGHT, default_seed, effective_config, validate_config,
};
pub use image_method::{
    FramePaths, PathsFile, RadioPath, ReflectingSurface, SURFACE_TOLERANCE, VirtualAnchor,
    reflecting_surfaces, trace_path, trace_paths, virtual_anchors,
};
pub use io::{
    CFR_FORMAT, CFR_VERSION, CONFIG_FORMAT, CONFIG_VERSION, CfrHeader, Conventions, RADIO_DIR,
    RadioConfigFile,
};
pub use placement::{
    DEFAULT_BS_HEIGHT_FRACTION, DEFAULT_BS_INSET, MIN_BS_CLEARANCE, check_base_station,
    default_base_station,
};
pub use simulation::{MAX_CFR_BYTES, RadioDataset, RadioSummary, simulate};
