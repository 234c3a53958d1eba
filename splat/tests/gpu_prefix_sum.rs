//! Runs the WGSL prefix sum on the CPU adapter (lavapipe) and checks it against a Rust scan, at
//! sizes around the block boundaries and large enough to need three levels. Without an adapter
//! the test fails and the message names the package to install.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use splat::gpu::{GpuContext, PrefixSum};
use splat::rng::Lcg;

mod common;
use common::context;

#[test]
fn exclusive_scan_matches_cpu() {
    let ctx = context();
    let scan = PrefixSum::new(ctx);
    let mut seed = Lcg::new(7);
    for &n in &[1usize, 2, 255, 511, 512, 513, 1024, 100_003, 300_000] {
        let data: Vec<u32> = (0..n).map(|_| seed.next_u24() % 1000).collect();
        let buffer = ctx.storage_buffer("data", &data).unwrap();
        let total = scan.scan_in_place(ctx, &buffer, n as u32).unwrap();
        let got: Vec<u32> =
            bytemuck::cast_slice(&ctx.read_buffer(&buffer, 4 * n as u64).unwrap()).to_vec();
        let got_total: u32 = bytemuck::cast_slice(&ctx.read_buffer(&total, 4).unwrap())[0];
        // Both at once, as the rasterizer reads them (the total first, at offset 0).
        let both = ctx
            .read_buffers(&[(&total, 4), (&buffer, 4 * n as u64)])
            .unwrap();
        assert_eq!(both[0], got_total.to_le_bytes(), "n = {n}");
        assert_eq!(both[1], bytemuck::cast_slice::<u32, u8>(&got), "n = {n}");
        let mut acc = 0u32;
        for (i, (&x, &g)) in data.iter().zip(&got).enumerate() {
            assert_eq!(g, acc, "n = {n}, element {i}");
            acc = acc.wrapping_add(x);
        }
        assert_eq!(got_total, acc, "total for n = {n}");
    }
}

#[test]
fn adapter_is_the_cpu_one() {
    let ctx = context();
    assert_eq!(
        ctx.info.device_type,
        wgpu::DeviceType::Cpu,
        "{}",
        ctx.describe()
    );
    // lavapipe's binding limit is what the rasterizer sizes its buffers for.
    assert!(ctx.limits.max_storage_buffer_binding_size >= 128 << 20);
}

#[test]
fn oversize_binding_is_a_clear_error() {
    let ctx = context();
    let limit = ctx.limits.max_storage_buffer_binding_size;
    let err = ctx.check_binding("test buffer", limit + 4).unwrap_err();
    assert!(err.to_string().contains("test buffer"), "{err}");
}

#[test]
fn missing_adapter_names_the_package_to_install() {
    let err = GpuContext::with_adapter_name(
        splat::gpu::AdapterPreference::Cpu,
        Some("no-such-adapter-anywhere".into()),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("mesa-vulkan-drivers"), "{err}");
    assert!(err.contains("no-such-adapter-anywhere"), "{err}");
}
