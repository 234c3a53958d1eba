// Exclusive prefix sum of u32 values, in three kernels (Blelloch 1990):
//   scan_blocks : each workgroup scans BLOCK = 2 * WG elements in workgroup memory (up-sweep,
//                 down-sweep), writes the exclusive scan in place and the block total to `sums`;
//   (the host scans `sums` recursively with the same kernel until one block remains);
//   add_offsets : adds the scanned block totals back to every element of each block.
// Overflow wraps (u32 arithmetic), as in any u32 scan; callers size their counts accordingly.

const WG: u32 = 256u;
const BLOCK: u32 = 512u;

struct Params {
    // Number of valid elements in `data`.
    n: u32,
    // Workgroups in x per row of the dispatch grid (grids wrap into y past 65535 groups).
    groups_x: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read_write> data: array<u32>;
@group(0) @binding(1) var<storage, read_write> sums: array<u32>;
@group(0) @binding(2) var<uniform> params: Params;

var<workgroup> tile: array<u32, BLOCK>;

fn block_index(wg: vec3<u32>) -> u32 {
    return wg.y * params.groups_x + wg.x;
}

// Blocks in this level (at least one, so that an empty input still writes a zero total).
fn block_count() -> u32 {
    return max(1u, (params.n + BLOCK - 1u) / BLOCK);
}

@compute @workgroup_size(256)
fn scan_blocks(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let block = block_index(wg);
    // Padding groups of a wrapped 2D grid do nothing (workgroup-uniform, so before any barrier).
    if (block >= block_count()) { return; }
    let base = block * BLOCK;
    let t = lid.x;
    let i0 = base + 2u * t;
    let i1 = i0 + 1u;
    var a = 0u;
    var b = 0u;
    if (i0 < params.n) { a = data[i0]; }
    if (i1 < params.n) { b = data[i1]; }
    tile[2u * t] = a;
    tile[2u * t + 1u] = b;

    // Up-sweep: build partial sums in place.
    var offset = 1u;
    for (var d = BLOCK >> 1u; d > 0u; d = d >> 1u) {
        workgroupBarrier();
        if (t < d) {
            let ai = offset * (2u * t + 1u) - 1u;
            let bi = offset * (2u * t + 2u) - 1u;
            tile[bi] = tile[bi] + tile[ai];
        }
        offset = offset << 1u;
    }

    workgroupBarrier();
    if (t == 0u) {
        sums[block] = tile[BLOCK - 1u];
        tile[BLOCK - 1u] = 0u;
    }

    // Down-sweep: turn partial sums into the exclusive scan.
    for (var d = 1u; d < BLOCK; d = d << 1u) {
        offset = offset >> 1u;
        workgroupBarrier();
        if (t < d) {
            let ai = offset * (2u * t + 1u) - 1u;
            let bi = offset * (2u * t + 2u) - 1u;
            let left = tile[ai];
            tile[ai] = tile[bi];
            tile[bi] = tile[bi] + left;
        }
    }
    workgroupBarrier();

    if (i0 < params.n) { data[i0] = tile[2u * t]; }
    if (i1 < params.n) { data[i1] = tile[2u * t + 1u]; }
}

@compute @workgroup_size(256)
fn add_offsets(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let block = block_index(wg);
    if (block >= block_count()) { return; }
    let add = sums[block];
    let base = block * BLOCK;
    let i0 = base + 2u * lid.x;
    let i1 = i0 + 1u;
    if (i0 < params.n) { data[i0] = data[i0] + add; }
    if (i1 < params.n) { data[i1] = data[i1] + add; }
}
