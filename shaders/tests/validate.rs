//! Parses and validates every WGSL kernel with naga (all validation flags, all capabilities the
//! lavapipe device reports), so a broken shader fails `cargo test` rather than a user's run; and
//! checks that `shaders::ALL` lists every `.wgsl` file in the folder.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use naga::valid::{Capabilities, ValidationFlags, Validator};
use std::collections::BTreeSet;

#[test]
fn every_shader_parses_and_validates() {
    for shader in shaders::ALL {
        let module = naga::front::wgsl::parse_str(shader.source)
            .unwrap_or_else(|e| panic!("{}: {}", shader.file, e.emit_to_string(shader.source)));
        let mut validator = Validator::new(ValidationFlags::all(), Capabilities::all());
        if let Err(e) = validator.validate(&module) {
            panic!("{}: {}", shader.file, e.emit_to_string(shader.source));
        }
        assert!(
            !module.entry_points.is_empty(),
            "{} has no entry point",
            shader.file
        );
    }
}

#[test]
fn list_matches_folder() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/wgsl");
    let on_disk: BTreeSet<String> = std::fs::read_dir(dir)
        .expect("read shaders/wgsl")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".wgsl"))
        .collect();
    let listed: BTreeSet<String> = shaders::ALL.iter().map(|s| s.file.to_owned()).collect();
    assert_eq!(on_disk, listed, "shaders::ALL and shaders/wgsl/ disagree");
    assert!(shaders::by_file("prefix_sum.wgsl").is_some());
}

#[test]
fn validator_rejects_a_broken_kernel() {
    // The test above must be able to fail: a type error is caught.
    let src = "@compute @workgroup_size(1) fn main() { let x: u32 = 1.5; }";
    let parsed = naga::front::wgsl::parse_str(src);
    let failed = match parsed {
        Err(_) => true,
        Ok(m) => Validator::new(ValidationFlags::all(), Capabilities::all())
            .validate(&m)
            .is_err(),
    };
    assert!(failed);
}
