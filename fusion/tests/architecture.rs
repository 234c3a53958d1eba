//! The direction of dependencies between the workspace's crates (DESIGN.md, "Crates"): `shaders`
//! depends on nothing; `splat` (visual half) on `shaders` only; `radio` (radio half) and
//! `datasets-synth` on no workspace crate; the two halves never on each other, and no algorithm
//! crate on the dataset crate except for its tests; `fusion` is the only crate that knows them
//! all. Read from `cargo metadata`, so a dependency added to any Cargo.toml fails here.

use std::collections::BTreeSet;
use std::process::Command;

use serde_json::Value;

const WORKSPACE: [&str; 5] = ["shaders", "splat", "radio", "fusion", "datasets-synth"];

/// (package, dependency name, kind: "normal", "dev" or "build") for every dependency of every
/// workspace package.
fn dependency_edges() -> Vec<(String, String, String)> {
    let manifest = concat!(env!("CARGO_MANIFEST_DIR"), "/../Cargo.toml");
    let out = Command::new(env!("CARGO"))
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .args(["--manifest-path", manifest])
        .output()
        .expect("running cargo metadata");
    assert!(
        out.status.success(),
        "cargo metadata failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: Value = serde_json::from_slice(&out.stdout).expect("cargo metadata JSON");
    let mut edges = Vec::new();
    for pkg in meta["packages"].as_array().expect("packages") {
        let name = pkg["name"].as_str().expect("package name").to_string();
        for dep in pkg["dependencies"].as_array().expect("dependencies") {
            let kind = dep["kind"].as_str().unwrap_or("normal").to_string();
            let dep_name = dep["name"].as_str().expect("dependency name").to_string();
            edges.push((name.clone(), dep_name, kind));
        }
    }
    let names: BTreeSet<&str> = edges.iter().map(|(p, _, _)| p.as_str()).collect();
    for crate_name in WORKSPACE {
        // `shaders` has no normal dependency but a dev one, so every crate appears.
        assert!(
            names.contains(crate_name),
            "{crate_name} missing from cargo metadata"
        );
    }
    edges
}

/// Workspace crates that `package` depends on with a dependency of one of `kinds`.
fn workspace_deps(
    edges: &[(String, String, String)],
    package: &str,
    kinds: &[&str],
) -> BTreeSet<String> {
    edges
        .iter()
        .filter(|(p, d, k)| {
            p == package && WORKSPACE.contains(&d.as_str()) && kinds.contains(&k.as_str())
        })
        .map(|(_, d, _)| d.clone())
        .collect()
}

#[test]
fn crates_depend_in_the_designed_direction() {
    let edges = dependency_edges();
    let built = ["normal", "build"];
    let set = |names: &[&str]| names.iter().map(|s| s.to_string()).collect::<BTreeSet<_>>();

    // shaders: nothing at all outside its tests.
    let shader_deps: Vec<_> = edges
        .iter()
        .filter(|(p, _, k)| p == "shaders" && k != "dev")
        .map(|(_, d, k)| format!("{d} ({k})"))
        .collect();
    assert!(
        shader_deps.is_empty(),
        "shaders must not depend on anything: {shader_deps:?}"
    );

    assert_eq!(workspace_deps(&edges, "splat", &built), set(&["shaders"]));
    assert_eq!(workspace_deps(&edges, "radio", &built), set(&[]));
    assert_eq!(workspace_deps(&edges, "datasets-synth", &built), set(&[]));

    // The two halves never on each other, not even in their tests.
    let all = ["normal", "build", "dev"];
    assert!(!workspace_deps(&edges, "splat", &all).contains("radio"));
    assert!(!workspace_deps(&edges, "radio", &all).contains("splat"));
    // Nothing below fusion depends on it.
    for crate_name in ["shaders", "splat", "radio", "datasets-synth"] {
        assert!(
            !workspace_deps(&edges, crate_name, &all).contains("fusion"),
            "{crate_name} depends on fusion"
        );
    }
}

#[test]
fn dependency_reader_sees_known_edges() {
    // The reader itself: fusion's known normal dependencies and shaders' dev dependency on naga
    // are found, so an empty or misparsed metadata cannot pass the test above.
    let edges = dependency_edges();
    let fusion = workspace_deps(&edges, "fusion", &["normal"]);
    for dep in ["splat", "radio", "datasets-synth"] {
        assert!(
            fusion.contains(dep),
            "fusion's dependency on {dep} not seen"
        );
    }
    assert!(
        edges
            .iter()
            .any(|(p, d, k)| p == "shaders" && d == "naga" && k == "dev"),
        "shaders' dev-dependency on naga not seen"
    );
}
