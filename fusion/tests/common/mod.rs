//! Helpers shared by the command-line tests: run the `mipslam` binary and read what it printed.

use std::process::{Command, Output};

/// Runs `mipslam` with `args`.
pub fn mipslam(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mipslam"))
        .args(args)
        .output()
        .expect("run mipslam")
}

/// Standard output followed by standard error.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The Node.js helpers' folder `tests/web`, with its npm packages installed (CI runs
/// `npm ci --prefix fusion/tests/web`; see .ci/run). Fails, never skips, when they are missing.
#[allow(dead_code)]
pub fn web_dir() -> std::path::PathBuf {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/web");
    assert!(
        dir.join("node_modules/gltf-validator").is_dir()
            && dir.join("node_modules/playwright-core").is_dir(),
        "the web tests need Node.js and their npm packages: `npm ci --prefix {}` (and `apt-get install chromium` for the browser test)",
        dir.display()
    );
    dir
}
