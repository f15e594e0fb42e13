// Lower bounds of the DTW cost, max(LB_Kim, LB_Keogh), one invocation per (query,
// reference) pair, tiled like dtw.wgsl (one query against a block of WG references).
// LB_Keogh boxes come from per-reference envelopes of ENVELOPE_BLOCK frames built on the
// host; a row's window box is the union of the envelope blocks the window touches.
// Query frames come from the same uniform block as in dtw.wgsl (see there for why).
// CPU mirror: src/engine/bounds.rs. Host side: src/gpu/dtw_bounds.rs. Compiled after
// shared/dtw_layout.wgsl (DtwParams, QueryInfo, BlockInfo, the tile format, bindings).

override WG: u32 = 8u;
override D: u32 = 4u;
override QUAT: bool = false;
override BANDED: bool = false;
override QUERY_IN_STORAGE: bool = false;

@group(0) @binding(8) var<storage, read> env: array<f32>;

fn qv(q: QueryInfo, i: u32, d: u32) -> f32 {
    let e = q.base + i * D + d;
    if QUERY_IN_STORAGE {
        return query_data[e];
    }
    return qdata[e >> 2u][e & 3u];
}

fn rv(blk: BlockInfo, lane: u32, j: u32, d: u32) -> f32 {
    return ref_data[blk.base + lane + (j * D + d) * params.ref_stride];
}

fn env_at(blk: BlockInfo, lane: u32, fb: u32, d: u32, upper: u32) -> f32 {
    return env[blk.env_base + lane + (fb * D * 2u + d * 2u + upper) * params.ref_stride];
}

// The lane's reference as (its block, its lane within the block, frames): in grid mode
// lane `lane` of block `t % n_blocks`; in packed mode the sorted position in the tile.
struct Lane {
    blk: BlockInfo,
    sub: u32,
    m: u32,
}

fn tile_lane(t: u32, lane: u32) -> Lane {
    if params.grid != 0u {
        let blk = blocks[t % params.n_blocks];
        return Lane(blk, lane, ref_len[blk.first + lane]);
    }
    let s = tiles[t * (TILE_HEADER + WG) + TILE_HEADER + lane];
    if s == NONE {
        return Lane(blocks[0], 0u, 0u);
    }
    return Lane(blocks[s / WG], s % WG, ref_len[s]);
}

fn tile_query(t: u32) -> u32 {
    if params.grid != 0u {
        return params.q0 + t / params.n_blocks;
    }
    return tiles[t * (TILE_HEADER + WG)];
}

// Frame cost, as in dtw.wgsl: with QUAT the first QUAT_VALUES values up to sign, the
// tail plainly.
fn frame_cost(q: QueryInfo, i: u32, blk: BlockInfo, lane: u32, j: u32) -> f32 {
    var sm = 0.0;
    var sp = 0.0;
    var tail = 0.0;
    for (var d = 0u; d < D; d++) {
        let a = qv(q, i, d);
        let b = rv(blk, lane, j, d);
        let e = a - b;
        let f = a + b;
        if QUAT && d >= QUAT_VALUES {
            tail += e * e;
        } else {
            sm += e * e;
            sp += f * f;
        }
    }
    if QUAT {
        return min(sm, sp) + tail;
    }
    return sm;
}

// Squared distance from x (or −x) to the box [lo, hi] in one dimension.
fn excess2(x: f32, lo: f32, hi: f32) -> f32 {
    let e = max(max(lo - x, x - hi), 0.0);
    return e * e;
}

fn lower_bound(q: QueryInfo, blk: BlockInfo, m: u32, lane: u32) -> f32 {
    let n = q.len;
    if m == 0u || n == 0u {
        return 0.0;
    }
    // LB_Kim: the first and last cells lie on every path (one cell if both are 1 frame).
    var kim = frame_cost(q, 0u, blk, lane, 0u);
    if n > 1u || m > 1u {
        kim += frame_cost(q, n - 1u, blk, lane, m - 1u);
    }
    var w = NO_BAND;
    if BANDED {
        w = max(params.band, abs(i32(n) - i32(m)));
    }
    // Unbanded (or a band wider than both), every row's window is the whole reference:
    // one box, loaded once. Decided at compile time when unbanded, so lanes never diverge.
    let whole = !BANDED || w >= i32(max(n, m));
    var lo: array<f32, MAXD>;
    var hi: array<f32, MAXD>;
    if whole {
        let g = (blk.max_len + EB - 1u) / EB;
        for (var d = 0u; d < D; d++) {
            lo[d] = env_at(blk, lane, g, d, 0u);
            hi[d] = env_at(blk, lane, g, d, 1u);
        }
    }
    var keogh = 0.0;
    for (var i = 0u; i < n; i++) {
        if !whole {
            let jlo = u32(max(0, i32(i) - w));
            let jhi = u32(min(i32(m) - 1, i32(i) + w));
            for (var d = 0u; d < D; d++) {
                lo[d] = params.inf;
                hi[d] = -params.inf;
            }
            for (var fb = jlo / EB; fb <= jhi / EB; fb++) {
                for (var d = 0u; d < D; d++) {
                    lo[d] = min(lo[d], env_at(blk, lane, fb, d, 0u));
                    hi[d] = max(hi[d], env_at(blk, lane, fb, d, 1u));
                }
            }
        }
        // Any b in the box: |a − b|² ≥ dist²(a, box) and |a + b|² ≥ dist²(−a, box); with
        // QUAT the sign is free for the quaternion part only, the tail is a plain box.
        var pos = 0.0;
        var neg = 0.0;
        var tail = 0.0;
        for (var d = 0u; d < D; d++) {
            let x = qv(q, i, d);
            let ex = excess2(x, lo[d], hi[d]);
            if QUAT && d >= QUAT_VALUES {
                tail += ex;
            } else {
                pos += ex;
                neg += excess2(-x, lo[d], hi[d]);
            }
        }
        if QUAT {
            keogh += min(pos, neg) + tail;
        } else {
            keogh += pos;
        }
    }
    return max(kim, keogh);
}

@compute @workgroup_size(WG)
fn dtw_bounds(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lane: u32,
) {
    // No early return (see dtw.wgsl): overshooting workgroups redo the last tile.
    let t_raw = wid.y * nwg.x + wid.x;
    let live = t_raw < params.n_tiles;
    let t = min(t_raw, params.n_tiles - 1u);
    let q = queries[tile_query(t)];
    let ln = tile_lane(t, lane);
    let lb = lower_bound(q, ln.blk, ln.m, ln.sub);
    if live {
        out[t * WG + lane] = lb;
    }
}
