//! The short version of `mipslam bench fuzz`: every reader gets a few thousand mutants of a
//! valid input (about half a second per reader) and must answer each with Ok or an error, never
//! a panic, a slow input or a memory blow-up; each must accept its own valid seed.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use fusion::fuzz::{FuzzOptions, run, targets};

#[test]
fn every_reader_survives_its_mutants() {
    let tmp = tempfile::tempdir().unwrap();
    let t = targets(&tmp.path().join("seeds")).unwrap();
    assert!(t.len() >= 16, "{} targets", t.len());
    let opts = FuzzOptions {
        seconds: 8.0,
        seed: 2,
        max_input_ms: 2000.0,
        max_rss_mib: 2048,
        only: None,
        out: tmp.path().join("failures"),
    };
    let reports = run(&t, &opts, |_| {}).unwrap();
    let mut total = 0;
    for r in &reports {
        total += r.inputs;
        assert!(r.inputs >= 100, "{}: only {} inputs", r.target, r.inputs);
        // Mutants must reach past the first check: some are refused and some accepted.
        assert!(r.refused > 0, "{}: no mutant refused", r.target);
        assert!(
            r.failures.is_empty(),
            "{}: {:?}",
            r.target,
            r.failures
                .iter()
                .map(|f| format!("{} {}: {}", f.kind, f.input.display(), f.message))
                .collect::<Vec<_>>()
        );
    }
    println!("fuzz: {total} inputs over {} readers", reports.len());
}
