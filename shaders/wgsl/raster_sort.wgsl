// Depth sort of every tile's segment of the entry buffer, one invocation per entry and a bounded
// number of loop iterations per invocation (the rasterizer's forward pass, after `emit`).
//
// Why not a loop per tile: llvmpipe (lavapipe) ends every loop of an invocation once the loops
// of that invocation have run 65 535 iterations in total (gallivm's LP_MAX_TGSI_LOOP_ITERATIONS,
// one counter shared by all loops), silently. A sequential merge sort of a tile's segment runs
// about m·log₂m iterations and was cut short on tiles of a few thousand entries (low-resolution
// renders of large maps). Here every invocation runs at most RUN iterations (`sort_runs`) or
// one binary search (`merge_pass`), whatever the segment's length.
//
// Passes: `sort_runs` sorts aligned runs of RUN entries of each segment by rank; each
// `merge_pass` (width w = RUN, 2·RUN, ... while w < the longest segment) merges pairs of sorted
// runs of w into runs of 2w by placing every entry at its rank in the merged run: its position
// in its own run plus the number of entries of the other run before it (a binary search). The
// host ping-pongs `src` and `dst` between two entry buffers of the same length. The order is total (depth bits, then emit position), so ranks never collide.

// Entries: (tile, depth bits, emit position, Gaussian index); `emit` wrote them in any order
// within their tile's segment.
@group(0) @binding(0) var<storage, read> src: array<vec4<u32>>;
@group(0) @binding(1) var<storage, read_write> dst: array<vec4<u32>>;
// Per tile: [start, end) of its segment.
@group(0) @binding(2) var<storage, read> ranges: array<vec2<u32>>;

struct SortPass {
    // The sorted run length this pass merges pairs of (merge_pass).
    width: u32,
    // Entries in the buffer.
    count: u32,
    _pad0: u32,
    _pad1: u32,
}
@group(1) @binding(0) var<uniform> sort_pass: SortPass;

const RUN: u32 = 8u;

// Front to back: positive f32 depths compare as their bits; ties by emit position (the Gaussian
// index order), so the order is unique and matches the CPU reference.
fn entry_less(a: vec4<u32>, b: vec4<u32>) -> bool {
    if (a.y != b.y) { return a.y < b.y; }
    return a.z < b.z;
}

fn entry_index(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 64u;
}

@compute @workgroup_size(64)
fn sort_runs(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = entry_index(gid, nwg);
    if (k >= sort_pass.count) { return; }
    let e = src[k];
    let seg = ranges[e.x];
    let i = k - seg.x;
    let lo = i - i % RUN;
    let hi = min(lo + RUN, seg.y - seg.x);
    var rank = 0u;
    for (var j = lo; j < hi; j++) {
        if (entry_less(src[seg.x + j], e)) { rank++; }
    }
    dst[seg.x + lo + rank] = e;
}

@compute @workgroup_size(64)
fn merge_pass(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = entry_index(gid, nwg);
    if (k >= sort_pass.count) { return; }
    let e = src[k];
    let seg = ranges[e.x];
    let m = seg.y - seg.x;
    let w = sort_pass.width;
    let i = k - seg.x;
    let lo = i - i % (2u * w);
    let mid = min(lo + w, m);
    let hi = min(lo + 2u * w, m);
    // The other run, and this entry's position in its own.
    var a = mid;
    var b = hi;
    var own = i - lo;
    if (i >= mid) {
        a = lo;
        b = mid;
        own = i - mid;
    }
    let first = a;
    // Lower bound: the entries of the other run before e.
    while (a < b) {
        let c = a + (b - a) / 2u;
        if (entry_less(src[seg.x + c], e)) { a = c + 1u; } else { b = c; }
    }
    dst[seg.x + lo + own + (a - first)] = e;
}
