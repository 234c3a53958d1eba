//! Helpers shared by the command-line tests: run the `mipslam` binary and read what it printed.

use std::process::{Command, Output};

/// Runs `mipslam` with `args`.
pub fn mipslam(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mipslam"))
        .args(args)
        // Tests keep the CPU adapter (lavapipe), whatever GPU the machine has.
        .env("MIPSLAM_ADAPTER", "cpu")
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

/// A deterministic pseudo-random stream (xorshift64*).
#[allow(dead_code)]
pub struct Rng(pub u64);

#[allow(dead_code)]
impl Rng {
    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let u = (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64;
        (lo + (hi - lo) * u) as f32
    }
}

/// `n` anisotropic, randomly rotated Gaussians (scales 1–10 cm, some flat) in front of the
/// identity camera, 1–3 m away, inside a 90°×60° view.
#[allow(dead_code)]
pub fn random_map(n: usize, seed: u64) -> splat::gaussians::Gaussians {
    let mut r = Rng(seed);
    let mut g = splat::gaussians::Gaussians::default();
    for _ in 0..n {
        let z = r.range(1.0, 3.0);
        g.push(
            [
                r.range(-1.0, 1.0) * z * 0.8,
                r.range(-1.0, 1.0) * z * 0.5,
                z,
            ],
            [
                r.range(-4.5, -2.3),
                r.range(-4.5, -2.3),
                r.range(-5.5, -3.0),
            ],
            [
                r.range(-1.0, 1.0),
                r.range(-1.0, 1.0),
                r.range(-1.0, 1.0),
                r.range(-1.0, 1.0),
            ],
            r.range(-1.0, 4.0),
            [r.range(0.0, 1.0), r.range(0.0, 1.0), r.range(0.0, 1.0)],
        );
    }
    g
}

/// Synthesises a 2-frame room0 sequence at `scale` (1×1 supersampling) into `dir`; fails the
/// test when synth does.
#[allow(dead_code)]
pub fn tiny_sequence(dir: &std::path::Path, scale: &str) {
    let o = mipslam(&[
        "synth",
        "--preset",
        "room0",
        "--frames",
        "2",
        "--scale",
        scale,
        "--spp",
        "1",
        "--out",
        dir.to_str().expect("a UTF-8 path"),
    ]);
    assert!(o.status.success(), "{}", text(&o));
}
