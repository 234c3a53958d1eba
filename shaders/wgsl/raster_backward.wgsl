// Backward rasterizer: per-tile back-to-front pass (one dispatch per window of a tile's
// entries, `Window` in raster_common.wgsli; 16 invocations of 2 × 2 pixels) that writes each
// (entry, parameter) partial sum over the tile's 64 pixels, summed in a fixed order through
// workgroup memory (deterministic, no float atomics); a per-Gaussian reduction over its entries
// in emit order; and the projection's chain rule to every Gaussian parameter plus the Gaussian's
// share of the camera-pose gradient (summed on the host in f64). Mirrors splat::raster::cpu.

@group(0) @binding(0) var<uniform> cam: Camera;
@group(0) @binding(1) var<storage, read> gaussians: array<Gaussian>;
@group(0) @binding(2) var<storage, read> projected: array<Projected>;
@group(0) @binding(3) var<storage, read> offsets: array<u32>;
@group(0) @binding(4) var<storage, read> entries: array<vec4<u32>>;
@group(0) @binding(5) var<storage, read> ranges: array<vec2<u32>>;
@group(0) @binding(6) var<storage, read> aux: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read> upstream: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read> upstream_alpha: array<f32>;
@group(0) @binding(9) var<storage, read_write> partials: array<f32>;
@group(0) @binding(10) var<storage, read_write> grads2d: array<f32>;
@group(0) @binding(11) var<storage, read_write> grads_out: array<f32>;
// The forward's per-entry records (raster_forward.wgsl, `gather_records`), as a texture.
@group(0) @binding(12) var records_tex: texture_2d<f32>;
// The window of every tile's entries this dispatch of `backward_tiles` goes through, counted
// back to front from the tile's last composited entry (`Window`, raster_common.wgsli), and the
// per-pixel state carried from one window to the next: (Σ c α T, Σ z α T) and (Σ α T, T) of the
// entries behind the window.
@group(1) @binding(0) var<uniform> window: Window;
@group(1) @binding(1) var<storage, read_write> carry: array<vec4<f32>>;

// Per entry: ∂L/∂(mean2.x, mean2.y, cov.a, cov.b, cov.c, r, g, b, opacity, depth, slope.x,
// slope.y) (the slope's two stay zero with centre depths).
const NV: u32 = 12u;
const CHUNK: u32 = 8u;
const NOUT: u32 = 20u;


// Pixels per invocation: the 16 invocations of a tile's workgroup (4 × 4) each handle a
// BLOCK × BLOCK block of it (2 × 2 when TILE is 8), so every entry's partials are summed over the
// block in registers and only 16 values per (entry, slot) go through workgroup memory (on
// lavapipe each workgroup load or store costs about as much as a storage gather, and a 64-value
// reduction per slot was most of the backward pass).
const BLOCK: u32 = TILE / 4u;
const PIX: u32 = BLOCK * BLOCK;
const LANES: u32 = 16u;

var<workgroup> shared_partials: array<f32, 1536>; // CHUNK × NV × LANES
var<workgroup> wg_range: vec2<u32>;
// The largest `last` (one past the last composited entry) over the tile's pixels: entries at or
// beyond it touched no pixel of the tile and are skipped.
var<workgroup> wg_last: atomic<u32>;
var<workgroup> wg_hi: u32;
// Per entry of a chunk, the invocations (bit li) with a contribution to any of their pixels
// (double-buffered by chunk parity, so the set of the next chunk is cleared while this one is
// filled). Only those store their partials and are summed (the others' are all zero, and
// skipping an exact zero leaves the sum as it was); partials of entries without any stay at the
// buffer's zero.
var<workgroup> wg_any: array<atomic<u32>, 16>;

@compute @workgroup_size(16)
fn backward_tiles(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let tile = wg.y * cam.size.z + wg.x;
    if (li == 0u) { wg_range = ranges[tile]; }
    let range = workgroupUniformLoad(&wg_range);
    var inside: array<bool, PIX>;
    var pix: array<vec2<f32>, PIX>;
    var t_after: array<f32, PIX>;
    var last: array<u32, PIX>;
    var gc: array<vec3<f32>, PIX>;
    var gd: array<f32, PIX>;
    var ga: array<f32, PIX>;
    var sc: array<vec3<f32>, PIX>;
    var sd: array<f32, PIX>;
    var sa: array<f32, PIX>;
    var my_last = 0u;
    for (var q = 0u; q < PIX; q++) {
        let px = wg.x * TILE + (li % 4u) * BLOCK + (q % BLOCK);
        let py = wg.y * TILE + (li / 4u) * BLOCK + (q / BLOCK);
        inside[q] = px < cam.size.x && py < cam.size.y;
        let o = min(py * cam.size.x + px, cam.size.x * cam.size.y - 1u);
        let a = aux[o];
        t_after[q] = a.y;
        last[q] = bitcast<u32>(a.z);
        sc[q] = vec3<f32>(0.0);
        sd[q] = 0.0;
        sa[q] = 0.0;
        if (window.index > 0u && inside[q]) {
            let c0 = carry[2u * o];
            let c1 = carry[2u * o + 1u];
            sc[q] = c0.xyz;
            sd[q] = c0.w;
            sa[q] = c1.x;
            t_after[q] = c1.y;
        }
        let up = upstream[o];
        gc[q] = up.xyz;
        gd[q] = up.w;
        ga[q] = upstream_alpha[o];
        pix[q] = vec2<f32>(f32(px), f32(py));
        if (inside[q]) { my_last = max(my_last, last[q]); }
    }
    atomicMax(&wg_last, my_last);
    workgroupBarrier();
    if (li == 0u) { wg_hi = clamp(atomicLoad(&wg_last), range.x, range.y); }
    let hi_tile = workgroupUniformLoad(&wg_hi);
    // This window: entries [lo, hi_start), the window.index-th run of window.size entries
    // counted back from hi_tile.
    let hi_start = hi_tile - min(window.index * window.size, hi_tile - range.x);
    let lo = hi_start - min(window.size, hi_start - range.x);
    if (window.index > 0u && lo == hi_start) { return; }
    let mode = AA_MODE;
    let planar = PLANAR;
    // The partials written: the slope's two only with planar depth (the buffer is zeroed).
    let nv = select(NV - 2u, NV, planar);
    let n_entries = hi_start - lo;
    let n_chunks = (n_entries + CHUNK - 1u) / CHUNK;
    for (var chunk = 0u; chunk < n_chunks; chunk++) {
        // Entries of this chunk, back to front: hi - 1 - j for j < CHUNK.
        let hi = hi_start - chunk * CHUNK;
        let cset = (chunk & 1u) * CHUNK;
        if (li < CHUNK) { atomicStore(&wg_any[(CHUNK - cset) + li], 0u); }
        for (var j = 0u; j < CHUNK; j++) {
            var vals = array<f32, 12>(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
            var any = false;
            if (j < hi - lo) {
                let k = hi - 1u - j;
                let ra = record(k, 0u);
                let rf = record(k, 1u);
                let rb = record(k, 2u);
                let rc = record(k, 3u);
                var slope = vec2<f32>(0.0);
                if (planar) { slope = record(k, 4u).xy; }
                for (var q = 0u; q < PIX; q++) {
                    let d = pix[q] - ra.xy;
                    if (!(inside[q] && k < last[q]) || culled(d, ra, rf)) { continue; }
                    let fp = footprint_grad(mode, d, rb.xyz, rb.w, ra.zw);
                    let raw = rf.w * fp.value;
                    if (!(raw >= cam.thresholds.x) || raw <= 0.0) { continue; }
                    any = true;
                    let clamped = raw > cam.thresholds.y;
                    let alpha = min(raw, cam.thresholds.y);
                    let inv = 1.0 / max(1.0 - alpha, 1e-12);
                    let t = t_after[q] * inv;
                    // The Gaussian's depth at the pixel: z = depth + slope · d.
                    let z = rc.w + dot(slope, d);
                    var g_alpha = dot(gc[q], rc.xyz * t - sc[q] * inv);
                    g_alpha += gd[q] * (z * t - sd[q] * inv) + ga[q] * (t - sa[q] * inv);
                    let col = gc[q] * (alpha * t);
                    vals[5] += col.x;
                    vals[6] += col.y;
                    vals[7] += col.z;
                    let gz = gd[q] * alpha * t;
                    vals[9] += gz;
                    if (planar) {
                        vals[10] += gz * d.x;
                        vals[11] += gz * d.y;
                        vals[0] -= gz * slope.x;
                        vals[1] -= gz * slope.y;
                    }
                    sc[q] += rc.xyz * (alpha * t);
                    sd[q] += z * alpha * t;
                    sa[q] += alpha * t;
                    t_after[q] = t;
                    if (!clamped) {
                        vals[8] += g_alpha * fp.value;
                        let gf = g_alpha * rf.w;
                        vals[0] -= gf * fp.dd.x;
                        vals[1] -= gf * fp.dd.y;
                        vals[2] += gf * fp.dcov.x;
                        vals[3] += gf * fp.dcov.y;
                        vals[4] += gf * fp.dcov.z;
                    }
                }
            }
            if (any) {
                atomicOr(&wg_any[cset + j], 1u << li);
                for (var v = 0u; v < nv; v++) {
                    shared_partials[(j * NV + v) * LANES + li] = vals[v];
                }
            }
        }
        workgroupBarrier();
        // Fixed-order sums over the 16 invocations: invocation li handles (entry, value) slots.
        for (var s = li; s < CHUNK * nv; s += LANES) {
            let j = s / nv;
            let v = s % nv;
            let slot = j * NV + v;
            let lanes = atomicLoad(&wg_any[cset + j]);
            if (j < hi - lo && lanes != 0u) {
                var acc = 0.0;
                for (var q = 0u; q < LANES; q++) {
                    if (((lanes >> q) & 1u) != 0u) { acc += shared_partials[slot * LANES + q]; }
                }
                let k = hi - 1u - j;
                partials[entries[k].z * NV + v] = acc;
            }
        }
        workgroupBarrier();
    }
    // Entries in front of this window are left: hand the state on to the next window.
    if (lo > range.x) {
        for (var q = 0u; q < PIX; q++) {
            if (!inside[q]) { continue; }
            let px = wg.x * TILE + (li % 4u) * BLOCK + (q % BLOCK);
            let py = wg.y * TILE + (li / 4u) * BLOCK + (q / BLOCK);
            let o = py * cam.size.x + px;
            carry[2u * o] = vec4<f32>(sc[q], sd[q]);
            carry[2u * o + 1u] = vec4<f32>(sa[q], t_after[q], 0.0, 0.0);
        }
    }
}

// Per Gaussian: the sum of its entries' partials in emit order.
@compute @workgroup_size(64)
fn reduce_entries(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= cam.counts.y) { return; }
    let p = projected[i];
    var acc = array<f32, 12>(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    if (p.valid == 1u) {
        let count = (p.rect.y - p.rect.x) * (p.rect.w - p.rect.z);
        let start = offsets[i];
        let planar_slopes = cam.lims.z > 0.5;
        // One loop iteration per entry (the values summed without a loop: llvmpipe's loop
        // limit, see `Window`, counts every iteration of every loop).
        for (var e = start; e < start + count; e++) {
            let b = e * NV;
            acc[0] += partials[b]; acc[1] += partials[b + 1u]; acc[2] += partials[b + 2u];
            acc[3] += partials[b + 3u]; acc[4] += partials[b + 4u]; acc[5] += partials[b + 5u];
            acc[6] += partials[b + 6u]; acc[7] += partials[b + 7u]; acc[8] += partials[b + 8u];
            acc[9] += partials[b + 9u];
            if (planar_slopes) { acc[10] += partials[b + 10u]; acc[11] += partials[b + 11u]; }
        }
    }
    for (var v = 0u; v < NV; v++) {
        grads2d[i * NV + v] = acc[v];
    }
}

fn rotation_grad(q: vec4<f32>, g_r: mat3x3<f32>) -> vec4<f32> {
    // ∂R/∂(w, x, y, z) contracted with ∂L/∂R (columns).
    let w = q.x; let x = q.y; let y = q.z; let z = q.w;
    let gw = 2.0 * (g_r[0].y * z - g_r[0].z * y - g_r[1].x * z + g_r[1].z * x + g_r[2].x * y - g_r[2].y * x);
    let gx = 2.0 * (g_r[0].y * y + g_r[0].z * z + g_r[1].x * y - 2.0 * g_r[1].y * x + g_r[1].z * w
        + g_r[2].x * z - g_r[2].y * w - 2.0 * g_r[2].z * x);
    let gy = 2.0 * (-2.0 * g_r[0].x * y + g_r[0].y * x - g_r[0].z * w + g_r[1].x * x + g_r[1].z * z
        + g_r[2].x * w + g_r[2].y * z - 2.0 * g_r[2].z * y);
    let gz = 2.0 * (-2.0 * g_r[0].x * z + g_r[0].y * w + g_r[0].z * x - g_r[1].x * w - 2.0 * g_r[1].y * z
        + g_r[1].z * y + g_r[2].x * x + g_r[2].y * y);
    return vec4<f32>(gw, gx, gy, gz);
}

// Per Gaussian: the projection's chain rule. Output (NOUT floats): ∂L/∂mean (3), log-scale (3),
// quaternion (4), opacity logit (1), SH dc (3), and this Gaussian's share of ∂L/∂ξ (6).
@compute @workgroup_size(64)
fn project_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= cam.counts.y) { return; }
    for (var v = 0u; v < NOUT; v++) { grads_out[i * NOUT + v] = 0.0; }
    let g = gaussians[i];
    let pr = project_gaussian(g, cam);
    if (!pr.ok || projected[i].valid == 0u) { return; }
    let b = i * NV;
    let gm = vec2<f32>(grads2d[b], grads2d[b + 1u]);
    let ga = grads2d[b + 2u];
    let gb = grads2d[b + 3u];
    let gcv = grads2d[b + 4u];
    let gcol = vec3<f32>(grads2d[b + 5u], grads2d[b + 6u], grads2d[b + 7u]);
    let gop = grads2d[b + 8u];
    let gdep = grads2d[b + 9u];
    let o = i * NOUT;
    // Colour (clamped at 0) and opacity logit.
    let raw_col = vec3<f32>(0.5) + SH_C0 * g.dc;
    let gdc = select(vec3<f32>(0.0), gcol * SH_C0, raw_col >= vec3<f32>(0.0));
    grads_out[o + 11u] = gdc.x;
    grads_out[o + 12u] = gdc.y;
    grads_out[o + 13u] = gdc.z;
    let op = 1.0 / (1.0 + exp(-g.opacity_logit));
    grads_out[o + 10u] = gop * op * (1.0 - op);
    // Σ₂ = T Σ₃ Tᵀ.
    let sigma3 = pr.m * transpose(pr.m);
    let s0 = sigma3 * pr.t0;
    let s1 = sigma3 * pr.t1;
    let gT0 = 2.0 * (ga * s0 + 0.5 * gb * s1);
    let gT1 = 2.0 * (0.5 * gb * s0 + gcv * s1);
    let g_sigma3 = ga * outer(pr.t0, pr.t0) + 0.5 * gb * (outer(pr.t0, pr.t1) + outer(pr.t1, pr.t0)) + gcv * outer(pr.t1, pr.t1);
    // ∂L/∂J rows: W gT_r; ∂L/∂W from the covariance: Jᵀ g_T = j0 gT0ᵀ + j1 gT1ᵀ.
    let gJ0 = pr.w * gT0;
    let gJ1 = pr.w * gT1;
    var g_w = outer(pr.j0, gT0) + outer(pr.j1, gT1);
    let x = pr.pc.x; let y = pr.pc.y; let z = pr.pc.z;
    let fx = cam.intr.x; let fy = cam.intr.y;
    var gp = vec3<f32>(0.0);
    gp.z += gJ0.x * (-fx / (z * z)) + gJ1.y * (-fy / (z * z));
    if (pr.clamp_x) {
        let tx = clamp(x / z, -cam.lims.x, cam.lims.x);
        gp.z += gJ0.z * (fx * tx / (z * z));
    } else {
        gp.x += gJ0.z * (-fx / (z * z));
        gp.z += gJ0.z * (2.0 * fx * x / (z * z * z));
    }
    if (pr.clamp_y) {
        let ty = clamp(y / z, -cam.lims.y, cam.lims.y);
        gp.z += gJ1.z * (fy * ty / (z * z));
    } else {
        gp.y += gJ1.z * (-fy / (z * z));
        gp.z += gJ1.z * (2.0 * fy * y / (z * z * z));
    }
    gp.x += gm.x * fx / z;
    gp.y += gm.y * fy / z;
    gp.z += -gm.x * fx * x / (z * z) - gm.y * fy * y / (z * z);
    gp.z += gdep;
    // The depth slope's share of the log-scale and rotation gradients.
    var slope_gls = vec3<f32>(0.0);
    var slope_gr = mat3x3<f32>(vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0));
    if (cam.lims.z > 0.5) {
        let sl = depth_slope(pr, cam);
        if (sl.ok) {
            // The slope's μ and P = W R S⁻² Rᵀ Wᵀ (splat::raster::planar::DepthSlope::backward).
            // Through P directly, so that nothing of the size of 1/s² has to cancel in f32:
            // ∂L/∂W = −2 P (∂L/∂P) W (from P W Σ₃ = W); with B = Aᵀ (∂L/∂P) A (A = W R),
            // ∂L/∂ln s_k = −2 B_kk / s_k² and ∂L/∂R = 2 R B S⁻².
            let g_slope = vec2<f32>(grads2d[b + 10u], grads2d[b + 11u]);
            let mz = pr.pc.z;
            let f = cam.intr.xy;
            let g_sat = g_slope * mz / f;
            let g_mz = dot(g_slope, sl.sat / f);
            let g_sig = slope_saturation(sl, g_sat);
            let a = vec3<f32>(g_sig, 0.0);
            let av = dot(a, sl.v);
            let q2 = sl.q * sl.q;
            var g_mu = sl.h * (sl.p * a) + (2.0 * av * mz / q2) * sl.v;
            g_mu.z += g_mz - av / sl.q;
            let g_p0 = sl.h * outer(a, pr.pc) + (av * mz / q2) * outer(pr.pc, pr.pc);
            let g_p = 0.5 * (g_p0 + transpose(g_p0));
            gp += g_mu;
            g_w += -2.0 * (sl.p * g_p * pr.w);
            let am = pr.w * pr.rg;
            let bm = transpose(am) * g_p * am;
            let is2 = 1.0 / (pr.s * pr.s);
            slope_gls = -2.0 * vec3<f32>(bm[0].x, bm[1].y, bm[2].z) * is2;
            slope_gr = 2.0 * pr.rg * mat3x3<f32>(bm[0] * is2.x, bm[1] * is2.y, bm[2] * is2.z);
        }
    }
    let g_mean = transpose(pr.w) * gp;
    grads_out[o] = g_mean.x;
    grads_out[o + 1u] = g_mean.y;
    grads_out[o + 2u] = g_mean.z;
    // Pose share: ρ += gp, φ += p_c × gp + vee(∂L/∂W Wᵀ).
    let gw = g_w * transpose(pr.w);
    let phi = cross(pr.pc, gp) + vec3<f32>(gw[1].z - gw[2].y, gw[2].x - gw[0].z, gw[0].y - gw[1].x);
    grads_out[o + 14u] = gp.x;
    grads_out[o + 15u] = gp.y;
    grads_out[o + 16u] = gp.z;
    grads_out[o + 17u] = phi.x;
    grads_out[o + 18u] = phi.y;
    grads_out[o + 19u] = phi.z;
    // Σ₃ = M Mᵀ, M = R S.
    let g_m = 2.0 * g_sigma3 * pr.m;
    let gls = vec3<f32>(dot(g_m[0], pr.rg[0]) * pr.s.x, dot(g_m[1], pr.rg[1]) * pr.s.y, dot(g_m[2], pr.rg[2]) * pr.s.z)
        + slope_gls;
    grads_out[o + 3u] = gls.x;
    grads_out[o + 4u] = gls.y;
    grads_out[o + 5u] = gls.z;
    let g_r = mat3x3<f32>(g_m[0] * pr.s.x, g_m[1] * pr.s.y, g_m[2] * pr.s.z) + slope_gr;
    let gq = rotation_grad(pr.q, g_r);
    let gq_raw = (gq - pr.q * dot(gq, pr.q)) / pr.qn;
    grads_out[o + 6u] = gq_raw.x;
    grads_out[o + 7u] = gq_raw.y;
    grads_out[o + 8u] = gq_raw.z;
    grads_out[o + 9u] = gq_raw.w;
}

fn outer(a: vec3<f32>, b: vec3<f32>) -> mat3x3<f32> {
    // a bᵀ as columns: column j = a b_j.
    return mat3x3<f32>(a * b.x, a * b.y, a * b.z);
}
