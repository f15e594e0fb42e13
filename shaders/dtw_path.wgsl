// Warping paths: one invocation per chosen (query, reference) pair fills the pair's
// accumulated-cost matrix in `acc` and backtracks from (n−1, m−1) to (0, 0), preferring
// on ties the diagonal, then (i−1, j), then (i, j−1). The path is written end first.
// CPU mirror: src/cpu/dtw_path.rs. Host side: src/gpu/dtw_path.rs.

override WG: u32 = 8u;
override D: u32 = 4u;
override QUAT: bool = false;

const NO_BAND: i32 = 0x3fffffff;

// twin: gpu::dtw_path::PathParams
struct PathParams {
    n_pairs: u32,
    band: i32,           // < 0: no band
    inf: f32,
    _pad: u32,
}

// twin: gpu::dtw_path::PathPair
struct PathPair {
    q_base: u32,
    q_len: u32,
    q_stride: u32,
    r_base: u32,
    r_len: u32,
    r_stride: u32,
    acc_base: u32,       // first cell of this pair's n × m matrix in `acc`
    path_base: u32,      // first cell of this pair's n + m − 1 path slots
}

// twin: gpu::dtw_path::PathResult
struct PathResult {
    len: u32,
    cost: f32,
}

@group(0) @binding(0) var<uniform> params: PathParams;
@group(0) @binding(1) var<storage, read> ref_data: array<f32>;
@group(0) @binding(2) var<storage, read> query_data: array<f32>;
@group(0) @binding(3) var<storage, read> pairs: array<PathPair>;
@group(0) @binding(4) var<storage, read_write> acc: array<f32>;
@group(0) @binding(5) var<storage, read_write> paths: array<vec2<u32>>;
@group(0) @binding(6) var<storage, read_write> results: array<PathResult>;

fn cell_cost(p: PathPair, i: u32, j: u32) -> f32 {
    var sm = 0.0;
    var sp = 0.0;
    for (var d = 0u; d < D; d++) {
        let a = query_data[p.q_base + (i * D + d) * p.q_stride];
        let b = ref_data[p.r_base + (j * D + d) * p.r_stride];
        let e = a - b;
        let f = a + b;
        sm += e * e;
        sp += f * f;
    }
    if QUAT {
        return min(sm, sp);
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
    let p = pairs[idx];
    let n = p.q_len;
    let m = p.r_len;
    let inf = params.inf;
    var w = NO_BAND;
    if params.band >= 0 {
        w = max(params.band, abs(i32(n) - i32(m)));
    }
    for (var i = 0u; i < n; i++) {
        for (var j = 0u; j < m; j++) {
            let at = p.acc_base + i * m + j;
            if abs(i32(i) - i32(j)) > w {
                acc[at] = inf;
                continue;
            }
            let c = cell_cost(p, i, j);
            var left = inf;
            var up = inf;
            var diag = inf;
            if j > 0u {
                left = acc[at - 1u];
            }
            if i > 0u {
                up = acc[at - m];
            }
            if i > 0u && j > 0u {
                diag = acc[at - m - 1u];
            } else if i == 0u && j == 0u {
                diag = 0.0;
            }
            acc[at] = c + min(min(left, up), diag);
        }
    }
    var i = n - 1u;
    var j = m - 1u;
    var k = 0u;
    paths[p.path_base] = vec2<u32>(i, j);
    k = 1u;
    while i > 0u || j > 0u {
        if i == 0u {
            j -= 1u;
        } else if j == 0u {
            i -= 1u;
        } else {
            let diag = acc[p.acc_base + (i - 1u) * m + j - 1u];
            let up = acc[p.acc_base + (i - 1u) * m + j];
            let left = acc[p.acc_base + i * m + j - 1u];
            if diag <= up && diag <= left {
                i -= 1u;
                j -= 1u;
            } else if up <= left {
                i -= 1u;
            } else {
                j -= 1u;
            }
        }
        paths[p.path_base + k] = vec2<u32>(i, j);
        k += 1u;
    }
    results[idx] = PathResult(k, acc[p.acc_base + n * m - 1u]);
}
