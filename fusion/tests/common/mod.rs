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
