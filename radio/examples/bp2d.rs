//! Runs the 2D range-only filter on the reference scenario export or a generated room:
//! `cargo run --release -p radio --example bp2d -- [scenario.json|room] [particles] [steps]`.

use radio::scenario::{RoomSettings, load_reference, rectangular_room, run};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let src = args.get(1).map(String::as_str).unwrap_or("room");
    let particles: usize = args
        .get(2)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(10_000);
    let steps: Option<usize> = args.get(3).map(|s| s.parse()).transpose()?;
    let (scenario, params) = if src == "room" {
        let seed: u64 = std::env::var("BP_SEED")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(1);
        let s = rectangular_room(&RoomSettings {
            seed,
            step_length: std::env::var("BP_STEP")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0.05),
            ..RoomSettings::default()
        });
        let p = radio::BpParams {
            particles,
            seed: std::env::var("BP_SEED")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(1),
            ..radio::BpParams::default()
        };
        (s, p)
    } else {
        load_reference(std::path::Path::new(src), particles)?
    };
    if std::env::var("BP_DEBUG").is_ok() {
        let mut f = radio::BpSlam::new(params.clone(), 2, &scenario.pas, scenario.prior)?;
        for k in 1..scenario.trajectory.len().min(steps.unwrap_or(usize::MAX)) {
            let rep = f.step(&radio::StepInput {
                dt: scenario.dt,
                orientation: None,
                measurements: &scenario.measurements[k],
            })?;
            if k % 4 != 0 {
                continue;
            }
            for v in f.detected() {
                print!(
                    "[pa{} ({:.2},{:.2}) r{:.2}] ",
                    v.pa, v.position[0], v.position[1], v.existence
                );
            }
            println!();
            println!(
                "{k}: est {:?} true {:?} vel {:?} ess {:.1} pvas {:?}",
                rep.position, scenario.trajectory[k], rep.velocity, rep.ess, rep.pvas
            );
            for m in &scenario.measurements[k] {
                print!("({} {:.2}) ", m.pa, m.distance);
            }
            println!();
            for (j, pa) in scenario.pas.iter().enumerate() {
                print!("pa{j} true {:.2} ", pa.distance(scenario.trajectory[k]));
            }
            println!();
        }
    }
    let mut params = params;
    if let Ok(v) = std::env::var("BP_ANOISE") {
        params.anchor_noise_std = v.parse()?;
    }
    if let Ok(v) = std::env::var("BP_SPREAD") {
        params.agent_message_max_spread = v.parse()?;
    }
    if let Ok(v) = std::env::var("BP_ESS") {
        params.resample_ess = v.parse()?;
    }
    if let Ok(v) = std::env::var("BP_DECOR") {
        params.decorrelate = v == "1";
    }
    if let Ok(v) = std::env::var("BP_SAMPLES") {
        params.agent_message_samples = v.parse()?;
    }
    let r = run(&scenario, &params, steps, [10.0, 1.0])?;
    for (k, e) in r.errors.iter().enumerate() {
        if k % 10 == 0 || k + 1 == r.errors.len() {
            println!("step {k:4}: error {e:.3} m");
        }
    }
    let late = &r.errors[r.errors.len().min(100)..];
    let late_rmse = (late.iter().map(|e| e * e).sum::<f64>() / late.len().max(1) as f64).sqrt();
    let late_max = late.iter().copied().fold(0.0, f64::max);
    println!("after step 100: rmse {late_rmse:.3} max {late_max:.3}");
    println!(
        "{} steps, {} particles: rmse {:.4} m, mean {:.4}, last {:.4}; detected {:?} of {:?}; OSPA(c=10,p=1) {:?}; {:.2} ms/step median ({:.2} mean)",
        r.steps,
        particles,
        r.rmse,
        r.mean,
        r.last,
        r.detected,
        r.true_vas,
        r.ospa,
        r.step_ms_median,
        r.step_ms_mean
    );
    Ok(())
}

#[allow(dead_code)]
fn debug() {}
