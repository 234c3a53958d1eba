//! `mipslam synth`: write a synthetic sequence, list presets, or render one ground-truth view.

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use datasets_synth::radio::{ArrayGeometry, BaseStation, RadioConfig, RadioError};
use datasets_synth::{
    Intrinsics, PRESETS, Scene, SynthConfig, files, render_preset_view, synthesize,
};
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `mipslam synth`.
#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SynthArgs {
    #[command(subcommand)]
    render: Option<SynthCommand>,
    /// List the presets and exit.
    #[arg(long)]
    list: bool,
    /// Scene preset (see --list).
    #[arg(long, default_value = "room0")]
    preset: String,
    /// Number of frames.
    #[arg(long, default_value_t = 200)]
    frames: usize,
    /// Resolution scale relative to Replica's 1200x680 (0.25 gives 300x170).
    #[arg(long, default_value_t = 0.25, allow_negative_numbers = true)]
    scale: f64,
    /// Seed of the scene layout, trajectory and sample jitter.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Ground-truth supersampling: SPP x SPP stratified samples per pixel.
    #[arg(long, default_value_t = 4)]
    spp: u32,
    /// Frame rate of the timestamps.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Output directory (must be empty or absent unless --force).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace a non-empty output directory.
    #[arg(long)]
    force: bool,
    /// Walk the path out and back, revisiting the start (a loop-closure sequence for the
    /// SA-PGO back end).
    #[arg(long)]
    revisit: bool,
    /// Walk a circuit: back to the start by another way, looking at what the first frame saw
    /// (a sequence on which the tracker drifts and a loop closure can remove the drift).
    #[arg(long, conflicts_with = "revisit")]
    r#loop: bool,
    /// Degrade vision over a frame range, radio untouched (repeatable):
    /// KIND:FIRST-LAST[:VALUE] with KIND lights-off (dark, noisy colour; VALUE the gain, default
    /// 0.03), textureless (plain materials), depth-dropout (VALUE the fraction lost,
    /// default 1) or depth-noise (axial noise of std VALUE*z^2, default 0.0025 per metre: 1 cm
    /// at 2 m). Written to degraded.json.
    #[arg(long, value_name = "KIND:FIRST-LAST[:VALUE]", value_parser = datasets_synth::degrade::Degradation::parse)]
    degrade: Vec<datasets_synth::degrade::Degradation>,
    #[command(flatten)]
    radio: RadioArgs,
}

/// The radio channel simulation written to `<out>/radio/` (defaults: see
/// `datasets_synth::radio::RadioConfig`).
#[derive(Debug, Args)]
struct RadioArgs {
    /// Write no radio folder.
    #[arg(long, conflicts_with_all = ["radio_fc", "radio_bandwidth", "radio_subcarriers", "radio_snr_db", "radio_max_order", "radio_bs"])]
    no_radio: bool,
    /// Radio carrier frequency, Hz (default 7e9); the 3x3x3 array is resized to 0.8 x half the
    /// wavelength of the highest subcarrier (fc + B/2).
    #[arg(long, value_name = "HZ", allow_negative_numbers = true)]
    radio_fc: Option<f64>,
    /// Radio bandwidth, Hz (default 2e9).
    #[arg(long, value_name = "HZ", allow_negative_numbers = true)]
    radio_bandwidth: Option<f64>,
    /// Number of subcarriers (default 256).
    #[arg(long, value_name = "N")]
    radio_subcarriers: Option<usize>,
    /// Per-sample SNR of a free-space path at 1 m, dB (default 10).
    #[arg(long, value_name = "DB", allow_negative_numbers = true)]
    radio_snr_db: Option<f64>,
    /// Highest reflection order, 0..=2 (default 2).
    #[arg(long, value_name = "ORDER")]
    radio_max_order: Option<usize>,
    /// A base station position "x,y,z" in metres (repeatable; replaces the default one near a
    /// corner at 0.8 of the room height).
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true, value_parser = parse_point)]
    radio_bs: Vec<[f64; 3]>,
}

fn parse_point(text: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let values: Result<Vec<f64>, _> = parts.iter().map(|p| p.parse::<f64>()).collect();
    match values {
        Ok(v) if v.len() == 3 && v.iter().all(|x| x.is_finite()) => Ok([v[0], v[1], v[2]]),
        _ => Err(format!(
            "expected three comma-separated finite numbers x,y,z in metres, got {text:?}"
        )),
    }
}

/// The flag that sets a `RadioConfig` field.
fn radio_flag(what: &str) -> &'static str {
    match what {
        "fc_hz" => "--radio-fc",
        "bandwidth_hz" => "--radio-bandwidth",
        "subcarriers" => "--radio-subcarriers",
        "snr_db" => "--radio-snr-db",
        "max_order" => "--radio-max-order",
        _ => "--radio-bs",
    }
}

/// The radio configuration of the flags, checked (base stations against the preset's room),
/// with errors that name the flag.
fn radio_config(args: &RadioArgs, preset: &str, seed: u64) -> anyhow::Result<Option<RadioConfig>> {
    if args.no_radio {
        return Ok(None);
    }
    let mut rc = RadioConfig::default();
    if let Some(fc) = args.radio_fc {
        rc.fc_hz = fc;
    }
    if let Some(b) = args.radio_bandwidth {
        rc.bandwidth_hz = b;
    }
    // A changed band gets the array that is unambiguous up to its highest subcarrier.
    let f_max = rc.fc_hz + rc.bandwidth_hz / 2.0;
    if (args.radio_fc.is_some() || args.radio_bandwidth.is_some())
        && f_max.is_finite()
        && f_max > 0.0
    {
        rc.array = ArrayGeometry::unambiguous_cube(f_max, rc.speed_of_light);
    }
    if let Some(n) = args.radio_subcarriers {
        rc.subcarriers = n;
    }
    if let Some(snr) = args.radio_snr_db {
        rc.snr_db = snr;
    }
    if let Some(order) = args.radio_max_order {
        rc.max_order = order;
    }
    rc.base_stations = args
        .radio_bs
        .iter()
        .enumerate()
        .map(|(id, &position)| BaseStation { id, position })
        .collect();
    if let Err(e) = datasets_synth::radio::validate_config(&rc) {
        match e {
            RadioError::Invalid { what, message } => bail!("{}: {message}", radio_flag(what)),
            other => bail!("--radio-bs: {other}"),
        }
    }
    // An unknown preset is reported by the synthesis itself.
    if let Ok(scene) = Scene::preset(preset, seed) {
        for bs in &rc.base_stations {
            if let Err(m) = datasets_synth::radio::check_base_station(&scene, bs.position) {
                let [x, y, z] = bs.position;
                bail!("--radio-bs {x},{y},{z}: {m} (room {preset} seed {seed})");
            }
        }
    }
    Ok(Some(rc))
}

#[derive(Debug, Subcommand)]
enum SynthCommand {
    /// Render the ground truth of a preset at one pose and camera: rgb.png, depth.exr, rgb.exr.
    Render(RenderArgs),
}

#[derive(Debug, Args)]
struct RenderArgs {
    /// Scene preset.
    #[arg(long, default_value = "room0")]
    preset: String,
    /// Scene seed (the same seed as the sequence gives the same room).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Camera-to-world pose, 16 numbers row-major.
    #[arg(long, allow_hyphen_values = true)]
    c2w: String,
    /// Replica scale for the intrinsics; overridden by --width/--height/--fx/--fy/--cx/--cy.
    #[arg(long, default_value_t = 0.25, allow_negative_numbers = true)]
    scale: f64,
    /// Image width in pixels.
    #[arg(long)]
    width: Option<u32>,
    /// Image height in pixels.
    #[arg(long)]
    height: Option<u32>,
    /// Focal length x, pixels.
    #[arg(long)]
    fx: Option<f64>,
    /// Focal length y, pixels.
    #[arg(long)]
    fy: Option<f64>,
    /// Principal point x, pixels.
    #[arg(long)]
    cx: Option<f64>,
    /// Principal point y, pixels.
    #[arg(long)]
    cy: Option<f64>,
    /// Supersampling: SPP x SPP samples per pixel.
    #[arg(long, default_value_t = 4)]
    spp: u32,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `mipslam synth`.
pub fn run(args: SynthArgs) -> anyhow::Result<()> {
    if let Some(SynthCommand::Render(r)) = args.render {
        return render(r);
    }
    if args.list {
        for (name, what) in PRESETS {
            println!("{name:<10} {what}");
        }
        return Ok(());
    }
    let Some(out) = args.out else {
        bail!("--out DIR is required (or --list)");
    };
    let radio = radio_config(&args.radio, &args.preset, args.seed)?;
    let cfg = SynthConfig {
        preset: args.preset,
        frames: args.frames,
        scale: args.scale,
        seed: args.seed,
        spp: args.spp,
        fps: args.fps,
        radio,
        revisit: args.revisit,
        closed: args.r#loop,
        degrade: args.degrade,
    };
    synthesize_with_progress(&cfg, &out, args.force).map(|_| ())
}

/// Synthesises with a progress bar and prints the one-line summary.
pub fn synthesize_with_progress(
    cfg: &SynthConfig,
    out: &std::path::Path,
    force: bool,
) -> anyhow::Result<datasets_synth::SynthSummary> {
    let start = Instant::now();
    let bar = super::progress_bar(cfg.frames as u64, &format!("synth {}", cfg.preset));
    let summary = synthesize(cfg, out, force, &mut |done, _| {
        bar.set_position(done as u64);
        true
    });
    bar.finish_and_clear();
    let summary = summary.with_context(|| format!("synthesising into {}", out.display()))?;
    let k = summary.intrinsics;
    println!(
        "synth: {} seed {} -> {}: {} frames {}x{} (fx {:.1}), path {:.2} m, rotation {:.0} deg, spp {}x{}, {:.1} s",
        cfg.preset,
        cfg.seed,
        out.display(),
        summary.frames,
        k.width,
        k.height,
        k.fx,
        summary.path_length,
        summary.rotation.to_degrees(),
        cfg.spp,
        cfg.spp,
        start.elapsed().as_secs_f64()
    );
    if let Some(r) = &summary.radio {
        let orders: Vec<String> = r.vas_per_order.iter().map(|n| n.to_string()).collect();
        println!(
            "synth radio: {} base station(s), VAs per order {}, {:.1} valid paths per frame, cfr.bin {:.1} MB, simulated in {:.2} s, written in {:.2} s",
            r.base_stations,
            orders.join("/"),
            r.mean_paths_per_frame,
            r.cfr_bytes as f64 / 1e6,
            r.simulate_seconds,
            r.write_seconds
        );
    }
    Ok(summary)
}

fn render(r: RenderArgs) -> anyhow::Result<()> {
    let c2w = super::parse_c2w(&r.c2w)?;
    if !(r.scale.is_finite() && r.scale > 0.0) {
        bail!("--scale {} must be positive", r.scale);
    }
    let base = Intrinsics::replica_scaled(r.scale);
    let width = r.width.unwrap_or(base.width);
    let height = r.height.unwrap_or(base.height);
    let k = Intrinsics {
        width,
        height,
        fx: r.fx.unwrap_or(base.fx),
        fy: r.fy.unwrap_or(base.fy),
        cx: r.cx.unwrap_or((f64::from(width) - 1.0) / 2.0),
        cy: r.cy.unwrap_or((f64::from(height) - 1.0) / 2.0),
    };
    // `validate` reports a String (no error type): its text is kept.
    k.validate().map_err(|m| anyhow::anyhow!("camera: {m}"))?;
    if r.spp == 0 || r.spp > 64 {
        bail!("--spp {} must be in 1..=64", r.spp);
    }
    let start = Instant::now();
    let view = render_preset_view(&r.preset, r.seed, &k, &c2w, r.spp)?;
    std::fs::create_dir_all(&r.out).with_context(|| format!("creating {}", r.out.display()))?;
    files::write_atomic(
        &r.out.join("rgb.png"),
        &files::encode_rgb_png(k.width, k.height, &view.rgb),
    )?;
    let depth =
        files::encode_exr(k.width, k.height, &[("Y", &view.depth)]).map_err(anyhow::Error::msg)?;
    files::write_atomic(&r.out.join("depth.exr"), &depth)?;
    let chans: Vec<Vec<f32>> = (0..3)
        .map(|c| view.rgb.iter().map(|p| p[c]).collect())
        .collect();
    let rgb = files::encode_exr(
        k.width,
        k.height,
        &[("R", &chans[0]), ("G", &chans[1]), ("B", &chans[2])],
    )
    .map_err(anyhow::Error::msg)?;
    files::write_atomic(&r.out.join("rgb.exr"), &rgb)?;
    println!(
        "synth render: {} seed {} at {}x{} (fx {:.1}), spp {}x{} -> {} ({:.2} s)",
        r.preset,
        r.seed,
        k.width,
        k.height,
        k.fx,
        r.spp,
        r.spp,
        r.out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
