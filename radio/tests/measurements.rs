#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The measurement file format: round trip and clear errors on bad input.

use radio::{Aoa, Measurement, Measurements};
use std::path::Path;

fn sample() -> Measurements {
    Measurements {
        dimension: 3,
        anchors: vec![radio::Anchor {
            id: 4,
            position: glam::DVec3::new(1.0, 2.0, 2.5),
        }],
        frames: vec![
            radio::Frame {
                frame: 0,
                timestamp: 0.0,
                orientation: Some(glam::DQuat::from_rotation_z(0.3)),
                measurements: vec![Measurement {
                    pa: 0,
                    distance: 3.25,
                    var_distance: 1e-4,
                    aoa: Some(Aoa {
                        az: 0.1,
                        el: -0.2,
                        var_az: 1e-3,
                        var_el: 2e-3,
                    }),
                    amplitude: Some(0.01),
                }],
            },
            radio::Frame {
                frame: 1,
                timestamp: 0.033,
                orientation: Some(glam::DQuat::IDENTITY),
                measurements: vec![],
            },
        ],
    }
}

#[test]
fn round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.json");
    let m = sample();
    datasets_synth::files::write_atomic(&path, m.to_json().as_bytes()).unwrap();
    let back = Measurements::read(&path).unwrap();
    assert_eq!(back, m);
    // Nothing but the file itself is left in the folder.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

fn err_of(text: &str) -> String {
    Measurements::parse(text, Path::new("meas.json"))
        .unwrap_err()
        .to_string()
}

#[test]
fn bad_input_names_the_place() {
    let good = sample().to_json();
    assert!(Measurements::parse(&good, Path::new("x")).is_ok());
    // A missing field: named with its frame and measurement.
    let e = err_of(&good.replacen("\"var_distance\": 0.0001,", "", 1));
    assert!(
        e.contains("meas.json")
            && e.contains("frame 0, measurement 0")
            && e.contains("var_distance"),
        "{e}"
    );
    // A missing required structural field: serde names it with the line.
    let e = err_of(&good.replacen("\"pa\": 4,", "", 1));
    assert!(e.contains("pa") && e.contains("line"), "{e}");
    // NaN written as null (what serializers do with NaN).
    let e = err_of(&good.replacen("3.25", "null", 1));
    assert!(
        e.contains("frame 0, measurement 0") && e.contains("distance"),
        "{e}"
    );
    // A literal NaN is not JSON: the parser names line and column.
    let e = err_of(&good.replacen("3.25", "NaN", 1));
    assert!(e.contains("line") && e.contains("column"), "{e}");
    // Negative distance.
    let e = err_of(&good.replacen("3.25", "-3.25", 1));
    assert!(
        e.contains("frame 0, measurement 0") && e.contains("negative distance"),
        "{e}"
    );
    // Unknown PA.
    let e = err_of(&good.replacen("\"pa\": 4", "\"pa\": 7", 1));
    assert!(
        e.contains("unknown pa id 7") && e.contains("anchors: 4"),
        "{e}"
    );
    // Half an angle.
    let e = err_of(&good.replacen("\"el\": -0.2,", "", 1));
    assert!(e.contains("give all of az, el"), "{e}");
    // Wrong format string.
    let e = err_of(&good.replacen("mipslam-radio-measurements", "other", 1));
    assert!(e.contains("format"), "{e}");
}
