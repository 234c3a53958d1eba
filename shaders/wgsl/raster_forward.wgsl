// Forward rasterizer: project (and count the Gaussians of every tile) → (host prefix sums of
// the per-Gaussian and per-tile counts) → emit each (tile, depth) entry into its tile's segment
// → sort every tile's segment by depth (raster_sort.wgsl: one invocation per entry and pass)
// → gather each sorted entry's record → per-tile front-to-back compositing (one dispatch per
// window of entries, `Window` in raster_common.wgsli). Mirrors splat::raster::cpu
// (f64) in f32: same projection (EWA, 3DGS's J clamp), same footprints (Point, Mip, EAA), same
// thresholds. Tile size is TILE × TILE = 8 × 8 (one invocation per pixel).

@group(0) @binding(0) var<uniform> cam: Camera;
@group(0) @binding(1) var<storage, read> gaussians: array<Gaussian>;
@group(0) @binding(2) var<storage, read_write> projected: array<Projected>;
@group(0) @binding(3) var<storage, read_write> counts: array<u32>;
@group(0) @binding(4) var<storage, read_write> entries: array<vec4<u32>>;
@group(0) @binding(5) var<storage, read> ranges: array<vec2<u32>>;
@group(0) @binding(6) var<storage, read_write> out_rgba: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> out_aux: array<vec4<f32>>;
// Per sorted entry, what compositing reads, in RECORD_VEC4S vec4 (see `gather_records`): written
// here, then copied by the host into `records_tex`, which the per-pixel kernels read.
@group(0) @binding(8) var<storage, read_write> records: array<vec4<f32>>;

// Per tile: the number of entries (counted in `project`, then turned into the start of the
// tile's segment by the host's exclusive scan), and the fill cursor of `emit`.
@group(1) @binding(0) var<storage, read_write> tile_count: array<atomic<u32>>;
@group(1) @binding(1) var<storage, read_write> tile_fill: array<atomic<u32>>;

// The records again, as a texture for the compositing loops (`record`), copied from `records`
// after `gather_records`.
@group(2) @binding(0) var records_tex: texture_2d<f32>;
// The window of every tile's entries this dispatch composites (`Window`, raster_common.wgsli).
@group(3) @binding(0) var<uniform> window: Window;

@compute @workgroup_size(64)
fn project(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= cam.counts.y) { return; }
    let g = gaussians[i];
    var p: Projected;
    p.valid = 0u;
    p.rect = vec4<u32>(0u);
    p.slope = vec4<f32>(0.0);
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
    if (cam.lims.z > 0.5) { p.slope = vec4<f32>(depth_slope(pr, cam).slope, 0.0, 0.0); }
    // The pixels reached: the box of the culling region (`cull_frame`) when alpha_min > 0, so
    // an elongated or faint Gaussian is not entered in tiles none of whose pixels it reaches.
    var ext = vec2<f32>(0.0);
    if (cam.thresholds.x > 0.0) {
        let cf = cull_frame(cam.counts.x, pr.cov, pr.det, p.opacity, cam.thresholds.x);
        if (!cf.reaches) { projected[i] = p; return; }
        ext = cf.ext;
    } else {
        let r = footprint_radius(cam.counts.x, pr.cov, p.opacity, cam.thresholds.x);
        if (r < 0.0) { projected[i] = p; return; }
        ext = vec2<f32>(r);
    }
    let mean2 = pr.mean2;
    let px0 = floor(mean2.x - ext.x);
    let py0 = floor(mean2.y - ext.y);
    let px1 = ceil(mean2.x + ext.x);
    let py1 = ceil(mean2.y + ext.y);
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
    for (var ty = ty0; ty < ty1; ty++) {
        for (var tx = tx0; tx < tx1; tx++) {
            atomicAdd(&tile_count[ty * cam.size.z + tx], 1u);
        }
    }
}

// counts[] now holds the exclusive prefix sum over Gaussians (the emit position of a Gaussian's
// first entry, which orders the backward pass's per-entry partials) and tile_count[] the start of
// every tile's segment. The slot inside the segment comes from an atomic cursor (any order: the
// segment is sorted next, by raster_sort.wgsl, whose `ranges` the host writes from the starts).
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
            let tile = ty * cam.size.z + tx;
            let slot = atomicLoad(&tile_count[tile]) + atomicAdd(&tile_fill[tile], 1u);
            entries[slot] = vec4<u32>(tile, depth_bits, k, i);
            k++;
        }
    }
}

// One invocation per sorted entry: the entry's Gaussian as RECORD_VEC4S vec4 in entry order, so
// the compositing loops read consecutive records (the first two decide whether a pixel is
// reached; on lavapipe every load is a per-lane gather, and a vec4 costs about 1.5 scalar loads):
// [5k] mean2.x, mean2.y, cos θ, sin θ; [5k+1] the culling frame's inv.x, inv.y, margin, opacity;
// [5k+2] cov.a, cov.b, cov.c, det; [5k+3] colour, depth; [5k+4] the depth slope (zero with
// centre depths), the Gaussian's index as an f32 (exact: the host keeps n ≤ 2²⁴), 0.
@compute @workgroup_size(64)
fn gather_records(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = gid.x + gid.y * nwg.x * 64u;
    if (k >= cam.counts.w) { return; }
    let p = projected[entries[k].w];
    let cf = cull_frame(cam.counts.x, p.cov, p.det, p.opacity, cam.thresholds.x);
    records[RECORD_VEC4S * k] = vec4<f32>(p.mean2, cf.cs);
    records[RECORD_VEC4S * k + 1u] = vec4<f32>(cf.inv, cf.margin, p.opacity);
    records[RECORD_VEC4S * k + 2u] = vec4<f32>(p.cov, p.det);
    records[RECORD_VEC4S * k + 3u] = vec4<f32>(p.color, p.depth);
    records[RECORD_VEC4S * k + 4u] = vec4<f32>(p.slope.xy, f32(entries[k].w), 0.0);
}

// A pixel's compositing state between windows: what `rasterize` and `rasterize_naive` write.
struct Carried {
    color: vec3<f32>,
    alpha: f32,
    depth: f32,
    t: f32,
    last: u32,
    stopped: bool,
}

// The state pixel `o` starts this window from: nothing composited in the first window (`last`
// at the tile's first entry), what the previous window wrote after it.
fn carried(o: u32, first: u32) -> Carried {
    var s = Carried(vec3<f32>(0.0), 0.0, 0.0, 1.0, first, false);
    if (window.index > 0u) {
        let rgba = out_rgba[o];
        let aux = out_aux[o];
        s = Carried(rgba.xyz, rgba.w, aux.x, aux.y, bitcast<u32>(aux.z), aux.w > 0.5);
    }
    return s;
}

fn store(o: u32, s: Carried) {
    out_rgba[o] = vec4<f32>(s.color, s.alpha);
    out_aux[o] = vec4<f32>(s.depth, s.t, bitcast<f32>(s.last), select(0.0, 1.0, s.stopped));
}

// One workgroup per tile, one invocation per pixel, one dispatch per window of entries.
// out_rgba: colour and accumulated α; out_aux: α-weighted depth, transmittance, index of the last
// contributing entry + 1, and 1 once the pixel stopped at saturation (0 before): the state the
// next window goes on from, and after the last window the render.
@compute @workgroup_size(TILE, TILE)
fn rasterize(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let tp = tile_pixel(wg, lid, cam.size);
    if (!tp.inside) { return; }
    let range = ranges[tp.tile];
    let span = window_span(range, window);
    let o = tp.py * cam.size.x + tp.px;
    let s = carried(o, range.x);
    // Later windows: nothing left in this tile, or the pixel has stopped.
    if (window.index > 0u && (span.x == span.y || s.stopped)) { return; }
    var t = s.t;
    var color = s.color;
    var depth = s.depth;
    var alpha_acc = s.alpha;
    var last = s.last;
    var stopped = false;
    let pix = tp.pix;
    let mode = AA_MODE;
    let planar = PLANAR;
    for (var k = span.x; k < span.y; k++) {
        let a = record(k, 0u);
        let d = pix - a.xy;
        let ab = record(k, 1u);
        if (culled(d, a, ab)) { continue; }
        let b = record(k, 2u);
        let f = footprint(mode, d, b.xyz, b.w, a.zw);
        let raw = ab.w * f;
        if (!(raw >= cam.thresholds.x) || raw <= 0.0) { continue; }
        let alpha = min(raw, cam.thresholds.y);
        let t_next = t * (1.0 - alpha);
        if (cam.thresholds.z > 0.0 && t_next < cam.thresholds.z) { stopped = true; break; }
        let c = record(k, 3u);
        var z = c.w;
        if (planar) { z += dot(record(k, 4u).xy, d); }
        color += c.xyz * (alpha * t);
        depth += z * (alpha * t);
        alpha_acc += alpha * t;
        t = t_next;
        last = k + 1u;
    }
    store(o, Carried(color, alpha_acc, depth, t, last, stopped));
}

// The naive baseline of `mipslam bench raster` (never used to render a map): the textbook
// per-pixel loop over every entry of the pixel's tile, in the same sorted records, with the
// Point footprint evaluated for every (pixel, entry) pair: no per-entry culling and no stop at
// saturation. Its rate in pairs per second is what lavapipe gives for the plainest form of the
// work, the yardstick for `rasterize`'s rate on the same entries.
@compute @workgroup_size(TILE, TILE)
fn rasterize_naive(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let tp = tile_pixel(wg, lid, cam.size);
    if (!tp.inside) { return; }
    let range = ranges[tp.tile];
    let span = window_span(range, window);
    let o = tp.py * cam.size.x + tp.px;
    if (window.index > 0u && span.x == span.y) { return; }
    let s = carried(o, range.x);
    var t = s.t;
    var color = s.color;
    var depth = s.depth;
    var alpha_acc = s.alpha;
    var last = s.last;
    for (var k = span.x; k < span.y; k++) {
        let a = record(k, 0u);
        let op = record(k, 1u).w;
        let b = record(k, 2u);
        let raw = op * dilated(tp.pix - a.xy, b.xyz, b.w, POINT_DILATION, false);
        if (!(raw >= cam.thresholds.x)) { continue; }
        let alpha = min(raw, cam.thresholds.y);
        let c = record(k, 3u);
        color += c.xyz * (alpha * t);
        depth += c.w * (alpha * t);
        alpha_acc += alpha * t;
        t = t * (1.0 - alpha);
        last = k + 1u;
    }
    store(o, Carried(color, alpha_acc, depth, t, last, false));
}
