// Batched k nearest neighbours under squared Euclidean distance. One invocation keeps the
// k best references of one query in a private max-heap keyed by (distance, index); a
// workgroup is WG queries. Each dispatch walks references `first .. last` of one window:
// up to 64 KiB of reference points bound as a uniform block, which every lane reads at the
// same address — a broadcast from the constant cache on GPUs, and on lavapipe the only
// lane-invariant load that stays one scalar load inside a loop (from a storage buffer or
// workgroup memory it becomes a loop over the lanes: 6× slower here). The host walks the
// windows one dispatch after another, the heaps staying in `heap` in between.
// Distances are direct differences, Σ (q − r)², summed in the four lanes of a vec4 and then
// (x + y) + (z + w): no ‖q‖² + ‖r‖² − 2 q·r cancellation for near neighbours, and the CPU
// mirror does the same arithmetic in the same order.
// lavapipe executes the code of a branch whether or not a lane takes it (under a mask), so
// the loop over references is arithmetic only: it computes SUB distances, four references
// at a time, and marks those that come before the heap's root; the heap work (rare once the
// heap is full) then runs once per SUB references, for the marked ones in order — the same
// heap as offering every reference in turn.
// A dispatch takes a bounded number of loop steps (lavapipe silently ends an invocation's
// loops after 65,535 iterations in total); a probe loop at the end notices loops the
// driver cut short anyway, and flags the lane instead of returning a wrong answer.
// CPU mirror: src/cpu/knn.rs. Host side: src/gpu/knn.rs.

override WG: u32 = 64u;              // queries per workgroup
override D4: u32 = 12u;              // vec4s per point (the dimension padded with zeros)

const MAXD4: u32 = 32u;              // engine::MAX_POINT_DIM / 4
const MAXK: u32 = 64u;               // engine::MAX_KNN_K
const WINDOW: u32 = 4096u;           // vec4s of a window (twin: gpu::knn::WINDOW_VEC4S)
const WINDOW_GROUPS: u32 = 1024u;    // vec4<u32>s of a window's groups (4096 references)
const SUB: u32 = 32u;                // references per candidate mask (twin: gpu::knn::SUB)
const NONE: u32 = 0xffffffffu;       // an empty heap slot's index (twin: cpu::knn::NONE)
const F_TRUNCATED: u32 = 1u;         // twin: gpu::knn::F_TRUNCATED

// One per dispatch. twin: gpu::knn::KnnParams
struct KnnParams {
    n_queries: u32,      // queries in this chunk
    k: u32,
    first: u32,          // the window's references first .. last this dispatch walks
    last: u32,
    ref_base: u32,       // global index of the window's reference 0
    fresh: u32,          // 1: the chunk's first dispatch; heaps start empty
    use_exclude: u32,    // 1: query i skips references of group exclude[i]
    probe: u32,          // trip count of the probe loop (2)
    inf: f32,            // +infinity (WGSL has no literal for it)
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: KnnParams;
// The window's points, D4 vec4s each, back to back (zero-padded past the last).
@group(0) @binding(1) var<uniform> window: array<vec4<f32>, WINDOW>;
// The window's groups, four per vec4.
@group(0) @binding(2) var<uniform> window_groups: array<vec4<u32>, WINDOW_GROUPS>;
@group(0) @binding(3) var<storage, read> queries: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> exclude: array<u32>;
// Per query tile t, slot j, field f (0: distance bits, 1: index), lane l:
// ((t * k + j) * 2 + f) * WG + l.
@group(0) @binding(5) var<storage, read_write> heap: array<u32>;
// Per query: F_TRUNCATED once the driver cut one of its dispatches short.
@group(0) @binding(6) var<storage, read_write> flags: array<u32>;

// (d, i) comes before (e, j): nearer, or as near with a smaller index. Indices are
// distinct, so this is a total order and the k smallest are one set however they come.
fn before(d: f32, i: u32, e: f32, j: u32) -> bool {
    return d < e || (d == e && i < j);
}

// Replaces the heap's root (its largest entry) by (d, i) and sifts it down: at most
// floor(log2 k) + 1 loop steps.
fn sift_down(
    hd: ptr<function, array<f32, MAXK>>,
    hi: ptr<function, array<u32, MAXK>>,
    k: u32,
    d: f32,
    i: u32,
) {
    var j = 0u;
    loop {
        let a = 2u * j + 1u;
        if a >= k {
            break;
        }
        var c = a;
        if a + 1u < k && before((*hd)[a], (*hi)[a], (*hd)[a + 1u], (*hi)[a + 1u]) {
            c = a + 1u;
        }
        if !before(d, i, (*hd)[c], (*hi)[c]) {
            break;
        }
        (*hd)[j] = (*hd)[c];
        (*hi)[j] = (*hi)[c];
        j = c;
    }
    (*hd)[j] = d;
    (*hi)[j] = i;
}

fn heap_at(t: u32, j: u32, field: u32, lane: u32) -> u32 {
    return ((t * params.k + j) * 2u + field) * WG + lane;
}

fn group_of(r: u32) -> u32 {
    return window_groups[r >> 2u][r & 3u];
}

fn finish(a: vec4<f32>) -> f32 {
    return (a.x + a.y) + (a.z + a.w);
}

@compute @workgroup_size(WG)
fn knn(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lane: u32,
) {
    let t = wid.y * nwg.x + wid.x;
    let qi = t * WG + lane;
    // Lanes past the last query (and overshooting workgroups of a 2-D grid) run on a copy
    // of the last query and store nothing: a branch around the loops would not save work
    // on lavapipe (see above).
    let live = qi < params.n_queries;
    let qc = min(qi, params.n_queries - 1u);
    let k = params.k;

    var q: array<vec4<f32>, MAXD4>;
    for (var c = 0u; c < D4; c++) {
        q[c] = queries[qc * D4 + c];
    }
    let excluding = params.use_exclude != 0u;
    var ex = 0u;
    if excluding {
        ex = exclude[qc];
    }
    var hd: array<f32, MAXK>;
    var hi: array<u32, MAXK>;
    let fresh = params.fresh != 0u;
    for (var j = 0u; j < k; j++) {
        if fresh {
            hd[j] = params.inf;
            hi[j] = NONE;
        } else {
            hd[j] = bitcast<f32>(heap[heap_at(t, j, 0u, lane)]);
            hi[j] = heap[heap_at(t, j, 1u, lane)];
        }
    }
    // The root, the entry a candidate must come before, kept out of the arrays.
    var wd = hd[0];
    var wi = hi[0];

    var u0 = params.first;
    loop {
        if u0 >= params.last {
            break;
        }
        let m = min(SUB, params.last - u0);
        var dist: array<f32, SUB>;
        var bits = 0u;
        for (var r = 0u; r < m; r += 4u) {
            // Four references at once: each window value is loaded once per lane for
            // four sums. Past `m` they read the window's padding and are not marked.
            let b = (u0 + r) * D4;
            var a0 = vec4<f32>(0.0);
            var a1 = vec4<f32>(0.0);
            var a2 = vec4<f32>(0.0);
            var a3 = vec4<f32>(0.0);
            for (var c = 0u; c < D4; c++) {
                let x = q[c];
                let e0 = x - window[b + c];
                let e1 = x - window[b + D4 + c];
                let e2 = x - window[b + 2u * D4 + c];
                let e3 = x - window[b + 3u * D4 + c];
                a0 += e0 * e0;
                a1 += e1 * e1;
                a2 += e2 * e2;
                a3 += e3 * e3;
            }
            let d = vec4<f32>(finish(a0), finish(a1), finish(a2), finish(a3));
            dist[r] = d.x;
            dist[r + 1u] = d.y;
            dist[r + 2u] = d.z;
            dist[r + 3u] = d.w;
            for (var x = 0u; x < 4u; x++) {
                let rr = r + x;
                let idx = params.ref_base + u0 + rr;
                let kept = rr < m && !(excluding && group_of(u0 + rr) == ex);
                bits |= select(0u, 1u << rr, kept && before(d[x], idx, wd, wi));
            }
        }
        loop {
            if bits == 0u {
                break;
            }
            let r = firstTrailingBit(bits);
            bits &= bits - 1u;
            let d = dist[r];
            let idx = params.ref_base + u0 + r;
            // The root may have moved since the reference was marked.
            if before(d, idx, wd, wi) {
                sift_down(&hd, &hi, k, d, idx);
                wd = hd[0];
                wi = hi[0];
            }
        }
        u0 += m;
    }

    // The probe: a loop the compiler cannot unroll, which runs its `params.probe`
    // iterations unless the driver's loop limit was reached (then it runs one).
    var probed = 0u;
    for (var x = 0u; x < params.probe; x++) {
        probed += 1u;
    }
    if live {
        for (var j = 0u; j < k; j++) {
            heap[heap_at(t, j, 0u, lane)] = bitcast<u32>(hd[j]);
            heap[heap_at(t, j, 1u, lane)] = hi[j];
        }
        if probed != params.probe {
            flags[qi] = F_TRUNCATED;
        }
    }
}
