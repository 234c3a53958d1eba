//! `mipslam radio SEQ --out RUN --method fingerprint`: the RSS fingerprinting baseline on a
//! sequence's radio channel. Writes the same files as an MP-SLAM run where they apply:
//! `traj_radio_tum.txt`, `metrics.json` (agent error, the settings, the PEB), `timings.json` and
//! `plots/peb.png`.

use crate::cli::radio::RadioArgs;
use anyhow::Context;
use datasets_synth::files::write_atomic;
use datasets_synth::radio::RadioDataset;
use fusion::radio_baselines::{
    FingerprintOptions, error_and_peb_plot, fingerprint, peb_per_frame, peb_summary,
};
use glam::DMat4;
use serde_json::json;
use std::time::Instant;

/// Runs the baseline with the flags of `mipslam radio`.
pub fn run(args: &RadioArgs) -> anyhow::Result<()> {
    let t_all = Instant::now();
    let seq = datasets_synth::Sequence::open(&args.seq)
        .with_context(|| format!("opening {}", args.seq.display()))?;
    let mut poses: Vec<DMat4> = seq.poses().with_context(|| {
        format!(
            "{}: fingerprinting is scored against ground-truth poses",
            args.seq.display()
        )
    })?;
    if let Some(n) = args.frames {
        poses.truncate(n);
    }
    let scene = seq
        .scene()?
        .with_context(|| format!("{}: no scene.json, so no survey can be simulated (fingerprinting needs a synthetic sequence)", args.seq.display()))?;
    let ds = RadioDataset::read(&args.seq)
        .with_context(|| format!("{}: no readable radio/ folder", args.seq.display()))?;
    let opts = FingerprintOptions {
        spacing: args.grid_spacing,
        shadowing_db: args.shadowing_db,
        k: args.knn,
        weighted: !args.unweighted,
        base_stations: args.base_stations,
        seed: args.seed,
        ..FingerprintOptions::default()
    };
    let r = fingerprint(&scene, &ds, &poses, &opts)?;
    let bounds = peb_per_frame(&ds, &poses);
    let peb = peb_summary(&bounds, &r.agent_error);
    std::fs::create_dir_all(args.out.join("plots"))
        .with_context(|| format!("creating {}", args.out.display()))?;
    let stamps: Vec<f64> = (0..poses.len())
        .map(|i| ds.frames.get(i).map_or(i as f64, |f| f.timestamp))
        .collect();
    let mut tum = String::from(
        "# mipslam radio --method fingerprint: timestamp tx ty tz qx qy qz qw (orientation: identity, not estimated)\n",
    );
    for (t, p) in stamps.iter().zip(&r.positions) {
        tum.push_str(&datasets_synth::dataset::tum_record(
            *t,
            *p,
            [0.0, 0.0, 0.0, 1.0],
        ));
        tum.push('\n');
    }
    write_atomic(&args.out.join("traj_radio_tum.txt"), tum.as_bytes())?;
    let skip = args.skip.min(r.agent_error.len());
    let late = &r.agent_error[skip..];
    let rms = |v: &[f64]| (v.iter().map(|e| e * e).sum::<f64>() / v.len().max(1) as f64).sqrt();
    let out = json!({
        "protocol": {
            "method": "RSS fingerprinting: offline radio map of the received power per base station (dB, 10 log10 of the summed path powers plus the noise power) on a grid, log-normal shadowing N(0, σ²) dB drawn independently on every surveyed and every measured power, online kNN in RSS space (Euclidean over base stations)",
            "agent": "Euclidean error of the estimated position against the ground-truth camera centre, per frame; no alignment",
        },
        "options": opts,
        "metrics": {
            "frames": r.agent_error.len(),
            "agent_error": r.agent_error,
            "agent_rmse": r.agent_rmse,
            "agent_rmse_after_skip": rms(late),
            "skip": skip,
            "agent_median": r.agent_median,
            "agent_max": r.agent_max,
            "grid_points": r.grid_points,
            "base_stations": r.base_stations,
        },
        "peb": &peb,
    });
    write_atomic(
        &args.out.join("metrics.json"),
        serde_json::to_string_pretty(&out)?.as_bytes(),
    )?;
    write_atomic(
        &args.out.join("plots").join("peb.png"),
        &error_and_peb_plot(
            "RSS fingerprinting error and the multipath position error bound",
            &stamps,
            &r.agent_error,
            &peb,
        ),
    )?;
    let timings = json!({
        "survey_s": r.survey_s,
        "locate_ms_per_frame": r.locate_ms,
        "total_s": t_all.elapsed().as_secs_f64(),
        "peak_rss_mib": crate::cli::radio::peak_rss_mib(),
    });
    write_atomic(
        &args.out.join("timings.json"),
        serde_json::to_string_pretty(&timings)?.as_bytes(),
    )?;
    println!(
        "fingerprinting: {} survey points, {} base station(s), spacing {} m, shadowing {} dB, k {}{}",
        r.grid_points,
        r.base_stations,
        opts.spacing,
        opts.shadowing_db,
        opts.k,
        if opts.weighted { " (weighted)" } else { "" }
    );
    println!(
        "agent RMSE {:.3} m (median {:.3}, max {:.3}) over {} frames; PEB RMS {:.2} cm, RMSE / PEB {:.0}",
        r.agent_rmse,
        r.agent_median,
        r.agent_max,
        r.agent_error.len(),
        100.0 * peb.peb_rms,
        peb.rmse_over_peb
    );
    println!("wrote {}", args.out.display());
    Ok(())
}
