//! `mipslam view`: exports a run's map (or takes a .glb), writes the viewer page beside it and
//! serves both on 127.0.0.1.

use anyhow::Context;
use clap::Args;
use std::path::PathBuf;

/// Arguments of `mipslam view`.
#[derive(Debug, Args)]
pub struct ViewArgs {
    /// A run directory (exported to RUN/viewer/map.glb first) or a .glb file.
    pub run: PathBuf,
    /// Port on 127.0.0.1 (0: any free port; the URL is printed).
    #[arg(long, default_value_t = 8080)]
    pub port: u16,
    /// Export at most N Gaussians (the most opaque and largest).
    #[arg(long)]
    pub max_gaussians: Option<usize>,
    /// The run's sequence (keyframe intrinsics, ground truth); default: config.json's.
    #[arg(long)]
    pub sequence: Option<PathBuf>,
}

/// Runs `mipslam view` (serves until interrupted).
pub fn run(a: ViewArgs) -> anyhow::Result<()> {
    let glb = if a.run.is_dir() {
        let dir = a.run.join("viewer");
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let out = dir.join("map.glb");
        super::export::run(super::export::ExportArgs {
            run: a.run.clone(),
            out: out.clone(),
            format: "glb".into(),
            max_gaussians: a.max_gaussians,
            min_opacity: 0.0,
            sequence: a.sequence.clone(),
        })?;
        out
    } else {
        let bytes =
            std::fs::read(&a.run).with_context(|| format!("reading {}", a.run.display()))?;
        fusion::glb::read::read(&bytes).with_context(|| format!("parsing {}", a.run.display()))?;
        a.run.clone()
    };
    let page = fusion::viewer::write_page(&glb)
        .with_context(|| format!("writing the page beside {}", glb.display()))?;
    let dir = page.parent().map(PathBuf::from).unwrap_or_default();
    let server = fusion::viewer::Server::bind(&dir, a.port)
        .with_context(|| format!("binding 127.0.0.1:{}", a.port))?;
    let port = server.port()?;
    println!(
        "view: serving {} at http://127.0.0.1:{port}/ (Ctrl-C stops)",
        page.display()
    );
    use std::io::Write;
    std::io::stdout().flush()?;
    server.serve().context("serving")?;
    Ok(())
}
