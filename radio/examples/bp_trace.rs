//! Diagnostic: the 2D filter on the reference scenario, printing every N steps the agent error
//! and each detected VA's error against the nearest true VA and its spread.
//! `cargo run --release -p radio --example bp_trace -- SCENARIO.json [EVERY] [DRAW_SEED] [key=value ...]`
use glam::DVec3;
use radio::bp::{BpSlam, StepInput};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let path = std::path::Path::new(
        args.get(1)
            .ok_or("usage: bp_trace SCENARIO.json [EVERY] [DRAW_SEED] [key=value ...]")?,
    );
    let every: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(100);
    let draw: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(0);
    let (mut sc, mut params) = radio::scenario::load_reference(path, 10_000)?;
    let mut v = serde_json::to_value(&params)?;
    for kv in args.iter().skip(4) {
        let (k, val) = kv.split_once('=').ok_or("parameters are NAME=VALUE")?;
        v[k] = serde_json::from_str(val)?;
    }
    params = serde_json::from_value(v)?;
    if draw > 0 {
        let stats = sc.stats.ok_or("the scenario states no statistics")?;
        sc = sc.redraw(&stats, draw);
    }
    let mut f = BpSlam::new(params, 2, &sc.pas, sc.prior)?;
    let mut se = 0.0;
    for k in 1..sc.trajectory.len() {
        let rep = f.step(&StepInput {
            dt: sc.dt,
            orientation: None,
            measurements: &sc.measurements[k],
            displacement: None,
        })?;
        let p = DVec3::from(rep.position);
        let e = p - sc.trajectory[k];
        se += e.length_squared();
        if k % every == 0 || k == sc.trajectory.len() - 1 {
            let c = rep.covariance;
            println!(
                "step {k}: agent err {:.3} ({:+.3},{:+.3}) sd {:.3} ess {:.0} rmse-so-far {:.3}",
                e.length(),
                e.x,
                e.y,
                (c[0] + c[4]).sqrt(),
                rep.ess,
                (se / k as f64).sqrt()
            );
            for d in f.pvas() {
                if d.is_pa || d.existence < 0.01 {
                    continue;
                }
                let pos = DVec3::from(d.position);
                let (ti, te) = sc.vas[d.pa]
                    .iter()
                    .enumerate()
                    .map(|(i, t)| (i, t.distance(pos)))
                    .fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a });
                println!(
                    "   pa{} va{:<3} r {:.6} born {:<4} at ({:.2}, {:.2}) true#{ti} err {:.3} spread {:.3}",
                    d.pa,
                    d.id,
                    d.existence,
                    d.born,
                    pos.x,
                    pos.y,
                    te,
                    (d.covariance[0] + d.covariance[4]).sqrt()
                );
            }
        }
    }
    Ok(())
}
