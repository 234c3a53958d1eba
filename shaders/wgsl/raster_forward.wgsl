// Forward rasterizer: project → (host prefix sum of tile counts) → emit (tile, depth) entries →
// bitonic sort → tile ranges → per-tile front-to-back compositing. Mirrors splat::raster::cpu
// (f64) in f32: same projection (EWA, 3DGS's J clamp), same footprints (Point, Mip, EAA), same
// thresholds. Tile size is TILE × TILE = 8 × 8 (one invocation per pixel).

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

@compute @workgroup_size(64)
fn project(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= cam.counts.y) { return; }
    let g = gaussians[i];
    var p: Projected;
    p.valid = 0u;
    p.rect = vec4<u32>(0u);
    counts[i] = 0u;
    let pr = project_gaussian(g, cam);
    if (!pr.ok) { projected[i] = p; return; }
    p.mean2 = pr.mean2;
    p.cov = pr.cov;
    p.det = pr.det;
    p.depth = pr.pc.z;
    p.opacity = 1.0 / (1.0 + exp(-g.opacity_logit));
    p.color = max(vec3<f32>(0.5) + SH_C0 * g.dc, vec3<f32>(0.0));
    p.valid = 1u;
    let r = footprint_radius(cam.counts.x, pr.cov, p.opacity, cam.thresholds.x);
    if (r < 0.0) { projected[i] = p; return; }
    let mean2 = pr.mean2;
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

// Bitonic stages inside blocks of 512 entries in workgroup memory (one pair per invocation per
// stage): `sort_block` runs every stage with k ≤ 512; `sort_merge_local` finishes a merge of
// size k > 512 from j = 256 down to 1 after the global steps for j ≥ 512.
const BLOCK: u32 = 512u;
var<workgroup> block_keys: array<vec4<u32>, 512>;

fn load_block(base: u32, t: u32) {
    for (var h = 0u; h < 2u; h++) {
        let i = base + t + h * 256u;
        if (i < cam.counts.z) {
            block_keys[t + h * 256u] = entries[i];
        } else {
            block_keys[t + h * 256u] = vec4<u32>(0xffffffffu);
        }
    }
}

fn store_block(base: u32, t: u32) {
    for (var h = 0u; h < 2u; h++) {
        let i = base + t + h * 256u;
        if (i < cam.counts.z) {
            entries[i] = block_keys[t + h * 256u];
        }
    }
}

fn local_step(base: u32, t: u32, k: u32, j: u32) {
    let i = 2u * j * (t / j) + (t % j);
    let l = i + j;
    let a = block_keys[i];
    let b = block_keys[l];
    let ascending = ((base + i) & k) == 0u;
    if (entry_less(b, a) == ascending) {
        block_keys[i] = b;
        block_keys[l] = a;
    }
}

@compute @workgroup_size(256)
fn sort_block(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let base = (wg.x + wg.y * step.groups_x) * BLOCK;
    let t = lid.x;
    load_block(base, t);
    workgroupBarrier();
    for (var k = 2u; k <= BLOCK; k = k << 1u) {
        for (var j = k >> 1u; j > 0u; j = j >> 1u) {
            local_step(base, t, k, j);
            workgroupBarrier();
        }
    }
    store_block(base, t);
}

@compute @workgroup_size(256)
fn sort_merge_local(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let base = (wg.x + wg.y * step.groups_x) * BLOCK;
    let t = lid.x;
    load_block(base, t);
    workgroupBarrier();
    for (var j = BLOCK >> 1u; j > 0u; j = j >> 1u) {
        local_step(base, t, step.k, j);
        workgroupBarrier();
    }
    store_block(base, t);
}

@compute @workgroup_size(256)
fn tile_ranges(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if (i >= cam.counts.w) { return; }
    let tile = entries[i].x;
    if (i == 0u || entries[i - 1u].x != tile) { ranges[tile].x = i; }
    if (i + 1u == cam.counts.w || entries[i + 1u].x != tile) { ranges[tile].y = i + 1u; }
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
