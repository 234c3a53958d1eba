// Forward-mode pose Jacobian of the render, for Gauss–Newton tracking. Runs after a forward pass
// (same projections, tile ranges and entry records):
//
// 1. `project_pose_jacobian`, one invocation per Gaussian: ∂(mean2, cov, depth, depth slope)/∂ξ
//    for the left
//    perturbation T_cw ← exp(ξ) T_cw, ξ = [ρ, φ] (p_c moves by ρ + φ × p_c, W by φ× W);
// 2. `rasterize_pose_jacobian`, one invocation per pixel: the front-to-back compositing of
//    `rasterize` (same acceptance tests, same order) carrying ∂T (a 6-vector) along:
//    ∂C = Σ c_k ∂(α_k T_k), ∂D = Σ z_k ∂(α_k T_k) + ∂z_k α_k T_k, ∂A = Σ ∂(α_k T_k),
//    ∂T_{k+1} = ∂T_k (1 − α_k) − T_k ∂α_k.
// Mirrors splat::raster::cpu::pose_jacobian64. 6-vectors are carried as (ρ part, φ part) vec3
// pairs so nothing is indexed dynamically.

@group(0) @binding(0) var<uniform> cam: Camera;
@group(0) @binding(1) var<storage, read> gaussians: array<Gaussian>;
@group(0) @binding(2) var<storage, read> projected: array<Projected>;
@group(0) @binding(3) var<storage, read> ranges: array<vec2<u32>>;
// Per Gaussian, 16 rows (xyz used): mean2.x, mean2.y, cov.a, cov.b, cov.c, depth, slope.x,
// slope.y, each as (∂/∂ρ, ∂/∂φ) (the slope's rows zero with centre depths).
@group(0) @binding(4) var<storage, read_write> pose_jac: array<vec4<f32>>;
// Per pixel, 10 rows: r, g, b, α-weighted depth, α, each as (∂/∂ρ, ∂/∂φ), in xyz; the w
// components carry the compositing state from one window to the next (row 0: T, row 1: 1 once
// the pixel stopped at saturation, rows 2–4: ∂T/∂ρ, rows 5–7: ∂T/∂φ).
@group(0) @binding(5) var<storage, read_write> out_jac: array<vec4<f32>>;
// The forward's per-entry records (raster_forward.wgsl, `gather_records`), as a texture.
@group(0) @binding(6) var records_tex: texture_2d<f32>;
// `pose_jac` as a texture for the per-pixel kernel, copied after `project_pose_jacobian`.
@group(0) @binding(7) var pose_tex: texture_2d<f32>;
// The window of every tile's entries this dispatch of `rasterize_pose_jacobian` composites
// (`Window`, raster_common.wgsli).
@group(1) @binding(0) var<uniform> window: Window;

// Row `r` of Gaussian `gi`'s projection pose Jacobian.
fn pose_row(gi: u32, r: u32) -> vec3<f32> {
    return textureLoad(pose_tex, row_texel(gi * PJ_ROWS + r), 0).xyz;
}

const PJ_ROWS: u32 = 16u;
const OUT_ROWS: u32 = 10u;

fn skew3(v: vec3<f32>) -> mat3x3<f32> {
    // Columns of [v]×.
    return mat3x3<f32>(vec3<f32>(0.0, v.z, -v.y), vec3<f32>(-v.z, 0.0, v.x), vec3<f32>(v.y, -v.x, 0.0));
}

@compute @workgroup_size(64)
fn project_pose_jacobian(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= cam.counts.y) { return; }
    let b = i * PJ_ROWS;
    let pr = project_gaussian(gaussians[i], cam);
    if (!pr.ok || projected[i].valid == 0u) {
        for (var r = 0u; r < PJ_ROWS; r++) { pose_jac[b + r] = vec4<f32>(0.0); }
        return;
    }
    let pc = pr.pc;
    let x = pc.x; let y = pc.y; let z = pc.z;
    let fx = cam.intr.x; let fy = cam.intr.y;
    let sigma3 = pr.m * transpose(pr.m);
    let st0 = sigma3 * pr.t0;
    let st1 = sigma3 * pr.t1;
    let cx = clamp(x / z, -cam.lims.x, cam.lims.x);
    let cy = clamp(y / z, -cam.lims.y, cam.lims.y);
    var sl: Slope;
    sl.ok = false;
    if (cam.lims.z > 0.5) { sl = depth_slope(pr, cam); }
    var rows: array<vec3<f32>, 16>;
    for (var k = 0u; k < 6u; k++) {
        var e = vec3<f32>(0.0);
        e[k % 3u] = 1.0;
        var dpc = e;
        var dw = mat3x3<f32>(vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0));
        if (k >= 3u) {
            dpc = cross(e, pc);
            dw = skew3(e) * pr.w;
        }
        let dz = dpc.z;
        var dj0 = vec3<f32>(-fx * dz / (z * z), 0.0, 0.0);
        var dj1 = vec3<f32>(0.0, -fy * dz / (z * z), 0.0);
        if (pr.clamp_x) { dj0.z = fx * cx * dz / (z * z); } else { dj0.z = -fx * (dpc.x * z - 2.0 * x * dz) / (z * z * z); }
        if (pr.clamp_y) { dj1.z = fy * cy * dz / (z * z); } else { dj1.z = -fy * (dpc.y * z - 2.0 * y * dz) / (z * z * z); }
        let dt0 = dj0 * pr.w + pr.j0 * dw;
        let dt1 = dj1 * pr.w + pr.j1 * dw;
        // The slope's differential (splat::raster::planar::DepthSlope::differential): P turns
        // with the camera, [e]×P − P[e]× (unchanged by a translation).
        var ds = vec2<f32>(0.0);
        if (sl.ok) {
            var dp = mat3x3<f32>(vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0));
            if (k >= 3u) { dp = skew3(e) * sl.p - sl.p * skew3(e); }
            let dv = dp * pc + sl.p * dpc;
            let dq = 2.0 * dot(sl.v, dpc) + dot(pc, dp * pc);
            let dh = -dz / sl.q + z * dq / (sl.q * sl.q);
            let dsig = dh * sl.v.xy + sl.h * dv.xy;
            let dsat = slope_saturation(sl, dsig);
            ds = (dsat * z + sl.sat * dz) / vec2<f32>(fx, fy);
        }
        let vals = array<f32, 8>(
            fx * (dpc.x * z - x * dz) / (z * z),
            fy * (dpc.y * z - y * dz) / (z * z),
            2.0 * dot(dt0, st0),
            dot(dt0, st1) + dot(dt1, st0),
            2.0 * dot(dt1, st1),
            dz,
            ds.x,
            ds.y);
        let half = k / 3u;
        for (var r = 0u; r < 8u; r++) {
            rows[2u * r + half][k % 3u] = vals[r];
        }
    }
    for (var r = 0u; r < PJ_ROWS; r++) { pose_jac[b + r] = vec4<f32>(rows[r], 0.0); }
}

@compute @workgroup_size(TILE, TILE)
fn rasterize_pose_jacobian(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let tp = tile_pixel(wg, lid, cam.size);
    if (!tp.inside) { return; }
    let range = ranges[tp.tile];
    let span = window_span(range, window);
    let o = (tp.py * cam.size.x + tp.px) * OUT_ROWS;
    let pix = tp.pix;
    var t = 1.0;
    var dta = vec3<f32>(0.0);
    var dtb = vec3<f32>(0.0);
    var jra = vec3<f32>(0.0); var jrb = vec3<f32>(0.0);
    var jga = vec3<f32>(0.0); var jgb = vec3<f32>(0.0);
    var jba = vec3<f32>(0.0); var jbb = vec3<f32>(0.0);
    var jda = vec3<f32>(0.0); var jdb = vec3<f32>(0.0);
    var jaa = vec3<f32>(0.0); var jab = vec3<f32>(0.0);
    var stopped = 0.0;
    if (window.index > 0u) {
        // Later windows: nothing left in this tile, or the pixel has stopped.
        let r0 = out_jac[o];
        let r1 = out_jac[o + 1u];
        if (span.x == span.y || r1.w > 0.5) { return; }
        let r2 = out_jac[o + 2u]; let r3 = out_jac[o + 3u]; let r4 = out_jac[o + 4u];
        let r5 = out_jac[o + 5u]; let r6 = out_jac[o + 6u]; let r7 = out_jac[o + 7u];
        let r8 = out_jac[o + 8u]; let r9 = out_jac[o + 9u];
        t = r0.w;
        dta = vec3<f32>(r2.w, r3.w, r4.w);
        dtb = vec3<f32>(r5.w, r6.w, r7.w);
        jra = r0.xyz; jrb = r1.xyz; jga = r2.xyz; jgb = r3.xyz; jba = r4.xyz; jbb = r5.xyz;
        jda = r6.xyz; jdb = r7.xyz; jaa = r8.xyz; jab = r9.xyz;
    }
    let mode = AA_MODE;
    let planar = PLANAR;
    for (var k = span.x; k < span.y; k++) {
        let ra = record(k, 0u);
        let d = pix - ra.xy;
        let rf = record(k, 1u);
        if (culled(d, ra, rf)) { continue; }
        let rb = record(k, 2u);
        let fp = footprint_grad(mode, d, rb.xyz, rb.w, ra.zw);
        let raw = rf.w * fp.value;
        if (!(raw >= cam.thresholds.x) || raw <= 0.0) { continue; }
        let alpha = min(raw, cam.thresholds.y);
        let t_next = t * (1.0 - alpha);
        if (cam.thresholds.z > 0.0 && t_next < cam.thresholds.z) { stopped = 1.0; break; }
        let rc = record(k, 3u);
        let r4 = record(k, 4u);
        let gi = u32(r4.z);
        var daa = vec3<f32>(0.0);
        var dab = vec3<f32>(0.0);
        if (raw <= cam.thresholds.y) {
            // ∂α = o (∂f/∂mean2 · ∂mean2 + ∂f/∂cov · ∂cov), ∂f/∂mean2 = −∂f/∂d.
            let o = rf.w;
            let gmx = -o * fp.dd.x; let gmy = -o * fp.dd.y;
            let ga = o * fp.dcov.x; let gb = o * fp.dcov.y; let gcv = o * fp.dcov.z;
            daa = gmx * pose_row(gi, 0u) + gmy * pose_row(gi, 2u) + ga * pose_row(gi, 4u)
                + gb * pose_row(gi, 6u) + gcv * pose_row(gi, 8u);
            dab = gmx * pose_row(gi, 1u) + gmy * pose_row(gi, 3u) + ga * pose_row(gi, 5u)
                + gb * pose_row(gi, 7u) + gcv * pose_row(gi, 9u);
        }
        let dwa = daa * t + alpha * dta;
        let dwb = dab * t + alpha * dtb;
        jra += rc.x * dwa; jrb += rc.x * dwb;
        jga += rc.y * dwa; jgb += rc.y * dwb;
        jba += rc.z * dwa; jbb += rc.z * dwb;
        // z = depth + slope · d, so ∂z = ∂depth + ∂slope · d − slope · ∂mean2.
        var z = rc.w;
        var dza = pose_row(gi, 10u);
        var dzb = pose_row(gi, 11u);
        if (planar) {
            let s = r4.xy;
            z += dot(s, d);
            dza += d.x * pose_row(gi, 12u) + d.y * pose_row(gi, 14u)
                - s.x * pose_row(gi, 0u) - s.y * pose_row(gi, 2u);
            dzb += d.x * pose_row(gi, 13u) + d.y * pose_row(gi, 15u)
                - s.x * pose_row(gi, 1u) - s.y * pose_row(gi, 3u);
        }
        jda += z * dwa + (alpha * t) * dza;
        jdb += z * dwb + (alpha * t) * dzb;
        jaa += dwa; jab += dwb;
        dta = dta * (1.0 - alpha) - t * daa;
        dtb = dtb * (1.0 - alpha) - t * dab;
        t = t_next;
    }
    out_jac[o] = vec4<f32>(jra, t);
    out_jac[o + 1u] = vec4<f32>(jrb, stopped);
    out_jac[o + 2u] = vec4<f32>(jga, dta.x);
    out_jac[o + 3u] = vec4<f32>(jgb, dta.y);
    out_jac[o + 4u] = vec4<f32>(jba, dta.z);
    out_jac[o + 5u] = vec4<f32>(jbb, dtb.x);
    out_jac[o + 6u] = vec4<f32>(jda, dtb.y);
    out_jac[o + 7u] = vec4<f32>(jdb, dtb.z);
    out_jac[o + 8u] = vec4<f32>(jaa, 0.0);
    out_jac[o + 9u] = vec4<f32>(jab, 0.0);
}
