// Batched dynamic time warping. One invocation warps one (query, reference) pair; one
// workgroup takes a tile: one query against WG references — a block of the resident set
// (length-sorted, stored dimension-major so neighbouring invocations read neighbouring
// addresses) in grid mode, or any WG references listed in `tiles` in packed mode.
// DTW is symmetric, so the DP runs with the reference's frames as rows: S of them per
// stripe are loaded once into registers, and the query's frames, the same for every lane,
// are swept as columns. The query frames live in a uniform buffer, because a load at a
// lane-invariant offset from one is a single scalar load on lavapipe (from a storage
// buffer it is a per-lane loop) and a broadcast from the constant cache on GPUs.
// The bottom row of each stripe is kept in a private row buffer (or, for queries longer
// than MAXM, in `scratch`).
// Long pairs are resumable (RESUMABLE): each dispatch advances a tile by at most
// `params.budget` loop steps and saves where each lane got to in `scratch`; the host
// repeats the dispatch until every lane is done. The bound is what keeps long pairs right:
// lavapipe ends an invocation's loops after 65535 iterations in total (llvmpipe's
// LP_MAX_TGSI_LOOP_ITERATIONS, one counter shared by every loop of the invocation and by
// the lanes of its SIMD group), without any error. A probe loop at the end notices when
// that happened anyway, and the lane reports TRUNCATED instead of a cost.
// CPU mirror: src/cpu/dtw.rs. Host side: src/gpu/dtw.rs. Compiled after
// shared/dtw_layout.wgsl (DtwParams, QueryInfo, BlockInfo, the tile format, bindings).

override WG: u32 = 8u;               // lanes per workgroup = references per block
override D: u32 = 4u;                // values per frame (≤ MAXD)
override QUAT: bool = false;         // cost min(|a−b|², |a+b|²) over the quaternion, + |a−b|² over the tail
override BANDED: bool = false;       // Sakoe–Chiba band on
override ROW_IN_SCRATCH: bool = false;
override QUERY_IN_STORAGE: bool = false; // queries too long for `qdata` are read from `query_data`
override RESUMABLE: bool = false;    // lane state and rows live in `scratch` across dispatches

// Reference rows per stripe (`cell` is called S times). twin: engine::STRIPE
const S: u32 = 16u;
const MAXM: u32 = 256u;              // longest query the private row buffer holds

// A lane's state between dispatches (RESUMABLE): STATE_WORDS values per lane in `scratch`,
// lane-interleaved, before the rows. twin: gpu::dtw::STATE_WORDS
const ST_STRIPE: u32 = 0u;           // the stripe to work on
const ST_COL: u32 = 1u;              // its next column (F_STARTED)
const ST_FLAGS: u32 = 2u;
const ST_DIAG: u32 = 3u;             // the previous stripe's bottom cell left of ST_COL
const ST_ROWMIN: u32 = 4u;           // the stripe's smallest bottom cell so far
const ST_CUR: u32 = 5u;              // the stripe's S cells in column ST_COL − 1
const STATE_WORDS: u32 = 21u;        // ST_CUR + S
const F_STARTED: u32 = 1u;           // stripe ST_STRIPE is part done
const F_DONE: u32 = 2u;              // `out` holds the lane's final value
const F_TRUNCATED: u32 = 4u;         // the driver cut a dispatch short; `out` says TRUNCATED

// What `out` holds for a lane without a cost yet (costs are ≥ 0 or +inf).
// twin: gpu::dtw::PENDING, gpu::dtw::TRUNCATED
const PENDING: f32 = -1.0;           // more dispatches to come
const TRUNCATED: f32 = -2.0;         // the driver ended the invocation's loops early

@group(0) @binding(8) var<storage, read_write> scratch: array<f32>;

fn query_value(e: u32) -> f32 {
    if QUERY_IN_STORAGE {
        return query_data[e];
    }
    return qdata[e >> 2u][e & 3u];
}

fn row_index(t: u32, j: i32, lane: u32) -> u32 {
    return params.rows_at + (t * params.scratch_cols + u32(j)) * WG + lane;
}

fn state_index(t: u32, field: u32, lane: u32) -> u32 {
    return (t * STATE_WORDS + field) * WG + lane;
}

// What one lane warps against: its reference's first value and frame count, and the
// frame range of the tile's lanes (which bounds the stripes every lane sweeps together).
struct Lane {
    base: u32,
    m: u32,
    max_len: u32,
    min_len: u32,
}

// The serial chain down one column: the cell above-left of the next one (`dg`) and the
// cell above it (`up`).
struct Chain {
    dg: f32,
    up: f32,
}

// Cell (i0 + k, j): its frame cost plus the cheapest of left, diagonal and up. Called once
// per k with a constant k rather than from a loop over k: lavapipe unrolls such a loop
// only for small D, and each iteration of a loop it keeps counts against its limit.
fn cell(
    k: u32,
    i0: i32,
    j: i32,
    w_lane: i32,
    qf: ptr<function, array<f32, MAXD>>,
    rs: ptr<function, array<f32, 256>>,
    cur: ptr<function, array<f32, S>>,
    ch: ptr<function, Chain>,
) {
    var c = 0.0;
    if QUAT {
        // The quaternion part up to sign, the tail (d ≥ QUAT_VALUES) plainly; one loop, so
        // the loop steps are those of the plain cost.
        var sm = 0.0;
        var sp = 0.0;
        var tail = 0.0;
        for (var d = 0u; d < D; d++) {
            let a = (*qf)[d];
            let b = (*rs)[k * MAXD + d];
            let e = a - b;
            let f = a + b;
            if d < QUAT_VALUES {
                sm = fma(e, e, sm);
                sp = fma(f, f, sp);
            } else {
                tail = fma(e, e, tail);
            }
        }
        c = min(sm, sp) + tail;
    } else {
        for (var d = 0u; d < D; d++) {
            let e = (*qf)[d] - (*rs)[k * MAXD + d];
            c = fma(e, e, c);
        }
    }
    let left = (*cur)[k];
    // `up` is the only operand on the serial chain down the column: it goes last, so the
    // chain is one min and one add per cell.
    var v = c + min(min(left, (*ch).dg), (*ch).up);
    if BANDED && abs(i0 + i32(k) - j) > w_lane {
        v = params.inf;
    }
    (*ch).dg = left;
    (*ch).up = v;
    (*cur)[k] = v;
}

// Warps lane `lane` of tile `t` as far as this dispatch goes and writes `out` (and, when
// RESUMABLE, the lane's state). A lane that is not `live` (of an overshooting workgroup,
// redoing the last tile) writes no result, and works in the spare tile of `scratch` after
// the real ones, so as not to race with the live lane in that tile's rows and state.
fn warp_lane(t: u32, q: QueryInfo, ln: Lane, lane: u32, live: bool) {
    let ts = select(params.n_tiles, t, live);
    let m = ln.m;
    let inf = params.inf;
    // DTW is symmetric, so the DP runs with the reference's frames as rows (S of them per
    // stripe held in registers, loaded once per stripe) and the query's frames as columns
    // (the same address in every lane, swept once per stripe).
    let n = q.len;
    let mi = i32(m);
    let ni = i32(n);
    let ns = (ln.max_len + S - 1u) / S;
    // Each lane's stripes end on its own last row m − 1; rows above row 0 are virtual,
    // with +inf frames, so every cell they touch is +inf.
    let top = mi - i32(ns * S);
    let top_min = i32(ln.min_len) - i32(ns * S);
    let top_max = i32(ln.max_len) - i32(ns * S);
    var w_lane = NO_BAND;
    var w_blk = NO_BAND;
    if BANDED {
        w_lane = max(params.band, abs(ni - mi));
        w_blk = max(params.band, max(abs(ni - i32(ln.max_len)), abs(ni - i32(ln.min_len))));
    }
    let r_base = ln.base;
    let stride = params.ref_stride;

    var row: array<f32, MAXM>;       // bottom row of the previous stripe, per query frame
    var rs: array<f32, 256>;         // S × MAXD reference values of the stripe
    var cur: array<f32, S>;          // the stripe's cells in the current column
    var result = inf;
    var s = 0u;                      // the stripe
    var j = 0;                       // its next column
    var started = false;             // resuming stripe s at column j
    var diag = inf;
    var rowmin = inf;
    var dead = false;                // abandoned
    // No early returns: lavapipe runs whatever follows a return it cannot prove uniform
    // under an execution mask, which cost workload (a) 10–15%.
    var working = true;
    if RESUMABLE {
        let flags = bitcast<u32>(scratch[state_index(ts, ST_FLAGS, lane)]);
        working = (flags & (F_DONE | F_TRUNCATED)) == 0u;
        s = bitcast<u32>(scratch[state_index(ts, ST_STRIPE, lane)]);
        started = (flags & F_STARTED) != 0u;
        if started {
            j = bitcast<i32>(scratch[state_index(ts, ST_COL, lane)]);
            diag = scratch[state_index(ts, ST_DIAG, lane)];
            rowmin = scratch[state_index(ts, ST_ROWMIN, lane)];
        }
    }
    var left = params.budget;
    loop {
        if s >= ns || (RESUMABLE && (left <= 0 || !working)) {
            break;
        }
        let i0 = top + i32(s * S);
        for (var k = 0u; k < S; k++) {
            let i = i0 + i32(k);
            for (var d = 0u; d < D; d++) {
                var v = inf;
                if i >= 0 {
                    v = ref_data[r_base + (u32(i) * D + d) * stride];
                }
                rs[k * MAXD + d] = v;
            }
            // The origin D(−1, −1) = 0 enters through the virtual row just above row 0.
            cur[k] = select(inf, 0.0, i == -1);
            if RESUMABLE && started {
                cur[k] = scratch[state_index(ts, ST_CUR + k, lane)];
            }
        }
        left -= params.stripe_cost;
        var jlo = 0;
        var jhi = ni - 1;
        var prev_hi = -1;            // the previous stripe wrote row[j] for j ≤ prev_hi
        if s > 0u {
            prev_hi = ni - 1;
        }
        if BANDED {
            jlo = max(0, top_min + i32(s * S) - w_blk);
            jhi = min(ni - 1, top_max + i32(s * S) + i32(S) - 1 + w_blk);
            if s > 0u {
                prev_hi = min(ni - 1, top_max + i32(s * S) - 1 + w_blk);
            }
        }
        if !started {
            j = jlo;
            rowmin = inf;
            diag = inf;
            if s > 0u && jlo > 0 {
                if ROW_IN_SCRATCH || RESUMABLE {
                    diag = scratch[row_index(ts, jlo - 1, lane)];
                } else {
                    diag = row[jlo - 1];
                }
            }
            // ... or through the incoming diagonal when row 0 is the stripe's first row.
            diag = select(diag, 0.0, i0 == 0);
        }
        started = false;
        loop {
            if j > jhi || (RESUMABLE && left <= 0) {
                break;
            }
            var up = inf;
            if j <= prev_hi {
                if ROW_IN_SCRATCH || RESUMABLE {
                    up = scratch[row_index(ts, j, lane)];
                } else {
                    up = row[j];
                }
            }
            let up0 = up;
            var qf: array<f32, MAXD>;
            let qb = q.base + u32(j) * D;
            for (var d = 0u; d < D; d++) {
                qf[d] = query_value(qb + d);
            }
            var ch = Chain(diag, up);
            cell(0u, i0, j, w_lane, &qf, &rs, &cur, &ch);
            cell(1u, i0, j, w_lane, &qf, &rs, &cur, &ch);
            cell(2u, i0, j, w_lane, &qf, &rs, &cur, &ch);
            cell(3u, i0, j, w_lane, &qf, &rs, &cur, &ch);
            cell(4u, i0, j, w_lane, &qf, &rs, &cur, &ch);
            cell(5u, i0, j, w_lane, &qf, &rs, &cur, &ch);
            cell(6u, i0, j, w_lane, &qf, &rs, &cur, &ch);
            cell(7u, i0, j, w_lane, &qf, &rs, &cur, &ch);
            cell(8u, i0, j, w_lane, &qf, &rs, &cur, &ch);
            cell(9u, i0, j, w_lane, &qf, &rs, &cur, &ch);
            cell(10u, i0, j, w_lane, &qf, &rs, &cur, &ch);
            cell(11u, i0, j, w_lane, &qf, &rs, &cur, &ch);
            cell(12u, i0, j, w_lane, &qf, &rs, &cur, &ch);
            cell(13u, i0, j, w_lane, &qf, &rs, &cur, &ch);
            cell(14u, i0, j, w_lane, &qf, &rs, &cur, &ch);
            cell(15u, i0, j, w_lane, &qf, &rs, &cur, &ch);
            diag = up0;
            let bottom = cur[S - 1u];
            if ROW_IN_SCRATCH || RESUMABLE {
                scratch[row_index(ts, j, lane)] = bottom;
            } else {
                row[j] = bottom;
            }
            rowmin = min(rowmin, bottom);
            j += 1;
            left -= params.col_cost;
        }
        if j <= jhi {
            // Out of steps inside the stripe: the next dispatch goes on from column j.
            started = true;
            break;
        }
        result = cur[S - 1u];
        // Costs only grow along a path, and every path crosses this stripe's last row
        // (if that row is real for this lane).
        if params.use_threshold != 0u && s + 1u < ns && i0 + i32(S) - 1 >= 0
            && rowmin > q.threshold {
            dead = true;
            break;
        }
        s += 1u;
    }
    // The probe: a loop the compiler cannot unroll, which runs its `params.probe`
    // iterations unless the driver's loop limit was reached (then it runs one).
    var probed = 0u;
    for (var x = 0u; x < params.probe; x++) {
        probed += 1u;
    }
    let truncated = probed != params.probe;
    let finished = dead || s >= ns;
    var value = result;
    if dead || m == 0u {
        value = inf;
    }
    if truncated {
        value = TRUNCATED;
    } else if !finished {
        value = PENDING;
    }
    if live && working {
        if RESUMABLE {
            var flags = 0u;
            if truncated {
                flags = F_TRUNCATED;
            } else if finished {
                flags = F_DONE;
            } else if started {
                flags = F_STARTED;
                scratch[state_index(ts, ST_COL, lane)] = bitcast<f32>(j);
                scratch[state_index(ts, ST_DIAG, lane)] = diag;
                scratch[state_index(ts, ST_ROWMIN, lane)] = rowmin;
                for (var k = 0u; k < S; k++) {
                    scratch[state_index(ts, ST_CUR + k, lane)] = cur[k];
                }
            }
            scratch[state_index(ts, ST_STRIPE, lane)] = bitcast<f32>(s);
            scratch[state_index(ts, ST_FLAGS, lane)] = bitcast<f32>(flags);
        }
        out[t * WG + lane] = value;
    }
}

// The lane's reference: in grid mode lane `lane` of block `t % n_blocks`; in packed mode
// the sorted position listed in the tile (NONE for an idle lane).
fn tile_lane(t: u32, lane: u32) -> Lane {
    if params.grid != 0u {
        let blk = blocks[t % params.n_blocks];
        return Lane(blk.base + lane, ref_len[blk.first + lane], blk.max_len, blk.min_len);
    }
    let o = t * (TILE_HEADER + WG);
    let s = tiles[o + TILE_HEADER + lane];
    var ln = Lane(0u, 0u, tiles[o + 1u], tiles[o + 2u]);
    if s != NONE {
        ln.base = blocks[s / WG].base + s % WG;
        ln.m = ref_len[s];
    }
    return ln;
}

fn tile_query(t: u32) -> u32 {
    if params.grid != 0u {
        return params.q0 + t / params.n_blocks;
    }
    return tiles[t * (TILE_HEADER + WG)];
}

@compute @workgroup_size(WG)
fn dtw_tiles(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lane: u32,
) {
    // Overshooting workgroups (of a 2-D grid) redo the last tile without writing (no
    // early return: see `warp_lane`).
    let t_raw = wid.y * nwg.x + wid.x;
    let live = t_raw < params.n_tiles;
    let t = min(t_raw, params.n_tiles - 1u);
    let q = queries[tile_query(t)];
    warp_lane(t, q, tile_lane(t, lane), lane, live);
}
