// Warping paths: one invocation per chosen (query, reference) pair, resumable. Each
// dispatch advances every pair by at most `params.budget` loop steps and saves where it got
// to in `states`; the host repeats the dispatch until every pair is done. A pair first fills
// its accumulated-cost matrix row by row, keeping only two rolling rows of costs (`rows`)
// and, per cell, the 2-bit direction the backtrack will take from it (`dirs`, 16 per word);
// then it follows those directions from (n−1, m−1) back to (0, 0), writing the path end
// first. The direction at (i, j) is decided by comparing the same three accumulated costs
// a backtrack over the full matrix would compare, with the same tie-break: the diagonal,
// then (i−1, j), then (i, j−1); (0, j) always goes left and (i, 0) up.
// The step bound is what keeps long pairs right: lavapipe ends the loops of an invocation
// after 65535 iterations in total (llvmpipe's LP_MAX_TGSI_LOOP_ITERATIONS, one counter
// shared by every loop), without any error, and GPU watchdogs stop long dispatches.
// CPU mirror: src/cpu/dtw_path.rs (`directions_path`). Host side: src/gpu/dtw_path.rs.

override WG: u32 = 8u;
override D: u32 = 4u;
override QUAT: bool = false;

const NO_BAND: i32 = 0x3fffffff;
const QUAT_VALUES: u32 = 4u;         // values the QUAT cost compares up to sign; twin: engine::QUATERNION_VALUES

// Phases of a pair (the zeroed state buffer starts every pair in FILL at (0, 0)).
const FILL: u32 = 0u;
const BACK: u32 = 1u;
const DONE: u32 = 2u;

// Directions, as stored in `dirs`.
const DIAG: u32 = 0u;
const UP: u32 = 1u;
const LEFT: u32 = 2u;

// twin: gpu::dtw_path::PathParams
struct PathParams {
    n_pairs: u32,
    band: i32,           // < 0: no band
    inf: f32,
    budget: u32,         // loop steps per invocation and dispatch
}

// twin: gpu::dtw_path::PathPair
struct PathPair {
    q_base: u32,
    q_len: u32,
    q_stride: u32,
    r_base: u32,
    r_len: u32,
    r_stride: u32,
    dir_base: u32,       // first word of this pair's ⌈n·m / 16⌉ direction words in `dirs`
    row_base: u32,       // first of this pair's 2·m rolling costs in `rows`
    path_base: u32,      // first of this pair's n + m − 1 path slots in `paths`
}

// twin: gpu::dtw_path::PathState
struct PathState {
    phase: u32,
    i: u32,              // FILL: the next cell to fill; BACK: the last cell written
    j: u32,
    len: u32,            // path cells written
    cost: f32,           // accumulated cost at (n−1, m−1), once filled
}

@group(0) @binding(0) var<uniform> params: PathParams;
@group(0) @binding(1) var<storage, read> ref_data: array<f32>;
@group(0) @binding(2) var<storage, read> query_data: array<f32>;
@group(0) @binding(3) var<storage, read> pairs: array<PathPair>;
@group(0) @binding(4) var<storage, read_write> dirs: array<u32>;
@group(0) @binding(5) var<storage, read_write> rows: array<f32>;
@group(0) @binding(6) var<storage, read_write> paths: array<vec2<u32>>;
@group(0) @binding(7) var<storage, read_write> states: array<PathState>;

// Frame cost, as in dtw.wgsl: with QUAT the first QUAT_VALUES values up to sign, the
// tail plainly.
fn cell_cost(p: PathPair, i: u32, j: u32) -> f32 {
    var sm = 0.0;
    var sp = 0.0;
    var tail = 0.0;
    for (var d = 0u; d < D; d++) {
        let a = query_data[p.q_base + (i * D + d) * p.q_stride];
        let b = ref_data[p.r_base + (j * D + d) * p.r_stride];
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

@compute @workgroup_size(WG)
fn dtw_path(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lane: u32,
) {
    let idx = (wid.y * nwg.x + wid.x) * WG + lane;
    if idx >= params.n_pairs {
        return;
    }
    var s = states[idx];
    if s.phase == DONE {
        return;
    }
    let p = pairs[idx];
    let n = p.q_len;
    let m = p.r_len;
    let last = n * m - 1u;
    let inf = params.inf;
    var w = NO_BAND;
    if params.band >= 0 {
        w = max(params.band, abs(i32(n) - i32(m)));
    }

    // Resuming a fill: the costs to the left and up-left of the next cell come from the
    // rows, and a direction word left half full by the last dispatch from `dirs`.
    var t = s.i * m + s.j;
    var word = 0u;
    var left = inf;
    var diag = inf;
    if s.phase == FILL {
        word = dirs[p.dir_base + t / 16u];
        if s.j == 0u {
            if s.i == 0u {
                diag = 0.0;
            }
        } else {
            left = rows[p.row_base + (s.i & 1u) * m + s.j - 1u];
            if s.i > 0u {
                diag = rows[p.row_base + ((s.i + 1u) & 1u) * m + s.j - 1u];
            }
        }
    }

    for (var step = 0u; step < params.budget; step++) {
        if s.phase == FILL {
            let i = s.i;
            let j = s.j;
            let cur = p.row_base + (i & 1u) * m;
            var up = inf;
            if i > 0u {
                up = rows[p.row_base + ((i + 1u) & 1u) * m + j];
            }
            var v = inf;
            if abs(i32(i) - i32(j)) <= w {
                v = cell_cost(p, i, j) + min(min(left, up), diag);
            }
            var dir = LEFT;
            if i == 0u {
                dir = LEFT;
            } else if j == 0u {
                dir = UP;
            } else if diag <= up && diag <= left {
                dir = DIAG;
            } else if up <= left {
                dir = UP;
            }
            rows[cur + j] = v;
            word |= dir << ((t & 15u) * 2u);
            if (t & 15u) == 15u || t == last {
                dirs[p.dir_base + t / 16u] = word;
                word = 0u;
            }
            if t == last {
                s.cost = v;
                s.phase = BACK;
                s.i = n - 1u;
                s.j = m - 1u;
                paths[p.path_base] = vec2<u32>(s.i, s.j);
                s.len = 1u;
            } else {
                t += 1u;
                if j + 1u == m {
                    s.i = i + 1u;
                    s.j = 0u;
                    left = inf;
                    diag = inf;
                } else {
                    s.j = j + 1u;
                    left = v;
                    diag = up;
                }
            }
        } else if s.phase == BACK {
            if s.i == 0u && s.j == 0u {
                s.phase = DONE;
                break;
            }
            let c = s.i * m + s.j;
            let dir = (dirs[p.dir_base + c / 16u] >> ((c & 15u) * 2u)) & 3u;
            if dir == DIAG {
                s.i -= 1u;
                s.j -= 1u;
            } else if dir == UP {
                s.i -= 1u;
            } else {
                s.j -= 1u;
            }
            paths[p.path_base + s.len] = vec2<u32>(s.i, s.j);
            s.len += 1u;
        } else {
            break;
        }
    }
    if s.phase == FILL && (t & 15u) != 0u {
        dirs[p.dir_base + t / 16u] = word;
    }
    states[idx] = s;
}
