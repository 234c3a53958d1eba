//! `mipslam gpu`: which adapter mipslam uses, and a prefix sum run on it against Rust.

use anyhow::{Context, bail};
use clap::Args;
use splat::gpu::{AdapterChoice, GpuContext, PrefixSum};

/// Arguments of `mipslam gpu`.
#[derive(Debug, Args)]
pub struct GpuArgs {
    /// The same as `--adapter auto` (kept for old scripts).
    #[arg(long)]
    fastest: bool,
    /// Elements in the test prefix sum.
    #[arg(long, default_value_t = 1_000_000)]
    n: u32,
}

/// Runs `mipslam gpu`: lists every adapter, then checks a kernel on the chosen one.
pub fn run(args: GpuArgs) -> anyhow::Result<()> {
    let adapters = splat::gpu::list_adapters();
    println!("gpu: {} adapter(s) on Vulkan:", adapters.len());
    for (name, driver, _) in &adapters {
        println!("  {name}  driver {driver}");
    }
    let choice = if args.fastest {
        AdapterChoice::Auto
    } else {
        splat::gpu::process_choice()
    };
    let ctx = GpuContext::from_choice(&choice).context("creating the GPU context")?;
    let (ms, ok) = check(&ctx, args.n)?;
    if !ok {
        bail!("prefix sum on {} disagrees with the CPU", ctx.describe());
    }
    println!(
        "gpu: --adapter {choice} uses {} (driver {} {}), max storage binding {} MiB; prefix sum of {} u32 matches the CPU in {:.1} ms",
        ctx.describe(),
        ctx.info.driver,
        ctx.info.driver_info,
        ctx.limits.max_storage_buffer_binding_size >> 20,
        args.n,
        ms
    );
    Ok(())
}

/// Runs an exclusive prefix sum of `n` pseudo-random values; returns (milliseconds, agrees).
pub fn check(ctx: &GpuContext, n: u32) -> anyhow::Result<(f64, bool)> {
    let data: Vec<u32> = (0..n)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 22) & 1023)
        .collect();
    let scan = PrefixSum::new(ctx);
    let buffer = ctx.storage_buffer("data", &data)?;
    ctx.wait()?;
    let start = std::time::Instant::now();
    let total = scan.scan_in_place(ctx, &buffer, n)?;
    ctx.wait()?;
    let ms = start.elapsed().as_secs_f64() * 1e3;
    let got = ctx.read_buffer(&buffer, 4 * u64::from(n.max(1)))?;
    let got: &[u32] = bytemuck_cast(&got);
    let total = ctx.read_buffer(&total, 4)?;
    let mut acc = 0u32;
    let mut ok = true;
    for (i, &x) in data.iter().enumerate() {
        ok &= got[i] == acc;
        acc = acc.wrapping_add(x);
    }
    ok &= bytemuck_cast(&total)[0] == acc;
    Ok((ms, ok))
}

fn bytemuck_cast(bytes: &[u8]) -> &[u32] {
    splat::gpu::as_u32(bytes)
}
