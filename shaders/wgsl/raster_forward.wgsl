// Forward rasterizer: project → (host prefix sum of tile counts) → emit (tile, depth) entries →
// bitonic sort → tile ranges → per-tile front-to-back compositing. Mirrors splat::raster::cpu
// (f64) in f32: same projection (EWA, 3DGS's J clamp), same footprints (Point, Mip, EAA), same
// thresholds. Tile size is TILE × TILE = 8 × 8 (one invocation per pixel).

const TILE: u32 = 8u;
const PI: f32 = 3.14159265358979;
const POINT_DILATION: f32 = 0.3;
const MIP_FILTER: f32 = 0.1;
const BOX_VARIANCE: f32 = 0.0833333333333333;
const EAA_WIDE2: f32 = 0.36;
const EAA_MIN_H2: f32 = 0.0004;
const SH_C0: f32 = 0.28209479177387814;

struct Camera {
    // World-to-camera rotation rows and translation.
    r0: vec4<f32>,
    r1: vec4<f32>,
    r2: vec4<f32>,
    t: vec4<f32>,
    // fx, fy, cx, cy
    intr: vec4<f32>,
    // width, height, tiles_x, tiles_y
    size: vec4<u32>,
    // mode (0 point, 1 mip, 2 eaa), n_gaussians, entries padded to a power of two, entries
    counts: vec4<u32>,
    // alpha_min, alpha_max, t_min, near
    thresholds: vec4<f32>,
    // lim_x, lim_y, unused, unused
    lims: vec4<f32>,
}

struct Gaussian {
    mean: vec3<f32>,
    opacity_logit: f32,
    log_scale: vec3<f32>,
    _pad0: f32,
    rot: vec4<f32>,   // w, x, y, z
    dc: vec3<f32>,    // SH degree-0 coefficients
    _pad1: f32,
}

struct Projected {
    mean2: vec2<f32>,
    depth: f32,
    opacity: f32,
    cov: vec3<f32>,
    valid: u32,
    color: vec3<f32>,
    // det Σ₂ by Cauchy–Binet (|a₀ × a₁|², no cancellation), shared by the footprints.
    det: f32,
    // Tile rectangle [x0, x1) × [y0, y1).
    rect: vec4<u32>,
}

@group(0) @binding(0) var<uniform> cam: Camera;
@group(0) @binding(1) var<storage, read> gaussians: array<Gaussian>;
@group(0) @binding(2) var<storage, read_write> projected: array<Projected>;
@group(0) @binding(3) var<storage, read_write> counts: array<u32>;
@group(0) @binding(4) var<storage, read_write> entries: array<vec4<u32>>;
@group(0) @binding(5) var<storage, read_write> ranges: array<vec2<u32>>;
@group(0) @binding(6) var<storage, read_write> out_rgba: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> out_aux: array<vec4<f32>>;

// Bitonic step parameters (k, j) for one dispatch, at a dynamic offset.
struct SortStep {
    k: u32,
    j: u32,
    groups_x: u32,
    _pad: u32,
}
@group(1) @binding(0) var<uniform> step: SortStep;

fn all_finite3(v: vec3<f32>) -> bool {
    // NaN fails every comparison; infinities fail the bound.
    return all(abs(v) < vec3<f32>(3.0e38));
}

fn footprint_radius(mode: u32, cov: vec3<f32>) -> f32 {
    var eps = 0.0;
    if (mode == 0u) { eps = POINT_DILATION; }
    if (mode == 1u) { eps = MIP_FILTER; }
    let l1 = 0.5 * (cov.x + cov.z) + sqrt(0.25 * (cov.x - cov.z) * (cov.x - cov.z) + cov.y * cov.y) + eps;
    var margin = 0.0;
    if (mode == 2u) { margin = 0.70710678; }
    return 3.5 * sqrt(max(l1, 0.0)) + margin;
}

@compute @workgroup_size(64)
fn project(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= cam.counts.y) { return; }
    let g = gaussians[i];
    var p: Projected;
    p.valid = 0u;
    p.rect = vec4<u32>(0u);
    counts[i] = 0u;
    let qn = length(g.rot);
    let ok = all_finite3(g.mean) && all_finite3(g.log_scale) && all_finite3(g.dc)
        && abs(g.opacity_logit) < 3.0e38 && all(abs(g.rot) < vec4<f32>(3.0e38)) && qn > 1e-12;
    if (!ok) { projected[i] = p; return; }
    let pc = vec3<f32>(dot(cam.r0.xyz, g.mean), dot(cam.r1.xyz, g.mean), dot(cam.r2.xyz, g.mean)) + cam.t.xyz;
    let z = pc.z;
    if (z < cam.thresholds.w) { projected[i] = p; return; }
    let q = g.rot / qn;
    let w = q.x; let x = q.y; let y = q.z; let zq = q.w;
    // Rotation matrix columns of the Gaussian.
    let rg = mat3x3<f32>(
        vec3<f32>(1.0 - 2.0 * (y * y + zq * zq), 2.0 * (x * y + w * zq), 2.0 * (x * zq - w * y)),
        vec3<f32>(2.0 * (x * y - w * zq), 1.0 - 2.0 * (x * x + zq * zq), 2.0 * (y * zq + w * x)),
        vec3<f32>(2.0 * (x * zq + w * y), 2.0 * (y * zq - w * x), 1.0 - 2.0 * (x * x + y * y)));
    let s = exp(g.log_scale);
    let m = mat3x3<f32>(rg[0] * s.x, rg[1] * s.y, rg[2] * s.z);
    let fx = cam.intr.x; let fy = cam.intr.y;
    let ux = pc.x / z; let uy = pc.y / z;
    let tx = clamp(ux, -cam.lims.x, cam.lims.x) * z;
    let ty = clamp(uy, -cam.lims.y, cam.lims.y) * z;
    // J W as two row vectors: rows of J times the camera rotation.
    let wmat = transpose(mat3x3<f32>(cam.r0.xyz, cam.r1.xyz, cam.r2.xyz));
    let j0 = vec3<f32>(fx / z, 0.0, -fx * tx / (z * z));
    let j1 = vec3<f32>(0.0, fy / z, -fy * ty / (z * z));
    let t0 = j0 * wmat;
    let t1 = j1 * wmat;
    // Σ₂ = (T M)(T M)ᵀ with rows a₀, a₁ of T M: f32-friendly, and det Σ₂ = |a₀ × a₁|².
    let a0 = t0 * m;
    let a1 = t1 * m;
    let cov = vec3<f32>(dot(a0, a0), dot(a0, a1), dot(a1, a1));
    let cr = cross(a0, a1);
    let det = dot(cr, cr);
    let mean2 = vec2<f32>(fx * ux + cam.intr.z, fy * uy + cam.intr.w);
    if (!all_finite3(cov) || !all(abs(mean2) < vec2<f32>(3.0e38))) { projected[i] = p; return; }
    p.mean2 = mean2;
    p.cov = cov;
    p.det = det;
    p.depth = z;
    p.opacity = 1.0 / (1.0 + exp(-g.opacity_logit));
    p.color = max(vec3<f32>(0.5) + SH_C0 * g.dc, vec3<f32>(0.0));
    p.valid = 1u;
    let r = footprint_radius(cam.counts.x, cov);
    let px0 = floor(mean2.x - r);
    let py0 = floor(mean2.y - r);
    let px1 = ceil(mean2.x + r);
    let py1 = ceil(mean2.y + r);
    let w_px = f32(cam.size.x);
    let h_px = f32(cam.size.y);
    if (px1 <= 0.0 || py1 <= 0.0 || px0 >= w_px || py0 >= h_px) { projected[i] = p; return; }
    let tile = f32(TILE);
    let tx0 = u32(max(px0, 0.0) / tile);
    let ty0 = u32(max(py0, 0.0) / tile);
    let tx1 = min(u32((min(px1, w_px) - 1.0) / tile) + 1u, cam.size.z);
    let ty1 = min(u32((min(py1, h_px) - 1.0) / tile) + 1u, cam.size.w);
    p.rect = vec4<u32>(tx0, tx1, ty0, ty1);
    projected[i] = p;
    counts[i] = (tx1 - tx0) * (ty1 - ty0);
}

// counts[] now holds the exclusive prefix sum (the host ran the scan in place).
@compute @workgroup_size(64)
fn emit(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= cam.counts.y) { return; }
    let p = projected[i];
    if (p.valid == 0u) { return; }
    var k = counts[i];
    let depth_bits = bitcast<u32>(p.depth);
    for (var ty = p.rect.z; ty < p.rect.w; ty++) {
        for (var tx = p.rect.x; tx < p.rect.y; tx++) {
            entries[k] = vec4<u32>(ty * cam.size.z + tx, depth_bits, k, i);
            k++;
        }
    }
}

fn entry_less(a: vec4<u32>, b: vec4<u32>) -> bool {
    if (a.x != b.x) { return a.x < b.x; }
    if (a.y != b.y) { return a.y < b.y; }
    return a.z < b.z;
}

@compute @workgroup_size(256)
fn sort_step(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * step.groups_x * 256u;
    if (i >= cam.counts.z) { return; }
    let l = i ^ step.j;
    if (l <= i) { return; }
    let a = entries[i];
    let b = entries[l];
    let ascending = (i & step.k) == 0u;
    if (entry_less(b, a) == ascending) {
        entries[i] = b;
        entries[l] = a;
    }
}

@compute @workgroup_size(256)
fn tile_ranges(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if (i >= cam.counts.w) { return; }
    let tile = entries[i].x;
    if (i == 0u || entries[i - 1u].x != tile) { ranges[tile].x = i; }
    if (i + 1u == cam.counts.w || entries[i + 1u].x != tile) { ranges[tile].y = i + 1u; }
}

fn erf_f(x: f32) -> f32 {
    // Abramowitz & Stegun 7.1.26, |error| < 1.5e-7.
    let a = abs(x);
    let t = 1.0 / (1.0 + 0.3275911 * a);
    let y = 1.0 - (((((1.061405429 * t - 1.453152027) * t) + 1.421413741) * t - 0.284496736) * t + 0.254829592) * t * exp(-a * a);
    return select(y, -y, x < 0.0);
}

fn phi_f(x: f32) -> f32 {
    return 0.5 * (1.0 + erf_f(x * 0.70710678118));
}

fn inverse_phi_f(p_in: f32) -> f32 {
    // Acklam's rational approximation.
    let p = clamp(p_in, 1e-30, 0.99999994);
    if (p < 0.02425) {
        let q = sqrt(-2.0 * log(p));
        return (((((-7.784894002430293e-3 * q - 3.223964580411365e-1) * q - 2.400758277161838) * q - 2.549732539343734) * q + 4.374664141464968) * q + 2.938163982698783)
            / ((((7.784695709041462e-3 * q + 3.224671290700398e-1) * q + 2.445134137142996) * q + 3.754408661907416) * q + 1.0);
    }
    if (p <= 1.0 - 0.02425) {
        let q = p - 0.5;
        let r = q * q;
        return (((((-3.969683028665376e1 * r + 2.209460984245205e2) * r - 2.759285104469687e2) * r + 1.383577518672690e2) * r - 3.066479806614716e1) * r + 2.506628277459239) * q
            / (((((-5.447609879822406e1 * r + 1.615858368580409e2) * r - 1.556989798598866e2) * r + 6.680131188771972e1) * r - 1.328068155288572e1) * r + 1.0);
    }
    let q = sqrt(-2.0 * log(1.0 - p));
    return -(((((-7.784894002430293e-3 * q - 3.223964580411365e-1) * q - 2.400758277161838) * q - 2.549732539343734) * q + 4.374664141464968) * q + 2.938163982698783)
        / ((((7.784695709041462e-3 * q + 3.224671290700398e-1) * q + 2.445134137142996) * q + 3.754408661907416) * q + 1.0);
}

// Amplitude × G at the pixel centre with Σ + eps I (Point: amplitude 1). det(Σ + εI) is
// expanded as det + ε tr + ε² so a thin Gaussian's cancellation never enters.
fn dilated(d: vec2<f32>, cov: vec3<f32>, det: f32, eps: f32, with_amp: bool) -> f32 {
    let ae = cov.x + eps;
    let ce = cov.z + eps;
    let det_e = det + eps * (cov.x + cov.z) + eps * eps;
    if (det_e <= 0.0) { return 0.0; }
    let q = (ce * d.x * d.x - 2.0 * cov.y * d.x * d.y + ae * d.y * d.y) / det_e;
    var amp = 1.0;
    if (with_amp) {
        if (det <= 0.0) { return 0.0; }
        amp = sqrt(det / det_e);
    }
    return amp * exp(-0.5 * q);
}

// Mass inside [-½, ½]² of the line c + t v, t ~ N(0, 1).
fn chord_mass(c: vec2<f32>, v: vec2<f32>) -> f32 {
    var lo = -1e30;
    var hi = 1e30;
    for (var ax = 0u; ax < 2u; ax++) {
        let vv = v[ax];
        let cc = c[ax];
        if (abs(vv) < 1e-12) {
            if (abs(cc) > 0.5) { return 0.0; }
            continue;
        }
        let t1 = (-0.5 - cc) / vv;
        let t2 = (0.5 - cc) / vv;
        lo = max(lo, min(t1, t2));
        hi = min(hi, max(t1, t2));
    }
    if (lo >= hi) { return 0.0; }
    return phi_f(hi) - phi_f(lo);
}

const GL_X = array<f32, 5>(-0.906179845938664, -0.538469310105683, 0.0, 0.538469310105683, 0.906179845938664);
const GL_W = array<f32, 5>(0.2369268850561891, 0.4786286704993665, 0.5688888888888889, 0.4786286704993665, 0.2369268850561891);

fn eaa(d: vec2<f32>, cov: vec3<f32>, det: f32) -> f32 {
    let a = cov.x; let b = cov.y; let c = cov.z;
    if (det <= 0.0) { return 0.0; }
    let x = a - c;
    let r = sqrt(0.25 * x * x + b * b);
    let l1 = 0.5 * (a + c) + r;
    // λ₂ = det / λ₁ avoids the cancellation of (a + c)/2 − r.
    let l2raw = det / l1;
    if (l2raw >= EAA_WIDE2) { return dilated(d, cov, det, BOX_VARIANCE, true); }
    let l2 = max(l2raw, EAA_MIN_H2);
    let s1 = sqrt(l1);
    let h = sqrt(l2);
    let theta = 0.5 * atan2(2.0 * b, x);
    let ct = cos(theta);
    let st = sin(theta);
    let v = vec2<f32>(s1 * ct, s1 * st);
    let n = vec2<f32>(-st, ct);
    let amp = 2.0 * PI * sqrt(det);
    let dn = dot(d, n);
    let half_a = 0.5 * (abs(n.x) + abs(n.y));
    let u0 = phi_f((dn - half_a) / h);
    let u1 = phi_f((dn + half_a) / h);
    let du = u1 - u0;
    if (du <= 0.0) { return 0.0; }
    var sum = 0.0;
    for (var k = 0u; k < 5u; k++) {
        let uk = u0 + du * 0.5 * (1.0 + GL_X[k]);
        let wk = h * inverse_phi_f(uk);
        sum += GL_W[k] * chord_mass(-d + wk * n, v);
    }
    return amp * 0.5 * du * sum;
}

fn footprint(mode: u32, d: vec2<f32>, cov: vec3<f32>, det: f32) -> f32 {
    if (mode == 0u) { return dilated(d, cov, det, POINT_DILATION, false); }
    if (mode == 1u) { return dilated(d, cov, det, MIP_FILTER, true); }
    return eaa(d, cov, det);
}

// One workgroup per tile, one invocation per pixel. out_rgba: colour and accumulated α;
// out_aux: α-weighted depth, final transmittance, index of the last contributing entry + 1.
@compute @workgroup_size(8, 8)
fn rasterize(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let tile = wg.y * cam.size.z + wg.x;
    let px = wg.x * TILE + lid.x;
    let py = wg.y * TILE + lid.y;
    if (px >= cam.size.x || py >= cam.size.y) { return; }
    let range = ranges[tile];
    let pix = vec2<f32>(f32(px), f32(py));
    var t = 1.0;
    var color = vec3<f32>(0.0);
    var depth = 0.0;
    var alpha_acc = 0.0;
    var last = range.x;
    let mode = cam.counts.x;
    for (var k = range.x; k < range.y; k++) {
        let gi = entries[k].w;
        let p = projected[gi];
        let f = footprint(mode, pix - p.mean2, p.cov, p.det);
        let raw = p.opacity * f;
        if (!(raw >= cam.thresholds.x) || raw <= 0.0) { continue; }
        let alpha = min(raw, cam.thresholds.y);
        let t_next = t * (1.0 - alpha);
        if (cam.thresholds.z > 0.0 && t_next < cam.thresholds.z) { break; }
        color += p.color * (alpha * t);
        depth += p.depth * (alpha * t);
        alpha_acc += alpha * t;
        t = t_next;
        last = k + 1u;
    }
    let o = py * cam.size.x + px;
    out_rgba[o] = vec4<f32>(color, alpha_acc);
    out_aux[o] = vec4<f32>(depth, t, bitcast<f32>(last), 0.0);
}
